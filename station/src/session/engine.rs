//! The run engine: connects the devices, checks the set-up, runs the plan
//! through the core's executor while every board is captured to disk (in a
//! thermal run with the chamber: ramps, soaks, the chamber watched and made
//! safe), repeats steps that fail their data checks, and on any way out
//! leaves the table stopped and disarmed with the run directory consistent.
//!
//! Must not: print or know which output listens (it sends
//! [`crate::session::events::UiEvent`]s), or read the command line.

use crate::config::StationConfig;
use crate::devices::rig::SimSpec;
use crate::devices::{Devices, OperatorHook};
use crate::hint::Hint;
use crate::session::capture::Capture;
use crate::session::chamber::{ChamberLink, ChamberTrace, FrameThermometer};
use crate::session::events::{BoardHealth, UiEvent};
use crate::session::quality;
use crate::session::rundir::{
    ArrayConfigEntry, BoardEntry, Manifest, RunDir, SessionEntry, TimelineLine, accepted_records,
};
use anyhow::{Context, Result, anyhow, bail};
use async_trait::async_trait;
use nalgebra::Vector3;
use procedures::board::{BoardGeometry, SignedAxis};
use procedures::device::{
    ArrayConfig, ArraySource, Batch, BoardIdentity, Chamber, DeviceError, TableInfo, Turntable,
};
use procedures::exec::{
    ExecError, ExecEvent, ExecOptions, Executor, Quality, StepSink, ThermalRig,
};
use procedures::kinematics::TableGeometry;
use procedures::plan::{PlanLimits, Step, StepAction};
use procedures::timeline::{Purpose, StepRecord};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// A connected board with what it told us.
pub struct BoardLink {
    pub source: Box<dyn ArraySource>,
    pub identity: BoardIdentity,
    pub config: ArrayConfig,
    pub geometry: BoardGeometry,
}

/// The devices of a run, connected.
pub struct Connected {
    pub table: Box<dyn Turntable>,
    pub info: TableInfo,
    pub links: Vec<BoardLink>,
    /// The chamber, when the devices have one (not yet talked to: a thermal
    /// run connects it, [`ChamberLink::connect`]).
    pub chamber: Option<Box<dyn Chamber>>,
}

/// Handshake with the table and every board, and configure the boards.
pub async fn connect(devices: Devices, cfg: &StationConfig) -> Result<Connected> {
    let Devices {
        mut table,
        boards,
        chamber,
    } = devices;
    let info = table.connect().await.map_err(device_err)?;
    let mut links = Vec::new();
    for (i, mut b) in boards.into_iter().enumerate() {
        let port = b.port().to_string();
        let id = b.identify().await.map_err(device_err)?;
        reports::calfile::validate_serial(&id.serial).map_err(|e| {
            anyhow!(
                "board on {port} reports serial {:?}, which cannot name its calibration files: {e}",
                id.serial
            )
        })?;
        if let Some(want) = cfg.boards.get(i).and_then(|b| b.serial.as_ref())
            && *want != id.serial
        {
            bail!(
                "board on {port} is {} but station.toml expects {want}: mount the right board or fix board[{i}].serial",
                id.serial
            );
        }
        if links
            .iter()
            .any(|l: &BoardLink| l.identity.serial == id.serial)
        {
            bail!(
                "two boards report the same serial {}: check the ports in station.toml",
                id.serial
            );
        }
        if id.chips != cfg.array.chips {
            bail!(
                "board {} on {port} has {} chips; this station calibrates boards of {} (array.chips)",
                id.serial,
                id.chips,
                cfg.array.chips
            );
        }
        let _ = b.stop().await;
        b.set_rate(cfg.array.rate_hz).await.map_err(device_err)?;
        b.set_range(cfg.array.gyro_range_dps, cfg.array.accel_range_g)
            .await
            .map_err(device_err)?;
        let conf = b.config().await.map_err(device_err)?;
        let geometry = b.geometry(id.chips).await.map_err(device_err)?;
        check_geometry(&geometry, &id.serial)?;
        links.push(BoardLink {
            source: b,
            identity: id,
            config: conf,
            geometry,
        });
    }
    Ok(Connected {
        table,
        info,
        links,
        chamber,
    })
}

