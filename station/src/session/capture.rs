//! One task per board: reads the array link continuously, appends the raw
//! bytes to the capture file as they arrive (flushed at every step boundary),
//! keeps the decoded frames the step checks need (one step's, and the board
//! clock's anchors: [`CaptureState::retire`]; during a step with nothing to
//! check, such as a soak, only its last seconds: [`CaptureState::rolling`])
//! and the chips' health for the UI.
//! Reads the capture files back step by step for the solve and the reports
//! ([`BoardCaptures`]), never a whole file into memory.
//!
//! Must not: judge the data (the
//! step checks in [`crate::session::quality`] do) or talk to the table.

use crate::session::rundir::{Manifest, RunDir};
use anyhow::{Context, Result};
use drivers::array::codec::{Decoded, FrameDecoder};
use procedures::dataset::{DatasetInput, SessionFrames};
use procedures::device::{ArraySource, Batch, DeviceError, LinkCounters, MAX_CHIPS, SampleFrame};
use procedures::timeline::{StepRecord, clock_segments, step_segment};
use sha2::{Digest, Sha256};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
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
    /// While set, the step running has no frames to check (a chamber
    /// step's ramp and soak: the table parked, no marks): frames are
    /// retired as they arrive ([`CaptureState::retire`] with this `keep`,
    /// once twice as many have come), so what is held stays a few seconds
    /// of frames however long the soak. The engine sets it as such a step
    /// starts and clears it when the step is done.
    pub rolling: Option<usize>,
}

impl CaptureState {
    pub fn last_sync_count(&self) -> Option<u32> {
        self.frames.last().map(|f| f.sync_count)
    }

    /// The memory the held frames take, bytes (their buffer's capacity).
    pub fn held_bytes(&self) -> usize {
        self.frames.capacity() * std::mem::size_of::<SampleFrame>()
    }

    /// Take newly arrived frames (retiring as they go while
    /// [`CaptureState::rolling`] is set).
    fn take(&mut self, frames: &[SampleFrame]) {
        self.frames.extend_from_slice(frames);
        self.frames_received += frames.len() as u64;
        if let Some(keep) = self.rolling
            && self.frames.len() - self.anchors > 2 * keep.max(1)
        {
            self.retire(keep);
        }
    }

    /// Drop the frames no later step check needs: all but the board
    /// clock's anchors and the last `keep` frames. Called when a step's
    /// checks are done (the next step's windows start after its marks, so
    /// after every frame held now), and as frames arrive during a step
    /// with nothing to check ([`CaptureState::rolling`]). The clock
    /// segments and the pulses the checks fit
    /// ([`procedures::timeline::clock_segments`]) are the same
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
    s.take(&batch.frames);
}

/// How far beyond a step's first and last marks its frames are read, board
/// us: every window lies between the marks, and the cut looks one frame
/// past each end for lost frames.
const STEP_READ_MARGIN_US: f64 = 1.0e6;

/// Bytes per read of a capture file.
const READ_CHUNK: usize = 1 << 16;

/// One session's capture of one board, indexed by the first read: the
/// board clock's anchors, from which the session's clock segments are fitted
/// exactly as from every frame (see [`Anchors`]).
struct SessionIndex {
    session: u32,
    path: PathBuf,
    sync_count_before: u32,
    anchors: Vec<SampleFrame>,
    /// Each anchor's place among the file's sample frames.
    ordinals: Vec<u64>,
}

/// The frames of a session that number the board clock's pulses and mark
/// where it breaks: the first frame, every frame whose `sync_count`
/// changed, every frame with status bit 3 and every frame whose clock
/// stepped back together with the frame before it, and the last frame.
/// [`procedures::timeline::clock_segments`] finds the same pulses and the
/// same breaks in these as in every frame of the session, and in these with
/// any stretch of consecutive frames put back in place.
#[derive(Default)]
struct Anchors {
    frames: Vec<SampleFrame>,
    ordinals: Vec<u64>,
    prev: Option<(u64, SampleFrame)>,
    /// Whether `prev` is the last anchor kept.
    prev_kept: bool,
}

impl Anchors {
    fn push(&mut self, ord: u64, f: &SampleFrame) {
        use procedures::device::frame_status::CLOCK_RESYNC;
        let anchor = match &self.prev {
            None => true,
            Some((po, p)) => {
                if f.t_us < p.t_us && !self.prev_kept {
                    self.frames.push(*p);
                    self.ordinals.push(*po);
                }
                f.t_us < p.t_us || f.sync_count != p.sync_count || f.status & CLOCK_RESYNC != 0
            }
        };
        if anchor {
            self.frames.push(*f);
            self.ordinals.push(ord);
        }
        self.prev = Some((ord, *f));
        self.prev_kept = anchor;
    }

