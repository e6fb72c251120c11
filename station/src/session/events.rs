//! The session's one event stream and the results it carries.
//!
//! Owns: [`UiEvent`], what a run tells every consumer (the headless
//! printer, the terminal UI), and the result types the events carry
//! ([`RunResults`], [`SolvedBoard`]). Must not: produce events or depend on
//! any other part of the session (the engine, the finish and the outputs all
//! import it, so it sits at the bottom of the session).

use procedures::device::{BoardIdentity, LinkCounters};
use procedures::exec::ExecEvent;

/// Everything the session tells its outputs (TUI or headless JSON lines).
#[derive(Debug, Clone)]
pub enum UiEvent {
    Exec(ExecEvent),
    Setup(SetupInfo),
    /// The go-ahead is in (confirmed, or `--yes`): the table may move from
    /// now on. Every screen that says "nothing moves" must be gone.
    Started,
    Health(Vec<BoardHealth>),
    Warning(String),
    Log(String),
    /// A board's calibration is solved and written; the verification drive
    /// that applies it follows.
    Solved(SolvedBoard),
    Results(Box<RunResults>),
    /// The operator must do something by hand (the table is disarmed);
    /// the run waits for the confirmation.
    OperatorPrompt(String),
    /// The table has latched faults (in words): the operator says whether
    /// to clear them before the resume moves it.
    FaultClearPrompt(String),
}

/// The set-up as found, before any motion.
#[derive(Debug, Clone, PartialEq)]
pub struct SetupInfo {
    pub run_dir: String,
    pub table_identity: String,
    pub boards: Vec<(String, BoardIdentity)>,
    pub steps: Vec<(String, f64)>,
    pub warnings: Vec<String>,
    /// The plan's predicted 1-sigma per parameter group on this table:
    /// (group, value, unit) ([`crate::session::design::predicted_groups`]).
    pub predicted: Vec<(String, f64, String)>,
}

/// One board's live health.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardHealth {
    pub board: usize,
    pub serial: String,
    pub counters: LinkCounters,
    /// Per chip: (valid samples, invalid, saturated, temp degC).
    pub chips: Vec<(u64, u64, u64, f64)>,
    pub frames: usize,
    /// The frames the capture holds in memory for the step checks now, and
    /// the bytes they take (the capture file has every frame).
    pub held_frames: usize,
    pub held_bytes: usize,
}

/// One chip's outcome, as the UIs show it.
#[derive(Debug, Clone, PartialEq)]
pub struct ChipResult {
    pub index: usize,
    pub pass: bool,
    pub reason: Option<String>,
    pub accel_scale_ppm: [f64; 3],
    pub accel_misalign_mrad: [f64; 3],
    pub gyro_scale_ppm: [f64; 3],
    pub gyro_misalign_mrad: [f64; 3],
    /// Post-fit residual RMS (largest axis), mg.
    pub accel_resid_mg: f64,
    /// Post-fit residual RMS (largest axis), deg/s.
    pub gyro_resid_dps: f64,
}

/// One board's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardResult {
    pub serial: String,
    pub pass: bool,
    pub failures: Vec<String>,
    pub calibration_file: Option<String>,
    pub report_files: Vec<String>,
    pub chips: Vec<ChipResult>,
    pub counters: LinkCounters,
    /// The table's moves checked by the gyros: the largest disagreement
    /// (absent where no check was made).
    pub motion: Option<reports::report::MotionWorst>,
}

/// The outcome of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunResults {
    pub run_dir: String,
    pub boards: Vec<BoardResult>,
}

impl RunResults {
    pub fn all_pass(&self) -> bool {
        !self.boards.is_empty() && self.boards.iter().all(|b| b.pass)
    }
}

/// A board's solve, written before the verification drive.
#[derive(Debug, Clone, PartialEq)]
pub struct SolvedBoard {
    pub serial: String,
    /// `<run>/<serial>/solved.toml`.
    pub file: String,
    pub chips: usize,
    pub solved: usize,
    /// One line per chip that could not be calibrated.
    pub failures: Vec<String>,
}

/// One line for people: how many chips solved and where the file went.
pub fn solved_line(b: &SolvedBoard) -> String {
    format!(
        "board {}: {} of {} chips calibrated, written to {}; the verification drive applies it next",
        b.serial, b.solved, b.chips, b.file
    )
}
