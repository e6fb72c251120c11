//! The files: reading, checking, writing.
//!
//! Owns the one pass over a recording (checked, summed to the board mean)
//! and the hashing of its files beside it. Must not hold a chip's samples:
//! only a block of each is read at a time (read at an offset, into a buffer
//! reused), so memory is the board mean's, whatever the files' length.

use super::detect::BoardMean;
use super::{CHIPS, COLUMNS, GRID_PITCH_M, ImportError, SAMPLE_BYTES};
use crate::board::{AxisMap, BoardGeometry, ChipGeometry};
use crate::device::ArrayConfig;
use crate::synth::SynthRun;
use nalgebra::Vector3;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// One chip's samples.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChipRecording {
    pub path: PathBuf,
    /// s.
    pub t_s: Vec<f64>,
    /// Board axes, deg/s.
    pub gyro_dps: Vec<Vector3<f64>>,
    /// Board axes, m/s^2.
    pub accel_mps2: Vec<Vector3<f64>>,
}

/// A whole recording: chip index = position in `chips`.
#[derive(Debug, Clone, PartialEq)]
pub struct I2navRecording {
    pub dir: PathBuf,
    pub chips: Vec<ChipRecording>,
}

impl I2navRecording {
    pub fn samples(&self) -> usize {
        self.chips.first().map_or(0, |c| c.t_s.len())
    }
    /// Median sample interval, s.
    pub fn period_s(&self) -> f64 {
        let t = &self.chips[0].t_s;
        let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        if d.is_empty() {
            return 0.005;
        }
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    }
}

/// File name of chip `index` (0-based).
pub fn file_name(index: usize) -> String {
    format!("ImuArray_{}_{}_IMU.bin", index / 8 + 1, index % 8 + 1)
}

/// The assumed board: identity axes, a 2 x 8 grid centred on the board
/// (rows along y, columns along x).
pub fn geometry() -> BoardGeometry {
    BoardGeometry {
        chips: (0..CHIPS)
            .map(|i| ChipGeometry {
                index: i,
                pos_m: Vector3::new(
                    ((i % 8) as f64 - 3.5) * GRID_PITCH_M,
                    ((i / 8) as f64 - 0.5) * GRID_PITCH_M,
                    0.0,
                ),
                axes: AxisMap::IDENTITY,
            })
            .collect(),
    }
}

const COLUMN_NAMES: [&str; COLUMNS] = [
    "time", "gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z",
];

fn read_chip(path: &Path) -> Result<ChipRecording, ImportError> {
    let bytes = std::fs::read(path).map_err(|e| ImportError::Io {
        path: path.into(),
        detail: e.to_string(),
    })?;
    if bytes.len() % SAMPLE_BYTES != 0 {
        return Err(ImportError::BadLength {
            path: path.into(),
            bytes: bytes.len() as u64,
        });
    }
    if bytes.is_empty() {
        return Err(ImportError::Empty { path: path.into() });
    }
    let n = bytes.len() / SAMPLE_BYTES;
    let mut c = ChipRecording {
        path: path.into(),
        t_s: Vec::with_capacity(n),
        gyro_dps: Vec::with_capacity(n),
        accel_mps2: Vec::with_capacity(n),
    };
    for (i, s) in bytes.chunks_exact(SAMPLE_BYTES).enumerate() {
        let mut v = [0.0; COLUMNS];
        for (k, x) in v.iter_mut().enumerate() {
            *x = f64::from_le_bytes(s[8 * k..8 * k + 8].try_into().expect("8 bytes"));
            if !x.is_finite() {
                return Err(ImportError::NonFinite {
                    path: path.into(),
                    sample: i,
                    column: k,
                    name: COLUMN_NAMES[k],
                    value: *x,
                });
            }
        }
        if let Some(&prev) = c.t_s.last()
            && v[0].partial_cmp(&prev) != Some(std::cmp::Ordering::Greater)
        {
            return Err(ImportError::NonMonotonic {
                path: path.into(),
                sample: i,
                prev_s: prev,
                t_s: v[0],
            });
        }
        c.t_s.push(v[0]);
        c.gyro_dps.push(Vector3::new(v[1], v[2], v[3]));
        c.accel_mps2.push(Vector3::new(v[4], v[5], v[6]));
    }
    Ok(c)
}