    fn finish(mut self) -> (Vec<SampleFrame>, Vec<u64>) {
        if let Some((po, p)) = self.prev
            && !self.prev_kept
        {
            self.frames.push(p);
            self.ordinals.push(po);
        }
        (self.frames, self.ordinals)
    }
}

/// One board's captures, read twice and never whole: the first read
/// ([`BoardCaptures::index`]) hashes the files, counts the link and keeps
/// the board clock's anchors; the second ([`BoardCaptures::for_each_step`])
/// hands each step the frames it spans. Memory holds one step's frames and
/// a few frames per MARK, however long the run.
pub struct BoardCaptures {
    sessions: Vec<SessionIndex>,
    pub counters: LinkCounters,
    /// SHA-256 of the capture files, session after session, lower-case hex.
    pub sha256: String,
    /// The names of the files that exist.
    pub files: Vec<String>,
}

/// A capture file read in fixed-size chunks, its sample frames decoded
/// (exactly what the live decoder saw) and numbered in file order. A missing
/// file is an empty capture.
struct CaptureReader {
    file: Option<File>,
    path: PathBuf,
    dec: FrameDecoder,
    buf: Vec<u8>,
    ord: u64,
}

impl CaptureReader {
    fn open(path: &Path) -> Result<Self> {
        let file = match File::open(path) {
            Ok(f) => Some(f),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => {
                return Err(e).with_context(|| format!("cannot read capture '{}'", path.display()));
            }
        };
        let mut dec = FrameDecoder::new();
        dec.expect_restart();
        Ok(CaptureReader {
            file,
            path: path.to_path_buf(),
            dec,
            buf: vec![0u8; READ_CHUNK],
            ord: 0,
        })
    }

    /// Read the next chunk: its bytes to `hasher`, each of its sample frames
    /// to `frame(ordinal, frame)`. `false` at the end of the file.
    fn read(
        &mut self,
        hasher: Option<&mut Sha256>,
        frame: &mut dyn FnMut(u64, &SampleFrame),
    ) -> Result<bool> {
        use std::io::Read;
        let Some(file) = self.file.as_mut() else {
            return Ok(false);
        };
        let got = loop {
            match file.read(&mut self.buf) {
                Ok(k) => break k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    return Err(e)
                        .with_context(|| format!("cannot read capture '{}'", self.path.display()));
                }
            }
        };
        if got == 0 {
            return Ok(false);
        }
        if let Some(h) = hasher {
            h.update(&self.buf[..got]);
        }
        let ord = &mut self.ord;
        self.dec.push(&self.buf[..got], &mut |d| {
            if let Decoded::Sample(f) = d {
                frame(*ord, f);
                *ord += 1;
            }
        });
        Ok(true)
    }

    /// The sample frames read so far.
    fn frames(&self) -> u64 {
        self.ord
    }
}

/// What takes each step's frames: `(position, step, sessions)`.
pub type StepSink<'f> = dyn FnMut(usize, &StepRecord, &[SessionFrames]) -> Result<()> + 'f;

/// Where one step's frames lie in its session's file: frame ordinals.
struct StepSpan {
    /// Position of the step in the caller's list.
    pos: usize,
    session: usize,
    frames: std::ops::Range<u64>,
}

impl BoardCaptures {
    /// The first read of every session's capture of board `b` of the run.
    pub fn of_board(run_dir: &RunDir, manifest: &Manifest, b: usize) -> Result<Self> {
        let serial = &manifest.boards[b].serial;
        Self::index(manifest.sessions.iter().map(|s| {
            (
                s.session,
                run_dir.capture_path(serial, s.session),
                s.sync_count_before.get(b).copied().unwrap_or(0),
            )
        }))
    }

