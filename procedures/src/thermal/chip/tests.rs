//! The chip fit's tests: the truth recovered over the range, a ramp's
//! shared drift, the clamp at the edges, the typed errors.

use super::*;
use crate::rng::SimRng;
use crate::solve::{Estimate, NotEstimated, TempRange, decompose};

/// A truth whose every parameter moves with temperature: b and the
/// diagonal of K quadratically, the rest linearly, G constant.
fn truth(sensor: Sensor, t: f64) -> SensorModel {
    let d = t - 25.0;
    let (b0, b1, b2) = match sensor {
        // deg/s: 0.3 deg/s, 18 deg/h per degC, a realistic curvature.
        Sensor::Gyro => (0.3, 0.005, 4e-5),
        // m/s^2: 30 mg, 0.15 mg per degC.
        Sensor::Accel => (0.3, 1.5e-3, 1e-5),
    };
    let mut m = SensorModel {
        kind: ModelKind::Thermal,
        t_ref_c: t,
        ..SensorModel::IDEAL
    };
    for i in 0..3 {
        let s = 1.0 + i as f64 * 0.3;
        m.b[i] = s * (b0 + b1 * d + b2 * d * d);
        for j in 0..3 {
            m.k[(i, j)] = if i == j {
                1.0 + 2e-3 * s + 40e-6 * d + 2e-7 * d * d
            } else {
                1e-3 * (i as f64 - j as f64) + 5e-6 * d
            };
        }
        if sensor == Sensor::Gyro {
            m.g[(i, (i + 1) % 3)] = 0.01 * s;
        }
    }
    m
}

/// A calibration of `truth` at `t` with noise `frac` of each sigma,
/// stated about `t_ref` (as a solve states it about its samples' mean).
fn calibration(sensor: Sensor, t: f64, t_ref: f64, rng: &mut SimRng, g: bool) -> SensorCalibration {
    let tr = truth(sensor, t);
    let mut sigma = SensorModel {
        kind: ModelKind::Thermal,
        t_ref_c: t_ref,
        k: Matrix3::from_element(20e-6),
        b: Vector3::from_element(if sensor == Sensor::Gyro { 2e-4 } else { 1e-4 }),
        b_tc: Vector3::from_element(1e-5),
        s_tc: Vector3::from_element(1e-6),
        g: Matrix3::from_element(if g { 2e-4 } else { 0.0 }),
    };
    let mut model = tr;
    for p in Param::all() {
        let noisy = p.get(&tr) + p.get(&sigma) * rng.normal();
        p.set(&mut model, noisy);
    }
    if !g {
        model.g = Matrix3::zeros();
    }
    // The point's own temperature terms (as the solve finds them over
    // the point's small span), then restated about t_ref.
    let h = 0.5;
    let up = truth(sensor, t + h);
    let down = truth(sensor, t - h);
    model.b_tc = (up.b - down.b) / (2.0 * h);
    model.s_tc = (up.k - down.k).diagonal() / (2.0 * h);
    let model = model.at_reference(t_ref);
    sigma.t_ref_c = t_ref;
    let est = |on: bool| {
        if on {
            Estimate::Estimated
        } else {
            Estimate::NotEstimated(NotEstimated::Disabled)
        }
    };
    SensorCalibration {
        k: model.k,
        b: model.b,
        k_sigma: sigma.k,
        b_sigma: sigma.b,
        model,
        sigma,
        bias_tc: Estimate::Estimated,
        scale_tc: Estimate::Estimated,
        g: est(g && sensor == Sensor::Gyro),
        residual_rms: Vector3::zeros(),
        raw_residual_rms: Vector3::zeros(),
        condition: 10.0,
        observations: 100,
        decomposition: decompose(&model.k),
    }
}

const TEMPS: [f64; 6] = [-10.0, 5.0, 20.0, 35.0, 50.0, 65.0];

fn points(chip: usize, seed: u64, g: bool) -> Vec<ChipPoint> {
    let mut rng = SimRng::new(seed);
    TEMPS
        .iter()
        .map(|&t| {
            let t_ref = t + 0.3 * rng.normal();
            ChipPoint {
                temp_c: t,
                cal: ChipCalibration {
                    index: chip,
                    accel: calibration(Sensor::Accel, t, t_ref, &mut rng, g),
                    gyro: calibration(Sensor::Gyro, t, t_ref, &mut rng, g),
                    temperature: Some(TempRange {
                        mean_c: t,
                        min_c: t - 0.1,
                        max_c: t + 0.1,
                    }),
                },
            }
        })
        .collect()
}

