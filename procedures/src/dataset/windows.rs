//! The windows a board's data are cut into, and the dataset of a board.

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
    /// True integral of the board's inertial angular rate over the whole
    /// window, board frame, deg: the table's rotation plus the Earth's exact
    /// contribution along the attitude history. A series that misses samples
    /// saw less: see [`RotationWindow::received_truth`].
    pub theta_true_deg: Vector3<f64>,
    /// The Earth's part of `theta_true_deg`, deg.
    pub theta_earth_deg: Vector3<f64>,
    /// Window bounds, board time, us; the integral runs over the samples
    /// whose averaging windows tile [t0, t1].
    pub t0_us: u64,
    pub t1_us: u64,
    /// Output sample period, s (true time: the board's period on the
    /// controller's clock, so the board crystal's error does not bias the
    /// gyro scale).
    pub dt_s: f64,
    /// The constant-rate part of the rotation (board time, us), if it has one,
    /// with the true rate there (board frame, deg/s, Earth included).
    pub constant_rate: Option<(u64, u64, Vector3<f64>)>,
    pub chips: Vec<ChipSeries>,
    /// Frames missing (seq gaps) inside the window: a gap in every chip's
    /// series.
    pub lost_frames: u64,
    /// The true motion of every output period of [t0, t1], received or not,
    /// in time order: what [`RotationWindow::received_truth`] takes away for
    /// each sample a series misses. Empty when the window only carries its
    /// whole-window truth (an imported recording without gaps).
    pub sample_truth: Vec<SampleTruth>,
    /// Per chip, the true specific force at the chip integrated over the
    /// window, board frame, m/s (what the gyro's g-sensitivity sees over
    /// the rotation integral). Empty when unknown (an imported recording):
    /// the solver then cannot estimate G.
    pub f_integral_chip_b: Vec<Vector3<f64>>,
}

/// The true motion during one output period of a rotation window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleTruth {
    /// Board time of the period's end (the `t_us` its sample carries or
    /// would have carried), us.
    pub t_us: u64,
    /// True integral of the board's inertial angular rate over the period,
    /// board frame, deg (the Earth's part included).
    pub theta_deg: Vector3<f64>,
    /// The Earth's part of `theta_deg`, deg.
    pub earth_deg: Vector3<f64>,
}

/// What the received samples of one series (a chip's, the fused array's) of
/// a rotation window truly saw: the whole window's truth less the truth of
/// every output period the series misses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReceivedTruth {
    /// True integral of the board's inertial rate over the union of the
    /// received samples' averaging periods, board frame, deg.
    pub theta_true_deg: Vector3<f64>,
    /// The Earth's part of `theta_true_deg`, deg.
    pub theta_earth_deg: Vector3<f64>,
    /// Samples received.
    pub samples: usize,
    /// Output periods of the window without a sample in the series.
    pub missing: usize,
    /// Longest run of consecutive missing periods, s (true time).
    pub longest_gap_s: f64,
}

impl ReceivedTruth {
    /// Output periods of the window, received or not.
    pub fn window_samples(&self) -> usize {
        self.samples + self.missing
    }
    /// Fraction of the window's periods missing.
    pub fn missing_fraction(&self) -> f64 {
        self.missing as f64 / self.window_samples().max(1) as f64
    }
}

/// Why a series' truth cannot be formed from its window.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TruthError {
    #[error(
        "a sample at board time {t_us} us is not on the window's output grid ({t0_us}..{t1_us} us)"
    )]
    OffGrid { t_us: u64, t0_us: u64, t1_us: u64 },
    #[error(
        "{missing} samples are missing and the window carries no per-sample truth to take them out"
    )]
    NoSampleTruth { missing: usize },
}

/// How much of a rotation window a series may miss before its integral
/// leans too hard on the reconstructed table trajectory (which supplies the
/// angle of every missing period). Scattered single losses (a CRC failure
/// now and then) are harmless; a long hole is not: the trajectory model's
/// timing error then multiplies a large rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapLimits {
    /// Largest fraction of a window's output periods missing.
    pub max_missing_fraction: f64,
    /// Longest run of consecutive missing periods, s.
    pub max_gap_s: f64,
}

