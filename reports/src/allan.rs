//! Overlapping Allan deviation and the noise coefficients read off it
//! (IEEE Std 952 / El-Sheimy et al. 2008, the paper's ref. [29]).
//!
//! For a record `y_k` sampled every `dt_s`, with `theta_j = dt * sum_{k<j} y_k`
//! and cluster time `tau = m dt`, the overlapping estimator is
//! `sigma^2(tau) = sum_{j=0}^{N-2m} (theta_{j+2m} - 2 theta_{j+m} + theta_j)^2 / (2 tau^2 (N - 2m + 1))`.
//! Cluster sizes are octave spaced (m = 1, 2, 4, ...) up to N/4, where at
//! least four independent clusters remain.
//!
//! Read off the curve: white noise (angle / velocity random walk) as the
//! level of the -1/2 slope line at tau = 1 s, fitted to the points of the
//! short-tau region that follow that slope; bias instability as the flat
//! minimum divided by sqrt(2 ln 2 / pi) = 0.664.

use crate::fusion_window_series;
use crate::{ReportError, Result};
use nalgebra::Vector3;
use procedures::board::BoardGeometry;
use procedures::dataset::{ChipSeries, StillWindow};
use procedures::fusion::{Compensator, FusedSeries};
use serde::{Deserialize, Serialize};

/// sqrt(2 ln 2 / pi): the flicker floor of the Allan deviation is 0.664 B.
pub const FLICKER_FLOOR_FACTOR: f64 = 0.664;

/// An Allan deviation curve, in the units of the record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AllanCurve {
    /// Cluster times, s.
    pub tau_s: Vec<f64>,
    /// Allan deviation at each tau, units of the record.
    pub adev: Vec<f64>,
}

/// Overlapping Allan deviation of `y` sampled every `dt_s` seconds.
/// `record` names the record in errors.
pub fn overlapping_adev(record: &str, y: &[f64], dt_s: f64) -> Result<AllanCurve> {
    let err = |reason: String| ReportError::Allan {
        record: record.into(),
        reason,
    };
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return Err(err(format!("sample period {dt_s} s is not positive")));
    }
    if y.len() < 16 {
        return Err(err(format!(
            "{} samples is too short (need at least 16)",
            y.len()
        )));
    }
    if let Some(k) = y.iter().position(|v| !v.is_finite()) {
        return Err(err(format!("sample {k} is {}", y[k])));
    }
    let n = y.len();
    // Cumulative sum in f64 after removing the mean: the ADEV is invariant to
    // it and the differences lose less precision.
    let mean = y.iter().sum::<f64>() / n as f64;
    let mut theta = Vec::with_capacity(n + 1);
    let mut acc = 0.0;
    theta.push(0.0);
    for v in y {
        acc += (v - mean) * dt_s;
        theta.push(acc);
    }
    let mut tau_s = Vec::new();
    let mut adev = Vec::new();
    let mut m = 1usize;
    while m <= n / 4 {
        let tau = m as f64 * dt_s;
        let terms = n - 2 * m + 1;
        let s: f64 = (0..terms)
            .map(|j| {
                let d = theta[j + 2 * m] - 2.0 * theta[j + m] + theta[j];
                d * d
            })
            .sum();
        tau_s.push(tau);
        adev.push((s / (2.0 * tau * tau * terms as f64)).sqrt());
        m *= 2;
    }
    Ok(AllanCurve { tau_s, adev })
}

/// Noise coefficients read off one curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoiseCoefficients {
    /// White-noise level: the -1/2 slope line at tau = 1 s, record units
    /// times sqrt(s) (deg/s*sqrt(s) = deg/sqrt(s) for a gyro: ARW; m/s^2*sqrt(s)
    /// = m/s/sqrt(s) for an accelerometer: VRW). Times 60 gives per sqrt(h).
    pub random_walk: f64,
    /// Points used for the -1/2 fit.
    pub random_walk_points: usize,
    /// Bias instability, record units: minimum of the curve / 0.664.
    pub bias_instability: f64,
    /// Where the minimum is, s.
    pub bias_instability_tau_s: f64,
    /// False when the minimum is the curve's last point: the record was too
    /// short to reach the flicker floor and `bias_instability` is an upper
    /// bound.
    pub floor_reached: bool,
}

