//! One task per board: reads the array link continuously, appends the raw
//! bytes to the capture file as they arrive (flushed at every step boundary),
//! keeps the decoded frames the step checks need (one step's, and the board
//! clock's anchors: [`CaptureState::retire`]) and the chips' health for the UI.
//!
//! Must not: judge the data (the
//! step checks in [`crate::session::quality`] do) or talk to the table.

use anyhow::{Context, Result};
use drivers::array::codec::{Decoded, FrameDecoder};
use procedures::device::{ArraySource, Batch, DeviceError, LinkCounters, MAX_CHIPS, SampleFrame};
use sha2::{Digest, Sha256};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// Health of one chip over the capture so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ChipStats {
    pub valid: u64,
    pub invalid: u64,
    pub saturated: u64,
    pub last_temp_raw: i16,
}

/// What the capture task shares with the engine.
#[derive(Debug, Default)]
pub struct CaptureState {
    /// The frames of the current session the step checks still need, in
    /// arrival order: the board clock's anchors (the first frame, every
    /// frame whose `sync_count` changed, every clock break and the frame
    /// before it) and every frame since the last [`CaptureState::retire`].
    /// The capture file keeps them all; the solve reads it.
    pub frames: Vec<SampleFrame>,
    /// Frames received in the session.
    pub frames_received: u64,
    /// `frames[..anchors]` are anchors.
    anchors: usize,
    /// The last frame a retire looked at (the true predecessor of the
    /// first frame after the anchors).
    prev: Option<SampleFrame>,
    pub counters: LinkCounters,
    pub chips: [ChipStats; MAX_CHIPS],
    /// Set when the link died; the run must stop.
    pub error: Option<DeviceError>,
    pub bytes_written: u64,
}

impl CaptureState {
    pub fn last_sync_count(&self) -> Option<u32> {
        self.frames.last().map(|f| f.sync_count)
    }

    /// Drop the frames no later step check needs: all but the board
    /// clock's anchors and the last `keep` frames. Called when a step's
    /// checks are done (the next step's windows start after its marks, so
    /// after every frame held now). The clock segments and the pulses the
    /// checks fit ([`procedures::timeline::clock_segments`]) are the same
    /// over what is kept as over every frame: memory stays at one step's
    /// frames plus a few per MARK, however long the session.
    pub fn retire(&mut self, keep: usize) {
        use procedures::device::frame_status::CLOCK_RESYNC;
        let end = self.frames.len().saturating_sub(keep.max(1));
        if end <= self.anchors {
            return;
        }
        let mut kept: Vec<SampleFrame> = Vec::new();
        let mut prev = self.prev;
        for f in &self.frames[self.anchors..end] {
            let (anchor, back) = match &prev {
                None => (true, false),
                Some(p) => {
                    let back = f.t_us < p.t_us;
                    (
                        back || f.sync_count != p.sync_count || f.status & CLOCK_RESYNC != 0,
                        back,
                    )
                }
            };
            if back && let Some(p) = prev {
                // The frame before a clock that stepped back shows the step.
                let have = kept.last().or(self.frames[..self.anchors].last());
                if have.is_none_or(|k| (k.seq, k.t_us) != (p.seq, p.t_us)) {
                    kept.push(p);
                }
            }
            if anchor {
                kept.push(*f);
            }
            prev = Some(*f);
        }
        // The last frame looked at, so the next frame's predecessor is there.
        if let Some(p) = prev
            && kept
                .last()
                .is_none_or(|k| (k.seq, k.t_us) != (p.seq, p.t_us))
        {
            kept.push(p);
        }
        self.prev = prev;
        let tail = self.frames.split_off(end);
        self.frames.truncate(self.anchors);
        self.frames.extend(kept);
        self.anchors = self.frames.len();
        self.frames.extend(tail);
        self.frames.shrink_to(self.frames.len() * 2);
    }
}

enum Ctl {
    Flush(oneshot::Sender<Result<()>>),
    Stop(oneshot::Sender<()>),
}

/// A running capture.
pub struct Capture {
    pub state: Arc<Mutex<CaptureState>>,
    ctl: mpsc::Sender<Ctl>,
    task: JoinHandle<Box<dyn ArraySource>>,
    pub port: String,
}

