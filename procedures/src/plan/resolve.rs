//! Resolution: a plan checked against the devices and turned into steps
//! for one table.

use super::{PlanError, PoseSpec, Step, StepAction, invalid};
use crate::board::SignedAxis;
use crate::device::{AxisKind, TableInfo};
use crate::kinematics::TableGeometry;
use crate::timeline::Purpose;
use nalgebra::{Matrix3, Matrix4, Rotation3, Vector3};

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

impl super::Plan {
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
        if !self.sequence.is_empty() {
            if self.accel != super::AccelPlan::default() || self.rate != super::RatePlan::default()
            {
                return Err(invalid(
                    "sequence",
                    "a plan with a [[sequence]] runs only its sequence: leave [accel] and [rate] out",
                ));
            }
            self.resolve_sequence(&mut table, limits, &mut steps, &fixture_field)?;
        } else {
            // Gravity directions must span 3D affinely: rank [u 1] = 4.
            let mut m = Matrix4::<f64>::zeros();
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

    /// The steps of an explicit `[[sequence]]`, in its order.
    fn resolve_sequence(
        &self,
        table: &mut TableGeometry,
        limits: &PlanLimits,
        steps: &mut Vec<Step>,
        fixture_field: &dyn Fn(&TableGeometry) -> Option<[f64; 3]>,
    ) -> Result<(), PlanError> {
        let seq = &self.sequence;
        let is_rotation = |s: &super::SequenceStep| s.rotate.is_some();
        let n_still = seq.iter().filter(|s| !is_rotation(s)).count();
        let n_rot = seq.len() - n_still;
        let (mut k_still, mut k_rot) = (0, 0);
        let mut m = Matrix4::<f64>::zeros();
        let mut span = Matrix3::<f64>::zeros();
        for (i, s) in seq.iter().enumerate() {
            let field = format!("sequence[{i}]");
            let refuse = |name: &str, given: bool, why: &str| {
                if given {
                    Err(invalid(&format!("{field}.{name}"), why.to_string()))
                } else {
                    Ok(())
                }
            };
            let index = steps.len();
            if let Some(ax) = s.rotate {
                const WHY: &str = "not a field of a rotation step (rotate = ...): a rotation has angle_deg, rate_dps, acc_dps2 and still_s";
                refuse("up", s.up.is_some(), WHY)?;
                refuse("ref", s.reference.is_some(), WHY)?;
                refuse("angles_deg", s.angles_deg.is_some(), WHY)?;
                refuse("dwell_s", s.dwell_s.is_some(), WHY)?;
                refuse("settle_s", s.settle_s.is_some(), WHY)?;
                let need = |name: &str, v: Option<f64>| {
                    v.ok_or_else(|| {
                        invalid(
                            &format!("{field}.{name}"),
                            "a rotation step needs angle_deg, rate_dps and acc_dps2",
                        )
                    })
                };
                let ang = need("angle_deg", s.angle_deg)?;
                let rate = need("rate_dps", s.rate_dps)?;
                let acc = need("acc_dps2", s.acc_dps2)?;
                let still = s.still_s.unwrap_or(10.0);
                if !(ang.is_finite() && ang.abs() >= 90.0 && ang.abs() <= 1e6) {
                    return Err(invalid(
                        &format!("{field}.angle_deg"),
                        format!("{ang} deg: rotations must be between 90 and 1e6 deg in size"),
                    ));
                }
                if !(still.is_finite() && still >= 1.0) {
                    return Err(invalid(
                        &format!("{field}.still_s"),
                        "needs at least 1 s of still data around each rotation to check the table is at rest",
                    ));
                }
                let (start, table_axis, sign) =
                    rotation_setup_or_remount(table, ax, steps, Purpose::Gyro)?;
                check_motion(&field, rate, acc, table_axis, limits)?;
                span += ax.vector() * ax.vector().transpose();
                k_rot += 1;
                steps.push(Step {
                    index: steps.len(),
                    name: format!("rate {ax} {ang:+} deg ({k_rot}/{n_rot})"),
                    purpose: Purpose::Gyro,
                    action: StepAction::Rotation {
                        board_axis: ax,
                        table_axis,
                        table_angle_deg: ang * sign,
                        board_angle_deg: ang,
                        rate_dps: rate,
                        acc_dps2: acc,
                        start_angles_deg: start,
                        still_before_s: still,
                        still_after_s: still,
                        fixture_rpy_deg: fixture_field(table),
                    },
                });
            } else {
                const WHY: &str = "not a field of a still step (up = ... or angles_deg = ...): a still has dwell_s and settle_s";
                refuse("angle_deg", s.angle_deg.is_some(), WHY)?;
                refuse("rate_dps", s.rate_dps.is_some(), WHY)?;
                refuse("acc_dps2", s.acc_dps2.is_some(), WHY)?;
                refuse("still_s", s.still_s.is_some(), WHY)?;
                let dwell = s.dwell_s.ok_or_else(|| {
                    invalid(
                        &format!("{field}.dwell_s"),
                        "a still step needs dwell_s (or rotate = AXIS for a rotation)",
                    )
                })?;
                check_positive(&format!("{field}.dwell_s"), dwell)?;
                let settle = s.settle_s.unwrap_or(5.0);
                check_nonneg(&format!("{field}.settle_s"), settle)?;
                let p = s.pose();
                let angles = resolve_pose_or_remount(table, &p, &field, steps)?;
                let up_b = table.c_t_b(&angles).inverse() * Vector3::z();
                let v = nalgebra::Vector4::new(up_b.x, up_b.y, up_b.z, 1.0);
                m += v * v.transpose();
                k_still += 1;
                steps.push(Step {
                    index: steps.len(),
                    name: format!("accel {k_still}/{n_still}: {}", p.label()),
                    purpose: Purpose::Accel,
                    action: StepAction::Still {
                        pose: p.label(),
                        angles_deg: angles,
                        settle_s: settle,
                        dwell_s: dwell,
                        fixture_rpy_deg: fixture_field(table),
                    },
                });
            }
            debug_assert!(steps.len() > index);
        }
        if n_still < 4 || {
            let sv = m.svd(false, false).singular_values;
            sv.min() < 1e-6 * sv.max()
        } {
            return Err(invalid(
                "sequence",
                format!(
                    "the {n_still} still poses' up directions do not span 3D: K and b cannot be determined (12 unknowns need at least 4 poses spanning 3D)"
                ),
            ));
        }
        if span.determinant().abs() < 1e-9 {
            return Err(invalid(
                "sequence",
                "the rotation axes do not span 3D: every column of the gyro K needs a rotation (rotate about X, Y and Z)",
            ));
        }
        Ok(())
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
