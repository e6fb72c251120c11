//! Exact rate-table kinematics.
//!
//! Frames: NED `n` (fixed to the Earth); the table frame `t` (fixed to the
//! Earth: x along the table's reference direction, whose azimuth clockwise from
//! north is the configured heading; z up); the platform `p` carried by the
//! innermost axis; the board `b`, held on the platform by the fixture.
//!
//! A table is a gimbal chain listed outermost first. Each axis' unit vector is
//! fixed in the gimbal that carries it (expressed in its parent frame at zero
//! angle), and a positive angle turns right-handed about it, so
//! `C_t_p = R(u_outer, a_outer) ... R(u_inner, a_inner)`.
//!
//! Axis angles are always passed as `[f64; 3]` indexed by axis *number* - 1
//! (axis 1 is at index 0), degrees; unused entries are 0.

use crate::board::SignedAxis;
use crate::earth::Site;
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use serde::{Deserialize, Serialize};

/// Axis angles (deg), rates (deg/s) and accelerations (deg/s^2), indexed by axis number - 1.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TableState {
    pub pos_deg: [f64; 3],
    pub rate_dps: [f64; 3],
    pub acc_dps2: [f64; 3],
}

impl TableState {
    pub fn at_rest(pos_deg: [f64; 3]) -> Self {
        TableState {
            pos_deg,
            ..Default::default()
        }
    }
}

/// One axis of the gimbal chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GimbalAxis {
    /// The controller's axis number (1..=3).
    pub number: u8,
    /// Unit vector of the axis in its parent frame at zero angle.
    pub vector: [f64; 3],
    /// A continuous axis can turn without limit (needed for multi-turn rotations).
    #[serde(default = "default_true")]
    pub continuous: bool,
    /// Position limits of a limited axis, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limits_deg: Option<[f64; 2]>,
}

fn default_true() -> bool {
    true
}

/// The table as a gimbal chain, its heading and the fixture that holds the board.
#[derive(Debug, Clone, PartialEq)]
pub struct TableGeometry {
    /// Outermost first.
    pub chain: Vec<GimbalAxis>,
    /// Azimuth of the table's reference direction (table x), clockwise from north, degrees.
    pub heading_deg: f64,
    /// C_p_b: board to platform (identity: board z up, board x along platform x at zero angles).
    pub fixture: Rotation3<f64>,
}

/// Errors of kinematics and pose finding.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("pose {pose} cannot be reached on this {axes}-axis table{hint}")]
    Unreachable {
        pose: String,
        axes: usize,
        hint: String,
    },
    #[error(
        "rotation about board {axis} needs a continuous table axis along it; this {axes}-axis table has none in any reachable pose"
    )]
    NoRotationAxis { axis: SignedAxis, axes: usize },
    #[error("table geometry: {0}")]
    Geometry(String),
}

/// Board motion at one instant, everything the sensors see.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardMotion {
    /// C_n_b: board to NED.
    pub c_n_b: Rotation3<f64>,
    /// Angular rate of the board w.r.t. inertial space, board frame, rad/s (Earth rate included).
    pub omega_ib_b: Vector3<f64>,
    /// Inertial derivative of `omega_ib_b`, board frame, rad/s^2.
    pub omega_dot_ib_b: Vector3<f64>,
    /// Specific force at the board centre, board frame, m/s^2.
    pub f_centre_b: Vector3<f64>,
}

impl BoardMotion {
    /// Specific force at a point `r_b` (board frame, m) of the rigid board:
    /// f = f_0 + w_dot x r + w x (w x r).
    pub fn specific_force_at(&self, r_b: &Vector3<f64>) -> Vector3<f64> {
        let w = self.omega_ib_b;
        self.f_centre_b + self.omega_dot_ib_b.cross(r_b) + w.cross(&w.cross(r_b))
    }

