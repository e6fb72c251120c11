//! Calibration plans: what the table does, as TOML, and their resolution into
//! concrete steps (axis angles, table axis, commanded angles) for one table.
//!
//! The defaults are the reference procedure: six positions of 120 s each
//! (+Z, -Y, -Z, +Y, +X, -X up), then each board axis turned by -1440 and
//! +1440 deg at 30 deg/s with 5 deg/s^2 ramps, still for 10 s around each
//! rotation; a verification drive of poses and rates not used for the solve.

use crate::board::SignedAxis;
use crate::device::{AxisKind, TableInfo};
use crate::kinematics::{PoseError, TableGeometry};
use crate::timeline::{Purpose, StepKind};
use nalgebra::{Matrix3, Matrix4, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// A board direction: a signed axis (`"+X"`) or a vector (`[1, 0, 1]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Direction {
    Axis(SignedAxis),
    Vector([f64; 3]),
}

impl Direction {
    pub fn vector(&self) -> Vector3<f64> {
        match self {
            Direction::Axis(a) => a.vector(),
            Direction::Vector(v) => Vector3::from(*v),
        }
    }
    fn label(&self) -> String {
        match self {
            Direction::Axis(a) => a.to_string(),
            Direction::Vector(v) => format!("[{}, {}, {}]", short(v[0]), short(v[1]), short(v[2])),
        }
    }
}

/// A number for a step name: at most three decimals, no trailing zeros
/// (`0.7071067811865476` reads `0.707`, `1.0` reads `1`).
fn short(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

/// A pose: which board direction points up (and optionally which points
/// along the table's reference direction), or the axis angles themselves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub up: Option<Direction>,
    #[serde(default, rename = "ref", skip_serializing_if = "Option::is_none")]
    pub reference: Option<Direction>,
    /// Axis angles, deg, axis 1 first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angles_deg: Option<Vec<f64>>,
}

impl PoseSpec {
    pub fn up(axis: SignedAxis) -> Self {
        PoseSpec {
            up: Some(Direction::Axis(axis)),
            reference: None,
            angles_deg: None,
        }
    }
    pub fn up_ref(axis: SignedAxis, r: SignedAxis) -> Self {
        PoseSpec {
            up: Some(Direction::Axis(axis)),
            reference: Some(Direction::Axis(r)),
            angles_deg: None,
        }
    }
    pub fn angles(a: &[f64]) -> Self {
        PoseSpec {
            up: None,
            reference: None,
            angles_deg: Some(a.to_vec()),
        }
    }
    pub fn label(&self) -> String {
        if let Some(a) = &self.angles_deg {
            let s: Vec<String> = a.iter().map(|v| short(*v)).collect();
            return format!("angles [{}]", s.join(", "));
        }
        let mut s = match &self.up {
            Some(u) => format!("{} up", u.label()),
            None => "?".into(),
        };
        if let Some(r) = &self.reference {
            s.push_str(&format!(", {} ref", r.label()));
        }
        s
    }
}

/// Six-position (multi-position) accelerometer plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AccelPlan {
    pub poses: Vec<PoseSpec>,
    /// Still time captured at each pose, s.
    pub dwell_s: f64,
    /// Time allowed after arriving at a pose before capture starts, s.
    pub settle_s: f64,
    /// Extra still time between poses (not captured), s.
    pub between_s: f64,
    /// How many times the whole pose sequence is run.
    pub repeat: u32,
}

impl Default for AccelPlan {
    fn default() -> Self {
        use SignedAxis as A;
        AccelPlan {
            poses: [A::PZ, A::NY, A::NZ, A::PY, A::PX, A::NX]
                .into_iter()
                .map(PoseSpec::up)
                .collect(),
            dwell_s: 120.0,
            settle_s: 5.0,
            between_s: 0.0,
            repeat: 1,
        }
    }
}

/// Rate (gyro) plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RatePlan {
    /// Board axes turned about, in order.
    pub axes: Vec<SignedAxis>,
    /// Rotations about each axis, deg, in order (about the board axis, right-handed).
    pub angles_deg: Vec<f64>,
    pub rate_dps: f64,
    pub acc_dps2: f64,
    /// Still time before and after every rotation, s.
    pub still_s: f64,
    pub repeat: u32,
}

