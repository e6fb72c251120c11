//! The simulated ACUTROL3000: [`AcutrolController`], the controller as a
//! pure state machine over controller time (seconds since power-up), and
//! [`AcutrolSim`] / [`AcutrolHandle`], served over any byte stream or a
//! TCP port on localhost, with ground truth ([`MotionSource`]), the SYNC
//! wiring to the simulated boards ([`SyncLine`]) and fault knobs.
//!
//! The axes move on the exact profiles of [`crate::turntable::motion`] (the
//! same code as the RTC-3 simulator). Where the manuals are silent this
//! controller (see docs/tables/acutrol3000.md for the full table):
//! - runs every program message on the next 1 ms ACP frame, all its
//!   commands on that frame;
//! - stops at the first failing command of a message (the ones before it
//!   took effect) and answers that command's error code;
//! - reports continuous-axis positions in (-180, 180] and goes the least
//!   path to a `:Demand:Position` there; `:Demand:Deltaposition` travels the
//!   whole delta (720 deg is two turns);
//! - powers up with every interlock open, mode Off, limits P/R 100 deg/s
//!   and 100 deg/s^2, Off-mode deceleration at the absolute acceleration;
//! - on a fault of one axis opens every axis' interlock as Fault (the servo
//!   interlock link enabled) and stops each on the abort ramp;
//! - keeps `:Read:Variable?` variable [`CLOCK_VARIABLE`] as the controller
//!   clock in seconds; a rising edge of PROG_OUT bit `sync_bit` of axis 1
//!   is a pulse on the SYNC line at that frame.

use super::acl::{
    self, AbsoluteLimits, Command, Interlock, MESSAGE_MAX, Mode, Response, code, format_absolute,
    parse_nrf,
};
use crate::sim::{MotionSource, SimClock, SyncLine, TableController};
use crate::turntable::motion::{Track, plan_move, plan_rate, plan_stop};
use procedures::device::{AxisKind, DeviceError};
use procedures::kinematics::{TableState, wrap180};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::time::Instant;

/// The supervisor variable the simulator keeps its clock in (s since power-up).
pub const CLOCK_VARIABLE: u32 = 10;

/// A knob on commands whose keyword (`DEMAND:DELTAPOSITION`, `READ:POSITION?`,
/// `*IDN?`) appears in a message; `times: None` is every time.
#[derive(Debug, Clone, PartialEq)]
pub struct Knob {
    pub keyword: String,
    pub times: Option<u32>,
}

impl Knob {
    pub fn always(keyword: &str) -> Self {
        Knob {
            keyword: keyword.to_ascii_uppercase(),
            times: None,
        }
    }
    pub fn times(keyword: &str, n: u32) -> Self {
        Knob {
            keyword: keyword.to_ascii_uppercase(),
            times: Some(n),
        }
    }
    fn hit(&mut self, cmds: &[Command]) -> bool {
        if self.times == Some(0) || !cmds.iter().any(|c| c.keyword() == self.keyword) {
            return false;
        }
        if let Some(n) = self.times.as_mut() {
            *n -= 1;
        }
        true
    }
}

/// What breaks an axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// The drive (amplifier) faults.
    Drive,
    /// The axis' external interlock string opens (a door, a guard).
    InterlockOpened,
}

/// When a scheduled fault happens.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum When {
    AtMs(u64),
    /// Once the axis has turned this many degrees (either way) from where it
    /// was when the fault was armed.
    AfterDeg(f64),
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduledFault {
    /// Axis number 1..n.
    pub axis: u8,
    pub kind: FaultKind,
    pub when: When,
}

/// The fault knobs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AcutrolFaults {
    /// Refuse a message holding the keyword with this error code (nothing
    /// of it is done).
    pub refuse: Vec<(Knob, i32)>,
    /// Do the message, never answer it.
    pub drop_reply: Vec<Knob>,
    /// Do the message, answer it this many ms late.
    pub delay_reply: Vec<(Knob, u64)>,
    /// Do the message, answer with bytes that are not a response block.
    pub garbage_reply: Vec<Knob>,
    /// Do the message, answer with a block header announcing 1 MB.
    pub overlong_reply: Vec<Knob>,
    /// Write every response block in 1-byte TCP segments.
    pub split_replies: bool,
    pub faults: Vec<ScheduledFault>,
    /// Close the connection (FIN) at controller time T, ms.
    pub hang_up_at_ms: Option<u64>,
    /// From controller time T, ms: read and ignore everything, answer
    /// nothing, never close (the peer is gone without a FIN).
    pub go_silent_at_ms: Option<u64>,
}

/// One axis as built.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisBuild {
    pub kind: AxisKind,
    pub absolute: AbsoluteLimits,
}

/// What the simulated ACUTROL3000 drives.
#[derive(Debug, Clone, PartialEq)]
pub struct AcutrolConfig {
    pub axes: Vec<AxisBuild>,
    pub identity: String,
    /// Abort ramp (faults), deg/s^2.
    pub abort_acc_dps2: f64,
    /// Time from a message to its response, ms.
    pub reply_latency_ms: u64,
    pub start_pos_deg: [f64; 3],
    /// Motion history kept for `state_at`, s.
    pub history_s: f64,
    /// The PROG_OUT bit (of axis 1) wired to the boards' SYNC IN.
    pub sync_bit: u8,
    pub faults: AcutrolFaults,
}