#[test]
fn names_follow_the_sensor_model_and_parse_back() {
    let names: Vec<String> = Param::all().map(|p| p.name()).collect();
    assert_eq!(names.len(), 21);
    assert_eq!(&names[..4], ["K_xx", "K_xy", "K_xz", "K_yx"]);
    assert_eq!(&names[9..12], ["b_x", "b_y", "b_z"]);
    assert_eq!(names[20], "G_zz");
    for p in Param::all() {
        assert_eq!(Param::parse(&p.name()), Some(p));
    }
    assert_eq!(Param::parse("K_xw"), None);
    assert_eq!(Param::B { axis: 1 }.unit(Sensor::Gyro), "deg/s");
    assert_eq!(Param::K { row: 0, col: 2 }.unit(Sensor::Accel), "1");
    assert_eq!(
        Param::G { row: 0, col: 2 }.unit(Sensor::Gyro),
        "deg/s/(m/s^2)"
    );
}

#[test]
fn the_chip_model_recovers_the_truth_over_the_range() {
    let th = fit_chip(&points(3, 11, true), &FitOptions::default()).unwrap();
    assert_eq!((th.index, th.ref_c, th.valid_c), (3, 27.5, (-10.0, 65.0)));
    assert_eq!(th.points_c, TEMPS);
    assert_eq!(th.accel.params.len(), 12);
    assert_eq!(th.gyro.params.len(), 21);
    assert!(!th.accel.has_g() && th.gyro.has_g());
    // The quadratic bias needs order 2.
    let bx = th.gyro.get(Param::B { axis: 0 }).unwrap();
    assert!(bx.fit.order() >= 2, "{:?}", bx.fit.heldout);
    for t in [-10.0, -3.0, 12.5, 27.5, 42.0, 57.5, 65.0] {
        let m = th.models_at(t);
        assert_eq!((m.temp_c, m.clamped), (t, None));
        for (sensor, got) in [(Sensor::Accel, m.accel), (Sensor::Gyro, m.gyro)] {
            let want = truth(sensor, t);
            let tp = th.sensor(sensor);
            for p in &tp.params {
                let e = p.fit.eval(t);
                let err = p.param.get(&got) - p.param.get(&want);
                assert!(
                    err.abs() < 5.0 * e.sigma,
                    "{sensor} {} at {t}: error {err} sigma {}",
                    p.param,
                    e.sigma
                );
            }
            // The slopes are the truth's temperature coefficients.
            let h = 0.5;
            let tc = (truth(sensor, t + h).b - truth(sensor, t - h).b) / (2.0 * h);
            assert!((got.b_tc - tc).norm() < 0.05 * tc.norm(), "{sensor} {t}");
        }
        // Compensation at t inverts the truth at t.
        let u = Vector3::new(10.0, -20.0, 5.0);
        let f = Vector3::new(0.0, 0.0, 9.8);
        let meas = truth(Sensor::Gyro, t).measure(&u, &f, t);
        let back = m.gyro.compensate(&meas, &f, t).unwrap();
        assert!((back - u).norm() < 0.01, "{t}: {back}");
    }
}