impl Default for RatePlan {
    fn default() -> Self {
        RatePlan {
            axes: vec![SignedAxis::PX, SignedAxis::PY, SignedAxis::PZ],
            angles_deg: vec![-1440.0, 1440.0],
            rate_dps: 30.0,
            acc_dps2: 5.0,
            still_s: 10.0,
            repeat: 1,
        }
    }
}

/// One verification rotation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerifyRotation {
    pub axis: SignedAxis,
    pub angle_deg: f64,
    pub rate_dps: f64,
    pub acc_dps2: f64,
}

/// Verification drive: poses and rates the solve never saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VerifyPlan {
    pub poses: Vec<PoseSpec>,
    pub dwell_s: f64,
    pub settle_s: f64,
    pub rotations: Vec<VerifyRotation>,
    pub still_s: f64,
}

impl Default for VerifyPlan {
    fn default() -> Self {
        let s = std::f64::consts::FRAC_1_SQRT_2;
        VerifyPlan {
            poses: vec![
                PoseSpec {
                    up: Some(Direction::Vector([0.0, s, s])),
                    reference: None,
                    angles_deg: None,
                },
                PoseSpec {
                    up: Some(Direction::Vector([s, 0.0, -s])),
                    reference: None,
                    angles_deg: None,
                },
                PoseSpec {
                    up: Some(Direction::Vector([-0.5, 0.5, s])),
                    reference: None,
                    angles_deg: None,
                },
            ],
            dwell_s: 30.0,
            settle_s: 3.0,
            rotations: vec![
                VerifyRotation {
                    axis: SignedAxis::PZ,
                    angle_deg: 720.0,
                    rate_dps: 60.0,
                    acc_dps2: 20.0,
                },
                VerifyRotation {
                    axis: SignedAxis::PX,
                    angle_deg: -720.0,
                    rate_dps: 60.0,
                    acc_dps2: 20.0,
                },
            ],
            still_s: 5.0,
        }
    }
}

/// Profile used for moves between poses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MoveProfile {
    pub vel_dps: f64,
    pub acc_dps2: f64,
}

impl Default for MoveProfile {
    fn default() -> Self {
        MoveProfile {
            vel_dps: 30.0,
            acc_dps2: 20.0,
        }
    }
}

/// A whole calibration plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Plan {
    pub accel: AccelPlan,
    pub rate: RatePlan,
    pub verify: VerifyPlan,
    #[serde(rename = "move")]
    pub move_profile: MoveProfile,
    /// `[plan.thermal]`: the temperature points of a thermal run.
    #[serde(skip_serializing_if = "crate::thermal_plan::ThermalPlan::is_default")]
    pub thermal: crate::thermal_plan::ThermalPlan,
}

impl Plan {
    /// The procedure of the public i2Nav IMU-Array recordings: the six poses
    /// with references +X, +X, +X, +X, -Z, +Z, 20 s between them, then the
    /// rotations with the rotated axis up (a three-axis table).
    pub fn reference_i2nav() -> Plan {
        use SignedAxis as A;
        let refs = [A::PX, A::PX, A::PX, A::PX, A::NZ, A::PZ];
        let ups = [A::PZ, A::NY, A::NZ, A::PY, A::PX, A::NX];
        Plan {
            accel: AccelPlan {
                poses: ups
                    .iter()
                    .zip(refs)
                    .map(|(u, r)| PoseSpec::up_ref(*u, r))
                    .collect(),
                between_s: 20.0,
                ..AccelPlan::default()
            },
            ..Plan::default()
        }
    }

    /// A short plan for real-time tests and demos (same structure, short times).
    pub fn quick() -> Plan {
        Plan {
            accel: AccelPlan {
                dwell_s: 4.0,
                settle_s: 0.5,
                ..AccelPlan::default()
            },
            rate: RatePlan {
                angles_deg: vec![-90.0, 90.0],
                rate_dps: 90.0,
                acc_dps2: 90.0,
                still_s: 1.0,
                ..RatePlan::default()
            },
            verify: VerifyPlan {
                dwell_s: 3.0,
                settle_s: 0.5,
                rotations: vec![VerifyRotation {
                    axis: SignedAxis::PZ,
                    angle_deg: 180.0,
                    rate_dps: 90.0,
                    acc_dps2: 90.0,
                }],
                still_s: 1.0,
                ..VerifyPlan::default()
            },
            move_profile: MoveProfile {
                vel_dps: 120.0,
                acc_dps2: 180.0,
            },
            thermal: crate::thermal_plan::ThermalPlan::default(),
        }
    }

