//! Thermal runs. First the whole station: `station run --sim --thermal
//! --quick` as a library session on the simulated rig and its in-process
//! small chamber (the chips following the chamber's board), on the paused
//! clock: the thermal models it writes recover the simulated chips'
//! temperature coefficients; a run stopped by a chamber alarm at its second
//! point leaves the chamber safe and resumes by soaking that point again,
//! to a verdict.
//!
//! Then the core's executor directly against the real drivers and the
//! simulators: the RTC-3 client and its simulated table, the P300 client
//! and its simulated chamber, and a simulated board whose chips take the
//! chamber's board temperature, read through the array client (the soak is
//! judged from those frames). A point is reached, soaked and calibrated; a
//! chamber alarm in a soak leaves the table stopped and disarmed and the
//! chamber safe.

use drivers::array::client::ArrayClient;
use drivers::array::sim::{SimBoard, SimBoardConfig};
use drivers::chamber::{P300Client, P300Config, P300Handle, P300Options, P300Sim, alarm_code};
use drivers::sim::SyncLine;
use drivers::turntable::client::{ClientOptions, Rtc3Client};
use drivers::turntable::controller::SimConfig;
use drivers::turntable::sim::SimTable;
use procedures::device::{
    ArrayConfig, ArraySource, Batch, ChipThermometer, DeviceError, Turntable,
};
use procedures::exec::{ExecError, ExecOptions, Executor, Quality, StepSink, ThermalRig};
use procedures::plan::thermal::{ChamberLimits, Soak, ThermalPlan, point_spans};
use procedures::plan::{Plan, PlanLimits, Step};
use procedures::timeline::StepRecord;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

use crate::support::{SimRun, base_config, load_latest, run_sim, spec};
use procedures::sensor::{Sensor, SensorModel};
use procedures::thermal::Param;
use station::session::rundir::RunDir;

/// The `--sim --thermal --quick` configuration and rig (the small chamber).
fn thermal_quick() -> (
    station::config::StationConfig,
    station::devices::rig::SimSpec,
) {
    let mut cfg = base_config(true);
    station::commands::run::thermal_config(&mut cfg, true, true);
    (cfg, spec(1, &["chamber=small"]))
}

/// A parameter of the truth at `t_c`, and its slope there per degC.
fn truth_at(m: &SensorModel, p: Param, t_c: f64) -> (f64, f64) {
    let v = |t: f64| p.get(&m.at_reference(t));
    (v(t_c), v(t_c + 0.5) - v(t_c - 0.5))
}

/// Over every chip's thermal model in the board's calibration file: the
/// largest |model - truth| / sigma of every parameter at the ends and the
/// reference of its valid range, and of the slopes (the temperature
/// coefficients) of the biases and scale factors the fit gave a slope;
/// and the share of the biases that got one.
fn worst_thermal_sigma(run: &SimRun) -> (f64, String, f64) {
    let file = load_latest(run.out.path(), &run.serials[0]);
    assert!(file.is_thermal(), "schema {}", file.schema_version);
    let mut worst = (0.0, String::new());
    let (mut biases, mut sloped) = (0usize, 0usize);
    for (i, th) in file.chip_thermals().iter().enumerate() {
        let th = th
            .as_ref()
            .unwrap_or_else(|| panic!("chip {i} has no thermal model"));
        let truth = &run.truths[0][i];
        for st in [&th.accel, &th.gyro] {
            let m = match st.sensor {
                Sensor::Accel => &truth.accel,
                Sensor::Gyro => &truth.gyro,
            };
            for p in &st.params {
                let mut check = |est: f64, truth: f64, sigma: f64, what: String| {
                    let z = (est - truth).abs() / sigma.max(1e-15);
                    if z > worst.0 {
                        worst = (
                            z,
                            format!(
                                "chip {i} {what}: {est:.4e} against truth {truth:.4e} (1-sigma {sigma:.2e})"
                            ),
                        );
                    }
                };
                let name = format!("{} {}", st.sensor, p.param.name());
                for t in [p.fit.valid_c.0, th.ref_c, p.fit.valid_c.1] {
                    let e = p.fit.eval(t);
                    check(
                        e.value,
                        truth_at(m, p.param, t).0,
                        e.sigma,
                        format!("{name} at {t:.1} degC"),
                    );
                }
                let bias = matches!(p.param, Param::B { .. });
                let tc = bias || matches!(p.param, Param::K { row, col } if row == col);
                biases += bias as usize;
                if tc && p.fit.order() >= 1 {
                    sloped += bias as usize;
                    check(
                        p.fit.slope(th.ref_c),
                        truth_at(m, p.param, th.ref_c).1,
                        p.fit.slope_sigma(th.ref_c),
                        format!("d({name})/dT"),
                    );
                }
            }
        }
    }
    (worst.0, worst.1, sloped as f64 / biases as f64)
}

