//! One task per board: reads the array link continuously, appends the raw
//! bytes to the capture file as they arrive (flushed at every step boundary),
//! keeps the decoded frames for the solvers and the chips' health for the UI.

use anyhow::{Context, Result};
use procedures::device::{ArraySource, Batch, DeviceError, LinkCounters, MAX_CHIPS, SampleFrame};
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
    /// Frames of the current session, in arrival order.
    pub frames: Vec<SampleFrame>,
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
}