    /// Parse a plan file's text (strict: unknown fields are errors).
    pub fn from_toml(text: &str) -> Result<Plan, PlanError> {
        toml::from_str(text).map_err(|e| PlanError::Parse(e.to_string()))
    }
}

/// What the executor does in one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub index: usize,
    pub name: String,
    pub purpose: Purpose,
    pub action: StepAction,
}

#[derive(Debug, Clone, PartialEq)]
pub enum StepAction {
    /// Move to `angles_deg`, settle, then capture still for `dwell_s`.
    Still {
        pose: String,
        angles_deg: [f64; 3],
        settle_s: f64,
        dwell_s: f64,
        /// The fixture (board to platform, roll/pitch/yaw deg) after an
        /// operator remount; None while the configured fixture holds.
        fixture_rpy_deg: Option<[f64; 3]>,
    },
    /// Move to `start_angles_deg`, still `still_before_s`, turn table axis
    /// `table_axis` by `table_angle_deg`, still `still_after_s`.
    Rotation {
        board_axis: SignedAxis,
        table_axis: u8,
        table_angle_deg: f64,
        board_angle_deg: f64,
        rate_dps: f64,
        acc_dps2: f64,
        start_angles_deg: [f64; 3],
        still_before_s: f64,
        still_after_s: f64,
        /// As for `Still`.
        fixture_rpy_deg: Option<[f64; 3]>,
    },
    /// The operator remounts the board (a one-axis table cannot reach the
    /// next pose): the table is stopped and disarmed first.
    Operator {
        instruction: String,
        /// The fixture after the remount (board to platform, roll/pitch/yaw deg).
        fixture_rpy_deg: [f64; 3],
    },
    /// The chamber goes to a temperature point and the chips soak there;
    /// the table stays parked (a thermal plan: [`crate::thermal_plan`]).
    Chamber(crate::thermal_plan::ChamberStep),
}

impl Step {
    /// Nominal duration, s (for progress and ETA), excluding the move to the pose.
    pub fn nominal_s(&self) -> f64 {
        match &self.action {
            StepAction::Still {
                settle_s, dwell_s, ..
            } => settle_s + dwell_s,
            StepAction::Rotation {
                table_angle_deg,
                rate_dps,
                acc_dps2,
                still_before_s,
                still_after_s,
                ..
            } => {
                still_before_s
                    + still_after_s
                    + profile_duration_s(table_angle_deg.abs(), *rate_dps, *acc_dps2)
            }
            StepAction::Operator { .. } => 0.0,
            StepAction::Chamber(c) => c.nominal_s(),
        }
    }

    /// The record kind for the timeline.
    pub fn record_kind(&self) -> StepKind {
        match &self.action {
            StepAction::Still {
                pose,
                angles_deg,
                fixture_rpy_deg,
                ..
            } => StepKind::Still {
                pose: pose.clone(),
                angles_deg: *angles_deg,
                fixture_rpy_deg: *fixture_rpy_deg,
            },
            StepAction::Rotation {
                board_axis,
                table_axis,
                table_angle_deg,
                board_angle_deg,
                rate_dps,
                acc_dps2,
                start_angles_deg,
                fixture_rpy_deg,
                ..
            } => StepKind::Rotation {
                board_axis: *board_axis,
                table_axis: *table_axis,
                table_angle_deg: *table_angle_deg,
                board_angle_deg: *board_angle_deg,
                rate_dps: *rate_dps,
                acc_dps2: *acc_dps2,
                start_angles_deg: *start_angles_deg,
                fixture_rpy_deg: *fixture_rpy_deg,
            },
            StepAction::Operator {
                instruction,
                fixture_rpy_deg,
            } => StepKind::Operator {
                instruction: instruction.clone(),
                fixture_rpy_deg: Some(*fixture_rpy_deg),
            },
            StepAction::Chamber(c) => StepKind::Chamber {
                point: c.point,
                setpoint_c: c.setpoint_c,
            },
        }
    }
}