#[test]
fn a_quick_thermal_run_recovers_the_chips_temperature_coefficients() {
    let (cfg, spec) = thermal_quick();
    let run = run_sim(cfg, spec, |_, _| None);
    let r = run.results();
    assert!(r.all_pass(), "{:?}", r.boards[0].failures);
    assert!(run.table_safe);
    assert!(
        run.chamber.as_ref().expect("a chamber").safe(),
        "chamber left controlling"
    );
    let (z, what, sloped) = worst_thermal_sigma(&run);
    assert!(z < 5.0, "{what} is {z:.2} sigma from truth");
    // The biases' temperature coefficients are found, not left at zero.
    assert!(
        sloped > 0.9,
        "only {:.0} % of the biases have a slope",
        sloped * 100.0
    );
    // Each point's own solve is kept, at the chips' measured temperature
    // (the small chamber's board runs 1.5 degC above the air).
    let dir = run.run_dir();
    for (k, sp) in [(1, 10.0), (2, 25.0), (3, 40.0)] {
        let f = reports::calfile::load(
            &dir.join(&run.serials[0])
                .join("points")
                .join(format!("{k}.toml")),
        )
        .unwrap();
        let t = f.chip(0).unwrap().temperature.unwrap().mean_c;
        assert!(
            (t - sp).abs() > 0.3 && (t - sp).abs() < 4.0,
            "point {k}: {t} degC"
        );
    }
    let report = std::fs::read_to_string(dir.join(&run.serials[0]).join("report.md")).unwrap();
    assert!(report.contains("## Thermal model"), "no thermal section");
    assert!(report.contains("chamber"), "no chamber trace");
}

#[test]
fn a_ramp_thermal_run_solves_each_repetition_at_its_measured_temperature() {
    use procedures::plan::thermal::Method;
    let (mut cfg, spec) = thermal_quick();
    let t = &mut cfg.plan.thermal;
    t.method = Method::Ramp;
    t.points_c = vec![15.0, 35.0];
    t.ramp_c_per_min = 1.0;
    t.approach_c_per_min = 3.0;
    t.subset_dwell_s = 10.0;
    t.lag_s = 120.0;
    let run = run_sim(cfg, spec, |_, _| None);
    let r = run.results();
    assert!(r.all_pass(), "{:?}", r.boards[0].failures);
    assert!(run.table_safe);
    assert!(
        run.chamber.as_ref().expect("a chamber").safe(),
        "chamber left controlling"
    );
    // Every repetition solved on its own at the chips' measured
    // temperature: none cooler than the one before (beyond the chips' own
    // settling right after the first end's soak, and the plateau after the
    // ramp's end, where the repetitions the nominal count adds sit).
    let points = run.run_dir().join(&run.serials[0]).join("points");
    let mut temps = Vec::new();
    for k in 1.. {
        let f = points.join(format!("{k}.toml"));
        if !f.exists() {
            break;
        }
        let cal = reports::calfile::load(&f).unwrap();
        temps.push(cal.chip(0).unwrap().temperature.unwrap().mean_c);
    }
    assert!(temps.len() >= 4, "{} repetitions solved", temps.len());
    assert!(
        temps.windows(2).all(|w| w[1] > w[0] - 0.1),
        "a repetition cooler than the one before: {temps:?}"
    );
    assert!(
        temps[temps.len() - 1] - temps[0] > 12.0,
        "the repetitions span only {temps:?}"
    );
    // The models against the simulated truth, as for the point method:
    // the repetitions, back to back, share the chips' bias drift, and the
    // fit's sigma says so (taken as independent, one chip's accelerometer
    // z bias was 6.8 sigma off at its range's top).
    let (z, what, sloped) = worst_thermal_sigma(&run);
    eprintln!("the worst of the thermal models: {what}, {z:.2} sigma");
    assert!(z < 5.0, "{what} is {z:.2} sigma from truth");
    assert!(
        sloped > 0.9,
        "only {:.0} % of the biases have a slope",
        sloped * 100.0
    );
}

