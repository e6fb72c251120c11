//! The ESPEC P300 / SCP-220 communication codec: pure functions over
//! bytes and lines, shared by the client and the simulator.
//!
//! The link is ASCII lines ended by CR LF, one command per line and one
//! reply line per command (RS-232 9600 8N1 by default, or TCP port 10001 of
//! a serial-to-Ethernet adapter). On an RS-485 bus a command line carries
//! the controller's address: `1,TEMP?`. A reply is data (`23.5,25.0,150.0,-70.0`),
//! the acknowledgement of a setting (`OK:TEMP, S25.0`), or a refusal
//! `NA:<reason>` (`NA:CMD ERR`, `NA:DATA OUT OF RANGE`, ...).
//!
//! What is known from the public sources and what is assumed (line length,
//! the acknowledgement's form, timing): docs/chambers/espec-p300.md.

use std::fmt;

/// The TCP port of the serial-to-Ethernet adapter ESPEC's library uses.
pub const DEFAULT_TCP_PORT: u16 = 10001;
/// The controller's default RS-232 speed (8N1).
pub const DEFAULT_BAUD: u32 = 9600;
/// Longest command or reply line, bytes without CR LF (assumed: the
/// longest documented reply, a program step, is well under 200 bytes).
pub const LINE_MAX: usize = 256;

/// The controller family (both speak the same command set; the SCP-220 has
/// no `,DETAIL` forms and fewer program slots).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Controller {
    P300,
    Scp220,
}

impl Controller {
    /// From the `ROM?` answer: a P300's starts with `P3`.
    pub fn from_rom(rom: &str) -> Controller {
        if rom.trim_start().starts_with("P3") {
            Controller::P300
        } else {
            Controller::Scp220
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Controller::P300 => "P300",
            Controller::Scp220 => "SCP-220",
        }
    }
}

/// The operating mode `MODE?` reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Controller off (no control, no monitoring alarms).
    Off,
    /// Powered, not controlling: the chamber drifts to the room.
    Standby,
    /// Holding the constant set point.
    Constant,
    /// Running a program (`RUN`, or with `,DETAIL` `RUN PAUSE`, `RMT RUN`, ...).
    Run,
}

impl Mode {
    pub fn wire(self) -> &'static str {
        match self {
            Mode::Off => "OFF",
            Mode::Standby => "STANDBY",
            Mode::Constant => "CONSTANT",
            Mode::Run => "RUN",
        }
    }
}

/// Parse a mode word, with or without the `,DETAIL` suffixes.
pub fn parse_mode(s: &str) -> Option<Mode> {
    let s = s.trim();
    match s {
        "OFF" => Some(Mode::Off),
        "STANDBY" => Some(Mode::Standby),
        "CONSTANT" => Some(Mode::Constant),
        "RUN" | "RUN PAUSE" | "RUN END HOLD" | "RMT RUN" | "RMT RUN PAUSE" | "RMT RUN END HOLD" => {
            Some(Mode::Run)
        }
        _ => None,
    }
}

/// Why the controller refused a command (`NA:<reason>`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NaReason {
    /// `CMD ERR`: the command is not recognised.
    CmdErr,
    /// `ADDR ERR`: bad RS-485 address.
    AddrErr,
    /// `CONT NOT READY-<n>`: the controller cannot do it now (1: no
    /// humidity / product control fitted, 2: no program running, 3: not
    /// on this controller, 4: keys cannot lock while off, 5: time signal
    /// not enabled).
    ContNotReady(u8),
    /// `DATA NOT READY`: the program named does not exist.
    DataNotReady,
    /// `PARA ERR`: a parameter is missing or not understood.
    ParaErr,
    /// `DATA OUT OF RANGE`: a value outside what the controller allows.
    DataOutOfRange,
    /// `PROTECT ON`: data protection is on at the panel.
    ProtectOn,
    /// `PRGM WRITE ERR-<n>`: program editing refused.
    PrgmWriteErr(u8),
    /// `INVALID REQ`: function not supported.
    InvalidReq,
    /// `CHB NOT READY`: the chamber cannot act now (an alarm is active).
    ChbNotReady,
    /// Any other reason text, kept as sent.
    Other(String),
}