fn device_err(e: DeviceError) -> anyhow::Error {
    let hint = e.hint();
    anyhow!("{e} (hint: {hint})")
}

/// A board's geometry must be a real layout: distinct positions on a board,
/// proper axis maps (checked when parsed).
pub fn check_geometry(g: &BoardGeometry, serial: &str) -> Result<()> {
    for (i, c) in g.chips.iter().enumerate() {
        if c.index != i {
            bail!(
                "board {serial}: GEOM? reply for chip {i} names chip {}",
                c.index
            );
        }
        if c.pos_m.norm() > 0.25 || !c.pos_m.iter().all(|v| v.is_finite()) {
            bail!(
                "board {serial}: chip {i} position {:?} mm is not on the board",
                c.pos_m * 1e3
            );
        }
        for o in &g.chips[..i] {
            if (o.pos_m - c.pos_m).norm() < 1e-4 {
                bail!(
                    "board {serial}: chips {} and {i} report the same position",
                    o.index
                );
            }
        }
    }
    Ok(())
}

/// Capture about a second at the current (still) table angles and check that
/// every chip is alive and gravity is where the table says it must be.
pub async fn check_mounting(
    links: &mut [BoardLink],
    table: &mut dyn Turntable,
    geom: &TableGeometry,
) -> Result<Vec<String>> {
    let st = table.state().await.map_err(device_err)?;
    let up_b = geom.c_t_b(&st.pos_deg()).inverse() * Vector3::z();
    let mut warnings = Vec::new();
    for l in links.iter_mut() {
        l.source.start().await.map_err(device_err)?;
        let mut batch = Batch::default();
        let need = (l.config.rate_hz as usize).max(50);
        let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
        while batch.frames.len() < need && tokio::time::Instant::now() < deadline {
            l.source
                .read(&mut batch, Duration::from_millis(200))
                .await
                .map_err(device_err)?;
        }
        l.source.stop().await.map_err(device_err)?;
        let serial = &l.identity.serial;
        if batch.frames.len() < need / 2 {
            bail!(
                "board {serial} on {}: only {} frames in 3 s after START: check the link",
                l.source.port(),
                batch.frames.len()
            );
        }
        let mut sum = Vector3::zeros();
        let mut n = 0usize;
        for (i, chip) in l.geometry.chips.iter().enumerate() {
            let c_b_c = chip.axes.chip_to_board();
            let valid: Vec<_> = batch.frames.iter().filter(|f| f.chip_valid(i)).collect();
            let constant = valid.windows(2).all(|w| w[0].chips[i] == w[1].chips[i]);
            if valid.len() * 2 < batch.frames.len() || constant {
                warnings.push(format!(
                    "board {serial} chip {i} is not answering ({} of {} samples valid{}): it will fail calibration",
                    valid.len(),
                    batch.frames.len(),
                    if constant && !valid.is_empty() { ", output constant" } else { "" }
                ));
                continue;
            }
            for f in valid {
                sum += c_b_c * l.config.to_physical(&f.chips[i]).accel_mps2;
                n += 1;
            }
        }
        if n == 0 {
            bail!("board {serial}: no chip delivers data; check the board's power");
        }
        let f = sum / n as f64;
        let angle = f.angle(&up_b).to_degrees();
        if angle > 25.0 {
            let seen = SignedAxis::nearest(&f);
            let want = SignedAxis::nearest(&up_b);
            bail!(
                "board {serial} is mounted wrong: gravity is on board {seen} but at the table's angles it must be on board {want} ({angle:.0} deg off); the board is upside down or rotated on the fixture: remount it (board z up, board x along the platform's x) and start again"
            );
        }
        if (f.norm() - 9.8).abs() > 1.0 {
            warnings.push(format!(
                "board {serial}: mean specific force {:.2} m/s^2 is far from 1 g",
                f.norm()
            ));
        }
    }
    Ok(warnings)
}

