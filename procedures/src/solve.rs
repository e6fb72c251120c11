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
//! Both designs are decoupled per output axis (same 4-column design, three
//! right-hand sides) and solved by QR (faer). The 1-sigma of every parameter
//! is `sqrt(s^2 (A^T A)^-1)` with `s^2` the residual variance; the condition
//! number is that of the design with one scale per parameter group (the three
//! K columns share one, so a missing input direction shows). Degenerate input
//! is a [`SolveError`], never NaN.

use nalgebra::{Matrix3, Vector3};

/// Which sensor of a chip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sensor {
    Accel,
    Gyro,
}

impl std::fmt::Display for Sensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Sensor::Accel => "accelerometer",
            Sensor::Gyro => "gyro",
        })
    }
}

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

/// One sensor's calibration: `meas = K * true + b` in board axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorCalibration {
    pub k: Matrix3<f64>,
    /// m/s^2 (accel) or deg/s (gyro).
    pub b: Vector3<f64>,
    /// 1-sigma of each element of K.
    pub k_sigma: Matrix3<f64>,
    /// 1-sigma of b, units of b.
    pub b_sigma: Vector3<f64>,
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
        let still = ds
            .still
            .iter()
            .filter(|w| w.purpose != Purpose::Verify)
            .filter_map(|w| w.chips.get(chip));
        let rot = ds
            .rotations
            .iter()
            .filter(|w| w.purpose != Purpose::Verify)
            .filter_map(|w| w.chips.get(chip));
        let (mut n, mut sum, mut lo, mut hi) = (0usize, 0.0, f64::INFINITY, f64::NEG_INFINITY);
        for t in still
            .chain(rot)
            .flat_map(|c| c.temp_c.iter())
            .filter(|t| t.is_finite())
        {
            n += 1;
            sum += t;
            lo = lo.min(*t);
            hi = hi.max(*t);
        }
        (n > 0).then(|| TempRange {
            // The rounding of a long sum must not put the mean outside.
            mean_c: (sum / n as f64).clamp(lo, hi),
            min_c: lo,
            max_c: hi,
        })
    }
}

// ---------------------------------------------------------------- solving

use crate::dataset::{BoardDataset, ChipSeries, GapLimits};
use crate::earth::STANDARD_GRAVITY_MPS2;
use crate::timeline::Purpose;
use faer::Mat;
use faer::linalg::solvers::SolveLstsq;
use nalgebra::{Matrix4, Rotation3};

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

/// A stacked linear least-squares problem of one sensor of one chip:
/// `y_row = K * a_row[0..3] + b * a_row[3]` for each output axis, every row
/// scaled to the same noise variance (one output sample's).
#[derive(Debug, Clone)]
pub struct Design {
    pub sensor: Sensor,
    /// N x 4: the true input (m/s^2 or deg/s, or deg for a scaled rotation
    /// integral) and the bias coefficient.
    pub a: Mat<f64>,
    /// N x 3: the measurements in the same scaling.
    pub y: Mat<f64>,
    /// Rows from rotation integrals (the rest are samples).
    pub integral_rows: usize,
}

impl Design {
    pub fn rows(&self) -> usize {
        self.a.nrows()
    }

    /// (A^T A)^-1: times the per-sample noise variance it is the covariance
    /// of each output axis' [K_i0, K_i1, K_i2, b_i] (the Cramer-Rao bound of
    /// this linear-Gaussian model).
    pub fn normal_inverse(&self) -> Option<Matrix4<f64>> {
        let qr = self.a.qr();
        let r = r4(&qr);
        let ri = r.try_inverse()?;
        Some(ri * ri.transpose())
    }
}

fn r4(qr: &faer::linalg::solvers::Qr<f64>) -> Matrix4<f64> {
    let r = qr.thin_R();
    Matrix4::from_fn(|i, j| if i <= j { r[(i, j)] } else { 0.0 })
}

fn check_finite(
    c: &ChipSeries,
    sensor: Sensor,
    chip: usize,
    window: &str,
) -> Result<(), SolveError> {
    let v = match sensor {
        Sensor::Accel => &c.accel_mps2,
        Sensor::Gyro => &c.gyro_dps,
    };
    if v.iter().all(|x| x.iter().all(|e| e.is_finite())) {
        Ok(())
    } else {
        Err(SolveError::NonFinite {
            chip,
            sensor,
            window: window.to_string(),
        })
    }
}

