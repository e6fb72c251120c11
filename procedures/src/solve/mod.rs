//! Per-chip least-squares solvers (accelerometer six-position, gyro rate
//! with Earth-rate correction), their uncertainty, and the decomposition of K.
//!
//! Model, per chip and sensor, board axes, physical units:
//! `meas = K * true + b + noise`.
//!
//! - Accelerometer ([`accel_design`]): every sample of every still window of
//!   purpose Accel against the true specific force at the chip (gravity in
//!   the board frame plus the lever-arm terms, from the table's kinematics).
//! - Gyro ([`gyro_design`]): each rotation window (purpose Gyro) gives
//!   `sum over received samples(meas) * dt = K * theta_true + b * T`,
//!   `theta_true` the true integral of the board's inertial rate (the
//!   table's rotation plus the Earth's exact contribution along the attitude
//!   history) over the union of the received samples' averaging periods (the
//!   window's total less the trajectory's angle over each period the chip
//!   missed: [`crate::dataset::RotationWindow::received_truth`]), `T = N dt`
//!   with N the received samples, `dt` the sample period on the controller's
//!   clock (the board clock's rate error would otherwise bias the scale); the
//!   row is scaled by `1 / (dt sqrt(N))` so its noise equals one sample's. A
//!   chip missing too much of a window ([`SolveOptions::gap_limits`]) gets
//!   [`SolveError::IncompleteRotation`] naming the step. Stacked with every
//!   still sample (purpose Accel, and the still parts of the rotation steps)
//!   against the Earth's rate in the board frame: `meas = K * w_ie_b + b`.
//!   Verification windows are never used.
//! - Windows (see [`crate::dataset::build`]): a still step's window is its
//!   StepStart..StepEnd marks; a rotation's runs from 0.5 s before its
//!   MotionStart mark to 0.5 s after its MotionEnd mark, the rest of the step
//!   being still windows.
//!
//! - Sums ([`ChipSums`]): a window's design row is constant over the window
//!   (its truth, its mean temperature), so each window is reduced, as its
//!   samples arrive, to its count, sums and scatter ([`WindowSums`]); the
//!   designs are built from those ([`accel_design_from`],
//!   [`gyro_design_from`], [`solve_chip_from`]), in O(windows) whatever the
//!   windows' length, with the same estimates and 1-sigma as per-sample
//!   rows (the tests compare both). The importer streams a recording into
//!   them and never holds a chip's samples.
//!
//! Both designs are decoupled per output axis (same 4-column design, three
//! right-hand sides) and solved by QR (faer). The 1-sigma of every parameter
//! is `sqrt(s^2 (A^T A)^-1)` with `s^2` the residual variance; the condition
//! number is that of the design with one scale per parameter group (the three
//! K columns share one, so a missing input direction shows). Degenerate input
//! is a [`SolveError`], never NaN.
//!
//! Files: [`sums`] (a window's samples added up as they arrive), [`design`]
//! (the observations of a sensor: window means and rotation integrals),
//! [`gls`] (the generalized least squares with the drift and the priors),
//! this module (the results, the errors, the options, the chip's solve).

use nalgebra::{Matrix3, Vector3};

use crate::dataset::{BoardDataset, GapLimits};
pub use crate::sensor::{ModelKind, Sensor, SensorModel};
use crate::signal::BiasDrift;
use nalgebra::Rotation3;

mod design;
mod gls;
mod sums;

pub use design::*;
pub use gls::*;
pub use sums::*;

/// K split into what people talk about. Sensitive axis i of the sensor is row
/// i of K (in board axes): its length is 1 + scale error, and the rotation
/// part of K's polar decomposition K = P C is the mounting misalignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decomposition {
    /// |row i| - 1, ppm.
    pub scale_ppm: Vector3<f64>,
    /// 90 deg minus the angle between sensitive axes (y,z), (z,x), (x,y), mrad.
    pub nonorthogonality_mrad: Vector3<f64>,
    /// Rotation vector of C (board to sensor), mrad.
    pub misalignment_mrad: Vector3<f64>,
}

