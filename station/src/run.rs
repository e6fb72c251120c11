//! `station run` and `station resume`: the whole calibration of the boards on
//! the table, from handshake to verdict.

use crate::config::StationConfig;
use crate::engine::{self, Devices, SetupInfo, StopControl, UiEvent};
use crate::finish::{self, RunResults};
use crate::rundir::{RunDir, SimSpec};
use anyhow::{Context, Result, bail};
use std::path::PathBuf;
use tokio::sync::{mpsc, oneshot};

/// How the operator's go-ahead arrives.
pub enum Confirm {
    /// Headless or `--yes`: go at once.
    Auto,
    /// The terminal UI sends `true` on confirm, `false` on quit.
    Ask(oneshot::Receiver<bool>),
}

impl Confirm {
    async fn wait(self) -> bool {
        match self {
            Confirm::Auto => true,
            Confirm::Ask(rx) => rx.await.unwrap_or(false),
        }
    }
}

/// What a run needs besides the devices.
pub struct RunRequest {
    pub cfg: StationConfig,
    pub out_dir: PathBuf,
    pub sim: Option<SimSpec>,
    /// Resume this run directory instead of starting a new one.
    pub resume: Option<RunDir>,
}

/// Handshake with the devices, arm the operator abort, and resolve the plan
/// for this table and these boards (before anything moves).
async fn connect_and_plan(
    devices: Devices,
    cfg: &StationConfig,
    stop: &StopControl,
) -> Result<(
    Box<dyn procedures::device::Turntable>,
    procedures::device::TableInfo,
    Vec<engine::BoardLink>,
    Vec<procedures::plan::Step>,
)> {
    let (table, info, links) = engine::connect(devices, cfg).await?;
    *stop.abort_switch.lock().expect("abort switch") = Some(table.abort_switch());
    let steps = engine::resolve_plan(cfg, &info, &links)?;
    Ok((table, info, links, steps))
}

/// The solve stage, off the runtime's threads (the boards keep streaming; on
/// the simulated clock no time passes meanwhile): every board's solved
/// calibration is written before the verification drive that applies it.
async fn solve_before_verification(run_dir: &RunDir, ui: &mpsc::Sender<UiEvent>) -> Result<()> {
    let (dir, tx) = (run_dir.clone(), ui.clone());
    let solved = tokio::task::spawn_blocking(move || finish::solve_stage(&dir, &tx))
        .await
        .map_err(|e| anyhow::anyhow!("the solve stage crashed: {e}"))??;
    for b in solved {
        for f in &b.failures {
            let _ = ui.send(UiEvent::Warning(f.clone())).await;
        }
        let _ = ui.send(UiEvent::Solved(b)).await;
    }
    Ok(())
}

