//! The RTC-3 line codec: pure functions over bytes, no I/O.
//!
//! Host lines are `[#<tag> ]<command>[*HH]` ended by LF, CR or CRLF;
//! controller lines are `[#<tag> ]OK[ <data>]`, `[#<tag> ]ERR <code>
//! <MNEMONIC>[ <detail>]` or an unsolicited `! ...` line, ended by CRLF, with
//! `*HH` in checksum mode. [`LineSplitter`] cuts a byte stream into lines,
//! [`parse_controller_line`] and [`split_frame`] take one line apart, and
//! the `parse_*` functions read the data of the replies the client needs. The
//! `format_*` functions are what the simulator writes, so every parser is
//! tested against its formatter as well as against the manual's literals.

use procedures::device::{
    AxisKind, AxisLimits, AxisMode, AxisSnapshot, Mark, TableEvent, TableFault, TableSnapshot,
};

// ---------------------------------------------------------------- status and fault words

/// Status word bits (`STAT=`).
pub mod stat {
    pub const ARMED: u16 = 1 << 0;
    pub const MOVING: u16 = 1 << 1;
    pub const IN_POSITION: u16 = 1 << 2;
    pub const AT_RATE: u16 = 1 << 3;
    pub const LIMITING: u16 = 1 << 4;
    pub const FAULT: u16 = 1 << 5;
    pub const ESTOP: u16 = 1 << 6;
    pub const WDOG_TRIPPED: u16 = 1 << 7;
    pub const ABORTED: u16 = 1 << 8;
}

/// The manual's fault bits, written once: each gives a bit-number constant
/// in [`fault_bit`], its mnemonic and what it means in [`FAULT_BITS`].
macro_rules! fault_bits {
    ($($bit:literal $name:ident => $fault:expr),* $(,)?) => {
        /// Fault word bit numbers (`FAULT=`).
        pub mod fault_bit {
            $(pub const $name: u8 = $bit;)*
        }
        /// Per fault bit, bit 0 first: its mnemonic and its meaning.
        pub const FAULT_BITS: &[(&str, TableFault)] = &[$((stringify!($name), $fault)),*];
    };
}

fault_bits! {
    0 ESTOP_CHAIN => TableFault::EStop,
    1 DRIVE_FAULT => TableFault::Drive,
    2 FOLLOWING_ERROR => TableFault::FollowingError,
    3 RATE_TRIP => TableFault::OverRate,
    4 SOFT_POS_LIMIT => TableFault::SoftLimit,
    5 HW_LIMIT_SWITCH => TableFault::LimitSwitch,
    6 FEEDBACK_LOST => TableFault::FeedbackLost,
    7 OVERTEMP => TableFault::OverTemperature,
    8 COMM_WATCHDOG => TableFault::HostWatchdog,
    9 POWER => TableFault::Power,
}

/// Name of a fault bit (bits 10..15 are reserved and called `BIT<n>`).
pub fn fault_bit_mnemonic(bit: u8) -> String {
    FAULT_BITS
        .get(bit as usize)
        .map(|(s, _)| s.to_string())
        .unwrap_or_else(|| format!("BIT{bit}"))
}

/// Names of the bits set in a FAULT word, bit 0 first.
pub fn fault_bit_names(word: u16) -> Vec<String> {
    (0..16u8)
        .filter(|b| word & (1 << b) != 0)
        .map(fault_bit_mnemonic)
        .collect()
}

/// What the bits set in a FAULT word mean.
pub fn faults_of(word: u16) -> Vec<TableFault> {
    (0..16u8)
        .filter(|b| word & (1 << b) != 0)
        .map(|b| match FAULT_BITS.get(b as usize) {
            Some((_, f)) => f.clone(),
            None => TableFault::Other(format!("BIT{b}")),
        })
        .collect()
}

/// The operator's text of a FAULT word: `FAULT=0x0002 (DRIVE_FAULT)`.
pub fn fault_detail(word: u16) -> String {
    format!("FAULT=0x{word:04X} ({})", fault_bit_names(word).join(", "))
}

/// One axis in a `STATUS?` reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisStatus {
    pub mode: AxisMode,
    pub pos_deg: f64,
    pub rate_dps: f64,
    pub stat: u16,
    pub fault: u16,
}

impl AxisStatus {
    /// The axis as the core sees it.
    pub fn snapshot(&self) -> AxisSnapshot {
        let faulted = self.fault != 0 || self.stat & stat::FAULT != 0;
        AxisSnapshot {
            mode: self.mode,
            pos_deg: self.pos_deg,
            rate_dps: self.rate_dps,
            armed: self.stat & stat::ARMED != 0,
            moving: self.stat & stat::MOVING != 0,
            in_position: self.stat & stat::IN_POSITION != 0,
            faults: if faulted && self.fault == 0 {
                vec![TableFault::Other(
                    "FAULT status bit without a fault word".into(),
                )]
            } else {
                faults_of(self.fault)
            },
            fault_detail: if faulted {
                fault_detail(self.fault)
            } else {
                String::new()
            },
        }
    }
}

/// All axes sampled in one servo tick (`STATUS? ALL`).
#[derive(Debug, Clone, PartialEq)]
pub struct TableStatus {
    /// Controller clock, ms since power-up.
    pub t_ms: u64,
    /// Indexed by axis number - 1.
    pub axes: Vec<AxisStatus>,
}

impl TableStatus {
    pub fn any(&self, bit: u16) -> bool {
        self.axes.iter().any(|a| a.stat & bit != 0)
    }

