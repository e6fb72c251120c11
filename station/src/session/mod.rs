//! The session: the one place that owns a run. It connects the devices,
//! checks the set-up, executes the plan while every board is captured to
//! disk, solves, verifies and finishes, and on every way out leaves the table
//! stopped and safe and the run directory consistent.
//!
//! Owns: the run directory ([`rundir`]), the captures ([`capture`]), the
//! per-step data checks ([`quality`]), the step execution ([`engine`]), the
//! solve and the reports ([`finish`]), the whole run and resume ([`run`]),
//! the table's moves checked by the gyros ([`motion_check`]), the thermal run's chamber ([`chamber`]) and its per-point solves, fit
//! and finish ([`thermal`]), the results database's record of a run
//! ([`db`]), and the one event stream
//! its outputs consume ([`events`]). Must not: print, read the command line,
//! or know which output (if any) is listening; it talks to the outside only
//! through [`events::UiEvent`]s and the [`engine::StopControl`] it is given.
//!
//! Inside, the files import downwards too: `run` -> `finish`, `engine` ->
//! `quality` -> `capture` -> ... -> `events`, checked by the crate's layer
//! test for cycles.

pub mod capture;
pub mod chamber;
pub mod db;
pub mod design;
pub mod engine;
pub mod events;
pub mod finish;
pub mod motion_check;
pub mod quality;
pub mod run;
pub mod rundir;
pub mod thermal;