    /// The first read of every session's capture of one board:
    /// `(session, path, sync_count_before)` in session order.
    fn index(sessions: impl IntoIterator<Item = (u32, PathBuf, u32)>) -> Result<Self> {
        let mut hasher = Sha256::new();
        let mut counters = LinkCounters::default();
        let mut files = Vec::new();
        let mut out = Vec::new();
        for (session, path, sync_count_before) in sessions {
            let mut anchors = Anchors::default();
            let mut reader = CaptureReader::open(&path)?;
            while reader.read(Some(&mut hasher), &mut |ord, f| anchors.push(ord, f))? {}
            add_counters(&mut counters, &reader.dec.counters());
            if path.exists() {
                files.push(
                    path.file_name()
                        .unwrap_or_default()
                        .to_string_lossy()
                        .into_owned(),
                );
            }
            let (anchors, ordinals) = anchors.finish();
            out.push(SessionIndex {
                session,
                path,
                sync_count_before,
                anchors,
                ordinals,
            });
        }
        Ok(BoardCaptures {
            sessions: out,
            counters,
            sha256: hasher
                .finalize()
                .iter()
                .map(|x| format!("{x:02x}"))
                .collect(),
            files,
        })
    }

    /// Every session with frames, holding its anchors only: enough for the
    /// clock maps, and for the errors a build without steps gives.
    pub fn anchor_sessions(&self) -> Vec<SessionFrames<'_>> {
        self.sessions
            .iter()
            .filter(|s| !s.anchors.is_empty())
            .map(|s| SessionFrames {
                session: s.session,
                frames: &s.anchors,
                sync_count_before: s.sync_count_before,
            })
            .collect()
    }

    /// The frames a step spans: 1 s beyond its first and last marks on the
    /// clock segment the anchors fit for it (`all` holds every record of the
    /// run, whose marks number the pulses). `None` when the session has no
    /// frames; the anchors alone when the step cannot be placed (the build
    /// then says why).
    fn span(&self, pos: usize, step: &StepRecord, all: &[StepRecord]) -> Option<StepSpan> {
        let si = self
            .sessions
            .iter()
            .position(|s| s.session == step.session && !s.anchors.is_empty())?;
        let s = &self.sessions[si];
        let nothing = StepSpan {
            pos,
            session: si,
            frames: 0..0,
        };
        let mut marks: Vec<_> = all
            .iter()
            .filter(|r| r.session == step.session)
            .flat_map(|r| r.marks.iter().map(|(_, m)| *m))
            .collect();
        marks.sort_by_key(|m| m.no);
        marks.dedup();
        let segments = clock_segments(&marks, &s.anchors, s.sync_count_before);
        let Some(seg) = step_segment(&segments, step) else {
            return Some(nothing);
        };
        let t = step
            .marks
            .iter()
            .map(|(_, m)| seg.map.board_us(m.t_ms as f64));
        let (Some(lo_us), Some(hi_us)) = (t.clone().reduce(f64::min), t.reduce(f64::max)) else {
            return Some(nothing);
        };
        let (lo_us, hi_us) = (lo_us - STEP_READ_MARGIN_US, hi_us + STEP_READ_MARGIN_US);
        // The anchors of the segment are in time order: the last one before
        // the span and the first one after it bound its frames.
        let a = &s.anchors[seg.range.clone()];
        let ords = &s.ordinals[seg.range.clone()];
        let before = a.partition_point(|f| (f.t_us as f64) < lo_us);
        let after = a.partition_point(|f| (f.t_us as f64) <= hi_us);
        let first = ords[before.saturating_sub(1)];
        let last = ords.get(after).map_or(u64::MAX, |o| o + 1);
        Some(StepSpan {
            pos,
            session: si,
            frames: first..last,
        })
    }

    /// The second read: `f(pos, step, sessions)` for every step of `steps`
    /// (at its position `pos`), in the order the files hold them, with
    /// `sessions` holding the step's session only, its anchors and every
    /// frame the step spans in place (empty when the board has no frames of
    /// that session). `all` holds every record of the run.
    pub fn for_each_step(
        &self,
        steps: &[&StepRecord],
        all: &[StepRecord],
        f: &mut StepSink<'_>,
    ) -> Result<()> {
        let mut spans = Vec::new();
        for (pos, step) in steps.iter().enumerate() {
            match self.span(pos, step, all) {
                Some(span) => spans.push(span),
                None => f(pos, step, &[])?,
            }
        }
        spans.sort_by_key(|s| (s.session, s.frames.start));
        for (si, s) in self.sessions.iter().enumerate() {
            let mine: Vec<&StepSpan> = spans.iter().filter(|x| x.session == si).collect();
            if !mine.is_empty() {
                self.replay_session(s, &mine, steps, f)?;
            }
        }
        Ok(())
    }

    /// Stream one session's file, handing each of `spans` (sorted by their
    /// first frame) its frames as soon as the stream has passed them.
    fn replay_session(
        &self,
        s: &SessionIndex,
        spans: &[&StepSpan],
        steps: &[&StepRecord],
        f: &mut StepSink<'_>,
    ) -> Result<()> {
        let mut reader = CaptureReader::open(&s.path)?;
        // Consecutive frames from ordinal `base` on, from the first frame
        // the next span needs.
        let mut base = 0u64;
        let mut held: Vec<SampleFrame> = Vec::new();
        let mut next = 0usize;
        let mut more = true;
        while next < spans.len() {
            if more {
                let from = spans[next].frames.start;
                more = reader.read(None, &mut |ord, fr| {
                    if ord >= from {
                        if held.is_empty() {
                            base = ord;
                        }
                        held.push(*fr);
                    }
                })?;
            }
            // Every span the stream has passed (all of them at its end).
            while let Some(span) = spans.get(next)
                && (!more || span.frames.end <= reader.frames())
            {
                let lo = (span.frames.start.saturating_sub(base) as usize).min(held.len());
                let hi = (span.frames.end.saturating_sub(base) as usize).clamp(lo, held.len());
                let merged = with_span(s, span.frames.clone(), &held[lo..hi]);
                let sessions = [SessionFrames {
                    session: s.session,
                    frames: &merged,
                    sync_count_before: s.sync_count_before,
                }];
                f(span.pos, steps[span.pos], &sessions)?;
                next += 1;
                if let Some(n) = spans.get(next) {
                    let done = (n.frames.start.saturating_sub(base) as usize).min(held.len());
                    held.drain(..done);
                    base += done as u64;
                }
            }
        }
        Ok(())
    }
}

