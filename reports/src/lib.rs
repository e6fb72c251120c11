//! What the calibration station leaves behind, for people and for the
//! firmware that uses the calibration.
//!
//! - [`calfile`]: the per-board calibration file ([`calfile::CalibrationFile`],
//!   TOML, versioned, checksummed, written atomically and never overwritten),
//!   its strict loader and [`calfile::validate_serial`];
//! - [`export`]: the i2Nav 16-line text layout and a C header / flat binary
//!   with CRC-32 for firmware;
//! - [`verify`]: the verification drive's metrics and the board verdict
//!   ([`verify::verify_board`], [`verify::VerifyLimits`], [`verify::Verdict`]);
//! - [`allan`]: overlapping Allan deviation and the noise coefficients read
//!   off it, for single chips and the fused array;
//! - [`report`]: `report.md` and a self-contained `report.html` with inline
//!   SVG plots ([`report::RunReport`], [`report::write_report`]);
//! - [`thermal_report`]: the report's thermal section (per chip and
//!   parameter against temperature, the run's temperatures);
//! - [`atomic`]: the one way the station writes a file (temporary file,
//!   fsync, rename, directory fsync).
//!
//! Every fallible function returns [`ReportError`], whose variants name the
//! file and the field concerned.
//!
//! Limitations: the Allan analysis takes a chip's samples in order and does
//! not mark gaps (fine for rare frame losses, not for long dropouts); the
//! HTML plots use the browser's generic `sans-serif` font, so text widths are
//! estimated and labels can sit a few pixels off.

pub mod allan;
pub mod atomic;
pub mod calfile;
pub mod db;
pub mod export;
mod plot;
pub mod report;
pub mod thermal_report;
pub mod verify;

/// UTC now, RFC 3339 with seconds (`2026-12-18T00:30:00Z`): the one format
/// of every time stamp the station writes.
pub fn utc_now() -> String {
    chrono::Utc::now().format("%Y-%m-%dT%H:%M:%SZ").to_string()
}

use std::path::PathBuf;

/// The one error type of this crate.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("cannot {action} '{}': {source}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML / JSON, misses a field or has an unknown one
    /// (the parser's message names the field and line).
    #[error("'{}': {message}", path.display())]
    Parse { path: PathBuf, message: String },
    /// A field is present but its value is not acceptable.
    #[error("'{}': field '{field}': {reason}", path.display())]
    Field {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error(
        "'{}': checksum mismatch: the file says {stored} but its content hashes to {computed}; the file was edited or corrupted, re-export it from the run",
        path.display()
    )]
    Checksum {
        path: PathBuf,
        stored: String,
        computed: String,
    },
    #[error("board serial '{serial}' cannot name a calibration directory: {reason}")]
    Serial { serial: String, reason: String },
    /// Building a file or report from in-memory data that is not consistent.
    #[error("{what}: field '{field}': {reason}")]
    Input {
        what: &'static str,
        field: String,
        reason: String,
    },
    #[error("allan deviation of '{record}': {reason}")]
    Allan { record: String, reason: String },
    /// The results database refused or failed (names the database and what
    /// to do; never the password).
    #[error("database {db}: {message}")]
    Database { db: String, message: String },
    #[error("plot '{plot}': {message}")]
    Plot { plot: String, message: String },
}

pub type Result<T, E = ReportError> = std::result::Result<T, E>;

pub(crate) fn io_err(
    path: impl Into<PathBuf>,
    action: &'static str,
) -> impl FnOnce(std::io::Error) -> ReportError {
    let path = path.into();
    move |source| ReportError::Io {
        path,
        action,
        source,
    }
}

/// 1 mg in m/s^2 (standard gravity / 1000).
pub const MG_MPS2: f64 = procedures::earth::STANDARD_GRAVITY_MPS2 * 1e-3;

/// Fuse a window, naming it in the error.
pub(crate) fn fusion_window_series(
    chips: &[procedures::dataset::ChipSeries],
    geometry: &procedures::board::BoardGeometry,
    compensators: &[Option<procedures::fusion::Compensator>],
    window: &str,
) -> Result<procedures::fusion::FusedSeries> {
    procedures::fusion::fuse_window(chips, geometry, compensators).map_err(|e| ReportError::Input {
        what: "array fusion",
        field: format!("window '{window}'"),
        reason: e.to_string(),
    })
}
