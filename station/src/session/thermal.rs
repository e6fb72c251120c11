//! The thermal run's solve and finish, from the run directory alone: each
//! temperature point solved from its own steps ([`point_spans`]) into
//! `<run>/<serial>/points/<k>.toml`, every chip's thermal model fitted over
//! the points ([`fit_chip`]) into the board's `solved.toml` (a schema 3
//! calibration file), then the verification drive at the verification
//! temperature judged with the thermal model applied
//! ([`reports::verify::verify_board_thermal`]), the final calibration file
//! and the report with its thermal section (its points and the chamber's
//! trace kept in the sealed `report.json`, so that `station report` redraws
//! it).
//!
//! The same finish reports an unfinished run offline ([`finish_run`] with
//! `write_calibrations = false`, its steps from [`offline_steps`]): the
//! points whose steps were all accepted are solved (in memory: nothing is
//! written but the reports), the chips fitted where two points or more
//! were, and the section names the missing points.
//!
//! A point's temperature, per chip, is what that chip measured over the
//! point's windows (the solve's mean temperature), never the set point; so
//! a point of the ramp method (the chamber moving while the sequence
//! repeats) is solved the same way.
//!
//! Must not: talk to a device, or restructure the single-temperature
//! finish ([`crate::session::finish`] cuts the captures and says what a
//! board's result is; this calls it).

use crate::session::chamber::read_trace;
use crate::session::events::{BoardResult, RunResults, SolvedBoard, UiEvent};
use crate::session::finish::{self, BoardData, ChipCal, SOLVED_FILE};
use crate::session::rundir::{Manifest, RunDir, TimelineLine, accepted_records, write_atomic};
use anyhow::{Context, Result, anyhow, bail};
use procedures::plan::thermal::{PointSpan, point_spans};
use procedures::plan::{PlanLimits, Step, StepAction};
use procedures::solve;
use procedures::thermal::{
    ChipPoint, ChipThermal, FitOptions, PointTime, fit_chip, fit_chip_in_time,
};
use procedures::timeline::Purpose;
use reports::calfile::{CalibrationFile, ThermalChip, ThermalSection, WrittenCalibration};
use reports::report::ReportPaths;
use reports::thermal_report::{MIN_POINTS, PointRecord, TemperatureTrace, ThermalRecord};
use reports::verify::{BoardVerification, ThermalVerification};
use std::path::{Path, PathBuf};
use tokio::sync::mpsc;

/// A board's per-point calibration files: `<run>/<serial>/points/`.
pub fn points_dir(run_dir: &RunDir, serial: &str) -> PathBuf {
    run_dir.board_dir(serial).join("points")
}

/// Point `k`'s (1-based, as the steps name it: `T2/3`) calibration file.
pub fn point_file(run_dir: &RunDir, serial: &str, k: usize) -> PathBuf {
    points_dir(run_dir, serial).join(format!("{k}.toml"))
}

/// The calibration points of a thermal plan (the verification
/// temperature's span left out).
pub fn calibration_spans(steps: &[Step]) -> Vec<PointSpan> {
    point_spans(steps)
        .into_iter()
        .filter(|p| p.point.is_some())
        .collect()
}

/// The timeline as point `span` sees it: its own steps' accepted lines
/// stay accepted, every other line is kept as not accepted (its marks still
/// number the pulses).
fn point_lines(lines: &[TimelineLine], span: &PointSpan) -> Vec<TimelineLine> {
    lines
        .iter()
        .map(|l| TimelineLine {
            accepted: l.accepted && span.steps.contains(&l.record.index),
            ..l.clone()
        })
        .collect()
}

fn write_calibration(path: &Path, file: &CalibrationFile) -> Result<()> {
    let dir = path.parent().expect("a file in a directory");
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create '{}'", dir.display()))?;
    write_atomic(path, file.to_toml().map_err(|e| anyhow!("{e}"))?.as_bytes())
}

fn load_board_file(path: &Path, serial: &str) -> Result<CalibrationFile> {
    let what = format!("a calibration of board {serial} in the run");
    finish::load_board_calibration(path, serial, &what)
}

/// A thermal run as its directory holds it: what every part of the solve
/// and the finish reads.
struct Run<'a> {
    dir: &'a RunDir,
    manifest: Manifest,
    lines: Vec<TimelineLine>,
    steps: &'a [Step],
    /// The calibration points (the verification temperature's left out).
    spans: Vec<PointSpan>,
    ui: &'a mpsc::Sender<UiEvent>,
}

