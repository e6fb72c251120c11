//! Exact axis motion for the simulator: piecewise constant-acceleration
//! segments (a trapezoidal or triangular profile is three of them), planned
//! in closed form from any starting position and velocity.
//!
//! Times are seconds since the simulated power-up, angles degrees, rates
//! deg/s, accelerations deg/s^2.

/// One constant-acceleration piece: from `t0` (inclusive) to `t1` (exclusive,
/// may be infinite), starting at `p0` with `v0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seg {
    pub t0: f64,
    pub t1: f64,
    pub p0: f64,
    pub v0: f64,
    pub a: f64,
}

impl Seg {
    pub fn rest(t0: f64, p: f64) -> Seg {
        Seg {
            t0,
            t1: f64::INFINITY,
            p0: p,
            v0: 0.0,
            a: 0.0,
        }
    }
    pub fn is_rest(&self) -> bool {
        self.v0 == 0.0 && self.a == 0.0
    }
    /// (position, rate, acceleration) at `t` (extrapolated outside the piece).
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        let dt = t - self.t0;
        (
            self.p0 + self.v0 * dt + 0.5 * self.a * dt * dt,
            self.v0 + self.a * dt,
            self.a,
        )
    }
    fn end(&self) -> (f64, f64) {
        let (p, v, _) = self.at(self.t1);
        (p, v)
    }
}

/// One axis' motion over time: contiguous segments, the last one open-ended.
/// Planning replaces everything after "now" and keeps the past, so the
/// trajectory of the last moments can still be asked for exactly.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    segs: Vec<Seg>,
}

impl Track {
    pub fn new(t0: f64, p: f64) -> Track {
        Track {
            segs: vec![Seg::rest(t0, p)],
        }
    }

    fn index_at(&self, t: f64) -> usize {
        // Segments are few (a handful per move plus a short history).
        self.segs.iter().rposition(|s| s.t0 <= t).unwrap_or(0)
    }

    pub fn seg_at(&self, t: f64) -> &Seg {
        &self.segs[self.index_at(t)]
    }

    /// (position, rate, acceleration) at `t`.
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        let s = self.seg_at(t);
        if s.is_rest() {
            (s.p0, 0.0, 0.0)
        } else {
            s.at(t)
        }
    }

    /// Moving at `t`: not in a rest piece.
    pub fn moving_at(&self, t: f64) -> bool {
        !self.seg_at(t).is_rest()
    }

    /// The last piece (open-ended).
    pub fn last(&self) -> &Seg {
        self.segs.last().expect("a track is never empty")
    }

    /// When the current plan comes to rest for good (`None` if it never does).
    pub fn rest_from(&self) -> Option<f64> {
        let l = self.last();
        l.is_rest().then_some(l.t0)
    }

    /// Replace the plan from `t` on by `plan` (which must start at `t`).
    pub fn replan(&mut self, t: f64, plan: Vec<Seg>) {
        let i = self.index_at(t);
        self.segs.truncate(i + 1);
        if self.segs[i].t0 >= t {
            self.segs.pop();
        } else {
            self.segs[i].t1 = t;
        }
        self.segs.extend(plan);
    }

    /// Forget pieces that ended before `t` (at least one piece stays).
    pub fn forget_before(&mut self, t: f64) {
        let n = self.segs.iter().take_while(|s| s.t1 < t).count();
        let n = n.min(self.segs.len() - 1);
        self.segs.drain(..n);
    }

    /// Pieces overlapping (ta, tb], clipped.
    fn pieces(&self, ta: f64, tb: f64) -> impl Iterator<Item = (Seg, f64, f64)> + '_ {
        self.segs.iter().filter_map(move |s| {
            let lo = s.t0.max(ta);
            let hi = s.t1.min(tb);
            (hi > lo && !s.is_rest()).then_some((*s, lo, hi))
        })
    }

    /// Monotonic sub-pieces of (ta, tb]: (seg, t_lo, t_hi, p_lo, p_hi).
    fn monotonic(&self, ta: f64, tb: f64) -> Vec<(Seg, f64, f64, f64, f64)> {
        let mut out = Vec::new();
        for (s, lo, hi) in self.pieces(ta, tb) {
            let mut cuts = vec![lo];
            if s.a != 0.0 {
                let tz = s.t0 - s.v0 / s.a;
                if tz > lo && tz < hi {
                    cuts.push(tz);
                }
            }
            cuts.push(hi);
            for w in cuts.windows(2) {
                out.push((s, w[0], w[1], s.at(w[0]).0, s.at(w[1]).0));
            }
        }
        out
    }

    /// First time in (ta, tb] the position reaches `level` (`None` if never).
    pub fn first_reach(&self, ta: f64, tb: f64, level: f64) -> Option<f64> {
        for (s, lo, hi, plo, phi) in self.monotonic(ta, tb) {
            let (mn, mx) = if plo <= phi { (plo, phi) } else { (phi, plo) };
            if level >= mn && level <= mx && plo != level {
                return Some(solve_time(&s, lo, hi, level));
            }
        }
        None
    }

    /// Every time in (ta, tb] at which floor(position / step) changes, with
    /// the new index, given the index `k` at `ta`. Returns the index at `tb`.
    pub fn floor_crossings(
        &self,
        ta: f64,
        tb: f64,
        step: f64,
        mut k: i64,
        out: &mut Vec<f64>,
    ) -> i64 {
        for (s, lo, hi, _plo, phi) in self.monotonic(ta, tb) {
            let k_end = (phi / step).floor() as i64;
            if k_end > k {
                for j in k + 1..=k_end {
                    out.push(solve_time(&s, lo, hi, j as f64 * step));
                }
            } else if k_end < k {
                // Going down, floor changes to j-1 as the position drops below j*step.
                for j in (k_end + 1..=k).rev() {
                    out.push(solve_time(&s, lo, hi, j as f64 * step));
                }
            }
            k = k_end;
        }
        k
    }
}

