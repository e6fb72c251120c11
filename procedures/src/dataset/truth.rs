//! The true inputs of a rotation window: the table's angle history through
//! the rotation (a trapezoid), and the Earth's rate and the specific force
//! integrated along it.

use crate::earth::Site;
use crate::kinematics::{TableGeometry, TableState};
use crate::synth::Trapezoid;
use nalgebra::Vector3;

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
pub(super) fn force_integrals(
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
pub(super) struct RotationHistory {
    pub(super) before: [f64; 3],
    pub(super) axis_index: usize,
    pub(super) profile: Trapezoid,
    pub(super) start_s: f64,
}

impl RotationHistory {
    pub(super) fn state(&self, t_s: f64) -> TableState {
        let (d, r, a) = self.profile.eval(t_s - self.start_s);
        let mut s = TableState::at_rest(self.before);
        s.pos_deg[self.axis_index] += d;
        s.rate_dps[self.axis_index] = r;
        s.acc_dps2[self.axis_index] = a;
        s
    }

    /// Breakpoints of the profile, controller s.
    pub(super) fn breakpoints(&self) -> [f64; 4] {
        let p = &self.profile;
        [
            self.start_s,
            self.start_s + p.ramp_s,
            self.start_s + p.ramp_s + p.cruise_s,
            self.start_s + p.duration_s(),
        ]
    }

    /// The table axis' displacement from `before` at `t_s` (controller s), deg.
    pub(super) fn displacement_deg(&self, t_s: f64) -> f64 {
        self.profile.eval(t_s - self.start_s).0
    }

    /// The Earth's rate integrated along the attitude history over [a, b]
    /// (controller s), board frame, rad.
    pub(super) fn earth_integral(
        &self,
        table: &TableGeometry,
        site: &Site,
        a: f64,
        b: f64,
    ) -> Vector3<f64> {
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