#[test]
fn a_thermal_run_without_a_chamber_is_refused_before_anything_moves() {
    let mut cfg = base_config(true);
    cfg.thermal = true;
    let run = run_sim(cfg, spec(1, &[]), |_, _| None);
    let e = run.error_text();
    assert!(e.contains("a thermal plan needs a chamber"), "{e}");
    assert!(e.contains("no [chamber] section"), "{e}");
    assert!(e.contains("nothing moved"), "{e}");
    assert!(
        run.table.now_s() < 5.0,
        "the rig ran for {} s",
        run.table.now_s()
    );
    assert!(
        !run.out.path().join("runs").exists(),
        "a run directory was made"
    );
}

#[test]
fn a_chamber_alarm_at_the_second_point_is_resumed_by_soaking_that_point_again() {
    let (run, spec) = alarm_at_the_second_point();
    let e = run.error_text();
    assert!(e.contains("T2/3: ramp to 25 degC and soak"), "{e}");
    assert!(e.contains("alarm 6"), "{e}");
    assert!(e.contains("the chamber is in its safe state"), "{e}");
    assert!(run.table_safe);
    let ch = run.chamber.as_ref().unwrap();
    assert!(ch.safe(), "chamber left controlling");
    // The resume soaks point 2 again (its chamber step runs in session 2),
    // keeps point 1 and finishes to a verdict.
    let dir = run.run_dir();
    let results = crate::support::resume_sim(&dir, &spec).expect("resume");
    assert!(results.all_pass(), "{:?}", results.boards[0].failures);
    let lines = RunDir::open(&dir).unwrap().read_timeline().unwrap();
    let accepted = |name: &str, session: u32| {
        lines
            .iter()
            .any(|l| l.accepted && l.record.session == session && l.record.name.starts_with(name))
    };
    assert!(accepted("T1/3: ramp", 1) && !accepted("T1/3", 2));
    assert!(accepted("T2/3: ramp to 25 degC and soak", 2));
    assert!(accepted("T3/3: ramp", 2) && accepted("verify: ramp", 2));
    let file = load_latest(run.out.path(), &run.serials[0]);
    assert!(file.is_thermal());
}

/// The latest chip temperatures from the board's frames.
#[derive(Default)]
struct Frames(Mutex<Option<Vec<f64>>>);
impl ChipThermometer for Frames {
    fn chip_temps_c(&self) -> Option<Vec<f64>> {
        self.0.lock().unwrap().clone()
    }
}

struct Accept(Vec<StepRecord>);
#[async_trait::async_trait]
impl StepSink for Accept {
    async fn step_done(&mut self, r: &StepRecord) -> Result<Quality, ExecError> {
        self.0.push(r.clone());
        Ok(Quality::Accept)
    }
}

