//! Wiring of the terminal UI to the run engine: engine events become UI
//! actions, UI commands (confirm, abort, quit) reach the engine at once.
//!
//! Must not: decide anything about the run: the
//! session's [`crate::session::run::run`] does, the screen follows its events.

use crate::devices::Devices;
use crate::outputs::tui::app::{Action, App, Command};
use crate::outputs::tui::model::{
    BoardHealth, BoardResultView, ChipHealth, ChipResultView, FailureView, ResultsView, SetupView,
    SoakCriterion,
};
use crate::session::engine::StopControl;
use crate::session::events::{RunResults, SetupInfo, UiEvent};
use crate::session::run::{Confirm, Job, RunRequest};
use procedures::exec::ExecEvent;
use std::io::IsTerminal;
use tokio::sync::{mpsc, oneshot};

/// The set-up screen's content.
pub fn setup_view(s: &SetupInfo, req: &RunRequest) -> SetupView {
    let cfg = &req.cfg;
    let site = &cfg.site;
    let mut plan = Vec::new();
    for (prefix, label) in [
        ("accel", "six-position"),
        ("rate", "rate"),
        ("verify", "verification"),
    ] {
        let steps: Vec<_> = s
            .steps
            .iter()
            .filter(|(n, _)| n.starts_with(prefix))
            .collect();
        if !steps.is_empty() {
            let total: f64 = steps.iter().map(|(_, d)| d).sum();
            plan.push(format!(
                "{label}: {} steps, {:.1} min",
                steps.len(),
                total / 60.0
            ));
        }
    }
    let r = &cfg.plan.rate;
    // A verification has no rate steps: its set-up names none.
    let rates = s.steps.iter().any(|(n, _)| n.starts_with("rate"));
    plan.extend(rates.then(|| {
        format!(
            "rotations {:?} deg about {} at {} deg/s, {} deg/s^2",
            r.angles_deg,
            r.axes
                .iter()
                .map(|a| a.to_string())
                .collect::<Vec<_>>()
                .join(" "),
            r.rate_dps,
            r.acc_dps2
        )
    }));
    if !s.predicted.is_empty() {
        let groups: Vec<String> = s
            .predicted
            .iter()
            .filter(|(g, ..)| ["accel-K", "accel-b", "gyro-K", "gyro-b"].contains(&g.as_str()))
            .map(|(g, v, u)| format!("{g} {} {u}", procedures::design::fmt_value(*v)))
            .collect();
        plan.push(format!("predicted 1-sigma: {}", groups.join(", ")));
    }
    SetupView {
        operator: if cfg.operator.is_empty() {
            "(not set: --operator)".into()
        } else {
            cfg.operator.clone()
        },
        station_id: cfg.station_id.clone(),
        boards: s
            .boards
            .iter()
            .map(|(port, id)| {
                (
                    port.clone(),
                    id.serial.clone(),
                    format!("{} / fw {}", id.model, id.firmware),
                    id.chips,
                )
            })
            .collect(),
        site: format!(
            "{:.4} deg N, {:.0} m, g = {:.6} m/s^2",
            site.latitude_deg,
            site.height_m,
            site.gravity_mps2()
        ),
        table: format!("{} ({} axes)", s.table_identity, cfg.turntable.axes.len()),
        table_axes: cfg.turntable.axes.len(),
        plan_summary: plan,
        total_duration_s: s.steps.iter().map(|(_, d)| d).sum(),
        out_dir: s.run_dir.clone(),
        warnings: s.warnings.clone(),
    }
}

/// A thermal run's soak criterion, as `[chamber.soak]` gives the plan it.
pub fn soak_criterion(req: &RunRequest) -> Option<SoakCriterion> {
    let c = req.cfg.chamber.as_ref().filter(|_| req.cfg.thermal)?;
    Some(SoakCriterion {
        band_c: c.soak.band_c,
        stable_s: c.soak.stable_s,
    })
}

pub fn results_view(r: &RunResults) -> ResultsView {
    ResultsView {
        boards: r
            .boards
            .iter()
            .map(|b| BoardResultView {
                serial: b.serial.clone(),
                pass: b.pass,
                failures: b.failures.clone(),
                files: b
                    .calibration_file
                    .iter()
                    .cloned()
                    .chain(b.report_files.iter().cloned())
                    .collect(),
                chips: b
                    .chips
                    .iter()
                    .map(|c| ChipResultView {
                        index: c.index,
                        pass: c.pass,
                        reason: c.reason.clone(),
                        accel_scale_ppm: c.accel_scale_ppm,
                        accel_misalign_mrad: c.accel_misalign_mrad,
                        gyro_scale_ppm: c.gyro_scale_ppm,
                        gyro_misalign_mrad: c.gyro_misalign_mrad,
                        accel_resid_mg: c.accel_resid_mg,
                        gyro_resid_dps: c.gyro_resid_dps,
                    })
                    .collect(),
            })
            .collect(),
        report_paths: vec![r.run_dir.clone()],
    }
}

