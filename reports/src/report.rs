//! The run report: `report.md` and a self-contained `report.html` (inline
//! SVG plots, inline CSS, no scripts, fonts or network).
//!
//! [`RunReport`] carries everything the report shows; it is serialisable,
//! and [`write_report`] keeps it as `report.json` beside the two reports so
//! that [`rebuild_report`] (behind `station report <run-dir>`) can redraw
//! them from the run directory alone.
//!
//! Layout: a summary (verdict, board, station, date, duration, link losses),
//! the failed limits, per-chip tables for the accelerometers and the gyros
//! (parameters, residuals before/after, verification), the verification per
//! pose and rotation for the fused array, the array noise check, and the
//! Allan analysis when a long enough static record exists. The HTML adds the
//! plots: the chips' parameter spread, residuals before and after
//! calibration, verification errors per pose, and the Allan deviation of
//! single chips against the fused array.

use crate::allan::BoardAllan;
use crate::calfile::{CalibrationFile, ChipEntry};
use crate::plot::{self, GREY, Mark, PALETTE, PlotSpec, Series};
use crate::verify::{BoardVerification, ChipVerification};
use crate::{MG_MPS2, ReportError, Result, io_err};
use plotters::prelude::SeriesLabelPosition;
use procedures::device::LinkCounters;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

/// Names of the files [`write_report`] writes into the run directory.
pub const REPORT_MD: &str = "report.md";
pub const REPORT_HTML: &str = "report.html";
pub const REPORT_JSON: &str = "report.json";

/// Everything a run report shows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunReport {
    /// The calibration as written (board identity, station, operator, site,
    /// plan, per-chip calibration, verdict).
    pub calibration: CalibrationFile,
    /// Where the calibration file was written (as shown to people).
    pub calibration_path: Option<String>,
    /// Run start and end, UTC, RFC 3339.
    pub started_utc: String,
    pub finished_utc: String,
    /// Time the table spent in the steps (every attempt), by the controller's
    /// clock: on the simulated rig the run itself takes far less.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub table_time_s: Option<f64>,
    /// The board link's counters over the run.
    pub counters: LinkCounters,
    pub verification: Option<BoardVerification>,
    pub allan: Option<BoardAllan>,
    /// Anything else worth telling (repeated steps, warnings), one line each.
    pub notes: Vec<String>,
    /// The plan's predicted 1-sigma per parameter group (the station's
    /// `plan design` prediction), to compare each chip's achieved 1-sigma with.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub predicted: Vec<PredictedSigma>,
}

/// One group's predicted 1-sigma.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PredictedSigma {
    /// `accel-K`, `accel-b`, `gyro-K`, `gyro-b`, ...
    pub group: String,
    pub sigma: f64,
    /// `ppm`, `ug`, `dph`, ...
    pub unit: String,
}

/// A chip whose achieved 1-sigma exceeds the prediction by this factor is
/// flagged (a noisy or faulty chip: the solver's 1-sigma scales with the
/// chip's own measured noise).
pub const FAR_ABOVE_PREDICTION: f64 = 2.0;

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x * x;
        n += 1;
    }
    (s / n.max(1) as f64).sqrt()
}

/// Each chip's achieved 1-sigma (RMS over the group's elements) next to the
/// plan's prediction.
fn prediction_section(r: &RunReport) -> Vec<Block> {
    let groups = ["accel-K", "accel-b", "gyro-K", "gyro-b"];
    let pred: Vec<Option<&PredictedSigma>> = groups
        .iter()
        .map(|g| r.predicted.iter().find(|p| p.group == *g))
        .collect();
    if pred.iter().all(Option::is_none) {
        return Vec::new();
    }
    let head: Vec<String> = groups
        .iter()
        .zip(&pred)
        .map(|(g, p)| format!("{g} ({})", p.map_or("", |p| p.unit.as_str())))
        .collect();
    let mut cols = vec!["Chip"];
    cols.extend(head.iter().map(String::as_str));
    cols.push("Check");
    let mut t = Table::new(&cols);
    let mut row = vec!["plan's prediction".to_string()];
    row.extend(
        pred.iter()
            .map(|p| p.map_or("-".into(), |p| format!("{:.3}", p.sigma))),
    );
    row.push(String::new());
    t.row(row);
    let ug = 1e3 / MG_MPS2;
    for c in &r.calibration.chip {
        let (Some(a), Some(g)) = (&c.accel, &c.gyro) else {
            continue;
        };
        let achieved = [
            rms(a.k_sigma.iter().flatten().map(|x| x * 1e6)),
            rms(a.bias_sigma_mps2.iter().map(|x| x * ug)),
            rms(g.k_sigma.iter().flatten().map(|x| x * 1e6)),
            rms(g.bias_sigma_dps.iter().map(|x| x * 3600.0)),
        ];
        let far: Vec<&str> = groups
            .iter()
            .zip(&pred)
            .zip(&achieved)
            .filter(|((_, p), v)| p.is_some_and(|p| **v > FAR_ABOVE_PREDICTION * p.sigma))
            .map(|((g, _), _)| *g)
            .collect();
        let mut row = vec![c.index.to_string()];
        row.extend(achieved.iter().map(|v| format!("{v:.3}")));
        row.push(if far.is_empty() {
            "ok".into()
        } else {
            format!(
                "far above the prediction ({}): a noisy or faulty chip?",
                far.join(", ")
            )
        });
        t.row(row);
    }
    vec![
        Block::Heading("Achieved 1-sigma against the plan's prediction".into()),
        Block::Table(t),
    ]
}