/// Duration of a trapezoidal (or triangular) move of `dist` deg from rest
/// to rest, s (the core's one profile, [`crate::profile::Trapezoid`]).
pub fn profile_duration_s(dist_deg: f64, vel_dps: f64, acc_dps2: f64) -> f64 {
    crate::profile::Trapezoid::new(dist_deg, vel_dps, acc_dps2).duration_s()
}

/// Plan errors: caught before any motion.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("plan: {0}")]
    Parse(String),
    #[error("plan field '{field}': {problem}")]
    Invalid { field: String, problem: String },
    #[error(transparent)]
    Pose(#[from] PoseError),
}

fn invalid(field: &str, problem: impl Into<String>) -> PlanError {
    PlanError::Invalid {
        field: field.into(),
        problem: problem.into(),
    }
}

/// Limits the plan must respect, from the devices.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanLimits {
    pub table: Option<TableInfo>,
    /// Gyro full scale, deg/s; rates above 80 % of it are refused (bias,
    /// scale error and Earth rate need headroom).
    pub gyro_fs_dps: f64,
}

fn check_positive(field: &str, v: f64) -> Result<(), PlanError> {
    if !(v.is_finite() && v > 0.0) {
        return Err(invalid(
            field,
            format!("must be a positive number, got {v}"),
        ));
    }
    Ok(())
}

fn check_nonneg(field: &str, v: f64) -> Result<(), PlanError> {
    if !(v.is_finite() && v >= 0.0) {
        return Err(invalid(field, format!("must be zero or more, got {v}")));
    }
    Ok(())
}

fn check_motion(
    field: &str,
    rate_dps: f64,
    acc_dps2: f64,
    table_axis: u8,
    limits: &PlanLimits,
) -> Result<(), PlanError> {
    check_positive(&format!("{field}.rate_dps"), rate_dps)?;
    check_positive(&format!("{field}.acc_dps2"), acc_dps2)?;
    let gyro_max = 0.8 * limits.gyro_fs_dps;
    if rate_dps > gyro_max {
        return Err(invalid(
            &format!("{field}.rate_dps"),
            format!(
                "{rate_dps} deg/s exceeds the usable gyro range ({gyro_max:.0} deg/s = 80 % of the {:.0} deg/s full scale); lower the rate or set a wider RANGE",
                limits.gyro_fs_dps
            ),
        ));
    }
    if let Some(info) = &limits.table
        && let Some(ax) = info.axes.get(table_axis as usize - 1)
    {
        if rate_dps > ax.max_rate_dps {
            return Err(invalid(
                &format!("{field}.rate_dps"),
                format!(
                    "{rate_dps} deg/s exceeds table axis {table_axis}'s limit of {} deg/s",
                    ax.max_rate_dps
                ),
            ));
        }
        if acc_dps2 > ax.max_acc_dps2 {
            return Err(invalid(
                &format!("{field}.acc_dps2"),
                format!(
                    "{acc_dps2} deg/s^2 exceeds table axis {table_axis}'s limit of {} deg/s^2",
                    ax.max_acc_dps2
                ),
            ));
        }
    }
    Ok(())
}