/// One sensor's calibration: the [`SensorModel`] (board axes) and its
/// 1-sigma. `k` and `b` are the model's, at its reference temperature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorCalibration {
    pub k: Matrix3<f64>,
    /// m/s^2 (accel) or deg/s (gyro), at `model.t_ref_c`.
    pub b: Vector3<f64>,
    /// 1-sigma of each element of K.
    pub k_sigma: Matrix3<f64>,
    /// 1-sigma of b, units of b.
    pub b_sigma: Vector3<f64>,
    /// The whole model (its `k` and `b` are the fields above).
    pub model: SensorModel,
    /// The 1-sigma of every parameter of `model`, in the same layout (its
    /// `kind` and `t_ref_c` repeat the model's); zero where not estimated.
    pub sigma: SensorModel,
    /// How the bias temperature coefficients were found.
    pub bias_tc: Estimate,
    /// How the scale temperature coefficients were found.
    pub scale_tc: Estimate,
    /// How the g-sensitivity was found.
    pub g: Estimate,
    /// RMS of the post-fit residuals per sample, units of b (per axis).
    pub residual_rms: Vector3<f64>,
    /// RMS of the residuals before calibration (K = I, b = 0), units of b.
    pub raw_residual_rms: Vector3<f64>,
    /// Condition number of the (column-scaled) design matrix.
    pub condition: f64,
    /// Number of equations used.
    pub observations: usize,
    pub decomposition: Decomposition,
}

/// A chip's calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChipCalibration {
    pub index: usize,
    pub accel: SensorCalibration,
    pub gyro: SensorCalibration,
    /// The chip's temperature over the data the calibration was solved from
    /// (MEMS errors drift with temperature: the calibration holds near it);
    /// `None` when the data carry no temperature (an imported recording).
    pub temperature: Option<TempRange>,
}

/// A chip's temperature over a set of windows, degC (as the calibration
/// file keeps it).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TempRange {
    pub mean_c: f64,
    pub min_c: f64,
    pub max_c: f64,
}

impl TempRange {
    /// Over every finite temperature sample of `chip` in the calibration
    /// windows (still and rotation, not the verification drive).
    pub fn of_calibration(ds: &BoardDataset, chip: usize) -> Option<TempRange> {
        ChipSums::of(ds, chip).temperature(ds)
    }
}

/// Why a chip cannot be calibrated from a dataset. Never NaN: every
/// degenerate input is one of these.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    #[error("chip {chip} does not exist (the board has {chips} chips)")]
    NoChip { chip: usize, chips: usize },
    #[error("chip {chip} is dead: {detail}")]
    DeadChip { chip: usize, detail: String },
    #[error("chip {chip} {sensor}: {have} samples, at least {need} are needed")]
    TooFewSamples {
        chip: usize,
        sensor: Sensor,
        have: usize,
        need: usize,
    },
    #[error("chip {chip} {sensor}: {have} usable windows, at least {need} are needed")]
    TooFewWindows {
        chip: usize,
        sensor: Sensor,
        have: usize,
        need: usize,
    },
    #[error(
        "chip {chip} {sensor}: board axis {axis} saturated in {samples} samples of '{window}' (use a wider RANGE or a lower rate)"
    )]
    Saturated {
        chip: usize,
        sensor: Sensor,
        axis: char,
        samples: usize,
        window: String,
    },
    #[error("chip {chip} {sensor}: a non-finite value in '{window}'")]
    NonFinite {
        chip: usize,
        sensor: Sensor,
        window: String,
    },
    #[error(
        "chip {chip}: step {step} ('{name}'): {detail} ({invalid} flagged invalid, {missing} missing in all); the rotation's integral is unusable (repeat the step)"
    )]
    IncompleteRotation {
        chip: usize,
        step: usize,
        name: String,
        /// Samples of the window with the chip's `chip_ok` bit clear.
        invalid: usize,
        /// Output periods of the window without a sample of the chip (lost
        /// frames and invalid samples).
        missing: usize,
        /// Which limit of [`SolveOptions::gap_limits`] the chip breaks.
        detail: String,
    },
    #[error("chip {chip} gyro: {detail}")]
    RotationsDoNotSpan { chip: usize, detail: String },
    #[error(
        "chip {chip} {sensor}: the design is singular (condition {condition:.3e}); the windows do not determine K and b"
    )]
    Singular {
        chip: usize,
        sensor: Sensor,
        condition: f64,
    },
    #[error("chip {chip} {sensor}: implausible result: {detail}")]
    Implausible {
        chip: usize,
        sensor: Sensor,
        detail: String,
    },
}

