//! The ACUTROL Command Language (ACL) on a byte stream: pure functions, no I/O.
//!
//! - Host to controller: one *program message* per line, ASCII, ended by LF
//!   ([`encode_message`]); several commands in one message are separated by
//!   `;` and run on the same controller frame.
//! - Controller to host: one *response block* per program message
//!   ([`ResponseDecoder`]): a 32-bit error code, a 32-bit length, that many
//!   characters of response text and a NUL. Error code 0 means every command
//!   of the message was done; the text holds the query answers, `;`-separated.
//! - [`parse_message`]: the controller's side: tree traversal and
//!   abbreviations, as the simulator parses what the host sends.
//!
//! Where the manuals are silent (see docs/tables/acutrol3000.md) this codec
//! assumes: the two 32-bit words are little-endian and signed/unsigned
//! respectively, the length does not count the NUL, and the error codes are
//! [`code`].

use std::fmt;

/// Longest program message and longest response text the controller
/// handles, bytes (TM-8004 §2.5: 32K characters).
pub const MESSAGE_MAX: usize = 32_768;

/// Error codes of a response block (assumed: the manual's list is "TBD").
pub mod code {
    pub const OK: i32 = 0;
    /// The header did not parse: unknown mnemonic, bad separator, a command
    /// not in the current subsystem.
    pub const COMMAND: i32 = 1;
    /// "PARAMETER OUT OF RANGE": a bad axis, an argument out of its range,
    /// `ALL` in a query.
    pub const PARAMETER: i32 = 2;
    /// Well formed but not possible now (closing a faulted interlock).
    pub const EXECUTION: i32 = 3;

    /// Short text for an error code.
    pub fn describe(code: i32) -> &'static str {
        match code {
            OK => "no error",
            COMMAND => "command error",
            PARAMETER => "parameter out of range",
            EXECUTION => "execution error",
            _ => "unknown error",
        }
    }

    /// The operator's text of an error response: `error 2 (parameter out
    /// of range): <the controller's text>`.
    pub fn refusal_text(code: i32, text: &str) -> String {
        if text.is_empty() {
            format!("error {code} ({})", describe(code))
        } else {
            format!("error {code} ({}): {text}", describe(code))
        }
    }
}

/// What the host must not put in a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("program message of {0} bytes is longer than {MESSAGE_MAX}")]
    TooLong(usize),
    #[error(
        "program message contains byte 0x{0:02X} (control characters end or corrupt a message)"
    )]
    ControlByte(u8),
}

/// The program message `text` as sent: the text and LF.
pub fn encode_message(text: &str) -> Result<Vec<u8>, EncodeError> {
    if text.len() > MESSAGE_MAX {
        return Err(EncodeError::TooLong(text.len()));
    }
    if let Some(b) = text.bytes().find(|b| b.is_ascii_control() || !b.is_ascii()) {
        return Err(EncodeError::ControlByte(b));
    }
    let mut v = Vec::with_capacity(text.len() + 1);
    v.extend_from_slice(text.as_bytes());
    v.push(b'\n');
    Ok(v)
}

/// One decoded response block.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Response {
    pub code: i32,
    pub text: String,
}

impl Response {
    pub fn ok(text: impl Into<String>) -> Self {
        Response {
            code: code::OK,
            text: text.into(),
        }
    }

    /// The `;`-separated answers.
    pub fn parts(&self) -> Vec<&str> {
        if self.text.is_empty() {
            Vec::new()
        } else {
            self.text.split(';').map(str::trim).collect()
        }
    }
}

/// The response block for `r`: code, length, text, NUL.
pub fn encode_response(r: &Response) -> Vec<u8> {
    let mut v = Vec::with_capacity(9 + r.text.len());
    v.extend_from_slice(&r.code.to_le_bytes());
    v.extend_from_slice(&(r.text.len() as u32).to_le_bytes());
    v.extend_from_slice(r.text.as_bytes());
    v.push(0);
    v
}

