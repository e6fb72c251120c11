//! A board's captured data cut into the windows the solvers and the
//! verification use, every sample already in board axes and physical units,
//! every window with its true inputs from the table's kinematics.
//!
//! Built from the run's timeline (marks and table samples) and the board's
//! frames by [`build`] (see the `solve` module docs for the windowing rules).
//!
//! Its parts: `windows` (the window types and the dataset), `build` (the
//! cutting, one step at a time), `truth` (the true inputs integrated along
//! a rotation's history) and `checks` (that a still window is still, a
//! board in its pose, a rotation what was commanded).

mod build;
mod checks;
mod truth;
mod windows;

pub use build::{DatasetError, DatasetInput, SessionFrames, build, build_with};
pub use checks::{
    EDGE_JITTER_DPS, MOTION_EDGE_MS, POSE_TOLERANCE_DEG, ROTATION_MARGIN_S, STILL_GYRO_MEAN_DPS,
    STILL_GYRO_SPREAD_DPS, edge_rate_limit_dps,
};
pub use windows::{
    BoardDataset, ChipSeries, GapLimits, ReceivedTruth, RotationWindow, SampleTruth, StillWindow,
    TruthError,
};
