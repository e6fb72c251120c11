//! The thermal run's solve and finish, from the run directory alone: each
//! temperature point solved from its own steps ([`point_spans`]) into
//! `<run>/<serial>/points/<k>.toml`, every chip's thermal model fitted over
//! the points ([`fit_chip`]) into the board's `solved.toml` (a schema 3
//! calibration file), then the verification drive at the verification
//! temperature judged with the thermal model applied
//! ([`reports::verify::verify_board_thermal`]), the final calibration file
//! and the report with its thermal section.
//!
//! A point's temperature, per chip, is what that chip measured over the
//! point's windows (the solve's mean temperature), never the set point; so
//! a point of the ramp method (the chamber moving while the sequence
//! repeats) is solved the same way.
//!
//! Must not: talk to a device, or restructure the single-temperature
//! finish ([`crate::session::finish`] cuts the captures; this calls it).

use crate::session::chamber::read_trace;
use crate::session::events::{BoardResult, RunResults, SolvedBoard, UiEvent};
use crate::session::finish::{self, BoardData, ChipCal, SOLVED_FILE};
use crate::session::rundir::{Manifest, RunDir, TimelineLine, accepted_records, write_atomic};
use anyhow::{Context, Result, anyhow, bail};
use procedures::plan::Step;
use procedures::plan::thermal::{PointSpan, point_spans};
use procedures::solve;
use procedures::thermal::{ChipPoint, ChipThermal, FitOptions, fit_chip};
use procedures::timeline::{Purpose, StepKind};
use reports::calfile::{CalibrationFile, ThermalChip, ThermalSection};
use reports::thermal_report::{TemperatureTrace, ThermalReport};
use reports::verify::BoardVerification;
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
    let file = reports::calfile::load(path).map_err(|e| {
        anyhow!("{e}").context(format!(
            "a calibration of board {serial} in the run is damaged; delete '{}' to solve it again from the captures",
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

/// Solve point `span` of board `b` from its own steps and write its file
/// (once: a file already there, from before a resume, is kept).
fn solve_point(
    run_dir: &RunDir,
    manifest: &Manifest,
    lines: &[TimelineLine],
    b: usize,
    span: &PointSpan,
    ui: &mpsc::Sender<UiEvent>,
) -> Result<CalibrationFile> {
    let serial = &manifest.boards[b].serial;
    let k = span.point.expect("a calibration point") + 1;
    let path = point_file(run_dir, serial, k);
    if path.exists() {
        return load_board_file(&path, serial);
    }
    let data = finish::board_dataset(run_dir, manifest, &point_lines(lines, span), b)?;
    let _ = ui.try_send(UiEvent::Log(format!(
        "board {serial}: solving {} chips at point {k} ({} degC)",
        data.dataset.geometry.len(),
        span.setpoint_c
    )));
    let cals = solve_chips(&data);
    let pending = BoardVerification::pending(
        &manifest.config.limits,
        "one temperature point of a thermal calibration: the thermal model is fitted over every point",
    );
    let meta = finish::calibration_meta(manifest, &data, &reports::utc_now());
    let file = CalibrationFile::assemble(meta, &data.dataset.geometry, &cals, &pending)
        .map_err(|e| anyhow!("board {serial} point {k}: {e}"))?;
    write_calibration(&path, &file)?;
    Ok(file)
}

fn solve_chips(data: &BoardData) -> Vec<ChipCal> {
    let opts = solve::SolveOptions::default();
    data.sums
        .iter()
        .map(|s| solve::solve_chip_from(&data.dataset, s, &opts).map_err(|e| e.to_string()))
        .collect()
}

/// Every chip's thermal model from its point calibrations (one file per
/// point, in run order): a chip needs two points or more.
fn fit_chips(points: &[CalibrationFile]) -> Vec<std::result::Result<ThermalChip, String>> {
    let per_point: Vec<Vec<ChipCal>> = points.iter().map(|f| f.chip_calibrations()).collect();
    let chips = per_point.first().map_or(0, Vec::len);
    (0..chips)
        .map(|i| {
            let mut pts = Vec::new();
            let mut failed = Vec::new();
            for (k, cals) in per_point.iter().enumerate() {
                match cals.get(i) {
                    Some(Ok(c)) => match ChipPoint::of(*c) {
                        Some(p) => pts.push(p),
                        None => failed.push(format!("point {}: no temperature in its data", k + 1)),
                    },
                    Some(Err(e)) => failed.push(format!("point {}: {e}", k + 1)),
                    None => failed.push(format!("point {}: no such chip", k + 1)),
                }
            }
            if pts.len() < 2 {
                return Err(format!(
                    "calibrated at {} of {} temperature points, a thermal model needs 2 or more ({})",
                    pts.len(),
                    per_point.len(),
                    failed.join("; ")
                ));
            }
            let thermal = fit_chip(&pts, &FitOptions::default()).map_err(|e| e.to_string())?;
            Ok(ThermalChip {
                thermal,
                points: pts,
            })
        })
        .collect()
}

/// A board's point files, solving the missing ones.
fn board_points(
    run_dir: &RunDir,
    manifest: &Manifest,
    lines: &[TimelineLine],
    spans: &[PointSpan],
    b: usize,
    ui: &mpsc::Sender<UiEvent>,
) -> Result<Vec<CalibrationFile>> {
    spans
        .iter()
        .map(|span| solve_point(run_dir, manifest, lines, b, span, ui))
        .collect()
}

fn set_points(spans: &[PointSpan]) -> Vec<f64> {
    spans.iter().map(|s| s.setpoint_c).collect()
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
    let manifest = run_dir.read_manifest()?;
    let lines = run_dir.read_timeline()?;
    let spans = calibration_spans(steps);
    let mut out = Vec::new();
    for (b, entry) in manifest.boards.iter().enumerate() {
        let serial = &entry.serial;
        let path = run_dir.board_dir(serial).join(SOLVED_FILE);
        let file = if path.exists() {
            load_board_file(&path, serial)?
        } else {
            let points = board_points(run_dir, &manifest, &lines, &spans, b, ui)?;
            let chips = fit_chips(&points);
            let pending = BoardVerification::pending(
                &manifest.config.limits,
                "the verification drive at the verification temperature applies this file next",
            );
            let first = points
                .first()
                .ok_or_else(|| anyhow!("no temperature point"))?;
            let meta = solved_meta(&manifest, first);
            let file = assemble(&manifest, serial, meta, &chips, &pending, &spans)?;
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
    manifest: &Manifest,
    serial: &str,
    meta: reports::calfile::CalibrationMeta,
    chips: &[std::result::Result<ThermalChip, String>],
    verification: &BoardVerification,
    spans: &[PointSpan],
) -> Result<CalibrationFile> {
    let geometry = manifest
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
        ThermalSection::new(&set_points(spans), &FitOptions::default()),
    )
    .map_err(|e| anyhow!("board {serial}: {e}"))
}

/// The chamber's and a board's chips' temperatures over the run, from
/// `<run>/chamber.jsonl` (none written: `None`).
fn board_trace(run_dir: &RunDir, b: usize, chips: usize) -> Result<Option<TemperatureTrace>> {
    let lines = read_trace(run_dir)?;
    if lines.is_empty() {
        return Ok(None);
    }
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

/// Add the thermal section to the report files written in `dir`.
fn add_thermal_section(dir: &Path, section: &ThermalReport) -> Result<()> {
    let md = dir.join(reports::report::REPORT_MD);
    let html = dir.join(reports::report::REPORT_HTML);
    let mut text =
        std::fs::read_to_string(&md).with_context(|| format!("cannot read '{}'", md.display()))?;
    text.push('\n');
    text.push_str(&section.markdown());
    write_atomic(&md, text.as_bytes())?;
    let page = std::fs::read_to_string(&html)
        .with_context(|| format!("cannot read '{}'", html.display()))?;
    let part = section.html().map_err(|e| anyhow!("{e}"))?;
    let page = match page.rfind("</body>") {
        Some(at) => format!("{}{part}\n{}", &page[..at], &page[at..]),
        None => format!("{page}{part}"),
    };
    write_atomic(&html, page.as_bytes())
}

/// Verify, write the calibration files and the reports of a finished
/// thermal run (`write_calibrations = false`: the reports only).
pub fn finish_run(
    run_dir: &RunDir,
    out_dir: &Path,
    steps: &[Step],
    ui: &mpsc::Sender<UiEvent>,
    write_calibrations: bool,
) -> Result<RunResults> {
    let manifest = run_dir.read_manifest()?;
    let lines = run_dir.read_timeline()?;
    let spans = calibration_spans(steps);
    let notes: Vec<String> = lines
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
        .collect();
    let driven = accepted_records(&lines)
        .iter()
        .filter(|r| {
            r.purpose == Purpose::Verify
                && !matches!(r.kind, StepKind::Operator { .. } | StepKind::Chamber { .. })
        })
        .count();
    let planned = steps
        .iter()
        .filter(|s| {
            s.purpose == Purpose::Verify
                && !matches!(s.action, procedures::plan::StepAction::Chamber(_))
        })
        .count();
    let mut boards = Vec::new();
    for b in 0..manifest.boards.len() {
        let serial = manifest.boards[b].serial.clone();
        let solved = load_board_file(&run_dir.board_dir(&serial).join(SOLVED_FILE), &serial)?;
        let thermals: Vec<std::result::Result<ChipThermal, String>> = solved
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
            .collect();
        let data = finish::board_dataset(run_dir, &manifest, &lines, b)?;
        let mut verification = reports::verify::verify_board_thermal(
            &data.dataset,
            &thermals,
            &manifest.config.limits,
        );
        if driven < planned {
            verification.board.verdict.pass = false;
            verification.board.verdict.failures.push(format!(
                "board: the verification drive is incomplete ({driven} of {planned} steps driven); resume the run to finish it"
            ));
        }
        let points = board_points(run_dir, &manifest, &lines, &spans, b, ui)?;
        let chips: Vec<std::result::Result<ThermalChip, String>> = fit_chips(&points)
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
        let meta = finish::calibration_meta(&manifest, &data, &reports::utc_now());
        let file = assemble(
            &manifest,
            &serial,
            meta,
            &chips,
            &verification.board,
            &spans,
        )?;
        let written = if write_calibrations {
            Some(reports::calfile::write(out_dir, &file).map_err(|e| anyhow!("{e}"))?)
        } else {
            None
        };
        let cals = file.chip_calibrations();
        let mut notes = notes.clone();
        notes.extend(verification.flags());
        let report = reports::report::RunReport {
            calibration: file.clone(),
            calibration_path: written.as_ref().map(|w| w.path.display().to_string()),
            started_utc: manifest.created_utc.clone(),
            finished_utc: reports::utc_now(),
            table_time_s: Some(finish::table_time_s(&lines)),
            counters: data.dataset.counters,
            verification: Some(verification.board.clone()),
            allan: None,
            notes,
            predicted: Vec::new(),
            temperature: reports::report::TemperatureTrace::of_sums(&data.dataset, &data.sums),
            model_effect: Vec::new(),
            motion: None,
        };
        let dir = run_dir.board_dir(&serial);
        let paths = reports::report::write_report(&dir, &report).map_err(|e| anyhow!("{e}"))?;
        let section = ThermalReport {
            chips: thermals
                .iter()
                .filter_map(|t| t.as_ref().ok().cloned())
                .collect(),
            trace: board_trace(run_dir, b, data.dataset.geometry.len())?,
        };
        add_thermal_section(&dir, &section)?;
        let v = &verification.board;
        boards.push(BoardResult {
            serial: serial.clone(),
            pass: v.verdict.pass,
            failures: v.verdict.failures.clone(),
            calibration_file: written.map(|w| w.latest.unwrap_or(w.path).display().to_string()),
            report_files: vec![
                paths.html.display().to_string(),
                paths.markdown.display().to_string(),
                paths.json.display().to_string(),
            ],
            chips: (0..data.dataset.geometry.len())
                .map(|i| {
                    let c = cals
                        .get(i)
                        .cloned()
                        .unwrap_or_else(|| Err("no chip".into()));
                    finish::chip_result(&c, v.chips.iter().find(|v| v.index == Some(i)), i)
                })
                .collect(),
            counters: data.dataset.counters,
            motion: None,
        });
    }
    Ok(RunResults {
        run_dir: run_dir.path.display().to_string(),
        boards,
    })
}
