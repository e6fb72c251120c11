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

use nalgebra::{Matrix3, Vector3};

pub use crate::sensor::{ModelKind, Sensor, SensorModel};
use crate::sensor::{N_PARAMS, col};
use crate::signal::BiasDrift;
use nalgebra::{DMatrix, DVector};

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

// ---------------------------------------------------------------- solving

use crate::dataset::{
    BoardDataset, ChipSeries, GapLimits, ReceivedTruth, RotationWindow, TruthError,
};
use crate::earth::STANDARD_GRAVITY_MPS2;
use crate::timeline::Purpose;
use nalgebra::Rotation3;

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

// ---------------------------------------------------------------- window sums

/// Where a sensor's int16 output saturates, in physical units: a value at
/// or beyond it is at the rail.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rails {
    /// m/s^2.
    pub accel_mps2: f64,
    /// deg/s.
    pub gyro_dps: f64,
}

impl Rails {
    /// The rails of a board configured as `config`.
    pub fn of(config: &crate::device::ArrayConfig) -> Rails {
        let top = i16::MAX as f64 - 0.5;
        Rails {
            accel_mps2: top * STANDARD_GRAVITY_MPS2 / config.accel_lsb_per_g,
            gyro_dps: top / config.gyro_lsb_per_dps,
        }
    }
}

/// One sensor's samples of one window, added up as they arrive.
///
/// The mean is `sum / n` (the samples added in order, as a per-sample
/// design would); the scatter about it comes from the sums shifted by the
/// window's first sample, `sum((x - x0)^2) - sum(x - x0)^2 / n`, which keeps
/// the precision of the two-pass form (the shift is within the noise of the
/// mean, so nothing large cancels).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisSums {
    /// Sum of the samples.
    pub sum: Vector3<f64>,
    /// The window's first sample (the shift of the second moment).
    pub first: Vector3<f64>,
    /// Sum of (x - first).
    pub sum_d: Vector3<f64>,
    /// Sum of (x - first)^2, per axis.
    pub sum_d2: Vector3<f64>,
    /// Samples at or beyond the rail, per axis.
    pub at_rail: [usize; 3],
    /// A sample had a non-finite value.
    pub non_finite: bool,
    /// Some sample differs from the first.
    pub varies: bool,
}

impl AxisSums {
    #[inline]
    fn push(&mut self, first_sample: bool, x: &Vector3<f64>, rail: f64) {
        if first_sample {
            self.first = *x;
        } else if *x != self.first {
            self.varies = true;
        }
        self.sum += x;
        let d = x - self.first;
        self.sum_d += d;
        self.sum_d2 += d.component_mul(&d);
        for k in 0..3 {
            if !x[k].is_finite() {
                self.non_finite = true;
            }
            if x[k].abs() >= rail {
                self.at_rail[k] += 1;
            }
        }
    }

    /// Sum over the samples of (x - mean)^2, per axis (`n` samples).
    pub fn ss_within(&self, n: usize) -> Vector3<f64> {
        let nn = n.max(1) as f64;
        (self.sum_d2 - self.sum_d.component_mul(&self.sum_d) / nn).map(|v| v.max(0.0))
    }
}

/// One chip's samples of one window reduced to what the solvers use. A
/// window's design row is constant over the window (its truth, its mean
/// temperature), so these sums carry all the information the per-sample
/// rows did: the solve from them is the same estimate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WindowSums {
    /// Samples (valid ones).
    pub n: usize,
    /// Board time of the first and last sample, us.
    pub first_t_us: u64,
    pub last_t_us: u64,
    pub accel: AxisSums,
    pub gyro: AxisSums,
    /// Finite temperature samples: count, sum, lowest, highest, degC.
    pub temp_n: usize,
    pub temp_sum_c: f64,
    pub temp_min_c: f64,
    pub temp_max_c: f64,
    /// Samples flagged invalid by the chip (not in the sums).
    pub invalid: usize,
    /// Samples with a raw channel at the int16 rails.
    pub saturated: usize,
}

impl WindowSums {
    /// Add one sample (board us, m/s^2, deg/s).
    #[inline]
    pub fn push(&mut self, t_us: u64, accel: &Vector3<f64>, gyro: &Vector3<f64>, rails: &Rails) {
        let first = self.n == 0;
        if first {
            self.first_t_us = t_us;
        }
        self.last_t_us = t_us;
        self.accel.push(first, accel, rails.accel_mps2);
        self.gyro.push(first, gyro, rails.gyro_dps);
        self.n += 1;
    }