impl NaReason {
    pub fn parse(s: &str) -> NaReason {
        let s = s.trim();
        let num = |p: &str| s.strip_prefix(p).and_then(|n| n.parse::<u8>().ok());
        match s {
            "CMD ERR" => NaReason::CmdErr,
            "ADDR ERR" => NaReason::AddrErr,
            "DATA NOT READY" => NaReason::DataNotReady,
            "PARA ERR" => NaReason::ParaErr,
            "DATA OUT OF RANGE" => NaReason::DataOutOfRange,
            "PROTECT ON" => NaReason::ProtectOn,
            "INVALID REQ" => NaReason::InvalidReq,
            "CHB NOT READY" => NaReason::ChbNotReady,
            _ => {
                if let Some(n) = num("CONT NOT READY-") {
                    NaReason::ContNotReady(n)
                } else if let Some(n) = num("PRGM WRITE ERR-") {
                    NaReason::PrgmWriteErr(n)
                } else {
                    NaReason::Other(s.to_string())
                }
            }
        }
    }

    /// The words after `NA:` on the wire.
    pub fn wire(&self) -> String {
        match self {
            NaReason::CmdErr => "CMD ERR".into(),
            NaReason::AddrErr => "ADDR ERR".into(),
            NaReason::ContNotReady(n) => format!("CONT NOT READY-{n}"),
            NaReason::DataNotReady => "DATA NOT READY".into(),
            NaReason::ParaErr => "PARA ERR".into(),
            NaReason::DataOutOfRange => "DATA OUT OF RANGE".into(),
            NaReason::ProtectOn => "PROTECT ON".into(),
            NaReason::PrgmWriteErr(n) => format!("PRGM WRITE ERR-{n}"),
            NaReason::InvalidReq => "INVALID REQ".into(),
            NaReason::ChbNotReady => "CHB NOT READY".into(),
            NaReason::Other(s) => s.clone(),
        }
    }

    /// What it means for the operator.
    pub fn meaning(&self) -> String {
        match self {
            NaReason::CmdErr => "the controller does not know this command".into(),
            NaReason::AddrErr => "wrong RS-485 address (chamber.rs485_address)".into(),
            NaReason::ContNotReady(1) => {
                "this chamber has no humidity or product temperature control".into()
            }
            NaReason::ContNotReady(2) => "no program is running".into(),
            NaReason::ContNotReady(3) => "this controller does not support the command".into(),
            NaReason::ContNotReady(n) => format!("the controller is not ready (case {n})"),
            NaReason::DataNotReady => "the program does not exist".into(),
            NaReason::ParaErr => "a parameter is missing or not understood".into(),
            NaReason::DataOutOfRange => "a value is outside what the controller allows".into(),
            NaReason::ProtectOn => "data protection is on at the controller's panel".into(),
            NaReason::PrgmWriteErr(n) => format!("program editing refused (case {n})"),
            NaReason::InvalidReq => "the function is not supported".into(),
            NaReason::ChbNotReady => {
                "the chamber cannot act now: an alarm is active or the door is open".into()
            }
            NaReason::Other(_) => "reason not in the station's table".into(),
        }
    }
}

impl fmt::Display for NaReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "NA:{}", self.wire())
    }
}

/// One reply line, classified.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    /// The answer to a query, as sent.
    Data(String),
    /// `OK:<echo>`: a setting was taken.
    Ok(String),
    /// `NA:<reason>`: refused; nothing was changed.
    Na(NaReason),
}

pub fn parse_reply(line: &str) -> Reply {
    if let Some(r) = line.strip_prefix("NA:") {
        Reply::Na(NaReason::parse(r))
    } else if let Some(r) = line.strip_prefix("OK:") {
        Reply::Ok(r.trim_start().to_string())
    } else {
        Reply::Data(line.to_string())
    }
}

