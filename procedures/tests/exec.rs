//! The executor over fake devices: a fake table that moves by its profile on
//! `tokio::time` and a fake array board whose SYNC IN counts the table's
//! time marks. Every way out (success, a refusal, a device fault, a lost
//! link, an operator abort, a step the checks refuse, a crash of a step)
//! must leave the table stopped and (where it still answers) disarmed.

use async_trait::async_trait;
use procedures::device::{
    AbortSwitch, ArrayConfig, ArraySource, AxisKind, AxisLimits, AxisMode, AxisSnapshot, Batch,
    BoardIdentity, ChipRaw, DeviceError, DeviceResult, LinkCounters, MAX_CHIPS, Mark, Profile,
    SampleFrame, TableEvent, TableFault, TableInfo, TableSnapshot, Turntable,
};
use procedures::exec::{ExecError, ExecEvent, ExecOptions, Executor, Quality, StepSink};
use procedures::kinematics::TableGeometry;
use procedures::plan::{Plan, PlanLimits, Step};
use procedures::timeline::StepRecord;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, mpsc};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

const PORT: &str = "fake-table";

// ---------------------------------------------------------------- the fake table

#[derive(Debug, Clone, Copy, PartialEq)]
enum Motion {
    Still,
    /// A trapezoid from `from` to `to` that started at `t0`.
    Move {
        from: f64,
        to: f64,
        t0: Instant,
        rate_dps: f64,
        acc_dps2: f64,
    },
}

#[derive(Debug, Clone)]
struct FakeAxis {
    pos_deg: f64,
    motion: Motion,
    mode: AxisMode,
    done_sent: bool,
}

/// When the fake table misbehaves.
#[derive(Debug, Clone, Default)]
struct Knobs {
    /// Refuse the n-th turn (1-based) with this reason.
    refuse_turn: Option<(u32, String)>,
    /// Latch a drive fault on axis 1 this long after the n-th turn started.
    fault_turn: Option<(u32, Duration)>,
    /// Go silent (every call `LinkLost`) this long after the n-th turn started.
    lose_link_turn: Option<(u32, Duration)>,
    /// Panic in the n-th time mark (a crash of a step).
    panic_on_mark: Option<u32>,
}

#[derive(Debug)]
struct TableModel {
    t0: Instant,
    axes: Vec<FakeAxis>,
    armed: bool,
    faults: Vec<TableFault>,
    aborted: bool,
    marks: u32,
    turns: u32,
    /// When the link dies (every call fails from then on).
    lost_at: Option<Instant>,
    fault_at: Option<Instant>,
    fault_evented: bool,
    /// Every operation in order, for the assertions.
    log: Vec<String>,
    aborts: u32,
    knobs: Knobs,
    /// The board's SYNC IN counter (the fake array reads it).
    sync_pulses: u32,
}

fn trapezoid_s(d: f64, v: f64, a: f64) -> f64 {
    let d = d.abs();
    if d * a < v * v {
        2.0 * (d / a).sqrt()
    } else {
        d / v + v / a
    }
}

/// Position along a trapezoid after `t` s (exact, symmetric).
fn trapezoid_pos(from: f64, to: f64, v: f64, a: f64, t: f64) -> (f64, f64, bool) {
    let d = (to - from).abs();
    let sign = (to - from).signum();
    let total = trapezoid_s(d, v, a);
    if t >= total {
        return (to, 0.0, true);
    }
    let (ta, vp) = if d * a < v * v {
        ((d / a).sqrt(), (d * a).sqrt())
    } else {
        (v / a, v)
    };
    let (s, r) = if t < ta {
        (0.5 * a * t * t, a * t)
    } else if t < total - ta {
        (0.5 * a * ta * ta + vp * (t - ta), vp)
    } else {
        let tr = total - t;
        (d - 0.5 * a * tr * tr, a * tr)
    };
    (from + sign * s, sign * r, false)
}

