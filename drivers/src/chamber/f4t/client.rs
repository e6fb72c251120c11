//! [`F4tClient`]: the Watlow F4T driver, implementing [`Chamber`] over
//! Modbus TCP (port 502) with the `tokio-modbus` client on any async byte
//! stream (a TCP connection, or an in-process duplex to the simulator).
//!
//! Must not: know the simulator, or hold register numbers and enumeration
//! values (those are `registers.rs`).
//!
//! Every request waits at most `timeout` and is tried `1 + retries` times:
//! Modbus TCP replies carry the request's transaction id, so a reply that
//! comes after its timeout cannot be taken for the retry's (it is a
//! mismatch, and the link is then lost), and every write the station makes
//! sets an absolute value, so a write done twice is harmless. A link that
//! failed (timeouts exhausted, bytes that are not Modbus, a closed
//! connection, a mismatched reply) stays lost: every later call fails with
//! `LinkLost` until the client is rebuilt. A Modbus exception is a
//! `Refused` error naming the request, the register and the exception.

use super::registers::{self as reg, alarm, enums, limit, loop1, profile};
use super::{Chamber, ChamberInfo, ChamberSnapshot, alarm_meaning};
use async_trait::async_trait;
use procedures::device::{ChamberMode, DeviceError, DeviceResult};
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio_modbus::client::{Reader, Writer};

/// The controller's Modbus TCP port.
pub const DEFAULT_TCP_PORT: u16 = 502;

/// Client settings.
#[derive(Debug, Clone, PartialEq)]
pub struct F4tOptions {
    /// The controller's Modbus address (its default: 1).
    pub unit_id: u8,
    /// The wait for one reply.
    pub timeout: Duration,
    /// How many times a request whose reply did not come is sent again.
    pub retries: u32,
    /// The alarm (1..=14) whose high and low set points are the chamber's
    /// temperature alarm limits (`set_alarm_limits` writes them).
    pub limit_alarm: u8,
    /// The I/O point (module 1..=6, point 1..=6) the chamber's door switch
    /// is wired to (on = open), if it is; without one the door is not read.
    pub door_io: Option<(u8, u8)>,
}

impl Default for F4tOptions {
    fn default() -> Self {
        F4tOptions {
            unit_id: 1,
            // A Modbus TCP server on the controller answers in milliseconds.
            timeout: Duration::from_millis(1000),
            retries: 1,
            limit_alarm: 1,
            door_io: None,
        }
    }
}

trait Stream: AsyncRead + AsyncWrite + Send + Unpin {}
impl<T: AsyncRead + AsyncWrite + Send + Unpin> Stream for T {}

/// What came back for the request in flight.
#[derive(Default)]
struct Seen {
    /// The first bytes: when they are not Modbus, they say what answers.
    head: Vec<u8>,
    /// The peer closed the connection (the Modbus client does not say so:
    /// it reports the end of its stream as the last OS error).
    closed: bool,
}

/// The stream under the Modbus client, keeping what [`Seen`] holds.
struct Tap {
    inner: Box<dyn Stream>,
    seen: Arc<Mutex<Seen>>,
}

impl std::fmt::Debug for Tap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Tap(..)")
    }
}

impl AsyncRead for Tap {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let asked = buf.remaining() > 0;
        let r = Pin::new(&mut self.inner).poll_read(cx, buf);
        let mut seen = self.seen.lock().expect("tap poisoned");
        let new = &buf.filled()[before..];
        if matches!(r, Poll::Ready(Ok(()))) && new.is_empty() && asked {
            seen.closed = true;
        }
        let room = 64usize.saturating_sub(seen.head.len());
        let n = new.len().min(room);
        seen.head.extend_from_slice(&new[..n]);
        r
    }
}

impl AsyncWrite for Tap {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// One request.
#[derive(Debug, Clone, Copy)]
enum Op<'a> {
    Read(u16, u16),
    Write(u16, &'a [u16]),
}

impl Op<'_> {
    fn describe(&self) -> String {
        match *self {
            Op::Read(a, 1) => format!("read {}", reg::name(a)),
            Op::Read(a, n) => format!("read {n} registers at {}", reg::name(a)),
            Op::Write(a, [w]) => format!("write {w} to {}", reg::name(a)),
            Op::Write(a, ws) if ws.len() == 2 => format!(
                "write {} to {}",
                reg::words_f32([ws[0], ws[1]]),
                reg::name(a)
            ),
            Op::Write(a, ws) => format!("write {} registers at {}", ws.len(), reg::name(a)),
        }
    }
}

