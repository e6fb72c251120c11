//! `station run` and `station resume`: the whole calibration of the boards on
//! the table, from handshake to verdict.
//!
//! Must not: print or choose an output:
//! everything it says goes out as [`crate::session::events::UiEvent`]s.

use crate::config::StationConfig;
use crate::devices::Devices;
use crate::devices::rig::SimSpec;
use crate::session::chamber::{ChamberLink, ChamberTrace, FrameThermometer};
use crate::session::engine::{self, StopControl};
use crate::session::events::{BoardResult, RunResults, SetupInfo, UiEvent};
use crate::session::finish;
use crate::session::rundir::{RunDir, TimelineLine};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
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

/// The devices connected and the plan resolved for them.
struct Prepared {
    table: Box<dyn procedures::device::Turntable>,
    info: procedures::device::TableInfo,
    links: Vec<engine::BoardLink>,
    steps: Vec<procedures::plan::Step>,
    /// A thermal run's chamber.
    chamber: Option<ChamberLink>,
}

/// Handshake with the devices (the chamber too for a thermal run), arm the
/// operator abort, and resolve the plan for this table, these boards and
/// the chamber (before anything moves). A thermal run without `[chamber]`
/// is refused here.
async fn connect_and_plan(
    devices: Devices,
    cfg: &StationConfig,
    stop: &StopControl,
) -> Result<Prepared> {
    if cfg.thermal {
        cfg.chamber()
            .map_err(|e| anyhow::anyhow!("{e}; nothing moved"))?;
    }
    let c = engine::connect(devices, cfg).await?;
    *stop.abort_switch.lock().expect("abort switch") = Some(c.table.abort_switch());
    let chamber = match (cfg.thermal, c.chamber, &cfg.chamber) {
        (true, Some(ch), Some(chamber_cfg)) => Some(ChamberLink::connect(ch, chamber_cfg).await?),
        (true, _, _) => {
            bail!("a thermal run needs the chamber, and none was opened; nothing moved")
        }
        (false, _, _) => None,
    };
    let steps = engine::resolve_plan(cfg, &c.info, &c.links, chamber.as_ref().map(|l| l.start_c))?;
    Ok(Prepared {
        table: c.table,
        info: c.info,
        links: c.links,
        steps,
        chamber,
    })
}
/// The end of a session, whatever happened: the boards stop streaming (their
/// files are complete), and a session that stopped is recorded as such.
async fn end_session(
    boards: Vec<engine::BoardRun>,
    outcome: &Result<()>,
    run_dir: &RunDir,
    out_dir: &Path,
    cfg: &StationConfig,
    ui: &mpsc::Sender<UiEvent>,
) {
    for b in boards {
        let _ = b.capture.stop().await;
    }
    if let Err(e) = outcome {
        for w in crate::session::db::record_run(run_dir, out_dir, cfg, Some(e)) {
            let _ = ui.send(UiEvent::Warning(w)).await;
        }
    }
}

/// What the controller latched, in words (`None`: nothing latched). The
/// ABORTED state alone is not here: the station's own abort byte leaves it.
pub fn latched_faults(st: &procedures::device::TableSnapshot) -> Option<String> {
    let mut parts = Vec::new();
    if st.estop {
        parts.push("the e-stop chain is open".to_string());
    }
    if st.watchdog_tripped {
        parts.push("the host watchdog tripped".to_string());
    }
    for (axis, _, detail) in st.faulted_axes() {
        parts.push(format!("axis {axis}: {detail}"));
    }
    (!parts.is_empty()).then(|| parts.join("; "))
}