/// Run (or resume) a calibration. The table is stopped and disarmed on every
/// way out; the run directory stays consistent.
pub async fn run(
    req: RunRequest,
    devices: Devices,
    ui: mpsc::Sender<UiEvent>,
    stop: StopControl,
    confirm: Confirm,
) -> Result<RunResults> {
    let cfg = &req.cfg;
    let (mut table, info, mut links, steps) = connect_and_plan(devices, cfg, &stop).await?;
    let geometry = cfg.turntable.geometry();
    let (run_dir, mut manifest, lines) = match &req.resume {
        Some(dir) => {
            let manifest = dir.read_manifest()?;
            if manifest.boards.len() != links.len()
                || manifest
                    .boards
                    .iter()
                    .zip(&links)
                    .any(|(m, l)| m.serial != l.identity.serial)
            {
                let want: Vec<_> = manifest.boards.iter().map(|b| b.serial.as_str()).collect();
                let have: Vec<_> = links.iter().map(|l| l.identity.serial.as_str()).collect();
                bail!(
                    "resume needs the same boards: the run has {want:?}, the table carries {have:?}"
                );
            }
            let lines = dir.read_timeline()?;
            (dir.clone(), manifest, lines)
        }
        None => {
            let dir = RunDir::create(&req.out_dir, &crate::utc_stamp())?;
            let manifest = engine::new_manifest(cfg, &info, &links, req.sim.clone());
            dir.write_manifest(&manifest)?;
            (dir, manifest, Vec::new())
        }
    };
    let start = engine::resume_point(&steps, &lines);
    if req.resume.is_some() {
        // Asking to resume says the cause of the stop is gone: clear what the
        // controller latched (it refuses while the e-stop chain is open).
        let st = table.status().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        use procedures::device::stat;
        if st.any(stat::FAULT | stat::ABORTED | stat::WDOG_TRIPPED) {
            let words: Vec<String> = st
                .axes
                .iter()
                .map(|a| format!("0x{:04X}", a.fault))
                .collect();
            table.disarm_all().await.ok();
            table.reset().await.map_err(|e| {
                anyhow::anyhow!("{e}").context(
                    "the table has a latched fault that RESET cannot clear; remove its cause first",
                )
            })?;
            let _ = ui
                .send(UiEvent::Warning(format!(
                    "cleared the table's latched state (FAULT words {}) with RESET before resuming",
                    words.join(", ")
                )))
                .await;
        }
    }
    let warnings = engine::check_mounting(&mut links, table.as_mut(), &geometry).await?;
    let _ = ui
        .send(UiEvent::Setup(SetupInfo {
            run_dir: run_dir.path.display().to_string(),
            table_identity: info.identity.clone(),
            boards: links
                .iter()
                .map(|l| (l.source.port().to_string(), l.identity.clone()))
                .collect(),
            steps: steps
                .iter()
                .map(|s| (s.name.clone(), s.nominal_s()))
                .collect(),
            warnings: warnings.clone(),
        }))
        .await;
    for w in &warnings {
        let _ = ui.send(UiEvent::Warning(w.clone())).await;
    }
    if start > 0 {
        let _ = ui
            .send(UiEvent::Log(format!(
                "resuming at step {} of {}: {}",
                start + 1,
                steps.len(),
                steps
                    .get(start)
                    .map(|s| s.name.as_str())
                    .unwrap_or("(verdict only)")
            )))
            .await;
    }
    if !confirm.wait().await {
        bail!("the operator declined the set-up; nothing moved");
    }
    let session = manifest
        .sessions
        .iter()
        .map(|s| s.session)
        .max()
        .unwrap_or(0)
        + 1;
    let boards = engine::start_captures(links, &run_dir, session, &stop).await?;
    manifest
        .sessions
        .push(engine::session_entry(session, &boards));
    run_dir.write_manifest(&manifest)?;
    let axes = geometry.axis_count();
    let split = engine::first_verify_step(&steps);
    let mut outcome: Result<()> = Ok(());
    if start < split {
        outcome = engine::execute(
            table.as_mut(),
            axes,
            &steps[..split],
            start,
            session,
            &boards,
            &run_dir,
            cfg,
            &ui,
            &stop,
            Vec::new(),
        )
        .await;
    }
    if outcome.is_ok() {
        outcome = solve_before_verification(&run_dir, &ui).await;
    }
    if outcome.is_ok() && start.max(split) < steps.len() {
        // Every step of this session, repeats too (their marks count).
        let session_records: Vec<_> = run_dir
            .read_timeline()?
            .into_iter()
            .map(|l| l.record)
            .filter(|r| r.session == session)
            .collect();
        outcome = engine::execute(
            table.as_mut(),
            axes,
            &steps,
            start.max(split),
            session,
            &boards,
            &run_dir,
            cfg,
            &ui,
            &stop,
            session_records,
        )
        .await;
    }
    // Boards stop streaming whatever happened; their files are complete.
    for b in boards {
        let _ = b.capture.stop().await;
    }
    if let Err(e) = &outcome {
        crate::db::record_run(&run_dir, &req.out_dir, cfg, Some(e));
    }
    outcome.with_context(|| {
        format!(
            "run directory {} is consistent; continue with `station resume {}`",
            run_dir.path.display(),
            run_dir.path.display()
        )
    })?;
    let results = finish::finish_run(&run_dir, &req.out_dir, &ui, true)
        .with_context(|| format!("finishing the run in {}", run_dir.path.display()))?;
    let mut manifest = run_dir.read_manifest()?;
    manifest.finished = true;
    run_dir.write_manifest(&manifest)?;
    crate::db::record_run(&run_dir, &req.out_dir, cfg, None);
    Ok(results)
}

