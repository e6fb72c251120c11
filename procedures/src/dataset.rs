//! A board's captured data cut into the windows the solvers and the
//! verification use, every sample already in board axes and physical units,
//! every window with its true inputs from the table's kinematics.
//!
//! Built from the run's timeline (marks and table samples) and the board's
//! frames by [`build`] (see the `solve` module docs for the windowing rules).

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

// ---------------------------------------------------------------- building

use crate::device::SampleFrame;
use crate::kinematics::{TableGeometry, TableState};
use crate::synth::Trapezoid;
use crate::timeline::{
    MarkLabel, StepKind, StepRecord, TableSample, clock_segments, step_segment, sync_pulses,
};

/// One connection session's frames of one board.
#[derive(Debug, Clone, Copy)]
pub struct SessionFrames<'a> {
    pub session: u32,
    /// In arrival order (board time increasing).
    pub frames: &'a [SampleFrame],
    /// The board's `sync_count` in the last frame before the session's first
    /// time mark: mark k of the session (1-based, in mark-number order) is board
    /// pulse `sync_count_before + k`.
    pub sync_count_before: u32,
}

/// Everything [`build`] needs about one board's run.
#[derive(Debug, Clone)]
pub struct DatasetInput<'a> {
    pub serial: String,
    /// Every accepted step record of the run (the last attempt of each step
    /// index counts).
    pub steps: &'a [StepRecord],
    /// Attempts that failed their checks: never cut into windows, but their
    /// marks count in numbering a session's SYNC pulses.
    pub rejected: &'a [StepRecord],
    pub sessions: &'a [SessionFrames<'a>],
    pub geometry: &'a BoardGeometry,
    pub config: ArrayConfig,
    pub table: &'a TableGeometry,
    pub site: Site,
    pub counters: LinkCounters,
}

/// Why a board's data cannot be cut into windows. Step errors name the step:
/// the station repeats it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DatasetError {
    #[error("no frames of session {session} for board '{serial}'")]
    NoFrames { serial: String, session: u32 },
    #[error(
        "session {session}: none of its {marks} marks matches one of the {pulses} sync pulses board '{serial}' saw (is the board's SYNC IN wired to the table's time-mark output?)"
    )]
    NoSync {
        serial: String,
        session: u32,
        marks: usize,
        pulses: usize,
    },
    #[error(
        "session {session}: the marks do not fit board '{serial}''s clock (worst residual {worst_us:.0} us over {pairs} marks, limit 2000 us)"
    )]
    SyncResidual {
        serial: String,
        session: u32,
        worst_us: f64,
        pairs: usize,
    },
    #[error(
        "step {step} ('{name}'): board '{serial}' resynchronised its clock during the step (status bit 3), so its data cannot be placed; repeat the step"
    )]
    ClockResync {
        serial: String,
        step: usize,
        name: String,
    },
    #[error("step {step} ('{name}'): the {label:?} mark is missing")]
    MissingMark {
        step: usize,
        name: String,
        label: MarkLabel,
    },
    #[error("step {step} ('{name}'): no frames of board '{serial}' inside the window")]
    EmptyWindow {
        serial: String,
        step: usize,
        name: String,
    },
    #[error("step {step} ('{name}'): the board was not still: {detail}")]
    NotStill {
        step: usize,
        name: String,
        detail: String,
    },
    #[error("step {step} ('{name}'): the rotation did not {end} at rest: {detail}")]
    NotAtRest {
        step: usize,
        name: String,
        /// `start` or `end`.
        end: &'static str,
        detail: String,
    },
    #[error(
        "step {step} ('{name}'): {lost} frames of board '{serial}' were lost inside the rotation window: {detail}; its integral is unusable (repeat the step)"
    )]
    LostFramesInRotation {
        serial: String,
        step: usize,
        name: String,
        lost: u64,
        /// Which [`GapLimits`] limit the losses break.
        detail: String,
    },
    #[error("step {step} ('{name}'): the board is not in the commanded pose: {detail}")]
    WrongPose {
        step: usize,
        name: String,
        detail: String,
    },
    #[error("step {step} ('{name}'): {detail}")]
    RotationMismatch {
        step: usize,
        name: String,
        detail: String,
    },
    #[error("board geometry: {0}")]
    Geometry(String),
    #[error("step {step} ('{name}'): the step's record is damaged: {detail}")]
    BadRecord {
        step: usize,
        name: String,
        detail: String,
    },
}

