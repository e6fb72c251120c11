//! Finding the windows from the board mean and matching them to the plan.

use super::format::I2navRecording;
use super::{ImportError, MOVING_DPS, STILL_MARGIN_S};
use crate::board::SignedAxis;
use crate::kinematics::TableGeometry;
use crate::plan::{Step, StepAction};
use crate::timeline::Purpose;
use nalgebra::Vector3;
use std::path::PathBuf;

/// A run of samples [start, end) that is still or moving.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Run {
    start: usize,
    end: usize,
    moving: bool,
}

/// A still window the data shows.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectedStill {
    /// Sample range [start, end).
    pub start: usize,
    pub end: usize,
    /// Board axis the mean specific force points along.
    pub up: SignedAxis,
    /// The plan's step it was matched to (accel poses), if any.
    pub step: Option<usize>,
}

/// A rotation the data shows.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectedRotation {
    /// Sample range [start, end) of the motion.
    pub start: usize,
    pub end: usize,
    /// Integrated board-mean rate over the motion (bias removed), deg.
    pub theta_deg: Vector3<f64>,
    pub axis: SignedAxis,
    /// About `axis`, deg.
    pub angle_deg: f64,
    pub step: usize,
}

/// What the data says, matched to the plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    pub still: Vec<DetectedStill>,
    pub rotations: Vec<DetectedRotation>,
    /// Board-mean gyro bias (median over the recording), deg/s.
    pub bias_dps: Vector3<f64>,
    /// Every motion, rotations and transitions alike: sample ranges
    /// [start, end), in time order.
    pub moves: Vec<(usize, usize)>,
}

/// The board-mean rate and specific force of every sample (what the
/// windows are found from), with chip 0's time column.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BoardMean {
    pub dir: PathBuf,
    /// s.
    pub t_s: Vec<f64>,
    /// Board axes, deg/s.
    pub gyro_dps: Vec<Vector3<f64>>,
    /// Board axes, m/s^2.
    pub accel_mps2: Vec<Vector3<f64>>,
}

impl BoardMean {
    pub fn samples(&self) -> usize {
        self.t_s.len()
    }
    /// Median sample interval, s.
    pub fn period_s(&self) -> f64 {
        median_interval(&self.t_s)
    }
}

