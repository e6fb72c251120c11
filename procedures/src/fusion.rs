//! Compensation, size effect and averaging of the array (paper section III.C).
//!
//! Each chip's samples (board axes, physical units) are first corrected for
//! its calibration: the inverse of its [`crate::sensor::SensorModel`] at
//! each sample's temperature (`true = K^-1 (meas - b)` for the linear
//! model; the gyro's g-sensitivity against the chip's own compensated
//! specific force) ([`Compensator`]); the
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
use crate::sensor::SensorModel;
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

/// A chip's calibration prepared for compensation: K (at the reference
/// temperature) inverted once, and the whole models for compensation at a
/// sample's temperature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compensator {
    /// The accelerometer's and gyro's models.
    pub accel_model: SensorModel,
    pub gyro_model: SensorModel,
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
            // `k` and `b` are authoritative (the model's copies follow them).
            accel_model: SensorModel {
                k: cal.accel.k,
                b: cal.accel.b,
                ..cal.accel.model
            },
            gyro_model: SensorModel {
                k: cal.gyro.k,
                b: cal.gyro.b,
                ..cal.gyro.model
            },
            index: cal.index,
            accel_k_inv: invert(&cal.accel, cal.index, crate::solve::Sensor::Accel)?,
            accel_b_mps2: cal.accel.b,
            gyro_k_inv: invert(&cal.gyro, cal.index, crate::solve::Sensor::Gyro)?,
            gyro_b_dps: cal.gyro.b,
        })
    }

    /// True specific force at the chip, board axes, m/s^2, with the linear
    /// part at the reference temperature.
    pub fn accel(&self, meas_mps2: &Vector3<f64>) -> Vector3<f64> {
        self.accel_k_inv * (meas_mps2 - self.accel_b_mps2)
    }

    /// True angular rate, board axes, deg/s, with the linear part at the
    /// reference temperature.
    pub fn gyro(&self, meas_dps: &Vector3<f64>) -> Vector3<f64> {
        self.gyro_k_inv * (meas_dps - self.gyro_b_dps)
    }

    /// True specific force with the whole model at `temp_c` (degC; `None`:
    /// the reference temperature).
    pub fn accel_at(&self, meas_mps2: &Vector3<f64>, temp_c: Option<f64>) -> Vector3<f64> {
        let t = temp_c.unwrap_or(self.accel_model.t_ref_c);
        self.accel_model
            .compensate(meas_mps2, &Vector3::zeros(), t)
            .unwrap_or_else(|| self.accel(meas_mps2))
    }

    /// True angular rate with the whole model at `temp_c`, its
    /// g-sensitivity against `f_mps2` (the chip's compensated specific force).
    pub fn gyro_at(
        &self,
        meas_dps: &Vector3<f64>,
        f_mps2: &Vector3<f64>,
        temp_c: Option<f64>,
    ) -> Vector3<f64> {
        let t = temp_c.unwrap_or(self.gyro_model.t_ref_c);
        self.gyro_model
            .compensate(meas_dps, f_mps2, t)
            .unwrap_or_else(|| self.gyro(meas_dps))
    }

    /// Sample `k` of `s` compensated with the whole model at its temperature:
    /// (specific force m/s^2, rate deg/s).
    pub fn sample(&self, s: &ChipSeries, k: usize) -> (Vector3<f64>, Vector3<f64>) {
        let temp = s.temp_c.get(k).copied().filter(|t| t.is_finite());
        let a = self.accel_at(&s.accel_mps2[k], temp);
        let g = self.gyro_at(&s.gyro_dps[k], &a, temp);
        (a, g)
    }

    /// The whole series compensated with the whole model at each sample's
    /// temperature (time stamps and counts kept).
    pub fn series(&self, s: &ChipSeries) -> ChipSeries {
        let (accel_mps2, gyro_dps) = (0..s.len()).map(|k| self.sample(s, k)).unzip();
        ChipSeries {
            t_us: s.t_us.clone(),
            accel_mps2,
            gyro_dps,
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
    // Each chip compensated once, with its whole model at each sample's
    // temperature.
    let compensated: Vec<ChipSeries> = used.iter().map(|(_, c, s)| c.series(s)).collect();
    for s in &compensated {
        for (t, g) in s.t_us.iter().zip(&s.gyro_dps) {
            let k = slot(*t);
            gyro_sum[k] += g;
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
    for ((i, _, _), s) in used.iter().zip(&compensated) {
        let r = geometry.chips[*i].pos_m;
        for (t, a) in s.t_us.iter().zip(&s.accel_mps2) {
            let k = slot(*t);
            accel_sum[k] += size_effect(a, &omega_radps[k], &omega_dot[k], &r);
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
            model: SensorModel::linear(k, b),
            sigma: SensorModel::linear(Matrix3::zeros(), Vector3::zeros()),
            bias_tc: crate::solve::Estimate::LINEAR,
            scale_tc: crate::solve::Estimate::LINEAR,
            g: crate::solve::Estimate::LINEAR,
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
