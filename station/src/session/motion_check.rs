//! The table's moves checked by the gyros (issue 14): once a board's chips
//! are solved, the board's fused gyro rate (every calibrated chip's
//! compensated rate, averaged) carries the attitude
//! ([`procedures::propagate`]: the Earth's rate taken out) through every
//! move of the run, leg by leg: from the end of one still window (poses,
//! the still parts of rotation steps, the verification drive), starting at
//! the table's attitude there, to the first frame of the next, where the
//! carried attitude is compared with the table's (the one the calibration
//! assumed). The first still window of a capture session starts it. Each
//! leg's threshold comes from the chips' own gyro noise, bias and scale
//! uncertainty over the leg's time and angle, so a table that missed a move
//! stands out from one that moved right.
//!
//! Why leg by leg and not one propagation over the run: the heading is
//! seen by the gyros alone, and a MEMS array's bias uncertainty (about
//! 1 deg/h fused) carried over a 20-minute run allows more than a degree;
//! over one leg (a move and its settling, under a minute) it allows tens of
//! arcsec.
//!
//! Owns the check and its threshold. Must not: keep the run's frames (the
//! captures are streamed once more, frame by frame), change a calibration
//! or a verdict, or talk to a device.

use crate::session::capture::for_each_frame;
use crate::session::rundir::{Manifest, RunDir, TimelineLine, accepted_records};
use anyhow::Result;
use nalgebra::{Matrix3, Rotation3, Vector3};
use procedures::dataset::BoardDataset;
use procedures::device::{ArrayConfig, SampleFrame};
use procedures::earth::Site;
use procedures::fusion::Compensator;
use procedures::propagate::{Carrying, Propagation};
use procedures::solve::ChipCalibration;
use reports::report::{MotionCheck, MotionWindow};
use std::collections::HashMap;

/// A window's threshold is this many times the propagation's 1-sigma.
pub const THRESHOLD_SIGMA: f64 = 5.0;
/// Added to every threshold, arcsec: what integrating sampled rates
/// through the table's moves leaves (each frame's rate is its averaging
/// window's mean, so a single-axis move is integrated exactly; two axes
/// moving at once leave a coning term of this order).
pub const THRESHOLD_FLOOR_ARCSEC: f64 = 20.0;
/// Frames a move may lose before the attitude is taken as lost (the next
/// still window then starts the propagation again from the table's).
pub const MAX_GAP_FRAMES: u32 = 10;

const ARCSEC_PER_RAD: f64 = 180.0 * 3600.0 / std::f64::consts::PI;

/// A chip's calibration, or why it has none.
type ChipCal = std::result::Result<ChipCalibration, String>;

/// A still window to compare at: when, and the attitude assumed there.
#[derive(Debug, Clone)]
struct Target {
    step: usize,
    name: String,
    t0_us: u64,
    t1_us: u64,
    c_n_b: Rotation3<f64>,
}

/// The fused array's gyro errors, 1-sigma: what the threshold is made of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Budget {
    /// Bias, deg/s (norm over the axes).
    pub bias_dps: f64,
    /// Scale and misalignment, dimensionless (RMS element of K).
    pub scale: f64,
    /// White noise per sample, deg/s (norm over the axes).
    pub noise_dps: f64,
}

impl Budget {
    /// Of the calibrated chips: each chip's sigma over sqrt(chips) (the
    /// chips' errors are independent).
    fn of(cals: &[ChipCal]) -> Option<Budget> {
        let ok: Vec<_> = cals.iter().filter_map(|c| c.as_ref().ok()).collect();
        if ok.is_empty() {
            return None;
        }
        let n = ok.len() as f64;
        let rms = |v: Vec<f64>| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        Some(Budget {
            bias_dps: rms(ok.iter().map(|c| c.gyro.b_sigma.norm()).collect()) / n.sqrt(),
            scale: rms(ok
                .iter()
                .flat_map(|c| c.gyro.k_sigma.iter().copied())
                .collect())
                / n.sqrt(),
            noise_dps: rms(ok.iter().map(|c| c.gyro.residual_rms.norm()).collect()) / n.sqrt(),
        })
    }

