//! Accuracy benchmark (not a timed test): Monte-Carlo over simulated 16-chip
//! boards running the default plan on the standard two-axis table, comparing
//! the solvers' errors against truth (at the calibration's reference
//! temperature) with the Cramer-Rao bound of the model the benchmark
//! simulates: the generalized least-squares covariance of the very
//! observations solved, with the true white noise and the chips' true
//! Gauss-Markov bias drift, and the chip class's priors on the barely
//! observable parameters (a Bayesian bound: the truth is drawn from them).
//!
//! `cargo bench -p procedures --bench accuracy -- [boards] [model=ideal|realistic] [frame-loss=P]`
//! (or set `ACCURACY_BOARDS`); default 10 boards, realistic chips (a 6 degC
//! warm-up, tempcos, G, bias drift, board tilt), no losses. `model=ideal`
//! keeps today's run: ideal chips at a constant temperature, the linear
//! model solved with white noise only. `frame-loss=P` drops each frame with
//! probability P (0.025 is a 256-byte frame on a link with a byte error rate
//! of 1e-4): the windows then miss frames at random and the solvers take
//! them out of the truth.

use procedures::board::BoardGeometry;
use procedures::dataset::{self, DatasetInput, SessionFrames};
use procedures::device::{ArrayConfig, LinkCounters};
use procedures::earth::{STANDARD_GRAVITY_MPS2, Site};
use procedures::kinematics::TableGeometry;
use procedures::plan::Plan;
use procedures::sensor::{ModelKind, N_PARAMS, SensorModel, col};
use procedures::signal::{BiasDrift, ChipClass, NoiseDensity};
use procedures::solve::{self, SolveOptions};
use procedures::synth;
use std::time::Instant;

/// Sums of squared errors, CRB variances and squared z-scores of a group.
#[derive(Default, Clone, Copy)]
struct Group {
    err2: f64,
    crb2: f64,
    z2: f64,
    n: usize,
}

impl Group {
    fn add(&mut self, err: f64, crb_var: f64, sigma: f64) {
        self.err2 += err * err;
        self.crb2 += crb_var;
        if sigma > 0.0 {
            self.z2 += (err / sigma).powi(2);
        }
        self.n += 1;
    }
    fn rms(&self) -> f64 {
        (self.err2 / self.n.max(1) as f64).sqrt()
    }
    fn crb(&self) -> f64 {
        (self.crb2 / self.n.max(1) as f64).sqrt()
    }
    fn z(&self) -> f64 {
        (self.z2 / self.n.max(1) as f64).sqrt()
    }
}

/// The groups of one sensor: K, b, b_tc, s_tc, G.
const GROUPS: [(&str, std::ops::Range<usize>); 5] = [
    ("K", 0..3),
    ("b", 3..4),
    ("b tempco", 4..5),
    ("scale tempco", 5..6),
    ("G", 6..9),
];

