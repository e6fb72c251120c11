//! The verification drive and the board verdict.
//!
//! The fresh calibration is applied to the verification plan's data
//! (`Purpose::Verify` windows: poses and rates the solve never saw) and
//! compared with the truth the table's kinematics give:
//!
//! - at each still pose, per chip: accelerometer magnitude error
//!   `|f_hat| - |f_true|` (mg) and direction error `angle(f_hat, f_true)`
//!   (mrad) of the window mean, the accelerometer bias re-estimated as
//!   `f_hat - f_true` (mg) and the gyro bias re-estimated as
//!   `mean(w_hat) - w_earth_b` (deg/h in the report, deg/s for the limit);
//! - for each rotation, per chip: the angle error `|integral(w_hat) - theta_true|`
//!   (mrad; the integral is the sum of the received samples times the sample
//!   period, against the true angle over exactly those samples' periods,
//!   [`RotationWindow::received_truth`]: a lost frame or invalid sample is
//!   left out of both, never filled in; a series missing more than
//!   [`GapLimits::default`] allows fails the check as uncheckable) and
//!   the rate error in the constant-rate part, `(mean(w_hat) . u - |w|) / |w|`
//!   (ppm of the rate);
//! - the same metrics for the fused array (size-effect compensated, averaged:
//!   [`procedures::fusion::fuse_window`]) against the board centre's truth;
//! - the array noise check: white-noise level (standard deviation of first
//!   differences / sqrt 2, insensitive to slow drift) of the fused output
//!   against the mean of the single chips', as a ratio per sensor (ideal
//!   sqrt(n), 4 for 16 chips).
//!
//! [`VerifyLimits`] holds the pass/fail limits; [`Verdict`] names every
//! failed limit with the chip, the value and where it happened.
//!
//! Every window is checked on its own and only its checks are kept
//! ([`VerifyStream`], in `verify/stream.rs`): the station's finish feeds it
//! the windows one step at a time as it reads the captures, and
//! [`verify_board`] a whole dataset at once; both judge the same.
//!
//! Must not: keep a window's samples past its checks, or read a device.

mod stream;

pub use stream::VerifyStream;

use crate::MG_MPS2;
use nalgebra::Vector3;
use procedures::dataset::{BoardDataset, GapLimits, RotationWindow};
use procedures::fusion::Compensator;
use procedures::solve::ChipCalibration;
use procedures::timeline::Purpose;
use serde::{Deserialize, Serialize};
use std::fmt::Display;

/// Pass/fail limits of the verification (station configuration
/// `[limits]`). The defaults are about five times what a correct
/// calibration of an ICM20602-class chip reaches on the default verification
/// drive, and well inside what a wrong one (a swapped axis, a wrong scale,
/// a stale bias) produces:
///
/// - `accel_magnitude_mg = 2`: the chips' noise over a 30 s dwell is 0.03 mg
///   and the six-position solution leaves about 0.3 mg; 2 mg is the 0.02 %
///   scale class the array is sold for;
/// - `accel_direction_mrad = 2`: mounting is solved to ~0.2 mrad; a 2 mrad
///   tilt error is 2 mg of gravity leaking across;
/// - `gyro_angle_mrad = 2.5`: the chip's angle random walk (0.24 deg/sqrt(h))
///   alone gives 0.33 mrad (1 sigma) over a 22 s verification window, the
///   calibration's own uncertainty (~15 ppm of 12.6 rad) another 0.2 mrad;
///   2.5 mrad is about 6 sigma of both, so 16 chips x several rotations do not
///   fail on noise, while a scale error of 0.1 % on a 720 deg turn (12.6 mrad)
///   or a 1 % cross-axis term fails at once;
/// - `gyro_rate_ppm = 2000`: the rate over the constant-rate part averages
///   noise for a few seconds only: 0.2 % catches wrong scales and misaligned
///   axes without failing on noise;
/// - `gyro_bias_dps = 0.05`: the chip's turn-on bias repeatability is 1 deg/s;
///   0.05 deg/s (180 deg/h) catches a calibration that lost its bias;
/// - `array_noise_ratio_16 = 3.3`: for 16 chips the ideal is 4 and a real
///   board reaches about 3.5 (the paper measured 3.7 on the Allan
///   coefficients); below 3.3 chips share noise (power supply, a bad fuse).
///   With n usable chips the limit is scaled by sqrt(n)/4.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VerifyLimits {
    /// Largest |accelerometer magnitude error| at any pose, mg.
    pub accel_magnitude_mg: f64,
    /// Largest accelerometer direction error at any pose, mrad.
    pub accel_direction_mrad: f64,
    /// Largest rotation angle error, mrad.
    pub gyro_angle_mrad: f64,
    /// Largest |rate error| in a constant-rate part, ppm of the rate.
    pub gyro_rate_ppm: f64,
    /// Largest residual gyro bias (norm) at any pose, deg/s.
    pub gyro_bias_dps: f64,
    /// Smallest white-noise ratio mean-single / fused for a 16-chip board.
    pub array_noise_ratio_16: f64,
}

