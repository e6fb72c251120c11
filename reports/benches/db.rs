//! Results-database benchmark: writing a 4-board run's results, and `spc`
//! and `yield` over 10,000 generated boards, into SQLite and (when
//! `STATION_BENCH_PG_URL` names a migrated-able database) PostgreSQL.
//!
//! `cargo bench -p reports --bench db` prints the times.

use reports::db::record::{
    BoardRecord, ChipRecord, FileRecord, Measurement, Outcome, Parameter, RunRecord,
};
use reports::db::{Db, Target};
use std::time::Instant;

/// This thread's CPU time, s (Linux's schedstat: time on a CPU, ns). On a
/// shared, loaded machine the wall time is mostly waiting for a core; the
/// CPU time is what the query costs. (PostgreSQL's own work is in its
/// server process: wall time only there.)
fn cpu_s() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|t| t.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(f64::NAN, |ns| ns * 1e-9)
}

/// Wall and CPU time of `f`.
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64, f64) {
    let (t, c) = (Instant::now(), cpu_s());
    let v = f();
    (v, t.elapsed().as_secs_f64(), cpu_s() - c)
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// A deterministic generator (no dependency): splitmix64.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn gauss(&mut self) -> f64 {
        let (u, v) = (self.next().max(1e-300), self.next());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// The full parameter set a real chip record has (both sensors).
fn full_chip(rng: &mut Rng, index: usize) -> ChipRecord {
    let mut parameters = Vec::new();
    for sensor in ["accel", "gyro"] {
        for r in AXES {
            for c in AXES {
                parameters.push(Parameter {
                    name: format!("{sensor}.k.{r}{c}"),
                    value: rng.gauss() * 1e-3,
                    sigma: Some(1e-5),
                    unit: "1".into(),
                });
            }
        }
        for a in AXES {
            for (what, unit) in [
                ("bias", "m/s^2"),
                ("scale", "ppm"),
                ("misalignment", "mrad"),
                ("nonorthogonality", "mrad"),
                ("residual_rms", "m/s^2"),
            ] {
                parameters.push(Parameter {
                    name: format!("{sensor}.{what}.{a}"),
                    value: rng.gauss(),
                    sigma: Some(0.01),
                    unit: unit.into(),
                });
            }
        }
    }
    parameters.push(Parameter {
        name: "temperature.mean".into(),
        value: 30.0 + rng.gauss(),
        sigma: None,
        unit: "degC".into(),
    });
    ChipRecord {
        index,
        calibrated: true,
        pass: true,
        failure: None,
        parameters,
        measurements: measurements(rng),
    }
}

fn measurements(rng: &mut Rng) -> Vec<Measurement> {
    [
        ("verify.accel_magnitude", 2.0, "mg"),
        ("verify.accel_direction", 2.0, "mrad"),
        ("verify.gyro_bias", 0.05, "deg/s"),
        ("verify.gyro_angle", 2.5, "mrad"),
        ("verify.gyro_rate", 2000.0, "ppm"),
    ]
    .iter()
    .map(|(n, h, u)| {
        let v = (rng.gauss() * 0.4 * h).abs();
        Measurement {
            name: (*n).into(),
            value: Some(v),
            low: None,
            high: Some(*h),
            unit: (*u).into(),
            pass: v <= *h,
        }
    })
    .collect()
}

/// The key parameters only (what `spc` reads), for the 10,000-board fleet.
fn lean_chip(rng: &mut Rng, index: usize, drift: f64) -> ChipRecord {
    let mut parameters = Vec::new();
    for a in AXES {
        parameters.push(Parameter {
            name: format!("accel.scale.{a}"),
            value: 300.0 + 50.0 * rng.gauss() + drift,
            sigma: Some(5.0),
            unit: "ppm".into(),
        });
        parameters.push(Parameter {
            name: format!("gyro.bias.{a}"),
            value: 0.1 * rng.gauss(),
            sigma: Some(0.001),
            unit: "deg/s".into(),
        });
    }
    let mut measurements = measurements(rng);
    measurements.truncate(2);
    ChipRecord {
        index,
        calibrated: true,
        pass: measurements.iter().all(|m| m.pass),
        failure: None,
        parameters,
        measurements,
    }
}

fn board(serial: String, position: usize, day: u32, chips: Vec<ChipRecord>) -> BoardRecord {
    let failed: Vec<String> = chips
        .iter()
        .filter(|c| !c.pass)
        .map(|c| format!("chip {}: verification metric over its limit", c.index))
        .collect();
    BoardRecord {
        lot: reports::db::record::lot_of(&serial),
        serial,
        position,
        model: "IMUARRAY-16".into(),
        part: "ICM20602".into(),
        firmware: "1.4.2".into(),
        outcome: if failed.is_empty() {
            Outcome::Pass
        } else {
            Outcome::Fail
        },
        failures: failed,
        calibrated_utc: format!("2026-11-{:02}T10:00:00Z", 1 + day % 30),
        chips,
        parameters: vec![Parameter {
            name: "link.lost_frames".into(),
            value: 0.0,
            sigma: None,
            unit: "frames".into(),
        }],
        measurements: vec![Measurement {
            name: "array.noise_ratio.gyro".into(),
            value: Some(3.6),
            low: Some(3.3),
            high: None,
            unit: "1".into(),
            pass: true,
        }],
        files: vec![FileRecord {
            kind: "calibration".into(),
            path: "c.toml".into(),
            sha256: "00".into(),
        }],
        verifies: None,
    }
}

fn run(id: String, station: usize, day: u32, boards: Vec<BoardRecord>) -> RunRecord {
    RunRecord {
        run_id: id,
        station_id: format!("station-{station}"),
        software_version: "0.1.0".into(),
        config_hash: "h".into(),
        operator: "bench".into(),
        started_utc: format!("2026-11-{:02}T09:00:00Z", 1 + day % 30),
        finished_utc: Some(format!("2026-11-{:02}T10:00:00Z", 1 + day % 30)),
        plan_name: "reference".into(),
        plan_hash: "p".into(),
        outcome: Outcome::Pass,
        run_dir: "/bench".into(),
        table_identity: "RTC-3".into(),
        boards,
        events: vec![],
    }
}

fn bench(name: &str, target: &Target) {
    let mut rng = Rng(42);
    let mut db = Db::open(target).expect("open");
    // 1. A 4-board run, full records (as `station run` writes it).
    let (mut times, mut rewrites) = (Vec::new(), 0);
    for i in 0..5 {
        let boards = (0..4)
            .map(|b| {
                board(
                    format!("FULL-{i}-{b}"),
                    b + 1,
                    0,
                    (0..16).map(|c| full_chip(&mut rng, c)).collect(),
                )
            })
            .collect();
        let r = run(format!("full/{i}"), 1, 0, boards);
        let t = Instant::now();
        let s = db.write_run(&r).expect("write");
        times.push(t.elapsed().as_secs_f64());
        rewrites += usize::from(s.replaced);
        assert_eq!(s.boards, 4);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{name}: write one 4-board run ({} parameter rows){}: median {:.3} s, worst {:.3} s",
        64 * 49 + 4,
        if rewrites > 0 {
            " (re-writes of stored runs: nothing new to insert)"
        } else {
            ""
        },
        times[2],
        times[4]
    );
    // 2. The fleet: 10,000 boards in 2,500 runs over 30 days and 3 stations
    // (kept when the database already holds it: STATION_BENCH_SQLITE).
    let t = Instant::now();
    let have = db.run_ids().expect("run ids").len();
    for i in (0..2500u32).filter(|_| have < 2505) {
        let drift = if i > 2200 { 60.0 } else { 0.0 };
        let boards = (0..4)
            .map(|b| {
                board(
                    format!("LOT{}-{:05}", i / 250, i * 4 + b as u32),
                    b + 1,
                    i / 84,
                    (0..16).map(|c| lean_chip(&mut rng, c, drift)).collect(),
                )
            })
            .collect();
        db.write_run(&run(format!("fleet/{i}"), (i % 3) as usize, i / 84, boards))
            .expect("write");
    }
    println!(
        "{name}: generated 10,000 boards (160,000 chips) in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    let (y, wall, cpu) = timed(|| db.yield_report(None, None).expect("yield"));
    println!(
        "{name}: yield over {} day x station rows: {wall:.3} s (CPU {cpu:.3} s)",
        y.rows.len()
    );
    let (s, wall, cpu) = timed(|| db.spc("accel.scale.x", Some(7), None, None).expect("spc"));
    println!(
        "{name}: spc accel.scale.x --chip 7 over {} boards: {wall:.3} s (CPU {cpu:.3} s; {} beyond control, {} runs)",
        s.n,
        s.beyond_control.len(),
        s.runs.len()
    );
    let (s, wall, cpu) = timed(|| db.spc("gyro.bias.z", None, None, None).expect("spc"));
    println!(
        "{name}: spc gyro.bias.z (all chips) over {} points: {wall:.3} s (CPU {cpu:.3} s)",
        s.n
    );
    let (s, wall, cpu) = timed(|| db.spc("verify.gyro_bias", None, None, None).expect("spc"));
    println!(
        "{name}: spc verify.gyro_bias over {} points, Cpk {:?}: {wall:.3} s (CPU {cpu:.3} s)",
        s.n, s.cpk
    );
}

fn main() {
    let dir = tempfile::tempdir().expect("tempdir");
    // A file of an earlier run of this bench skips the generation (to
    // profile the queries).
    let file = std::env::var("STATION_BENCH_SQLITE")
        .map_or_else(|_| dir.path().join("bench.db"), std::path::PathBuf::from);
    bench("sqlite", &Target::Sqlite(file));
    match std::env::var("STATION_BENCH_PG_URL") {
        Ok(url) => {
            let t = Target::parse(&url, std::env::var("STATION_DB_PASSWORD").ok()).expect("url");
            let mut db = Db::connect(&t).expect("connect");
            // STATION_BENCH_PG_KEEP: keep the fleet an earlier run generated.
            let keep = std::env::var("STATION_BENCH_PG_KEEP").is_ok();
            for table in [
                "verifications",
                "events",
                "files",
                "measurements",
                "parameters",
                "chips",
                "run_boards",
                "runs",
                "boards",
                "operators",
                "stations",
                "schema_meta",
            ]
            .iter()
            .filter(|_| !keep)
            {
                db.exec(&format!("DROP TABLE IF EXISTS {table}"), &[])
                    .expect("drop");
            }
            db.migrate().expect("migrate");
            bench("postgres", &t);
        }
        Err(_) => println!(
            "postgres: skipped (set STATION_BENCH_PG_URL to a scratch database; its tables are dropped)"
        ),
    }
}