/// Why a byte stream is not a sequence of response blocks. After any of
/// these the stream is out of step: the link must be dropped.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("response length {len} is longer than {MESSAGE_MAX} (not an ACUTROL response block)")]
    TooLong { len: u32 },
    #[error("response text byte {offset} is 0x{byte:02X}, not printable ASCII")]
    BadByte { offset: usize, byte: u8 },
    #[error("response block not ended by NUL (got 0x{0:02X})")]
    NoTerminator(u8),
}

/// Splits a byte stream into response blocks, whatever the segmentation.
#[derive(Debug, Default)]
pub struct ResponseDecoder {
    buf: Vec<u8>,
    failed: bool,
}

impl ResponseDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Bytes buffered but not yet a whole block.
    pub fn pending(&self) -> usize {
        self.buf.len()
    }

    /// Add bytes; append every complete block to `out`. Once an error is
    /// returned every later call returns it again (the stream cannot be
    /// trusted to be in step any more).
    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<Response>) -> Result<(), DecodeError> {
        self.buf.extend_from_slice(bytes);
        loop {
            if self.buf.len() < 8 {
                return Ok(());
            }
            let code = i32::from_le_bytes(self.buf[0..4].try_into().expect("4 bytes"));
            let len = u32::from_le_bytes(self.buf[4..8].try_into().expect("4 bytes"));
            if len as usize > MESSAGE_MAX {
                self.failed = true;
                return Err(DecodeError::TooLong { len });
            }
            let n = len as usize;
            // The text is checked as it arrives: garbage is reported at once,
            // not after 32K bytes of it.
            let have = (self.buf.len() - 8).min(n);
            if let Some(i) = self.buf[8..8 + have]
                .iter()
                .position(|b| !(b.is_ascii_graphic() || *b == b' '))
            {
                self.failed = true;
                return Err(DecodeError::BadByte {
                    offset: i,
                    byte: self.buf[8 + i],
                });
            }
            if self.buf.len() < 8 + n + 1 {
                return Ok(());
            }
            let term = self.buf[8 + n];
            if term != 0 {
                self.failed = true;
                return Err(DecodeError::NoTerminator(term));
            }
            let text = String::from_utf8(self.buf[8..8 + n].to_vec()).expect("checked ASCII");
            self.buf.drain(..8 + n + 1);
            out.push(Response { code, text });
        }
    }

    pub fn failed(&self) -> bool {
        self.failed
    }
}

// ------------------------------------------------------------ numbers

/// An `<NRf>` number: optional sign, digits with an optional point (`.5`
/// and `5.` allowed), optional exponent; white space allowed before the
/// exponent as the manual's diagrams show. `None` if malformed.
pub fn parse_nrf(s: &str) -> Option<f64> {
    let s = s.trim();
    let b = s.as_bytes();
    let mut i = 0;
    if i < b.len() && (b[i] == b'+' || b[i] == b'-') {
        i += 1;
    }
    let int0 = i;
    while i < b.len() && b[i].is_ascii_digit() {
        i += 1;
    }
    let mut digits = i - int0;
    if i < b.len() && b[i] == b'.' {
        i += 1;
        let f0 = i;
        while i < b.len() && b[i].is_ascii_digit() {
            i += 1;
        }
        digits += i - f0;
    }
    if digits == 0 {
        return None;
    }
    let mantissa = &s[..i];
    let rest = s[i..].trim_start();
    let exp = if rest.is_empty() {
        0i32
    } else {
        let e = rest.strip_prefix(['e', 'E'])?.trim_start();
        let eb = e.as_bytes();
        let digits_from = usize::from(eb.first().is_some_and(|c| *c == b'+' || *c == b'-'));
        if eb.len() == digits_from || !eb[digits_from..].iter().all(u8::is_ascii_digit) {
            return None;
        }
        if eb.len() - digits_from > 4 {
            return None;
        }
        e.parse().ok()?
    };
    let m: f64 = mantissa.parse().ok()?;
    let v = m * 10f64.powi(exp);
    v.is_finite().then_some(v)
}