/// Why bytes cannot be sent as a command line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("command is {len} bytes, longer than the controller's {LINE_MAX}")]
    TooLong { len: usize },
    #[error("command byte {offset} is 0x{byte:02X}: commands are printable ASCII")]
    BadByte { offset: usize, byte: u8 },
}

/// The bytes of one command line: `[<address>,]<text>` CR LF.
pub fn encode_command(text: &str, address: Option<u8>) -> Result<Vec<u8>, EncodeError> {
    let mut v = Vec::with_capacity(text.len() + 6);
    if let Some(a) = address {
        v.extend_from_slice(format!("{a},").as_bytes());
    }
    for (offset, &byte) in text.as_bytes().iter().enumerate() {
        if !(byte.is_ascii_graphic() || byte == b' ') {
            return Err(EncodeError::BadByte { offset, byte });
        }
    }
    v.extend_from_slice(text.as_bytes());
    if v.len() > LINE_MAX {
        return Err(EncodeError::TooLong { len: v.len() });
    }
    v.extend_from_slice(b"\r\n");
    Ok(v)
}

/// Why a byte stream is not a sequence of P300 lines.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    #[error("a line longer than {LINE_MAX} bytes without CR LF")]
    TooLong,
    #[error("byte {offset} of a line is 0x{byte:02X}, not printable ASCII")]
    BadByte { offset: usize, byte: u8 },
}

/// Splits a byte stream into lines ended by LF (a CR before it is
/// dropped), whatever the segmentation. After an error the stream is out
/// of step and every later push fails the same way.
#[derive(Debug, Default)]
pub struct LineDecoder {
    buf: Vec<u8>,
    failed: Option<LineError>,
    /// Every byte seen, up to 64 (to name the device on the other end).
    head: Vec<u8>,
}

impl LineDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// The first bytes the peer ever sent (at most 64).
    pub fn head(&self) -> &[u8] {
        &self.head
    }

    /// Feed bytes; complete lines go to `out`.
    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<String>) -> Result<(), LineError> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        let room = 64usize.saturating_sub(self.head.len());
        self.head.extend_from_slice(&bytes[..room.min(bytes.len())]);
        for &b in bytes {
            if b == b'\n' {
                if self.buf.last() == Some(&b'\r') {
                    self.buf.pop();
                }
                // Checked whole here, so a line is judged the same however split.
                let line = std::mem::take(&mut self.buf);
                if let Some((offset, &byte)) = line
                    .iter()
                    .enumerate()
                    .find(|(_, b)| !(b.is_ascii_graphic() || **b == b' '))
                {
                    return Err(self.fail(LineError::BadByte { offset, byte }));
                }
                out.push(String::from_utf8(line).expect("checked ASCII"));
            } else {
                if self.buf.len() > LINE_MAX {
                    return Err(self.fail(LineError::TooLong));
                }
                self.buf.push(b);
            }
        }
        Ok(())
    }

    fn fail(&mut self, e: LineError) -> LineError {
        self.failed = Some(e.clone());
        e
    }
}

// ---------------------------------------------------------------- replies

/// `TEMP?`: process value, set point, high and low limits, degC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TempReading {
    pub pv_c: f64,
    pub sp_c: f64,
    pub hi_limit_c: f64,
    pub lo_limit_c: f64,
}

fn fields(s: &str) -> Vec<&str> {
    s.split(',').map(str::trim).collect()
}

fn num(s: &str) -> Option<f64> {
    s.parse::<f64>().ok().filter(|v| v.is_finite())
}

pub fn parse_temp(s: &str) -> Option<TempReading> {
    match fields(s).as_slice() {
        [pv, sp, hi, lo] => Some(TempReading {
            pv_c: num(pv)?,
            sp_c: num(sp)?,
            hi_limit_c: num(hi)?,
            lo_limit_c: num(lo)?,
        }),
        _ => None,
    }
}

/// `MON?`: temperature (degC), humidity (%rh, absent on a temperature-only
/// chamber), mode, number of active alarms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Monitor {
    pub temp_c: f64,
    pub humidity_pct: Option<f64>,
    pub mode: Mode,
    pub alarms: u32,
}