impl<'a> Run<'a> {
    fn read(dir: &'a RunDir, steps: &'a [Step], ui: &'a mpsc::Sender<UiEvent>) -> Result<Self> {
        Ok(Run {
            dir,
            manifest: dir.read_manifest()?,
            lines: dir.read_timeline()?,
            steps,
            spans: calibration_spans(steps),
            ui,
        })
    }

    fn serial(&self, b: usize) -> &str {
        &self.manifest.boards[b].serial
    }

    fn chips(&self, b: usize) -> Result<usize> {
        Ok(self.manifest.boards[b].geometry()?.len())
    }
}

/// The steps a thermal run resolved, from its manifest alone (as `station
/// resume` resolves them, without the devices): the configuration's
/// thermal plan checked against its `[chamber]`, the gyro's full scale the
/// boards reported. Where the chamber started is not recorded; it sets
/// only the first ramp's nominal length, never which steps make a point
/// (taken here as the trace's first air temperature, else the first point).
/// A timeline whose steps are not these is refused, naming the step.
pub fn offline_steps(run_dir: &RunDir, manifest: &Manifest) -> Result<Vec<Step>> {
    let cfg = &manifest.config;
    let gyro_fs = manifest
        .boards
        .iter()
        .map(|b| b.config.gyro_fs_dps)
        .fold(f64::INFINITY, f64::min);
    let limits = PlanLimits {
        table: None,
        gyro_fs_dps: if gyro_fs.is_finite() {
            gyro_fs
        } else {
            cfg.array.gyro_range_dps as f64
        },
    };
    let start_c = match read_trace(run_dir)?.first() {
        Some(l) => l.air_c,
        None => cfg.plan.thermal.points_c.first().copied().unwrap_or(23.0),
    };
    let steps = cfg
        .thermal_steps(false, &limits, start_c)
        .map_err(|e| anyhow!("{e}").context("the run's thermal plan (manifest.json's config)"))?;
    for l in run_dir.read_timeline()? {
        let r = &l.record;
        if steps.get(r.index).map(|s| s.name.as_str()) != Some(r.name.as_str()) {
            bail!(
                "timeline.jsonl step {} '{}' is not step {} of the thermal plan the manifest's configuration resolves ({} steps); the run directory is not one run",
                r.index,
                r.name,
                r.index,
                steps.len()
            );
        }
    }
    Ok(steps)
}

/// Why point `span` has no calibration: `None` when every step of it (its
/// chamber step too) was accepted.
fn point_missing(lines: &[TimelineLine], span: &PointSpan) -> Option<String> {
    let accepted = |i: usize| lines.iter().any(|l| l.accepted && l.record.index == i);
    let all = 1 + span.steps.len();
    let done = std::iter::once(span.chamber_step)
        .chain(span.steps.clone())
        .filter(|&i| accepted(i))
        .count();
    (done < all).then(|| format!("incomplete ({done} of {all} steps accepted)"))
}

/// Point `span` of board `b` solved from its own steps (nothing written).
fn solve_point(run: &Run, b: usize, span: &PointSpan) -> Result<CalibrationFile> {
    let serial = run.serial(b);
    let k = span.point.expect("a calibration point") + 1;
    let _ = run.ui.try_send(UiEvent::Log(format!(
        "board {serial}: temperature point {k} ({} degC)",
        span.setpoint_c
    )));
    let data = finish::board_dataset(run.dir, &run.manifest, &point_lines(&run.lines, span), b)?;
    let cals = finish::solve_board(&data, run.ui);
    let pending = BoardVerification::pending(
        &run.manifest.config.limits,
        "one temperature point of a thermal calibration: the thermal model is fitted over every point",
    );
    let meta = finish::calibration_meta(&run.manifest, &data, &reports::utc_now());
    CalibrationFile::assemble(meta, &data.dataset.geometry, &cals, &pending)
        .map_err(|e| anyhow!("board {serial} point {k}: {e}"))
}

/// A calibration point of a board as the run left it.
struct BoardPoint {
    span: PointSpan,
    /// Its calibration, or why it has none (not run, interrupted).
    file: std::result::Result<CalibrationFile, String>,
}

/// Board `b`'s calibration points: a point's file where a solve stage
/// wrote it, else the point solved now when its steps are all accepted
/// (`keep`: and its file written, once; else nothing is written).
fn board_points(run: &Run, b: usize, keep: bool) -> Result<Vec<BoardPoint>> {
    let serial = run.serial(b);
    let mut out = Vec::new();
    for span in &run.spans {
        let k = span.point.expect("a calibration point") + 1;
        let path = point_file(run.dir, serial, k);
        let file = if path.exists() {
            Ok(load_board_file(&path, serial)?)
        } else if let Some(why) = point_missing(&run.lines, span) {
            Err(why)
        } else {
            let file = solve_point(run, b, span)?;
            if keep {
                write_calibration(&path, &file)?;
            }
            Ok(file)
        };
        out.push(BoardPoint {
            span: span.clone(),
            file,
        });
    }
    Ok(out)
}

