//! The designer: the shortest plan found whose predicted 1-sigma meets every
//! target.
//!
//! 1. Poses: greedy selection from a candidate set of 26 up directions (the
//!    six axis-up poses, the twelve 45-degree edge tilts and the eight
//!    corner tilts), starting from the four-pose tetrahedron of corner tilts.
//!    Each round adds (or drops) the pose that most lowers the product of
//!    the target-weighted A-optimal criterion `sum_g (sigma_g / target_g)^2`
//!    (the accelerometer groups with a target) and the table time; it stops
//!    when no exchange lowers it. Poses are then ordered nearest-neighbour
//!    from the table's zero to shorten the moves.
//! 2. Durations: a pattern search (multiplicative steps shrinking from x2
//!    to x1.03 per variable) over the dwell, the rotation angle, rate and
//!    acceleration and the still time around rotations, minimising the
//!    table time plus a steep penalty on every target not met.
//!
//! Every evaluation is the full prediction ([`super::predict`]). Neither
//! stage is globally optimal: greedy exchange over a fixed candidate set
//! and a local pattern search; the README says how close the result is.

use super::{DesignContext, DesignError, Group, Prediction, TargetSpec, fmt_value, predict};
use crate::board::SignedAxis;
use crate::plan::{AccelPlan, Direction, MoveProfile, Plan, PoseSpec, RatePlan, VerifyPlan};
use nalgebra::Vector3;

/// What the designer varies.
#[derive(Debug, Clone, PartialEq)]
struct Recipe {
    poses: Vec<Vector3<f64>>,
    dwell_s: f64,
    settle_s: f64,
    angle_deg: f64,
    rate_dps: f64,
    acc_dps2: f64,
    still_s: f64,
}

/// The designed plan, its prediction and the reference plan's.
#[derive(Debug, Clone, PartialEq)]
pub struct DesignOutcome {
    pub plan: Plan,
    pub predicted: Prediction,
    pub reference: Plan,
    pub reference_predicted: Prediction,
    /// Plans evaluated in the search.
    pub evaluations: usize,
}

fn candidates() -> Vec<Vector3<f64>> {
    let mut c = Vec::new();
    for x in [-1.0, 0.0, 1.0f64] {
        for y in [-1.0, 0.0, 1.0f64] {
            for z in [-1.0, 0.0, 1.0f64] {
                if x != 0.0 || y != 0.0 || z != 0.0 {
                    c.push(Vector3::new(x, y, z).normalize());
                }
            }
        }
    }
    c
}

fn direction(v: &Vector3<f64>) -> Direction {
    let a = SignedAxis::nearest(v);
    if (a.vector() - v).norm() < 1e-9 {
        Direction::Axis(a)
    } else {
        let r = |x: f64| (x * 1e4).round() / 1e4;
        Direction::Vector([r(v.x), r(v.y), r(v.z)])
    }
}

impl Recipe {
    fn plan(&self, mv: MoveProfile) -> Plan {
        let r1 = |x: f64| (x * 10.0).round() / 10.0;
        Plan {
            accel: AccelPlan {
                poses: self
                    .poses
                    .iter()
                    .map(|p| PoseSpec {
                        up: Some(direction(p)),
                        reference: None,
                        angles_deg: None,
                    })
                    .collect(),
                dwell_s: r1(self.dwell_s),
                settle_s: self.settle_s,
                between_s: 0.0,
                repeat: 1,
            },
            rate: RatePlan {
                axes: vec![SignedAxis::PX, SignedAxis::PY, SignedAxis::PZ],
                angles_deg: vec![-r1(self.angle_deg), r1(self.angle_deg)],
                rate_dps: r1(self.rate_dps),
                acc_dps2: r1(self.acc_dps2),
                still_s: r1(self.still_s),
                repeat: 1,
            },
            verify: VerifyPlan::default(),
            move_profile: mv,
            thermal: Default::default(),
        }
    }
}