impl TableModel {
    fn new(axes: usize, knobs: Knobs) -> Self {
        TableModel {
            t0: Instant::now(),
            axes: vec![
                FakeAxis {
                    pos_deg: 0.0,
                    motion: Motion::Still,
                    mode: AxisMode::Off,
                    done_sent: true,
                };
                axes
            ],
            armed: false,
            faults: Vec::new(),
            aborted: false,
            marks: 0,
            turns: 0,
            lost_at: None,
            fault_at: None,
            fault_evented: false,
            log: Vec::new(),
            aborts: 0,
            knobs,
            sync_pulses: 0,
        }
    }

    /// Bring the model to `now`; returns the events that happened.
    fn advance(&mut self, now: Instant) -> Vec<TableEvent> {
        let mut evs = Vec::new();
        if let Some(t) = self.fault_at
            && now >= t
            && !self.fault_evented
        {
            self.fault_evented = true;
            self.faults = vec![TableFault::Drive];
            self.armed = false;
            // A fault stops the axes where they are.
            for k in 0..self.axes.len() {
                let (p, _) = self.axis_at(k, now);
                self.axes[k].pos_deg = p;
                self.axes[k].motion = Motion::Still;
                self.axes[k].mode = AxisMode::Off;
            }
            evs.push(TableEvent::Fault {
                axis: 1,
                faults: vec![TableFault::Drive],
                detail: "drive fault (fake)".into(),
            });
        }
        for k in 0..self.axes.len() {
            if let Motion::Move { to, .. } = self.axes[k].motion {
                let (p, _) = self.axis_at(k, now);
                if p == to {
                    self.axes[k].pos_deg = to;
                    self.axes[k].motion = Motion::Still;
                    if !self.axes[k].done_sent {
                        self.axes[k].done_sent = true;
                        evs.push(TableEvent::MotionDone { axis: k as u8 + 1 });
                    }
                }
            }
        }
        evs
    }

    fn axis_at(&self, k: usize, now: Instant) -> (f64, f64) {
        match self.axes[k].motion {
            Motion::Still => (self.axes[k].pos_deg, 0.0),
            Motion::Move {
                from,
                to,
                t0,
                rate_dps,
                acc_dps2,
            } => {
                let (p, r, _) =
                    trapezoid_pos(from, to, rate_dps, acc_dps2, (now - t0).as_secs_f64());
                (p, r)
            }
        }
    }

    fn moving(&self) -> bool {
        self.axes.iter().any(|a| a.motion != Motion::Still)
    }

    /// Stop every axis where it is now (the fake has no stop ramp).
    fn halt(&mut self, now: Instant) {
        for k in 0..self.axes.len() {
            let (p, _) = self.axis_at(k, now);
            self.axes[k].pos_deg = p;
            self.axes[k].motion = Motion::Still;
        }
    }
}

struct FakeTable {
    model: Arc<Mutex<TableModel>>,
    events: broadcast::Sender<TableEvent>,
}

struct FakeAbort(Arc<Mutex<TableModel>>);

impl AbortSwitch for FakeAbort {
    /// The out-of-band stop works even on a link that no longer answers
    /// (as the make's own watchdog or abort line would).
    fn abort_now(&self) {
        let mut m = self.0.lock().unwrap();
        m.aborts += 1;
        m.aborted = true;
        m.halt(Instant::now());
        m.log.push("abort".into());
    }
}

impl FakeTable {
    fn new(axes: usize, knobs: Knobs) -> (Self, Arc<Mutex<TableModel>>) {
        let model = Arc::new(Mutex::new(TableModel::new(axes, knobs)));
        let (events, _) = broadcast::channel(64);
        (
            FakeTable {
                model: model.clone(),
                events,
            },
            model,
        )
    }