/// Knobs of the solvers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveOptions {
    /// The model to fit: [`ModelKind::Thermal`] (temperature part and G
    /// where the data separate them) or [`ModelKind::Linear`].
    pub model: ModelKind,
    /// The chip class's bias drift (first-order Gauss-Markov): the
    /// observations' correlated noise.
    pub drift: BiasDrift,
    /// Prior 1-sigma of the barely observable parameters.
    pub priors: Priors,
    /// Smallest temperature span of the calibration steps over which the
    /// temperature coefficients are estimated, degC.
    pub min_temp_span_c: f64,
    /// Estimate the gyro's g-sensitivity (off only to show what ignoring it
    /// costs).
    pub g_sensitivity: bool,
    /// Model the Earth's rate (off only to show what ignoring it costs).
    pub earth_rate: bool,
    /// Largest accepted condition number of the group-scaled design.
    pub max_condition: f64,
    /// Largest accepted |K - I| element (beyond it the axis map is wrong).
    pub max_k_deviation: f64,
    /// How much of a rotation window a chip may miss (lost frames and its
    /// own invalid samples) before that window is unusable for it.
    pub gap_limits: GapLimits,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            model: ModelKind::Thermal,
            drift: BiasDrift::ICM20602,
            priors: Priors::icm20602(),
            min_temp_span_c: 1.0,
            g_sensitivity: true,
            earth_rate: true,
            max_condition: 1e6,
            max_k_deviation: 0.3,
            gap_limits: GapLimits::default(),
        }
    }
}

/// Fewest samples a sensor's solve accepts.
pub const MIN_SAMPLES: usize = 100;
/// Fewest still windows of the accelerometer solve.
pub const MIN_ACCEL_WINDOWS: usize = 4;
/// Fewest rotation windows of the gyro solve.
pub const MIN_ROTATIONS: usize = 3;

/// The decomposition of K (see [`Decomposition`]).
pub fn decompose(k: &Matrix3<f64>) -> Decomposition {
    let rows = [
        k.row(0).transpose(),
        k.row(1).transpose(),
        k.row(2).transpose(),
    ];
    let scale_ppm = Vector3::new(
        (rows[0].norm() - 1.0) * 1e6,
        (rows[1].norm() - 1.0) * 1e6,
        (rows[2].norm() - 1.0) * 1e6,
    );
    let nonortho = |a: &Vector3<f64>, b: &Vector3<f64>| {
        let c = (a.dot(b) / (a.norm() * b.norm())).clamp(-1.0, 1.0);
        (std::f64::consts::FRAC_PI_2 - c.acos()) * 1e3
    };
    let nonorthogonality_mrad = Vector3::new(
        nonortho(&rows[1], &rows[2]),
        nonortho(&rows[2], &rows[0]),
        nonortho(&rows[0], &rows[1]),
    );
    // Polar decomposition K = P C: with K = U S V^T, C = U V^T.
    let svd = k.svd(true, true);
    let misalignment_mrad = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => {
            let c = u * v_t;
            if c.determinant() > 0.0 {
                Rotation3::from_matrix_unchecked(c).scaled_axis() * 1e3
            } else {
                Vector3::zeros()
            }
        }
        _ => Vector3::zeros(),
    };
    Decomposition {
        scale_ppm,
        nonorthogonality_mrad,
        misalignment_mrad,
    }
}

