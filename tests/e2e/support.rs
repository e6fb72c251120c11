//! Running the station against the in-process simulated rig.

use anyhow::Result;
use procedures::signal::ChipTruth;
use reports::calfile::CalibrationFile;
use station::config::StationConfig;
use station::devices::rig::SimRig;
use station::devices::rig::SimSpec;
use station::session::events::RunResults;
use station::session::run::{self, Confirm, RunRequest};
use station::session::{engine::StopControl, events::UiEvent};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use tokio::sync::mpsc;

/// A finished (or failed) simulated run.
pub struct SimRun {
    pub result: Result<RunResults>,
    pub events: Vec<UiEvent>,
    pub truths: Vec<Vec<ChipTruth>>,
    pub serials: Vec<String>,
    pub out: tempfile::TempDir,
    pub table_safe: bool,
    /// The simulated table (its knobs, counters and clock).
    pub table: drivers::turntable::sim::SimHandle,
    /// Controller time when the run returned, s.
    pub ended_s: f64,
    /// The station's table client's link counters (RTC-3 rigs).
    pub table_link: Option<drivers::turntable::client::LinkStats>,
    /// The simulated chamber (a rig with `[chamber]` configured).
    pub chamber: Option<station::devices::chamber::SimChamberHandle>,
}

impl SimRun {
    pub fn results(&self) -> &RunResults {
        match &self.result {
            Ok(r) => r,
            Err(e) => panic!("run failed: {e:#}"),
        }
    }
    pub fn error_text(&self) -> String {
        match &self.result {
            Ok(_) => panic!("run passed but an error was expected"),
            Err(e) => format!("{e:#}"),
        }
    }
    pub fn warnings(&self) -> Vec<String> {
        self.events
            .iter()
            .filter_map(|e| match e {
                UiEvent::Warning(w) | UiEvent::Exec(procedures::exec::ExecEvent::Warning(w)) => {
                    Some(w.clone())
                }
                _ => None,
            })
            .collect()
    }
    pub fn repeated(&self) -> Vec<String> {
        self.events
            .iter()
            .filter_map(|e| match e {
                UiEvent::Exec(procedures::exec::ExecEvent::StepRepeated { reason, .. }) => {
                    Some(reason.clone())
                }
                _ => None,
            })
            .collect()
    }
    pub fn run_dir(&self) -> PathBuf {
        let runs = self.out.path().join("runs");
        std::fs::read_dir(&runs)
            .expect("runs dir")
            .next()
            .expect("one run")
            .expect("entry")
            .path()
    }
}

/// The paused-clock runtime the simulated rig runs on.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .expect("runtime")
}

pub fn base_config(quick: bool) -> StationConfig {
    let mut cfg = StationConfig::builtin();
    if quick {
        cfg.plan = procedures::plan::Plan::quick();
    }
    cfg
}

/// Run a calibration on the simulated rig. `during` may act on the rig while
/// the run goes on (fault knobs, operator abort) with the stop control.
pub fn run_sim(
    mut cfg: StationConfig,
    spec: SimSpec,
    during: impl FnOnce(&SimRig, StopControl) -> Option<tokio::task::JoinHandle<()>>,
) -> SimRun {
    let out = tempfile::tempdir().expect("tempdir");
    cfg.output.dir = out.path().to_path_buf();
    station::devices::rig::sim_config_spec(&mut cfg, &spec).expect("sim config");
    let rt = runtime();
    rt.block_on(async move {
        let rig = SimRig::new(&spec, &cfg).expect("rig");
        let truths: Vec<Vec<ChipTruth>> = rig.boards.iter().map(|b| b.truths().to_vec()).collect();
        let serials: Vec<String> = rig.board_serials.clone();
        let stop = StopControl::default();
        *stop.operator_hook.lock().unwrap() = Some(rig.operator());
        let helper = during(&rig, stop.clone());
        let table = rig.table.clone();
        let table_link = rig.table_link.clone();
        let acutrol = rig.acutrol.clone();
        let chamber = rig.chamber.clone();
        let (tx, mut rx) = mpsc::channel::<UiEvent>(4096);
        let events = Arc::new(Mutex::new(Vec::new()));
        let ev2 = events.clone();
        let collector = tokio::spawn(async move {
            while let Some(e) = rx.recv().await {
                ev2.lock().unwrap().push(e);
            }
        });
        let req = RunRequest {
            out_dir: cfg.output.dir.clone(),
            cfg,
            sim: Some(spec),
            resume: None,
        };
        let result = run::run(req, rig.into_devices(), tx, stop, Confirm::Auto).await;
        let ended_s = table.now_s();
        if let Some(h) = helper {
            h.abort();
        }
        let _ = collector.await;
        // At rest with the drives off (ARMED and MOVING clear; on an
        // ACUTROL every interlock open), on whichever make the rig runs.
        let table_safe = match &acutrol {
            Some(a) => a.safe(),
            None => table.status().axes.iter().all(|a| a.stat & 0b11 == 0),
        };
        let events = std::mem::take(&mut *events.lock().unwrap());
        SimRun {
            result,
            events,
            truths,
            serials,
            out,
            table_safe,
            table,
            ended_s,
            table_link,
            chamber,
        }
    })
}

