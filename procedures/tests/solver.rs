//! Solver, dataset and i2Nav import tests on synthetic runs.

use procedures::board::BoardGeometry;
use procedures::dataset::{self, BoardDataset, DatasetError, DatasetInput, SessionFrames};
use procedures::device::{ArrayConfig, LinkCounters};
use procedures::earth::Site;
use procedures::kinematics::TableGeometry;
use procedures::plan::Plan;
use procedures::signal::NoiseDensity;
use procedures::solve::{self, SolveError};
use procedures::synth::{self, SynthOptions, SynthRun};
use procedures::timeline::Purpose;
use std::sync::OnceLock;

/// A short plan with the default structure (keeps each test to seconds).
fn short_plan() -> Plan {
    let mut p = Plan::default();
    p.accel.dwell_s = 12.0;
    p.accel.settle_s = 1.0;
    p.rate.angles_deg = vec![-360.0, 360.0];
    p.rate.rate_dps = 60.0;
    p.rate.acc_dps2 = 30.0;
    p.rate.still_s = 3.0;
    p.verify.poses.clear();
    p.verify.rotations.clear();
    p.move_profile.vel_dps = 60.0;
    p.move_profile.acc_dps2 = 60.0;
    p
}

fn run(plan: &Plan, table: &TableGeometry, seed: u64, opts: &SynthOptions) -> SynthRun {
    run_of(plan, table, seed, opts, &synth::draw_board(seed))
}

/// Today's ideal chips at a constant temperature (`opts` should be ideal).
fn run_ideal(plan: &Plan, table: &TableGeometry, seed: u64, opts: &SynthOptions) -> SynthRun {
    run_of(plan, table, seed, opts, &synth::draw_board_ideal(seed))
}

fn run_of(
    plan: &Plan,
    table: &TableGeometry,
    seed: u64,
    opts: &SynthOptions,
    truths: &[procedures::signal::ChipTruth],
) -> SynthRun {
    let geometry = BoardGeometry::reference16();
    synth::simulate_with(plan, table, &Site::REFERENCE, &geometry, truths, seed, opts).unwrap()
}

/// The linear model with white noise only: what the ideal chips are.
fn ideal_opts() -> solve::SolveOptions {
    solve::SolveOptions {
        model: procedures::sensor::ModelKind::Linear,
        drift: procedures::signal::BiasDrift::NONE,
        ..solve::SolveOptions::default()
    }
}

fn solve_ideal(ds: &BoardDataset) -> Vec<Result<solve::ChipCalibration, SolveError>> {
    (0..ds.geometry.len())
        .map(|i| solve::solve_chip_with(ds, i, &ideal_opts()))
        .collect()
}

fn build(run: &SynthRun, table: &TableGeometry) -> Result<BoardDataset, DatasetError> {
    let geometry = BoardGeometry::reference16();
    let sessions = [SessionFrames {
        session: 1,
        frames: &run.frames,
        sync_count_before: run.sync_count_before,
    }];
    dataset::build(&DatasetInput {
        serial: "SIM-0001".into(),
        steps: &run.steps,
        rejected: &[],
        sessions: &sessions,
        geometry: &geometry,
        config: ArrayConfig::DEFAULT,
        table,
        site: Site::REFERENCE,
        counters: LinkCounters::default(),
    })
}

/// One short run on the standard table and its dataset, shared by the tests.
fn base() -> &'static (SynthRun, BoardDataset) {
    static BASE: OnceLock<(SynthRun, BoardDataset)> = OnceLock::new();
    BASE.get_or_init(|| {
        let table = TableGeometry::standard(2);
        let r = run(&short_plan(), &table, 11, &SynthOptions::default());
        let ds = build(&r, &table).unwrap();
        (r, ds)
    })
}

#[test]
fn solver_recovers_all_sixteen_chips_within_their_sigma() {
    let (r, ds) = base();
    assert_eq!(ds.rotations.len(), 6);
    assert_eq!(ds.still_for(Purpose::Accel).count(), 6);
    // Each rotation's still parts feed the gyro bias.
    assert_eq!(ds.still_for(Purpose::Gyro).count(), 12);
    let results = solve::solve_board(ds);
    let worst = worst_z_by_group(&results, r);
    eprintln!("worst |error| / sigma per parameter {worst:.2?}");
    assert!(
        worst.iter().all(|z| *z < 4.5),
        "worst normalised error {worst:?}"
    );
    // Realistic chips warming up: every new parameter is estimated.
    assert!(worst.iter().all(|z| *z > 0.0), "{worst:?}");
    for cal in results.iter().map(|c| c.as_ref().unwrap()) {
        let (sa, sg) = NoiseDensity::ICM20602.output_sigma(&ArrayConfig::DEFAULT);
        for i in 0..3 {
            // Post-fit residuals are the white noise; raw ones are far larger.
            assert!((cal.accel.residual_rms[i] / sa - 1.0).abs() < 0.05);
            assert!((cal.gyro.residual_rms[i] / sg - 1.0).abs() < 0.05);
        }
        assert!(cal.gyro.raw_residual_rms.norm() > 3.0 * sg);
        assert!(cal.accel.raw_residual_rms.norm() > 3.0 * sa);
        assert!(cal.accel.condition < 10.0 && cal.gyro.condition < 10.0);
        // The decomposition is that of the estimate.
        let d = solve::decompose(&cal.accel.k);
        assert_eq!(d, cal.accel.decomposition);
    }
}

#[test]
fn decomposition_of_a_known_k() {
    use nalgebra::{Matrix3, Rotation3, Vector3};
    // K = S C: scale 1000/-500/200 ppm rows times a small rotation.
    let c = Rotation3::from_scaled_axis(Vector3::new(1e-3, -2e-3, 0.5e-3));
    let s = Matrix3::from_diagonal(&Vector3::new(1.001, 0.9995, 1.0002));
    let d = solve::decompose(&(s * c.matrix()));
    assert!(
        (d.scale_ppm - Vector3::new(1000.0, -500.0, 200.0)).norm() < 1e-6,
        "{d:?}"
    );
    assert!(d.nonorthogonality_mrad.norm() < 1e-9, "{d:?}");
    // Rows are orthogonal, so the polar factor is C (up to the scale's tiny
    // non-commutation, second order).
    assert!(
        (d.misalignment_mrad - Vector3::new(1.0, -2.0, 0.5)).norm() < 2e-3,
        "{d:?}"
    );
    // A skew of 1 mrad between x and y.
    let mut k = Matrix3::identity();
    k[(1, 0)] = 1e-3;
    let d = solve::decompose(&k);
    assert!((d.nonorthogonality_mrad.z - 1.0).abs() < 1e-3, "{d:?}");
    assert!(d.nonorthogonality_mrad.x.abs() < 1e-9);
}

fn short_i2nav_plan() -> Plan {
    let mut p = Plan::reference_i2nav();
    p.accel.dwell_s = 20.0;
    p.accel.settle_s = 1.0;
    p.accel.between_s = 2.0;
    p.rate.angles_deg = vec![-360.0, 360.0];
    p.rate.rate_dps = 60.0;
    p.rate.acc_dps2 = 30.0;
    p.rate.still_s = 3.0;
    p.verify.poses.clear();
    p.verify.rotations.clear();
    p.move_profile.vel_dps = 60.0;
    p.move_profile.acc_dps2 = 60.0;
    p
}

/// Largest |estimate - truth| / sigma over every estimated parameter of
/// every chip (K, b, and where estimated the tempcos and G), against the
/// truth restated at the calibration's reference temperature.
fn worst_z(
    results: &[Result<procedures::solve::ChipCalibration, SolveError>],
    run: &SynthRun,
) -> f64 {
    worst_z_by_group(results, run)
        .into_iter()
        .fold(0.0, f64::max)
}

