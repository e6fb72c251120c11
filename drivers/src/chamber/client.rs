//! [`P300Client`]: the ESPEC P300 / SCP-220 driver, implementing
//! [`Chamber`] over any async byte stream (a TCP connection to a
//! serial-to-Ethernet adapter, port 10001, or the RS-232 port at 9600 8N1).
//!
//! The controller answers every command line with one reply line, in
//! order, and sends nothing unasked; so the client sends one command and
//! waits (bounded) for its line. A reply that comes after its timeout could
//! be taken for the next command's: the link is then out of step and every
//! later call fails with `LinkLost` (as a cancelled request does). Nothing
//! is ever retried: a setting sent twice is harmless here, but a lost reply
//! says the link cannot be trusted, which the operator must know.

use super::p300::{self, Controller, LineDecoder, NaReason, Reply};
use super::{Chamber, ChamberInfo, ChamberSnapshot, alarm_meaning, mode_meaning};
use async_trait::async_trait;
use procedures::device::{DeviceError, DeviceResult};
use std::collections::VecDeque;
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

/// What a command does, for its timeout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Query,
    /// Settings and mode changes.
    Command,
}

/// Client settings.
#[derive(Debug, Clone, PartialEq)]
pub struct P300Options {
    /// The controller's RS-485 address, sent as `<n>,` before each command
    /// (`None` on RS-232 and through the TCP adapter, which drops it).
    pub address: Option<u8>,
    pub query_timeout: Duration,
    pub command_timeout: Duration,
    /// Read the product sensor (`MON PTC?`) in every status.
    pub product_sensor: bool,
}

impl Default for P300Options {
    fn default() -> Self {
        P300Options {
            address: None,
            // ESPEC's own library waits 3 s for a serial reply; a reply line
            // at 9600 baud takes under 40 ms on the wire.
            query_timeout: Duration::from_millis(2000),
            command_timeout: Duration::from_millis(3000),
            product_sensor: false,
        }
    }
}

trait Stream: AsyncRead + AsyncWrite + Send + Unpin {}
impl<T: AsyncRead + AsyncWrite + Send + Unpin> Stream for T {}

/// The ESPEC P300 / SCP-220 driver.
pub struct P300Client {
    port: String,
    stream: Box<dyn Stream>,
    opts: P300Options,
    dec: LineDecoder,
    lines: VecDeque<String>,
    lost: Option<String>,
    in_flight: bool,
    /// A P300 reply came: from then on bad bytes are a broken link, not
    /// another device.
    answered: bool,
    controller: Option<Controller>,
}

impl P300Client {
    /// Drive the controller on `stream`; `port` names it in messages.
    pub fn new<S>(port: String, stream: S, opts: P300Options) -> Self
    where
        S: AsyncRead + AsyncWrite + Send + Unpin + 'static,
    {
        P300Client {
            port,
            stream: Box::new(stream),
            opts,
            dec: LineDecoder::new(),
            lines: VecDeque::new(),
            lost: None,
            in_flight: false,
            answered: false,
            controller: None,
        }
    }

    /// Connect over TCP (`host:port`; the port defaults to 10001), bounded
    /// by the command timeout.
    pub async fn connect_tcp(addr: &str, opts: P300Options) -> DeviceResult<Self> {
        let (port, s) = crate::transport::connect_tcp(
            addr,
            p300::DEFAULT_TCP_PORT,
            opts.command_timeout,
            "is the serial-to-Ethernet adapter on and its port right?",
        )
        .await?;
        Ok(Self::new(port, s, opts))
    }

    /// Open the RS-232 port at `baud` (8N1).
    pub fn open_serial(path: &str, baud: u32, opts: P300Options) -> DeviceResult<Self> {
        let link = crate::transport::open_serial(path, baud)?;
        Ok(Self::new(path.to_string(), link, opts))
    }

    /// The controller found on connect.
    pub fn controller(&self) -> Option<Controller> {
        self.controller
    }

