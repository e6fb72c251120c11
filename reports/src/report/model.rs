//! What a run report carries: [`RunReport`], serialised as `report.json`,
//! and the two parts the finish computes from the run's window sums for it:
//! each chip's temperature over the run ([`TemperatureTrace::of_sums`]) and
//! what the temperature model changed ([`model_effects`]).

use crate::allan::BoardAllan;
use crate::calfile::CalibrationFile;
use crate::thermal_report::ThermalRecord;
use crate::verify::BoardVerification;
use procedures::dataset::BoardDataset;
use procedures::device::LinkCounters;
use procedures::earth::STANDARD_GRAVITY_MPS2;
use procedures::sensor::ModelKind;
use procedures::solve::{self, ChipCalibration, ChipSums, SensorCalibration, SolveOptions};
use procedures::timeline::Purpose;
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
    /// Each chip's temperature over the run (absent when the data carry
    /// none, e.g. an imported recording, or for reports written before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temperature: Option<TemperatureTrace>,
    /// Per chip holding the thermal model: the linear-model solve of the
    /// same data less the full solve.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub model_effect: Vec<ModelEffect>,
    /// A thermal run's: its points as the run left them and the chamber's
    /// and chips' temperatures; the thermal section shows them beside the
    /// thermal models of `calibration` (absent: not a thermal run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thermal: Option<ThermalRecord>,
    /// The table's moves checked against the gyros (absent where no
    /// check was made: an imported recording, a report written before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion: Option<super::MotionCheck>,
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

/// Each chip's temperature over the run: one point per window (its mean
/// temperature), the windows in time order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TemperatureTrace {
    pub windows: Vec<TraceWindow>,
    pub chips: Vec<ChipTrace>,
}

/// One window of the run (a calibration or verification step's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TraceWindow {
    /// The step's name.
    pub name: String,
    /// A calibration step's window (false: the verification drive's).
    pub calibration: bool,
    /// Start and end, s of run time (the board's clock, from the first
    /// window's start).
    pub start_s: f64,
    pub end_s: f64,
}

/// One chip's mean temperature in each window of [`TemperatureTrace::windows`]
/// (same order), degC; `None` where the chip gave no temperature sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChipTrace {
    pub index: usize,
    pub temp_c: Vec<Option<f64>>,
}

impl TemperatureTrace {
    /// The trace of a board's windows (`ds.still` then `ds.rotations`) from
    /// the chips' window sums (`sums[i].still[k]` is window `ds.still[k]`'s,
    /// as [`ChipSums::of`] makes them): cheap, whatever the windows' length.
    /// `None` when no chip has a temperature sample.
    pub fn of_sums(ds: &BoardDataset, sums: &[ChipSums]) -> Option<TemperatureTrace> {
        // (name, calibration, t0, t1, where the sums are)
        let mut windows: Vec<(&str, bool, u64, u64, Where)> = ds
            .still
            .iter()
            .enumerate()
            .map(|(k, w)| {
                (
                    w.name.as_str(),
                    w.purpose,
                    w.t0_us,
                    w.t1_us,
                    Where::Still(k),
                )
            })
            .chain(ds.rotations.iter().enumerate().map(|(k, w)| {
                (
                    w.name.as_str(),
                    w.purpose,
                    w.t0_us,
                    w.t1_us,
                    Where::Rotation(k),
                )
            }))
            .map(|(n, p, t0, t1, at)| (n, p != Purpose::Verify, t0, t1, at))
            .collect();
        windows.sort_by_key(|w| (w.2, w.3));
        let origin = windows.first()?.2;
        let run_s = |t: u64| t.saturating_sub(origin) as f64 * 1e-6;
        let chips: Vec<ChipTrace> = sums
            .iter()
            .map(|s| ChipTrace {
                index: s.chip,
                temp_c: windows
                    .iter()
                    .map(|w| {
                        let sum = match w.4 {
                            Where::Still(k) => s.still.get(k),
                            Where::Rotation(k) => s.rotations.get(k).map(|r| &r.sums),
                        }?;
                        (sum.temp_n > 0).then(|| sum.temp_sum_c / sum.temp_n as f64)
                    })
                    .collect(),
            })
            .collect();
        if !chips.iter().any(|c| c.temp_c.iter().any(Option::is_some)) {
            return None;
        }
        Some(TemperatureTrace {
            windows: windows
                .iter()
                .map(|w| TraceWindow {
                    name: w.0.to_string(),
                    calibration: w.1,
                    start_s: run_s(w.2),
                    end_s: run_s(w.3),
                })
                .collect(),
            chips,
        })
    }
}

