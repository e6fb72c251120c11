//! The station's side of the array link: [`ArrayClient`].
//!
//! One reader task decodes the board's bytes as they arrive. SAMPLE frames and
//! the raw bytes (exactly as received, for the capture file) collect until the
//! capture takes them with [`ArraySource::read`]; a REPLY frame answers the one
//! command outstanding. Every command waits a bounded time for its reply, and
//! after a timeout the client waits out a grace period before the next
//! command, so that a late reply is counted as unexpected instead of being
//! taken for the next command's answer.

use super::codec::{Decoded, FrameDecoder};
use async_trait::async_trait;
use nalgebra::Vector3;
use procedures::board::{AxisMap, BoardGeometry, ChipGeometry};
use procedures::device::{
    ArrayConfig, ArraySource, Batch, BoardIdentity, DeviceError, DeviceResult, LinkCounters,
    MAX_CHIPS,
};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{Notify, oneshot};
use tokio::task::JoinHandle;
use tokio::time::Instant;

/// How long a command waits for its reply. The manual promises 100 ms; the
/// margin covers USB latency and a loaded host.
pub const REPLY_TIMEOUT: Duration = Duration::from_millis(250);
/// After a timeout, how long the client keeps the link free of new commands
/// so that a late reply cannot be mistaken for the next command's reply.
pub const LATE_REPLY_GRACE: Duration = Duration::from_millis(500);
/// Raw bytes the client holds for a capture that does not read. Beyond it the
/// oldest held data is discarded and its frames counted as lost (64 MiB is
/// about four minutes of a 16-chip board at 1000 Hz).
pub const MAX_HELD_BYTES: usize = 64 << 20;
/// How many unexpected reply texts are kept for the operator.
const RECENT_UNEXPECTED: usize = 8;
/// How many of the first bytes from the port are kept for a diagnosis.
const HEAD_BYTES: usize = 64;

/// What the client noticed beyond the link counters.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ClientStats {
    /// REPLY frames that arrived with no command outstanding (late replies
    /// after a timeout, or a confused board).
    pub unexpected_replies: u64,
    /// The latest few of them, oldest first.
    pub recent_unexpected: Vec<String>,
    /// SAMPLE frames discarded because the capture did not read them in time
    /// (also included in [`LinkCounters::lost_frames`]).
    pub host_dropped_frames: u64,
    /// Times `seq` went backwards with no START from the host (the board
    /// restarted by itself).
    pub unexpected_seq_restarts: u64,
}

struct ReaderState {
    held: Batch,
    counters: LinkCounters,
    /// The outstanding command's reply slot.
    waiter: Option<oneshot::Sender<String>>,
    /// Why the link died, once it has.
    lost: Option<String>,
    stats: ClientStats,
    recent: VecDeque<String>,
    /// The first bytes the port ever sent, to tell what is behind a port
    /// that never answers.
    head: Vec<u8>,
}