    fn lose(&mut self, why: String) -> DeviceError {
        self.lost.get_or_insert(why.clone());
        DeviceError::LinkLost {
            port: self.port.clone(),
            reason: why,
        }
    }

    fn protocol(&self, command: &str, detail: String) -> DeviceError {
        DeviceError::Protocol {
            port: self.port.clone(),
            command: command.into(),
            detail,
        }
    }

    async fn next_line(&mut self) -> Result<String, Failure> {
        let mut buf = [0u8; 512];
        let mut out = Vec::new();
        loop {
            if let Some(l) = self.lines.pop_front() {
                return Ok(l);
            }
            let n = match self.stream.read(&mut buf).await {
                Ok(0) => {
                    return Err(Failure::Lost("the controller closed the connection".into()));
                }
                Ok(n) => n,
                Err(e) => return Err(Failure::Lost(format!("read failed: {e}"))),
            };
            if let Err(e) = self.dec.push(&buf[..n], &mut out) {
                let other = if self.answered {
                    None
                } else {
                    diagnose(self.dec.head())
                };
                return Err(match other {
                    Some(d) => Failure::Wrong(d),
                    None => Failure::Lost(format!("not a P300 reply stream: {e}")),
                });
            }
            self.lines.extend(out.drain(..));
        }
    }

    /// Send one command line and wait (bounded) for its reply line.
    /// `NA:<reason>` is a `Refused` error naming the reason. Never retried.
    pub async fn request(&mut self, kind: Kind, text: &str) -> DeviceResult<Reply> {
        if let Some(why) = self.lost.clone() {
            return Err(DeviceError::LinkLost {
                port: self.port.clone(),
                reason: why,
            });
        }
        if self.in_flight {
            return Err(self.lose(
                "a request was abandoned before its reply; later replies cannot be matched".into(),
            ));
        }
        if let Some(l) = self.lines.pop_front() {
            return Err(self.lose(format!(
                "the controller sent '{l}' unasked; replies cannot be matched"
            )));
        }
        let bytes = p300::encode_command(text, self.opts.address)
            .map_err(|e| self.protocol(text, e.to_string()))?;
        self.in_flight = true;
        if let Err(e) = async {
            self.stream.write_all(&bytes).await?;
            self.stream.flush().await
        }
        .await
        {
            return Err(self.lose(format!("write failed: {e}")));
        }
        let limit = match kind {
            Kind::Query => self.opts.query_timeout,
            Kind::Command => self.opts.command_timeout,
        };
        let line = match tokio::time::timeout(limit, self.next_line()).await {
            Err(_) => {
                let head = self.dec.head().to_vec();
                self.lose(format!(
                    "no reply to '{text}' within {} ms; later replies cannot be matched",
                    limit.as_millis()
                ));
                if let Some(detail) = diagnose(&head).filter(|_| !self.answered) {
                    return Err(DeviceError::WrongDevice {
                        port: self.port.clone(),
                        command: text.into(),
                        detail,
                    });
                }
                return Err(DeviceError::Timeout {
                    port: self.port.clone(),
                    command: text.into(),
                    timeout_ms: limit.as_millis() as u64,
                });
            }
            Ok(Err(Failure::Wrong(detail))) => {
                self.lost.get_or_insert(detail.clone());
                return Err(DeviceError::WrongDevice {
                    port: self.port.clone(),
                    command: text.into(),
                    detail,
                });
            }
            Ok(Err(Failure::Lost(why))) => return Err(self.lose(why)),
            Ok(Ok(l)) => l,
        };
        self.in_flight = false;
        if !self.answered && diagnose(line.as_bytes()).is_none() {
            self.answered = true;
        }
        match p300::parse_reply(&line) {
            Reply::Na(reason) => Err(refused(&self.port, text, &reason)),
            r => Ok(r),
        }
    }

    /// A query: its data line.
    async fn query(&mut self, text: &str) -> DeviceResult<String> {
        match self.request(Kind::Query, text).await? {
            Reply::Data(d) => Ok(d),
            Reply::Ok(o) => Err(self.protocol(text, format!("'OK:{o}' to a query"))),
            Reply::Na(_) => unreachable!("NA is an error"),
        }
    }

