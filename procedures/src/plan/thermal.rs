//! The thermal plan: the calibration sequence repeated at several
//! temperature points inside a chamber (`[plan.thermal]`), and its
//! resolution into steps.
//!
//! Each point is one chamber step ([`ChamberStep`]: ramp the set point to
//! the point at the plan's rate, then soak until every chip's own
//! temperature, from the frames, stays within a band for a while; the
//! table parked), followed by that point's calibration steps (the full
//! sequence or the thermal subset: the six poses with shorter dwells and
//! shorter rotations). After the last point the chamber goes to the
//! verification temperature, one no calibration point used (by default
//! midway between two points), and the verification drive runs there.
//!
//! Everything is checked before anything moves ([`ThermalPlan::resolve`]):
//! the points inside the chamber's allowed range, the ramp within its
//! maximum rate, the nominal duration (ramps and soaks included) within the
//! plan's limit. The steps of one point are found back from the step list
//! alone ([`point_spans`]), so that the station solves each point from its
//! own steps and a resume restarts the interrupted point with its soak
//! ([`resume_todo`]).

use super::{Plan, PlanError, PlanLimits, RatePlan, Step, StepAction};
use crate::kinematics::TableGeometry;
use crate::timeline::Purpose;
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// Which calibration sequence runs at each temperature point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointSequence {
    /// The plan's whole sequence (`[plan.accel]` and `[plan.rate]`).
    Full,
    /// The thermal subset: the plan's poses with `subset_dwell_s` each and
    /// its rotation axes turned by `±subset_angle_deg`.
    Subset,
}

/// `[plan.thermal]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThermalPlan {
    /// The temperature points, degC, in the order they are run.
    pub points_c: Vec<f64>,
    /// The set point's ramp between points, degC/min.
    pub ramp_c_per_min: f64,
    pub sequence: PointSequence,
    /// With `sequence = "subset"`: the still time at each pose, s ...
    pub subset_dwell_s: f64,
    /// ... and the size of the rotations, deg.
    pub subset_angle_deg: f64,
    /// The verification temperature, degC; none: midway between the two
    /// middle points (sorted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub verify_c: Option<f64>,
    /// How long the boards are expected to take to follow the air after a
    /// ramp before the stability window starts, s (the nominal duration
    /// only: the soak itself ends when the chips are stable).
    pub lag_s: f64,
    /// The longest nominal duration accepted, h.
    pub max_duration_h: f64,
}

impl Default for ThermalPlan {
    fn default() -> Self {
        ThermalPlan {
            points_c: vec![-10.0, 5.0, 20.0, 35.0, 50.0, 65.0],
            ramp_c_per_min: 1.0,
            sequence: PointSequence::Subset,
            subset_dwell_s: 30.0,
            subset_angle_deg: 360.0,
            verify_c: None,
            lag_s: 1800.0,
            max_duration_h: 24.0,
        }
    }
}

/// When a temperature point counts as reached (`[chamber.soak]`): every
/// chip's temperature within `band_c` (max - min) for `stable_s`, judged
/// from the frames; the run stops safely after `timeout_s` at a point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Soak {
    pub band_c: f64,
    pub stable_s: f64,
    pub timeout_s: f64,
}

impl Default for Soak {
    fn default() -> Self {
        Soak {
            band_c: 0.2,
            stable_s: 300.0,
            timeout_s: 7200.0,
        }
    }
}

/// What the chamber allows (`[chamber]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChamberLimits {
    /// The temperatures a run may ask for, degC.
    pub min_c: f64,
    pub max_c: f64,
    /// The fastest set-point ramp, degC/min.
    pub max_ramp_c_per_min: f64,
    /// Where the chamber starts (the room, or its set point now), degC: the
    /// first ramp's length.
    pub start_c: f64,
}

/// One chamber step: ramp to `setpoint_c`, then soak.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChamberStep {
    /// The calibration point (0-based); `None`: the verification temperature.
    pub point: Option<usize>,
    /// How many calibration points the plan has.
    pub points: usize,
    pub setpoint_c: f64,
    /// The set point the ramp starts from (the previous point's), degC.
    pub from_c: f64,
    pub ramp_c_per_min: f64,
    pub soak: Soak,
    /// The boards' expected lag after the ramp, s (nominal duration only).
    pub lag_s: f64,
}