impl Default for GapLimits {
    fn default() -> Self {
        GapLimits {
            max_missing_fraction: 0.2,
            max_gap_s: 0.5,
        }
    }
}

impl GapLimits {
    /// `Err` says which limit the series breaks, with its numbers.
    pub fn check(&self, t: &ReceivedTruth) -> Result<(), String> {
        if t.missing_fraction() > self.max_missing_fraction {
            return Err(format!(
                "{} of the window's {} samples are missing ({:.1} %, limit {:.1} %)",
                t.missing,
                t.window_samples(),
                100.0 * t.missing_fraction(),
                100.0 * self.max_missing_fraction
            ));
        }
        if t.longest_gap_s > self.max_gap_s {
            return Err(format!(
                "a gap of {:.3} s without samples (limit {} s)",
                t.longest_gap_s, self.max_gap_s
            ));
        }
        Ok(())
    }
}

impl RotationWindow {
    /// The truth the received samples at `t_us` (sorted, board us, each the
    /// end of its averaging period) saw: `theta_true_deg` less the
    /// [`SampleTruth`] of every period without a sample. Nothing is
    /// interpolated: a missing period's angle comes from the reconstructed
    /// table trajectory, never from the neighbouring measurements.
    pub fn received_truth(&self, t_us: &[u64]) -> Result<ReceivedTruth, TruthError> {
        let off_grid = |t: u64| TruthError::OffGrid {
            t_us: t,
            t0_us: self.t0_us,
            t1_us: self.t1_us,
        };
        if self.sample_truth.is_empty() {
            // Whole-window truth only: usable when the series tiles the
            // window (no step longer than 1.5 periods, ends included).
            let per = self.dt_s * 1e6;
            let mut missing = 0usize;
            let mut prev = self.t0_us as f64;
            for &t in t_us.iter() {
                if t < self.t0_us || t > self.t1_us {
                    return Err(off_grid(t));
                }
                missing += (((t as f64 - prev) / per).round() as usize).saturating_sub(1);
                prev = t as f64;
            }
            let tail = ((self.t1_us as f64 - prev) / per).round() as usize;
            missing += tail;
            if missing > 0 {
                return Err(TruthError::NoSampleTruth { missing });
            }
            return Ok(ReceivedTruth {
                theta_true_deg: self.theta_true_deg,
                theta_earth_deg: self.theta_earth_deg,
                samples: t_us.len(),
                missing: 0,
                longest_gap_s: 0.0,
            });
        }
        let mut theta = self.theta_true_deg;
        let mut earth = self.theta_earth_deg;
        let mut missing = 0usize;
        let (mut run, mut longest) = (0usize, 0usize);
        let mut received = t_us.iter().copied().peekable();
        for s in &self.sample_truth {
            if let Some(&t) = received.peek()
                && t < s.t_us
            {
                return Err(off_grid(t));
            }
            if received.peek() == Some(&s.t_us) {
                received.next();
                run = 0;
            } else {
                theta -= s.theta_deg;
                earth -= s.earth_deg;
                missing += 1;
                run += 1;
                longest = longest.max(run);
            }
        }
        if let Some(t) = received.next() {
            return Err(off_grid(t));
        }
        Ok(ReceivedTruth {
            theta_true_deg: theta,
            theta_earth_deg: earth,
            samples: t_us.len(),
            missing,
            longest_gap_s: longest as f64 * self.dt_s,
        })
    }

    /// [`RotationWindow::received_truth`] of chip `chip`'s valid samples
    /// (`None` if the window has no such chip).
    pub fn chip_truth(&self, chip: usize) -> Option<Result<ReceivedTruth, TruthError>> {
        self.chips.get(chip).map(|c| self.received_truth(&c.t_us))
    }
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