impl Plan {
    /// Check the plan on its own and against the devices, and turn it into
    /// steps for this table. Nothing moves before this has succeeded.
    pub fn resolve(
        &self,
        table: &TableGeometry,
        limits: &PlanLimits,
    ) -> Result<Vec<Step>, PlanError> {
        table.validate()?;
        let mut table = table.clone();
        // The controller's own view of which axes are limited wins.
        if let Some(info) = &limits.table {
            if info.axes.len() != table.axis_count() {
                return Err(invalid(
                    "turntable.axes",
                    format!(
                        "the configuration describes {} axes but the controller reports {}",
                        table.axis_count(),
                        info.axes.len()
                    ),
                ));
            }
            for a in table.chain.iter_mut() {
                if let Some(l) = info.axes.get(a.number as usize - 1)
                    && let AxisKind::Limited { lo_deg, hi_deg } = l.kind
                {
                    a.continuous = false;
                    a.limits_deg = Some([lo_deg, hi_deg]);
                }
            }
        }
        let a = &self.accel;
        check_positive("accel.dwell_s", a.dwell_s)?;
        check_nonneg("accel.settle_s", a.settle_s)?;
        check_nonneg("accel.between_s", a.between_s)?;
        let r = &self.rate;
        check_nonneg("rate.still_s", r.still_s)?;
        if r.still_s < 1.0 {
            return Err(invalid(
                "rate.still_s",
                "needs at least 1 s of still data around each rotation to check the table is at rest",
            ));
        }
        check_positive("move.vel_dps", self.move_profile.vel_dps)?;
        check_positive("move.acc_dps2", self.move_profile.acc_dps2)?;
        if a.repeat == 0 || r.repeat == 0 {
            return Err(invalid("repeat", "must be at least 1"));
        }
        if a.poses.len() < 4 {
            return Err(invalid(
                "accel.poses",
                format!(
                    "{} poses cannot determine K and b (12 unknowns need at least 4 poses spanning 3D)",
                    a.poses.len()
                ),
            ));
        }
        // Gravity directions must span 3D affinely: rank [u 1] = 4.
        let mut m = Matrix4::<f64>::zeros();
        let mut steps = Vec::new();
        let push = |steps: &mut Vec<Step>, name: String, purpose, action| {
            let index = steps.len();
            steps.push(Step {
                index,
                name,
                purpose,
                action,
            });
        };
        // The fixture in force; a one-axis table changes it by operator remounts.
        let configured_fixture = table.fixture;
        let fixture_field = |t: &TableGeometry| {
            (t.fixture != configured_fixture).then(|| fixture_rpy_deg(&t.fixture))
        };
        let n_accel = a.poses.len();
        for rep in 0..a.repeat {
            for (i, p) in a.poses.iter().enumerate() {
                let field = format!("accel.poses[{i}]");
                let angles = resolve_pose_or_remount(&mut table, p, &field, &mut steps)?;
                let up_b = table.c_t_b(&angles).inverse() * Vector3::z();
                let v = nalgebra::Vector4::new(up_b.x, up_b.y, up_b.z, 1.0);
                m += v * v.transpose();
                let name = if a.repeat > 1 {
                    format!(
                        "accel {}/{} (pass {}): {}",
                        i + 1,
                        n_accel,
                        rep + 1,
                        p.label()
                    )
                } else {
                    format!("accel {}/{}: {}", i + 1, n_accel, p.label())
                };
                push(
                    &mut steps,
                    name,
                    Purpose::Accel,
                    StepAction::Still {
                        pose: p.label(),
                        angles_deg: angles,
                        settle_s: a.settle_s + if i > 0 { a.between_s } else { 0.0 },
                        dwell_s: a.dwell_s,
                        fixture_rpy_deg: fixture_field(&table),
                    },
                );
            }
        }
        let sv = m.svd(false, false).singular_values;
        if sv.min() < 1e-6 * sv.max() {
            return Err(invalid(
                "accel.poses",
                "the poses' up directions do not span 3D: K and b cannot be determined (use each board axis up and down)",
            ));
        }
        // Rate plan.
        if r.axes.is_empty() || r.angles_deg.is_empty() {
            return Err(invalid("rate", "needs at least one axis and one angle"));
        }
        let mut span = nalgebra::Matrix3::<f64>::zeros();
        for ax in &r.axes {
            span += ax.vector() * ax.vector().transpose();
        }
        if span.determinant().abs() < 1e-9 {
            return Err(invalid(
                "rate.axes",
                "the rotation axes do not span 3D: every column of the gyro K needs a rotation (use X, Y and Z)",
            ));
        }
        for ang in &r.angles_deg {
            if !(ang.is_finite() && ang.abs() >= 90.0 && ang.abs() <= 1e6) {
                return Err(invalid(
                    "rate.angles_deg",
                    format!("{ang} deg: rotations must be between 90 and 1e6 deg in size"),
                ));
            }
        }
        for rep in 0..r.repeat {
            for ax in &r.axes {
                let (start, table_axis, sign) =
                    rotation_setup_or_remount(&mut table, *ax, &mut steps, Purpose::Gyro)?;
                check_motion("rate", r.rate_dps, r.acc_dps2, table_axis, limits)?;
                for ang in &r.angles_deg {
                    let name = if r.repeat > 1 {
                        format!("rate {ax} {ang:+} deg (pass {})", rep + 1)
                    } else {
                        format!("rate {ax} {ang:+} deg")
                    };
                    push(
                        &mut steps,
                        name,
                        Purpose::Gyro,
                        StepAction::Rotation {
                            board_axis: *ax,
                            table_axis,
                            table_angle_deg: ang * sign,
                            board_angle_deg: *ang,
                            rate_dps: r.rate_dps,
                            acc_dps2: r.acc_dps2,
                            start_angles_deg: start,
                            still_before_s: r.still_s,
                            still_after_s: r.still_s,
                            fixture_rpy_deg: fixture_field(&table),
                        },
                    );
                }
            }
        }
        // Verification.
        let v = &self.verify;
        for (i, p) in v.poses.iter().enumerate() {
            let field = format!("verify.poses[{i}]");
            check_positive("verify.dwell_s", v.dwell_s)?;
            let angles = resolve_pose_or_remount(&mut table, p, &field, &mut steps)?;
            push(
                &mut steps,
                format!("verify pose {}: {}", i + 1, p.label()),
                Purpose::Verify,
                StepAction::Still {
                    pose: p.label(),
                    angles_deg: angles,
                    settle_s: v.settle_s,
                    dwell_s: v.dwell_s,
                    fixture_rpy_deg: fixture_field(&table),
                },
            );
        }
        for (i, rot) in v.rotations.iter().enumerate() {
            let field = format!("verify.rotations[{i}]");
            let (start, table_axis, sign) =
                rotation_setup_or_remount(&mut table, rot.axis, &mut steps, Purpose::Verify)?;
            check_motion(&field, rot.rate_dps, rot.acc_dps2, table_axis, limits)?;
            if !(rot.angle_deg.is_finite() && rot.angle_deg.abs() >= 10.0) {
                return Err(invalid(
                    &format!("{field}.angle_deg"),
                    "must be at least 10 deg",
                ));
            }
            push(
                &mut steps,
                format!(
                    "verify rate {} {:+} deg at {} deg/s",
                    rot.axis, rot.angle_deg, rot.rate_dps
                ),
                Purpose::Verify,
                StepAction::Rotation {
                    board_axis: rot.axis,
                    table_axis,
                    table_angle_deg: rot.angle_deg * sign,
                    board_angle_deg: rot.angle_deg,
                    rate_dps: rot.rate_dps,
                    acc_dps2: rot.acc_dps2,
                    start_angles_deg: start,
                    still_before_s: v.still_s.max(1.0),
                    still_after_s: v.still_s.max(1.0),
                    fixture_rpy_deg: fixture_field(&table),
                },
            );
        }
        // Moves between poses use the move profile: check it too.
        for a in &table.chain {
            check_motion(
                "move",
                self.move_profile.vel_dps,
                self.move_profile.acc_dps2,
                a.number,
                limits,
            )?;
        }
        Ok(steps)
    }
}

