//! Cutting a board's run into windows, one step at a time: the clock map of
//! every session, the frames of each window converted to board axes and
//! physical units, and each window's truth.

// ---------------------------------------------------------------- building

use super::checks::{
    MOTION_EDGE_MS, ROTATION_ANGLE_TOL_DEG, ROTATION_MARGIN_S, check_gyro_still, check_pose,
    check_rotation_angle, check_rotation_ends, check_table_still, median,
};
use super::truth::{RotationHistory, force_integrals};
use super::windows::{
    BoardDataset, ChipSeries, GapLimits, RotationWindow, SampleTruth, StillWindow,
};
use crate::board::BoardGeometry;
use crate::device::{ArrayConfig, LinkCounters, SampleFrame};
use crate::earth::Site;
use crate::kinematics::{TableGeometry, TableState};
use crate::synth::Trapezoid;
use crate::timeline::{
    ClockSegment, MarkLabel, StepKind, StepRecord, SyncMap, clock_segments, step_segment,
    sync_pulses,
};
use nalgebra::Vector3;
use std::borrow::Cow;
use std::collections::BTreeMap;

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
    let clocks = clock_maps(input)?;
    let mut still = Vec::new();
    let mut rotations = Vec::new();
    let positions: Vec<Vector3<f64>> = geometry.chips.iter().map(|c| c.pos_m).collect();
    for rec in last_attempts(input.steps) {
        check_record(rec, input.table)?;
        if matches!(
            rec.kind,
            StepKind::Operator { .. } | StepKind::Chamber { .. }
        ) {
            continue;
        }
        // After an operator remount the board sits on another fixture.
        let table: Cow<TableGeometry> = match rec.fixture_rpy_deg() {
            Some([r, p, y]) => Cow::Owned(TableGeometry {
                fixture: nalgebra::Rotation3::from_euler_angles(
                    r.to_radians(),
                    p.to_radians(),
                    y.to_radians(),
                ),
                ..input.table.clone()
            }),
            None => Cow::Borrowed(input.table),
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
        let step = Step {
            rec,
            serial: &serial,
            site: &input.site,
            table: &table,
            frames: &session_frames[segment.range.clone()],
            map: segment.map,
            conv: &conv,
            positions: &positions,
        };
        match &rec.kind {
            StepKind::Still { angles_deg, .. } => still.push(step.still_step(angles_deg)?),
            StepKind::Rotation { .. } => {
                let (before, window, after) = step.rotation_step(limits)?;
                still.extend(before);
                still.extend(after);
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

/// The clock maps of a session's board-clock segments, with its frames.
type Clocks<'a> = BTreeMap<u32, (Vec<ClockSegment>, &'a [SampleFrame])>;

/// One clock map per session and board-clock segment (a board that
/// resynchronises its clock starts a new one), from every mark issued in it
/// (repeats too).
fn clock_maps<'a>(input: &DatasetInput<'a>) -> Result<Clocks<'a>, DatasetError> {
    let mut clocks = BTreeMap::new();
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
                serial: input.serial.clone(),
                session: sf.session,
                marks: marks.len(),
                pulses: sync_pulses(sf.frames).len(),
            });
        }
        if let Some(bad) = segments.iter().find(|s| s.map.worst_residual_us > 2000.0) {
            return Err(DatasetError::SyncResidual {
                serial: input.serial.clone(),
                session: sf.session,
                worst_us: bad.map.worst_residual_us,
                pairs: bad.map.pairs,
            });
        }
        clocks.insert(sf.session, (segments, sf.frames));
    }
    Ok(clocks)
}

/// Records come from disk: nothing below may index by a damaged one.
fn check_record(rec: &StepRecord, table: &TableGeometry) -> Result<(), DatasetError> {
    let damaged = |detail: String| DatasetError::BadRecord {
        step: rec.index,
        name: rec.name.clone(),
        detail,
    };
    rec.check().map_err(damaged)?;
    if let StepKind::Rotation { table_axis, .. } = &rec.kind
        && *table_axis as usize > table.axis_count()
    {
        return Err(damaged(format!(
            "table_axis {table_axis}, but the table has {} axes",
            table.axis_count()
        )));
    }
    Ok(())
}

/// One step of the run being cut: its record, its frames and clock map,
/// the table it ran on.
struct Step<'a> {
    rec: &'a StepRecord,
    serial: &'a str,
    site: &'a Site,
    table: &'a TableGeometry,
    frames: &'a [SampleFrame],
    map: SyncMap,
    conv: &'a Converter,
    positions: &'a [Vector3<f64>],
}

/// A rotation step's windows: the still part before, the rotation, the
/// still part after.
type RotationStep = (Option<StillWindow>, RotationWindow, Option<StillWindow>);

