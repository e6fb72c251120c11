//! The simulated ESPEC P300 (or SCP-220) and its chamber:
//! [`P300Controller`], the controller and the air and board temperatures as
//! a pure state machine over controller time (seconds since power-up), and
//! [`P300Sim`] / [`P300Handle`], served over any byte stream or a TCP port
//! on localhost, on tokio's clock (the paused, accelerated clock of the
//! simulated runs, or real time under `station sim`).
//!
//! Must not: hold the thermal physics or the knobs' timeline, which every
//! make's simulator shares ([`super::plant`]: the air, the board, the door,
//! alarms at a time). This module is the P300's command set over them; the
//! reported temperatures have the controller's 0.1 degC resolution.
//!
//! Where the public sources are silent this controller (see
//! docs/chambers/espec-p300.md for the full table): acknowledges a setting
//! with `OK:<the command>`; answers an unknown command `NA:CMD ERR`, a bad
//! or missing parameter `NA:PARA ERR`, a value outside its range
//! `NA:DATA OUT OF RANGE`, a start while an alarm is active
//! `NA:CHB NOT READY`; on an alarm stops controlling and reports STANDBY.

use super::p300::{self, Command, Controller, LINE_MAX, Mode, NaReason, SetMode};
use super::plant::{self, AlarmsAt, Controlled, DoorWindows, Physics, Plant};
use super::served::{ChamberHandle, ChamberSim, SimController};
use crate::sim::LinkKnobs;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite};

/// The alarm codes this simulator raises (the public sources list the
/// codes, not their meanings: these are assumed, see the chamber manual).
pub mod alarm_code {
    /// The air went above the high temperature alarm limit.
    pub const HIGH_LIMIT: u16 = 1;
    /// The air went below the low temperature alarm limit.
    pub const LOW_LIMIT: u16 = 2;
    /// The door switch: the door is open.
    pub const DOOR: u16 = 26;
    /// A heater or refrigerator fault (the `alarm_at_ms` knob's default).
    pub const EQUIPMENT: u16 = 6;
}

/// A knob on command lines whose head (the words before the first comma:
/// `TEMP?`, `TEMP`, `MODE`, `RUN PRGM`) matches; `times: None` is every time.
#[derive(Debug, Clone, PartialEq)]
pub struct Knob {
    pub head: String,
    pub times: Option<u32>,
}

impl Knob {
    pub fn always(head: &str) -> Self {
        Knob {
            head: head.to_ascii_uppercase(),
            times: None,
        }
    }
    pub fn times(head: &str, n: u32) -> Self {
        Knob {
            head: head.to_ascii_uppercase(),
            times: Some(n),
        }
    }
    fn hit(&mut self, head: &str) -> bool {
        if self.times == Some(0) || head != self.head {
            return false;
        }
        if let Some(n) = self.times.as_mut() {
            *n -= 1;
        }
        true
    }
}

/// The fault knobs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChamberFaults {
    /// Refuse the command with this reason (nothing of it is done).
    pub refuse: Vec<(Knob, NaReason)>,
    /// Do the command, never answer it.
    pub drop_reply: Vec<Knob>,
    /// Do the command, answer it this many ms late.
    pub delay_reply: Vec<(Knob, u64)>,
    /// Do the command, answer with bytes that are not a text line.
    pub garbage_reply: Vec<Knob>,
    /// Do the command, answer with a line far longer than any reply.
    pub overlong_reply: Vec<Knob>,
    /// Write every reply in 1-byte TCP segments.
    pub split_replies: bool,
    /// Raise alarm `code` at controller time `ms` (latched until cleared
    /// at the panel: [`P300Handle::clear_alarms`]).
    pub alarms: Vec<(u64, u16)>,
    /// Open the door at the first time, close it at the second (ms).
    pub door_open: Vec<(u64, u64)>,
    /// Close the connection (FIN) at controller time T, ms.
    pub hang_up_at_ms: Option<u64>,
    /// From controller time T, ms: read and ignore everything, answer
    /// nothing, never close (the adapter lost its serial side).
    pub go_silent_at_ms: Option<u64>,
}