    /// The table as the core sees it.
    pub fn snapshot(&self) -> TableSnapshot {
        TableSnapshot {
            t_ms: self.t_ms,
            axes: self.axes.iter().map(AxisStatus::snapshot).collect(),
            estop: self.any(stat::ESTOP),
            watchdog_tripped: self.any(stat::WDOG_TRIPPED),
            aborted: self.any(stat::ABORTED),
        }
    }
}

/// The manual's unsolicited `!` lines.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    Done {
        axis: u8,
    },
    Stopped {
        axis: u8,
    },
    Fault {
        axis: u8,
        word: u16,
        mnemonic: String,
    },
    EStop,
    Watchdog,
    Aborted,
}

impl Event {
    /// The line as the core sees it.
    pub fn to_table_event(&self) -> TableEvent {
        match self {
            Event::Done { axis } => TableEvent::MotionDone { axis: *axis },
            Event::Stopped { axis } => TableEvent::Stopped { axis: *axis },
            Event::Fault { axis, word, .. } => TableEvent::Fault {
                axis: *axis,
                faults: faults_of(*word),
                detail: fault_detail(*word),
            },
            Event::EStop => TableEvent::EStop,
            Event::Watchdog => TableEvent::Watchdog,
            Event::Aborted => TableEvent::Aborted,
        }
    }
}

/// Longest host line, bytes, terminator excluded, tag and checksum included.
pub const HOST_LINE_MAX: usize = 128;
/// Longest controller line, bytes, terminator excluded.
pub const CONTROLLER_LINE_MAX: usize = 512;
/// The out-of-band abort byte.
pub const ABORT_BYTE: u8 = 0x18;
/// Largest MOVR distance (and MOVE target) on a continuous axis, degrees.
pub const MAX_TRAVEL_DEG: f64 = 1e9;
/// Watchdog range, ms.
pub const WDOG_RANGE_MS: std::ops::RangeInclusive<u32> = 100..=10_000;

/// Error codes of the manual's refusal table.
pub mod code {
    pub const UNKNOWN_CMD: u16 = 1;
    pub const SYNTAX: u16 = 2;
    pub const BAD_AXIS: u16 = 3;
    pub const OUT_OF_RANGE: u16 = 4;
    pub const WRONG_MODE: u16 = 5;
    pub const NOT_ARMED: u16 = 6;
    pub const FAULT_LATCHED: u16 = 7;
    pub const ESTOP: u16 = 8;
    pub const BUSY: u16 = 9;
    pub const LOCKED: u16 = 10;
    pub const LINE_TOO_LONG: u16 = 11;
    pub const CHECKSUM: u16 = 12;
    pub const NOT_STOPPED: u16 = 13;
}

/// The operator's text of an `ERR` reply: `ERR 4 OUT_OF_RANGE (detail)`.
pub fn refusal_text(code: u16, mnemonic: &str, detail: &str) -> String {
    if detail.is_empty() {
        format!("ERR {code} {mnemonic}")
    } else {
        format!("ERR {code} {mnemonic} ({detail})")
    }
}

/// The mnemonic of an error code (`None` for a code not in the manual).
pub fn error_mnemonic(code: u16) -> Option<&'static str> {
    Some(match code {
        1 => "UNKNOWN_CMD",
        2 => "SYNTAX",
        3 => "BAD_AXIS",
        4 => "OUT_OF_RANGE",
        5 => "WRONG_MODE",
        6 => "NOT_ARMED",
        7 => "FAULT_LATCHED",
        8 => "ESTOP",
        9 => "BUSY",
        10 => "LOCKED",
        11 => "LINE_TOO_LONG",
        12 => "CHECKSUM",
        13 => "NOT_STOPPED",
        _ => return None,
    })
}

/// What can be wrong with one line, before any meaning is attached to it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    #[error("line of {len} bytes is longer than the {max}-byte limit")]
    TooLong { len: usize, max: usize },
    #[error("non-ASCII byte 0x{byte:02X} at offset {offset}")]
    NonAscii { byte: u8, offset: usize },
    #[error(
        "checksum mismatch in '{line}': the line says *{given:02X}, its bytes give *{computed:02X}"
    )]
    Checksum {
        line: String,
        given: u8,
        computed: u8,
    },
    #[error("bad tag in '{line}' (want '#<0..65535> ')")]
    BadTag { line: String },
    #[error("malformed line '{line}': {why}")]
    Malformed { line: String, why: String },
}

fn malformed(line: &str, why: impl Into<String>) -> ProtocolError {
    ProtocolError::Malformed {
        line: line.to_string(),
        why: why.into(),
    }
}

// ---------------------------------------------------------------- framing

/// XOR of all bytes.
pub fn xor_checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0, |acc, b| acc ^ b)
}

/// One item cut from the byte stream by [`LineSplitter`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Frame {
    /// A complete, non-empty line without its terminator.
    Line(Vec<u8>),
    /// A line longer than the limit, discarded whole: its total length and
    /// its first bytes (enough to read a tag from).
    TooLong { len: usize, head: Vec<u8> },
    /// The abort byte (only when the splitter was asked to look for it); any
    /// partial line before it was discarded.
    Abort,
}

/// Cuts a byte stream into lines ended by LF, CR or CRLF (empty lines are
/// skipped, so CRLF is one line). Lines longer than `max` bytes are discarded
/// whole. Never allocates more than `max` bytes per line, whatever arrives.
#[derive(Debug, Clone)]
pub struct LineSplitter {
    max: usize,
    watch_abort: bool,
    buf: Vec<u8>,
    /// Length of an over-long line so far (`None` while within the limit).
    overflow: Option<usize>,
}