    /// Every call goes through here: the link check, the clock, the events.
    fn enter(&self, op: &str) -> DeviceResult<std::sync::MutexGuard<'_, TableModel>> {
        let now = Instant::now();
        let mut m = self.model.lock().unwrap();
        if let Some(t) = m.lost_at
            && now >= t
        {
            return Err(DeviceError::LinkLost {
                port: PORT.into(),
                reason: "fake link cut".into(),
            });
        }
        for e in m.advance(now) {
            let _ = self.events.send(e);
        }
        m.log.push(op.to_string());
        Ok(m)
    }

    /// The knobs that act on the n-th turn: a refusal now, a fault or a
    /// lost link some time into it.
    fn turn_knobs(&self, op: &str) -> DeviceResult<()> {
        let now = Instant::now();
        let mut m = self.model.lock().unwrap();
        m.turns += 1;
        let n = m.turns;
        if let Some((at, why)) = m.knobs.refuse_turn.clone()
            && at == n
            && m.lost_at.is_none_or(|t| now < t)
        {
            m.log.push(format!("{op} refused"));
            return Err(DeviceError::Refused {
                port: PORT.into(),
                command: op.into(),
                reason: why,
            });
        }
        if let Some((at, after)) = m.knobs.fault_turn
            && at == n
        {
            m.fault_at = Some(now + after);
        }
        if let Some((at, after)) = m.knobs.lose_link_turn
            && at == n
        {
            m.lost_at = Some(now + after);
        }
        Ok(())
    }

    fn start_move(
        &self,
        op: &str,
        axis: u8,
        to_of: impl Fn(f64) -> f64,
        p: Profile,
    ) -> DeviceResult<()> {
        let now = Instant::now();
        let mut m = self.enter(op)?;
        let k = axis as usize - 1;
        if k >= m.axes.len() {
            return Err(DeviceError::Refused {
                port: PORT.into(),
                command: op.into(),
                reason: format!("no axis {axis}"),
            });
        }
        if !m.armed {
            return Err(DeviceError::Refused {
                port: PORT.into(),
                command: op.into(),
                reason: "not armed".into(),
            });
        }
        if !m.faults.is_empty() {
            return Err(DeviceError::Refused {
                port: PORT.into(),
                command: op.into(),
                reason: "fault latched".into(),
            });
        }
        let from = m.axes[k].pos_deg;
        m.axes[k].motion = Motion::Move {
            from,
            to: to_of(from),
            t0: now,
            rate_dps: p.rate_dps,
            acc_dps2: p.acc_dps2,
        };
        m.axes[k].mode = AxisMode::Pos;
        m.axes[k].done_sent = false;
        Ok(())
    }
}

#[async_trait]
impl Turntable for FakeTable {
    fn port(&self) -> &str {
        PORT
    }

    async fn connect(&mut self) -> DeviceResult<TableInfo> {
        let m = self.enter("connect")?;
        Ok(TableInfo {
            identity: "Fake,Table,1,0".into(),
            axes: vec![
                AxisLimits {
                    kind: AxisKind::Continuous,
                    max_rate_dps: 500.0,
                    max_acc_dps2: 500.0,
                };
                m.axes.len()
            ],
            keepalive: None,
        })
    }

    async fn state(&mut self) -> DeviceResult<TableSnapshot> {
        let now = Instant::now();
        let m = self.enter("state")?;
        let axes = (0..m.axes.len())
            .map(|k| {
                let (p, r) = m.axis_at(k, now);
                let moving = m.axes[k].motion != Motion::Still;
                let faults = if k == 0 { m.faults.clone() } else { Vec::new() };
                AxisSnapshot {
                    mode: m.axes[k].mode,
                    pos_deg: p,
                    rate_dps: r,
                    armed: m.armed,
                    moving,
                    in_position: !moving && m.axes[k].mode == AxisMode::Pos,
                    fault_detail: if faults.is_empty() {
                        String::new()
                    } else {
                        "drive fault (fake)".into()
                    },
                    faults,
                }
            })
            .collect();
        Ok(TableSnapshot {
            t_ms: (now - m.t0).as_millis() as u64,
            axes,
            estop: false,
            watchdog_tripped: false,
            aborted: m.aborted,
        })
    }

