//! After the steps: cut every board's capture into windows and solve every
//! chip once the calibration steps are done ([`solve_stage`], which writes
//! each board's solved calibration into the run directory before the
//! verification drive); then apply that file to the verification drive and
//! write the calibration files and the reports ([`finish_run`]). Everything
//! here works from the run directory alone, so `station report` and `station
//! resume` reach the same results.
//!
//! The solve and the finish keep no sample: each board's captures are read
//! once for every window's sums, and the finish reads them once more for the
//! verification steps and the step of the Allan record only, checking each
//! window as it is cut ([`reports::verify::VerifyStream`]) and dropping its
//! samples with its step.
//!
//! Must not: talk to a device.

use crate::session::capture::{BoardCaptures, BoardInput, others};
use crate::session::events::{BoardResult, ChipResult, RunResults, SolvedBoard, UiEvent};
use crate::session::motion_check::check_board;
use crate::session::rundir::{BoardEntry, Manifest, RunDir, TimelineLine, accepted_records};
use anyhow::{Context, Result, anyhow, bail};
use procedures::dataset::{self, BoardDataset};
use procedures::device::BoardIdentity;
use procedures::solve::{self, ChipCalibration};
use procedures::timeline::{Purpose, StepKind, StepRecord};
use reports::calfile::{CalibrationFile, CalibrationMeta, CaptureSection, StationSection};
use reports::verify::{BoardVerification, VerifyStream};
use std::path::{Path, PathBuf};
use tokio::sync::mpsc;

/// A board's data from the run directory.
pub struct BoardData {
    pub entry: BoardEntry,
    /// Every window with its truth; the samples are kept only where a
    /// caller asked for them ([`board_dataset`]: the verification windows):
    /// the solve reads `sums`.
    pub dataset: BoardDataset,
    /// Per chip, its samples of every window reduced to sums.
    pub sums: Vec<solve::ChipSums>,
    pub capture_sha256: String,
    pub capture_files: Vec<String>,
}

/// Cut one board's captures into windows: the accepted steps of the
/// timeline `lines` (every other attempt's marks still number the pulses).
/// The captures are streamed step by step ([`BoardCaptures`]) and each
/// chip's samples reduced to window sums at once, so memory holds one
/// step's frames and samples and the verification windows, never the run's
/// frames or samples.
pub fn board_dataset(
    run_dir: &RunDir,
    manifest: &Manifest,
    lines: &[crate::session::rundir::TimelineLine],
    b: usize,
) -> Result<BoardData> {
    BoardCut::open(run_dir, manifest, lines, b)?.data(manifest, b, Keep::Verify)
}

/// What a cut keeps of the windows' samples besides their sums.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Keep {
    /// Nothing: the reports read the samples in a second read
    /// ([`BoardCut::verify`]).
    Nothing,
    /// The verification windows' (for a caller that verifies from the
    /// dataset).
    Verify,
}

/// One board's captures after their first read (hashed, counted, the
/// clock's anchors kept), with the run's steps to cut from them.
struct BoardCut {
    captures: BoardCaptures,
    board: BoardInput,
    /// The accepted records of the run.
    records: Vec<StepRecord>,
    /// Every record of the run: their marks number the pulses.
    all: Vec<StepRecord>,
}

impl BoardCut {
    fn open(
        run_dir: &RunDir,
        manifest: &Manifest,
        lines: &[crate::session::rundir::TimelineLine],
        b: usize,
    ) -> Result<Self> {
        let captures = BoardCaptures::of_board(run_dir, manifest, b)?;
        let board = BoardInput::of(manifest, b, captures.counters)?;
        Ok(BoardCut {
            captures,
            board,
            records: accepted_records(lines),
            all: lines.iter().map(|l| l.record.clone()).collect(),
        })
    }

    /// The accepted steps that have windows, in run order.
    fn steps(&self) -> Vec<&StepRecord> {
        self.records
            .iter()
            .filter(|r| !matches!(r.kind, StepKind::Operator { .. } | StepKind::Chamber { .. }))
            .collect()
    }

