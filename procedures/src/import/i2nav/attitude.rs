//! Laying the windows out and carrying the attitude through the motions.

use super::detect::{BoardMean, DetectedStill, Detection, mean};
use super::{ImportError, STILL_MARGIN_S};
use crate::board::{BoardGeometry, SignedAxis};
use crate::dataset::{BoardDataset, ChipSeries, RotationWindow, StillWindow};
use crate::device::{ArrayConfig, LinkCounters};
use crate::earth::Site;
use crate::kinematics::TableGeometry;
use crate::plan::{Step, StepAction};
use crate::propagate::{Propagation, level, up_axis};
use crate::timeline::Purpose;
use nalgebra::{Matrix3, Rotation3, Vector3};

/// Data kept on each side of a motion when the gyros carry the attitude
/// through it, s (inside the still runs' margins).
pub const CARRY_MARGIN_S: f64 = 0.25;
/// The attitudes have converged when no window's moves by more than
/// this between two iterations, rad (10 arcsec: an Earth-rate error under
/// 0.001 deg/h, a few thousandths of a chip's gyro-bias uncertainty).
pub const ATTITUDE_TOL_RAD: f64 = 5e-5;
/// Most iterations (every chip solved once each) while the attitudes converge.
pub const MAX_ATTITUDE_ITERATIONS: usize = 6;

/// A motion the gyros carry the attitude through: samples [start, end)
/// (the detected motion widened by [`CARRY_MARGIN_S`]) between the
/// still runs `before` and `after` (indices into [`Detection::still`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Carry {
    pub start: usize,
    pub end: usize,
    pub before: usize,
    pub after: usize,
}

/// The windows of a recording without their samples: the dataset with
/// every chip's series empty, where each window's samples are, and the
/// motions the attitude is carried through.
#[derive(Debug, Clone)]
pub struct Layout {
    /// Windows (truth from the board mean, uncalibrated, until
    /// [`Layout::set_attitudes`]), chip series empty.
    pub dataset: BoardDataset,
    /// Sample range and source still run (index into
    /// [`Detection::still`]) of each `dataset.still` window.
    pub still_spans: Vec<(usize, usize, usize)>,
    /// Sample range of each `dataset.rotations` window, and its motion
    /// (index into `carries`).
    pub rot_spans: Vec<(usize, usize, usize)>,
    /// Every still run of the data: range and the up axis its
    /// accelerometers show, in time order.
    pub rests: Vec<(usize, usize, SignedAxis)>,
    pub carries: Vec<Carry>,
    /// The still run whose attitude is assumed (the first window's).
    pub first: usize,
    /// C_n_b of `first` (the plan's pose there, at the given heading).
    pub c0: Rotation3<f64>,
    /// Board-mean gyro over each carry's samples, deg/s.
    pub carry_gyro_mean: Vec<Vec<Vector3<f64>>>,
    /// Recording time of board time 0, s.
    pub t_origin_s: f64,
    /// Sample period, s.
    pub dt_s: f64,
    /// The attitudes the windows' truth holds (see [`Layout::set_attitudes`]).
    pub attitudes: Attitudes,
}

/// Attitudes from the gyros: C_n_b of every still run it reached, and
/// every rotation window's Earth-rate integral (board frame, deg).
#[derive(Debug, Clone, PartialEq)]
pub struct Attitudes {
    pub rest: Vec<Option<Rotation3<f64>>>,
    pub rotation_earth_deg: Vec<Vector3<f64>>,
}

impl Attitudes {
    /// Largest angle between the two sets' still attitudes, rad.
    pub fn max_change_rad(&self, other: &Attitudes) -> f64 {
        self.rest
            .iter()
            .zip(&other.rest)
            .filter_map(|(a, b)| Some(a.as_ref()?.angle_to(b.as_ref()?)))
            .fold(0.0, f64::max)
    }
}

/// The heading (deg from north, 0..360) of a board at attitude `c_n_b`:
/// the azimuth of its first board axis that is horizontal (x, then y).
pub fn board_heading_deg(c_n_b: &Rotation3<f64>) -> f64 {
    let x = c_n_b * Vector3::x();
    let v = if x.z.abs() < 0.7 {
        x
    } else {
        c_n_b * Vector3::y()
    };
    v.y.atan2(v.x).to_degrees().rem_euclid(360.0)
}

