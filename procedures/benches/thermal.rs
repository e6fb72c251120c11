//! Thermal calibration benchmark (not a timed test): how well the thermal
//! model ([`procedures::thermal::fit_chip`]) holds the biases over the
//! whole temperature range, against a calibration at one temperature, and
//! how much chamber time the point and the ramp methods need.
//!
//! `cargo bench -p procedures --bench thermal -- [boards]` (default 4).
//!
//! - Boards: 16 realistic chips each ([`synth::draw_chips_of`]: the bias
//!   and scale tempcos, G, drift and tilt of the real-chips model) plus a
//!   second-order bias term per axis (1-sigma 2e-5 deg/s/degC^2 and 1e-5
//!   m/s^2/degC^2 about 25 degC: 0.03 deg/s and 1.4 mg at the range's ends,
//!   15 % and 25 % of what the linear tempcos give there).
//! - Point method: at each default point (-10, 5, 20, 35, 50, 65 degC) the
//!   soaked board (constant temperature) runs the default plan, simulated
//!   offline ([`synth::simulate_with`]) with every chip's truth at that
//!   temperature; each point is solved with the temperature-aware solver and
//!   the six solves fitted per chip.
//! - Ramp method: the same plan repeated during a slow continuous ramp
//!   (0.5 and 0.25 degC/min, rounded so that the repetitions' mean
//!   temperatures fall every few degC from -10 to 65 degC: the ramp runs
//!   half a repetition beyond each end); each repetition solved with the temperature-aware
//!   solver over its own windows (its bias tempco estimated from the ramp
//!   inside it), the repetitions fitted per chip. (Within a repetition the
//!   truth is the chip's model linearised at the repetition's middle: the
//!   second-order term changes by q (dT/2)^2 across it, below 1 deg/h.)
//! - Errors: the bias of the model against the truth every 1 degC over
//!   -10..65 degC (RMS and worst over chips, axes, temperatures); the
//!   single-temperature calibration (the 20 degC point's solve alone) at
//!   the range's ends; the single-point bound: that calibration's bias
//!   error at its own temperature (RMS), to which the thermal model's RMS
//!   over the whole range is compared (target <= 2x).
//! - Chamber time: the P300 simulator's thermal response (air first-order,
//!   90 s, heating 4 and cooling 3 degC/min; the board 420 s behind the air,
//!   1.5 degC self-heating), set points ramped at the default 1 degC/min, a
//!   soak until the board's temperature stays within 0.2 degC for 5 min,
//!   then the per-point sequence (the default plan; the 4 boards ride the
//!   table together, so it runs once per point).

use nalgebra::Vector3;
use procedures::board::BoardGeometry;
use procedures::dataset::{self, DatasetInput, SessionFrames};
use procedures::device::{ArrayConfig, LinkCounters};
use procedures::earth::{STANDARD_GRAVITY_MPS2, Site};
use procedures::kinematics::TableGeometry;
use procedures::plan::Plan;
use procedures::rng::SimRng;
use procedures::sensor::SensorModel;
use procedures::signal::{ChipClass, ChipTruth, Warmup};
use procedures::solve::{self, ChipCalibration, SolveOptions};
use procedures::synth::{self, SynthOptions};
use procedures::thermal::{ChipPoint, ChipThermal, FitOptions, fit_chip};
use std::time::Instant;

const POINTS_C: [f64; 6] = [-10.0, 5.0, 20.0, 35.0, 50.0, 65.0];
const RANGE_C: (f64, f64) = (-10.0, 65.0);
const SINGLE_C: f64 = 20.0;
const UG_MPS2: f64 = STANDARD_GRAVITY_MPS2 * 1e-6;
const GYRO_Q_SIGMA: f64 = 2e-5;
const ACCEL_Q_SIGMA: f64 = 1e-5;

/// A chip's truth with its second-order bias term.
#[derive(Clone, Copy)]
struct Truth {
    chip: ChipTruth,
    accel_q: Vector3<f64>,
    gyro_q: Vector3<f64>,
}