/// Where a rotation turned: the table's angles before and after, the
/// board's angle, the sign from table to board angle, the angle history.
struct Turn {
    before: [f64; 3],
    after: [f64; 3],
    board_angle: f64,
    sign: f64,
    delta: f64,
    history: RotationHistory,
}

impl Step<'_> {
    fn mark(&self, label: MarkLabel) -> Result<f64, DatasetError> {
        self.rec
            .mark(label)
            .map(|m| m.t_ms as f64)
            .ok_or(DatasetError::MissingMark {
                step: self.rec.index,
                name: self.rec.name.clone(),
                label,
            })
    }

    fn not_still(&self, detail: String) -> DatasetError {
        DatasetError::NotStill {
            step: self.rec.index,
            name: self.rec.name.clone(),
            detail,
        }
    }

    fn at_rest(&self, end: &'static str, detail: String) -> DatasetError {
        DatasetError::NotAtRest {
            step: self.rec.index,
            name: self.rec.name.clone(),
            end,
            detail,
        }
    }

    fn empty(&self) -> DatasetError {
        DatasetError::EmptyWindow {
            serial: self.serial.to_string(),
            step: self.rec.index,
            name: self.rec.name.clone(),
        }
    }

    fn mismatch(&self, detail: String) -> DatasetError {
        DatasetError::RotationMismatch {
            step: self.rec.index,
            name: self.rec.name.clone(),
            detail,
        }
    }

    /// The still window over [t0, t1] (controller ms) at `angles`, `None`
    /// if no chip has a sample there.
    fn still_window(
        &self,
        name: String,
        angles: [f64; 3],
        t0_ms: f64,
        t1_ms: f64,
    ) -> Result<Option<StillWindow>, DatasetError> {
        let map = &self.map;
        let cut = self
            .conv
            .cut(self.frames, map.board_us(t0_ms), map.board_us(t1_ms));
        if cut.chips.iter().all(|c| c.is_empty() && c.invalid == 0) {
            return Ok(None);
        }
        let m = self.table.motion(&TableState::at_rest(angles), self.site);
        Ok(Some(StillWindow {
            step: self.rec.index,
            name,
            purpose: self.rec.purpose,
            angles_deg: angles,
            c_n_b: m.c_n_b,
            f_centre_b_mps2: m.f_centre_b,
            omega_b_dps: m.omega_ib_b_dps(),
            f_chip_b_mps2: self
                .positions
                .iter()
                .map(|r| m.specific_force_at(r))
                .collect(),
            t0_us: cut.t0_us,
            t1_us: cut.t1_us,
            chips: cut.chips,
            lost_frames: cut.lost,
        }))
    }

    /// A still step: its window, checked still and in its pose.
    fn still_step(&self, angles_deg: &[f64; 3]) -> Result<StillWindow, DatasetError> {
        let rec = self.rec;
        let (t0, t1) = (
            self.mark(MarkLabel::StepStart)?,
            self.mark(MarkLabel::StepEnd)?,
        );
        let angles = check_table_still(&rec.samples, t0, t1, (&[], 0.0))
            .map_err(|d| self.not_still(d))?
            .unwrap_or(*angles_deg);
        let w = self
            .still_window(rec.name.clone(), angles, t0, t1)?
            .ok_or_else(|| self.empty())?;
        check_gyro_still(&w.chips).map_err(|d| self.not_still(d))?;
        check_pose(&w).map_err(|detail| DatasetError::WrongPose {
            step: rec.index,
            name: rec.name.clone(),
            detail,
        })?;
        Ok(w)
    }

    /// Where the table stood before and after a rotation (checked at rest
    /// there and turned by the commanded angle) and when it turned.
    fn turn(&self, s0: f64, m0: f64, m1: f64, s1: f64) -> Result<Turn, DatasetError> {
        let rec = self.rec;
        let StepKind::Rotation {
            table_axis,
            table_angle_deg,
            board_angle_deg,
            rate_dps,
            acc_dps2,
            start_angles_deg,
            ..
        } = &rec.kind
        else {
            unreachable!("turn() is only called for rotation steps");
        };
        let before = check_table_still(&rec.samples, s0, m0, (&[s0, m0], *acc_dps2))
            .map_err(|d| self.at_rest("start", d))?
            .unwrap_or(*start_angles_deg);
        let k = *table_axis as usize - 1;
        let mut after_cmd = before;
        after_cmd[k] += table_angle_deg;
        let after = check_table_still(&rec.samples, m1, s1, (&[m1], *acc_dps2))
            .map_err(|d| self.at_rest("end", d))?
            .unwrap_or(after_cmd);
        let delta = after[k] - before[k];
        if (delta - table_angle_deg).abs() > ROTATION_ANGLE_TOL_DEG {
            return Err(self.mismatch(format!(
                "table axis {table_axis} turned {delta:.4} deg, {table_angle_deg} deg were commanded"
            )));
        }
        // The board turns about its axis by the table's angle times
        // the sign the plan resolved (board angle / table angle).
        let sign = if board_angle_deg * table_angle_deg < 0.0 {
            -1.0
        } else {
            1.0
        };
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
        Ok(Turn {
            before,
            after,
            board_angle: delta * sign,
            sign,
            delta,
            history: RotationHistory {
                before,
                axis_index: k,
                profile,
                start_s,
            },
        })
    }

    /// A rotation step: the rotation window with its truth, and the still
    /// parts of the step outside it, all checked.
    fn rotation_step(&self, limits: &GapLimits) -> Result<RotationStep, DatasetError> {
        let rec = self.rec;
        let StepKind::Rotation {
            board_axis,
            rate_dps,
            ..
        } = &rec.kind
        else {
            unreachable!("rotation_step() is only called for rotation steps");
        };
        let s0 = self.mark(MarkLabel::StepStart)?;
        let m0 = self.mark(MarkLabel::MotionStart)?;
        let m1 = self.mark(MarkLabel::MotionEnd)?;
        let s1 = self.mark(MarkLabel::StepEnd)?;
        let margin_ms = ROTATION_MARGIN_S * 1000.0;
        let w0 = (m0 - margin_ms).max(s0);
        let w1 = (m1 + margin_ms).min(s1);
        let turn = self.turn(s0, m0, m1, s1)?;
        let (history, map) = (&turn.history, &self.map);
        let (table, site) = (self.table, self.site);
        let cut = self
            .conv
            .cut(self.frames, map.board_us(w0), map.board_us(w1));
        if cut.chips.iter().all(|c| c.is_empty()) {
            return Err(self.empty());
        }
        let to_ctrl_s = |b_us: u64| (b_us as f64 - map.offset_us) / map.scale / 1000.0;
        let (c0, c1) = (to_ctrl_s(cut.t0_us), to_ctrl_s(cut.t1_us));
        let earth = history.earth_integral(table, site, c0, c1);
        let f_integral_chip_b = force_integrals(history, table, site, self.positions, c0, c1);
        let theta_earth_deg = earth.map(f64::to_degrees);
        let theta_true_deg = board_axis.vector() * turn.board_angle + theta_earth_deg;
        // The truth of every output period, from the same trajectory:
        // what a series that misses the period did not see.
        let board_per_table = board_axis.vector() * turn.sign;
        let mut sample_truth = Vec::with_capacity(cut.grid_us.len());
        let (mut prev_c, mut prev_d) = (c0, history.displacement_deg(c0));
        for &t in &cut.grid_us {
            let c = to_ctrl_s(t);
            let d = history.displacement_deg(c);
            let e = history
                .earth_integral(table, site, prev_c, c)
                .map(f64::to_degrees);
            sample_truth.push(SampleTruth {
                t_us: t,
                theta_deg: board_per_table * (d - prev_d) + e,
                earth_deg: e,
            });
            (prev_c, prev_d) = (c, d);
        }
        let bp = history.breakpoints();
        let profile = &history.profile;
        let constant_rate = (profile.cruise_s > 0.0).then(|| {
            let e = history.earth_integral(table, site, bp[1], bp[2]);
            let rate = board_axis.vector() * profile.peak_dps * turn.delta.signum() * turn.sign
                + e.map(f64::to_degrees) / profile.cruise_s;
            let b = |t_s: f64| map.board_us(t_s * 1000.0).round().max(0.0) as u64;
            (b(bp[1]), b(bp[2]), rate)
        });
        let dt_s = self.conv.period_us as f64 / map.scale / 1000.0;
        // The still parts outside the window.
        let still_before =
            self.still_window(format!("{} (still before)", rec.name), turn.before, s0, w0)?;
        let still_after =
            self.still_window(format!("{} (still after)", rec.name), turn.after, w1, s1)?;
        for (end, w) in [("start", &still_before), ("end", &still_after)] {
            if let Some(w) = w {
                check_gyro_still(&w.chips).map_err(|d| self.at_rest(end, d))?;
            }
        }
        let window = RotationWindow {
            step: rec.index,
            name: rec.name.clone(),
            purpose: rec.purpose,
            board_axis: *board_axis,
            board_angle_deg: turn.board_angle,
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
                    serial: self.serial.to_string(),
                    step: rec.index,
                    name: rec.name.clone(),
                    lost: cut.lost,
                    detail,
                });
            }
        }
        check_rotation_ends(&window.chips, &still_before, &still_after)
            .map_err(|(end, d)| self.at_rest(end, d))?;
        check_rotation_angle(&window, &still_before, &still_after).map_err(|d| self.mismatch(d))?;
        Ok((still_before, window, still_after))
    }
}