/// The files written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportPaths {
    pub markdown: PathBuf,
    pub html: PathBuf,
    pub json: PathBuf,
}

fn hms(s: i64) -> String {
    format!("{} h {:02} min {:02} s", s / 3600, (s / 60) % 60, s % 60)
}

fn duration_text(start: &str, end: &str, table_time_s: Option<f64>) -> String {
    let p = |s: &str| chrono::DateTime::parse_from_rfc3339(s).ok();
    let wall = match (p(start), p(end)) {
        (Some(a), Some(b)) if b >= a => hms((b - a).num_seconds()),
        _ => "unknown".into(),
    };
    match table_time_s {
        Some(t) => format!(
            "{wall} ({} in the steps by the table's clock)",
            hms(t.round() as i64)
        ),
        None => wall,
    }
}

/// Mean over the chips that have the item (NaN if none has).
fn chips_mean<'a, T: 'a>(
    v: &'a BoardVerification,
    item: impl Fn(&'a ChipVerification) -> Option<&'a T>,
    f: &dyn Fn(&T) -> f64,
) -> f64 {
    let vals: Vec<f64> = v.chips.iter().filter_map(item).map(f).collect();
    if vals.is_empty() {
        f64::NAN
    } else {
        vals.iter().sum::<f64>() / vals.len() as f64
    }
}

fn v3(v: &[f64; 3], prec: usize) -> String {
    format!("{:.p$} / {:.p$} / {:.p$}", v[0], v[1], v[2], p = prec)
}

fn max3(v: &[f64; 3]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

fn verdict_word(pass: bool) -> &'static str {
    if pass { "PASS" } else { "FAIL" }
}

fn chip_status(c: &ChipEntry) -> String {
    if !c.calibrated {
        "not calibrated".into()
    } else {
        verdict_word(c.verification.pass).into()
    }
}

/// A table: header and rows of cells (plain text; escaped for HTML).
struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    fn new(header: &[&str]) -> Self {
        Table {
            header: header.iter().map(|s| s.to_string()).collect(),
            rows: Vec::new(),
        }
    }
    fn row(&mut self, cells: Vec<String>) {
        self.rows.push(cells);
    }
    fn markdown(&self) -> String {
        let cell = |s: &str| s.replace('|', "\\|");
        let mut out = format!(
            "| {} |\n",
            self.header
                .iter()
                .map(|h| cell(h))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        out += &format!("|{}\n", "---|".repeat(self.header.len()));
        for r in &self.rows {
            out += &format!(
                "| {} |\n",
                r.iter().map(|h| cell(h)).collect::<Vec<_>>().join(" | ")
            );
        }
        out
    }
    fn html(&self) -> String {
        let mut out = String::from("<table>\n<thead><tr>");
        for h in &self.header {
            out += &format!("<th>{}</th>", esc(h));
        }
        out += "</tr></thead>\n<tbody>\n";
        for r in &self.rows {
            out += "<tr>";
            for c in r {
                let class = match c.as_str() {
                    "PASS" => " class=\"pass\"",
                    "FAIL" | "not calibrated" => " class=\"fail\"",
                    _ => "",
                };
                out += &format!("<td{class}>{}</td>", esc(c));
            }
            out += "</tr>\n";
        }
        out + "</tbody>\n</table>\n"
    }
}

/// Escape text for HTML element content and attribute values (`&`, `<`,
/// `>`, both quotes), by the `html-escape` crate.
pub fn esc(s: &str) -> String {
    html_escape::encode_quoted_attribute(s).into_owned()
}

/// A section of the report: heading, paragraphs, tables, plots (HTML only).
enum Block {
    Heading(String),
    Para(String),
    List(Vec<String>),
    Table(Table),
    Plot(String),
}

fn summary(r: &RunReport) -> Vec<Block> {
    let c = &r.calibration;
    let k = &r.counters;
    let mut t = Table::new(&["Item", "Value"]);
    t.row(vec!["Verdict".into(), verdict_word(c.verdict.pass).into()]);
    t.row(vec![
        "Board".into(),
        format!(
            "{} serial {} firmware {}",
            c.board.model, c.board.serial, c.board.firmware
        ),
    ]);
    t.row(vec![
        "Chips".into(),
        format!("{} x {}", c.board.chips, c.board.part),
    ]);
    t.row(vec![
        "Station".into(),
        format!(
            "{} (software {}), operator {}",
            c.station.id,
            c.station.software_version,
            if c.station.operator.is_empty() {
                "(not set)"
            } else {
                c.station.operator.as_str()
            }
        ),
    ]);
    t.row(vec!["Started (UTC)".into(), r.started_utc.clone()]);
    t.row(vec!["Finished (UTC)".into(), r.finished_utc.clone()]);
    t.row(vec![
        "Duration".into(),
        duration_text(&r.started_utc, &r.finished_utc, r.table_time_s),
    ]);
    let lost_pct = if k.sample_frames + k.lost_frames > 0 {
        100.0 * k.lost_frames as f64 / (k.sample_frames + k.lost_frames) as f64
    } else {
        0.0
    };
    t.row(vec![
        "Link losses".into(),
        format!(
            "{} sample frames, {} lost ({lost_pct:.3} %), {} CRC failures, {} bytes skipped, {} FIFO overflows, {} link drops",
            k.sample_frames, k.lost_frames, k.crc_failures, k.resyncs, k.overflow_flags, k.link_drop_flags
        ),
    ]);
    t.row(vec![
        "Site".into(),
        format!(
            "latitude {:.4} deg, height {:.1} m, gravity {:.6} m/s^2 ({})",
            c.site.latitude_deg,
            c.site.height_m,
            c.site.gravity_mps2,
            if c.site.gravity_configured {
                "configured"
            } else {
                "WGS-84 normal gravity"
            }
        ),
    ]);
    t.row(vec![
        "Calibration file".into(),
        r.calibration_path
            .clone()
            .unwrap_or_else(|| "not written".into()),
    ]);
    t.row(vec![
        "Capture".into(),
        format!("{} (SHA-256 {})", c.capture.file, c.capture.sha256),
    ]);
    let calibrated = c.chip.iter().filter(|x| x.calibrated).count();
    let passed = c
        .chip
        .iter()
        .filter(|x| x.calibrated && x.verification.pass)
        .count();
    t.row(vec![
        "Chips calibrated / passed".into(),
        format!("{calibrated} / {passed} of {}", c.chip.len()),
    ]);
    let temps: Vec<_> = c.chip.iter().filter_map(|x| x.temperature).collect();
    if !temps.is_empty() {
        let lo = temps.iter().map(|t| t.min_c).fold(f64::INFINITY, f64::min);
        let hi = temps
            .iter()
            .map(|t| t.max_c)
            .fold(f64::NEG_INFINITY, f64::max);
        let mean = temps.iter().map(|t| t.mean_c).sum::<f64>() / temps.len() as f64;
        t.row(vec![
            "Chip temperature during calibration".into(),
            format!("{lo:.1} to {hi:.1} degC (mean {mean:.1}); the calibration holds near it"),
        ]);
    }
    let mut b = vec![Block::Table(t)];
    if !c.verdict.failures.is_empty() {
        b.push(Block::Heading("Failed limits".into()));
        b.push(Block::List(c.verdict.failures.clone()));
    }
    b
}

fn accel_section(r: &RunReport) -> Vec<Block> {
    let mut t = Table::new(&[
        "Chip",
        "Status",
        "Scale x/y/z (ppm)",
        "Misalignment x/y/z (mrad)",
        "Bias x/y/z (mg)",
        "Bias 1-sigma max (mg)",
        "Residual RMS before -> after (mg)",
        "Magnitude error max (mg)",
        "Direction error max (mrad)",
    ]);
    for c in &r.calibration.chip {
        match &c.accel {
            Some(a) => {
                let b_mg = a.bias_mps2.map(|x| x / MG_MPS2);
                let s_mg = a.bias_sigma_mps2.map(|x| x / MG_MPS2);
                t.row(vec![
                    c.index.to_string(),
                    chip_status(c),
                    v3(&a.scale_ppm, 0),
                    v3(&a.misalignment_mrad, 2),
                    v3(&b_mg, 2),
                    format!("{:.3}", max3(&s_mg)),
                    format!(
                        "{:.2} -> {:.3}",
                        max3(&a.raw_residual_rms_mps2) / MG_MPS2,
                        max3(&a.residual_rms_mps2) / MG_MPS2
                    ),
                    format!("{:.3}", c.verification.worst.accel_magnitude_mg),
                    format!("{:.3}", c.verification.worst.accel_direction_mrad),
                ]);
            }
            None => t.row(uncalibrated_row(c, t.header.len())),
        }
    }
    vec![Block::Heading("Accelerometers".into()), Block::Table(t)]
}

/// A chip without a calibration: its index, status and why, then blanks.
fn uncalibrated_row(c: &ChipEntry, columns: usize) -> Vec<String> {
    let mut row = vec![
        c.index.to_string(),
        chip_status(c),
        c.failure.clone().unwrap_or_default(),
    ];
    row.resize(columns, String::new());
    row
}

fn gyro_section(r: &RunReport) -> Vec<Block> {
    let mut t = Table::new(&[
        "Chip",
        "Status",
        "Scale x/y/z (ppm)",
        "Misalignment x/y/z (mrad)",
        "Bias x/y/z (deg/s)",
        "Residual RMS before -> after (deg/s)",
        "Angle error max (mrad)",
        "Rate error max (ppm)",
        "Residual bias max (deg/h)",
    ]);
    for c in &r.calibration.chip {
        match &c.gyro {
            Some(g) => t.row(vec![
                c.index.to_string(),
                chip_status(c),
                v3(&g.scale_ppm, 0),
                v3(&g.misalignment_mrad, 2),
                v3(&g.bias_dps, 4),
                format!(
                    "{:.4} -> {:.5}",
                    max3(&g.raw_residual_rms_dps),
                    max3(&g.residual_rms_dps)
                ),
                format!("{:.3}", c.verification.worst.gyro_angle_mrad),
                format!("{:.0}", c.verification.worst.gyro_rate_ppm),
                format!("{:.1}", c.verification.worst.gyro_bias_dps * 3600.0),
            ]),
            None => t.row(uncalibrated_row(c, t.header.len())),
        }
    }
    vec![Block::Heading("Gyros".into()), Block::Table(t)]
}

/// Per chip, the temperature part of the model and the gyro's G (only when
/// some chip holds the thermal model): what the temperature model changed.
fn thermal_section(r: &RunReport) -> Vec<Block> {
    let thermal = |c: &ChipEntry| {
        c.gyro.as_ref().and_then(|g| g.model) == Some(procedures::sensor::ModelKind::Thermal)
    };
    if !r.calibration.chip.iter().any(thermal) {
        return Vec::new();
    }
    let mut t = Table::new(&[
        "Chip",
        "Temperature range (degC)",
        "Gyro bias tempco x/y/z (deg/h/degC)",
        "Accel bias tempco x/y/z (ug/degC)",
        "Scale tempco max gyro / accel (ppm/degC)",
        "Gyro G max (deg/h/g)",
        "Gyro bias moved over the run (deg/h)",
        "Accel bias moved over the run (ug)",
        "How found (bias tempco, scale tempco, G)",
    ]);
    let ug = 1e6 / procedures::earth::STANDARD_GRAVITY_MPS2;
    for c in &r.calibration.chip {
        let (Some(a), Some(g)) = (&c.accel, &c.gyro) else {
            t.row(uncalibrated_row(c, t.header.len()));
            continue;
        };
        let span = c.temperature.map_or(0.0, |t| t.max_c - t.min_c);
        let gb = g.bias_tc_dps_per_c.unwrap_or_default();
        let ab = a.bias_tc_mps2_per_c.unwrap_or_default();
        let gm = g
            .g_dps_per_mps2
            .unwrap_or_default()
            .iter()
            .flatten()
            .fold(0.0f64, |m, x| m.max(x.abs()));
        let how = |e: Option<procedures::solve::Estimate>| {
            e.map_or_else(|| "-".to_string(), |e| e.to_string())
        };
        t.row(vec![
            c.index.to_string(),
            c.temperature
                .map_or("-".into(), |t| format!("{:.1} to {:.1}", t.min_c, t.max_c)),
            v3(&gb.map(|x| x * 3600.0), 1),
            v3(&ab.map(|x| x * ug), 1),
            format!(
                "{:.1} / {:.1}",
                max3(&g.scale_tc_per_c.unwrap_or_default()) * 1e6,
                max3(&a.scale_tc_per_c.unwrap_or_default()) * 1e6
            ),
            format!(
                "{:.1}",
                gm * 3600.0 * procedures::earth::STANDARD_GRAVITY_MPS2
            ),
            format!("{:.1}", max3(&gb) * span * 3600.0),
            format!("{:.1}", max3(&ab) * span * ug),
            format!("{}; {}; {}", how(g.bias_tc), how(g.scale_tc), how(g.g)),
        ]);
    }
    vec![
        Block::Heading("Temperature model".into()),
        Block::Para(
            "The temperature coefficients and the gyro's g-sensitivity each chip's solve estimated over its calibration temperature range. 'Moved over the run' is the largest bias change the temperature model accounts for across that range: what a calibration without it would have mixed into K and b.".into(),
        ),
        Block::Table(t),
    ]
}

fn verification_section(v: &BoardVerification) -> Vec<Block> {
    let mut b = vec![Block::Heading("Verification drive".into())];
    let l = &v.limits;
    b.push(Block::Para(format!(
        "Limits: accelerometer magnitude {} mg, direction {} mrad; gyro angle {} mrad, rate {} ppm, residual bias {} deg/s; array noise ratio {} for 16 chips (scaled by sqrt(n)/4).",
        l.accel_magnitude_mg, l.accel_direction_mrad, l.gyro_angle_mrad, l.gyro_rate_ppm, l.gyro_bias_dps, l.array_noise_ratio_16
    )));
    let Some(a) = &v.array else {
        b.push(Block::Para(
            "No chip could be fused: no array verification.".into(),
        ));
        return b;
    };
    // Mean of the single chips per pose or rotation, beside the array.
    let single = |pose: usize, f: &dyn Fn(&crate::verify::PoseCheck) -> f64| {
        chips_mean(v, |c| c.poses.get(pose), f)
    };
    let mut t = Table::new(&[
        "Pose",
        "Samples",
        "Array magnitude error (mg)",
        "Chips mean abs magnitude error (mg)",
        "Array direction error (mrad)",
        "Chips mean direction error (mrad)",
        "Array gyro bias x/y/z (deg/h)",
    ]);
    for (i, p) in a.poses.iter().enumerate() {
        t.row(vec![
            p.name.clone(),
            p.samples.to_string(),
            format!("{:.3}", p.accel_magnitude_error_mg),
            format!("{:.3}", single(i, &|q| q.accel_magnitude_error_mg.abs())),
            format!("{:.3}", p.accel_direction_error_mrad),
            format!("{:.3}", single(i, &|q| q.accel_direction_error_mrad)),
            v3(&p.gyro_bias_residual_dph, 1),
        ]);
    }
    b.push(Block::Table(t));
    let single_rot = |k: usize, f: &dyn Fn(&crate::verify::RotationCheck) -> f64| {
        chips_mean(v, |c| c.rotations.get(k), f)
    };
    let mut t = Table::new(&[
        "Rotation",
        "Axis",
        "Angle (deg)",
        "Array angle error (mrad)",
        "Chips mean angle error (mrad)",
        "Array rate error (ppm)",
        "Chips mean abs rate error (ppm)",
    ]);
    for (k, r) in a.rotations.iter().enumerate() {
        t.row(vec![
            r.name.clone(),
            r.axis.clone(),
            format!("{:.1}", r.angle_deg),
            format!("{:.3}", r.angle_error_mrad),
            format!("{:.3}", single_rot(k, &|q| q.angle_error_mrad)),
            r.rate_error_ppm.map_or("n/a".into(), |e| format!("{e:.0}")),
            format!(
                "{:.0}",
                single_rot(k, &|q| q.rate_error_ppm.map_or(f64::NAN, f64::abs))
            ),
        ]);
    }
    b.push(Block::Table(t));
    b.push(Block::Heading("Array noise".into()));
    match &v.noise {
        Some(n) => {
            let mut t = Table::new(&[
                "Sensor",
                "Mean single chip",
                "Fused array",
                "Ratio",
                "Required",
                "Ideal",
            ]);
            t.row(vec![
                "Accelerometer (mg per sample)".into(),
                format!("{:.4}", n.single_accel_mps2 / MG_MPS2),
                format!("{:.4}", n.fused_accel_mps2 / MG_MPS2),
                format!("{:.2}", n.accel_ratio),
                format!("{:.2}", n.required_ratio),
                format!("{:.2}", n.ideal_ratio),
            ]);
            t.row(vec![
                "Gyro (deg/s per sample)".into(),
                format!("{:.5}", n.single_gyro_dps),
                format!("{:.5}", n.fused_gyro_dps),
                format!("{:.2}", n.gyro_ratio),
                format!("{:.2}", n.required_ratio),
                format!("{:.2}", n.ideal_ratio),
            ]);
            b.push(Block::Para(format!(
                "White noise per sample (first differences / sqrt 2) on the still verification poses, {} chips fused.",
                n.chips
            )));
            b.push(Block::Table(t));
        }
        None => b.push(Block::Para(
            "Not checked (fewer than two calibrated chips or no still pose).".into(),
        )),
    }
    b
}

fn allan_section(a: &BoardAllan) -> Vec<Block> {
    let mean = |f: &dyn Fn(&crate::allan::ChipNoise) -> f64| {
        a.chips.iter().map(f).sum::<f64>() / a.chips.len().max(1) as f64
    };
    let mut t = Table::new(&[
        "Coefficient",
        "Mean single chip",
        "Fused array",
        "Improvement",
    ]);
    let arw = |c: &crate::allan::ChipNoise| c.gyro.mean_random_walk() * 60.0;
    let vrw = |c: &crate::allan::ChipNoise| c.accel.mean_random_walk() * 60.0;
    let gbi = |c: &crate::allan::ChipNoise| c.gyro.mean_bias_instability() * 3600.0;
    let abi = |c: &crate::allan::ChipNoise| c.accel.mean_bias_instability() / MG_MPS2;
    t.row(vec![
        "ARW (deg/sqrt(h))".into(),
        format!("{:.4}", mean(&arw)),
        format!("{:.4}", arw(&a.fused)),
        format!("{:.2}", a.gyro_improvement),
    ]);
    t.row(vec![
        "VRW (m/s/sqrt(h))".into(),
        format!("{:.5}", mean(&vrw)),
        format!("{:.5}", vrw(&a.fused)),
        format!("{:.2}", a.accel_improvement),
    ]);
    t.row(vec![
        "Gyro bias instability (deg/h)".into(),
        format!("{:.2}", mean(&gbi)),
        format!("{:.2}", gbi(&a.fused)),
        format!("{:.2}", a.gyro_bi_improvement),
    ]);
    t.row(vec![
        "Accelerometer bias instability (mg)".into(),
        format!("{:.4}", mean(&abi)),
        format!("{:.4}", abi(&a.fused)),
        format!("{:.2}", a.accel_bi_improvement),
    ]);
    let mut blocks = vec![
        Block::Heading("Allan deviation".into()),
        Block::Para(format!(
            "Static record '{}', {:.0} s, {} chips. Coefficients averaged over x, y, z; the published reference reaches about 3.7x for 16 chips (ideal 4).",
            a.record,
            a.record_s,
            a.chips.len()
        )),
        Block::Table(t),
    ];
    let short = a
        .chips
        .iter()
        .chain(std::iter::once(&a.fused))
        .any(|c| !c.gyro.floor_reached() || !c.accel.floor_reached());
    if short {
        blocks.push(Block::Para(
            "Bias instability is an upper bound: on some curves the minimum is the longest tau, the record is too short to reach the flicker floor.".into(),
        ));
    }
    blocks
}

fn blocks(r: &RunReport, with_plots: bool) -> Result<Vec<Block>> {
    let mut b = summary(r);
    if with_plots {
        b.push(Block::Heading("Parameter spread".into()));
        if r.calibration.chip.iter().any(|c| c.calibrated) {
            for param in [Param::Scale, Param::Misalignment, Param::Bias] {
                for accel in [true, false] {
                    b.push(Block::Plot(plot::render(&spread_plot(r, accel, param))?));
                }
            }
        }
    }
    b.extend(accel_section(r));
    b.extend(gyro_section(r));
    b.extend(prediction_section(r));
    b.extend(thermal_section(r));
    if with_plots && r.calibration.chip.iter().any(|c| c.calibrated) {
        b.push(Block::Heading(
            "Residuals before and after calibration".into(),
        ));
        b.push(Block::Plot(plot::render(&residual_plot(r, true))?));
        b.push(Block::Plot(plot::render(&residual_plot(r, false))?));
    }
    if let Some(v) = &r.verification {
        b.extend(verification_section(v));
        if with_plots && v.chips.iter().any(|c| !c.poses.is_empty()) {
            b.push(Block::Plot(plot::render(&pose_plot(v))?));
        }
        if with_plots && v.chips.iter().any(|c| !c.rotations.is_empty()) {
            b.push(Block::Plot(plot::render(&rotation_plot(v))?));
        }
    } else {
        b.push(Block::Heading("Verification drive".into()));
        b.push(Block::Para("No verification was run.".into()));
    }
    if let Some(a) = &r.allan {
        b.extend(allan_section(a));
        if with_plots {
            b.push(Block::Plot(plot::render(&allan_plot(a, true))?));
            b.push(Block::Plot(plot::render(&allan_plot(a, false))?));
        }
    }
    if !r.notes.is_empty() {
        b.push(Block::Heading("Notes".into()));
        b.push(Block::List(r.notes.clone()));
    }
    Ok(b)
}

/// Which calibration parameter a spread plot shows.
#[derive(Clone, Copy)]
enum Param {
    Scale,
    Misalignment,
    Bias,
}

fn spread_plot(r: &RunReport, accel: bool, param: Param) -> PlotSpec {
    let value = |c: &ChipEntry| -> Option<[f64; 3]> {
        match (accel, param) {
            (true, Param::Scale) => c.accel.map(|a| a.scale_ppm),
            (true, Param::Misalignment) => c.accel.map(|a| a.misalignment_mrad),
            (true, Param::Bias) => c.accel.map(|a| a.bias_mps2.map(|b| b / MG_MPS2)),
            (false, Param::Scale) => c.gyro.map(|g| g.scale_ppm),
            (false, Param::Misalignment) => c.gyro.map(|g| g.misalignment_mrad),
            (false, Param::Bias) => c.gyro.map(|g| g.bias_dps),
        }
    };
    let (what, unit) = match (accel, param) {
        (_, Param::Scale) => ("scale factor error", "ppm"),
        (_, Param::Misalignment) => ("misalignment", "mrad"),
        (true, Param::Bias) => ("bias", "mg"),
        (false, Param::Bias) => ("bias", "deg/s"),
    };
    let series = ["x", "y", "z"]
        .iter()
        .enumerate()
        .map(|(k, axis)| Series {
            name: Some(axis.to_string()),
            points: r
                .calibration
                .chip
                .iter()
                .filter_map(|c| value(c).map(|v| (c.index as f64, v[k])))
                .collect(),
            color: PALETTE[k],
            mark: Mark::Points,
        })
        .collect();
    PlotSpec {
        title: format!(
            "{} {what} per chip",
            if accel { "Accelerometer" } else { "Gyro" }
        ),
        x_label: "chip".into(),
        y_label: format!("{what} ({unit})"),
        log_x: false,
        log_y: false,
        integer_x: true,
        legend: SeriesLabelPosition::UpperRight,
        series,
    }
}

fn residual_plot(r: &RunReport, accel: bool) -> PlotSpec {
    let (mut before, mut after) = (Vec::new(), Vec::new());
    for c in &r.calibration.chip {
        let v = if accel {
            c.accel.map(|a| {
                (
                    max3(&a.raw_residual_rms_mps2) / MG_MPS2,
                    max3(&a.residual_rms_mps2) / MG_MPS2,
                )
            })
        } else {
            c.gyro
                .map(|g| (max3(&g.raw_residual_rms_dps), max3(&g.residual_rms_dps)))
        };
        if let Some((b, a)) = v {
            before.push((c.index as f64, b));
            after.push((c.index as f64, a));
        }
    }
    PlotSpec {
        title: format!(
            "{} residual RMS (worst axis)",
            if accel { "Accelerometer" } else { "Gyro" }
        ),
        x_label: "chip".into(),
        y_label: if accel {
            "residual RMS (mg)"
        } else {
            "residual RMS (deg/s)"
        }
        .into(),
        log_x: false,
        log_y: true,
        integer_x: true,
        legend: SeriesLabelPosition::MiddleRight,
        series: vec![
            Series {
                name: Some("before calibration".into()),
                points: before,
                color: PALETTE[1],
                mark: Mark::Points,
            },
            Series {
                name: Some("after calibration".into()),
                points: after,
                color: PALETTE[0],
                mark: Mark::Points,
            },
        ],
    }
}

/// Per-check values of every chip against the fused array, with limit lines:
/// the shape of both verification plots.
struct CheckPlot<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    legend: SeriesLabelPosition,
    /// The metric of each check (pose or rotation) of a verification.
    values: fn(&ChipVerification) -> Vec<f64>,
    /// Horizontal limit lines and their legend name.
    limits: Vec<(f64, Option<&'a str>)>,
}

fn check_plot(v: &BoardVerification, p: CheckPlot<'_>) -> PlotSpec {
    let numbered = |vals: Vec<f64>| -> Vec<(f64, f64)> {
        vals.into_iter()
            .enumerate()
            .map(|(i, y)| ((i + 1) as f64, y))
            .collect()
    };
    let mut series = vec![Series {
        name: Some("single chips".into()),
        points: v
            .chips
            .iter()
            .flat_map(|c| numbered((p.values)(c)))
            .collect(),
        color: GREY,
        mark: Mark::Points,
    }];
    if let Some(a) = &v.array {
        series.push(Series {
            name: Some("fused array".into()),
            points: numbered((p.values)(a)),
            color: PALETTE[1],
            mark: Mark::Line { width: 2 },
        });
    }
    let n = v
        .chips
        .iter()
        .map(|c| (p.values)(c).len())
        .max()
        .unwrap_or(1) as f64;
    for (l, name) in p.limits {
        series.push(Series {
            name: name.map(String::from),
            points: vec![(1.0, l), (n.max(2.0), l)],
            color: PALETTE[4],
            mark: Mark::Line { width: 1 },
        });
    }
    PlotSpec {
        title: p.title.into(),
        x_label: p.x_label.into(),
        y_label: p.y_label.into(),
        log_x: false,
        log_y: false,
        integer_x: true,
        legend: p.legend,
        series,
    }
}

fn pose_plot(v: &BoardVerification) -> PlotSpec {
    let lim = v.limits.accel_magnitude_mg;
    check_plot(
        v,
        CheckPlot {
            title: "Accelerometer magnitude error per verification pose",
            x_label: "verification pose",
            y_label: "|f| - g (mg)",
            legend: SeriesLabelPosition::UpperRight,
            values: |c| c.poses.iter().map(|p| p.accel_magnitude_error_mg).collect(),
            limits: vec![(lim, None), (-lim, None)],
        },
    )
}

fn rotation_plot(v: &BoardVerification) -> PlotSpec {
    check_plot(
        v,
        CheckPlot {
            title: "Gyro angle error per verification rotation",
            x_label: "verification rotation",
            y_label: "angle error (mrad)",
            legend: SeriesLabelPosition::MiddleRight,
            values: |c| c.rotations.iter().map(|r| r.angle_error_mrad).collect(),
            limits: vec![(v.limits.gyro_angle_mrad, Some("limit"))],
        },
    )
}

fn allan_plot(a: &BoardAllan, gyro: bool) -> PlotSpec {
    let curve = |c: &crate::allan::ChipNoise, k: usize| {
        let s = if gyro { &c.gyro } else { &c.accel };
        let scale = if gyro { 3600.0 } else { 1.0 / MG_MPS2 };
        s.curves[k]
            .tau_s
            .iter()
            .zip(&s.curves[k].adev)
            .map(|(t, d)| (*t, d * scale))
            .collect::<Vec<_>>()
    };
    let mut series = Vec::new();
    for (n, c) in a.chips.iter().enumerate() {
        for k in 0..3 {
            series.push(Series {
                name: (n == 0 && k == 0).then(|| "single chips (x, y, z)".into()),
                points: curve(c, k),
                color: GREY,
                mark: Mark::Line { width: 1 },
            });
        }
    }
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        series.push(Series {
            name: Some(format!("fused array {axis}")),
            points: curve(&a.fused, k),
            color: PALETTE[k],
            mark: Mark::Line { width: 3 },
        });
    }
    PlotSpec {
        title: format!(
            "{} Allan deviation: single chips vs fused array",
            if gyro { "Gyro" } else { "Accelerometer" }
        ),
        x_label: "tau (s)".into(),
        y_label: if gyro {
            "Allan deviation (deg/h)"
        } else {
            "Allan deviation (mg)"
        }
        .into(),
        log_x: true,
        log_y: true,
        integer_x: false,
        legend: SeriesLabelPosition::UpperRight,
        series,
    }
}

