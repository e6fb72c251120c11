//! Designed-plan benchmark (not a timed test): plans designed for a target
//! accuracy ([`procedures::design::design`]) run through the Monte-Carlo of
//! the accuracy benchmark (simulated 16-chip boards of realistic chips on the
//! standard two-axis RTC-3): the RMS error against truth per group next to
//! the plan's predicted 1-sigma (target: within 15 %), and each plan's table
//! time next to the reference plan's.
//!
//! `cargo bench -p procedures --bench design -- [boards]` (default 3 boards
//! per plan; `ACCURACY_BOARDS` as for the accuracy bench).
//!
//! Plans: the reference plan; the reference's own steps in the
//! drift-robust order ([`procedures::design::reorder`]); one designed for the reference plan's
//! accuracy in accel-K, accel-b, gyro-K and gyro-b; one for its accuracy in
//! accel-K and gyro-K with the biases allowed 1.5 times; one for the line
//! specification of the default verification limits (each group's 1-sigma
//! a third of what its limit allows, as `station plan design --target
//! verify-limits`). Each designed plan is printed with the least
//! calibration time any plan needs for its target
//! ([`procedures::design::lower_bound`]).

use procedures::board::BoardGeometry;
use procedures::dataset::{self, DatasetInput, SessionFrames};
use procedures::design::{self, DesignContext, Group, Prediction, TargetSpec};
use procedures::device::LinkCounters;
use procedures::earth::Site;
use procedures::kinematics::TableGeometry;
use procedures::plan::{Plan, VerifyPlan, profile_duration_s};
use procedures::signal::ChipClass;
use procedures::solve;
use procedures::synth;
use std::time::Instant;

/// Per group, sum of squared errors and count.
#[derive(Default, Clone, Copy)]
struct Acc {
    err2: f64,
    n: usize,
}

fn monte_carlo(plan: &Plan, ctx: &DesignContext, boards: usize) -> Vec<(Group, Acc)> {
    let geometry = BoardGeometry::reference16();
    let mut acc: Vec<(Group, Acc)> = Group::ALL.iter().map(|g| (*g, Acc::default())).collect();
    let synth_opts = synth::SynthOptions::for_class(ChipClass::Realistic);
    for board in 0..boards {
        let seed = 5000 + board as u64;
        let truths = synth::draw_chips_of(seed, geometry.len(), ChipClass::Realistic);
        let run = synth::simulate_with(
            plan,
            &ctx.table,
            &ctx.site,
            &geometry,
            &truths,
            seed,
            &synth_opts,
        )
        .expect("the plan runs on the table");
        let sessions = [SessionFrames {
            session: 1,
            frames: &run.frames,
            sync_count_before: run.sync_count_before,
        }];
        let ds = dataset::build(&DatasetInput {
            serial: format!("D-{board:03}"),
            steps: &run.steps,
            rejected: &[],
            sessions: &sessions,
            geometry: &geometry,
            config: ctx.config,
            table: &ctx.table,
            site: ctx.site,
            counters: LinkCounters::default(),
        })
        .expect("synthetic data cut into windows");
        for (chip, truth) in truths.iter().enumerate() {
            let Ok(c) = solve::solve_chip_with(&ds, chip, &ctx.opts) else {
                eprintln!("board {board} chip {chip}: no solution");
                continue;
            };
            for (sensor_groups, est, sig, tr) in [
                (
                    &Group::ALL[..4],
                    &c.accel.model,
                    &c.accel.sigma,
                    &truth.accel,
                ),
                (&Group::ALL[4..], &c.gyro.model, &c.gyro.sigma, &truth.gyro),
            ] {
                let t = tr.at_reference(est.t_ref_c);
                for g in sensor_groups {
                    for i in 0..3 {
                        let (e, s, tt) = (est.params(i), sig.params(i), t.params(i));
                        for j in g.columns() {
                            if s[j] == 0.0 {
                                continue; // not estimated
                            }
                            let a = &mut acc.iter_mut().find(|(x, _)| x == g).unwrap().1;
                            a.err2 += (e[j] - tt[j]).powi(2);
                            a.n += 1;
                        }
                    }
                }
            }
        }
    }
    acc
}