/// The Watlow F4T driver.
pub struct F4tClient {
    port: String,
    ctx: tokio_modbus::client::Context,
    seen: Arc<Mutex<Seen>>,
    opts: F4tOptions,
    lost: Option<String>,
    /// A Modbus reply came: from then on bad bytes are a broken link, not
    /// another device.
    answered: bool,
    /// Found on connect: the number of alarms, the limit controllers' slots.
    alarm_count: u8,
    limit_slots: Vec<u8>,
    part_number: Option<String>,
}

impl F4tClient {
    /// Drive the controller on `stream`; `port` names it in messages.
    pub fn new<S>(port: String, stream: S, opts: F4tOptions) -> Self
    where
        S: AsyncRead + AsyncWrite + Send + Unpin + 'static,
    {
        let seen = Arc::new(Mutex::new(Seen::default()));
        let tap = Tap {
            inner: Box::new(stream),
            seen: seen.clone(),
        };
        let slave = tokio_modbus::Slave(opts.unit_id);
        F4tClient {
            port,
            ctx: tokio_modbus::client::tcp::attach_slave(tap, slave),
            seen,
            opts,
            lost: None,
            answered: false,
            alarm_count: 6,
            limit_slots: Vec::new(),
            part_number: None,
        }
    }

    /// Connect over TCP (`host:port`; the port defaults to 502), bounded by
    /// the timeout.
    pub async fn connect_tcp(addr: &str, opts: F4tOptions) -> DeviceResult<Self> {
        let (port, s) = crate::transport::connect_tcp(
            addr,
            DEFAULT_TCP_PORT,
            opts.timeout,
            "is the controller on, its Modbus TCP server enabled and the port right?",
        )
        .await?;
        Ok(Self::new(port, s, opts))
    }

    /// The part number read on connect.
    pub fn part_number(&self) -> Option<&str> {
        self.part_number.as_deref()
    }