/// Before a resume moves the table: a latched fault (drive fault, e-stop,
/// watchdog, over-speed, limit) is cleared only when the operator says so
/// (the terminal UI asks; headless needs `--clear-faults`), and the run
/// record notes who cleared what and when. The ABORTED state the station's
/// own abort left is cleared with a note.
async fn clear_latched_state(
    table: &mut dyn procedures::device::Turntable,
    run_dir: &RunDir,
    manifest: &mut crate::session::rundir::Manifest,
    ui: &mpsc::Sender<UiEvent>,
    stop: &StopControl,
) -> Result<()> {
    let st = table.state().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let latched = latched_faults(&st);
    if latched.is_none() && !st.aborted {
        return Ok(());
    }
    let by = match &latched {
        None => "the station (ABORTED after its own abort)".to_string(),
        Some(words) => {
            let hook = stop.fault_clear.lock().expect("fault clear").clone();
            let answer = match hook {
                Some(h) => h(words.clone()).await,
                None => None,
            };
            match answer {
                Some(who) => who,
                None => bail!(
                    "the table has latched faults: {words}; nothing was cleared and nothing moved (hint: inspect the table for the cause, then resume with `station resume {} --clear-faults`, or in the terminal UI confirm the clear when asked)",
                    run_dir.path.display()
                ),
            }
        }
    };
    table.disarm().await.ok();
    table.clear_faults().await.map_err(|e| {
        anyhow::anyhow!("{e}").context(
            "the table has a latched fault that it refuses to clear; remove its cause first",
        )
    })?;
    let what = latched.unwrap_or_else(|| "ABORTED".into());
    manifest
        .fault_clears
        .push(crate::session::rundir::FaultClear {
            time_utc: reports::utc_now(),
            by: by.clone(),
            cleared: what.clone(),
        });
    run_dir.write_manifest(manifest)?;
    let _ = ui
        .send(UiEvent::Warning(format!(
            "cleared the table's latched state ({what}) before resuming; cleared by {by}"
        )))
        .await;
    Ok(())
}

/// The run directory of a new run, or the one a resume continues (with
/// the same boards), its manifest and timeline.
fn open_run_dir(
    req: &RunRequest,
    p: &Prepared,
) -> Result<(RunDir, crate::session::rundir::Manifest, Vec<TimelineLine>)> {
    let Some(dir) = &req.resume else {
        let dir = RunDir::create(&req.out_dir, &crate::session::rundir::utc_stamp())?;
        let manifest = engine::new_manifest(&req.cfg, &p.info, &p.links, req.sim.clone());
        dir.write_manifest(&manifest)?;
        return Ok((dir, manifest, Vec::new()));
    };
    let manifest = dir.read_manifest()?;
    if manifest.boards.len() != p.links.len()
        || manifest
            .boards
            .iter()
            .zip(&p.links)
            .any(|(m, l)| m.serial != l.identity.serial)
    {
        let want: Vec<_> = manifest.boards.iter().map(|b| b.serial.as_str()).collect();
        let have: Vec<_> = p.links.iter().map(|l| l.identity.serial.as_str()).collect();
        bail!("resume needs the same boards: the run has {want:?}, the table carries {have:?}");
    }
    let lines = dir.read_timeline()?;
    Ok((dir.clone(), manifest, lines))
}

