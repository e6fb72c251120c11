//! The resolved steps the executor runs, and their durations.

use crate::board::SignedAxis;
use crate::timeline::{Purpose, StepKind};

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
    /// the table stays parked (a thermal plan: [`super::thermal`]).
    Chamber(super::thermal::ChamberStep),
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