/// Read a recording directory (all 16 chip files, checked).
pub fn read_dir(dir: &Path) -> Result<I2navRecording, ImportError> {
    let mut chips = Vec::with_capacity(CHIPS);
    for i in 0..CHIPS {
        let path = dir.join(file_name(i));
        if !path.is_file() {
            return Err(ImportError::MissingChip {
                dir: dir.into(),
                file: file_name(i),
                chip: i,
            });
        }
        chips.push(read_chip(&path)?);
    }
    let n = chips[0].t_s.len();
    let period = {
        let t = &chips[0].t_s;
        if n > 1 {
            (t[n - 1] - t[0]) / (n - 1) as f64
        } else {
            1.0
        }
    };
    for c in &chips[1..] {
        if c.t_s.len() != n {
            return Err(ImportError::SampleCount {
                path: c.path.clone(),
                samples: c.t_s.len(),
                first: chips[0].path.clone(),
                expected: n,
            });
        }
        if let Some((i, (t, t0))) = c
            .t_s
            .iter()
            .zip(&chips[0].t_s)
            .enumerate()
            .find(|(_, (t, t0))| (*t - *t0).abs() > 0.5 * period)
        {
            return Err(ImportError::TimeMismatch {
                path: c.path.clone(),
                sample: i,
                t_s: *t,
                t0_s: *t0,
            });
        }
    }
    Ok(I2navRecording {
        dir: dir.into(),
        chips,
    })
}