/// A resume repeats the steps whose data the solve refuses (a run that
/// stopped at the solve, or one recorded before the checks moved to the
/// end of each step): their acceptance is revoked in the timeline.
async fn revoke_refused(
    run_dir: &RunDir,
    manifest: &crate::session::rundir::Manifest,
    lines: Vec<TimelineLine>,
    ui: &mpsc::Sender<UiEvent>,
) -> Result<Vec<TimelineLine>> {
    if lines.is_empty() {
        return Ok(lines);
    }
    let (dir, m, l) = (run_dir.clone(), manifest.clone(), lines.clone());
    let refused =
        tokio::task::spawn_blocking(move || crate::session::quality::solve_refusals(&dir, &m, &l))
            .await
            .map_err(|e| anyhow::anyhow!("the step checks crashed: {e}"))??;
    if refused.is_empty() {
        return Ok(lines);
    }
    let names: Vec<String> = refused
        .iter()
        .map(|(r, _)| format!("'{}'", r.name))
        .collect();
    // A calibration step repeated makes any solve written before it stale:
    // the solve runs again once the steps are done.
    if refused
        .iter()
        .any(|(r, _)| r.purpose != procedures::timeline::Purpose::Verify)
    {
        for entry in &manifest.boards {
            let f = run_dir.board_dir(&entry.serial).join(finish::SOLVED_FILE);
            if f.exists() {
                std::fs::remove_file(&f)
                    .with_context(|| format!("cannot remove '{}'", f.display()))?;
            }
            // A thermal run's point solves too (solved again from the captures).
            let points = crate::session::thermal::points_dir(run_dir, &entry.serial);
            if points.exists() {
                std::fs::remove_dir_all(&points)
                    .with_context(|| format!("cannot remove '{}'", points.display()))?;
            }
        }
    }
    for (record, reason) in &refused {
        run_dir.append_step(&TimelineLine {
            record: record.clone(),
            accepted: false,
            reason: Some(format!(
                "the solve refused its data ({reason}); repeated on resume"
            )),
        })?;
    }
    let _ = ui
        .send(UiEvent::Warning(format!(
            "repeating {} step(s) whose data the solve refused: {}; {}",
            refused.len(),
            names.join(", "),
            refused
                .iter()
                .map(|(_, r)| r.as_str())
                .collect::<Vec<_>>()
                .join("; ")
        )))
        .await;
    run_dir.read_timeline()
}

/// The steps still to run: those without an accepted record; of a thermal
/// plan, the interrupted point again from its chamber step (its ramp and
/// soak) and everything after it.
fn steps_to_run(steps: &[procedures::plan::Step], lines: &[TimelineLine]) -> Vec<usize> {
    if !procedures::plan::thermal::is_thermal(steps) {
        return engine::steps_to_run(steps, lines);
    }
    let done = crate::session::rundir::accepted_records(lines);
    procedures::plan::thermal::resume_todo(steps, |k| {
        done.iter().any(|r| r.index == steps[k].index)
    })
}

/// Announce the set-up (and where a resume starts), then wait for the go-ahead.
async fn announce_setup(
    p: &mut Prepared,
    cfg: &StationConfig,
    run_dir: &RunDir,
    todo: &[usize],
    ui: &mpsc::Sender<UiEvent>,
    confirm: Confirm,
) -> Result<()> {
    let geometry = cfg.turntable.geometry();
    let warnings = engine::check_mounting(&mut p.links, p.table.as_mut(), &geometry).await?;
    let mut setup_warnings = warnings.clone();
    if let Some(c) = &p.chamber {
        setup_warnings.push(format!(
            "thermal run: chamber {} ({}) on {}, now at {:.1} degC",
            c.info.model,
            c.info.firmware,
            c.chamber.port(),
            c.start_c
        ));
    }
    let _ = ui
        .send(UiEvent::Setup(SetupInfo {
            run_dir: run_dir.path.display().to_string(),
            table_identity: p.info.identity.clone(),
            boards: p
                .links
                .iter()
                .map(|l| (l.source.port().to_string(), l.identity.clone()))
                .collect(),
            steps: p
                .steps
                .iter()
                .map(|s| (s.name.clone(), s.nominal_s()))
                .collect(),
            warnings: setup_warnings,
            predicted: crate::session::design::predicted_groups(cfg),
        }))
        .await;
    for w in &warnings {
        let _ = ui.send(UiEvent::Warning(w.clone())).await;
    }
    let start = todo.first().copied().unwrap_or(p.steps.len());
    if start > 0 {
        let _ = ui
            .send(UiEvent::Log(format!(
                "resuming at step {} of {}: {}",
                start + 1,
                p.steps.len(),
                p.steps
                    .get(start)
                    .map(|s| s.name.as_str())
                    .unwrap_or("(verdict only)")
            )))
            .await;
    }
    if !confirm.wait().await {
        bail!("the operator declined the set-up; nothing moved");
    }
    Ok(())
}