#[test]
fn a_repetition_during_a_ramp_is_solved_unbiased_at_its_measured_mean() {
    use crate::board::BoardGeometry;
    use crate::dataset::{self, DatasetInput, SessionFrames};
    use crate::device::{ArrayConfig, LinkCounters};
    use crate::earth::Site;
    use crate::kinematics::TableGeometry;
    use crate::plan::{Plan, thermal::ThermalPlan};
    use crate::signal::ChipClass;
    use crate::solve::{SolveOptions, solve_chip_with};
    use crate::synth::{self, SynthOptions};
    // The default thermal subset while the board ramps at 1 degC/min
    // from 20 degC: about 8 degC over the repetition, sample by sample.
    let mut plan = ThermalPlan::default().point_plan(&Plan::default());
    plan.verify.poses.clear();
    plan.verify.rotations.clear();
    let table = TableGeometry::standard(2);
    let geometry = BoardGeometry::reference16();
    let truths = synth::draw_chips_of(7, 16, ChipClass::Realistic);
    let opts = SynthOptions {
        board_temp_c: vec![(0.0, 20.0), (1000.0, 20.0 + 1000.0 / 60.0)],
        ..SynthOptions::default()
    };
    let run = synth::simulate_with(
        &plan,
        &table,
        &Site::REFERENCE,
        &geometry,
        &truths,
        7,
        &opts,
    )
    .unwrap();
    let sessions = [SessionFrames {
        session: 1,
        frames: &run.frames,
        sync_count_before: run.sync_count_before,
    }];
    let ds = dataset::build(&DatasetInput {
        serial: "RAMP".into(),
        steps: &run.steps,
        rejected: &[],
        sessions: &sessions,
        geometry: &geometry,
        config: ArrayConfig::DEFAULT,
        table: &table,
        site: Site::REFERENCE,
        counters: LinkCounters::default(),
    })
    .unwrap();
    let (mut worst_a, mut worst_g, mut off_a) = (0.0f64, 0.0f64, 0.0f64);
    for (c, truth) in truths.iter().enumerate() {
        let cal = solve_chip_with(&ds, c, &SolveOptions::default()).unwrap();
        let p = ChipPoint::of(cal).unwrap();
        let span = p.cal.temperature.map(|t| t.max_c - t.min_c).unwrap();
        assert!(span > 6.0, "chip {c}: {span} degC over the repetition");
        // The point's temperature: the chip's measured mean, inside the ramp.
        let t = p.temp_c;
        assert!(t > 22.0 && t < 27.0, "chip {c}: {t}");
        let (a, g) = (&p.cal.accel, &p.cal.gyro);
        let ea = (a.model.b_at(t) - truth.accel.b_at(t)).component_div(&a.sigma.b);
        let eg = (g.model.b_at(t) - truth.gyro.b_at(t)).component_div(&g.sigma.b);
        worst_a = worst_a.max(ea.amax());
        worst_g = worst_g.max(eg.amax());
        // At the repetition's first temperature instead of its mean
        // the bias would be off by many sigma: the test can tell.
        let start = t - 0.5 * span;
        let ea0 = (a.model.b_at(t) - truth.accel.b_at(start)).component_div(&a.sigma.b);
        off_a = off_a.max(ea0.amax());
    }
    assert!(worst_a < 4.5 && worst_g < 4.5, "{worst_a} {worst_g} sigma");
    assert!(off_a > 10.0, "{off_a}");
}

/// The repetitions of a ramp, back to back: 20 of 75 s, 1.25 degC
/// apart from 17 degC, each chip bias off by the chip's Gauss-Markov
/// drift averaged over its repetition (the drift going on from one to
/// the next, 1 s steps), each point's bias 1-sigma its own noise and
/// that drift's share inside it (as the solve states it).
fn ramp_points(seed: u64) -> (Vec<ChipPoint>, Vec<PointTime>) {
    let (reps, len_s) = (20usize, 75.0);
    let drift = BiasDrift::ICM20602;
    let mut rng = SimRng::new(seed);
    let phi = (-1.0 / drift.tau_s).exp();
    let mut d = [Vector3::zeros(); 2];
    for (k, s) in [Sensor::Accel, Sensor::Gyro].into_iter().enumerate() {
        d[k] = Vector3::from_fn(|_, _| drift.sigma(s) * rng.normal());
    }
    let share = |s: Sensor| {
        drift.sigma(s).powi(2) * gm_overlap(0.0, len_s, 0.0, len_s, drift.tau_s) / (len_s * len_s)
    };
    let mut points = Vec::new();
    let mut times = Vec::new();
    for k in 0..reps {
        let t = 17.0 + 1.25 * k as f64;
        let mut mean = [Vector3::zeros(); 2];
        for _ in 0..len_s as usize {
            for (j, s) in [Sensor::Accel, Sensor::Gyro].into_iter().enumerate() {
                let w = Vector3::from_fn(|_, _| rng.normal());
                d[j] = d[j] * phi + w * (drift.sigma(s) * (1.0 - phi * phi).sqrt());
                mean[j] += d[j] / len_s;
            }
        }
        let mut cal = |s: Sensor, j: usize| {
            let mut c = calibration(s, t, t, &mut rng, false);
            c.model.b += mean[j];
            c.b = c.model.b;
            c.sigma.b = c.sigma.b.map(|w| (w * w + share(s)).sqrt());
            c.b_sigma = c.sigma.b;
            c
        };
        let (accel, gyro) = (cal(Sensor::Accel, 0), cal(Sensor::Gyro, 1));
        points.push(ChipPoint {
            temp_c: t,
            cal: ChipCalibration {
                index: 4,
                accel,
                gyro,
                temperature: Some(TempRange {
                    mean_c: t,
                    min_c: t - 0.6,
                    max_c: t + 0.6,
                }),
            },
        });
        times.push(PointTime {
            session: 1,
            t0_s: k as f64 * len_s,
            t1_s: (k + 1) as f64 * len_s,
        });
    }
    (points, times)
}