/// The simulated chamber as built.
#[derive(Debug, Clone, PartialEq)]
pub struct P300Config {
    pub controller: Controller,
    /// The `ROM?` answer.
    pub rom: String,
    /// The settable temperature range, degC (`NA:DATA OUT OF RANGE` outside).
    pub temp_min_c: f64,
    pub temp_max_c: f64,
    /// The chamber's thermal constants (the air, the board, the door).
    pub physics: Physics,
    /// A product sensor (PTCON) on the board: `MON PTC?` answers.
    pub product_sensor: bool,
    /// The controller's think time per command, ms.
    pub reply_latency_ms: u64,
    /// The serial leg (behind the TCP adapter, or the RS-232 link) at this
    /// baud rate adds 10 bits per byte each way; `None`: no serial leg.
    pub serial_baud: Option<u32>,
    pub faults: ChamberFaults,
}

impl P300Config {
    /// A bench-top temperature chamber on a P300: -40..+150 degC, the
    /// physics of [`Physics::bench_top`] (4 degC/min heating, 3 degC/min
    /// cooling, the board 7 minutes behind the air).
    pub fn standard() -> Self {
        P300Config {
            controller: Controller::P300,
            rom: "P300 V1.04 SIM".into(),
            temp_min_c: -40.0,
            temp_max_c: 150.0,
            physics: Physics::bench_top(),
            product_sensor: true,
            reply_latency_ms: 20,
            serial_baud: Some(p300::DEFAULT_BAUD),
            faults: ChamberFaults::default(),
        }
    }