/// What the parts of a session share.
struct Parts<'a> {
    session: u32,
    boards: &'a [engine::BoardRun],
    run_dir: &'a RunDir,
    cfg: &'a StationConfig,
    ui: &'a mpsc::Sender<UiEvent>,
    stop: &'a StopControl,
    /// A thermal run's thermometer and trace.
    thermal: Option<(Arc<FrameThermometer>, Arc<Mutex<ChamberTrace>>)>,
}

impl Parts<'_> {
    /// Run the steps `todo` of `steps` (the executor sees `steps` only).
    async fn execute(
        &self,
        p: &mut Prepared,
        steps: std::ops::Range<usize>,
        todo: &[usize],
        prior: Vec<procedures::timeline::StepRecord>,
        last: bool,
    ) -> Result<()> {
        let axes = self.cfg.turntable.geometry().axis_count();
        let thermal = match (&self.thermal, p.chamber.as_mut()) {
            (Some((thermometer, trace)), Some(link)) => Some(engine::ThermalPart {
                link,
                thermometer: thermometer.clone(),
                trace: trace.clone(),
                last,
            }),
            _ => None,
        };
        engine::execute(
            p.table.as_mut(),
            axes,
            &p.steps[..steps.end],
            todo,
            self.session,
            self.boards,
            self.run_dir,
            self.cfg,
            self.ui,
            self.stop,
            prior,
            thermal,
        )
        .await
    }

    /// The solve between the calibration and the verification drive, off
    /// the runtime's threads (the boards keep streaming; on the simulated
    /// clock no time passes meanwhile): every board's solved calibration
    /// (of a thermal run: each point, then the thermal fit) is written
    /// before the drive that applies it.
    async fn solve(&self, steps: &[procedures::plan::Step]) -> Result<()> {
        let (dir, tx) = (self.run_dir.clone(), self.ui.clone());
        let thermal = self.thermal.is_some().then(|| steps.to_vec());
        let solved = tokio::task::spawn_blocking(move || match thermal {
            Some(steps) => crate::session::thermal::solve_stage(&dir, &steps, &tx),
            None => finish::solve_stage(&dir, &tx),
        })
        .await
        .map_err(|e| anyhow::anyhow!("the solve stage crashed: {e}"))??;
        for b in solved {
            for f in &b.failures {
                let _ = self.ui.send(UiEvent::Warning(f.clone())).await;
            }
            let _ = self.ui.send(UiEvent::Solved(b)).await;
        }
        Ok(())
    }

    /// Calibrate, solve, verify: the steps `todo` of the plan.
    async fn run_all(&self, p: &mut Prepared, todo: &[usize]) -> Result<()> {
        let split = engine::first_verify_step(&p.steps);
        let (calibrate, verify): (Vec<usize>, Vec<usize>) = todo.iter().partition(|&&k| k < split);
        if !calibrate.is_empty() {
            self.execute(p, 0..split, &calibrate, Vec::new(), verify.is_empty())
                .await?;
        }
        self.solve(&p.steps).await?;
        if verify.is_empty() {
            return Ok(());
        }
        // Every step of this session, repeats too (their marks count).
        let session_records: Vec<_> = self
            .run_dir
            .read_timeline()?
            .into_iter()
            .map(|l| l.record)
            .filter(|r| r.session == self.session)
            .collect();
        let all = 0..p.steps.len();
        self.execute(p, all, &verify, session_records, true).await
    }
}