impl Default for VerifyLimits {
    fn default() -> Self {
        VerifyLimits {
            accel_magnitude_mg: 2.0,
            accel_direction_mrad: 2.0,
            gyro_angle_mrad: 2.5,
            gyro_rate_ppm: 2000.0,
            gyro_bias_dps: 0.05,
            array_noise_ratio_16: 3.3,
        }
    }
}

impl VerifyLimits {
    /// The noise-ratio limit for `chips` usable chips: scaled by sqrt(n)/4.
    pub fn array_noise_ratio_for(&self, chips: usize) -> f64 {
        self.array_noise_ratio_16 * (chips as f64).sqrt() / 4.0
    }

    /// Every limit finite and positive; names the bad field.
    pub fn validate(&self) -> Result<(), String> {
        let fields = [
            ("accel_magnitude_mg", self.accel_magnitude_mg),
            ("accel_direction_mrad", self.accel_direction_mrad),
            ("gyro_angle_mrad", self.gyro_angle_mrad),
            ("gyro_rate_ppm", self.gyro_rate_ppm),
            ("gyro_bias_dps", self.gyro_bias_dps),
            ("array_noise_ratio_16", self.array_noise_ratio_16),
        ];
        for (name, v) in fields {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("limits.{name} = {v} must be a positive number"));
            }
        }
        Ok(())
    }
}

/// Pass or fail, with every failed limit named.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Verdict {
    pub pass: bool,
    /// One line per failed limit: who, what, the value, the limit, where.
    pub failures: Vec<String>,
}

impl Verdict {
    fn from_failures(failures: Vec<String>) -> Self {
        Verdict {
            pass: failures.is_empty(),
            failures,
        }
    }
}

/// Metrics at one still verification pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseCheck {
    pub name: String,
    /// Samples averaged.
    pub samples: usize,
    /// |f_hat| - |f_true|, mg.
    pub accel_magnitude_error_mg: f64,
    /// Angle between f_hat and f_true, mrad.
    pub accel_direction_error_mrad: f64,
    /// f_hat - f_true, board axes, mg.
    pub accel_bias_residual_mg: [f64; 3],
    /// mean(w_hat) - w_earth_b, board axes, deg/h.
    pub gyro_bias_residual_dph: [f64; 3],
}

/// Metrics of one verification rotation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RotationCheck {
    pub name: String,
    /// "+Z" etc.
    pub axis: String,
    /// Commanded board rotation, deg.
    pub angle_deg: f64,
    pub samples: usize,
    /// integral(w_hat) - theta_true, board axes, mrad.
    pub angle_error_vec_mrad: [f64; 3],
    /// Norm of `angle_error_vec_mrad`, mrad.
    pub angle_error_mrad: f64,
    /// Rate error in the constant-rate part, ppm of the rate (signed); `None`
    /// if the rotation had no constant-rate part with samples.
    pub rate_error_ppm: Option<f64>,
}

/// The worst value of each metric over the drive (absolute values).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Worst {
    /// mg.
    pub accel_magnitude_mg: f64,
    /// mrad.
    pub accel_direction_mrad: f64,
    /// Residual gyro bias norm, deg/s.
    pub gyro_bias_dps: f64,
    /// mrad.
    pub gyro_angle_mrad: f64,
    /// ppm.
    pub gyro_rate_ppm: f64,
}

/// One chip's (or the array's) verification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChipVerification {
    /// Chip index; `None` for the fused array.
    pub index: Option<usize>,
    /// Why the chip has no calibration to verify (dead chip, failed solve).
    pub calibration_error: Option<String>,
    pub poses: Vec<PoseCheck>,
    pub rotations: Vec<RotationCheck>,
    pub worst: Worst,
    pub verdict: Verdict,
}

impl ChipVerification {
    /// "chip 3" or "array".
    pub fn label(&self) -> String {
        match self.index {
            Some(i) => format!("chip {i}"),
            None => "array".into(),
        }
    }
}