struct Shared {
    state: Mutex<ReaderState>,
    data_ready: Notify,
    /// Set by the client just before it sends START to a stopped board.
    restart: AtomicBool,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, ReaderState> {
        // A panic in the reader cannot leave the state half-updated in a way
        // that matters more than losing the link, so recover the guard.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// An IMU array board on a byte stream (a serial port bridged to async I/O,
/// a pseudo-terminal or an in-process duplex pipe to a [`super::SimBoard`]).
pub struct ArrayClient {
    port: String,
    writer: Box<dyn AsyncWrite + Send + Unpin>,
    shared: Arc<Shared>,
    reader: JoinHandle<()>,
    reply_timeout: Duration,
    /// As far as the client knows, the board is streaming.
    streaming: bool,
    /// No command goes out before this instant (after a timeout).
    quiet_until: Option<Instant>,
}

impl ArrayClient {
    /// Start talking to the board on `stream`; `port_name` names it in every
    /// error. Spawns the reader task at once (needs a tokio runtime).
    pub fn new<T>(port_name: String, stream: T) -> Self
    where
        T: AsyncRead + AsyncWrite + Send + Unpin + 'static,
    {
        let (rd, wr) = tokio::io::split(stream);
        let shared = Arc::new(Shared {
            state: Mutex::new(ReaderState {
                held: Batch::default(),
                counters: LinkCounters::default(),
                waiter: None,
                lost: None,
                stats: ClientStats::default(),
                recent: VecDeque::new(),
                head: Vec::new(),
            }),
            data_ready: Notify::new(),
            restart: AtomicBool::new(false),
        });
        let reader = tokio::spawn(run_reader(rd, shared.clone()));
        ArrayClient {
            port: port_name,
            writer: Box::new(wr),
            shared,
            reader,
            reply_timeout: REPLY_TIMEOUT,
            streaming: false,
            quiet_until: None,
        }
    }

    /// Change the per-command reply timeout (default [`REPLY_TIMEOUT`]).
    pub fn with_reply_timeout(mut self, timeout: Duration) -> Self {
        self.reply_timeout = timeout;
        self
    }

    /// What the client noticed beyond the link counters.
    pub fn stats(&self) -> ClientStats {
        let st = self.shared.lock();
        let mut s = st.stats.clone();
        s.recent_unexpected = st.recent.iter().cloned().collect();
        s
    }

    /// `PING`: the board's uptime, ms.
    pub async fn ping(&mut self) -> DeviceResult<u64> {
        let text = self.query("PING").await?;
        text.trim()
            .parse::<u64>()
            .map_err(|_| self.protocol("PING", format!("'OK {text}' is not 'OK <uptime_ms>'")))
    }

    /// Send any command line (no terminator) and return the board's reply
    /// text as it came, `ERR` replies included (for diagnostics and tests).
    pub async fn raw_command(&mut self, line: &str) -> DeviceResult<String> {
        self.command(line).await
    }

    fn protocol(&self, command: &str, detail: String) -> DeviceError {
        DeviceError::Protocol {
            port: self.port.clone(),
            command: command.into(),
            detail,
        }
    }

    fn link_lost(&self, reason: String) -> DeviceError {
        DeviceError::LinkLost {
            port: self.port.clone(),
            reason,
        }
    }

    /// Send one command line and wait for its REPLY text.
    async fn command(&mut self, cmd: &str) -> DeviceResult<String> {
        if let Some(until) = self.quiet_until.take() {
            tokio::time::sleep_until(until).await;
        }
        let (tx, rx) = oneshot::channel();
        {
            let mut st = self.shared.lock();
            if let Some(reason) = &st.lost {
                return Err(self.link_lost(reason.clone()));
            }
            st.waiter = Some(tx);
        }
        let mut line = Vec::with_capacity(cmd.len() + 1);
        line.extend_from_slice(cmd.as_bytes());
        line.push(b'\n');
        let deadline = Instant::now() + self.reply_timeout;
        let written = tokio::time::timeout_at(deadline, async {
            self.writer.write_all(&line).await?;
            self.writer.flush().await
        })
        .await;
        match written {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                self.shared.lock().waiter = None;
                return Err(match e.kind() {
                    std::io::ErrorKind::BrokenPipe
                    | std::io::ErrorKind::ConnectionReset
                    | std::io::ErrorKind::ConnectionAborted
                    | std::io::ErrorKind::UnexpectedEof
                    | std::io::ErrorKind::WriteZero => {
                        self.link_lost(format!("writing '{cmd}': {e}"))
                    }
                    _ => DeviceError::Io {
                        port: self.port.clone(),
                        detail: format!("writing '{cmd}': {e}"),
                    },
                });
            }
            Err(_) => return Err(self.timed_out(cmd)),
        }
        match tokio::time::timeout_at(deadline, rx).await {
            Ok(Ok(text)) => Ok(text),
            Ok(Err(_)) => {
                let reason = self.shared.lock().lost.clone();
                Err(self.link_lost(reason.unwrap_or_else(|| "reader stopped".into())))
            }
            Err(_) => Err(self.timed_out(cmd)),
        }
    }

    fn timed_out(&mut self, cmd: &str) -> DeviceError {
        let lost = {
            let mut st = self.shared.lock();
            st.waiter = None;
            st.lost.clone()
        };
        if let Some(reason) = lost {
            return self.link_lost(reason);
        }
        self.quiet_until = Some(Instant::now() + LATE_REPLY_GRACE);
        let (frames, head) = {
            let st = self.shared.lock();
            (st.counters.frames, st.head.clone())
        };
        // Bytes, but never one frame: another kind of device on this port.
        if frames == 0
            && let Some(detail) = crate::transport::diagnose_other_device(&head, false)
        {
            return DeviceError::WrongDevice {
                port: self.port.clone(),
                command: cmd.into(),
                detail,
            };
        }
        DeviceError::Timeout {
            port: self.port.clone(),
            command: cmd.into(),
            timeout_ms: self.reply_timeout.as_millis() as u64,
        }
    }

    /// A command whose reply is `OK <data>`: returns `<data>` (may be empty).
    async fn query(&mut self, cmd: &str) -> DeviceResult<String> {
        let text = self.command(cmd).await?;
        if text == "OK" {
            return Ok(String::new());
        }
        if let Some(rest) = text.strip_prefix("OK ") {
            return Ok(rest.to_string());
        }
        Err(self.refusal(cmd, &text))
    }

    /// A command whose reply is a plain `OK`.
    async fn expect_ok(&mut self, cmd: &str) -> DeviceResult<()> {
        let data = self.query(cmd).await?;
        if data.is_empty() {
            Ok(())
        } else {
            Err(self.protocol(cmd, format!("expected 'OK', got 'OK {data}'")))
        }
    }

    /// `ERR <code> <MNEMONIC>[ <detail>]`, or anything else the board should
    /// not have said.
    fn refusal(&self, cmd: &str, text: &str) -> DeviceError {
        match parse_err(text) {
            Some((code, mnemonic, detail)) => DeviceError::Refused {
                port: self.port.clone(),
                command: cmd.into(),
                reason: if detail.is_empty() {
                    format!("ERR {code} {mnemonic}")
                } else {
                    format!("ERR {code} {mnemonic} ({detail})")
                },
            },
            None => self.protocol(cmd, format!("unexpected reply '{text}'")),
        }
    }
}

impl Drop for ArrayClient {
    fn drop(&mut self) {
        // The reader owns the read half; stopping it closes the stream, which
        // a board takes as the port being closed.
        self.reader.abort();
    }
}

fn parse_err(text: &str) -> Option<(u16, String, String)> {
    let rest = text.strip_prefix("ERR ")?;
    let mut it = rest.splitn(3, ' ');
    let code = it.next()?.parse::<u16>().ok()?;
    let mnemonic = it.next()?;
    if mnemonic.is_empty()
        || !mnemonic
            .bytes()
            .all(|b| b.is_ascii_uppercase() || b == b'_' || b.is_ascii_digit())
    {
        return None;
    }
    Some((
        code,
        mnemonic.to_string(),
        it.next().unwrap_or("").to_string(),
    ))
}

async fn run_reader<R: AsyncRead + Unpin>(mut rd: R, shared: Arc<Shared>) {
    let mut decoder = FrameDecoder::new();
    let mut buf = vec![0u8; 16 * 1024];
    let mut frames = Vec::with_capacity(128);
    let mut replies: Vec<String> = Vec::new();
    let reason = loop {
        let n = match rd.read(&mut buf).await {
            Ok(0) => break "end of stream (the board closed the link)".to_string(),
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => break format!("read error: {e}"),
        };
        if shared.restart.swap(false, Ordering::AcqRel) {
            decoder.expect_restart();
        }
        decoder.push(&buf[..n], &mut |d| match d {
            Decoded::Sample(f) => frames.push(*f),
            Decoded::Reply(t) => replies.push(t.into_owned()),
        });
        {
            let mut st = shared.lock();
            if st.held.bytes.len() + n > MAX_HELD_BYTES {
                st.stats.host_dropped_frames += st.held.frames.len() as u64;
                st.held.clear();
            }
            if st.head.len() < HEAD_BYTES {
                let take = n.min(HEAD_BYTES - st.head.len());
                st.head.extend_from_slice(&buf[..take]);
            }
            st.held.bytes.extend_from_slice(&buf[..n]);
            st.held.frames.append(&mut frames);
            let mut c = decoder.counters();
            c.lost_frames += st.stats.host_dropped_frames;
            st.counters = c;
            st.stats.unexpected_seq_restarts = decoder.unexpected_seq_restarts();
            for text in replies.drain(..) {
                let unanswered = match st.waiter.take() {
                    Some(tx) => tx.send(text).err(),
                    None => Some(text),
                };
                if let Some(text) = unanswered {
                    st.stats.unexpected_replies += 1;
                    if st.recent.len() == RECENT_UNEXPECTED {
                        st.recent.pop_front();
                    }
                    st.recent.push_back(text);
                }
            }
        }
        shared.data_ready.notify_one();
    };
    let mut st = shared.lock();
    st.lost = Some(reason);
    // Dropping the reply slot wakes a command waiting on it.
    st.waiter = None;
    drop(st);
    shared.data_ready.notify_one();
}

// ---------------------------------------------------------------- reply parsing

/// `key=value` tokens of a reply, in order.
fn fields(text: &str) -> impl Iterator<Item = (&str, &str)> {
    text.split_ascii_whitespace()
        .map(|tok| tok.split_once('=').unwrap_or((tok, "")))
}

fn field<'a>(text: &'a str, key: &str) -> Result<&'a str, String> {
    fields(text)
        .find(|(k, _)| *k == key)
        .map(|(_, v)| v)
        .ok_or_else(|| format!("'{text}' has no '{key}='"))
}