/// Board-axis values at the int16 rails of `sensor`, if any sample has one.
fn check_saturation(
    ds: &BoardDataset,
    c: &ChipSeries,
    sensor: Sensor,
    chip: usize,
    window: &str,
) -> Result<(), SolveError> {
    if c.saturated == 0 {
        return Ok(());
    }
    let (v, lsb) = match sensor {
        Sensor::Accel => (
            &c.accel_mps2,
            STANDARD_GRAVITY_MPS2 / ds.config.accel_lsb_per_g,
        ),
        Sensor::Gyro => (&c.gyro_dps, 1.0 / ds.config.gyro_lsb_per_dps),
    };
    let rail = (i16::MAX as f64 - 0.5) * lsb;
    let mut count = [0usize; 3];
    for x in v {
        for k in 0..3 {
            if x[k].abs() >= rail {
                count[k] += 1;
            }
        }
    }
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

fn check_chip(ds: &BoardDataset, chip: usize) -> Result<(), SolveError> {
    if chip >= ds.geometry.len() {
        return Err(SolveError::NoChip {
            chip,
            chips: ds.geometry.len(),
        });
    }
    let series = || {
        ds.still
            .iter()
            .filter(|w| w.purpose != Purpose::Verify)
            .filter_map(|w| w.chips.get(chip))
    };
    let valid: usize = series().map(|c| c.len()).sum();
    if valid == 0 {
        let invalid: usize = series().map(|c| c.invalid).sum();
        return Err(SolveError::DeadChip {
            chip,
            detail: format!("no valid samples in the still windows ({invalid} flagged invalid)"),
        });
    }
    // A chip whose every output is one value is stuck, not calibrated.
    let mut first: Option<(Vector3<f64>, Vector3<f64>)> = None;
    let mut varies = false;
    'outer: for c in series() {
        for (a, g) in c.accel_mps2.iter().zip(&c.gyro_dps) {
            match first {
                None => first = Some((*a, *g)),
                Some((a0, g0)) if a0 != *a || g0 != *g => {
                    varies = true;
                    break 'outer;
                }
                _ => {}
            }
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

fn fill(rows: &[([f64; 4], [f64; 3])], sensor: Sensor, integral_rows: usize) -> Design {
    let n = rows.len();
    let a = Mat::from_fn(n, 4, |i, j| rows[i].0[j]);
    let y = Mat::from_fn(n, 3, |i, j| rows[i].1[j]);
    Design {
        sensor,
        a,
        y,
        integral_rows,
    }
}

/// The accelerometer's design: every sample of every still window with
/// purpose Accel, against the true specific force at the chip.
pub fn accel_design(ds: &BoardDataset, chip: usize) -> Result<Design, SolveError> {
    check_chip(ds, chip)?;
    let sensor = Sensor::Accel;
    let mut rows = Vec::new();
    let mut windows = 0;
    for w in ds.still_for(Purpose::Accel) {
        let Some(c) = w.chips.get(chip) else { continue };
        if c.is_empty() {
            continue;
        }
        check_finite(c, sensor, chip, &w.name)?;
        check_saturation(ds, c, sensor, chip, &w.name)?;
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
        windows += 1;
        for m in &c.accel_mps2 {
            rows.push(([f.x, f.y, f.z, 1.0], [m.x, m.y, m.z]));
        }
    }
    if windows < MIN_ACCEL_WINDOWS {
        return Err(SolveError::TooFewWindows {
            chip,
            sensor,
            have: windows,
            need: MIN_ACCEL_WINDOWS,
        });
    }
    if rows.len() < MIN_SAMPLES {
        return Err(SolveError::TooFewSamples {
            chip,
            sensor,
            have: rows.len(),
            need: MIN_SAMPLES,
        });
    }
    Ok(fill(&rows, sensor, 0))
}

/// The gyro's design: each rotation window's integral (scaled by
/// 1/(dt sqrt(N)) so its noise equals one sample's) against the true angle,
/// stacked with every still sample (purpose Accel or Gyro) against the
/// Earth's rate in the board frame.
pub fn gyro_design(
    ds: &BoardDataset,
    chip: usize,
    opts: &SolveOptions,
) -> Result<Design, SolveError> {
    check_chip(ds, chip)?;
    let sensor = Sensor::Gyro;
    let mut rows = Vec::new();
    let mut span = nalgebra::Matrix3::<f64>::zeros();
    let mut n_rot = 0;
    for w in ds.rotations_for(Purpose::Gyro) {
        let Some(c) = w.chips.get(chip) else { continue };
        if c.is_empty() {
            continue;
        }
        // The truth over the samples the chip delivered: its gaps (lost
        // frames, its own invalid samples) taken out along the table's
        // trajectory, never filled from the measurements.
        let incomplete = |missing: usize, detail: String| SolveError::IncompleteRotation {
            chip,
            step: w.step,
            name: w.name.clone(),
            invalid: c.invalid,
            missing,
            detail,
        };
        let truth = w
            .received_truth(&c.t_us)
            .map_err(|e| incomplete(c.invalid, e.to_string()))?;
        opts.gap_limits
            .check(&truth)
            .map_err(|d| incomplete(truth.missing, d))?;
        check_finite(c, sensor, chip, &w.name)?;
        check_saturation(ds, c, sensor, chip, &w.name)?;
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
        let n = c.len() as f64;
        let s = 1.0 / (w.dt_s * n.sqrt());
        let sum: Vector3<f64> = c.gyro_dps.iter().sum::<Vector3<f64>>() * w.dt_s;
        let t = n * w.dt_s;
        rows.push((
            [theta.x * s, theta.y * s, theta.z * s, t * s],
            [sum.x * s, sum.y * s, sum.z * s],
        ));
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
    let integral_rows = rows.len();
    let mut statics = 0;
    for w in ds.still.iter().filter(|w| w.purpose != Purpose::Verify) {
        let Some(c) = w.chips.get(chip) else { continue };
        if c.is_empty() {
            continue;
        }
        check_finite(c, sensor, chip, &w.name)?;
        check_saturation(ds, c, sensor, chip, &w.name)?;
        let e = if opts.earth_rate {
            w.omega_b_dps
        } else {
            Vector3::zeros()
        };
        for m in &c.gyro_dps {
            rows.push(([e.x, e.y, e.z, 1.0], [m.x, m.y, m.z]));
        }
        statics += c.len();
    }
    if statics < MIN_SAMPLES {
        return Err(SolveError::TooFewSamples {
            chip,
            sensor,
            have: statics,
            need: MIN_SAMPLES,
        });
    }
    Ok(fill(&rows, sensor, integral_rows))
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

/// Solve one design by QR (faer), with the uncertainties from the residual
/// variance and (A^T A)^-1.
pub fn solve_design(
    design: &Design,
    chip: usize,
    opts: &SolveOptions,
) -> Result<SensorCalibration, SolveError> {
    let sensor = design.sensor;
    let n = design.rows();
    let a = &design.a;
    let y = &design.y;
    // Condition of the design with one scale per parameter group (the
    // three K columns share one: a missing input direction shows up).
    let mut s_k: f64 = 0.0;
    let mut s_b: f64 = 0.0;
    for i in 0..n {
        for j in 0..3 {
            s_k = s_k.max(a[(i, j)].abs());
        }
        s_b = s_b.max(a[(i, 3)].abs());
    }
    let singular = SolveError::Singular {
        chip,
        sensor,
        condition: f64::INFINITY,
    };
    if !(s_k > 0.0 && s_b > 0.0 && s_k.is_finite() && s_b.is_finite()) {
        return Err(singular);
    }
    let qr = a.qr();
    let r = r4(&qr);
    let d = Matrix4::from_diagonal(&nalgebra::Vector4::new(
        1.0 / s_k,
        1.0 / s_k,
        1.0 / s_k,
        1.0 / s_b,
    ));
    let sv = (r * d).singular_values();
    let condition = if sv.min() > 0.0 {
        sv.max() / sv.min()
    } else {
        f64::INFINITY
    };
    if condition.is_nan() || condition > opts.max_condition {
        return Err(SolveError::Singular {
            chip,
            sensor,
            condition,
        });
    }
    let x = qr.solve_lstsq(y);
    let ri = r.try_inverse().ok_or(singular.clone())?;
    let inv: Matrix4<f64> = ri * ri.transpose();
    let mut k = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            k[(i, j)] = x[(j, i)];
        }
        b[i] = x[(3, i)];
    }
    let mut rss = Vector3::<f64>::zeros();
    let mut raw = Vector3::<f64>::zeros();
    for row in 0..n {
        for i in 0..3 {
            let mut pred = b[i] * a[(row, 3)];
            for j in 0..3 {
                pred += k[(i, j)] * a[(row, j)];
            }
            rss[i] += (y[(row, i)] - pred).powi(2);
            raw[i] += (y[(row, i)] - a[(row, i)]).powi(2);
        }
    }
    let dof = (n.saturating_sub(4)).max(1) as f64;
    let mut k_sigma = Matrix3::zeros();
    let mut b_sigma = Vector3::zeros();
    for i in 0..3 {
        let var = rss[i] / dof;
        for j in 0..3 {
            k_sigma[(i, j)] = (var * inv[(j, j)]).sqrt();
        }
        b_sigma[i] = (var * inv[(3, 3)]).sqrt();
    }
    let all_finite = k
        .iter()
        .chain(b.iter())
        .chain(k_sigma.iter())
        .chain(b_sigma.iter())
        .all(|v| v.is_finite());
    if !all_finite {
        return Err(singular);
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
    let nf = n as f64;
    Ok(SensorCalibration {
        k,
        b,
        k_sigma,
        b_sigma,
        residual_rms: rss.map(|v| (v / nf).sqrt()),
        raw_residual_rms: raw.map(|v| (v / nf).sqrt()),
        condition,
        observations: n,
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
    let accel = solve_design(&accel_design(ds, chip)?, chip, opts)?;
    let gyro = solve_design(&gyro_design(ds, chip, opts)?, chip, opts)?;
    Ok(ChipCalibration {
        index: chip,
        accel,
        gyro,
        temperature: TempRange::of_calibration(ds, chip),
    })
}

/// Calibrate every chip of the board; one result per chip, in index order.
pub fn solve_board(ds: &BoardDataset) -> Vec<Result<ChipCalibration, SolveError>> {
    (0..ds.geometry.len()).map(|i| solve_chip(ds, i)).collect()
}
