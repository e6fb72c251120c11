//! Solver, dataset and i2Nav import tests on synthetic runs.

use procedures::board::BoardGeometry;
use procedures::dataset::{self, BoardDataset, DatasetError, DatasetInput, SessionFrames};
use procedures::device::{ArrayConfig, LinkCounters};
use procedures::earth::Site;
use procedures::kinematics::TableGeometry;
use procedures::plan::Plan;
use procedures::solve::{self, SolveError};
use procedures::synth::{self, SynthOptions, SynthRun};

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
    let geometry = BoardGeometry::reference16();
    synth::simulate_with(
        plan,
        table,
        &Site::REFERENCE,
        &geometry,
        &synth::draw_board(seed),
        seed,
        opts,
    )
    .unwrap()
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
        sessions: &sessions,
        geometry: &geometry,
        config: ArrayConfig::DEFAULT,
        table,
        site: Site::REFERENCE,
        counters: LinkCounters::default(),
    })
}

#[test]
fn solver_recovers_all_sixteen_chips_within_their_sigma() {
    let table = TableGeometry::rtc3(2);
    let r = run(&short_plan(), &table, 11, &SynthOptions::default());
    let ds = build(&r, &table).unwrap();
    assert_eq!(ds.rotations.len(), 6);
    let results = solve::solve_board(&ds);
    let mut worst: f64 = 0.0;
    for (i, res) in results.iter().enumerate() {
        let cal = res.as_ref().unwrap_or_else(|e| panic!("chip {i}: {e}"));
        let t = &r.truths[i];
        for (est, truth) in [(&cal.accel, &t.accel), (&cal.gyro, &t.gyro)] {
            for a in 0..3 {
                for b in 0..3 {
                    let z = (est.k[(a, b)] - truth.k[(a, b)]) / est.k_sigma[(a, b)];
                    worst = worst.max(z.abs());
                }
                let z = (est.b[a] - truth.b[a]) / est.b_sigma[a];
                worst = worst.max(z.abs());
            }
        }
        eprintln!(
            "chip {i}: accel sK {:.2e} sb {:.2e} res {:.4} raw {:.4} cond {:.1} | gyro sK {:.2e} sb {:.2e} res {:.4} raw {:.4} cond {:.1}",
            cal.accel.k_sigma[(0, 0)],
            cal.accel.b_sigma[0],
            cal.accel.residual_rms[0],
            cal.accel.raw_residual_rms[0],
            cal.accel.condition,
            cal.gyro.k_sigma[(0, 0)],
            cal.gyro.b_sigma[0],
            cal.gyro.residual_rms[0],
            cal.gyro.raw_residual_rms[0],
            cal.gyro.condition,
        );
    }
    eprintln!("worst z {worst}");
    assert!(worst < 4.5, "worst normalised error {worst}");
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

/// Largest |estimate - truth| / sigma over every parameter of every chip.
fn worst_z(results: &[Result<procedures::solve::ChipCalibration, SolveError>], run: &SynthRun) -> f64 {
    let mut worst: f64 = 0.0;
    for (i, res) in results.iter().enumerate() {
        let cal = res.as_ref().unwrap_or_else(|e| panic!("chip {i}: {e}"));
        let t = &run.truths[i];
        for (est, truth) in [(&cal.accel, &t.accel), (&cal.gyro, &t.gyro)] {
            for a in 0..3 {
                for b in 0..3 {
                    worst = worst.max(((est.k[(a, b)] - truth.k[(a, b)]) / est.k_sigma[(a, b)]).abs());
                }
                worst = worst.max(((est.b[a] - truth.b[a]) / est.b_sigma[a]).abs());
            }
        }
    }
    worst
}

#[test]
fn i2nav_round_trip_recovers_the_truth() {
    use procedures::import::i2nav;
    let plan = short_i2nav_plan();
    let table = TableGeometry::rtc3(3);
    let geometry = i2nav::geometry();
    let seed = 5;
    let r = synth::simulate(
        &plan,
        &table,
        &Site::REFERENCE,
        &geometry,
        &synth::draw_board(seed),
        seed,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    i2nav::write_dir(dir.path(), &r, &geometry, &ArrayConfig::DEFAULT).unwrap();
    let (ds, results) = i2nav::solve_i2nav(dir.path(), Some(&plan), Site::REFERENCE, 0.0).unwrap();
    assert_eq!(ds.still_for(procedures::timeline::Purpose::Accel).count(), 6);
    assert_eq!(ds.rotations.len(), 6);
    let worst = worst_z(&results, &r);
    eprintln!("i2nav worst z {worst}");
    assert!(worst < 4.5, "worst normalised error {worst}");
}