/// What [`EngineSink`] needs per board.
pub struct BoardRun {
    pub serial: String,
    pub config: ArrayConfig,
    pub geometry: BoardGeometry,
    pub capture: Capture,
    pub sync_count_before: u32,
}

/// Persists finished steps and checks their data on every board.
pub struct EngineSink<'a> {
    pub run_dir: &'a RunDir,
    pub boards: &'a [BoardRun],
    pub session: u32,
    /// Every step run in this session so far, repeated attempts too: their
    /// marks number the session's SYNC pulses.
    pub session_records: Vec<StepRecord>,
    pub cfg: &'a StationConfig,
    pub ui: mpsc::Sender<UiEvent>,
    pub operator: Option<OperatorHook>,
}

#[async_trait]
impl StepSink for EngineSink<'_> {
    async fn operator_step(
        &mut self,
        step: &procedures::plan::Step,
        instruction: &str,
        fixture_rpy_deg: [f64; 3],
    ) -> Result<(), ExecError> {
        let Some(hook) = self.operator.clone() else {
            return Err(ExecError::Sink {
                step: step.name.clone(),
                detail: format!(
                    "needs an operator ({instruction}); run with the terminal UI to be asked"
                ),
            });
        };
        let _ = self
            .ui
            .send(UiEvent::Log(format!(
                "operator step '{}': {instruction}",
                step.name
            )))
            .await;
        hook(instruction.to_string(), fixture_rpy_deg)
            .await
            .map_err(|detail| ExecError::Sink {
                step: step.name.clone(),
                detail,
            })
    }

    /// A chamber step has no frames to check (the table parked, no marks;
    /// the soak is judged from the chips' temperatures as they arrive):
    /// its frames are retired as they come, however long it soaks.
    fn step_started(&mut self, step: &Step, _attempt: u32) {
        if matches!(step.action, StepAction::Chamber(_)) {
            for b in self.boards {
                b.capture.state.lock().expect("capture").rolling = Some(keep_frames(&b.config));
            }
        }
    }

    async fn step_done(&mut self, record: &StepRecord) -> Result<Quality, ExecError> {
        let sink_err = |detail: String| ExecError::Sink {
            step: record.name.clone(),
            detail,
        };
        for b in self.boards {
            b.capture
                .flush()
                .await
                .map_err(|e| sink_err(format!("{e:#}")))?;
            if let Some(e) = b.capture.state.lock().expect("capture").error.clone() {
                return Err(ExecError::Device {
                    step: record.name.clone(),
                    source: e,
                });
            }
        }
        self.session_records.push(record.clone());
        let mut reasons = Vec::new();
        for b in self.boards {
            let mut state = b.capture.state.lock().expect("capture");
            state.rolling = None;
            let clock = quality::step_clock(
                record,
                &self.session_records,
                &state.frames,
                b.sync_count_before,
            );
            // A chamber step has no data of its own to check (the table
            // parked, no marks: the soak was judged from the frames).
            let chamber = matches!(record.kind, procedures::timeline::StepKind::Chamber { .. });
            let checked = if chamber {
                Ok(())
            } else {
                quality::check_step(
                    record,
                    clock,
                    &b.config,
                    &b.geometry,
                    &self.cfg.quality,
                    &b.serial,
                )
            };
            let checked = checked.and_then(|()| {
                quality::solve_check(
                    record,
                    &self.session_records,
                    &state.frames,
                    b.sync_count_before,
                    &b.config,
                    &b.geometry,
                    self.cfg,
                    &b.serial,
                )
            });
            if let Err(r) = checked {
                reasons.push(r);
            }
            // This step's frames are checked; later steps start after them.
            state.retire(keep_frames(&b.config));
        }
        let accepted = reasons.is_empty();
        let reason = (!accepted).then(|| reasons.join("; "));
        self.run_dir
            .append_step(&TimelineLine {
                record: record.clone(),
                accepted,
                reason: reason.clone(),
            })
            .map_err(|e| sink_err(format!("{e:#}")))?;
        if !accepted {
            let _ = self.ui.try_send(UiEvent::Warning(format!(
                "step '{}' repeated: {}",
                record.name,
                reason.clone().unwrap_or_default()
            )));
            return Ok(Quality::Repeat(reason.unwrap_or_default()));
        }
        Ok(Quality::Accept)
    }
}