/// How far outside the MotionStart..MotionEnd marks a rotation window
/// reaches, s. The marks bracket the motion (MotionStart goes out before the
/// turn command, MotionEnd after the arrival), so any margin keeps the whole motion
/// inside; 0.5 s also covers the servo's settling after IN_POSITION and any
/// clock-map error, and costs little: the still samples outside the window
/// still feed the gyro bias, and each second inside adds only
/// sigma * dt * sqrt(200) = 0.004 deg of noise to the integral.
pub const ROTATION_MARGIN_S: f64 = 0.5;
/// Largest change of a 1 s block mean of the gyro within a still window, deg/s.
pub const STILL_GYRO_SPREAD_DPS: f64 = 0.25;
/// Largest mean gyro magnitude in a still window (bias included), deg/s.
pub const STILL_GYRO_MEAN_DPS: f64 = 8.0;
/// Largest table rate a status sample may show in a still window, deg/s
/// (well above encoder jitter, well below any real motion).
const STILL_TABLE_RATE_DPS: f64 = 0.05;
/// How far from a motion mark (MotionStart, MotionEnd) a status sample is at
/// the motion's edge, ms. The manual does not say when a motion command takes
/// effect relative to the time mark sent just before it, nor how the servo settles
/// after arriving: a real controller may start the ramp a servo tick (1 ms) before
/// the mark's pulse and jitters for some ms around the target after it. Within
/// this much of the mark a sample may show up to [`edge_rate_limit_dps`]; the
/// position spread limit holds as everywhere (motion that could change a
/// window's angle or the turned angle is still refused), and the rotation
/// window reaches [`ROTATION_MARGIN_S`] beyond the marks, so the motion's true
/// start is inside it either way.
pub const MOTION_EDGE_MS: f64 = 50.0;

/// Servo jitter tolerated at a motion's edge whatever the ramp, deg/s
/// (ringing of this amplitude at 100 Hz moves the axis by 0.0008 deg).
pub const EDGE_JITTER_DPS: f64 = 0.5;

/// The rate a status sample within [`MOTION_EDGE_MS`] of a motion's edge may
/// show, deg/s: what the step's ramp (`acc_dps2`) reaches in that time plus
/// the at-rest limit, at least [`EDGE_JITTER_DPS`]. In 50 ms at 90 deg/s^2
/// the table turns 0.11 deg, well beyond the position limit, so anything the
/// position check lets through changed the angles by less than 0.01 deg.
pub fn edge_rate_limit_dps(acc_dps2: f64) -> f64 {
    (STILL_TABLE_RATE_DPS + acc_dps2.abs() * MOTION_EDGE_MS / 1000.0).max(EDGE_JITTER_DPS)
}

/// Largest spread of the reported positions in a still window, deg
/// (ten times the controller's IN_POSITION band).
const STILL_TABLE_POS_DEG: f64 = 0.01;
/// Largest difference between the turned and the commanded angle, deg.
const ROTATION_ANGLE_TOL_DEG: f64 = 0.01;
/// Time at the ends of a rotation window checked against the still data, s.
const END_CHECK_S: f64 = 0.25;

struct Cut {
    chips: Vec<ChipSeries>,
    t0_us: u64,
    t1_us: u64,
    lost: u64,
    /// End time of every output period of [t0, t1] (board us), received or
    /// lost: the received frames' own stamps, a lost frame's placed by
    /// dividing the gap its seq numbers span evenly.
    grid_us: Vec<u64>,
    /// The received frames' stamps (a subset of `grid_us`).
    frames_us: Vec<u64>,
}

struct Converter {
    c_b_c: Vec<nalgebra::Matrix3<f64>>,
    config: ArrayConfig,
    period_us: u64,
}