    async fn arm(&mut self) -> DeviceResult<()> {
        let mut m = self.enter("arm")?;
        if !m.faults.is_empty() {
            return Err(DeviceError::Refused {
                port: PORT.into(),
                command: "arm".into(),
                reason: "fault latched".into(),
            });
        }
        m.armed = true;
        m.aborted = false;
        for a in &mut m.axes {
            a.mode = AxisMode::Pos;
        }
        Ok(())
    }

    async fn move_to(&mut self, axis: u8, deg: f64, profile: Profile) -> DeviceResult<()> {
        self.start_move(&format!("move_to {axis} {deg}"), axis, |_| deg, profile)
    }

    async fn turn_by(&mut self, axis: u8, deg: f64, profile: Profile) -> DeviceResult<()> {
        let op = format!("turn_by {axis} {deg}");
        self.turn_knobs(&op)?;
        self.start_move(&op, axis, |from| from + deg, profile)
    }

    async fn hold_rate(&mut self, axis: u8, rate_dps: f64, _acc_dps2: f64) -> DeviceResult<()> {
        let _m = self.enter(&format!("hold_rate {axis} {rate_dps}"))?;
        Err(DeviceError::Refused {
            port: PORT.into(),
            command: "hold_rate".into(),
            reason: "the fake table has no rate mode".into(),
        })
    }

    async fn stop(&mut self) -> DeviceResult<()> {
        let now = Instant::now();
        let mut m = self.enter("stop")?;
        m.halt(now);
        Ok(())
    }

    async fn disarm(&mut self) -> DeviceResult<()> {
        let mut m = self.enter("disarm")?;
        m.armed = false;
        for a in &mut m.axes {
            a.mode = AxisMode::Off;
        }
        Ok(())
    }

    async fn clear_faults(&mut self) -> DeviceResult<()> {
        let mut m = self.enter("clear_faults")?;
        m.faults.clear();
        m.aborted = false;
        Ok(())
    }

    async fn time_mark(&mut self) -> DeviceResult<Mark> {
        let now = Instant::now();
        let mut m = self.enter("time_mark")?;
        m.marks += 1;
        if m.knobs.panic_on_mark == Some(m.marks) {
            drop(m);
            panic!("a step crashed (fake)");
        }
        m.sync_pulses += 1;
        Ok(Mark {
            no: m.marks,
            t_ms: (now - m.t0).as_millis() as u64,
        })
    }

    fn subscribe(&self) -> broadcast::Receiver<TableEvent> {
        self.events.subscribe()
    }

    fn abort_switch(&self) -> Arc<dyn AbortSwitch> {
        Arc::new(FakeAbort(self.model.clone()))
    }
}

// ---------------------------------------------------------------- the fake array

/// A board streaming one frame per read; its SYNC IN counts the table's
/// time marks unless `deaf` (SYNC IN not wired).
struct FakeArray {
    table: Arc<Mutex<TableModel>>,
    deaf: bool,
    seq: u32,
    counters: LinkCounters,
    t0: Instant,
}

#[async_trait]
impl ArraySource for FakeArray {
    fn port(&self) -> &str {
        "fake-array"
    }
    async fn identify(&mut self) -> DeviceResult<BoardIdentity> {
        Ok(BoardIdentity {
            model: "FAKE".into(),
            serial: "F1".into(),
            firmware: "0".into(),
            chips: 1,
            part: "fake".into(),
        })
    }
    async fn config(&mut self) -> DeviceResult<ArrayConfig> {
        Ok(ArrayConfig::DEFAULT)
    }
    async fn geometry(&mut self, _chips: usize) -> DeviceResult<procedures::board::BoardGeometry> {
        Err(DeviceError::Io {
            port: "fake-array".into(),
            detail: "no geometry".into(),
        })
    }
    async fn set_rate(&mut self, _hz: u32) -> DeviceResult<()> {
        Ok(())
    }
    async fn set_range(&mut self, _gyro_dps: u32, _accel_g: u32) -> DeviceResult<()> {
        Ok(())
    }
    async fn start(&mut self) -> DeviceResult<()> {
        Ok(())
    }
    async fn stop(&mut self) -> DeviceResult<()> {
        Ok(())
    }
    async fn read(&mut self, batch: &mut Batch, _timeout: Duration) -> DeviceResult<()> {
        self.seq += 1;
        let sync_count = if self.deaf {
            0
        } else {
            self.table.lock().unwrap().sync_pulses
        };
        let mut chips = [ChipRaw::default(); MAX_CHIPS];
        chips[0].accel = [0, 0, 4096];
        batch.frames.push(SampleFrame {
            seq: self.seq,
            t_us: (Instant::now() - self.t0).as_micros() as u64,
            sync_count,
            sync_age_us: 0,
            status: 0,
            chip_ok: 1,
            n_chips: 1,
            chips,
        });
        self.counters.frames += 1;
        self.counters.sample_frames += 1;
        Ok(())
    }
    fn counters(&self) -> LinkCounters {
        self.counters
    }
}

