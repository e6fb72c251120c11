//! `station solve --import i2nav` on a recording in the public i2Nav format
//! (made here by the synthetic reference procedure on a three-axis table),
//! then `station export` of the result.

use crate::support::station_bin;
use procedures::device::ArrayConfig;
use procedures::earth::Site;
use procedures::import::i2nav;
use procedures::plan::Plan;
use procedures::synth;
use std::process::Command;

#[test]
fn solve_an_i2nav_recording_and_export_it() {
    let mut plan = Plan::reference_i2nav();
    plan.accel.dwell_s = 30.0;
    plan.accel.between_s = 5.0;
    plan.rate.angles_deg = vec![-360.0, 360.0];
    // A recording holds the calibration procedure only.
    plan.verify.poses.clear();
    plan.verify.rotations.clear();
    let table = drivers::turntable::geometry(3);
    let geometry = i2nav::geometry();
    // The i2Nav layout carries no temperature: chips without a temperature
    // model (and without a warm-up), as that layout can describe them.
    let truths = synth::draw_board_ideal(11);
    let run = synth::simulate_with(
        &plan,
        &table,
        &Site::REFERENCE,
        &geometry,
        &truths,
        11,
        &synth::SynthOptions::ideal(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("group1");
    std::fs::create_dir(&rec).unwrap();
    i2nav::write_dir(&rec, &run, &geometry, &ArrayConfig::DEFAULT).unwrap();
    let plan_path = dir.path().join("plan.toml");
    std::fs::write(&plan_path, toml::to_string(&plan).unwrap()).unwrap();
    let out = dir.path().join("cal.toml");
    let o = Command::new(station_bin())
        .args(["solve", "--import", "i2nav"])
        .arg(&rec)
        .args([
            "--site-lat",
            "30.53",
            "--gravity",
            "9.79359005747261",
            "--plan",
        ])
        .arg(&plan_path)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("solved 16 of 16 chips"), "{stdout}");
    let file = reports::calfile::load(&out).unwrap();
    assert_eq!(file.board.serial, "group1");
    let (z, what) = crate::support::worst_sigma(&file, &truths);
    assert!(z < 4.5, "{what} is {z:.2} sigma from truth");
    // Never overwritten.
    let again = Command::new(station_bin())
        .args(["solve", "--import", "i2nav"])
        .arg(&rec)
        .args(["--site-lat", "30.53", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("never overwritten"));
    // Exports: the i2Nav 16-line layout per sensor and a C header.
    let text = Command::new(station_bin())
        .args(["export", "--format", "i2nav"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        text.status.success(),
        "{}",
        String::from_utf8_lossy(&text.stderr)
    );
    let t = String::from_utf8_lossy(&text.stdout);
    let data_lines: Vec<_> = t
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .collect();
    assert_eq!(data_lines.len(), 32, "{t}");
    assert!(
        data_lines
            .iter()
            .all(|l| l.split_whitespace().count() == 12),
        "{t}"
    );
    let h = Command::new(station_bin())
        .args(["export", "--format", "c-header"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&h.stdout).contains("#define"));
}

// ------------------------------------------------ attitudes from the data

use nalgebra::{Rotation3, Vector3};
use procedures::board::SignedAxis;
use procedures::plan::StepAction;
use procedures::rng::SimRng;
use procedures::signal::{ChipTruth, NoiseDensity};
use procedures::solve::ChipCalibration;
use procedures::synth::Trapezoid;

/// One piece of a board's motion.
enum Piece {
    Still(f64),
    /// A single-axis trapezoidal move about a board axis.
    Turn(Vector3<f64>, Trapezoid),
}

/// A recording whose every transition is an arbitrary single-axis move
/// about a board axis and whose every window starts at a heading of its
/// own: the board is turned about its up axis by a random angle before
/// each window (what an operator re-placing a board on a table does). Every
/// chip measures `K * truth + b + white noise` of the board's mean inertial
/// rate over each sample period and of the specific force at rest (the
/// motion's own accelerations are left out: no window uses them).
struct MovesRecording {
    /// The plan resolved at `heading_deg` (first pose).
    plan: Plan,
    heading_deg: f64,
    truths: Vec<ChipTruth>,
    /// Sample index ranges of every transition move, for the gap test.
    transitions: Vec<(usize, usize)>,
    samples: usize,
}

const DT_S: f64 = 0.005;

fn moves_recording(dir: &std::path::Path, seed: u64, heading_deg: f64) -> MovesRecording {
    let mut plan = Plan::reference_i2nav();
    plan.accel.dwell_s = 20.0;
    plan.accel.settle_s = 1.0;
    plan.accel.between_s = 2.0;
    plan.rate.angles_deg = vec![-360.0, 360.0];
    plan.rate.rate_dps = 60.0;
    plan.rate.acc_dps2 = 30.0;
    plan.rate.still_s = 3.0;
    plan.verify.poses.clear();
    plan.verify.rotations.clear();
    let (table, steps) = i2nav::reference_steps(&plan, heading_deg).unwrap();
    let site = Site::REFERENCE;
    let up_n = -Vector3::z();
    let mut rng = SimRng::derive(seed, 0x4d4f_5645);
    let first = match &steps[0].action {
        StepAction::Still { angles_deg, .. } => *angles_deg,
        StepAction::Rotation {
            start_angles_deg, ..
        } => *start_angles_deg,
        _ => unreachable!(),
    };
    let c0 = table.attitude(&first);
    let mut c = c0;
    let mut pieces = vec![Piece::Still(3.0)];
    let turn = |c: &mut Rotation3<f64>, pieces: &mut Vec<Piece>, e: Vector3<f64>, deg: f64| {
        pieces.push(Piece::Turn(e, Trapezoid::new(deg, 60.0, 60.0)));
        pieces.push(Piece::Still(2.0));
        *c *= Rotation3::new(e * deg.to_radians());
    };
    for (k, s) in steps.iter().enumerate() {
        let want_up = match &s.action {
            StepAction::Still { angles_deg, .. } => {
                SignedAxis::nearest(&(table.attitude(angles_deg).inverse() * up_n))
            }
            StepAction::Rotation { board_axis, .. } => {
                // The rotated axis up, as the published procedure does.
                let start = match &s.action {
                    StepAction::Rotation {
                        start_angles_deg, ..
                    } => table.attitude(start_angles_deg),
                    _ => unreachable!(),
                };
                let up = SignedAxis::nearest(&(start.inverse() * up_n));
                assert_eq!(up.axis, board_axis.axis);
                up
            }
            _ => unreachable!(),
        };
        if k > 0 {
            let now = SignedAxis::nearest(&(c.inverse() * up_n));
            if now == want_up.opposite() {
                // Over a horizontal board axis.
                let h = (0..3).map(|a| {
                    let mut v = Vector3::zeros();
                    v[a] = 1.0;
                    v
                });
                let e = h.into_iter().find(|v| v[want_up.axis] == 0.0).unwrap();
                turn(&mut c, &mut pieces, e, 180.0);
            } else if now != want_up {
                let e = want_up.vector().cross(&now.vector());
                let try_deg = if SignedAxis::nearest(
                    &((c * Rotation3::new(e * 90f64.to_radians())).inverse() * up_n),
                ) == want_up
                {
                    90.0
                } else {
                    -90.0
                };
                turn(&mut c, &mut pieces, e, try_deg);
            }
            // A heading of its own: turned about the up axis.
            let psi = (rng.uniform() * 2.0 - 1.0) * 170.0;
            turn(&mut c, &mut pieces, want_up.vector(), psi);
        }
        match &s.action {
            StepAction::Still { dwell_s, .. } => pieces.push(Piece::Still(dwell_s + 2.0)),
            StepAction::Rotation {
                board_axis,
                board_angle_deg,
                rate_dps,
                acc_dps2,
                still_before_s,
                still_after_s,
                ..
            } => {
                pieces.push(Piece::Still(still_before_s + 1.0));
                pieces.push(Piece::Turn(
                    board_axis.vector(),
                    Trapezoid::new(*board_angle_deg, *rate_dps, *acc_dps2),
                ));
                c *= Rotation3::new(board_axis.vector() * board_angle_deg.to_radians());
                pieces.push(Piece::Still(still_after_s + 1.0));
            }
            _ => unreachable!(),
        }
    }
    // The truth of every sample: the board's mean inertial rate over its
    // period (deg/s) and the specific force at its end (m/s^2).
    let w_ie_n = site.earth_rate_ned_radps();
    let f_n = site.rest_specific_force_ned_mps2();
    let mut att = c0;
    let mut t = 0.0;
    let mut truth: Vec<(Vector3<f64>, Vector3<f64>)> = Vec::new();
    let mut transitions = Vec::new();
    for (pi, p) in pieces.iter().enumerate() {
        let (dur, e, tr) = match p {
            Piece::Still(d) => (*d, Vector3::zeros(), None),
            Piece::Turn(e, tr) => (tr.duration_s(), *e, Some(*tr)),
        };
        let start_att = att;
        let t_start = t;
        let first_sample = truth.len();
        let angle = |tt: f64| tr.map_or(0.0, |p| p.eval((tt - t_start).clamp(0.0, dur)).0);
        // Every piece starts on a sample time; its last sample covers its end.
        while t < t_start + dur - 1e-12 {
            let (a0, a1) = (angle(t), angle(t + DT_S));
            let mid = start_att * Rotation3::new(e * (0.5 * (a0 + a1)).to_radians());
            let w = e * (a1 - a0) / DT_S + (mid.inverse() * w_ie_n).map(f64::to_degrees);
            t += DT_S;
            att = start_att * Rotation3::new(e * a1.to_radians());
            truth.push((w, att.inverse() * f_n));
        }
        if let Some(tr) = tr {
            att = start_att * Rotation3::new(e * tr.dist_deg.to_radians());
            // A transition (not a plan rotation) is followed by a 2 s still.
            if matches!(pieces.get(pi + 1), Some(Piece::Still(d)) if (*d - 2.0).abs() < 1e-9) {
                transitions.push((first_sample, truth.len()));
            }
        }
    }
    let truths = synth::draw_board(seed);
    let (sa, sg) = NoiseDensity::ICM20602.output_sigma(&ArrayConfig::DEFAULT);
    std::fs::create_dir_all(dir).unwrap();
    for (i, tr) in truths.iter().enumerate() {
        let mut r = SimRng::derive(seed, 0x100 + i as u64);
        let mut out = Vec::with_capacity(truth.len() * i2nav::SAMPLE_BYTES);
        for (k, (w, f)) in truth.iter().enumerate() {
            let g = tr.gyro.apply(w) + Vector3::from_fn(|_, _| r.normal() * sg);
            let a = tr.accel.apply(f) + Vector3::from_fn(|_, _| r.normal() * sa);
            let time = 100.0 + (k + 1) as f64 * DT_S;
            for v in [time, g.x, g.y, g.z, a.x, a.y, a.z] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        std::fs::write(dir.join(i2nav::file_name(i)), out).unwrap();
    }
    MovesRecording {
        plan,
        heading_deg,
        truths,
        transitions,
        samples: truth.len(),
    }
}

/// Largest |estimate - truth| / sigma of every parameter of every chip.
fn worst_z(
    cals: &[Result<ChipCalibration, procedures::solve::SolveError>],
    truths: &[ChipTruth],
) -> (f64, String) {
    let mut worst = (0.0, String::new());
    for (i, (c, t)) in cals.iter().zip(truths).enumerate() {
        let c = c.as_ref().unwrap_or_else(|e| panic!("chip {i}: {e}"));
        for (name, est, truth) in [("accel", &c.accel, &t.accel), ("gyro", &c.gyro, &t.gyro)] {
            for a in 0..3 {
                for b in 0..3 {
                    let z = ((est.k[(a, b)] - truth.k[(a, b)]) / est.k_sigma[(a, b)]).abs();
                    if z > worst.0 {
                        worst = (z, format!("chip {i} {name} K[{a}][{b}]"));
                    }
                }
                let z = ((est.b[a] - truth.b[a]) / est.b_sigma[a]).abs();
                if z > worst.0 {
                    worst = (z, format!("chip {i} {name} b[{a}]"));
                }
            }
        }
    }
    worst
}

#[test]
fn every_window_takes_its_attitude_from_the_data() {
    for (seed, heading) in [(21, 0.0), (22, 137.0), (23, -61.5)] {
        let dir = tempfile::tempdir().unwrap();
        let r = moves_recording(dir.path(), seed, heading);
        let solved = i2nav::solve_recording(
            dir.path(),
            Some(&r.plan),
            Site::REFERENCE,
            r.heading_deg,
            &procedures::solve::SolveOptions::default(),
        )
        .unwrap();
        let (z, what) = worst_z(&solved.calibrations(), &r.truths);
        eprintln!(
            "seed {seed} heading {heading}: worst {z:.2} sigma ({what}); iterations {:?}",
            solved
                .chips
                .iter()
                .map(|c| c.iterations)
                .collect::<Vec<_>>()
        );
        assert!(z < 4.5, "seed {seed}: {what} is {z:.2} sigma from truth");
        assert!(
            solved
                .chips
                .iter()
                .all(|c| c.last_change_rad < i2nav::ATTITUDE_TOL_RAD)
        );
    }
}

#[test]
fn a_gap_during_a_move_is_an_error_naming_the_window() {
    let dir = tempfile::tempdir().unwrap();
    let r = moves_recording(dir.path(), 31, 40.0);
    // Half a second missing in the middle of the third transition.
    let (s, e) = r.transitions[2];
    let cut = (s + e) / 2;
    for i in 0..i2nav::CHIPS {
        let p = dir.path().join(i2nav::file_name(i));
        let mut b = std::fs::read(&p).unwrap();
        b.drain(cut * i2nav::SAMPLE_BYTES..(cut + 100) * i2nav::SAMPLE_BYTES);
        std::fs::write(&p, b).unwrap();
    }
    assert!(r.samples > cut + 100);
    let e = i2nav::solve_recording(
        dir.path(),
        Some(&r.plan),
        Site::REFERENCE,
        r.heading_deg,
        &procedures::solve::SolveOptions::default(),
    )
    .unwrap_err()
    .to_string();
    eprintln!("{e}");
    assert!(e.contains("samples missing"), "{e}");
    assert!(e.contains("during the move"), "{e}");
    assert!(e.contains("step "), "names the window after the move: {e}");
}