/// Roll, pitch, yaw (deg) of a fixture rotation, as `turntable.fixture_rpy_deg`.
pub fn fixture_rpy_deg(r: &Rotation3<f64>) -> [f64; 3] {
    let (roll, pitch, yaw) = r.euler_angles();
    [roll, pitch, yaw].map(|v| {
        let d = v.to_degrees();
        let q = (d * 1e6).round() / 1e6;
        if q == 0.0 { 0.0 } else { q }
    })
}

/// The fixture that puts board direction `up_b` along the platform's z and
/// `ref_b` (or a board axis across `up_b`) along its x.
fn remount_fixture(up_b: &Vector3<f64>, ref_b: Option<&Vector3<f64>>) -> Rotation3<f64> {
    let z = up_b.normalize();
    let r = match ref_b {
        Some(r) => *r,
        None => {
            // The board axis most across the up direction.
            let mut best = Vector3::x();
            for c in [Vector3::x(), Vector3::y(), Vector3::z()] {
                if c.dot(&z).abs() < best.dot(&z).abs() - 1e-9 {
                    best = c;
                }
            }
            best
        }
    };
    let x = (r - z * r.dot(&z)).normalize();
    let y = z.cross(&x);
    // Rows: the board coordinates of the platform axes, so F * x_b = e_x etc.
    Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
        x.transpose(),
        y.transpose(),
        z.transpose(),
    ]))
}

