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
//! [`solve_recording`] reads every file once for the board mean
//! ([`scan_dir`]: the samples split over the cores in ranges, a block of
//! every chip read, checked and summed at a time) while a thread of its own
//! hashes the files ([`scan_dir_hashed`]; the hash is needed only by the
//! calibration file, so it runs beside the rest); [`detect_mean`] and
//! [`layout`] find and lay out the windows; each chip's windows are then
//! summed from its file (only their samples are read again, and nothing is
//! checked twice), and [`Layout::solve_board`] solves the chips against the
//! attitudes the board-mean gyro carries, iterated with the chips' mean
//! calibration until they no longer move.
mod attitude;
mod detect;
mod format;
mod sums;

pub use attitude::*;
pub use detect::*;
pub use format::*;
pub use sums::*;

use crate::dataset::BoardDataset;
use crate::device::ArrayConfig;
use crate::earth::Site;
use crate::kinematics::TableGeometry;
use crate::plan::{Plan, PlanError, PlanLimits, Step};
use crate::solve::{ChipCalibration, SolveError, SolveOptions};
use format::{Hashing, files, scan_files, workers};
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

/// Wall time of each phase of [`solve_recording`], s, and the CPU time
/// (user + system, every thread of the process) it took.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    /// The one pass over every file (read, check, board mean), the plan
    /// resolved beside it.
    pub read_s: f64,
    /// Finding the windows, laying them out, the first attitudes.
    pub segment_s: f64,
    /// Every chip's window sums (its windows' samples, mapped again).
    pub build_s: f64,
    /// The solves and the board's attitude propagations, every iteration.
    pub solve_s: f64,
    /// Attitude propagations made (the board's, one per iteration and the
    /// layout's first).
    pub propagations: usize,
    /// CPU time of each phase (read, segment, build, solve; every thread,
    /// the hashing beside them included), s.
    pub cpu_s: [f64; 4],
    /// The files' SHA-256 on its own thread, beside the phases: its wall
    /// and CPU time, s.
    pub hash_s: f64,
    pub hash_cpu_s: f64,
}

/// User + system CPU time of the whole process so far (every thread,
/// ended ones too), s.
pub fn process_cpu_s() -> f64 {
    // SAFETY: plain FFI call with a valid out-pointer.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return f64::NAN;
    }
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(u.ru_utime) + s(u.ru_stime)
}

/// CPU time of the calling thread so far, s.
pub fn thread_cpu_s() -> f64 {
    // SAFETY: plain FFI call with a valid out-pointer.
    let mut t: libc::timespec = unsafe { std::mem::zeroed() };
    if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) } != 0 {
        return f64::NAN;
    }
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// The wall and CPU clocks at the start of a phase.
struct Phase(std::time::Instant, f64);

impl Phase {
    fn start() -> Phase {
        Phase(std::time::Instant::now(), process_cpu_s())
    }
    /// Wall and CPU time since the start, s.
    fn end(self) -> (f64, f64) {
        (self.0.elapsed().as_secs_f64(), process_cpu_s() - self.1)
    }
}

/// An i2Nav recording solved chip by chip.
#[derive(Debug, Clone)]
pub struct RecordingSolve {
    /// The windows with the board's truth (attitudes carried with the
    /// board-mean gyro under the mean calibration); no chip's samples.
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

/// Read, recognise, check and solve an i2Nav recording: one pass over the
/// files for the board mean and the windows (their hashes made beside it),
/// every chip's windows reduced to sums, then the board solved (see the
/// module's overview). Memory: the board mean, the chips' sums and a block
/// of each file being read, never the recording.
pub fn solve_recording(
    dir: &Path,
    plan: Option<&Plan>,
    site: Site,
    heading_deg: f64,
    opts: &SolveOptions,
) -> Result<RecordingSolve, ImportError> {
    let default_plan = Plan::reference_i2nav();
    let plan = plan.unwrap_or(&default_plan);
    let t = Phase::start();
    // The plan is resolved (a search of the table's angles for every pose)
    // while the files are read and hashed; its error comes first.
    let (resolved, read) = std::thread::scope(|sc| {
        let plan_job = sc.spawn(|| reference_steps(plan, heading_deg));
        let read = files(dir).and_then(|files| {
            let hashing = Hashing::start(&files);
            Ok((scan_files(dir, &files)?, hashing))
        });
        (plan_job.join().expect("plan thread"), read)
    });
    let (table, steps) = resolved?;
    let (mean, hashing) = read?;
    let (read_s, read_cpu) = t.end();
    let t = Phase::start();
    let det = detect_mean(&mean, &steps)?;
    let mut lay = layout(&mean, &steps, &det, &table, site, &geometry())?;
    drop(mean);
    let (segment_s, segment_cpu) = t.end();
    let t = Phase::start();
    let sums = chip_sums(&lay, dir)?;
    let (build_s, build_cpu) = t.end();
    let t = Phase::start();
    let (chips, att) = lay.solve_board(&sums, opts)?;
    lay.set_attitudes(&att);
    let (solve_s, solve_cpu) = t.end();
    let window_headings_deg = lay
        .dataset
        .still
        .iter()
        .map(|w| (w.name.clone(), board_heading_deg(&w.c_n_b)))
        .collect();
    let propagations = 1 + chips.first().map_or(0, |c| c.iterations);
    let hashed = hashing.finish()?;
    Ok(RecordingSolve {
        dataset: lay.dataset,
        chips,
        file_sha256: hashed.sha256,
        window_headings_deg,
        timings: Timings {
            read_s,
            segment_s,
            build_s,
            solve_s,
            propagations,
            cpu_s: [read_cpu, segment_cpu, build_cpu, solve_cpu],
            hash_s: hashed.wall_s,
            hash_cpu_s: hashed.cpu_s,
        },
    })
}

/// Every chip's window sums from its file, the chips spread over the cores.
fn chip_sums(lay: &Layout, dir: &Path) -> Result<Vec<crate::solve::ChipSums>, ImportError> {
    let per = CHIPS.div_ceil(workers().clamp(1, CHIPS));
    let chips: Vec<usize> = (0..CHIPS).collect();
    std::thread::scope(|sc| {
        let jobs: Vec<_> = chips
            .chunks(per)
            .map(|part| {
                sc.spawn(move || {
                    part.iter()
                        .map(|&c| lay.read_chip_sums(c, &dir.join(file_name(c))))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        jobs.into_iter()
            .flat_map(|j| j.join().expect("sums thread"))
            .collect()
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