impl Truth {
    fn sensor_at(m: &SensorModel, q: &Vector3<f64>, t_c: f64) -> SensorModel {
        let d = t_c - m.t_ref_c;
        let mut at = m.at_reference(t_c);
        at.b += q * d * d;
        at.b_tc += q * 2.0 * d;
        at
    }
    /// The chip's exact models at `t_c`, linearised there.
    fn at(&self, t_c: f64) -> ChipTruth {
        ChipTruth {
            accel: Self::sensor_at(&self.chip.accel, &self.accel_q, t_c),
            gyro: Self::sensor_at(&self.chip.gyro, &self.gyro_q, t_c),
            drift: self.chip.drift,
        }
    }
}

struct Rig {
    plan: Plan,
    table: TableGeometry,
    site: Site,
    geometry: BoardGeometry,
    cfg: ArrayConfig,
}

impl Rig {
    /// One run of the plan by `truths` whose temperature follows `warmup`;
    /// every chip's solve (temperature-aware) and the run's length, s.
    fn solve(
        &self,
        truths: &[ChipTruth],
        seed: u64,
        warmup: Warmup,
    ) -> (Vec<Option<ChipCalibration>>, f64) {
        let opts = SynthOptions {
            warmup,
            ..SynthOptions::default()
        };
        let run = synth::simulate_with(
            &self.plan,
            &self.table,
            &self.site,
            &self.geometry,
            truths,
            seed,
            &opts,
        )
        .expect("the default plan runs on the standard table");
        let sessions = [SessionFrames {
            session: 1,
            frames: &run.frames,
            sync_count_before: run.sync_count_before,
        }];
        let ds = dataset::build(&DatasetInput {
            serial: format!("TH-{seed}"),
            steps: &run.steps,
            rejected: &[],
            sessions: &sessions,
            geometry: &self.geometry,
            config: self.cfg,
            table: &self.table,
            site: self.site,
            counters: LinkCounters::default(),
        })
        .expect("synthetic data cut into windows");
        let cals = (0..truths.len())
            .map(|c| solve::solve_chip_with(&ds, c, &SolveOptions::default()).ok())
            .collect();
        (cals, run.frames.len() as f64 / self.cfg.rate_hz as f64)
    }
}

/// RMS and worst of a set of errors.
#[derive(Default, Clone, Copy)]
struct Stat {
    sum2: f64,
    worst: f64,
    n: usize,
}

impl Stat {
    fn add(&mut self, e: f64) {
        self.sum2 += e * e;
        self.worst = self.worst.max(e.abs());
        self.n += 1;
    }
    fn rms(&self) -> f64 {
        (self.sum2 / self.n.max(1) as f64).sqrt()
    }
}

/// Bias errors (gyro deg/h, accel ug).
#[derive(Default, Clone, Copy)]
struct Bias {
    gyro: Stat,
    accel: Stat,
}

impl Bias {
    fn add(&mut self, accel: &Vector3<f64>, gyro: &Vector3<f64>) {
        for i in 0..3 {
            self.accel.add(accel[i] / UG_MPS2);
            self.gyro.add(gyro[i] * 3600.0);
        }
    }
}

/// The thermal model's bias error against the truth over the range.
fn model_errors(th: &ChipThermal, truth: &Truth, out: &mut Bias) {
    let mut t = RANGE_C.0;
    while t <= RANGE_C.1 + 1e-9 {
        let m = th.models_at(t);
        let want = truth.at(t);
        // At the model's own temperature (clamped only past the points).
        let (a, g) = (m.accel.b_at(t), m.gyro.b_at(t));
        out.add(&(a - want.accel.b), &(g - want.gyro.b));
        t += 1.0;
    }
}

/// The chamber: air and board as the P300 simulator has them.
struct Chamber {
    air_c: f64,
    board_c: f64,
    t_s: f64,
}

const AIR_TAU_S: f64 = 90.0;
const HEAT_C_PER_S: f64 = 4.0 / 60.0;
const COOL_C_PER_S: f64 = 3.0 / 60.0;
const BOARD_TAU_S: f64 = 420.0;
const SELF_HEAT_C: f64 = 1.5;
const AMBIENT_C: f64 = 23.0;
const RAMP_C_PER_S: f64 = 1.0 / 60.0;
const SOAK_BAND_C: f64 = 0.2;
const SOAK_STABLE_S: f64 = 300.0;

