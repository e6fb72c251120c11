//! What the executor records while it runs a plan: per step, the time marks
//! that place its boundaries on every board's clock, and the table's status
//! samples. Together with each board's captured frames this is everything the
//! solvers need; it is written to the run directory step by step.

use crate::board::SignedAxis;
use crate::device::{Mark, SampleFrame};
use serde::{Deserialize, Serialize};

/// What a step's data is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Purpose {
    /// Six-position accelerometer calibration (its still data also feeds the gyro bias).
    Accel,
    /// Rate (gyro) calibration.
    Gyro,
    /// Verification drive (never used by the solvers).
    Verify,
}

/// The kind of step, with what the table was told to do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StepKind {
    /// Hold still at a pose. Window: `StepStart`..`StepEnd` marks.
    Still {
        pose: String,
        /// Commanded axis angles, deg, indexed by axis number - 1.
        angles_deg: [f64; 3],
        /// The fixture after an operator remount (board to platform,
        /// roll/pitch/yaw deg); absent while the configured one holds.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        fixture_rpy_deg: Option<[f64; 3]>,
    },
    /// Turn about a board axis. Still before `MotionStart`, still after
    /// `MotionEnd`; the rotation happens between them.
    Rotation {
        /// The board axis turned about (right-handed, positive angle).
        board_axis: SignedAxis,
        /// The table axis that did it.
        table_axis: u8,
        /// Angle commanded on the table axis, deg (unwrapped).
        table_angle_deg: f64,
        /// Resulting rotation about `board_axis`, deg.
        board_angle_deg: f64,
        rate_dps: f64,
        acc_dps2: f64,
        /// Axis angles before the rotation, deg.
        start_angles_deg: [f64; 3],
        /// As for `Still`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        fixture_rpy_deg: Option<[f64; 3]>,
    },
    /// An operator action (remount on a one-axis table), no data.
    Operator {
        instruction: String,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        fixture_rpy_deg: Option<[f64; 3]>,
    },
    /// The chamber went to a temperature point and the chips soaked there
    /// (the table parked), no calibration data.
    Chamber {
        /// The calibration point (0-based); absent: the verification temperature.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        point: Option<usize>,
        setpoint_c: f64,
    },
}

/// Which boundary a mark sits on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MarkLabel {
    StepStart,
    MotionStart,
    MotionEnd,
    StepEnd,
}

/// A table state sample, controller time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TableSample {
    pub t_ms: u64,
    pub pos_deg: [f64; 3],
    pub rate_dps: [f64; 3],
}

/// One executed step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Position in the plan (0-based), stable across repeats and resumes.
    pub index: usize,
    /// Human name, e.g. `accel 3/6: +Y up`.
    pub name: String,
    pub purpose: Purpose,
    pub kind: StepKind,
    /// Which connection session of the run (a resume starts a new one; board
    /// clocks and mark numbers restart with it).
    pub session: u32,
    /// 1 for the first try, 2.. for repeats after a failed quality check.
    pub attempt: u32,
    pub marks: Vec<(MarkLabel, Mark)>,
    pub samples: Vec<TableSample>,
}

impl StepRecord {
    /// The fixture in force during this step, if a remount changed it.
    pub fn fixture_rpy_deg(&self) -> Option<[f64; 3]> {
        match &self.kind {
            StepKind::Still {
                fixture_rpy_deg, ..
            }
            | StepKind::Rotation {
                fixture_rpy_deg, ..
            } => *fixture_rpy_deg,
            StepKind::Operator { .. } | StepKind::Chamber { .. } => None,
        }
    }