/// Keeps a step when the board saw every time mark the table put out.
struct Sink {
    array: FakeArray,
    records: Vec<StepRecord>,
    marks_so_far: u32,
}

#[async_trait]
impl StepSink for Sink {
    async fn step_done(&mut self, record: &StepRecord) -> Result<Quality, ExecError> {
        let mut batch = Batch::default();
        self.array
            .read(&mut batch, Duration::from_millis(10))
            .await
            .map_err(|e| ExecError::Sink {
                step: record.name.clone(),
                detail: e.to_string(),
            })?;
        self.marks_so_far += record.marks.len() as u32;
        self.records.push(record.clone());
        let seen = batch.frames.last().map(|f| f.sync_count).unwrap_or(0);
        if seen != self.marks_so_far {
            // Give the next attempt a fair count.
            self.marks_so_far = seen;
            return Ok(Quality::Repeat(format!(
                "the board saw {seen} sync pulses, the table put out {}",
                record.marks.len()
            )));
        }
        Ok(Quality::Accept)
    }
}

// ---------------------------------------------------------------- the runs

/// The quick plan on the fake's standard 2-axis table, resolved against
/// the fake's limits as the station does it.
async fn quick_steps(table: &mut FakeTable) -> Vec<Step> {
    let info = table.connect().await.unwrap();
    Plan::quick()
        .resolve(
            &TableGeometry::standard(2),
            &PlanLimits {
                table: Some(info),
                gyro_fs_dps: 2000.0,
            },
        )
        .unwrap()
}

struct Outcome {
    result: Result<(), ExecError>,
    made_safe: Option<bool>,
    model: Arc<Mutex<TableModel>>,
    records: Vec<StepRecord>,
    warnings: Vec<String>,
    /// When the executor returned (paused, virtual time).
    ended: Instant,
}

async fn run(knobs: Knobs, deaf: bool, cancel_after: Option<Duration>) -> Outcome {
    let (mut table, model) = FakeTable::new(2, knobs);
    let steps = quick_steps(&mut table).await;
    let (tx, mut rx) = mpsc::channel(100_000);
    let cancel = CancellationToken::new();
    if let Some(after) = cancel_after {
        let c = cancel.clone();
        tokio::spawn(async move {
            tokio::time::sleep(after).await;
            c.cancel();
        });
    }
    let mut sink = Sink {
        array: FakeArray {
            table: model.clone(),
            deaf,
            seq: 0,
            counters: LinkCounters::default(),
            t0: Instant::now(),
        },
        records: Vec::new(),
        marks_so_far: 0,
    };
    let (result, made_safe) = {
        let mut ex = Executor::new(&mut table, 2, tx, cancel, ExecOptions::default());
        let r = ex.run(&steps, 0, 1, &mut sink).await;
        (r, ex.table_made_safe())
    };
    let ended = Instant::now();
    let mut warnings = Vec::new();
    while let Ok(ev) = rx.try_recv() {
        if let ExecEvent::Warning(w) = ev {
            warnings.push(w);
        }
    }
    Outcome {
        result,
        made_safe,
        model,
        records: sink.records,
        warnings,
        ended,
    }
}

