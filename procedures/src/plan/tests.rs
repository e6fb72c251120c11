use super::*;
use crate::board::SignedAxis;
use crate::kinematics::TableGeometry;
use crate::timeline::Purpose;
use nalgebra::{Rotation3, Vector3};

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
                t.fixture =
                    Rotation3::from_euler_angles(r.to_radians(), p.to_radians(), y.to_radians());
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