fn to_action(ev: UiEvent, rate_hz: f64) -> Option<Action> {
    Some(match ev {
        UiEvent::Exec(e) => Action::Exec(e),
        UiEvent::Warning(w) => Action::Exec(ExecEvent::Warning(w)),
        UiEvent::Log(l) => Action::Exec(ExecEvent::Log(l)),
        UiEvent::Solved(b) => Action::Exec(ExecEvent::Log(crate::session::events::solved_line(&b))),
        UiEvent::Health(hs) => {
            // The UI takes one board per action; send the first, the others
            // follow through `health_actions`.
            let h = hs.into_iter().next()?;
            Action::Health(health_view(&h, rate_hz))
        }
        UiEvent::Results(r) => Action::Results(results_view(&r)),
        UiEvent::OperatorPrompt(p) => Action::OperatorPrompt(p),
        UiEvent::FaultClearPrompt(p) => Action::FaultPrompt(p),
        UiEvent::Started => Action::Started,
        UiEvent::Setup(_) => return None,
    })
}

fn health_view(h: &crate::session::events::BoardHealth, rate_hz: f64) -> BoardHealth {
    BoardHealth {
        board: h.board,
        serial: h.serial.clone(),
        chips: h
            .chips
            .iter()
            .map(|(valid, invalid, sat, temp)| {
                let total = (valid + invalid).max(1) as f64;
                ChipHealth {
                    frame_rate_hz: rate_hz * *valid as f64 / total,
                    lost: *invalid + h.counters.lost_frames,
                    saturated: *sat,
                    temp_c: *temp,
                    ok: *valid > 0 && (*invalid as f64) < 0.01 * total && *sat == 0,
                }
            })
            .collect(),
        counters: h.counters,
    }
}

/// Run the job (a calibration or a verification) with the terminal UI:
/// the same screens for both. Without a terminal, runs headless instead.
pub async fn run_with_tui(
    req: RunRequest,
    devices: Devices,
    ui_tx: mpsc::Sender<UiEvent>,
    mut ui_rx: mpsc::Receiver<UiEvent>,
    stop: StopControl,
    yes: bool,
    job: Job,
) -> i32 {
    if !std::io::stdout().is_terminal() || !std::io::stdin().is_terminal() {
        eprintln!("station: no terminal: running headless (JSON lines on standard output)");
        return crate::outputs::headless::run_headless(req, devices, ui_tx, ui_rx, stop, job).await;
    }
    let rate_hz = req.cfg.array.rate_hz as f64;
    let op_tx = install_operator_prompt(&stop, &ui_tx);
    let who = format!(
        "{} at the terminal UI",
        crate::session::run::operator_name(&req.cfg)
    );
    let fault_tx = install_fault_prompt(&stop, &ui_tx, who);
    let (confirm_tx, confirm_rx) = oneshot::channel();
    let confirm = if yes {
        Confirm::Auto
    } else {
        Confirm::Ask(confirm_rx)
    };
    let setup_req = RunRequest {
        cfg: req.cfg.clone(),
        out_dir: req.out_dir.clone(),
        sim: None,
        resume: None,
    };
    let engine_ui = ui_tx.clone();
    let engine_stop = stop.clone();
    let mut engine =
        tokio::spawn(async move { job.run(req, devices, engine_ui, engine_stop, confirm).await });
    drop(ui_tx);
    // Connect and check before showing anything: errors here print plainly.
    let (setup, early) = match wait_for_setup(&mut ui_rx, &mut engine).await {
        Ok(s) => s,
        Err(code) => return code,
    };
    let mut app = App::new(setup_view(&setup, &setup_req));
    app.soak = soak_criterion(&setup_req);
    if yes {
        // No confirmation to wait for: the engine goes on at once, so the
        // first frame already is the run screen, never "nothing moves".
        app.update(Action::Started);
    }
    let (act_tx, act_rx) = mpsc::channel::<Action>(1024);
    for ev in early {
        if let Some(a) = to_action(ev, rate_hz) {
            let _ = act_tx.send(a).await;
        }
    }
    let outcome = tokio::spawn(forward_engine(
        ui_rx,
        engine,
        act_tx,
        rate_hz,
        setup.run_dir.clone(),
    ));
    // UI commands reach the engine at once.
    let (cmd_tx, cmd_rx) = mpsc::channel::<Command>(16);
    let prompts = Prompts {
        confirm: Some(confirm_tx),
        operator: op_tx,
        fault: fault_tx,
    };
    let commands = tokio::spawn(forward_commands(cmd_rx, prompts, stop.clone()));
    let ui_result = show(&mut app, act_rx, cmd_tx).await;
    let _ = commands.await;
    let result = outcome
        .await
        .unwrap_or_else(|e| Err(anyhow::anyhow!("{e}")));
    if let Err(e) = ui_result {
        eprintln!("error: terminal UI: {e}");
    }
    print_outcome(result)
}