impl Converter {
    /// The frames whose averaging windows lie inside [t0, t1] (board us).
    fn cut(&self, frames: &[SampleFrame], t0: f64, t1: f64) -> Cut {
        let p = self.period_us as f64;
        let lo = frames.partition_point(|f| (f.t_us as f64) < t0 + p);
        let hi = frames.partition_point(|f| (f.t_us as f64) <= t1);
        let n = self.c_b_c.len();
        let mut chips = vec![ChipSeries::default(); n];
        let sel = if lo < hi { &frames[lo..hi] } else { &[][..] };
        for c in chips.iter_mut() {
            c.t_us.reserve(sel.len());
            c.accel_mps2.reserve(sel.len());
            c.gyro_dps.reserve(sel.len());
            c.temp_c.reserve(sel.len());
        }
        for f in sel {
            for (i, c) in chips.iter_mut().enumerate() {
                if !f.chip_valid(i) {
                    c.invalid += 1;
                    continue;
                }
                let raw = &f.chips[i];
                if raw.saturated() {
                    c.saturated += 1;
                }
                let s = self.config.to_physical(raw);
                c.t_us.push(f.t_us);
                c.accel_mps2.push(self.c_b_c[i] * s.accel_mps2);
                c.gyro_dps.push(self.c_b_c[i] * s.gyro_dps);
                c.temp_c.push(s.temp_c);
            }
        }
        // Frames missing by seq inside the window, placed by dividing the
        // board time between the frames around each gap.
        let a = lo.saturating_sub(1);
        let b = (hi + 1).min(frames.len());
        let inside = |t: f64, dt: f64| t >= t0 + p - 0.5 * dt && t <= t1 + 0.5 * dt;
        let mut grid_us: Vec<u64> = sel.iter().map(|f| f.t_us).collect();
        for w in frames[a..b].windows(2) {
            let gap = w[1].seq.wrapping_sub(w[0].seq);
            if gap > 1 {
                let dt = (w[1].t_us as f64 - w[0].t_us as f64) / gap as f64;
                for k in 1..gap {
                    let t = w[0].t_us as f64 + dt * k as f64;
                    if inside(t, dt) {
                        grid_us.push(t.round() as u64);
                    }
                }
            }
        }
        grid_us.sort_unstable();
        grid_us.dedup();
        let lost = (grid_us.len() - sel.len()) as u64;
        let (t0_us, t1_us) = match (grid_us.first(), grid_us.last()) {
            (Some(first), Some(last)) => (first.saturating_sub(self.period_us), *last),
            _ => (t0.max(0.0) as u64, t1.max(0.0) as u64),
        };
        Cut {
            chips,
            t0_us,
            t1_us,
            lost,
            grid_us,
            frames_us: sel.iter().map(|f| f.t_us).collect(),
        }
    }
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

fn mean3(v: &[Vector3<f64>]) -> Vector3<f64> {
    v.iter().sum::<Vector3<f64>>() / v.len().max(1) as f64
}

/// The board's motion as its gyros see it in a supposedly still window: the
/// median over chips of (largest change of a block mean, |mean|), deg/s.
fn gyro_motion(chips: &[ChipSeries]) -> Option<(f64, f64)> {
    let mut spreads = Vec::new();
    let mut means = Vec::new();
    for c in chips {
        let n = c.gyro_dps.len();
        if n < 20 {
            continue;
        }
        let block = (n / 4).clamp(10, 200);
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for b in c.gyro_dps.chunks(block).filter(|b| b.len() * 2 >= block) {
            let m = mean3(b);
            lo = lo.inf(&m);
            hi = hi.sup(&m);
        }
        spreads.push((hi - lo).max());
        means.push(mean3(&c.gyro_dps).norm());
    }
    Some((median(spreads)?, median(means)?))
}

fn check_gyro_still(chips: &[ChipSeries]) -> Result<(), String> {
    if let Some((spread, mean)) = gyro_motion(chips) {
        if spread > STILL_GYRO_SPREAD_DPS {
            return Err(format!(
                "the gyros' mean rate changed by {spread:.3} deg/s within the window (limit {STILL_GYRO_SPREAD_DPS} deg/s)"
            ));
        }
        if mean > STILL_GYRO_MEAN_DPS {
            return Err(format!(
                "the gyros read {mean:.2} deg/s (more than any bias, limit {STILL_GYRO_MEAN_DPS} deg/s)"
            ));
        }
    }
    Ok(())
}

/// Table samples in [t0, t1] (controller ms) must show the table at rest;
/// returns their median position. `edges`: the times (ms) where a motion
/// starts or has just ended (a motion mark; the start of a rotation step,
/// which follows the move into its start pose) and the motion's acceleration
/// (deg/s^2): samples within [`MOTION_EDGE_MS`] of one may show up to
/// [`edge_rate_limit_dps`].
fn check_table_still(
    samples: &[TableSample],
    t0: f64,
    t1: f64,
    edges: (&[f64], f64),
) -> Result<Option<[f64; 3]>, String> {
    let inside: Vec<&TableSample> = samples
        .iter()
        .filter(|s| (s.t_ms as f64) >= t0 && (s.t_ms as f64) <= t1)
        .collect();
    if inside.is_empty() {
        return Ok(None);
    }
    let mut pos = [0.0; 3];
    for (k, p) in pos.iter_mut().enumerate() {
        let v: Vec<f64> = inside.iter().map(|s| s.pos_deg[k]).collect();
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if hi - lo > STILL_TABLE_POS_DEG {
            return Err(format!(
                "table axis {} moved from {lo:.4} to {hi:.4} deg",
                k + 1
            ));
        }
        let (marks, acc) = edges;
        let limit = |s: &TableSample| {
            if marks
                .iter()
                .any(|m| ((s.t_ms as f64) - m).abs() <= MOTION_EDGE_MS)
            {
                edge_rate_limit_dps(acc)
            } else {
                STILL_TABLE_RATE_DPS
            }
        };
        if let Some(s) = inside.iter().find(|s| s.rate_dps[k].abs() > limit(s)) {
            return Err(format!(
                "table axis {} reported {:.4} deg/s at T={} ms (limit {:.2} deg/s{})",
                k + 1,
                s.rate_dps[k],
                s.t_ms,
                limit(s),
                if limit(s) > STILL_TABLE_RATE_DPS {
                    " at a motion's edge"
                } else {
                    ""
                }
            ));
        }
        *p = median(v).unwrap_or(0.0);
    }
    Ok(Some(pos))
}

/// Composite Simpson over [a, b] with at most `h` s per sub-interval.
fn simpson(a: f64, b: f64, h: f64, f: &dyn Fn(f64) -> Vector3<f64>) -> Vector3<f64> {
    if b <= a {
        return Vector3::zeros();
    }
    let n = (((b - a) / h).ceil() as usize).max(1) * 2;
    let dx = (b - a) / n as f64;
    let mut s = f(a) + f(b);
    for i in 1..n {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        s += f(a + dx * i as f64) * w;
    }
    s * dx / 3.0
}

/// Per position, the specific force at `positions` integrated along the
/// rotation's history over [a, b] (controller s), board frame, m/s.
fn force_integrals(
    history: &RotationHistory,
    table: &TableGeometry,
    site: &Site,
    positions: &[Vector3<f64>],
    a: f64,
    b: f64,
) -> Vec<Vector3<f64>> {
    let mut cuts = vec![a];
    cuts.extend(
        history
            .breakpoints()
            .iter()
            .copied()
            .filter(|t| *t > a && *t < b),
    );
    cuts.push(b);
    let mut out = vec![Vector3::zeros(); positions.len()];
    for w in cuts.windows(2) {
        let (a, b) = (w[0], w[1]);
        if b <= a {
            continue;
        }
        let n = (((b - a) / 0.01).ceil() as usize).max(1) * 2;
        let dx = (b - a) / n as f64;
        for i in 0..=n {
            let wt = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            let m = table.motion(&history.state(a + dx * i as f64), site);
            for (o, r) in out.iter_mut().zip(positions) {
                *o += m.specific_force_at(r) * (wt * dx / 3.0);
            }
        }
    }
    out
}

/// The table axis' angle history through a rotation: a trapezoid of `dist`
/// starting at `start_s` (controller s) from `before` (all axes).
struct RotationHistory {
    before: [f64; 3],
    axis_index: usize,
    profile: Trapezoid,
    start_s: f64,
}

impl RotationHistory {
    fn state(&self, t_s: f64) -> TableState {
        let (d, r, a) = self.profile.eval(t_s - self.start_s);
        let mut s = TableState::at_rest(self.before);
        s.pos_deg[self.axis_index] += d;
        s.rate_dps[self.axis_index] = r;
        s.acc_dps2[self.axis_index] = a;
        s
    }