    /// Angular rate in deg/s, board frame.
    pub fn omega_ib_b_dps(&self) -> Vector3<f64> {
        self.omega_ib_b.map(f64::to_degrees)
    }
}

fn rot(axis: &Vector3<f64>, angle_deg: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Unit::new_normalize(*axis), angle_deg.to_radians())
}

impl TableGeometry {
    /// The usual layout of a 1-, 2- or 3-axis rate table: axis 1 innermost
    /// about the platform normal (z), axis 2 about x carrying it, axis 3
    /// about z carrying both; every axis continuous, heading 0, the board
    /// square on the platform. A make whose table is built this way hands
    /// this out as its geometry.
    pub fn standard(axes: usize) -> Self {
        let z = [0.0, 0.0, 1.0];
        let x = [1.0, 0.0, 0.0];
        let ax = |number, vector| GimbalAxis {
            number,
            vector,
            continuous: true,
            limits_deg: None,
        };
        let chain = match axes {
            1 => vec![ax(1, z)],
            2 => vec![ax(2, x), ax(1, z)],
            _ => vec![ax(3, z), ax(2, x), ax(1, z)],
        };
        TableGeometry {
            chain,
            heading_deg: 0.0,
            fixture: Rotation3::identity(),
        }
    }

    /// Per axis number 1..3 (index n - 1): whether it turns without limit
    /// (an axis the table does not have counts as continuous).
    pub fn continuous_axes(&self) -> [bool; 3] {
        std::array::from_fn(|i| {
            self.chain
                .iter()
                .find(|a| a.number as usize == i + 1)
                .is_none_or(|a| a.continuous)
        })
    }

    pub fn axis_count(&self) -> usize {
        self.chain.len()
    }