pub fn parse_mon(s: &str) -> Option<Monitor> {
    match fields(s).as_slice() {
        [t, h, m, a] => Some(Monitor {
            temp_c: num(t)?,
            humidity_pct: if h.is_empty() { None } else { Some(num(h)?) },
            mode: parse_mode(m)?,
            alarms: a.parse().ok()?,
        }),
        _ => None,
    }
}

/// `MON PTC?`: product (the board's sensor) and air temperature, degC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorPtc {
    pub product_c: f64,
    pub air_c: f64,
    pub mode: Mode,
    pub alarms: u32,
}

pub fn parse_mon_ptc(s: &str) -> Option<MonitorPtc> {
    let f = fields(s);
    let (p, a, m, n) = match f.as_slice() {
        [p, a, m, n] => (p, a, m, n),
        [p, a, _h, m, n] => (p, a, m, n),
        _ => return None,
    };
    Some(MonitorPtc {
        product_c: num(p)?,
        air_c: num(a)?,
        mode: parse_mode(m)?,
        alarms: n.parse().ok()?,
    })
}

/// `ALARM?`: the count, then the active alarm codes.
pub fn parse_alarm(s: &str) -> Option<Vec<u16>> {
    let f = fields(s);
    let n: usize = f.first()?.parse().ok()?;
    let codes = f[1..]
        .iter()
        .map(|c| c.parse::<u16>().ok())
        .collect::<Option<Vec<_>>>()?;
    (codes.len() == n).then_some(codes)
}

/// `TYPE?`: sensor type(s), controller, highest temperature (degC).
#[derive(Debug, Clone, PartialEq)]
pub struct TypeInfo {
    pub dry_bulb: String,
    pub wet_bulb: Option<String>,
    pub controller: String,
    pub temp_max_c: f64,
}

pub fn parse_type(s: &str) -> Option<TypeInfo> {
    match fields(s).as_slice() {
        [d, c, t] => Some(TypeInfo {
            dry_bulb: d.to_string(),
            wet_bulb: None,
            controller: c.to_string(),
            temp_max_c: num(t)?,
        }),
        [d, w, c, t] => Some(TypeInfo {
            dry_bulb: d.to_string(),
            wet_bulb: Some(w.to_string()),
            controller: c.to_string(),
            temp_max_c: num(t)?,
        }),
        _ => None,
    }
}

/// `CONSTANT SET?,TEMP`: the constant set point (degC) and whether the loop is on.
pub fn parse_constant_temp(s: &str) -> Option<(f64, bool)> {
    match fields(s).as_slice() {
        [sp, on] => Some((num(sp)?, *on == "ON")),
        _ => None,
    }
}

/// `RUN PRGM MON?` of a temperature-only chamber: step, set point now
/// (degC), time left (h, min), counter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProgramMonitor {
    pub step: u32,
    pub sp_c: f64,
    pub left_min: u32,
    pub counter: u32,
}

pub fn parse_run_prgm_mon(s: &str) -> Option<ProgramMonitor> {
    let f = fields(s);
    let (st, t, tm, c) = match f.as_slice() {
        [st, t, tm, c] => (st, t, tm, c),
        [st, t, _h, tm, c] => (st, t, tm, c),
        _ => return None,
    };
    let (h, m) = tm.split_once(':')?;
    Some(ProgramMonitor {
        step: st.parse().ok()?,
        sp_c: num(t)?,
        left_min: h.parse::<u32>().ok()? * 60 + m.parse::<u32>().ok()?,
        counter: c.parse().ok()?,
    })
}

// ---------------------------------------------------------------- commands

/// A temperature as the controller takes it: one decimal.
pub fn format_c(c: f64) -> Option<String> {
    c.is_finite().then(|| format!("{c:.1}"))
}

/// `TEMP, S<sp>`.
pub fn temp_setpoint(sp_c: f64) -> Option<String> {
    Some(format!("TEMP, S{}", format_c(sp_c)?))
}