/// The frames a retire keeps after the last one checked: two seconds'.
fn keep_frames(config: &ArrayConfig) -> usize {
    2 * config.rate_hz.max(1) as usize
}

/// Operator abort and other stop requests, shared with the UI and signals.
#[derive(Clone)]
pub struct StopControl {
    /// Cancelled on an operator abort (key, Ctrl-C, SIGTERM).
    pub operator: CancellationToken,
    /// Cancelled when a board's link dies.
    pub link_failed: CancellationToken,
    pub abort_switch: Arc<Mutex<Option<Arc<dyn procedures::device::AbortSwitch>>>>,
    /// Who does operator steps (none: such a step stops the run).
    pub operator_hook: Arc<Mutex<Option<OperatorHook>>>,
    /// Who may clear a latched table fault before a resume (none: nobody,
    /// the resume stops and says how to clear it).
    pub fault_clear: Arc<Mutex<Option<FaultClearHook>>>,
}

/// Asked with the latched faults in words; answers who cleared them
/// (`"the operator (--clear-faults)"`), or `None` when the operator declines.
pub type FaultClearHook =
    Arc<dyn Fn(String) -> futures::future::BoxFuture<'static, Option<String>> + Send + Sync>;

impl Default for StopControl {
    fn default() -> Self {
        StopControl {
            operator: CancellationToken::new(),
            link_failed: CancellationToken::new(),
            abort_switch: Arc::new(Mutex::new(None)),
            operator_hook: Arc::new(Mutex::new(None)),
            fault_clear: Arc::new(Mutex::new(None)),
        }
    }
}

impl StopControl {
    /// Operator abort: the abort byte goes out now, then the executor stops.
    pub fn abort(&self) {
        if let Some(sw) = self.abort_switch.lock().expect("abort switch").as_ref() {
            sw.abort_now();
        }
        self.operator.cancel();
    }
}

/// Describe a failed run for people: the cause chain plus what to do.
/// `chamber`: the port of a thermal run's chamber (a stop it caused is
/// said to be the chamber's, with the chamber's remedy).
pub fn describe_exec_error(
    e: &ExecError,
    boards: &[BoardRun],
    stop: &StopControl,
    safe: bool,
    chamber: Option<&str>,
) -> anyhow::Error {
    let state = if safe {
        "the table is stopped and disarmed"
    } else {
        "THE TABLE COULD NOT BE CONFIRMED STOPPED: check it before approaching"
    };
    // The operator's abort may reach the executor as the table's own
    // `! ABORTED` before the cancellation does: either way it was the operator.
    if stop.operator.is_cancelled() {
        let step = e.step().to_string();
        return anyhow!("step '{step}': operator abort: the abort byte went out at once").context(
            format!(
                "run stopped; {state} (hint: resume with `station resume <run-dir>` when ready)"
            ),
        );
    }
    if let ExecError::Aborted { step } = e
        && stop.link_failed.is_cancelled()
    {
        for b in boards {
            if let Some(err) = b.capture.state.lock().expect("capture").error.clone() {
                let hint = err.hint();
                return anyhow::Error::new(err).context(format!(
                    "step '{step}': the array link failed; {state} (hint: {hint})"
                ));
            }
        }
    }
    if let Some((port, (what, hint))) =
        chamber.and_then(|port| Some((port, crate::session::chamber::chamber_stop(e, port)?)))
    {
        return anyhow!("{e}").context(format!(
            "run stopped by the chamber on {port}: {what}; {state} (hint: {hint})"
        ));
    }
    let hint = e.hint();
    anyhow!("{e}").context(format!("run stopped; {state} (hint: {hint})"))
}