impl AcutrolConfig {
    /// `n` (1..3) continuous axes: 400 deg/s, 200 deg/s^2 absolute limits
    /// (the station's standard build, as for the RTC-3).
    pub fn standard(n: usize) -> Self {
        let n = n.clamp(1, 3);
        AcutrolConfig {
            axes: vec![
                AxisBuild {
                    kind: AxisKind::Continuous,
                    absolute: AbsoluteLimits {
                        rate_dps: 400.0,
                        acc_dps2: 200.0,
                        jerk_dps3: 10_000.0,
                        pos_lo_deg: -180.0,
                        pos_hi_deg: 180.0,
                        vtrip_dps: 450.0,
                        tracking_trip_deg: 5.0,
                    },
                };
                n
            ],
            identity: "Acutronic,ACUTROL3000,SIM00001,3.0".into(),
            abort_acc_dps2: 200.0,
            reply_latency_ms: 1,
            start_pos_deg: [0.0; 3],
            history_s: 2.0,
            sync_bit: 3,
            faults: AcutrolFaults::default(),
        }
    }

    /// Make axis `n` limited to `lo..hi` deg.
    pub fn with_limits(mut self, n: u8, lo_deg: f64, hi_deg: f64) -> Self {
        if let Some(a) = self.axes.get_mut(n as usize - 1) {
            a.kind = AxisKind::Limited { lo_deg, hi_deg };
            a.absolute.pos_lo_deg = lo_deg;
            a.absolute.pos_hi_deg = hi_deg;
        }
        self
    }
}

struct Axis {
    build: AxisBuild,
    track: Track,
    mode: Mode,
    interlock: Interlock,
    /// Unwrapped position demand, deg.
    pos_demand: f64,
    last_delta: f64,
    rate_demand: f64,
    /// Mode P and R limits (rate, acc); Off-mode acc.
    p_lim: (f64, f64),
    r_lim: (f64, f64),
    o_acc: f64,
}

/// How the controller answers one message.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    Block(Response),
    /// No answer at all (the drop knob).
    Nothing,
    Garbage,
    Overlong,
}

/// The ACUTROL3000 as a state machine.
pub struct AcutrolController {
    config: AcutrolConfig,
    axes: Vec<Axis>,
    now_s: f64,
    faults: AcutrolFaults,
    /// Reference positions of AfterDeg faults.
    fault_ref: Vec<f64>,
    prog_out: Vec<u16>,
    pulses_s: Vec<f64>,
}

fn ms_tick_after(t: f64) -> f64 {
    ((t * 1000.0).floor() + 1.0) / 1000.0
}

type Exec = Result<Option<String>, (i32, String)>;

fn param(detail: impl Into<String>) -> (i32, String) {
    (code::PARAMETER, detail.into())
}

impl AcutrolController {
    pub fn new(config: AcutrolConfig) -> Self {
        let axes = config
            .axes
            .iter()
            .enumerate()
            .map(|(k, b)| Axis {
                build: b.clone(),
                track: Track::new(0.0, config.start_pos_deg[k.min(2)]),
                mode: Mode::Off,
                interlock: Interlock::Open,
                pos_demand: config.start_pos_deg[k.min(2)],
                last_delta: 0.0,
                rate_demand: 0.0,
                p_lim: (
                    100.0f64.min(b.absolute.rate_dps),
                    100.0f64.min(b.absolute.acc_dps2),
                ),
                r_lim: (
                    100.0f64.min(b.absolute.rate_dps),
                    100.0f64.min(b.absolute.acc_dps2),
                ),
                o_acc: b.absolute.acc_dps2,
            })
            .collect::<Vec<_>>();
        let faults = config.faults.clone();
        let fault_ref = faults
            .faults
            .iter()
            .map(|f| config.start_pos_deg[(f.axis as usize).clamp(1, 3) - 1])
            .collect();
        let n = axes.len();
        AcutrolController {
            config,
            axes,
            now_s: 0.0,
            faults,
            fault_ref,
            prog_out: vec![0; n],
            pulses_s: Vec::new(),
        }
    }

    pub fn config(&self) -> &AcutrolConfig {
        &self.config
    }
    pub fn now_s(&self) -> f64 {
        self.now_s
    }
    pub fn axis_count(&self) -> usize {
        self.axes.len()
    }
    pub fn interlock(&self, axis: u8) -> Interlock {
        self.axes[axis as usize - 1].interlock
    }
    pub fn mode(&self, axis: u8) -> Mode {
        self.axes[axis as usize - 1].mode
    }

    /// SYNC pulses since the last call, controller time s.
    pub fn take_pulses(&mut self) -> Vec<f64> {
        std::mem::take(&mut self.pulses_s)
    }

    /// Exact motion at `t_s` (within the kept history).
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

    // ------------------------------------------------------------ time

    fn fault_due(&self, i: usize, from: f64) -> Option<f64> {
        let f = self.faults.faults[i];
        match f.when {
            When::AtMs(ms) => Some(ms as f64 / 1000.0),
            When::AfterDeg(d) => {
                let a = self.axes.get(f.axis as usize - 1)?;
                let r = self.fault_ref[i];
                let far = from + 1e6;
                [r + d, r - d]
                    .iter()
                    .filter_map(|l| a.track.first_reach(from, far, *l))
                    .reduce(f64::min)
            }
        }
    }