/// A point's chip calibrations, or why it has none: (1-based point, ...,
/// when its data were taken: a ramp's repetitions share the chips' bias
/// drift).
type PointCals = (
    usize,
    std::result::Result<Vec<ChipCal>, String>,
    Option<PointTime>,
);

/// One chip's thermal model from the points (in run order): it needs
/// [`MIN_POINTS`] or more with a calibration of it.
fn fit_one(points: &[PointCals], i: usize) -> ChipFit {
    let (mut pts, mut when) = (Vec::new(), Vec::new());
    let mut failed = Vec::new();
    for (k, cals, time) in points {
        match cals.as_ref().map(|c| c.get(i)) {
            Ok(Some(Ok(c))) => match ChipPoint::of(*c) {
                Some(p) => {
                    pts.push(p);
                    when.push(*time);
                }
                None => failed.push(format!("point {k}: no temperature in its data")),
            },
            Ok(Some(Err(e))) => failed.push(format!("point {k}: {e}")),
            Ok(None) => failed.push(format!("point {k}: no such chip")),
            Err(why) => failed.push(format!("point {k}: {why}")),
        }
    }
    if pts.len() < MIN_POINTS {
        return Err(format!(
            "calibrated at {} of {} temperature points, a thermal model needs {MIN_POINTS} or more ({})",
            pts.len(),
            points.len(),
            failed.join("; ")
        ));
    }
    let opts = FitOptions::default();
    let thermal = match when.into_iter().collect::<Option<Vec<_>>>() {
        Some(t) => fit_chip_in_time(&pts, &t, &solve::SolveOptions::default().drift, &opts),
        None => fit_chip(&pts, &opts),
    }
    .map_err(|e| e.to_string())?;
    Ok(ThermalChip {
        thermal,
        points: pts,
    })
}

/// A chip's thermal model and its points, or why it has none.
type ChipFit = std::result::Result<ThermalChip, String>;

/// Every chip's thermal model from the board's points, each taken when
/// the run's accepted steps say.
fn fit_chips(points: &[BoardPoint], chips: usize, lines: &[TimelineLine]) -> Vec<ChipFit> {
    let records = accepted_records(lines);
    let cals: Vec<PointCals> = points
        .iter()
        .map(|p| {
            let k = p.span.point.expect("a calibration point") + 1;
            let cals = p.file.as_ref().map(CalibrationFile::chip_calibrations);
            let time = PointTime::of_span(&records, &p.span);
            (k, cals.map_err(Clone::clone), time)
        })
        .collect();
    (0..chips).map(|i| fit_one(&cals, i)).collect()
}

/// The plan's points as the report shows them.
fn point_records(points: &[BoardPoint]) -> Vec<PointRecord> {
    points
        .iter()
        .map(|p| {
            let measured: Vec<f64> = p
                .file
                .iter()
                .flat_map(|f| &f.chip)
                .filter_map(|c| c.temperature.as_ref().map(|t| t.mean_c))
                .collect();
            PointRecord {
                point: p.span.point.expect("a calibration point") + 1,
                setpoint_c: p.span.setpoint_c,
                measured_c: (!measured.is_empty())
                    .then(|| measured.iter().sum::<f64>() / measured.len() as f64),
                missing: p.file.as_ref().err().cloned(),
            }
        })
        .collect()
}

fn set_points(spans: &[PointSpan]) -> Vec<f64> {
    spans.iter().map(|s| s.setpoint_c).collect()
}

/// Board `b`'s thermal calibration from its points (each point's file
/// written as it is solved), its verification pending.
fn solve_board(run: &Run, b: usize) -> Result<CalibrationFile> {
    let serial = run.serial(b);
    let points = board_points(run, b, true)?;
    let chips = fit_chips(&points, run.chips(b)?, &run.lines);
    let pending = BoardVerification::pending(
        &run.manifest.config.limits,
        "the verification drive at the verification temperature applies this file next",
    );
    let first = points
        .iter()
        .find_map(|p| p.file.as_ref().ok())
        .ok_or_else(|| anyhow!("board {serial}: no temperature point was calibrated"))?;
    let meta = solved_meta(&run.manifest, first);
    assemble(run, serial, meta, &chips, &pending)
}

