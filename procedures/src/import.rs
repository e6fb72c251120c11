//! Offline data: the public i2Nav IMU-Array raw recordings.
//!
//! See [`i2nav`]: read a recording directory, find its still and rotation
//! windows from the data alone, check them against a plan, build a
//! [`BoardDataset`](crate::dataset::BoardDataset) and solve it.

pub mod i2nav {
    //! The i2Nav IMU-Array raw format: one file per chip,
    //! `ImuArray_<row>_<col>_IMU.bin` (row 1..2, col 1..8; chip index
    //! `(row-1)*8 + (col-1)`), little-endian f64, 7 columns per sample: time
    //! (s), gyro x y z (deg/s), accel x y z (m/s^2), already in board axes and
    //! physical units.
    //!
    //! Windows are found from the data: the board-mean gyro (its median, the
    //! still bias, removed) tells still from moving; a long still run is an
    //! accelerometer pose whose up axis is where the board-mean specific force
    //! points; a moving run whose integrated rate is about one board axis and
    //! as large as a plan rotation is a rotation (axis, sense and size from
    //! the integral). Every pose and rotation of the plan must be found, once,
    //! in any order (the published recordings interleave them: +Z up, the Z
    //! rotations, -Y up, the Y rotations, ...); a pose or a rotation the plan
    //! does not have is an error.
    //!
    //! Assumptions (the files carry no more): the time column is true time;
    //! every chip's axes are the board's; chips sit on a 2 x 8 grid of
    //! [`GRID_PITCH_M`] unless a geometry is given; the attitudes for the
    //! Earth-rate terms are the plan's poses resolved on a three-axis table
    //! (`ref` directions along the table's reference, whose azimuth is
    //! `heading_deg`), the rotations' attitude history follows the data's
    //! own integrated angle.

    use crate::board::{AxisMap, BoardGeometry, ChipGeometry, SignedAxis};
    use crate::dataset::{BoardDataset, ChipSeries, RotationWindow, StillWindow};
    use crate::device::{ArrayConfig, LinkCounters};
    use crate::earth::Site;
    use crate::kinematics::{TableGeometry, TableState};
    use crate::plan::{Plan, PlanError, PlanLimits, Step, StepAction};
    use crate::solve::{ChipCalibration, SolveError, solve_board};
    use crate::synth::SynthRun;
    use crate::timeline::Purpose;
    use nalgebra::Vector3;
    use std::path::{Path, PathBuf};

    /// Chips of an i2Nav array.
    pub const CHIPS: usize = 16;
    /// f64 values per sample.
    pub const COLUMNS: usize = 7;
    /// Bytes per sample.
    pub const SAMPLE_BYTES: usize = COLUMNS * 8;
    /// Assumed chip pitch of the 2 x 8 grid, m.
    pub const GRID_PITCH_M: f64 = 0.01;
    /// A board-mean rate (bias removed) above this is motion, deg/s.
    pub const MOVING_DPS: f64 = 0.5;
    /// Data kept away from motion at each end of a still run, s.
    pub const STILL_MARGIN_S: f64 = 0.5;