/// The time in [lo, hi] at which `s` reaches `level` (monotonic there).
fn solve_time(s: &Seg, lo: f64, hi: f64, level: f64) -> f64 {
    let c = s.p0 - level;
    let (x_lo, x_hi) = (lo - s.t0, hi - s.t0);
    let pick = |x: f64| x.is_finite() && x >= x_lo - 1e-9 && x <= x_hi + 1e-9;
    let x = if s.a.abs() < 1e-12 {
        -c / s.v0
    } else {
        // 0.5 a x^2 + v0 x + c = 0, the numerically stable pair of roots.
        let disc = (s.v0 * s.v0 - 2.0 * s.a * c).max(0.0);
        let sign = if s.v0 >= 0.0 { 1.0 } else { -1.0 };
        let q = -0.5 * (s.v0 + sign * disc.sqrt());
        let r1 = q / (0.5 * s.a);
        let r2 = if q != 0.0 { c / q } else { r1 };
        match (pick(r1), pick(r2)) {
            (true, true) => r1.min(r2),
            (true, false) => r1,
            (false, true) => r2,
            // Rounding at a piece boundary: the nearer end.
            _ => {
                if (s.at(lo).0 - level).abs() < (s.at(hi).0 - level).abs() {
                    x_lo
                } else {
                    x_hi
                }
            }
        }
    };
    s.t0 + x.clamp(x_lo, x_hi)
}

/// Distances below this are "there" (deg).
const EPS_DEG: f64 = 1e-9;

/// Stop from (p, v) with deceleration `acc` (deg/s^2), then rest.
pub fn plan_stop(t: f64, p: f64, v: f64, acc: f64) -> Vec<Seg> {
    if v == 0.0 {
        return vec![Seg::rest(t, p)];
    }
    let dt = v.abs() / acc;
    let s = Seg {
        t0: t,
        t1: t + dt,
        p0: p,
        v0: v,
        a: -v.signum() * acc,
    };
    let (pe, _) = s.end();
    vec![s, Seg::rest(t + dt, pe)]
}

/// Change the rate from v to `r` with `acc`, then keep `r` for ever.
pub fn plan_rate(t: f64, p: f64, v: f64, r: f64, acc: f64) -> Vec<Seg> {
    let mut out = Vec::new();
    let mut t = t;
    let mut p = p;
    if v != r {
        let dt = (r - v).abs() / acc;
        let s = Seg {
            t0: t,
            t1: t + dt,
            p0: p,
            v0: v,
            a: (r - v).signum() * acc,
        };
        p = s.end().0;
        t += dt;
        out.push(s);
    }
    out.push(if r == 0.0 {
        Seg::rest(t, p)
    } else {
        Seg {
            t0: t,
            t1: f64::INFINITY,
            p0: p,
            v0: r,
            a: 0.0,
        }
    });
    out
}

