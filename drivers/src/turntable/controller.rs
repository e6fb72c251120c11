//! [`SimController`]: the RTC-3 as a pure state machine (no I/O, no clock).
//!
//! The caller gives every input its time (seconds since the simulated
//! power-up, never decreasing): [`SimController::handle_line`] for a host
//! line, [`SimController::abort_byte`] for 0x18, [`SimController::advance_to`]
//! to let timed things happen (profile ends, watchdog, scheduled faults). The
//! controller queues the unsolicited lines and SYNC pulses it produces;
//! [`SimTable`](super::sim::SimTable) serves it over a byte stream.
//!
//! Where the manual is silent, this controller:
//! - powers up with `PROF 10 10` on every axis and `WDOG 1000`;
//! - refuses the `ABORT` *command* before `HELLO` (`ERR 10`, it changes
//!   state); the abort *byte* works at any time;
//! - sends `! ABORTED` when the abort starts (after the `OK` of `ABORT`);
//!   the abort ramp is [`SimConfig::abort_acc_dps2`] (default 200 deg/s^2);
//! - trips the watchdog when WDOG ms have passed since the last command
//!   answered `OK` while any axis is armed (replies to `ERR` do not feed it),
//!   latching COMM_WATCHDOG (and WDOG_TRIPPED) on every axis; the e-stop
//!   latches ESTOP_CHAIN on every axis; other faults only on their axis;
//! - sets mode OFF at once on `DISARM` (drive off at the end of the ramp);
//!   an `ARM` during the ramp keeps the drive on, in mode OFF;
//! - after `STOP` holds the stop position as the POS demand (so `MOVR`
//!   counts from there) and 0 as the RATE demand;
//! - accepts `MOVE` targets and `MOVR` distances up to 1e9 deg on a
//!   continuous axis; on a limited axis the target must be within limits;
//!   `PROF` needs 0 < vel <= max rate and 0 < acc <= max acc (`ERR 4`);
//! - runs `RATE` on a limited axis as a profile to the limit at that rate:
//!   LIMITING from the start of braking, and while held at the limit;
//! - answers a malformed tag (`#x PING`) with an untagged `ERR 2 SYNTAX`;
//! - adds a short detail to some refusals (`ERR 4 OUT_OF_RANGE vel 0..400.0`);
//! - samples `STATUS?` on the 1 ms tick `T` it reports; `MARK` pulses on the
//!   next tick (`T = floor(now_ms) + 1`);
//! - with the drop-reply knob executes the command (and is fed by it), only
//!   the reply is lost; with the delay knob it takes no other line meanwhile.

use super::motion::{Seg, Track, plan_move, plan_rate, plan_stop};
pub use super::protocol::fault_bit;
use super::protocol::{
    self, MAX_TRAVEL_DEG, WDOG_RANGE_MS, code, error_mnemonic, fault_bit_mnemonic, format_4dp,
    format_axes, format_axis_status, format_controller_line, format_event, format_lim,
    parse_number, parse_uint, split_frame,
};
use super::protocol::{AxisStatus, Event, TableStatus, stat};
use procedures::device::{AxisKind, AxisLimits, AxisMode};
use procedures::kinematics::TableState;

/// When a scheduled fault latches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultWhen {
    /// At controller time T (ms since power-up).
    AtMs(u64),
    /// As soon as the axis is `deg` degrees (either way) from where it was
    /// when the fault was scheduled (at power-up for faults in the config):
    /// "mid-rotation after N deg".
    AfterDeg(f64),
}

/// A fault to latch on an axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultPlan {
    /// Axis number 1..N.
    pub axis: u8,
    /// Fault word bit 0..15 (see [`fault_bit`]).
    pub bit: u8,
    pub when: FaultWhen,
}

/// A command keyword (upper case, e.g. `"MOVR"`, `"STATUS?"`) and how many
/// times the knob applies (`None`: every time).
#[derive(Debug, Clone, PartialEq)]
pub struct CommandKnob {
    pub keyword: String,
    pub times: Option<u32>,
}

impl CommandKnob {
    pub fn always(keyword: &str) -> Self {
        CommandKnob {
            keyword: keyword.to_ascii_uppercase(),
            times: None,
        }
    }
    pub fn times(keyword: &str, n: u32) -> Self {
        CommandKnob {
            keyword: keyword.to_ascii_uppercase(),
            times: Some(n),
        }
    }
    fn matches(&self, kw: &str) -> bool {
        self.keyword == kw && self.times != Some(0)
    }
    fn use_once(&mut self) {
        if let Some(n) = self.times.as_mut() {
            *n = n.saturating_sub(1);
        }
    }
}

/// The simulator's fault knobs. Set them in [`SimConfig::faults`] at
/// construction or through [`SimHandle`](super::sim::SimHandle) at run time.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimFaults {
    /// Refuse a command with this ERR code (and its mnemonic); the command is
    /// not executed.
    pub refuse: Vec<(CommandKnob, u16)>,
    /// Faults to latch.
    pub faults: Vec<FaultPlan>,
    /// Press (`true`) or release (`false`) the e-stop at controller time T, ms.
    pub estop_at_ms: Vec<(u64, bool)>,
    /// Delay the reply to a command by this many ms (the command executes
    /// at once; the controller takes no other line meanwhile).
    pub delay_reply: Vec<(CommandKnob, u64)>,
    /// Execute the command but never send its reply.
    pub drop_reply: Vec<CommandKnob>,
    /// Close the stream at controller time T, ms.
    pub hang_up_at_ms: Option<u64>,
    /// The link goes dead at controller time T, ms: from then on nothing
    /// crosses it either way (the stream stays open, as with a hung adapter);
    /// the controller runs on, and its host watchdog stops an armed table.
    pub dead_link_at_ms: Option<u64>,
    /// Where the manual is silent on when a motion command takes effect: a
    /// `MOVE`/`MOVR`/`RATE` starts its profile this many 1 ms servo ticks
    /// before the tick it arrives on (never before the axis came to rest),
    /// so one that follows a `MARK` in the same millisecond starts before
    /// the mark's pulse.
    pub motion_lead_ticks: u32,
    /// Servo jitter at a motion's end: for `ms` after an axis comes to rest
    /// `STATUS?` reports a rate ringing at 100 Hz with amplitude `rate_dps`,
    /// decaying to 0 (the true motion, which the boards sense, is at rest).
    pub edge_jitter: Option<EdgeJitter>,
}

/// See [`SimFaults::edge_jitter`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeJitter {
    pub rate_dps: f64,
    pub ms: u64,
}