pub fn spec(boards: usize, faults: &[&str]) -> SimSpec {
    SimSpec {
        seed: 7,
        boards,
        faults: faults.iter().map(|s| s.to_string()).collect(),
    }
}

pub fn load_latest(out: &Path, serial: &str) -> CalibrationFile {
    let p = out.join("calibrations").join(serial).join("latest.toml");
    reports::calfile::load(&p).unwrap_or_else(|e| panic!("loading {}: {e}", p.display()))
}

/// Largest |estimate - truth| / sigma over K and b of every calibrated chip.
pub fn worst_sigma(file: &CalibrationFile, truths: &[ChipTruth]) -> (f64, String) {
    let mut worst = (0.0, String::new());
    let mut check = |est: f64, truth: f64, s: f64, what: String| {
        let z = (est - truth).abs() / s.max(1e-12);
        if z > worst.0 {
            worst = (z, what);
        }
    };
    for (i, t) in truths.iter().enumerate() {
        let Some(c) = file.chip(i) else { continue };
        // The truth restated at the calibration's reference temperature.
        let at = |m: &procedures::signal::SensorModel, t_ref: Option<f64>| {
            m.at_reference(t_ref.unwrap_or(m.t_ref_c))
        };
        let t = &ChipTruth {
            accel: at(
                &t.accel,
                c.accel.as_ref().and_then(|a| a.reference_temperature_c),
            ),
            gyro: at(
                &t.gyro,
                c.gyro.as_ref().and_then(|g| g.reference_temperature_c),
            ),
            ..*t
        };
        if let Some(a) = &c.accel {
            for r in 0..3 {
                for cc in 0..3 {
                    check(
                        a.k[r][cc],
                        t.accel.k[(r, cc)],
                        a.k_sigma[r][cc],
                        format!("chip {i} accel K[{r}][{cc}]"),
                    );
                }
                check(
                    a.bias_mps2[r],
                    t.accel.b[r],
                    a.bias_sigma_mps2[r],
                    format!("chip {i} accel b[{r}]"),
                );
            }
        }
        if let Some(g) = &c.gyro {
            for r in 0..3 {
                for cc in 0..3 {
                    check(
                        g.k[r][cc],
                        t.gyro.k[(r, cc)],
                        g.k_sigma[r][cc],
                        format!("chip {i} gyro K[{r}][{cc}]"),
                    );
                }
                check(
                    g.bias_dps[r],
                    t.gyro.b[r],
                    g.bias_sigma_dps[r],
                    format!("chip {i} gyro b[{r}]"),
                );
            }
        }
    }
    worst
}

/// The `station` binary next to this test binary (cargo builds it for the
/// station package's own integration tests).
pub fn station_bin() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    let p = dir.join("station");
    assert!(
        p.is_file(),
        "{} not built: run `cargo build --release -p station` first",
        p.display()
    );
    p
}