/// Operator steps (remounts): the prompt shows on screen, Enter (sent on
/// the returned channel) confirms. A hook already installed is kept.
fn install_operator_prompt(stop: &StopControl, ui_tx: &mpsc::Sender<UiEvent>) -> mpsc::Sender<()> {
    let (op_tx, op_rx) = mpsc::channel::<()>(1);
    let mut hook = stop.operator_hook.lock().expect("operator hook");
    if hook.is_none() {
        let prompt_ui = ui_tx.clone();
        let op_rx = std::sync::Arc::new(tokio::sync::Mutex::new(op_rx));
        *hook = Some(std::sync::Arc::new(
            move |instruction: String, _fixture: [f64; 3]| {
                let ui = prompt_ui.clone();
                let rx = op_rx.clone();
                Box::pin(async move {
                    let _ = ui.send(UiEvent::OperatorPrompt(instruction)).await;
                    rx.lock()
                        .await
                        .recv()
                        .await
                        .ok_or_else(|| "the operator left before confirming".to_string())
                })
            },
        ));
    }
    op_tx
}

/// Latched table faults before a resume: the prompt shows, y/n (sent on the
/// returned channel) answers; `who` is recorded as the one who cleared them.
fn install_fault_prompt(
    stop: &StopControl,
    ui_tx: &mpsc::Sender<UiEvent>,
    who: String,
) -> mpsc::Sender<bool> {
    let (fault_tx, fault_rx) = mpsc::channel::<bool>(1);
    let mut hook = stop.fault_clear.lock().expect("fault clear");
    if hook.is_none() {
        let prompt_ui = ui_tx.clone();
        let fault_rx = std::sync::Arc::new(tokio::sync::Mutex::new(fault_rx));
        *hook = Some(std::sync::Arc::new(move |words: String| {
            let (ui, rx, who) = (prompt_ui.clone(), fault_rx.clone(), who.clone());
            Box::pin(async move {
                let _ = ui.send(UiEvent::FaultClearPrompt(words)).await;
                match rx.lock().await.recv().await {
                    Some(true) => Some(who),
                    _ => None,
                }
            })
        }));
    }
    fault_tx
}

type Engine = tokio::task::JoinHandle<anyhow::Result<RunResults>>;

/// The set-up info and the events before it; or, when the engine ends
/// first (connecting or checking failed), its exit code, the error printed.
async fn wait_for_setup(
    ui_rx: &mut mpsc::Receiver<UiEvent>,
    engine: &mut Engine,
) -> Result<(SetupInfo, Vec<UiEvent>), i32> {
    use crate::exit::{EXIT_ERROR, EXIT_FAIL, EXIT_PASS};
    let mut early = Vec::new();
    loop {
        tokio::select! {
            ev = ui_rx.recv() => match ev {
                Some(UiEvent::Setup(s)) => return Ok((s, early)),
                Some(other) => early.push(other),
                None => {}
            },
            r = &mut *engine => {
                return Err(match r {
                    Ok(Ok(res)) => if res.all_pass() { EXIT_PASS } else { EXIT_FAIL },
                    Ok(Err(e)) => { crate::exit::print_error(&e); EXIT_ERROR }
                    Err(e) => { eprintln!("error: the run engine crashed: {e}"); EXIT_ERROR }
                });
            }
        }
    }
}