/// The chamber's part of one [`execute`] of a thermal run.
pub struct ThermalPart<'a> {
    pub link: &'a mut ChamberLink,
    pub thermometer: Arc<FrameThermometer>,
    /// The chamber's and chips' temperatures during the soaks go here.
    pub trace: Arc<Mutex<ChamberTrace>>,
    /// The last part of the run: on success the chamber goes to its safe
    /// state too (between parts it holds its temperature).
    pub last: bool,
}

/// Run `steps[start..]` with captures going; forwards executor events to
/// the UI (and, in a thermal run, the soaks' temperatures to the trace).
#[allow(clippy::too_many_arguments)]
pub async fn execute(
    table: &mut dyn Turntable,
    axes: usize,
    steps: &[Step],
    todo: &[usize],
    session: u32,
    boards: &[BoardRun],
    run_dir: &RunDir,
    cfg: &StationConfig,
    ui: &mpsc::Sender<UiEvent>,
    stop: &StopControl,
    prior_session_records: Vec<StepRecord>,
    thermal: Option<ThermalPart<'_>>,
) -> Result<()> {
    let (etx, mut erx) = mpsc::channel::<ExecEvent>(256);
    let ui2 = ui.clone();
    let trace = thermal
        .as_ref()
        .map(|t| (t.trace.clone(), t.thermometer.clone()));
    let health_boards: Vec<HealthSource> = boards
        .iter()
        .map(|b| (b.serial.clone(), b.config, b.capture.state.clone()))
        .collect();
    let forward = tokio::spawn(async move {
        let mut n = 0u64;
        while let Some(ev) = erx.recv().await {
            n += 1;
            // Health with every table update (4-5 Hz of run time).
            if matches!(ev, ExecEvent::Table { .. }) && n.is_multiple_of(2) {
                let _ = ui2.try_send(UiEvent::Health(health_snapshot(&health_boards)));
            }
            if let (
                ExecEvent::Chamber {
                    air_c, setpoint_c, ..
                },
                Some((trace, thermometer)),
            ) = (&ev, &trace)
            {
                let chips = thermometer.per_board();
                trace
                    .lock()
                    .expect("chamber trace")
                    .push(*air_c, *setpoint_c, chips);
            }
            if ui2.send(UiEvent::Exec(ev)).await.is_err() {
                break;
            }
        }
    });
    // Either stop request cancels the executor.
    let cancel = CancellationToken::new();
    let (c1, op, lf) = (
        cancel.clone(),
        stop.operator.clone(),
        stop.link_failed.clone(),
    );
    let watcher = tokio::spawn(async move {
        tokio::select! {
            _ = op.cancelled() => {}
            _ = lf.cancelled() => {}
        }
        c1.cancel();
    });
    let opts = ExecOptions {
        poll: Duration::from_millis((cfg.turntable.watchdog_ms as u64 / 4).clamp(50, 250)),
        move_profile: cfg.plan.move_profile,
        max_repeats: cfg.quality.max_repeats,
        ..ExecOptions::default()
    };
    let mut sink = EngineSink {
        run_dir,
        boards,
        session,
        session_records: prior_session_records,
        cfg,
        ui: ui.clone(),
        operator: stop.operator_hook.lock().expect("operator hook").clone(),
    };
    let chamber_port = thermal.as_ref().map(|t| t.link.chamber.port().to_string());
    let (last, mut link, thermometer) = match thermal {
        Some(t) => (t.last, Some(t.link), Some(t.thermometer)),
        None => (false, None, None),
    };
    let (result, safe, chamber_safe) = {
        let mut exec = Executor::new(table, axes, etx, cancel.clone(), opts);
        if let (Some(link), Some(thermometer)) = (link.as_deref_mut(), thermometer) {
            exec = exec.with_chamber(ThermalRig {
                chamber: link.chamber.as_mut(),
                thermometer,
                safe_setpoint_c: link.safe_setpoint_c,
            });
        }
        let mut r = exec.run_steps(steps, todo, session, &mut sink).await;
        if r.is_ok() && last {
            r = exec.finish_chamber().await.map_err(|e| ExecError::Device {
                step: "the chamber's safe state".into(),
                source: e,
            });
        }
        let chamber_safe = exec.chamber_made_safe();
        (r, exec.table_made_safe().unwrap_or(false), chamber_safe)
    };
    if let Some(link) = link {
        link.made_safe = chamber_safe == Some(true);
    }
    // A step that stopped before it was done leaves nothing to roll.
    for b in boards {
        b.capture.state.lock().expect("capture").rolling = None;
    }
    watcher.abort();
    let _ = forward.await;
    for b in boards {
        b.capture.flush().await.ok();
    }
    result.map_err(|e| {
        let e = describe_exec_error(&e, boards, stop, safe, chamber_port.as_deref());
        match chamber_safe {
            Some(true) => e.context("the chamber is in its safe state"),
            Some(false) => e.context(
                "THE CHAMBER COULD NOT BE PUT IN ITS SAFE STATE: set it to standby at its panel",
            ),
            None => e,
        }
    })
}