    /// The next time something scheduled happens (s).
    pub fn next_event_s(&self) -> Option<f64> {
        (0..self.faults.faults.len())
            .filter_map(|i| self.fault_due(i, self.now_s))
            .reduce(f64::min)
    }

    /// Let time pass up to `t_s` (never backwards).
    pub fn advance_to(&mut self, t_s: f64) {
        let t_s = t_s.max(self.now_s);
        loop {
            let prev = self.now_s;
            let due = (0..self.faults.faults.len())
                .filter_map(|i| self.fault_due(i, prev).map(|t| (i, t)))
                .filter(|(_, t)| *t <= t_s)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let Some((i, t)) = due else { break };
            let f = self.faults.faults.remove(i);
            self.fault_ref.remove(i);
            self.now_s = t.max(prev);
            self.apply_fault(self.now_s, f.axis, f.kind);
        }
        self.now_s = t_s;
        let keep = self.config.history_s;
        for a in &mut self.axes {
            a.track.forget_before(t_s - keep);
        }
    }

    /// Break axis `axis` now: every axis' interlock opens as Fault (the
    /// servo interlock link), each stops on the abort ramp.
    pub fn apply_fault(&mut self, t: f64, axis: u8, kind: FaultKind) {
        let _ = kind;
        if axis == 0 || axis as usize > self.axes.len() {
            return;
        }
        let acc = self.config.abort_acc_dps2;
        for a in &mut self.axes {
            if a.interlock == Interlock::Closed || a.track.moving_at(t) {
                let (p, v, _) = a.track.at(t);
                a.track.replan(t, plan_stop(t, p, v, acc));
            }
            a.interlock = Interlock::Fault;
            a.mode = Mode::Off;
        }
    }

    pub fn schedule_fault(&mut self, f: ScheduledFault) {
        let k = (f.axis as usize).clamp(1, self.axes.len()) - 1;
        self.fault_ref.push(self.axes[k].track.at(self.now_s).0);
        self.faults.faults.push(f);
    }

    pub fn set_faults(&mut self, faults: AcutrolFaults) {
        self.fault_ref = faults
            .faults
            .iter()
            .map(|f| {
                let k = (f.axis as usize).clamp(1, self.axes.len()) - 1;
                self.axes[k].track.at(self.now_s).0
            })
            .collect();
        self.faults = faults;
    }

    pub fn faults_mut(&mut self) -> &mut AcutrolFaults {
        &mut self.faults
    }

    // ------------------------------------------------------------ motion

    fn replan(&mut self, k: usize, t: f64) {
        let a = &mut self.axes[k];
        let (p, v, _) = a.track.at(t);
        let plan = match (a.interlock, a.mode) {
            (Interlock::Closed, Mode::Position) => {
                plan_move(t, p, v, a.pos_demand, a.p_lim.0, a.p_lim.1)
            }
            (Interlock::Closed, Mode::Rate) => {
                let r = a.rate_demand.clamp(-a.r_lim.0, a.r_lim.0);
                match a.build.kind {
                    AxisKind::Continuous => plan_rate(t, p, v, r, a.r_lim.1),
                    // The limiter brakes to the limit on a limited axis.
                    AxisKind::Limited { lo_deg, hi_deg } if r != 0.0 => {
                        let end = if r > 0.0 { hi_deg } else { lo_deg };
                        plan_move(t, p, v, end, r.abs(), a.r_lim.1)
                    }
                    AxisKind::Limited { .. } => plan_stop(t, p, v, a.r_lim.1),
                }
            }
            // Off mode, or the interlock opened: an orderly stop.
            _ => plan_stop(t, p, v, a.o_acc),
        };
        a.track.replan(t, plan);
    }

    // ------------------------------------------------------------ messages

    /// Answer one program message (without its LF) received at `t_s`.
    pub fn handle_message(&mut self, t_s: f64, text: &str) -> (Answer, u64) {
        let t = ms_tick_after(t_s);
        self.advance_to(t);
        let cmds = match acl::parse_message(text) {
            Ok(c) => c,
            Err(e) => {
                return (
                    Answer::Block(Response {
                        code: code::COMMAND,
                        text: e.to_string(),
                    }),
                    0,
                );
            }
        };
        for (knob, c) in &mut self.faults.refuse {
            if knob.hit(&cmds) {
                return (
                    Answer::Block(Response {
                        code: *c,
                        text: format!("{} refused", knob.keyword),
                    }),
                    0,
                );
            }
        }
        let mut answers = Vec::new();
        let mut result = Response::ok("");
        for c in &cmds {
            match self.exec(t, c) {
                Ok(Some(a)) => answers.push(a),
                Ok(None) => {}
                Err((code, detail)) => {
                    result = Response {
                        code,
                        text: format!("{}: {detail}", c.keyword()),
                    };
                    break;
                }
            }
        }
        if result.code == code::OK {
            result.text = answers.join(";");
        }
        let mut delay = 0;
        for (k, ms) in &mut self.faults.delay_reply {
            if k.hit(&cmds) {
                delay = *ms;
            }
        }
        for k in &mut self.faults.drop_reply {
            if k.hit(&cmds) {
                return (Answer::Nothing, delay);
            }
        }
        for k in &mut self.faults.garbage_reply {
            if k.hit(&cmds) {
                return (Answer::Garbage, delay);
            }
        }
        for k in &mut self.faults.overlong_reply {
            if k.hit(&cmds) {
                return (Answer::Overlong, delay);
            }
        }
        (Answer::Block(result), delay)
    }