/// The table is at rest and its drives are off.
fn assert_stopped_and_disarmed(o: &Outcome) {
    let m = o.model.lock().unwrap();
    assert!(!m.moving(), "an axis still moves: {:?}", m.axes);
    assert!(!m.armed, "the drives are still on; log: {:?}", m.log);
    assert_eq!(o.made_safe, Some(true));
    let last = m.log.iter().rposition(|l| l == "disarm");
    let stop = m.log.iter().rposition(|l| l == "stop");
    assert!(
        stop.is_some() && last > stop,
        "the way out must be stop, then disarm: {:?}",
        &m.log[m.log.len().saturating_sub(8)..]
    );
}

#[tokio::test(start_paused = true)]
async fn a_clean_run_does_every_step_and_ends_disarmed() {
    let o = run(Knobs::default(), false, None).await;
    o.result.as_ref().unwrap();
    assert_stopped_and_disarmed(&o);
    let steps = {
        let (mut t, _) = FakeTable::new(2, Knobs::default());
        quick_steps(&mut t).await
    };
    assert_eq!(
        o.records.len(),
        steps.len(),
        "one record per step, no repeats"
    );
    // Every rotation was a turn of its axis by its angle, between its
    // motion marks; every step has its start and end marks.
    for r in &o.records {
        assert!(
            r.marks.len() == 2 || r.marks.len() == 4,
            "{}: {:?}",
            r.name,
            r.marks
        );
        let t: Vec<u64> = r.marks.iter().map(|(_, m)| m.t_ms).collect();
        assert!(
            t.windows(2).all(|w| w[0] <= w[1]),
            "{}: marks out of order",
            r.name
        );
    }
    let m = o.model.lock().unwrap();
    let turns = m.log.iter().filter(|l| l.starts_with("turn_by")).count();
    let rotations = steps
        .iter()
        .filter(|s| matches!(s.action, procedures::plan::StepAction::Rotation { .. }))
        .count();
    assert_eq!(turns, rotations);
    assert!(
        !m.log.iter().any(|l| l == "abort"),
        "a clean run never aborts"
    );
}