/// Write a synthetic run as an i2Nav recording: every frame of every chip
/// in board axes and physical units, timed on the controller's clock (the
/// recordings' time is true time).
pub fn write_dir(
    dir: &Path,
    run: &SynthRun,
    geometry: &BoardGeometry,
    config: &ArrayConfig,
) -> Result<(), ImportError> {
    if geometry.len() != CHIPS {
        return Err(ImportError::ChipCount(geometry.len()));
    }
    std::fs::create_dir_all(dir).map_err(|e| ImportError::Io {
        path: dir.into(),
        detail: e.to_string(),
    })?;
    for (i, g) in geometry.chips.iter().enumerate() {
        let c = g.axes.chip_to_board();
        let mut out = Vec::with_capacity(run.frames.len() * SAMPLE_BYTES);
        for f in &run.frames {
            let s = config.to_physical(&f.chips[i]);
            let t = run.controller_ms(f.t_us as f64) / 1000.0;
            let gy = c * s.gyro_dps;
            let ac = c * s.accel_mps2;
            for v in [t, gy.x, gy.y, gy.z, ac.x, ac.y, ac.z] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        let path = dir.join(file_name(i));
        std::fs::write(&path, out).map_err(|e| ImportError::Io {
            path,
            detail: e.to_string(),
        })?;
    }
    Ok(())
}

/// Samples per block: a block of every chip is read, checked and summed
/// while its sums are in the cache (one chip's bytes, 56 KiB, and the
/// groups' sums, 96 KiB).
pub(super) const BLOCK_SAMPLES: usize = 1024;

/// Chips whose values are added together before the groups' sums are (the
/// board mean's order of summation, the same on any number of cores).
const SUM_GROUP: usize = 8;

/// The window of a file mapped at a time while it is hashed, bytes (a
/// multiple of the page size).
const HASH_MAP_BYTES: usize = 4 << 20;

#[inline]
pub(super) fn sample(buf: &[u8], i: usize) -> [f64; COLUMNS] {
    let s = &buf[i * SAMPLE_BYTES..(i + 1) * SAMPLE_BYTES];
    std::array::from_fn(|k| f64::from_le_bytes(s[8 * k..8 * k + 8].try_into().expect("8 bytes")))
}

/// A chip's file, read by sample ranges at their offset (by any number of
/// threads at once: no shared position).
pub(super) struct ChipFile {
    path: PathBuf,
    file: File,
}

impl ChipFile {
    pub(super) fn open(path: &Path) -> Result<ChipFile, ImportError> {
        let file = File::open(path).map_err(|e| ImportError::Io {
            path: path.into(),
            detail: e.to_string(),
        })?;
        Ok(ChipFile {
            path: path.into(),
            file,
        })
    }

    /// Whole samples in the file.
    pub(super) fn samples(&self) -> Result<usize, ImportError> {
        let meta = self.file.metadata().map_err(|e| ImportError::Io {
            path: self.path.clone(),
            detail: e.to_string(),
        })?;
        Ok((meta.len() / SAMPLE_BYTES as u64) as usize)
    }

    /// Samples `start..` into `buf` (whole samples).
    pub(super) fn read_samples(&self, start: usize, buf: &mut [u8]) -> Result<(), ImportError> {
        use std::os::unix::fs::FileExt;
        self.file
            .read_exact_at(buf, (start * SAMPLE_BYTES) as u64)
            .map_err(|e| ImportError::Io {
                path: self.path.clone(),
                detail: if e.kind() == std::io::ErrorKind::UnexpectedEof {
                    format!(
                        "the file changed while it was read (it ends before sample {})",
                        start + buf.len() / SAMPLE_BYTES
                    )
                } else {
                    e.to_string()
                },
            })
    }

    /// Sample `i`.
    fn sample(&self, i: usize) -> Result<[f64; COLUMNS], ImportError> {
        let mut b = [0u8; SAMPLE_BYTES];
        self.read_samples(i, &mut b)?;
        Ok(sample(&b, 0))
    }
}

/// Every file of a recording: (path, samples), checked for length.
pub(super) fn files(dir: &Path) -> Result<Vec<(PathBuf, usize)>, ImportError> {
    let mut out = Vec::with_capacity(CHIPS);
    for i in 0..CHIPS {
        let path = dir.join(file_name(i));
        let meta = match std::fs::metadata(&path) {
            Ok(m) if m.is_file() => m,
            _ => {
                return Err(ImportError::MissingChip {
                    dir: dir.into(),
                    file: file_name(i),
                    chip: i,
                });
            }
        };
        let bytes = meta.len();
        if bytes % SAMPLE_BYTES as u64 != 0 {
            return Err(ImportError::BadLength { path, bytes });
        }
        if bytes == 0 {
            return Err(ImportError::Empty { path });
        }
        out.push((path, (bytes / SAMPLE_BYTES as u64) as usize));
    }
    let (first, n) = out[0].clone();
    if let Some((p, k)) = out.iter().find(|(_, k)| *k != n) {
        return Err(ImportError::SampleCount {
            path: p.clone(),
            samples: *k,
            first,
            expected: n,
        });
    }
    Ok(out)
}

/// Threads the work is spread over.
pub(super) fn workers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The one pass over a recording's files: the board mean, and each file's
/// SHA-256.
#[derive(Debug, Clone)]
pub struct Scan {
    pub mean: BoardMean,
    /// SHA-256 of each chip's file, chip order.
    pub file_sha256: Vec<[u8; 32]>,
}

/// One pass over a recording's files (every value checked: finite,
/// time increasing and common to all chips): the board mean.
pub fn scan_dir(dir: &Path) -> Result<BoardMean, ImportError> {
    let files = files(dir)?;
    scan_files(dir, &files)
}

/// [`scan_dir`] with each file's SHA-256 (hashed on a thread of its own
/// meanwhile, see [`Hashing`]). Memory: the board mean and a block of each
/// file, never a chip's samples.
pub fn scan_dir_hashed(dir: &Path) -> Result<Scan, ImportError> {
    let files = files(dir)?;
    let hashing = Hashing::start(&files);
    let mean = scan_files(dir, &files)?;
    let hashed = hashing.finish()?;
    Ok(Scan {
        mean,
        file_sha256: hashed.sha256,
    })
}

/// What the hashing thread made: each file's SHA-256 in chip order, and
/// its wall and CPU time, s.
pub(super) struct Hashed {
    pub sha256: Vec<[u8; 32]>,
    pub wall_s: f64,
    pub cpu_s: f64,
}

/// Each file's SHA-256, on a thread of its own: the files read once more,
/// in order, in blocks. The hashes are needed only when the calibration
/// file is written, so they are made beside the scan and the solve (on two
/// cores the SHA-256 is a third of the work). Dropped unfinished (an error
/// elsewhere), it stops at its next block.
pub(super) struct Hashing {
    stop: Arc<AtomicBool>,
    job: Option<std::thread::JoinHandle<Result<Hashed, ImportError>>>,
}

impl Hashing {
    pub(super) fn start(files: &[(PathBuf, usize)]) -> Hashing {
        let stop = Arc::new(AtomicBool::new(false));
        let files = files.to_vec();
        let flag = stop.clone();
        let job = std::thread::spawn(move || hash_files(&files, &flag));
        Hashing {
            stop,
            job: Some(job),
        }
    }

    /// The hashes (waiting for the thread).
    pub(super) fn finish(mut self) -> Result<Hashed, ImportError> {
        let job = self.job.take().expect("joined once");
        job.join().expect("hash thread")
    }
}

impl Drop for Hashing {
    fn drop(&mut self) {
        if let Some(job) = self.job.take() {
            self.stop.store(true, Ordering::Relaxed);
            let _ = job.join();
        }
    }
}

fn hash_files(files: &[(PathBuf, usize)], stop: &AtomicBool) -> Result<Hashed, ImportError> {
    use sha2::{Digest, Sha256};
    let (t, c) = (std::time::Instant::now(), super::thread_cpu_s());
    let mut sha256 = Vec::with_capacity(files.len());
    for (path, n) in files {
        let io = |detail: String| ImportError::Io {
            path: path.clone(),
            detail,
        };
        let file = File::open(path).map_err(|e| io(e.to_string()))?;
        let len = file.metadata().map_err(|e| io(e.to_string()))?.len() as usize;
        if len != n * SAMPLE_BYTES {
            return Err(io(format!(
                "the file changed while it was read ({len} bytes, was {})",
                n * SAMPLE_BYTES
            )));
        }
        // Hashed from the page cache in place, a window of the file mapped
        // at a time (read-only, its pages faulted in ahead): no copy of the
        // file, which costs as much CPU as the SHA-256 itself, and the
        // resident pages bounded by the window, not by the file.
        let mut h = Sha256::new();
        for off in (0..len).step_by(HASH_MAP_BYTES) {
            if stop.load(Ordering::Relaxed) {
                return Err(io("hashing stopped".into()));
            }
            let part = HASH_MAP_BYTES.min(len - off);
            // SAFETY: a read-only private map inside the length just
            // checked; a file truncated under it would fault, which the
            // station's own recordings (written once, then only read)
            // never are.
            let map = unsafe {
                memmap2::MmapOptions::new()
                    .offset(off as u64)
                    .len(part)
                    .populate()
                    .map(&file)
            }
            .map_err(|e| io(e.to_string()))?;
            h.update(&map[..]);
        }
        sha256.push(h.finalize().into());
    }
    Ok(Hashed {
        sha256,
        wall_s: t.elapsed().as_secs_f64(),
        cpu_s: super::thread_cpu_s() - c,
    })
}

/// The board mean of a recording's `files` (see [`scan_dir`]): the samples
/// split over the cores in ranges; each block of a range is read from
/// every chip in turn, checked and summed while it is in the cache. The
/// error reported is the first in file order (chip, then sample); the
/// common-time check (every chip within half chip 0's mean period of
/// chip 0) is made only on data that passed the others.
pub(super) fn scan_files(dir: &Path, files: &[(PathBuf, usize)]) -> Result<BoardMean, ImportError> {
    let n = files[0].1;
    let chips = files
        .iter()
        .map(|(p, _)| ChipFile::open(p))
        .collect::<Result<Vec<_>, _>>()?;
    // Chip 0's mean period from its first and last time (were either bad,
    // chip 0's own error is the one reported).
    let period = if n > 1 {
        (chips[0].sample(n - 1)?[0] - chips[0].sample(0)?[0]) / (n - 1) as f64
    } else {
        1.0
    };
    let mut t_s = vec![0.0; n];
    let mut gyro = vec![Vector3::zeros(); n];
    let mut accel = vec![Vector3::zeros(); n];
    let per = n.div_ceil(workers().clamp(1, n)).max(1);
    let ranges: Vec<RangeScan> = std::thread::scope(|sc| {
        let jobs: Vec<_> = t_s
            .chunks_mut(per)
            .zip(gyro.chunks_mut(per))
            .zip(accel.chunks_mut(per))
            .enumerate()
            .map(|(k, ((t, g), a))| {
                let chips = &chips;
                let out = RangeOut {
                    at: k * per,
                    t_s: t,
                    gyro: g,
                    accel: a,
                };
                sc.spawn(move || scan_range(chips, out, 0.5 * period))
            })
            .collect();
        jobs.into_iter()
            .map(|j| j.join().expect("scan thread"))
            .collect()
    });
    // Ranges in sample order: a chip's first error is in the first range
    // that has one, and so is the first time off.
    let mut first: Vec<Option<ImportError>> = vec![None; chips.len()];
    let mut off = None;
    for r in ranges {
        for (f, e) in first.iter_mut().zip(r.errors) {
            if f.is_none() {
                *f = e;
            }
        }
        off = off.or(r.time_off);
    }
    if let Some(e) = first.into_iter().flatten().next() {
        return Err(e);
    }
    if let Some(i) = off {
        return Err(time_mismatch(files, i, t_s[i], period)?);
    }
    Ok(BoardMean {
        dir: dir.into(),
        t_s,
        gyro_dps: gyro,
        accel_mps2: accel,
    })
}

/// A range of the board mean being filled: samples `at..` (chip 0's time,
/// the mean rate and specific force).
struct RangeOut<'a> {
    at: usize,
    t_s: &'a mut [f64],
    gyro: &'a mut [Vector3<f64>],
    accel: &'a mut [Vector3<f64>],
}