/// Engine events become screen actions and, at the end, the engine's
/// outcome (results or the failure screen) after everything it said.
async fn forward_engine(
    mut ui_rx: mpsc::Receiver<UiEvent>,
    mut engine: Engine,
    fwd_tx: mpsc::Sender<Action>,
    rate_hz: f64,
    run_dir: String,
) -> anyhow::Result<RunResults> {
    let mut result = None;
    loop {
        tokio::select! {
            ev = ui_rx.recv() => match ev {
                Some(UiEvent::Health(hs)) => {
                    for h in hs {
                        let _ = fwd_tx.send(Action::Health(health_view(&h, rate_hz))).await;
                    }
                }
                Some(ev) => if let Some(a) = to_action(ev, rate_hz) { let _ = fwd_tx.send(a).await; },
                None => if result.is_some() { break },
            },
            r = &mut engine, if result.is_none() => {
                let r = r.unwrap_or_else(|e| Err(anyhow::anyhow!("the run engine crashed: {e}")));
                let action = match &r {
                    Ok(res) => Action::Results(results_view(res)),
                    Err(e) => {
                        let causes: Vec<String> = e.chain().map(|c| c.to_string()).collect();
                        Action::Failed(FailureView::new(causes, true).with_run_dir(run_dir.clone()))
                    }
                };
                // Everything the engine said before it ended goes first.
                while let Ok(ev) = ui_rx.try_recv() {
                    if let Some(a) = to_action(ev, rate_hz) {
                        let _ = fwd_tx.send(a).await;
                    }
                }
                let _ = fwd_tx.send(action).await;
                result = Some(r);
                // Other senders (the operator prompt) may live on: stop here.
                break;
            }
        }
    }
    result.expect("engine finished")
}

/// Where the screen's commands go: the start confirmation (until used),
/// the operator-step prompt and the latched-fault prompt.
struct Prompts {
    confirm: Option<oneshot::Sender<bool>>,
    operator: mpsc::Sender<()>,
    fault: mpsc::Sender<bool>,
}

/// The screen's commands reach the engine at once.
async fn forward_commands(mut cmd_rx: mpsc::Receiver<Command>, mut p: Prompts, stop: StopControl) {
    while let Some(c) = cmd_rx.recv().await {
        match c {
            Command::Confirm => {
                if let Some(tx) = p.confirm.take() {
                    let _ = tx.send(true);
                } else {
                    let _ = p.operator.try_send(());
                }
            }
            Command::Abort => {
                // A latched-fault prompt waiting is answered: keep them.
                let _ = p.fault.try_send(false);
                stop.abort()
            }
            Command::ClearFaults => {
                let _ = p.fault.try_send(true);
            }
            Command::KeepFaults => {
                let _ = p.fault.try_send(false);
            }
            Command::Quit => {
                let _ = p.fault.try_send(false);
                if let Some(tx) = p.confirm.take() {
                    let _ = tx.send(false);
                } else {
                    stop.abort();
                }
            }
        }
    }
}

/// The terminal UI until the operator leaves it, the terminal restored on
/// every way out (a panic too).
async fn show(
    app: &mut App,
    act_rx: mpsc::Receiver<Action>,
    cmd_tx: mpsc::Sender<Command>,
) -> anyhow::Result<()> {
    crate::outputs::tui::install_panic_hook();
    let mut guard =
        crate::outputs::tui::TerminalGuard::enter().map_err(|e| anyhow::anyhow!("{e}"))?;
    let engine_actions =
        futures::stream::unfold(
            act_rx,
            |mut rx| async move { rx.recv().await.map(|a| (a, rx)) },
        );
    let r = crate::outputs::tui::run_tui(
        guard.terminal(),
        app,
        crate::outputs::tui::terminal_actions(),
        engine_actions,
        cmd_tx,
    )
    .await;
    drop(guard);
    r.map_err(|e| anyhow::anyhow!("{e}"))
}

/// After the screen is gone: the run directory and each board's verdict,
/// calibration and reports on standard output; the exit code.
fn print_outcome(result: anyhow::Result<RunResults>) -> i32 {
    use crate::exit::{EXIT_ERROR, EXIT_FAIL, EXIT_PASS};
    match result {
        Ok(res) => {
            println!("run directory: {}", res.run_dir);
            for b in &res.boards {
                println!(
                    "board {}: {}{}",
                    b.serial,
                    if b.pass { "PASS" } else { "FAIL" },
                    b.calibration_file
                        .as_ref()
                        .map(|f| format!(", calibration {f}"))
                        .unwrap_or_default()
                );
                for f in &b.failures {
                    println!("  failed: {f}");
                }
                for r in &b.report_files {
                    println!("  report {r}");
                }
            }
            if res.all_pass() { EXIT_PASS } else { EXIT_FAIL }
        }
        Err(e) => {
            crate::exit::print_error(&e);
            EXIT_ERROR
        }
    }
}