    /// Cut each of `steps` alone, with its samples: `f(position in steps,
    /// its windows)`, in the order the captures hold them.
    fn cut(
        &self,
        steps: &[&StepRecord],
        f: &mut dyn FnMut(usize, BoardDataset) -> Result<()>,
    ) -> Result<()> {
        self.captures
            .for_each_step(steps, &self.all, &mut |pos, r, sessions| {
                let others = others(&self.all, r);
                let step =
                    dataset::build(&self.board.input(std::slice::from_ref(r), &others, sessions))
                        .map_err(|e| anyhow!("board {}: {e}", self.board.serial))?;
                f(pos, step)
            })
    }

    /// Every window of the run, each chip's samples reduced to sums, and
    /// the samples `keep` says.
    fn data(&self, manifest: &Manifest, b: usize, keep: Keep) -> Result<BoardData> {
        let steps = self.steps();
        let chips = self.board.geometry.len();
        let mut kept = Kept::new(steps.len(), keep);
        self.cut(&steps, &mut |pos, step| {
            kept.take(pos, step, chips);
            Ok(())
        })?;
        let (dataset, sums) = match kept.assemble() {
            Some(d) => d,
            // No step to cut: the full build (over the clock's anchors) says why.
            None => {
                let sessions = self.captures.anchor_sessions();
                let ds = dataset::build(&self.board.input(&self.records, &[], &sessions))
                    .map_err(|e| anyhow!("board {}: {e}", self.board.serial))?;
                let sums = (0..chips).map(|c| solve::ChipSums::of(&ds, c)).collect();
                (ds, sums)
            }
        };
        Ok(BoardData {
            entry: manifest.boards[b].clone(),
            dataset,
            sums,
            capture_sha256: self.captures.sha256.clone(),
            capture_files: self.captures.files.clone(),
        })
    }

    /// The reports' read of the samples, once `ds` (the windows, from
    /// [`BoardCut::data`]) is solved into `cals`: the verification steps and
    /// the step holding the Allan record ([`allan_record`]) cut again one at
    /// a time, each verification window checked as it comes
    /// ([`reports::verify::VerifyStream`]: a few numbers kept a window) and
    /// the Allan analysis made on its window, every sample dropped with its
    /// step.
    fn verify(
        &self,
        ds: &BoardDataset,
        cals: &[ChipCal],
        limits: &reports::verify::VerifyLimits,
    ) -> Result<(BoardVerification, Option<reports::allan::BoardAllan>)> {
        let record = allan_record(ds);
        let steps: Vec<&StepRecord> = self
            .steps()
            .into_iter()
            .filter(|r| r.purpose == Purpose::Verify || record.is_some_and(|(i, _)| i == r.index))
            .collect();
        let mut stream = VerifyStream::of_calibrations(&ds.geometry, cals, limits);
        let comps: Vec<_> = cals
            .iter()
            .map(|c| {
                c.as_ref()
                    .ok()
                    .and_then(|c| procedures::fusion::Compensator::new(c).ok())
            })
            .collect();
        let mut allan = None;
        self.cut(&steps, &mut |pos, step| {
            stream.add(pos, &step);
            if let Some(w) = step
                .still
                .iter()
                .find(|w| w.purpose == Purpose::Accel && record == Some((w.step, w.t0_us)))
            {
                allan =
                    reports::allan::board_allan(w, &ds.geometry, &comps, ds.config.period_s()).ok();
            }
            Ok(())
        })?;
        Ok((stream.finish(), allan))
    }
}

/// The steps' windows as they are cut, in whatever order the captures hold
/// them, with each chip's sums; a window keeps its samples only where
/// `keep` says.
struct Kept {
    /// By the step's position in the run.
    steps: Vec<Option<(BoardDataset, Vec<solve::ChipSums>)>>,
    keep: Keep,
}

