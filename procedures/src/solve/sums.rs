//! One chip's samples of each window reduced to counts, sums and scatter
//! as they arrive (see the module docs of [`super`]).

use super::*;
use nalgebra::Vector3;

use crate::dataset::{BoardDataset, ChipSeries, ReceivedTruth, RotationWindow, TruthError};
use crate::earth::STANDARD_GRAVITY_MPS2;
use crate::sensor::Sensor;
use crate::timeline::Purpose;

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
    pub(crate) fn push(&mut self, first_sample: bool, x: &Vector3<f64>, rail: f64) {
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

    pub(crate) fn sensor(&self, sensor: Sensor) -> &AxisSums {
        match sensor {
            Sensor::Accel => &self.accel,
            Sensor::Gyro => &self.gyro,
        }
    }

    /// Mean temperature less `t_ref` (0 without temperature), degC.
    pub(crate) fn mean_temp(&self, t_ref: f64) -> f64 {
        if self.temp_n == 0 {
            0.0
        } else {
            self.temp_sum_c / self.temp_n as f64 - t_ref
        }
    }

    /// The span, board s: from the start of the first averaging period to
    /// the last sample.
    pub(crate) fn span_s(&self, dt_s: f64) -> (f64, f64) {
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
    pub(crate) fn received(&self, w: &RotationWindow) -> Result<ReceivedTruth, TruthError> {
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

    pub(crate) fn check(&self, ds: &BoardDataset) -> Result<(), SolveError> {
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

pub(crate) fn check_window(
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
