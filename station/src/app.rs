//! Command dispatch: runtimes, the UI consumer, signals and exit codes.

use crate::cli::{Cli, Command, ExportFormat, RunArgs};
use crate::config::{DEFAULT_TOML, StationConfig};
use crate::engine::{StopControl, UiEvent};
use crate::run::{self, Confirm, RunRequest};
use crate::rundir::{RunDir, SimSpec};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::sync::mpsc;

/// Exit codes of `station run`.
pub const EXIT_PASS: i32 = 0;
pub const EXIT_FAIL: i32 = 1;
pub const EXIT_ERROR: i32 = 2;

/// Print an error with its cause chain and the hint, the way people read it.
pub fn print_error(e: &anyhow::Error) {
    eprintln!("error: {e}");
    for cause in e.chain().skip(1) {
        eprintln!("  caused by: {cause}");
    }
}

pub fn main(cli: Cli) -> i32 {
    let r = match cli.command {
        Command::Run(args) => return cmd_run(args),
        Command::Resume(args) => return cmd_resume(args),
        Command::Sim(args) => crate::rig::serve_cli(&args),
        Command::Solve(args) => crate::offline::cmd_solve(&args),
        Command::Verify(args) => return crate::offline::cmd_verify(&args),
        Command::Report(args) => crate::finish::cmd_report(&args.run_dir),
        Command::Init(args) => cmd_init(&args.path, args.force),
        Command::Export(args) => cmd_export(args.format, &args.calibration, args.output.as_deref()),
        Command::Db(args) => crate::db::cmd_db(args),
    };
    match r {
        Ok(()) => 0,
        Err(e) => {
            print_error(&e);
            EXIT_ERROR
        }
    }
}

fn cmd_init(path: &Path, force: bool) -> Result<()> {
    if path.exists() && !force {
        bail!(
            "'{}' exists; not overwriting it (use --force to replace it)",
            path.display()
        );
    }
    crate::rundir::write_atomic(path, DEFAULT_TOML.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}

fn cmd_export(format: ExportFormat, cal: &Path, out: Option<&Path>) -> Result<()> {
    let file = reports::calfile::load(cal)?;
    let text = match format {
        ExportFormat::I2nav => {
            let mut s = String::new();
            for (sensor, name) in [
                (procedures::solve::Sensor::Gyro, "gyro"),
                (procedures::solve::Sensor::Accel, "accel"),
            ] {
                s.push_str(&format!("# {name}\n"));
                s.push_str(&reports::export::i2nav_text(&file, sensor)?);
            }
            s
        }
        ExportFormat::CHeader => reports::export::c_header(&file)?,
    };
    match out {
        Some(p) => {
            crate::rundir::write_atomic(p, text.as_bytes())?;
            eprintln!("wrote {}", p.display());
        }
        None => print!("{text}"),
    }
    Ok(())
}

/// The configuration a run uses.
pub fn run_config(args: &RunArgs) -> Result<StationConfig> {
    let mut cfg = match &args.config {
        Some(p) => StationConfig::load(p)?,
        None if args.sim => StationConfig::builtin(),
        None => {
            let p = PathBuf::from("station.toml");
            if !p.exists() {
                bail!(
                    "no station.toml here: write one with `station init`, pass --config <file>, or try the simulated rig with `station run --sim`"
                );
            }
            StationConfig::load(&p)?
        }
    };
    if let Some(op) = &args.operator {
        cfg.operator = op.clone();
    }
    if let Some(out) = &args.out {
        cfg.output.dir = out.clone();
    }
    if args.quick {
        cfg.plan = procedures::plan::Plan::quick();
    }
    if args.sim {
        crate::rig::sim_config(&mut cfg, &args.rig)?;
    } else if !args.rig.faults.is_empty() || args.rig.boards != 1 || args.rig.seed != 1 {
        bail!(
            "--fault, --boards and --seed describe the simulated rig: add --sim (real boards come from station.toml's [[board]] entries)"
        );
    }
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("configuration: {e}"))?;
    Ok(cfg)
}

/// Build the runtime a run needs: the simulated rig on tokio's paused clock
/// (so the 24-minute plan takes seconds), real devices on the real clock.
fn runtime(sim: bool) -> Result<tokio::runtime::Runtime> {
    let rt = if sim {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .start_paused(true)
            .build()
    } else {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(3)
            .enable_all()
            .build()
    };
    rt.context("cannot start the async runtime")
}

/// Keep simulated time at `speed` x real time: every 20 ms of simulated time
/// the pacer sleeps the matching real time (blocking this runtime's thread,
/// which is the point: nothing else may run ahead).
fn spawn_pacer(speed: f64) {
    tokio::spawn(async move {
        let step = Duration::from_millis(20);
        let start_real = std::time::Instant::now();
        let start_sim = tokio::time::Instant::now();
        loop {
            tokio::time::sleep(step).await;
            let sim = (tokio::time::Instant::now() - start_sim).as_secs_f64();
            let real = start_real.elapsed().as_secs_f64();
            let ahead = sim / speed - real;
            if ahead > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(ahead));
            }
        }
    });
}