/// Move from (p, v) to rest at `target` with peak rate `vmax` and
/// acceleration `acc`: stop first if the target cannot be reached without
/// overshooting, then a trapezoid (or triangle) ending exactly at `target`.
pub fn plan_move(t: f64, p: f64, v: f64, target: f64, vmax: f64, acc: f64) -> Vec<Seg> {
    let mut b = Builder {
        out: Vec::new(),
        t,
        p,
        v,
    };
    let d = target - p;
    if d.abs() <= EPS_DEG && v == 0.0 {
        b.out.push(Seg::rest(t, target));
        return b.out;
    }
    let dir = if d != 0.0 { d.signum() } else { v.signum() };
    let stop_dist = v * v / (2.0 * acc);
    let u = v * dir;
    if u < 0.0 || stop_dist > d.abs() + EPS_DEG {
        // Moving away, or too fast to stop in time: come to rest first.
        b.piece(v.abs() / acc, -v.signum() * acc);
        let (t1, p1) = (b.t, b.p);
        b.out.extend(plan_move(t1, p1, 0.0, target, vmax, acc));
        return b.out;
    }
    let dist = d.abs();
    if v == 0.0 {
        // From rest: the core's one trapezoid, so the simulated table, the
        // plan's durations and the data set's windows agree to the bit.
        let tr = procedures::profile::Trapezoid::new(dist, vmax, acc);
        b.piece(tr.ramp_s, dir * acc);
        b.v = dir * tr.peak_dps;
        if tr.cruise_s > 0.0 {
            b.piece(tr.cruise_s, 0.0);
            b.v = dir * tr.peak_dps;
        }
        b.piece(tr.ramp_s, -dir * acc);
        let t_end = b.t;
        b.out.push(Seg::rest(t_end, target));
        return b.out;
    }
    // Already turning towards the target: speed up, cruise, or slow down
    // from the present rate (a trapezoid whose first ramp starts at `u`).
    let u = u.max(0.0);
    let d1 = (vmax * vmax - u * u).abs() / (2.0 * acc);
    let d3 = vmax * vmax / (2.0 * acc);
    let (vpeak, cruise) = if u > vmax || d1 + d3 <= dist {
        (vmax, (dist - d1 - d3).max(0.0))
    } else {
        (((2.0 * acc * dist + u * u) / 2.0).sqrt().max(u), 0.0)
    };
    b.piece((vpeak - u).abs() / acc, (vpeak - u).signum() * dir * acc);
    b.v = dir * vpeak;
    if cruise > 0.0 {
        b.piece(cruise / vpeak, 0.0);
        b.v = dir * vpeak;
    }
    b.piece(vpeak / acc, -dir * acc);
    let t_end = b.t;
    b.out.push(Seg::rest(t_end, target));
    b.out
}

/// Appends pieces, carrying the state from one to the next.
struct Builder {
    out: Vec<Seg>,
    t: f64,
    p: f64,
    v: f64,
}