/// Read the random walk and bias instability off `curve`.
pub fn coefficients(curve: &AllanCurve) -> NoiseCoefficients {
    let n = curve.adev.len();
    let (imin, &min) = curve
        .adev
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .expect("a curve has at least one point");
    let slope = |i: usize| {
        (curve.adev[i + 1] / curve.adev[i]).ln() / (curve.tau_s[i + 1] / curve.tau_s[i]).ln()
    };
    // Points of the white-noise region: before the minimum, on segments of
    // slope near -1/2 (quantisation gives -1, bias drift flattens to 0).
    let mut pts: Vec<usize> = Vec::new();
    for i in 0..imin.min(n.saturating_sub(1)) {
        let s = slope(i);
        if (-0.8..=-0.3).contains(&s) {
            if pts.last() != Some(&i) {
                pts.push(i);
            }
            pts.push(i + 1);
        }
    }
    if pts.is_empty() {
        pts.push(0);
    }
    let log_n = pts
        .iter()
        .map(|&i| curve.adev[i].ln() + 0.5 * curve.tau_s[i].ln())
        .sum::<f64>()
        / pts.len() as f64;
    NoiseCoefficients {
        random_walk: log_n.exp(),
        random_walk_points: pts.len(),
        bias_instability: min / FLICKER_FLOOR_FACTOR,
        bias_instability_tau_s: curve.tau_s[imin],
        floor_reached: imin + 1 < n,
    }
}

/// One sensor's three axes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorNoise {
    /// x, y, z (board axes).
    pub curves: [AllanCurve; 3],
    pub coefficients: [NoiseCoefficients; 3],
}

impl SensorNoise {
    fn of(record: &str, v: &[Vector3<f64>], dt_s: f64) -> Result<Self> {
        let axis = |k: usize| -> Result<AllanCurve> {
            let y: Vec<f64> = v.iter().map(|s| s[k]).collect();
            overlapping_adev(&format!("{record} {}", ['x', 'y', 'z'][k]), &y, dt_s)
        };
        let curves = [axis(0)?, axis(1)?, axis(2)?];
        let coefficients = [
            coefficients(&curves[0]),
            coefficients(&curves[1]),
            coefficients(&curves[2]),
        ];
        Ok(SensorNoise {
            curves,
            coefficients,
        })
    }

    /// Mean random-walk coefficient of the three axes.
    pub fn mean_random_walk(&self) -> f64 {
        self.coefficients.iter().map(|c| c.random_walk).sum::<f64>() / 3.0
    }

    /// True if every axis reached its flicker floor.
    pub fn floor_reached(&self) -> bool {
        self.coefficients.iter().all(|c| c.floor_reached)
    }

    /// Mean bias instability of the three axes.
    pub fn mean_bias_instability(&self) -> f64 {
        self.coefficients
            .iter()
            .map(|c| c.bias_instability)
            .sum::<f64>()
            / 3.0
    }
}

/// Allan analysis of one chip or of the fused array.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChipNoise {
    /// Chip index; `None` for the fused array.
    pub index: Option<usize>,
    /// m/s^2 record: random walk in m/s/sqrt(s) (VRW).
    pub accel: SensorNoise,
    /// deg/s record: random walk in deg/sqrt(s) (ARW).
    pub gyro: SensorNoise,
}

/// The Allan analysis of one static record of a board.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoardAllan {
    /// Name of the still window analysed.
    pub record: String,
    /// Length of the record, s.
    pub record_s: f64,
    pub chips: Vec<ChipNoise>,
    pub fused: ChipNoise,
    /// Mean single-chip random walk / fused random walk (ideal sqrt(n)).
    pub accel_improvement: f64,
    pub gyro_improvement: f64,
    /// Mean single-chip bias instability / fused bias instability.
    pub accel_bi_improvement: f64,
    pub gyro_bi_improvement: f64,
}

/// Samples of the fused series made at a time by [`fused_in_slices`]: 20 s
/// at 200 Hz, whose 16 compensated chips take 2.6 MB.
const FUSE_SLICE: usize = 4096;