impl ChamberStep {
    /// The nominal ramp time, s.
    pub fn ramp_s(&self) -> f64 {
        (self.setpoint_c - self.from_c).abs() / self.ramp_c_per_min * 60.0
    }
    /// Ramp, lag and the stability window, s.
    pub fn nominal_s(&self) -> f64 {
        self.ramp_s() + self.lag_s + self.soak.stable_s
    }
    /// The step's name, e.g. `T2/6: ramp to 5 degC and soak`.
    pub fn name(&self) -> String {
        match self.point {
            Some(k) => format!(
                "T{}/{}: ramp to {} degC and soak",
                k + 1,
                self.points,
                self.setpoint_c
            ),
            None => format!("verify: ramp to {} degC and soak", self.setpoint_c),
        }
    }
}

fn invalid(field: &str, problem: impl Into<String>) -> PlanError {
    PlanError::Invalid {
        field: field.into(),
        problem: problem.into(),
    }
}

impl ThermalPlan {
    /// The short demonstration version (`--quick`): three points 15 degC
    /// apart, the quick plan's sequence at each, short soaks.
    pub fn quick() -> ThermalPlan {
        ThermalPlan {
            points_c: vec![10.0, 25.0, 40.0],
            ramp_c_per_min: 3.0,
            sequence: PointSequence::Full,
            lag_s: 600.0,
            max_duration_h: 6.0,
            ..ThermalPlan::default()
        }
    }

    /// The short soak that goes with [`ThermalPlan::quick`].
    pub fn quick_soak() -> Soak {
        Soak {
            band_c: 0.3,
            stable_s: 60.0,
            timeout_s: 3600.0,
        }
    }

    /// The verification temperature: the configured one, or midway between
    /// the two middle points (sorted).
    pub fn verify_temp_c(&self) -> Option<f64> {
        if let Some(v) = self.verify_c {
            return Some(v);
        }
        let mut p = self.points_c.clone();
        p.sort_by(f64::total_cmp);
        if p.len() < 2 {
            return None;
        }
        let k = (p.len() - 1) / 2;
        Some(0.5 * (p[k] + p[k + 1]))
    }

    /// The calibration plan run at each point (`base` for the full
    /// sequence, else its subset), without its verification drive.
    fn point_plan(&self, base: &Plan) -> Plan {
        let mut p = base.clone();
        if self.sequence == PointSequence::Subset {
            p.accel.dwell_s = self.subset_dwell_s;
            p.accel.repeat = 1;
            let a = self.subset_angle_deg;
            p.rate = RatePlan {
                angles_deg: vec![-a, a],
                repeat: 1,
                ..base.rate.clone()
            };
        }
        p
    }