impl Builder {
    fn piece(&mut self, dt: f64, a: f64) {
        if dt <= 0.0 {
            return;
        }
        let s = Seg {
            t0: self.t,
            t1: self.t + dt,
            p0: self.p,
            v0: self.v,
            a,
        };
        let (pe, ve) = s.end();
        self.out.push(s);
        self.t += dt;
        self.p = pe;
        self.v = if ve.abs() < 1e-9 { 0.0 } else { ve };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(plan: Vec<Seg>) -> Track {
        let mut tr = Track::new(0.0, 0.0);
        let t0 = plan[0].t0;
        tr.replan(t0, plan);
        tr
    }

    #[test]
    fn manual_four_turns_take_54_s() {
        // PROF 30 5, MOVR -1440: 6 s ramps of 90 deg each, 42 s cruise.
        let tr = run(plan_move(10.0, 0.0, 0.0, -1440.0, 30.0, 5.0));
        assert_eq!(tr.rest_from(), Some(64.0));
        let (p, v, a) = tr.at(11.0);
        assert_eq!((p, v, a), (-2.5, -5.0, -5.0));
        assert!((tr.at(16.0).0 + 90.0).abs() < 1e-9);
        assert_eq!(tr.at(40.0).1, -30.0);
        assert_eq!(tr.at(64.0), (-1440.0, 0.0, 0.0));
        assert_eq!(tr.at(100.0).0, -1440.0);
    }

    /// The simulated table's move from rest is the core's trapezoid: its
    /// ramps and cruise are the core's own numbers (the end time differs from
    /// the plan's duration only by the order of three additions), and the
    /// angle and rate along the way are the synthetic data's.
    #[test]
    fn a_move_from_rest_is_the_cores_trapezoid() {
        use procedures::plan::profile_duration_s;
        use procedures::synth::Trapezoid;
        for (dist, vmax, acc) in [
            (-1440.0, 30.0, 5.0),
            (90.0, 120.0, 180.0),
            (10.0, 30.0, 5.0),
            (180.0, 90.0, 90.0),
            (0.37, 100.0, 50.0),
        ] {
            let t0 = 3.25;
            let tr = run(plan_move(t0, 0.0, 0.0, dist, vmax, acc));
            let end = tr.rest_from().expect("comes to rest") - t0;
            let core = Trapezoid::new(dist, vmax, acc);
            assert!(
                (end - core.duration_s()).abs() < 1e-12,
                "{dist} {vmax} {acc}"
            );
            assert_eq!(core.duration_s(), profile_duration_s(dist, vmax, acc));
            for k in 0..=40 {
                let tau = core.duration_s() * k as f64 / 40.0;
                let (p, r, _) = tr.at(t0 + tau);
                let (pc, rc, _) = core.eval(tau);
                assert!((p - pc).abs() < 1e-9, "{dist} at {tau}: {p} vs {pc}");
                assert!((r - rc).abs() < 1e-9, "{dist} at {tau}: {r} vs {rc}");
            }
            assert_eq!(tr.at(t0 + core.duration_s() + 1.0).0, dist);
        }
    }

    #[test]
    fn triangle_and_overshoot() {
        // 10 deg at 30 dps / 5 dps^2: no cruise, peak sqrt(50).
        let tr = run(plan_move(0.0, 0.0, 0.0, 10.0, 30.0, 5.0));
        let end = tr.rest_from().unwrap();
        assert!((end - 2.0 * 50f64.sqrt() / 5.0).abs() < 1e-12);
        // Moving at 30 dps towards a target 10 deg ahead: must stop (90 deg) and come back.
        let tr = run(plan_move(0.0, 0.0, 30.0, 10.0, 30.0, 5.0));
        let (p, v, _) = tr.at(6.0);
        assert!((p - 90.0).abs() < 1e-9 && v.abs() < 1e-9);
        assert_eq!(tr.at(1000.0).0, 10.0);
        // Moving away.
        let tr = run(plan_move(0.0, 0.0, -10.0, 10.0, 30.0, 5.0));
        assert_eq!(tr.at(1000.0).0, 10.0);
        let max_p = (0..2000)
            .map(|i| tr.at(i as f64 * 0.01).0)
            .fold(f64::MIN, f64::max);
        assert!(max_p <= 10.0 + 1e-9);
    }

    #[test]
    fn rate_and_stop() {
        let tr = run(plan_rate(0.0, 0.0, 0.0, 30.0, 5.0));
        assert_eq!(tr.at(6.0), (90.0, 30.0, 0.0));
        assert_eq!(tr.at(7.0).0, 120.0);
        let mut tr = tr;
        let (p, v, _) = tr.at(7.0);
        tr.replan(7.0, plan_stop(7.0, p, v, 200.0));
        assert_eq!(tr.rest_from(), Some(7.15));
        assert!((tr.at(8.0).0 - (120.0 + 30.0 * 0.15 / 2.0)).abs() < 1e-9);
        // History is kept.
        assert_eq!(tr.at(6.0).0, 90.0);
    }

    #[test]
    fn crossings() {
        let tr = run(plan_rate(0.0, 0.0, 0.0, 10.0, 1e9));
        let mut out = Vec::new();
        let k = tr.floor_crossings(0.0, 1.05, 1.0, 0, &mut out);
        assert_eq!(k, 10);
        assert_eq!(out.len(), 10);
        assert!((out[4] - 0.5).abs() < 1e-6);
        let tr = run(plan_move(0.0, 0.0, 0.0, 100.0, 30.0, 5.0));
        let t = tr.first_reach(0.0, 100.0, 50.0).unwrap();
        assert!((tr.at(t).0 - 50.0).abs() < 1e-9);
        assert!(tr.first_reach(0.0, 100.0, 150.0).is_none());
        // Downwards.
        let tr = run(plan_rate(0.0, 0.5, 0.0, -10.0, 1e9));
        let mut out = Vec::new();
        let k = tr.floor_crossings(0.0, 0.26, 1.0, 0, &mut out);
        assert_eq!(k, -3);
        assert_eq!(out.len(), 3);
        assert!((out[0] - 0.05).abs() < 1e-6);
    }
}