fn push_remount(
    steps: &mut Vec<Step>,
    table: &mut TableGeometry,
    fixture: Rotation3<f64>,
    what: &str,
    purpose: Purpose,
) {
    table.fixture = fixture;
    let up = fixture.inverse() * Vector3::z();
    let x = fixture.inverse() * Vector3::x();
    let dir = |v: Vector3<f64>| {
        let a = SignedAxis::nearest(&v);
        if (a.vector() - v).norm() < 1e-9 {
            a.to_string()
        } else {
            format!("[{:.3}, {:.3}, {:.3}]", v.x, v.y, v.z)
        }
    };
    let rpy = fixture_rpy_deg(&fixture);
    let index = steps.len();
    steps.push(Step {
        index,
        name: format!("remount for {what}"),
        purpose,
        action: StepAction::Operator {
            instruction: format!(
                "remount the board with board {} up and board {} along the platform's reference (0 deg) mark; then confirm",
                dir(up),
                dir(x)
            ),
            fixture_rpy_deg: rpy,
        },
    });
}

/// Axis angles for a pose; on a one-axis table that cannot reach it, an
/// operator remount step first (the table only turns about the vertical).
fn resolve_pose_or_remount(
    table: &mut TableGeometry,
    p: &PoseSpec,
    field: &str,
    steps: &mut Vec<Step>,
) -> Result<[f64; 3], PlanError> {
    if let Some(ang) = &p.angles_deg {
        if ang.len() != table.axis_count() {
            return Err(invalid(
                field,
                format!(
                    "angles_deg has {} values but the table has {} axes",
                    ang.len(),
                    table.axis_count()
                ),
            ));
        }
        let mut out = [0.0; 3];
        out[..ang.len()].copy_from_slice(ang);
        return Ok(out);
    }
    let Some(up) = &p.up else {
        return Err(invalid(field, "a pose needs `up` or `angles_deg`"));
    };
    let up_v = up.vector();
    if up_v.norm().is_nan() || up_v.norm() <= 1e-6 {
        return Err(invalid(field, "`up` is not a direction"));
    }
    let ref_v = p.reference.as_ref().map(|d| d.vector());
    match table.pose_angles(&up_v, ref_v.as_ref(), &p.label()) {
        Ok(a) => Ok(a),
        Err(e) if table.axis_count() == 1 => {
            let _ = e;
            let purpose = if field.starts_with("verify") {
                Purpose::Verify
            } else {
                Purpose::Accel
            };
            push_remount(
                steps,
                table,
                remount_fixture(&up_v, ref_v.as_ref()),
                &p.label(),
                purpose,
            );
            Ok(table.pose_angles(&up_v, ref_v.as_ref(), &p.label())?)
        }
        Err(e) => Err(e.into()),
    }
}