/// A board's name, scales and live capture state.
pub type HealthSource = (
    String,
    ArrayConfig,
    Arc<Mutex<crate::session::capture::CaptureState>>,
);

pub fn health_snapshot(boards: &[HealthSource]) -> Vec<BoardHealth> {
    boards
        .iter()
        .enumerate()
        .map(|(i, (serial, cfg, st))| {
            let s = st.lock().expect("capture");
            BoardHealth {
                board: i,
                serial: serial.clone(),
                counters: s.counters,
                chips: s
                    .chips
                    .iter()
                    .map(|c| {
                        let t = c.last_temp_raw as f64 / cfg.temp_lsb_per_c + cfg.temp_offset_c;
                        (c.valid, c.invalid, c.saturated, t)
                    })
                    .collect(),
                frames: s.frames_received as usize,
                held_frames: s.frames.len(),
                held_bytes: s.held_bytes(),
            }
        })
        .collect()
}

/// First step index without an accepted record.
pub fn resume_point(steps: &[Step], lines: &[TimelineLine]) -> usize {
    let done = accepted_records(lines);
    steps
        .iter()
        .position(|s| !done.iter().any(|r| r.index == s.index))
        .unwrap_or(steps.len())
}

/// Positions in `steps` of the steps without an accepted record, in order.
pub fn steps_to_run(steps: &[Step], lines: &[TimelineLine]) -> Vec<usize> {
    let done = accepted_records(lines);
    (0..steps.len())
        .filter(|&k| !done.iter().any(|r| r.index == steps[k].index))
        .collect()
}

/// The calibration part of the plan ends where the verification begins.
pub fn first_verify_step(steps: &[Step]) -> usize {
    steps
        .iter()
        .position(|s| s.purpose == Purpose::Verify)
        .unwrap_or(steps.len())
}

