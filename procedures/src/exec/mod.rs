//! The step executor: runs resolved plan steps on a [`Turntable`] while the
//! boards stream, records the [`timeline`](crate::timeline), emits progress
//! events, honours cancellation and always leaves the table stopped and safe.
//! In a thermal run ([`Executor::with_chamber`]) it drives the chamber too:
//! a chamber step ramps to its temperature point and soaks until the chips
//! are stable, the chamber is watched during every step, and every way out
//! but success also puts the chamber in its safe state.
//!
//! - this module: the events, options, errors, the sink, and the run with
//!   its way out;
//! - [`table`]: moves, holds and the calibration steps;
//! - [`chamber`]: chamber steps, the soak ([`SoakJudge`]) and the
//!   chamber's safe state.
//!
//! [`Turntable`]: crate::device::Turntable

mod chamber;
mod table;

pub use chamber::{CHAMBER_SAFE_LIMIT, SoakJudge, ThermalRig};

use crate::timeline::StepRecord;

/// Progress and state the executor reports (on a bounded channel).
#[derive(Debug, Clone, PartialEq)]
pub enum ExecEvent {
    /// The plan is about to run: every step's name and nominal duration, s;
    /// the steps before `start` were done before (an earlier part of the
    /// run, or the session a resume continues).
    PlanStarted {
        steps: Vec<(String, f64)>,
        start: usize,
    },
    StepStarted {
        index: usize,
        name: String,
        attempt: u32,
    },
    /// Fraction 0..1 of the step done, and elapsed seconds in it.
    StepProgress {
        index: usize,
        fraction: f64,
        elapsed_s: f64,
    },
    StepFinished {
        index: usize,
        record: Box<StepRecord>,
    },
    /// A step failed a quality check and will be repeated.
    StepRepeated {
        index: usize,
        reason: String,
    },
    /// Live table state (deg, deg/s, axis number - 1).
    Table {
        pos_deg: [f64; 3],
        rate_dps: [f64; 3],
        moving: bool,
    },
    /// The chamber during a soak: its air and set point, the chips'
    /// lowest and highest temperature now and the largest move of any chip
    /// over the `stable_s` seconds the soak has been judged over, degC.
    Chamber {
        index: usize,
        air_c: f64,
        setpoint_c: f64,
        chips_c: Option<(f64, f64)>,
        spread_c: Option<f64>,
        stable_s: f64,
    },
    Warning(String),
    Log(String),
}

use crate::device::{DeviceError, TableEvent, TableSnapshot, Turntable};
use crate::plan::{MoveProfile, Step, StepAction};
use async_trait::async_trait;
use futures::FutureExt;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// How long the executor keeps trying to confirm the stop of a table that
/// stopped answering before it gives up and says so.
pub const SILENT_GIVE_UP: Duration = Duration::from_secs(3);
/// Bound on bringing an answering table to rest and disarming it (the abort
/// ramp from the fastest rate takes about 2 s).
pub const SAFE_OUT_LIMIT: Duration = Duration::from_secs(30);

/// How the executor paces itself.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecOptions {
    /// State poll period (a quarter of the table's keep-alive or less).
    pub poll: Duration,
    /// Profile for moves between poses.
    pub move_profile: MoveProfile,
    /// How often a step may be repeated after failing its quality check.
    pub max_repeats: u32,
    /// Extra time allowed beyond a move's nominal duration before it is an error.
    pub move_slack: Duration,
    /// How often the chamber is polled during calibration steps (during a
    /// soak: every second).
    pub chamber_poll: Duration,
}

impl Default for ExecOptions {
    fn default() -> Self {
        ExecOptions {
            poll: Duration::from_millis(200),
            move_profile: MoveProfile::default(),
            max_repeats: 2,
            move_slack: Duration::from_secs(15),
            chamber_poll: Duration::from_secs(5),
        }
    }
}

/// The quality verdict on a finished step's data.
#[derive(Debug, Clone, PartialEq)]
pub enum Quality {
    Accept,
    /// Repeat the step, for this reason.
    Repeat(String),
}

