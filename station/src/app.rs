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
        Command::Plan(args) => match args.command {
            crate::cli::PlanCommand::Design(a) => {
                crate::plan_design::run_design(&a).map(|text| print!("{text}"))
            }
        },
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
        ExportFormat::I2nav => reports::export::i2nav_export(&file)?,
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
    if let Some(p) = &args.plan {
        cfg.plan = crate::config::load_plan_file(p)?;
        cfg.plan_file = None;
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
    drive(req, args.headless, args.speed, args.yes, false)
}

/// The ports `new` changes from `run` (`turntable.port`, `board[i].port`);
/// `Err` names the first other field that differs, with both values.
pub fn new_ports_only(
    run: &crate::config::StationConfig,
    new: &crate::config::StationConfig,
) -> std::result::Result<Vec<String>, String> {
    if run.boards.len() != new.boards.len() {
        return Err(format!(
            "the number of boards ({} in the run, {} in the file)",
            run.boards.len(),
            new.boards.len()
        ));
    }
    let mut changed = Vec::new();
    let mut same = new.clone();
    // Where the output goes follows from the run directory itself (`--out`
    // when the run started): not a difference.
    same.output.dir = run.output.dir.clone();
    if same.turntable.port != run.turntable.port {
        changed.push(format!(
            "turntable.port {} -> {}",
            run.turntable.port, same.turntable.port
        ));
        same.turntable.port = run.turntable.port.clone();
    }
    for (i, (a, b)) in run.boards.iter().zip(same.boards.iter_mut()).enumerate() {
        if a.port != b.port {
            changed.push(format!("board[{i}].port {} -> {}", a.port, b.port));
            b.port = a.port.clone();
        }
    }
    if same == *run {
        return Ok(changed);
    }
    let (a, b) = (
        toml::Value::try_from(run).map_err(|e| e.to_string())?,
        toml::Value::try_from(&same).map_err(|e| e.to_string())?,
    );
    Err(first_difference(&a, &b, "").unwrap_or_else(|| "a value".into()))
}

/// The dotted path of the first value that differs, with both values.
fn first_difference(a: &toml::Value, b: &toml::Value, at: &str) -> Option<String> {
    use toml::Value;
    let join = |k: &str| {
        if at.is_empty() {
            k.to_string()
        } else {
            format!("{at}.{k}")
        }
    };
    match (a, b) {
        (Value::Table(x), Value::Table(y)) => {
            for k in x.keys().chain(y.keys()) {
                match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) => {
                        if let Some(d) = first_difference(p, q, &join(k)) {
                            return Some(d);
                        }
                    }
                    (p, q) => {
                        let show =
                            |v: Option<&Value>| v.map_or("(unset)".into(), |v| v.to_string());
                        return Some(format!("{} (run: {}, file: {})", join(k), show(p), show(q)));
                    }
                }
            }
            None
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (p, q))| first_difference(p, q, &format!("{at}[{i}]"))),
        _ if a == b => None,
        _ => Some(format!("{at} (run: {a}, file: {b})")),
    }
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
        let mut m = m;
        if let Some(file) = &args.config {
            if m.sim.is_some() {
                bail!(
                    "{} is a run on the simulated rig: its ports are the simulator's, --config cannot change them",
                    dir.path.display()
                );
            }
            let new = crate::config::StationConfig::load(file)?;
            let changed = new_ports_only(&m.config, &new).map_err(|e| {
                anyhow::anyhow!(
                    "'{}' differs from the configuration of run {} in {e}; a resume takes new ports only (turntable.port, [[board]] port): fix the file, or start a new run",
                    file.display(),
                    dir.path.display()
                )
            })?;
            if !changed.is_empty() {
                m.config.turntable.port = new.turntable.port.clone();
                for (i, port) in new.boards.iter().enumerate() {
                    m.config.boards[i].port = port.port.clone();
                    if let Some(b) = m.boards.get_mut(i) {
                        b.port = port.port.clone();
                    }
                }
                dir.write_manifest(&m)?;
                eprintln!(
                    "station: resuming on new ports ({}), recorded in {}",
                    changed.join(", "),
                    dir.manifest_path().display()
                );
            }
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
        Ok(req) => drive(req, args.headless, args.speed, args.yes, args.clear_faults),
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

/// Who the run record names for an operator's decision.
pub fn operator_name(cfg: &crate::config::StationConfig) -> String {
    if cfg.operator.is_empty() {
        "the operator".into()
    } else {
        format!("operator {}", cfg.operator)
    }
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
fn drive(
    req: RunRequest,
    headless: bool,
    speed: Option<f64>,
    yes: bool,
    clear_faults: bool,
) -> i32 {
    let caught_up = crate::db::catch_up(&req.out_dir, &req.cfg);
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
        if clear_faults {
            let who = format!("{} (--clear-faults)", operator_name(&req.cfg));
            *stop.fault_clear.lock().expect("fault clear") =
                Some(std::sync::Arc::new(move |_words: String| {
                    let who = who.clone();
                    Box::pin(async move { Some(who) })
                }));
        }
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
        if let Some(note) = caught_up {
            let _ = ui_tx
                .send(note.map_or_else(UiEvent::Warning, UiEvent::Log))
                .await;
        }
        if headless {
            run_headless(req, devices, ui_tx, ui_rx, stop).await
        } else {
            crate::tui_drive::run_with_tui(req, devices, ui_tx, ui_rx, stop, yes).await
        }
    })
}