/// Bytes of an over-long line kept for its tag.
const HEAD_KEEP: usize = 16;

impl LineSplitter {
    /// `watch_abort`: treat byte 0x18 as the out-of-band abort (the
    /// controller's side); the host side passes `false`.
    pub fn new(max: usize, watch_abort: bool) -> Self {
        LineSplitter {
            max,
            watch_abort,
            buf: Vec::with_capacity(max.min(1024)),
            overflow: None,
        }
    }

    /// Bytes of the current partial line.
    pub fn pending(&self) -> usize {
        self.overflow.unwrap_or(self.buf.len())
    }

    /// Feed bytes; complete items are appended to `out`.
    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<Frame>) {
        for &b in bytes {
            if self.watch_abort && b == ABORT_BYTE {
                self.buf.clear();
                self.overflow = None;
                out.push(Frame::Abort);
                continue;
            }
            if b == b'\n' || b == b'\r' {
                if let Some(len) = self.overflow.take() {
                    let head = self.buf[..self.buf.len().min(HEAD_KEEP)].to_vec();
                    out.push(Frame::TooLong { len, head });
                } else if !self.buf.is_empty() {
                    out.push(Frame::Line(std::mem::take(&mut self.buf)));
                }
                self.buf.clear();
                continue;
            }
            match self.overflow.as_mut() {
                Some(len) => *len += 1,
                None if self.buf.len() == self.max => self.overflow = Some(self.max + 1),
                None => self.buf.push(b),
            }
        }
    }
}

/// Check that a line is printable ASCII; the error quotes the first bad byte
/// and its offset.
pub fn check_ascii(line: &[u8]) -> Result<&str, ProtocolError> {
    if let Some((offset, &byte)) = line
        .iter()
        .enumerate()
        .find(|(_, b)| !(b.is_ascii_graphic() || **b == b' ' || **b == b'\t'))
    {
        return Err(ProtocolError::NonAscii { byte, offset });
    }
    // Checked above: every byte is ASCII.
    Ok(std::str::from_utf8(line).unwrap_or_default())
}

/// A line with its tag and checksum taken off.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Framed<'a> {
    pub tag: Option<u16>,
    /// The line between tag and checksum.
    pub body: &'a str,
    /// `Some(true)` if the line carried a matching `*HH`, `Some(false)` if it
    /// carried one that did not match, `None` without one.
    pub checksum: Option<bool>,
    /// The `*HH` value the line carried, and what its bytes give.
    pub checksum_given: Option<(u8, u8)>,
}

/// Split `[#<tag> ]<body>[*HH]`. A checksum is the last `*` followed by
/// exactly two hex digits at the end of the line; it covers every byte
/// before that `*`, tag included. The tag must be `#` then 1..5 digits
/// (0..65535) then one space.
pub fn split_frame(line: &str) -> Result<Framed<'_>, ProtocolError> {
    let mut rest = line;
    let mut checksum = None;
    let mut checksum_given = None;
    if let Some(star) = line.rfind('*') {
        let hex = &line[star + 1..];
        if hex.len() == 2 && hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            let given = u8::from_str_radix(hex, 16).unwrap_or(0);
            let computed = xor_checksum(&line.as_bytes()[..star]);
            checksum = Some(given == computed);
            checksum_given = Some((given, computed));
            rest = &line[..star];
        }
    }
    let mut tag = None;
    if let Some(after) = rest.strip_prefix('#') {
        let (digits, body) = after.split_once(' ').ok_or_else(|| ProtocolError::BadTag {
            line: line.to_string(),
        })?;
        if digits.is_empty() || digits.len() > 5 || !digits.bytes().all(|b| b.is_ascii_digit()) {
            return Err(ProtocolError::BadTag {
                line: line.to_string(),
            });
        }
        let value: u32 = digits.parse().map_err(|_| ProtocolError::BadTag {
            line: line.to_string(),
        })?;
        tag = Some(u16::try_from(value).map_err(|_| ProtocolError::BadTag {
            line: line.to_string(),
        })?);
        rest = body;
    }
    Ok(Framed {
        tag,
        body: rest,
        checksum,
        checksum_given,
    })
}

fn frame_line(tag: Option<u16>, body: &str, checksum: bool, end: &str) -> String {
    let mut s = String::with_capacity(body.len() + 16);
    if let Some(t) = tag {
        s.push_str(&format!("#{t} "));
    }
    s.push_str(body);
    if checksum {
        let c = xor_checksum(s.as_bytes());
        s.push_str(&format!("*{c:02X}"));
    }
    s.push_str(end);
    s
}

/// A host line with optional tag and checksum, ended by LF.
pub fn format_host_line(tag: Option<u16>, body: &str, checksum: bool) -> String {
    frame_line(tag, body, checksum, "\n")
}

/// A controller line with optional tag and checksum, ended by CRLF.
pub fn format_controller_line(tag: Option<u16>, body: &str, checksum: bool) -> String {
    frame_line(tag, body, checksum, "\r\n")
}

// ---------------------------------------------------------------- numbers

/// The manual's number grammar `[+-]?[0-9]+(\.[0-9]+)?`.
pub fn parse_number(s: &str) -> Option<f64> {
    let digits = s.strip_prefix(['+', '-']).unwrap_or(s);
    let (int, frac) = match digits.split_once('.') {
        Some((i, f)) => (i, Some(f)),
        None => (digits, None),
    };
    let all_digits = |p: &str| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit());
    if !all_digits(int) || frac.is_some_and(|f| !all_digits(f)) {
        return None;
    }
    s.parse().ok()
}