/// Over 40 ramps: the RMS over the biases of |model - truth| / sigma at
/// both ends and the middle of the range and of the slope in the
/// middle, for the fit with the shared drift and the independent one.
fn ramp_pulls() -> (f64, f64) {
    let (mut shared, mut independent, mut n) = (0.0, 0.0, 0usize);
    for seed in 1..=40 {
        let (points, times) = ramp_points(seed);
        let opts = FitOptions::default();
        let th = fit_chip_in_time(&points, &times, &BiasDrift::ICM20602, &opts).unwrap();
        let plain = fit_chip(&points, &opts).unwrap();
        for (sum, th) in [(&mut shared, &th), (&mut independent, &plain)] {
            for sensor in [Sensor::Accel, Sensor::Gyro] {
                for axis in 0..3 {
                    let p = th.sensor(sensor).get(Param::B { axis }).unwrap();
                    let truth_b = |t: f64| truth(sensor, t).b[axis];
                    let (lo, hi) = p.fit.valid_c;
                    for t in [lo, th.ref_c, hi] {
                        let e = p.fit.eval(t);
                        *sum += ((e.value - truth_b(t)) / e.sigma).powi(2);
                    }
                    let slope = (truth_b(th.ref_c + 0.5) - truth_b(th.ref_c - 0.5)) / 1.0;
                    let z = (p.fit.slope(th.ref_c) - slope) / p.fit.slope_sigma(th.ref_c);
                    *sum += z * z;
                }
            }
        }
        n += 24;
    }
    ((shared / n as f64).sqrt(), (independent / n as f64).sqrt())
}

#[test]
fn a_ramp_with_a_shared_drift_recovers_its_bias_and_slope_within_its_sigma() {
    let (shared, independent) = ramp_pulls();
    eprintln!("pull rms: shared drift {shared:.2}, independent {independent:.2}");
    // Its sigma says what the shared drift leaves: pulls of about one.
    assert!((0.6..1.5).contains(&shared), "pull rms {shared}");
    // Taken as independent, the 20 points would average the drift down
    // as if each drew it afresh: the sigma understates the error.
    assert!(independent > 1.8, "independent pull rms {independent}");
    // Beyond the ramp's last repetition the model clamps and says so.
    let (points, times) = ramp_points(3);
    let th = fit_chip_in_time(
        &points,
        &times,
        &BiasDrift::ICM20602,
        &FitOptions::default(),
    )
    .unwrap();
    assert_eq!(th.valid_c, (17.0, 17.0 + 1.25 * 19.0));
    let m = th.models_at(45.0);
    assert_eq!((m.temp_c, m.clamped), (th.valid_c.1, Some(Clamp::Above)));
    assert_eq!(m.accel.b, th.models_at(th.valid_c.1).accel.b);
    assert_eq!(th.models_at(10.0).clamped, Some(Clamp::Below));
    // One time span per point.
    assert_eq!(
        fit_chip_in_time(
            &points,
            &times[1..],
            &BiasDrift::ICM20602,
            &FitOptions::default()
        )
        .unwrap_err()
        .to_string(),
        "19 point times for 20 points: one time span per point"
    );
}

#[test]
fn points_far_apart_in_time_fit_as_independent_ones() {
    // Hours apart, the drift (200 s) shares nothing between points.
    let pts = points(2, 8, true);
    let times: Vec<PointTime> = (0..pts.len())
        .map(|k| PointTime {
            session: 1,
            t0_s: 3600.0 * k as f64,
            t1_s: 3600.0 * k as f64 + 480.0,
        })
        .collect();
    let opts = FitOptions::default();
    let th = fit_chip_in_time(&pts, &times, &BiasDrift::NONE, &opts).unwrap();
    assert_eq!(th, fit_chip(&pts, &opts).unwrap());
    let far = fit_chip_in_time(&pts, &times, &BiasDrift::ICM20602, &opts).unwrap();
    let b = |t: &ChipThermal| t.accel.get(Param::B { axis: 1 }).unwrap().fit.clone();
    let (got, want) = (b(&far), b(&th));
    // The same fit (every point's variance raised alike to the drift's
    // share over its 480 s, the correlation between points e^-15.6)...
    assert_eq!(got.order(), want.order());
    for (g, w) in got.coeffs.iter().zip(&want.coeffs) {
        assert!((g - w).abs() < 1e-5 * w.abs(), "{g} {w}");
    }
    // ...with the drift's share in each point's 1-sigma.
    assert!(got.sigmas[0] > 2.0 * want.sigmas[0], "{got:?} {want:?}");
}