fn verify_limits_spec() -> TargetSpec {
    // The default [limits] of station.toml, each a 3-sigma bound.
    let (mag_mg, dir_mrad, angle_mrad, rate_ppm, bias_dps) = (2.0, 2.0, 2.5, 2000.0, 0.05);
    let v = VerifyPlan::default();
    let (ang, t) = v
        .rotations
        .iter()
        .map(|r| {
            (
                r.angle_deg.abs().to_radians(),
                profile_duration_s(r.angle_deg, r.rate_dps, r.acc_dps2),
            )
        })
        .fold((0.0f64, 0.0f64), |a, b| (a.0.max(b.0), a.1.max(b.1)));
    let gyro_k = f64::min(rate_ppm, angle_mrad * 1e-3 / ang * 1e6);
    let gyro_b = f64::min(
        bias_dps * 3600.0,
        (angle_mrad * 1e-3f64).to_degrees() / t * 3600.0,
    );
    TargetSpec {
        targets: vec![
            (Group::AccelK, f64::min(mag_mg * 1e3, dir_mrad * 1e3) / 3.0),
            (Group::AccelB, mag_mg * 1e3 / 3.0),
            (Group::GyroK, gyro_k / 3.0),
            (Group::GyroB, gyro_b / 3.0),
        ],
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let boards: usize = args
        .iter()
        .find_map(|a| a.parse().ok())
        .or_else(|| std::env::var("ACCURACY_BOARDS").ok()?.parse().ok())
        .unwrap_or(3);
    let site = Site {
        latitude_deg: 30.53,
        height_m: 0.0,
        gravity_mps2: Some(9.793_590_057_472_61),
    };
    let ctx = DesignContext::for_class(
        TableGeometry::standard(2),
        // The standard two-axis table's factory limits.
        procedures::design::table_limits(&TableGeometry::standard(2), 400.0, 200.0),
        site,
        ChipClass::Realistic,
    );
    let reference = Plan::default();
    let rp = design::predict(&reference, &ctx).expect("the reference plan predicts");
    let main4 = [Group::AccelK, Group::AccelB, Group::GyroK, Group::GyroB];
    let at_ref = TargetSpec {
        targets: main4.iter().map(|g| (*g, rp.sigma(*g).unwrap())).collect(),
    };
    let k_ref = TargetSpec {
        targets: main4
            .iter()
            .map(|g| {
                let s = rp.sigma(*g).unwrap();
                let f = if matches!(g, Group::AccelB | Group::GyroB) {
                    1.5
                } else {
                    1.0
                };
                (*g, s * f)
            })
            .collect(),
    };
    let mut cases: Vec<(String, Plan, Prediction)> =
        vec![("reference".into(), reference.clone(), rp.clone())];
    // The reference procedure's own steps in the drift-robust order.
    let t = Instant::now();
    let re = design::reorder(&reference, &ctx, None).expect("the reference's steps reorder");
    let rep = design::predict(&re, &ctx).expect("the reordered plan predicts");
    eprintln!(
        "reordered the reference in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    println!(
        "# reference steps, drift-robust order\n{}",
        re.to_toml().unwrap()
    );
    cases.push(("reference steps, drift-robust order".into(), re, rep));
    for (name, spec) in [
        ("reference accuracy", at_ref),
        ("reference K, biases x1.5", k_ref),
        ("verification limits", verify_limits_spec()),
    ] {
        let t = Instant::now();
        match design::design(&spec, &ctx, 3600.0) {
            Ok(o) => {
                eprintln!(
                    "designed '{name}' ({spec}) in {:.1} s, {} plans evaluated",
                    t.elapsed().as_secs_f64(),
                    o.evaluations
                );
                println!("# {name}: {spec}\n{}", o.plan.to_toml().unwrap());
                println!(
                    "'{name}': designed {:.0} s of calibration, no plan can do it in under {:.0} s ({})",
                    o.predicted.calibration_time_s,
                    o.bound.min_calibration_s,
                    o.bound
                        .groups
                        .iter()
                        .map(|b| format!("{} {:.0} s of {}", b.group, b.min_time_s, b.of))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
                cases.push((format!("{name}: {spec}"), o.plan, o.predicted));
            }
            Err(e) => println!("'{name}' ({spec}): refused: {e}"),
        }
    }
    let mut worst: f64 = 0.0;
    for (name, plan, pred) in &cases {
        let t = Instant::now();
        let mc = monte_carlo(plan, &ctx, boards);
        eprintln!(
            "Monte-Carlo of '{name}': {:.1} s",
            t.elapsed().as_secs_f64()
        );
        println!();
        println!(
            "{name}: table time {:.0} s ({:.1} % of the reference's {:.0} s), calibration {:.0} s ({:.1} %), temperature span {:.2} degC; {boards} boards x 16 realistic chips",
            pred.table_time_s,
            100.0 * pred.table_time_s / rp.table_time_s,
            rp.table_time_s,
            pred.calibration_time_s,
            100.0 * pred.calibration_time_s / rp.calibration_time_s,
            pred.temperature_span_c,
        );
        println!(
            "{:<12} {:<6} {:>10} {:>10} {:>8} {:>10} {:>6}",
            "group", "unit", "RMS error", "predicted", "ratio", "reference", "n"
        );
        for (g, a) in &mc {
            let Some(p) = pred.sigma(*g) else { continue };
            if a.n == 0 {
                continue;
            }
            let rms = (a.err2 / a.n as f64).sqrt() * g.per_si();
            let ratio = rms / p;
            worst = worst.max((ratio - 1.0).abs());
            println!(
                "{:<12} {:<6} {:>10.3} {:>10.3} {:>8.3} {:>10.3} {:>6}",
                g.name(),
                g.unit(),
                rms,
                p,
                ratio,
                rp.sigma(*g).unwrap_or(f64::NAN),
                a.n
            );
        }
    }
    println!();
    println!(
        "largest |RMS error / predicted - 1| = {:.3} (target <= 0.15): {}",
        worst,
        if worst <= 0.15 { "met" } else { "NOT met" }
    );
}