struct Search<'a> {
    ctx: &'a DesignContext,
    targets: &'a TargetSpec,
    mv: MoveProfile,
    max_time_s: f64,
    evaluations: usize,
}

/// Penalty per e-fold of a target missed, s of table time.
const MISS_PENALTY_S: f64 = 1e5;

impl Search<'_> {
    fn eval(&mut self, r: &Recipe) -> Option<Prediction> {
        self.evaluations += 1;
        predict(&r.plan(self.mv), self.ctx).ok()
    }

    /// Sum over targets of ln(sigma / target) where above.
    fn miss(&self, p: &Prediction) -> f64 {
        self.targets
            .targets
            .iter()
            .map(|(g, t)| match p.sigma(*g) {
                Some(s) => (s / t).ln().max(0.0),
                None => 0.0,
            })
            .sum()
    }

    fn cost(&mut self, r: &Recipe) -> f64 {
        match self.eval(r) {
            Some(p) => {
                let over = (p.calibration_time_s / self.max_time_s - 1.0).max(0.0);
                p.calibration_time_s + MISS_PENALTY_S * (self.miss(&p) + over)
            }
            None => f64::INFINITY,
        }
    }

    /// Target-weighted A-optimal criterion over the accelerometer groups
    /// times the table time.
    fn pose_score(&mut self, r: &Recipe) -> f64 {
        let Some(p) = self.eval(r) else {
            return f64::INFINITY;
        };
        let mut j = 0.0;
        let mut any = false;
        for (g, t) in &self.targets.targets {
            if g.sensor() == crate::sensor::Sensor::Accel
                && let Some(s) = p.sigma(*g)
            {
                j += (s / t).powi(2);
                any = true;
            }
        }
        if !any {
            // No accelerometer target: K (ppm) and b (ug) as printed.
            for g in [Group::AccelK, Group::AccelB] {
                if let Some(s) = p.sigma(g) {
                    j += s * s;
                }
            }
        }
        j * p.calibration_time_s
    }

    fn choose_poses(&mut self, r: &mut Recipe) {
        let cand = candidates();
        let mut best = self.pose_score(r);
        for _ in 0..12 {
            let mut trial: Option<(f64, Vec<Vector3<f64>>)> = None;
            let mut consider = |s: f64, poses: Vec<Vector3<f64>>| {
                if s < trial.as_ref().map_or(f64::INFINITY, |t| t.0) {
                    trial = Some((s, poses));
                }
            };
            for c in &cand {
                if r.poses.iter().any(|p| (p - c).norm() < 1e-9) {
                    continue;
                }
                let mut q = r.clone();
                q.poses.push(*c);
                let s = self.pose_score(&q);
                consider(s, q.poses);
            }
            if r.poses.len() > 4 {
                for i in 0..r.poses.len() {
                    let mut q = r.clone();
                    q.poses.remove(i);
                    let s = self.pose_score(&q);
                    consider(s, q.poses);
                }
            }
            match trial {
                Some((s, poses)) if s < best * (1.0 - 1e-3) => {
                    best = s;
                    r.poses = poses;
                }
                _ => break,
            }
        }
        // Nearest-neighbour order from the table's zero (+Z up).
        let mut rest = std::mem::take(&mut r.poses);
        let mut at = Vector3::z();
        while !rest.is_empty() {
            let i = (0..rest.len())
                .min_by(|a, b| (rest[*a] - at).norm().total_cmp(&(rest[*b] - at).norm()))
                .unwrap_or(0);
            at = rest.remove(i);
            r.poses.push(at);
        }
    }

    fn refine(&mut self, r: &mut Recipe) {
        let (max_rate, max_acc) = self.ctx.max_motion();
        type Field = fn(&mut Recipe) -> &mut f64;
        let vars: [(Field, f64, f64); 5] = [
            (|r| &mut r.dwell_s, 1.0, 1800.0),
            (|r| &mut r.angle_deg, 90.0, 36000.0),
            (|r| &mut r.rate_dps, 5.0, max_rate),
            (|r| &mut r.acc_dps2, 2.0, max_acc),
            (|r| &mut r.still_s, 1.0, 600.0),
        ];
        let mut cost = self.cost(r);
        let mut step: f64 = 2.0;
        while step > 1.03 {
            let mut improved = false;
            for (field, lo, hi) in vars {
                for f in [step, 1.0 / step] {
                    let mut q = r.clone();
                    let v = field(&mut q);
                    *v = (*v * f).clamp(lo, hi);
                    if (*v - *field(&mut r.clone())).abs() < 1e-9 {
                        continue;
                    }
                    let c = self.cost(&q);
                    if c < cost {
                        cost = c;
                        *r = q;
                        improved = true;
                        break;
                    }
                }
            }
            if !improved {
                step = step.sqrt();
            }
        }
    }
}