    /// Breakpoints of the profile, controller s.
    fn breakpoints(&self) -> [f64; 4] {
        let p = &self.profile;
        [
            self.start_s,
            self.start_s + p.ramp_s,
            self.start_s + p.ramp_s + p.cruise_s,
            self.start_s + p.duration_s(),
        ]
    }

    /// The table axis' displacement from `before` at `t_s` (controller s), deg.
    fn displacement_deg(&self, t_s: f64) -> f64 {
        self.profile.eval(t_s - self.start_s).0
    }

    /// The Earth's rate integrated along the attitude history over [a, b]
    /// (controller s), board frame, rad.
    fn earth_integral(&self, table: &TableGeometry, site: &Site, a: f64, b: f64) -> Vector3<f64> {
        let w_ie_n = site.earth_rate_ned_radps();
        let f = |t: f64| table.attitude(&self.state(t).pos_deg).inverse() * w_ie_n;
        let mut cuts = vec![a];
        cuts.extend(
            self.breakpoints()
                .iter()
                .copied()
                .filter(|t| *t > a && *t < b),
        );
        cuts.push(b);
        cuts.windows(2).map(|w| simpson(w[0], w[1], 0.01, &f)).sum()
    }
}

fn last_attempts(steps: &[StepRecord]) -> Vec<&StepRecord> {
    let mut best: std::collections::BTreeMap<usize, &StepRecord> = Default::default();
    for r in steps {
        // A later session's attempt (a resume) replaces an earlier session's.
        match best.get(&r.index) {
            Some(prev) if (prev.session, prev.attempt) > (r.session, r.attempt) => {}
            _ => {
                best.insert(r.index, r);
            }
        }
    }
    best.into_values().collect()
}

/// Cut one board's run into still and rotation windows with their true
/// inputs (see [`ROTATION_MARGIN_S`] for the rotation windows; the still
/// parts of a rotation step outside its window become still windows of the
/// step's purpose, named `<step> (still before|after)`), with the default
/// [`GapLimits`] on lost frames.
pub fn build(input: &DatasetInput) -> Result<BoardDataset, DatasetError> {
    build_with(input, &GapLimits::default())
}

/// [`build`] with explicit limits on the frames a rotation window may lose
/// (every chip misses a lost frame; a chip's own invalid samples are the
/// solver's to judge, chip by chip).
pub fn build_with(input: &DatasetInput, limits: &GapLimits) -> Result<BoardDataset, DatasetError> {
    let serial = input.serial.clone();
    let geometry = input.geometry;
    if geometry.len() > crate::device::MAX_CHIPS {
        return Err(DatasetError::Geometry(format!(
            "{} chips, a board frame carries at most {}",
            geometry.len(),
            crate::device::MAX_CHIPS
        )));
    }
    let cfg = input.config;
    let per = (1000 / cfg.rate_hz.max(1)).max(1) as u64;
    let conv = Converter {
        c_b_c: geometry
            .chips
            .iter()
            .map(|c| c.axes.chip_to_board())
            .collect(),
        config: cfg,
        period_us: per * 1000,
    };
    // One clock map per session and board-clock segment (a board that
    // resynchronises its clock starts a new one), from every mark issued in
    // it (repeats too).
    let mut clocks = std::collections::BTreeMap::new();
    for sf in input.sessions {
        let mut marks: Vec<crate::device::Mark> = input
            .steps
            .iter()
            .chain(input.rejected)
            .filter(|r| r.session == sf.session)
            .flat_map(|r| r.marks.iter().map(|m| m.1))
            .collect();
        if marks.is_empty() {
            continue;
        }
        marks.sort_by_key(|m| m.no);
        marks.dedup();
        let segments = clock_segments(&marks, sf.frames, sf.sync_count_before);
        if segments.is_empty() {
            return Err(DatasetError::NoSync {
                serial: serial.clone(),
                session: sf.session,
                marks: marks.len(),
                pulses: sync_pulses(sf.frames).len(),
            });
        }
        if let Some(bad) = segments.iter().find(|s| s.map.worst_residual_us > 2000.0) {
            return Err(DatasetError::SyncResidual {
                serial: serial.clone(),
                session: sf.session,
                worst_us: bad.map.worst_residual_us,
                pairs: bad.map.pairs,
            });
        }
        clocks.insert(sf.session, (segments, sf.frames));
    }
    let mut still = Vec::new();
    let mut rotations = Vec::new();
    let positions: Vec<Vector3<f64>> = geometry.chips.iter().map(|c| c.pos_m).collect();
    for rec in last_attempts(input.steps) {
        // Records come from disk: nothing below may index by a damaged one.
        let damaged = |detail: String| DatasetError::BadRecord {
            step: rec.index,
            name: rec.name.clone(),
            detail,
        };
        rec.check().map_err(damaged)?;
        if let StepKind::Rotation { table_axis, .. } = &rec.kind
            && *table_axis as usize > input.table.axis_count()
        {
            return Err(damaged(format!(
                "table_axis {table_axis}, but the table has {} axes",
                input.table.axis_count()
            )));
        }
        if matches!(
            rec.kind,
            StepKind::Operator { .. } | StepKind::Chamber { .. }
        ) {
            continue;
        }
        // After an operator remount the board sits on another fixture.
        let remounted;
        let table: &TableGeometry = match rec.fixture_rpy_deg() {
            Some([r, p, y]) => {
                remounted = TableGeometry {
                    fixture: nalgebra::Rotation3::from_euler_angles(
                        r.to_radians(),
                        p.to_radians(),
                        y.to_radians(),
                    ),
                    ..input.table.clone()
                };
                &remounted
            }
            None => input.table,
        };
        let (segments, session_frames) =
            clocks.get(&rec.session).ok_or(DatasetError::NoFrames {
                serial: serial.clone(),
                session: rec.session,
            })?;
        let segment = step_segment(segments, rec).ok_or_else(|| DatasetError::ClockResync {
            serial: serial.clone(),
            step: rec.index,
            name: rec.name.clone(),
        })?;
        let map = segment.map;
        let frames = &session_frames[segment.range.clone()];
        let mark = |label| {
            rec.mark(label)
                .map(|m| m.t_ms as f64)
                .ok_or(DatasetError::MissingMark {
                    step: rec.index,
                    name: rec.name.clone(),
                    label,
                })
        };
        let not_still = |detail: String| DatasetError::NotStill {
            step: rec.index,
            name: rec.name.clone(),
            detail,
        };
        let still_window = |name: String,
                            angles: [f64; 3],
                            t0_ms: f64,
                            t1_ms: f64|
         -> Result<Option<StillWindow>, DatasetError> {
            let cut = conv.cut(frames, map.board_us(t0_ms), map.board_us(t1_ms));
            if cut.chips.iter().all(|c| c.is_empty() && c.invalid == 0) {
                return Ok(None);
            }
            let m = table.motion(&TableState::at_rest(angles), &input.site);
            Ok(Some(StillWindow {
                step: rec.index,
                name,
                purpose: rec.purpose,
                angles_deg: angles,
                c_n_b: m.c_n_b,
                f_centre_b_mps2: m.f_centre_b,
                omega_b_dps: m.omega_ib_b_dps(),
                f_chip_b_mps2: positions.iter().map(|r| m.specific_force_at(r)).collect(),
                t0_us: cut.t0_us,
                t1_us: cut.t1_us,
                chips: cut.chips,
                lost_frames: cut.lost,
            }))
        };
        match &rec.kind {
            StepKind::Still { angles_deg, .. } => {
                let (t0, t1) = (mark(MarkLabel::StepStart)?, mark(MarkLabel::StepEnd)?);
                let angles = check_table_still(&rec.samples, t0, t1, (&[], 0.0))
                    .map_err(not_still)?
                    .unwrap_or(*angles_deg);
                let w = still_window(rec.name.clone(), angles, t0, t1)?.ok_or_else(|| {
                    DatasetError::EmptyWindow {
                        serial: serial.clone(),
                        step: rec.index,
                        name: rec.name.clone(),
                    }
                })?;
                check_gyro_still(&w.chips).map_err(not_still)?;
                check_pose(&w).map_err(|detail| DatasetError::WrongPose {
                    step: rec.index,
                    name: rec.name.clone(),
                    detail,
                })?;
                still.push(w);
            }
            StepKind::Rotation {
                board_axis,
                table_axis,
                table_angle_deg,
                board_angle_deg,
                rate_dps,
                acc_dps2,
                start_angles_deg,
                ..
            } => {
                let s0 = mark(MarkLabel::StepStart)?;
                let m0 = mark(MarkLabel::MotionStart)?;
                let m1 = mark(MarkLabel::MotionEnd)?;
                let s1 = mark(MarkLabel::StepEnd)?;
                let margin_ms = ROTATION_MARGIN_S * 1000.0;
                let w0 = (m0 - margin_ms).max(s0);
                let w1 = (m1 + margin_ms).min(s1);
                let at_rest = |end: &'static str, detail: String| DatasetError::NotAtRest {
                    step: rec.index,
                    name: rec.name.clone(),
                    end,
                    detail,
                };
                let before = check_table_still(&rec.samples, s0, m0, (&[s0, m0], *acc_dps2))
                    .map_err(|d| at_rest("start", d))?
                    .unwrap_or(*start_angles_deg);
                let k = *table_axis as usize - 1;
                let mut after_cmd = before;
                after_cmd[k] += table_angle_deg;
                let after = check_table_still(&rec.samples, m1, s1, (&[m1], *acc_dps2))
                    .map_err(|d| at_rest("end", d))?
                    .unwrap_or(after_cmd);
                let delta = after[k] - before[k];
                if (delta - table_angle_deg).abs() > ROTATION_ANGLE_TOL_DEG {
                    return Err(DatasetError::RotationMismatch {
                        step: rec.index,
                        name: rec.name.clone(),
                        detail: format!(
                            "table axis {table_axis} turned {delta:.4} deg, {table_angle_deg} deg were commanded"
                        ),
                    });
                }
                // The board turns about its axis by the table's angle times
                // the sign the plan resolved (board angle / table angle).
                let sign = if board_angle_deg * table_angle_deg < 0.0 {
                    -1.0
                } else {
                    1.0
                };
                let board_angle = delta * sign;
                let profile = Trapezoid::new(delta, *rate_dps, *acc_dps2);
                // Anchor the profile on the status samples taken while
                // turning; without them, on the MotionStart mark.
                let starts: Vec<f64> = rec
                    .samples
                    .iter()
                    .filter(|s| (s.t_ms as f64) > m0 && (s.t_ms as f64) < m1)
                    .filter_map(|s| {
                        let covered = (s.pos_deg[k] - before[k]) * delta.signum();
                        let frac = covered / delta.abs();
                        (0.02..0.98)
                            .contains(&frac)
                            .then(|| s.t_ms as f64 / 1000.0 - profile.time_at(covered))
                    })
                    .collect();
                // The motion may start at its edge before the mark.
                let earliest = (m0 - MOTION_EDGE_MS) / 1000.0;
                let latest = (m1 / 1000.0 - profile.duration_s()).max(earliest);
                let start_s = median(starts).unwrap_or(earliest).clamp(earliest, latest);
                let history = RotationHistory {
                    before,
                    axis_index: k,
                    profile,
                    start_s,
                };
                let cut = conv.cut(frames, map.board_us(w0), map.board_us(w1));
                if cut.chips.iter().all(|c| c.is_empty()) {
                    return Err(DatasetError::EmptyWindow {
                        serial: serial.clone(),
                        step: rec.index,
                        name: rec.name.clone(),
                    });
                }
                let to_ctrl_s = |b_us: u64| (b_us as f64 - map.offset_us) / map.scale / 1000.0;
                let (c0, c1) = (to_ctrl_s(cut.t0_us), to_ctrl_s(cut.t1_us));
                let earth = history.earth_integral(table, &input.site, c0, c1);
                let f_integral_chip_b =
                    force_integrals(&history, table, &input.site, &positions, c0, c1);
                let theta_earth_deg = earth.map(f64::to_degrees);
                let theta_true_deg = board_axis.vector() * board_angle + theta_earth_deg;
                // The truth of every output period, from the same trajectory:
                // what a series that misses the period did not see.
                let board_per_table = board_axis.vector() * sign;
                let mut sample_truth = Vec::with_capacity(cut.grid_us.len());
                let (mut prev_c, mut prev_d) = (c0, history.displacement_deg(c0));
                for &t in &cut.grid_us {
                    let c = to_ctrl_s(t);
                    let d = history.displacement_deg(c);
                    let e = history
                        .earth_integral(table, &input.site, prev_c, c)
                        .map(f64::to_degrees);
                    sample_truth.push(SampleTruth {
                        t_us: t,
                        theta_deg: board_per_table * (d - prev_d) + e,
                        earth_deg: e,
                    });
                    (prev_c, prev_d) = (c, d);
                }
                let bp = history.breakpoints();
                let constant_rate = (profile.cruise_s > 0.0).then(|| {
                    let e = history.earth_integral(table, &input.site, bp[1], bp[2]);
                    let rate = board_axis.vector() * profile.peak_dps * delta.signum() * sign
                        + e.map(f64::to_degrees) / profile.cruise_s;
                    let b = |t_s: f64| map.board_us(t_s * 1000.0).round().max(0.0) as u64;
                    (b(bp[1]), b(bp[2]), rate)
                });
                let dt_s = conv.period_us as f64 / map.scale / 1000.0;
                // The still parts outside the window.
                let still_before =
                    still_window(format!("{} (still before)", rec.name), before, s0, w0)?;
                let still_after =
                    still_window(format!("{} (still after)", rec.name), after, w1, s1)?;
                for (end, w) in [("start", &still_before), ("end", &still_after)] {
                    if let Some(w) = w {
                        check_gyro_still(&w.chips).map_err(|d| at_rest(end, d))?;
                    }
                }
                let window = RotationWindow {
                    step: rec.index,
                    name: rec.name.clone(),
                    purpose: rec.purpose,
                    board_axis: *board_axis,
                    board_angle_deg: board_angle,
                    rate_dps: *rate_dps,
                    theta_true_deg,
                    theta_earth_deg,
                    t0_us: cut.t0_us,
                    t1_us: cut.t1_us,
                    dt_s,
                    constant_rate,
                    chips: cut.chips,
                    lost_frames: cut.lost,
                    sample_truth,
                    f_integral_chip_b,
                };
                if cut.lost > 0 {
                    let frames = window
                        .received_truth(&cut.frames_us)
                        .map_err(|e| e.to_string());
                    if let Err(detail) = frames.and_then(|t| limits.check(&t)) {
                        return Err(DatasetError::LostFramesInRotation {
                            serial: serial.clone(),
                            step: rec.index,
                            name: rec.name.clone(),
                            lost: cut.lost,
                            detail,
                        });
                    }
                }
                check_rotation_ends(&window.chips, &still_before, &still_after)
                    .map_err(|(end, d)| at_rest(end, d))?;
                check_rotation_angle(&window, &still_before, &still_after).map_err(|detail| {
                    DatasetError::RotationMismatch {
                        step: rec.index,
                        name: rec.name.clone(),
                        detail,
                    }
                })?;
                still.extend(still_before);
                still.extend(still_after);
                rotations.push(window);
            }
            StepKind::Operator { .. } | StepKind::Chamber { .. } => {}
        }
    }
    Ok(BoardDataset {
        serial,
        geometry: geometry.clone(),
        config: cfg,
        site: input.site,
        still,
        rotations,
        counters: input.counters,
    })
}