/// The Markdown report (deterministic: everything comes from `r`).
pub fn render_markdown(r: &RunReport) -> Result<String> {
    let mut out = format!(
        "# Calibration report: board {}\n\n",
        r.calibration.board.serial
    );
    for b in blocks(r, false)? {
        match b {
            Block::Heading(h) => {
                let _ = write!(out, "## {h}\n\n");
            }
            Block::Para(p) => {
                let _ = write!(out, "{p}\n\n");
            }
            Block::List(items) => {
                for i in items {
                    let _ = writeln!(out, "- {i}");
                }
                out.push('\n');
            }
            Block::Table(t) => {
                out += &t.markdown();
                out.push('\n');
            }
            Block::Plot(_) => {}
        }
    }
    out += "Plots: see report.html beside this file.\n";
    Ok(out)
}

const CSS: &str = "body{font-family:sans-serif;margin:2em;color:#222}\
table{border-collapse:collapse;margin:1em 0;font-size:0.9em}\
th,td{border:1px solid #bbb;padding:3px 8px;text-align:left}\
th{background:#eee}td.pass{color:#070;font-weight:bold}td.fail{color:#b00;font-weight:bold}\
.verdict{font-size:1.4em;font-weight:bold}.pass{color:#070}.fail{color:#b00}\
figure{margin:1em 0}svg{max-width:100%;height:auto}";