    /// A setting: its `OK:` acknowledgement.
    async fn command(&mut self, text: &str) -> DeviceResult<()> {
        match self.request(Kind::Command, text).await? {
            Reply::Ok(_) => Ok(()),
            Reply::Data(d) => Err(self.protocol(
                text,
                format!("'{d}' where the controller acknowledges a setting with 'OK:'"),
            )),
            Reply::Na(_) => unreachable!("NA is an error"),
        }
    }

    fn temp_text(&self, what: &str, v: Option<String>, c: f64) -> DeviceResult<String> {
        v.ok_or_else(|| self.protocol(what, format!("{c} degC is not a temperature")))
    }
}

/// Why no reply line came.
enum Failure {
    /// Another device answers.
    Wrong(String),
    Lost(String),
}

fn refused(port: &str, command: &str, r: &NaReason) -> DeviceError {
    DeviceError::Refused {
        port: port.to_string(),
        command: command.into(),
        reason: format!("NA:{} ({})", r.wire(), r.meaning()),
    }
}

/// What the first bytes from a port say about the device behind it, when
/// they are not P300 replies: `None` if they could be.
pub fn diagnose(head: &[u8]) -> Option<String> {
    if head.is_empty() {
        return None;
    }
    let shown = crate::transport::hex_head(head);
    if let Some(board) = crate::transport::board_frames(head) {
        return Some(board);
    }
    // An ACL response block: i32 code, u32 length, that much text, NUL.
    let printable = |b: &u8| b.is_ascii_graphic() || *b == b' ';
    if head.len() >= 9 && !head[..8].iter().all(printable) {
        let len = u32::from_le_bytes([head[4], head[5], head[6], head[7]]) as usize;
        let end = 8 + len;
        let text_ok = head[8..end.min(head.len())].iter().all(printable);
        if len < 4096 && text_ok && (end >= head.len() || head[end] == 0) {
            return Some(format!(
                "it answers in binary response blocks (code, length, text, NUL; first bytes {shown}), as the ACUTROL3000 does in ACL: this looks like the turntable's port"
            ));
        }
    }
    let text = String::from_utf8_lossy(head);
    let first = text.lines().next().unwrap_or("").trim();
    if first.starts_with("ERR ") || first.starts_with("OK ") {
        let who = if first.contains("LOCKED") || first.contains("RTC-3") {
            "the RTC-3 turntable does: this looks like the turntable's port"
        } else {
            "the RTC-3 turntable and the IMU array boards do: this looks like the turntable's or a board's port"
        };
        return Some(format!(
            "it answers '{first}', not the P300's data, 'OK:' or 'NA:<reason>', as {who}"
        ));
    }
    let printable = head
        .iter()
        .all(|b| b.is_ascii_graphic() || matches!(b, b' ' | b'\r' | b'\n'));
    if printable {
        return None;
    }
    Some(format!(
        "it sends bytes the P300 does not use (first bytes {shown}): check the baud rate (9600 8N1 by default)"
    ))
}

#[async_trait]
impl Chamber for P300Client {
    fn port(&self) -> &str {
        &self.port
    }

    /// `ROM?` (which controller), `TYPE?` (its build), one status.
    async fn connect(&mut self) -> DeviceResult<ChamberInfo> {
        let rom = self.query("ROM?").await?;
        if let Some(detail) = diagnose(rom.as_bytes()) {
            self.lost.get_or_insert(detail.clone());
            return Err(DeviceError::WrongDevice {
                port: self.port.clone(),
                command: "ROM?".into(),
                detail,
            });
        }
        let controller = Controller::from_rom(&rom);
        let ty = self.query("TYPE?").await?;
        let info = p300::parse_type(&ty)
            .ok_or_else(|| self.protocol("TYPE?", format!("unexpected answer '{ty}'")))?;
        self.controller = Some(controller);
        self.status().await?;
        Ok(ChamberInfo {
            model: format!("ESPEC {}", controller.name()),
            firmware: rom,
            temp_max_c: info.temp_max_c,
        })
    }

