//! A chip's windows reduced to sums, and its solve.

use super::attitude::{
    ATTITUDE_TOL_RAD, Attitudes, Layout, MAX_ATTITUDE_ITERATIONS, layout, set_truth,
};
use super::detect::{Detection, board_mean};
use super::format::{CHUNK_SAMPLES, ChipRecording, I2navRecording, read_full, sample};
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
use sha2::{Digest, Sha256};
use std::path::Path;

/// One chip's windows reduced to their sums, and its gyro over every
/// carried motion (the only samples kept: the attitude is carried
/// through them at every iteration).
#[derive(Debug, Clone)]
pub struct ChipWindows {
    pub sums: ChipSums,
    pub carry_gyro: Vec<Vec<Vector3<f64>>>,
}

/// Where a sample range goes.
#[derive(Clone, Copy)]
enum Sink {
    Still(usize),
    Rotation(usize),
    Carry(usize),
}

/// A chip's windows being filled, sample by sample.
struct WindowsBuilder<'a> {
    lay: &'a Layout,
    rails: Rails,
    still: Vec<WindowSums>,
    rotations: Vec<WindowSums>,
    /// The rotation windows' sample times (for their received truth).
    rot_t_us: Vec<Vec<u64>>,
    carry_gyro: Vec<Vec<Vector3<f64>>>,
}

impl WindowsBuilder<'_> {
    #[inline]
    fn push(&mut self, sink: Sink, t_s: f64, g: Vector3<f64>, a: Vector3<f64>) {
        let t_us = || ((t_s - self.lay.t_origin_s) * 1e6).round() as u64;
        match sink {
            Sink::Still(i) => self.still[i].push(t_us(), &a, &g, &self.rails),
            Sink::Rotation(i) => {
                let t = t_us();
                self.rotations[i].push(t, &a, &g, &self.rails);
                self.rot_t_us[i].push(t);
            }
            Sink::Carry(i) => self.carry_gyro[i].push(g),
        }
    }

    fn finish(self, chip: usize) -> ChipWindows {
        let rotations = self
            .rotations
            .into_iter()
            .zip(&self.rot_t_us)
            .zip(&self.lay.dataset.rotations)
            .map(|((s, t), w)| RotationSums::new(s, w, t))
            .collect();
        ChipWindows {
            sums: ChipSums {
                chip,
                still: self.still,
                rotations,
            },
            carry_gyro: self.carry_gyro,
        }
    }
}

impl Layout {
    fn sinks(&self) -> Vec<(usize, usize, Sink)> {
        let mut v: Vec<(usize, usize, Sink)> = self
            .still_spans
            .iter()
            .enumerate()
            .map(|(i, s)| (s.0, s.1, Sink::Still(i)))
            .chain(
                self.rot_spans
                    .iter()
                    .enumerate()
                    .map(|(i, s)| (s.0, s.1, Sink::Rotation(i))),
            )
            .chain(
                self.carries
                    .iter()
                    .enumerate()
                    .map(|(i, c)| (c.start, c.end, Sink::Carry(i))),
            )
            .collect();
        v.sort_by_key(|s| s.0);
        v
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
            carry_gyro: self
                .carries
                .iter()
                .map(|c| Vec::with_capacity(c.end - c.start))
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

    /// A chip's windows from a recording in memory.
    pub fn chip_windows(&self, chip: usize, c: &ChipRecording) -> ChipWindows {
        let mut w = self.builder();
        for (s, e, sink) in self.sinks() {
            for i in s..e.min(c.t_s.len()) {
                w.push(sink, c.t_s[i], c.gyro_dps[i], c.accel_mps2[i]);
            }
        }
        w.finish(chip)
    }

    /// A chip's windows streamed from its file (hashed on the way).
    pub(super) fn read_chip_windows(
        &self,
        chip: usize,
        path: &Path,
        hasher: &mut Sha256,
    ) -> Result<ChipWindows, ImportError> {
        let io = |e: std::io::Error| ImportError::Io {
            path: path.into(),
            detail: e.to_string(),
        };
        let mut file = std::fs::File::open(path).map_err(io)?;
        let sinks = self.sinks();
        let mut w = self.builder();
        let mut buf = vec![0u8; CHUNK_SAMPLES * SAMPLE_BYTES];
        let mut at = 0usize;
        loop {
            let got = read_full(&mut file, &mut buf).map_err(io)?;
            if got == 0 {
                break;
            }
            hasher.update(&buf[..got]);
            let k = got / SAMPLE_BYTES;
            let (c0, c1) = (at, at + k);
            for &(s, e, sink) in &sinks {
                let (lo, hi) = (s.max(c0), e.min(c1));
                for i in lo..hi {
                    let v = sample(&buf, i - c0);
                    w.push(
                        sink,
                        v[0],
                        Vector3::new(v[1], v[2], v[3]),
                        Vector3::new(v[4], v[5], v[6]),
                    );
                }
            }
            at = c1;
            if got < buf.len() {
                break;
            }
        }
        Ok(w.finish(chip))
    }

    /// Solve one chip from its windows: the attitudes carried with the
    /// chip's own gyro, first uncalibrated, then with the calibration
    /// being solved, until they no longer move. Each iteration costs the
    /// carried motions' samples and O(windows) for the solve.
    pub fn solve_chip(
        &self,
        w: &ChipWindows,
        opts: &SolveOptions,
    ) -> Result<ChipSolve, ImportError> {
        let mut ds = self.dataset.clone();
        let still_samples: usize = w.sums.still.iter().map(|s| s.n).sum();
        let b0 = w
            .sums
            .still
            .iter()
            .map(|s| s.gyro.sum)
            .sum::<Vector3<f64>>()
            / still_samples.max(1) as f64;
        let (mut k_inv, mut b) = (Matrix3::identity(), b0);
        let mut prev: Option<Attitudes> = None;
        let mut result = None;
        let mut iterations = 0;
        let mut change = f64::INFINITY;
        for _ in 0..MAX_ATTITUDE_ITERATIONS {
            let att = self.propagate(&w.carry_gyro, &k_inv, &b)?;
            if let Some(p) = &prev {
                change = att.max_change_rad(p);
                if change < ATTITUDE_TOL_RAD {
                    break;
                }
            }
            set_truth(&mut ds, &self.still_spans, &att);
            let r = solve_chip_from(&ds, &w.sums, opts);
            iterations += 1;
            let next = match &r {
                Ok(c) => c.gyro.k.try_inverse().map(|ki| (ki, c.gyro.b)),
                Err(_) => None,
            };
            result = Some(r);
            prev = Some(att);
            let Some((ki, bb)) = next else { break };
            (k_inv, b) = (ki, bb);
        }
        Ok(ChipSolve {
            calibration: result.expect("at least one solve"),
            iterations,
            last_change_rad: change,
        })
    }
}

/// One chip's solve from the data's attitudes.
#[derive(Debug, Clone, PartialEq)]
pub struct ChipSolve {
    pub calibration: Result<ChipCalibration, SolveError>,
    /// Solves made while the attitudes converged.
    pub iterations: usize,
    /// How far the attitudes moved in the last iteration, rad.
    pub last_change_rad: f64,
}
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
