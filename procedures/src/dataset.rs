//! A board's captured data cut into the windows the solvers and the
//! verification use, every sample already in board axes and physical units,
//! every window with its true inputs from the table's kinematics.
//!
//! Built from the run's timeline (marks and table samples) and the board's
//! frames by [`build`] (see the `solve` module docs for the windowing rules).

use crate::board::{BoardGeometry, SignedAxis};
use crate::device::{ArrayConfig, LinkCounters};
use crate::earth::Site;
use crate::timeline::Purpose;
use nalgebra::{Rotation3, Vector3};

/// One chip's valid samples in a window, board axes, physical units.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChipSeries {
    /// Board time of each sample (end of its averaging window), us.
    pub t_us: Vec<u64>,
    pub accel_mps2: Vec<Vector3<f64>>,
    pub gyro_dps: Vec<Vector3<f64>>,
    pub temp_c: Vec<f64>,
    /// Samples of this window where the chip's `chip_ok` bit was clear.
    pub invalid: usize,
    /// Samples with a channel at the int16 rails.
    pub saturated: usize,
}

impl ChipSeries {
    pub fn len(&self) -> usize {
        self.t_us.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t_us.is_empty()
    }
}

/// A still window: the board at rest in a known attitude.
#[derive(Debug, Clone, PartialEq)]
pub struct StillWindow {
    /// Step index in the plan.
    pub step: usize,
    pub name: String,
    pub purpose: Purpose,
    /// Table angles during the window (as reported), deg.
    pub angles_deg: [f64; 3],
    /// C_n_b.
    pub c_n_b: Rotation3<f64>,
    /// Specific force at the board centre, board frame, m/s^2.
    pub f_centre_b_mps2: Vector3<f64>,
    /// True angular rate (the Earth's), board frame, deg/s.
    pub omega_b_dps: Vector3<f64>,
    /// Per chip (index = chip index): true specific force at the chip, m/s^2.
    pub f_chip_b_mps2: Vec<Vector3<f64>>,
    pub t0_us: u64,
    pub t1_us: u64,
    /// Per chip, index = chip index.
    pub chips: Vec<ChipSeries>,
    /// Frames missing (seq gaps) inside the window.
    pub lost_frames: u64,
}

/// A rotation window: at rest at both ends, the whole motion inside.
#[derive(Debug, Clone, PartialEq)]
pub struct RotationWindow {
    pub step: usize,
    pub name: String,
    pub purpose: Purpose,
    pub board_axis: SignedAxis,
    /// Commanded rotation about `board_axis`, deg.
    pub board_angle_deg: f64,
    pub rate_dps: f64,
    /// True integral of the board's inertial angular rate over the window,
    /// board frame, deg: the table's rotation plus the Earth's exact
    /// contribution along the attitude history.
    pub theta_true_deg: Vector3<f64>,
    /// The Earth's part of `theta_true_deg`, deg.
    pub theta_earth_deg: Vector3<f64>,
    /// Window bounds, board time, us; the integral runs over the samples
    /// whose averaging windows tile [t0, t1].
    pub t0_us: u64,
    pub t1_us: u64,
    /// Output sample period, s.
    pub dt_s: f64,
    /// The constant-rate part of the rotation (board time, us), if it has one,
    /// with the true rate there (board frame, deg/s, Earth included).
    pub constant_rate: Option<(u64, u64, Vector3<f64>)>,
    pub chips: Vec<ChipSeries>,
    pub lost_frames: u64,
}

/// Everything about one board's run the solvers and the verification need.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardDataset {
    pub serial: String,
    pub geometry: BoardGeometry,
    pub config: ArrayConfig,
    pub site: Site,
    pub still: Vec<StillWindow>,
    pub rotations: Vec<RotationWindow>,
    pub counters: LinkCounters,
}

impl BoardDataset {
    pub fn still_for(&self, purpose: Purpose) -> impl Iterator<Item = &StillWindow> {
        self.still.iter().filter(move |w| w.purpose == purpose)
    }
    pub fn rotations_for(&self, purpose: Purpose) -> impl Iterator<Item = &RotationWindow> {
        self.rotations.iter().filter(move |w| w.purpose == purpose)
    }
}