    /// The slots of the limit controllers found on connect.
    pub fn limit_slots(&self) -> &[u8] {
        &self.limit_slots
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

    fn wrong(&mut self, command: &str, detail: String) -> DeviceError {
        self.lost.get_or_insert(detail.clone());
        DeviceError::WrongDevice {
            port: self.port.clone(),
            command: command.into(),
            detail,
        }
    }

    fn head(&self) -> Vec<u8> {
        self.seen.lock().expect("tap poisoned").head.clone()
    }
    fn closed(&self) -> bool {
        self.seen.lock().expect("tap poisoned").closed
    }

    /// One request, bounded and retried; the registers read (empty for a
    /// write).
    async fn call(&mut self, op: Op<'_>) -> DeviceResult<Vec<u16>> {
        let what = op.describe();
        if let Some(why) = self.lost.clone() {
            return Err(DeviceError::LinkLost {
                port: self.port.clone(),
                reason: why,
            });
        }
        let limit = self.opts.timeout;
        let mut attempt = 0;
        let reply = loop {
            self.seen.lock().expect("tap poisoned").head.clear();
            let fut = async {
                match op {
                    Op::Read(a, n) => self.ctx.read_holding_registers(a, n).await,
                    Op::Write(a, [w]) => self
                        .ctx
                        .write_single_register(a, *w)
                        .await
                        .map(|r| r.map(|()| Vec::new())),
                    Op::Write(a, ws) => self
                        .ctx
                        .write_multiple_registers(a, ws)
                        .await
                        .map(|r| r.map(|()| Vec::new())),
                }
            };
            match tokio::time::timeout(limit, fut).await {
                Ok(r) => break r,
                Err(_) => {
                    let head = self.head();
                    if let Some(d) = diagnose(&head).filter(|_| !self.answered) {
                        return Err(self.wrong(&what, d));
                    }
                    if attempt < self.opts.retries {
                        attempt += 1;
                        continue;
                    }
                    self.lose(format!(
                        "no reply to '{what}' within {} ms, {} tries",
                        limit.as_millis(),
                        attempt + 1
                    ));
                    return Err(DeviceError::Timeout {
                        port: self.port.clone(),
                        command: what,
                        timeout_ms: limit.as_millis() as u64,
                    });
                }
            }
        };
        match reply {
            Ok(Ok(words)) => {
                self.answered = true;
                if let Op::Read(_, n) = op
                    && words.len() != n as usize
                {
                    let detail = format!(
                        "{} registers in the reply where {n} were asked",
                        words.len()
                    );
                    return Err(self.protocol(&what, detail));
                }
                Ok(words)
            }
            Ok(Err(code)) => {
                self.answered = true;
                let code = u8::from(code);
                Err(DeviceError::Refused {
                    port: self.port.clone(),
                    command: what,
                    reason: format!("Modbus exception {code} ({})", reg::exception_meaning(code)),
                })
            }
            Err(tokio_modbus::Error::Protocol(p)) => Err(self.lose(format!(
                "the reply to '{what}' does not match it ({p}); later replies cannot be trusted"
            ))),
            Err(tokio_modbus::Error::Transport(e)) => {
                let head = self.head();
                if e.kind() == std::io::ErrorKind::InvalidData {
                    if let Some(d) = diagnose(&head).filter(|_| !self.answered) {
                        return Err(self.wrong(&what, d));
                    }
                    return Err(self.lose(format!("not Modbus TCP framing after '{what}': {e}")));
                }
                if self.closed() {
                    return Err(self.lose("the controller closed the connection".into()));
                }
                Err(self.lose(match e.kind() {
                    std::io::ErrorKind::UnexpectedEof
                    | std::io::ErrorKind::BrokenPipe
                    | std::io::ErrorKind::ConnectionReset => {
                        "the controller closed the connection".to_string()
                    }
                    _ => format!("'{what}' failed: {e}"),
                }))
            }
        }
    }

    async fn read(&mut self, addr: u16, n: u16) -> DeviceResult<Vec<u16>> {
        self.call(Op::Read(addr, n)).await
    }
    async fn read_u16(&mut self, addr: u16) -> DeviceResult<u16> {
        Ok(self.read(addr, 1).await?[0])
    }
    async fn read_f32(&mut self, addr: u16) -> DeviceResult<f64> {
        let w = self.read(addr, 2).await?;
        let v = reg::words_f32([w[0], w[1]]) as f64;
        if !v.is_finite() {
            return Err(self.protocol(
                &Op::Read(addr, 2).describe(),
                format!("{v} is not a temperature"),
            ));
        }
        Ok(v)
    }
    async fn write_u16(&mut self, addr: u16, v: u16) -> DeviceResult<()> {
        self.call(Op::Write(addr, &[v])).await.map(drop)
    }
    async fn write_f32(&mut self, addr: u16, v: f64) -> DeviceResult<()> {
        self.call(Op::Write(addr, &reg::f32_words(v as f32)))
            .await
            .map(drop)
    }

    fn limit_alarm_base(&self) -> u16 {
        (self.opts.limit_alarm.max(1) as u16 - 1) * alarm::STRIDE
    }

    /// End a profile left running (a set point or standby takes over).
    async fn end_profile(&mut self) -> DeviceResult<()> {
        let st = self.read_u16(profile::STATE).await?;
        if [enums::RUNNING, enums::PAUSE, enums::TIMED_START].contains(&st) {
            self.write_u16(profile::ACTION, enums::TERMINATE).await?;
        }
        Ok(())
    }

    /// Which alarms and limits are active, by the station's codes with the
    /// state word each has.
    async fn active_alarms(&mut self) -> DeviceResult<Vec<(u16, u16)>> {
        let mut out = Vec::new();
        for n in 1..=self.alarm_count as u16 {
            let st = self
                .read_u16(alarm::STATE + (n - 1) * alarm::STRIDE)
                .await?;
            if !enums::alarm_inactive(st) {
                out.push((n, st));
            }
        }
        for s in self.limit_slots.clone() {
            let base = (s as u16 - 1) * limit::STRIDE;
            let state = self.read_u16(limit::STATE + base).await?;
            let status = self.read_u16(limit::STATUS + base).await?;
            let clear = self.read_u16(limit::CLEAR + base).await?;
            if state == enums::ERROR || status == enums::FAIL || clear != enums::NONE {
                out.push((super::alarm_code::LIMIT_BASE + s as u16, state));
            }
        }
        if let Some((m, p)) = self.opts.door_io
            && self.read_u16(reg::io_state(m, p)).await? == enums::ON
        {
            out.push((super::alarm_code::DOOR, enums::ON));
        }
        Ok(out)
    }
}

/// What the first bytes a request got back say about the device behind
/// the port, when they are not Modbus TCP: `None` if they could be.
pub fn diagnose(head: &[u8]) -> Option<String> {
    if head.len() < 2 {
        return None;
    }
    if head.len() >= 4 && head[2..4] == [0, 0] {
        return None;
    }
    let shown = crate::transport::hex_head(head);
    if let Some(board) = crate::transport::board_frames(head) {
        return Some(board);
    }
    let text = String::from_utf8_lossy(head);
    let first = text.lines().next().unwrap_or("").trim();
    let printable = head
        .iter()
        .all(|b| b.is_ascii_graphic() || matches!(b, b' ' | b'\r' | b'\n'));
    if printable && (first.starts_with("NA:") || first.starts_with("OK:")) {
        return Some(format!(
            "it answers '{first}', a reply in the ESPEC P300 / SCP-220 ASCII command set, not Modbus TCP: this looks like a P300 controller's port (make = \"p300\", port 10001)"
        ));
    }
    if printable && (first.starts_with("ERR ") || first.starts_with("OK ")) {
        return Some(format!(
            "it answers '{first}', as the RTC-3 turntable and the IMU array boards do, not Modbus TCP: this looks like the turntable's or a board's port"
        ));
    }
    if printable {
        return Some(format!(
            "it answers text ('{first}'), not Modbus TCP framing: a device with an ASCII line protocol is on this port"
        ));
    }
    Some(format!(
        "it sends bytes that are not Modbus TCP (first bytes {shown}; a Modbus TCP reply's protocol identifier, bytes 3 and 4, is 00 00)"
    ))
}

#[async_trait]
impl Chamber for F4tClient {
    fn port(&self) -> &str {
        &self.port
    }