/// What the simulated RTC-3 is built like.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Factory limits per axis, index = axis number - 1 (1 to 3 axes).
    pub axes: Vec<AxisLimits>,
    /// `*IDN?` reply: vendor,model,serial,firmware.
    pub identity: String,
    /// Abort ramp, deg/s^2 (ABORT, 0x18, faults, e-stop, watchdog).
    pub abort_acc_dps2: f64,
    /// Time from a command to its reply, ms (the manual allows up to 50).
    pub reply_latency_ms: u64,
    /// Axis angles at power-up, deg, index = axis number - 1.
    pub start_pos_deg: [f64; 3],
    /// How much motion history to keep for `state_at`, s.
    pub history_s: f64,
    pub faults: SimFaults,
}

/// Factory rate limit of the standard build, deg/s.
pub const FACTORY_RATE_DPS: f64 = 400.0;
/// Factory acceleration limit of the standard build, deg/s^2.
pub const FACTORY_ACC_DPS2: f64 = 200.0;

impl SimConfig {
    /// The station's build: `n` (1..3) continuous axes, 400 deg/s, 200 deg/s^2.
    pub fn rtc3(n: usize) -> Self {
        let n = n.clamp(1, 3);
        SimConfig {
            axes: vec![
                AxisLimits {
                    kind: AxisKind::Continuous,
                    max_rate_dps: FACTORY_RATE_DPS,
                    max_acc_dps2: FACTORY_ACC_DPS2,
                };
                n
            ],
            identity: "RTC,RTC-3,SIM00001,1.0.0".into(),
            abort_acc_dps2: FACTORY_ACC_DPS2,
            reply_latency_ms: 1,
            start_pos_deg: [0.0; 3],
            history_s: 2.0,
            faults: SimFaults::default(),
        }
    }

    /// The standard two-axis build.
    pub fn standard() -> Self {
        Self::rtc3(2)
    }

    /// Make axis `n` limited to `lo..hi` degrees.
    pub fn with_limits(mut self, n: u8, lo_deg: f64, hi_deg: f64) -> Self {
        if let Some(a) = self.axes.get_mut(n as usize - 1) {
            a.kind = AxisKind::Limited { lo_deg, hi_deg };
        }
        self
    }

    pub fn with_faults(mut self, faults: SimFaults) -> Self {
        self.faults = faults;
        self
    }
}

/// What the controller answers to one line.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Response {
    /// The reply line, CRLF included (`None` when a knob drops it).
    pub reply: Option<String>,
    /// Unsolicited lines the command caused, sent right after the reply.
    pub after: Vec<String>,
    /// Extra delay before the reply, ms (a knob).
    pub delay_ms: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct StopPlan {
    at_s: f64,
    /// Send `! STOPPED n` then.
    report: bool,
    /// Drive off then.
    disarm: bool,
}

#[derive(Debug, Clone)]
struct Axis {
    limits: AxisLimits,
    track: Track,
    armed: bool,
    mode: AxisMode,
    vel_dps: f64,
    acc_dps2: f64,
    /// POS mode demand (unwrapped), deg.
    pos_demand: f64,
    /// RATE mode demand, deg/s.
    rate_demand: f64,
    /// `! DONE` due then (a move or a rate demand in progress).
    done_at: Option<f64>,
    /// A move is being executed (MOVE/MOVR until DONE or a stop).
    executing: bool,
    stop: Option<StopPlan>,
    /// On the abort ramp (abort, fault, e-stop, watchdog).
    aborting: bool,
    /// Braking for a position limit in RATE mode from then on.
    limiting_from: Option<f64>,
    fault: u16,
}

