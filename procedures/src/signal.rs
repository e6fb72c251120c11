//! The chips' measurement model and their ground truth, as used by the board
//! simulator, the solver tests and the accuracy benchmark.
//!
//! Per chip and sensor, in board axes after the nominal raw-count scale and
//! the `GEOM?` axis map: `meas = K * true + b + noise`, K a full 3x3 matrix
//! (scale, cross-axis coupling, mounting misalignment) and b a bias. The chip
//! itself reports in its own axes, as int16 counts; [`ChipModel`] produces
//! those counts exactly as the ICM20602 does: white noise at the datasheet
//! densities on 1 kHz samples, each quantised to an int16 count (saturating at
//! the rails), then the mean of five rounded to the nearest count (halves away
//! from zero) for the 200 Hz output.

use crate::board::AxisMap;
use crate::device::{ArrayConfig, ChipRaw};
use crate::earth::STANDARD_GRAVITY_MPS2;
use crate::rng::SimRng;
use nalgebra::{Matrix3, Rotation3, Vector3};

/// One sensor's systematic errors: `meas = K * true + b` (board axes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorTruth {
    /// Dimensionless.
    pub k: Matrix3<f64>,
    /// m/s^2 for the accelerometer, deg/s for the gyro.
    pub b: Vector3<f64>,
}

impl SensorTruth {
    pub const IDEAL: SensorTruth = SensorTruth {
        k: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        b: Vector3::new(0.0, 0.0, 0.0),
    };

    pub fn apply(&self, truth: &Vector3<f64>) -> Vector3<f64> {
        self.k * truth + self.b
    }
}

/// A chip's ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChipTruth {
    pub accel: SensorTruth,
    pub gyro: SensorTruth,
}

/// How far real chips stray from nominal (1 sigma).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spreads {
    /// Scale factor error, fraction (0.003 = 0.3 %).
    pub scale: f64,
    /// Each off-diagonal element of K (cross-axis coupling and mounting), fraction.
    pub cross: f64,
    pub accel_bias_mps2: f64,
    pub gyro_bias_dps: f64,
}

impl Spreads {
    /// ICM20602-class chips soldered on a board.
    pub const ICM20602: Spreads = Spreads {
        scale: 0.003,
        cross: 0.01,
        accel_bias_mps2: 0.15,
        gyro_bias_dps: 1.0,
    };
}

impl ChipTruth {
    pub const IDEAL: ChipTruth = ChipTruth {
        accel: SensorTruth::IDEAL,
        gyro: SensorTruth::IDEAL,
    };

    /// Draw a chip like the real ones.
    pub fn draw(rng: &mut SimRng, spreads: &Spreads) -> Self {
        let mut sensor = |bias: f64| {
            let mut k = Matrix3::identity();
            for r in 0..3 {
                for c in 0..3 {
                    k[(r, c)] += if r == c {
                        spreads.scale * rng.normal()
                    } else {
                        spreads.cross * rng.normal()
                    };
                }
            }
            SensorTruth {
                k,
                b: Vector3::new(rng.normal(), rng.normal(), rng.normal()) * bias,
            }
        };
        let accel = sensor(spreads.accel_bias_mps2);
        let gyro = sensor(spreads.gyro_bias_dps);
        ChipTruth { accel, gyro }
    }
}

/// White-noise densities of the chip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseDensity {
    /// Accelerometer, m/s^2/sqrt(Hz).
    pub accel_mps2_rthz: f64,
    /// Gyro, deg/s/sqrt(Hz).
    pub gyro_dps_rthz: f64,
}

impl NoiseDensity {
    /// ICM20602 datasheet: 100 ug/sqrt(Hz), 0.004 dps/sqrt(Hz).
    pub const ICM20602: NoiseDensity = NoiseDensity {
        accel_mps2_rthz: 100e-6 * STANDARD_GRAVITY_MPS2,
        gyro_dps_rthz: 0.004,
    };
    pub const NONE: NoiseDensity = NoiseDensity {
        accel_mps2_rthz: 0.0,
        gyro_dps_rthz: 0.0,
    };

    /// Effective white-noise standard deviation of one output sample at
    /// `cfg.rate_hz`, including the quantisation of the 1 kHz counts and of the
    /// rounded mean (q^2/12 each, the 1 kHz ones averaged): (accel m/s^2, gyro deg/s).
    pub fn output_sigma(&self, cfg: &ArrayConfig) -> (f64, f64) {
        let per = (1000 / cfg.rate_hz.max(1)).max(1) as f64;
        let qa = STANDARD_GRAVITY_MPS2 / cfg.accel_lsb_per_g;
        let qg = 1.0 / cfg.gyro_lsb_per_dps;
        let quant = |q: f64| {
            let v = q * q / 12.0;
            if per > 1.0 { v / per + v } else { v }
        };
        let fs = cfg.rate_hz as f64;
        (
            (self.accel_mps2_rthz.powi(2) * fs + quant(qa)).sqrt(),
            (self.gyro_dps_rthz.powi(2) * fs + quant(qg)).sqrt(),
        )
    }
}

/// The true inputs at one chip at one 1 kHz instant, board axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChipInput {
    pub f_mps2: Vector3<f64>,
    pub omega_dps: Vector3<f64>,
    pub temp_c: f64,
}

/// A simulated chip: its truth, noise, place on the board and its counts.
#[derive(Debug, Clone)]
pub struct ChipModel {
    pub truth: ChipTruth,
    pub noise: NoiseDensity,
    pub axes: AxisMap,
    /// A dead chip outputs constant zeros and is flagged by the board.
    pub dead: bool,
    /// Extra gain on the gyro (models a chip whose output saturates early).
    pub gyro_gain_fault: f64,
    c_c_b: Rotation3<f64>,
    rng: SimRng,
    acc_sum: [i64; 6],
    temp_sum: f64,
    n: u32,
}