/// `TEMP, H<hi> L<lo>`: the high and low temperature alarm limits.
pub fn temp_limits(hi_c: f64, lo_c: f64) -> Option<String> {
    Some(format!("TEMP, H{} L{}", format_c(hi_c)?, format_c(lo_c)?))
}

/// `RUN PRGM, TEMP<from> TIME<h>:<m> GOTEMP<to>`: the remote one-step
/// program, a linear ramp from `from_c` to `to_c` over `minutes`.
pub fn run_prgm(from_c: f64, to_c: f64, minutes: u32) -> Option<String> {
    Some(format!(
        "RUN PRGM, TEMP{} TIME{}:{} GOTEMP{}",
        format_c(from_c)?,
        minutes / 60,
        minutes % 60,
        format_c(to_c)?
    ))
}

/// A command as the controller reads it (the simulator's parser; the
/// subset the station uses and the queries around it).
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    Rom {
        display: bool,
    },
    Type,
    Mode {
        detail: bool,
    },
    Mon {
        detail: bool,
    },
    MonPtc,
    Temp,
    Humi,
    TempPtc,
    Alarm,
    ConstantSetTemp,
    RunPrgmMon,
    KeyProtect,
    /// `TEMP, [S<sp>] [H<hi>] [L<lo>]`.
    SetTemp {
        sp_c: Option<f64>,
        hi_c: Option<f64>,
        lo_c: Option<f64>,
    },
    SetMode(SetMode),
    Power(bool),
    RunPrgm {
        from_c: f64,
        to_c: Option<f64>,
        minutes: u32,
    },
    PrgmEnd,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SetMode {
    Off,
    Standby,
    Constant,
    /// `MODE,RUN<n>`: run stored program n.
    Run(u32),
}

/// Split an optional RS-485 address off a command line: `1,TEMP?` ->
/// (Some(1), "TEMP?").
pub fn split_address(line: &str) -> (Option<u8>, &str) {
    if let Some((a, rest)) = line.split_once(',')
        && !a.is_empty()
        && a.bytes().all(|b| b.is_ascii_digit())
        && let Ok(n) = a.parse::<u8>()
    {
        return (Some(n), rest);
    }
    (None, line)
}

fn parse_tagged(word: &str, tag: &str) -> Option<Result<f64, NaReason>> {
    let v = word.strip_prefix(tag)?;
    Some(num(v).ok_or(NaReason::ParaErr))
}

