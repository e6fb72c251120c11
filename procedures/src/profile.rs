//! The table's rest-to-rest move: a trapezoidal rate profile (constant
//! acceleration, cruise at the peak rate, constant deceleration), or a
//! triangle when the move is too short to reach the peak rate. The one
//! place its arithmetic lives: the plan's durations
//! ([`crate::plan::profile_duration_s`]), the synthetic data
//! ([`crate::synth`]), the windows of the data set and the simulated
//! table's motion all use it, so they cannot drift apart.
//!
//! Angles deg, rates deg/s, accelerations deg/s^2, times s.

/// One axis' trapezoidal move (the table's profile), relative to its start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    /// Signed distance, deg.
    pub dist_deg: f64,
    /// Cruise (peak) rate, deg/s, > 0.
    pub peak_dps: f64,
    pub acc_dps2: f64,
    /// Ramp time, s.
    pub ramp_s: f64,
    /// Constant-rate time, s.
    pub cruise_s: f64,
}

impl Trapezoid {
    pub fn new(dist_deg: f64, vel_dps: f64, acc_dps2: f64) -> Self {
        let d = dist_deg.abs();
        let (peak, ramp, cruise) = if d >= vel_dps * vel_dps / acc_dps2 {
            let ramp = vel_dps / acc_dps2;
            (vel_dps, ramp, (d - vel_dps * ramp) / vel_dps)
        } else {
            let peak = (d * acc_dps2).sqrt();
            (peak, peak / acc_dps2, 0.0)
        };
        Trapezoid {
            dist_deg,
            peak_dps: peak,
            acc_dps2,
            ramp_s: ramp,
            cruise_s: cruise,
        }
    }

    pub fn duration_s(&self) -> f64 {
        2.0 * self.ramp_s + self.cruise_s
    }

    /// (angle deg, rate deg/s, acceleration deg/s^2) at `tau` s after the start.
    pub fn eval(&self, tau: f64) -> (f64, f64, f64) {
        let s = self.dist_deg.signum();
        let (a, v, ta, tc) = (self.acc_dps2, self.peak_dps, self.ramp_s, self.cruise_s);
        let total = 2.0 * ta + tc;
        let (p, r, acc) = if tau <= 0.0 {
            (0.0, 0.0, 0.0)
        } else if tau < ta {
            (0.5 * a * tau * tau, a * tau, a)
        } else if tau < ta + tc {
            (0.5 * a * ta * ta + v * (tau - ta), v, 0.0)
        } else if tau < total {
            let td = total - tau;
            (self.dist_deg.abs() - 0.5 * a * td * td, a * td, -a)
        } else {
            (self.dist_deg.abs(), 0.0, 0.0)
        };
        (s * p, s * r, s * acc)
    }

    /// Time (s after the start) at which the move has covered `|angle|` deg.
    pub fn time_at(&self, angle_deg: f64) -> f64 {
        let d = angle_deg.abs().clamp(0.0, self.dist_deg.abs());
        let (a, v, ta, tc) = (self.acc_dps2, self.peak_dps, self.ramp_s, self.cruise_s);
        let d_ramp = 0.5 * a * ta * ta;
        if d <= d_ramp {
            (2.0 * d / a).sqrt()
        } else if d <= d_ramp + v * tc {
            ta + (d - d_ramp) / v
        } else {
            let rem = (self.dist_deg.abs() - d).max(0.0);
            2.0 * ta + tc - (2.0 * rem / a).sqrt()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_and_triangle_by_hand() {
        // 90 deg at 30 deg/s, 60 deg/s^2: 0.5 s ramps (7.5 deg each), 2.5 s cruise.
        let t = Trapezoid::new(90.0, 30.0, 60.0);
        assert_eq!((t.peak_dps, t.ramp_s, t.cruise_s), (30.0, 0.5, 2.5));
        assert_eq!(t.duration_s(), 3.5);
        assert_eq!(t.eval(0.25), (1.875, 15.0, 60.0));
        assert_eq!(t.eval(0.5), (7.5, 30.0, 0.0));
        assert_eq!(t.eval(3.5), (90.0, 0.0, 0.0));
        // 10 deg: the peak would need 15 deg of ramps, so a triangle to
        // sqrt(10 * 60) deg/s.
        let t = Trapezoid::new(-10.0, 30.0, 60.0);
        assert_eq!(t.cruise_s, 0.0);
        assert!((t.peak_dps - 600f64.sqrt()).abs() < 1e-12);
        let (p, r, _) = t.eval(t.duration_s() / 2.0);
        assert!((p + 5.0).abs() < 1e-12 && (r + t.peak_dps).abs() < 1e-12);
        assert_eq!(t.eval(t.duration_s() + 1.0).0, -10.0);
    }

    #[test]
    fn time_at_inverts_eval() {
        for (d, v, a) in [
            (90.0, 30.0, 60.0),
            (-10.0, 30.0, 60.0),
            (1440.0, 100.0, 50.0),
        ] {
            let t = Trapezoid::new(d, v, a);
            for k in 0..=20 {
                let tau = t.duration_s() * k as f64 / 20.0;
                let (p, _, _) = t.eval(tau);
                assert!((t.time_at(p) - tau).abs() < 1e-6, "{d} {v} {a} at {tau}");
            }
        }
    }
}