    /// Check the thermal plan on its own, against the chamber and the
    /// table, and turn it into steps: per point a chamber step and that
    /// point's calibration steps, then the verification temperature's
    /// chamber step and the verification drive. Nothing moves before this
    /// has succeeded.
    pub fn resolve(
        &self,
        base: &Plan,
        table: &TableGeometry,
        limits: &PlanLimits,
        chamber: &ChamberLimits,
        soak: &Soak,
    ) -> Result<Vec<Step>, PlanError> {
        if self.points_c.len() < 2 {
            return Err(invalid(
                "plan.thermal.points_c",
                format!(
                    "{} point(s): a temperature model needs at least 2 points",
                    self.points_c.len()
                ),
            ));
        }
        let in_range = |c: f64| c.is_finite() && (chamber.min_c..=chamber.max_c).contains(&c);
        for (i, c) in self.points_c.iter().enumerate() {
            if !in_range(*c) {
                return Err(invalid(
                    &format!("plan.thermal.points_c[{i}]"),
                    format!(
                        "{c} degC is outside the chamber's allowed range {}..{} degC (chamber.min_c, chamber.max_c)",
                        chamber.min_c, chamber.max_c
                    ),
                ));
            }
            if self.points_c[..i].iter().any(|p| (p - c).abs() < 0.5) {
                return Err(invalid(
                    &format!("plan.thermal.points_c[{i}]"),
                    format!(
                        "{c} degC repeats an earlier point (points must be 0.5 degC apart or more)"
                    ),
                ));
            }
        }
        let r = self.ramp_c_per_min;
        if !(r.is_finite() && r > 0.0) {
            return Err(invalid(
                "plan.thermal.ramp_c_per_min",
                format!("must be a positive number, got {r}"),
            ));
        }
        if r > chamber.max_ramp_c_per_min {
            return Err(invalid(
                "plan.thermal.ramp_c_per_min",
                format!(
                    "{r} degC/min is faster than the chamber's maximum of {} degC/min (chamber.max_ramp_c_per_min)",
                    chamber.max_ramp_c_per_min
                ),
            ));
        }
        let verify_c = self.verify_temp_c().expect("two points or more");
        if !in_range(verify_c) {
            return Err(invalid(
                "plan.thermal.verify_c",
                format!(
                    "{verify_c} degC is outside the chamber's allowed range {}..{} degC",
                    chamber.min_c, chamber.max_c
                ),
            ));
        }
        if let Some(p) = self.points_c.iter().find(|p| (*p - verify_c).abs() < 0.5) {
            return Err(invalid(
                "plan.thermal.verify_c",
                format!(
                    "{verify_c} degC is a calibration point ({p} degC): the verification needs a temperature no point used"
                ),
            ));
        }
        if self.sequence == PointSequence::Subset {
            if !(self.subset_dwell_s.is_finite() && self.subset_dwell_s > 0.0) {
                return Err(invalid(
                    "plan.thermal.subset_dwell_s",
                    format!("must be a positive number, got {}", self.subset_dwell_s),
                ));
            }
            if !(self.subset_angle_deg.is_finite() && self.subset_angle_deg >= 90.0) {
                return Err(invalid(
                    "plan.thermal.subset_angle_deg",
                    format!("must be at least 90 deg, got {}", self.subset_angle_deg),
                ));
            }
        }
        if !(self.lag_s.is_finite() && self.lag_s >= 0.0) {
            return Err(invalid(
                "plan.thermal.lag_s",
                format!("must be zero or more, got {}", self.lag_s),
            ));
        }
        for (what, v) in [
            ("band_c", soak.band_c),
            ("stable_s", soak.stable_s),
            ("timeout_s", soak.timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    &format!("chamber.soak.{what}"),
                    format!("must be a positive number, got {v}"),
                ));
            }
        }
        // The point's sequence and the verification drive, resolved once:
        // every point runs the same steps.
        let one = self.point_plan(base).resolve(table, limits)?;
        if let Some(op) = one
            .iter()
            .find(|s| matches!(s.action, StepAction::Operator { .. }))
        {
            return Err(invalid(
                "plan.thermal",
                format!(
                    "'{}' needs the board remounted by hand, which would open the chamber: a thermal plan needs a table that reaches every pose",
                    op.name
                ),
            ));
        }
        let (cal, verify): (Vec<Step>, Vec<Step>) =
            one.into_iter().partition(|s| s.purpose != Purpose::Verify);
        let n = self.points_c.len();
        let mut steps: Vec<Step> = Vec::new();
        let mut from_c = chamber.start_c;
        let mut push_chamber = |steps: &mut Vec<Step>, point: Option<usize>, sp: f64| {
            let c = ChamberStep {
                point,
                points: n,
                setpoint_c: sp,
                from_c,
                ramp_c_per_min: r,
                soak: *soak,
                lag_s: self.lag_s,
            };
            from_c = sp;
            steps.push(Step {
                index: steps.len(),
                name: c.name(),
                purpose: if point.is_some() {
                    Purpose::Accel
                } else {
                    Purpose::Verify
                },
                action: StepAction::Chamber(c),
            });
        };
        for (k, sp) in self.points_c.iter().enumerate() {
            push_chamber(&mut steps, Some(k), *sp);
            for s in &cal {
                steps.push(Step {
                    index: steps.len(),
                    name: format!("T{}/{n} {sp} degC: {}", k + 1, s.name),
                    ..s.clone()
                });
            }
        }
        push_chamber(&mut steps, None, verify_c);
        for s in &verify {
            steps.push(Step {
                index: steps.len(),
                name: format!("{verify_c} degC: {}", s.name),
                ..s.clone()
            });
        }
        let total_h = nominal_s(&steps) / 3600.0;
        if total_h > self.max_duration_h {
            return Err(invalid(
                "plan.thermal",
                format!(
                    "the nominal duration is {total_h:.1} h (ramps and soaks included), more than plan.thermal.max_duration_h = {} h: fewer points, a faster ramp or the thermal subset",
                    self.max_duration_h
                ),
            ));
        }
        Ok(steps)
    }
}

