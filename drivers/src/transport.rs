//! Serial transport: opening a port with errors that say what to do, and
//! bridging the blocking port to an async byte stream so that the clients
//! work unchanged over a real port, a pseudo-terminal or an in-process pipe.
//!
//! [`open_serial`] opens a port exclusively (TIOCEXCL and an exclusive
//! lock), raises DTR and returns a [`SerialLink`]: `AsyncRead + AsyncWrite`.
//! Behind it a reader thread and a writer thread pump bytes between the port
//! and a `tokio::io::DuplexStream`. The reader polls with a short timeout, so
//! it never spins; end of file, EIO or a hang-up end the link, and the
//! reason is kept so that the client's `LinkLost` error can say it.
//! [`pty_pair`] gives a pseudo-terminal whose master side is bridged the same
//! way, for simulators (tests, `station sim`).

use procedures::device::DeviceError;
use serialport::{SerialPort, TTYPort};
use std::future::Future;
use std::io::{self, Read, Write};
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Wake, Waker};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, DuplexStream, ReadBuf};

/// How long a blocking read waits before checking whether the link is
/// still wanted (bounds the time to notice a dropped `SerialLink`).
const POLL: Duration = Duration::from_millis(50);
/// Bytes buffered between the threads and the async side.
const PIPE_BYTES: usize = 16 * 1024;

/// An open serial port (or pseudo-terminal master) as an async byte stream.
pub struct SerialLink {
    name: String,
    io: DuplexStream,
    lost: Arc<Mutex<Option<String>>>,
    /// Tells the pump threads to stop when the link is dropped.
    closed: Arc<AtomicBool>,
    /// Keeps a pseudo-terminal's slave side open until the link is dropped,
    /// so that the master does not see a hang-up before the host opens it.
    _keep: Option<TTYPort>,
}

impl std::fmt::Debug for SerialLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialLink")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl SerialLink {
    /// The port path (or `pty-master:<slave path>`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Why the link died, once it has (e.g. `read failed: Broken pipe`).
    pub fn lost_reason(&self) -> Option<String> {
        self.lost.lock().ok().and_then(|l| l.clone())
    }

    fn lost_error(&self) -> io::Error {
        let why = self
            .lost_reason()
            .unwrap_or_else(|| "serial link closed".to_string());
        io::Error::new(io::ErrorKind::BrokenPipe, format!("{}: {why}", self.name))
    }
}

impl Drop for SerialLink {
    fn drop(&mut self) {
        self.closed.store(true, Ordering::SeqCst);
    }
}

impl AsyncRead for SerialLink {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        match Pin::new(&mut self.io).poll_read(cx, buf) {
            // End of the pipe: the reader thread saw the port die. Say why,
            // rather than a bare end of file.
            Poll::Ready(Ok(())) if buf.filled().len() == before && buf.remaining() > 0 => {
                if self.lost_reason().is_some() {
                    Poll::Ready(Err(self.lost_error()))
                } else {
                    Poll::Ready(Ok(()))
                }
            }
            other => other,
        }
    }
}

impl AsyncWrite for SerialLink {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        if self.lost_reason().is_some() {
            return Poll::Ready(Err(self.lost_error()));
        }
        Pin::new(&mut self.io).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

/// Map an open error to what the operator can act on.
fn open_error(path: &str, e: &serialport::Error) -> DeviceError {
    use serialport::ErrorKind as K;
    let port = path.to_string();
    match e.kind {
        // serialport reports EBUSY (TIOCEXCL) and a held exclusive lock as NoDevice.
        K::NoDevice => DeviceError::PortBusy { port },
        K::Io(io::ErrorKind::NotFound) => DeviceError::NotFound { port },
        K::Io(io::ErrorKind::PermissionDenied) => DeviceError::PermissionDenied { port },
        _ => DeviceError::Io {
            port,
            detail: format!("cannot open: {}", e.description),
        },
    }
}
/// Connect to a device's TCP server (`host:port`; `default_port` when the
/// address names none), bounded by `timeout`, with Nagle off. Returns the
/// link's name (`tcp://host:port`) and the stream. A refused connection is
/// [`DeviceError::NotFound`] naming the address and `refused_hint` (what to
/// check at the device); an unreachable one an I/O error naming it.
pub async fn connect_tcp(
    addr: &str,
    default_port: u16,
    timeout: std::time::Duration,
    refused_hint: &str,
) -> Result<(String, tokio::net::TcpStream), DeviceError> {
    let target = if addr
        .rsplit_once(':')
        .is_some_and(|(_, p)| p.parse::<u16>().is_ok())
    {
        addr.to_string()
    } else {
        format!("{addr}:{default_port}")
    };
    let port = format!("tcp://{target}");
    let s = tokio::time::timeout(timeout, tokio::net::TcpStream::connect(target.as_str()))
        .await
        .map_err(|_| DeviceError::Timeout {
            port: port.clone(),
            command: "TCP connect".into(),
            timeout_ms: timeout.as_millis() as u64,
        })?
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::ConnectionRefused => DeviceError::NotFound {
                port: format!("{port} (connection refused: {refused_hint})"),
            },
            _ => DeviceError::Io {
                port: port.clone(),
                detail: format!("cannot connect: {e}"),
            },
        })?;
    let _ = s.set_nodelay(true);
    Ok((port, s))
}