/// Run (or resume) a calibration, single-temperature or thermal. The table
/// is stopped and disarmed, the chamber in its safe state, on every way
/// out; the run directory stays consistent.
pub async fn run(
    req: RunRequest,
    devices: Devices,
    ui: mpsc::Sender<UiEvent>,
    stop: StopControl,
    confirm: Confirm,
) -> Result<RunResults> {
    let cfg = &req.cfg;
    let mut p = connect_and_plan(devices, cfg, &stop).await?;
    let (run_dir, mut manifest, lines) = open_run_dir(&req, &p)?;
    let lines = match req.resume {
        Some(_) => revoke_refused(&run_dir, &manifest, lines, &ui).await?,
        None => lines,
    };
    let todo = steps_to_run(&p.steps, &lines);
    announce_setup(&mut p, cfg, &run_dir, &todo, &ui, confirm).await?;
    let _ = ui.send(UiEvent::Started).await;
    if req.resume.is_some() {
        clear_latched_state(p.table.as_mut(), &run_dir, &mut manifest, &ui, &stop).await?;
    }
    let session = manifest
        .sessions
        .iter()
        .map(|s| s.session)
        .max()
        .unwrap_or(0)
        + 1;
    let links = std::mem::take(&mut p.links);
    let boards = engine::start_captures(links, &run_dir, session, &stop).await?;
    manifest
        .sessions
        .push(engine::session_entry(session, &boards));
    run_dir.write_manifest(&manifest)?;
    let thermal = match &p.chamber {
        Some(_) => Some((
            Arc::new(FrameThermometer::new(
                boards
                    .iter()
                    .map(|b| (b.config, b.capture.state.clone()))
                    .collect(),
            )),
            Arc::new(Mutex::new(ChamberTrace::open(&run_dir)?)),
        )),
        None => None,
    };
    let parts = Parts {
        session,
        boards: &boards,
        run_dir: &run_dir,
        cfg,
        ui: &ui,
        stop: &stop,
        thermal,
    };
    let mut outcome = parts.run_all(&mut p, &todo).await;
    drop(parts);
    if let Some(link) = p.chamber.as_mut()
        && let Err(e) = link.make_safe().await
    {
        outcome = outcome.and(Err(e));
    }
    end_session(boards, &outcome, &run_dir, &req.out_dir, cfg, &ui).await;
    outcome.with_context(|| {
        format!(
            "run directory {} is consistent; continue with `station resume {}`",
            run_dir.path.display(),
            run_dir.path.display()
        )
    })?;
    let results = if p.chamber.is_some() {
        crate::session::thermal::finish_run(&run_dir, &req.out_dir, &p.steps, &ui, true)
    } else {
        finish::finish_run(&run_dir, &req.out_dir, &ui, true)
    }
    .with_context(|| format!("finishing the run in {}", run_dir.path.display()))?;
    let mut manifest = run_dir.read_manifest()?;
    manifest.finished = true;
    run_dir.write_manifest(&manifest)?;
    for w in crate::session::db::record_run(&run_dir, &req.out_dir, cfg, None) {
        let _ = ui.send(UiEvent::Warning(w)).await;
    }
    Ok(results)
}