    /// Axis numbers of `<axis>` (`ALL` for commands only).
    fn axes_of(&self, s: Option<&String>, query: bool) -> Result<Vec<usize>, (i32, String)> {
        let s = s.ok_or_else(|| param("missing <axis>"))?;
        if s.eq_ignore_ascii_case("ALL") {
            if query {
                return Err(param("ALL is not allowed in a query"));
            }
            return Ok((0..self.axes.len()).collect());
        }
        match s.parse::<usize>() {
            Ok(n) if n >= 1 && n <= self.axes.len() => Ok(vec![n - 1]),
            _ => Err(param(format!(
                "axis '{s}' (the table has axes 1..{})",
                self.axes.len()
            ))),
        }
    }

    fn one_axis(&self, c: &Command, i: usize) -> Result<usize, (i32, String)> {
        Ok(self.axes_of(c.args.get(i), true)?[0])
    }

    fn arg_num(c: &Command, i: usize, what: &str) -> Result<f64, (i32, String)> {
        let s = c
            .args
            .get(i)
            .ok_or_else(|| param(format!("missing {what}")))?;
        parse_nrf(s).ok_or_else(|| param(format!("{what} '{s}' is not a number")))
    }

    fn nargs(c: &Command, n: usize) -> Result<(), (i32, String)> {
        if c.args.len() != n {
            return Err(param(format!(
                "{} argument(s) expected, got {}",
                n,
                c.args.len()
            )));
        }
        Ok(())
    }

    fn reported_pos(&self, k: usize, p: f64) -> f64 {
        match self.axes[k].build.kind {
            AxisKind::Continuous => wrap180(p),
            AxisKind::Limited { .. } => p,
        }
    }

    fn set_mode(&mut self, t: f64, ks: &[usize], mode: Mode) {
        for &k in ks {
            let a = &mut self.axes[k];
            if a.mode != mode && mode == Mode::Rate {
                a.rate_demand = 0.0;
            }
            a.mode = mode;
            self.replan(k, t);
        }
    }

    fn limit_mode(s: Option<&String>) -> Result<char, (i32, String)> {
        let s = s.ok_or_else(|| param("missing <mode>"))?;
        let l = s.to_ascii_lowercase();
        for (name, c) in [("position", 'P'), ("rate", 'R'), ("off", 'O')] {
            if !l.is_empty() && name.starts_with(&l) {
                return Ok(c);
            }
        }
        Err(param(format!(
            "limit mode '{s}' (this controller: Position, Rate, Off)"
        )))
    }

