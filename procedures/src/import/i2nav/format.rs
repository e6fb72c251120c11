//! The files: reading, checking, writing.

use super::detect::BoardMean;
use super::{CHIPS, COLUMNS, GRID_PITCH_M, ImportError, SAMPLE_BYTES};
use crate::board::{AxisMap, BoardGeometry, ChipGeometry};
use crate::device::ArrayConfig;
use crate::synth::SynthRun;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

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

/// Samples per chunk of the one pass (checked, hashed and summed while
/// still in the cache).
pub(super) const CHUNK_SAMPLES: usize = 16 * 1024;

#[inline]
pub(super) fn sample(buf: &[u8], i: usize) -> [f64; COLUMNS] {
    let s = &buf[i * SAMPLE_BYTES..(i + 1) * SAMPLE_BYTES];
    std::array::from_fn(|k| f64::from_le_bytes(s[8 * k..8 * k + 8].try_into().expect("8 bytes")))
}

/// Every file of a recording: (path, samples), checked for length.
fn files(dir: &Path) -> Result<Vec<(PathBuf, usize)>, ImportError> {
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
    Ok(scan_dir_hashed(dir)?.mean)
}

/// A worker's share of the board mean: the sums over its chips, and the
/// earliest and latest time of each sample among them (the common-time
/// check, made once every chip is read).
struct Partial {
    gyro: Vec<Vector3<f64>>,
    accel: Vec<Vector3<f64>>,
    t_min: Vec<f64>,
    t_max: Vec<f64>,
}

impl Partial {
    fn new(n: usize) -> Partial {
        Partial {
            gyro: vec![Vector3::zeros(); n],
            accel: vec![Vector3::zeros(); n],
            t_min: vec![f64::INFINITY; n],
            t_max: vec![f64::NEG_INFINITY; n],
        }
    }
}

/// [`scan_dir`] with each file's SHA-256: every file is read once, in
/// order, hashed and checked as it is read; the chips are split over the
/// cores (a fixed share each, so the sums are the same from run to run).
/// Memory: the board mean and each worker's sums, never a chip's samples.
pub fn scan_dir_hashed(dir: &Path) -> Result<Scan, ImportError> {
    use sha2::{Digest, Sha256};
    let files = files(dir)?;
    let n = files[0].1;
    let parts = workers().clamp(1, CHIPS);
    let per = CHIPS.div_ceil(parts);
    // Chip 0's time column, written by the worker that reads chip 0.
    let t_s = std::sync::Mutex::new(Vec::new());
    let mut hashes = vec![[0u8; 32]; CHIPS];
    let mut partials = Vec::new();
    // (chip, sample, error): the first in file order wins.
    let mut errors: Vec<(usize, usize, ImportError)> = Vec::new();
    std::thread::scope(|sc| {
        let jobs: Vec<_> = hashes
            .chunks_mut(per)
            .enumerate()
            .map(|(p, hash_out)| {
                let files = &files;
                let t_s = &t_s;
                sc.spawn(move || -> (Partial, Vec<(usize, usize, ImportError)>) {
                    let mut part = Partial::new(n);
                    let mut errs = Vec::new();
                    for (k, out) in hash_out.iter_mut().enumerate() {
                        let chip = p * per + k;
                        let path = &files[chip].0;
                        let mut h = Sha256::new();
                        let mut t0 = if chip == 0 {
                            Vec::with_capacity(n)
                        } else {
                            Vec::new()
                        };
                        let r = read_checked(path, n, |bytes, at| {
                            h.update(bytes);
                            for j in 0..bytes.len() / SAMPLE_BYTES {
                                let v = sample(bytes, j);
                                let i = at + j;
                                part.gyro[i] += Vector3::new(v[1], v[2], v[3]);
                                part.accel[i] += Vector3::new(v[4], v[5], v[6]);
                                part.t_min[i] = part.t_min[i].min(v[0]);
                                part.t_max[i] = part.t_max[i].max(v[0]);
                                if chip == 0 {
                                    t0.push(v[0]);
                                }
                            }
                        });
                        match r {
                            Ok(()) => *out = h.finalize().into(),
                            Err((i, e)) => errs.push((chip, i, e)),
                        }
                        if chip == 0 {
                            *t_s.lock().expect("time column") = t0;
                        }
                    }
                    (part, errs)
                })
            })
            .collect();
        for j in jobs {
            let (part, errs) = j.join().expect("scan thread");
            partials.push(part);
            errors.extend(errs);
        }
    });
    let t_s = t_s.into_inner().expect("time column");
    if errors.is_empty() {
        // The tolerance of the common time: half the mean period.
        let period = if n > 1 {
            (t_s[n - 1] - t_s[0]) / (n - 1) as f64
        } else {
            1.0
        };
        let off = (0..n).find(|&i| {
            partials
                .iter()
                .any(|p| p.t_max[i] - t_s[i] > 0.5 * period || t_s[i] - p.t_min[i] > 0.5 * period)
        });
        if let Some(i) = off {
            errors.push(time_mismatch(&files, i, t_s[i], period)?);
        }
    }
    if let Some((_, _, e)) = errors.into_iter().min_by_key(|(c, s, _)| (*c, *s)) {
        return Err(e);
    }
    let mut parts = partials.into_iter();
    let mut mean = parts.next().expect("one worker at least");
    for p in parts {
        mean.gyro.iter_mut().zip(&p.gyro).for_each(|(a, b)| *a += b);
        mean.accel
            .iter_mut()
            .zip(&p.accel)
            .for_each(|(a, b)| *a += b);
    }
    let k = 1.0 / CHIPS as f64;
    mean.gyro.iter_mut().for_each(|x| *x *= k);
    mean.accel.iter_mut().for_each(|x| *x *= k);
    Ok(Scan {
        mean: BoardMean {
            dir: dir.into(),
            t_s,
            gyro_dps: mean.gyro,
            accel_mps2: mean.accel,
        },
        file_sha256: hashes,
    })
}

