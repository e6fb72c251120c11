//! The plan file: its types (what the table does, as TOML), the presets
//! and the strict loading.

use super::PlanError;
use crate::board::SignedAxis;
use nalgebra::Vector3;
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
pub(crate) fn short(v: f64) -> String {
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
    /// An explicit calibration sequence (`[[sequence]]`), in the order it
    /// runs, each step with its own durations; when given it replaces
    /// `[accel]` and `[rate]` (which must then be left out).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sequence: Vec<SequenceStep>,
    /// `[plan.thermal]`: the temperature points of a thermal run.
    #[serde(skip_serializing_if = "super::thermal::ThermalPlan::is_default")]
    pub thermal: super::thermal::ThermalPlan,
}

/// One step of an explicit calibration sequence: a still pose (`up`, `ref`
/// or `angles_deg` as in `accel.poses`, with `dwell_s` and `settle_s`) or
/// a rotation (`rotate` about a board axis by `angle_deg` at `rate_dps`,
/// `acc_dps2`, with `still_s` before and after).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SequenceStep {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub up: Option<Direction>,
    #[serde(default, rename = "ref", skip_serializing_if = "Option::is_none")]
    pub reference: Option<Direction>,
    /// Axis angles of a still pose, deg, axis 1 first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angles_deg: Option<Vec<f64>>,
    /// Still time captured at the pose, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dwell_s: Option<f64>,
    /// Time after arriving at the pose before capture starts, s (default 5).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settle_s: Option<f64>,
    /// The board axis a rotation step turns about.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotate: Option<SignedAxis>,
    /// The rotation, deg about the board axis, right-handed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_dps: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acc_dps2: Option<f64>,
    /// Still time before and after the rotation, s (default 10, at least 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub still_s: Option<f64>,
}

impl SequenceStep {
    /// A still pose with `up_b` up for `dwell_s` after `settle_s`.
    pub fn still(up: Direction, dwell_s: f64, settle_s: f64) -> Self {
        SequenceStep {
            up: Some(up),
            dwell_s: Some(dwell_s),
            settle_s: Some(settle_s),
            ..SequenceStep::default()
        }
    }

    /// A rotation about board axis `axis`.
    pub fn rotation(
        axis: SignedAxis,
        angle_deg: f64,
        rate_dps: f64,
        acc_dps2: f64,
        still_s: f64,
    ) -> Self {
        SequenceStep {
            rotate: Some(axis),
            angle_deg: Some(angle_deg),
            rate_dps: Some(rate_dps),
            acc_dps2: Some(acc_dps2),
            still_s: Some(still_s),
            ..SequenceStep::default()
        }
    }

    /// The pose of a still step.
    pub fn pose(&self) -> PoseSpec {
        PoseSpec {
            up: self.up.clone(),
            reference: self.reference.clone(),
            angles_deg: self.angles_deg.clone(),
        }
    }
}

/// The plan file of a plan with an explicit sequence: `[accel]` and
/// `[rate]` left out (they do not run).
#[derive(Serialize)]
struct SequencePlanFile<'a> {
    verify: &'a VerifyPlan,
    #[serde(rename = "move")]
    move_profile: &'a MoveProfile,
    sequence: &'a [SequenceStep],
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
            sequence: Vec::new(),
            thermal: super::thermal::ThermalPlan::default(),
        }
    }

    /// Parse a plan file's text (strict: unknown fields are errors).
    pub fn from_toml(text: &str) -> Result<Plan, PlanError> {
        toml::from_str(text).map_err(|e| PlanError::Parse(e.to_string()))
    }

    /// The calibration steps in the order they run, as a sequence: the
    /// `[[sequence]]` itself, or `[accel]` then `[rate]` written out (their
    /// repeats included).
    pub fn calibration_sequence(&self) -> Vec<SequenceStep> {
        if !self.sequence.is_empty() {
            return self.sequence.clone();
        }
        let (a, r) = (&self.accel, &self.rate);
        let mut out = Vec::new();
        for _ in 0..a.repeat {
            for (i, p) in a.poses.iter().enumerate() {
                out.push(SequenceStep {
                    up: p.up.clone(),
                    reference: p.reference.clone(),
                    angles_deg: p.angles_deg.clone(),
                    dwell_s: Some(a.dwell_s),
                    settle_s: Some(a.settle_s + if i > 0 { a.between_s } else { 0.0 }),
                    ..SequenceStep::default()
                });
            }
        }
        for _ in 0..r.repeat {
            for ax in &r.axes {
                for ang in &r.angles_deg {
                    out.push(SequenceStep::rotation(
                        *ax, *ang, r.rate_dps, r.acc_dps2, r.still_s,
                    ));
                }
            }
        }
        out
    }

    /// The plan file's text (`[accel]` and `[rate]` left out of a plan
    /// with an explicit sequence); [`Plan::from_toml`] reads it back.
    pub fn to_toml(&self) -> Result<String, PlanError> {
        let r = if self.sequence.is_empty() {
            toml::to_string(self)
        } else {
            toml::to_string(&SequencePlanFile {
                verify: &self.verify,
                move_profile: &self.move_profile,
                sequence: &self.sequence,
            })
        };
        r.map_err(|e| PlanError::Parse(e.to_string()))
    }
}