/// Largest angle between the measured and the expected specific force in a
/// still window, deg: chips are within a degree or two of nominal, a board
/// held the wrong way round is off by 90 or 180.
pub const POSE_TOLERANCE_DEG: f64 = 10.0;

/// The accelerometers must see gravity where the pose puts it (median over
/// chips; chips reading nothing are left out).
fn check_pose(w: &StillWindow) -> Result<(), String> {
    let angles: Vec<f64> = w
        .chips
        .iter()
        .zip(&w.f_chip_b_mps2)
        .filter(|(c, _)| !c.is_empty())
        .map(|(c, f)| (mean3(&c.accel_mps2), f))
        .filter(|(m, _)| m.norm() > 1.0)
        .map(|(m, f)| m.angle(f).to_degrees())
        .collect();
    match median(angles) {
        Some(a) if a > POSE_TOLERANCE_DEG => {
            let m = w
                .chips
                .iter()
                .find(|c| !c.is_empty())
                .map(|c| mean3(&c.accel_mps2))
                .unwrap_or_default();
            Err(format!(
                "the accelerometers read gravity {a:.1} deg away from where the pose puts it (board up expected {}, measured near {})",
                crate::board::SignedAxis::nearest(&w.f_centre_b_mps2),
                crate::board::SignedAxis::nearest(&m)
            ))
        }
        _ => Ok(()),
    }
}