/// An unsigned integer (axis numbers, WDOG values, codes): digits only.
pub fn parse_uint(s: &str) -> Option<u64> {
    if s.is_empty() || s.len() > 19 || !s.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    s.parse().ok()
}

/// `0x` and 4 hex digits (any case on input).
pub fn parse_hex_word(s: &str) -> Option<u16> {
    let h = s.strip_prefix("0x").or_else(|| s.strip_prefix("0X"))?;
    if h.len() != 4 || !h.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    u16::from_str_radix(h, 16).ok()
}

/// A number for a host line: fixed point, at most 6 decimals, trailing zeros
/// dropped, never an exponent. `None` for NaN and infinities.
pub fn format_number(v: f64) -> Option<String> {
    if !v.is_finite() {
        return None;
    }
    let mut s = format!("{v:.6}");
    while s.ends_with('0') {
        s.pop();
    }
    if s.ends_with('.') {
        s.pop();
    }
    if s == "-0" {
        s = "0".into();
    }
    Some(s)
}

/// A reported angle or rate: 4 decimals, never `-0.0000`.
pub fn format_4dp(v: f64) -> String {
    let s = format!("{v:.4}");
    if s == "-0.0000" { "0.0000".into() } else { s }
}

// ---------------------------------------------------------------- controller lines

/// What one controller line says.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    /// `OK` and the data after it (empty for a bare `OK`).
    Ok(String),
    Err {
        code: u16,
        mnemonic: String,
        detail: String,
    },
    /// An unsolicited `!` line.
    Event(Event),
}

/// A parsed controller line.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerLine {
    pub tag: Option<u16>,
    /// The line carried a (correct) checksum.
    pub checksummed: bool,
    pub reply: Reply,
}

/// Parse one controller line (terminator already removed). A line over 512
/// bytes, a non-ASCII byte, a wrong checksum or an unknown shape is an
/// error, never a panic.
pub fn parse_controller_line(line: &[u8]) -> Result<ControllerLine, ProtocolError> {
    if line.len() > CONTROLLER_LINE_MAX {
        return Err(ProtocolError::TooLong {
            len: line.len(),
            max: CONTROLLER_LINE_MAX,
        });
    }
    let text = check_ascii(line)?;
    let framed = split_frame(text)?;
    if framed.checksum == Some(false) {
        let (given, computed) = framed.checksum_given.unwrap_or_default();
        return Err(ProtocolError::Checksum {
            line: text.to_string(),
            given,
            computed,
        });
    }
    let body = framed.body;
    let reply = if let Some(rest) = body.strip_prefix('!') {
        if framed.tag.is_some() {
            return Err(malformed(text, "unsolicited line carries a tag"));
        }
        Reply::Event(parse_event(text, rest.trim_start())?)
    } else if body == "OK" {
        Reply::Ok(String::new())
    } else if let Some(data) = body.strip_prefix("OK ") {
        Reply::Ok(data.to_string())
    } else if let Some(rest) = body.strip_prefix("ERR ") {
        let mut it = rest.splitn(3, ' ');
        let code = it
            .next()
            .and_then(parse_uint)
            .and_then(|c| u16::try_from(c).ok())
            .ok_or_else(|| malformed(text, "ERR without a numeric code"))?;
        let mnemonic = it
            .next()
            .filter(|m| !m.is_empty())
            .ok_or_else(|| malformed(text, "ERR without a mnemonic"))?
            .to_string();
        let detail = it.next().unwrap_or("").to_string();
        Reply::Err {
            code,
            mnemonic,
            detail,
        }
    } else {
        return Err(malformed(text, "neither OK, ERR nor '!'"));
    };
    Ok(ControllerLine {
        tag: framed.tag,
        checksummed: framed.checksum == Some(true),
        reply,
    })
}

fn parse_axis_no(line: &str, s: Option<&str>) -> Result<u8, ProtocolError> {
    s.and_then(parse_uint)
        .and_then(|n| u8::try_from(n).ok())
        .filter(|n| (1..=3).contains(n))
        .ok_or_else(|| malformed(line, "bad axis number"))
}

fn parse_event(line: &str, rest: &str) -> Result<Event, ProtocolError> {
    let toks: Vec<&str> = rest.split(' ').collect();
    Ok(match toks.as_slice() {
        ["DONE", n] => Event::Done {
            axis: parse_axis_no(line, Some(n))?,
        },
        ["STOPPED", n] => Event::Stopped {
            axis: parse_axis_no(line, Some(n))?,
        },
        ["FAULT", n, word, mnemonic] => Event::Fault {
            axis: parse_axis_no(line, Some(n))?,
            word: parse_hex_word(word).ok_or_else(|| malformed(line, "bad FAULT word"))?,
            mnemonic: mnemonic.to_string(),
        },
        ["ESTOP"] => Event::EStop,
        ["WDOG"] => Event::Watchdog,
        ["ABORTED"] => Event::Aborted,
        _ => return Err(malformed(line, "unknown unsolicited line")),
    })
}

/// The text of an unsolicited line, e.g. `! DONE 1` (no tag, no terminator).
pub fn format_event(ev: &Event) -> String {
    match ev {
        Event::Done { axis } => format!("! DONE {axis}"),
        Event::Stopped { axis } => format!("! STOPPED {axis}"),
        Event::Fault {
            axis,
            word,
            mnemonic,
        } => format!("! FAULT {axis} 0x{word:04X} {mnemonic}"),
        Event::EStop => "! ESTOP".into(),
        Event::Watchdog => "! WDOG".into(),
        Event::Aborted => "! ABORTED".into(),
    }
}

