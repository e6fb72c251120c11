//! Compensation, size effect and averaging of the array (paper section III.C).
//!
//! Each chip's samples (board axes, physical units) are first corrected for
//! its calibration, `true = K^-1 (meas - b)` ([`Compensator`]); the
//! accelerometers are then moved to the board centre with the rigid-body
//! relation of the paper's eq. (5), `f_0 = f_i - w x (w x r_i) - w_dot x r_i`
//! ([`size_effect`]); finally the chips are averaged sample by sample
//! ([`fuse_window`]).
//!
//! The angular rate `w` used for the size effect is the fused (averaged,
//! compensated) gyro rate itself, and `w_dot` its central difference in time:
//! the array carries no separate reference, and the fused rate is 4x less
//! noisy than any single chip's.
//!
//! The central difference differentiates the gyro noise too: on one chip
//! 12-25 mm from the centre it adds about 0.1 mg of noise to that chip's
//! moved specific force at rest. In the average it cancels to the extent the
//! layout is symmetric (the term is `w_dot x mean(r_i)`, and the reference
//! layout's mean position is 1.6 mm above the centre), so the fused output
//! keeps its sqrt(n) noise reduction; no filter is applied, so fast motion
//! keeps its full bandwidth.
//!
//! All functions here are pure.

use crate::board::BoardGeometry;
use crate::dataset::ChipSeries;
use crate::solve::{ChipCalibration, SensorCalibration};
use nalgebra::{Matrix3, Vector3};

/// Why compensation or fusion could not be done.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusionError {
    /// K cannot be inverted (or holds NaN / infinity).
    #[error("chip {chip} {sensor}: K is singular or not finite (det {det:e}); cannot compensate")]
    SingularK {
        chip: usize,
        sensor: crate::solve::Sensor,
        det: f64,
    },
    /// A compensator was given for a chip the board geometry does not have.
    #[error("chip {chip} has a calibration but the board geometry lists only {chips} chips")]
    UnknownChip { chip: usize, chips: usize },
    /// Nothing to average.
    #[error("no usable chip in the window: every chip is excluded or has no valid sample")]
    NoChips,
}

fn invert(
    cal: &SensorCalibration,
    chip: usize,
    sensor: crate::solve::Sensor,
) -> Result<Matrix3<f64>, FusionError> {
    let det = cal.k.determinant();
    let inv = if det.is_finite() && det.abs() > 1e-9 && cal.b.iter().all(|x| x.is_finite()) {
        cal.k.try_inverse()
    } else {
        None
    };
    inv.filter(|m| m.iter().all(|x| x.is_finite()))
        .ok_or(FusionError::SingularK { chip, sensor, det })
}

/// `K^-1 (meas - b)`: one sensor's measurement corrected for its calibration,
/// in the units of `b` (m/s^2 or deg/s), board axes.
///
/// Inverts K on every call; for series use a [`Compensator`].
pub fn compensate_accel(
    cal: &SensorCalibration,
    meas: &Vector3<f64>,
) -> Result<Vector3<f64>, FusionError> {
    Ok(invert(cal, 0, crate::solve::Sensor::Accel)? * (meas - cal.b))
}

/// The gyro counterpart of [`compensate_accel`] (deg/s, board axes).
pub fn compensate_gyro(
    cal: &SensorCalibration,
    meas: &Vector3<f64>,
) -> Result<Vector3<f64>, FusionError> {
    Ok(invert(cal, 0, crate::solve::Sensor::Gyro)? * (meas - cal.b))
}

/// A chip's calibration prepared for compensation: K inverted once.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compensator {
    pub index: usize,
    /// K_a^-1, dimensionless.
    pub accel_k_inv: Matrix3<f64>,
    /// b_a, m/s^2.
    pub accel_b_mps2: Vector3<f64>,
    /// K_g^-1, dimensionless.
    pub gyro_k_inv: Matrix3<f64>,
    /// b_g, deg/s.
    pub gyro_b_dps: Vector3<f64>,
}

impl Compensator {
    /// Fails when either K is singular or not finite.
    pub fn new(cal: &ChipCalibration) -> Result<Self, FusionError> {
        Ok(Compensator {
            index: cal.index,
            accel_k_inv: invert(&cal.accel, cal.index, crate::solve::Sensor::Accel)?,
            accel_b_mps2: cal.accel.b,
            gyro_k_inv: invert(&cal.gyro, cal.index, crate::solve::Sensor::Gyro)?,
            gyro_b_dps: cal.gyro.b,
        })
    }

