//! What a run report carries: [`RunReport`], serialised as `report.json`.

use crate::allan::BoardAllan;
use crate::calfile::CalibrationFile;
use crate::verify::BoardVerification;
use procedures::device::LinkCounters;
use serde::{Deserialize, Serialize};

/// Everything a run report shows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunReport {
    /// The calibration as written (board identity, station, operator, site,
    /// plan, per-chip calibration, verdict).
    pub calibration: CalibrationFile,
    /// Where the calibration file was written (as shown to people).
    pub calibration_path: Option<String>,
    /// Run start and end, UTC, RFC 3339.
    pub started_utc: String,
    pub finished_utc: String,
    /// Time the table spent in the steps (every attempt), by the controller's
    /// clock: on the simulated rig the run itself takes far less.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub table_time_s: Option<f64>,
    /// The board link's counters over the run.
    pub counters: LinkCounters,
    pub verification: Option<BoardVerification>,
    pub allan: Option<BoardAllan>,
    /// Anything else worth telling (repeated steps, warnings), one line each.
    pub notes: Vec<String>,
    /// The plan's predicted 1-sigma per parameter group (the station's
    /// `plan design` prediction), to compare each chip's achieved 1-sigma with.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub predicted: Vec<PredictedSigma>,
}

/// One group's predicted 1-sigma.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictedSigma {
    /// `accel-K`, `accel-b`, `gyro-K`, `gyro-b`, ...
    pub group: String,
    pub sigma: f64,
    /// `ppm`, `ug`, `dph`, ...
    pub unit: String,
}

/// A chip whose achieved 1-sigma exceeds the prediction by this factor is
/// flagged (a noisy or faulty chip: the solver's 1-sigma scales with the
/// chip's own measured noise).
pub const FAR_ABOVE_PREDICTION: f64 = 2.0;
