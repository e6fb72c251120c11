//! The checks of the windows: the table at rest where the step says so,
//! the gyros still, the board in its pose, a rotation's ends at rest and
//! its angle the commanded one; and the limits they apply.

use super::windows::{ChipSeries, RotationWindow, StillWindow};
use crate::timeline::TableSample;
use nalgebra::Vector3;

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
pub(super) const ROTATION_ANGLE_TOL_DEG: f64 = 0.01;
/// Time at the ends of a rotation window checked against the still data, s.
const END_CHECK_S: f64 = 0.25;

pub(super) fn median(mut v: Vec<f64>) -> Option<f64> {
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

pub(super) fn mean3(v: &[Vector3<f64>]) -> Vector3<f64> {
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

pub(super) fn check_gyro_still(chips: &[ChipSeries]) -> Result<(), String> {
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
pub(super) fn check_table_still(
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

/// Largest angle between the measured and the expected specific force in a
/// still window, deg: chips are within a degree or two of nominal, a board
/// held the wrong way round is off by 90 or 180.
pub const POSE_TOLERANCE_DEG: f64 = 10.0;

/// The accelerometers must see gravity where the pose puts it (median over
/// chips; chips reading nothing are left out).
pub(super) fn check_pose(w: &StillWindow) -> Result<(), String> {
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
pub(super) fn still_means(w: &Option<StillWindow>) -> Vec<Option<Vector3<f64>>> {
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
pub(super) fn check_rotation_ends(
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
pub(super) fn check_rotation_angle(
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