/// What one range of the scan found: each chip's first error in it, and
/// the first sample whose time is off chip 0's.
struct RangeScan {
    errors: Vec<Option<ImportError>>,
    time_off: Option<usize>,
}

/// Scan one range of every chip (see [`scan_files`]) into `out`; `tol`:
/// the most a chip's time may differ from chip 0's, s.
fn scan_range(chips: &[ChipFile], out: RangeOut, tol: f64) -> RangeScan {
    let at = out.at;
    let mut found = RangeScan {
        errors: vec![None; chips.len()],
        time_off: None,
    };
    // Each chip's time before the range (its increase is checked across
    // the ranges' border; a bad one is the range before's error).
    let mut prev: Vec<Option<f64>> = vec![None; chips.len()];
    if at > 0 {
        for (c, f) in chips.iter().enumerate() {
            match f.sample(at - 1) {
                Ok(v) => prev[c] = Some(v[0]),
                Err(e) => found.errors[c] = Some(e),
            }
        }
    }
    let groups = chips.len().div_ceil(SUM_GROUP);
    let mut buf = vec![0u8; BLOCK_SAMPLES * SAMPLE_BYTES];
    let mut g = vec![Vector3::zeros(); groups * BLOCK_SAMPLES];
    let mut a = vec![Vector3::zeros(); groups * BLOCK_SAMPLES];
    let k = 1.0 / CHIPS as f64;
    let len_all = out.t_s.len();
    let mut b0 = 0;
    while b0 < len_all {
        let len = BLOCK_SAMPLES.min(len_all - b0);
        g.fill(Vector3::zeros());
        a.fill(Vector3::zeros());
        for (c, f) in chips.iter().enumerate() {
            if found.errors[c].is_some() {
                continue;
            }
            let bytes = &mut buf[..len * SAMPLE_BYTES];
            if let Err(e) = f.read_samples(at + b0, bytes) {
                found.errors[c] = Some(e);
                continue;
            }
            let base = (c / SUM_GROUP) * BLOCK_SAMPLES;
            for j in 0..len {
                let v = sample(bytes, j);
                let ok = v.iter().all(|x| x.is_finite()) && prev[c].is_none_or(|p| v[0] > p);
                if !ok {
                    found.errors[c] = Some(bad_sample(&f.path, at + b0 + j, &v, prev[c]));
                    break;
                }
                prev[c] = Some(v[0]);
                g[base + j] += Vector3::new(v[1], v[2], v[3]);
                a[base + j] += Vector3::new(v[4], v[5], v[6]);
                if c == 0 {
                    out.t_s[b0 + j] = v[0];
                } else if (v[0] - out.t_s[b0 + j]).abs() > tol {
                    let i = at + b0 + j;
                    found.time_off = Some(found.time_off.map_or(i, |o| o.min(i)));
                }
            }
        }
        for j in 0..len {
            let (mut sg, mut sa) = (g[j], a[j]);
            for grp in 1..groups {
                sg += g[grp * BLOCK_SAMPLES + j];
                sa += a[grp * BLOCK_SAMPLES + j];
            }
            sg *= k;
            sa *= k;
            out.gyro[b0 + j] = sg;
            out.accel[b0 + j] = sa;
        }
        b0 += len;
    }
    found
}

