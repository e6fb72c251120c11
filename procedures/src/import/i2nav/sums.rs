//! A chip's windows reduced to sums, and the board's solve: every chip
//! solved against the attitudes the board-mean gyro carries, iterated until
//! they no longer move.

use super::attitude::{
    ATTITUDE_TOL_RAD, Attitudes, Layout, MAX_ATTITUDE_ITERATIONS, layout, set_truth,
};
use super::detect::{Detection, board_mean};
use super::format::{BLOCK_SAMPLES, ChipFile, ChipRecording, I2navRecording, sample, workers};
use super::{ImportError, SAMPLE_BYTES};
use crate::board::BoardGeometry;
use crate::dataset::{BoardDataset, ChipSeries};
use crate::earth::Site;
use crate::kinematics::TableGeometry;
use crate::plan::Step;
use crate::solve::{
    ChipCalibration, ChipSums, Rails, RotationSums, SolveError, SolveOptions, WindowSums,
    solve_chip_from,
};
use nalgebra::{Matrix3, Vector3};
use std::path::Path;

/// Where a sample range goes.
#[derive(Clone, Copy)]
enum Sink {
    Still(usize),
    Rotation(usize),
}

/// A chip's windows being filled, range by range.
struct WindowsBuilder<'a> {
    lay: &'a Layout,
    rails: Rails,
    still: Vec<WindowSums>,
    rotations: Vec<WindowSums>,
    /// The rotation windows' sample times (for their received truth).
    rot_t_us: Vec<Vec<u64>>,
}

impl WindowsBuilder<'_> {
    fn t_us(&self, t_s: f64) -> u64 {
        ((t_s - self.lay.t_origin_s) * 1e6).round() as u64
    }

    /// Add the samples `(t_s, gyro_dps, accel_mps2)` of a window (its
    /// range in one call or in several, in order).
    fn push_range(
        &mut self,
        sink: Sink,
        samples: impl Iterator<Item = (f64, Vector3<f64>, Vector3<f64>)>,
    ) {
        match sink {
            Sink::Still(i) => {
                // A still window's sums need the time of its first and last
                // sample only.
                let mut w = self.still[i];
                let mut last_t = None;
                for (t, g, a) in samples {
                    if w.n == 0 {
                        w.push(self.t_us(t), &a, &g, &self.rails);
                    } else {
                        w.push(w.first_t_us, &a, &g, &self.rails);
                    }
                    last_t = Some(t);
                }
                if let Some(t) = last_t {
                    w.last_t_us = self.t_us(t);
                }
                self.still[i] = w;
            }
            Sink::Rotation(i) => {
                for (t, g, a) in samples {
                    let t = self.t_us(t);
                    self.rotations[i].push(t, &a, &g, &self.rails);
                    self.rot_t_us[i].push(t);
                }
            }
        }
    }

    fn finish(self, chip: usize) -> ChipSums {
        let rotations = self
            .rotations
            .into_iter()
            .zip(&self.rot_t_us)
            .zip(&self.lay.dataset.rotations)
            .map(|((s, t), w)| RotationSums::new(s, w, t))
            .collect();
        ChipSums {
            chip,
            still: self.still,
            rotations,
        }
    }
}

impl Layout {
    fn sinks(&self) -> Vec<(usize, usize, Sink)> {
        self.still_spans
            .iter()
            .enumerate()
            .map(|(i, s)| (s.0, s.1, Sink::Still(i)))
            .chain(
                self.rot_spans
                    .iter()
                    .enumerate()
                    .map(|(i, s)| (s.0, s.1, Sink::Rotation(i))),
            )
            .collect()
    }