    /// Add one temperature sample (degC; non-finite ones are skipped).
    #[inline]
    pub fn push_temp(&mut self, t_c: f64) {
        if !t_c.is_finite() {
            return;
        }
        if self.temp_n == 0 {
            (self.temp_min_c, self.temp_max_c) = (t_c, t_c);
        } else {
            self.temp_min_c = self.temp_min_c.min(t_c);
            self.temp_max_c = self.temp_max_c.max(t_c);
        }
        self.temp_n += 1;
        self.temp_sum_c += t_c;
    }

    /// The sums of a series.
    pub fn of_series(c: &ChipSeries, rails: &Rails) -> WindowSums {
        let mut s = WindowSums::default();
        for ((t, a), g) in c.t_us.iter().zip(&c.accel_mps2).zip(&c.gyro_dps) {
            s.push(*t, a, g, rails);
        }
        for t in &c.temp_c {
            s.push_temp(*t);
        }
        s.invalid = c.invalid;
        s.saturated = c.saturated;
        s
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    fn sensor(&self, sensor: Sensor) -> &AxisSums {
        match sensor {
            Sensor::Accel => &self.accel,
            Sensor::Gyro => &self.gyro,
        }
    }

    /// Mean temperature less `t_ref` (0 without temperature), degC.
    fn mean_temp(&self, t_ref: f64) -> f64 {
        if self.temp_n == 0 {
            0.0
        } else {
            self.temp_sum_c / self.temp_n as f64 - t_ref
        }
    }

    /// The span, board s: from the start of the first averaging period to
    /// the last sample.
    fn span_s(&self, dt_s: f64) -> (f64, f64) {
        (
            self.first_t_us as f64 * 1e-6 - dt_s,
            self.last_t_us as f64 * 1e-6,
        )
    }
}

/// A rotation window's sums and what the received samples saw of its truth.
#[derive(Debug, Clone, PartialEq)]
pub struct RotationSums {
    pub sums: WindowSums,
    /// [`crate::dataset::RotationWindow::received_truth`] of the samples.
    pub truth: Result<ReceivedTruth, TruthError>,
    /// The truth of the periods without a sample (the window's truth less
    /// the received samples'), deg: the attitude-independent part, kept
    /// when the window's truth is later refined.
    pub theta_missing_deg: Vector3<f64>,
    pub earth_missing_deg: Vector3<f64>,
}

impl RotationSums {
    /// `sums` of the samples at `t_us` of window `w`.
    pub fn new(sums: WindowSums, w: &RotationWindow, t_us: &[u64]) -> RotationSums {
        let truth = w.received_truth(t_us);
        let (theta_missing_deg, earth_missing_deg) = match &truth {
            Ok(t) => (
                w.theta_true_deg - t.theta_true_deg,
                w.theta_earth_deg - t.theta_earth_deg,
            ),
            Err(_) => (Vector3::zeros(), Vector3::zeros()),
        };
        RotationSums {
            sums,
            truth,
            theta_missing_deg,
            earth_missing_deg,
        }
    }

    /// The received truth against the window's current truth.
    fn received(&self, w: &RotationWindow) -> Result<ReceivedTruth, TruthError> {
        self.truth.clone().map(|t| ReceivedTruth {
            theta_true_deg: w.theta_true_deg - self.theta_missing_deg,
            theta_earth_deg: w.theta_earth_deg - self.earth_missing_deg,
            ..t
        })
    }
}

/// One chip's data reduced to window sums, window for window as the
/// dataset's `still` and `rotations` (an empty sum where the chip has no
/// sample). Memory: a few hundred bytes per window, whatever its length.
#[derive(Debug, Clone, PartialEq)]
pub struct ChipSums {
    pub chip: usize,
    pub still: Vec<WindowSums>,
    pub rotations: Vec<RotationSums>,
}

impl ChipSums {
    /// The sums of chip `chip`'s series of `ds`.
    pub fn of(ds: &BoardDataset, chip: usize) -> ChipSums {
        let rails = Rails::of(&ds.config);
        let empty = ChipSeries::default();
        ChipSums {
            chip,
            still: ds
                .still
                .iter()
                .map(|w| WindowSums::of_series(w.chips.get(chip).unwrap_or(&empty), &rails))
                .collect(),
            rotations: ds
                .rotations
                .iter()
                .map(|w| {
                    let c = w.chips.get(chip).unwrap_or(&empty);
                    RotationSums::new(WindowSums::of_series(c, &rails), w, &c.t_us)
                })
                .collect(),
        }
    }