    /// Check the chain: 1..3 axes, numbers 1..N each once, unit-ish vectors.
    pub fn validate(&self) -> Result<(), PoseError> {
        let n = self.chain.len();
        if !(1..=3).contains(&n) {
            return Err(PoseError::Geometry(format!(
                "a table has 1 to 3 axes, this one {n}"
            )));
        }
        let mut seen = [false; 3];
        for a in &self.chain {
            let k = a.number as usize;
            if k == 0 || k > n || seen[k - 1] {
                return Err(PoseError::Geometry(format!(
                    "axis numbers must be 1..{n}, each once (found {})",
                    a.number
                )));
            }
            seen[k - 1] = true;
            let v = Vector3::from(a.vector);
            if !(v.norm() > 0.5 && v.iter().all(|c| c.is_finite())) {
                return Err(PoseError::Geometry(format!(
                    "axis {} vector {:?} is not a direction",
                    a.number, a.vector
                )));
            }
            if let Some([lo, hi]) = a.limits_deg
                && lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less)
            {
                return Err(PoseError::Geometry(format!(
                    "axis {} limits {lo}..{hi} are empty",
                    a.number
                )));
            }
        }
        Ok(())
    }

    /// C_n_t: table to NED.
    pub fn c_n_t(&self) -> Rotation3<f64> {
        let h = self.heading_deg.to_radians();
        let x = Vector3::new(h.cos(), h.sin(), 0.0);
        let z = Vector3::new(0.0, 0.0, -1.0);
        let y = z.cross(&x);
        Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]))
    }

    /// C_t_p from the axis angles.
    pub fn c_t_p(&self, pos_deg: &[f64; 3]) -> Rotation3<f64> {
        self.chain.iter().fold(Rotation3::identity(), |acc, a| {
            acc * rot(&Vector3::from(a.vector), pos_deg[a.number as usize - 1])
        })
    }

    /// C_t_b: board to table.
    pub fn c_t_b(&self, pos_deg: &[f64; 3]) -> Rotation3<f64> {
        self.c_t_p(pos_deg) * self.fixture
    }

    /// C_n_b: board to NED.
    pub fn attitude(&self, pos_deg: &[f64; 3]) -> Rotation3<f64> {
        self.c_n_t() * self.c_t_b(pos_deg)
    }

    /// Direction of axis `number` in the table frame at the given angles
    /// (outer gimbals move the inner axes).
    pub fn axis_direction_t(&self, number: u8, pos_deg: &[f64; 3]) -> Vector3<f64> {
        let mut p = Rotation3::identity();
        for a in &self.chain {
            let u = Vector3::from(a.vector).normalize();
            if a.number == number {
                return p * u;
            }
            p *= rot(&u, pos_deg[a.number as usize - 1]);
        }
        Vector3::zeros()
    }

    /// Platform angular rate and its derivative w.r.t. the table, in the table
    /// frame (rad/s, rad/s^2).
    fn platform_rate_t(&self, s: &TableState) -> (Vector3<f64>, Vector3<f64>) {
        let mut p = Rotation3::identity();
        let mut omega = Vector3::zeros();
        let mut omega_dot = Vector3::zeros();
        for a in &self.chain {
            let k = a.number as usize - 1;
            let u = p * Vector3::from(a.vector).normalize();
            let rate = s.rate_dps[k].to_radians();
            let acc = s.acc_dps2[k].to_radians();
            // d/dt (P u rate) = P u acc + (omega_outer x P u) rate
            omega_dot += u * acc + omega.cross(&u) * rate;
            omega += u * rate;
            p *= rot(&Vector3::from(a.vector), s.pos_deg[k]);
        }
        (omega, omega_dot)
    }

    /// Everything the board experiences at table state `s` at `site`.
    pub fn motion(&self, s: &TableState, site: &Site) -> BoardMotion {
        let c_t_b = self.c_t_b(&s.pos_deg);
        let c_n_t = self.c_n_t();
        let c_n_b = c_n_t * c_t_b;
        let c_b_n = c_n_b.inverse();
        let (w_tb_t, wdot_tb_t) = self.platform_rate_t(s);
        let w_ie_n = site.earth_rate_ned_radps();
        let w_eb_n = c_n_t * w_tb_t;
        let omega_ib_b = c_b_n * (w_ie_n + w_eb_n);
        // Inertial derivative: d/dt|i w_eb = d/dt|e w_eb + w_ie x w_eb.
        let omega_dot_ib_b = c_b_n * (c_n_t * wdot_tb_t + w_ie_n.cross(&w_eb_n));
        BoardMotion {
            c_n_b,
            omega_ib_b,
            omega_dot_ib_b,
            f_centre_b: c_b_n * site.rest_specific_force_ned_mps2(),
        }
    }

    fn within_limits(&self, pos_deg: &[f64; 3]) -> bool {
        self.chain.iter().all(|a| match a.limits_deg {
            Some([lo, hi]) => {
                let v = pos_deg[a.number as usize - 1];
                v >= lo - 1e-9 && v <= hi + 1e-9
            }
            None => true,
        })
    }

    /// Find axis angles that minimise `cost`, starting from a coarse grid and
    /// refining by Gauss-Newton on the residual vector. Returns the best angles
    /// with a residual norm below `tol`, preferring small angles.
    fn solve_angles(&self, residual: &dyn Fn(&[f64; 3]) -> Vec<f64>, tol: f64) -> Option<[f64; 3]> {
        let n = self.chain.len();
        let grid: Vec<f64> = (-11..=12).map(|i| i as f64 * 15.0).collect();
        let norm = |r: &Vec<f64>| r.iter().map(|x| x * x).sum::<f64>().sqrt();
        let mut candidates: Vec<([f64; 3], f64)> = Vec::new();
        let total = grid.len().pow(n as u32);
        for idx in 0..total {
            let mut a = [0.0; 3];
            let mut rem = idx;
            for v in a.iter_mut().take(n) {
                *v = grid[rem % grid.len()];
                rem /= grid.len();
            }
            let c = norm(&residual(&a));
            candidates.push((a, c));
        }
        candidates.sort_by(|x, y| x.1.total_cmp(&y.1));
        let mut best: Option<([f64; 3], f64)> = None;
        for (start, _) in candidates.into_iter().take(24) {
            let mut a = start;
            for _ in 0..50 {
                let r = residual(&a);
                if norm(&r) < tol * 1e-3 {
                    break;
                }
                // Numerical Jacobian (deg).
                let h = 1e-6;
                let mut j = vec![vec![0.0; n]; r.len()];
                for k in 0..n {
                    let mut ap = a;
                    ap[k] += h;
                    let rp = residual(&ap);
                    for (row, (x1, x0)) in rp.iter().zip(&r).enumerate() {
                        j[row][k] = (x1 - x0) / h;
                    }
                }
                // Levenberg-Marquardt step on the normal equations.
                let mut jtj = nalgebra::DMatrix::<f64>::zeros(n, n);
                let mut jtr = nalgebra::DVector::<f64>::zeros(n);
                for (row, jr) in j.iter().enumerate() {
                    for p in 0..n {
                        jtr[p] += jr[p] * r[row];
                        for q in 0..n {
                            jtj[(p, q)] += jr[p] * jr[q];
                        }
                    }
                }
                for p in 0..n {
                    jtj[(p, p)] += 1e-9 + 1e-6 * jtj[(p, p)];
                }
                let Some(step) = jtj.lu().solve(&jtr) else {
                    break;
                };
                for k in 0..n {
                    a[k] -= step[k].clamp(-30.0, 30.0);
                }
            }
            // Wrap into (-180, 180] for the nicest command.
            for v in a.iter_mut().take(n) {
                *v = wrap180(*v);
                if v.abs() < 1e-9 {
                    *v = 0.0;
                }
                // Snap values within 1e-7 deg of a round number.
                let r = (*v * 1e4).round() / 1e4;
                if (r - *v).abs() < 1e-7 {
                    *v = r;
                }
            }
            let remapped = a;
            let c = norm(&residual(&remapped));
            if c < tol && self.within_limits(&remapped) {
                let size: f64 = remapped.iter().map(|x| x.abs()).sum();
                let better = match &best {
                    None => true,
                    Some((b, _)) => size < b.iter().map(|x| x.abs()).sum::<f64>() - 1e-6,
                };
                if better {
                    best = Some((remapped, c));
                }
            }
        }
        best.map(|b| b.0)
    }

    /// Axis angles that put board direction `up_b` up and, when given, board
    /// direction `ref_b` along the table's reference direction (table x).
    pub fn pose_angles(
        &self,
        up_b: &Vector3<f64>,
        ref_b: Option<&Vector3<f64>>,
        name: &str,
    ) -> Result<[f64; 3], PoseError> {
        let up = up_b.normalize();
        let rf = ref_b.map(|r| r.normalize());
        if let Some(r) = rf
            && up.dot(&r).abs() > 1e-6
        {
            return Err(PoseError::Unreachable {
                pose: name.into(),
                axes: self.axis_count(),
                hint: ": the reference direction must be perpendicular to the up direction".into(),
            });
        }
        let residual = |a: &[f64; 3]| -> Vec<f64> {
            let c = self.c_t_b(a);
            let mut r: Vec<f64> = (c * up - Vector3::z()).iter().copied().collect();
            if let Some(rv) = rf {
                r.extend((c * rv - Vector3::x()).iter().copied());
            }
            r
        };
        self.solve_angles(&residual, 1e-9).ok_or_else(|| {
            let hint = if self.axis_count() == 1 {
                ": a one-axis table only turns the board about the vertical; the operator must remount the board for this pose".to_string()
            } else if self.chain.iter().any(|a| a.limits_deg.is_some()) {
                ": it lies outside the axis limits".to_string()
            } else {
                String::new()
            };
            PoseError::Unreachable {
                pose: name.into(),
                axes: self.axis_count(),
                hint,
            }
        })
    }

    /// A pose and a continuous table axis that rotate the board about board
    /// axis `axis`. Prefers the rotated axis pointing up (needs a vertical
    /// table axis that can carry it). Returns (angles, table axis number,
    /// sign): commanding +x deg on that table axis turns the board by
    /// sign * x deg about `axis`.
    pub fn rotation_setup(&self, axis: SignedAxis) -> Result<([f64; 3], u8, f64), PoseError> {
        let e = axis.vector();
        let mut fallback = None;
        for want_up in [true, false] {
            for a in self.chain.iter().filter(|a| a.continuous) {
                let number = a.number;
                for sign in [1.0, -1.0] {
                    let residual = |ang: &[f64; 3]| -> Vec<f64> {
                        let d = self.axis_direction_t(number, ang);
                        let be = self.c_t_b(ang) * e;
                        let mut r: Vec<f64> = (be - d * sign).iter().copied().collect();
                        if want_up {
                            r.extend((be - Vector3::z()).iter().copied());
                        }
                        r
                    };
                    if let Some(ang) = self.solve_angles(&residual, 1e-9) {
                        if want_up {
                            return Ok((ang, number, sign));
                        }
                        if fallback.is_none() {
                            fallback = Some((ang, number, sign));
                        }
                    }
                }
            }
            if let Some(f) = fallback {
                return Ok(f);
            }
        }
        Err(PoseError::NoRotationAxis {
            axis,
            axes: self.axis_count(),
        })
    }
}