// ---------------------------------------------------------------- reply data

/// Why a reply's data could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot read '{data}': {why}")]
pub struct DataError {
    pub data: String,
    pub why: String,
}

fn bad(data: &str, why: impl Into<String>) -> DataError {
    DataError {
        data: data.to_string(),
        why: why.into(),
    }
}

fn key_value<'a>(data: &str, tok: Option<&'a str>, key: &str) -> Result<&'a str, DataError> {
    tok.and_then(|t| t.strip_prefix(key))
        .and_then(|t| t.strip_prefix('='))
        .ok_or_else(|| bad(data, format!("expected {key}=")))
}

fn number_of(data: &str, s: &str, what: &str) -> Result<f64, DataError> {
    parse_number(s).ok_or_else(|| bad(data, format!("{what} '{s}' is not a number")))
}

fn mode_of(data: &str, s: &str) -> Result<AxisMode, DataError> {
    match s {
        "OFF" => Ok(AxisMode::Off),
        "POS" => Ok(AxisMode::Pos),
        "RATE" => Ok(AxisMode::Rate),
        _ => Err(bad(data, format!("unknown mode '{s}'"))),
    }
}

pub fn mode_name(m: AxisMode) -> &'static str {
    match m {
        AxisMode::Off => "OFF",
        AxisMode::Pos => "POS",
        AxisMode::Rate => "RATE",
    }
}

/// `MODE=<m> POS=<deg> RATE=<dps> STAT=0x<hhhh> FAULT=0x<hhhh>` from tokens.
fn axis_fields<'a>(
    data: &str,
    it: &mut impl Iterator<Item = &'a str>,
) -> Result<AxisStatus, DataError> {
    let mode = mode_of(data, key_value(data, it.next(), "MODE")?)?;
    let pos_deg = number_of(data, key_value(data, it.next(), "POS")?, "POS")?;
    let rate_dps = number_of(data, key_value(data, it.next(), "RATE")?, "RATE")?;
    let stat = parse_hex_word(key_value(data, it.next(), "STAT")?)
        .ok_or_else(|| bad(data, "bad STAT word"))?;
    let fault = parse_hex_word(key_value(data, it.next(), "FAULT")?)
        .ok_or_else(|| bad(data, "bad FAULT word"))?;
    Ok(AxisStatus {
        mode,
        pos_deg,
        rate_dps,
        stat,
        fault,
    })
}

fn axis_number(data: &str, s: Option<&str>) -> Result<u8, DataError> {
    s.and_then(parse_uint)
        .and_then(|n| u8::try_from(n).ok())
        .filter(|n| (1..=3).contains(n))
        .ok_or_else(|| bad(data, "bad axis number"))
}

fn ms_of(data: &str, s: &str) -> Result<u64, DataError> {
    parse_uint(s).ok_or_else(|| bad(data, format!("T '{s}' is not a time in ms")))
}

/// `STATUS? ALL` data: `T=<ms>; 1 MODE=... ; 2 MODE=...`.
pub fn parse_status_all(data: &str) -> Result<TableStatus, DataError> {
    let mut parts = data.split("; ");
    let t_ms = ms_of(data, key_value(data, parts.next(), "T")?)?;
    let mut axes = Vec::new();
    for (k, part) in parts.enumerate() {
        let mut it = part.split(' ');
        let n = axis_number(data, it.next())?;
        if n as usize != k + 1 {
            return Err(bad(data, format!("axis {n} out of order")));
        }
        axes.push(axis_fields(data, &mut it)?);
        if it.next().is_some() {
            return Err(bad(data, "trailing fields"));
        }
    }
    if axes.is_empty() {
        return Err(bad(data, "no axes"));
    }
    Ok(TableStatus { t_ms, axes })
}

/// `STATUS? <n>` data: `<n> MODE=... T=<ms>`; returns (axis, status, T).
pub fn parse_status_axis(data: &str) -> Result<(u8, AxisStatus, u64), DataError> {
    let mut it = data.split(' ');
    let n = axis_number(data, it.next())?;
    let st = axis_fields(data, &mut it)?;
    let t_ms = ms_of(data, key_value(data, it.next(), "T")?)?;
    if it.next().is_some() {
        return Err(bad(data, "trailing fields"));
    }
    Ok((n, st, t_ms))
}

/// `<n> MODE=<m> POS=... FAULT=0x<hhhh>` (shared by both STATUS? forms).
pub fn format_axis_status(n: u8, a: &AxisStatus) -> String {
    format!(
        "{n} MODE={} POS={} RATE={} STAT=0x{:04X} FAULT=0x{:04X}",
        mode_name(a.mode),
        format_4dp(a.pos_deg),
        format_4dp(a.rate_dps),
        a.stat,
        a.fault
    )
}

/// `STATUS? ALL` data.
pub fn format_status_all(s: &TableStatus) -> String {
    let mut out = format!("T={}", s.t_ms);
    for (k, a) in s.axes.iter().enumerate() {
        out.push_str("; ");
        out.push_str(&format_axis_status(k as u8 + 1, a));
    }
    out
}

fn kind_text(kind: &AxisKind) -> String {
    match kind {
        AxisKind::Continuous => "CONT".into(),
        AxisKind::Limited { lo_deg, hi_deg } => format!("LIM:{lo_deg:.1}:{hi_deg:.1}"),
    }
}