/// Per chip, the mean gyro of a still window.
fn still_means(w: &Option<StillWindow>) -> Vec<Option<Vector3<f64>>> {
    match w {
        Some(w) => w
            .chips
            .iter()
            .map(|c| (!c.is_empty()).then(|| mean3(&c.gyro_dps)))
            .collect(),
        None => Vec::new(),
    }
}

/// The first and last [`END_CHECK_S`] of a rotation window must read what the
/// still data beside them read (the table at rest).
fn check_rotation_ends(
    chips: &[ChipSeries],
    before: &Option<StillWindow>,
    after: &Option<StillWindow>,
) -> Result<(), (&'static str, String)> {
    let b = still_means(before);
    let a = still_means(after);
    let mut d_start = Vec::new();
    let mut d_end = Vec::new();
    for (i, c) in chips.iter().enumerate() {
        let n = c.gyro_dps.len();
        if n < 4 {
            continue;
        }
        let span = c.t_us[n - 1] - c.t_us[0];
        let per = span as f64 / (n - 1) as f64;
        let m = ((END_CHECK_S * 1e6 / per.max(1.0)) as usize).clamp(1, n / 2);
        if let Some(Some(r)) = b.get(i) {
            d_start.push((mean3(&c.gyro_dps[..m]) - r).norm());
        }
        if let Some(Some(r)) = a.get(i) {
            d_end.push((mean3(&c.gyro_dps[n - m..]) - r).norm());
        }
    }
    for (end, d) in [("start", d_start), ("end", d_end)] {
        if let Some(v) = median(d)
            && v > STILL_GYRO_SPREAD_DPS
        {
            return Err((
                end,
                format!(
                    "the gyros read {v:.3} deg/s more at the window's {end} than in the still data beside it (limit {STILL_GYRO_SPREAD_DPS} deg/s)"
                ),
            ));
        }
    }
    Ok(())
}

