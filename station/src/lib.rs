//! The calibration station: command line, configuration, run engine,
//! terminal UI and the wiring of real or simulated devices.
//!
//! The binary (`station`) is thin; everything here is a library so that the
//! end-to-end tests drive exactly what the technician runs.

pub mod app;
pub mod capture;
pub mod cli;
pub mod config;
pub mod db;
pub mod engine;
pub mod finish;
pub mod headless;
pub mod hint;
pub mod offline;
pub mod plan_design;
pub mod quality;
pub mod rig;
pub mod run;
pub mod rundir;
pub mod tui;
pub mod tui_drive;

/// UTC now, RFC 3339 with seconds (the format is written once, in reports).
pub fn utc_now() -> String {
    reports::utc_now()
}

/// UTC now as a file-name-safe stamp.
pub fn utc_stamp() -> String {
    chrono::Utc::now().format("%Y%m%dT%H%M%SZ").to_string()
}