#[tokio::test(start_paused = true)]
async fn a_refused_turn_stops_the_run_and_the_table_is_made_safe() {
    let knobs = Knobs {
        refuse_turn: Some((1, "axis busy (fake)".into())),
        ..Knobs::default()
    };
    let o = run(knobs, false, None).await;
    match &o.result {
        Err(ExecError::Device {
            source: DeviceError::Refused { reason, .. },
            step,
        }) => {
            assert!(reason.contains("busy"), "{reason}");
            assert!(step.starts_with("gyro") || step.contains("rate"), "{step}");
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    assert_stopped_and_disarmed(&o);
}

#[tokio::test(start_paused = true)]
async fn a_fault_mid_rotation_stops_the_run_at_once_and_the_table_is_made_safe() {
    let knobs = Knobs {
        fault_turn: Some((1, Duration::from_millis(700))),
        ..Knobs::default()
    };
    let o = run(knobs, false, None).await;
    match &o.result {
        Err(ExecError::Device {
            source: DeviceError::Fault { axis, faults, .. },
            ..
        }) => {
            assert_eq!(*axis, 1);
            assert_eq!(faults, &vec![TableFault::Drive]);
        }
        other => panic!("expected a drive fault, got {other:?}"),
    }
    assert_stopped_and_disarmed(&o);
    // The faulted step was not recorded as done.
    let m = o.model.lock().unwrap();
    assert_eq!(o.records.len() as u32, steps_before_first_turn(&m.log));
}

/// Steps recorded before the first turn started: each still step ends with
/// its second mark; count the marks before the first `turn_by` / 2.
fn steps_before_first_turn(log: &[String]) -> u32 {
    let first_turn = log.iter().position(|l| l.starts_with("turn_by")).unwrap();
    let marks = log[..first_turn]
        .iter()
        .filter(|l| *l == "time_mark")
        .count() as u32;
    // The rotation step's own StepStart and MotionStart marks came before its turn.
    (marks - 2) / 2
}

#[tokio::test(start_paused = true)]
async fn a_lost_link_mid_rotation_sends_the_abort_and_gives_up_bounded() {
    let knobs = Knobs {
        lose_link_turn: Some((1, Duration::from_millis(500))),
        ..Knobs::default()
    };
    let o = run(knobs, false, None).await;
    match &o.result {
        Err(ExecError::Device {
            source: DeviceError::LinkLost { .. },
            ..
        }) => {}
        other => panic!("expected a lost link, got {other:?}"),
    }
    // The stop cannot be confirmed over a dead link: said so, not claimed.
    assert_eq!(o.made_safe, Some(false));
    let m = o.model.lock().unwrap();
    assert!(m.aborts >= 1, "the out-of-band abort must go out");
    assert!(!m.moving(), "the abort stopped the table");
    assert!(
        o.warnings.iter().any(|w| w.contains("not answering")),
        "{:?}",
        o.warnings
    );
    // Bounded: the executor gave up on the silent table within its
    // give-up time of the link dying (virtual time, paused clock).
    let lost_at = m.lost_at.expect("the link was cut");
    assert!(
        o.ended - lost_at <= procedures::exec::SILENT_GIVE_UP + Duration::from_secs(1),
        "gave up {:?} after the link died",
        o.ended - lost_at
    );
}

#[tokio::test(start_paused = true)]
async fn an_operator_abort_sends_the_abort_and_leaves_the_table_disarmed() {
    // The quick plan's first still step takes some seconds: abort inside it.
    let o = run(Knobs::default(), false, Some(Duration::from_secs(3))).await;
    match &o.result {
        Err(ExecError::Aborted { .. }) => {}
        other => panic!("expected an operator abort, got {other:?}"),
    }
    assert_stopped_and_disarmed(&o);
    let m = o.model.lock().unwrap();
    assert!(m.aborts >= 1, "an operator abort uses the abort switch");
}

#[tokio::test(start_paused = true)]
async fn a_step_the_checks_refuse_is_repeated_then_the_run_stops_safe() {
    // SYNC IN not wired: the board never sees a mark, every step is refused.
    let o = run(Knobs::default(), true, None).await;
    let max = ExecOptions::default().max_repeats;
    match &o.result {
        Err(ExecError::Quality {
            attempts, reason, ..
        }) => {
            assert_eq!(*attempts, max + 1);
            assert!(reason.contains("sync pulses"), "{reason}");
        }
        other => panic!("expected a quality stop, got {other:?}"),
    }
    assert_eq!(
        o.records.len() as u32,
        max + 1,
        "the first step, tried max+1 times"
    );
    assert_stopped_and_disarmed(&o);
}

#[tokio::test(start_paused = true)]
async fn a_crash_of_a_step_still_leaves_the_table_stopped_and_disarmed() {
    let (mut table, model) = FakeTable::new(
        2,
        Knobs {
            panic_on_mark: Some(3),
            ..Knobs::default()
        },
    );
    let steps = quick_steps(&mut table).await;
    let (tx, _rx) = mpsc::channel(100_000);
    let mut sink = Sink {
        array: FakeArray {
            table: model.clone(),
            deaf: false,
            seq: 0,
            counters: LinkCounters::default(),
            t0: Instant::now(),
        },
        records: Vec::new(),
        marks_so_far: 0,
    };
    let crashed = {
        let mut ex = Executor::new(
            &mut table,
            2,
            tx,
            CancellationToken::new(),
            ExecOptions::default(),
        );
        futures::FutureExt::catch_unwind(std::panic::AssertUnwindSafe(
            ex.run(&steps, 0, 1, &mut sink),
        ))
        .await
        .is_err()
    };
    assert!(crashed, "the panic goes on after the table is safe");
    let m = model.lock().unwrap();
    assert!(!m.moving() && !m.armed, "log: {:?}", m.log);
    assert!(m.aborts >= 1);
}