#[test]
fn outside_the_range_the_models_clamp_to_the_edge() {
    let th = fit_chip(&points(0, 2, true), &FitOptions::default()).unwrap();
    let m = th.models_at(80.0);
    assert_eq!(
        (m.asked_c, m.temp_c, m.clamped),
        (80.0, 65.0, Some(Clamp::Above))
    );
    let edge = th.models_at(65.0);
    assert_eq!(m.gyro.b, edge.gyro.b);
    assert_eq!(m.gyro.b_tc, Vector3::zeros());
    // Compensating at the asked temperature gives the edge's values.
    let meas = Vector3::new(1.0, 2.0, 3.0);
    let f = Vector3::zeros();
    assert_eq!(
        m.accel.compensate(&meas, &f, 80.0),
        m.accel.compensate(&meas, &f, 65.0)
    );
    assert_eq!(th.models_at(-40.0).clamped, Some(Clamp::Below));
}

#[test]
fn g_is_left_out_where_no_point_estimated_it() {
    let th = fit_chip(&points(0, 5, false), &FitOptions::default()).unwrap();
    assert!(!th.gyro.has_g());
    assert_eq!(th.models_at(20.0).gyro.g, Matrix3::zeros());
    // Estimated at two points only: fitted over those two.
    let mut pts = points(0, 5, false);
    for p in &mut pts[2..4] {
        p.cal.gyro = calibration(Sensor::Gyro, p.temp_c, p.temp_c, &mut SimRng::new(1), true);
    }
    let th = fit_chip(&pts, &FitOptions::default()).unwrap();
    let g = th.gyro.get(Param::G { row: 0, col: 1 }).unwrap();
    assert_eq!(g.points.len(), 2);
    assert_eq!(g.fit.valid_c, (20.0, 35.0));
    assert!((th.models_at(27.0).gyro.g[(0, 1)] - 0.01).abs() < 5e-3);
}

#[test]
fn bad_points_are_typed_errors_naming_the_parameter() {
    assert_eq!(
        fit_chip(&[], &FitOptions::default()),
        Err(ThermalError::NoPoints)
    );
    let mut pts = points(1, 3, true);
    pts[4].cal.index = 2;
    assert_eq!(
        fit_chip(&pts, &FitOptions::default())
            .unwrap_err()
            .to_string(),
        "point 4 is chip 2's calibration, point 0 chip 1's: one chip per fit"
    );
    let mut pts = points(1, 3, true);
    pts[2].cal.gyro.sigma.b[1] = 0.0;
    pts[2].cal.gyro.sigma.b_tc[1] = 0.0;
    assert_eq!(
        fit_chip(&pts, &FitOptions::default())
            .unwrap_err()
            .to_string(),
        "chip 1 gyro b_y: point 2: sigma = 0 must be positive"
    );
    let mut pts = points(1, 3, true);
    pts[0].temp_c = f64::NAN;
    assert!(matches!(
        fit_chip(&pts, &FitOptions::default()),
        Err(ThermalError::NotFinite {
            index: 0,
            what: "temp_c",
            ..
        })
    ));
    assert_eq!(ChipPoint::of(pts[1].cal).map(|p| p.temp_c), Some(5.0));
}

#[test]
fn a_points_time_is_its_steps_marks_in_its_main_session() {
    use crate::device::Mark;
    use crate::plan::thermal::PointSpan;
    use crate::timeline::{MarkLabel, Purpose, StepKind, StepRecord};
    let record = |index: usize, session: u32, ms: [u64; 2]| StepRecord {
        index,
        name: format!("step {index}"),
        purpose: Purpose::Accel,
        kind: StepKind::Still {
            pose: "+Z up".into(),
            angles_deg: [0.0; 3],
            fixture_rpy_deg: None,
        },
        session,
        attempt: 1,
        marks: vec![
            (MarkLabel::StepStart, Mark { no: 1, t_ms: ms[0] }),
            (MarkLabel::StepEnd, Mark { no: 2, t_ms: ms[1] }),
        ],
        samples: Vec::new(),
    };
    let span = PointSpan {
        point: Some(1),
        setpoint_c: 20.0,
        chamber_step: 4,
        steps: 5..8,
    };
    // Steps 5..8 in session 1, one of them again after a resume (session
    // 2), and the neighbours' steps 4 and 8.
    let records = vec![
        record(4, 1, [0, 900]),
        record(6, 1, [2_000, 2_500]),
        record(5, 1, [1_000, 1_900]),
        record(7, 2, [100, 400]),
        record(8, 1, [3_000, 9_000]),
    ];
    assert_eq!(
        PointTime::of_span(&records, &span),
        Some(PointTime {
            session: 1,
            t0_s: 1.0,
            t1_s: 2.5
        })
    );
    assert_eq!(PointTime::of_span(&records[..1], &span), None);
}