/// Ctrl-C and SIGTERM are an operator abort.
fn spawn_signals(stop: StopControl) {
    tokio::spawn(async move {
        let mut term =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = async { match term.as_mut() { Some(t) => { t.recv().await; } None => std::future::pending::<()>().await } } => {}
        }
        stop.abort();
    });
}

fn cmd_run(args: RunArgs) -> i32 {
    let cfg = match run_config(&args) {
        Ok(c) => c,
        Err(e) => {
            report_error(args.headless, &e);
            return EXIT_ERROR;
        }
    };
    let sim = args.sim.then(|| SimSpec {
        seed: args.rig.seed,
        boards: args.rig.boards,
        faults: args.rig.faults.clone(),
    });
    let req = RunRequest {
        out_dir: cfg.output.dir.clone(),
        cfg,
        sim,
        resume: None,
    };
    drive(req, args.headless, args.speed, args.yes)
}

fn cmd_resume(args: crate::cli::ResumeArgs) -> i32 {
    let r = (|| -> Result<RunRequest> {
        let dir = RunDir::open(&args.run_dir)?;
        let m = dir.read_manifest()?;
        if m.verify_only {
            bail!(
                "{} is a verification-only run (`station verify`); it cannot be resumed into a calibration: run `station verify <calibration>` again",
                dir.path.display()
            );
        }
        if m.finished {
            bail!(
                "run {} is already finished; rebuild its reports with `station report {}`",
                dir.path.display(),
                dir.path.display()
            );
        }
        // The output directory is the one holding runs/<this run>.
        let out = dir
            .path
            .parent()
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("station-out"));
        Ok(RunRequest {
            cfg: m.config.clone(),
            out_dir: out,
            sim: m.sim.as_ref().map(SimSpec::for_resume),
            resume: Some(dir),
        })
    })();
    match r {
        Ok(req) => drive(req, args.headless, args.speed, args.yes),
        Err(e) => {
            report_error(args.headless, &e);
            EXIT_ERROR
        }
    }
}

fn report_error(headless: bool, e: &anyhow::Error) {
    if headless {
        println!("{}", crate::headless::error_json(e));
    }
    print_error(e);
}

/// Run or resume printing JSON lines; returns the exit code.
pub async fn run_headless(
    req: RunRequest,
    devices: crate::engine::Devices,
    ui_tx: mpsc::Sender<UiEvent>,
    ui_rx: mpsc::Receiver<UiEvent>,
    stop: StopControl,
) -> i32 {
    let printer = tokio::spawn(crate::headless::print_events(ui_rx));
    let r = run::run(req, devices, ui_tx.clone(), stop, Confirm::Auto).await;
    let code = match &r {
        Ok(res) => {
            let _ = ui_tx.send(UiEvent::Results(Box::new(res.clone()))).await;
            if res.all_pass() { EXIT_PASS } else { EXIT_FAIL }
        }
        Err(_) => EXIT_ERROR,
    };
    drop(ui_tx);
    let _ = printer.await;
    if let Err(e) = r {
        report_error(true, &e);
    }
    code
}

/// Run or resume with the chosen UI; returns the exit code.
fn drive(req: RunRequest, headless: bool, speed: Option<f64>, yes: bool) -> i32 {
    crate::db::catch_up(&req.out_dir, &req.cfg);
    let rt = match runtime(req.sim.is_some()) {
        Ok(rt) => rt,
        Err(e) => {
            report_error(headless, &e);
            return EXIT_ERROR;
        }
    };
    rt.block_on(async move {
        if let Some(s) = speed.filter(|s| *s > 0.0 && req.sim.is_some()) {
            spawn_pacer(s);
        }
        let stop = StopControl::default();
        spawn_signals(stop.clone());
        let devices = match &req.sim {
            Some(spec) => crate::rig::build(spec, &req.cfg).map(|(d, op)| {
                *stop.operator_hook.lock().expect("operator hook") = Some(op);
                d
            }),
            None => crate::rig::open_real(&req.cfg),
        };
        let devices = match devices {
            Ok(d) => d,
            Err(e) => {
                report_error(headless, &e);
                return EXIT_ERROR;
            }
        };
        let (ui_tx, ui_rx) = mpsc::channel::<UiEvent>(1024);
        if headless {
            run_headless(req, devices, ui_tx, ui_rx, stop).await
        } else {
            crate::tui_drive::run_with_tui(req, devices, ui_tx, ui_rx, stop, yes).await
        }
    })
}