    /// The threshold of a leg of `elapsed_s` at `dt_s` per sample that
    /// turned the board through `turned_deg` (absolute, per axis), arcsec:
    /// the bias over the leg's time, the noise's random walk, the scale
    /// over the angle turned.
    pub fn threshold_arcsec(&self, elapsed_s: f64, dt_s: f64, turned_deg: &Vector3<f64>) -> f64 {
        let bias = (self.bias_dps * elapsed_s).to_radians();
        let walk = (self.noise_dps * (dt_s * elapsed_s).sqrt()).to_radians();
        let scale = (self.scale * turned_deg.norm()).to_radians();
        let sigma = (bias * bias + walk * walk + scale * scale).sqrt();
        THRESHOLD_SIGMA * sigma * ARCSEC_PER_RAD + THRESHOLD_FLOOR_ARCSEC
    }
}

/// One capture session's propagation, fed frame by frame.
struct Session {
    targets: Vec<Target>,
    /// The window being waited for (compared at its first frame), or in
    /// (left at its last frame, where the next leg starts).
    next: usize,
    inside: bool,
    carry: Option<Carrying>,
    /// Over the leg: time, s, and angle turned per axis, deg.
    elapsed_s: f64,
    turned_deg: Vector3<f64>,
    last: Option<(u32, u64)>,
    rate_dps: Vector3<f64>,
    broken: bool,
}

/// The check of one board, fed every frame of the run in file order.
struct Checker<'a> {
    comps: Vec<Option<Compensator>>,
    c_b_c: Vec<Matrix3<f64>>,
    config: ArrayConfig,
    prop: Propagation,
    budget: Budget,
    sessions: HashMap<u32, Session>,
    out: &'a mut MotionCheck,
}

/// The fused compensated rate of a frame, deg/s (board axes): every
/// calibrated chip valid in it, with its whole model at its temperature;
/// `None` when there is none.
fn fused(
    comps: &[Option<Compensator>],
    c_b_c: &[Matrix3<f64>],
    config: &ArrayConfig,
    f: &SampleFrame,
) -> Option<Vector3<f64>> {
    let (mut w, mut n) = (Vector3::zeros(), 0usize);
    for (i, comp) in comps.iter().enumerate() {
        let Some(comp) = comp else { continue };
        if !f.chip_valid(i) {
            continue;
        }
        let s = config.to_physical(&f.chips[i]);
        let acc = comp.accel_at(&(c_b_c[i] * s.accel_mps2), Some(s.temp_c));
        w += comp.gyro_at(&(c_b_c[i] * s.gyro_dps), &acc, Some(s.temp_c));
        n += 1;
    }
    (n > 0).then(|| w / n as f64)
}

impl Checker<'_> {
    fn frame(&mut self, session: u32, f: &SampleFrame) {
        let Some(s) = self.sessions.get_mut(&session) else {
            return;
        };
        if s.broken || s.next >= s.targets.len() {
            return;
        }
        let steps = match s.last {
            Some((_, t)) if f.t_us <= t => {
                // The board clock went back: the windows cannot be placed.
                s.broken = true;
                return;
            }
            Some((seq, _)) => f.seq.wrapping_sub(seq),
            None => 1,
        };
        s.last = Some((f.seq, f.t_us));
        // Left the window (its last frame was the one before): the next
        // leg starts at the table's attitude there.
        if s.inside && f.t_us > s.targets[s.next].t1_us {
            s.carry = Some(self.prop.start(&s.targets[s.next].c_n_b));
            s.elapsed_s = 0.0;
            s.turned_deg = Vector3::zeros();
            s.inside = false;
            s.next += 1;
        }
        // Only the legs are carried; a still window's frames are not needed.
        if s.inside {
            return;
        }
        if steps > MAX_GAP_FRAMES {
            // Too many frames lost: the attitude is lost until the next window.
            s.carry = None;
        }
        if let Some(c) = s.carry.as_mut() {
            if let Some(w) = fused(&self.comps, &self.c_b_c, &self.config, f) {
                s.rate_dps = w;
            }
            // Lost frames (and a frame without a valid chip) hold the rate
            // of the frame after them.
            for _ in 0..steps.max(1) {
                c.push(&s.rate_dps);
            }
            let dt = self.prop.dt_s() * steps.max(1) as f64;
            s.elapsed_s += dt;
            s.turned_deg += s.rate_dps.abs() * dt;
        }
        while let Some(t) = s.targets.get(s.next)
            && f.t_us > t.t0_us
        {
            if f.t_us > t.t1_us {
                // A window without frames of its own.
                self.out
                    .unchecked
                    .push(format!("step {} ('{}')", t.step, t.name));
                s.next += 1;
                continue;
            }
            arrive(s, &self.prop, &self.budget, self.out);
            break;
        }
    }
}