    /// The chip's temperature over the calibration windows (see
    /// [`TempRange::of_calibration`]).
    pub fn temperature(&self, ds: &BoardDataset) -> Option<TempRange> {
        let still = ds.still.iter().zip(&self.still);
        let rot = ds
            .rotations
            .iter()
            .zip(self.rotations.iter().map(|r| &r.sums));
        let (mut n, mut sum, mut lo, mut hi) = (0usize, 0.0, f64::INFINITY, f64::NEG_INFINITY);
        let windows = still
            .filter(|(w, _)| w.purpose != Purpose::Verify)
            .map(|(_, s)| s)
            .chain(
                rot.filter(|(w, _)| w.purpose != Purpose::Verify)
                    .map(|(_, s)| s),
            );
        for s in windows.filter(|s| s.temp_n > 0) {
            n += s.temp_n;
            sum += s.temp_sum_c;
            lo = lo.min(s.temp_min_c);
            hi = hi.max(s.temp_max_c);
        }
        (n > 0).then(|| TempRange {
            // The rounding of a long sum must not put the mean outside.
            mean_c: (sum / n as f64).clamp(lo, hi),
            min_c: lo,
            max_c: hi,
        })
    }

    fn check(&self, ds: &BoardDataset) -> Result<(), SolveError> {
        let chip = self.chip;
        if chip >= ds.geometry.len() {
            return Err(SolveError::NoChip {
                chip,
                chips: ds.geometry.len(),
            });
        }
        if self.still.len() != ds.still.len() || self.rotations.len() != ds.rotations.len() {
            return Err(SolveError::DeadChip {
                chip,
                detail: format!(
                    "the data has {} still and {} rotation windows, the dataset {} and {}",
                    self.still.len(),
                    self.rotations.len(),
                    ds.still.len(),
                    ds.rotations.len()
                ),
            });
        }
        let series = || {
            ds.still
                .iter()
                .zip(&self.still)
                .filter(|(w, _)| w.purpose != Purpose::Verify)
                .map(|(_, s)| s)
        };
        let valid: usize = series().map(|s| s.n).sum();
        if valid == 0 {
            let invalid: usize = series().map(|s| s.invalid).sum();
            return Err(SolveError::DeadChip {
                chip,
                detail: format!(
                    "no valid samples in the still windows ({invalid} flagged invalid)"
                ),
            });
        }
        // A chip whose every output is one value is stuck, not calibrated.
        let mut first: Option<(Vector3<f64>, Vector3<f64>)> = None;
        let mut varies = false;
        for s in series().filter(|s| !s.is_empty()) {
            if s.accel.varies || s.gyro.varies {
                varies = true;
                break;
            }
            match first {
                None => first = Some((s.accel.first, s.gyro.first)),
                Some((a0, g0)) if a0 != s.accel.first || g0 != s.gyro.first => {
                    varies = true;
                    break;
                }
                _ => {}
            }
        }
        if !varies {
            return Err(SolveError::DeadChip {
                chip,
                detail: format!("constant output over all {valid} still samples"),
            });
        }
        Ok(())
    }
}

fn check_window(
    s: &WindowSums,
    sensor: Sensor,
    chip: usize,
    window: &str,
) -> Result<(), SolveError> {
    let a = s.sensor(sensor);
    if a.non_finite {
        return Err(SolveError::NonFinite {
            chip,
            sensor,
            window: window.to_string(),
        });
    }
    if s.saturated == 0 {
        return Ok(());
    }
    let count = a.at_rail;
    if let Some(k) = (0..3).max_by_key(|k| count[*k]).filter(|k| count[*k] > 0) {
        return Err(SolveError::Saturated {
            chip,
            sensor,
            axis: ['X', 'Y', 'Z'][k],
            samples: count[k],
            window: window.to_string(),
        });
    }
    Ok(())
}

/// One observation of a design: a still window's mean or a rotation
/// window's integral, for the three output axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Obs {
    /// Board time of the observation's first and last averaging period, s
    /// (the span the bias drift is averaged over).
    pub t0_s: f64,
    pub t1_s: f64,
    /// Samples in it.
    pub n: usize,
    /// `Some(dt)`: the sum of the samples times dt (a rotation integral);
    /// `None`: their mean (a still window).
    pub integral_dt_s: Option<f64>,
    /// Per output axis, the regressor row ([`SensorModel::regressor`],
    /// summed like the samples).
    pub rows: [[f64; N_PARAMS]; 3],
    /// The measured mean (or integral), per axis.
    pub y: Vector3<f64>,
    /// Sum over the samples of (sample - window mean)^2, per axis (still
    /// windows; for the per-sample residual RMS).
    pub ss_within: Vector3<f64>,
}

/// One sensor of one chip's data, reduced to window means and rotation
/// integrals: a generalized least-squares problem per output axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    pub sensor: Sensor,
    pub obs: Vec<Obs>,
    /// The calibration's reference temperature (the mean of its samples), degC.
    pub t_ref_c: f64,
    /// The chip's temperature over the calibration, if the data carry it.
    pub temperature: Option<TempRange>,
    /// Every rotation carries the specific force's integral (G can enter).
    pub force_truth: bool,
    /// White noise of one output sample per axis, from the scatter inside
    /// the still windows, units of b.
    pub white_sigma: Vector3<f64>,
    /// Samples used.
    pub samples: usize,
    /// Rotation integrals among the observations.
    pub integral_rows: usize,
}

