//! The step executor: runs resolved plan steps on a [`Turntable`] while the
//! boards stream, records the [`timeline`](crate::timeline), emits progress
//! events, honours cancellation and always leaves the table stopped and safe.
//!
//! [`Turntable`]: crate::device::Turntable

use crate::timeline::StepRecord;

/// Progress and state the executor reports (on a bounded channel).
#[derive(Debug, Clone, PartialEq)]
pub enum ExecEvent {
    /// The plan is about to run: every step's name and nominal duration, s.
    PlanStarted {
        steps: Vec<(String, f64)>,
    },
    StepStarted {
        index: usize,
        name: String,
        attempt: u32,
    },
    /// Fraction 0..1 of the step done, and elapsed seconds in it.
    StepProgress {
        index: usize,
        fraction: f64,
        elapsed_s: f64,
    },
    StepFinished {
        index: usize,
        record: Box<StepRecord>,
    },
    /// A step failed a quality check and will be repeated.
    StepRepeated {
        index: usize,
        reason: String,
    },
    /// Live table state (deg, deg/s, axis number - 1).
    Table {
        pos_deg: [f64; 3],
        rate_dps: [f64; 3],
        moving: bool,
    },
    Warning(String),
    Log(String),
}