/// A small chamber with a light board (so that a soak takes minutes of
/// simulated time, not hours: the simulated chips cost their 1 kHz samples).
fn fast_chamber() -> P300Config {
    P300Config {
        physics: drivers::chamber::Physics::small(),
        ..P300Config::standard()
    }
}

struct Rig {
    table: Rtc3Client,
    chamber: P300Client,
    chamber_sim: P300Handle,
    frames: Arc<Frames>,
}

async fn rig(chamber_cfg: P300Config) -> Rig {
    let sync = SyncLine::new();
    let table_sim = SimTable::with_sync(SimConfig::rtc3(2), sync.clone());
    let (host, dev) = tokio::io::duplex(1 << 16);
    table_sim.spawn(dev);
    let table = Rtc3Client::new("sim:turntable".into(), host, ClientOptions::default());
    let sim = P300Sim::new(chamber_cfg);
    let chamber_sim = sim.handle();
    let (host, dev) = tokio::io::duplex(1 << 16);
    sim.spawn(dev);
    let chamber = P300Client::new("sim:chamber".into(), host, P300Options::default());
    let mut board_cfg = SimBoardConfig::new(5);
    board_cfg.external_temp = Some(chamber_sim.board_temperature());
    let board = SimBoard::new(board_cfg);
    let (host, dev) = tokio::io::duplex(1 << 20);
    let motion = table_sim.motion();
    tokio::spawn(async move {
        let _ = board.serve(dev, motion, sync).await;
    });
    let mut array = ArrayClient::new("sim:array1".into(), host);
    array.start().await.unwrap();
    let frames = Arc::new(Frames::default());
    let f2 = frames.clone();
    tokio::spawn(async move {
        let conf = ArrayConfig::DEFAULT;
        let mut b = Batch::default();
        loop {
            b.clear();
            if array.read(&mut b, Duration::from_secs(1)).await.is_err() {
                return;
            }
            if let Some(f) = b.frames.last() {
                let t: Vec<f64> = (0..f.n_chips as usize)
                    .map(|i| conf.to_physical(&f.chips[i]).temp_c)
                    .collect();
                *f2.0.lock().unwrap() = Some(t);
            }
        }
    });
    Rig {
        table,
        chamber,
        chamber_sim,
        frames,
    }
}

fn steps() -> Vec<Step> {
    ThermalPlan {
        points_c: vec![30.0, 40.0],
        ..ThermalPlan::quick()
    }
    .resolve(
        &Plan::quick(),
        &procedures::kinematics::TableGeometry::standard(2),
        &PlanLimits {
            table: None,
            gyro_fs_dps: 2000.0,
        },
        &ChamberLimits {
            min_c: -20.0,
            max_c: 70.0,
            max_ramp_c_per_min: 3.0,
            start_c: 23.0,
        },
        &Soak {
            band_c: 0.3,
            stable_s: 60.0,
            timeout_s: 1800.0,
        },
    )
    .unwrap()
}

#[tokio::test(start_paused = true)]
async fn a_point_is_ramped_to_soaked_on_the_frames_and_calibrated_with_the_real_drivers() {
    let mut r = rig(fast_chamber()).await;
    r.table.connect().await.unwrap();
    use procedures::device::Chamber;
    r.chamber.connect().await.unwrap();
    let steps = steps();
    let first = &point_spans(&steps)[0];
    let todo: Vec<usize> = (first.chamber_step..first.steps.end).collect();
    let (tx, _rx) = mpsc::channel(1 << 16);
    let mut sink = Accept(Vec::new());
    let (res, table_safe) = {
        let mut exec = Executor::new(
            &mut r.table,
            2,
            tx,
            CancellationToken::new(),
            ExecOptions::default(),
        )
        .with_chamber(ThermalRig {
            chamber: &mut r.chamber,
            thermometer: r.frames.clone(),
            safe_setpoint_c: None,
        });
        let res = exec.run_steps(&steps, &todo, 1, &mut sink).await;
        (res, exec.table_made_safe())
    };
    res.unwrap();
    assert_eq!(table_safe, Some(true));
    assert_eq!(sink.0.len(), todo.len());
    // The chips soaked at the point: the board within a few tenths of its
    // steady state (the air at 30 degC, the board 1.5 above it), and what
    // the frames said is what the chamber's board is.
    let board = r.chamber_sim.board_c();
    assert!((board - 31.5).abs() < 0.6, "board {board}");
    let chips = r.frames.chip_temps_c().unwrap();
    let mean = chips.iter().sum::<f64>() / chips.len() as f64;
    assert!((mean - board).abs() < 0.5, "chips {mean} board {board}");
    // A success leaves the chamber holding the point for the next part.
    assert!(!r.chamber_sim.safe());
    assert!(!r.table.state().await.unwrap().armed());
}