/// Build the manifest's board entries.
pub fn board_entries(links: &[BoardLink]) -> Vec<BoardEntry> {
    links
        .iter()
        .enumerate()
        .map(|(i, l)| BoardEntry {
            index: i,
            port: l.source.port().to_string(),
            serial: l.identity.serial.clone(),
            model: l.identity.model.clone(),
            firmware: l.identity.firmware.clone(),
            part: l.identity.part.clone(),
            config: ArrayConfigEntry::from(&l.config),
            geometry: BoardEntry::geometry_entries(&l.geometry),
        })
        .collect()
}

/// Start every board streaming and its capture into this session's files.
pub async fn start_captures(
    links: Vec<BoardLink>,
    run_dir: &RunDir,
    session: u32,
    stop: &StopControl,
) -> Result<Vec<BoardRun>> {
    let mut out = Vec::new();
    for mut l in links {
        l.source.start().await.map_err(device_err)?;
        let serial = l.identity.serial.clone();
        let cap = Capture::start(
            l.source,
            &run_dir.capture_path(&serial, session),
            stop.link_failed.clone(),
        )?;
        out.push(BoardRun {
            serial,
            config: l.config,
            geometry: l.geometry,
            capture: cap,
            sync_count_before: 0,
        });
    }
    // The MARK-to-pulse pairing needs each board's pulse count before the
    // first MARK: wait for a frame from every board.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    for b in out.iter_mut() {
        loop {
            if let Some(c) = b.capture.state.lock().expect("capture").last_sync_count() {
                b.sync_count_before = c;
                break;
            }
            if tokio::time::Instant::now() > deadline {
                bail!("board {} sends no frames after START", b.serial);
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    Ok(out)
}

/// The manifest's new session entry.
pub fn session_entry(session: u32, boards: &[BoardRun]) -> SessionEntry {
    SessionEntry {
        session,
        started_utc: reports::utc_now(),
        sync_count_before: boards.iter().map(|b| b.sync_count_before).collect(),
    }
}

/// Resolve the plan for this table and these boards (before any motion);
/// `thermal_start_c`: the thermal plan (`[plan.thermal]`, checked against
/// `[chamber]`), its first ramp from where the chamber is now, degC.
pub fn resolve_plan(
    cfg: &StationConfig,
    info: &TableInfo,
    links: &[BoardLink],
    thermal_start_c: Option<f64>,
) -> Result<Vec<Step>> {
    let gyro_fs = links
        .iter()
        .map(|l| l.config.gyro_fs_dps)
        .fold(f64::INFINITY, f64::min);
    let limits = PlanLimits {
        table: Some(info.clone()),
        gyro_fs_dps: if gyro_fs.is_finite() {
            gyro_fs
        } else {
            cfg.array.gyro_range_dps as f64
        },
    };
    if let Some(start_c) = thermal_start_c {
        return cfg
            .thermal_steps(false, &limits, start_c)
            .map_err(|e| anyhow!("{e}").context("the thermal plan cannot run; nothing has moved"));
    }
    cfg.plan
        .resolve(&cfg.turntable.geometry(), &limits)
        .map_err(|e| anyhow!("{e}").context("the plan cannot run on this table; nothing has moved"))
}

/// A new manifest for a fresh run.
pub fn new_manifest(
    cfg: &StationConfig,
    info: &TableInfo,
    links: &[BoardLink],
    sim: Option<SimSpec>,
) -> Manifest {
    Manifest {
        schema_version: crate::session::rundir::MANIFEST_SCHEMA,
        software_version: env!("CARGO_PKG_VERSION").into(),
        station_id: cfg.station_id.clone(),
        operator: cfg.operator.clone(),
        created_utc: reports::utc_now(),
        table_identity: info.identity.clone(),
        sim,
        boards: board_entries(links),
        sessions: Vec::new(),
        finished: false,
        verify_only: false,
        fault_clears: Vec::new(),
        config: cfg.clone(),
    }
}

pub fn context_run_dir<T>(r: Result<T>, run_dir: &RunDir) -> Result<T> {
    r.with_context(|| format!("run directory: {}", run_dir.path.display()))
}