/// Which parameters of the sensor model a solve estimates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Active {
    thermal: bool,
    g: bool,
}

impl Active {
    fn cols(&self) -> Vec<usize> {
        let mut c = vec![0, 1, 2, col::B];
        if self.thermal {
            c.extend([col::B_TC, col::S_TC]);
        }
        if self.g {
            c.extend(col::G);
        }
        c
    }
}

/// Double integral of exp(-|s - t| / tau) over s in [a0, a1], t in [b0, b1], s^2.
fn gm_overlap(a0: f64, a1: f64, b0: f64, b1: f64, tau: f64) -> f64 {
    let (la, lb) = ((a1 - a0).max(0.0), (b1 - b0).max(0.0));
    if a0 == b0 && a1 == b1 {
        return 2.0 * tau * tau * (la / tau - 1.0 + (-la / tau).exp());
    }
    let gap = if a1 <= b0 {
        Some(b0 - a1)
    } else if b1 <= a0 {
        Some(a0 - b1)
    } else {
        None
    };
    match gap {
        Some(g) => {
            tau * tau * (1.0 - (-la / tau).exp()) * (1.0 - (-lb / tau).exp()) * (-g / tau).exp()
        }
        None => {
            // Overlapping windows (not cut by the dataset): midpoint rule.
            let m = 64;
            let (ha, hb) = (la / m as f64, lb / m as f64);
            let mut s = 0.0;
            for i in 0..m {
                let t = a0 + (i as f64 + 0.5) * ha;
                for j in 0..m {
                    let u = b0 + (j as f64 + 0.5) * hb;
                    s += (-(t - u).abs() / tau).exp();
                }
            }
            s * ha * hb
        }
    }
}

impl Design {
    /// The noise covariance of output axis `axis`'s observations: the white
    /// noise `white` (one sample's 1 sigma) and the Gauss-Markov drift.
    pub fn noise_covariance(&self, axis: usize, white: f64, drift: &BiasDrift) -> DMatrix<f64> {
        let n = self.obs.len();
        let sgm = drift.sigma(self.sensor);
        let tau = drift.tau_s.max(1e-9);
        let weight = |o: &Obs| match o.integral_dt_s {
            Some(_) => 1.0,
            None => 1.0 / (o.t1_s - o.t0_s).max(1e-9),
        };
        let _ = axis;
        DMatrix::from_fn(n, n, |a, b| {
            let (oa, ob) = (&self.obs[a], &self.obs[b]);
            let mut c = 0.0;
            if a == b {
                let nn = oa.n.max(1) as f64;
                c += match oa.integral_dt_s {
                    Some(dt) => white * white * nn * dt * dt,
                    None => white * white / nn,
                };
            }
            if sgm > 0.0 {
                c += sgm
                    * sgm
                    * weight(oa)
                    * weight(ob)
                    * gm_overlap(oa.t0_s, oa.t1_s, ob.t0_s, ob.t1_s, tau);
            }
            c
        })
    }
}

fn sample_period_s(ds: &BoardDataset) -> f64 {
    1.0 / ds.config.rate_hz.max(1) as f64
}

/// A still window's observation against the true input `u` (and specific
/// force `f`), from the sensor's sums.
fn still_obs(
    s: &WindowSums,
    sensor: Sensor,
    u: &Vector3<f64>,
    f: &Vector3<f64>,
    t_ref: f64,
    dt_s: f64,
) -> Obs {
    let a = s.sensor(sensor);
    let n = s.n;
    let dtc = s.mean_temp(t_ref);
    let (t0_s, t1_s) = s.span_s(dt_s);
    Obs {
        t0_s,
        t1_s,
        n,
        integral_dt_s: None,
        rows: [0, 1, 2].map(|i| SensorModel::regressor(i, u, f, dtc)),
        y: a.sum / n as f64,
        ss_within: a.ss_within(n),
    }
}

/// Pooled white-noise sigma per axis from the scatter inside still windows.
fn pooled_sigma(obs: &[Obs]) -> Vector3<f64> {
    let (mut ss, mut dof) = (Vector3::zeros(), 0usize);
    for o in obs.iter().filter(|o| o.integral_dt_s.is_none()) {
        ss += o.ss_within;
        dof += o.n.saturating_sub(1);
    }
    (ss / dof.max(1) as f64).map(f64::sqrt)
}