/// The shortest plan found meeting `targets` within `max_time_s` of
/// calibration table time, next to the reference plan.
pub fn design(
    targets: &TargetSpec,
    ctx: &DesignContext,
    max_time_s: f64,
) -> Result<DesignOutcome, DesignError> {
    let reference = Plan::default();
    let reference_predicted = predict(&reference, ctx)?;
    let (max_rate, max_acc) = ctx.max_motion();
    let mv = MoveProfile {
        vel_dps: max_rate.min(120.0),
        acc_dps2: max_acc.min(120.0),
    };
    let mut search = Search {
        ctx,
        targets,
        mv,
        max_time_s,
        evaluations: 0,
    };
    let s3 = 1.0 / 3f64.sqrt();
    let mut r = Recipe {
        poses: vec![
            Vector3::new(s3, s3, s3),
            Vector3::new(s3, -s3, -s3),
            Vector3::new(-s3, s3, -s3),
            Vector3::new(-s3, -s3, s3),
        ],
        dwell_s: 60.0,
        settle_s: 3.0,
        angle_deg: 1440.0,
        rate_dps: 90.0_f64.min(max_rate),
        acc_dps2: 45.0_f64.min(max_acc),
        still_s: 10.0,
    };
    search.choose_poses(&mut r);
    search.refine(&mut r);
    let plan = r.plan(mv);
    let predicted = predict(&plan, ctx)?;
    // Every target met within the limit, or the first one missed refused
    // with the best this search reaches for it alone.
    for (g, t) in &targets.targets {
        let Some(s) = predicted.sigma(*g) else {
            return Err(DesignError::NotEstimated {
                group: *g,
                why: if ctx.opts.model == crate::sensor::ModelKind::Linear {
                    "the linear model".into()
                } else {
                    format!(
                        "the temperature spans {:.2} degC, {:.1} needed",
                        predicted.temperature_span_c, ctx.opts.min_temp_span_c
                    )
                },
            });
        };
        if s > t * (1.0 + 1e-6) || predicted.calibration_time_s > max_time_s {
            let only = TargetSpec {
                targets: vec![(*g, t * 1e-6)],
            };
            let mut alone = Search {
                ctx,
                targets: &only,
                mv,
                max_time_s,
                evaluations: 0,
            };
            let mut q = r.clone();
            alone.refine(&mut q);
            let best = predict(&q.plan(mv), ctx)?
                .sigma(*g)
                .unwrap_or(f64::NAN)
                .min(if predicted.calibration_time_s <= max_time_s {
                    s
                } else {
                    f64::INFINITY
                });
            return Err(DesignError::Unreachable {
                group: *g,
                target: fmt_value(*t),
                best: fmt_value(best),
                unit: g.unit(),
                max_time_s,
            });
        }
    }
    Ok(DesignOutcome {
        plan,
        predicted,
        reference,
        reference_predicted,
        evaluations: search.evaluations,
    })
}