/// A board serial number: 1 to 32 characters of `A-Z a-z 0-9 . _ -`.
pub fn valid_serial(s: &str) -> bool {
    (1..=32).contains(&s.len())
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// The data of an `ID?` reply (after `OK `).
pub fn parse_identity(text: &str) -> Result<BoardIdentity, String> {
    let serial = field(text, "serial")?;
    if !valid_serial(serial) {
        return Err(format!(
            "serial '{serial}' is not 1 to 32 characters of A-Z a-z 0-9 . _ -"
        ));
    }
    let chips_s = field(text, "chips")?;
    let chips = chips_s
        .parse::<usize>()
        .ok()
        .filter(|n| (1..=MAX_CHIPS).contains(n))
        .ok_or_else(|| format!("chips='{chips_s}' is not a chip count 1..{MAX_CHIPS}"))?;
    let nonempty = |k: &str| -> Result<String, String> {
        let v = field(text, k)?;
        if v.is_empty() {
            Err(format!("'{k}=' is empty in '{text}'"))
        } else {
            Ok(v.to_string())
        }
    };
    Ok(BoardIdentity {
        model: nonempty("board")?,
        serial: serial.to_string(),
        firmware: nonempty("fw")?,
        chips,
        part: nonempty("chip")?,
    })
}

/// The data of a `CONF?` reply (after `OK `).
pub fn parse_config(text: &str) -> Result<ArrayConfig, String> {
    let num = |k: &str, positive: bool| -> Result<f64, String> {
        let v = field(text, k)?;
        match v.parse::<f64>() {
            Ok(x) if x.is_finite() && (!positive || x > 0.0) => Ok(x),
            _ => Err(format!(
                "{k}='{v}' is not a {}number",
                if positive { "positive " } else { "" }
            )),
        }
    };
    let rate_s = field(text, "rate")?;
    let rate_hz = rate_s
        .parse::<f64>()
        .ok()
        .filter(|r| *r >= 1.0 && r.fract() == 0.0 && *r <= 100_000.0)
        .ok_or_else(|| format!("rate='{rate_s}' is not a whole number of Hz"))?
        as u32;
    Ok(ArrayConfig {
        rate_hz,
        gyro_fs_dps: num("gyro_fs", true)?,
        accel_fs_g: num("accel_fs", true)?,
        gyro_lsb_per_dps: num("gyro_lsb", true)?,
        accel_lsb_per_g: num("accel_lsb", true)?,
        temp_lsb_per_c: num("temp_lsb", true)?,
        temp_offset_c: num("temp_off", false)?,
    })
}

/// The data of a `GEOM? <index>` reply (after `OK `): `<i> pos_mm=x,y,z axes=abc`.
pub fn parse_geometry(index: usize, text: &str) -> Result<ChipGeometry, String> {
    let first = text.split_ascii_whitespace().next().unwrap_or("");
    if first.parse::<usize>().ok() != Some(index) {
        return Err(format!("'{text}' is not the geometry of chip {index}"));
    }
    let pos = field(text, "pos_mm")?;
    let xyz: Vec<f64> = pos
        .split(',')
        .map(|c| c.parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect::<Option<_>>()
        .filter(|v: &Vec<f64>| v.len() == 3)
        .ok_or_else(|| format!("pos_mm='{pos}' is not three numbers x,y,z"))?;
    let axes: AxisMap = field(text, "axes")?.parse()?;
    Ok(ChipGeometry {
        index,
        pos_m: Vector3::new(xyz[0], xyz[1], xyz[2]) * 1e-3,
        axes,
    })
}

#[async_trait]
impl ArraySource for ArrayClient {
    fn port(&self) -> &str {
        &self.port
    }

    async fn identify(&mut self) -> DeviceResult<BoardIdentity> {
        let text = self.query("ID?").await?;
        parse_identity(&text).map_err(|d| self.protocol("ID?", d))
    }

    async fn config(&mut self) -> DeviceResult<ArrayConfig> {
        let text = self.query("CONF?").await?;
        parse_config(&text).map_err(|d| self.protocol("CONF?", d))
    }

    async fn geometry(&mut self, chips: usize) -> DeviceResult<BoardGeometry> {
        let mut out = Vec::with_capacity(chips);
        for i in 0..chips {
            let cmd = format!("GEOM? {i}");
            let text = self.query(&cmd).await?;
            out.push(parse_geometry(i, &text).map_err(|d| self.protocol(&cmd, d))?);
        }
        Ok(BoardGeometry { chips: out })
    }

    async fn set_rate(&mut self, hz: u32) -> DeviceResult<()> {
        self.expect_ok(&format!("RATE {hz}")).await
    }

    async fn set_range(&mut self, gyro_dps: u32, accel_g: u32) -> DeviceResult<()> {
        self.expect_ok(&format!("RANGE {gyro_dps} {accel_g}")).await
    }

    async fn start(&mut self) -> DeviceResult<()> {
        if !self.streaming {
            // The first frame of the new run should carry seq 0.
            self.shared.restart.store(true, Ordering::Release);
        }
        self.expect_ok("START").await?;
        self.streaming = true;
        Ok(())
    }

    async fn stop(&mut self) -> DeviceResult<()> {
        self.expect_ok("STOP").await?;
        self.streaming = false;
        Ok(())
    }

    async fn read(&mut self, batch: &mut Batch, timeout: Duration) -> DeviceResult<()> {
        let deadline = Instant::now() + timeout;
        loop {
            {
                let mut st = self.shared.lock();
                if !st.held.bytes.is_empty() {
                    if batch.bytes.is_empty() && batch.frames.is_empty() {
                        // Hand the buffers over instead of copying them.
                        std::mem::swap(&mut batch.bytes, &mut st.held.bytes);
                        std::mem::swap(&mut batch.frames, &mut st.held.frames);
                    } else {
                        batch.bytes.append(&mut st.held.bytes);
                        batch.frames.append(&mut st.held.frames);
                    }
                    return Ok(());
                }
                if let Some(reason) = &st.lost {
                    return Err(self.link_lost(reason.clone()));
                }
            }
            if tokio::time::timeout_at(deadline, self.shared.data_ready.notified())
                .await
                .is_err()
            {
                return Ok(());
            }
        }
    }

    fn counters(&self) -> LinkCounters {
        self.shared.lock().counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_parsing_checks_the_serial() {
        let id = parse_identity("board=IMUARRAY-16 serial=IMU16-7 fw=1.2.0 chips=16 chip=ICM20602")
            .unwrap();
        assert_eq!(id.serial, "IMU16-7");
        assert_eq!(id.chips, 16);
        assert_eq!(id.part, "ICM20602");
        let e = parse_identity("board=X serial=IMU/7 fw=1 chips=16 chip=ICM20602").unwrap_err();
        assert!(e.contains("'IMU/7'"), "{e}");
        let long = "A".repeat(33);
        assert!(parse_identity(&format!("board=X serial={long} fw=1 chips=16 chip=P")).is_err());
        assert!(parse_identity("board=X serial= fw=1 chips=16 chip=P").is_err());
        assert!(parse_identity("board=X serial=S fw=1 chips=17 chip=P").is_err());
        assert!(valid_serial(&"a.b_c-9".repeat(4)));
    }

    #[test]
    fn config_and_geometry_parsing() {
        let c = parse_config(
            "rate=200 gyro_fs=2000 accel_fs=8 gyro_lsb=16.4 accel_lsb=4096 temp_lsb=326.8 temp_off=25",
        )
        .unwrap();
        assert_eq!(c, ArrayConfig::DEFAULT);
        assert!(parse_config("rate=200.5 gyro_fs=2000").is_err());
        let g = parse_geometry(3, "3 pos_mm=18.000,-18.000,1.600 axes=+Y-X+Z").unwrap();
        assert!((g.pos_m - Vector3::new(0.018, -0.018, 0.0016)).norm() < 1e-12);
        assert_eq!(g.axes.to_string(), "+Y-X+Z");
        assert!(parse_geometry(2, "3 pos_mm=1,2,3 axes=+X+Y+Z").is_err());
        let e = parse_geometry(3, "3 pos_mm=1,2,3 axes=+Y+X+Z").unwrap_err();
        assert!(e.contains("proper rotation"), "{e}");
        assert!(parse_geometry(3, "3 pos_mm=1,2 axes=+X+Y+Z").is_err());
    }

    #[test]
    fn err_replies() {
        assert_eq!(
            parse_err("ERR 4 OUT_OF_RANGE"),
            Some((4, "OUT_OF_RANGE".into(), String::new()))
        );
        assert_eq!(
            parse_err("ERR 2 SYNTAX expected a number"),
            Some((2, "SYNTAX".into(), "expected a number".into()))
        );
        assert_eq!(parse_err("ERR x Y"), None);
        assert_eq!(parse_err("OK"), None);
    }
}