#[tokio::test(start_paused = true)]
async fn a_chamber_alarm_in_a_soak_leaves_the_table_disarmed_and_the_chamber_safe() {
    let mut cfg = fast_chamber();
    // Four minutes in: the chamber is ramping to the first point.
    cfg.faults.alarms = vec![(240_000, alarm_code::EQUIPMENT)];
    let mut r = rig(cfg).await;
    r.table.connect().await.unwrap();
    use procedures::device::Chamber;
    r.chamber.connect().await.unwrap();
    let steps = steps();
    let todo: Vec<usize> = (0..steps.len()).collect();
    let (tx, _rx) = mpsc::channel(1 << 16);
    let mut sink = Accept(Vec::new());
    let (res, table_safe, chamber_safe) = {
        let mut exec = Executor::new(
            &mut r.table,
            2,
            tx,
            CancellationToken::new(),
            ExecOptions::default(),
        )
        .with_chamber(ThermalRig {
            chamber: &mut r.chamber,
            thermometer: r.frames.clone(),
            safe_setpoint_c: Some(23.0),
        });
        let res = exec.run_steps(&steps, &todo, 1, &mut sink).await;
        (res, exec.table_made_safe(), exec.chamber_made_safe())
    };
    let e = res.unwrap_err();
    assert!(
        matches!(&e, ExecError::Device { source: DeviceError::ChamberAlarm { .. }, step } if step.starts_with("T1/2")),
        "{e}"
    );
    assert!(e.to_string().contains("alarm 6: equipment fault"), "{e}");
    assert_eq!((table_safe, chamber_safe), (Some(true), Some(true)));
    assert!(!r.table.state().await.unwrap().armed());
    // The safe set point cannot be held with the alarm active: standby.
    assert!(r.chamber_sim.safe());
    assert_eq!(r.chamber_sim.mode(), drivers::chamber::Mode::Standby);
    assert!(sink.0.is_empty(), "nothing recorded: the soak never ended");
}

/// The quick thermal run stopped by a chamber alarm once the chamber holds
/// its second point (25 degC), and its rig's spec.
fn alarm_at_the_second_point() -> (SimRun, station::devices::rig::SimSpec) {
    let (cfg, spec) = thermal_quick();
    let run = run_sim(cfg, spec.clone(), |rig, _| {
        let ch = rig.chamber.as_ref().and_then(|c| c.p300()).cloned();
        let ch = ch.expect("a P300");
        Some(tokio::spawn(async move {
            while ch.with(|c| c.setpoint_c()) < 24.95 {
                tokio::time::sleep(Duration::from_secs(5)).await;
            }
            tokio::time::sleep(Duration::from_secs(30)).await;
            ch.raise_alarm(alarm_code::EQUIPMENT);
        }))
    });
    (run, spec)
}