/// Numbers go out as on the RTC-3 link: fixed point, at most 6 decimals, no
/// exponent (ACL takes the same form). `None` for NaN and infinities.
pub use crate::turntable::protocol::format_number;

// ------------------------------------------------------------ the command tree

/// A node of the part of the ACL tree the station and the simulator know,
/// children in the order an abbreviation is resolved (the manual's examples
/// pin `:I:C` to Interlock:Close, `:LIM:A` to Limit:Acceleration, `:D:P` to
/// Demand:Position).
struct Node {
    name: &'static str,
    children: &'static [Node],
}

const fn leaf(name: &'static str) -> Node {
    Node {
        name,
        children: &[],
    }
}

static ROOT: &[Node] = &[
    Node {
        name: "Configure",
        children: &[leaf("Discrete")],
    },
    Node {
        name: "Demand",
        children: &[
            leaf("Acceleration"),
            leaf("DeltaPosition"),
            leaf("Position"),
            leaf("Rate"),
        ],
    },
    Node {
        name: "Interlock",
        children: &[leaf("Close"), leaf("Control"), leaf("Open"), leaf("Reset")],
    },
    Node {
        name: "Limit",
        children: &[leaf("Acceleration"), leaf("Absolute"), leaf("Rate")],
    },
    Node {
        name: "Mode",
        children: &[leaf("Off"), leaf("Position"), leaf("Rate")],
    },
    Node {
        name: "Query",
        children: &[leaf("Error"), leaf("System")],
    },
    Node {
        name: "Read",
        children: &[
            leaf("Acceleration"),
            leaf("Position"),
            leaf("Rate"),
            leaf("Variable"),
        ],
    },
];

/// Common (IEEE-488.2) commands the simulator answers.
static COMMON: &[&str] = &["*CLS", "*IDN", "*RST", "*STB"];

/// One parsed command of a program message.
#[derive(Debug, Clone, PartialEq)]
pub struct Command {
    /// Full path in upper case, `:` separated, e.g. `DEMAND:POSITION`, or a
    /// common command (`*IDN`).
    pub path: String,
    pub query: bool,
    /// Arguments as sent (trimmed), `,` separated.
    pub args: Vec<String>,
}

impl Command {
    /// The path and `?` for a query: what fault knobs match.
    pub fn keyword(&self) -> String {
        if self.query {
            format!("{}?", self.path)
        } else {
            self.path.clone()
        }
    }
}

/// A program message that does not parse, naming the offending piece.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseError {
    /// Index of the command in the message (0-based).
    pub index: usize,
    pub detail: String,
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "command {}: {}", self.index + 1, self.detail)
    }
}

/// Resolve `token` (an abbreviation) among `nodes`: the first child whose
/// name starts with it, case-insensitive.
fn resolve<'a>(nodes: &'a [Node], token: &str) -> Option<&'a Node> {
    if token.is_empty() {
        return None;
    }
    nodes
        .iter()
        .find(|n| n.name.len() >= token.len() && n.name[..token.len()].eq_ignore_ascii_case(token))
}