    /// True specific force at the chip, board axes, m/s^2.
    pub fn accel(&self, meas_mps2: &Vector3<f64>) -> Vector3<f64> {
        self.accel_k_inv * (meas_mps2 - self.accel_b_mps2)
    }

    /// True angular rate, board axes, deg/s.
    pub fn gyro(&self, meas_dps: &Vector3<f64>) -> Vector3<f64> {
        self.gyro_k_inv * (meas_dps - self.gyro_b_dps)
    }

    /// The whole series compensated (time stamps and counts kept).
    pub fn series(&self, s: &ChipSeries) -> ChipSeries {
        ChipSeries {
            t_us: s.t_us.clone(),
            accel_mps2: s.accel_mps2.iter().map(|a| self.accel(a)).collect(),
            gyro_dps: s.gyro_dps.iter().map(|g| self.gyro(g)).collect(),
            temp_c: s.temp_c.clone(),
            invalid: s.invalid,
            saturated: s.saturated,
        }
    }
}

/// Paper eq. (5): the specific force at the board centre from the one sensed
/// at `r_m` (board frame, metres) on the rigid board:
/// `f_0 = f - w x (w x r) - w_dot x r`, with `w` in rad/s and `w_dot` in
/// rad/s^2 (board frame, inertial rate). m/s^2 in and out.
pub fn size_effect(
    f_mps2: &Vector3<f64>,
    omega_radps: &Vector3<f64>,
    omega_dot_radps2: &Vector3<f64>,
    r_m: &Vector3<f64>,
) -> Vector3<f64> {
    f_mps2 - omega_radps.cross(&omega_radps.cross(r_m)) - omega_dot_radps2.cross(r_m)
}

/// The array's fused output over one window, at the board centre.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FusedSeries {
    /// Board time of each fused sample, us (the union of the chips' stamps).
    pub t_us: Vec<u64>,
    /// Specific force at the board centre, board axes, m/s^2.
    pub accel_mps2: Vec<Vector3<f64>>,
    /// Angular rate, board axes, deg/s.
    pub gyro_dps: Vec<Vector3<f64>>,
    /// Number of chips averaged into each sample.
    pub chips_used: Vec<u8>,
}

impl FusedSeries {
    pub fn len(&self) -> usize {
        self.t_us.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t_us.is_empty()
    }
}

/// Central-difference derivative of `w` (any unit) per second at each sample,
/// one-sided at the ends, using the real time stamps (gaps allowed).
fn derivative_per_s(t_us: &[u64], w: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    let n = w.len();
    (0..n)
        .map(|k| {
            if n < 2 {
                return Vector3::zeros();
            }
            let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
            let dt_s = (t_us[b] as f64 - t_us[a] as f64) * 1e-6;
            if dt_s > 0.0 {
                (w[b] - w[a]) / dt_s
            } else {
                Vector3::zeros()
            }
        })
        .collect()
}