fn median_interval(t: &[f64]) -> f64 {
    let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    if d.is_empty() {
        return 0.005;
    }
    let mid = d.len() / 2;
    *d.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// The board mean of a recording in memory.
pub fn board_mean(rec: &I2navRecording) -> BoardMean {
    let n = rec.samples();
    let k = rec.chips.len() as f64;
    let mut g = vec![Vector3::zeros(); n];
    let mut a = vec![Vector3::zeros(); n];
    for c in &rec.chips {
        for i in 0..n {
            g[i] += c.gyro_dps[i] / k;
            a[i] += c.accel_mps2[i] / k;
        }
    }
    BoardMean {
        dir: rec.dir.clone(),
        t_s: rec.chips.first().map(|c| c.t_s.clone()).unwrap_or_default(),
        gyro_dps: g,
        accel_mps2: a,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}

pub(super) fn mean(v: &[Vector3<f64>]) -> Vector3<f64> {
    v.iter().sum::<Vector3<f64>>() / v.len().max(1) as f64
}

/// Find the windows and match them to the plan's steps (resolved on a
/// three-axis table).
pub fn detect(rec: &I2navRecording, steps: &[Step]) -> Result<Detection, ImportError> {
    detect_mean(&board_mean(rec), steps)
}

/// [`detect`] from the board mean alone: the still and moving runs of the
/// data ([`motion_runs`]), each still run classified ([`PlanWindows::still`])
/// and each motion ([`PlanWindows::motion`]), then every step of the plan
/// checked found.
pub fn detect_mean(bm: &BoardMean, steps: &[Step]) -> Result<Detection, ImportError> {
    let n = bm.samples();
    if n == 0 {
        return Err(ImportError::Detection(
            "the recording holds no samples".into(),
        ));
    }
    let dt = bm.period_s();
    let g = &bm.gyro_dps;
    let bias = Vector3::new(
        median(g.iter().map(|v| v.x).collect()),
        median(g.iter().map(|v| v.y).collect()),
        median(g.iter().map(|v| v.z).collect()),
    );
    let merged = motion_runs(g, &bias, dt);
    let mut plan = PlanWindows::of(steps, dt);
    let mut still = Vec::new();
    let mut rotations = Vec::new();
    for (ri, r) in merged.iter().enumerate() {
        if r.moving {
            if let Some(rot) = plan.motion(bm, &merged, ri, &bias)? {
                rotations.push(rot);
            }
        } else if let Some(s) = plan.still(bm, r)? {
            still.push(s);
        }
    }
    plan.all_found()?;
    Ok(Detection {
        still,
        rotations,
        bias_dps: bias,
        moves: merged
            .iter()
            .filter(|r| r.moving)
            .map(|r| (r.start, r.end))
            .collect(),
    })
}

/// The still and moving runs of the board-mean rate `g` (deg/s, `bias`
/// removed, sampled every `dt` s): moving where its average over 0.2 s is
/// above [`MOVING_DPS`]; a still moment under 1 s inside a motion is part of
/// the motion.
fn motion_runs(g: &[Vector3<f64>], bias: &Vector3<f64>, dt: f64) -> Vec<Run> {
    let n = g.len();
    let half = ((0.1 / dt).round() as usize).max(1);
    let mut prefix = vec![Vector3::zeros(); n + 1];
    for i in 0..n {
        prefix[i + 1] = prefix[i] + (g[i] - bias);
    }
    let mut runs: Vec<Run> = Vec::new();
    for i in 0..n {
        let lo = i.saturating_sub(half);
        let hi = (i + half + 1).min(n);
        let m = ((prefix[hi] - prefix[lo]) / (hi - lo) as f64).norm() > MOVING_DPS;
        match runs.last_mut() {
            Some(r) if r.moving == m => r.end = i + 1,
            _ => runs.push(Run {
                start: i,
                end: i + 1,
                moving: m,
            }),
        }
    }
    let min_still = (1.0 / dt) as usize;
    let mut merged: Vec<Run> = Vec::new();
    for r in runs {
        let r = if !r.moving && r.end - r.start < min_still && r.start > 0 && r.end < n {
            Run { moving: true, ..r }
        } else {
            r
        };
        match merged.last_mut() {
            Some(l) if l.moving == r.moving => l.end = r.end,
            _ => merged.push(r),
        }
    }
    merged
}

/// The plan's poses and rotations, each to be matched to one window of the
/// data, in any order (the recordings interleave poses and rotations).
struct PlanWindows<'a> {
    accel_steps: Vec<&'a Step>,
    /// Each rotation step and its board rotation vector, deg.
    rot_steps: Vec<(&'a Step, Vector3<f64>)>,
    /// The smallest rotation, deg.
    min_rot: f64,
    /// The shortest pose dwell, s.
    dwell: f64,
    /// The data's sample period, s.
    dt: f64,
    /// The up axis of every rotation step's start pose.
    rotation_ups: Vec<SignedAxis>,
    pose_done: Vec<bool>,
    rot_done: Vec<bool>,
}

impl<'a> PlanWindows<'a> {
    fn of(steps: &'a [Step], dt: f64) -> PlanWindows<'a> {
        let accel_steps: Vec<&Step> = steps
            .iter()
            .filter(|s| s.purpose == Purpose::Accel)
            .collect();
        let rot_steps: Vec<(&Step, Vector3<f64>)> = steps
            .iter()
            .filter(|s| s.purpose == Purpose::Gyro)
            .filter_map(|s| match &s.action {
                StepAction::Rotation {
                    board_axis,
                    board_angle_deg,
                    ..
                } => Some((s, board_axis.vector() * *board_angle_deg)),
                _ => None,
            })
            .collect();
        let min_rot = rot_steps
            .iter()
            .map(|(_, v)| v.norm())
            .fold(f64::INFINITY, f64::min);
        let dwell = accel_steps
            .iter()
            .filter_map(|s| match s.action {
                StepAction::Still { dwell_s, .. } => Some(dwell_s),
                _ => None,
            })
            .fold(f64::INFINITY, f64::min);
        let rotation_ups: Vec<SignedAxis> = steps
            .iter()
            .filter_map(|s| match &s.action {
                StepAction::Rotation {
                    start_angles_deg, ..
                } => {
                    let up =
                        TableGeometry::standard(3).c_t_b(start_angles_deg).inverse() * Vector3::z();
                    Some(SignedAxis::nearest(&up))
                }
                _ => None,
            })
            .collect();
        PlanWindows {
            pose_done: vec![false; accel_steps.len()],
            rot_done: vec![false; rot_steps.len()],
            accel_steps,
            rot_steps,
            min_rot,
            dwell,
            dt,
            rotation_ups,
        }
    }

    /// A still run: its up axis, and the plan's pose it is (a long run
    /// with an axis up that the plan has), or none (a rotation's still or
    /// a pose already found); an error when it is long and no pose or
    /// rotation of the plan has that axis up.
    fn still(&mut self, bm: &BoardMean, r: &Run) -> Result<Option<DetectedStill>, ImportError> {
        let dt = self.dt;
        let margin = (STILL_MARGIN_S / dt).round() as usize;
        if r.end - r.start <= 2 * margin + 1 {
            return Ok(None);
        }
        let at = |i: usize| bm.t_s[i.min(bm.samples() - 1)];
        let (s0, s1) = (r.start + margin, r.end - margin);
        let f = mean(&bm.accel_mps2[s0..s1]);
        let up = SignedAxis::nearest(&f);
        let long = (r.end - r.start) as f64 * dt >= 0.8 * self.dwell;
        let mut step = None;
        if long {
            if f.normalize().dot(&up.vector()) < 0.99 {
                return Err(ImportError::Detection(format!(
                    "the still window at {:.1}..{:.1} s has no axis up (mean specific force {:.3?} m/s^2)",
                    at(s0),
                    at(s1),
                    f.as_slice()
                )));
            }
            let accel = &self.accel_steps;
            let free =
                (0..accel.len()).find(|&i| !self.pose_done[i] && pose_up(accel[i]) == Some(up));
            if let Some(i) = free {
                self.pose_done[i] = true;
                step = Some(accel[i].index);
            } else if !accel.iter().any(|s| pose_up(s) == Some(up))
                && !self.rotation_ups.contains(&up)
            {
                return Err(ImportError::PlanMismatch(format!(
                    "the still window at {:.1}..{:.1} s has board {up} up; the plan has no such pose (its poses: {})",
                    at(s0),
                    at(s1),
                    accel
                        .iter()
                        .map(|s| s.name.as_str())
                        .collect::<Vec<_>>()
                        .join("; ")
                )));
            }
        }
        Ok(Some(DetectedStill {
            start: s0,
            end: s1,
            up,
            step,
        }))
    }

    /// Motion `merged[ri]`: its integral (the bias from the still runs
    /// beside it); a rotation of the plan when it turned about one board
    /// axis by as much as a plan rotation left, none when it is a
    /// transition (or beyond the calibration), an error when it is a
    /// rotation the plan does not have or it does not start and end at rest.
    fn motion(
        &mut self,
        bm: &BoardMean,
        merged: &[Run],
        ri: usize,
        bias: &Vector3<f64>,
    ) -> Result<Option<DetectedRotation>, ImportError> {
        let dt = self.dt;
        let g = &bm.gyro_dps;
        let r = &merged[ri];
        let at = |i: usize| bm.t_s[i.min(bm.samples() - 1)];
        let neighbours: Vec<&Run> = [ri.checked_sub(1), Some(ri + 1)]
            .into_iter()
            .flatten()
            .filter_map(|j| merged.get(j))
            .collect();
        let local_bias = if neighbours.is_empty() {
            *bias
        } else {
            neighbours
                .iter()
                .map(|nr| mean(&g[nr.start..nr.end]))
                .sum::<Vector3<f64>>()
                / neighbours.len() as f64
        };
        let theta: Vector3<f64> = g[r.start..r.end]
            .iter()
            .map(|v| v - local_bias)
            .sum::<Vector3<f64>>()
            * dt;
        let axis = SignedAxis::nearest(&theta);
        let about = theta[axis.axis].abs();
        let single_axis = about > 0.98 * theta.norm();
        let rotation_like = single_axis && theta.norm() >= 0.8 * self.min_rot;
        if !rotation_like {
            return Ok(None);
        }
        let rot_steps = &self.rot_steps;
        let matched = (0..rot_steps.len()).find(|&i| {
            let v = rot_steps[i].1;
            !self.rot_done[i] && (theta - v).norm() <= 0.05 * v.norm() + 5.0
        });
        let Some(i) = matched else {
            if self.rot_done.iter().all(|d| *d) {
                // Beyond the calibration (a verification drive): not ours.
                return Ok(None);
            }
            return Err(ImportError::PlanMismatch(format!(
                "the motion at {:.1}..{:.1} s turned {:+.1} deg about board +{}; the plan has no such rotation left (remaining: {})",
                at(r.start),
                at(r.end),
                theta[axis.axis],
                axis.letter(),
                rot_steps
                    .iter()
                    .zip(&self.rot_done)
                    .filter(|(_, d)| !**d)
                    .map(|((s, _), _)| s.name.as_str())
                    .collect::<Vec<_>>()
                    .join("; ")
            )));
        };
        let want = rot_steps[i].0;
        let before_still = ri > 0 && !merged[ri - 1].moving;
        let after_still = merged.get(ri + 1).is_some_and(|x| !x.moving);
        if !(before_still && after_still) {
            return Err(ImportError::Detection(format!(
                "the rotation at {:.1}..{:.1} s does not start and end at rest inside the recording",
                at(r.start),
                at(r.end)
            )));
        }
        self.rot_done[i] = true;
        Ok(Some(DetectedRotation {
            start: r.start,
            end: r.end,
            theta_deg: theta,
            axis,
            angle_deg: theta[axis.axis].abs(),
            step: want.index,
        }))
    }

    /// Every pose and rotation of the plan was found.
    fn all_found(&self) -> Result<(), ImportError> {
        let missing: Vec<&str> = self
            .accel_steps
            .iter()
            .zip(&self.pose_done)
            .filter(|(_, d)| !**d)
            .map(|(s, _)| s.name.as_str())
            .chain(
                self.rot_steps
                    .iter()
                    .zip(&self.rot_done)
                    .filter(|(_, d)| !**d)
                    .map(|((s, _), _)| s.name.as_str()),
            )
            .collect();
        if missing.is_empty() {
            Ok(())
        } else {
            Err(ImportError::PlanMismatch(format!(
                "the data shows no window for the plan's steps {}",
                missing.join("; ")
            )))
        }
    }
}

fn pose_up(s: &Step) -> Option<SignedAxis> {
    let StepAction::Still { angles_deg, .. } = &s.action else {
        return None;
    };
    let up = TableGeometry::standard(3).c_t_b(angles_deg).inverse() * Vector3::z();
    let ax = SignedAxis::nearest(&up);
    (up.dot(&ax.vector()) > 0.999).then_some(ax)
}