/// Every sample frame of board `b`'s captures, session after session in
/// file order, as `f(session, frame)`, nothing kept: the motion check
/// integrates the gyros through the moves, which no step's span holds.
pub fn for_each_frame(
    run_dir: &RunDir,
    manifest: &Manifest,
    b: usize,
    f: &mut dyn FnMut(u32, &SampleFrame),
) -> Result<()> {
    let serial = &manifest.boards[b].serial;
    for s in &manifest.sessions {
        let mut reader = CaptureReader::open(&run_dir.capture_path(serial, s.session))?;
        while reader.read(None, &mut |_, fr| f(s.session, fr))? {}
    }
    Ok(())
}

/// The session's anchors with the frames of `span` (ordinals) put in place.
fn with_span(
    s: &SessionIndex,
    span: std::ops::Range<u64>,
    frames: &[SampleFrame],
) -> Vec<SampleFrame> {
    let a = s.ordinals.partition_point(|o| *o < span.start);
    let b = s.ordinals.partition_point(|o| *o < span.end);
    let mut out = Vec::with_capacity(a + frames.len() + s.anchors.len() - b);
    out.extend_from_slice(&s.anchors[..a]);
    out.extend_from_slice(frames);
    out.extend_from_slice(&s.anchors[b..]);
    out
}

/// What the dataset's build needs of one board of a run besides its steps
/// and frames.
pub struct BoardInput {
    pub serial: String,
    pub geometry: procedures::board::BoardGeometry,
    config: procedures::device::ArrayConfig,
    table: procedures::kinematics::TableGeometry,
    site: procedures::earth::Site,
    counters: LinkCounters,
}

impl BoardInput {
    /// Board `b` of the run, with its captures' link counters.
    pub fn of(manifest: &Manifest, b: usize, counters: LinkCounters) -> Result<Self> {
        let entry = &manifest.boards[b];
        Ok(BoardInput {
            serial: entry.serial.clone(),
            geometry: entry.geometry()?,
            config: entry.config.to_config(),
            table: manifest.config.turntable.geometry(),
            site: manifest.config.site,
            counters,
        })
    }

    /// The build's input for `steps` over `sessions`; the marks of
    /// `rejected` number the pulses too.
    pub fn input<'a>(
        &'a self,
        steps: &'a [StepRecord],
        rejected: &'a [StepRecord],
        sessions: &'a [SessionFrames<'a>],
    ) -> DatasetInput<'a> {
        DatasetInput {
            serial: self.serial.clone(),
            steps,
            rejected,
            sessions,
            geometry: &self.geometry,
            config: self.config,
            table: &self.table,
            site: self.site,
            counters: self.counters,
        }
    }
}

/// Every record of `all` but `r`'s attempt: their marks number the pulses
/// when `r` alone is cut.
pub fn others(all: &[StepRecord], r: &StepRecord) -> Vec<StepRecord> {
    all.iter()
        .filter(|o| (o.index, o.session, o.attempt) != (r.index, r.session, r.attempt))
        .cloned()
        .collect()
}