fn has_gap(t: &[f64], from: usize, to: usize, dt: f64) -> Option<usize> {
    (from + 1..to.min(t.len())).find(|&i| t[i] - t[i - 1] > 1.5 * dt)
}

/// The recording's sample times and the board time the windows are
/// stamped in (us since 1 s before the first sample).
struct Times<'a> {
    t: &'a [f64],
    dt: f64,
    origin: f64,
}

impl Times<'_> {
    fn us(&self, i: usize) -> u64 {
        ((self.t[i.min(self.t.len() - 1)] - self.origin) * 1e6).round() as u64
    }

    /// A window's first stamp: one period before its first sample's.
    fn us_before(&self, i: usize) -> u64 {
        self.us(i).saturating_sub((self.dt * 1e6) as u64)
    }
}

/// Lay the windows out (see [`Layout`]) and check the gyros can follow
/// the attitude through every motion. The truth is set from the board
/// mean, uncalibrated (bias from the still data).
pub fn layout(
    bm: &BoardMean,
    steps: &[Step],
    det: &Detection,
    table: &TableGeometry,
    site: Site,
    geometry: &BoardGeometry,
) -> Result<Layout, ImportError> {
    let dt = bm.period_s();
    let times = Times {
        t: &bm.t_s,
        dt,
        origin: bm.t_s[0] - 1.0,
    };
    let chips = geometry.len();
    let (still, still_spans, plan_c_n_b) = still_windows(det, steps, table, &times, chips);
    let Some(first_window) = (0..still.len()).min_by_key(|&i| still_spans[i].0) else {
        return Err(ImportError::Detection(
            "the data shows no still window of the plan".into(),
        ));
    };
    let first = still_spans[first_window].2;
    let c0 = plan_c_n_b[first_window];
    let rests: Vec<(usize, usize, SignedAxis)> =
        det.still.iter().map(|d| (d.start, d.end, d.up)).collect();
    // The first window (by name) at or after a still run, for errors:
    // the window whose attitude is lost.
    let rest_name = |ri: usize| {
        (0..still_spans.len())
            .filter(|&w| still_spans[w].2 >= ri)
            .min_by_key(|&w| still_spans[w].0)
            .map(|w| format!("step {} ('{}')", still[w].step, still[w].name))
            .unwrap_or_else(|| {
                format!(
                    "the still window at {:.1}..{:.1} s",
                    times.t[rests[ri].0],
                    times.t[rests[ri].1 - 1]
                )
            })
    };
    let carries = carries_of(det, &rests, dt);
    check_followable(bm, &rests, &carries, &rest_name)?;
    let (rotations, rot_spans) = rotation_windows(det, steps, &carries, &times, chips)?;
    let carry_gyro_mean = carries
        .iter()
        .map(|c| bm.gyro_dps[c.start..c.end].to_vec())
        .collect();
    let config = ArrayConfig {
        rate_hz: (1.0 / dt).round().max(1.0) as u32,
        ..ArrayConfig::DEFAULT
    };
    let mut out = Layout {
        dataset: BoardDataset {
            serial: bm
                .dir
                .file_name()
                .map_or("i2nav".into(), |s| s.to_string_lossy().into_owned()),
            geometry: geometry.clone(),
            config,
            site,
            still,
            rotations,
            counters: LinkCounters::default(),
        },
        still_spans,
        rot_spans,
        rests,
        carries,
        first,
        c0,
        carry_gyro_mean,
        t_origin_s: times.origin,
        dt_s: dt,
        attitudes: Attitudes {
            rest: Vec::new(),
            rotation_earth_deg: Vec::new(),
        },
    };
    let att = out.propagate(&out.carry_gyro_mean, &Matrix3::identity(), &det.bias_dps)?;
    out.set_attitudes(&att);
    Ok(out)
}