/// The fused array over `window`, as [`procedures::fusion::fuse_window`]
/// makes it over the whole window, made `slice` of the chips' stamps at a
/// time so that only one slice's compensated chips are in memory (the whole
/// window's would be as large as its samples again). Each slice is fused
/// with one stamp more on either side, whose outputs are dropped: every
/// sample kept sees the neighbours it has in the whole window, so its
/// central difference, and the series, are the same to the bit.
fn fused_in_slices(
    window: &StillWindow,
    geometry: &BoardGeometry,
    compensators: &[Option<Compensator>],
    slice: usize,
) -> Result<FusedSeries> {
    let used = |i: usize| compensators.get(i).is_some_and(Option::is_some);
    let mut stamps: Vec<u64> = (window.chips.iter().enumerate())
        .filter(|(i, _)| used(*i))
        .flat_map(|(_, s)| s.t_us.iter().copied())
        .collect();
    stamps.sort_unstable();
    stamps.dedup();
    if stamps.is_empty() {
        // Nothing to slice: the whole window's fusion says why.
        return fusion_window_series(&window.chips, geometry, compensators, &window.name);
    }
    let n = stamps.len();
    let mut out = FusedSeries::default();
    for lo in (0..n).step_by(slice.max(1)) {
        let hi = (lo + slice.max(1)).min(n);
        let (a, b) = (lo.saturating_sub(1), (hi + 1).min(n));
        let (t0, t1) = (stamps[a], stamps[b - 1]);
        let part: Vec<ChipSeries> = (window.chips.iter().enumerate())
            .map(|(i, s)| {
                if !used(i) {
                    return ChipSeries::default();
                }
                let k0 = s.t_us.partition_point(|t| *t < t0);
                let k1 = s.t_us.partition_point(|t| *t <= t1);
                let temps = s.temp_c.len();
                ChipSeries {
                    t_us: s.t_us[k0..k1].to_vec(),
                    accel_mps2: s.accel_mps2[k0..k1].to_vec(),
                    gyro_dps: s.gyro_dps[k0..k1].to_vec(),
                    temp_c: s.temp_c[k0.min(temps)..k1.min(temps)].to_vec(),
                    invalid: 0,
                    saturated: 0,
                }
            })
            .collect();
        let f = fusion_window_series(&part, geometry, compensators, &window.name)?;
        let keep = (lo - a)..(lo - a) + (hi - lo);
        out.t_us.extend_from_slice(&f.t_us[keep.clone()]);
        out.accel_mps2
            .extend_from_slice(&f.accel_mps2[keep.clone()]);
        out.gyro_dps.extend_from_slice(&f.gyro_dps[keep.clone()]);
        out.chips_used.extend_from_slice(&f.chips_used[keep]);
    }
    Ok(out)
}

/// The shortest static record worth an Allan analysis in the report, s: at
/// 200 Hz it gives taus up to 15 s, enough for the -1/2 slope and a first
/// look at the floor.
pub const ALLAN_MIN_RECORD_S: f64 = 60.0;