/// Where finished steps go: the station persists them and checks their data.
#[async_trait]
pub trait StepSink: Send {
    /// Called once a step's last mark is out. Persist the record, check the
    /// captured data, say whether to keep it.
    async fn step_done(&mut self, record: &StepRecord) -> Result<Quality, ExecError>;

    /// Called as each attempt of a step starts, before it asks anything of
    /// the operator, the table or the chamber: a sink that holds data per
    /// step gets ready for this one.
    /// Nothing by default.
    fn step_started(&mut self, step: &Step, attempt: u32) {
        let _ = (step, attempt);
    }

    /// An operator step (remount the board): the table is stopped and
    /// disarmed; return once the operator has done it. Without an operator
    /// (the default) the step cannot be done.
    async fn operator_step(
        &mut self,
        step: &Step,
        instruction: &str,
        fixture_rpy_deg: [f64; 3],
    ) -> Result<(), ExecError> {
        let _ = fixture_rpy_deg;
        Err(ExecError::Sink {
            step: step.name.clone(),
            detail: format!(
                "needs an operator ({instruction}); run with the terminal UI to be asked"
            ),
        })
    }
}

/// Why a run of steps stopped early. The table has been made safe before any
/// of these is returned.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    #[error("step '{step}': {source}")]
    Device {
        step: String,
        #[source]
        source: DeviceError,
    },
    #[error("step '{step}': operator abort")]
    Aborted { step: String },
    #[error("step '{step}': axis {axis} did not finish its move within {limit_s:.0} s")]
    MoveTimeout {
        step: String,
        axis: u8,
        limit_s: f64,
    },
    #[error("step '{step}' failed its quality check {attempts} times: {reason}")]
    Quality {
        step: String,
        attempts: u32,
        reason: String,
    },
    #[error("step '{step}': {detail}")]
    Sink { step: String, detail: String },
    /// The chips did not settle at a temperature point.
    #[error("step '{step}': soak failed: {detail}")]
    Soak { step: String, detail: String },
    /// The chamber does not do what the run needs (none connected, or it
    /// stopped controlling without an alarm).
    #[error("step '{step}': {detail}")]
    Chamber { step: String, detail: String },
}

impl ExecError {
    /// The step the run stopped in.
    pub fn step(&self) -> &str {
        match self {
            ExecError::Device { step, .. }
            | ExecError::Aborted { step }
            | ExecError::MoveTimeout { step, .. }
            | ExecError::Quality { step, .. }
            | ExecError::Sink { step, .. }
            | ExecError::Soak { step, .. }
            | ExecError::Chamber { step, .. } => step,
        }
    }
}

/// Runs steps on the table. Owns nothing but the table borrow: boards stream
/// on their own tasks, the [`StepSink`] sees each step as it finishes.
pub struct Executor<'a> {
    table: &'a mut dyn Turntable,
    events: mpsc::Sender<ExecEvent>,
    cancel: CancellationToken,
    opts: ExecOptions,
    table_events: broadcast::Receiver<TableEvent>,
    axes: usize,
    last: Option<TableSnapshot>,
    safe: Option<bool>,
    chamber: Option<chamber::ChamberState<'a>>,
    chamber_safe: Option<bool>,
}

impl<'a> Executor<'a> {
    pub fn new(
        table: &'a mut dyn Turntable,
        axes: usize,
        events: mpsc::Sender<ExecEvent>,
        cancel: CancellationToken,
        opts: ExecOptions,
    ) -> Self {
        let table_events = table.subscribe();
        Executor {
            table,
            events,
            cancel,
            opts,
            table_events,
            axes,
            last: None,
            safe: None,
            chamber: None,
            chamber_safe: None,
        }
    }

    /// Drive a chamber too (a thermal plan's chamber steps need one): it is
    /// watched during every step, and put in its safe state on every way
    /// out but success (then [`Executor::finish_chamber`] does it, once the
    /// last part of the run is done).
    pub fn with_chamber(mut self, rig: ThermalRig<'a>) -> Self {
        self.chamber = Some(chamber::ChamberState {
            rig,
            next_poll: Instant::now(),
            active: false,
            last: None,
            held: chamber::Held::Unknown,
        });
        self
    }

    /// After [`Executor::run`]: whether the table was confirmed stopped and
    /// disarmed on the way out.
    pub fn table_made_safe(&self) -> Option<bool> {
        self.safe
    }

