//! How close to optimal: the least calibration time any plan needs for a
//! target on this table with this chip class, whatever its poses, rates,
//! durations and order.
//!
//! Each bound is a Fisher-information bound that drops what only lowers
//! the information (nuisance parameters, the other noise, priors on other
//! parameters), so it holds for every plan the solver could be given:
//!
//! - a bias (accel-b, gyro-b) under first-order Gauss-Markov drift of 1
//!   sigma `s` and correlation time `tau`: `T` seconds of data, in one
//!   window or spread over `T` seconds, carry at most `(1 + T / 2 tau) /
//!   s^2` of information about a constant bias, so `sigma^2 >= s^2 / (1 +
//!   T / 2 tau)`, that is `T >= 2 tau (s^2 / sigma^2 - 1)`; under the white
//!   noise alone (PSD `q`) `T >= q / sigma^2`;
//! - accel-K from the still windows (the solver forms the accelerometer
//!   design from them only): a second of data at specific force `f`
//!   carries `|f|^2 / q` about a row of K, split over its three elements;
//!   the RMS over the nine elements is at least `sqrt(3 q / (g^2 T))`, so
//!   the stills need `T >= 3 q / (g^2 sigma^2)`;
//! - gyro-K from the rotations: the same with the largest rate the table
//!   and the gyro range allow, `T >= 3 q / (w_max^2 sigma^2)` of turning.
//!
//! The stills and the rotations are disjoint times, so the calibration
//! lasts at least the still time plus the rotation time; the bias bounds
//! span the whole calibration. The moves between poses and the settling
//! are not in the bound (a plan could in principle keep them short), nor
//! the temperature and g-sensitivity groups (no bound given for them).

use super::{DesignContext, Group, TargetSpec};
use crate::sensor::Sensor;

/// One group's bound.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupBound {
    pub group: Group,
    /// The target, in the group's unit.
    pub target: f64,
    /// The least time of the data that informs it, s.
    pub min_time_s: f64,
    /// What the time is of (`still data`, `rotation`, `calibration`).
    pub of: &'static str,
}

/// The least calibration time for a target.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeBound {
    pub groups: Vec<GroupBound>,
    /// The least calibration data time, s: the stills' plus the
    /// rotations' bounds, or a bias bound where larger.
    pub min_calibration_s: f64,
    /// The targets given no bound (temperature and G groups).
    pub unbounded: Vec<Group>,
}

/// The least calibration time any plan needs for `targets` on the
/// context's table and chips (see the module).
pub fn lower_bound(targets: &TargetSpec, ctx: &DesignContext) -> TimeBound {
    let (sa, sg) = ctx.noise.output_sigma(&ctx.config);
    let fs = ctx.config.rate_hz.max(1) as f64;
    // White-noise PSD per axis, (unit)^2 s.
    let (qa, qg) = (sa * sa / fs, sg * sg / fs);
    let g = ctx.site.gravity_mps2();
    let (w_max, _) = ctx.max_motion();
    let drift = ctx.opts.drift;
    let mut groups = Vec::new();
    let mut unbounded = Vec::new();
    let (mut still_s, mut rot_s, mut span_s) = (0.0f64, 0.0f64, 0.0f64);
    for (group, target) in &targets.targets {
        let sigma = target / group.per_si();
        let (t, of) = match group {
            Group::AccelK => (3.0 * qa / (g * g * sigma * sigma), "still data"),
            Group::GyroK => (3.0 * qg / (w_max * w_max * sigma * sigma), "rotation"),
            Group::AccelB | Group::GyroB => {
                let (q, s) = match group.sensor() {
                    Sensor::Accel => (qa, drift.accel_sigma_mps2),
                    Sensor::Gyro => (qg, drift.gyro_sigma_dps),
                };
                let white = q / (sigma * sigma);
                let gm = 2.0 * drift.tau_s * (s * s / (sigma * sigma) - 1.0);
                // The white-noise part is on the sensor's data (the
                // accelerometer's are the stills), the drift's on the
                // span of the calibration.
                if *group == Group::AccelB {
                    still_s = still_s.max(white);
                } else {
                    span_s = span_s.max(white);
                }
                span_s = span_s.max(gm);
                if gm >= white {
                    (gm, "calibration")
                } else if *group == Group::AccelB {
                    (white, "still data")
                } else {
                    (white, "calibration")
                }
            }
            _ => {
                unbounded.push(*group);
                continue;
            }
        };
        match of {
            "still data" => still_s = still_s.max(t),
            "rotation" => rot_s = rot_s.max(t),
            _ => span_s = span_s.max(t),
        }
        groups.push(GroupBound {
            group: *group,
            target: *target,
            min_time_s: t,
            of,
        });
    }
    TimeBound {
        groups,
        min_calibration_s: (still_s + rot_s).max(span_s),
        unbounded,
    }
}
