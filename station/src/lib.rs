//! The calibration station: command line, configuration, run engine,
//! terminal UI and the wiring of real or simulated devices.
//!
//! The binary (`station`) is thin; everything here is a library so that the
//! end-to-end tests drive exactly what the technician runs.
//!
//! The crate reads top-down in layers; each imports only the layers below it
//! (`tests/layers.rs` checks it):
//!
//! | layer | owns |
//! |---|---|
//! | [`commands`] | one small function per `station` subcommand |
//! | [`cli`] | the argument types (parsed by `main`, read by the commands) |
//! | [`outputs`] | consumers of the session's events: JSON lines, the terminal UI |
//! | [`session`] | the one place that owns a run: connect, set up, execute, finish |
//! | [`devices`] | real or simulated devices opened from the configuration |
//! | [`config`] | `station.toml` |
//! | [`hint`] | what the operator should do next after a device error |
//! | [`exit`] | exit codes and error printing |

pub mod cli;
pub mod commands;
pub mod config;
pub mod devices;
pub mod exit;
pub mod hint;
pub mod outputs;
pub mod session;