/// Parse one command line (address already split off).
pub fn parse_command(line: &str) -> Result<Command, NaReason> {
    let line = line.trim();
    let (head, args) = match line.split_once(',') {
        Some((h, a)) => (h.trim(), Some(a.trim())),
        None => (line, None),
    };
    let no_args = |c: Command| match args {
        None => Ok(c),
        Some(_) => Err(NaReason::ParaErr),
    };
    match head {
        "ROM?" => match args {
            None => Ok(Command::Rom { display: false }),
            Some("DISP") => Ok(Command::Rom { display: true }),
            Some(_) => Err(NaReason::ParaErr),
        },
        "TYPE?" => no_args(Command::Type),
        "MODE?" | "MON?" => {
            let detail = match args {
                None => false,
                Some("DETAIL") => true,
                Some(_) => return Err(NaReason::ParaErr),
            };
            Ok(if head == "MODE?" {
                Command::Mode { detail }
            } else {
                Command::Mon { detail }
            })
        }
        "MON PTC?" => no_args(Command::MonPtc),
        "TEMP?" => no_args(Command::Temp),
        "HUMI?" => no_args(Command::Humi),
        "TEMP PTC?" => no_args(Command::TempPtc),
        "ALARM?" => no_args(Command::Alarm),
        "KEYPROTECT?" => no_args(Command::KeyProtect),
        "RUN PRGM MON?" => no_args(Command::RunPrgmMon),
        "CONSTANT SET?" => match args {
            Some("TEMP") => Ok(Command::ConstantSetTemp),
            Some("HUMI" | "REF" | "RELAY" | "PTC") => Err(NaReason::ContNotReady(1)),
            _ => Err(NaReason::ParaErr),
        },
        "TEMP" => {
            let args = args.ok_or(NaReason::ParaErr)?;
            let (mut sp, mut hi, mut lo) = (None, None, None);
            for w in args.split_whitespace() {
                if let Some(v) = parse_tagged(w, "S") {
                    sp = Some(v?);
                } else if let Some(v) = parse_tagged(w, "H") {
                    hi = Some(v?);
                } else if let Some(v) = parse_tagged(w, "L") {
                    lo = Some(v?);
                } else {
                    return Err(NaReason::ParaErr);
                }
            }
            if sp.is_none() && hi.is_none() && lo.is_none() {
                return Err(NaReason::ParaErr);
            }
            Ok(Command::SetTemp {
                sp_c: sp,
                hi_c: hi,
                lo_c: lo,
            })
        }
        "MODE" => match args.ok_or(NaReason::ParaErr)? {
            "OFF" => Ok(Command::SetMode(SetMode::Off)),
            "STANDBY" => Ok(Command::SetMode(SetMode::Standby)),
            "CONSTANT" => Ok(Command::SetMode(SetMode::Constant)),
            a => match a.strip_prefix("RUN").map(|n| n.parse::<u32>()) {
                Some(Ok(n)) => Ok(Command::SetMode(SetMode::Run(n))),
                _ => Err(NaReason::ParaErr),
            },
        },
        "POWER" => match args.map(|a| a.to_ascii_uppercase()).as_deref() {
            Some("ON") => Ok(Command::Power(true)),
            Some("OFF") => Ok(Command::Power(false)),
            _ => Err(NaReason::ParaErr),
        },
        "PRGM" => match args {
            Some("END") | Some("END,STANDBY") => Ok(Command::PrgmEnd),
            _ => Err(NaReason::ParaErr),
        },
        "RUN PRGM" => {
            let args = args.ok_or(NaReason::ParaErr)?;
            let (mut from, mut to, mut minutes) = (None, None, None);
            for w in args.split_whitespace() {
                if let Some(v) = w.strip_prefix("GOTEMP") {
                    to = Some(num(v).ok_or(NaReason::ParaErr)?);
                } else if let Some(v) = w.strip_prefix("TEMP") {
                    from = Some(num(v).ok_or(NaReason::ParaErr)?);
                } else if let Some(v) = w.strip_prefix("TIME") {
                    let (h, m) = v.split_once(':').ok_or(NaReason::ParaErr)?;
                    let h: u32 = h.parse().map_err(|_| NaReason::ParaErr)?;
                    let m: u32 = m.parse().map_err(|_| NaReason::ParaErr)?;
                    if m > 59 {
                        return Err(NaReason::DataOutOfRange);
                    }
                    minutes = Some(h * 60 + m);
                } else if w.starts_with("HUMI") || w.starts_with("GOHUMI") {
                    return Err(NaReason::ContNotReady(1));
                } else {
                    return Err(NaReason::ParaErr);
                }
            }
            Ok(Command::RunPrgm {
                from_c: from.ok_or(NaReason::ParaErr)?,
                to_c: to,
                minutes: minutes.ok_or(NaReason::ParaErr)?,
            })
        }
        _ => Err(NaReason::CmdErr),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replies_from_literals() {
        assert_eq!(
            parse_temp("23.5,25.0,150.0,-70.0"),
            Some(TempReading {
                pv_c: 23.5,
                sp_c: 25.0,
                hi_limit_c: 150.0,
                lo_limit_c: -70.0
            })
        );
        assert_eq!(parse_temp("23.5,25.0,150.0"), None);
        let m = parse_mon("-10.2,,CONSTANT,0").unwrap();
        assert_eq!(
            (m.temp_c, m.humidity_pct, m.mode, m.alarms),
            (-10.2, None, Mode::Constant, 0)
        );
        assert_eq!(parse_mon("25.0,45.0,RUN PAUSE,1").unwrap().mode, Mode::Run);
        assert_eq!(parse_mon("25.0,,WARMING,1"), None);
        assert_eq!(parse_alarm("0"), Some(vec![]));
        assert_eq!(parse_alarm("2,1,99"), Some(vec![1, 99]));
        assert_eq!(parse_alarm("3,1,99"), None);
        assert_eq!(parse_constant_temp("25.0,ON"), Some((25.0, true)));
        let t = parse_type("T,P300,150.0").unwrap();
        assert_eq!((t.controller.as_str(), t.temp_max_c), ("P300", 150.0));
        let p = parse_run_prgm_mon("1,27.5,1:05,0").unwrap();
        assert_eq!((p.step, p.sp_c, p.left_min), (1, 27.5, 65));
        assert_eq!(
            parse_reply("NA:DATA OUT OF RANGE"),
            Reply::Na(NaReason::DataOutOfRange)
        );
        assert_eq!(
            parse_reply("NA:CONT NOT READY-2"),
            Reply::Na(NaReason::ContNotReady(2))
        );
        assert_eq!(
            parse_reply("OK:TEMP, S25.0"),
            Reply::Ok("TEMP, S25.0".into())
        );
        assert_eq!(Controller::from_rom("P300 V1.04"), Controller::P300);
        assert_eq!(Controller::from_rom("SCP220 V2.10"), Controller::Scp220);
    }

    #[test]
    fn commands_both_ways() {
        assert_eq!(temp_setpoint(-10.04).unwrap(), "TEMP, S-10.0");
        assert_eq!(temp_setpoint(f64::NAN), None);
        assert_eq!(
            run_prgm(20.0, 35.0, 75).unwrap(),
            "RUN PRGM, TEMP20.0 TIME1:15 GOTEMP35.0"
        );
        assert_eq!(
            parse_command("RUN PRGM, TEMP20.0 TIME1:15 GOTEMP35.0"),
            Ok(Command::RunPrgm {
                from_c: 20.0,
                to_c: Some(35.0),
                minutes: 75
            })
        );
        assert_eq!(
            parse_command("TEMP, S25.0 H80.0 L-20.0"),
            Ok(Command::SetTemp {
                sp_c: Some(25.0),
                hi_c: Some(80.0),
                lo_c: Some(-20.0)
            })
        );
        assert_eq!(parse_command("TEMP, Sabc"), Err(NaReason::ParaErr));
        assert_eq!(parse_command("TEMP,"), Err(NaReason::ParaErr));
        assert_eq!(parse_command("HELLO 1"), Err(NaReason::CmdErr));
        assert_eq!(
            parse_command("MODE,RUN3"),
            Ok(Command::SetMode(SetMode::Run(3)))
        );
        assert_eq!(split_address("1,TEMP?"), (Some(1), "TEMP?"));
        assert_eq!(split_address("TEMP, S25.0"), (None, "TEMP, S25.0"));
        assert_eq!(encode_command("TEMP?", Some(2)).unwrap(), b"2,TEMP?\r\n");
        assert!(matches!(
            encode_command("TEMP?\r", None),
            Err(EncodeError::BadByte { offset: 5, .. })
        ));
    }

    #[test]
    fn lines_however_split() {
        let bytes = b"23.5,25.0,150.0,-70.0\r\nOK:MODE,CONSTANT\r\nNA:CMD ERR\r\n";
        for cut in 0..bytes.len() {
            let mut d = LineDecoder::new();
            let mut out = Vec::new();
            d.push(&bytes[..cut], &mut out).unwrap();
            d.push(&bytes[cut..], &mut out).unwrap();
            assert_eq!(
                out,
                ["23.5,25.0,150.0,-70.0", "OK:MODE,CONSTANT", "NA:CMD ERR"]
            );
        }
        let mut d = LineDecoder::new();
        let mut out = Vec::new();
        assert_eq!(
            d.push(&[b'1'; LINE_MAX + 2], &mut out),
            Err(LineError::TooLong)
        );
        assert_eq!(d.push(b"\r\n", &mut out), Err(LineError::TooLong));
        let mut d = LineDecoder::new();
        assert!(matches!(
            d.push(b"\x00\x00\x00\x01ab\n", &mut out),
            Err(LineError::BadByte { offset: 0, .. })
        ));
    }
}