/// Why a parameter group of the model was not estimated.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum NotEstimated {
    /// The solve was asked for the linear model.
    LinearModel,
    /// The data carry no temperature (an imported recording).
    NoTemperature,
    /// The calibration's temperature did not change enough.
    TemperatureSpan { span_c: f64, need_c: f64 },
    /// The rotations carry no specific-force truth (an imported recording).
    NoForceTruth,
    /// The accelerometer has no g-sensitivity in the model.
    NotInModel,
    /// Switched off in the options.
    Disabled,
}

impl std::fmt::Display for NotEstimated {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NotEstimated::LinearModel => {
                f.write_str("not estimated: the linear model was asked for")
            }
            NotEstimated::NoTemperature => {
                f.write_str("not estimated: the data carry no temperature")
            }
            NotEstimated::TemperatureSpan { span_c, need_c } => write!(
                f,
                "not estimated: the calibration steps spanned {span_c:.1} degC ({need_c:.1} needed)"
            ),
            NotEstimated::NoForceTruth => {
                f.write_str("not estimated: the rotations carry no specific-force truth")
            }
            NotEstimated::NotInModel => f.write_str("not in the model"),
            NotEstimated::Disabled => f.write_str("not estimated: switched off"),
        }
    }
}

/// How a parameter group of the model was found.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Estimate {
    /// From the data (the prior, if any, weighs little).
    Estimated,
    /// The data barely observe it: the chip class's prior carries much of
    /// it (its 1-sigma is the posterior's, at least half the prior's).
    WithPrior,
    /// Zero in the model, with no 1-sigma.
    NotEstimated(NotEstimated),
}

impl Estimate {
    /// What a linear calibration says of the parameters it does not hold.
    pub const LINEAR: Estimate = Estimate::NotEstimated(NotEstimated::LinearModel);

    pub fn is_estimated(&self) -> bool {
        !matches!(self, Estimate::NotEstimated(_))
    }
}

impl std::fmt::Display for Estimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Estimate::Estimated => f.write_str("estimated"),
            Estimate::WithPrior => f.write_str("estimated with the chip class's prior"),
            Estimate::NotEstimated(w) => w.fmt(f),
        }
    }
}

/// Calibrate one chip (accelerometer and gyro) with the default options.
pub fn solve_chip(ds: &BoardDataset, chip: usize) -> Result<ChipCalibration, SolveError> {
    solve_chip_with(ds, chip, &SolveOptions::default())
}

pub fn solve_chip_with(
    ds: &BoardDataset,
    chip: usize,
    opts: &SolveOptions,
) -> Result<ChipCalibration, SolveError> {
    solve_chip_from(ds, &ChipSums::of(ds, chip), opts)
}

/// Calibrate one chip from its window sums ([`ChipSums`]) against the
/// windows' truth in `ds` (whose chip series are not read): O(windows),
/// whatever the windows' length.
pub fn solve_chip_from(
    ds: &BoardDataset,
    sums: &ChipSums,
    opts: &SolveOptions,
) -> Result<ChipCalibration, SolveError> {
    let chip = sums.chip;
    let accel = solve_design(&accel_design_from(ds, sums)?, chip, opts)?;
    let gyro = solve_design(&gyro_design_from(ds, sums, opts)?, chip, opts)?;
    Ok(ChipCalibration {
        index: chip,
        accel,
        gyro,
        temperature: sums.temperature(ds),
    })
}

/// Calibrate every chip of the board; one result per chip, in index order.
pub fn solve_board(ds: &BoardDataset) -> Vec<Result<ChipCalibration, SolveError>> {
    (0..ds.geometry.len()).map(|i| solve_chip(ds, i)).collect()
}