/// The still windows of the plan's steps the detection found (a still
/// step's pose, or the still runs next to a rotation), with their sample
/// spans (start, end, still run) and the plan's attitude of each.
#[allow(clippy::type_complexity)]
fn still_windows(
    det: &Detection,
    steps: &[Step],
    table: &TableGeometry,
    times: &Times,
    chips: usize,
) -> (
    Vec<StillWindow>,
    Vec<(usize, usize, usize)>,
    Vec<Rotation3<f64>>,
) {
    let t = times.t;
    let step_of = |idx: usize| steps.iter().find(|s| s.index == idx);
    let near = 2 * (STILL_MARGIN_S / times.dt) as usize + 2;
    let rot_before = |d: &DetectedStill| {
        det.rotations
            .iter()
            .find(|r| d.end <= r.start && r.start - d.end <= near)
    };
    let rot_after = |d: &DetectedStill| {
        det.rotations
            .iter()
            .find(|r| d.start >= r.end && d.start - r.end <= near)
    };
    let mut still = Vec::new();
    let mut still_spans = Vec::new();
    // The plan's attitude of each window (only the first one's is used).
    let mut plan_c_n_b = Vec::new();
    for (di, d) in det.still.iter().enumerate() {
        let (step, purpose, angles, name, c_n_b) = if let Some(s) = d.step.and_then(step_of) {
            let StepAction::Still { angles_deg, .. } = &s.action else {
                continue;
            };
            let c = table.attitude(angles_deg);
            (s.index, Purpose::Accel, *angles_deg, s.name.clone(), c)
        } else if let Some((r, after)) = rot_before(d)
            .map(|r| (r, false))
            .or_else(|| rot_after(d).map(|r| (r, true)))
        {
            let Some(s) = step_of(r.step) else { continue };
            let StepAction::Rotation {
                start_angles_deg,
                board_axis,
                board_angle_deg,
                ..
            } = &s.action
            else {
                continue;
            };
            let mut c = table.attitude(start_angles_deg);
            if after {
                c *= Rotation3::new(board_axis.vector() * board_angle_deg.to_radians());
            }
            (
                s.index,
                Purpose::Gyro,
                *start_angles_deg,
                format!("{} (still at {:.1} s)", s.name, t[d.start]),
                c,
            )
        } else {
            continue;
        };
        plan_c_n_b.push(c_n_b);
        still_spans.push((d.start, d.end, di));
        still.push(StillWindow {
            step,
            name,
            purpose,
            angles_deg: angles,
            c_n_b,
            f_centre_b_mps2: Vector3::zeros(),
            omega_b_dps: Vector3::zeros(),
            f_chip_b_mps2: vec![Vector3::zeros(); chips],
            t0_us: times.us_before(d.start),
            t1_us: times.us(d.end - 1),
            chips: vec![ChipSeries::default(); chips],
            lost_frames: 0,
        });
    }
    (still, still_spans, plan_c_n_b)
}

/// Motions between consecutive still runs; two motions with no still
/// run of ours between them are carried through as one.
fn carries_of(det: &Detection, rests: &[(usize, usize, SignedAxis)], dt: f64) -> Vec<Carry> {
    let pad = (CARRY_MARGIN_S / dt).round() as usize;
    let mut carries: Vec<Carry> = Vec::new();
    for &(ms, me) in &det.moves {
        let Some(before) = rests.iter().rposition(|r| r.1 <= ms) else {
            continue;
        };
        let Some(after) = rests.iter().position(|r| r.0 >= me) else {
            continue;
        };
        let start = ms.saturating_sub(pad).max(rests[before].1);
        let end = (me + pad).min(rests[after].0);
        match carries.last_mut() {
            Some(c) if c.before == before && c.after == after => c.end = end,
            _ => carries.push(Carry {
                start,
                end,
                before,
                after,
            }),
        }
    }
    carries
}