    fn exec(&mut self, t: f64, c: &Command) -> Exec {
        let fmt4 = |v: f64| format!("{v:.4}");
        match (c.path.as_str(), c.query) {
            ("*IDN", true) => Ok(Some(self.config.identity.clone())),
            ("*STB", true) => {
                let faulted = self.axes.iter().any(|a| a.interlock == Interlock::Fault);
                Ok(Some(if faulted { "65" } else { "0" }.into()))
            }
            ("QUERY:SYSTEM", true) => {
                let n = self.axes.len();
                let list: Vec<String> = (1..=n).map(|i| i.to_string()).collect();
                Ok(Some(format!("{n},{}", list.join(","))))
            }
            ("QUERY:ERROR", true) => {
                let s = c
                    .args
                    .first()
                    .ok_or_else(|| param("missing <error code>"))?;
                let n: i32 = s.parse().map_err(|_| param(format!("error code '{s}'")))?;
                Ok(Some(code::describe(n).into()))
            }
            ("READ:POSITION" | "READ:RATE" | "READ:ACCELERATION", true) => {
                Self::nargs(c, 1)?;
                let k = self.one_axis(c, 0)?;
                let (p, v, a) = self.axes[k].track.at(t);
                Ok(Some(match c.path.as_str() {
                    "READ:POSITION" => format!("{:.5}", self.reported_pos(k, p)),
                    "READ:RATE" => format!("{v:.5}"),
                    _ => format!("{a:.5}"),
                }))
            }
            ("READ:VARIABLE", true) => {
                if c.args.is_empty() || c.args.len() > 8 {
                    return Err(param("1 to 8 variables"));
                }
                let mut out = Vec::new();
                for v in &c.args {
                    match v.parse::<u32>() {
                        Ok(CLOCK_VARIABLE) => out.push(format!("{t:.6}")),
                        _ => return Err(param(format!("variable '{v}' is not simulated"))),
                    }
                }
                Ok(Some(out.join(",")))
            }
            ("MODE", true) => {
                Self::nargs(c, 1)?;
                let k = self.one_axis(c, 0)?;
                Ok(Some(self.axes[k].mode.letter().to_string()))
            }
            ("MODE", false) => {
                Self::nargs(c, 2)?;
                let ks = self.axes_of(c.args.first(), false)?;
                let m = acl::parse_mode(&c.args[1])
                    .ok_or_else(|| param(format!("mode '{}'", c.args[1])))?;
                if matches!(m, Mode::Other(_)) {
                    return Err(param(format!("mode '{}' is not simulated", c.args[1])));
                }
                self.set_mode(t, &ks, m);
                Ok(None)
            }
            ("MODE:OFF" | "MODE:POSITION" | "MODE:RATE", false) => {
                Self::nargs(c, 1)?;
                let ks = self.axes_of(c.args.first(), false)?;
                let m = match c.path.as_str() {
                    "MODE:OFF" => Mode::Off,
                    "MODE:POSITION" => Mode::Position,
                    _ => Mode::Rate,
                };
                self.set_mode(t, &ks, m);
                Ok(None)
            }
            ("DEMAND:POSITION", false) => {
                Self::nargs(c, 2)?;
                let k = self.one_axis(c, 0)?;
                let d = Self::arg_num(c, 1, "<position>")?;
                let a = &self.axes[k];
                let target = match a.build.kind {
                    AxisKind::Continuous => {
                        // Least path from where the axis is.
                        let p = a.track.at(t).0;
                        p + wrap180(d - p)
                    }
                    AxisKind::Limited { lo_deg, hi_deg } => {
                        if !(lo_deg..=hi_deg).contains(&d) {
                            return Err(param(format!("position {d} outside {lo_deg}..{hi_deg}")));
                        }
                        d
                    }
                };
                self.axes[k].pos_demand = target;
                if self.axes[k].mode == Mode::Position {
                    self.replan(k, t);
                }
                Ok(None)
            }
            ("DEMAND:POSITION", true) => {
                Self::nargs(c, 1)?;
                let k = self.one_axis(c, 0)?;
                Ok(Some(format!(
                    "{:.5}",
                    self.reported_pos(k, self.axes[k].pos_demand)
                )))
            }
            ("DEMAND:DELTAPOSITION", false) => {
                Self::nargs(c, 2)?;
                let k = self.one_axis(c, 0)?;
                let d = Self::arg_num(c, 1, "<data>")?;
                let a = &self.axes[k];
                let target = a.pos_demand + d;
                if let AxisKind::Limited { lo_deg, hi_deg } = a.build.kind
                    && !(lo_deg..=hi_deg).contains(&target)
                {
                    return Err(param(format!(
                        "position {target} outside {lo_deg}..{hi_deg}"
                    )));
                }
                if d.abs() > 1e9 {
                    return Err(param("delta beyond 1e9 deg"));
                }
                let a = &mut self.axes[k];
                a.pos_demand = target;
                a.last_delta = d;
                if a.mode == Mode::Position {
                    self.replan(k, t);
                }
                Ok(None)
            }
            ("DEMAND:DELTAPOSITION", true) => {
                Self::nargs(c, 1)?;
                let k = self.one_axis(c, 0)?;
                Ok(Some(format!("{:.5}", self.axes[k].last_delta)))
            }
            ("DEMAND:RATE", false) => {
                Self::nargs(c, 2)?;
                let k = self.one_axis(c, 0)?;
                let r = Self::arg_num(c, 1, "<rate>")?;
                let max = self.axes[k].build.absolute.rate_dps;
                if r.abs() > max {
                    return Err(param(format!("rate {r} beyond the absolute limit {max}")));
                }
                self.axes[k].rate_demand = r;
                if self.axes[k].mode == Mode::Rate {
                    self.replan(k, t);
                }
                Ok(None)
            }
            ("DEMAND:RATE", true) => {
                Self::nargs(c, 1)?;
                let k = self.one_axis(c, 0)?;
                Ok(Some(format!("{:.5}", self.axes[k].rate_demand)))
            }
            ("LIMIT:ABSOLUTE", true) => {
                Self::nargs(c, 1)?;
                let k = self.one_axis(c, 0)?;
                Ok(Some(format_absolute(&self.axes[k].build.absolute)))
            }
            ("LIMIT:RATE" | "LIMIT:ACCELERATION", false) => {
                Self::nargs(c, 3)?;
                let m = Self::limit_mode(c.args.first())?;
                let ks = self.axes_of(c.args.get(1), false)?;
                let v = Self::arg_num(c, 2, "<limit>")?;
                let rate = c.path == "LIMIT:RATE";
                for &k in &ks {
                    let abs = self.axes[k].build.absolute;
                    let max = if rate { abs.rate_dps } else { abs.acc_dps2 };
                    if !(v > 0.0 && v <= max) {
                        return Err(param(format!("limit {v} outside 0..{max}")));
                    }
                    if rate && m == 'O' {
                        return Err(param("the Off mode has no rate limit"));
                    }
                }
                for &k in &ks {
                    let a = &mut self.axes[k];
                    match (m, rate) {
                        ('P', true) => a.p_lim.0 = v,
                        ('P', false) => a.p_lim.1 = v,
                        ('R', true) => a.r_lim.0 = v,
                        ('R', false) => a.r_lim.1 = v,
                        _ => a.o_acc = v,
                    }
                    // A new limit reshapes the motion in progress.
                    let mode_of = match m {
                        'P' => Mode::Position,
                        'R' => Mode::Rate,
                        _ => Mode::Off,
                    };
                    if a.mode == mode_of && a.interlock == Interlock::Closed {
                        self.replan(k, t);
                    }
                }
                Ok(None)
            }
            ("LIMIT:RATE" | "LIMIT:ACCELERATION", true) => {
                Self::nargs(c, 2)?;
                let m = Self::limit_mode(c.args.first())?;
                let k = self.axes_of(c.args.get(1), true)?[0];
                let a = &self.axes[k];
                let v = match (m, c.path == "LIMIT:RATE") {
                    ('P', true) => a.p_lim.0,
                    ('P', false) => a.p_lim.1,
                    ('R', true) => a.r_lim.0,
                    ('R', false) => a.r_lim.1,
                    ('O', true) => 0.0,
                    _ => a.o_acc,
                };
                Ok(Some(fmt4(v)))
            }
            ("INTERLOCK:CLOSE", false) => {
                Self::nargs(c, 1)?;
                let ks = self.axes_of(c.args.first(), false)?;
                if let Some(k) = ks
                    .iter()
                    .find(|k| self.axes[**k].interlock == Interlock::Fault)
                {
                    return Err((
                        code::EXECUTION,
                        format!(
                            "axis {} interlock is frozen at Fault (send :Interlock:Reset)",
                            k + 1
                        ),
                    ));
                }
                for &k in &ks {
                    if self.axes[k].interlock == Interlock::Open {
                        self.axes[k].interlock = Interlock::Closed;
                        self.replan(k, t);
                    }
                }
                Ok(None)
            }
            ("INTERLOCK:OPEN", false) => {
                Self::nargs(c, 1)?;
                let ks = self.axes_of(c.args.first(), false)?;
                for &k in &ks {
                    if self.axes[k].interlock == Interlock::Closed {
                        self.axes[k].interlock = Interlock::Open;
                        self.replan(k, t);
                    }
                }
                Ok(None)
            }
            ("INTERLOCK:RESET", false) => {
                Self::nargs(c, 0)?;
                for a in &mut self.axes {
                    if a.interlock == Interlock::Fault {
                        a.interlock = Interlock::Open;
                    }
                }
                Ok(None)
            }
            ("INTERLOCK:CONTROL", true) => {
                Self::nargs(c, 1)?;
                let k = self.one_axis(c, 0)?;
                Ok(Some(self.axes[k].interlock.word().into()))
            }
            ("CONFIGURE:DISCRETE", false) => {
                if !(2..=3).contains(&c.args.len()) {
                    return Err(param("<axis>,<closure>[,<state>]"));
                }
                let ks = self.axes_of(c.args.first(), false)?;
                let closure: u32 = c.args[1]
                    .parse()
                    .map_err(|_| param(format!("closure '{}'", c.args[1])))?;
                for &k in &ks {
                    let old = self.prog_out[k];
                    let new = if let Some(s) = c.args.get(2) {
                        if closure > 15 {
                            return Err(param(format!("bit {closure} outside 0..15")));
                        }
                        match s.as_str() {
                            "0" => old & !(1 << closure),
                            "1" => old | (1 << closure),
                            _ => return Err(param(format!("state '{s}' (0 or 1)"))),
                        }
                    } else {
                        u16::try_from(closure).map_err(|_| param("word beyond 16 bits"))?
                    };
                    let bit = 1u16 << self.config.sync_bit;
                    if k == 0 && old & bit == 0 && new & bit != 0 {
                        self.pulses_s.push(t);
                    }
                    self.prog_out[k] = new;
                }
                Ok(None)
            }
            ("CONFIGURE:DISCRETE", true) => {
                let k = self.one_axis(c, 0)?;
                Ok(Some(match c.args.get(1) {
                    Some(b) => {
                        let b: u32 = b.parse().map_err(|_| param(format!("bit '{b}'")))?;
                        if b > 15 {
                            return Err(param(format!("bit {b} outside 0..15")));
                        }
                        ((self.prog_out[k] >> b) & 1).to_string()
                    }
                    None => self.prog_out[k].to_string(),
                }))
            }
            (p, q) => Err((
                code::COMMAND,
                format!("{} has no {} form", p, if q { "query" } else { "command" }),
            )),
        }
    }
}