impl Kept {
    fn new(steps: usize, keep: Keep) -> Self {
        Kept {
            steps: (0..steps).map(|_| None).collect(),
            keep,
        }
    }

    fn take(&mut self, pos: usize, mut step: BoardDataset, chips: usize) {
        let sums = (0..chips).map(|c| solve::ChipSums::of(&step, c)).collect();
        let dropped = |p: Purpose| !(self.keep == Keep::Verify && p == Purpose::Verify);
        for w in step.still.iter_mut().filter(|w| dropped(w.purpose)) {
            w.chips.iter_mut().for_each(|c| *c = Default::default());
        }
        for w in step.rotations.iter_mut().filter(|w| dropped(w.purpose)) {
            w.chips.iter_mut().for_each(|c| *c = Default::default());
            w.sample_truth = Vec::new();
        }
        self.steps[pos] = Some((step, sums));
    }

    /// The board's dataset and sums, steps in run order; `None` without a step.
    fn assemble(self) -> Option<(BoardDataset, Vec<solve::ChipSums>)> {
        let mut out: Option<(BoardDataset, Vec<solve::ChipSums>)> = None;
        for (step, sums) in self.steps.into_iter().flatten() {
            match out.as_mut() {
                None => out = Some((step, sums)),
                Some((ds, all)) => {
                    ds.still.extend(step.still);
                    ds.rotations.extend(step.rotations);
                    for (a, s) in all.iter_mut().zip(sums) {
                        a.still.extend(s.still);
                        a.rotations.extend(s.rotations);
                    }
                }
            }
        }
        out
    }
}

/// A chip's calibration, or why it has none.
pub type ChipCal = std::result::Result<ChipCalibration, String>;

/// Each board's solved calibration waits in its directory of the run for the
/// verification drive that applies it.
pub const SOLVED_FILE: &str = "solved.toml";

/// Solve every chip of a board, saying so.
pub fn solve_board(data: &BoardData, ui: &mpsc::Sender<UiEvent>) -> Vec<ChipCal> {
    let _ = ui.try_send(UiEvent::Log(format!(
        "board {}: solving {} chips",
        data.entry.serial,
        data.dataset.geometry.len()
    )));
    let opts = solve::SolveOptions::default();
    data.sums
        .iter()
        .map(|s| solve::solve_chip_from(&data.dataset, s, &opts).map_err(|e| e.to_string()))
        .collect()
}

fn solved_path(run_dir: &RunDir, serial: &str) -> PathBuf {
    run_dir.board_dir(serial).join(SOLVED_FILE)
}

/// The board's solved calibration, if the solve stage wrote one.
fn load_solved(run_dir: &RunDir, serial: &str) -> Result<Option<CalibrationFile>> {
    let path = solved_path(run_dir, serial);
    if !path.exists() {
        return Ok(None);
    }
    let what = format!("the solved calibration of board {serial}");
    load_board_calibration(&path, serial, &what).map(Some)
}

/// A calibration file the run wrote for board `serial` (`what` names it in
/// the errors): damaged, or another board's, it is refused with what to do.
pub fn load_board_calibration(path: &Path, serial: &str, what: &str) -> Result<CalibrationFile> {
    let file = reports::calfile::load(path).map_err(|e| {
        anyhow!("{e}").context(format!(
            "{what} is damaged; delete '{}' to solve it again from the captures",
            path.display()
        ))
    })?;
    if file.board.serial != serial {
        bail!(
            "'{}' is for board {}, not {serial}; delete it to solve again",
            path.display(),
            file.board.serial
        );
    }
    Ok(file)
}