/// The calibration's still windows (not the verification's) and the chip's
/// sums of each.
fn still_windows<'a>(
    ds: &'a BoardDataset,
    sums: &'a ChipSums,
) -> impl Iterator<Item = (&'a crate::dataset::StillWindow, &'a WindowSums)> {
    ds.still
        .iter()
        .zip(&sums.still)
        .filter(|(w, s)| w.purpose != Purpose::Verify && !s.is_empty())
}

/// The accelerometer's design: the mean of every still window of the
/// calibration (the poses and the still parts of the rotation steps)
/// against the true specific force at the chip, at the window's temperature.
pub fn accel_design(ds: &BoardDataset, chip: usize) -> Result<Design, SolveError> {
    accel_design_from(ds, &ChipSums::of(ds, chip))
}

/// [`accel_design`] from a chip's window sums (the windows' truth from
/// `ds`, whose chip series are not read).
pub fn accel_design_from(ds: &BoardDataset, sums: &ChipSums) -> Result<Design, SolveError> {
    sums.check(ds)?;
    let chip = sums.chip;
    let sensor = Sensor::Accel;
    let temperature = sums.temperature(ds);
    let t_ref = temperature.map_or(crate::signal::TRUTH_T_REF_C, |t| t.mean_c);
    let dt_s = sample_period_s(ds);
    let mut obs = Vec::new();
    let mut accel_windows = 0;
    let mut samples = 0;
    for (w, s) in still_windows(ds, sums) {
        check_window(s, sensor, chip, &w.name)?;
        let f = w
            .f_chip_b_mps2
            .get(chip)
            .copied()
            .unwrap_or(w.f_centre_b_mps2);
        if !f.iter().all(|x| x.is_finite()) {
            return Err(SolveError::NonFinite {
                chip,
                sensor,
                window: w.name.clone(),
            });
        }
        if w.purpose == Purpose::Accel {
            accel_windows += 1;
        }
        samples += s.n;
        obs.push(still_obs(s, sensor, &f, &f, t_ref, dt_s));
    }
    if accel_windows < MIN_ACCEL_WINDOWS {
        return Err(SolveError::TooFewWindows {
            chip,
            sensor,
            have: accel_windows,
            need: MIN_ACCEL_WINDOWS,
        });
    }
    if samples < MIN_SAMPLES {
        return Err(SolveError::TooFewSamples {
            chip,
            sensor,
            have: samples,
            need: MIN_SAMPLES,
        });
    }
    let white_sigma = pooled_sigma(&obs);
    Ok(Design {
        sensor,
        obs,
        t_ref_c: t_ref,
        temperature,
        force_truth: false,
        white_sigma,
        samples,
        integral_rows: 0,
    })
}

/// The gyro's design: each rotation window's integral against the true
/// angle (the Earth's included), the specific force's integral (for G) and
/// the temperature's, stacked with the mean of every still window of the
/// calibration against the Earth's rate in the board frame.
pub fn gyro_design(
    ds: &BoardDataset,
    chip: usize,
    opts: &SolveOptions,
) -> Result<Design, SolveError> {
    gyro_design_from(ds, &ChipSums::of(ds, chip), opts)
}

