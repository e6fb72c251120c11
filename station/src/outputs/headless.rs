//! `--headless`: one JSON object per line on standard output, for automation.
//!
//! Owns: the JSON line of every session event and of the final error, and
//! the headless way of running a session ([`run_headless`]). Must not: reach
//! into the session except through its event stream and its result.

use crate::exit::{EXIT_ERROR, EXIT_FAIL, EXIT_PASS, print_error};
use crate::session::engine::StopControl;
use crate::session::events::UiEvent;
use crate::session::run::{Confirm, Job, RunRequest};
use procedures::exec::ExecEvent;
use serde_json::{Value, json};
use std::io::Write;
use tokio::sync::mpsc;

/// The JSON line for an event, or None for events automation does not need
/// (live table state, health ticks).
pub fn event_json(ev: &UiEvent, last_progress: &mut (usize, i64)) -> Option<Value> {
    Some(match ev {
        UiEvent::Setup(s) => json!({
            "event": "setup",
            "run_dir": s.run_dir,
            "table": s.table_identity,
            "boards": s.boards.iter().map(|(port, id)| json!({
                "port": port, "serial": id.serial, "model": id.model, "firmware": id.firmware, "chips": id.chips
            })).collect::<Vec<_>>(),
            "steps": s.steps.len(),
            "nominal_s": s.steps.iter().map(|(_, d)| d).sum::<f64>(),
            "predicted_sigma": s.predicted.iter().map(|(g, v, u)| json!({"group": g, "sigma": v, "unit": u})).collect::<Vec<_>>(),
        }),
        UiEvent::Exec(ExecEvent::StepStarted {
            index,
            name,
            attempt,
        }) => {
            json!({"event": "step_started", "index": index, "name": name, "attempt": attempt})
        }
        UiEvent::Exec(ExecEvent::StepProgress {
            index,
            fraction,
            elapsed_s,
        }) => {
            // Every 10 % of a step is enough for a log.
            let decile = (fraction * 10.0).floor() as i64;
            if (*index, decile) == *last_progress {
                return None;
            }
            *last_progress = (*index, decile);
            json!({"event": "progress", "index": index, "fraction": (fraction * 1000.0).round() / 1000.0, "elapsed_s": (elapsed_s * 10.0).round() / 10.0})
        }
        UiEvent::Exec(ExecEvent::StepFinished { index, record }) => json!({
            "event": "step_finished", "index": index, "name": record.name, "attempt": record.attempt,
            "marks": record.marks.len(), "table_samples": record.samples.len()
        }),
        UiEvent::Exec(ExecEvent::StepRepeated { index, reason }) => {
            json!({"event": "step_repeated", "index": index, "reason": reason})
        }
        UiEvent::Exec(ExecEvent::Warning(w)) | UiEvent::Warning(w) => {
            json!({"event": "warning", "message": w})
        }
        UiEvent::Exec(ExecEvent::Log(l)) | UiEvent::Log(l) => json!({"event": "log", "message": l}),
        UiEvent::Exec(ExecEvent::Chamber {
            index,
            air_c,
            setpoint_c,
            chips_c,
            spread_c,
            stable_s,
        }) => json!({
            "event": "chamber", "index": index, "air_c": air_c, "setpoint_c": setpoint_c,
            "chips_c": chips_c.map(|(lo, hi)| [lo, hi]), "spread_c": spread_c, "stable_s": stable_s
        }),
        UiEvent::Exec(ExecEvent::PlanStarted { steps, start }) => {
            json!({"event": "plan_started", "start": start, "steps": steps.iter().map(|(n, d)| json!({"name": n, "nominal_s": d})).collect::<Vec<_>>()})
        }
        UiEvent::Results(r) => json!({
            "event": "verdict",
            "pass": r.all_pass(),
            "run_dir": r.run_dir,
            "boards": r.boards.iter().map(|b| json!({
                "serial": b.serial,
                "pass": b.pass,
                "failures": b.failures,
                "calibration": b.calibration_file,
                "report": b.report_files,
                "motion": b.motion,
            })).collect::<Vec<_>>(),
        }),
        UiEvent::Solved(b) => json!({
            "event": "solved",
            "serial": b.serial,
            "chips": b.chips,
            "solved": b.solved,
            "failures": b.failures,
            "file": b.file,
        }),
        UiEvent::OperatorPrompt(text) => json!({"event": "operator", "message": text}),
        UiEvent::FaultClearPrompt(text) => json!({"event": "latched-faults", "message": text}),
        UiEvent::Exec(ExecEvent::Table { .. }) | UiEvent::Health(_) | UiEvent::Started => {
            return None;
        }
    })
}

/// Print events until the channel closes.
pub async fn print_events(mut rx: mpsc::Receiver<UiEvent>) {
    let mut last = (usize::MAX, -1);
    let stdout = std::io::stdout();
    while let Some(ev) = rx.recv().await {
        if let Some(v) = event_json(&ev, &mut last) {
            let mut out = stdout.lock();
            let _ = writeln!(out, "{v}");
            let _ = out.flush();
        }
    }
}

/// The final error line.
pub fn error_json(e: &anyhow::Error) -> Value {
    let chain: Vec<String> = e.chain().map(|c| c.to_string()).collect();
    json!({"event": "error", "message": chain.first().cloned().unwrap_or_default(), "causes": chain[1..].to_vec()})
}

/// An error for people on standard error, and as a JSON line first when headless.
pub fn report_error(headless: bool, e: &anyhow::Error) {
    if headless {
        println!("{}", error_json(e));
    }
    print_error(e);
}

/// Run the job (a calibration, its resume, or a verification) printing JSON
/// lines; returns the exit code. A verification also prints its verdict.
pub async fn run_headless(
    req: RunRequest,
    devices: crate::devices::Devices,
    ui_tx: mpsc::Sender<UiEvent>,
    ui_rx: mpsc::Receiver<UiEvent>,
    stop: StopControl,
    job: Job,
) -> i32 {
    let verify = matches!(job, Job::Verify { .. });
    let printer = tokio::spawn(print_events(ui_rx));
    let r = job
        .run(req, devices, ui_tx.clone(), stop, Confirm::Auto)
        .await;
    let code = match &r {
        Ok(res) => {
            if !verify {
                let _ = ui_tx.send(UiEvent::Results(Box::new(res.clone()))).await;
            }
            if res.all_pass() { EXIT_PASS } else { EXIT_FAIL }
        }
        Err(_) => EXIT_ERROR,
    };
    drop(ui_tx);
    let _ = printer.await;
    match r {
        Ok(res) if verify => {
            for b in &res.boards {
                println!(
                    "verification of board {}: {}",
                    b.serial,
                    if b.pass { "PASS" } else { "FAIL" }
                );
                for f in &b.failures {
                    println!("  failed: {f}");
                }
                for f in &b.report_files {
                    println!("  report {f}");
                }
            }
        }
        Ok(_) => {}
        Err(e) => report_error(true, &e),
    }
    code
}
