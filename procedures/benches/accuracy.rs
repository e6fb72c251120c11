//! Accuracy benchmark (not a timed test): Monte-Carlo over simulated 16-chip
//! boards running the default plan on the standard two-axis table, comparing
//! the solvers' errors against truth with the Cramer-Rao bound of the very
//! design they solved (sigma^2 (A^T A)^-1, sigma from the noise model).
//!
//! `cargo bench -p procedures --bench accuracy -- [boards] [frame-loss=P]`
//! (or set `ACCURACY_BOARDS`); default 10 boards, no losses. `frame-loss=P`
//! drops each frame with probability P (0.025 is a 256-byte frame on a link
//! with a byte error rate of 1e-4): the windows then miss frames at random
//! and the solvers take them out of the truth.

use procedures::board::BoardGeometry;
use procedures::dataset::{self, DatasetInput, SessionFrames};
use procedures::device::{ArrayConfig, LinkCounters};
use procedures::earth::Site;
use procedures::kinematics::TableGeometry;
use procedures::plan::Plan;
use procedures::signal::NoiseDensity;
use procedures::solve::{self, SolveOptions};
use procedures::synth;
use std::time::Instant;

/// Sum of squared errors and of CRB variances of one parameter group.
#[derive(Default, Clone, Copy)]
struct Group {
    err2: f64,
    crb2: f64,
    n: usize,
}

impl Group {
    fn add(&mut self, err: f64, crb_var: f64) {
        self.err2 += err * err;
        self.crb2 += crb_var;
        self.n += 1;
    }
    fn rms(&self) -> f64 {
        (self.err2 / self.n.max(1) as f64).sqrt()
    }
    fn crb(&self) -> f64 {
        (self.crb2 / self.n.max(1) as f64).sqrt()
    }
}

fn main() {
    let boards: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .or_else(|| std::env::var("ACCURACY_BOARDS").ok()?.parse().ok())
        .unwrap_or(10);
    let frame_loss: f64 = std::env::args()
        .skip(1)
        .find_map(|a| a.strip_prefix("frame-loss=")?.parse().ok())
        .unwrap_or(0.0);
    let synth_opts = synth::SynthOptions {
        frame_loss_probability: frame_loss,
        ..synth::SynthOptions::default()
    };
    let site = Site {
        latitude_deg: 30.53,
        height_m: 0.0,
        gravity_mps2: Some(9.793_590_057_472_61),
    };
    let table = TableGeometry::rtc3(2);
    let geometry = BoardGeometry::reference16();
    let plan = Plan::default();
    let cfg = ArrayConfig::DEFAULT;
    let (sigma_a, sigma_g) = NoiseDensity::ICM20602.output_sigma(&cfg);
    let opts = SolveOptions::default();
    let no_earth = SolveOptions {
        earth_rate: false,
        ..opts
    };
    // accel K, accel b, gyro K, gyro b
    let mut g = [Group::default(); 4];
    let mut earth_b = Group::default();
    let mut earth_k = Group::default();
    let mut failures = 0;
    let started = Instant::now();
    for board in 0..boards {
        let seed = 1000 + board as u64;
        let truths = synth::draw_board(seed);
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
            let ia = da.normal_inverse().expect("regular design");
            let ig = dg.normal_inverse().expect("regular design");
            for i in 0..3 {
                for j in 0..3 {
                    g[0].add(
                        ca.k[(i, j)] - truth.accel.k[(i, j)],
                        sigma_a * sigma_a * ia[(j, j)],
                    );
                    g[2].add(
                        cg.k[(i, j)] - truth.gyro.k[(i, j)],
                        sigma_g * sigma_g * ig[(j, j)],
                    );
                }
                g[1].add(ca.b[i] - truth.accel.b[i], sigma_a * sigma_a * ia[(3, 3)]);
                g[3].add(cg.b[i] - truth.gyro.b[i], sigma_g * sigma_g * ig[(3, 3)]);
            }
            // What ignoring the Earth's rate would cost.
            if let Ok(cn) = solve::gyro_design(&ds, chip, &no_earth)
                .and_then(|d| solve::solve_design(&d, chip, &no_earth))
            {
                for i in 0..3 {
                    earth_b.add(cn.b[i] - truth.gyro.b[i], 0.0);
                    for j in 0..3 {
                        earth_k.add(cn.k[(i, j)] - truth.gyro.k[(i, j)], 0.0);
                    }
                }
            }
        }
        eprintln!(
            "board {}/{boards}: simulate {sim_s:.1} s, windows {build_s:.1} s, solve (twice) {:.1} s; total {:.1} s",
            board + 1,
            t_solve.elapsed().as_secs_f64(),
            started.elapsed().as_secs_f64()
        );
    }
    let ug = 1e6 / 9.806_65;
    let dph = 3600.0;
    println!();
    println!(
        "Accuracy over {boards} boards x 16 chips, default plan, 2-axis table, lat 30.53 deg, {:.1} % of frames lost",
        100.0 * frame_loss
    );
    println!(
        "per-sample noise: accel {:.5} m/s^2, gyro {:.5} deg/s (ICM20602, 200 Hz, int16)",
        sigma_a, sigma_g
    );
    println!();
    println!(
        "{:<10} {:>14} {:>14} {:>8}  {:>6}",
        "group", "RMS error", "Cramer-Rao", "ratio", "n"
    );
    let rows = [
        ("accel K", g[0], 1e6, "ppm"),
        ("accel b", g[1], ug, "ug"),
        ("gyro K", g[2], 1e6, "ppm"),
        ("gyro b", g[3], dph, "deg/h"),
    ];
    for (name, grp, unit, label) in rows {
        println!(
            "{:<10} {:>8.3} {:<5} {:>8.3} {:<5} {:>8.3}  {:>6}",
            name,
            grp.rms() * unit,
            label,
            grp.crb() * unit,
            label,
            grp.rms() / grp.crb(),
            grp.n
        );
    }
    println!();
    println!(
        "ignoring the Earth rate: gyro b RMS error {:.3} deg/h (instead of {:.3}), gyro K RMS error {:.1} ppm (instead of {:.1})",
        earth_b.rms() * dph,
        g[3].rms() * dph,
        earth_k.rms() * 1e6,
        g[2].rms() * 1e6
    );
    if failures > 0 {
        println!("{failures} chips failed to solve");
    }
    let worst = rows
        .iter()
        .map(|(_, grp, ..)| grp.rms() / grp.crb())
        .fold(0.0, f64::max);
    println!(
        "worst ratio {worst:.3} (target <= 1.15): {}",
        if worst <= 1.15 { "met" } else { "NOT met" }
    );
}