/// [`gyro_design`] from a chip's window sums.
pub fn gyro_design_from(
    ds: &BoardDataset,
    sums: &ChipSums,
    opts: &SolveOptions,
) -> Result<Design, SolveError> {
    sums.check(ds)?;
    let chip = sums.chip;
    let sensor = Sensor::Gyro;
    let temperature = sums.temperature(ds);
    let t_ref = temperature.map_or(crate::signal::TRUTH_T_REF_C, |t| t.mean_c);
    let dt_out = sample_period_s(ds);
    let mut obs = Vec::new();
    let mut span = nalgebra::Matrix3::<f64>::zeros();
    let mut n_rot = 0;
    let mut force_truth = true;
    let mut samples = 0;
    let rotations = ds
        .rotations
        .iter()
        .zip(&sums.rotations)
        .filter(|(w, r)| w.purpose == Purpose::Gyro && !r.sums.is_empty());
    for (w, r) in rotations {
        let s = &r.sums;
        // The truth over the samples the chip delivered: its gaps (lost
        // frames, its own invalid samples) taken out along the table's
        // trajectory, never filled from the measurements.
        let incomplete = |missing: usize, detail: String| SolveError::IncompleteRotation {
            chip,
            step: w.step,
            name: w.name.clone(),
            invalid: s.invalid,
            missing,
            detail,
        };
        let truth = r
            .received(w)
            .map_err(|e| incomplete(s.invalid, e.to_string()))?;
        opts.gap_limits
            .check(&truth)
            .map_err(|d| incomplete(truth.missing, d))?;
        check_window(s, sensor, chip, &w.name)?;
        let theta = if opts.earth_rate {
            truth.theta_true_deg
        } else {
            truth.theta_true_deg - truth.theta_earth_deg
        };
        if !(theta.iter().all(|x| x.is_finite()) && w.dt_s.is_finite() && w.dt_s > 0.0) {
            return Err(SolveError::NonFinite {
                chip,
                sensor,
                window: w.name.clone(),
            });
        }
        let n = s.n as f64;
        let dt = w.dt_s;
        let sum: Vector3<f64> = s.gyro.sum * dt;
        let t = n * dt;
        let dtc = s.mean_temp(t_ref);
        let f_int = match w.f_integral_chip_b.get(chip) {
            Some(f) if f.iter().all(|x| x.is_finite()) => *f,
            _ => {
                force_truth = false;
                Vector3::zeros()
            }
        };
        let (t0_s, t1_s) = s.span_s(dt_out);
        let row = |i: usize| {
            let mut r = SensorModel::regressor(i, &theta, &f_int, dtc);
            // The bias and its temperature part integrate over the time.
            r[col::B] = t;
            r[col::B_TC] = dtc * t;
            r
        };
        obs.push(Obs {
            t0_s,
            t1_s,
            n: s.n,
            integral_dt_s: Some(dt),
            rows: [row(0), row(1), row(2)],
            y: sum,
            ss_within: Vector3::zeros(),
        });
        samples += s.n;
        let table = w.theta_true_deg - w.theta_earth_deg;
        if table.norm() > 0.0 {
            let u = table.normalize();
            span += u * u.transpose();
        }
        n_rot += 1;
    }
    if n_rot < MIN_ROTATIONS {
        return Err(SolveError::TooFewWindows {
            chip,
            sensor,
            have: n_rot,
            need: MIN_ROTATIONS,
        });
    }
    let ev = span.symmetric_eigenvalues();
    if ev.min() < 1e-3 * ev.max() {
        return Err(SolveError::RotationsDoNotSpan {
            chip,
            detail: format!(
                "the {n_rot} rotations turn about fewer than three independent axes; every column of K needs one"
            ),
        });
    }
    let integral_rows = obs.len();
    let mut statics = 0;
    for (w, s) in still_windows(ds, sums) {
        check_window(s, sensor, chip, &w.name)?;
        let e = if opts.earth_rate {
            w.omega_b_dps
        } else {
            Vector3::zeros()
        };
        let f = w
            .f_chip_b_mps2
            .get(chip)
            .copied()
            .unwrap_or(w.f_centre_b_mps2);
        obs.push(still_obs(s, sensor, &e, &f, t_ref, dt_out));
        statics += s.n;
    }
    if statics < MIN_SAMPLES {
        return Err(SolveError::TooFewSamples {
            chip,
            sensor,
            have: statics,
            need: MIN_SAMPLES,
        });
    }
    let white_sigma = pooled_sigma(&obs);
    Ok(Design {
        sensor,
        obs,
        t_ref_c: t_ref,
        temperature,
        force_truth,
        white_sigma,
        samples: samples + statics,
        integral_rows,
    })
}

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

/// Prior knowledge of the chip class (1 sigma about zero) for the barely
/// observable parameters; 0 = no prior.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Priors {
    pub accel_bias_tc_mps2_per_c: f64,
    pub gyro_bias_tc_dps_per_c: f64,
    pub scale_tc_per_c: f64,
    pub gyro_g_dps_per_mps2: f64,
}

impl Priors {
    /// The ICM20602 class ([`crate::signal::Spreads::ICM20602_REAL`]).
    pub fn icm20602() -> Self {
        let s = crate::signal::Spreads::ICM20602_REAL;
        Priors {
            accel_bias_tc_mps2_per_c: s.accel_bias_tc_mps2_per_c,
            gyro_bias_tc_dps_per_c: s.gyro_bias_tc_dps_per_c,
            scale_tc_per_c: s.scale_tc_per_c,
            gyro_g_dps_per_mps2: s.gyro_g_dps_per_mps2,
        }
    }

    /// The prior 1-sigma of parameter column `c` of `sensor` (0: none).
    pub fn sigma(&self, sensor: Sensor, c: usize) -> f64 {
        match (sensor, c) {
            (Sensor::Accel, col::B_TC) => self.accel_bias_tc_mps2_per_c,
            (Sensor::Gyro, col::B_TC) => self.gyro_bias_tc_dps_per_c,
            (_, col::S_TC) => self.scale_tc_per_c,
            (Sensor::Gyro, c) if col::G.contains(&c) => self.gyro_g_dps_per_mps2,
            _ => 0.0,
        }
    }
}