    /// The identification block (its first request: see
    /// [`reg::IDENT_COUNT`]), the part number (an F4T's starts `F4T`; its
    /// 7th character gives the number of alarms), the temperature units
    /// (refused unless degC), the limit controllers (slots 1..=6: a slot
    /// without one answers exception 2), loop 1's range, one status.
    async fn connect(&mut self) -> DeviceResult<ChamberInfo> {
        let id = self.read(reg::IDENT, reg::IDENT_COUNT).await?;
        let v = |i: usize| reg::words_i32([id[i], id[i + 1]]);
        let pn = reg::words_text(&self.read(reg::PART_NUMBER, reg::PART_NUMBER_LEN).await?);
        if !pn.starts_with("F4T") {
            let what = Op::Read(reg::PART_NUMBER, reg::PART_NUMBER_LEN).describe();
            return Err(self.protocol(
                &what,
                format!("a Modbus device answers, but its part number reads '{pn}', not an F4T's (F4T...): check the chamber's make and address"),
            ));
        }
        self.alarm_count = match pn.as_bytes().get(6) {
            Some(b'B' | b'E') => 8,
            Some(b'C' | b'F') => 14,
            _ => 6,
        };
        let units = self.read_u16(reg::UNITS).await?;
        if units != enums::C {
            let what = Op::Read(reg::UNITS, 1).describe();
            let shown = if units == enums::F {
                "degF".to_string()
            } else {
                format!("value {units}")
            };
            return Err(self.protocol(
                &what,
                format!("the controller's Modbus temperatures are in {shown}; set its temperature units to degC at the panel"),
            ));
        }
        let mut slots = Vec::new();
        for s in 1..=6u8 {
            match self
                .read_u16(limit::STATE + (s as u16 - 1) * limit::STRIDE)
                .await
            {
                Ok(_) => slots.push(s),
                Err(DeviceError::Refused { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        self.limit_slots = slots;
        let hi = self.read_f32(loop1::RANGE_HIGH).await?;
        self.part_number = Some(pn.clone());
        self.status().await?;
        Ok(ChamberInfo {
            model: "Watlow F4T".into(),
            firmware: format!(
                "{pn}, software {}.{}.{} (hardware id {})",
                v(4),
                v(6),
                v(8),
                v(0)
            ),
            temp_max_c: hi,
        })
    }

    /// Loop 1's process value, closed-loop set point, set point and control
    /// mode, the profile state, the limit alarm's set points, every alarm's
    /// and limit's state, and the door's I/O point when one is configured.
    async fn status(&mut self) -> DeviceResult<ChamberSnapshot> {
        let air_c = self.read_f32(loop1::PROCESS_VALUE).await?;
        let closed_c = self.read_f32(loop1::CLOSED_LOOP_SP).await?;
        let sp_c = self.read_f32(loop1::SET_POINT).await?;
        let mode = self.read_u16(loop1::CURRENT_MODE).await?;
        let prof = self.read_u16(profile::STATE).await?;
        let base = self.limit_alarm_base();
        let hi_limit_c = self.read_f32(alarm::HIGH_SET_POINT + base).await?;
        let lo_limit_c = self.read_f32(alarm::LOW_SET_POINT + base).await?;
        let alarms = self.active_alarms().await?;
        let mode = match mode {
            _ if prof == enums::RUNNING => ChamberMode::Program,
            enums::AUTO if (closed_c - sp_c).abs() > 0.05 => ChamberMode::Program,
            enums::AUTO => ChamberMode::Constant,
            enums::OFF | enums::MANUAL => ChamberMode::Standby,
            m => {
                let what = Op::Read(loop1::CURRENT_MODE, 1).describe();
                return Err(self.protocol(&what, format!("unknown control mode {m}")));
            }
        };
        let limit_alarm = self.opts.limit_alarm as u16;
        Ok(ChamberSnapshot {
            air_c,
            setpoint_c: closed_c,
            hi_limit_c,
            lo_limit_c,
            mode,
            alarms: alarms
                .into_iter()
                .map(|(code, st)| alarm_meaning(code, st, limit_alarm))
                .collect(),
            product_c: None,
        })
    }

    /// The limit alarm's high and low set points, in one write.
    async fn set_alarm_limits(&mut self, lo_c: f64, hi_c: f64) -> DeviceResult<()> {
        let words = [reg::f32_words(hi_c as f32), reg::f32_words(lo_c as f32)].concat();
        let at = alarm::HIGH_SET_POINT + self.limit_alarm_base();
        self.call(Op::Write(at, &words)).await.map(drop)
    }

    /// A running profile terminated, the ramp action off (the set point
    /// steps), the set point, the control mode auto.
    async fn hold(&mut self, sp_c: f64) -> DeviceResult<()> {
        self.end_profile().await?;
        self.write_u16(loop1::RAMP_ACTION, enums::OFF).await?;
        self.write_f32(loop1::SET_POINT, sp_c).await?;
        self.write_u16(loop1::CONTROL_MODE, enums::AUTO).await
    }

    /// The controller's own ramp to a new set point (no profile): a running
    /// profile terminated, ramp scale per minute, the rate, ramp action
    /// "set point", then the set point `to_c` and control mode auto. The
    /// controller ramps from where the air is; the duration returned is
    /// `|to - from| / rate`.
    async fn ramp(
        &mut self,
        from_c: f64,
        to_c: f64,
        rate_c_per_min: f64,
    ) -> DeviceResult<Duration> {
        if !(rate_c_per_min.is_finite() && rate_c_per_min > 0.0 && rate_c_per_min <= 99_999.0) {
            return Err(self.protocol(
                "ramp",
                format!("ramp rate {rate_c_per_min} degC/min must be positive (at most 99999)"),
            ));
        }
        self.end_profile().await?;
        self.write_u16(loop1::RAMP_SCALE, enums::MINUTES).await?;
        self.write_f32(loop1::RAMP_RATE, rate_c_per_min).await?;
        self.write_u16(loop1::RAMP_ACTION, enums::SET_POINT).await?;
        self.write_f32(loop1::SET_POINT, to_c).await?;
        self.write_u16(loop1::CONTROL_MODE, enums::AUTO).await?;
        Ok(Duration::from_secs_f64(
            (to_c - from_c).abs() / rate_c_per_min * 60.0,
        ))
    }

    /// A running profile terminated, loop 1's control mode off.
    async fn standby(&mut self) -> DeviceResult<()> {
        self.end_profile().await?;
        self.write_u16(loop1::CONTROL_MODE, enums::OFF).await
    }
}