    /// The same chamber on an SCP-220 controller.
    pub fn scp220() -> Self {
        P300Config {
            controller: Controller::Scp220,
            rom: "SCP220 V2.10 SIM".into(),
            ..Self::standard()
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Program {
    t0_s: f64,
    from_c: f64,
    to_c: f64,
    dur_s: f64,
}

impl Program {
    fn sp_at(&self, t: f64) -> f64 {
        let f = ((t - self.t0_s) / self.dur_s).clamp(0.0, 1.0);
        self.from_c + (self.to_c - self.from_c) * f
    }
    fn ended(&self, t: f64) -> bool {
        t >= self.t0_s + self.dur_s
    }
}

/// How the controller answers one command line.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    Line(String),
    /// No answer at all (the drop knob).
    Nothing,
    Garbage,
    Overlong,
}

/// The P300 and its chamber as a state machine.
pub struct P300Controller {
    config: P300Config,
    faults: ChamberFaults,
    now_s: f64,
    mode: Mode,
    constant_sp_c: f64,
    hi_limit_c: f64,
    lo_limit_c: f64,
    program: Option<Program>,
    alarms: Vec<u16>,
    plant: Plant,
}

impl P300Controller {
    pub fn new(config: P300Config) -> Self {
        P300Controller {
            faults: config.faults.clone(),
            now_s: 0.0,
            mode: Mode::Standby,
            constant_sp_c: config.physics.start_c,
            hi_limit_c: config.temp_max_c,
            lo_limit_c: config.temp_min_c,
            program: None,
            alarms: Vec::new(),
            plant: Plant::new(config.physics.clone()),
            config,
        }
    }

    pub fn config(&self) -> &P300Config {
        &self.config
    }
    pub fn now_s(&self) -> f64 {
        self.now_s
    }
    pub fn mode(&self) -> Mode {
        self.mode
    }
    /// True air temperature, degC (not quantised).
    pub fn air_c(&self) -> f64 {
        self.plant.air_c
    }
    /// True board temperature, degC: what the chips' sensors see.
    pub fn board_c(&self) -> f64 {
        self.plant.board_c
    }
    pub fn alarms(&self) -> &[u16] {
        &self.alarms
    }
    pub fn door_is_open(&self) -> bool {
        self.plant.door_open
    }
    pub fn faults_mut(&mut self) -> &mut ChamberFaults {
        &mut self.faults
    }
    /// The set point controlled to now, degC.
    pub fn setpoint_c(&self) -> f64 {
        match (self.mode, self.program) {
            (Mode::Run, Some(p)) => p.sp_at(self.now_s),
            _ => self.constant_sp_c,
        }
    }
    /// True while the chamber heats or cools to a set point.
    pub fn controlling(&self) -> bool {
        self.alarms.is_empty() && matches!(self.mode, Mode::Constant | Mode::Run)
    }

    /// Let time pass up to `t_s` (never backwards).
    pub fn advance_to(&mut self, t_s: f64) {
        plant::advance_to(self, t_s);
    }

    fn check_limits(&mut self) {
        if self.plant.air_c > self.hi_limit_c {
            self.raise_alarm(alarm_code::HIGH_LIMIT);
        } else if self.plant.air_c < self.lo_limit_c {
            self.raise_alarm(alarm_code::LOW_LIMIT);
        }
    }

    /// An alarm: the chamber stops controlling and reports STANDBY.
    pub fn raise_alarm(&mut self, code: u16) {
        if !self.alarms.contains(&code) {
            self.alarms.push(code);
            self.alarms.sort_unstable();
        }
        if self.mode != Mode::Off {
            self.mode = Mode::Standby;
        }
        self.program = None;
    }

    /// The operator clears the latched alarms at the panel (the door's
    /// stays while the door is open).
    pub fn clear_alarms(&mut self) {
        let open = self.plant.door_open;
        self.alarms.retain(|c| *c == alarm_code::DOOR && open);
    }

    /// The door switch.
    pub fn set_door(&mut self, open: bool) {
        self.plant.door_open = open;
        if open {
            self.raise_alarm(alarm_code::DOOR);
        } else {
            self.alarms.retain(|c| *c != alarm_code::DOOR);
        }
    }

    // ------------------------------------------------------------ commands

    fn in_range(&self, c: f64) -> bool {
        (self.config.temp_min_c..=self.config.temp_max_c).contains(&c)
    }

    fn start_allowed(&self) -> Result<(), NaReason> {
        if self.alarms.is_empty() {
            Ok(())
        } else {
            Err(NaReason::ChbNotReady)
        }
    }

    fn mode_word(&self, detail: bool) -> &'static str {
        match (self.mode, detail, self.program) {
            (Mode::Run, true, Some(p)) if p.ended(self.now_s) => "RMT RUN END HOLD",
            (Mode::Run, true, _) => "RMT RUN",
            (m, _, _) => m.wire(),
        }
    }

    fn execute(&mut self, cmd: Command, echo: &str) -> Result<String, NaReason> {
        let q = |v: f64| format!("{v:.1}");
        let scp = self.config.controller == Controller::Scp220;
        let ok = || Ok(format!("OK:{echo}"));
        match cmd {
            Command::Rom { display: false } => Ok(self.config.rom.clone()),
            Command::Rom { display: true } => Ok("DISP V1.00 SIM".into()),
            Command::Type => Ok(format!(
                "T,{},{}",
                match self.config.controller {
                    Controller::P300 => "P300",
                    Controller::Scp220 => "SCP220",
                },
                q(self.config.temp_max_c)
            )),
            Command::Mode { detail } | Command::Mon { detail } if detail && scp => {
                Err(NaReason::ParaErr)
            }
            Command::Mode { detail } => Ok(self.mode_word(detail).into()),
            Command::Mon { detail } => Ok(format!(
                "{},,{},{}",
                q(self.plant.air_c),
                self.mode_word(detail),
                self.alarms.len()
            )),
            Command::MonPtc if self.config.product_sensor => Ok(format!(
                "{},{},{},{}",
                q(self.plant.board_c),
                q(self.plant.air_c),
                self.mode.wire(),
                self.alarms.len()
            )),
            Command::TempPtc if self.config.product_sensor => Ok(format!(
                "OFF,{},{},{},{},0.0,0.0",
                q(self.plant.board_c),
                q(self.plant.air_c),
                q(self.setpoint_c()),
                q(self.setpoint_c())
            )),
            Command::MonPtc | Command::TempPtc | Command::Humi => Err(NaReason::ContNotReady(1)),
            Command::Temp => Ok(format!(
                "{},{},{},{}",
                q(self.plant.air_c),
                q(self.setpoint_c()),
                q(self.hi_limit_c),
                q(self.lo_limit_c)
            )),
            Command::Alarm => Ok(std::iter::once(self.alarms.len().to_string())
                .chain(self.alarms.iter().map(|c| c.to_string()))
                .collect::<Vec<_>>()
                .join(",")),
            Command::ConstantSetTemp => Ok(format!("{},ON", q(self.constant_sp_c))),
            Command::KeyProtect => Ok("OFF".into()),
            Command::RunPrgmMon => match (self.mode, self.program) {
                (Mode::Run, Some(p)) => {
                    let left = ((p.t0_s + p.dur_s - self.now_s).max(0.0) / 60.0).ceil() as u32;
                    Ok(format!(
                        "1,{},{}:{:02},0",
                        q(p.sp_at(self.now_s)),
                        left / 60,
                        left % 60
                    ))
                }
                _ => Err(NaReason::ContNotReady(2)),
            },
            Command::SetTemp { sp_c, hi_c, lo_c } => {
                for v in [sp_c, hi_c, lo_c].into_iter().flatten() {
                    if !self.in_range(v) {
                        return Err(NaReason::DataOutOfRange);
                    }
                }
                let hi = hi_c.unwrap_or(self.hi_limit_c);
                let lo = lo_c.unwrap_or(self.lo_limit_c);
                if hi <= lo {
                    return Err(NaReason::DataOutOfRange);
                }
                let sp = sp_c.unwrap_or(self.constant_sp_c);
                if sp > hi || sp < lo {
                    return Err(NaReason::DataOutOfRange);
                }
                self.constant_sp_c = sp;
                self.hi_limit_c = hi;
                self.lo_limit_c = lo;
                ok()
            }
            Command::SetMode(SetMode::Off) | Command::Power(false) => {
                self.mode = Mode::Off;
                self.program = None;
                ok()
            }
            Command::SetMode(SetMode::Standby) => {
                self.mode = Mode::Standby;
                self.program = None;
                ok()
            }
            Command::SetMode(SetMode::Constant) | Command::Power(true) => {
                self.start_allowed()?;
                self.mode = Mode::Constant;
                self.program = None;
                ok()
            }
            // The simulator holds no stored programs.
            Command::SetMode(SetMode::Run(_)) => Err(NaReason::DataNotReady),
            Command::RunPrgm {
                from_c,
                to_c,
                minutes,
            } => {
                let to_c = to_c.unwrap_or(from_c);
                if !self.in_range(from_c) || !self.in_range(to_c) || minutes == 0 {
                    return Err(NaReason::DataOutOfRange);
                }
                if minutes > 99 * 60 + 59 {
                    return Err(NaReason::DataOutOfRange);
                }
                self.start_allowed()?;
                self.program = Some(Program {
                    t0_s: self.now_s,
                    from_c,
                    to_c,
                    dur_s: minutes as f64 * 60.0,
                });
                self.mode = Mode::Run;
                ok()
            }
            Command::PrgmEnd => match self.mode {
                Mode::Run => {
                    self.mode = Mode::Standby;
                    self.program = None;
                    ok()
                }
                _ => Err(NaReason::ContNotReady(2)),
            },
        }
    }

    /// Answer one command line (without CR LF) received at `t_s`; the
    /// second value is the extra delay a knob asks for, ms.
    pub fn handle_line(&mut self, t_s: f64, line: &str) -> (Answer, u64) {
        self.advance_to(t_s);
        let (_addr, text) = p300::split_address(line);
        let head = text
            .split(',')
            .next()
            .unwrap_or("")
            .trim()
            .to_ascii_uppercase();
        for (k, why) in &mut self.faults.refuse {
            if k.hit(&head) {
                return (Answer::Line(why.to_string()), 0);
            }
        }
        let reply = match p300::parse_command(text) {
            Ok(cmd) => match self.execute(cmd, text.trim()) {
                Ok(s) => s,
                Err(na) => na.to_string(),
            },
            Err(na) => na.to_string(),
        };
        let mut delay = 0;
        for (k, ms) in &mut self.faults.delay_reply {
            if k.hit(&head) {
                delay += *ms;
            }
        }
        let f = &mut self.faults;
        let answer = if f.drop_reply.iter_mut().any(|k| k.hit(&head)) {
            Answer::Nothing
        } else if f.garbage_reply.iter_mut().any(|k| k.hit(&head)) {
            Answer::Garbage
        } else if f.overlong_reply.iter_mut().any(|k| k.hit(&head)) {
            Answer::Overlong
        } else {
            Answer::Line(reply)
        };
        (answer, delay)
    }
}

impl Controlled for P300Controller {
    fn now_s(&self) -> f64 {
        self.now_s
    }
    fn set_now_s(&mut self, t_s: f64) {
        self.now_s = t_s;
    }
    fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }
    fn control_setpoint_c(&self) -> Option<f64> {
        self.controlling().then(|| self.setpoint_c())
    }
    fn schedule_mut(&mut self) -> (&mut AlarmsAt, &mut DoorWindows) {
        (&mut self.faults.alarms, &mut self.faults.door_open)
    }
    fn raise_alarm(&mut self, code: u16) {
        P300Controller::raise_alarm(self, code);
    }
    fn set_door(&mut self, open: bool) {
        P300Controller::set_door(self, open);
    }
    fn check_limits(&mut self) {
        P300Controller::check_limits(self);
    }
}