/// The array noise check on the still verification poses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArrayNoise {
    /// Chips averaged.
    pub chips: usize,
    /// Mean single-chip white noise per sample, m/s^2 and deg/s.
    pub single_accel_mps2: f64,
    pub single_gyro_dps: f64,
    /// The fused output's, m/s^2 and deg/s.
    pub fused_accel_mps2: f64,
    pub fused_gyro_dps: f64,
    /// single / fused.
    pub accel_ratio: f64,
    pub gyro_ratio: f64,
    /// The limit for this many chips.
    pub required_ratio: f64,
    /// sqrt(chips).
    pub ideal_ratio: f64,
}

/// The whole board's verification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoardVerification {
    pub limits: VerifyLimits,
    /// Indexed by chip index.
    pub chips: Vec<ChipVerification>,
    /// The fused array; `None` if no chip could be fused.
    pub array: Option<ChipVerification>,
    pub noise: Option<ArrayNoise>,
    /// Board verdict: every chip's failures, the array's, and the noise check.
    pub verdict: Verdict,
}

impl BoardVerification {
    /// A calibration that has been solved but not yet verified: it fails,
    /// saying why, until the verification drive has judged it.
    pub fn pending(limits: &VerifyLimits, why: &str) -> Self {
        BoardVerification {
            limits: *limits,
            chips: Vec::new(),
            array: None,
            noise: None,
            verdict: Verdict::from_failures(vec![format!("board: not verified yet ({why})")]),
        }
    }
}

fn mean(v: &[Vector3<f64>]) -> Vector3<f64> {
    v.iter().sum::<Vector3<f64>>() / v.len().max(1) as f64
}