impl Axis {
    fn new(limits: AxisLimits, p: f64) -> Axis {
        Axis {
            limits,
            track: Track::new(0.0, p),
            armed: false,
            mode: AxisMode::Off,
            vel_dps: 10.0,
            acc_dps2: 10.0,
            pos_demand: p,
            rate_demand: 0.0,
            done_at: None,
            executing: false,
            stop: None,
            aborting: false,
            limiting_from: None,
            fault: 0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Sel {
    One(usize),
    All,
}

#[derive(Debug, Clone, PartialEq)]
enum Cmd {
    Idn,
    Hello(u64),
    Axes,
    Ping,
    Wdog(u64),
    WdogQ,
    Status(Sel),
    PosQ(usize),
    RateQ(usize),
    ErrQ,
    Arm(Sel),
    Disarm(Sel),
    Mode(usize, AxisMode),
    Prof(usize, f64, f64),
    Move(usize, f64),
    Movr(usize, f64),
    Rate(usize, f64),
    Stop(Sel),
    Abort,
    Reset,
    Lim(usize),
    Mark,
    Evt(usize, f64),
    EvtOff,
}

struct Refusal {
    code: u16,
    detail: String,
}

fn refuse(code: u16) -> Refusal {
    Refusal {
        code,
        detail: String::new(),
    }
}

fn refuse_because(code: u16, detail: impl Into<String>) -> Refusal {
    Refusal {
        code,
        detail: detail.into(),
    }
}

/// Keywords a controller knows, as the first token of a line.
const KEYWORDS: [&str; 24] = [
    "*IDN?", "HELLO", "AXES?", "PING", "WDOG", "WDOG?", "STATUS?", "POS?", "RATE?", "ERR?", "ARM",
    "DISARM", "MODE", "PROF", "MOVE", "MOVR", "RATE", "STOP", "ABORT", "RESET", "LIM?", "MARK",
    "EVT", "NOP",
];

/// The simulated RTC-3 controller.
#[derive(Debug, Clone)]
pub struct SimController {
    config: SimConfig,
    axes: Vec<Axis>,
    now_s: f64,
    session: bool,
    checksum_mode: bool,
    last_err: Option<u16>,
    wdog_ms: u64,
    last_ok_s: f64,
    wdog_tripped: bool,
    aborted: bool,
    estop: bool,
    mark_no: u32,
    /// EVT: axis index, step (deg), floor index at `evt_until_s`.
    evt: Option<(usize, f64, i64)>,
    evt_until_s: f64,
    faults: SimFaults,
    /// Reference positions of `AfterDeg` faults, parallel to `faults.faults`.
    fault_ref_deg: Vec<f64>,
    outbox: Vec<String>,
    pulses_s: Vec<f64>,
}

fn ms_of(t_s: f64) -> u64 {
    // The small bias keeps t = k/1000 s on tick k despite binary rounding.
    (t_s * 1000.0 + 1e-6).floor().max(0.0) as u64
}

impl SimController {
    pub fn new(config: SimConfig) -> Self {
        let axes = config
            .axes
            .iter()
            .enumerate()
            .map(|(k, l)| Axis::new(*l, config.start_pos_deg.get(k).copied().unwrap_or(0.0)))
            .collect();
        let faults = config.faults.clone();
        let mut c = SimController {
            axes,
            now_s: 0.0,
            session: false,
            checksum_mode: false,
            last_err: None,
            wdog_ms: 1000,
            last_ok_s: 0.0,
            wdog_tripped: false,
            aborted: false,
            estop: false,
            mark_no: 0,
            evt: None,
            evt_until_s: 0.0,
            faults: SimFaults::default(),
            fault_ref_deg: Vec::new(),
            outbox: Vec::new(),
            pulses_s: Vec::new(),
            config,
        };
        c.set_faults(faults);
        c
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }
    pub fn axis_count(&self) -> usize {
        self.axes.len()
    }
    /// Controller time of the last input, s since power-up.
    pub fn now_s(&self) -> f64 {
        self.now_s
    }
    /// The e-stop chain is open.
    pub fn estop_pressed(&self) -> bool {
        self.estop
    }
    /// Checksum mode is on (every controller line ends with `*HH`).
    pub fn checksum_mode(&self) -> bool {
        self.checksum_mode
    }
    pub fn mark_count(&self) -> u32 {
        self.mark_no
    }

    // ------------------------------------------------------------ knobs

    /// Replace the fault knobs; `AfterDeg` faults count from the current positions.
    pub fn set_faults(&mut self, faults: SimFaults) {
        self.fault_ref_deg = faults
            .faults
            .iter()
            .map(|f| self.pos_of(f.axis, self.now_s))
            .collect();
        self.faults = faults;
    }

    pub fn faults(&self) -> &SimFaults {
        &self.faults
    }

    /// Add a knob to the current set (AfterDeg counts from now).
    pub fn schedule_fault(&mut self, plan: FaultPlan) {
        self.fault_ref_deg.push(self.pos_of(plan.axis, self.now_s));
        self.faults.faults.push(plan);
    }

    /// Press (`true`) or release the e-stop at controller time `t_ms`.
    pub fn schedule_estop(&mut self, t_ms: u64, pressed: bool) {
        self.faults.estop_at_ms.push((t_ms, pressed));
    }

    pub fn refuse_command(&mut self, knob: CommandKnob, code: u16) {
        self.faults.refuse.push((knob, code));
    }
    pub fn delay_reply(&mut self, knob: CommandKnob, ms: u64) {
        self.faults.delay_reply.push((knob, ms));
    }
    pub fn drop_reply(&mut self, knob: CommandKnob) {
        self.faults.drop_reply.push(knob);
    }
    /// Remove every command knob (refuse, delay, drop).
    pub fn clear_command_knobs(&mut self) {
        self.faults.refuse.clear();
        self.faults.delay_reply.clear();
        self.faults.drop_reply.clear();
    }
    pub fn hang_up_at_ms(&mut self, t_ms: Option<u64>) {
        self.faults.hang_up_at_ms = t_ms;
    }
    /// When the hang-up knob fires, s.
    pub fn hang_up_s(&self) -> Option<f64> {
        self.faults.hang_up_at_ms.map(|h| h as f64 / 1000.0)
    }

    /// EVT pulses are on.
    pub fn evt_active(&self) -> bool {
        self.evt.is_some()
    }

    /// The stream should be closed now.
    pub fn hang_up_due(&self, t_s: f64) -> bool {
        self.faults.hang_up_at_ms.is_some_and(|h| ms_of(t_s) >= h)
    }

    /// When a motion command arriving at `t` starts on axis `k` (see
    /// [`SimFaults::motion_lead_ticks`]).
    fn motion_start(&self, k: usize, t: f64) -> f64 {
        let lead = self.faults.motion_lead_ticks;
        if lead == 0 {
            return t;
        }
        let a = &self.axes[k];
        match a.track.rest_from() {
            Some(rest) if rest <= t && !a.track.moving_at(t) => {
                let tick = ms_of(t) as f64 / 1000.0;
                (tick - lead as f64 / 1000.0).max(rest).min(t)
            }
            _ => t,
        }
    }

    /// Set the dead-link knob (see [`SimFaults::dead_link_at_ms`]).
    pub fn kill_link_at_ms(&mut self, t_ms: u64) {
        self.faults.dead_link_at_ms = Some(t_ms);
    }

    /// Whether the dead-link knob has fired by `t_s`.
    pub fn link_dead(&self, t_s: f64) -> bool {
        self.faults
            .dead_link_at_ms
            .is_some_and(|ms| t_s * 1000.0 >= ms as f64)
    }

    fn pos_of(&self, axis: u8, t: f64) -> f64 {
        self.axes
            .get((axis as usize).wrapping_sub(1))
            .map(|a| a.track.at(t).0)
            .unwrap_or(0.0)
    }

    // ------------------------------------------------------------ outputs

    /// Unsolicited lines produced so far (CRLF included), oldest first.
    pub fn take_output(&mut self) -> Vec<String> {
        std::mem::take(&mut self.outbox)
    }

    /// SYNC OUT pulses produced so far, s since power-up (MARK pulses, and
    /// EVT pulses up to the last `advance_to` / `evt_pulses_until`).
    pub fn take_pulses(&mut self) -> Vec<f64> {
        std::mem::take(&mut self.pulses_s)
    }

    fn line(&self, tag: Option<u16>, body: &str) -> String {
        format_controller_line(tag, body, self.checksum_mode)
    }

    fn emit(&mut self, ev: Event) {
        let l = self.line(None, &format_event(&ev));
        self.outbox.push(l);
    }

    // ------------------------------------------------------------ state

    /// True motion at `t` (s since power-up; within the kept history or later).
    pub fn state_at(&self, t_s: f64) -> TableState {
        let mut s = TableState::default();
        for (k, a) in self.axes.iter().enumerate().take(3) {
            let (p, v, acc) = a.track.at(t_s);
            s.pos_deg[k] = p;
            s.rate_dps[k] = v;
            s.acc_dps2[k] = acc;
        }
        s
    }

    fn axis_status(&self, k: usize, t: f64) -> AxisStatus {
        let a = &self.axes[k];
        let (mut p, mut v, _) = a.track.at(t);
        let moving = a.track.moving_at(t);
        if let (Some(j), Some(rest)) = (self.faults.edge_jitter, a.track.rest_from())
            && !moving
            && rest > 0.0
            && t >= rest
            && t - rest < j.ms as f64 / 1000.0
        {
            let dt = t - rest;
            let w = 2.0 * std::f64::consts::PI * 100.0;
            let decay = 1.0 - dt / (j.ms as f64 / 1000.0);
            v = j.rate_dps * decay * (w * dt).cos();
            p += j.rate_dps / w * decay * (w * dt).sin();
        }
        let mut st = 0u16;
        if a.armed {
            st |= stat::ARMED;
        }
        if moving {
            st |= stat::MOVING;
        }
        let limiting = a.mode == AxisMode::Rate && a.limiting_from.is_some_and(|l| t >= l);
        if a.mode == AxisMode::Pos && !moving && (p - a.pos_demand).abs() <= 0.001 {
            st |= stat::IN_POSITION;
        }
        if a.mode == AxisMode::Rate && !limiting && (v - a.rate_demand).abs() <= 0.01 {
            st |= stat::AT_RATE;
        }
        if limiting {
            st |= stat::LIMITING;
        }
        if a.fault != 0 {
            st |= stat::FAULT;
        }
        if self.estop {
            st |= stat::ESTOP;
        }
        if self.wdog_tripped {
            st |= stat::WDOG_TRIPPED;
        }
        if self.aborted {
            st |= stat::ABORTED;
        }
        AxisStatus {
            mode: a.mode,
            pos_deg: p,
            rate_dps: v,
            stat: st,
            fault: a.fault,
        }
    }

    /// `STATUS? ALL` as the controller would report it at `t_s` (all axes
    /// sampled on the same 1 ms servo tick).
    pub fn status_at(&self, t_s: f64) -> TableStatus {
        let t_ms = ms_of(t_s);
        let tick = t_ms as f64 / 1000.0;
        TableStatus {
            t_ms,
            axes: (0..self.axes.len())
                .map(|k| self.axis_status(k, tick))
                .collect(),
        }
    }

    fn any_armed(&self) -> bool {
        self.axes.iter().any(|a| a.armed)
    }

    fn fault_latched(&self) -> bool {
        self.aborted || self.axes.iter().any(|a| a.fault != 0)
    }

    // ------------------------------------------------------------ time

    /// Earliest time at which something will happen by itself (s), if any.
    pub fn next_event_s(&self) -> Option<f64> {
        let mut next = f64::INFINITY;
        for a in &self.axes {
            if let Some(t) = a.done_at {
                next = next.min(t);
            }
            if let Some(s) = a.stop {
                next = next.min(s.at_s);
            }
        }
        if let Some(t) = self.wdog_deadline() {
            next = next.min(t);
        }
        if let Some(t) = self.next_knob_s() {
            next = next.min(t);
        }
        next.is_finite().then_some(next.max(self.now_s))
    }

    fn wdog_deadline(&self) -> Option<f64> {
        (self.any_armed() && !self.wdog_tripped)
            .then(|| self.last_ok_s + self.wdog_ms as f64 / 1000.0)
    }

    /// When scheduled fault `k` is due, searching from `from` (s).
    fn fault_due_from(&self, k: usize, from: f64) -> Option<f64> {
        let f = self.faults.faults[k];
        let r = self.fault_ref_deg[k];
        match f.when {
            FaultWhen::AtMs(ms) => Some(ms as f64 / 1000.0),
            FaultWhen::AfterDeg(d) => {
                let a = self.axes.get((f.axis as usize).wrapping_sub(1))?;
                let d = d.abs();
                // Already that far (e.g. scheduled while moving): now.
                if (a.track.at(from).0 - r).abs() >= d {
                    return Some(from);
                }
                let until = a
                    .track
                    .rest_from()
                    .unwrap_or(f64::INFINITY)
                    .max(from)
                    .min(from + 1e7);
                let up = a.track.first_reach(from, until, r + d);
                let down = a.track.first_reach(from, until, r - d);
                match (up, down) {
                    (Some(x), Some(y)) => Some(x.min(y)),
                    (x, y) => x.or(y),
                }
            }
        }
    }

    /// Earliest scheduled fault or e-stop change (s).
    fn next_knob_s(&self) -> Option<f64> {
        let mut next = f64::INFINITY;
        for k in 0..self.faults.faults.len() {
            if let Some(t) = self.fault_due_from(k, self.now_s) {
                next = next.min(t);
            }
        }
        for (ms, _) in &self.faults.estop_at_ms {
            next = next.min(*ms as f64 / 1000.0);
        }
        next.is_finite().then_some(next)
    }

    /// Let everything due up to `t_s` happen, in time order.
    pub fn advance_to(&mut self, t_s: f64) {
        let t_s = t_s.max(self.now_s);
        while let Some(te) = self.next_event_s() {
            if te > t_s {
                break;
            }
            let prev = self.now_s;
            self.now_s = te;
            self.fire(prev, te);
        }
        self.now_s = t_s;
        self.evt_pulses_until(t_s);
        let keep = self.config.history_s;
        for a in &mut self.axes {
            a.track.forget_before(t_s - keep);
        }
    }

    /// Everything due at exactly `t`.
    /// `prev`: the time the due times were computed from.
    fn fire(&mut self, prev: f64, t: f64) {
        // Scheduled knobs first: a fault at the same instant as a DONE wins.
        let mut k = 0;
        while k < self.faults.estop_at_ms.len() {
            let (ms, pressed) = self.faults.estop_at_ms[k];
            if ms as f64 / 1000.0 <= t {
                self.faults.estop_at_ms.remove(k);
                self.apply_estop(t, pressed);
            } else {
                k += 1;
            }
        }
        let mut k = 0;
        while k < self.faults.faults.len() {
            let f = self.faults.faults[k];
            let due = self.fault_due_from(k, prev).is_some_and(|d| d <= t);
            if due {
                self.faults.faults.remove(k);
                self.fault_ref_deg.remove(k);
                self.apply_fault(t, f.axis, f.bit);
            } else {
                k += 1;
            }
        }
        if self.wdog_deadline().is_some_and(|d| d <= t) {
            self.trip_watchdog(t);
        }
        for k in 0..self.axes.len() {
            if self.axes[k].done_at.is_some_and(|d| d <= t) {
                self.axes[k].done_at = None;
                self.axes[k].executing = false;
                self.emit(Event::Done { axis: k as u8 + 1 });
            }
            if let Some(s) = self.axes[k].stop.filter(|s| s.at_s <= t) {
                self.axes[k].stop = None;
                self.axes[k].aborting = false;
                if s.disarm {
                    self.axes[k].armed = false;
                    self.axes[k].mode = AxisMode::Off;
                }
                if s.report {
                    self.emit(Event::Stopped { axis: k as u8 + 1 });
                }
            }
        }
    }

    /// EVT pulses up to `t_s` from the current plans (the server asks a
    /// little ahead so that boards reading the SYNC line never miss one).
    pub fn evt_pulses_until(&mut self, t_s: f64) {
        if let Some((k, step, idx)) = self.evt
            && t_s > self.evt_until_s
        {
            let mut out = Vec::new();
            let idx =
                self.axes[k]
                    .track
                    .floor_crossings(self.evt_until_s, t_s, step, idx, &mut out);
            self.evt = Some((k, step, idx));
            self.evt_until_s = t_s;
            self.pulses_s.extend(out);
        }
    }

    // ------------------------------------------------------------ safety

    /// Open (`true`) or close the e-stop chain at `t_s`.
    pub fn set_estop(&mut self, t_s: f64, pressed: bool) {
        self.advance_to(t_s);
        self.apply_estop(self.now_s, pressed);
    }

    fn apply_estop(&mut self, t_s: f64, pressed: bool) {
        if pressed == self.estop {
            return;
        }
        self.estop = pressed;
        if pressed {
            for k in 0..self.axes.len() {
                self.axes[k].fault |= 1 << fault_bit::ESTOP_CHAIN;
                self.abort_axis(k, t_s);
            }
            self.emit(Event::EStop);
        }
    }

    /// Latch fault `bit` on `axis` (1..N) at `t_s`: every axis then stops on
    /// the abort ramp and disarms.
    pub fn latch_fault(&mut self, t_s: f64, axis: u8, bit: u8) {
        self.advance_to(t_s);
        self.apply_fault(self.now_s, axis, bit);
    }

    fn apply_fault(&mut self, t_s: f64, axis: u8, bit: u8) {
        let Some(k) = (axis as usize)
            .checked_sub(1)
            .filter(|k| *k < self.axes.len())
        else {
            return;
        };
        self.axes[k].fault |= 1 << bit;
        for j in 0..self.axes.len() {
            self.abort_axis(j, t_s);
        }
        let ev = match bit {
            fault_bit::ESTOP_CHAIN => Event::EStop,
            fault_bit::COMM_WATCHDOG => Event::Watchdog,
            _ => Event::Fault {
                axis,
                word: self.axes[k].fault,
                mnemonic: fault_bit_mnemonic(bit),
            },
        };
        self.emit(ev);
    }

    fn trip_watchdog(&mut self, t: f64) {
        self.wdog_tripped = true;
        for k in 0..self.axes.len() {
            self.axes[k].fault |= 1 << fault_bit::COMM_WATCHDOG;
            self.abort_axis(k, t);
        }
        self.emit(Event::Watchdog);
    }

    /// Stop axis k on the abort ramp, then disarm.
    fn abort_axis(&mut self, k: usize, t: f64) {
        let acc = self.config.abort_acc_dps2;
        let a = &mut self.axes[k];
        let (p, v, _) = a.track.at(t);
        a.executing = false;
        a.done_at = None;
        a.limiting_from = None;
        a.mode = AxisMode::Off;
        a.rate_demand = 0.0;
        if a.track.moving_at(t) {
            let plan = plan_stop(t, p, v, acc);
            let end = plan.last().map(|s| s.t0).unwrap_or(t);
            a.pos_demand = plan.last().map(|s| s.p0).unwrap_or(p);
            a.track.replan(t, plan);
            // A pending STOP report still goes out when the axis is still.
            let report = a.stop.is_some_and(|s| s.report);
            a.stop = Some(StopPlan {
                at_s: end,
                report,
                disarm: true,
            });
            a.aborting = true;
        } else {
            a.track.replan(t, vec![Seg::rest(t, p)]);
            a.pos_demand = p;
            a.armed = false;
            let report = a.stop.take().is_some_and(|s| s.report);
            if report {
                self.emit(Event::Stopped { axis: k as u8 + 1 });
            }
        }
    }

    /// The abort byte 0x18 arrived at `t_s`.
    pub fn abort_byte(&mut self, t_s: f64) {
        self.advance_to(t_s);
        self.abort_all(t_s);
        self.emit(Event::Aborted);
    }

    fn abort_all(&mut self, t: f64) {
        self.aborted = true;
        for k in 0..self.axes.len() {
            self.abort_axis(k, t);
        }
    }

    /// Profiled stop of axis k (profile acceleration), then optionally drive off.
    fn stop_axis(&mut self, k: usize, t: f64, report: bool, disarm: bool, after: &mut Vec<String>) {
        let a = &mut self.axes[k];
        a.executing = false;
        a.done_at = None;
        a.limiting_from = None;
        if a.aborting {
            // Already on the faster abort ramp: let it finish, report then.
            if let Some(s) = a.stop.as_mut() {
                s.report |= report;
            }
            return;
        }
        let (p, v, _) = a.track.at(t);
        if a.track.moving_at(t) {
            let plan = plan_stop(t, p, v, a.acc_dps2);
            let end = plan.last().map(|s| s.t0).unwrap_or(t);
            a.pos_demand = plan.last().map(|s| s.p0).unwrap_or(p);
            a.track.replan(t, plan);
            let prev = a.stop;
            a.stop = Some(StopPlan {
                at_s: end,
                report: report || prev.is_some_and(|s| s.report),
                disarm: disarm || prev.is_some_and(|s| s.disarm),
            });
        } else {
            a.pos_demand = p;
            a.stop = None;
            if disarm {
                a.armed = false;
            }
            if report {
                let l = format_controller_line(
                    None,
                    &format_event(&Event::Stopped { axis: k as u8 + 1 }),
                    self.checksum_mode,
                );
                after.push(l);
            }
        }
        if a.mode == AxisMode::Rate {
            a.rate_demand = 0.0;
        }
    }

    // ------------------------------------------------------------ lines

    /// A host line longer than 128 bytes arrived (`head`: its first bytes).
    pub fn line_too_long(&mut self, t_s: f64, head: &[u8]) -> Response {
        self.advance_to(t_s);
        let text = String::from_utf8_lossy(head);
        let tag = split_frame(&text).ok().and_then(|f| f.tag);
        self.last_err = Some(code::LINE_TOO_LONG);
        Response {
            reply: Some(self.err_line(tag, code::LINE_TOO_LONG, "")),
            ..Default::default()
        }
    }

    fn err_line(&self, tag: Option<u16>, code: u16, detail: &str) -> String {
        let m = error_mnemonic(code).unwrap_or("ERROR");
        let body = if detail.is_empty() {
            format!("ERR {code} {m}")
        } else {
            format!("ERR {code} {m} {detail}")
        };
        self.line(tag, &body)
    }

    /// One host line (terminator removed) arrived at `t_s`.
    pub fn handle_line(&mut self, t_s: f64, raw: &[u8]) -> Response {
        self.advance_to(t_s);
        let t = self.now_s;
        if raw.len() > protocol::HOST_LINE_MAX {
            return self.line_too_long(t, &raw[..raw.len().min(16)]);
        }
        // Non-ASCII input cannot be a keyword: read it lossily and let the
        // keyword check refuse it.
        let text = String::from_utf8_lossy(raw).into_owned();
        let framed = match split_frame(&text) {
            Ok(f) => f,
            Err(_) => {
                // A malformed tag: no tag to echo; the checksum still comes first.
                let cs = split_frame_checksum_only(&text);
                if cs == Some(false) {
                    return self.refusal(None, refuse(code::CHECKSUM), "", None);
                }
                if cs == Some(true) {
                    self.checksum_mode = true;
                }
                return self.refusal(None, refuse_because(code::SYNTAX, "bad tag"), "", None);
            }
        };
        let tag = framed.tag;
        match framed.checksum {
            Some(false) => return self.refusal(tag, refuse(code::CHECKSUM), "", None),
            Some(true) => self.checksum_mode = true,
            None => {}
        }
        let body = framed.body.trim().to_ascii_uppercase();
        let keyword = body.split_whitespace().next().unwrap_or("").to_string();
        let cmd = match self.parse(&body) {
            Ok(c) => c,
            Err(r) => return self.refusal(tag, r, &keyword, None),
        };
        if let Some(k) = self
            .faults
            .refuse
            .iter_mut()
            .find(|(k, _)| k.matches(&keyword))
        {
            k.0.use_once();
            let code = k.1;
            return self.refusal(tag, refuse_because(code, "(simulated)"), &keyword, None);
        }
        let hello_checksummed = matches!(cmd, Cmd::Hello(_)) && framed.checksum == Some(true);
        let mut after = Vec::new();
        let result = self.execute(&cmd, t, &mut after);
        if matches!(cmd, Cmd::Hello(_)) && result.is_ok() {
            self.checksum_mode = hello_checksummed;
        }
        match result {
            Ok(data) => {
                self.last_ok_s = t;
                let body = if data.is_empty() {
                    "OK".to_string()
                } else {
                    format!("OK {data}")
                };
                let reply = self.line(tag, &body);
                let mut resp = Response {
                    reply: Some(reply),
                    after,
                    delay_ms: 0,
                };
                self.apply_reply_knobs(&keyword, &mut resp);
                resp
            }
            Err(r) => self.refusal(tag, r, &keyword, Some(after)),
        }
    }

    fn apply_reply_knobs(&mut self, keyword: &str, resp: &mut Response) {
        if let Some((k, ms)) = self
            .faults
            .delay_reply
            .iter_mut()
            .find(|(k, _)| k.matches(keyword))
        {
            k.use_once();
            resp.delay_ms = *ms;
        }
        if let Some(k) = self
            .faults
            .drop_reply
            .iter_mut()
            .find(|k| k.matches(keyword))
        {
            k.use_once();
            resp.reply = None;
        }
    }

    fn refusal(
        &mut self,
        tag: Option<u16>,
        r: Refusal,
        keyword: &str,
        after: Option<Vec<String>>,
    ) -> Response {
        self.last_err = Some(r.code);
        let mut resp = Response {
            reply: Some(self.err_line(tag, r.code, &r.detail)),
            after: after.unwrap_or_default(),
            delay_ms: 0,
        };
        self.apply_reply_knobs(keyword, &mut resp);
        resp
    }

    // ------------------------------------------------------------ parsing (refusals 3..6)

    fn parse(&self, body: &str) -> Result<Cmd, Refusal> {
        let toks: Vec<&str> = body.split_whitespace().collect();
        let Some(&kw) = toks.first() else {
            return Err(refuse(code::UNKNOWN_CMD));
        };
        if !KEYWORDS.contains(&kw) || kw == "NOP" {
            return Err(refuse_because(code::UNKNOWN_CMD, kw));
        }
        let args = &toks[1..];
        let n_axes = self.axes.len();
        let count = |n: usize| -> Result<(), Refusal> {
            if args.len() == n {
                Ok(())
            } else {
                Err(refuse_because(
                    code::SYNTAX,
                    format!("{kw} takes {n} argument(s)"),
                ))
            }
        };
        // Syntax of an axis token: digits, or ALL.
        let axis_tok = |s: &str| -> Result<Option<u64>, Refusal> {
            if s == "ALL" {
                Ok(None)
            } else {
                parse_uint(s)
                    .map(Some)
                    .ok_or_else(|| refuse_because(code::SYNTAX, format!("bad axis '{s}'")))
            }
        };
        let num = |s: &str| -> Result<f64, Refusal> {
            parse_number(s).ok_or_else(|| refuse_because(code::SYNTAX, format!("bad number '{s}'")))
        };
        let axis_one = |n: Option<u64>| -> Result<usize, Refusal> {
            match n {
                Some(n) if n >= 1 && n as usize <= n_axes => Ok(n as usize - 1),
                _ => Err(refuse(code::BAD_AXIS)),
            }
        };
        let axis_sel = |n: Option<u64>| -> Result<Sel, Refusal> {
            match n {
                None => Ok(Sel::All),
                n => axis_one(n).map(Sel::One),
            }
        };
        let cmd = match kw {
            "*IDN?" => count(0).map(|_| Cmd::Idn)?,
            "AXES?" => count(0).map(|_| Cmd::Axes)?,
            "PING" => count(0).map(|_| Cmd::Ping)?,
            "WDOG?" => count(0).map(|_| Cmd::WdogQ)?,
            "ERR?" => count(0).map(|_| Cmd::ErrQ)?,
            "ABORT" => count(0).map(|_| Cmd::Abort)?,
            "RESET" => count(0).map(|_| Cmd::Reset)?,
            "MARK" => count(0).map(|_| Cmd::Mark)?,
            "HELLO" => {
                count(1)?;
                let v = parse_uint(args[0])
                    .ok_or_else(|| refuse_because(code::SYNTAX, "protocol is an integer"))?;
                if v != 1 {
                    return Err(refuse_because(code::OUT_OF_RANGE, "protocol 1 only"));
                }
                Cmd::Hello(v)
            }
            "WDOG" => {
                count(1)?;
                // A signed integer is a well-formed number: below zero it is
                // out of range (ERR 4), not malformed (ERR 2).
                let arg = args[0];
                let digits = arg.strip_prefix(['+', '-']).unwrap_or(arg);
                let ms = parse_uint(digits)
                    .ok_or_else(|| refuse_because(code::SYNTAX, "WDOG takes ms"))?;
                if arg.starts_with('-')
                    || !WDOG_RANGE_MS.contains(&(ms.min(u32::MAX as u64) as u32))
                {
                    return Err(refuse_because(code::OUT_OF_RANGE, "100..10000 ms"));
                }
                Cmd::Wdog(ms)
            }
            "STATUS?" | "ARM" | "DISARM" | "STOP" => {
                count(1)?;
                let sel = axis_sel(axis_tok(args[0])?)?;
                match kw {
                    "STATUS?" => Cmd::Status(sel),
                    "ARM" => Cmd::Arm(sel),
                    "DISARM" => Cmd::Disarm(sel),
                    _ => Cmd::Stop(sel),
                }
            }
            "POS?" | "RATE?" | "LIM?" => {
                count(1)?;
                let k = axis_one(axis_tok(args[0])?)?;
                match kw {
                    "POS?" => Cmd::PosQ(k),
                    "RATE?" => Cmd::RateQ(k),
                    _ => Cmd::Lim(k),
                }
            }
            "MODE" => {
                count(2)?;
                let n = axis_tok(args[0])?;
                let mode = match args[1] {
                    "OFF" => AxisMode::Off,
                    "POS" => AxisMode::Pos,
                    "RATE" => AxisMode::Rate,
                    m => return Err(refuse_because(code::SYNTAX, format!("bad mode '{m}'"))),
                };
                Cmd::Mode(axis_one(n)?, mode)
            }
            "PROF" => {
                count(3)?;
                let n = axis_tok(args[0])?;
                let (v, a) = (num(args[1])?, num(args[2])?);
                let k = axis_one(n)?;
                let l = &self.axes[k].limits;
                if !(v > 0.0 && v <= l.max_rate_dps) {
                    return Err(refuse_because(
                        code::OUT_OF_RANGE,
                        format!("vel 0..{:.1}", l.max_rate_dps),
                    ));
                }
                if !(a > 0.0 && a <= l.max_acc_dps2) {
                    return Err(refuse_because(
                        code::OUT_OF_RANGE,
                        format!("acc 0..{:.1}", l.max_acc_dps2),
                    ));
                }
                Cmd::Prof(k, v, a)
            }
            "MOVE" | "MOVR" | "RATE" => {
                count(2)?;
                let n = axis_tok(args[0])?;
                let v = num(args[1])?;
                let k = axis_one(n)?;
                let a = &self.axes[k];
                match kw {
                    "RATE" => {
                        if v.abs() > a.limits.max_rate_dps {
                            return Err(refuse_because(
                                code::OUT_OF_RANGE,
                                format!("rate limit {:.1}", a.limits.max_rate_dps),
                            ));
                        }
                        Cmd::Rate(k, v)
                    }
                    _ => {
                        let target = if kw == "MOVE" { v } else { a.pos_demand + v };
                        let ok = match a.limits.kind {
                            AxisKind::Continuous => {
                                v.abs() <= MAX_TRAVEL_DEG
                                    && (kw == "MOVR" || target.abs() <= MAX_TRAVEL_DEG)
                            }
                            AxisKind::Limited { lo_deg, hi_deg } => {
                                target >= lo_deg && target <= hi_deg
                            }
                        };
                        if !ok {
                            return Err(refuse_because(
                                code::OUT_OF_RANGE,
                                format!("target {}", format_4dp(target)),
                            ));
                        }
                        if kw == "MOVE" {
                            Cmd::Move(k, v)
                        } else {
                            Cmd::Movr(k, v)
                        }
                    }
                }
            }
            "EVT" => {
                if args.len() == 1 && args[0] == "OFF" {
                    Cmd::EvtOff
                } else {
                    count(2)?;
                    let n = axis_tok(args[0])?;
                    let d = num(args[1])?;
                    let k = axis_one(n)?;
                    if d < 0.01 {
                        return Err(refuse_because(code::OUT_OF_RANGE, "step >= 0.01 deg"));
                    }
                    Cmd::Evt(k, d)
                }
            }
            _ => return Err(refuse_because(code::UNKNOWN_CMD, kw)),
        };
        Ok(cmd)
    }

    // ------------------------------------------------------------ execution (refusals 7..13)

    fn axes_of(&self, sel: Sel) -> Vec<usize> {
        match sel {
            Sel::All => (0..self.axes.len()).collect(),
            Sel::One(k) => vec![k],
        }
    }

    fn check_motion(&self, k: usize, want: AxisMode, busy_check: bool) -> Result<(), Refusal> {
        if self.estop {
            return Err(refuse(code::ESTOP));
        }
        if self.fault_latched() {
            return Err(refuse(code::FAULT_LATCHED));
        }
        let a = &self.axes[k];
        if !a.armed {
            return Err(refuse(code::NOT_ARMED));
        }
        if a.mode != want {
            return Err(refuse(code::WRONG_MODE));
        }
        if busy_check && a.executing {
            return Err(refuse(code::BUSY));
        }
        Ok(())
    }

    fn execute(&mut self, cmd: &Cmd, t: f64, after: &mut Vec<String>) -> Result<String, Refusal> {
        let locked_ok = matches!(
            cmd,
            Cmd::Idn
                | Cmd::Axes
                | Cmd::Status(_)
                | Cmd::PosQ(_)
                | Cmd::RateQ(_)
                | Cmd::Lim(_)
                | Cmd::ErrQ
                | Cmd::WdogQ
                | Cmd::Ping
                | Cmd::Hello(_)
        );
        if !self.session && !locked_ok {
            return Err(refuse(code::LOCKED));
        }
        match *cmd {
            Cmd::Idn => Ok(self.config.identity.clone()),
            Cmd::Hello(_) => {
                self.session = true;
                self.last_err = None;
                Ok(format!("PROTO 1 AXES {}", self.axes.len()))
            }
            Cmd::Axes => {
                let kinds: Vec<AxisKind> = self.axes.iter().map(|a| a.limits.kind).collect();
                Ok(format_axes(&kinds))
            }
            Cmd::Ping => Ok(ms_of(t).to_string()),
            Cmd::Wdog(ms) => {
                self.wdog_ms = ms;
                Ok(String::new())
            }
            Cmd::WdogQ => Ok(self.wdog_ms.to_string()),
            Cmd::Status(Sel::All) => Ok(protocol::format_status_all(&self.status_at(t))),
            Cmd::Status(Sel::One(k)) => {
                let s = self.status_at(t);
                Ok(format!(
                    "{} T={}",
                    format_axis_status(k as u8 + 1, &s.axes[k]),
                    s.t_ms
                ))
            }
            Cmd::PosQ(k) => Ok(format_4dp(self.status_at(t).axes[k].pos_deg)),
            Cmd::RateQ(k) => Ok(format_4dp(self.status_at(t).axes[k].rate_dps)),
            Cmd::ErrQ => Ok(match self.last_err {
                Some(c) => format!("{c} {}", error_mnemonic(c).unwrap_or("ERROR")),
                None => "0 NONE".into(),
            }),
            Cmd::Lim(k) => Ok(format_lim(k as u8 + 1, &self.axes[k].limits)),
            Cmd::Arm(sel) => {
                if self.estop {
                    return Err(refuse(code::ESTOP));
                }
                if self.fault_latched() {
                    return Err(refuse(code::FAULT_LATCHED));
                }
                for k in self.axes_of(sel) {
                    let a = &mut self.axes[k];
                    a.armed = true;
                    // Cancels the drive-off of a DISARM ramp; the stop goes on.
                    if let Some(s) = a.stop.as_mut() {
                        s.disarm = false;
                    }
                }
                Ok(String::new())
            }
            Cmd::Disarm(sel) => {
                for k in self.axes_of(sel) {
                    let moving = self.axes[k].track.moving_at(t);
                    self.stop_axis(k, t, false, true, after);
                    let a = &mut self.axes[k];
                    a.mode = AxisMode::Off;
                    if moving && let Some(s) = a.stop.as_mut() {
                        s.report = true;
                    }
                }
                Ok(String::new())
            }
            Cmd::Mode(k, mode) => {
                let a = &self.axes[k];
                if mode != AxisMode::Off && !a.armed {
                    return Err(refuse(code::NOT_ARMED));
                }
                if mode == a.mode {
                    return Ok(String::new());
                }
                let moving = a.track.moving_at(t);
                if mode != AxisMode::Off && moving {
                    return Err(refuse(code::WRONG_MODE));
                }
                if mode == AxisMode::Off {
                    self.stop_axis(k, t, moving, false, after);
                }
                let p = self.axes[k].track.at(t).0;
                let a = &mut self.axes[k];
                if !moving {
                    a.pos_demand = p;
                }
                a.rate_demand = 0.0;
                a.mode = mode;
                Ok(String::new())
            }
            Cmd::Prof(k, v, acc) => {
                if self.axes[k].executing {
                    return Err(refuse(code::BUSY));
                }
                self.axes[k].vel_dps = v;
                self.axes[k].acc_dps2 = acc;
                Ok(String::new())
            }
            Cmd::Move(k, target) | Cmd::Movr(k, target) => {
                self.check_motion(k, AxisMode::Pos, true)?;
                let target = if matches!(cmd, Cmd::Movr(..)) {
                    self.axes[k].pos_demand + target
                } else {
                    target
                };
                let t = self.motion_start(k, t);
                let a = &mut self.axes[k];
                let (p, v, _) = a.track.at(t);
                let plan = plan_move(t, p, v, target, a.vel_dps, a.acc_dps2);
                let end = plan.last().map(|s| s.t0).unwrap_or(t);
                a.track.replan(t, plan);
                a.pos_demand = target;
                a.stop = None;
                a.executing = true;
                if end <= t {
                    // Already there: DONE right after the OK.
                    a.executing = false;
                    after.push(format_controller_line(
                        None,
                        &format_event(&Event::Done { axis: k as u8 + 1 }),
                        self.checksum_mode,
                    ));
                } else {
                    a.done_at = Some(end);
                }
                Ok(String::new())
            }
            Cmd::Rate(k, r) => {
                self.check_motion(k, AxisMode::Rate, false)?;
                let t = self.motion_start(k, t);
                let a = &mut self.axes[k];
                let (p, v, _) = a.track.at(t);
                a.rate_demand = r;
                a.stop = None;
                a.limiting_from = None;
                let plan = match a.limits.kind {
                    AxisKind::Limited { lo_deg, hi_deg } if r != 0.0 => {
                        let limit = if r > 0.0 { hi_deg } else { lo_deg };
                        plan_move(t, p, v, limit, r.abs(), a.acc_dps2)
                    }
                    _ => plan_rate(t, p, v, r, a.acc_dps2),
                };
                let at_rate = plan_at_rate(&plan, r);
                if let AxisKind::Limited { .. } = a.limits.kind
                    && r != 0.0
                {
                    // Braking for the limit: the last piece before rest.
                    a.limiting_from = plan
                        .iter()
                        .rev()
                        .nth(1)
                        .filter(|s| s.a * r < 0.0)
                        .map(|s| s.t0)
                        .or_else(|| plan.last().map(|s| s.t0));
                }
                a.track.replan(t, plan);
                match at_rate {
                    Some(tr) if tr <= t => {
                        a.done_at = None;
                        after.push(format_controller_line(
                            None,
                            &format_event(&Event::Done { axis: k as u8 + 1 }),
                            self.checksum_mode,
                        ));
                    }
                    other => a.done_at = other,
                }
                Ok(String::new())
            }
            Cmd::Stop(sel) => {
                for k in self.axes_of(sel) {
                    self.stop_axis(k, t, true, false, after);
                }
                Ok(String::new())
            }
            Cmd::Abort => {
                self.abort_all(t);
                after.push(self.line(None, &format_event(&Event::Aborted)));
                Ok(String::new())
            }
            Cmd::Reset => {
                if self.estop {
                    return Err(refuse(code::ESTOP));
                }
                if self.axes.iter().any(|a| a.armed || a.track.moving_at(t)) {
                    return Err(refuse(code::NOT_STOPPED));
                }
                for a in &mut self.axes {
                    a.fault = 0;
                }
                self.aborted = false;
                self.wdog_tripped = false;
                Ok(String::new())
            }
            Cmd::Mark => {
                self.mark_no += 1;
                let t_ms = ms_of(t) + 1;
                self.pulses_s.push(t_ms as f64 / 1000.0);
                Ok(format!("{} T={t_ms}", self.mark_no))
            }
            Cmd::Evt(k, step) => {
                let p = self.axes[k].track.at(t).0;
                self.evt = Some((k, step, (p / step).floor() as i64));
                self.evt_until_s = t;
                Ok(String::new())
            }
            Cmd::EvtOff => {
                self.evt = None;
                Ok(String::new())
            }
        }
    }
}

/// When a RATE plan reaches its demand `r` (start of the constant-rate
/// piece; `None` if it never does, e.g. braking for a limit first).
fn plan_at_rate(plan: &[Seg], r: f64) -> Option<f64> {
    plan.iter()
        .find(|s| s.a == 0.0 && (s.v0 - r).abs() <= 1e-9)
        .map(|s| s.t0)
}

/// Only the checksum of a line whose tag is malformed.
fn split_frame_checksum_only(line: &str) -> Option<bool> {
    let star = line.rfind('*')?;
    let hex = &line[star + 1..];
    if hex.len() == 2 && hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        let given = u8::from_str_radix(hex, 16).ok()?;
        Some(given == protocol::xor_checksum(&line.as_bytes()[..star]))
    } else {
        None
    }
}