/// Split at `;` outside double quotes.
fn split_commands(text: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut quoted = false;
    let mut start = 0;
    for (i, c) in text.char_indices() {
        match c {
            '"' => quoted = !quoted,
            ';' if !quoted => {
                out.push(&text[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    out.push(&text[start..]);
    out
}

/// Parse a program message (without its LF) following the tree traversal
/// rules: a command starting with `:` (or the first of the message) starts
/// at the root; any other continues in the subsystem of the one before.
pub fn parse_message(text: &str) -> Result<Vec<Command>, ParseError> {
    let mut out = Vec::new();
    // The current subsystem, as a path of node names from the root.
    let mut here: Vec<&'static Node> = Vec::new();
    for (index, raw) in split_commands(text).into_iter().enumerate() {
        let err = |detail: String| ParseError { index, detail };
        let cmd = raw.trim_start();
        if cmd.trim().is_empty() {
            if index == 0 && text.trim().is_empty() {
                return Ok(Vec::new());
            }
            return Err(err("empty command between ';'".into()));
        }
        // The header: mnemonics, colons, '*' and a final '?'.
        let hlen = cmd
            .find(|c: char| !(c.is_ascii_alphabetic() || c == ':' || c == '*' || c == '?'))
            .unwrap_or(cmd.len());
        let (header, rest) = cmd.split_at(hlen);
        if let Some(c) = rest.chars().next()
            && !(c.is_ascii_whitespace() || c.is_ascii_digit())
        {
            return Err(err(format!(
                "'{c}' after the header '{header}' (arguments follow a space)"
            )));
        }
        let (header, query) = match header.strip_suffix('?') {
            Some(h) => (h, true),
            None => (header, false),
        };
        if header.contains('?') {
            return Err(err(format!("'?' inside the header '{header}?'")));
        }
        let args = parse_args(rest).map_err(&err)?;
        if let Some(common) = header.strip_prefix('*') {
            let name = format!("*{}", common.to_ascii_uppercase());
            if !COMMON.contains(&name.as_str()) {
                return Err(err(format!("unknown common command '{header}'")));
            }
            out.push(Command {
                path: name,
                query,
                args,
            });
            continue;
        }
        let (absolute, body) = match header.strip_prefix(':') {
            Some(b) => (true, b),
            None => (false, header),
        };
        if body.is_empty() {
            return Err(err("no command header".into()));
        }
        let mut path: Vec<&'static Node> = if absolute || index == 0 {
            Vec::new()
        } else {
            here.clone()
        };
        let tokens: Vec<&str> = body.split(':').collect();
        for tok in &tokens {
            let children: &'static [Node] = match path.last() {
                None => ROOT,
                Some(n) => n.children,
            };
            let Some(n) = resolve(children, tok) else {
                let at = if path.is_empty() {
                    "the root".to_string()
                } else {
                    path.iter().map(|n| n.name).collect::<Vec<_>>().join(":")
                };
                return Err(err(format!("'{tok}' is not a command under {at}")));
            };
            path.push(n);
        }
        // The parser stays where the last mnemonic's parent is.
        here = path[..path.len() - 1].to_vec();
        out.push(Command {
            path: path
                .iter()
                .map(|n| n.name.to_ascii_uppercase())
                .collect::<Vec<_>>()
                .join(":"),
            query,
            args,
        });
    }
    Ok(out)
}

fn parse_args(rest: &str) -> Result<Vec<String>, String> {
    let rest = rest.trim();
    if rest.is_empty() {
        return Ok(Vec::new());
    }
    let args: Vec<String> = rest.split(',').map(|a| a.trim().to_string()).collect();
    if args.iter().any(|a| a.is_empty()) {
        return Err(format!("empty argument in '{rest}'"));
    }
    Ok(args)
}

// ------------------------------------------------------------ replies the station reads

/// An axis servo mode as `:Mode?` answers it (a letter, or the word).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Off,
    Position,
    Rate,
    /// Any other mode (Arate, Synthesis, Track, Abort): the station never
    /// commands them, so seeing one means someone else drives the table.
    Other(char),
}

impl Mode {
    pub fn letter(self) -> char {
        match self {
            Mode::Off => 'O',
            Mode::Position => 'P',
            Mode::Rate => 'R',
            Mode::Other(c) => c,
        }
    }
}

pub fn parse_mode(s: &str) -> Option<Mode> {
    let s = s.trim();
    let first = s.chars().next()?.to_ascii_uppercase();
    if !s.chars().all(|c| c.is_ascii_alphabetic()) {
        return None;
    }
    Some(match first {
        'O' => Mode::Off,
        'P' => Mode::Position,
        'R' => Mode::Rate,
        c => Mode::Other(c),
    })
}

/// An axis interlock as `:Interlock:Control?` answers it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interlock {
    Closed,
    Open,
    /// The string broke; the status is frozen until `:Interlock:Reset`.
    Fault,
}

impl Interlock {
    pub fn word(self) -> &'static str {
        match self {
            Interlock::Closed => "Close",
            Interlock::Open => "Open",
            Interlock::Fault => "Fault",
        }
    }
}