fn arr(v: Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn pose_check(
    name: &str,
    accel: &[Vector3<f64>],
    gyro: &[Vector3<f64>],
    f_true: &Vector3<f64>,
    w_true_dps: &Vector3<f64>,
) -> PoseCheck {
    let f = mean(accel);
    let w = mean(gyro);
    PoseCheck {
        name: name.into(),
        samples: accel.len(),
        accel_magnitude_error_mg: (f.norm() - f_true.norm()) / MG_MPS2,
        // atan2(|a x b|, a . b) keeps its precision at small angles, unlike acos.
        accel_direction_error_mrad: f.cross(f_true).norm().atan2(f.dot(f_true)) * 1e3,
        accel_bias_residual_mg: arr((f - f_true) / MG_MPS2),
        gyro_bias_residual_dph: arr((w - w_true_dps) * 3600.0),
    }
}

fn rotation_check(
    w: &RotationWindow,
    t_us: &[u64],
    gyro: &[Vector3<f64>],
) -> Result<RotationCheck, String> {
    // Each sample is the mean rate over the output period ending at its
    // stamp: the received samples' integral is their sum times the period,
    // and the truth is taken over the same periods.
    let truth = w.received_truth(t_us).map_err(|e| e.to_string())?;
    GapLimits::default().check(&truth)?;
    let theta = gyro.iter().sum::<Vector3<f64>>() * w.dt_s;
    let err = (theta - truth.theta_true_deg).map(f64::to_radians) * 1e3;
    let rate_error_ppm = w.constant_rate.and_then(|(c0, c1, rate)| {
        let inside: Vec<Vector3<f64>> = t_us
            .iter()
            .zip(gyro)
            .filter(|(t, _)| **t > c0 && **t <= c1)
            .map(|(_, g)| *g)
            .collect();
        (!inside.is_empty() && rate.norm() > 0.0).then(|| {
            let u = rate.normalize();
            (mean(&inside).dot(&u) - rate.norm()) / rate.norm() * 1e6
        })
    });
    Ok(RotationCheck {
        name: w.name.clone(),
        axis: w.board_axis.to_string(),
        angle_deg: w.board_angle_deg,
        samples: t_us.len(),
        angle_error_vec_mrad: arr(err),
        angle_error_mrad: err.norm(),
        rate_error_ppm,
    })
}

fn worst_of(poses: &[PoseCheck], rotations: &[RotationCheck]) -> Worst {
    let mut w = Worst::default();
    for p in poses {
        w.accel_magnitude_mg = w.accel_magnitude_mg.max(p.accel_magnitude_error_mg.abs());
        w.accel_direction_mrad = w.accel_direction_mrad.max(p.accel_direction_error_mrad);
        w.gyro_bias_dps = w
            .gyro_bias_dps
            .max(Vector3::from(p.gyro_bias_residual_dph).norm() / 3600.0);
    }
    for r in rotations {
        w.gyro_angle_mrad = w.gyro_angle_mrad.max(r.angle_error_mrad);
        if let Some(e) = r.rate_error_ppm {
            w.gyro_rate_ppm = w.gyro_rate_ppm.max(e.abs());
        }
    }
    w
}

/// Check a chip's (or the array's) metrics against the limits; one failure
/// line per limit, at its worst pose or rotation.
fn judge(
    who: &str,
    poses: &[PoseCheck],
    rotations: &[RotationCheck],
    l: &VerifyLimits,
) -> Vec<String> {
    let mut out = Vec::new();
    let mut pose_limit = |value: &dyn Fn(&PoseCheck) -> f64, what: &str, unit: &str, limit: f64| {
        if let Some(p) = poses
            .iter()
            .filter(|p| value(p) > limit || !value(p).is_finite())
            .max_by(|a, b| value(a).total_cmp(&value(b)))
        {
            out.push(format!(
                "{who}: {what} {:.3} {unit} at '{}' exceeds the limit of {limit} {unit}",
                value(p),
                p.name
            ));
        }
    };
    pose_limit(
        &|p| p.accel_magnitude_error_mg.abs(),
        "accelerometer magnitude error",
        "mg",
        l.accel_magnitude_mg,
    );
    pose_limit(
        &|p| p.accel_direction_error_mrad,
        "accelerometer direction error",
        "mrad",
        l.accel_direction_mrad,
    );
    pose_limit(
        &|p| Vector3::from(p.gyro_bias_residual_dph).norm() / 3600.0,
        "residual gyro bias",
        "deg/s",
        l.gyro_bias_dps,
    );
    let mut rot_limit =
        |value: &dyn Fn(&RotationCheck) -> f64, what: &str, unit: &str, limit: f64| {
            if let Some(r) = rotations
                .iter()
                .filter(|r| value(r) > limit || value(r).is_nan())
                .max_by(|a, b| value(a).total_cmp(&value(b)))
            {
                out.push(format!(
                    "{who}: {what} {:.3} {unit} on '{}' exceeds the limit of {limit} {unit}",
                    value(r),
                    r.name
                ));
            }
        };
    rot_limit(
        &|r| r.angle_error_mrad,
        "gyro angle error",
        "mrad",
        l.gyro_angle_mrad,
    );
    rot_limit(
        &|r| r.rate_error_ppm.map_or(0.0, f64::abs),
        "gyro rate error",
        "ppm",
        l.gyro_rate_ppm,
    );
    out
}

/// White noise per sample: sd of first differences / sqrt 2 (a constant or
/// slowly drifting signal drops out), mean of the three axes.
pub fn white_noise_per_sample(v: &[Vector3<f64>]) -> Option<f64> {
    if v.len() < 3 {
        return None;
    }
    let d: Vec<Vector3<f64>> = v.windows(2).map(|w| w[1] - w[0]).collect();
    let m = mean(&d);
    let var = d
        .iter()
        .map(|x| (x - m).component_mul(&(x - m)))
        .sum::<Vector3<f64>>()
        / (d.len() - 1) as f64;
    Some(var.map(|x| (x / 2.0).sqrt()).sum() / 3.0)
}

/// Verify a board: apply each chip's calibration (or its error) to the
/// `Purpose::Verify` windows of `ds`, fuse the calibrated chips, check the
/// array noise, and judge against `limits`. `cals` is indexed by chip index;
/// an `Err` (a dead chip, a failed solve) fails that chip with its reason
/// while the others are judged on their own. Chips of the board missing from
/// `cals` fail as "no calibration".
pub fn verify_board<E: Display>(
    ds: &BoardDataset,
    cals: &[Result<ChipCalibration, E>],
    limits: &VerifyLimits,
) -> BoardVerification {
    let mut stream = VerifyStream::of_calibrations(&ds.geometry, cals, limits);
    stream.add(0, ds);
    stream.finish()
}

/// [`verify_board`] over each chip's compensator (or why it has none): the
/// whole dataset's windows through one [`VerifyStream`].
fn verify_compensated(
    ds: &BoardDataset,
    cals: Vec<Result<Compensator, String>>,
    limits: &VerifyLimits,
) -> BoardVerification {
    let mut stream = VerifyStream::new(&ds.geometry, cals, limits);
    stream.add(0, ds);
    stream.finish()
}

// ---------------------------------------------------------------- thermal

use procedures::thermal::{ChipThermal, Clamp};

/// How one chip's thermal model was applied to the verification drive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ThermalApplied {
    pub index: usize,
    /// The chip's mean temperature over the verification windows, degC
    /// (`None`: the data carry none; the model's reference was used).
    pub verify_temp_c: Option<f64>,
    /// The temperature the model was evaluated at (the mean clamped to the
    /// valid range), degC.
    pub model_temp_c: f64,
    /// The model's valid range, degC.
    pub valid_c: (f64, f64),
    /// Set when the verification mean was outside the valid range.
    pub clamped: Option<ClampSide>,
    /// Verification samples outside the valid range (compensated at the
    /// edge's model, to first order), of all the chip's verification samples.
    pub samples_outside: usize,
    pub samples: usize,
}