impl Chamber {
    fn new() -> Self {
        Chamber {
            air_c: AMBIENT_C,
            board_c: AMBIENT_C + SELF_HEAT_C,
            t_s: 0.0,
        }
    }
    fn step(&mut self, sp: f64, dt: f64) {
        let a = self.air_c;
        let free = sp + (a - sp) * (-dt / AIR_TAU_S).exp();
        let na = free.clamp(a - COOL_C_PER_S * dt, a + HEAT_C_PER_S * dt);
        let drive = 0.5 * (a + na) + SELF_HEAT_C;
        self.board_c = drive + (self.board_c - drive) * (-dt / BOARD_TAU_S).exp();
        self.air_c = na;
        self.t_s += dt;
    }
    /// Ramp the set point to `target` at the ramp rate, then soak until the
    /// board holds within the band for the stable time. Returns (ramp s, soak s).
    fn go_to(&mut self, target: f64) -> (f64, f64) {
        let start = self.t_s;
        let mut sp = self.air_c;
        let dt = 1.0;
        while (sp - target).abs() > 1e-9 {
            sp = if target > sp {
                (sp + RAMP_C_PER_S * dt).min(target)
            } else {
                (sp - RAMP_C_PER_S * dt).max(target)
            };
            self.step(sp, dt);
        }
        let ramped = self.t_s;
        let mut window: std::collections::VecDeque<f64> = Default::default();
        loop {
            self.step(target, dt);
            window.push_back(self.board_c);
            if window.len() as f64 > SOAK_STABLE_S / dt {
                window.pop_front();
                let (lo, hi) = window
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| {
                        (l.min(*x), h.max(*x))
                    });
                if hi - lo <= SOAK_BAND_C {
                    break;
                }
            }
            assert!(self.t_s - ramped < 7200.0, "soak timed out");
        }
        (ramped - start, self.t_s - ramped)
    }
    /// Hold `sp` for `s` seconds (the sequence runs).
    fn hold(&mut self, sp: f64, s: f64) {
        let n = s.ceil() as usize;
        for _ in 0..n {
            self.step(sp, s / n as f64);
        }
    }
}

fn draw(seed: u64) -> Vec<Truth> {
    let chips = synth::draw_chips_of(seed, 16, ChipClass::Realistic);
    let mut rng = SimRng::new(seed ^ 0x5EC0_4D0D);
    let mut v = |s: f64| Vector3::new(rng.normal(), rng.normal(), rng.normal()) * s;
    chips
        .into_iter()
        .map(|chip| Truth {
            chip,
            accel_q: v(ACCEL_Q_SIGMA),
            gyro_q: v(GYRO_Q_SIGMA),
        })
        .collect()
}

fn soaked(t_c: f64) -> Warmup {
    Warmup {
        start_c: t_c,
        rise_c: 0.0,
        tau_s: 600.0,
        chip_spread_c: 0.0,
    }
}