/// Allan analysis of a still window: every chip with a compensator
/// (compensated, board axes) and the fused array. Samples are taken in order;
/// a chip's missing samples shorten its record without a gap marker, which
/// the estimator tolerates for rare drops.
pub fn board_allan(
    window: &StillWindow,
    geometry: &BoardGeometry,
    compensators: &[Option<Compensator>],
    dt_s: f64,
) -> Result<BoardAllan> {
    let mut chips = Vec::new();
    for (i, c) in compensators.iter().enumerate() {
        let (Some(c), Some(s)) = (c, window.chips.get(i)) else {
            continue;
        };
        if s.len() < 16 {
            continue;
        }
        let s = c.series(s);
        chips.push(ChipNoise {
            index: Some(i),
            accel: SensorNoise::of(
                &format!("{} chip {i} accel", window.name),
                &s.accel_mps2,
                dt_s,
            )?,
            gyro: SensorNoise::of(&format!("{} chip {i} gyro", window.name), &s.gyro_dps, dt_s)?,
        });
    }
    if chips.is_empty() {
        return Err(ReportError::Allan {
            record: window.name.clone(),
            reason: "no calibrated chip has samples in it".into(),
        });
    }
    let fused = fused_in_slices(window, geometry, compensators, FUSE_SLICE)?;
    let fused = ChipNoise {
        index: None,
        accel: SensorNoise::of(
            &format!("{} array accel", window.name),
            &fused.accel_mps2,
            dt_s,
        )?,
        gyro: SensorNoise::of(
            &format!("{} array gyro", window.name),
            &fused.gyro_dps,
            dt_s,
        )?,
    };
    let mean =
        |f: &dyn Fn(&ChipNoise) -> f64| chips.iter().map(f).sum::<f64>() / chips.len() as f64;
    Ok(BoardAllan {
        record: window.name.clone(),
        record_s: (window.t1_us.saturating_sub(window.t0_us)) as f64 * 1e-6,
        accel_improvement: mean(&|c| c.accel.mean_random_walk()) / fused.accel.mean_random_walk(),
        gyro_improvement: mean(&|c| c.gyro.mean_random_walk()) / fused.gyro.mean_random_walk(),
        accel_bi_improvement: mean(&|c| c.accel.mean_bias_instability())
            / fused.accel.mean_bias_instability(),
        gyro_bi_improvement: mean(&|c| c.gyro.mean_bias_instability())
            / fused.gyro.mean_bias_instability(),
        chips,
        fused,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3};
    use procedures::sensor::SensorModel;

    fn compensator(i: usize) -> Compensator {
        let x = i as f64 * 1e-3;
        let ka = Matrix3::new(1.0 + x, 2e-3, -1e-3, 5e-4, 0.99, 3e-3, -2e-3, 1e-3, 1.002);
        let kg = Matrix3::new(1.001, -x, 0.0, 1e-3, 1.0 - x, 2e-3, 0.0, -1e-3, 0.998);
        let (ba, bg) = (Vector3::new(0.1, -0.2, x), Vector3::new(0.3, x, -0.1));
        Compensator {
            accel_model: SensorModel::linear(ka, ba),
            gyro_model: SensorModel::linear(kg, bg),
            index: i,
            accel_k_inv: ka.try_inverse().unwrap(),
            accel_b_mps2: ba,
            gyro_k_inv: kg.try_inverse().unwrap(),
            gyro_b_dps: bg,
        }
    }

    /// Fused a few samples at a time, the series is the whole window's to
    /// the bit: chips with gaps of their own, a chip without a compensator.
    #[test]
    fn fusing_in_slices_is_fusing_the_whole_window() {
        let geometry = BoardGeometry::reference16();
        let mut rng = procedures::rng::SimRng::new(11);
        let chips: Vec<ChipSeries> = (0..4)
            .map(|i| {
                let lost = |k: usize| (i == 1 && k % 9 == 4) || (i == 2 && (40..47).contains(&k));
                let ks: Vec<usize> = (0..500).filter(|&k| !lost(k)).collect();
                let mut v = |s: f64| Vector3::new(rng.normal(), rng.normal(), rng.normal()) * s;
                ChipSeries {
                    t_us: ks.iter().map(|&k| 5000 * (k as u64 + 1)).collect(),
                    accel_mps2: ks.iter().map(|_| Vector3::z() * 9.8 + v(0.01)).collect(),
                    gyro_dps: ks.iter().map(|_| v(0.5)).collect(),
                    temp_c: ks.iter().map(|&k| 30.0 + k as f64 * 1e-3).collect(),
                    invalid: 0,
                    saturated: 0,
                }
            })
            .collect();
        let window = StillWindow {
            step: 0,
            name: "still".into(),
            purpose: procedures::timeline::Purpose::Accel,
            angles_deg: [0.0; 3],
            c_n_b: Rotation3::identity(),
            f_centre_b_mps2: Vector3::z() * 9.8,
            omega_b_dps: Vector3::zeros(),
            f_chip_b_mps2: vec![Vector3::z() * 9.8; 4],
            t0_us: 0,
            t1_us: 2_500_000,
            chips,
            lost_frames: 0,
        };
        let comps = vec![
            Some(compensator(0)),
            Some(compensator(1)),
            Some(compensator(2)),
            None,
        ];
        let whole = procedures::fusion::fuse_window(&window.chips, &geometry, &comps).unwrap();
        assert_eq!(whole.len(), 500);
        for slice in [1, 2, 7, 64, 499, 500, 4096] {
            let sliced = fused_in_slices(&window, &geometry, &comps, slice).unwrap();
            assert_eq!(sliced, whole, "slices of {slice}");
        }
    }
}