// ------------------------------------------------------------ served

/// Shared handle to one simulated ACUTROL3000: ground truth, knobs, clock.
#[derive(Clone)]
pub struct AcutrolHandle {
    clock: SimClock<AcutrolController>,
}

impl TableController for AcutrolController {
    fn now_s(&self) -> f64 {
        AcutrolController::now_s(self)
    }
    fn advance_to(&mut self, t_s: f64) {
        AcutrolController::advance_to(self, t_s)
    }
    fn state_at(&self, t_s: f64) -> TableState {
        AcutrolController::state_at(self, t_s)
    }
}

/// The clock, the SYNC line and `with` are the shared simulator parts.
impl std::ops::Deref for AcutrolHandle {
    type Target = SimClock<AcutrolController>;
    fn deref(&self) -> &Self::Target {
        &self.clock
    }
}

impl AcutrolHandle {
    /// Break an axis now.
    pub fn fault_now(&self, axis: u8, kind: FaultKind) {
        self.with(|c, t| c.apply_fault(t, axis, kind));
    }
    pub fn schedule_fault(&self, f: ScheduledFault) {
        self.with(|c, _| c.schedule_fault(f));
    }
    pub fn set_faults(&self, f: AcutrolFaults) {
        self.with(|c, _| c.set_faults(f));
    }
    /// Change the knobs in place.
    pub fn knobs(&self, f: impl FnOnce(&mut AcutrolFaults)) {
        self.with(|c, _| f(c.faults_mut()));
    }
    pub fn hang_up(&self) {
        self.knobs(|k| k.hang_up_at_ms = Some(0));
    }
    pub fn go_silent(&self) {
        self.knobs(|k| k.go_silent_at_ms = Some(0));
    }
    /// (interlock, mode, true position, true rate) of an axis now.
    pub fn axis(&self, axis: u8) -> (Interlock, Mode, f64, f64) {
        self.with(|c, t| {
            let s = c.state_at(t);
            let k = axis as usize - 1;
            (c.interlock(axis), c.mode(axis), s.pos_deg[k], s.rate_dps[k])
        })
    }
    /// Every axis at rest with its interlock not closed.
    pub fn safe(&self) -> bool {
        self.with(|c, t| {
            let s = c.state_at(t);
            (1..=c.axis_count() as u8)
                .all(|a| c.interlock(a) != Interlock::Closed && s.rate_dps[a as usize - 1] == 0.0)
        })
    }