fn main() {
    let boards: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(4);
    let rig = Rig {
        plan: Plan::default(),
        table: TableGeometry::standard(2),
        site: Site {
            latitude_deg: 30.53,
            height_m: 0.0,
            gravity_mps2: Some(9.793_590_057_472_61),
        },
        geometry: BoardGeometry::reference16(),
        cfg: ArrayConfig::DEFAULT,
    };
    let started = Instant::now();
    let mut thermal = Bias::default();
    let mut single_ends = Bias::default();
    let mut single_own = Bias::default();
    let mut single_sigma = Bias::default();
    let ramp_rates = [0.5, 0.25]; // degC/min
    let mut ramp = vec![Bias::default(); ramp_rates.len()];
    let mut ramp_reps = vec![0usize; ramp_rates.len()];
    let mut sequence_s = 0.0;
    let mut failures = 0usize;
    let mut orders = [0usize; 4];
    for board in 0..boards {
        let seed = 4000 + board as u64;
        let truths = draw(seed);
        // Point method.
        let mut points: Vec<Vec<ChipPoint>> = vec![Vec::new(); truths.len()];
        for (k, &tc) in POINTS_C.iter().enumerate() {
            let at: Vec<ChipTruth> = truths.iter().map(|t| t.at(tc)).collect();
            let (cals, len_s) = rig.solve(&at, seed * 31 + k as u64, soaked(tc));
            sequence_s = len_s;
            for (c, cal) in cals.into_iter().enumerate() {
                match cal.and_then(ChipPoint::of) {
                    Some(p) => points[c].push(p),
                    None => failures += 1,
                }
            }
        }
        for (c, (pts, truth)) in points.iter().zip(&truths).enumerate() {
            if let Some(p) = pts.iter().find(|p| (p.temp_c - SINGLE_C).abs() < 0.5) {
                // The single-temperature calibration: that point's solve alone.
                let (a, g) = (&p.cal.accel.model, &p.cal.gyro.model);
                for t in [RANGE_C.0, RANGE_C.1] {
                    let want = truth.at(t);
                    single_ends.add(&(a.b_at(t) - want.accel.b), &(g.b_at(t) - want.gyro.b));
                }
                let want = truth.at(p.temp_c);
                single_own.add(
                    &(a.b_at(p.temp_c) - want.accel.b),
                    &(g.b_at(p.temp_c) - want.gyro.b),
                );
                single_sigma.add(&p.cal.accel.sigma.b, &p.cal.gyro.sigma.b);
            }
            match fit_chip(pts, &FitOptions::default()) {
                Ok(th) => {
                    for p in th.gyro.params.iter().chain(&th.accel.params) {
                        if matches!(p.param, procedures::thermal::Param::B { .. }) {
                            orders[p.fit.order()] += 1;
                        }
                    }
                    model_errors(&th, truth, &mut thermal);
                }
                Err(e) => {
                    eprintln!("board {board} chip {c}: {e}");
                    failures += 1;
                }
            }
        }
        // Ramp method: the repetitions' mean temperatures equally spaced
        // over the range (so the model is valid over all of it), the ramp
        // running half a repetition beyond each end.
        for (r, &rate) in ramp_rates.iter().enumerate() {
            let span = RANGE_C.1 - RANGE_C.0;
            let reps = ((span / (rate / 60.0 * sequence_s)).round() as usize + 1).max(2);
            let per_rep = span / (reps - 1) as f64;
            let actual = per_rep / sequence_s; // degC/s
            ramp_reps[r] = reps;
            let mut pts: Vec<Vec<ChipPoint>> = vec![Vec::new(); truths.len()];
            for k in 0..reps {
                let mid = RANGE_C.0 + per_rep * k as f64;
                let t0 = mid - 0.5 * per_rep;
                let at: Vec<ChipTruth> = truths.iter().map(|t| t.at(mid)).collect();
                // A near-linear ramp over the repetition: T0 + rise (1 - e^-t/tau).
                let tau = 20.0 * sequence_s;
                let warm = Warmup {
                    start_c: t0,
                    rise_c: actual * tau,
                    tau_s: tau,
                    chip_spread_c: 0.0,
                };
                let (cals, _) = rig.solve(&at, seed * 97 + 1000 * r as u64 + k as u64, warm);
                for (c, cal) in cals.into_iter().enumerate() {
                    match cal.and_then(ChipPoint::of) {
                        Some(p) => pts[c].push(p),
                        None => failures += 1,
                    }
                }
            }
            for (p, truth) in pts.iter().zip(&truths) {
                if let Ok(th) = fit_chip(p, &FitOptions::default()) {
                    model_errors(&th, truth, &mut ramp[r]);
                } else {
                    failures += 1;
                }
            }
        }
        eprintln!(
            "board {}/{boards} done ({:.0} s)",
            board + 1,
            started.elapsed().as_secs_f64()
        );
    }

    // Chamber time of the point method.
    let mut ch = Chamber::new();
    let (mut ramps_s, mut soaks_s) = (0.0, 0.0);
    for &tc in &POINTS_C {
        let (r, s) = ch.go_to(tc);
        ramps_s += r;
        soaks_s += s;
        ch.hold(tc, sequence_s);
    }
    let point_h = ch.t_s / 3600.0;
    // Chamber time of the ramp method: to -10 degC and soak, then the ramp.
    let mut ramp_h = Vec::new();
    for &reps in &ramp_reps {
        let per_rep = (RANGE_C.1 - RANGE_C.0) / (reps - 1) as f64;
        let mut ch = Chamber::new();
        ch.go_to(RANGE_C.0 - 0.5 * per_rep);
        let ramp_s = reps as f64 * sequence_s;
        ramp_h.push((ch.t_s + ramp_s) / 3600.0);
    }

    println!(
        "thermal calibration benchmark: {boards} boards x 16 chips, default plan per point ({sequence_s:.0} s)"
    );
    println!(
        "points {POINTS_C:?} degC; range {:.0}..{:.0} degC; failures {failures}",
        RANGE_C.0, RANGE_C.1
    );
    println!("bias polynomial orders chosen (0..3): {orders:?}");
    println!();
    println!(
        "| bias error | gyro RMS (deg/h) | gyro worst (deg/h) | accel RMS (ug) | accel worst (ug) |"
    );
    println!("|---|---|---|---|---|");
    let row = |name: &str, b: &Bias| {
        println!(
            "| {name} | {:.2} | {:.2} | {:.1} | {:.1} |",
            b.gyro.rms(),
            b.gyro.worst,
            b.accel.rms(),
            b.accel.worst
        )
    };
    row("thermal model (point method), whole range", &thermal);
    for (r, rate) in ramp_rates.iter().enumerate() {
        row(
            &format!(
                "thermal model (ramp method, {rate} degC/min, {} repetitions), whole range",
                ramp_reps[r]
            ),
            &ramp[r],
        );
    }
    row(
        "single calibration at 20 degC, at -10 and 65 degC",
        &single_ends,
    );
    row(
        "single calibration at 20 degC, at 20 degC (the single-point bound)",
        &single_own,
    );
    row("  its solver 1-sigma at 20 degC", &single_sigma);
    println!();
    let ratio = |b: &Bias| {
        (
            b.gyro.rms() / single_own.gyro.rms(),
            b.accel.rms() / single_own.accel.rms(),
        )
    };
    let (rg, ra) = ratio(&thermal);
    let ok = |x: f64| if x <= 2.0 { "met" } else { "NOT met" };
    println!(
        "point method: whole-range RMS / single-point bound: gyro {rg:.2}x ({}), accel {ra:.2}x ({}) (target <= 2x)",
        ok(rg),
        ok(ra)
    );
    for (r, rate) in ramp_rates.iter().enumerate() {
        let (g, a) = ratio(&ramp[r]);
        println!(
            "ramp method {rate} degC/min: gyro {g:.2}x ({}), accel {a:.2}x ({})",
            ok(g),
            ok(a)
        );
    }
    println!();
    println!(
        "chamber time, 4 boards together, point method: {point_h:.2} h (ramps {:.2} h, soaks {:.2} h, sequences {:.2} h)",
        ramps_s / 3600.0,
        soaks_s / 3600.0,
        POINTS_C.len() as f64 * sequence_s / 3600.0
    );
    for ((rate, h), r) in ramp_rates.iter().zip(&ramp_h).zip(0..) {
        let (g, a) = ratio(&ramp[r]);
        println!(
            "chamber time, ramp method {rate} degC/min: {h:.2} h (target {})",
            if g <= 2.0 && a <= 2.0 {
                "met"
            } else {
                "not met"
            }
        );
    }
    let (pg, pa) = ratio(&thermal);
    let point_ok = pg <= 2.0 && pa <= 2.0;
    let best_ramp = ramp_rates
        .iter()
        .zip(&ramp_h)
        .enumerate()
        .filter(|(r, _)| {
            let (g, a) = ratio(&ramp[*r]);
            g <= 2.0 && a <= 2.0
        })
        .map(|(_, (rate, h))| (*rate, *h))
        .fold(None, |b: Option<(f64, f64)>, x| match b {
            Some(b) if b.1 <= x.1 => Some(b),
            _ => Some(x),
        });
    match (point_ok, best_ramp) {
        (true, Some((rate, h))) if h < point_h => println!(
            "the ramp method ({rate} degC/min) reaches the target in less chamber time: {h:.2} h against {point_h:.2} h"
        ),
        (true, _) => {
            println!("the point method reaches the target in less chamber time: {point_h:.2} h")
        }
        (false, Some((rate, h))) => {
            println!("only the ramp method ({rate} degC/min) reaches the target: {h:.2} h")
        }
        (false, None) => println!("neither method reaches the target"),
    }
    eprintln!("({:.0} s)", started.elapsed().as_secs_f64());
}