/// That the gyros can follow the attitude: no sample missing during a
/// motion, and none inside a still run across which the board's up
/// direction differs (a move unseen). `rest_name(still run)` names the
/// window whose attitude would be lost.
fn check_followable(
    bm: &BoardMean,
    rests: &[(usize, usize, SignedAxis)],
    carries: &[Carry],
    rest_name: &dyn Fn(usize) -> String,
) -> Result<(), ImportError> {
    let (t, dt) = (&bm.t_s, bm.period_s());
    for c in carries {
        // From the end of the still run before to the start of the one
        // after: every sample the motion may hide in.
        if let Some(i) = has_gap(
            t,
            rests[c.before].1.saturating_sub(1),
            rests[c.after].0 + 1,
            dt,
        ) {
            return Err(ImportError::Detection(format!(
                "samples missing at {:.3}..{:.3} s during the move at {:.1}..{:.1} s before {}: the gyros cannot follow the attitude through it (the recording is unusable from there; record the procedure again)",
                t[i - 1],
                t[i],
                t[c.start],
                t[c.end - 1],
                rest_name(c.after)
            )));
        }
    }
    for (ri, r) in rests.iter().enumerate() {
        let mut from = r.0;
        while let Some(i) = has_gap(t, from, r.1, dt) {
            let w = (STILL_MARGIN_S / dt).round() as usize;
            let before = mean(&bm.accel_mps2[i.saturating_sub(w).max(r.0)..i]);
            let after = mean(&bm.accel_mps2[i..(i + w).min(r.1)]);
            if before.angle(&after).to_degrees() > 1.0 {
                return Err(ImportError::Detection(format!(
                    "samples missing at {:.3}..{:.3} s in {}, and the board's up direction differs by {:.1} deg across the gap: it moved unseen (record the procedure again)",
                    t[i - 1],
                    t[i],
                    rest_name(ri),
                    before.angle(&after).to_degrees()
                )));
            }
            from = i;
        }
    }
    Ok(())
}

/// The rotation windows of the plan's rotation steps the detection found
/// (gap-free, each inside one carried motion), with their sample spans
/// (start, end, carry).
#[allow(clippy::type_complexity)]
fn rotation_windows(
    det: &Detection,
    steps: &[Step],
    carries: &[Carry],
    times: &Times,
    chips: usize,
) -> Result<(Vec<RotationWindow>, Vec<(usize, usize, usize)>), ImportError> {
    let (t, dt, n) = (times.t, times.dt, times.t.len());
    let margin = (STILL_MARGIN_S / dt).round() as usize;
    let mut rotations = Vec::new();
    let mut rot_spans = Vec::new();
    for r in &det.rotations {
        let Some(s) = steps.iter().find(|s| s.index == r.step) else {
            continue;
        };
        let StepAction::Rotation {
            board_axis,
            board_angle_deg,
            rate_dps,
            ..
        } = &s.action
        else {
            continue;
        };
        let w0 = r.start.saturating_sub(margin);
        let w1 = (r.end + margin).min(n);
        if let Some(i) = has_gap(t, w0, w1, dt) {
            return Err(ImportError::Detection(format!(
                "step {} ('{}'): samples missing at {:.3} s inside the rotation; its integral is unusable",
                s.index,
                s.name,
                t[i - 1]
            )));
        }
        let Some(ci) = carries
            .iter()
            .position(|c| c.start <= r.start && c.end >= r.end)
        else {
            return Err(ImportError::Detection(format!(
                "step {} ('{}'): the rotation at {:.1}..{:.1} s has no still run on both sides",
                s.index,
                s.name,
                t[r.start],
                t[r.end - 1]
            )));
        };
        rot_spans.push((w0, w1, ci));
        let e = board_axis.vector();
        rotations.push(RotationWindow {
            step: s.index,
            name: s.name.clone(),
            purpose: Purpose::Gyro,
            board_axis: *board_axis,
            board_angle_deg: *board_angle_deg,
            rate_dps: *rate_dps,
            theta_true_deg: e * *board_angle_deg,
            theta_earth_deg: Vector3::zeros(),
            t0_us: times.us_before(w0),
            t1_us: times.us(w1 - 1),
            dt_s: dt,
            constant_rate: None,
            chips: vec![ChipSeries::default(); chips],
            lost_frames: 0,
            // Gap-free (checked above): the whole-window truth serves.
            sample_truth: Vec::new(),
            // Unknown in a recording: G is not estimated from it.
            f_integral_chip_b: Vec::new(),
        });
    }
    Ok((rotations, rot_spans))
}

