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
    //! [`GRID_PITCH_M`] unless a geometry is given; the poses are exactly
    //! axis-aligned (the up axis the accelerometers show is vertical) and
    //! the rotation angles are the plan's. Every window's heading is carried
    //! by the gyros from the first window's ([`Layout::propagate`]), whose
    //! attitude is the plan's pose there resolved on a three-axis table at
    //! `heading_deg`: the only attitude assumed.
    //!
    //! [`solve_recording`] streams the files: [`scan_dir`] makes one pass
    //! for the board mean, [`detect_mean`] and [`layout`] find and lay out
    //! the windows, then each chip is read, cut, solved and dropped on its
    //! own, spread over the cores.

    use crate::board::{AxisMap, BoardGeometry, ChipGeometry, SignedAxis};
    use crate::dataset::{BoardDataset, ChipSeries, RotationWindow, StillWindow};
    use crate::device::{ArrayConfig, LinkCounters};
    use crate::earth::Site;
    use crate::kinematics::TableGeometry;
    use crate::plan::{Plan, PlanError, PlanLimits, Step, StepAction};
    use crate::solve::{
        ChipCalibration, ChipSums, Rails, RotationSums, SolveError, SolveOptions, WindowSums,
        solve_chip_from,
    };
    use crate::synth::SynthRun;
    use crate::timeline::Purpose;
    use nalgebra::Vector3;
    use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
    use sha2::{Digest, Sha256};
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
        /// Every motion, rotations and transitions alike: sample ranges
        /// [start, end), in time order.
        pub moves: Vec<(usize, usize)>,
    }

    /// The board-mean rate and specific force of every sample (what the
    /// windows are found from), with chip 0's time column.
    #[derive(Debug, Clone, Default, PartialEq)]
    pub struct BoardMean {
        pub dir: PathBuf,
        /// s.
        pub t_s: Vec<f64>,
        /// Board axes, deg/s.
        pub gyro_dps: Vec<Vector3<f64>>,
        /// Board axes, m/s^2.
        pub accel_mps2: Vec<Vector3<f64>>,
    }

    impl BoardMean {
        pub fn samples(&self) -> usize {
            self.t_s.len()
        }
        /// Median sample interval, s.
        pub fn period_s(&self) -> f64 {
            median_interval(&self.t_s)
        }
    }

    fn median_interval(t: &[f64]) -> f64 {
        let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        if d.is_empty() {
            return 0.005;
        }
        let mid = d.len() / 2;
        *d.select_nth_unstable_by(mid, f64::total_cmp).1
    }

    /// The board mean of a recording in memory.
    pub fn board_mean(rec: &I2navRecording) -> BoardMean {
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
        BoardMean {
            dir: rec.dir.clone(),
            t_s: rec.chips.first().map(|c| c.t_s.clone()).unwrap_or_default(),
            gyro_dps: g,
            accel_mps2: a,
        }
    }

    fn median(mut v: Vec<f64>) -> f64 {
        if v.is_empty() {
            return 0.0;
        }
        let mid = v.len() / 2;
        *v.select_nth_unstable_by(mid, f64::total_cmp).1
    }

    fn mean(v: &[Vector3<f64>]) -> Vector3<f64> {
        v.iter().sum::<Vector3<f64>>() / v.len().max(1) as f64
    }

    /// Find the windows and match them to the plan's steps (resolved on a
    /// three-axis table).
    pub fn detect(rec: &I2navRecording, steps: &[Step]) -> Result<Detection, ImportError> {
        detect_mean(&board_mean(rec), steps)
    }

    /// [`detect`] from the board mean alone.
    pub fn detect_mean(bm: &BoardMean, steps: &[Step]) -> Result<Detection, ImportError> {
        let n = bm.samples();
        if n == 0 {
            return Err(ImportError::Detection(
                "the recording holds no samples".into(),
            ));
        }
        let dt = bm.period_s();
        let (g, a) = (&bm.gyro_dps, &bm.accel_mps2);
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
        let at = |i: usize| bm.t_s[i.min(n - 1)];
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
                        TableGeometry::standard(3).c_t_b(start_angles_deg).inverse() * Vector3::z();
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
            moves: merged
                .iter()
                .filter(|r| r.moving)
                .map(|r| (r.start, r.end))
                .collect(),
        })
    }

    fn pose_up(s: &Step) -> Option<SignedAxis> {
        let StepAction::Still { angles_deg, .. } = &s.action else {
            return None;
        };
        let up = TableGeometry::standard(3).c_t_b(angles_deg).inverse() * Vector3::z();
        let ax = SignedAxis::nearest(&up);
        (up.dot(&ax.vector()) > 0.999).then_some(ax)
    }

    /// Data kept on each side of a motion when the gyros carry the attitude
    /// through it, s (inside the still runs' margins).
    pub const CARRY_MARGIN_S: f64 = 0.25;
    /// The attitudes have converged when no window's moves by more than
    /// this between two iterations, rad (10 arcsec: an Earth-rate error under
    /// 0.001 deg/h, a few thousandths of a chip's gyro-bias uncertainty).
    pub const ATTITUDE_TOL_RAD: f64 = 5e-5;
    /// Most solves per chip while the attitudes converge.
    pub const MAX_ATTITUDE_ITERATIONS: usize = 6;

    /// A motion the gyros carry the attitude through: samples [start, end)
    /// (the detected motion widened by [`CARRY_MARGIN_S`]) between the
    /// still runs `before` and `after` (indices into [`Detection::still`]).
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct Carry {
        pub start: usize,
        pub end: usize,
        pub before: usize,
        pub after: usize,
    }

    /// The windows of a recording without their samples: the dataset with
    /// every chip's series empty, where each window's samples are, and the
    /// motions the attitude is carried through.
    #[derive(Debug, Clone)]
    pub struct Layout {
        /// Windows (truth from the board mean, uncalibrated, until
        /// [`Layout::set_attitudes`]), chip series empty.
        pub dataset: BoardDataset,
        /// Sample range and source still run (index into
        /// [`Detection::still`]) of each `dataset.still` window.
        pub still_spans: Vec<(usize, usize, usize)>,
        /// Sample range of each `dataset.rotations` window, and its motion
        /// (index into `carries`).
        pub rot_spans: Vec<(usize, usize, usize)>,
        /// Every still run of the data: range and the up axis its
        /// accelerometers show, in time order.
        pub rests: Vec<(usize, usize, SignedAxis)>,
        pub carries: Vec<Carry>,
        /// The still run whose attitude is assumed (the first window's).
        pub first: usize,
        /// C_n_b of `first` (the plan's pose there, at the given heading).
        pub c0: Rotation3<f64>,
        /// Board-mean gyro over each carry's samples, deg/s.
        pub carry_gyro_mean: Vec<Vec<Vector3<f64>>>,
        /// Recording time of board time 0, s.
        pub t_origin_s: f64,
        /// Sample period, s.
        pub dt_s: f64,
    }

    /// Attitudes from the gyros: C_n_b of every still run it reached, and
    /// every rotation window's Earth-rate integral (board frame, deg).
    #[derive(Debug, Clone, PartialEq)]
    pub struct Attitudes {
        pub rest: Vec<Option<Rotation3<f64>>>,
        pub rotation_earth_deg: Vec<Vector3<f64>>,
    }

    impl Attitudes {
        /// Largest angle between the two sets' still attitudes, rad.
        pub fn max_change_rad(&self, other: &Attitudes) -> f64 {
            self.rest
                .iter()
                .zip(&other.rest)
                .filter_map(|(a, b)| Some(a.as_ref()?.angle_to(b.as_ref()?)))
                .fold(0.0, f64::max)
        }
    }

    /// The heading (deg from north, 0..360) of a board at attitude `c_n_b`:
    /// the azimuth of its first board axis that is horizontal (x, then y).
    pub fn board_heading_deg(c_n_b: &Rotation3<f64>) -> f64 {
        let x = c_n_b * Vector3::x();
        let v = if x.z.abs() < 0.7 {
            x
        } else {
            c_n_b * Vector3::y()
        };
        v.y.atan2(v.x).to_degrees().rem_euclid(360.0)
    }

    fn has_gap(t: &[f64], from: usize, to: usize, dt: f64) -> Option<usize> {
        (from + 1..to.min(t.len())).find(|&i| t[i] - t[i - 1] > 1.5 * dt)
    }

    /// Lay the windows out (see [`Layout`]) and check the gyros can follow
    /// the attitude through every motion. The truth is set from the board
    /// mean, uncalibrated (bias from the still data).
    pub fn layout(
        bm: &BoardMean,
        steps: &[Step],
        det: &Detection,
        table: &TableGeometry,
        site: Site,
        geometry: &BoardGeometry,
    ) -> Result<Layout, ImportError> {
        let n = bm.samples();
        let dt = bm.period_s();
        let t = &bm.t_s;
        let chips = geometry.len();
        // Board time: us since 1 s before the first sample.
        let t_origin = t[0] - 1.0;
        let to_us = |i: usize| ((t[i.min(n - 1)] - t_origin) * 1e6).round() as u64;
        let step_of = |idx: usize| steps.iter().find(|s| s.index == idx);
        let near = 2 * (STILL_MARGIN_S / dt) as usize + 2;
        let rot_before = |d: &DetectedStill| {
            det.rotations
                .iter()
                .find(|r| d.end <= r.start && r.start - d.end <= near)
        };
        let rot_after = |d: &DetectedStill| {
            det.rotations
                .iter()
                .find(|r| d.start >= r.end && d.start - r.end <= near)
        };
        let mut still = Vec::new();
        let mut still_spans = Vec::new();
        // The plan's attitude of each window (only the first one's is used).
        let mut plan_c_n_b = Vec::new();
        for (di, d) in det.still.iter().enumerate() {
            let (step, purpose, angles, name, c_n_b) = if let Some(s) = d.step.and_then(step_of) {
                let StepAction::Still { angles_deg, .. } = &s.action else {
                    continue;
                };
                let c = table.attitude(angles_deg);
                (s.index, Purpose::Accel, *angles_deg, s.name.clone(), c)
            } else if let Some((r, after)) = rot_before(d)
                .map(|r| (r, false))
                .or_else(|| rot_after(d).map(|r| (r, true)))
            {
                let Some(s) = step_of(r.step) else { continue };
                let StepAction::Rotation {
                    start_angles_deg,
                    board_axis,
                    board_angle_deg,
                    ..
                } = &s.action
                else {
                    continue;
                };
                let mut c = table.attitude(start_angles_deg);
                if after {
                    c *= Rotation3::new(board_axis.vector() * board_angle_deg.to_radians());
                }
                (
                    s.index,
                    Purpose::Gyro,
                    *start_angles_deg,
                    format!("{} (still at {:.1} s)", s.name, t[d.start]),
                    c,
                )
            } else {
                continue;
            };
            plan_c_n_b.push(c_n_b);
            still_spans.push((d.start, d.end, di));
            still.push(StillWindow {
                step,
                name,
                purpose,
                angles_deg: angles,
                c_n_b,
                f_centre_b_mps2: Vector3::zeros(),
                omega_b_dps: Vector3::zeros(),
                f_chip_b_mps2: vec![Vector3::zeros(); chips],
                t0_us: to_us(d.start).saturating_sub((dt * 1e6) as u64),
                t1_us: to_us(d.end - 1),
                chips: vec![ChipSeries::default(); chips],
                lost_frames: 0,
            });
        }
        let Some(first_window) = (0..still.len()).min_by_key(|&i| still_spans[i].0) else {
            return Err(ImportError::Detection(
                "the data shows no still window of the plan".into(),
            ));
        };
        let first = still_spans[first_window].2;
        let c0 = plan_c_n_b[first_window];
        let rests: Vec<(usize, usize, SignedAxis)> =
            det.still.iter().map(|d| (d.start, d.end, d.up)).collect();
        // The first window (by name) at or after a still run, for errors:
        // the window whose attitude is lost.
        let rest_name = |ri: usize| {
            (0..still_spans.len())
                .filter(|&w| still_spans[w].2 >= ri)
                .min_by_key(|&w| still_spans[w].0)
                .map(|w| format!("step {} ('{}')", still[w].step, still[w].name))
                .unwrap_or_else(|| {
                    format!(
                        "the still window at {:.1}..{:.1} s",
                        t[rests[ri].0],
                        t[rests[ri].1 - 1]
                    )
                })
        };
        // Motions between consecutive still runs; two motions with no still
        // run of ours between them are carried through as one.
        let pad = (CARRY_MARGIN_S / dt).round() as usize;
        let mut carries: Vec<Carry> = Vec::new();
        for &(ms, me) in &det.moves {
            let Some(before) = rests.iter().rposition(|r| r.1 <= ms) else {
                continue;
            };
            let Some(after) = rests.iter().position(|r| r.0 >= me) else {
                continue;
            };
            let start = ms.saturating_sub(pad).max(rests[before].1);
            let end = (me + pad).min(rests[after].0);
            match carries.last_mut() {
                Some(c) if c.before == before && c.after == after => c.end = end,
                _ => carries.push(Carry {
                    start,
                    end,
                    before,
                    after,
                }),
            }
        }
        for c in &carries {
            // From the end of the still run before to the start of the one
            // after: every sample the motion may hide in.
            if let Some(i) = has_gap(
                t,
                rests[c.before].1.saturating_sub(1),
                rests[c.after].0 + 1,
                dt,
            ) {
                return Err(ImportError::Detection(format!(
                    "samples missing at {:.3}..{:.3} s during the move at {:.1}..{:.1} s before {}: the gyros cannot follow the attitude through it (the recording is unusable from there; record the procedure again)",
                    t[i - 1],
                    t[i],
                    t[c.start],
                    t[c.end - 1],
                    rest_name(c.after)
                )));
            }
        }
        // A gap inside a still run hides a move when the board's up
        // direction differs across it.
        for (ri, r) in rests.iter().enumerate() {
            let mut from = r.0;
            while let Some(i) = has_gap(t, from, r.1, dt) {
                let w = (STILL_MARGIN_S / dt).round() as usize;
                let before = mean(&bm.accel_mps2[i.saturating_sub(w).max(r.0)..i]);
                let after = mean(&bm.accel_mps2[i..(i + w).min(r.1)]);
                if before.angle(&after).to_degrees() > 1.0 {
                    return Err(ImportError::Detection(format!(
                        "samples missing at {:.3}..{:.3} s in {}, and the board's up direction differs by {:.1} deg across the gap: it moved unseen (record the procedure again)",
                        t[i - 1],
                        t[i],
                        rest_name(ri),
                        before.angle(&after).to_degrees()
                    )));
                }
                from = i;
            }
        }
        let margin = (STILL_MARGIN_S / dt).round() as usize;
        let mut rotations = Vec::new();
        let mut rot_spans = Vec::new();
        for r in &det.rotations {
            let Some(s) = step_of(r.step) else { continue };
            let StepAction::Rotation {
                board_axis,
                board_angle_deg,
                rate_dps,
                ..
            } = &s.action
            else {
                continue;
            };
            let w0 = r.start.saturating_sub(margin);
            let w1 = (r.end + margin).min(n);
            if let Some(i) = has_gap(t, w0, w1, dt) {
                return Err(ImportError::Detection(format!(
                    "step {} ('{}'): samples missing at {:.3} s inside the rotation; its integral is unusable",
                    s.index,
                    s.name,
                    t[i - 1]
                )));
            }
            let Some(ci) = carries
                .iter()
                .position(|c| c.start <= r.start && c.end >= r.end)
            else {
                return Err(ImportError::Detection(format!(
                    "step {} ('{}'): the rotation at {:.1}..{:.1} s has no still run on both sides",
                    s.index,
                    s.name,
                    t[r.start],
                    t[r.end - 1]
                )));
            };
            rot_spans.push((w0, w1, ci));
            let e = board_axis.vector();
            rotations.push(RotationWindow {
                step: s.index,
                name: s.name.clone(),
                purpose: Purpose::Gyro,
                board_axis: *board_axis,
                board_angle_deg: *board_angle_deg,
                rate_dps: *rate_dps,
                theta_true_deg: e * *board_angle_deg,
                theta_earth_deg: Vector3::zeros(),
                t0_us: to_us(w0).saturating_sub((dt * 1e6) as u64),
                t1_us: to_us(w1 - 1),
                dt_s: dt,
                constant_rate: None,
                chips: vec![ChipSeries::default(); chips],
                lost_frames: 0,
                // Gap-free (checked above): the whole-window truth serves.
                sample_truth: Vec::new(),
                // Unknown in a recording: G is not estimated from it.
                f_integral_chip_b: Vec::new(),
            });
        }
        let carry_gyro_mean = carries
            .iter()
            .map(|c| bm.gyro_dps[c.start..c.end].to_vec())
            .collect();
        let config = ArrayConfig {
            rate_hz: (1.0 / dt).round().max(1.0) as u32,
            ..ArrayConfig::DEFAULT
        };
        let mut out = Layout {
            dataset: BoardDataset {
                serial: bm
                    .dir
                    .file_name()
                    .map_or("i2nav".into(), |s| s.to_string_lossy().into_owned()),
                geometry: geometry.clone(),
                config,
                site,
                still,
                rotations,
                counters: LinkCounters::default(),
            },
            still_spans,
            rot_spans,
            rests,
            carries,
            first,
            c0,
            carry_gyro_mean,
            t_origin_s: t_origin,
            dt_s: dt,
        };
        let att = out.propagate(&out.carry_gyro_mean, &Matrix3::identity(), &det.bias_dps)?;
        out.set_attitudes(&att);
        Ok(out)
    }

    impl Layout {
        /// Carry the attitude from the first window through every motion
        /// with the gyro samples `gyro[carry]` (deg/s) calibrated as
        /// `K^-1 (meas - b)`, the Earth's rate taken out (the NED frame
        /// turns with the Earth); at every still run the accelerometers'
        /// up axis is made exactly vertical (the heading kept).
        pub fn propagate(
            &self,
            gyro: &[Vec<Vector3<f64>>],
            k_inv: &Matrix3<f64>,
            b_dps: &Vector3<f64>,
        ) -> Result<Attitudes, ImportError> {
            let site = &self.dataset.site;
            let w_ie_n = site.earth_rate_ned_radps();
            let up_n = -Vector3::z();
            let dt = self.dt_s;
            let mut rest: Vec<Option<Rotation3<f64>>> = vec![None; self.rests.len()];
            rest[self.first] = Some(self.c0);
            let mut carried = vec![None; self.carries.len()];
            // The step of every sample is C(k+1) = E C(k) R(w_k), E the NED
            // frame's turn with the Earth over dt (about w_ie_n, fixed), so
            // C(k) = E^k P(k) with P(k) = C(0) R(w_1)..R(w_k); and since E
            // turns about w_ie_n, C(k)^T w_ie_n = P(k)^T w_ie_n. One
            // quaternion product per sample, the Earth's turn once at the end.
            let scale = k_inv * dt.to_radians();
            let bias = k_inv * b_dps * dt.to_radians();
            for (ci, c) in self.carries.iter().enumerate() {
                let Some(att0) = rest[c.before] else {
                    continue;
                };
                let mut p = UnitQuaternion::from_rotation_matrix(&att0);
                // Earth-rate integral over the motion (trapezoid), rad.
                let mut sum = Vector3::zeros();
                let mut e_prev = p.inverse_transform_vector(&w_ie_n);
                for m in &gyro[ci] {
                    let w = scale * m - bias;
                    p *= UnitQuaternion::from_scaled_axis(w);
                    let e = p.inverse_transform_vector(&w_ie_n);
                    sum += e_prev + e;
                    e_prev = e;
                }
                let earth = sum * (0.5 * dt);
                let turn = UnitQuaternion::from_scaled_axis(-w_ie_n * (dt * gyro[ci].len() as f64));
                let att = (turn * p).to_rotation_matrix();
                let up = self.rests[c.after].2;
                let seen = SignedAxis::nearest(&(att.inverse() * up_n));
                if seen != up {
                    return Err(ImportError::Detection(format!(
                        "the gyros carry board {seen} up through the move at samples {}..{}, the accelerometers show {up} up after it: the data cannot be followed through that move",
                        c.start, c.end
                    )));
                }
                let tilt = Rotation3::rotation_between(&(att * up.vector()), &up_n)
                    .unwrap_or_else(Rotation3::identity);
                rest[c.after] = Some(tilt * att);
                carried[ci] = Some(earth);
            }
            let mut rotation_earth_deg = Vec::with_capacity(self.rot_spans.len());
            for &(w0, w1, ci) in &self.rot_spans {
                let c = &self.carries[ci];
                let (Some(before), Some(after), Some(mid)) =
                    (rest[c.before], rest[c.after], carried[ci])
                else {
                    return Err(ImportError::Detection(format!(
                        "the rotation at samples {w0}..{w1} lies before the first window: its attitude is unknown"
                    )));
                };
                let pre = c.start.saturating_sub(w0) as f64 * dt;
                let post = w1.saturating_sub(c.end) as f64 * dt;
                let earth = before.inverse() * w_ie_n * pre + mid + after.inverse() * w_ie_n * post;
                rotation_earth_deg.push(earth.map(f64::to_degrees));
            }
            for &(s, e, ri) in &self.still_spans {
                if rest[ri].is_none() {
                    return Err(ImportError::Detection(format!(
                        "the still window at samples {s}..{e} lies before the first window: its attitude is unknown"
                    )));
                }
            }
            Ok(Attitudes {
                rest,
                rotation_earth_deg,
            })
        }

        /// Put the attitudes' truth into the windows.
        pub fn set_attitudes(&mut self, att: &Attitudes) {
            set_truth(&mut self.dataset, &self.still_spans, att);
        }
    }

    fn set_truth(ds: &mut BoardDataset, still_spans: &[(usize, usize, usize)], att: &Attitudes) {
        let w_ie_n = ds.site.earth_rate_ned_radps();
        let f_n = ds.site.rest_specific_force_ned_mps2();
        let positions: Vec<Vector3<f64>> = ds.geometry.chips.iter().map(|c| c.pos_m).collect();
        for (w, &(_, _, ri)) in ds.still.iter_mut().zip(still_spans) {
            let Some(c) = att.rest[ri] else { continue };
            let c_b_n = c.inverse();
            let w_b = c_b_n * w_ie_n;
            let f = c_b_n * f_n;
            w.c_n_b = c;
            w.f_centre_b_mps2 = f;
            w.omega_b_dps = w_b.map(f64::to_degrees);
            // At rest the only motion is the Earth's: its centripetal term.
            w.f_chip_b_mps2 = positions
                .iter()
                .map(|r| f + w_b.cross(&w_b.cross(r)))
                .collect();
        }
        for (w, e) in ds.rotations.iter_mut().zip(&att.rotation_earth_deg) {
            w.theta_earth_deg = *e;
            w.theta_true_deg = w.board_axis.vector() * w.board_angle_deg + e;
        }
    }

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
        fn read_chip_windows(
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

    /// Samples per read.
    const CHUNK_SAMPLES: usize = 16 * 1024;

    fn read_full(f: &mut std::fs::File, buf: &mut [u8]) -> std::io::Result<usize> {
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
    fn sample(buf: &[u8], i: usize) -> [f64; COLUMNS] {
        let s = &buf[i * SAMPLE_BYTES..(i + 1) * SAMPLE_BYTES];
        std::array::from_fn(|k| {
            f64::from_le_bytes(s[8 * k..8 * k + 8].try_into().expect("8 bytes"))
        })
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
    fn workers() -> usize {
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
            let (mut t_rest, mut g_rest, mut a_rest) =
                (&mut t_s[..], &mut gyro[..], &mut accel[..]);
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

    /// Wall time of each phase of [`solve_recording`], s.
    #[derive(Debug, Clone, Copy, Default, PartialEq)]
    pub struct Timings {
        /// The pass over every file (board mean).
        pub scan_s: f64,
        /// Finding the windows, laying them out, the first attitudes.
        pub segment_s: f64,
        /// Every chip read, built and solved (spread over the cores).
        pub chips_s: f64,
        /// Summed over the chips (CPU time of the workers): reading and
        /// hashing a chip's file into its windows...
        pub read_cpu_s: f64,
        /// ...and solving it (every attitude iteration).
        pub solve_cpu_s: f64,
    }

    /// An i2Nav recording solved chip by chip.
    #[derive(Debug, Clone)]
    pub struct RecordingSolve {
        /// The windows with the board's truth (attitudes carried with the
        /// board-mean gyro under the mean calibration); no chip's samples
        /// (each chip's were dropped after its solve).
        pub dataset: BoardDataset,
        pub chips: Vec<ChipSolve>,
        /// SHA-256 of each chip's file, chip order.
        pub file_sha256: Vec<[u8; 32]>,
        /// Heading (see [`board_heading_deg`]) of every window, deg.
        pub window_headings_deg: Vec<(String, f64)>,
        pub timings: Timings,
    }

    impl RecordingSolve {
        pub fn calibrations(&self) -> Vec<Result<ChipCalibration, SolveError>> {
            self.chips.iter().map(|c| c.calibration.clone()).collect()
        }
    }

    /// Read, recognise, check and solve an i2Nav recording streamed from
    /// its files: one pass for the board mean and the windows, then every
    /// chip on its own (read, its windows built, its attitudes carried,
    /// solved, its samples dropped), spread over the cores. Memory: the
    /// board mean and a few chips' windows, never the whole recording.
    pub fn solve_recording(
        dir: &Path,
        plan: Option<&Plan>,
        site: Site,
        heading_deg: f64,
        opts: &SolveOptions,
    ) -> Result<RecordingSolve, ImportError> {
        let default_plan = Plan::reference_i2nav();
        let plan = plan.unwrap_or(&default_plan);
        let (table, steps) = reference_steps(plan, heading_deg)?;
        let t = std::time::Instant::now();
        let bm = scan_dir(dir)?;
        let scan_s = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        let det = detect_mean(&bm, &steps)?;
        let mut lay = layout(&bm, &steps, &det, &table, site, &geometry())?;
        drop(bm);
        let segment_s = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        let next = std::sync::atomic::AtomicUsize::new(0);
        type Slot = Result<(ChipSolve, [u8; 32], f64, f64), ImportError>;
        let slots: Vec<std::sync::Mutex<Option<Slot>>> =
            (0..CHIPS).map(|_| std::sync::Mutex::new(None)).collect();
        std::thread::scope(|sc| {
            for _ in 0..workers().min(CHIPS) {
                sc.spawn(|| {
                    loop {
                        let chip = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if chip >= CHIPS {
                            break;
                        }
                        let r = (|| {
                            let t0 = std::time::Instant::now();
                            let mut h = Sha256::new();
                            let w =
                                lay.read_chip_windows(chip, &dir.join(file_name(chip)), &mut h)?;
                            let read = t0.elapsed().as_secs_f64();
                            let t1 = std::time::Instant::now();
                            let s = lay.solve_chip(&w, opts)?;
                            Ok((s, h.finalize().into(), read, t1.elapsed().as_secs_f64()))
                        })();
                        *slots[chip].lock().expect("slot") = Some(r);
                    }
                });
            }
        });
        let mut chips = Vec::with_capacity(CHIPS);
        let mut file_sha256 = Vec::with_capacity(CHIPS);
        let (mut read_cpu_s, mut solve_cpu_s) = (0.0, 0.0);
        for s in slots {
            let (c, h, r, v) = s.into_inner().expect("slot").expect("every chip ran")?;
            chips.push(c);
            file_sha256.push(h);
            read_cpu_s += r;
            solve_cpu_s += v;
        }
        let chips_s = t.elapsed().as_secs_f64();
        // The board's truth: the mean calibration of the chips solved.
        let ok: Vec<&ChipCalibration> = chips
            .iter()
            .filter_map(|c| c.calibration.as_ref().ok())
            .collect();
        if !ok.is_empty() {
            let k = ok.iter().map(|c| c.gyro.k).sum::<Matrix3<f64>>() / ok.len() as f64;
            let b = ok.iter().map(|c| c.gyro.b).sum::<Vector3<f64>>() / ok.len() as f64;
            if let Some(ki) = k.try_inverse() {
                let att = lay.propagate(&lay.carry_gyro_mean, &ki, &b)?;
                lay.set_attitudes(&att);
            }
        }
        let window_headings_deg = lay
            .dataset
            .still
            .iter()
            .map(|w| (w.name.clone(), board_heading_deg(&w.c_n_b)))
            .collect();
        Ok(RecordingSolve {
            dataset: lay.dataset,
            chips,
            file_sha256,
            window_headings_deg,
            timings: Timings {
                scan_s,
                segment_s,
                chips_s,
                read_cpu_s,
                solve_cpu_s,
            },
        })
    }

    /// The plan resolved on the three-axis table the recordings were made on.
    pub fn reference_steps(
        plan: &Plan,
        heading_deg: f64,
    ) -> Result<(TableGeometry, Vec<Step>), ImportError> {
        let mut table = TableGeometry::standard(3);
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
        let r = solve_recording(dir, Some(plan), site, heading_deg, &SolveOptions::default())?;
        let cal = r.calibrations();
        Ok((r.dataset, cal))
    }
}

pub use i2nav::{ImportError, read_dir, solve_i2nav, solve_recording, write_dir};