/// `AXES?` data: `<N> 1:CONT 2:LIM:-95.0:95.0`.
pub fn format_axes(kinds: &[AxisKind]) -> String {
    let mut s = kinds.len().to_string();
    for (k, kind) in kinds.iter().enumerate() {
        s.push_str(&format!(" {}:{}", k + 1, kind_text(kind)));
    }
    s
}

fn parse_lim_pair(data: &str, lo: &str, hi: &str) -> Result<AxisKind, DataError> {
    let lo_deg = number_of(data, lo, "lower limit")?;
    let hi_deg = number_of(data, hi, "upper limit")?;
    if lo_deg >= hi_deg {
        return Err(bad(data, "lower limit not below upper limit"));
    }
    Ok(AxisKind::Limited { lo_deg, hi_deg })
}

/// `AXES?` data.
pub fn parse_axes(data: &str) -> Result<Vec<AxisKind>, DataError> {
    let mut it = data.split(' ');
    let n = it
        .next()
        .and_then(parse_uint)
        .filter(|n| (1..=3).contains(n))
        .ok_or_else(|| bad(data, "axis count not 1..3"))? as usize;
    let mut kinds = Vec::with_capacity(n);
    for (k, tok) in it.enumerate() {
        let fields: Vec<&str> = tok.split(':').collect();
        if parse_uint(fields[0]) != Some(k as u64 + 1) {
            return Err(bad(data, format!("axis entry '{tok}' out of order")));
        }
        kinds.push(match fields.as_slice() {
            [_, "CONT"] => AxisKind::Continuous,
            [_, "LIM", lo, hi] => parse_lim_pair(data, lo, hi)?,
            _ => return Err(bad(data, format!("bad axis entry '{tok}'"))),
        });
    }
    if kinds.len() != n {
        return Err(bad(
            data,
            format!("{n} axes announced, {} listed", kinds.len()),
        ));
    }
    Ok(kinds)
}

/// `LIM? <n>` data: `<n> POS=<lo>:<hi>|CONT RATE=<max> ACC=<max>`.
pub fn format_lim(n: u8, l: &AxisLimits) -> String {
    let pos = match l.kind {
        AxisKind::Continuous => "CONT".to_string(),
        AxisKind::Limited { lo_deg, hi_deg } => format!("{lo_deg:.1}:{hi_deg:.1}"),
    };
    format!(
        "{n} POS={pos} RATE={:.1} ACC={:.1}",
        l.max_rate_dps, l.max_acc_dps2
    )
}

/// `LIM? <n>` data; returns (axis, limits).
pub fn parse_lim(data: &str) -> Result<(u8, AxisLimits), DataError> {
    let mut it = data.split(' ');
    let n = axis_number(data, it.next())?;
    let pos = key_value(data, it.next(), "POS")?;
    let kind = if pos == "CONT" {
        AxisKind::Continuous
    } else {
        let (lo, hi) = pos
            .split_once(':')
            .ok_or_else(|| bad(data, "POS is neither CONT nor <lo>:<hi>"))?;
        parse_lim_pair(data, lo, hi)?
    };
    let max_rate_dps = number_of(data, key_value(data, it.next(), "RATE")?, "RATE")?;
    let max_acc_dps2 = number_of(data, key_value(data, it.next(), "ACC")?, "ACC")?;
    if it.next().is_some() {
        return Err(bad(data, "trailing fields"));
    }
    if max_rate_dps <= 0.0 || max_acc_dps2 <= 0.0 {
        return Err(bad(data, "limits must be positive"));
    }
    Ok((
        n,
        AxisLimits {
            kind,
            max_rate_dps,
            max_acc_dps2,
        },
    ))
}

/// `MARK` data: `<mark_no> T=<ms>`.
pub fn parse_mark(data: &str) -> Result<Mark, DataError> {
    let mut it = data.split(' ');
    let no = it
        .next()
        .and_then(parse_uint)
        .and_then(|n| u32::try_from(n).ok())
        .ok_or_else(|| bad(data, "bad mark number"))?;
    let t_ms = ms_of(data, key_value(data, it.next(), "T")?)?;
    if it.next().is_some() {
        return Err(bad(data, "trailing fields"));
    }
    Ok(Mark { no, t_ms })
}

/// `*IDN?` data: `<vendor>,<model>,<serial>,<firmware>` (kept as text).
pub fn parse_idn(data: &str) -> Result<String, DataError> {
    if data.split(',').count() != 4 || data.split(',').any(str::is_empty) {
        return Err(bad(data, "expected vendor,model,serial,firmware"));
    }
    Ok(data.to_string())
}

/// `HELLO 1` data: `PROTO <p> AXES <n>`; returns (protocol, axes).
pub fn parse_hello(data: &str) -> Result<(u32, usize), DataError> {
    let toks: Vec<&str> = data.split(' ').collect();
    match toks.as_slice() {
        ["PROTO", p, "AXES", n] => {
            let p = parse_uint(p).ok_or_else(|| bad(data, "bad protocol version"))?;
            let n = parse_uint(n)
                .filter(|n| (1..=3).contains(n))
                .ok_or_else(|| bad(data, "axis count not 1..3"))?;
            Ok((p as u32, n as usize))
        }
        _ => Err(bad(data, "expected PROTO <p> AXES <n>")),
    }
}