pub fn calibration_meta(manifest: &Manifest, data: &BoardData, time_utc: &str) -> CalibrationMeta {
    let identity = BoardIdentity {
        model: data.entry.model.clone(),
        serial: data.entry.serial.clone(),
        firmware: data.entry.firmware.clone(),
        chips: data.dataset.geometry.len(),
        part: data.entry.part.clone(),
    };
    CalibrationMeta {
        board: (&identity).into(),
        station: StationSection {
            id: manifest.station_id.clone(),
            software_version: manifest.software_version.clone(),
            operator: manifest.operator.clone(),
            time_utc: time_utc.to_string(),
        },
        site: manifest.config.site,
        plan: manifest.config.plan.clone(),
        capture: CaptureSection {
            file: data.capture_files.join(", "),
            sha256: data.capture_sha256.clone(),
        },
    }
}

/// Give the allocator's free pages back to the system before a cut's peak.
/// The run's tasks allocate and free on tokio's worker threads, and glibc
/// keeps what each thread freed in that thread's arena: a 1-board run of the
/// reference plan peaked at 155 MiB resident with the heap's own peak at
/// 88 MB, and at 98 MiB with `MALLOC_ARENA_MAX=1`. Trimmed, the cut's peak
/// is its own.
fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only walks the allocator's own free lists.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Once every calibration step is accepted: solve every board from its
/// captures and write `<run>/<serial>/solved.toml` (a sealed calibration
/// file whose verdict says it is not verified yet), which the verification
/// drive then applies. A board already solved in this run (a resume after the
/// solve) keeps its file.
pub fn solve_stage(run_dir: &RunDir, ui: &mpsc::Sender<UiEvent>) -> Result<Vec<SolvedBoard>> {
    release_freed_memory();
    let manifest = run_dir.read_manifest()?;
    let lines = run_dir.read_timeline()?;
    let mut out = Vec::new();
    for (b, entry) in manifest.boards.iter().enumerate() {
        let serial = &entry.serial;
        let path = solved_path(run_dir, serial);
        let file = match load_solved(run_dir, serial)? {
            Some(f) => f,
            None => {
                let data = BoardCut::open(run_dir, &manifest, &lines, b)?.data(
                    &manifest,
                    b,
                    Keep::Nothing,
                )?;
                let cals = solve_board(&data, ui);
                let pending = BoardVerification::pending(
                    &manifest.config.limits,
                    "the verification drive applies this file next",
                );
                let meta = calibration_meta(&manifest, &data, &reports::utc_now());
                let file = CalibrationFile::assemble(meta, &data.dataset.geometry, &cals, &pending)
                    .map_err(|e| anyhow!("board {serial}: {e}"))?;
                std::fs::create_dir_all(run_dir.board_dir(serial)).with_context(|| {
                    format!("cannot create '{}'", run_dir.board_dir(serial).display())
                })?;
                crate::session::rundir::write_atomic(
                    &path,
                    file.to_toml().map_err(|e| anyhow!("{e}"))?.as_bytes(),
                )?;
                file
            }
        };
        out.push(solved_board(serial, &path, &file, "not calibrated"));
    }
    Ok(out)
}

/// What the solve stage says of a board's solved file: its chips, and
/// each chip left without a calibration (`missing`: how the failure reads,
/// e.g. "not calibrated") with the reason the file records.
pub fn solved_board(
    serial: &str,
    path: &std::path::Path,
    file: &CalibrationFile,
    missing: &str,
) -> SolvedBoard {
    let failures: Vec<String> = file
        .chip
        .iter()
        .filter(|c| !c.calibrated)
        .map(|c| {
            format!(
                "board {serial}: chip {} {missing}: {}",
                c.index,
                c.failure.as_deref().unwrap_or("no reason recorded")
            )
        })
        .collect();
    SolvedBoard {
        serial: serial.to_string(),
        file: path.display().to_string(),
        chips: file.chip.len(),
        solved: file.chip.len() - failures.len(),
        failures,
    }
}