/// One output axis' generalized least-squares solution.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisSolution {
    /// All [`N_PARAMS`] parameters (inactive ones zero).
    pub x: [f64; N_PARAMS],
    /// Their covariance (inactive rows and columns zero).
    pub cov: [[f64; N_PARAMS]; N_PARAMS],
    /// Condition number of the column-scaled, whitened data rows over K and b.
    pub condition: f64,
}

fn active_for(design: &Design, opts: &SolveOptions) -> (Active, Estimate, Estimate) {
    let thermal = match (opts.model, design.temperature) {
        (ModelKind::Linear, _) => Err(NotEstimated::LinearModel),
        (_, None) => Err(NotEstimated::NoTemperature),
        (_, Some(t)) if t.max_c - t.min_c < opts.min_temp_span_c => {
            Err(NotEstimated::TemperatureSpan {
                span_c: t.max_c - t.min_c,
                need_c: opts.min_temp_span_c,
            })
        }
        _ => Ok(()),
    };
    let g = match (design.sensor, opts.model) {
        (Sensor::Accel, _) => Err(NotEstimated::NotInModel),
        (_, ModelKind::Linear) => Err(NotEstimated::LinearModel),
        _ if !opts.g_sensitivity => Err(NotEstimated::Disabled),
        _ if !design.force_truth => Err(NotEstimated::NoForceTruth),
        _ => Ok(()),
    };
    let st = |r: Result<(), NotEstimated>| match r {
        Ok(()) => Estimate::Estimated,
        Err(w) => Estimate::NotEstimated(w),
    };
    (
        Active {
            thermal: thermal.is_ok(),
            g: g.is_ok(),
        },
        st(thermal),
        st(g),
    )
}

/// The GLS solution of every output axis of `design` with one sample's
/// white noise `white` (per axis) and the options' drift and priors. The
/// covariance is the Cramer-Rao (with priors: Bayesian) bound of that
/// noise model.
pub fn solve_axes(
    design: &Design,
    opts: &SolveOptions,
    white: &Vector3<f64>,
) -> Option<[AxisSolution; 3]> {
    let (active, ..) = active_for(design, opts);
    let cols = active.cols();
    let p = cols.len();
    let n = design.obs.len();
    let mut out = Vec::with_capacity(3);
    for axis in 0..3 {
        let c = design.noise_covariance(axis, white[axis], &opts.drift);
        let l = c.cholesky()?;
        let a = DMatrix::from_fn(n, p, |i, j| design.obs[i].rows[axis][cols[j]]);
        let y = DVector::from_fn(n, |i, _| design.obs[i].y[axis]);
        let aw = l.l().solve_lower_triangular(&a)?;
        let yw = l.l().solve_lower_triangular(&y)?;
        // Condition over K and b of the data alone, one scale per group.
        let mut s_k: f64 = 0.0;
        let mut s_b: f64 = 0.0;
        for i in 0..n {
            for j in 0..3 {
                s_k = s_k.max(aw[(i, j)].abs());
            }
            s_b = s_b.max(aw[(i, 3)].abs());
        }
        if !(s_k > 0.0 && s_b > 0.0 && s_k.is_finite() && s_b.is_finite()) {
            return None;
        }
        let scaled = DMatrix::from_fn(n, 4, |i, j| aw[(i, j)] / if j < 3 { s_k } else { s_b });
        let sv = scaled.singular_values();
        let condition = if sv.min() > 0.0 {
            sv.max() / sv.min()
        } else {
            f64::INFINITY
        };
        // Normal equations plus the priors (information form).
        let mut info = aw.transpose() * &aw;
        let rhs = aw.transpose() * &yw;
        for (j, &cj) in cols.iter().enumerate() {
            let s = opts.priors.sigma(design.sensor, cj);
            if s > 0.0 {
                info[(j, j)] += 1.0 / (s * s);
            }
        }
        // Scale to unit diagonal before inverting (columns differ by 1e6).
        let d = DVector::from_fn(p, |j, _| 1.0 / info[(j, j)].sqrt());
        let dm = DMatrix::from_diagonal(&d);
        let scaled_info = &dm * &info * &dm;
        let inv = scaled_info.cholesky()?.inverse();
        let cov = &dm * inv * &dm;
        let x = &cov * rhs;
        let mut xs = [0.0; N_PARAMS];
        let mut cs = [[0.0; N_PARAMS]; N_PARAMS];
        for (j, &cj) in cols.iter().enumerate() {
            xs[cj] = x[j];
            for (k, &ck) in cols.iter().enumerate() {
                cs[cj][ck] = cov[(j, k)];
            }
        }
        out.push(AxisSolution {
            x: xs,
            cov: cs,
            condition,
        });
    }
    out.try_into().ok()
}