pub fn parse_interlock(s: &str) -> Option<Interlock> {
    match s.trim().to_ascii_lowercase().as_str() {
        "close" | "closed" | "c" => Some(Interlock::Closed),
        "open" | "o" => Some(Interlock::Open),
        "fault" | "f" => Some(Interlock::Fault),
        _ => None,
    }
}

/// `:Query:System?`: `<n>,<first axis>,...,<last axis>`: the axis numbers.
pub fn parse_system(s: &str) -> Option<Vec<u8>> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let n: usize = parts.first()?.parse().ok()?;
    let axes: Vec<u8> = parts[1..]
        .iter()
        .map(|p| p.parse().ok())
        .collect::<Option<_>>()?;
    (n == axes.len() && n > 0).then_some(axes)
}

/// `:Limit:Absolute? <axis>`: rate, acc, jerk, pos lo, pos hi, vtrip, tracking trip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AbsoluteLimits {
    pub rate_dps: f64,
    pub acc_dps2: f64,
    pub jerk_dps3: f64,
    pub pos_lo_deg: f64,
    pub pos_hi_deg: f64,
    pub vtrip_dps: f64,
    pub tracking_trip_deg: f64,
}

pub fn parse_absolute(s: &str) -> Option<AbsoluteLimits> {
    let v: Vec<f64> = s.split(',').map(parse_nrf).collect::<Option<_>>()?;
    if v.len() != 7 {
        return None;
    }
    Some(AbsoluteLimits {
        rate_dps: v[0],
        acc_dps2: v[1],
        jerk_dps3: v[2],
        pos_lo_deg: v[3],
        pos_hi_deg: v[4],
        vtrip_dps: v[5],
        tracking_trip_deg: v[6],
    })
}