/// Once every calibration point is done: solve each point of every board
/// (the files not yet written), fit every chip over the points and write
/// `<run>/<serial>/solved.toml`, the thermal calibration the verification
/// drive applies. A board already solved (a resume after this stage)
/// keeps its file.
pub fn solve_stage(
    run_dir: &RunDir,
    steps: &[Step],
    ui: &mpsc::Sender<UiEvent>,
) -> Result<Vec<SolvedBoard>> {
    let run = Run::read(run_dir, steps, ui)?;
    let mut out = Vec::new();
    for b in 0..run.manifest.boards.len() {
        let serial = run.serial(b);
        let path = run_dir.board_dir(serial).join(SOLVED_FILE);
        let file = if path.exists() {
            load_board_file(&path, serial)?
        } else {
            let file = solve_board(&run, b)?;
            write_calibration(&path, &file)?;
            file
        };
        out.push(finish::solved_board(
            serial,
            &path,
            &file,
            "has no thermal model",
        ));
    }
    Ok(out)
}

/// What the solved thermal file of a board says about itself: from its
/// first point's file (the captures hashed then) and the run.
fn solved_meta(manifest: &Manifest, first: &CalibrationFile) -> reports::calfile::CalibrationMeta {
    reports::calfile::CalibrationMeta {
        board: first.board.clone(),
        station: reports::calfile::StationSection {
            time_utc: reports::utc_now(),
            ..first.station.clone()
        },
        site: manifest.config.site,
        plan: manifest.config.plan.clone(),
        capture: first.capture.clone(),
    }
}

/// The schema 3 file of a board: the chips' thermal models and a
/// verification.
fn assemble(
    run: &Run,
    serial: &str,
    meta: reports::calfile::CalibrationMeta,
    chips: &[ChipFit],
    verification: &BoardVerification,
) -> Result<CalibrationFile> {
    let geometry = run
        .manifest
        .boards
        .iter()
        .find(|e| e.serial == serial)
        .ok_or_else(|| anyhow!("board {serial} is not in the run"))?
        .geometry()?;
    CalibrationFile::assemble_thermal(
        meta,
        &geometry,
        chips,
        verification,
        ThermalSection::new(&set_points(&run.spans), &FitOptions::default()),
    )
    .map_err(|e| anyhow!("board {serial}: {e}"))
}

/// At most this many lines of the chamber's trace go into a report (one
/// in every few: a plot's worth, whatever the run's length).
pub const TRACE_POINTS: usize = 2000;

/// The chamber's and a board's chips' temperatures over the run, from
/// `<run>/chamber.jsonl` (none written: `None`), thinned to
/// [`TRACE_POINTS`] lines (its first and last kept).
fn board_trace(run_dir: &RunDir, b: usize, chips: usize) -> Result<Option<TemperatureTrace>> {
    let all = read_trace(run_dir)?;
    let Some(last) = all.len().checked_sub(1) else {
        return Ok(None);
    };
    let every = all.len().div_ceil(TRACE_POINTS).max(1);
    let lines: Vec<_> = all
        .iter()
        .enumerate()
        .filter(|(k, _)| k % every == 0 || *k == last)
        .map(|(_, l)| l)
        .collect();
    let mut chips_c: Vec<(usize, Vec<f64>)> = (0..chips).map(|i| (i, Vec::new())).collect();
    for l in &lines {
        for (i, series) in chips_c.iter_mut() {
            let t = l
                .chips_c
                .get(b)
                .and_then(|c| c.iter().find(|(c, _)| c == i))
                .map_or(f64::NAN, |(_, t)| *t);
            series.push(t);
        }
    }
    chips_c.retain(|(_, s)| s.iter().any(|t| t.is_finite()));
    Ok(Some(TemperatureTrace {
        t_s: lines.iter().map(|l| l.t_s).collect(),
        chamber_c: lines.iter().map(|l| l.air_c).collect(),
        chips_c,
    }))
}

/// The models the verification drive applies: the solved file's, when the
/// run reached its solve stage, else those fitted now (a report of a run
/// stopped before it).
fn applied_thermals(
    run: &Run,
    serial: &str,
    fits: &[ChipFit],
) -> Result<Vec<std::result::Result<ChipThermal, String>>> {
    let path = run.dir.board_dir(serial).join(SOLVED_FILE);
    if !path.exists() {
        return Ok(fits
            .iter()
            .map(|f| f.as_ref().map(|c| c.thermal.clone()).map_err(Clone::clone))
            .collect());
    }
    let solved = load_board_file(&path, serial)?;
    Ok(solved
        .chip_thermals()
        .into_iter()
        .zip(&solved.chip)
        .map(|(t, c)| {
            t.ok_or_else(|| {
                c.failure
                    .clone()
                    .unwrap_or_else(|| "no thermal model".into())
            })
        })
        .collect())
}