/// The gyros (bias from the still data removed) must have seen roughly the
/// commanded rotation over the samples they delivered: catches a table that
/// turned the wrong axis or way. Chips whose truth cannot be formed are left
/// to the solver.
fn check_rotation_angle(
    w: &RotationWindow,
    before: &Option<StillWindow>,
    after: &Option<StillWindow>,
) -> Result<(), String> {
    let b = still_means(before);
    let a = still_means(after);
    let axis = w.board_axis.vector();
    let mut seen = Vec::new();
    let mut expected = Vec::new();
    for (i, c) in w.chips.iter().enumerate() {
        if c.gyro_dps.is_empty() {
            continue;
        }
        let Some(Ok(truth)) = w.chip_truth(i) else {
            continue;
        };
        let bias = match (b.get(i).copied().flatten(), a.get(i).copied().flatten()) {
            (Some(x), Some(y)) => (x + y) * 0.5,
            (Some(x), None) | (None, Some(x)) => x,
            (None, None) => Vector3::zeros(),
        };
        let sum: Vector3<f64> = c.gyro_dps.iter().map(|g| g - bias).sum::<Vector3<f64>>() * w.dt_s;
        seen.push(sum.dot(&axis));
        expected.push((truth.theta_true_deg - truth.theta_earth_deg).dot(&axis));
    }
    let (Some(angle), Some(want)) = (median(seen), median(expected)) else {
        return Ok(());
    };
    let tol = 0.05 * w.board_angle_deg.abs() + 2.0;
    if (angle - want).abs() > tol {
        return Err(format!(
            "the gyros saw {angle:.1} deg about board {}, the table turned {:.1} deg ({want:.1} deg over the samples received)",
            w.board_axis, w.board_angle_deg
        ));
    }
    Ok(())
}