/// The error of sample `i` of `path` that failed the checks (a value not
/// finite, or time not after `prev`).
#[cold]
fn bad_sample(path: &Path, i: usize, v: &[f64; COLUMNS], prev: Option<f64>) -> ImportError {
    if let Some(c) = v.iter().position(|x| !x.is_finite()) {
        return ImportError::NonFinite {
            path: path.into(),
            sample: i,
            column: c,
            name: COLUMN_NAMES[c],
            value: v[c],
        };
    }
    ImportError::NonMonotonic {
        path: path.into(),
        sample: i,
        prev_s: prev.unwrap_or(f64::NAN),
        t_s: v[0],
    }
}

/// The first chip whose time at sample `i` is off chip 0's `t0` by more
/// than half the `period` (read back from the files: an error's path).
fn time_mismatch(
    files: &[(PathBuf, usize)],
    i: usize,
    t0: f64,
    period: f64,
) -> Result<ImportError, ImportError> {
    for (path, _) in files.iter().skip(1) {
        let t = ChipFile::open(path)?.sample(i)?[0];
        if (t - t0).abs() > 0.5 * period {
            return Ok(ImportError::TimeMismatch {
                path: path.clone(),
                sample: i,
                t_s: t,
                t0_s: t0,
            });
        }
    }
    Err(ImportError::Io {
        path: files[0].0.clone(),
        detail: format!("the files changed while they were read (times at sample {i})"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 16 chips of `n` samples at 200 Hz; `edit(chip, sample, values)`
    /// may change any value before it is written.
    fn recording(dir: &Path, n: usize, edit: impl Fn(usize, usize, &mut [f64; COLUMNS])) {
        for c in 0..CHIPS {
            let mut out = Vec::with_capacity(n * SAMPLE_BYTES);
            for i in 0..n {
                let mut v = [i as f64 * 0.005, 0.1, 0.0, c as f64, 0.0, 0.0, 9.79];
                edit(c, i, &mut v);
                for x in v {
                    out.extend_from_slice(&x.to_le_bytes());
                }
            }
            std::fs::write(dir.join(file_name(c)), out).unwrap();
        }
    }

    #[test]
    fn the_scan_checks_time_across_the_ranges_border() {
        let dir = tempfile::tempdir().unwrap();
        let n = 2 * BLOCK_SAMPLES + 77;
        recording(dir.path(), n, |_, _, _| {});
        let mean = scan_dir(dir.path()).unwrap();
        assert_eq!(mean.samples(), n);
        // Chip c's gyro z is c: the mean is 7.5, exactly.
        assert!(
            mean.gyro_dps
                .iter()
                .all(|g| g.z == 7.5 && (g.x - 0.1).abs() < 1e-15)
        );
        assert_eq!(mean.t_s[n - 1], (n - 1) as f64 * 0.005);
        // Every sample in turn is the first of the second core's range on
        // some machine: time standing still at each of a few.
        for at in [1, n / 2, n.div_ceil(2), BLOCK_SAMPLES, n - 1] {
            recording(dir.path(), n, |c, i, v| {
                if c == 5 && i == at {
                    v[0] = (at - 1) as f64 * 0.005;
                }
            });
            let e = scan_dir(dir.path()).unwrap_err();
            assert!(
                matches!(&e, ImportError::NonMonotonic { sample, .. } if *sample == at),
                "at {at}: {e}"
            );
            assert!(e.to_string().contains("ImuArray_1_6_IMU.bin"), "{e}");
        }
    }
}