/// The first frame of window `s.next`: compare the carried attitude with
/// the table's (the first window of a session, or one after the attitude
/// was lost, starts the propagation instead).
fn arrive(s: &mut Session, prop: &Propagation, budget: &Budget, out: &mut MotionCheck) {
    let t = &s.targets[s.next];
    s.inside = true;
    let Some(c) = s.carry else {
        out.starts.push(format!("step {} ('{}')", t.step, t.name));
        return;
    };
    // The carried attitude less the table's, as a turn in NED.
    let d = (c.attitude() * t.c_n_b.inverse()).scaled_axis() * ARCSEC_PER_RAD;
    out.windows.push(MotionWindow {
        step: t.step,
        name: t.name.clone(),
        elapsed_s: s.elapsed_s,
        angle_arcsec: d.norm(),
        // NED z points down: a positive turn about it is clockwise seen
        // from above.
        heading_arcsec: d.z,
        tilt_arcsec: d.xy().norm(),
        threshold_arcsec: budget.threshold_arcsec(s.elapsed_s, prop.dt_s(), &s.turned_deg),
    });
}

/// Check board `b` of a run: stream its captures once more and compare at
/// every still window of `ds` (the board's windows) after the first of
/// each session. `None` when no chip has a calibration.
pub fn check_board(
    run_dir: &RunDir,
    manifest: &Manifest,
    lines: &[TimelineLine],
    b: usize,
    ds: &BoardDataset,
    cals: &[ChipCal],
) -> Result<Option<MotionCheck>> {
    let site: Site = manifest.config.site;
    let Some(budget) = Budget::of(cals) else {
        return Ok(None);
    };
    let session_of: HashMap<usize, u32> = accepted_records(lines)
        .iter()
        .map(|r| (r.index, r.session))
        .collect();
    let mut sessions: HashMap<u32, Session> = HashMap::new();
    for w in &ds.still {
        let Some(&session) = session_of.get(&w.step) else {
            continue;
        };
        let s = sessions.entry(session).or_insert_with(|| Session {
            targets: Vec::new(),
            next: 0,
            carry: None,
            elapsed_s: 0.0,
            turned_deg: Vector3::zeros(),
            inside: false,
            last: None,
            rate_dps: Vector3::zeros(),
            broken: false,
        });
        s.targets.push(Target {
            step: w.step,
            name: w.name.clone(),
            t0_us: w.t0_us,
            t1_us: w.t1_us,
            c_n_b: w.c_n_b,
        });
    }
    for s in sessions.values_mut() {
        s.targets.sort_by_key(|t| t.t0_us);
    }
    let mut out = MotionCheck {
        chips: cals.iter().filter(|c| c.is_ok()).count(),
        starts: Vec::new(),
        windows: Vec::new(),
        unchecked: Vec::new(),
    };
    let comps = cals
        .iter()
        .map(|c| c.as_ref().ok().and_then(|c| Compensator::new(c).ok()))
        .collect();
    let mut checker = Checker {
        comps,
        c_b_c: ds
            .geometry
            .chips
            .iter()
            .map(|c| c.axes.chip_to_board())
            .collect(),
        config: ds.config,
        prop: Propagation::new(
            &site,
            ds.config.period_s(),
            &Matrix3::identity(),
            &Vector3::zeros(),
        ),
        budget,
        sessions,
        out: &mut out,
    };
    for_each_frame(run_dir, manifest, b, &mut |session, f| {
        checker.frame(session, f)
    })?;
    let mut sessions: Vec<(u32, Session)> = checker.sessions.into_iter().collect();
    sessions.sort_by_key(|(k, _)| *k);
    for (_, s) in &sessions {
        let from = s.next + usize::from(s.inside);
        for t in s.targets.iter().skip(from) {
            out.unchecked
                .push(format!("step {} ('{}')", t.step, t.name));
        }
    }
    Ok(Some(out))
}