impl Capture {
    /// Start capturing from an already started board into `path` (appended).
    /// `failed` is cancelled if the link dies.
    pub fn start(
        mut source: Box<dyn ArraySource>,
        path: &Path,
        failed: CancellationToken,
    ) -> Result<Capture> {
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open the capture file '{}'", path.display()))?;
        let mut out = BufWriter::with_capacity(1 << 16, file);
        let state = Arc::new(Mutex::new(CaptureState::default()));
        let (ctl_tx, mut ctl_rx) = mpsc::channel::<Ctl>(4);
        let shared = state.clone();
        let port = source.port().to_string();
        let task = tokio::spawn(async move {
            let mut batch = Batch::default();
            loop {
                batch.clear();
                tokio::select! {
                    biased;
                    ctl = ctl_rx.recv() => match ctl {
                        Some(Ctl::Flush(ack)) => {
                            let r = flush(&mut out);
                            let _ = ack.send(r);
                        }
                        Some(Ctl::Stop(ack)) => {
                            let _ = source.stop().await;
                            // Drain what arrived before the STOP's reply.
                            batch.clear();
                            let _ = source.read(&mut batch, Duration::from_millis(50)).await;
                            absorb(&shared, &mut out, &batch, source.counters());
                            let _ = flush(&mut out);
                            let _ = ack.send(());
                            return source;
                        }
                        None => {
                            let _ = flush(&mut out);
                            return source;
                        }
                    },
                    r = source.read(&mut batch, Duration::from_millis(100)) => {
                        absorb(&shared, &mut out, &batch, source.counters());
                        if let Err(e) = r {
                            let _ = flush(&mut out);
                            shared.lock().expect("capture state").error = Some(e);
                            failed.cancel();
                            // Keep answering control requests until stopped.
                            while let Some(c) = ctl_rx.recv().await {
                                match c {
                                    Ctl::Flush(ack) => { let _ = ack.send(flush(&mut out)); }
                                    Ctl::Stop(ack) => { let _ = ack.send(()); break; }
                                }
                            }
                            return source;
                        }
                    }
                }
            }
        });
        Ok(Capture {
            state,
            ctl: ctl_tx,
            task,
            port,
        })
    }

    /// Make everything received so far durable.
    pub async fn flush(&self) -> Result<()> {
        let (tx, rx) = oneshot::channel();
        if self.ctl.send(Ctl::Flush(tx)).await.is_err() {
            return Ok(());
        }
        rx.await.unwrap_or(Ok(()))
    }

    /// Stop streaming, flush, give the board back.
    pub async fn stop(self) -> Box<dyn ArraySource> {
        let (tx, rx) = oneshot::channel();
        if self.ctl.send(Ctl::Stop(tx)).await.is_ok() {
            let _ = rx.await;
        }
        self.task.await.expect("capture task panicked")
    }
}

fn flush(out: &mut BufWriter<File>) -> Result<()> {
    out.flush().context("cannot write the capture file")?;
    out.get_ref()
        .sync_data()
        .context("cannot sync the capture file")?;
    Ok(())
}

fn absorb(
    shared: &Arc<Mutex<CaptureState>>,
    out: &mut BufWriter<File>,
    batch: &Batch,
    counters: LinkCounters,
) {
    // Raw bytes first: they are the record of truth.
    let write_err = if batch.bytes.is_empty() {
        None
    } else {
        out.write_all(&batch.bytes).err()
    };
    let mut s = shared.lock().expect("capture state");
    s.counters = counters;
    s.bytes_written += batch.bytes.len() as u64;
    if let Some(e) = write_err {
        s.error = Some(DeviceError::Io {
            port: "capture file".into(),
            detail: format!("cannot write the capture file: {e}"),
        });
    }
    for f in &batch.frames {
        for i in 0..f.n_chips as usize {
            let c = &mut s.chips[i];
            if f.chip_valid(i) {
                c.valid += 1;
                if f.chips[i].saturated() {
                    c.saturated += 1;
                }
                c.last_temp_raw = f.chips[i].temp;
            } else {
                c.invalid += 1;
            }
        }
    }
    s.frames.extend_from_slice(&batch.frames);
    s.frames_received += batch.frames.len() as u64;
}

/// Decode a capture file back into frames (exactly what the live decoder saw).
pub fn decode_capture(path: &Path) -> Result<(Vec<SampleFrame>, LinkCounters)> {
    decode_capture_hashed(path, None)
}

/// [`decode_capture`] streamed from the file in fixed-size reads, feeding
/// the same bytes to `hasher` on the way (the file is read once, and never
/// whole into memory). A missing file is an empty capture.
pub fn decode_capture_hashed(
    path: &Path,
    mut hasher: Option<&mut Sha256>,
) -> Result<(Vec<SampleFrame>, LinkCounters)> {
    use std::io::Read;
    let mut file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Ok((Vec::new(), LinkCounters::default()));
        }
        Err(e) => {
            return Err(e).with_context(|| format!("cannot read capture '{}'", path.display()));
        }
    };
    // A frame is 256 bytes: size the frames once from the file's length.
    let len = file.metadata().map(|m| m.len()).unwrap_or(0);
    let mut frames = Vec::with_capacity((len / 256) as usize + 1);
    let mut dec = FrameDecoder::new();
    dec.expect_restart();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let got = match file.read(&mut buf) {
            Ok(0) => break,
            Ok(k) => k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => {
                return Err(e).with_context(|| format!("cannot read capture '{}'", path.display()));
            }
        };
        if let Some(h) = hasher.as_deref_mut() {
            h.update(&buf[..got]);
        }
        dec.push(&buf[..got], &mut |d| {
            if let Decoded::Sample(f) = d {
                frames.push(*f);
            }
        });
    }
    Ok((frames, dec.counters()))
}