#[cfg(test)]
mod edge_tests {
    use super::*;

    fn sample(t_ms: u64, pos: f64, rate: f64) -> TableSample {
        TableSample {
            t_ms,
            pos_deg: [pos, 0.0, 0.0],
            rate_dps: [rate, 0.0, 0.0],
        }
    }

    /// The trace: the turn after a time mark starts one 1 ms servo tick
    /// before the mark's pulse, at 90 deg/s^2; the status taken on the
    /// mark's tick shows 0.09 deg/s.
    #[test]
    fn a_tick_of_motion_at_the_mark_is_at_rest() {
        let s = [sample(54_000, 0.0, 0.0), sample(54_646, 0.0, -0.09)];
        let p = check_table_still(&s, 53_000.0, 54_646.0, (&[54_646.0], 90.0)).unwrap();
        assert_eq!(p, Some([0.0, 0.0, 0.0]));
        // Without the edge rule (a still step) it is motion.
        let e = check_table_still(&s, 53_000.0, 54_646.0, (&[], 0.0)).unwrap_err();
        assert!(e.contains("0.0900 deg/s at T=54646"), "{e}");
    }

    /// Away from the edge the at-rest limit holds, and at the edge a rate
    /// the ramp cannot reach in the edge time is refused.
    #[test]
    fn motion_away_from_the_edge_or_faster_than_the_ramp_is_refused() {
        let s = [sample(54_000, 0.0, 0.09), sample(54_646, 0.0, 0.0)];
        assert!(check_table_still(&s, 53_000.0, 54_646.0, (&[54_646.0], 90.0)).is_err());
        let fast = [sample(54_640, 0.0, 6.0)];
        let e = check_table_still(&fast, 53_000.0, 54_646.0, (&[54_646.0], 90.0)).unwrap_err();
        assert!(e.contains("at a motion's edge"), "{e}");
        assert!((edge_rate_limit_dps(90.0) - 4.55).abs() < 1e-9);
        assert_eq!(edge_rate_limit_dps(5.0), EDGE_JITTER_DPS);
    }

    /// Jitter at the edge is tolerated only while the angle holds: a sample
    /// that moved beyond the position limit is refused whatever its rate.
    #[test]
    fn the_position_limit_holds_at_the_edge() {
        let s = [sample(60_000, 90.0, 0.0), sample(60_010, 90.02, 0.3)];
        let e = check_table_still(&s, 60_000.0, 70_000.0, (&[60_000.0], 90.0)).unwrap_err();
        assert!(e.contains("moved from"), "{e}");
        let ok = [sample(60_002, 90.0003, 0.3), sample(61_000, 90.0, 0.0)];
        assert!(check_table_still(&ok, 60_000.0, 70_000.0, (&[60_000.0], 90.0)).is_ok());
    }
}