fn to_count(v: f64) -> i16 {
    // Round half away from zero, saturate at the int16 rails.
    let r = v.round();
    r.clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

fn mean_count(sum: i64, n: u32) -> i16 {
    let n = n as i64;
    // Round half away from zero in integer arithmetic.
    let q = if sum >= 0 {
        (2 * sum + n) / (2 * n)
    } else {
        -((-2 * sum + n) / (2 * n))
    };
    q.clamp(i16::MIN as i64, i16::MAX as i64) as i16
}

impl ChipModel {
    pub fn new(truth: ChipTruth, noise: NoiseDensity, axes: AxisMap, seed: u64) -> Self {
        ChipModel {
            truth,
            noise,
            axes,
            dead: false,
            gyro_gain_fault: 1.0,
            c_c_b: Rotation3::from_matrix_unchecked(axes.board_to_chip()),
            rng: SimRng::new(seed),
            acc_sum: [0; 6],
            temp_sum: 0.0,
            n: 0,
        }
    }

    /// Take one 1 kHz sample (quantised to counts) into the averaging window.
    pub fn sample_1khz(&mut self, input: &ChipInput, cfg: &ArrayConfig) {
        let sa = self.noise.accel_mps2_rthz * 1000f64.sqrt();
        let sg = self.noise.gyro_dps_rthz * 1000f64.sqrt();
        let a_b = self.truth.accel.apply(&input.f_mps2);
        let g_b = self.truth.gyro.apply(&input.omega_dps) * self.gyro_gain_fault;
        let a_c = self.c_c_b * a_b;
        let g_c = self.c_c_b * g_b;
        let ka = cfg.accel_lsb_per_g / STANDARD_GRAVITY_MPS2;
        let kg = cfg.gyro_lsb_per_dps;
        for i in 0..3 {
            let a = to_count((a_c[i] + sa * self.rng.normal()) * ka);
            let g = to_count((g_c[i] + sg * self.rng.normal()) * kg);
            self.acc_sum[i] += a as i64;
            self.acc_sum[3 + i] += g as i64;
        }
        self.temp_sum += input.temp_c;
        self.n += 1;
    }

    /// Close the averaging window: the output sample in the chip's axes.
    pub fn output(&mut self, cfg: &ArrayConfig) -> ChipRaw {
        let n = self.n.max(1);
        let raw = if self.dead {
            ChipRaw::default()
        } else {
            let t = self.temp_sum / n as f64;
            ChipRaw {
                accel: [
                    mean_count(self.acc_sum[0], n),
                    mean_count(self.acc_sum[1], n),
                    mean_count(self.acc_sum[2], n),
                ],
                gyro: [
                    mean_count(self.acc_sum[3], n),
                    mean_count(self.acc_sum[4], n),
                    mean_count(self.acc_sum[5], n),
                ],
                temp: to_count((t - cfg.temp_offset_c) * cfg.temp_lsb_per_c),
            }
        };
        self.acc_sum = [0; 6];
        self.temp_sum = 0.0;
        self.n = 0;
        raw
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_of_the_mean_is_half_away_from_zero() {
        assert_eq!(mean_count(5, 2), 3); // 2.5 -> 3
        assert_eq!(mean_count(-5, 2), -3); // -2.5 -> -3
        assert_eq!(mean_count(7, 5), 1); // 1.4 -> 1
        assert_eq!(mean_count(-8, 5), -2); // -1.6 -> -2
        assert_eq!(to_count(1e9), i16::MAX);
        assert_eq!(to_count(-1e9), i16::MIN);
    }

    #[test]
    fn noiseless_ideal_chip_reports_gravity_in_its_own_axes() {
        let cfg = ArrayConfig::DEFAULT;
        let axes: AxisMap = "-Y+X+Z".parse().unwrap();
        let mut chip = ChipModel::new(ChipTruth::IDEAL, NoiseDensity::NONE, axes, 1);
        let input = ChipInput {
            f_mps2: Vector3::new(0.0, STANDARD_GRAVITY_MPS2, 0.0),
            omega_dps: Vector3::new(10.0, 0.0, 0.0),
            temp_c: 30.0,
        };
        for _ in 0..5 {
            chip.sample_1khz(&input, &cfg);
        }
        let raw = chip.output(&cfg);
        // board +y = chip -x (chip x = board -y)
        assert_eq!(raw.accel, [-4096, 0, 0]);
        // board +x = chip +y
        assert_eq!(raw.gyro, [0, 164, 0]);
        let p = cfg.to_physical(&raw);
        assert!((p.temp_c - 30.0).abs() < 0.01);
    }

    #[test]
    fn output_noise_matches_the_density() {
        let cfg = ArrayConfig::DEFAULT;
        let mut chip = ChipModel::new(
            ChipTruth::IDEAL,
            NoiseDensity::ICM20602,
            AxisMap::IDENTITY,
            3,
        );
        let input = ChipInput {
            f_mps2: Vector3::new(0.0, 0.0, 9.8),
            omega_dps: Vector3::zeros(),
            temp_c: 25.0,
        };
        let n = 40_000;
        let mut xs = Vec::with_capacity(n);
        for _ in 0..n {
            for _ in 0..5 {
                chip.sample_1khz(&input, &cfg);
            }
            xs.push(cfg.to_physical(&chip.output(&cfg)).gyro_dps.x);
        }
        let mean = xs.iter().sum::<f64>() / n as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        let (_, expect) = NoiseDensity::ICM20602.output_sigma(&cfg);
        assert!(
            (sd / expect - 1.0).abs() < 0.03,
            "sd {sd} expected {expect}"
        );
    }
}