impl Layout {
    /// Carry the attitude from the first window through every motion
    /// with the gyro samples `gyro[carry]` (deg/s) calibrated as
    /// `K^-1 (meas - b)`, the Earth's rate taken out (the NED frame
    /// turns with the Earth); at every still run the accelerometers'
    /// up axis is made exactly vertical (the heading kept). The
    /// arithmetic is [`crate::propagate`]'s.
    pub fn propagate(
        &self,
        gyro: &[Vec<Vector3<f64>>],
        k_inv: &Matrix3<f64>,
        b_dps: &Vector3<f64>,
    ) -> Result<Attitudes, ImportError> {
        let w_ie_n = self.dataset.site.earth_rate_ned_radps();
        let dt = self.dt_s;
        let prop = Propagation::new(&self.dataset.site, dt, k_inv, b_dps);
        let mut rest: Vec<Option<Rotation3<f64>>> = vec![None; self.rests.len()];
        rest[self.first] = Some(self.c0);
        let mut carried = vec![None; self.carries.len()];
        for (ci, c) in self.carries.iter().enumerate() {
            let Some(att0) = rest[c.before] else {
                continue;
            };
            let mut carry = prop.start(&att0);
            for m in &gyro[ci] {
                carry.push(m);
            }
            let att = carry.attitude();
            let up = self.rests[c.after].2;
            let seen = up_axis(&att);
            if seen != up {
                return Err(ImportError::Detection(format!(
                    "the gyros carry board {seen} up through the move at samples {}..{}, the accelerometers show {up} up after it: the data cannot be followed through that move",
                    c.start, c.end
                )));
            }
            rest[c.after] = Some(level(&att, up));
            carried[ci] = Some(carry.earth_integral_rad());
        }
        let mut rotation_earth_deg = Vec::with_capacity(self.rot_spans.len());
        for &(w0, w1, ci) in &self.rot_spans {
            let c = &self.carries[ci];
            let (Some(before), Some(after), Some(mid)) =
                (rest[c.before], rest[c.after], carried[ci])
            else {
                return Err(ImportError::Detection(format!(
                    "the rotation at samples {w0}..{w1} lies before the first window: its attitude is unknown"
                )));
            };
            let pre = c.start.saturating_sub(w0) as f64 * dt;
            let post = w1.saturating_sub(c.end) as f64 * dt;
            let earth = before.inverse() * w_ie_n * pre + mid + after.inverse() * w_ie_n * post;
            rotation_earth_deg.push(earth.map(f64::to_degrees));
        }
        for &(s, e, ri) in &self.still_spans {
            if rest[ri].is_none() {
                return Err(ImportError::Detection(format!(
                    "the still window at samples {s}..{e} lies before the first window: its attitude is unknown"
                )));
            }
        }
        Ok(Attitudes {
            rest,
            rotation_earth_deg,
        })
    }

    /// Put the attitudes' truth into the windows.
    pub fn set_attitudes(&mut self, att: &Attitudes) {
        set_truth(&mut self.dataset, &self.still_spans, att);
        self.attitudes = att.clone();
    }
}

pub(super) fn set_truth(
    ds: &mut BoardDataset,
    still_spans: &[(usize, usize, usize)],
    att: &Attitudes,
) {
    let w_ie_n = ds.site.earth_rate_ned_radps();
    let f_n = ds.site.rest_specific_force_ned_mps2();
    let positions: Vec<Vector3<f64>> = ds.geometry.chips.iter().map(|c| c.pos_m).collect();
    for (w, &(_, _, ri)) in ds.still.iter_mut().zip(still_spans) {
        let Some(c) = att.rest[ri] else { continue };
        let c_b_n = c.inverse();
        let w_b = c_b_n * w_ie_n;
        let f = c_b_n * f_n;
        w.c_n_b = c;
        w.f_centre_b_mps2 = f;
        w.omega_b_dps = w_b.map(f64::to_degrees);
        // At rest the only motion is the Earth's: its centripetal term.
        w.f_chip_b_mps2 = positions
            .iter()
            .map(|r| f + w_b.cross(&w_b.cross(r)))
            .collect();
    }
    for (w, e) in ds.rotations.iter_mut().zip(&att.rotation_earth_deg) {
        w.theta_earth_deg = *e;
        w.theta_true_deg = w.board_axis.vector() * w.board_angle_deg + e;
    }
}