    /// `MON?`, `TEMP?`, `ALARM?` when the monitor counts alarms, and
    /// `MON PTC?` when the product sensor is read.
    async fn status(&mut self) -> DeviceResult<ChamberSnapshot> {
        let m = self.query("MON?").await?;
        let mon = p300::parse_mon(&m)
            .ok_or_else(|| self.protocol("MON?", format!("unexpected answer '{m}'")))?;
        let t = self.query("TEMP?").await?;
        let temp = p300::parse_temp(&t)
            .ok_or_else(|| self.protocol("TEMP?", format!("unexpected answer '{t}'")))?;
        let alarms = if mon.alarms > 0 {
            let a = self.query("ALARM?").await?;
            p300::parse_alarm(&a)
                .ok_or_else(|| self.protocol("ALARM?", format!("unexpected answer '{a}'")))?
        } else {
            Vec::new()
        };
        let product_c = if self.opts.product_sensor {
            let p = self.query("MON PTC?").await?;
            Some(
                p300::parse_mon_ptc(&p)
                    .ok_or_else(|| self.protocol("MON PTC?", format!("unexpected answer '{p}'")))?
                    .product_c,
            )
        } else {
            None
        };
        Ok(ChamberSnapshot {
            air_c: mon.temp_c,
            setpoint_c: temp.sp_c,
            hi_limit_c: temp.hi_limit_c,
            lo_limit_c: temp.lo_limit_c,
            mode: mode_meaning(mon.mode),
            alarms: alarms.into_iter().map(alarm_meaning).collect(),
            product_c,
        })
    }

    async fn set_alarm_limits(&mut self, lo_c: f64, hi_c: f64) -> DeviceResult<()> {
        let c = p300::temp_limits(hi_c, lo_c);
        let c = self.temp_text("TEMP, H L", c, if hi_c.is_finite() { lo_c } else { hi_c })?;
        self.command(&c).await
    }

    /// `TEMP, S<sp>` then `MODE,CONSTANT`.
    async fn hold(&mut self, sp_c: f64) -> DeviceResult<()> {
        let c = self.temp_text("TEMP, S", p300::temp_setpoint(sp_c), sp_c)?;
        self.command(&c).await?;
        self.command("MODE,CONSTANT").await
    }

    /// The remote one-step program `RUN PRGM, TEMP<from> TIME<h>:<m>
    /// GOTEMP<to>`, its time rounded up to whole minutes (so never faster
    /// than asked); the constant set point is set to `to_c` first, so that
    /// the chamber holds there if the program is ended.
    async fn ramp(
        &mut self,
        from_c: f64,
        to_c: f64,
        rate_c_per_min: f64,
    ) -> DeviceResult<Duration> {
        if !(rate_c_per_min.is_finite() && rate_c_per_min > 0.0) {
            return Err(self.protocol(
                "RUN PRGM",
                format!("ramp rate {rate_c_per_min} degC/min must be positive"),
            ));
        }
        let minutes = ((to_c - from_c).abs() / rate_c_per_min).ceil().max(1.0);
        if minutes > (99 * 60 + 59) as f64 {
            return Err(self.protocol(
                "RUN PRGM",
                format!("a ramp of {minutes} min is longer than the controller's 99 h 59 min step"),
            ));
        }
        let c = self.temp_text("TEMP, S", p300::temp_setpoint(to_c), to_c)?;
        self.command(&c).await?;
        let p = p300::run_prgm(from_c, to_c, minutes as u32);
        let p = self.temp_text("RUN PRGM", p, from_c)?;
        self.command(&p).await?;
        Ok(Duration::from_secs(minutes as u64 * 60))
    }

    async fn standby(&mut self) -> DeviceResult<()> {
        self.command("MODE,STANDBY").await
    }
}