    /// What can go wrong reading, recognising or solving a recording.
    #[derive(Debug, Clone, PartialEq, thiserror::Error)]
    pub enum ImportError {
        #[error("reading '{path}': {detail}")]
        Io { path: PathBuf, detail: String },
        #[error("'{dir}' has no file '{file}' (chip {chip}); an i2Nav recording has all 16")]
        MissingChip {
            dir: PathBuf,
            file: String,
            chip: usize,
        },
        #[error(
            "'{path}' is {bytes} bytes long, not a multiple of {SAMPLE_BYTES} (7 little-endian f64 per sample)"
        )]
        BadLength { path: PathBuf, bytes: u64 },
        #[error("'{path}' holds no samples")]
        Empty { path: PathBuf },
        #[error("'{path}' sample {sample}: time {t_s} s does not follow {prev_s} s")]
        NonMonotonic {
            path: PathBuf,
            sample: usize,
            prev_s: f64,
            t_s: f64,
        },
        #[error("'{path}' sample {sample}: column {column} ({name}) is {value}")]
        NonFinite {
            path: PathBuf,
            sample: usize,
            column: usize,
            name: &'static str,
            value: f64,
        },
        #[error(
            "'{path}' has {samples} samples but '{first}' has {expected}; the chips are sampled together"
        )]
        SampleCount {
            path: PathBuf,
            samples: usize,
            first: PathBuf,
            expected: usize,
        },
        #[error("'{path}' sample {sample}: time {t_s} s differs from chip 0's {t0_s} s")]
        TimeMismatch {
            path: PathBuf,
            sample: usize,
            t_s: f64,
            t0_s: f64,
        },
        #[error("the recording does not follow the plan: {0}")]
        PlanMismatch(String),
        #[error("recognising windows: {0}")]
        Detection(String),
        #[error(transparent)]
        Plan(#[from] PlanError),
        #[error("a synthetic recording needs {CHIPS} chips, the run has {0}")]
        ChipCount(usize),
    }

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

    /// A run of samples [start, end) that is still or moving.
    #[derive(Debug, Clone, Copy, PartialEq)]
    struct Run {
        start: usize,
        end: usize,
        moving: bool,
    }

    /// A still window the data shows.
    #[derive(Debug, Clone, PartialEq)]
    pub struct DetectedStill {
        /// Sample range [start, end).
        pub start: usize,
        pub end: usize,
        /// Board axis the mean specific force points along.
        pub up: SignedAxis,
        /// The plan's step it was matched to (accel poses), if any.
        pub step: Option<usize>,
    }

    /// A rotation the data shows.
    #[derive(Debug, Clone, PartialEq)]
    pub struct DetectedRotation {
        /// Sample range [start, end) of the motion.
        pub start: usize,
        pub end: usize,
        /// Integrated board-mean rate over the motion (bias removed), deg.
        pub theta_deg: Vector3<f64>,
        pub axis: SignedAxis,
        /// About `axis`, deg.
        pub angle_deg: f64,
        pub step: usize,
    }

    /// What the data says, matched to the plan.
    #[derive(Debug, Clone, PartialEq)]
    pub struct Detection {
        pub still: Vec<DetectedStill>,
        pub rotations: Vec<DetectedRotation>,
        /// Board-mean gyro bias (median over the recording), deg/s.
        pub bias_dps: Vector3<f64>,
    }

    fn board_mean(rec: &I2navRecording) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
        let n = rec.samples();
        let k = rec.chips.len() as f64;
        let mut g = vec![Vector3::zeros(); n];
        let mut a = vec![Vector3::zeros(); n];
        for c in &rec.chips {
            for i in 0..n {
                g[i] += c.gyro_dps[i] / k;
                a[i] += c.accel_mps2[i] / k;
            }
        }
        (g, a)
    }

    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        if v.is_empty() { 0.0 } else { v[v.len() / 2] }
    }

    fn mean(v: &[Vector3<f64>]) -> Vector3<f64> {
        v.iter().sum::<Vector3<f64>>() / v.len().max(1) as f64
    }

    /// Find the windows and match them to the plan's steps (resolved on a
    /// three-axis table).
    pub fn detect(rec: &I2navRecording, steps: &[Step]) -> Result<Detection, ImportError> {
        let n = rec.samples();
        let dt = rec.period_s();
        let (g, a) = board_mean(rec);
        let bias = Vector3::new(
            median(g.iter().map(|v| v.x).collect()),
            median(g.iter().map(|v| v.y).collect()),
            median(g.iter().map(|v| v.z).collect()),
        );
        // Moving average over 0.2 s of the bias-free board-mean rate.
        let half = ((0.1 / dt).round() as usize).max(1);
        let mut prefix = vec![Vector3::zeros(); n + 1];
        for i in 0..n {
            prefix[i + 1] = prefix[i] + (g[i] - bias);
        }
        let moving: Vec<bool> = (0..n)
            .map(|i| {
                let lo = i.saturating_sub(half);
                let hi = (i + half + 1).min(n);
                ((prefix[hi] - prefix[lo]) / (hi - lo) as f64).norm() > MOVING_DPS
            })
            .collect();
        let mut runs: Vec<Run> = Vec::new();
        for (i, m) in moving.iter().enumerate() {
            match runs.last_mut() {
                Some(r) if r.moving == *m => r.end = i + 1,
                _ => runs.push(Run {
                    start: i,
                    end: i + 1,
                    moving: *m,
                }),
            }
        }
        // A still moment under 1 s inside a motion is part of the motion.
        let min_still = (1.0 / dt) as usize;
        let mut merged: Vec<Run> = Vec::new();
        for r in runs {
            let r = if !r.moving && r.end - r.start < min_still && r.start > 0 && r.end < n {
                Run { moving: true, ..r }
            } else {
                r
            };
            match merged.last_mut() {
                Some(l) if l.moving == r.moving => l.end = r.end,
                _ => merged.push(r),
            }
        }
        let accel_steps: Vec<&Step> = steps
            .iter()
            .filter(|s| s.purpose == Purpose::Accel)
            .collect();
        let rot_steps: Vec<(&Step, Vector3<f64>)> = steps
            .iter()
            .filter(|s| s.purpose == Purpose::Gyro)
            .filter_map(|s| match &s.action {
                StepAction::Rotation {
                    board_axis,
                    board_angle_deg,
                    ..
                } => Some((s, board_axis.vector() * *board_angle_deg)),
                _ => None,
            })
            .collect();
        let min_rot = rot_steps
            .iter()
            .map(|(_, v)| v.norm())
            .fold(f64::INFINITY, f64::min);
        let dwell = accel_steps
            .iter()
            .filter_map(|s| match s.action {
                StepAction::Still { dwell_s, .. } => Some(dwell_s),
                _ => None,
            })
            .fold(f64::INFINITY, f64::min);
        let margin = (STILL_MARGIN_S / dt).round() as usize;
        let at = |i: usize| rec.chips[0].t_s[i.min(n - 1)];
        let mut still = Vec::new();
        let mut rotations = Vec::new();
        // The plan's steps each match one window of the data, in any order
        // (the recordings interleave poses and rotations).
        let mut pose_done = vec![false; accel_steps.len()];
        let mut rot_done = vec![false; rot_steps.len()];
        let rotation_ups: Vec<SignedAxis> = steps
            .iter()
            .filter_map(|s| match &s.action {
                StepAction::Rotation {
                    start_angles_deg, ..
                } => {
                    let up =
                        TableGeometry::rtc3(3).c_t_b(start_angles_deg).inverse() * Vector3::z();
                    Some(SignedAxis::nearest(&up))
                }
                _ => None,
            })
            .collect();
        for (ri, r) in merged.iter().enumerate() {
            if !r.moving {
                if r.end - r.start <= 2 * margin + 1 {
                    continue;
                }
                let (s0, s1) = (r.start + margin, r.end - margin);
                let f = mean(&a[s0..s1]);
                let up = SignedAxis::nearest(&f);
                let long = (r.end - r.start) as f64 * dt >= 0.8 * dwell;
                let mut step = None;
                if long {
                    if f.normalize().dot(&up.vector()) < 0.99 {
                        return Err(ImportError::Detection(format!(
                            "the still window at {:.1}..{:.1} s has no axis up (mean specific force {:.3?} m/s^2)",
                            at(s0),
                            at(s1),
                            f.as_slice()
                        )));
                    }
                    let free = (0..accel_steps.len())
                        .find(|&i| !pose_done[i] && pose_up(accel_steps[i]) == Some(up));
                    if let Some(i) = free {
                        pose_done[i] = true;
                        step = Some(accel_steps[i].index);
                    } else if !accel_steps.iter().any(|s| pose_up(s) == Some(up))
                        && !rotation_ups.contains(&up)
                    {
                        return Err(ImportError::PlanMismatch(format!(
                            "the still window at {:.1}..{:.1} s has board {up} up; the plan has no such pose (its poses: {})",
                            at(s0),
                            at(s1),
                            accel_steps
                                .iter()
                                .map(|s| s.name.as_str())
                                .collect::<Vec<_>>()
                                .join("; ")
                        )));
                    }
                }
                still.push(DetectedStill {
                    start: s0,
                    end: s1,
                    up,
                    step,
                });
                continue;
            }
            // A motion: its integral, the bias from the still runs beside it.
            let neighbours: Vec<&Run> = [ri.checked_sub(1), Some(ri + 1)]
                .into_iter()
                .flatten()
                .filter_map(|j| merged.get(j))
                .collect();
            let local_bias = if neighbours.is_empty() {
                bias
            } else {
                neighbours
                    .iter()
                    .map(|nr| mean(&g[nr.start..nr.end]))
                    .sum::<Vector3<f64>>()
                    / neighbours.len() as f64
            };
            let theta: Vector3<f64> = g[r.start..r.end]
                .iter()
                .map(|v| v - local_bias)
                .sum::<Vector3<f64>>()
                * dt;
            let axis = SignedAxis::nearest(&theta);
            let about = theta[axis.axis].abs();
            let single_axis = about > 0.98 * theta.norm();
            let rotation_like = single_axis && theta.norm() >= 0.8 * min_rot;
            if !rotation_like {
                continue;
            }
            let matched = (0..rot_steps.len()).find(|&i| {
                let v = rot_steps[i].1;
                !rot_done[i] && (theta - v).norm() <= 0.05 * v.norm() + 5.0
            });
            let Some(i) = matched else {
                if rot_done.iter().all(|d| *d) {
                    // Beyond the calibration (a verification drive): not ours.
                    continue;
                }
                return Err(ImportError::PlanMismatch(format!(
                    "the motion at {:.1}..{:.1} s turned {:+.1} deg about board +{}; the plan has no such rotation left (remaining: {})",
                    at(r.start),
                    at(r.end),
                    theta[axis.axis],
                    axis.letter(),
                    rot_steps
                        .iter()
                        .zip(&rot_done)
                        .filter(|(_, d)| !**d)
                        .map(|((s, _), _)| s.name.as_str())
                        .collect::<Vec<_>>()
                        .join("; ")
                )));
            };
            let want = rot_steps[i].0;
            let before_still = ri > 0 && !merged[ri - 1].moving;
            let after_still = merged.get(ri + 1).is_some_and(|x| !x.moving);
            if !(before_still && after_still) {
                return Err(ImportError::Detection(format!(
                    "the rotation at {:.1}..{:.1} s does not start and end at rest inside the recording",
                    at(r.start),
                    at(r.end)
                )));
            }
            rot_done[i] = true;
            rotations.push(DetectedRotation {
                start: r.start,
                end: r.end,
                theta_deg: theta,
                axis,
                angle_deg: theta[axis.axis].abs(),
                step: want.index,
            });
        }
        let missing: Vec<&str> = accel_steps
            .iter()
            .zip(&pose_done)
            .filter(|(_, d)| !**d)
            .map(|(s, _)| s.name.as_str())
            .chain(
                rot_steps
                    .iter()
                    .zip(&rot_done)
                    .filter(|(_, d)| !**d)
                    .map(|((s, _), _)| s.name.as_str()),
            )
            .collect();
        if !missing.is_empty() {
            return Err(ImportError::PlanMismatch(format!(
                "the data shows no window for the plan's steps {}",
                missing.join("; ")
            )));
        }
        Ok(Detection {
            still,
            rotations,
            bias_dps: bias,
        })
    }

    fn pose_up(s: &Step) -> Option<SignedAxis> {
        let StepAction::Still { angles_deg, .. } = &s.action else {
            return None;
        };
        let up = TableGeometry::rtc3(3).c_t_b(angles_deg).inverse() * Vector3::z();
        let ax = SignedAxis::nearest(&up);
        (up.dot(&ax.vector()) > 0.999).then_some(ax)
    }

    fn series(rec: &I2navRecording, start: usize, end: usize, t_origin: f64) -> Vec<ChipSeries> {
        rec.chips
            .iter()
            .map(|c| ChipSeries {
                t_us: c.t_s[start..end]
                    .iter()
                    .map(|t| ((t - t_origin) * 1e6).round() as u64)
                    .collect(),
                accel_mps2: c.accel_mps2[start..end].to_vec(),
                gyro_dps: c.gyro_dps[start..end].to_vec(),
                temp_c: Vec::new(),
                invalid: 0,
                saturated: 0,
            })
            .collect()
    }

    /// Build the dataset from a recording and its detection.
    pub fn build_dataset(
        rec: &I2navRecording,
        steps: &[Step],
        det: &Detection,
        table: &TableGeometry,
        site: Site,
        geometry: &BoardGeometry,
    ) -> Result<BoardDataset, ImportError> {
        let n = rec.samples();
        let dt = rec.period_s();
        let t = &rec.chips[0].t_s;
        // Board time: us since 1 s before the first sample.
        let t_origin = t[0] - 1.0;
        let to_us = |i: usize| ((t[i.min(n - 1)] - t_origin) * 1e6).round() as u64;
        let positions: Vec<Vector3<f64>> = geometry.chips.iter().map(|c| c.pos_m).collect();
        let step_of = |idx: usize| steps.iter().find(|s| s.index == idx);
        let mut still = Vec::new();
        // Still windows: matched accel poses with their plan attitude; the
        // other still runs next to a rotation take the rotation's.
        let rot_for_still = |d: &DetectedStill| {
            det.rotations
                .iter()
                .find(|r| {
                    d.end <= r.start && r.start - d.end <= 2 * (STILL_MARGIN_S / dt) as usize + 2
                })
                .or_else(|| {
                    det.rotations.iter().find(|r| {
                        d.start >= r.end
                            && d.start - r.end <= 2 * (STILL_MARGIN_S / dt) as usize + 2
                    })
                })
        };
        for d in &det.still {
            let (step, purpose, angles, name) = if let Some(s) = d.step.and_then(step_of) {
                let StepAction::Still { angles_deg, .. } = &s.action else {
                    continue;
                };
                (s.index, Purpose::Accel, *angles_deg, s.name.clone())
            } else if let Some(r) = rot_for_still(d) {
                let Some(s) = step_of(r.step) else { continue };
                let StepAction::Rotation {
                    start_angles_deg, ..
                } = &s.action
                else {
                    continue;
                };
                (
                    s.index,
                    Purpose::Gyro,
                    *start_angles_deg,
                    format!("{} (still at {:.1} s)", s.name, t[d.start]),
                )
            } else {
                continue;
            };
            let m = table.motion(&TableState::at_rest(angles), &site);
            still.push(StillWindow {
                step,
                name,
                purpose,
                angles_deg: angles,
                c_n_b: m.c_n_b,
                f_centre_b_mps2: m.f_centre_b,
                omega_b_dps: m.omega_ib_b_dps(),
                f_chip_b_mps2: positions.iter().map(|r| m.specific_force_at(r)).collect(),
                t0_us: to_us(d.start).saturating_sub((dt * 1e6) as u64),
                t1_us: to_us(d.end - 1),
                chips: series(rec, d.start, d.end, t_origin),
                lost_frames: 0,
            });
        }
        let (g, _) = board_mean(rec);
        let margin = (STILL_MARGIN_S / dt).round() as usize;
        let w_ie_n = site.earth_rate_ned_radps();
        let mut rotations = Vec::new();
        for r in &det.rotations {
            let Some(s) = step_of(r.step) else { continue };
            let StepAction::Rotation {
                board_axis,
                table_axis,
                table_angle_deg,
                board_angle_deg,
                rate_dps,
                start_angles_deg,
                ..
            } = &s.action
            else {
                continue;
            };
            let w0 = r.start.saturating_sub(margin);
            let w1 = (r.end + margin).min(n);
            if let Some(i) = (w0 + 1..w1).find(|&i| t[i] - t[i - 1] > 1.5 * dt) {
                return Err(ImportError::Detection(format!(
                    "step {} ('{}'): samples missing at {:.3} s inside the rotation; its integral is unusable",
                    s.index,
                    s.name,
                    t[i - 1]
                )));
            }
            // Attitude history: the data's own angle about the axis, scaled
            // to the commanded total (the table is the accurate reference).
            let bias =
                mean(&g[w0..r.start.max(w0 + 1)]) * 0.5 + mean(&g[r.end.min(w1 - 1)..w1]) * 0.5;
            let e = board_axis.vector();
            let mut angle = Vec::with_capacity(w1 - w0);
            let mut acc = 0.0;
            for v in &g[w0..w1] {
                acc += (v - bias).dot(&e) * dt;
                angle.push(acc);
            }
            let scale = if acc.abs() > 1.0 {
                board_angle_deg / acc
            } else {
                1.0
            };
            let k = *table_axis as usize - 1;
            let table_per_board = table_angle_deg / board_angle_deg;
            // Each sample's rate is the mean over the interval ending at its
            // time: integrate the Earth's rate at the interval midpoints.
            let mut earth = Vector3::zeros();
            let mut prev = 0.0;
            for a in angle.iter() {
                let mid = 0.5 * (prev + a) * scale;
                prev = *a;
                let mut pos = *start_angles_deg;
                pos[k] += mid * table_per_board;
                earth += table.attitude(&pos).inverse() * w_ie_n * dt;
            }
            let theta_earth_deg = earth.map(f64::to_degrees);
            rotations.push(RotationWindow {
                step: s.index,
                name: s.name.clone(),
                purpose: Purpose::Gyro,
                board_axis: *board_axis,
                board_angle_deg: *board_angle_deg,
                rate_dps: *rate_dps,
                theta_true_deg: e * *board_angle_deg + theta_earth_deg,
                theta_earth_deg,
                t0_us: to_us(w0).saturating_sub((dt * 1e6) as u64),
                t1_us: to_us(w1 - 1),
                dt_s: dt,
                constant_rate: None,
                chips: series(rec, w0, w1, t_origin),
                lost_frames: 0,
                // Gap-free (checked above): the whole-window truth serves.
                sample_truth: Vec::new(),
                f_integral_chip_b: Vec::new(),
            });
        }
        let config = ArrayConfig {
            rate_hz: (1.0 / dt).round().max(1.0) as u32,
            ..ArrayConfig::DEFAULT
        };
        Ok(BoardDataset {
            serial: rec
                .dir
                .file_name()
                .map_or("i2nav".into(), |s| s.to_string_lossy().into_owned()),
            geometry: geometry.clone(),
            config,
            site,
            still,
            rotations,
            counters: LinkCounters::default(),
        })
    }

    /// The plan resolved on the three-axis table the recordings were made on.
    pub fn reference_steps(
        plan: &Plan,
        heading_deg: f64,
    ) -> Result<(TableGeometry, Vec<Step>), ImportError> {
        let mut table = TableGeometry::rtc3(3);
        table.heading_deg = heading_deg;
        let steps = plan.resolve(
            &table,
            &PlanLimits {
                table: None,
                gyro_fs_dps: ArrayConfig::DEFAULT.gyro_fs_dps,
            },
        )?;
        Ok((table, steps))
    }

    /// Read, recognise, check and solve an i2Nav recording (`plan` defaults
    /// to [`Plan::reference_i2nav`]).
    pub fn solve_i2nav(
        dir: &Path,
        plan: Option<&Plan>,
        site: Site,
        heading_deg: f64,
    ) -> Result<(BoardDataset, Vec<Result<ChipCalibration, SolveError>>), ImportError> {
        let default_plan = Plan::reference_i2nav();
        let plan = plan.unwrap_or(&default_plan);
        let rec = read_dir(dir)?;
        let (table, steps) = reference_steps(plan, heading_deg)?;
        let det = detect(&rec, &steps)?;
        let ds = build_dataset(&rec, &steps, &det, &table, site, &geometry())?;
        let cal = solve_board(&ds);
        Ok((ds, cal))
    }
}

pub use i2nav::{ImportError, read_dir, solve_i2nav, write_dir};