/// The nominal duration of steps, s (ramps and soaks included).
pub fn nominal_s(steps: &[Step]) -> f64 {
    steps.iter().map(Step::nominal_s).sum()
}

/// One temperature point in a step list: its chamber step and the steps
/// that run at its temperature.
#[derive(Debug, Clone, PartialEq)]
pub struct PointSpan {
    /// The calibration point (0-based); `None`: the verification temperature.
    pub point: Option<usize>,
    pub setpoint_c: f64,
    /// Position of the chamber step.
    pub chamber_step: usize,
    /// Positions of the steps at this temperature (after the chamber step).
    pub steps: Range<usize>,
}

/// The temperature points of a step list, in order (empty for a plan
/// without chamber steps).
pub fn point_spans(steps: &[Step]) -> Vec<PointSpan> {
    let mut out: Vec<PointSpan> = Vec::new();
    for (i, s) in steps.iter().enumerate() {
        if let StepAction::Chamber(c) = &s.action {
            if let Some(last) = out.last_mut() {
                last.steps.end = i;
            }
            out.push(PointSpan {
                point: c.point,
                setpoint_c: c.setpoint_c,
                chamber_step: i,
                steps: i + 1..steps.len(),
            });
        }
    }
    out
}

/// True when the steps are a thermal plan's.
pub fn is_thermal(steps: &[Step]) -> bool {
    steps
        .iter()
        .any(|s| matches!(s.action, StepAction::Chamber(_)))
}

/// What a resume runs of a thermal plan: the points whose steps were all
/// accepted are kept; the first point with a step missing is run again
/// from its chamber step (ramp and soak: the boards left its temperature
/// when the run stopped), every step of it, and so is everything after.
/// For a plan without chamber steps: the steps not accepted.
pub fn resume_todo(steps: &[Step], accepted: impl Fn(usize) -> bool) -> Vec<usize> {
    let spans = point_spans(steps);
    let Some(first) = spans.first() else {
        return (0..steps.len()).filter(|&i| !accepted(i)).collect();
    };
    // Steps ahead of the first chamber step (none in a resolved plan).
    let mut todo: Vec<usize> = (0..first.chamber_step).filter(|&i| !accepted(i)).collect();
    let interrupted = spans
        .iter()
        .position(|p| p.steps.clone().any(|i| !accepted(i)));
    if let Some(k) = interrupted {
        todo.extend(spans[k].chamber_step..steps.len());
    }
    todo
}

