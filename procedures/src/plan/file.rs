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
        }
    }

    /// Parse a plan file's text (strict: unknown fields are errors).
    pub fn from_toml(text: &str) -> Result<Plan, PlanError> {
        toml::from_str(text).map_err(|e| PlanError::Parse(e.to_string()))
    }
}
