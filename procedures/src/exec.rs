//! The step executor: runs resolved plan steps on a [`Turntable`] while the
//! boards stream, records the [`timeline`](crate::timeline), emits progress
//! events, honours cancellation and always leaves the table stopped and safe.
//!
//! [`Turntable`]: crate::device::Turntable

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
    Warning(String),
    Log(String),
}

use crate::device::{DeviceError, Mark, Profile, TableEvent, TableSnapshot, Turntable};
use crate::kinematics::wrap180;
use crate::plan::{MoveProfile, Step, StepAction, profile_duration_s};
use crate::timeline::{MarkLabel, TableSample};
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
}

impl Default for ExecOptions {
    fn default() -> Self {
        ExecOptions {
            poll: Duration::from_millis(200),
            move_profile: MoveProfile::default(),
            max_repeats: 2,
            move_slack: Duration::from_secs(15),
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
}

enum Wait {
    /// Wait until this axis has arrived: its motion-done event, or a state
    /// that shows it in position and still.
    Arrive(u8),
    /// Just hold still.
    Still,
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
        }
    }

    /// After [`Executor::run`]: whether the table was confirmed stopped and
    /// disarmed on the way out.
    pub fn table_made_safe(&self) -> Option<bool> {
        self.safe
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
                std::panic::resume_unwind(panic);
            }
        };
        let operator = matches!(result, Err(ExecError::Aborted { .. }));
        let silent =
            matches!(&result, Err(ExecError::Device { source, .. }) if source.is_silence());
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

    async fn mark(
        &mut self,
        step: &str,
        label: MarkLabel,
        marks: &mut Vec<(MarkLabel, Mark)>,
    ) -> Result<(), ExecError> {
        let m = self.table.time_mark().await.map_err(Self::dev(step))?;
        marks.push((label, m));
        Ok(())
    }

    /// Poll the state and events for `dur` (Wait::Still) or until the axis arrives.
    async fn hold(
        &mut self,
        step: &Step,
        wait: Wait,
        dur: Duration,
        samples: &mut Vec<TableSample>,
        progress: (f64, f64),
        step_t0: Instant,
    ) -> Result<(), ExecError> {
        let name = step.name.as_str();
        let t0 = Instant::now();
        let deadline = t0 + dur;
        let mut next_poll = t0;
        loop {
            // Events first: a fault must stop the step at once.
            loop {
                match self.table_events.try_recv() {
                    Ok(ev) => {
                        if let Some(err) = ev.error(self.table.port()) {
                            return Err(Self::dev(name)(err));
                        }
                        if let (Wait::Arrive(axis), TableEvent::MotionDone { axis: a }) =
                            (&wait, &ev)
                            && a == axis
                        {
                            return Ok(());
                        }
                    }
                    Err(broadcast::error::TryRecvError::Lagged(_)) => continue,
                    Err(_) => break,
                }
            }
            let now = Instant::now();
            if matches!(wait, Wait::Still) && now >= deadline {
                return Ok(());
            }
            if let Wait::Arrive(axis) = wait
                && now >= deadline
            {
                return Err(ExecError::MoveTimeout {
                    step: name.into(),
                    axis,
                    limit_s: dur.as_secs_f64(),
                });
            }
            if now >= next_poll {
                let st = self.table.state().await.map_err(Self::dev(name))?;
                if let Some(err) = st.error(self.table.port()) {
                    return Err(Self::dev(name)(err));
                }
                samples.push(TableSample {
                    t_ms: st.t_ms,
                    pos_deg: st.pos_deg(),
                    rate_dps: st.rate_dps(),
                });
                let moving = st.moving();
                self.emit(ExecEvent::Table {
                    pos_deg: st.pos_deg(),
                    rate_dps: st.rate_dps(),
                    moving,
                });
                let elapsed = (Instant::now() - step_t0).as_secs_f64();
                let (p0, span) = progress;
                let frac = match wait {
                    Wait::Still => {
                        p0 + span
                            * ((now - t0).as_secs_f64() / dur.as_secs_f64().max(1e-9)).min(1.0)
                    }
                    Wait::Arrive(_) => p0,
                };
                self.emit(ExecEvent::StepProgress {
                    index: step.index,
                    fraction: frac.clamp(0.0, 1.0),
                    elapsed_s: elapsed,
                });
                // The motion-done event can race with a poll that already
                // shows the axis in position (and a make may have no such event).
                if let Wait::Arrive(axis) = wait
                    && let Some(a) = st.axes.get(axis as usize - 1)
                    && a.in_position
                    && !a.moving
                    && (now - t0) > Duration::from_millis(100)
                {
                    self.last = Some(st);
                    return Ok(());
                }
                self.last = Some(st);
                next_poll = now + self.opts.poll;
            }
            let until = if matches!(wait, Wait::Still) {
                next_poll.min(deadline)
            } else {
                next_poll
            };
            tokio::select! {
                _ = self.cancel.cancelled() => {
                    return Err(ExecError::Aborted { step: name.into() });
                }
                ev = self.table_events.recv() => {
                    match ev {
                        Ok(ev) => {
                            if let Some(err) = ev.error(self.table.port()) {
                                return Err(Self::dev(name)(err));
                            }
                            if let (Wait::Arrive(axis), TableEvent::MotionDone { axis: a }) = (&wait, &ev)
                                && *a == *axis
                            {
                                return Ok(());
                            }
                        }
                        Err(broadcast::error::RecvError::Lagged(_)) => {}
                        Err(broadcast::error::RecvError::Closed) => {
                            return Err(Self::dev(name)(DeviceError::LinkLost {
                                port: self.table.port().into(),
                                reason: "event stream closed".into(),
                            }));
                        }
                    }
                }
                _ = tokio::time::sleep_until(until) => {}
            }
        }
    }

    /// Move every axis to `target` (shortest way on continuous axes).
    async fn move_to(
        &mut self,
        step: &Step,
        target: &[f64; 3],
        samples: &mut Vec<TableSample>,
        step_t0: Instant,
    ) -> Result<(), ExecError> {
        let name = step.name.clone();
        let current = match &self.last {
            Some(s) => s.pos_deg(),
            None => self
                .table
                .state()
                .await
                .map_err(Self::dev(&name))?
                .pos_deg(),
        };
        let prof = self.opts.move_profile;
        for axis in 1..=self.axes as u8 {
            let k = axis as usize - 1;
            let delta = wrap180(target[k] - current[k]);
            if delta.abs() < 1e-4 {
                continue;
            }
            self.drain_events(&name)?;
            let profile = Profile {
                rate_dps: prof.vel_dps,
                acc_dps2: prof.acc_dps2,
            };
            self.table
                .move_to(axis, current[k] + delta, profile)
                .await
                .map_err(Self::dev(&name))?;
            let limit =
                Duration::from_secs_f64(profile_duration_s(delta, prof.vel_dps, prof.acc_dps2))
                    + self.opts.move_slack;
            self.hold(
                step,
                Wait::Arrive(axis),
                limit,
                samples,
                (0.0, 0.0),
                step_t0,
            )
            .await?;
        }
        Ok(())
    }

    fn drain_events(&mut self, step: &str) -> Result<(), ExecError> {
        loop {
            match self.table_events.try_recv() {
                Ok(ev) => {
                    if let Some(err) = ev.error(self.table.port()) {
                        return Err(Self::dev(step)(err));
                    }
                }
                Err(broadcast::error::TryRecvError::Lagged(_)) => continue,
                Err(_) => return Ok(()),
            }
        }
    }

    async fn run_step(
        &mut self,
        step: &Step,
        session: u32,
        attempt: u32,
    ) -> Result<StepRecord, ExecError> {
        if self.cancel.is_cancelled() {
            return Err(ExecError::Aborted {
                step: step.name.clone(),
            });
        }
        self.emit(ExecEvent::StepStarted {
            index: step.index,
            name: step.name.clone(),
            attempt,
        });
        let t0 = Instant::now();
        let mut marks = Vec::new();
        let mut samples = Vec::new();
        let secs = Duration::from_secs_f64;
        match &step.action {
            StepAction::Still {
                angles_deg,
                settle_s,
                dwell_s,
                ..
            } => {
                self.move_to(step, angles_deg, &mut samples, t0).await?;
                let total = (settle_s + dwell_s).max(1e-9);
                self.hold(
                    step,
                    Wait::Still,
                    secs(*settle_s),
                    &mut samples,
                    (0.0, settle_s / total),
                    t0,
                )
                .await?;
                self.mark(&step.name, MarkLabel::StepStart, &mut marks)
                    .await?;
                self.hold(
                    step,
                    Wait::Still,
                    secs(*dwell_s),
                    &mut samples,
                    (settle_s / total, dwell_s / total),
                    t0,
                )
                .await?;
                self.mark(&step.name, MarkLabel::StepEnd, &mut marks)
                    .await?;
            }
            StepAction::Rotation {
                table_axis,
                table_angle_deg,
                rate_dps,
                acc_dps2,
                start_angles_deg,
                still_before_s,
                still_after_s,
                ..
            } => {
                self.move_to(step, start_angles_deg, &mut samples, t0)
                    .await?;
                let motion_s = profile_duration_s(*table_angle_deg, *rate_dps, *acc_dps2);
                let total = still_before_s + still_after_s + motion_s;
                self.mark(&step.name, MarkLabel::StepStart, &mut marks)
                    .await?;
                self.hold(
                    step,
                    Wait::Still,
                    secs(*still_before_s),
                    &mut samples,
                    (0.0, still_before_s / total),
                    t0,
                )
                .await?;
                self.drain_events(&step.name)?;
                self.mark(&step.name, MarkLabel::MotionStart, &mut marks)
                    .await?;
                let profile = Profile {
                    rate_dps: *rate_dps,
                    acc_dps2: *acc_dps2,
                };
                self.table
                    .turn_by(*table_axis, *table_angle_deg, profile)
                    .await
                    .map_err(Self::dev(&step.name))?;
                self.hold(
                    step,
                    Wait::Arrive(*table_axis),
                    secs(motion_s) + self.opts.move_slack,
                    &mut samples,
                    (still_before_s / total, 0.0),
                    t0,
                )
                .await?;
                self.mark(&step.name, MarkLabel::MotionEnd, &mut marks)
                    .await?;
                self.hold(
                    step,
                    Wait::Still,
                    secs(*still_after_s),
                    &mut samples,
                    ((still_before_s + motion_s) / total, still_after_s / total),
                    t0,
                )
                .await?;
                self.mark(&step.name, MarkLabel::StepEnd, &mut marks)
                    .await?;
            }
            StepAction::Operator { instruction, .. } => {
                self.emit(ExecEvent::Log(format!("operator: {instruction} (done)")));
            }
        }
        self.emit(ExecEvent::StepProgress {
            index: step.index,
            fraction: 1.0,
            elapsed_s: (Instant::now() - t0).as_secs_f64(),
        });
        Ok(StepRecord {
            index: step.index,
            name: step.name.clone(),
            purpose: step.purpose,
            kind: step.record_kind(),
            session,
            attempt,
            marks,
            samples,
        })
    }
}