// ---------------------------------------------------------------- serving

/// A handle on the running simulator: its ground truth and its knobs.
pub type P300Handle = ChamberHandle<P300Controller>;
/// The simulated chamber, ready to serve (on a stream, or a localhost TCP
/// port as a serial-to-Ethernet adapter does).
pub type P300Sim = ChamberSim<P300Controller>;

impl P300Handle {
    pub fn mode(&self) -> Mode {
        self.with(|c| c.mode())
    }
    pub fn alarms(&self) -> Vec<u16> {
        self.with(|c| c.alarms().to_vec())
    }
}

/// How a served connection ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServeEnd {
    HostClosed,
    HungUp,
}

impl SimController for P300Controller {
    type Config = P300Config;
    type Faults = ChamberFaults;
    type End = ServeEnd;
    fn build(config: P300Config) -> Self {
        P300Controller::new(config)
    }
    fn plant(&self) -> &Plant {
        &self.plant
    }
    fn controlling(&self) -> bool {
        P300Controller::controlling(self)
    }
    fn clear_alarms(&mut self) {
        P300Controller::clear_alarms(self);
    }
    fn faults_mut(&mut self) -> &mut ChamberFaults {
        &mut self.faults
    }
    fn link_knobs_mut(&mut self) -> (&mut Option<u64>, &mut Option<u64>) {
        (
            &mut self.faults.hang_up_at_ms,
            &mut self.faults.go_silent_at_ms,
        )
    }
    fn serve<S>(
        h: P300Handle,
        stream: S,
    ) -> impl std::future::Future<Output = std::io::Result<ServeEnd>> + Send
    where
        S: AsyncRead + AsyncWrite + Send + Unpin + 'static,
    {
        serve(h, stream)
    }
}