    /// After a run that failed, or [`Executor::finish_chamber`]: whether
    /// the chamber was put in its safe state (`None`: no chamber, or it was
    /// left holding its point after a run that succeeded).
    pub fn chamber_made_safe(&self) -> Option<bool> {
        self.chamber_safe
    }

    /// The chamber as last polled.
    pub fn chamber_state(&self) -> Option<&crate::device::ChamberSnapshot> {
        self.chamber.as_ref().and_then(|c| c.last.as_ref())
    }

    /// The run is over: put the chamber in its safe state.
    pub async fn finish_chamber(&mut self) -> Result<(), DeviceError> {
        if self.chamber.is_none() {
            return Ok(());
        }
        let r = self.chamber_safe_out().await;
        self.chamber_safe = Some(r.is_ok());
        r
    }

    fn emit(&self, ev: ExecEvent) {
        // A UI that cannot keep up must not stall the table: drop on full.
        let _ = self.events.try_send(ev);
    }

    fn dev(step: &str) -> impl Fn(DeviceError) -> ExecError + '_ {
        move |source| match source {
            DeviceError::OperatorAbort => ExecError::Aborted { step: step.into() },
            source => ExecError::Device {
                step: step.into(),
                source,
            },
        }
    }

    /// Run `steps[start..]` of session `session`. Leaves the table stopped and
    /// disarmed at the end, on error and on cancellation.
    pub async fn run(
        &mut self,
        steps: &[Step],
        start: usize,
        session: u32,
        sink: &mut dyn StepSink,
    ) -> Result<(), ExecError> {
        let todo: Vec<usize> = (start..steps.len()).collect();
        self.run_steps(steps, &todo, session, sink).await
    }

    /// Run the steps at positions `todo` (ascending) of `steps`, in order: a
    /// resume that repeats steps whose data the solve refused runs them and
    /// the steps never run, nothing else. Leaves the table stopped and
    /// disarmed at the end, on error and on cancellation.
    pub async fn run_steps(
        &mut self,
        steps: &[Step],
        todo: &[usize],
        session: u32,
        sink: &mut dyn StepSink,
    ) -> Result<(), ExecError> {
        // A crash of a step (a panic in a driver or in the sink's checks)
        // must not leave the table turning: make it safe, then let the panic go on.
        let result = match std::panic::AssertUnwindSafe(self.run_inner(steps, todo, session, sink))
            .catch_unwind()
            .await
        {
            Ok(r) => r,
            Err(panic) => {
                let _ = self.safe_out(true, false).await;
                let _ = self.chamber_safe_out().await;
                std::panic::resume_unwind(panic);
            }
        };
        let operator = matches!(result, Err(ExecError::Aborted { .. }));
        // Only the table's silence calls for its abort byte (a silent
        // chamber is the chamber's matter).
        let silent = matches!(&result, Err(ExecError::Device { source, .. })
            if source.is_silence() && source.port() == Some(self.table.port()));
        if silent {
            // The table stopped answering while it may be moving: the abort
            // byte needs no protocol state, so it goes out now, before any
            // attempt to talk to the table, and the operator hears of it now.
            self.table.abort_switch().abort_now();
            let cause = match &result {
                Err(e) => e.to_string(),
                Ok(()) => String::new(),
            };
            self.emit(ExecEvent::Warning(format!(
                "the table is not answering ({cause}): abort sent; giving up on it within {:.0} s",
                SILENT_GIVE_UP.as_secs_f64()
            )));
        }
        let safe = self.safe_out(operator, silent).await;
        self.safe = Some(safe.is_ok());
        // The table first (it moves); then the chamber, on every way out
        // but success (a run in parts keeps its temperature between them).
        if result.is_err() && self.chamber.is_some() {
            let c = self.chamber_safe_out().await;
            self.chamber_safe = Some(c.is_ok());
            if let Err(e) = c {
                self.emit(ExecEvent::Warning(format!(
                    "the chamber could not be put in its safe state ({e}): check it at its panel"
                )));
            }
        }
        match (result, safe) {
            (Ok(()), Err(e)) => Err(ExecError::Device {
                step: "shutdown".into(),
                source: e,
            }),
            (r, Err(e)) => {
                self.emit(ExecEvent::Warning(format!(
                    "while making the table safe: {e}"
                )));
                r
            }
            (r, Ok(())) => r,
        }
    }

    /// Stop and disarm the table, bounded: a table that answers is brought
    /// to rest and disarmed (the abort ramp of a real table takes seconds);
    /// one that does not answer twice in a row, or not within
    /// [`SILENT_GIVE_UP`] once it was found silent, is given up on (its own
    /// host watchdog stops it) and the error says it could not be confirmed
    /// stopped.
    async fn safe_out(&mut self, operator: bool, silent: bool) -> Result<(), DeviceError> {
        if operator {
            self.table.abort_switch().abort_now();
        }
        let limit = if silent {
            SILENT_GIVE_UP
        } else {
            SAFE_OUT_LIMIT
        };
        let port = self.table.port().to_string();
        let table = &mut *self.table;
        let work = async move {
            let mut first_err = None;
            if let Err(e) = table.stop().await {
                first_err.get_or_insert(e);
            }
            let mut unanswered = 0;
            loop {
                match table.state().await {
                    Ok(s) if !s.moving() => break,
                    Ok(_) => unanswered = 0,
                    Err(e) => {
                        let give_up = e.is_link_lost() || e.is_silence() && unanswered >= 1;
                        unanswered += 1;
                        first_err.get_or_insert(e);
                        if give_up {
                            return Err(first_err.expect("set"));
                        }
                    }
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            if let Err(e) = table.disarm().await {
                first_err.get_or_insert(e);
            }
            match first_err {
                None => Ok(()),
                Some(e) => Err(e),
            }
        };
        match tokio::time::timeout(limit, work).await {
            Ok(r) => r,
            Err(_) => Err(DeviceError::Timeout {
                port,
                command: "stop, then state until still (confirming the stop)".into(),
                timeout_ms: limit.as_millis() as u64,
            }),
        }
    }

    async fn run_inner(
        &mut self,
        steps: &[Step],
        todo: &[usize],
        session: u32,
        sink: &mut dyn StepSink,
    ) -> Result<(), ExecError> {
        let start = todo.first().copied().unwrap_or(steps.len());
        self.emit(ExecEvent::PlanStarted {
            steps: steps
                .iter()
                .map(|s| (s.name.clone(), s.nominal_s()))
                .collect(),
            start,
        });
        let first = steps.get(start).map(|s| s.name.clone()).unwrap_or_default();
        {
            let e = Self::dev(&first);
            let st = self.table.state().await.map_err(&e)?;
            if let Some(err) = st.error(self.table.port()) {
                return Err(e(err));
            }
            self.last = Some(st);
            self.table.arm().await.map_err(&e)?;
        }
        for step in todo.iter().filter_map(|&k| steps.get(k)) {
            let mut attempt = 1;
            loop {
                sink.step_started(step, attempt);
                if let StepAction::Operator {
                    instruction,
                    fixture_rpy_deg,
                } = &step.action
                {
                    // Nobody touches a board on an armed table.
                    self.table
                        .make_safe(false)
                        .await
                        .map_err(Self::dev(&step.name))?;
                    self.emit(ExecEvent::StepStarted {
                        index: step.index,
                        name: step.name.clone(),
                        attempt,
                    });
                    sink.operator_step(step, instruction, *fixture_rpy_deg)
                        .await?;
                    self.table.arm().await.map_err(Self::dev(&step.name))?;
                }
                let record = self.run_step(step, session, attempt).await?;
                self.emit(ExecEvent::StepFinished {
                    index: step.index,
                    record: Box::new(record.clone()),
                });
                match sink.step_done(&record).await? {
                    Quality::Accept => break,
                    Quality::Repeat(reason) => {
                        if attempt > self.opts.max_repeats {
                            return Err(ExecError::Quality {
                                step: step.name.clone(),
                                attempts: attempt,
                                reason,
                            });
                        }
                        self.emit(ExecEvent::StepRepeated {
                            index: step.index,
                            reason,
                        });
                        attempt += 1;
                    }
                }
            }
        }
        Ok(())
    }
}