    /// Check what serde cannot: every number the solvers and checks use is
    /// finite and in range (a table axis 1..=3, positive rates), each mark
    /// appears once and in order, the status samples go forward in time. A
    /// record read back from disk passes this before anything indexes by it;
    /// the error names the field and its value.
    pub fn check(&self) -> Result<(), String> {
        let finite = |what: &str, v: &[f64]| -> Result<(), String> {
            match v.iter().find(|x| !x.is_finite()) {
                Some(x) => Err(format!("{what} {x} is not a finite number")),
                None => Ok(()),
            }
        };
        if self.attempt == 0 {
            return Err("attempt 0 (attempts count from 1)".into());
        }
        if let Some(f) = self.fixture_rpy_deg() {
            finite("fixture_rpy_deg", &f)?;
        }
        match &self.kind {
            StepKind::Still { angles_deg, .. } => finite("angles_deg", angles_deg)?,
            StepKind::Rotation {
                table_axis,
                table_angle_deg,
                board_angle_deg,
                rate_dps,
                acc_dps2,
                start_angles_deg,
                ..
            } => {
                if !(1..=3).contains(table_axis) {
                    return Err(format!(
                        "table_axis {table_axis} (a table axis is 1, 2 or 3)"
                    ));
                }
                finite("table_angle_deg", &[*table_angle_deg])?;
                finite("board_angle_deg", &[*board_angle_deg])?;
                finite("start_angles_deg", start_angles_deg)?;
                for (name, v) in [("rate_dps", *rate_dps), ("acc_dps2", *acc_dps2)] {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(format!("{name} {v} (must be a positive number)"));
                    }
                }
            }
            StepKind::Operator { .. } => {}
            StepKind::Chamber { setpoint_c, .. } => finite("setpoint_c", &[*setpoint_c])?,
        }
        let order = [
            MarkLabel::StepStart,
            MarkLabel::MotionStart,
            MarkLabel::MotionEnd,
            MarkLabel::StepEnd,
        ];
        let mut last: Option<(MarkLabel, u64)> = None;
        for label in order {
            let mut found = self.marks.iter().filter(|(l, _)| *l == label);
            let Some((_, m)) = found.next() else { continue };
            if found.next().is_some() {
                return Err(format!("mark {label:?} appears more than once"));
            }
            if let Some((before, t)) = last
                && m.t_ms < t
            {
                return Err(format!(
                    "mark {label:?} at {} ms is before mark {before:?} at {t} ms",
                    m.t_ms
                ));
            }
            last = Some((label, m.t_ms));
        }
        let mut t_prev = 0;
        for (i, s) in self.samples.iter().enumerate() {
            finite(&format!("samples[{i}].pos_deg"), &s.pos_deg)?;
            finite(&format!("samples[{i}].rate_dps"), &s.rate_dps)?;
            if s.t_ms < t_prev {
                return Err(format!(
                    "samples[{i}] at {} ms is before the sample ahead of it ({t_prev} ms)",
                    s.t_ms
                ));
            }
            t_prev = s.t_ms;
        }
        Ok(())
    }

    pub fn mark(&self, label: MarkLabel) -> Option<Mark> {
        self.marks
            .iter()
            .find(|(l, _)| *l == label)
            .map(|(_, m)| *m)
    }
}

/// A linear map from controller time (ms) to a board's clock (us), fitted to
/// Time-mark pulses seen by the board.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SyncMap {
    pub offset_us: f64,
    /// Board us per controller ms (1000 for clocks that agree).
    pub scale: f64,
    /// Worst residual of the fit, us.
    pub worst_residual_us: f64,
    pub pairs: usize,
}

/// SYNC IN pulses as the board saw them: (pulse count, board time us).
pub fn sync_pulses(frames: &[SampleFrame]) -> Vec<(u32, u64)> {
    let mut out = Vec::new();
    let mut last: Option<u32> = None;
    for f in frames {
        if let Some(prev) = last
            && f.sync_count != prev
            && f.sync_age_us != u32::MAX
        {
            out.push((f.sync_count, f.t_us.saturating_sub(f.sync_age_us as u64)));
        }
        last = Some(f.sync_count);
    }
    out
}

/// A stretch of one session's frames on one board clock, fitted to the
/// marks whose pulses it saw.
#[derive(Debug, Clone, PartialEq)]
pub struct ClockSegment {
    /// Frame indices of the session.
    pub range: std::ops::Range<usize>,
    pub map: SyncMap,
    /// The marks (by number) whose pulses fall in this segment.
    pub mark_nos: Vec<u32>,
}