/// Map chip file `path` for reading.
pub(super) fn map_chip(path: &Path) -> Result<memmap2::Mmap, ImportError> {
    let io = |e: std::io::Error| ImportError::Io {
        path: path.into(),
        detail: e.to_string(),
    };
    let file = std::fs::File::open(path).map_err(io)?;
    // SAFETY: the map is only read, as bytes. A recording is input that
    // nothing writes while it is imported; were it changed meanwhile, the
    // values read would be wrong (and checked as any others), and a file
    // cut short under the map would stop the process with SIGBUS, the same
    // contract as any program that maps its input.
    // Populated at once: one call maps every page (the file is in the
    // page cache or about to be read whole), not a fault per 64 KiB.
    let map = unsafe { memmap2::MmapOptions::new().populate().map(&file) }.map_err(io)?;
    Ok(map)
}

/// The `n` samples of `path` checked in order (finite, time increasing),
/// each chunk and the index of its first sample handed to `each`. An
/// error carries the sample it is about.
fn read_checked(
    path: &Path,
    n: usize,
    mut each: impl FnMut(&[u8], usize),
) -> Result<(), (usize, ImportError)> {
    let map = map_chip(path).map_err(|e| (0, e))?;
    if map.len() != n * SAMPLE_BYTES {
        // Changed since its length was checked.
        return Err((
            0,
            ImportError::Io {
                path: path.into(),
                detail: format!(
                    "the file changed while it was read ({} bytes, was {})",
                    map.len(),
                    n * SAMPLE_BYTES
                ),
            },
        ));
    }
    let mut prev: Option<f64> = None;
    for (c, bytes) in map.chunks(CHUNK_SAMPLES * SAMPLE_BYTES).enumerate() {
        let at = c * CHUNK_SAMPLES;
        for j in 0..bytes.len() / SAMPLE_BYTES {
            let v = sample(bytes, j);
            let i = at + j;
            if let Some(c) = v.iter().position(|x| !x.is_finite()) {
                return Err((
                    i,
                    ImportError::NonFinite {
                        path: path.into(),
                        sample: i,
                        column: c,
                        name: COLUMN_NAMES[c],
                        value: v[c],
                    },
                ));
            }
            if let Some(p) = prev
                && v[0].partial_cmp(&p) != Some(std::cmp::Ordering::Greater)
            {
                return Err((
                    i,
                    ImportError::NonMonotonic {
                        path: path.into(),
                        sample: i,
                        prev_s: p,
                        t_s: v[0],
                    },
                ));
            }
            prev = Some(v[0]);
        }
        each(bytes, at);
    }
    Ok(())
}

/// The first chip whose time at sample `i` is off chip 0's `t0` by more
/// than half the `period` (read back from the files: an error's path).
fn time_mismatch(
    files: &[(PathBuf, usize)],
    i: usize,
    t0: f64,
    period: f64,
) -> Result<(usize, usize, ImportError), ImportError> {
    for (chip, (path, _)) in files.iter().enumerate().skip(1) {
        let map = map_chip(path)?;
        let t = sample(&map, i)[0];
        if (t - t0).abs() > 0.5 * period {
            return Ok((
                chip,
                i,
                ImportError::TimeMismatch {
                    path: path.clone(),
                    sample: i,
                    t_s: t,
                    t0_s: t0,
                },
            ));
        }
    }
    Err(ImportError::Io {
        path: files[0].0.clone(),
        detail: format!("the files changed while they were read (times at sample {i})"),
    })
}