/// One chip's result for the screens: its calibration and its verification.
pub fn chip_result(
    c: &ChipCal,
    v: Option<&reports::verify::ChipVerification>,
    index: usize,
) -> ChipResult {
    let (pass, reason) = match (c, v) {
        (Err(e), _) => (false, Some(e.to_string())),
        (Ok(_), Some(v)) => (v.verdict.pass, v.verdict.failures.first().cloned()),
        (Ok(_), None) => (false, Some("not verified".into())),
    };
    let mut r = ChipResult {
        index,
        pass,
        reason,
        accel_scale_ppm: [0.0; 3],
        accel_misalign_mrad: [0.0; 3],
        gyro_scale_ppm: [0.0; 3],
        gyro_misalign_mrad: [0.0; 3],
        accel_resid_mg: 0.0,
        gyro_resid_dps: 0.0,
    };
    if let Ok(c) = c {
        r.accel_scale_ppm = c.accel.decomposition.scale_ppm.into();
        r.accel_misalign_mrad = c.accel.decomposition.misalignment_mrad.into();
        r.gyro_scale_ppm = c.gyro.decomposition.scale_ppm.into();
        r.gyro_misalign_mrad = c.gyro.decomposition.misalignment_mrad.into();
        r.accel_resid_mg = c.accel.residual_rms.max() / 9.80665e-3;
        r.gyro_resid_dps = c.gyro.residual_rms.max();
    }
    r
}

/// The notes of a run's repeated steps, one line each.
pub fn repeated_notes(lines: &[TimelineLine]) -> Vec<String> {
    lines
        .iter()
        .filter(|l| !l.accepted)
        .map(|l| {
            format!(
                "step '{}' attempt {} repeated: {}",
                l.record.name,
                l.record.attempt,
                l.reason.clone().unwrap_or_default()
            )
        })
        .collect()
}

/// A report rebuilt from a run that stopped in its verification drive
/// judges only what was driven: never a pass on part of the drive
/// (`planned`: the drive's steps that move the table).
pub fn judge_drive(v: &mut BoardVerification, records: &[StepRecord], planned: usize) {
    let driven = records
        .iter()
        .filter(|r| {
            r.purpose == Purpose::Verify
                && !matches!(r.kind, StepKind::Operator { .. } | StepKind::Chamber { .. })
        })
        .count();
    if driven < planned {
        v.verdict.pass = false;
        v.verdict.failures.push(format!(
            "board: the verification drive is incomplete ({driven} of {planned} steps driven); resume the run to finish it"
        ));
    }
}

/// A finished board for the screens: its verdict, files and chips.
pub fn board_result(
    serial: &str,
    v: &BoardVerification,
    written: Option<reports::calfile::WrittenCalibration>,
    paths: &reports::report::ReportPaths,
    cals: &[ChipCal],
    counters: procedures::device::LinkCounters,
    motion: Option<reports::report::MotionWorst>,
) -> BoardResult {
    BoardResult {
        serial: serial.to_string(),
        pass: v.verdict.pass,
        failures: v.verdict.failures.clone(),
        calibration_file: written.map(|w| w.latest.unwrap_or(w.path).display().to_string()),
        report_files: vec![
            paths.html.display().to_string(),
            paths.markdown.display().to_string(),
            paths.json.display().to_string(),
        ],
        chips: (0..cals.len())
            .map(|i| {
                let found = v.chips.iter().find(|v| v.index == Some(i));
                chip_result(&cals[i], found, i)
            })
            .collect(),
        counters,
        motion,
    }
}