    fn builder(&self) -> WindowsBuilder<'_> {
        WindowsBuilder {
            lay: self,
            rails: Rails::of(&self.dataset.config),
            still: vec![WindowSums::default(); self.still_spans.len()],
            rotations: vec![WindowSums::default(); self.rot_spans.len()],
            rot_t_us: self
                .rot_spans
                .iter()
                .map(|s| Vec::with_capacity(s.1 - s.0))
                .collect(),
        }
    }

    /// A chip's still and rotation series from a recording in memory
    /// (for a dataset that holds the samples).
    fn chip_series(&self, c: &ChipRecording) -> (Vec<ChipSeries>, Vec<ChipSeries>) {
        let series = |s: usize, e: usize| {
            let r = s..e.min(c.t_s.len());
            ChipSeries {
                t_us: c.t_s[r.clone()]
                    .iter()
                    .map(|t| ((t - self.t_origin_s) * 1e6).round() as u64)
                    .collect(),
                accel_mps2: c.accel_mps2[r.clone()].to_vec(),
                gyro_dps: c.gyro_dps[r].to_vec(),
                ..ChipSeries::default()
            }
        };
        (
            self.still_spans.iter().map(|s| series(s.0, s.1)).collect(),
            self.rot_spans.iter().map(|s| series(s.0, s.1)).collect(),
        )
    }

    /// A chip's window sums from a recording in memory.
    pub fn chip_sums(&self, chip: usize, c: &ChipRecording) -> ChipSums {
        let mut w = self.builder();
        for (s, e, sink) in self.sinks() {
            let r = s..e.min(c.t_s.len());
            w.push_range(sink, r.map(|i| (c.t_s[i], c.gyro_dps[i], c.accel_mps2[i])));
        }
        w.finish(chip)
    }

    /// A chip's window sums from its file (checked by the scan before):
    /// only the windows' samples read, a block at a time.
    pub fn read_chip_sums(&self, chip: usize, path: &Path) -> Result<ChipSums, ImportError> {
        let file = ChipFile::open(path)?;
        let n = file.samples()?;
        let mut buf = vec![0u8; BLOCK_SAMPLES * SAMPLE_BYTES];
        let mut w = self.builder();
        for (s, e, sink) in self.sinks() {
            let (mut at, e) = (s.min(n), e.min(n));
            while at < e {
                let len = BLOCK_SAMPLES.min(e - at);
                let bytes = &mut buf[..len * SAMPLE_BYTES];
                file.read_samples(at, bytes)?;
                let bytes = &*bytes;
                w.push_range(
                    sink,
                    (0..len).map(|j| {
                        let v = sample(bytes, j);
                        (
                            v[0],
                            Vector3::new(v[1], v[2], v[3]),
                            Vector3::new(v[4], v[5], v[6]),
                        )
                    }),
                );
                at += len;
            }
        }
        Ok(w.finish(chip))
    }

    /// Solve every chip from its sums against the attitudes the board-mean
    /// gyro carries: first uncalibrated (the layout's), then under the mean
    /// of the chips' gyro calibrations, until no window's attitude moves by
    /// [`ATTITUDE_TOL_RAD`]. The board mean under the mean calibration is
    /// the rate every chip saw (the model is linear in K and b), with a
    /// quarter of one chip's noise, so one propagation per iteration serves
    /// every chip; the chips' solves are spread over the cores. Returns
    /// each chip's solve and the attitudes of the last mean calibration.
    pub fn solve_board(
        &self,
        sums: &[ChipSums],
        opts: &SolveOptions,
    ) -> Result<(Vec<ChipSolve>, Attitudes), ImportError> {
        let mut ds = self.dataset.clone();
        let mut att = self.attitudes.clone();
        let mut prev: Option<Attitudes> = None;
        let mut results: Vec<Result<ChipCalibration, SolveError>> = Vec::new();
        let mut iterations = 0;
        let mut change = f64::INFINITY;
        for _ in 0..MAX_ATTITUDE_ITERATIONS {
            if let Some(p) = &prev {
                change = att.max_change_rad(p);
                if change < ATTITUDE_TOL_RAD {
                    break;
                }
            }
            set_truth(&mut ds, &self.still_spans, &att);
            results = solve_all(&ds, sums, opts);
            iterations += 1;
            let ok: Vec<&ChipCalibration> =
                results.iter().filter_map(|c| c.as_ref().ok()).collect();
            if ok.is_empty() {
                break;
            }
            let k = ok.iter().map(|c| c.gyro.k).sum::<Matrix3<f64>>() / ok.len() as f64;
            let b = ok.iter().map(|c| c.gyro.b).sum::<Vector3<f64>>() / ok.len() as f64;
            let Some(k_inv) = k.try_inverse() else { break };
            let next = self.propagate(&self.carry_gyro_mean, &k_inv, &b)?;
            prev = Some(std::mem::replace(&mut att, next));
        }
        let chips = results
            .into_iter()
            .map(|calibration| ChipSolve {
                calibration,
                iterations,
                last_change_rad: change,
            })
            .collect();
        Ok((chips, att))
    }
}

/// Every chip solved against `ds`, spread over the cores; chip order.
fn solve_all(
    ds: &BoardDataset,
    sums: &[ChipSums],
    opts: &SolveOptions,
) -> Vec<Result<ChipCalibration, SolveError>> {
    let per = sums
        .len()
        .div_ceil(workers().clamp(1, sums.len().max(1)))
        .max(1);
    std::thread::scope(|sc| {
        let jobs: Vec<_> = sums
            .chunks(per)
            .map(|part| {
                sc.spawn(move || {
                    part.iter()
                        .map(|s| solve_chip_from(ds, s, opts))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        jobs.into_iter()
            .flat_map(|j| j.join().expect("solve thread"))
            .collect()
    })
}

/// One chip's solve from the data's attitudes.
#[derive(Debug, Clone, PartialEq)]
pub struct ChipSolve {
    pub calibration: Result<ChipCalibration, SolveError>,
    /// Solves made while the attitudes converged (the board's, every chip
    /// solved once per iteration).
    pub iterations: usize,
    /// How far the attitudes moved in the last iteration, rad.
    pub last_change_rad: f64,
}

/// Build the dataset (every chip's samples) from a recording in memory
/// and its detection; the attitudes are carried with the board-mean
/// gyro, uncalibrated.
pub fn build_dataset(
    rec: &I2navRecording,
    steps: &[Step],
    det: &Detection,
    table: &TableGeometry,
    site: Site,
    geometry: &BoardGeometry,
) -> Result<BoardDataset, ImportError> {
    let lay = layout(&board_mean(rec), steps, det, table, site, geometry)?;
    let mut ds = lay.dataset.clone();
    for (i, c) in rec.chips.iter().enumerate() {
        let (still, rotations) = lay.chip_series(c);
        for (win, s) in ds.still.iter_mut().zip(still) {
            win.chips[i] = s;
        }
        for (win, s) in ds.rotations.iter_mut().zip(rotations) {
            win.chips[i] = s;
        }
    }
    Ok(ds)
}