/// The verification drive judged with the models applied; never a pass on
/// part of the drive.
fn verify(
    run: &Run,
    data: &BoardData,
    thermals: &[std::result::Result<ChipThermal, String>],
) -> ThermalVerification {
    let limits = &run.manifest.config.limits;
    let mut v = reports::verify::verify_board_thermal(&data.dataset, thermals, limits);
    let planned = run
        .steps
        .iter()
        .filter(|s| {
            s.purpose == Purpose::Verify
                && !matches!(
                    s.action,
                    StepAction::Chamber(_) | StepAction::Operator { .. }
                )
        })
        .count();
    finish::judge_drive(&mut v.board, &accepted_records(&run.lines), planned);
    v
}

/// The report of a finished board, its thermal section's `thermal`.
fn write_board_report(
    run: &Run,
    data: &BoardData,
    file: &CalibrationFile,
    written: Option<&WrittenCalibration>,
    verification: &ThermalVerification,
    thermal: ThermalRecord,
) -> Result<ReportPaths> {
    let mut notes = finish::repeated_notes(&run.lines);
    notes.extend(verification.flags());
    let report = reports::report::RunReport {
        calibration: file.clone(),
        calibration_path: written.map(|w| w.path.display().to_string()),
        started_utc: run.manifest.created_utc.clone(),
        finished_utc: reports::utc_now(),
        table_time_s: Some(finish::table_time_s(&run.lines)),
        counters: data.dataset.counters,
        verification: Some(verification.board.clone()),
        allan: None,
        notes,
        predicted: Vec::new(),
        temperature: reports::report::TemperatureTrace::of_sums(&data.dataset, &data.sums),
        model_effect: Vec::new(),
        thermal: Some(thermal),
        // A leg across a chamber soak lasts hours: the moves are not
        // checked against the gyros in a thermal run.
        motion: None,
    };
    let dir = run.dir.board_dir(&file.board.serial);
    reports::report::write_report(&dir, &report).map_err(|e| anyhow!("{e}"))
}

/// Verify board `b`, write its calibration file (`write_calibration`)
/// and its report.
fn finish_board(
    run: &Run,
    b: usize,
    out_dir: &Path,
    write_calibration: bool,
) -> Result<BoardResult> {
    let serial = run.serial(b);
    let points = board_points(run, b, false)?;
    let fits = fit_chips(&points, run.chips(b)?, &run.lines);
    let thermals = applied_thermals(run, serial, &fits)?;
    let data = finish::board_dataset(run.dir, &run.manifest, &run.lines, b)?;
    let verification = verify(run, &data, &thermals);
    // The file holds the models applied, each with the points of its fit.
    let chips: Vec<ChipFit> = fits
        .into_iter()
        .zip(&thermals)
        .map(|(fit, applied)| {
            let applied = applied.clone()?;
            fit.map(|c| ThermalChip {
                thermal: applied,
                points: c.points,
            })
        })
        .collect();
    let meta = finish::calibration_meta(&run.manifest, &data, &reports::utc_now());
    let file = assemble(run, serial, meta, &chips, &verification.board)?;
    let written = match write_calibration {
        true => Some(reports::calfile::write(out_dir, &file).map_err(|e| anyhow!("{e}"))?),
        false => None,
    };
    let thermal = ThermalRecord {
        points: point_records(&points),
        trace: board_trace(run.dir, b, data.dataset.geometry.len())?,
    };
    let paths = write_board_report(run, &data, &file, written.as_ref(), &verification, thermal)?;
    Ok(finish::board_result(
        serial,
        &verification.board,
        written,
        &paths,
        &file.chip_calibrations(),
        data.dataset.counters,
        None,
    ))
}

/// Verify, write the calibration files and the reports of a thermal run
/// (`write_calibrations = false`: the reports only, also of a run that
/// did not finish: see the module docs).
pub fn finish_run(
    run_dir: &RunDir,
    out_dir: &Path,
    steps: &[Step],
    ui: &mpsc::Sender<UiEvent>,
    write_calibrations: bool,
) -> Result<RunResults> {
    let run = Run::read(run_dir, steps, ui)?;
    let boards = (0..run.manifest.boards.len())
        .map(|b| finish_board(&run, b, out_dir, write_calibrations))
        .collect::<Result<Vec<_>>>()?;
    Ok(RunResults {
        run_dir: run_dir.path.display().to_string(),
        boards,
    })
}
