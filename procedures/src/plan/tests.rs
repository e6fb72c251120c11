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

#[test]
fn a_sequence_plan_runs_its_steps_in_its_order_with_their_durations() {
    let text = r#"
[[sequence]]
up = "+Z"
dwell_s = 30

[[sequence]]
rotate = "+X"
angle_deg = -720
rate_dps = 60
acc_dps2 = 30
still_s = 4

[[sequence]]
up = "-Z"
dwell_s = 45
settle_s = 2

[[sequence]]
up = "+X"
dwell_s = 20

[[sequence]]
rotate = "+Y"
angle_deg = 360
rate_dps = 45
acc_dps2 = 20

[[sequence]]
up = "-X"
dwell_s = 20

[[sequence]]
up = "+Y"
dwell_s = 20

[[sequence]]
rotate = "+Z"
angle_deg = 360
rate_dps = 90
acc_dps2 = 90
"#;
    let p = Plan::from_toml(text).unwrap();
    let steps = p.resolve(&TableGeometry::standard(2), &limits()).unwrap();
    let cal: Vec<&Step> = steps
        .iter()
        .filter(|s| s.purpose != Purpose::Verify)
        .collect();
    assert_eq!(cal.len(), 8);
    let kinds: Vec<Purpose> = cal.iter().map(|s| s.purpose).collect();
    use Purpose::{Accel as A, Gyro as G};
    assert_eq!(kinds, [A, G, A, A, G, A, A, G]);
    match &cal[2].action {
        StepAction::Still {
            dwell_s, settle_s, ..
        } => assert_eq!((*dwell_s, *settle_s), (45.0, 2.0)),
        a => panic!("{a:?}"),
    }
    match &cal[1].action {
        StepAction::Rotation {
            board_angle_deg,
            rate_dps,
            still_before_s,
            ..
        } => assert_eq!(
            (*board_angle_deg, *rate_dps, *still_before_s),
            (-720.0, 60.0, 4.0)
        ),
        a => panic!("{a:?}"),
    }
    assert_eq!(cal[0].name, "accel 1/5: +Z up");
    assert_eq!(cal[1].name, "rate +X -720 deg (1/3)");
    // Written back, the file holds only the sequence and reads the same.
    let out = p.to_toml().unwrap();
    assert!(!out.contains("[accel]") && !out.contains("[rate]"), "{out}");
    assert_eq!(Plan::from_toml(&out).unwrap(), p);
    // The legacy form written as a sequence resolves to the same steps.
    let legacy = Plan::default();
    let as_seq = Plan {
        sequence: legacy.calibration_sequence(),
        ..Plan::default()
    };
    let a = legacy
        .resolve(&TableGeometry::standard(2), &limits())
        .unwrap();
    let b = as_seq
        .resolve(&TableGeometry::standard(2), &limits())
        .unwrap();
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.action, y.action);
    }
}

#[test]
fn bad_sequences_are_refused_naming_the_step_and_field() {
    let table = TableGeometry::standard(2);
    let err = |text: &str| {
        Plan::from_toml(text)
            .unwrap()
            .resolve(&table, &limits())
            .unwrap_err()
            .to_string()
    };
    let e = err("[[sequence]]\nup = \"+Z\"\n");
    assert!(e.contains("sequence[0].dwell_s"), "{e}");
    let e = err(
        "[[sequence]]\nrotate = \"+Z\"\nangle_deg = 360\nrate_dps = 10\nacc_dps2 = 5\ndwell_s = 3\n",
    );
    assert!(
        e.contains("sequence[0].dwell_s") && e.contains("rotation"),
        "{e}"
    );
    let e = err("[[sequence]]\nup = \"+Z\"\ndwell_s = 3\n[[sequence]]\nup = \"-Z\"\ndwell_s = 3\n");
    assert!(e.contains("do not span 3D"), "{e}");
    let e = err("[accel]\ndwell_s = 3\n[[sequence]]\nup = \"+Z\"\ndwell_s = 3\n");
    assert!(e.contains("leave [accel] and [rate] out"), "{e}");
}