/// Solve one design (generalized least squares per output axis, see the
/// module docs), with every parameter's 1-sigma from the noise model.
pub fn solve_design(
    design: &Design,
    chip: usize,
    opts: &SolveOptions,
) -> Result<SensorCalibration, SolveError> {
    let sensor = design.sensor;
    let singular = |condition: f64| SolveError::Singular {
        chip,
        sensor,
        condition,
    };
    if design.obs.len() < 4 || !design.white_sigma.iter().all(|s| s.is_finite() && *s > 0.0) {
        return Err(singular(f64::INFINITY));
    }
    let axes = solve_axes(design, opts, &design.white_sigma).ok_or(singular(f64::INFINITY))?;
    let condition = axes.iter().map(|a| a.condition).fold(0.0, f64::max);
    if condition.is_nan() || condition > opts.max_condition {
        return Err(singular(condition));
    }
    let (active, thermal, g_status) = active_for(design, opts);
    let mut model = SensorModel {
        kind: if active.thermal || active.g {
            ModelKind::Thermal
        } else {
            ModelKind::Linear
        },
        t_ref_c: design.t_ref_c,
        ..SensorModel::IDEAL
    };
    let mut sigma = SensorModel {
        t_ref_c: design.t_ref_c,
        k: Matrix3::zeros(),
        ..SensorModel::IDEAL
    };
    for (i, a) in axes.iter().enumerate() {
        model.set_params(i, &a.x);
        let sd: [f64; N_PARAMS] = std::array::from_fn(|j| a.cov[j][j].max(0.0).sqrt());
        sigma.set_params(i, &sd);
    }
    // A group whose posterior 1-sigma is at least half its prior's is
    // carried by the prior.
    let prior_share = |c: usize, est: Estimate| -> Estimate {
        if !est.is_estimated() {
            return est;
        }
        let ps = opts.priors.sigma(sensor, c);
        let worst = (0..3)
            .map(|i| axes[i].cov[c][c].max(0.0).sqrt())
            .fold(0.0, f64::max);
        if ps > 0.0 && worst >= 0.5 * ps {
            Estimate::WithPrior
        } else {
            Estimate::Estimated
        }
    };
    let bias_tc = prior_share(col::B_TC, thermal);
    let scale_tc = prior_share(col::S_TC, thermal);
    let g = prior_share(col::G.start, g_status);
    // Residuals per sample (still windows: the scatter inside the window
    // plus the window mean's residual; integrals scaled to one sample's).
    let mut rss = Vector3::<f64>::zeros();
    let mut raw = Vector3::<f64>::zeros();
    let mut rows = 0usize;
    for o in &design.obs {
        for i in 0..3 {
            let p = model.params(i);
            let pred: f64 = o.rows[i].iter().zip(&p).map(|(r, x)| r * x).sum();
            let lin_raw = o.rows[i][i];
            match o.integral_dt_s {
                None => {
                    let nn = o.n as f64;
                    rss[i] += o.ss_within[i] + nn * (o.y[i] - pred).powi(2);
                    raw[i] += o.ss_within[i] + nn * (o.y[i] - lin_raw).powi(2);
                }
                Some(dt) => {
                    let s2 = 1.0 / (dt * dt * o.n as f64);
                    rss[i] += (o.y[i] - pred).powi(2) * s2;
                    raw[i] += (o.y[i] - lin_raw).powi(2) * s2;
                }
            }
        }
        rows += match o.integral_dt_s {
            None => o.n,
            Some(_) => 1,
        };
    }
    let k = model.k;
    let b = model.b;
    let all_finite = [
        model.params(0),
        model.params(1),
        model.params(2),
        sigma.params(0),
        sigma.params(1),
        sigma.params(2),
    ]
    .iter()
    .flatten()
    .all(|v| v.is_finite());
    if !all_finite {
        return Err(singular(condition));
    }
    let dev = (k - Matrix3::identity()).abs().max();
    if dev > opts.max_k_deviation || k.determinant() <= 0.0 {
        return Err(SolveError::Implausible {
            chip,
            sensor,
            detail: format!(
                "K differs from the identity by up to {dev:.3} (det {:.3}); check the chip's axis map (GEOM?) and the plan's poses",
                k.determinant()
            ),
        });
    }
    let nf = rows.max(1) as f64;
    Ok(SensorCalibration {
        k,
        b,
        k_sigma: sigma.k,
        b_sigma: sigma.b,
        model,
        sigma,
        bias_tc,
        scale_tc,
        g,
        residual_rms: rss.map(|v| (v / nf).sqrt()),
        raw_residual_rms: raw.map(|v| (v / nf).sqrt()),
        condition,
        observations: rows,
        decomposition: decompose(&k),
    })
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