/// `station verify`: only the verification plan, judged with an existing
/// calibration file (which is not modified). The set-up is announced and
/// the go-ahead awaited as for a run; the result has the one board, with no
/// calibration file of its own.
pub async fn verify_only(
    req: RunRequest,
    devices: Devices,
    ui: mpsc::Sender<UiEvent>,
    stop: StopControl,
    calibration: reports::calfile::CalibrationFile,
    calibration_file: &Path,
    confirm: Confirm,
) -> Result<RunResults> {
    let cfg = &req.cfg;
    let Prepared {
        mut table,
        info,
        mut links,
        steps,
        ..
    } = connect_and_plan(devices, cfg, &stop).await?;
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
    let warnings = engine::check_mounting(&mut links, table.as_mut(), &geometry).await?;
    let run_dir = RunDir::create(
        &req.out_dir,
        &format!("{}-verify", crate::session::rundir::utc_stamp()),
    )?;
    let mut manifest = engine::new_manifest(cfg, &info, &links, req.sim.clone());
    manifest.verify_only = true;
    run_dir.write_manifest(&manifest)?;
    crate::session::db::write_verify_link(&run_dir, &serial, calibration_file)?;
    let _ = ui
        .send(UiEvent::Setup(SetupInfo {
            run_dir: run_dir.path.display().to_string(),
            table_identity: info.identity.clone(),
            boards: links
                .iter()
                .map(|l| (l.source.port().to_string(), l.identity.clone()))
                .collect(),
            steps: steps[split..]
                .iter()
                .map(|s| (s.name.clone(), s.nominal_s()))
                .collect(),
            warnings: warnings.clone(),
            predicted: Vec::new(),
        }))
        .await;
    for w in &warnings {
        let _ = ui.send(UiEvent::Warning(w.clone())).await;
    }
    if !confirm.wait().await {
        bail!("the operator declined the set-up; nothing moved");
    }
    let _ = ui.send(UiEvent::Started).await;
    let boards = engine::start_captures(links, &run_dir, 1, &stop).await?;
    manifest.sessions.push(engine::session_entry(1, &boards));
    run_dir.write_manifest(&manifest)?;
    let verify: Vec<usize> = (split..steps.len()).collect();
    let outcome = engine::execute(
        table.as_mut(),
        geometry.axis_count(),
        &steps,
        &verify,
        1,
        &boards,
        &run_dir,
        cfg,
        &ui,
        &stop,
        Vec::new(),
        None,
    )
    .await;
    end_session(boards, &outcome, &run_dir, &req.out_dir, cfg, &ui).await;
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
        finished_utc: reports::utc_now(),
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
        predicted: Vec::new(),
        temperature: reports::report::TemperatureTrace::of_sums(&data.dataset, &data.sums),
        model_effect: Vec::new(),
        thermal: None,
        motion: None,
    };
    let paths = reports::report::write_report(&run_dir.verify_report_dir(&serial), &report)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    manifest.finished = true;
    run_dir.write_manifest(&manifest)?;
    for w in crate::session::db::record_run(&run_dir, &req.out_dir, cfg, None) {
        let _ = ui.send(UiEvent::Warning(w)).await;
    }
    let chips = cals
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let v = verification.chips.iter().find(|v| v.index == Some(i));
            finish::chip_result(c, v, i)
        })
        .collect();
    Ok(RunResults {
        run_dir: run_dir.path.display().to_string(),
        boards: vec![BoardResult {
            serial,
            pass: verification.verdict.pass,
            failures: verification.verdict.failures,
            calibration_file: None,
            report_files: vec![
                paths.html.display().to_string(),
                paths.markdown.display().to_string(),
            ],
            chips,
            counters: data.dataset.counters,
            motion: None,
        }],
    })
}

/// Who the run record names for an operator's decision.
pub fn operator_name(cfg: &StationConfig) -> String {
    if cfg.operator.is_empty() {
        "the operator".into()
    } else {
        format!("operator {}", cfg.operator)
    }
}

/// What a session does: a whole calibration (or its resume), or the
/// verification drive of an existing calibration.
pub enum Job {
    Calibrate,
    Verify {
        calibration: Box<reports::calfile::CalibrationFile>,
        /// Where the calibration was read from (the run record links it).
        file: PathBuf,
    },
}

impl Job {
    /// Run the job; the outcome as [`run`] and [`verify_only`] give it.
    pub async fn run(
        self,
        req: RunRequest,
        devices: Devices,
        ui: mpsc::Sender<UiEvent>,
        stop: StopControl,
        confirm: Confirm,
    ) -> Result<RunResults> {
        match self {
            Job::Calibrate => run(req, devices, ui, stop, confirm).await,
            Job::Verify { calibration, file } => {
                verify_only(req, devices, ui, stop, *calibration, &file, confirm).await
            }
        }
    }
}