/// As [`TableGeometry::rotation_setup`], with an operator remount on a
/// one-axis table (the rotated axis goes up, onto the table's axis).
fn rotation_setup_or_remount(
    table: &mut TableGeometry,
    axis: SignedAxis,
    steps: &mut Vec<Step>,
    purpose: Purpose,
) -> Result<([f64; 3], u8, f64), PlanError> {
    match table.rotation_setup(axis) {
        Ok(r) => Ok(r),
        Err(_) if table.axis_count() == 1 => {
            push_remount(
                steps,
                table,
                remount_fixture(&axis.vector(), None),
                &format!("rotations about {}", axis.letter()),
                purpose,
            );
            Ok(table.rotation_setup(axis)?)
        }
        Err(e) => Err(e.into()),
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

    #[test]
    fn default_plan_resolves_on_the_standard_table() {
        let steps = Plan::default()
            .resolve(&TableGeometry::standard(2), &limits())
            .unwrap();
        let accel = steps.iter().filter(|s| s.purpose == Purpose::Accel).count();
        let gyro = steps.iter().filter(|s| s.purpose == Purpose::Gyro).count();
        assert_eq!((accel, gyro), (6, 6));
        assert_eq!(steps[0].name, "accel 1/6: +Z up");
        // Duration of the calibration part: 6 x 125 s + 6 x (20 + 54) s.
        let total: f64 = steps
            .iter()
            .filter(|s| s.purpose != Purpose::Verify)
            .map(Step::nominal_s)
            .sum();
        assert!(
            (total - (6.0 * 125.0 + 6.0 * (20.0 + 54.0))).abs() < 1e-6,
            "{total}"
        );
    }

    #[test]
    fn reference_procedure_needs_three_axes() {
        let p = Plan::reference_i2nav();
        assert!(p.resolve(&TableGeometry::standard(3), &limits()).is_ok());
        let e = p
            .resolve(&TableGeometry::standard(2), &limits())
            .unwrap_err();
        assert!(e.to_string().contains("cannot be reached"), "{e}");
    }

    #[test]
    fn invalid_plans_are_rejected_before_motion() {
        let g = TableGeometry::standard(2);
        let mut p = Plan::default();
        p.accel.poses.truncate(3);
        assert!(
            p.resolve(&g, &limits())
                .unwrap_err()
                .to_string()
                .contains("at least 4")
        );
        let mut p = Plan::default();
        p.accel.poses = [
            SignedAxis::PZ,
            SignedAxis::NZ,
            SignedAxis::PZ,
            SignedAxis::NZ,
        ]
        .into_iter()
        .map(PoseSpec::up)
        .collect();
        assert!(
            p.resolve(&g, &limits())
                .unwrap_err()
                .to_string()
                .contains("span 3D")
        );
        let mut p = Plan::default();
        p.rate.rate_dps = 1900.0;
        let e = p.resolve(&g, &limits()).unwrap_err().to_string();
        assert!(e.contains("gyro range"), "{e}");
        let mut p = Plan::default();
        p.rate.axes = vec![SignedAxis::PX, SignedAxis::PY];
        assert!(
            p.resolve(&g, &limits())
                .unwrap_err()
                .to_string()
                .contains("rate.axes")
        );
    }

    #[test]
    fn a_one_axis_table_gets_operator_remounts() {
        let g = TableGeometry::standard(1);
        let steps = Plan::default().resolve(&g, &limits()).unwrap();
        let ops: Vec<&Step> = steps
            .iter()
            .filter(|s| matches!(s.action, StepAction::Operator { .. }))
            .collect();
        // +Z up needs none; -Y, -Z, +Y, +X, -X each one; X and Y rotations one
        // each (Z rotations follow the +Z-up remount before them); verify poses.
        assert!(ops.len() >= 7, "{}", ops.len());
        let StepAction::Operator { instruction, .. } = &ops[0].action else {
            unreachable!()
        };
        assert!(instruction.contains("board -Y up"), "{instruction}");
        // Every pose after a remount is reached at angle 0 with that fixture.
        for s in &steps {
            if let StepAction::Still {
                angles_deg,
                fixture_rpy_deg,
                pose,
                ..
            } = &s.action
                && s.purpose == Purpose::Accel
            {
                let mut t = g.clone();
                if let Some([r, p, y]) = fixture_rpy_deg {
                    t.fixture = Rotation3::from_euler_angles(
                        r.to_radians(),
                        p.to_radians(),
                        y.to_radians(),
                    );
                }
                let up = t.c_t_b(angles_deg).inverse() * Vector3::z();
                let want: SignedAxis = pose.split(' ').next().unwrap().parse().unwrap();
                assert!((up - want.vector()).norm() < 1e-9, "{pose}: {up:?}");
            }
        }
    }

    #[test]
    fn plan_toml_is_strict() {
        let e = Plan::from_toml("[accel]\ndwel_s = 3\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("dwel_s"), "{e}");
        let p = Plan::from_toml(
            "[accel]\ndwell_s = 60\nposes = [{up = \"+Z\", ref = \"+X\"}, {up = \"-Z\"}, {up=\"+X\"}, {up=\"-X\"}, {up=\"+Y\"}, {up=\"-Y\"}]\n[rate]\nrate_dps = 20\n",
        )
        .unwrap();
        assert_eq!(p.accel.dwell_s, 60.0);
        assert_eq!(
            p.accel.poses[0],
            PoseSpec::up_ref(SignedAxis::PZ, SignedAxis::PX)
        );
        assert_eq!(p.rate.rate_dps, 20.0);
    }
}