/// The HTML report: one file, inline CSS and SVG, no scripts or links.
pub fn render_html(r: &RunReport) -> Result<String> {
    let c = &r.calibration;
    let title = format!("Calibration report: board {}", c.board.serial);
    let mut out = format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<h1>{}</h1>\n<p class=\"verdict {}\">{}</p>\n",
        esc(&title),
        esc(&title),
        if c.verdict.pass { "pass" } else { "fail" },
        verdict_word(c.verdict.pass)
    );
    for b in blocks(r, true)? {
        match b {
            Block::Heading(h) => out += &format!("<h2>{}</h2>\n", esc(&h)),
            Block::Para(p) => out += &format!("<p>{}</p>\n", esc(&p)),
            Block::List(items) => {
                out += "<ul>\n";
                for i in items {
                    out += &format!("<li>{}</li>\n", esc(&i));
                }
                out += "</ul>\n";
            }
            Block::Table(t) => out += &t.html(),
            Block::Plot(svg) => {
                // Drop any XML prolog: inline SVG in HTML starts at <svg.
                let start = svg.find("<svg").unwrap_or(0);
                out += &format!("<figure>\n{}\n</figure>\n", &svg[start..]);
            }
        }
    }
    out += "</body>\n</html>\n";
    Ok(out)
}