/// Wrap an angle into (-180, 180].
pub fn wrap180(deg: f64) -> f64 {
    let mut v = deg % 360.0;
    if v <= -180.0 {
        v += 360.0;
    } else if v > 180.0 {
        v -= 360.0;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    fn up_in_board(g: &TableGeometry, a: [f64; 3]) -> Vector3<f64> {
        g.c_t_b(&a).inverse() * Vector3::z()
    }

    #[test]
    fn standard_two_axis_poses_of_the_manual() {
        let g = TableGeometry::standard(2);
        // (a1, a2) -> [a1, a2, 0]
        let cases = [
            ([0.0, 0.0, 0.0], Vector3::z()),
            ([0.0, 180.0, 0.0], -Vector3::z()),
            ([0.0, 90.0, 0.0], Vector3::y()),
            ([0.0, -90.0, 0.0], -Vector3::y()),
            ([90.0, 90.0, 0.0], Vector3::x()),
            ([90.0, -90.0, 0.0], -Vector3::x()),
        ];
        for (a, up) in cases {
            assert!((up_in_board(&g, a) - up).norm() < 1e-12, "{a:?}");
        }
    }

    #[test]
    fn pose_finder_reaches_all_six_positions_on_two_axes() {
        let g = TableGeometry::standard(2);
        for ax in [
            SignedAxis::PZ,
            SignedAxis::NY,
            SignedAxis::NZ,
            SignedAxis::PY,
            SignedAxis::PX,
            SignedAxis::NX,
        ] {
            let a = g.pose_angles(&ax.vector(), None, &ax.to_string()).unwrap();
            assert!(
                (up_in_board(&g, a) - ax.vector()).norm() < 1e-9,
                "{ax} {a:?}"
            );
        }
    }

    #[test]
    fn pose_with_reference_on_three_axes() {
        let g = TableGeometry::standard(3);
        let a = g
            .pose_angles(&(-Vector3::y()), Some(&Vector3::x()), "-Y up, +X ref")
            .unwrap();
        let c = g.c_t_b(&a);
        assert!((c * -Vector3::y() - Vector3::z()).norm() < 1e-9);
        assert!((c * Vector3::x() - Vector3::x()).norm() < 1e-9);
        // Two axes cannot put -Y up with +Z along the reference... actually they can't
        // put +X up with +Z (instead of -Z/+Z) along x? Check an unreachable one:
        let g2 = TableGeometry::standard(2);
        // On two axes, board +Z along table x is reachable only with y/x up; ask X up, Z ref:
        // X up needs a1 = +-90, and then board z lies along table -y/+y, never x.
        let e = g2
            .pose_angles(&Vector3::x(), Some(&Vector3::z()), "+X up, +Z ref")
            .unwrap_err();
        assert!(e.to_string().contains("cannot be reached"), "{e}");
    }

    #[test]
    fn one_axis_table_needs_a_remount() {
        let g = TableGeometry::standard(1);
        assert!(g.pose_angles(&Vector3::z(), None, "+Z").is_ok());
        let e = g.pose_angles(&Vector3::x(), None, "+X").unwrap_err();
        assert!(e.to_string().contains("remount"), "{e}");
    }

    #[test]
    fn rotation_setups() {
        let g3 = TableGeometry::standard(3);
        for ax in [SignedAxis::PX, SignedAxis::PY, SignedAxis::PZ] {
            let (a, n, s) = g3.rotation_setup(ax).unwrap();
            assert!((g3.c_t_b(&a) * ax.vector() - Vector3::z()).norm() < 1e-9);
            assert!((g3.axis_direction_t(n, &a) * s - Vector3::z()).norm() < 1e-9);
        }
        let g2 = TableGeometry::standard(2);
        // X and Y turn about the horizontal trunnion (axis 2), Z about axis 1 (up).
        let (a, n, _) = g2.rotation_setup(SignedAxis::PX).unwrap();
        assert_eq!(n, 2);
        assert!((g2.c_t_b(&a) * Vector3::x()).x.abs() > 1.0 - 1e-9);
        let (_, n, _) = g2.rotation_setup(SignedAxis::PY).unwrap();
        assert_eq!(n, 2);
        let (a, n, _) = g2.rotation_setup(SignedAxis::PZ).unwrap();
        assert_eq!(n, 1);
        assert!((g2.c_t_b(&a) * Vector3::z() - Vector3::z()).norm() < 1e-9);
    }

    #[test]
    fn rates_and_specific_force() {
        let site = Site {
            latitude_deg: 30.0,
            height_m: 0.0,
            gravity_mps2: Some(9.8),
        };
        let g = TableGeometry::standard(2);
        // Level, still: gravity on +z (up), Earth rate: heading 0 means board x north, y west.
        let m = g.motion(&TableState::default(), &site);
        assert!((m.f_centre_b - Vector3::new(0.0, 0.0, 9.8)).norm() < 1e-12);
        let we = crate::earth::EARTH_RATE_RADPS;
        let expect = Vector3::new(we * 30f64.to_radians().cos(), 0.0, we * 0.5);
        assert!((m.omega_ib_b - expect).norm() < 1e-15, "{:?}", m.omega_ib_b);
        // Spinning about z at 30 deg/s: centripetal at r = 0.1 m on x is -w^2 r.
        let s = TableState {
            pos_deg: [0.0; 3],
            rate_dps: [30.0, 0.0, 0.0],
            acc_dps2: [5.0, 0.0, 0.0],
        };
        let m = g.motion(&s, &site);
        let w = 30f64.to_radians() + we * 0.5;
        let f = m.specific_force_at(&Vector3::new(0.1, 0.0, 0.0));
        assert!((f.x + w * w * 0.1).abs() < 1e-6, "{f:?}");
        // Euler term: w_dot x r = (0,0,acc) x (0.1,0,0) = (0, acc*0.1, 0)
        assert!((f.y - 5f64.to_radians() * 0.1).abs() < 1e-6, "{f:?}");
    }

    #[test]
    fn heading_turns_the_table_frame() {
        let mut g = TableGeometry::standard(1);
        g.heading_deg = 90.0;
        let c = g.c_n_t();
        // table x points east
        assert!((c * Vector3::x() - Vector3::y()).norm() < 1e-12);
        assert!((c * Vector3::z() + Vector3::z()).norm() < 1e-12);
    }
}