/// What a verification-only run found.
#[derive(Debug, Clone, PartialEq)]
pub struct VerifyOutcome {
    pub serial: String,
    pub pass: bool,
    pub failures: Vec<String>,
    pub report_files: Vec<String>,
}

/// `station verify`: only the verification plan, judged with an existing
/// calibration file (which is not modified).
pub async fn verify_only(
    req: RunRequest,
    devices: Devices,
    ui: mpsc::Sender<UiEvent>,
    stop: StopControl,
    calibration: reports::calfile::CalibrationFile,
) -> Result<VerifyOutcome> {
    let cfg = &req.cfg;
    let (mut table, info, mut links, steps) = connect_and_plan(devices, cfg, &stop).await?;
    let serial = calibration.board.serial.clone();
    let Some(b) = links.iter().position(|l| l.identity.serial == serial) else {
        let have: Vec<_> = links.iter().map(|l| l.identity.serial.clone()).collect();
        bail!("the calibration is for board {serial}, but the table carries {have:?}");
    };
    let geometry = cfg.turntable.geometry();
    let split = engine::first_verify_step(&steps);
    if split == steps.len() {
        bail!("the plan has no verification steps ([plan.verify] poses and rotations)");
    }
    engine::check_mounting(&mut links, table.as_mut(), &geometry).await?;
    let run_dir = RunDir::create(&req.out_dir, &format!("{}-verify", crate::utc_stamp()))?;
    let mut manifest = engine::new_manifest(cfg, &info, &links, req.sim.clone());
    manifest.verify_only = true;
    run_dir.write_manifest(&manifest)?;
    let boards = engine::start_captures(links, &run_dir, 1, &stop).await?;
    manifest.sessions.push(engine::session_entry(1, &boards));
    run_dir.write_manifest(&manifest)?;
    let outcome = engine::execute(
        table.as_mut(),
        geometry.axis_count(),
        &steps,
        split,
        1,
        &boards,
        &run_dir,
        cfg,
        &ui,
        &stop,
        Vec::new(),
    )
    .await;
    for bd in boards {
        let _ = bd.capture.stop().await;
    }
    outcome.with_context(|| {
        format!(
            "verification run {} stopped; start `station verify` again",
            run_dir.path.display()
        )
    })?;
    let data = finish::board_dataset(&run_dir, &manifest, &run_dir.read_timeline()?, b)?;
    let cals = calibration.chip_calibrations();
    let verification = reports::verify::verify_board(&data.dataset, &cals, &cfg.limits);
    let report = reports::report::RunReport {
        calibration: calibration.clone(),
        calibration_path: None,
        started_utc: manifest.created_utc.clone(),
        finished_utc: crate::utc_now(),
        table_time_s: Some(finish::table_time_s(&run_dir.read_timeline()?)),
        counters: data.dataset.counters,
        verification: Some(verification.clone()),
        allan: None,
        notes: vec![format!(
            "verification-only run of the calibration made {} (its own verdict then: {})",
            calibration.station.time_utc,
            if calibration.verdict.pass {
                "PASS"
            } else {
                "FAIL"
            }
        )],
    };
    let paths = reports::report::write_report(
        &crate::offline::verify_report_dir(&run_dir.path, &serial),
        &report,
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    manifest.finished = true;
    run_dir.write_manifest(&manifest)?;
    Ok(VerifyOutcome {
        serial,
        pass: verification.verdict.pass,
        failures: verification.verdict.failures,
        report_files: vec![
            paths.html.display().to_string(),
            paths.markdown.display().to_string(),
        ],
    })
}