fn add_errors(
    groups: &mut [Group; 5],
    est: &SensorModel,
    sigma: &SensorModel,
    truth: &SensorModel,
    bound: &[solve::AxisSolution; 3],
    only_linear: bool,
) {
    let truth = truth.at_reference(est.t_ref_c);
    for (i, axis_bound) in bound.iter().enumerate() {
        let (e, s, t) = (est.params(i), sigma.params(i), truth.params(i));
        for (g, (_, cols)) in groups.iter_mut().zip(GROUPS.iter()) {
            for j in cols.clone() {
                if only_linear && j > col::B {
                    continue;
                }
                if axis_bound.cov[j][j] == 0.0 && j > col::B {
                    continue; // not estimated
                }
                g.add(e[j] - t[j], axis_bound.cov[j][j], s[j]);
            }
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let boards: usize = args
        .iter()
        .find_map(|a| a.parse().ok())
        .or_else(|| std::env::var("ACCURACY_BOARDS").ok()?.parse().ok())
        .unwrap_or(10);
    let frame_loss: f64 = args
        .iter()
        .find_map(|a| a.strip_prefix("frame-loss=")?.parse().ok())
        .unwrap_or(0.0);
    let class: ChipClass = args
        .iter()
        .find_map(|a| a.strip_prefix("model=")?.parse().ok())
        .unwrap_or(ChipClass::Realistic);
    let synth_opts = synth::SynthOptions {
        frame_loss_probability: frame_loss,
        ..synth::SynthOptions::for_class(class)
    };
    let site = Site {
        latitude_deg: 30.53,
        height_m: 0.0,
        gravity_mps2: Some(9.793_590_057_472_61),
    };
    let table = TableGeometry::standard(2);
    let geometry = BoardGeometry::reference16();
    let plan = Plan::default();
    let cfg = ArrayConfig::DEFAULT;
    let (sigma_a, sigma_g) = NoiseDensity::ICM20602.output_sigma(&cfg);
    let opts = match class {
        ChipClass::Realistic => SolveOptions::default(),
        // Today's run: the linear model, white noise only.
        ChipClass::Ideal => SolveOptions {
            model: ModelKind::Linear,
            drift: BiasDrift::NONE,
            ..SolveOptions::default()
        },
    };
    let variants = [
        (
            "ignoring the Earth rate",
            SolveOptions {
                earth_rate: false,
                ..opts
            },
        ),
        (
            "ignoring temperature",
            SolveOptions {
                model: ModelKind::Linear,
                ..opts
            },
        ),
        (
            "ignoring G",
            SolveOptions {
                g_sensitivity: false,
                ..opts
            },
        ),
    ];
    let mut accel = [Group::default(); 5];
    let mut gyro = [Group::default(); 5];
    // Per variant: accel K, accel b, gyro K, gyro b.
    let mut costs = [[Group::default(); 4]; 3];
    let mut failures = 0;
    let mut temp_span = 0.0f64;
    let started = Instant::now();
    for board in 0..boards {
        let seed = 1000 + board as u64;
        let truths = synth::draw_chips_of(seed, 16, class);
        let t_sim = Instant::now();
        let run = synth::simulate_with(&plan, &table, &site, &geometry, &truths, seed, &synth_opts)
            .expect("the default plan runs on the standard table");
        let sim_s = t_sim.elapsed().as_secs_f64();
        let t_build = Instant::now();
        let sessions = [SessionFrames {
            session: 1,
            frames: &run.frames,
            sync_count_before: run.sync_count_before,
        }];
        let ds = dataset::build(&DatasetInput {
            serial: format!("MC-{board:03}"),
            steps: &run.steps,
            rejected: &[],
            sessions: &sessions,
            geometry: &geometry,
            config: cfg,
            table: &table,
            site,
            counters: LinkCounters::default(),
        })
        .expect("synthetic data cut into windows");
        let build_s = t_build.elapsed().as_secs_f64();
        let t_solve = Instant::now();
        for (chip, truth) in truths.iter().enumerate() {
            let designs = solve::accel_design(&ds, chip)
                .and_then(|a| Ok((a, solve::gyro_design(&ds, chip, &opts)?)));
            let Ok((da, dg)) = designs else {
                failures += 1;
                continue;
            };
            let (Ok(ca), Ok(cg)) = (
                solve::solve_design(&da, chip, &opts),
                solve::solve_design(&dg, chip, &opts),
            ) else {
                failures += 1;
                continue;
            };
            if let Some(t) = da.temperature {
                temp_span = temp_span.max(t.max_c - t.min_c);
            }
            // The bound: the same observations with the true noise.
            let ba = solve::solve_axes(&da, &opts, &nalgebra::Vector3::repeat(sigma_a))
                .expect("regular design");
            let bg = solve::solve_axes(&dg, &opts, &nalgebra::Vector3::repeat(sigma_g))
                .expect("regular design");
            add_errors(&mut accel, &ca.model, &ca.sigma, &truth.accel, &ba, false);
            add_errors(&mut gyro, &cg.model, &cg.sigma, &truth.gyro, &bg, false);
            for ((_, v), cost) in variants.iter().zip(costs.iter_mut()) {
                let cv = solve::solve_design(&da, chip, v).and_then(|a| {
                    let dg = solve::gyro_design(&ds, chip, v)?;
                    Ok((a, solve::solve_design(&dg, chip, v)?))
                });
                if let Ok((a, g)) = cv {
                    for (sensor, est, truth, k, b) in [
                        (0, &a.model, &truth.accel, 0, 1),
                        (1, &g.model, &truth.gyro, 2, 3),
                    ] {
                        let _ = sensor;
                        let t = truth.at_reference(est.t_ref_c);
                        for i in 0..3 {
                            let (e, tt) = (est.params(i), t.params(i));
                            for j in 0..3 {
                                cost[k].add(e[j] - tt[j], 0.0, 0.0);
                            }
                            cost[b].add(e[col::B] - tt[col::B], 0.0, 0.0);
                        }
                    }
                }
            }
        }
        eprintln!(
            "board {}/{boards}: simulate {sim_s:.1} s, windows {build_s:.1} s, solve (5 times) {:.1} s; total {:.1} s",
            board + 1,
            t_solve.elapsed().as_secs_f64(),
            started.elapsed().as_secs_f64()
        );
    }
    let _ = N_PARAMS;
    let ug = 1e6 / STANDARD_GRAVITY_MPS2;
    let dph = 3600.0;
    println!();
    println!(
        "Accuracy over {boards} boards x 16 chips ({} chips), default plan, 2-axis table, lat 30.53 deg, {:.1} % of frames lost",
        match class {
            ChipClass::Realistic => "realistic",
            ChipClass::Ideal => "ideal",
        },
        100.0 * frame_loss
    );
    println!(
        "per-sample noise: accel {:.5} m/s^2, gyro {:.5} deg/s (ICM20602, 200 Hz, int16); bias drift {}; largest temperature span of a calibration {:.2} degC",
        sigma_a,
        sigma_g,
        if opts.drift.gyro_sigma_dps > 0.0 {
            format!(
                "{:.4} deg/s and {:.3} mg at {:.0} s",
                opts.drift.gyro_sigma_dps,
                opts.drift.accel_sigma_mps2 / STANDARD_GRAVITY_MPS2 * 1e3,
                opts.drift.tau_s
            )
        } else {
            "none".into()
        },
        temp_span
    );
    println!();
    println!(
        "{:<20} {:>14} {:>20} {:>8} {:>10}  {:>6}",
        "group", "RMS error", "Cramer-Rao", "ratio", "err/sigma", "n"
    );
    let units = |sensor: usize, g: usize| -> (f64, &'static str) {
        match (sensor, g) {
            (_, 0) => (1e6, "ppm"),
            (0, 1) => (ug, "ug"),
            (1, 1) => (dph, "deg/h"),
            (0, 2) => (ug, "ug/C"),
            (1, 2) => (dph, "deg/h/C"),
            (_, 3) => (1e6, "ppm/C"),
            _ => (dph * STANDARD_GRAVITY_MPS2, "deg/h/g"),
        }
    };
    let mut worst: f64 = 0.0;
    for (sensor, (name, groups)) in [("accel", &accel), ("gyro", &gyro)].iter().enumerate() {
        for (g, grp) in groups.iter().enumerate() {
            if grp.n == 0 || grp.crb() == 0.0 {
                continue;
            }
            let (u, label) = units(sensor, g);
            let ratio = grp.rms() / grp.crb();
            worst = worst.max(ratio);
            println!(
                "{:<20} {:>8.3} {:<7} {:>10.3} {:<7} {:>8.3} {:>10.3}  {:>6}",
                format!("{name} {}", GROUPS[g].0),
                grp.rms() * u,
                label,
                grp.crb() * u,
                label,
                ratio,
                grp.z(),
                grp.n
            );
        }
    }
    println!();
    for ((what, _), cost) in variants.iter().zip(&costs) {
        println!(
            "{what}: accel K {:.1} ppm, accel b {:.1} ug, gyro K {:.1} ppm, gyro b {:.3} deg/h (instead of {:.1}, {:.1}, {:.1}, {:.3})",
            cost[0].rms() * 1e6,
            cost[1].rms() * ug,
            cost[2].rms() * 1e6,
            cost[3].rms() * dph,
            accel[0].rms() * 1e6,
            accel[1].rms() * ug,
            gyro[0].rms() * 1e6,
            gyro[1].rms() * dph,
        );
    }
    if failures > 0 {
        println!("{failures} chips failed to solve");
    }
    println!(
        "worst ratio {worst:.3} (target <= 1.5): {}",
        if worst <= 1.5 { "met" } else { "NOT met" }
    );
}