/// `PING` data: the controller's uptime, ms.
pub fn parse_ping(data: &str) -> Result<u64, DataError> {
    parse_uint(data).ok_or_else(|| bad(data, "uptime is not a number of ms"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_status_line() {
        let l = parse_controller_line(
            b"OK 1 MODE=POS POS=-2.5000 RATE=-5.0000 STAT=0x0003 FAULT=0x0000 T=123456",
        )
        .unwrap();
        let Reply::Ok(data) = l.reply else { panic!() };
        let (n, a, t) = parse_status_axis(&data).unwrap();
        assert_eq!((n, t), (1, 123456));
        assert_eq!(a.mode, AxisMode::Pos);
        assert_eq!(a.pos_deg, -2.5);
        assert_eq!(a.rate_dps, -5.0);
        assert_eq!(a.stat, stat::ARMED | stat::MOVING);
        assert_eq!(format!("{} T={t}", format_axis_status(n, &a)), data);
    }

    #[test]
    fn status_all_round_trip() {
        let data = "T=42; 1 MODE=RATE POS=720.0000 RATE=30.0000 STAT=0x000B FAULT=0x0000; 2 MODE=OFF POS=-90.0000 RATE=0.0000 STAT=0x0120 FAULT=0x0102";
        let s = parse_status_all(data).unwrap();
        assert_eq!(s.t_ms, 42);
        assert_eq!(s.axes.len(), 2);
        assert_eq!(s.axes[1].fault, 0x0102);
        assert_eq!(s.snapshot().pos_deg(), [720.0, -90.0, 0.0]);
        assert_eq!(format_status_all(&s), data);
        assert!(parse_status_all("T=42").is_err());
        assert!(
            parse_status_all("T=42; 2 MODE=OFF POS=0 RATE=0 STAT=0x0000 FAULT=0x0000").is_err()
        );
        assert!(
            parse_status_all("T=4.2; 1 MODE=OFF POS=0 RATE=0 STAT=0x0000 FAULT=0x0000").is_err()
        );
    }

    #[test]
    fn manual_axes_and_lim() {
        let kinds = parse_axes("2 1:CONT 2:LIM:-95.0:95.0").unwrap();
        assert_eq!(
            kinds,
            vec![
                AxisKind::Continuous,
                AxisKind::Limited {
                    lo_deg: -95.0,
                    hi_deg: 95.0
                }
            ]
        );
        assert_eq!(format_axes(&kinds), "2 1:CONT 2:LIM:-95.0:95.0");
        assert!(parse_axes("3 1:CONT 2:CONT").is_err());
        assert!(parse_axes("2 2:CONT 1:CONT").is_err());
        let (n, l) = parse_lim("2 POS=-95.0:95.0 RATE=400.0 ACC=200.0").unwrap();
        assert_eq!(n, 2);
        assert_eq!(l.max_rate_dps, 400.0);
        assert_eq!(format_lim(n, &l), "2 POS=-95.0:95.0 RATE=400.0 ACC=200.0");
        let (_, l) = parse_lim("1 POS=CONT RATE=400 ACC=200").unwrap();
        assert_eq!(l.kind, AxisKind::Continuous);
        assert!(parse_lim("1 POS=CONT RATE=4e2 ACC=200").is_err());
    }

    #[test]
    fn hello_mark_idn_ping() {
        let l = parse_controller_line(b"OK PROTO 1 AXES 2").unwrap();
        let Reply::Ok(d) = l.reply else { panic!() };
        assert_eq!(parse_hello(&d).unwrap(), (1, 2));
        assert_eq!(
            parse_mark("7 T=123456").unwrap(),
            Mark {
                no: 7,
                t_ms: 123456
            }
        );
        assert!(parse_mark("7 T=-1").is_err());
        assert!(parse_idn("ACME,RTC-3,0042,1.2.0").is_ok());
        assert!(parse_idn("ACME,RTC-3").is_err());
        assert_eq!(parse_ping("123700").unwrap(), 123700);
    }

    #[test]
    fn errors_and_events() {
        let l = parse_controller_line(b"#17 ERR 4 OUT_OF_RANGE rate 500 above 400.0").unwrap();
        assert_eq!(l.tag, Some(17));
        assert_eq!(
            l.reply,
            Reply::Err {
                code: 4,
                mnemonic: "OUT_OF_RANGE".into(),
                detail: "rate 500 above 400.0".into()
            }
        );
        let l = parse_controller_line(b"ERR 10 LOCKED").unwrap();
        assert!(matches!(l.reply, Reply::Err { code: 10, ref detail, .. } if detail.is_empty()));
        for (line, ev) in [
            ("! DONE 1", Event::Done { axis: 1 }),
            ("! STOPPED 2", Event::Stopped { axis: 2 }),
            (
                "! FAULT 1 0x0004 FOLLOWING_ERROR",
                Event::Fault {
                    axis: 1,
                    word: 4,
                    mnemonic: "FOLLOWING_ERROR".into(),
                },
            ),
            ("! ESTOP", Event::EStop),
            ("! WDOG", Event::Watchdog),
            ("! ABORTED", Event::Aborted),
        ] {
            let l = parse_controller_line(line.as_bytes()).unwrap();
            assert_eq!(l.reply, Reply::Event(ev.clone()), "{line}");
            assert_eq!(format_event(&ev), line);
        }
        assert!(parse_controller_line(b"! DONE 9").is_err());
        assert!(parse_controller_line(b"#3 ! DONE 1").is_err());
        assert!(parse_controller_line(b"HELLO").is_err());
        assert!(parse_controller_line(b"ERR X SYNTAX").is_err());
    }

    #[test]
    fn checksums() {
        let line = format_host_line(Some(5), "PING", true);
        let c = xor_checksum(b"#5 PING");
        assert_eq!(line, format!("#5 PING*{c:02X}\n"));
        let f = split_frame(line.trim_end()).unwrap();
        assert_eq!((f.tag, f.body, f.checksum), (Some(5), "PING", Some(true)));
        // `*IDN?` is not a checksum; the last `*` is.
        let f = split_frame("*IDN?").unwrap();
        assert_eq!((f.body, f.checksum), ("*IDN?", None));
        let c = xor_checksum(b"*IDN?");
        let s = format!("*IDN?*{c:02x}");
        assert_eq!(split_frame(&s).unwrap().checksum, Some(true));
        let ok = format_controller_line(Some(9), "OK 123", true);
        let l = parse_controller_line(ok.trim_end().as_bytes()).unwrap();
        assert!(l.checksummed);
        let bad = ok.trim_end().replace("123", "124");
        assert!(matches!(
            parse_controller_line(bad.as_bytes()),
            Err(ProtocolError::Checksum { .. })
        ));
    }

    #[test]
    fn tags() {
        assert_eq!(split_frame("#65535 PING").unwrap().tag, Some(65535));
        assert!(split_frame("#65536 PING").is_err());
        assert!(split_frame("#x PING").is_err());
        assert!(split_frame("#12PING").is_err());
        assert!(split_frame("# PING").is_err());
    }

    #[test]
    fn limits_and_garbage_never_panic() {
        let long = vec![b'O'; 513];
        assert_eq!(
            parse_controller_line(&long),
            Err(ProtocolError::TooLong { len: 513, max: 512 })
        );
        assert_eq!(
            parse_controller_line(b"OK \xC3\xA9"),
            Err(ProtocolError::NonAscii {
                byte: 0xC3,
                offset: 3
            })
        );
        assert_eq!(
            parse_controller_line(b"OK\x00"),
            Err(ProtocolError::NonAscii { byte: 0, offset: 2 })
        );
    }

    #[test]
    fn numbers() {
        for (s, v) in [
            ("-12", -12.0),
            ("+0.5", 0.5),
            ("30.25", 30.25),
            ("1440", 1440.0),
        ] {
            assert_eq!(parse_number(s), Some(v), "{s}");
        }
        for s in [
            ".5", "1.", "1e3", "", "+", "--1", "1.2.3", "0x10", " 1", "inf", "NaN",
        ] {
            assert_eq!(parse_number(s), None, "{s}");
        }
        assert_eq!(parse_uint("1000"), Some(1000));
        assert_eq!(parse_uint("-1"), None);
        assert_eq!(parse_uint("+1"), None);
        assert_eq!(format_number(30.0).unwrap(), "30");
        assert_eq!(format_number(-1440.5).unwrap(), "-1440.5");
        assert_eq!(format_number(1e9).unwrap(), "1000000000");
        assert_eq!(format_number(-0.0).unwrap(), "0");
        assert_eq!(format_number(f64::NAN), None);
        assert_eq!(format_4dp(-1e-9), "0.0000");
        assert_eq!(parse_hex_word("0x00aF"), Some(0xAF));
        assert_eq!(parse_hex_word("0xAF"), None);
    }

    #[test]
    fn splitter_handles_terminators_and_overflow() {
        let mut s = LineSplitter::new(8, true);
        let mut out = Vec::new();
        s.push(b"PI", &mut out);
        s.push(b"NG\r\n\r\nA\rB\n", &mut out);
        assert_eq!(
            out,
            vec![
                Frame::Line(b"PING".to_vec()),
                Frame::Line(b"A".to_vec()),
                Frame::Line(b"B".to_vec())
            ]
        );
        out.clear();
        s.push(b"#1 0123456789\nOK\n", &mut out);
        assert_eq!(
            out,
            vec![
                Frame::TooLong {
                    len: 13,
                    head: b"#1 01234".to_vec()
                },
                Frame::Line(b"OK".to_vec())
            ]
        );
        out.clear();
        s.push(b"MOVE 1\x18PING\n", &mut out);
        assert_eq!(out, vec![Frame::Abort, Frame::Line(b"PING".to_vec())]);
        // Exactly the limit is fine.
        out.clear();
        s.push(b"12345678\n", &mut out);
        assert_eq!(out, vec![Frame::Line(b"12345678".to_vec())]);
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..700)) {
            let _ = parse_controller_line(&bytes);
            let mut s = LineSplitter::new(HOST_LINE_MAX, true);
            let mut out = Vec::new();
            s.push(&bytes, &mut out);
            proptest::prop_assert!(s.pending() <= HOST_LINE_MAX + bytes.len());
        }

        #[test]
        fn split_reads_give_the_same_lines(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..300), cut in 0usize..300) {
            let cut = cut.min(bytes.len());
            let mut a = LineSplitter::new(64, true);
            let mut b = LineSplitter::new(64, true);
            let (mut oa, mut ob) = (Vec::new(), Vec::new());
            a.push(&bytes, &mut oa);
            b.push(&bytes[..cut], &mut ob);
            b.push(&bytes[cut..], &mut ob);
            proptest::prop_assert_eq!(oa, ob);
        }

        #[test]
        fn numbers_round_trip(v in -1e9f64..1e9) {
            let s = format_number(v).unwrap();
            let back = parse_number(&s).unwrap();
            proptest::prop_assert!((back - v).abs() <= 1e-6);
        }
    }
}