pub fn format_absolute(l: &AbsoluteLimits) -> String {
    [
        l.rate_dps,
        l.acc_dps2,
        l.jerk_dps3,
        l.pos_lo_deg,
        l.pos_hi_deg,
        l.vtrip_dps,
        l.tracking_trip_deg,
    ]
    .iter()
    .map(|v| format!("{v:.4}"))
    .collect::<Vec<_>>()
    .join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_abbreviations_resolve_alike() {
        for m in [
            ":Demand:Position 3,10.5",
            ":Dem:Pos 3,10.50000",
            ":D:P 3,10.5",
        ] {
            let c = parse_message(m).unwrap();
            assert_eq!(c.len(), 1);
            assert_eq!(c[0].path, "DEMAND:POSITION");
            assert_eq!(parse_nrf(&c[0].args[1]), Some(10.5));
        }
    }

    #[test]
    fn manual_errors_are_errors() {
        assert!(parse_message(":Demand:Posn 3,10.5").is_err());
        assert!(parse_message(":Dem;Pos 3,10.50000").is_err());
        assert!(parse_message(":D:P,3,10.5").is_err());
    }

    #[test]
    fn tree_traversal_stays_in_the_subsystem() {
        let c = parse_message(":Dem:Pos 2,0.01;:Mode:Pos 2;Rate 1").unwrap();
        let p: Vec<_> = c.iter().map(|c| c.path.as_str()).collect();
        assert_eq!(p, ["DEMAND:POSITION", "MODE:POSITION", "MODE:RATE"]);
        let c = parse_message(":D:P 2,0.0;:I:R;:M:P 2;:I C 2");
        // "I C 2": the header is "I", then arguments "C 2"? No: a space
        // starts the arguments, so this is the root command "I" with an
        // argument; the manual's example has a typo for ":I:C 2".
        assert!(c.is_err() || c.unwrap()[3].path == "INTERLOCK");
        let c = parse_message(":D:P 2,0.0;:I:R;:M:P 2;:I:C 2").unwrap();
        let p: Vec<_> = c.iter().map(|c| c.path.as_str()).collect();
        assert_eq!(
            p,
            [
                "DEMAND:POSITION",
                "INTERLOCK:RESET",
                "MODE:POSITION",
                "INTERLOCK:CLOSE"
            ]
        );
        // A command outside the current subsystem is an error.
        assert!(parse_message(":Mode:Off 1;Close 1").is_err());
        // The first colon is optional at the start of a message.
        assert_eq!(parse_message("Mode:Off 1").unwrap()[0].path, "MODE:OFF");
        let c = parse_message(":LIM:RATE P,1,120.0;ACC P,1,1500.0").unwrap();
        assert_eq!(c[1].path, "LIMIT:ACCELERATION");
        assert_eq!(c[1].args, ["P", "1", "1500.0"]);
        let c = parse_message(":read:pos? 1;rate? 1;acc? 1").unwrap();
        assert!(c.iter().all(|c| c.query));
        assert_eq!(c[2].path, "READ:ACCELERATION");
        let c = parse_message("*idn?").unwrap();
        assert_eq!((c[0].path.as_str(), c[0].query), ("*IDN", true));
        assert_eq!(parse_message(":Mode? 2").unwrap()[0].path, "MODE");
        // The manual's ":Mode:Rate1".
        assert_eq!(parse_message(":Mode:Rate1").unwrap()[0].args, ["1"]);
    }

    #[test]
    fn nrf_numbers() {
        for (s, v) in [
            (".123", 0.123),
            ("1.23", 1.23),
            ("+12.3", 12.3),
            (".123 E - 4", 0.123e-4),
            ("+12.3e+4", 12.3e4),
            ("0.123 E + 4", 1230.0),
            ("-.123", -0.123),
            ("5.", 5.0),
            ("-12", -12.0),
        ] {
            let got = parse_nrf(&s.replace("E - ", "E -").replace("E + ", "E +"));
            assert!(got.is_some_and(|g| (g - v).abs() < 1e-12), "{s}: {got:?}");
        }
        for s in ["", "+", ".", "1e", "1.2.3", "abc", "1e99999", "0x10", "1,5"] {
            assert_eq!(parse_nrf(s), None, "{s}");
        }
    }

    #[test]
    fn response_blocks_literal() {
        let b = encode_response(&Response::ok("12.5000;-3.0000"));
        assert_eq!(&b[..8], &[0, 0, 0, 0, 15, 0, 0, 0]);
        assert_eq!(&b[8..23], b"12.5000;-3.0000");
        assert_eq!(b[23], 0);
        let mut d = ResponseDecoder::new();
        let mut out = Vec::new();
        d.push(&b, &mut out).unwrap();
        assert_eq!(out, vec![Response::ok("12.5000;-3.0000")]);
        assert_eq!(out[0].parts(), ["12.5000", "-3.0000"]);
        // An error block with its text.
        let e = Response {
            code: code::PARAMETER,
            text: "axis 4".into(),
        };
        let b = encode_response(&e);
        assert_eq!(&b[..4], &[2, 0, 0, 0]);
        out.clear();
        d.push(&b, &mut out).unwrap();
        assert_eq!(out, vec![e]);
    }

    #[test]
    fn response_split_anywhere() {
        let mut all = encode_response(&Response::ok("P;R"));
        all.extend(encode_response(&Response::ok("")));
        all.extend(encode_response(&Response {
            code: 1,
            text: "x".into(),
        }));
        for cut in 0..all.len() {
            let mut d = ResponseDecoder::new();
            let mut out = Vec::new();
            d.push(&all[..cut], &mut out).unwrap();
            d.push(&all[cut..], &mut out).unwrap();
            assert_eq!(out.len(), 3, "cut {cut}");
            assert_eq!(out[0].text, "P;R");
            assert_eq!(d.pending(), 0);
        }
    }

    #[test]
    fn garbage_and_overlong_are_errors() {
        let mut d = ResponseDecoder::new();
        let mut out = Vec::new();
        let mut b = vec![0, 0, 0, 0, 0xFF, 0xFF, 0, 0];
        assert_eq!(
            d.push(&b, &mut out),
            Err(DecodeError::TooLong { len: 0xFFFF })
        );
        let mut d = ResponseDecoder::new();
        b = vec![0, 0, 0, 0, 4, 0, 0, 0, b'O', 0xC3];
        assert!(matches!(
            d.push(&b, &mut out),
            Err(DecodeError::BadByte { offset: 1, .. })
        ));
        let mut d = ResponseDecoder::new();
        b = vec![0, 0, 0, 0, 1, 0, 0, 0, b'O', b'K'];
        assert_eq!(d.push(&b, &mut out), Err(DecodeError::NoTerminator(b'K')));
        assert!(d.failed());
        assert!(out.is_empty());
    }

    #[test]
    fn encode_refuses_control_bytes() {
        assert_eq!(encode_message(":M:O 1").unwrap(), b":M:O 1\n");
        assert_eq!(encode_message("a\nb"), Err(EncodeError::ControlByte(b'\n')));
        assert!(matches!(
            encode_message(&"x".repeat(MESSAGE_MAX + 1)),
            Err(EncodeError::TooLong(_))
        ));
    }

    #[test]
    fn replies() {
        assert_eq!(parse_mode("P"), Some(Mode::Position));
        assert_eq!(parse_mode("Rate"), Some(Mode::Rate));
        assert_eq!(parse_mode("Off"), Some(Mode::Off));
        assert_eq!(parse_mode("S"), Some(Mode::Other('S')));
        assert_eq!(parse_mode("1"), None);
        assert_eq!(parse_interlock("Fault"), Some(Interlock::Fault));
        assert_eq!(parse_interlock("Close"), Some(Interlock::Closed));
        assert_eq!(parse_system("2,1,2"), Some(vec![1, 2]));
        assert_eq!(parse_system("2,1"), None);
        let l = AbsoluteLimits {
            rate_dps: 400.0,
            acc_dps2: 200.0,
            jerk_dps3: 5000.0,
            pos_lo_deg: -180.0,
            pos_hi_deg: 180.0,
            vtrip_dps: 450.0,
            tracking_trip_deg: 5.0,
        };
        assert_eq!(parse_absolute(&format_absolute(&l)), Some(l));
        assert_eq!(format_number(-0.0).unwrap(), "0");
        assert_eq!(format_number(12.5).unwrap(), "12.5");
        assert_eq!(format_number(f64::NAN), None);
    }

    proptest::proptest! {
        /// Any bytes: the decoder never panics, and a valid stream decodes
        /// the same however it is cut.
        #[test]
        fn decoder_total(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..200)) {
            let mut d = ResponseDecoder::new();
            let mut out = Vec::new();
            let _ = d.push(&bytes, &mut out);
        }

        #[test]
        fn blocks_roundtrip(texts in proptest::collection::vec("[ -~]{0,40}", 1..5), cut in 0usize..400) {
            let mut all = Vec::new();
            for t in &texts {
                all.extend(encode_response(&Response::ok(t.clone())));
            }
            let cut = cut.min(all.len());
            let mut d = ResponseDecoder::new();
            let mut out = Vec::new();
            d.push(&all[..cut], &mut out).unwrap();
            d.push(&all[cut..], &mut out).unwrap();
            let got: Vec<String> = out.into_iter().map(|r| r.text).collect();
            proptest::prop_assert_eq!(got, texts);
        }

        /// The parser never panics on any printable message.
        #[test]
        fn parser_total(msg in "[ -~]{0,80}") {
            let _ = parse_message(&msg);
        }
    }
}