/// Resume a run directory in-process on a fresh rig of the same spec (one-shot
/// faults removed, as `station resume` does).
pub fn resume_sim(run_dir: &Path, spec: &SimSpec) -> Result<RunResults> {
    let dir = station::session::rundir::RunDir::open(run_dir)?;
    let m = dir.read_manifest()?;
    let out = run_dir
        .parent()
        .and_then(Path::parent)
        .unwrap()
        .to_path_buf();
    let spec = spec.for_resume();
    let rt = runtime();
    rt.block_on(async move {
        let rig = SimRig::new(&spec, &m.config)?;
        let (tx, mut rx) = mpsc::channel::<UiEvent>(4096);
        let drain = tokio::spawn(async move { while rx.recv().await.is_some() {} });
        let req = RunRequest {
            cfg: m.config.clone(),
            out_dir: out,
            sim: Some(spec),
            resume: Some(dir),
        };
        let r = run::run(
            req,
            rig.into_devices(),
            tx,
            StopControl::default(),
            Confirm::Auto,
        )
        .await;
        let _ = drain.await;
        r
    })
}

/// A resume on a rig built from `spec` as given (no one-shot faults removed:
/// the caller says what the rig is like now). `clear_faults`: who clears
/// latched table faults (as `--clear-faults` does), or nobody. Returns the
/// outcome and every event.
pub fn resume_on(
    run_dir: &Path,
    spec: &SimSpec,
    clear_faults: Option<&str>,
) -> (Result<RunResults>, Vec<UiEvent>) {
    let dir = station::session::rundir::RunDir::open(run_dir).expect("run dir");
    let m = dir.read_manifest().expect("manifest");
    let out = run_dir
        .parent()
        .and_then(Path::parent)
        .unwrap()
        .to_path_buf();
    let spec = spec.clone();
    let who = clear_faults.map(str::to_string);
    let rt = runtime();
    rt.block_on(async move {
        let rig = SimRig::new(&spec, &m.config).expect("rig");
        let (tx, mut rx) = mpsc::channel::<UiEvent>(4096);
        let collect = tokio::spawn(async move {
            let mut v = Vec::new();
            while let Some(e) = rx.recv().await {
                v.push(e);
            }
            v
        });
        let stop = StopControl::default();
        if let Some(who) = who {
            *stop.fault_clear.lock().unwrap() = Some(Arc::new(move |_words: String| {
                let who = who.clone();
                Box::pin(async move { Some(who) })
            }));
        }
        let req = RunRequest {
            cfg: m.config.clone(),
            out_dir: out,
            sim: Some(spec),
            resume: Some(dir),
        };
        let r = run::run(req, rig.into_devices(), tx, stop, Confirm::Auto).await;
        let events = collect.await.unwrap();
        (r, events)
    })
}

/// The warnings among `events`.
pub fn warnings_of(events: &[UiEvent]) -> Vec<String> {
    events
        .iter()
        .filter_map(|e| match e {
            UiEvent::Warning(w) | UiEvent::Exec(procedures::exec::ExecEvent::Warning(w)) => {
                Some(w.clone())
            }
            _ => None,
        })
        .collect()
}

/// Controller time (s) of a mark of a step in a clean run of the same rig:
/// the simulation is deterministic, so faults can be aimed at a step.
pub fn clean_mark_s(
    cfg: &StationConfig,
    spec: &SimSpec,
    step_name_prefix: &str,
    label: procedures::timeline::MarkLabel,
) -> f64 {
    let run = run_sim(
        cfg.clone(),
        SimSpec {
            faults: vec![],
            ..spec.clone()
        },
        |_, _| None,
    );
    let dir = station::session::rundir::RunDir::open(&run.run_dir()).unwrap();
    let lines = dir.read_timeline().unwrap();
    let rec = lines
        .iter()
        .map(|l| &l.record)
        .find(|r| r.name.starts_with(step_name_prefix))
        .unwrap_or_else(|| panic!("no step named {step_name_prefix}*"));
    rec.mark(label).expect("mark").t_ms as f64 / 1000.0
}