/// `station report <run-dir>` on the binary: its standard output.
fn station_report(dir: &std::path::Path) -> String {
    let out = std::process::Command::new(crate::support::station_bin())
        .arg("report")
        .arg(dir)
        .output()
        .expect("station report");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "station report failed: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

#[test]
fn a_finished_thermal_runs_report_is_redrawn_identically_with_its_thermal_section() {
    let (cfg, spec) = thermal_quick();
    let run = run_sim(cfg, spec, |_, _| None);
    assert!(
        run.results().all_pass(),
        "{:?}",
        run.results().boards[0].failures
    );
    let board = run.run_dir().join(&run.serials[0]);
    let md = std::fs::read_to_string(board.join("report.md")).unwrap();
    let html = std::fs::read_to_string(board.join("report.html")).unwrap();
    // Every point solved, the models and the chamber's trace shown.
    for row in ["| 1 | 10.0 |", "| 2 | 25.0 |", "| 3 | 40.0 |"] {
        let line = md
            .lines()
            .find(|l| l.starts_with(row))
            .unwrap_or_else(|| panic!("no row {row}: {md}"));
        assert!(line.ends_with("| solved |"), "{line}");
    }
    assert!(md.contains("### Chip 15: reference"), "{md}");
    assert!(md.contains("Temperatures over the run: chamber"), "{md}");
    assert!(html.contains("chamber and chip temperatures over the run"));
    assert!(html.contains("chip 0 gyro bias against temperature"));
    std::fs::remove_file(board.join("report.md")).unwrap();
    std::fs::remove_file(board.join("report.html")).unwrap();
    let stdout = station_report(&run.run_dir());
    assert!(stdout.contains("rebuilt"), "{stdout}");
    assert_eq!(
        std::fs::read_to_string(board.join("report.md")).unwrap(),
        md
    );
    assert_eq!(
        std::fs::read_to_string(board.join("report.html")).unwrap(),
        html
    );
}

#[test]
fn an_interrupted_thermal_runs_report_is_a_thermal_report_naming_the_missing_points() {
    let (run, _) = alarm_at_the_second_point();
    assert!(run.error_text().contains("alarm 6"), "{}", run.error_text());
    let dir = run.run_dir();
    let board = dir.join(&run.serials[0]);
    let stdout = station_report(&dir);
    assert!(stdout.contains("FAIL"), "{stdout}");
    assert!(
        stdout.contains(
            "thermal: 1 of 3 temperature points solved, 0 of 16 chips with a thermal model"
        ),
        "{stdout}"
    );
    let too_few = "Too few points for a thermal model: 1 of 3 temperature points solved, missing point 2 (25 degC), point 3 (40 degC)";
    assert!(stdout.contains(too_few), "{stdout}");
    let report = std::fs::read_to_string(board.join("report.md")).unwrap();
    let at = report.find("## Thermal model").expect("a thermal section");
    let md = &report[at..];
    assert!(md.contains(too_few), "{md}");
    // Point 1 solved at the chips' measured temperature (the small
    // chamber's board runs 1.5 degC above the air), the others missing.
    let row = |k: &str| {
        md.lines()
            .find(|l| l.starts_with(&format!("| {k} |")))
            .unwrap_or_else(|| panic!("no point {k}: {md}"))
    };
    let p1: Vec<&str> = row("1").split('|').map(str::trim).collect();
    let t: f64 = p1[3].parse().unwrap();
    assert!(t > 10.3 && t < 14.0 && p1[4] == "solved", "{p1:?}");
    assert!(
        row("2").contains("missing: incomplete (0 of"),
        "{}",
        row("2")
    );
    assert!(
        row("3").contains("missing: incomplete (0 of"),
        "{}",
        row("3")
    );
    // Each chip says why it has no model; the drive was never reached.
    assert!(
        report.contains("calibrated at 1 of 3 temperature points"),
        "{report}"
    );
    assert!(
        report.contains("the verification drive is incomplete"),
        "{report}"
    );
    // Nothing but the reports written: no calibration file, no point file.
    assert!(!run.out.path().join("calibrations").exists());
    assert!(!board.join("points").exists());
    assert!(!board.join(station::session::finish::SOLVED_FILE).exists());
}