/// [`worst_z`] per parameter column ([`procedures::sensor::PARAMS`]), both
/// sensors pooled; 0 for a column never estimated.
fn worst_z_by_group(
    results: &[Result<procedures::solve::ChipCalibration, SolveError>],
    run: &SynthRun,
) -> [f64; procedures::sensor::N_PARAMS] {
    let mut worst = [0.0f64; procedures::sensor::N_PARAMS];
    for (i, res) in results.iter().enumerate() {
        let cal = res.as_ref().unwrap_or_else(|e| panic!("chip {i}: {e}"));
        let t = &run.truths[i];
        for (est, truth) in [(&cal.accel, &t.accel), (&cal.gyro, &t.gyro)] {
            let truth = truth.at_reference(est.model.t_ref_c);
            for a in 0..3 {
                let (e, s, t) = (est.model.params(a), est.sigma.params(a), truth.params(a));
                for j in 0..procedures::sensor::N_PARAMS {
                    if s[j] > 0.0 {
                        worst[j] = worst[j].max(((e[j] - t[j]) / s[j]).abs());
                    }
                }
            }
        }
    }
    worst
}

#[test]
fn i2nav_round_trip_recovers_the_truth() {
    use procedures::import::i2nav;
    let plan = short_i2nav_plan();
    let table = TableGeometry::standard(3);
    let geometry = i2nav::geometry();
    let seed = 5;
    // The i2Nav layout carries no temperature and the import no
    // specific-force truth: ideal chips (the linear model is all it holds).
    let r = synth::simulate_with(
        &plan,
        &table,
        &Site::REFERENCE,
        &geometry,
        &synth::draw_board_ideal(seed),
        seed,
        &SynthOptions::ideal(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    i2nav::write_dir(dir.path(), &r, &geometry, &ArrayConfig::DEFAULT).unwrap();
    let (ds, results) = i2nav::solve_i2nav(dir.path(), Some(&plan), Site::REFERENCE, 0.0).unwrap();
    assert_eq!(ds.still_for(Purpose::Accel).count(), 6);
    assert_eq!(ds.rotations.len(), 6);
    let worst = worst_z(&results, &r);
    eprintln!("i2nav worst z {worst}");
    assert!(worst < 4.5, "worst normalised error {worst}");
    // What the data cannot say is typed, never a number.
    use procedures::solve::{Estimate, NotEstimated};
    for c in results.iter().map(|c| c.as_ref().unwrap()) {
        assert_eq!(
            c.gyro.bias_tc,
            Estimate::NotEstimated(NotEstimated::NoTemperature)
        );
        assert_eq!(c.gyro.g, Estimate::NotEstimated(NotEstimated::NoForceTruth));
        assert!(c.gyro.model.b_tc == nalgebra::Vector3::zeros());
        assert!(c.gyro.sigma.g.iter().all(|s| *s == 0.0));
    }
}

#[test]
fn a_run_at_constant_temperature_refuses_the_temperature_coefficients() {
    // Realistic chips, but the board sits at one temperature.
    let table = TableGeometry::standard(2);
    let opts = SynthOptions {
        warmup: procedures::signal::Warmup {
            rise_c: 0.0,
            chip_spread_c: 0.0,
            ..procedures::signal::Warmup::REALISTIC
        },
        ..SynthOptions::default()
    };
    let r = run(&short_plan(), &table, 11, &opts);
    let ds = build(&r, &table).unwrap();
    use procedures::solve::{Estimate, NotEstimated};
    for c in solve::solve_board(&ds).iter().map(|c| c.as_ref().unwrap()) {
        for s in [&c.accel, &c.gyro] {
            let Estimate::NotEstimated(NotEstimated::TemperatureSpan { span_c, need_c }) =
                s.bias_tc
            else {
                panic!("{:?}", s.bias_tc)
            };
            assert!(span_c < 0.1 && need_c == 1.0, "{span_c}");
            assert_eq!(s.scale_tc, s.bias_tc);
            assert!(
                s.bias_tc
                    .to_string()
                    .starts_with("not estimated: the calibration steps spanned 0.0 degC"),
                "{}",
                s.bias_tc
            );
            assert!(
                s.model
                    .b_tc
                    .iter()
                    .chain(s.sigma.b_tc.iter())
                    .all(|v| *v == 0.0)
            );
            assert!(s.model.s_tc.iter().all(|v| v.is_finite()));
        }
        // G is still estimated from the poses.
        assert!(c.gyro.g.is_estimated(), "{:?}", c.gyro.g);
    }
}

// ---------------------------------------------------------------- degenerate input

fn accel_err(ds: &BoardDataset, chip: usize) -> SolveError {
    solve::solve_chip(ds, chip).unwrap_err()
}

#[test]
fn too_few_accel_windows() {
    let (_, ds) = base();
    let mut ds = ds.clone();
    let mut kept = 0;
    ds.still.retain(|w| {
        if w.purpose != Purpose::Accel {
            return true;
        }
        kept += 1;
        kept <= 3
    });
    assert!(matches!(
        accel_err(&ds, 0),
        SolveError::TooFewWindows {
            chip: 0,
            sensor: solve::Sensor::Accel,
            have: 3,
            need: 4
        }
    ));
}

#[test]
fn too_few_samples() {
    let (_, ds) = base();
    let mut ds = ds.clone();
    for w in ds.still.iter_mut() {
        let c = &mut w.chips[2];
        c.t_us.truncate(5);
        c.accel_mps2.truncate(5);
        c.gyro_dps.truncate(5);
    }
    let e = accel_err(&ds, 2);
    assert!(
        matches!(
            e,
            SolveError::TooFewSamples {
                chip: 2,
                // Every still window of the calibration: 6 poses and the 12
                // still parts of the rotations.
                have: 90,
                need: 100,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn singular_accel_design() {
    let (_, ds) = base();
    let mut ds = ds.clone();
    // Gravity only ever along z: the x and y columns of K are undetermined.
    for w in ds.still.iter_mut().filter(|w| w.purpose == Purpose::Accel) {
        for f in w.f_chip_b_mps2.iter_mut() {
            *f = nalgebra::Vector3::new(0.0, 0.0, f.z.signum() * 9.79);
        }
    }
    let e = accel_err(&ds, 0);
    assert!(
        matches!(
            e,
            SolveError::Singular {
                sensor: solve::Sensor::Accel,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("singular"), "{e}");
}

#[test]
fn rotations_must_span_three_axes() {
    let (_, ds) = base();
    let mut ds = ds.clone();
    ds.rotations.retain(|w| w.board_axis.axis != 2);
    let e = accel_err(&ds, 0);
    assert!(
        matches!(e, SolveError::RotationsDoNotSpan { chip: 0, .. }),
        "{e}"
    );
    ds.rotations.truncate(2);
    let e = accel_err(&ds, 0);
    assert!(
        matches!(
            e,
            SolveError::TooFewWindows {
                sensor: solve::Sensor::Gyro,
                have: 2,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn non_finite_values_are_typed_errors() {
    let (_, ds) = base();
    let mut bad = ds.clone();
    bad.still[1].chips[4].accel_mps2[10].y = f64::NAN;
    let e = accel_err(&bad, 4);
    assert!(
        matches!(&e, SolveError::NonFinite { chip: 4, sensor: solve::Sensor::Accel, window } if window == &ds.still[1].name),
        "{e}"
    );
    let mut bad = ds.clone();
    bad.rotations[0].chips[4].gyro_dps[3].x = f64::INFINITY;
    let e = accel_err(&bad, 4);
    assert!(
        matches!(
            e,
            SolveError::NonFinite {
                sensor: solve::Sensor::Gyro,
                ..
            }
        ),
        "{e}"
    );
    // The other chips are unaffected.
    assert!(solve::solve_chip(&bad, 5).is_ok());
}

#[test]
fn dead_chips_are_typed_errors() {
    let (_, ds) = base();
    let mut stuck = ds.clone();
    for w in stuck.still.iter_mut() {
        let c = &mut w.chips[6];
        c.accel_mps2
            .iter_mut()
            .for_each(|v| *v = nalgebra::Vector3::new(0.1, 0.2, 9.0));
        c.gyro_dps
            .iter_mut()
            .for_each(|v| *v = nalgebra::Vector3::zeros());
    }
    let e = accel_err(&stuck, 6);
    assert!(
        matches!(&e, SolveError::DeadChip { chip: 6, detail } if detail.contains("constant")),
        "{e}"
    );
    assert!(matches!(
        accel_err(ds, 16),
        SolveError::NoChip {
            chip: 16,
            chips: 16
        }
    ));

    // A chip the board flags dead, through the whole chain.
    let table = TableGeometry::standard(2);
    let opts = SynthOptions {
        dead_chips: vec![9],
        ..SynthOptions::default()
    };
    let r = run(&short_plan(), &table, 12, &opts);
    let ds = build(&r, &table).unwrap();
    let results = solve::solve_board(&ds);
    for (i, res) in results.iter().enumerate() {
        if i == 9 {
            let e = res.as_ref().unwrap_err();
            assert!(
                matches!(e, SolveError::DeadChip { chip: 9, detail } if detail.contains("no valid samples")),
                "{e}"
            );
        } else {
            assert!(res.is_ok(), "chip {i}");
        }
    }
}

#[test]
fn saturated_gyro_is_a_typed_error() {
    let table = TableGeometry::standard(2);
    // 60 deg/s times 40 is beyond the 2000 deg/s full scale.
    let opts = SynthOptions {
        gyro_gain_faults: vec![(3, 40.0)],
        ..SynthOptions::default()
    };
    let r = run(&short_plan(), &table, 13, &opts);
    let ds = build(&r, &table).unwrap();
    let e = accel_err(&ds, 3);
    match &e {
        SolveError::Saturated {
            chip: 3,
            sensor: solve::Sensor::Gyro,
            window,
            samples,
            ..
        } => {
            assert!(window.starts_with("rate "), "{window}");
            assert!(*samples > 100);
        }
        _ => panic!("{e}"),
    }
    assert!(e.to_string().contains("saturated"), "{e}");
    assert!(solve::solve_chip(&ds, 2).is_ok());
}

#[test]
fn wrong_axis_map_is_implausible_and_invalid_rotation_samples_incomplete() {
    let (r, ds) = base();
    let table = TableGeometry::standard(2);
    let mut geometry = BoardGeometry::reference16();
    geometry.chips[0].axes = "+Y-X+Z".parse().unwrap();
    let sessions = [SessionFrames {
        session: 1,
        frames: &r.frames,
        sync_count_before: r.sync_count_before,
    }];
    let wrong = dataset::build(&DatasetInput {
        serial: "SIM-0001".into(),
        steps: &r.steps,
        rejected: &[],
        sessions: &sessions,
        geometry: &geometry,
        config: ArrayConfig::DEFAULT,
        table: &table,
        site: Site::REFERENCE,
        counters: LinkCounters::default(),
    })
    .unwrap();
    let e = accel_err(&wrong, 0);
    assert!(matches!(e, SolveError::Implausible { chip: 0, .. }), "{e}");
    assert!(e.to_string().contains("GEOM?"), "{e}");

    // A burst of 0.6 s of invalid samples in the middle of a rotation: the
    // trajectory would carry too much of that chip's integral.
    let mut ds = ds.clone();
    invalidate(&mut ds.rotations[2].chips[1], |k, n| {
        (n / 2..n / 2 + 120).contains(&k)
    });
    let e = accel_err(&ds, 1);
    assert!(
        matches!(&e, SolveError::IncompleteRotation { chip: 1, step, invalid: 120, missing: 120, detail, .. }
            if *step == ds.rotations[2].step && detail.contains("gap of 0.600 s")),
        "{e}"
    );
    assert!(e.to_string().contains(&ds.rotations[2].name), "{e}");
    // More than a fifth of a window missing, in short gaps: also unusable.
    let mut ds2 = base().1.clone();
    invalidate(&mut ds2.rotations[0].chips[4], |k, _| k % 4 == 0);
    let e = accel_err(&ds2, 4);
    assert!(
        matches!(&e, SolveError::IncompleteRotation { chip: 4, detail, .. } if detail.contains("limit 20.0 %")),
        "{e}"
    );
    // The other chips do not care.
    assert!(solve::solve_chip(&ds, 0).is_ok());
}

/// Mark the samples `which(k, n)` of a series invalid (as a clear `chip_ok`
/// bit does: the sample is not there).
fn invalidate(c: &mut dataset::ChipSeries, which: impl Fn(usize, usize) -> bool) {
    fn retain<T>(v: &mut Vec<T>, keep: &[bool]) {
        let mut k = keep.iter();
        v.retain(|_| *k.next().unwrap());
    }
    let n = c.len();
    let keep: Vec<bool> = (0..n).map(|k| !which(k, n)).collect();
    retain(&mut c.t_us, &keep);
    retain(&mut c.accel_mps2, &keep);
    retain(&mut c.gyro_dps, &keep);
    retain(&mut c.temp_c, &keep);
    c.invalid += keep.iter().filter(|k| !**k).count();
}

// ---------------------------------------------------------------- link losses

/// Mean over chips and elements of (sigma with losses / sigma without), per
/// sensor (accelerometer, gyro).
fn sigma_ratio(
    lossy: &[Result<solve::ChipCalibration, SolveError>],
    clean: &[Result<solve::ChipCalibration, SolveError>],
) -> (f64, f64) {
    let mut sum = (0.0, 0.0);
    let mut n = 0.0;
    for (l, c) in lossy.iter().zip(clean) {
        let (l, c) = (l.as_ref().unwrap(), c.as_ref().unwrap());
        for (a, b) in l.accel.k_sigma.iter().zip(c.accel.k_sigma.iter()) {
            sum.0 += a / b;
        }
        for (a, b) in l.gyro.k_sigma.iter().zip(c.gyro.k_sigma.iter()) {
            sum.1 += a / b;
        }
        n += 9.0;
    }
    (sum.0 / n, sum.1 / n)
}

#[test]
fn random_link_losses_and_failed_reads_still_calibrate_every_chip() {
    // Ideal chips (white noise only), so the information lost with the
    // samples is exactly predictable.
    let table = TableGeometry::standard(2);
    let r0 = run_ideal(&short_plan(), &table, 11, &SynthOptions::ideal());
    let ds0 = build(&r0, &table).unwrap();
    let clean = solve_ideal(&ds0);
    let cases = [
        (
            "2.5 % of frames lost",
            SynthOptions {
                frame_loss_probability: 0.025,
                ..SynthOptions::ideal()
            },
        ),
        (
            "1 % of chip samples invalid",
            SynthOptions {
                chip_invalid_probability: 0.01,
                ..SynthOptions::ideal()
            },
        ),
    ];
    for (what, opts) in cases {
        // The same seed: the same chips and noise, only the losses differ.
        let r = run_ideal(&short_plan(), &table, 11, &opts);
        let ds = build(&r, &table).unwrap_or_else(|e| panic!("{what}: {e}"));
        // Every chip misses samples of every rotation window.
        let (mut missing, mut total) = (0, 0);
        for w in &ds.rotations {
            for i in 0..16 {
                let t = w.chip_truth(i).unwrap().unwrap();
                assert!(t.missing > 0, "{what}: chip {i} '{}'", w.name);
                missing += t.missing;
                total += t.window_samples();
            }
        }
        let f = missing as f64 / total as f64;
        let results = solve_ideal(&ds);
        let worst = worst_z(&results, &r);
        assert!(worst < 4.5, "{what}: worst normalised error {worst}");
        // Information falls with the samples received: sigma grows by
        // 1/sqrt(1 - f), no more.
        let predicted = 1.0 / (1.0 - f).sqrt();
        let (ra, rg) = sigma_ratio(&results, &clean);
        eprintln!(
            "{what}: missing {f:.4}, sigma ratio accel {ra:.4} gyro {rg:.4}, predicted {predicted:.4}"
        );
        for (sensor, ratio) in [("accel", ra), ("gyro", rg)] {
            assert!(
                (ratio / predicted - 1.0).abs() < 0.005,
                "{what}: {sensor} sigma grew {ratio:.4}, the losses predict {predicted:.4}"
            );
        }
    }
}

// ---------------------------------------------------------------- dataset errors

fn step_index(r: &SynthRun, prefix: &str) -> usize {
    r.steps
        .iter()
        .find(|s| s.name.starts_with(prefix))
        .unwrap()
        .index
}

#[test]
fn a_still_window_with_motion_names_the_step() {
    let (r, _) = base();
    let table = TableGeometry::standard(2);
    let step = &r.steps[2];
    let map_ms = |t_ms: u64| r.board_offset_us + r.board_scale * t_ms as f64;
    let t0 = map_ms(
        step.mark(procedures::timeline::MarkLabel::StepStart)
            .unwrap()
            .t_ms,
    );
    let t1 = map_ms(
        step.mark(procedures::timeline::MarkLabel::StepEnd)
            .unwrap()
            .t_ms,
    );
    let mid = 0.5 * (t0 + t1);
    // The board turned at 2 deg/s in the second half of the window, unseen
    // by the table's encoders.
    let mut bad = r.clone();
    for f in bad
        .frames
        .iter_mut()
        .filter(|f| (f.t_us as f64) > mid && (f.t_us as f64) < t1)
    {
        for c in f.chips.iter_mut() {
            c.gyro[0] = c.gyro[0].saturating_add(33);
        }
    }
    let e = build(&bad, &table).unwrap_err();
    assert!(
        matches!(&e, DatasetError::NotStill { step: s, name, .. } if *s == step.index && name == &step.name),
        "{e}"
    );
    // The table's own status says it moved.
    let mut bad = r.clone();
    let k = bad.steps[2].samples.len() / 2;
    bad.steps[2].samples[k].rate_dps[0] = 3.0;
    let e = build(&bad, &table).unwrap_err();
    assert!(
        matches!(&e, DatasetError::NotStill { step: 2, detail, .. } if detail.contains("table axis 1")),
        "{e}"
    );
    assert_starts_with(
        &e.to_string(),
        "step 2 ('accel 3/6: -Z up'): the board was not still",
    );
}

#[test]
fn a_board_in_the_wrong_pose_names_the_step() {
    let (r, _) = base();
    let table = TableGeometry::standard(2);
    // The record says +X up where the table actually held -X up.
    let mut bad = r.clone();
    let i = bad
        .steps
        .iter()
        .position(|s| s.name.contains("+X up"))
        .unwrap();
    let other = bad
        .steps
        .iter()
        .find(|s| s.name.contains("-X up"))
        .unwrap()
        .kind
        .clone();
    let samples = bad
        .steps
        .iter()
        .find(|s| s.name.contains("-X up"))
        .unwrap()
        .samples
        .clone();
    bad.steps[i].kind = other;
    bad.steps[i].samples = samples;
    let e = build(&bad, &table).unwrap_err();
    assert!(
        matches!(&e, DatasetError::WrongPose { step, .. } if *step == bad.steps[i].index),
        "{e}"
    );
    assert!(
        e.to_string().contains("expected -X, measured near +X"),
        "{e}"
    );
}

fn assert_starts_with(text: &str, starts: &str) {
    assert!(text.starts_with(starts), "{text}");
}

#[test]
fn a_rotation_not_at_rest_names_the_step() {
    let table = TableGeometry::standard(2);
    // The table started turning a second before the MotionStart mark.
    let opts = SynthOptions {
        command_latency_s: -1.0,
        ..SynthOptions::default()
    };
    let r = run(&short_plan(), &table, 14, &opts);
    let first_rotation = step_index(&r, "rate ");
    let e = build(&r, &table).unwrap_err();
    assert!(
        matches!(&e, DatasetError::NotAtRest { step, end: "start", .. } if *step == first_rotation),
        "{e}"
    );
    // Without the table's status the gyros see it too.
    let mut r = r;
    for s in r.steps.iter_mut() {
        s.samples.clear();
    }
    let e = build(&r, &table).unwrap_err();
    assert!(
        matches!(&e, DatasetError::NotAtRest { step, end: "start", detail, .. } if *step == first_rotation && detail.contains("gyros")),
        "{e}"
    );
}

#[test]
fn lost_frames_inside_a_rotation_name_the_step() {
    let (r, _) = base();
    let table = TableGeometry::standard(2);
    let rot = r
        .steps
        .iter()
        .find(|s| s.name.starts_with("rate +Y"))
        .unwrap();
    let t = |l| r.board_offset_us + r.board_scale * rot.mark(l).unwrap().t_ms as f64;
    let mid = 0.5
        * (t(procedures::timeline::MarkLabel::MotionStart)
            + t(procedures::timeline::MarkLabel::MotionEnd));
    // A few lost frames mid-turn are taken out of the truth, not refused.
    let mut few = r.clone();
    let i = few.frames.partition_point(|f| (f.t_us as f64) < mid);
    few.frames.drain(i..i + 3);
    let ds = build(&few, &table).unwrap();
    let w = ds.rotations.iter().find(|w| w.step == rot.index).unwrap();
    assert_eq!(w.lost_frames, 3);
    let truth = w.chip_truth(0).unwrap().unwrap();
    assert_eq!((truth.missing, truth.samples), (3, w.chips[0].len()));
    // The three periods at 60 deg/s took 0.9 deg with them.
    let taken = (w.theta_true_deg - truth.theta_true_deg).dot(&w.board_axis.vector());
    assert!((taken.abs() - 0.9).abs() < 1e-3, "{taken}");
    assert!(solve::solve_chip(&ds, 0).is_ok());
    // A hole of 0.45 s (at constant rate) is still inside the limits.
    let mut hole = r.clone();
    hole.frames.drain(i..i + 90);
    let ds = build(&hole, &table).unwrap();
    let w = ds.rotations.iter().find(|w| w.step == rot.index).unwrap();
    assert_eq!(w.lost_frames, 90);
    assert!(solve::solve_chip(&ds, 0).is_ok());
    // A hole of 0.6 s is refused, naming the step.
    let mut bad = r.clone();
    bad.frames.drain(i..i + 120);
    let e = build(&bad, &table).unwrap_err();
    assert!(
        matches!(&e, DatasetError::LostFramesInRotation { step, lost: 120, detail, .. }
            if *step == rot.index && detail.contains("gap of 0.600 s")),
        "{e}"
    );
    assert!(e.to_string().contains(&rot.name), "{e}");
    // Lost frames in a still window are only counted.
    let still = &r.steps[0];
    let t0 = r.board_offset_us
        + r.board_scale
            * still
                .mark(procedures::timeline::MarkLabel::StepStart)
                .unwrap()
                .t_ms as f64;
    let mut ok = r.clone();
    let i = ok.frames.partition_point(|f| (f.t_us as f64) < t0 + 1e6);
    ok.frames.drain(i..i + 2);
    let ds = build(&ok, &table).unwrap();
    assert_eq!(ds.still[0].lost_frames, 2);
}

#[test]
fn only_the_last_attempt_counts_and_sync_is_checked() {
    let (r, ds0) = base();
    let table = TableGeometry::standard(2);
    // A failed first attempt of step 1 whose window caught a rotation (its
    // marks are real pulses: those of a rotation's motion).
    let rot = r
        .steps
        .iter()
        .find(|s| s.name.starts_with("rate "))
        .unwrap();
    use procedures::timeline::MarkLabel as L;
    let mut first = r.steps[1].clone();
    first.attempt = 1;
    first.marks = vec![
        (L::StepStart, rot.mark(L::MotionStart).unwrap()),
        (L::StepEnd, rot.mark(L::MotionEnd).unwrap()),
    ];
    let mut bad = r.clone();
    bad.steps[1].attempt = 2;
    bad.steps.insert(1, first.clone());
    let ds = build(&bad, &table).unwrap();
    assert_eq!(ds.still[1], ds0.still[1]);
    // Were that attempt the last, the step would be refused.
    let mut bad2 = bad.clone();
    bad2.steps[1].attempt = 3;
    assert!(matches!(
        build(&bad2, &table).unwrap_err(),
        DatasetError::NotStill { step: 1, .. }
    ));

    // A mark 5 ms off the board's pulse breaks the clock fit.
    let mut bad = r.clone();
    bad.steps[3].marks[0].1.t_ms += 5;
    let e = build(&bad, &table).unwrap_err();
    assert!(
        matches!(e, DatasetError::SyncResidual { session: 1, .. }),
        "{e}"
    );
    // Wrong pulse numbering: no mark matches.
    let mut bad = r.clone();
    bad.sync_count_before += 1000;
    let e = build(&bad, &table).unwrap_err();
    assert!(matches!(e, DatasetError::NoSync { session: 1, .. }), "{e}");
}

#[test]
fn rotation_truth_includes_the_exact_earth_integral() {
    // theta_true against a brute-force integral of the simulation's own
    // board rate over the window (1 kHz, the inputs the chips were fed).
    let (r, ds) = base();
    let table = TableGeometry::standard(2);
    for w in &ds.rotations {
        let rec = r.steps.iter().find(|s| s.index == w.step).unwrap();
        let procedures::timeline::StepKind::Rotation {
            table_axis,
            table_angle_deg,
            rate_dps,
            acc_dps2,
            start_angles_deg,
            ..
        } = rec.kind.clone()
        else {
            panic!()
        };
        let start_ms = rec
            .mark(procedures::timeline::MarkLabel::MotionStart)
            .unwrap()
            .t_ms as f64
            + SynthOptions::default().command_latency_s * 1000.0;
        let p = synth::Trapezoid::new(table_angle_deg, rate_dps, acc_dps2);
        let c0 = r.controller_ms(w.t0_us as f64);
        let c1 = r.controller_ms(w.t1_us as f64);
        let steps = ((c1 - c0) / 0.25) as usize;
        let h = (c1 - c0) / steps as f64;
        let mut sum = nalgebra::Vector3::zeros();
        for i in 0..steps {
            let t = c0 + (i as f64 + 0.5) * h;
            let (d, rate, acc) = p.eval((t - start_ms) / 1000.0);
            let mut s = procedures::kinematics::TableState::at_rest(start_angles_deg);
            s.pos_deg[table_axis as usize - 1] += d;
            s.rate_dps[table_axis as usize - 1] = rate;
            s.acc_dps2[table_axis as usize - 1] = acc;
            sum += table.motion(&s, &Site::REFERENCE).omega_ib_b_dps() * h / 1000.0;
        }
        let err = (sum - w.theta_true_deg).norm();
        assert!(
            err < 2e-4,
            "{}: {err} deg ({sum:?} vs {:?})",
            w.name,
            w.theta_true_deg
        );
        assert!(w.theta_earth_deg.norm() > 0.01);
        // Every output period's truth, the same way: they tile the window
        // and each is what the board turned in that period.
        let periods: nalgebra::Vector3<f64> = w.sample_truth.iter().map(|p| p.theta_deg).sum();
        assert!((periods - w.theta_true_deg).norm() < 1e-6, "{}", w.name);
        let prof = p;
        let mut prev = w.t0_us;
        let mut worst: f64 = 0.0;
        for p in &w.sample_truth {
            let (a, b) = (r.controller_ms(prev as f64), r.controller_ms(p.t_us as f64));
            let mut brute = nalgebra::Vector3::zeros();
            for i in 0..20 {
                let t = a + (i as f64 + 0.5) * (b - a) / 20.0;
                let (d, rate, acc) = prof.eval((t - start_ms) / 1000.0);
                let mut s = procedures::kinematics::TableState::at_rest(start_angles_deg);
                s.pos_deg[table_axis as usize - 1] += d;
                s.rate_dps[table_axis as usize - 1] = rate;
                s.acc_dps2[table_axis as usize - 1] = acc;
                brute += table.motion(&s, &Site::REFERENCE).omega_ib_b_dps() * (b - a) / 20e3;
            }
            worst = worst.max((brute - p.theta_deg).norm());
            prev = p.t_us;
        }
        // Far below one sample's noise times the period (3e-4 deg); the
        // trajectory anchored on the status samples is good to ~2e-7 deg.
        assert!(worst < 2e-6, "{}: worst period {worst} deg", w.name);
    }
}

// ---------------------------------------------------------------- i2Nav files

fn write_sample(out: &mut Vec<u8>, v: [f64; 7]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// A tiny valid recording: 16 chips, `n` samples at 200 Hz, board still.
fn tiny_recording(dir: &std::path::Path, n: usize) {
    use procedures::import::i2nav;
    for i in 0..16 {
        let mut out = Vec::new();
        for k in 0..n {
            write_sample(&mut out, [k as f64 * 0.005, 0.1, 0.0, 0.0, 0.0, 0.0, 9.79]);
        }
        std::fs::write(dir.join(i2nav::file_name(i)), out).unwrap();
    }
}

#[test]
fn i2nav_file_errors_name_the_file() {
    use procedures::import::i2nav::{self, ImportError};
    let dir = tempfile::tempdir().unwrap();
    tiny_recording(dir.path(), 50);
    let rec = i2nav::read_dir(dir.path()).unwrap();
    assert_eq!((rec.chips.len(), rec.samples()), (16, 50));
    assert_eq!(i2nav::file_name(9), "ImuArray_2_2_IMU.bin");

    let f = dir.path().join("ImuArray_1_3_IMU.bin");
    let good = std::fs::read(&f).unwrap();
    // A torn last sample.
    std::fs::write(&f, &good[..good.len() - 3]).unwrap();
    let e = i2nav::read_dir(dir.path()).unwrap_err();
    assert!(
        matches!(&e, ImportError::BadLength { path, bytes } if path == &f && *bytes == 50 * 56 - 3),
        "{e}"
    );
    assert!(e.to_string().contains("ImuArray_1_3_IMU.bin"), "{e}");
    // Time going backwards.
    let mut bad = good.clone();
    bad[10 * 56..10 * 56 + 8].copy_from_slice(&0.001f64.to_le_bytes());
    std::fs::write(&f, &bad).unwrap();
    let e = i2nav::read_dir(dir.path()).unwrap_err();
    assert!(
        matches!(&e, ImportError::NonMonotonic { sample: 10, .. }),
        "{e}"
    );
    // NaN in the accelerometer's y.
    let mut bad = good.clone();
    bad[7 * 56 + 5 * 8..7 * 56 + 6 * 8].copy_from_slice(&f64::NAN.to_le_bytes());
    std::fs::write(&f, &bad).unwrap();
    let e = i2nav::read_dir(dir.path()).unwrap_err();
    assert!(
        matches!(
            &e,
            ImportError::NonFinite {
                sample: 7,
                column: 5,
                name: "accel y",
                ..
            }
        ),
        "{e}"
    );
    // One chip short of samples.
    std::fs::write(&f, &good[..good.len() - 56]).unwrap();
    let e = i2nav::read_dir(dir.path()).unwrap_err();
    assert!(
        matches!(
            &e,
            ImportError::SampleCount {
                samples: 49,
                expected: 50,
                ..
            }
        ),
        "{e}"
    );
    // A missing chip.
    std::fs::remove_file(&f).unwrap();
    let e = i2nav::read_dir(dir.path()).unwrap_err();
    assert!(
        matches!(&e, ImportError::MissingChip { chip: 2, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("ImuArray_1_3_IMU.bin"), "{e}");
}

#[test]
fn i2nav_recording_against_the_wrong_plan() {
    use procedures::import::i2nav::{self, ImportError};
    let plan = short_i2nav_plan();
    let table = TableGeometry::standard(3);
    let geometry = i2nav::geometry();
    let r = synth::simulate(
        &plan,
        &table,
        &Site::REFERENCE,
        &geometry,
        &synth::draw_board(6),
        6,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    i2nav::write_dir(dir.path(), &r, &geometry, &ArrayConfig::DEFAULT).unwrap();
    let rec = i2nav::read_dir(dir.path()).unwrap();
    let (_, steps) = i2nav::reference_steps(&plan, 0.0).unwrap();
    let det = i2nav::detect(&rec, &steps).unwrap();
    // What the data says: the poses' up axes and the rotations' axes, senses and sizes.
    let ups: Vec<String> = det
        .still
        .iter()
        .filter(|s| s.step.is_some())
        .map(|s| s.up.to_string())
        .collect();
    assert_eq!(ups, ["+Z", "-Y", "-Z", "+Y", "+X", "-X"]);
    let rots: Vec<(String, i64)> = det
        .rotations
        .iter()
        .map(|d| (d.axis.to_string(), d.theta_deg[d.axis.axis].round() as i64))
        .collect();
    for ((axis, angle), want) in rots.iter().zip([
        ("X", -360),
        ("X", 360),
        ("Y", -360),
        ("Y", 360),
        ("Z", -360),
        ("Z", 360),
    ]) {
        assert!(axis.ends_with(want.0), "{rots:?}");
        assert!((angle - want.1).abs() <= 3, "{rots:?}");
    }
    // A plan whose last pose the data does not show.
    let mut other = plan.clone();
    other.accel.poses[5] = procedures::plan::PoseSpec::up_ref(
        procedures::board::SignedAxis::NX,
        procedures::board::SignedAxis::PY,
    );
    other.accel.poses[5].up = Some(procedures::plan::Direction::Vector([-0.6, 0.0, 0.8]));
    let (_, steps) = i2nav::reference_steps(&other, 0.0).unwrap();
    let e = i2nav::detect(&rec, &steps).unwrap_err();
    assert!(
        matches!(&e, ImportError::PlanMismatch(d) if d.contains("board -X up") && d.contains("no such pose")),
        "{e}"
    );
    // The poses in another order are the same poses.
    let mut swapped = plan.clone();
    swapped.accel.poses.swap(1, 2);
    let (_, steps) = i2nav::reference_steps(&swapped, 0.0).unwrap();
    assert!(i2nav::detect(&rec, &steps).is_ok());
    // A plan with a rotation the recording never made.
    let mut more = plan.clone();
    more.rate.angles_deg = vec![-360.0, 360.0, 720.0];
    let (_, steps) = i2nav::reference_steps(&more, 0.0).unwrap();
    let e = i2nav::detect(&rec, &steps).unwrap_err();
    assert!(
        matches!(&e, ImportError::PlanMismatch(d) if d.contains("no window") && d.contains("rate +X +720 deg")),
        "{e}"
    );
    // Rotations of another size.
    let mut bigger = plan.clone();
    bigger.rate.angles_deg = vec![-450.0, 450.0];
    let (_, steps) = i2nav::reference_steps(&bigger, 0.0).unwrap();
    let e = i2nav::detect(&rec, &steps).unwrap_err();
    assert!(
        matches!(&e, ImportError::PlanMismatch(d) if d.contains("turned -360.") || d.contains("turned +360.")),
        "{e}"
    );
}

#[test]
fn a_resumed_run_in_two_sessions_gives_the_same_windows() {
    use procedures::timeline::MarkLabel;
    let (r, ds0) = base();
    let table = TableGeometry::standard(2);
    // Session 2 starts at step 4: marks renumbered from 1, its own frames.
    let split_step = 4;
    let first_mark_2 = r.steps[split_step].mark(MarkLabel::StepStart).unwrap();
    let split_us = r.board_offset_us + r.board_scale * (first_mark_2.t_ms as f64 - 2000.0);
    let cut = r.frames.partition_point(|f| (f.t_us as f64) < split_us);
    let (f1, f2) = r.frames.split_at(cut);
    let mut steps = r.steps.clone();
    let base_no = first_mark_2.no - 1;
    for s in steps.iter_mut().skip(split_step) {
        s.session = 2;
        for m in s.marks.iter_mut() {
            m.1.no -= base_no;
        }
    }
    let sessions = [
        SessionFrames {
            session: 1,
            frames: f1,
            sync_count_before: r.sync_count_before,
        },
        SessionFrames {
            session: 2,
            frames: f2,
            sync_count_before: f1.last().unwrap().sync_count,
        },
    ];
    let geometry = BoardGeometry::reference16();
    let ds = dataset::build(&DatasetInput {
        serial: "SIM-0001".into(),
        steps: &steps,
        rejected: &[],
        sessions: &sessions,
        geometry: &geometry,
        config: ArrayConfig::DEFAULT,
        table: &table,
        site: Site::REFERENCE,
        counters: LinkCounters::default(),
    })
    .unwrap();
    assert_eq!(ds.still.len(), ds0.still.len());
    for (a, b) in ds.still.iter().zip(&ds0.still) {
        assert_eq!(a.chips, b.chips, "{}", a.name);
    }
    for (a, b) in ds.rotations.iter().zip(&ds0.rotations) {
        assert_eq!(a.chips, b.chips, "{}", a.name);
        assert!(
            (a.theta_true_deg - b.theta_true_deg).norm() < 1e-6,
            "{}",
            a.name
        );
    }
    // Session 2's frames missing altogether.
    let e = dataset::build(&DatasetInput {
        serial: "SIM-0001".into(),
        steps: &steps,
        rejected: &[],
        sessions: &sessions[..1],
        geometry: &geometry,
        config: ArrayConfig::DEFAULT,
        table: &table,
        site: Site::REFERENCE,
        counters: LinkCounters::default(),
    })
    .unwrap_err();
    assert!(
        matches!(e, DatasetError::NoFrames { session: 2, .. }),
        "{e}"
    );
}

#[test]
fn invalid_chip_samples_in_still_windows_are_excluded_and_counted() {
    let (r, ds0) = base();
    let table = TableGeometry::standard(2);
    let mut bad = r.clone();
    // Chip 5 failed to read in every 10th frame.
    for f in bad.frames.iter_mut().step_by(10) {
        f.chip_ok &= !(1 << 5);
    }
    // Chip 8 hit the accelerometer rail in a few frames of the first pose.
    let w = &ds0.still[0];
    let i0 = bad.frames.partition_point(|f| f.t_us <= w.t0_us + 5000);
    for f in &mut bad.frames[i0 + 100..i0 + 104] {
        f.chips[8].accel[2] = i16::MAX;
    }
    let ds = build(&bad, &table);
    // Chip 5 misses a tenth of every rotation window too, in single samples:
    // its truth leaves those periods out and it still calibrates.
    let ds = ds.unwrap();
    let s = &ds.still[0].chips[5];
    assert!(s.invalid > 0 && s.len() + s.invalid == ds0.still[0].chips[5].len());
    assert_eq!(ds.still[0].chips[8].saturated, 4);
    let t = ds.rotations[0].chip_truth(5).unwrap().unwrap();
    assert!((t.missing_fraction() - 0.1).abs() < 0.01, "{t:?}");
    assert!(solve::solve_chip(&ds, 5).is_ok());
    let e = solve::solve_chip(&ds, 8).unwrap_err();
    assert!(
        matches!(
            &e,
            SolveError::Saturated {
                chip: 8,
                sensor: solve::Sensor::Accel,
                axis: 'Z',
                samples: 4,
                ..
            }
        ),
        "{e}"
    );
    assert!(solve::solve_chip(&ds, 7).is_ok());
}

#[test]
fn the_quick_plan_with_its_verification_builds_and_solves() {
    let table = TableGeometry::standard(2);
    let r = run(&Plan::quick(), &table, 21, &SynthOptions::default());
    let ds = build(&r, &table).unwrap();
    assert_eq!(
        ds.still_for(Purpose::Verify)
            .filter(|w| w.name.starts_with("verify pose"))
            .count(),
        3
    );
    assert_eq!(ds.rotations_for(Purpose::Verify).count(), 1);
    let v = ds.rotations_for(Purpose::Verify).next().unwrap();
    assert!(
        (v.theta_true_deg - v.theta_earth_deg - nalgebra::Vector3::new(0.0, 0.0, 180.0)).norm()
            < 1e-3
    );
    let (_, rate, _) = v.constant_rate.map(|(a, b, w)| (a, w.z, b)).unwrap();
    assert!((rate - 90.0).abs() < 0.01, "{rate}");
    let worst = worst_z(&solve::solve_board(&ds), &r);
    assert!(worst < 4.5, "{worst}");
}

#[test]
fn the_calibration_temperature_covers_the_calibration_windows_only() {
    let (_, ds) = base();
    let mut ds = ds.clone();
    // A constant temperature over many samples: the mean stays inside.
    for w in &mut ds.still {
        for c in &mut w.chips {
            c.temp_c.iter_mut().for_each(|t| *t = 32.971_236_230_110_16);
        }
    }
    for w in &mut ds.rotations {
        for c in &mut w.chips {
            c.temp_c.iter_mut().for_each(|t| *t = 31.0);
        }
    }
    // The verification drive's temperature is not the calibration's.
    let mut verify = ds.still[0].clone();
    verify.purpose = Purpose::Verify;
    verify.chips[0].temp_c.iter_mut().for_each(|t| *t = 45.0);
    ds.still.push(verify);
    let t = solve::TempRange::of_calibration(&ds, 0).unwrap();
    assert_eq!((t.min_c, t.max_c), (31.0, 32.971_236_230_110_16));
    assert!(t.min_c <= t.mean_c && t.mean_c <= t.max_c);
    let c = solve::solve_chip(&ds, 0).unwrap();
    assert_eq!(c.temperature, Some(t));
    // Every sample alike (a short run quantises to one count): exactly it.
    for w in &mut ds.rotations {
        w.chips[2]
            .temp_c
            .iter_mut()
            .for_each(|t| *t = 32.971_236_230_110_16);
    }
    let t = solve::TempRange::of_calibration(&ds, 2).unwrap();
    assert_eq!((t.min_c, t.mean_c, t.max_c), (t.min_c, t.min_c, t.min_c));
    // No temperature at all (an imported recording): none recorded.
    for w in &mut ds.still {
        w.chips[1].temp_c.clear();
    }
    for w in &mut ds.rotations {
        w.chips[1].temp_c.clear();
    }
    assert_eq!(solve::TempRange::of_calibration(&ds, 1), None);
}

// ------------------------------------------------- sums against per-sample

/// The per-sample design as the solver built it before window sums: every
/// window's samples held, the mean and the scatter in two passes, the
/// rotation integrals summed from the samples (the oracle of the test
/// below; the checks of bad input are tested on their own).
fn per_sample_design(
    ds: &BoardDataset,
    chip: usize,
    sensor: procedures::sensor::Sensor,
    opts: &solve::SolveOptions,
) -> solve::Design {
    use nalgebra::Vector3;
    use procedures::sensor::{Sensor, SensorModel, col};
    let temps = || {
        let s = ds.still.iter().filter(|w| w.purpose != Purpose::Verify);
        let r = ds.rotations.iter().filter(|w| w.purpose != Purpose::Verify);
        s.filter_map(|w| w.chips.get(chip))
            .chain(r.filter_map(|w| w.chips.get(chip)))
            .flat_map(|c| c.temp_c.iter().copied())
            .filter(|t| t.is_finite())
            .collect::<Vec<f64>>()
    };
    let t = temps();
    let temperature = (!t.is_empty()).then(|| {
        let lo = t.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = t.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        solve::TempRange {
            mean_c: (t.iter().sum::<f64>() / t.len() as f64).clamp(lo, hi),
            min_c: lo,
            max_c: hi,
        }
    });
    let t_ref = temperature.map_or(procedures::signal::TRUTH_T_REF_C, |t| t.mean_c);
    let dt_out = 1.0 / ds.config.rate_hz as f64;
    let mean_temp = |c: &dataset::ChipSeries| {
        let t: Vec<f64> = c.temp_c.iter().copied().filter(|t| t.is_finite()).collect();
        if t.is_empty() {
            0.0
        } else {
            t.iter().sum::<f64>() / t.len() as f64 - t_ref
        }
    };
    let span = |c: &dataset::ChipSeries| {
        (
            *c.t_us.first().unwrap() as f64 * 1e-6 - dt_out,
            *c.t_us.last().unwrap() as f64 * 1e-6,
        )
    };
    let still = |c: &dataset::ChipSeries, m: &[Vector3<f64>], u: Vector3<f64>, f| {
        let n = m.len();
        let mean: Vector3<f64> = m.iter().sum::<Vector3<f64>>() / n as f64;
        let ss_within = m
            .iter()
            .map(|x| (x - mean).component_mul(&(x - mean)))
            .sum::<Vector3<f64>>();
        let dtc = mean_temp(c);
        let (t0_s, t1_s) = span(c);
        solve::Obs {
            t0_s,
            t1_s,
            n,
            integral_dt_s: None,
            rows: [0, 1, 2].map(|i| SensorModel::regressor(i, &u, &f, dtc)),
            y: mean,
            ss_within,
        }
    };
    let mut obs = Vec::new();
    let mut samples = 0;
    let mut force_truth = sensor == Sensor::Gyro;
    if sensor == Sensor::Gyro {
        for w in ds.rotations_for(Purpose::Gyro) {
            let c = &w.chips[chip];
            if c.is_empty() {
                continue;
            }
            let truth = w.received_truth(&c.t_us).unwrap();
            let theta = if opts.earth_rate {
                truth.theta_true_deg
            } else {
                truth.theta_true_deg - truth.theta_earth_deg
            };
            let dt = w.dt_s;
            let n = c.len() as f64;
            let t = n * dt;
            let dtc = mean_temp(c);
            let f_int = match w.f_integral_chip_b.get(chip) {
                Some(f) => *f,
                None => {
                    force_truth = false;
                    Vector3::zeros()
                }
            };
            let (t0_s, t1_s) = span(c);
            let row = |i: usize| {
                let mut r = SensorModel::regressor(i, &theta, &f_int, dtc);
                r[col::B] = t;
                r[col::B_TC] = dtc * t;
                r
            };
            obs.push(solve::Obs {
                t0_s,
                t1_s,
                n: c.len(),
                integral_dt_s: Some(dt),
                rows: [row(0), row(1), row(2)],
                y: c.gyro_dps.iter().sum::<Vector3<f64>>() * dt,
                ss_within: Vector3::zeros(),
            });
            samples += c.len();
        }
    }
    let integral_rows = obs.len();
    for w in ds.still.iter().filter(|w| w.purpose != Purpose::Verify) {
        let c = &w.chips[chip];
        if c.is_empty() {
            continue;
        }
        let f = w.f_chip_b_mps2[chip];
        obs.push(match sensor {
            Sensor::Accel => still(c, &c.accel_mps2, f, f),
            Sensor::Gyro => still(c, &c.gyro_dps, w.omega_b_dps, f),
        });
        samples += c.len();
    }
    let (mut ss, mut dof) = (Vector3::zeros(), 0usize);
    for o in obs.iter().filter(|o| o.integral_dt_s.is_none()) {
        ss += o.ss_within;
        dof += o.n - 1;
    }
    solve::Design {
        sensor,
        obs,
        t_ref_c: t_ref,
        temperature,
        force_truth,
        white_sigma: (ss / dof as f64).map(f64::sqrt),
        samples,
        integral_rows,
    }
}

/// Largest relative difference of two numbers (absolute below `floor`).
fn rel(a: f64, b: f64, floor: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(floor)
}

/// Largest relative difference between two calibrations over every
/// estimate, 1-sigma and residual.
fn calibration_difference(a: &solve::SensorCalibration, b: &solve::SensorCalibration) -> f64 {
    let mut worst: f64 = 0.0;
    for i in 0..3 {
        let (pa, pb) = (a.model.params(i), b.model.params(i));
        let (sa, sb) = (a.sigma.params(i), b.sigma.params(i));
        for j in 0..pa.len() {
            // Each parameter against its own 1-sigma's scale too (an
            // estimate near zero has no relative precision of its own).
            worst = worst.max(rel(pa[j], pb[j], sa[j].max(1e-300)));
            worst = worst.max(rel(sa[j], sb[j], 1e-300));
        }
        worst = worst.max(rel(a.residual_rms[i], b.residual_rms[i], 1e-300));
        worst = worst.max(rel(a.raw_residual_rms[i], b.raw_residual_rms[i], 1e-300));
    }
    worst = worst.max(rel(a.condition, b.condition, 1e-300));
    assert_eq!(a.observations, b.observations);
    assert_eq!((a.bias_tc, a.scale_tc, a.g), (b.bias_tc, b.scale_tc, b.g));
    worst
}

#[test]
fn window_sums_solve_exactly_as_per_sample_rows() {
    use procedures::sensor::Sensor;
    // Realistic chips warming up (thermal model, G, the drift's GLS), and a
    // run losing frames (rotation truths with missing periods).
    let (_, ds) = base();
    let table = TableGeometry::standard(2);
    let lossy = run(
        &short_plan(),
        &table,
        12,
        &SynthOptions {
            frame_loss_probability: 0.002,
            chip_invalid_probability: 0.001,
            ..SynthOptions::default()
        },
    );
    let lossy = build(&lossy, &table).unwrap();
    assert!(
        lossy.rotations.iter().any(|w| w.chips.iter().any(|c| w
            .received_truth(&c.t_us)
            .unwrap()
            .missing
            > 0)),
        "the lossy run misses samples in a rotation"
    );
    let opts = solve::SolveOptions::default();
    let mut worst: f64 = 0.0;
    for ds in [ds, &lossy] {
        for chip in 0..ds.geometry.len() {
            let new = solve::solve_chip_with(ds, chip, &opts).unwrap();
            let da = per_sample_design(ds, chip, Sensor::Accel, &opts);
            let dg = per_sample_design(ds, chip, Sensor::Gyro, &opts);
            let old_a = solve::solve_design(&da, chip, &opts).unwrap();
            let old_g = solve::solve_design(&dg, chip, &opts).unwrap();
            assert!(new.gyro.g.is_estimated() && new.gyro.bias_tc.is_estimated());
            worst = worst
                .max(calibration_difference(&new.accel, &old_a))
                .max(calibration_difference(&new.gyro, &old_g));
            let (t_new, t_old) = (new.temperature.unwrap(), da.temperature.unwrap());
            worst = worst.max(rel(t_new.mean_c, t_old.mean_c, 1e-300));
            assert_eq!((t_new.min_c, t_new.max_c), (t_old.min_c, t_old.max_c));
        }
    }
    eprintln!("window sums against per-sample rows: worst relative difference {worst:.2e}");
    assert!(worst < 1e-9, "worst relative difference {worst:e}");
}

#[test]
fn the_one_pass_scan_names_bad_data_and_hashes_every_file() {
    use procedures::import::i2nav::{self, ImportError};
    use sha2::{Digest, Sha256};
    let dir = tempfile::tempdir().unwrap();
    tiny_recording(dir.path(), 40_000);
    let scan = i2nav::scan_dir_hashed(dir.path()).unwrap();
    assert_eq!(scan.mean.samples(), 40_000);
    for i in 0..16 {
        let bytes = std::fs::read(dir.path().join(i2nav::file_name(i))).unwrap();
        let want: [u8; 32] = Sha256::digest(&bytes).into();
        assert_eq!(scan.file_sha256[i], want, "chip {i}");
    }
    assert!((scan.mean.accel_mps2[123].z - 9.79).abs() < 1e-12);
    assert!((scan.mean.gyro_dps[39_999].x - 0.1).abs() < 1e-12);

    // Chip 11's clock 3 periods late from sample 30 000 on (past the
    // first read chunk, in the second core's share).
    let f = dir.path().join(i2nav::file_name(11));
    let good = std::fs::read(&f).unwrap();
    let mut bad = good.clone();
    for k in 30_000..40_000 {
        let t = (k as f64 + 3.0) * 0.005;
        bad[k * 56..k * 56 + 8].copy_from_slice(&t.to_le_bytes());
    }
    std::fs::write(&f, &bad).unwrap();
    let e = i2nav::scan_dir_hashed(dir.path()).unwrap_err();
    assert!(
        matches!(&e, ImportError::TimeMismatch { path, sample: 30_000, .. } if path == &f),
        "{e}"
    );
    // NaN in chip 11's gyro z, and time going backwards in chip 3: the
    // first chip's error is the one reported.
    let mut bad = good.clone();
    bad[25_000 * 56 + 3 * 8..25_000 * 56 + 4 * 8].copy_from_slice(&f64::NAN.to_le_bytes());
    std::fs::write(&f, &bad).unwrap();
    let e = i2nav::scan_dir_hashed(dir.path()).unwrap_err();
    assert!(
        matches!(&e, ImportError::NonFinite { path, sample: 25_000, column: 3, .. } if path == &f),
        "{e}"
    );
    let f3 = dir.path().join(i2nav::file_name(3));
    let mut bad3 = std::fs::read(&f3).unwrap();
    bad3[33_000 * 56..33_000 * 56 + 8].copy_from_slice(&1.0f64.to_le_bytes());
    std::fs::write(&f3, &bad3).unwrap();
    let e = i2nav::scan_dir_hashed(dir.path()).unwrap_err();
    assert!(
        matches!(&e, ImportError::NonMonotonic { path, sample: 33_000, .. } if path == &f3),
        "{e}"
    );
    assert!(e.to_string().contains("ImuArray_1_4_IMU.bin"), "{e}");
}