/// Open `path` at `baud` (8N1, no flow control), exclusively, DTR raised.
pub fn open_serial(path: &str, baud: u32) -> Result<SerialLink, DeviceError> {
    match std::fs::metadata(path) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            return Err(DeviceError::NotFound {
                port: path.to_string(),
            });
        }
        Err(e) if e.kind() == io::ErrorKind::PermissionDenied => {
            return Err(DeviceError::PermissionDenied {
                port: path.to_string(),
            });
        }
        _ => {}
    }
    let mut port = serialport::new(path, baud)
        .timeout(POLL)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .dtr_on_open(true)
        .open_native()
        .map_err(|e| open_error(path, &e))?;
    // Exclusive is the default of open_native; insist, so a second opener fails.
    port.set_exclusive(true).map_err(|e| open_error(path, &e))?;
    // Best effort: pseudo-terminals have no modem lines.
    let _ = port.write_data_terminal_ready(true);
    // Whatever sat in the input buffer belongs to an earlier session.
    let _ = port.clear(serialport::ClearBuffer::Input);
    bridge(path.to_string(), port, None).map_err(|e| DeviceError::Io {
        port: path.to_string(),
        detail: e,
    })
}

/// A pseudo-terminal: the master side bridged as an async stream (for a
/// simulator to serve on) and the slave's path (for the station to open with
/// [`open_serial`]). The slave stays open as long as the master link lives, so
/// the host may open, close and reopen it.
pub fn pty_pair() -> Result<(SerialLink, String), DeviceError> {
    let (mut master, slave) = TTYPort::pair().map_err(|e| DeviceError::Io {
        port: "pty".into(),
        detail: format!("cannot create a pseudo-terminal: {}", e.description),
    })?;
    let path = slave.name().ok_or_else(|| DeviceError::Io {
        port: "pty".into(),
        detail: "pseudo-terminal without a slave path".into(),
    })?;
    // pair() takes no lock on the slave (and we must not: even a shared
    // flock would make the host's exclusive open fail as busy).
    let _ = master.set_timeout(POLL);
    let link =
        bridge(format!("pty-master:{path}"), master, Some(slave)).map_err(|e| DeviceError::Io {
            port: path.clone(),
            detail: e,
        })?;
    Ok((link, path))
}

fn bridge(name: String, port: TTYPort, keep: Option<TTYPort>) -> Result<SerialLink, String> {
    let mut writer_port = port
        .try_clone_native()
        .map_err(|e| format!("cannot clone the port handle: {}", e.description))?;
    let mut reader_port = port;
    let (ours, theirs) = tokio::io::duplex(PIPE_BYTES);
    let (mut pipe_rd, mut pipe_wr) = tokio::io::split(theirs);
    let lost: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
    let closed = Arc::new(AtomicBool::new(false));

    let set_lost = {
        let lost = lost.clone();
        move |why: String| {
            if let Ok(mut l) = lost.lock() {
                l.get_or_insert(why);
            }
        }
    };

    // Port -> pipe.
    {
        let closed = closed.clone();
        let set_lost = set_lost.clone();
        std::thread::Builder::new()
            .name(format!("serial-rx {name}"))
            .spawn(move || {
                let mut buf = [0u8; 1024];
                loop {
                    if closed.load(Ordering::SeqCst) {
                        break;
                    }
                    match reader_port.read(&mut buf) {
                        Ok(0) => {
                            set_lost("end of file on the port (device unplugged?)".into());
                            break;
                        }
                        Ok(n) => {
                            if block_on(pipe_wr.write_all(&buf[..n])).is_err() {
                                // The async side is gone.
                                break;
                            }
                        }
                        Err(e) if e.kind() == io::ErrorKind::TimedOut => continue,
                        Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                        Err(e) => {
                            let why = if e.kind() == io::ErrorKind::BrokenPipe {
                                "hang-up on the port (device unplugged or other end closed)"
                                    .to_string()
                            } else {
                                format!("read failed: {e}")
                            };
                            set_lost(why);
                            break;
                        }
                    }
                }
                // Wake the async reader with end of file.
                let _ = block_on(pipe_wr.shutdown());
            })
            .map_err(|e| format!("cannot start the reader thread: {e}"))?;
    }
    // Pipe -> port.
    {
        let closed = closed.clone();
        std::thread::Builder::new()
            .name(format!("serial-tx {name}"))
            .spawn(move || {
                let mut buf = [0u8; 1024];
                loop {
                    match block_on(pipe_rd.read(&mut buf)) {
                        Ok(0) | Err(_) => break,
                        Ok(n) => {
                            if let Err(e) = write_port(&mut writer_port, &buf[..n], &closed) {
                                set_lost(format!("write failed: {e}"));
                                break;
                            }
                        }
                    }
                }
                // The link was dropped (or the port failed): stop the reader too.
                closed.store(true, Ordering::SeqCst);
            })
            .map_err(|e| format!("cannot start the writer thread: {e}"))?;
    }
    Ok(SerialLink {
        name,
        io: ours,
        lost,
        closed,
        _keep: keep,
    })
}