    fn flush_pulses(&self, c: &mut AcutrolController) {
        self.clock.pulse_at(c.take_pulses());
    }
}

impl MotionSource for AcutrolHandle {
    fn state_at(&self, t: Instant) -> TableState {
        self.clock.state_at(t)
    }
}

/// Why a serve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServeEnd {
    HostClosed,
    HungUp,
}

/// The simulated ACUTROL3000, ready to serve.
pub struct AcutrolSim {
    handle: AcutrolHandle,
}

impl AcutrolSim {
    pub fn new(config: AcutrolConfig) -> Self {
        Self::with_sync(config, SyncLine::new())
    }

    pub fn with_sync(config: AcutrolConfig, sync: SyncLine) -> Self {
        AcutrolSim {
            handle: AcutrolHandle {
                clock: SimClock::new(AcutrolController::new(config), sync),
            },
        }
    }

    pub fn handle(&self) -> AcutrolHandle {
        self.handle.clone()
    }

    pub fn motion(&self) -> Arc<dyn MotionSource> {
        Arc::new(self.handle.clone())
    }

    /// Serve one stream in a task.
    pub fn spawn<S>(&self, stream: S) -> tokio::task::JoinHandle<std::io::Result<ServeEnd>>
    where
        S: AsyncRead + AsyncWrite + Send + Unpin + 'static,
    {
        let h = self.handle.clone();
        tokio::spawn(async move { serve(h, stream).await })
    }

    /// Listen on 127.0.0.1 (`port` 0: any free port) and serve one host
    /// connection after the other. Returns the address and the task.
    pub async fn serve_tcp(
        &self,
        port: u16,
    ) -> Result<(SocketAddr, tokio::task::JoinHandle<()>), DeviceError> {
        let h = self.handle.clone();
        crate::sim::serve_tcp_local(port, move |s| serve(h.clone(), s)).await
    }
}

/// Answer the host on `stream` until it closes or a knob hangs up.
async fn serve<S>(h: AcutrolHandle, stream: S) -> std::io::Result<ServeEnd>
where
    S: AsyncRead + AsyncWrite + Unpin,
{
    let (mut rd, mut wr) = tokio::io::split(stream);
    let mut line: Vec<u8> = Vec::new();
    let mut overflow = false;
    let mut buf = vec![0u8; 4096];
    let latency = Duration::from_millis(h.lock().config().reply_latency_ms);
    loop {
        let (hang_at, silent_at) = {
            let c = h.lock();
            (c.faults.hang_up_at_ms, c.faults.go_silent_at_ms)
        };
        let now_ms = (h.now_s() * 1000.0) as u64;
        let (silent, next_knob) =
            match crate::sim::LinkKnobs::at(now_ms, hang_at, silent_at, |t| h.instant_of(t)) {
                crate::sim::LinkKnobs::HangUp => {
                    h.lock().faults.hang_up_at_ms = None;
                    return Ok(ServeEnd::HungUp);
                }
                crate::sim::LinkKnobs::Serve { silent, next } => (silent, next),
            };
        tokio::select! {
            r = rd.read(&mut buf) => {
                let n = r?;
                if n == 0 {
                    return Ok(ServeEnd::HostClosed);
                }
                if silent {
                    continue;
                }
                for &b in &buf[..n] {
                    if b == b'\n' {
                        if overflow {
                            // TM-8004 2.5: an overflowing message is lost.
                            overflow = false;
                        } else {
                            let text = String::from_utf8_lossy(&line).trim_end_matches('\r').to_string();
                            let (ans, delay) = {
                                let mut c = h.lock();
                                let r = c.handle_message(h.now_s(), &text);
                                h.flush_pulses(&mut c);
                                r
                            };
                            tokio::time::sleep(latency + Duration::from_millis(delay)).await;
                            write_answer(&h, &mut wr, ans).await?;
                        }
                        line.clear();
                    } else if line.len() >= MESSAGE_MAX {
                        overflow = true;
                        line.clear();
                    } else if !overflow {
                        line.push(b);
                    }
                }
            }
            _ = tokio::time::sleep_until(next_knob) => {}
            _ = h.clock.woken() => {}
        }
    }
}