/// Fuse one window: compensate every chip that has a [`Compensator`] (indexed
/// by chip index; `None` excludes the chip, e.g. a dead one or one whose
/// calibration failed), average the gyros sample by sample, move each
/// accelerometer to the board centre (eq. 5, with the fused rate and its
/// central difference), and average those.
///
/// `chips` is indexed by chip index, like `geometry.chips`. Samples are
/// matched by their board time stamp. At an instant where some used chips
/// have no valid sample (their `chip_ok` bit was clear), the fused sample is
/// the average of the chips that do, and `chips_used` says how many: once the
/// chips are calibrated their outputs differ only by noise, so dropping one
/// raises that sample's noise slightly but biases nothing, while requiring
/// all chips would lose the whole board's data for one flaky chip.
pub fn fuse_window(
    chips: &[ChipSeries],
    geometry: &BoardGeometry,
    compensators: &[Option<Compensator>],
) -> Result<FusedSeries, FusionError> {
    let mut used: Vec<(usize, &Compensator, &ChipSeries)> = Vec::new();
    for (i, c) in compensators.iter().enumerate() {
        let Some(c) = c else { continue };
        if i >= geometry.chips.len() {
            return Err(FusionError::UnknownChip {
                chip: i,
                chips: geometry.chips.len(),
            });
        }
        if let Some(s) = chips.get(i).filter(|s| !s.is_empty()) {
            used.push((i, c, s));
        }
    }
    if used.is_empty() {
        return Err(FusionError::NoChips);
    }
    let mut t_us: Vec<u64> = used
        .iter()
        .flat_map(|(_, _, s)| s.t_us.iter().copied())
        .collect();
    t_us.sort_unstable();
    t_us.dedup();
    let n = t_us.len();
    let slot = |t: u64| t_us.binary_search(&t).expect("stamp is in the union");

    // Pass 1: gyros (a rigid body has one angular rate: plain average).
    let mut gyro_sum = vec![Vector3::zeros(); n];
    let mut count = vec![0u8; n];
    for (_, c, s) in &used {
        for (t, g) in s.t_us.iter().zip(&s.gyro_dps) {
            let k = slot(*t);
            gyro_sum[k] += c.gyro(g);
            count[k] += 1;
        }
    }
    let gyro_dps: Vec<Vector3<f64>> = gyro_sum
        .iter()
        .zip(&count)
        .map(|(g, &c)| g / c as f64)
        .collect();
    let omega_radps: Vec<Vector3<f64>> = gyro_dps.iter().map(|g| g.map(f64::to_radians)).collect();
    let omega_dot = derivative_per_s(&t_us, &omega_radps);

    // Pass 2: accelerometers, each moved to the board centre first.
    let mut accel_sum = vec![Vector3::zeros(); n];
    for (i, c, s) in &used {
        let r = geometry.chips[*i].pos_m;
        for (t, a) in s.t_us.iter().zip(&s.accel_mps2) {
            let k = slot(*t);
            accel_sum[k] += size_effect(&c.accel(a), &omega_radps[k], &omega_dot[k], &r);
        }
    }
    let accel_mps2 = accel_sum
        .iter()
        .zip(&count)
        .map(|(a, &c)| a / c as f64)
        .collect();
    Ok(FusedSeries {
        t_us,
        accel_mps2,
        gyro_dps,
        chips_used: count,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solve::Decomposition;

    fn cal(k: Matrix3<f64>, b: Vector3<f64>) -> SensorCalibration {
        SensorCalibration {
            k,
            b,
            k_sigma: Matrix3::zeros(),
            b_sigma: Vector3::zeros(),
            residual_rms: Vector3::zeros(),
            raw_residual_rms: Vector3::zeros(),
            condition: 1.0,
            observations: 0,
            decomposition: Decomposition {
                scale_ppm: Vector3::zeros(),
                nonorthogonality_mrad: Vector3::zeros(),
                misalignment_mrad: Vector3::zeros(),
            },
        }
    }

    #[test]
    fn compensation_inverts_the_model() {
        let k = Matrix3::new(1.01, 0.02, -0.01, 0.005, 0.99, 0.03, -0.02, 0.01, 1.002);
        let b = Vector3::new(0.1, -0.2, 0.05);
        let c = cal(k, b);
        let truth = Vector3::new(1.0, -9.0, 3.0);
        let back = compensate_accel(&c, &(k * truth + b)).unwrap();
        assert!((back - truth).norm() < 1e-12);
        let singular = cal(Matrix3::zeros(), b);
        let e = compensate_gyro(&singular, &truth).unwrap_err();
        assert!(e.to_string().contains("singular"), "{e}");
        let nan = cal(Matrix3::identity() * f64::NAN, b);
        assert!(compensate_accel(&nan, &truth).is_err());
    }

    #[test]
    fn size_effect_removes_centripetal_and_euler_terms() {
        let w = Vector3::new(0.1, -0.3, 2.0);
        let wd = Vector3::new(0.5, 0.2, -1.0);
        let r = Vector3::new(0.018, -0.006, 0.0016);
        let f0 = Vector3::new(0.0, 0.1, 9.79);
        let f_at_r = f0 + wd.cross(&r) + w.cross(&w.cross(&r));
        assert!((size_effect(&f_at_r, &w, &wd, &r) - f0).norm() < 1e-15);
    }

    #[test]
    fn derivative_uses_real_stamps() {
        let t = [0u64, 5000, 15000];
        let w = [
            Vector3::zeros(),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(3.0, 0.0, 0.0),
        ];
        let d = derivative_per_s(&t, &w);
        // middle: (3 - 0) / 0.015 s
        assert!((d[1].x - 200.0).abs() < 1e-9);
        assert!((d[0].x - 200.0).abs() < 1e-9);
        assert!((d[2].x - 200.0).abs() < 1e-9);
    }
}
