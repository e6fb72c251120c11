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

/// Samples per read.
pub(super) const CHUNK_SAMPLES: usize = 16 * 1024;

pub(super) fn read_full(f: &mut std::fs::File, buf: &mut [u8]) -> std::io::Result<usize> {
    use std::io::Read;
    let mut got = 0;
    while got < buf.len() {
        match f.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

#[inline]
pub(super) fn sample(buf: &[u8], i: usize) -> [f64; COLUMNS] {
    let s = &buf[i * SAMPLE_BYTES..(i + 1) * SAMPLE_BYTES];
    std::array::from_fn(|k| f64::from_le_bytes(s[8 * k..8 * k + 8].try_into().expect("8 bytes")))
}

/// Build the dataset (every chip's samples) from a recording in memory
/// and its detection; the attitudes are carried with the board-mean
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

/// One pass over a recording's files (every value checked: finite,
/// time increasing and common to all chips): the board mean. The
/// samples are split over the cores; memory is the board mean only.
pub fn scan_dir(dir: &Path) -> Result<BoardMean, ImportError> {
    use std::os::unix::fs::FileExt;
    let files = files(dir)?;
    let n = files[0].1;
    let open = |p: &Path| {
        std::fs::File::open(p).map_err(|e| ImportError::Io {
            path: p.into(),
            detail: e.to_string(),
        })
    };
    let handles: Vec<std::fs::File> = files
        .iter()
        .map(|(p, _)| open(p))
        .collect::<Result<_, _>>()?;
    let read_at = |chip: usize, i: usize, buf: &mut [u8]| {
        handles[chip]
            .read_exact_at(buf, (i * SAMPLE_BYTES) as u64)
            .map_err(|e| ImportError::Io {
                path: files[chip].0.clone(),
                detail: e.to_string(),
            })
    };
    // The tolerance of the common time: half the mean period.
    let period = if n > 1 {
        let mut a = [0u8; SAMPLE_BYTES];
        let mut b = [0u8; SAMPLE_BYTES];
        read_at(0, 0, &mut a)?;
        read_at(0, n - 1, &mut b)?;
        (sample(&b, 0)[0] - sample(&a, 0)[0]) / (n - 1) as f64
    } else {
        1.0
    };
    let mut t_s = vec![0.0; n];
    let mut gyro = vec![Vector3::zeros(); n];
    let mut accel = vec![Vector3::zeros(); n];
    let parts = workers().clamp(1, n.div_ceil(CHUNK_SAMPLES).max(1));
    let per = n.div_ceil(parts);
    // (chip, sample, error): the first in file order wins.
    let mut errors: Vec<(usize, usize, ImportError)> = Vec::new();
    std::thread::scope(|sc| {
        let mut jobs = Vec::new();
        let (mut t_rest, mut g_rest, mut a_rest) = (&mut t_s[..], &mut gyro[..], &mut accel[..]);
        for p in 0..parts {
            let s0 = p * per;
            let len = per.min(n - s0);
            let (t, tr) = t_rest.split_at_mut(len);
            let (g, gr) = g_rest.split_at_mut(len);
            let (a, ar) = a_rest.split_at_mut(len);
            (t_rest, g_rest, a_rest) = (tr, gr, ar);
            let files = &files;
            let read_at = &read_at;
            jobs.push(
                sc.spawn(move || -> Result<(), (usize, usize, ImportError)> {
                    let mut buf = vec![0u8; CHUNK_SAMPLES * SAMPLE_BYTES];
                    for (chip, (path, _)) in files.iter().enumerate() {
                        // The sample before the part, to check time order.
                        let mut prev = if s0 > 0 {
                            let mut b = [0u8; SAMPLE_BYTES];
                            read_at(chip, s0 - 1, &mut b).map_err(|e| (chip, s0, e))?;
                            Some(sample(&b, 0)[0])
                        } else {
                            None
                        };
                        let mut i = 0;
                        while i < len {
                            let k = CHUNK_SAMPLES.min(len - i);
                            let bytes = &mut buf[..k * SAMPLE_BYTES];
                            read_at(chip, s0 + i, bytes).map_err(|e| (chip, s0 + i, e))?;
                            for j in 0..k {
                                let v = sample(bytes, j);
                                let idx = s0 + i + j;
                                if let Some(c) = v.iter().position(|x| !x.is_finite()) {
                                    return Err((
                                        chip,
                                        idx,
                                        ImportError::NonFinite {
                                            path: path.clone(),
                                            sample: idx,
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
                                        chip,
                                        idx,
                                        ImportError::NonMonotonic {
                                            path: path.clone(),
                                            sample: idx,
                                            prev_s: p,
                                            t_s: v[0],
                                        },
                                    ));
                                }
                                prev = Some(v[0]);
                                let at = i + j;
                                if chip == 0 {
                                    t[at] = v[0];
                                } else if (v[0] - t[at]).abs() > 0.5 * period {
                                    return Err((
                                        chip,
                                        idx,
                                        ImportError::TimeMismatch {
                                            path: path.clone(),
                                            sample: idx,
                                            t_s: v[0],
                                            t0_s: t[at],
                                        },
                                    ));
                                }
                                g[at] += Vector3::new(v[1], v[2], v[3]);
                                a[at] += Vector3::new(v[4], v[5], v[6]);
                            }
                            i += k;
                        }
                    }
                    let k = 1.0 / CHIPS as f64;
                    g.iter_mut().for_each(|x| *x *= k);
                    a.iter_mut().for_each(|x| *x *= k);
                    Ok(())
                }),
            );
        }
        for j in jobs {
            if let Err(e) = j.join().expect("scan thread") {
                errors.push(e);
            }
        }
    });
    if let Some((_, _, e)) = errors.into_iter().min_by_key(|(c, s, _)| (*c, *s)) {
        return Err(e);
    }
    Ok(BoardMean {
        dir: dir.into(),
        t_s,
        gyro_dps: gyro,
        accel_mps2: accel,
    })
}