/// Time on the serial leg for `bytes` at `baud` (10 bits a byte).
fn wire_time(baud: Option<u32>, bytes: usize) -> Duration {
    match baud {
        Some(b) if b > 0 => Duration::from_secs_f64(bytes as f64 * 10.0 / b as f64),
        _ => Duration::ZERO,
    }
}

/// Answer the host on `stream` until it closes or a knob hangs up.
async fn serve<S>(h: P300Handle, stream: S) -> std::io::Result<ServeEnd>
where
    S: AsyncRead + AsyncWrite + Unpin,
{
    let (mut rd, mut wr) = tokio::io::split(stream);
    let mut line: Vec<u8> = Vec::new();
    let mut overflow = false;
    let mut buf = vec![0u8; 1024];
    let (latency, baud) = {
        let c = h.cell.lock();
        (
            Duration::from_millis(c.config().reply_latency_ms),
            c.config().serial_baud,
        )
    };
    loop {
        let (silent, next_knob) = match h.link_now() {
            LinkKnobs::HangUp => return Ok(ServeEnd::HungUp),
            LinkKnobs::Serve { silent, next } => (silent, next),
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
                        let text = String::from_utf8_lossy(&line)
                            .trim_end_matches('\r')
                            .to_string();
                        let received = line.len() + 1;
                        line.clear();
                        let (ans, delay) = if std::mem::take(&mut overflow) {
                            // An over-long line cannot be a command.
                            (Answer::Line(NaReason::CmdErr.to_string()), 0)
                        } else {
                            let now = h.now_s();
                            h.cell.lock().handle_line(now, &text)
                        };
                        let sent = match &ans {
                            Answer::Line(l) => l.len() + 2,
                            _ => 16,
                        };
                        tokio::time::sleep(
                            wire_time(baud, received + sent)
                                + latency
                                + Duration::from_millis(delay),
                        )
                        .await;
                        write_answer(&h, &mut wr, ans).await?;
                    } else if line.len() >= LINE_MAX {
                        overflow = true;
                        line.clear();
                    } else if !overflow {
                        line.push(b);
                    }
                }
            }
            _ = tokio::time::sleep_until(next_knob) => {}
            _ = h.cell.changed() => {}
        }
    }
}