fn write_atomic(path: &Path, text: &str) -> Result<()> {
    crate::atomic::write_replacing(path, text.as_bytes())
}

/// Write `report.md`, `report.html` and `report.json` into `dir` (each
/// replaced atomically).
pub fn write_report(dir: &Path, r: &RunReport) -> Result<ReportPaths> {
    fs::create_dir_all(dir).map_err(io_err(dir, "create directory"))?;
    let md = render_markdown(r)?;
    let html = render_html(r)?;
    let json = serde_json::to_string_pretty(r).map_err(|e| ReportError::Input {
        what: "run report",
        field: "(serialisation)".into(),
        reason: e.to_string(),
    })?;
    let paths = ReportPaths {
        markdown: dir.join(REPORT_MD),
        html: dir.join(REPORT_HTML),
        json: dir.join(REPORT_JSON),
    };
    write_atomic(&paths.json, &json)?;
    write_atomic(&paths.markdown, &md)?;
    write_atomic(&paths.html, &html)?;
    Ok(paths)
}

/// Read a run directory's `report.json`.
pub fn load_run_report(run_dir: &Path) -> Result<RunReport> {
    let path = run_dir.join(REPORT_JSON);
    let text = fs::read_to_string(&path).map_err(io_err(&path, "read"))?;
    serde_json::from_str(&text).map_err(|e| ReportError::Parse {
        path: path.clone(),
        message: format!("line {}: {e}", e.line()),
    })
}

/// `station report <run-dir>`: redraw `report.md` and `report.html` from
/// the run directory's `report.json` alone.
pub fn rebuild_report(run_dir: &Path) -> Result<ReportPaths> {
    let r = load_run_report(run_dir)?;
    write_report(run_dir, &r)
}