async fn write_answer<W: AsyncWrite + Unpin>(
    h: &AcutrolHandle,
    wr: &mut W,
    ans: Answer,
) -> std::io::Result<()> {
    let bytes = match ans {
        Answer::Nothing => return Ok(()),
        Answer::Block(r) => acl::encode_response(&r),
        Answer::Garbage => b"\xff\xfeOK\r\n garbage \x00\x13".to_vec(),
        Answer::Overlong => {
            let mut v = 0i32.to_le_bytes().to_vec();
            v.extend_from_slice(&(1u32 << 20).to_le_bytes());
            v.extend_from_slice(b"0.0000");
            v
        }
    };
    if h.lock().faults.split_replies {
        for b in bytes {
            wr.write_all(&[b]).await?;
            wr.flush().await?;
            tokio::task::yield_now().await;
        }
    } else {
        wr.write_all(&bytes).await?;
    }
    wr.flush().await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ask(c: &mut AcutrolController, t: f64, msg: &str) -> Response {
        match c.handle_message(t, msg).0 {
            Answer::Block(r) => r,
            a => panic!("{a:?}"),
        }
    }

    #[test]
    fn closes_moves_and_reports_least_path() {
        let mut c = AcutrolController::new(AcutrolConfig::standard(2));
        assert_eq!(
            ask(&mut c, 0.0, "*IDN?").text,
            "Acutronic,ACUTROL3000,SIM00001,3.0"
        );
        assert_eq!(ask(&mut c, 0.0, ":Q:S?").text, "2,1,2");
        assert_eq!(ask(&mut c, 0.0, ":I:C 1;:M:P 1").code, 0);
        assert_eq!(ask(&mut c, 0.0, ":D:P 1,170").code, 0);
        c.advance_to(10.0);
        assert_eq!(ask(&mut c, 10.0, ":R:P? 1;:MODE? 1").text, "170.00000;P");
        // -170 is 20 deg away the short way.
        assert_eq!(ask(&mut c, 10.0, ":D:P 1,-170").code, 0);
        c.advance_to(20.0);
        assert!((c.state_at(20.0).pos_deg[0] - 190.0).abs() < 1e-9);
        assert_eq!(ask(&mut c, 20.0, ":R:P? 1").text, "-170.00000");
        // A delta travels all of it.
        assert_eq!(
            ask(&mut c, 20.0, ":LIM:R P,1,200;A P,1,200;:D:D 1,720").code,
            0
        );
        c.advance_to(40.0);
        assert!((c.state_at(40.0).pos_deg[0] - 910.0).abs() < 1e-9);
    }

    #[test]
    fn errors_name_the_command() {
        let mut c = AcutrolController::new(AcutrolConfig::standard(2));
        let r = ask(&mut c, 0.0, ":R:P? 3");
        assert_eq!(r.code, code::PARAMETER);
        assert!(r.text.contains("READ:POSITION?"), "{}", r.text);
        assert_eq!(ask(&mut c, 0.0, ":R:P? ALL").code, code::PARAMETER);
        assert_eq!(ask(&mut c, 0.0, ":D:Posn 1,3").code, code::COMMAND);
        assert_eq!(ask(&mut c, 0.0, ":LIM:R P,1,401").code, code::PARAMETER);
        // Stops at the first failure; the first command took effect.
        let r = ask(&mut c, 0.0, ":M:P 1;P 7");
        assert_eq!(r.code, code::PARAMETER);
        assert_eq!(c.mode(1), Mode::Position);
    }

    #[test]
    fn fault_freezes_until_reset_and_sync_pulses() {
        let mut c = AcutrolController::new(AcutrolConfig::standard(2));
        ask(&mut c, 0.0, ":I:C ALL;:M:R 1;:D:R 1,50");
        c.advance_to(1.0);
        c.apply_fault(1.0, 1, FaultKind::Drive);
        assert_eq!(ask(&mut c, 1.0, ":I:CONT? 2").text, "Fault");
        assert_eq!(ask(&mut c, 1.0, ":I:C 1").code, code::EXECUTION);
        c.advance_to(3.0);
        assert_eq!(c.state_at(3.0).rate_dps[0], 0.0);
        assert_eq!(ask(&mut c, 3.0, ":I:R;C 1").code, 0);
        assert_eq!(c.interlock(1), Interlock::Closed);
        let r = ask(&mut c, 3.0, ":CONF:DISC 1,3,1;:R:V? 10");
        assert_eq!(r.text, "3.001000");
        assert_eq!(c.take_pulses(), vec![3.001]);
        ask(&mut c, 3.0, ":CONF:DISC 1,3,0");
        ask(&mut c, 3.0, ":CONF:DISC 1,3,1");
        assert_eq!(c.take_pulses().len(), 1);
    }
}