/// Solve, verify and write everything for every board of a finished run.
/// `write_calibrations = false` only rebuilds the reports.
pub fn finish_run(
    run_dir: &RunDir,
    out_dir: &Path,
    ui: &mpsc::Sender<UiEvent>,
    write_calibrations: bool,
) -> Result<RunResults> {
    release_freed_memory();
    let manifest = run_dir.read_manifest()?;
    let lines = run_dir.read_timeline()?;
    let records = accepted_records(&lines);
    let notes = repeated_notes(&lines);
    let finished_utc = reports::utc_now();
    let mut boards = Vec::new();
    for b in 0..manifest.boards.len() {
        let cut = BoardCut::open(run_dir, &manifest, &lines, b)?;
        let data = cut.data(&manifest, b, Keep::Nothing)?;
        let serial = data.entry.serial.clone();
        // The verification applies the calibration as it was written before
        // the drive; a run that never reached the solve stage is solved now.
        let cals: Vec<ChipCal> = match load_solved(run_dir, &serial)? {
            Some(f) => f.chip_calibrations(),
            None => solve_board(&data, ui),
        };
        let (mut verification, allan) =
            cut.verify(&data.dataset, &cals, &manifest.config.limits)?;
        // A report rebuilt from a run that stopped in its verification drive
        // judges only what was driven: never a pass on part of the drive.
        let v = &manifest.config.plan.verify;
        judge_drive(
            &mut verification,
            &records,
            v.poses.len() + v.rotations.len(),
        );
        let meta = calibration_meta(&manifest, &data, &finished_utc);
        let file = CalibrationFile::assemble(meta, &data.dataset.geometry, &cals, &verification)
            .map_err(|e| anyhow!("board {serial}: {e}"))?;
        let written = if write_calibrations {
            Some(reports::calfile::write(out_dir, &file).map_err(|e| anyhow!("{e}"))?)
        } else {
            None
        };
        let motion = check_board(run_dir, &manifest, &lines, b, &data.dataset, &cals)?;
        let mut notes = notes.clone();
        notes.extend(
            motion
                .as_ref()
                .filter(|m| !m.flagged().is_empty())
                .map(|m| m.summary()),
        );
        let report = reports::report::RunReport {
            calibration: file.clone(),
            calibration_path: written.as_ref().map(|w| w.path.display().to_string()),
            started_utc: manifest.created_utc.clone(),
            finished_utc: finished_utc.clone(),
            table_time_s: Some(table_time_s(&lines)),
            counters: data.dataset.counters,
            verification: Some(verification.clone()),
            allan,
            notes,
            predicted: crate::session::design::predicted_groups(&manifest.config)
                .into_iter()
                .map(|(group, sigma, unit)| reports::report::PredictedSigma { group, sigma, unit })
                .collect(),
            // From the window sums: cheap, the linear solve included.
            temperature: reports::report::TemperatureTrace::of_sums(&data.dataset, &data.sums),
            model_effect: reports::report::model_effects(
                &data.dataset,
                &data.sums,
                &cals,
                &solve::SolveOptions::default(),
            ),
            thermal: None,
            motion,
        };
        let paths = reports::report::write_report(&run_dir.board_dir(&serial), &report)
            .map_err(|e| anyhow!("{e}"))?;
        boards.push(board_result(
            &serial,
            &verification,
            written,
            &paths,
            &cals,
            data.dataset.counters,
            report.motion.as_ref().and_then(|m| m.worst()),
        ));
    }
    Ok(RunResults {
        run_dir: run_dir.path.display().to_string(),
        boards,
    })
}

/// Controller time spent in the steps, every attempt counted, s.
pub fn table_time_s(lines: &[crate::session::rundir::TimelineLine]) -> f64 {
    lines
        .iter()
        .filter_map(|l| {
            let t = l.record.marks.iter().map(|(_, m)| m.t_ms);
            Some(t.clone().max()?.saturating_sub(t.min()?) as f64 / 1000.0)
        })
        .sum()
}

/// The record of the Allan analysis: the longest still calibration window
/// (ties to the later one), when long enough: its step index and first
/// board time, us.
fn allan_record(ds: &BoardDataset) -> Option<(usize, u64)> {
    let w = ds
        .still
        .iter()
        .filter(|w| w.purpose == Purpose::Accel)
        .max_by_key(|w| w.t1_us - w.t0_us)?;
    (((w.t1_us - w.t0_us) as f64) * 1e-6 >= reports::allan::ALLAN_MIN_RECORD_S)
        .then_some((w.step, w.t0_us))
}