/// Where a board's clock breaks within a session: a frame with status bit 3
/// (clock resynchronised) starts a new segment, and so does a clock that
/// steps back (a board that resynchronised without saying so).
pub fn clock_breaks(frames: &[SampleFrame]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..frames.len() {
        let f = &frames[i];
        if f.status & crate::device::frame_status::CLOCK_RESYNC != 0 || f.t_us < frames[i - 1].t_us
        {
            out.push(start..i);
            start = i;
        }
    }
    if !frames.is_empty() {
        out.push(start..frames.len());
    }
    out
}

/// Fit every clock segment of a session that saw at least one of its marks
/// (`marks`: every mark of the session; `count_before` as for
/// [`SyncMap::fit`]). Mark pulses are counted across segments, so each
/// segment's fit takes exactly the marks issued while it ran.
pub fn clock_segments(
    marks: &[Mark],
    frames: &[SampleFrame],
    count_before: u32,
) -> Vec<ClockSegment> {
    let Some(first_no) = marks.iter().map(|m| m.no).min() else {
        return Vec::new();
    };
    clock_breaks(frames)
        .into_iter()
        .filter_map(|range| {
            let pulses = sync_pulses(&frames[range.clone()]);
            let map = SyncMap::fit(marks, &pulses, count_before)?;
            let mark_nos = marks
                .iter()
                .filter(|m| {
                    let want = count_before.wrapping_add(m.no - first_no + 1);
                    pulses.iter().any(|(c, _)| *c == want)
                })
                .map(|m| m.no)
                .collect();
            Some(ClockSegment {
                range,
                map,
                mark_nos,
            })
        })
        .collect()
}

/// The clock segment of a step: the one that saw its marks, all of them;
/// `None` when they fall in different segments (the board clock was
/// resynchronised during the step). With one segment (no resync), that one,
/// even for a step none of whose pulses were seen.
pub fn step_segment<'a>(
    segments: &'a [ClockSegment],
    rec: &StepRecord,
) -> Option<&'a ClockSegment> {
    let mut found: Option<&ClockSegment> = None;
    for (_, m) in &rec.marks {
        if let Some(s) = segments.iter().find(|s| s.mark_nos.contains(&m.no)) {
            match found {
                Some(f) if f.range != s.range => return None,
                _ => found = Some(s),
            }
        }
    }
    match (found, segments) {
        (Some(s), _) => Some(s),
        (None, [only]) => Some(only),
        _ => None,
    }
}

impl SyncMap {
    /// Fit from marks (in issue order) and the board's pulses. `count_before`
    /// is the board's `sync_count` before the first mark of the session: mark
    /// k (1-based within the session) is pulse `count_before + k`.
    pub fn fit(marks: &[Mark], pulses: &[(u32, u64)], count_before: u32) -> Option<SyncMap> {
        let first_no = marks.iter().map(|m| m.no).min()?;
        let mut pairs = Vec::new();
        for m in marks {
            let want = count_before.wrapping_add(m.no - first_no + 1);
            if let Some((_, t)) = pulses.iter().find(|(c, _)| *c == want) {
                pairs.push((m.t_ms as f64, *t as f64));
            }
        }
        if pairs.is_empty() {
            return None;
        }
        let n = pairs.len() as f64;
        let (mx, my) = pairs
            .iter()
            .fold((0.0, 0.0), |(a, b), (x, y)| (a + x / n, b + y / n));
        let sxx: f64 = pairs.iter().map(|(x, _)| (x - mx).powi(2)).sum();
        let sxy: f64 = pairs.iter().map(|(x, y)| (x - mx) * (y - my)).sum();
        let scale = if pairs.len() >= 2 && sxx > 1e6 {
            sxy / sxx
        } else {
            1000.0
        };
        let offset_us = my - scale * mx;
        let worst_residual_us = pairs
            .iter()
            .map(|(x, y)| (y - (offset_us + scale * x)).abs())
            .fold(0.0, f64::max);
        Some(SyncMap {
            offset_us,
            scale,
            worst_residual_us,
            pairs: pairs.len(),
        })
    }

    /// Board time (us) of a controller time (ms).
    pub fn board_us(&self, t_ms: f64) -> f64 {
        self.offset_us + self.scale * t_ms
    }
}