impl ThermalPlan {
    /// True for the default `[plan.thermal]` (not written out then).
    pub fn is_default(&self) -> bool {
        *self == ThermalPlan::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> PlanLimits {
        PlanLimits {
            table: None,
            gyro_fs_dps: 2000.0,
        }
    }

    fn chamber() -> ChamberLimits {
        ChamberLimits {
            min_c: -20.0,
            max_c: 70.0,
            max_ramp_c_per_min: 1.0,
            start_c: 23.0,
        }
    }

    fn resolve(t: &ThermalPlan) -> Result<Vec<Step>, PlanError> {
        t.resolve(
            &Plan::default(),
            &TableGeometry::standard(3),
            &limits(),
            &chamber(),
            &Soak::default(),
        )
    }

    fn field(e: PlanError) -> String {
        match e {
            PlanError::Invalid { field, problem } => format!("{field}: {problem}"),
            e => panic!("{e}"),
        }
    }

    #[test]
    fn the_default_plan_runs_six_points_then_verifies_between_two() {
        let t = ThermalPlan::default();
        let steps = resolve(&t).unwrap();
        let spans = point_spans(&steps);
        assert_eq!(spans.len(), 7);
        let sps: Vec<f64> = spans.iter().map(|p| p.setpoint_c).collect();
        assert_eq!(sps, [-10.0, 5.0, 20.0, 35.0, 50.0, 65.0, 27.5]);
        assert_eq!(spans[6].point, None);
        // The subset at each point: six poses and +-360 deg about three axes.
        for p in &spans[..6] {
            assert_eq!(p.steps.len(), 12, "{:?}", p);
            for i in p.steps.clone() {
                assert_ne!(steps[i].purpose, Purpose::Verify);
                if let StepAction::Still { dwell_s, .. } = steps[i].action {
                    assert_eq!(dwell_s, 30.0);
                }
                if let StepAction::Rotation {
                    board_angle_deg, ..
                } = steps[i].action
                {
                    assert_eq!(board_angle_deg.abs(), 360.0);
                }
            }
        }
        assert!(
            spans[6]
                .steps
                .clone()
                .all(|i| steps[i].purpose == Purpose::Verify)
        );
        assert!(steps.iter().enumerate().all(|(i, s)| s.index == i));
        assert_eq!(steps[0].name, "T1/6: ramp to -10 degC and soak");
        assert!(steps[1].name.starts_with("T1/6 -10 degC: accel 1/6"));
        // Ramps and soaks are in the nominal duration: 33 + 15 x 4 + 15 +
        // 37.5 degC at 1 degC/min, and 7 x (1800 + 300) s of lag and soak.
        let chamber_s: f64 = steps
            .iter()
            .filter(|s| matches!(s.action, StepAction::Chamber(_)))
            .map(Step::nominal_s)
            .sum();
        assert!((chamber_s - ((33.0 + 75.0 + 37.5) * 60.0 + 7.0 * 2100.0)).abs() < 1e-6);
        assert!(nominal_s(&steps) > chamber_s + 6.0 * 12.0 * 30.0);
    }

    #[test]
    fn checked_before_anything_moves() {
        let mut t = ThermalPlan {
            points_c: vec![-10.0, 80.0],
            ..ThermalPlan::default()
        };
        assert!(
            field(resolve(&t).unwrap_err())
                .contains("points_c[1]: 80 degC is outside the chamber's allowed range -20..70")
        );
        t.points_c = vec![0.0, 30.0];
        t.ramp_c_per_min = 2.0;
        assert!(
            field(resolve(&t).unwrap_err())
                .contains("faster than the chamber's maximum of 1 degC/min")
        );
        t.ramp_c_per_min = 1.0;
        t.verify_c = Some(30.0);
        assert!(field(resolve(&t).unwrap_err()).contains("is a calibration point"));
        t.verify_c = None;
        t.max_duration_h = 1.0;
        assert!(
            field(resolve(&t).unwrap_err()).contains("more than plan.thermal.max_duration_h = 1 h")
        );
        t.max_duration_h = 24.0;
        t.points_c = vec![20.0];
        assert!(field(resolve(&t).unwrap_err()).contains("at least 2 points"));
        t.points_c = vec![0.0, 30.0];
        assert!(resolve(&t).is_ok());
    }

    #[test]
    fn the_quick_version_is_three_points_with_the_quick_sequence() {
        let t = ThermalPlan::quick();
        let steps = t
            .resolve(
                &Plan::quick(),
                &TableGeometry::standard(3),
                &limits(),
                &ChamberLimits {
                    max_ramp_c_per_min: 3.0,
                    ..chamber()
                },
                &ThermalPlan::quick_soak(),
            )
            .unwrap();
        let spans = point_spans(&steps);
        assert_eq!(spans.len(), 4);
        assert_eq!(spans[3].setpoint_c, 32.5);
        assert!(nominal_s(&steps) < 3.0 * 3600.0);
    }

    #[test]
    fn a_resume_restarts_the_interrupted_point_with_its_soak() {
        let steps = resolve(&ThermalPlan {
            points_c: vec![0.0, 20.0, 40.0],
            ..ThermalPlan::default()
        })
        .unwrap();
        let spans = point_spans(&steps);
        // Point 1 done, point 2 stopped after two of its steps.
        let done_to = spans[1].steps.start + 2;
        let todo = resume_todo(&steps, |i| i < done_to);
        assert_eq!(todo[0], spans[1].chamber_step);
        assert_eq!(
            todo,
            (spans[1].chamber_step..steps.len()).collect::<Vec<_>>()
        );
        // Everything done: nothing to run.
        assert!(resume_todo(&steps, |_| true).is_empty());
        // Without chamber steps: the steps not accepted.
        let plain = Plan::default()
            .resolve(&TableGeometry::standard(3), &limits())
            .unwrap();
        assert_eq!(resume_todo(&plain, |i| i != 3 && i != 5), [3, 5]);
    }
}