/// Which edge of the valid range a temperature was clamped to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClampSide {
    Below,
    Above,
}

impl From<Clamp> for ClampSide {
    fn from(c: Clamp) -> Self {
        match c {
            Clamp::Below => ClampSide::Below,
            Clamp::Above => ClampSide::Above,
        }
    }
}

/// A board's verification with its thermal calibration applied.
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalVerification {
    pub board: BoardVerification,
    /// One per chip with a thermal model, in index order.
    pub applied: Vec<ThermalApplied>,
}

impl ThermalVerification {
    /// What the clamping flags say, one line per flagged chip.
    pub fn flags(&self) -> Vec<String> {
        self.applied
            .iter()
            .filter(|a| a.clamped.is_some() || a.samples_outside > 0)
            .map(|a| {
                format!(
                    "chip {}: {} of {} verification samples outside the thermal model's valid range {:.1}..{:.1} degC{}",
                    a.index,
                    a.samples_outside,
                    a.samples,
                    a.valid_c.0,
                    a.valid_c.1,
                    match a.clamped {
                        Some(_) => format!(
                            " (mean {:.1} degC clamped to {:.1} degC)",
                            a.verify_temp_c.unwrap_or(f64::NAN),
                            a.model_temp_c
                        ),
                        None => String::new(),
                    }
                )
            })
            .collect()
    }
}

/// Verify a board with its thermal calibration: each chip's models at its
/// mean temperature over the verification windows
/// ([`ChipThermal::models_at`]: clamped to the valid range and flagged),
/// applied to every sample at the sample's own temperature (the models'
/// first-order terms there are the polynomials' slopes, zero when clamped),
/// then judged as [`verify_board`] judges. `thermals` is indexed by chip
/// index; an `Err` fails that chip with its reason.
pub fn verify_board_thermal<E: Display>(
    ds: &BoardDataset,
    thermals: &[Result<ChipThermal, E>],
    limits: &VerifyLimits,
) -> ThermalVerification {
    let mut applied = Vec::new();
    let comps: Vec<Result<Compensator, String>> = thermals
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let t = t.as_ref().map_err(|e| format!("calibration failed: {e}"))?;
            let (mut n, mut sum, mut outside) = (0usize, 0.0, 0usize);
            let windows = ds
                .still_for(Purpose::Verify)
                .map(|w| &w.chips)
                .chain(ds.rotations_for(Purpose::Verify).map(|w| &w.chips));
            let mut samples = 0usize;
            for chips in windows {
                let Some(s) = chips.get(i) else { continue };
                samples += s.len();
                for x in s.temp_c.iter().filter(|x| x.is_finite()) {
                    n += 1;
                    sum += x;
                    if *x < t.valid_c.0 || *x > t.valid_c.1 {
                        outside += 1;
                    }
                }
            }
            let verify_temp_c = (n > 0).then(|| sum / n as f64);
            let m = t.models_at(verify_temp_c.unwrap_or(t.ref_c));
            applied.push(ThermalApplied {
                index: i,
                verify_temp_c,
                model_temp_c: m.temp_c,
                valid_c: t.valid_c,
                clamped: m.clamped.map(ClampSide::from),
                samples_outside: outside,
                samples,
            });
            let inv = |k: &nalgebra::Matrix3<f64>, what: &str| {
                k.try_inverse()
                    .filter(|x| x.iter().all(|v| v.is_finite()))
                    .ok_or_else(|| {
                        format!(
                            "calibration unusable: the thermal model's {what} K at {:.1} degC is singular",
                            m.temp_c
                        )
                    })
            };
            Ok(Compensator {
                accel_model: m.accel,
                gyro_model: m.gyro,
                index: i,
                accel_k_inv: inv(&m.accel.k, "accelerometer")?,
                accel_b_mps2: m.accel.b,
                gyro_k_inv: inv(&m.gyro.k, "gyro")?,
                gyro_b_dps: m.gyro.b,
            })
        })
        .collect();
    ThermalVerification {
        board: verify_compensated(ds, comps, limits),
        applied,
    }
}