/// Write all of `bytes`, waiting (in poll periods) while the port's output
/// buffer is full rather than calling a slow line dead.
fn write_port(port: &mut TTYPort, mut bytes: &[u8], closed: &AtomicBool) -> io::Result<()> {
    while !bytes.is_empty() {
        match port.write(bytes) {
            Ok(0) => {
                return Err(io::Error::new(
                    io::ErrorKind::WriteZero,
                    "port took no bytes",
                ));
            }
            Ok(n) => bytes = &bytes[n..],
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                        | io::ErrorKind::WouldBlock
                ) =>
            {
                if closed.load(Ordering::SeqCst) {
                    return Ok(());
                }
            }
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// Wakes a parked pump thread.
struct ThreadWaker(std::thread::Thread);

impl Wake for ThreadWaker {
    fn wake(self: Arc<Self>) {
        self.0.unpark();
    }
}

/// Run a future on the current (non-runtime) thread. The duplex pipe needs
/// no runtime, only a waker; this keeps the pump threads free of tokio.
fn block_on<F: Future>(f: F) -> F::Output {
    let mut f = std::pin::pin!(f);
    let waker = Waker::from(Arc::new(ThreadWaker(std::thread::current())));
    let mut cx = Context::from_waker(&waker);
    loop {
        if let Poll::Ready(v) = f.as_mut().poll(&mut cx) {
            return v;
        }
        std::thread::park();
    }
}

/// The first bytes from a port in hex (24 at most), for the messages
/// that say what answered.
pub fn hex_head(head: &[u8]) -> String {
    head.iter()
        .take(24)
        .map(|b| format!("{b:02X}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// An IMU array board's frames (the A5 5A sync) among the first bytes
/// from a port: what every client says when a board answers it.
pub fn board_frames(head: &[u8]) -> Option<String> {
    head.windows(2).any(|w| w == [0xA5, 0x5A]).then(|| {
        format!(
            "it sends binary frames starting A5 5A (first bytes {}), as an IMU array board does: this looks like a board's port",
            hex_head(head)
        )
    })
}

/// What the first bytes from a port say about the device behind it, when
/// it never answered a command as expected: `None` for a silent port, or one
/// whose text lines are what the caller speaks (`text_protocol`: the
/// turntable's client; the array link is binary).
pub fn diagnose_other_device(head: &[u8], text_protocol: bool) -> Option<String> {
    if head.is_empty() {
        return None;
    }
    let shown = hex_head(head);
    if let Some(board) = board_frames(head) {
        return Some(board);
    }
    let text = head
        .iter()
        .all(|b| b.is_ascii_graphic() || matches!(b, b' ' | b'\r' | b'\n' | b'\t'));
    if text && text_protocol {
        return None;
    }
    if text && head.contains(&b'\n') {
        let line = String::from_utf8_lossy(head);
        let line = line
            .lines()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("")
            .trim();
        return Some(format!(
            "it answers in text lines ('{line}'), as the RTC-3 turntable does: this looks like the turntable's port"
        ));
    }
    Some(format!(
        "it sends bytes this protocol does not use (first bytes {shown}): check the baud rate"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_errors_name_the_port() {
        let e = open_serial("/dev/does-not-exist-rtc3", 115_200).unwrap_err();
        assert_eq!(
            e,
            DeviceError::NotFound {
                port: "/dev/does-not-exist-rtc3".into()
            }
        );
        let busy = open_error(
            "/dev/ttyUSB0",
            &serialport::Error::new(serialport::ErrorKind::NoDevice, "busy"),
        );
        assert!(matches!(busy, DeviceError::PortBusy { .. }));
        let perm = open_error(
            "/dev/ttyUSB0",
            &serialport::Error::new(
                serialport::ErrorKind::Io(io::ErrorKind::PermissionDenied),
                "denied",
            ),
        );
        assert!(matches!(perm, DeviceError::PermissionDenied { .. }));
    }
}