async fn write_answer<W: AsyncWrite + Unpin>(
    h: &P300Handle,
    wr: &mut W,
    ans: Answer,
) -> std::io::Result<()> {
    let bytes = match ans {
        Answer::Nothing => return Ok(()),
        Answer::Line(l) => format!("{l}\r\n").into_bytes(),
        Answer::Garbage => b"\xff\xfe23.\x005\x13\r\n".to_vec(),
        Answer::Overlong => {
            let mut v = vec![b'9'; 4 * LINE_MAX];
            v.extend_from_slice(b"\r\n");
            v
        }
    };
    let split = h.cell.lock().faults.split_replies;
    crate::chamber::served::write_reply(wr, &bytes, split).await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ask(c: &mut P300Controller, t: f64, line: &str) -> String {
        match c.handle_line(t, line).0 {
            Answer::Line(l) => l,
            a => panic!("{a:?}"),
        }
    }

    #[test]
    fn air_is_rate_limited_and_the_board_lags() {
        let mut c = P300Controller::new(P300Config::standard());
        assert_eq!(ask(&mut c, 0.0, "TEMP, S63.0"), "OK:TEMP, S63.0");
        assert_eq!(ask(&mut c, 0.0, "MODE,CONSTANT"), "OK:MODE,CONSTANT");
        // 40 degC at 4 degC/min: rate-limited for most of the way.
        c.advance_to(300.0);
        assert!((c.air_c() - 43.0).abs() < 1e-6, "{}", c.air_c());
        assert!(c.board_c() < c.air_c() - 5.0, "{}", c.board_c());
        c.advance_to(7200.0);
        assert!((c.air_c() - 63.0).abs() < 1e-3);
        assert!((c.board_c() - 64.5).abs() < 1e-3, "{}", c.board_c());
        // Standby: drifts to the room.
        ask(&mut c, 7200.0, "MODE,STANDBY");
        c.advance_to(7200.0 + 1800.0);
        let expect = 23.0 + 40.0 * (-1.0f64).exp();
        assert!((c.air_c() - expect).abs() < 0.05, "{}", c.air_c());
    }

    #[test]
    fn a_remote_program_ramps_linearly() {
        let mut c = P300Controller::new(P300Config::standard());
        assert_eq!(
            ask(&mut c, 0.0, "RUN PRGM, TEMP23.0 TIME0:20 GOTEMP33.0"),
            "OK:RUN PRGM, TEMP23.0 TIME0:20 GOTEMP33.0"
        );
        c.advance_to(600.0);
        assert!((c.setpoint_c() - 28.0).abs() < 1e-9);
        // 0.5 degC/min: the air follows a tau behind.
        assert!((c.air_c() - (28.0 - 0.5 / 60.0 * 90.0)).abs() < 0.05);
        assert_eq!(ask(&mut c, 600.0, "RUN PRGM MON?"), "1,28.0,0:10,0");
        assert_eq!(ask(&mut c, 600.0, "MODE?,DETAIL"), "RMT RUN");
        assert_eq!(ask(&mut c, 1300.0, "MODE?,DETAIL"), "RMT RUN END HOLD");
        assert_eq!(ask(&mut c, 1300.0, "TEMP?").split(',').nth(1), Some("33.0"));
    }

    #[test]
    fn honest_refusals_alarms_and_the_door() {
        let mut c = P300Controller::new(P300Config::standard());
        assert_eq!(ask(&mut c, 0.0, "TEMP, S200.0"), "NA:DATA OUT OF RANGE");
        assert_eq!(ask(&mut c, 0.0, "TEMP, S"), "NA:PARA ERR");
        assert_eq!(ask(&mut c, 0.0, "HELLO 1"), "NA:CMD ERR");
        assert_eq!(ask(&mut c, 0.0, "HUMI?"), "NA:CONT NOT READY-1");
        assert_eq!(ask(&mut c, 0.0, "MODE,RUN1"), "NA:DATA NOT READY");
        assert_eq!(ask(&mut c, 0.0, "PRGM,END"), "NA:CONT NOT READY-2");
        assert_eq!(ask(&mut c, 0.0, "1,MODE?"), "STANDBY");
        assert_eq!(
            ask(&mut c, 0.0, "TEMP, S60.0 H50.0 L-10.0"),
            "NA:DATA OUT OF RANGE"
        );
        assert_eq!(
            ask(&mut c, 0.0, "TEMP, S40.0 H50.0 L-10.0"),
            "OK:TEMP, S40.0 H50.0 L-10.0"
        );
        ask(&mut c, 0.0, "MODE,CONSTANT");
        c.set_door(true);
        assert_eq!(ask(&mut c, 1.0, "ALARM?"), "1,26");
        assert_eq!(ask(&mut c, 1.0, "MON?"), "23.0,,STANDBY,1");
        assert_eq!(ask(&mut c, 1.0, "MODE,CONSTANT"), "NA:CHB NOT READY");
        c.set_door(false);
        assert_eq!(ask(&mut c, 2.0, "ALARM?"), "0");
        assert_eq!(ask(&mut c, 2.0, "MODE,CONSTANT"), "OK:MODE,CONSTANT");
        // Over the high limit: latched until cleared at the panel.
        assert_eq!(ask(&mut c, 2.0, "TEMP, H30.0"), "NA:DATA OUT OF RANGE");
        c.raise_alarm(alarm_code::EQUIPMENT);
        assert_eq!(ask(&mut c, 3.0, "ALARM?"), "1,6");
        c.advance_to(100.0);
        assert_eq!(c.alarms(), [6]);
        c.clear_alarms();
        assert!(c.alarms().is_empty());
    }
}