/// Add `b`'s counts to `a`'s.
pub fn add_counters(a: &mut LinkCounters, b: &LinkCounters) {
    a.frames += b.frames;
    a.sample_frames += b.sample_frames;
    a.reply_frames += b.reply_frames;
    a.crc_failures += b.crc_failures;
    a.resyncs += b.resyncs;
    a.lost_frames += b.lost_frames;
    a.overflow_flags += b.overflow_flags;
    a.link_drop_flags += b.link_drop_flags;
    a.bytes += b.bytes;
}

#[cfg(test)]
mod tests {
    use super::*;
    use procedures::device::{Mark, frame_status::CLOCK_RESYNC};

    /// 3000 frames at 200 Hz, a SYNC pulse every 200 frames (the table's
    /// marks 1..), and at frame 1700 a board that resynchronised: status bit
    /// 3 and a clock that steps back.
    fn session() -> (Vec<SampleFrame>, Vec<Mark>) {
        let mut frames = Vec::new();
        let mut marks = Vec::new();
        let mut count = 0;
        for i in 0..3000u64 {
            let t_us = if i < 1700 {
                1000 + i * 5000
            } else {
                7 + (i - 1700) * 5000
            };
            if i % 200 == 100 {
                count += 1;
                marks.push(Mark {
                    no: count,
                    t_ms: i * 5,
                });
            }
            frames.push(SampleFrame {
                seq: i as u32,
                t_us,
                sync_count: count,
                sync_age_us: 0,
                status: if i == 1700 { CLOCK_RESYNC } else { 0 },
                chip_ok: 0,
                n_chips: 0,
                chips: [Default::default(); MAX_CHIPS],
            });
        }
        (frames, marks)
    }

    fn maps(frames: &[SampleFrame], marks: &[Mark]) -> Vec<(SyncMapKey, Vec<u32>)> {
        clock_segments(marks, frames, 0)
            .into_iter()
            .map(|s| {
                let m = s.map;
                (
                    (m.offset_us.to_bits(), m.scale.to_bits(), m.pairs),
                    s.mark_nos,
                )
            })
            .collect()
    }
    type SyncMapKey = (u64, u64, usize);

    #[test]
    fn while_rolling_frames_are_retired_as_they_arrive_and_the_clock_fits_the_same() {
        let (frames, marks) = session();
        let keep = 100;
        let mut st = CaptureState {
            rolling: Some(keep),
            ..CaptureState::default()
        };
        let mut peak = 0;
        for batch in frames.chunks(20) {
            st.take(batch);
            peak = peak.max(st.frames.len());
        }
        assert_eq!(st.frames_received, 3000);
        // The anchors (under 40: see below), then at most twice `keep`
        // and a batch.
        assert!(peak <= 40 + 2 * keep + 20, "{peak} frames held");
        assert_eq!(maps(&st.frames, &marks), maps(&frames, &marks));
        // The last `keep` frames at least are all there, in order.
        let n = st.frames.len();
        assert_eq!(&st.frames[n - keep..], &frames[3000 - keep..]);
    }

    #[test]
    fn the_anchors_fit_the_clock_as_every_frame_does_with_any_span_in_place() {
        let (frames, marks) = session();
        let mut anchors = Anchors::default();
        for (i, f) in frames.iter().enumerate() {
            anchors.push(i as u64, f);
        }
        let (anchors, ordinals) = anchors.finish();
        assert!(anchors.len() < 40, "{} anchors", anchors.len());
        let all = maps(&frames, &marks);
        assert_eq!(all.len(), 2, "two clock segments");
        assert_eq!(maps(&anchors, &marks), all);
        let s = SessionIndex {
            session: 1,
            path: PathBuf::new(),
            sync_count_before: 0,
            anchors,
            ordinals,
        };
        for span in [
            0..3000u64,
            0..1,
            250..720,
            1650..1750,
            1699..1701,
            2999..3000,
        ] {
            let chunk = &frames[span.start as usize..span.end as usize];
            let merged = with_span(&s, span.clone(), chunk);
            assert_eq!(maps(&merged, &marks), all, "span {span:?}");
            // The span's frames are all there, in order, once.
            let at = merged.iter().position(|f| f == &chunk[0]).unwrap();
            assert_eq!(&merged[at..at + chunk.len()], chunk, "span {span:?}");
            assert!(merged.windows(2).all(|w| w[0].seq < w[1].seq));
        }
    }
}