#[derive(Clone, Copy)]
enum Where {
    Still(usize),
    Rotation(usize),
}

/// How much the temperature model changed one chip's calibration: the
/// linear-model solve of the same window sums less the full solve (both
/// hold K and b at the calibration's mean temperature).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelEffect {
    pub index: usize,
    /// Accelerometer K, ppm.
    pub accel_k_ppm: Shift,
    /// Accelerometer bias, ug.
    pub accel_b_ug: Shift,
    /// Gyro K, ppm.
    pub gyro_k_ppm: Shift,
    /// Gyro bias, deg/h.
    pub gyro_b_dph: Shift,
}

/// A parameter group's change.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shift {
    /// Largest |linear - full| over the group's elements, in the unit its
    /// field names.
    pub largest: f64,
    /// Largest |linear - full| / (the full solve's 1-sigma) over the
    /// elements: how many of its 1-sigma the linear model is off.
    pub sigmas: f64,
}

impl Shift {
    fn of(linear: &[f64], full: &[f64], sigma: &[f64], unit: f64) -> Shift {
        let d = linear.iter().zip(full).map(|(l, f)| (l - f).abs());
        Shift {
            largest: d.clone().fold(0.0, f64::max) * unit,
            sigmas: d
                .zip(sigma)
                .filter(|(_, s)| **s > 0.0)
                .map(|(d, s)| d / s)
                .fold(0.0, f64::max),
        }
    }
}

impl ModelEffect {
    /// `linear` less `full` of one chip.
    pub fn of(linear: &ChipCalibration, full: &ChipCalibration) -> ModelEffect {
        let k = |c: &SensorCalibration| c.k.as_slice().to_vec();
        let ks = |c: &SensorCalibration| c.k_sigma.as_slice().to_vec();
        let b = |c: &SensorCalibration| c.b.as_slice().to_vec();
        let bs = |c: &SensorCalibration| c.b_sigma.as_slice().to_vec();
        let (la, fa, lg, fg) = (&linear.accel, &full.accel, &linear.gyro, &full.gyro);
        ModelEffect {
            index: full.index,
            accel_k_ppm: Shift::of(&k(la), &k(fa), &ks(fa), 1e6),
            accel_b_ug: Shift::of(&b(la), &b(fa), &bs(fa), 1e6 / STANDARD_GRAVITY_MPS2),
            gyro_k_ppm: Shift::of(&k(lg), &k(fg), &ks(fg), 1e6),
            gyro_b_dph: Shift::of(&b(lg), &b(fg), &bs(fg), 3600.0),
        }
    }
}

/// Per chip whose calibration in `cals` holds the thermal model: solve the
/// same window sums with the linear model (`opts` otherwise) and compare.
/// A chip whose linear solve fails is left out.
pub fn model_effects<E>(
    ds: &BoardDataset,
    sums: &[ChipSums],
    cals: &[Result<ChipCalibration, E>],
    opts: &SolveOptions,
) -> Vec<ModelEffect> {
    let linear = SolveOptions {
        model: ModelKind::Linear,
        ..*opts
    };
    sums.iter()
        .filter_map(|s| {
            let full = cals.get(s.chip)?.as_ref().ok()?;
            let thermal = [&full.accel, &full.gyro]
                .iter()
                .any(|c| c.model.kind == ModelKind::Thermal);
            if !thermal {
                return None;
            }
            let lin = solve::solve_chip_from(ds, s, &linear).ok()?;
            Some(ModelEffect::of(&lin, full))
        })
        .collect()
}
