//! The fleet report: one self-contained HTML page (inline SVG, no
//! network) with the yield per day, control charts of the key parameters
//! and their distributions per station and per lot.

use super::Db;
use super::query::{Spc, Yield};
use crate::Result;
use crate::plot::{GREY, Mark, PALETTE, PlotSpec, Series, render};
use crate::report::esc;
use plotters::prelude::{RGBColor, SeriesLabelPosition};
use std::collections::BTreeMap;

/// The parameters the fleet report charts: (name, chip). Chip 0 stands for
/// the board's first chip; the array noise ratio is a board value.
pub const KEY_PARAMETERS: &[(&str, Option<i64>)] = &[
    ("accel.scale.x", Some(0)),
    ("gyro.scale.z", Some(0)),
    ("gyro.bias.z", Some(0)),
    ("array.noise_ratio.gyro", None),
];

const CSS: &str = "body{font-family:sans-serif;max-width:960px;margin:2em auto;color:#222}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}th{background:#f3f3f3}figure{margin:1em 0}";

fn day_number(day: &str) -> Option<f64> {
    chrono::NaiveDate::parse_from_str(day, "%Y-%m-%d")
        .ok()
        .map(|d| d.signed_duration_since(chrono::NaiveDate::MIN).num_days() as f64)
}

fn yield_plot(y: &Yield) -> Result<Option<String>> {
    let mut per_station: BTreeMap<&str, Vec<(f64, f64)>> = BTreeMap::new();
    let days: Vec<&str> = {
        let mut d: Vec<&str> = y.rows.iter().map(|r| r.day.as_str()).collect();
        d.dedup();
        d
    };
    let first = days.first().and_then(|d| day_number(d)).unwrap_or(0.0);
    for r in &y.rows {
        let n = r.boards_passed + r.boards_failed;
        if let (Some(d), true) = (day_number(&r.day), n > 0) {
            per_station
                .entry(&r.station_id)
                .or_default()
                .push((d - first, 100.0 * r.boards_passed as f64 / n as f64));
        }
    }
    if per_station.is_empty() {
        return Ok(None);
    }
    let series = per_station
        .into_iter()
        .enumerate()
        .map(|(i, (st, pts))| Series {
            name: Some(format!("station {st}")),
            points: pts,
            color: PALETTE[i % PALETTE.len()],
            mark: if days.len() > 1 {
                Mark::Line { width: 2 }
            } else {
                Mark::Points
            },
        })
        .collect();
    render(&PlotSpec {
        title: "Board yield per day".into(),
        x_label: format!("days since {}", days.first().unwrap_or(&"")),
        y_label: "yield, %".into(),
        log_x: false,
        log_y: false,
        integer_x: true,
        legend: SeriesLabelPosition::LowerRight,
        series,
    })
    .map(Some)
}

fn control_chart(s: &Spc) -> Result<String> {
    let n = s.points.len() as f64;
    let line = |y: f64, color: RGBColor, name: &str| Series {
        name: Some(name.to_string()),
        points: vec![(1.0, y), (n.max(2.0), y)],
        color,
        mark: Mark::Line { width: 1 },
    };
    let mut series = vec![Series {
        name: None,
        points: s
            .points
            .iter()
            .enumerate()
            .map(|(i, p)| ((i + 1) as f64, p.value))
            .collect(),
        color: PALETTE[0],
        mark: Mark::Points,
    }];
    series.push(line(s.mean, PALETTE[2], "mean"));
    series.push(line(s.ucl, PALETTE[1], "control limits"));
    series.push(Series {
        name: None,
        ..line(s.lcl, PALETTE[1], "")
    });
    for (lim, name) in [(s.high, "spec limit"), (s.low, "spec limit")] {
        if let Some(l) = lim {
            series.push(line(l, GREY, name));
        }
    }
    render(&PlotSpec {
        title: format!(
            "Control chart: {}{}",
            s.parameter,
            s.chip.map_or(String::new(), |c| format!(" chip {c}"))
        ),
        x_label: "calibration (time order)".into(),
        y_label: s.unit.clone(),
        log_x: false,
        log_y: false,
        integer_x: true,
        legend: SeriesLabelPosition::UpperRight,
        series,
    })
}

/// Histogram outlines, one per group (station or lot), on shared bins.
fn distribution(
    s: &Spc,
    by: &str,
    group: impl Fn(&super::query::SpcPoint) -> String,
) -> Result<String> {
    let (lo, hi) = s
        .points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.value), b.max(p.value))
        });
    let bins = 20usize;
    let w = if hi > lo {
        (hi - lo) / bins as f64
    } else {
        1.0
    };
    let mut groups: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for p in &s.points {
        let g = groups.entry(group(p)).or_insert_with(|| vec![0.0; bins]);
        let i = (((p.value - lo) / w) as usize).min(bins - 1);
        g[i] += 1.0;
    }
    let series = groups
        .into_iter()
        .take(PALETTE.len())
        .enumerate()
        .map(|(k, (name, counts))| Series {
            name: Some(name),
            points: counts
                .iter()
                .enumerate()
                .flat_map(|(i, c)| {
                    let x0 = lo + i as f64 * w;
                    [(x0, *c), (x0 + w, *c)]
                })
                .collect(),
            color: PALETTE[k],
            mark: Mark::Line { width: 2 },
        })
        .collect();
    render(&PlotSpec {
        title: format!("{} per {by}", s.parameter),
        x_label: s.unit.clone(),
        y_label: "boards".into(),
        log_x: false,
        log_y: false,
        integer_x: false,
        legend: SeriesLabelPosition::UpperRight,
        series,
    })
}

fn figure(svg: &str) -> String {
    let start = svg.find("<svg").unwrap_or(0);
    format!("<figure>\n{}\n</figure>\n", &svg[start..])
}

/// Build the page from the database.
pub fn fleet_report(db: &mut Db, since: Option<&str>) -> Result<String> {
    let y = db.yield_report(since, None)?;
    let mut out = format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>Fleet report</title>\n<style>{CSS}</style>\n</head>\n<body>\n<h1>Fleet report</h1>\n<p>Database {}{}.</p>\n",
        esc(&db.target().describe()),
        since.map_or(String::new(), |s| format!(
            ", calibrations since {}",
            esc(s)
        ))
    );
    out += "<h2>Yield</h2>\n<table>\n<tr><th>day</th><th>station</th><th>boards</th><th>failed</th><th>chips</th><th>failed</th></tr>\n";
    for r in &y.rows {
        out += &format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            esc(&r.day),
            esc(&r.station_id),
            r.boards_passed + r.boards_failed,
            r.boards_failed,
            r.chips_passed + r.chips_failed,
            r.chips_failed
        );
    }
    out += "</table>\n";
    if let Some(svg) = yield_plot(&y)? {
        out += &figure(&svg);
    }
    if !y.reasons.is_empty() {
        out += "<h3>Failure reasons</h3>\n<table>\n<tr><th>boards</th><th>reason</th></tr>\n";
        for r in &y.reasons {
            out += &format!(
                "<tr><td>{}</td><td style=\"text-align:left\">{}</td></tr>\n",
                r.count,
                esc(&r.reason)
            );
        }
        out += "</table>\n";
    }
    out += "<h2>Key parameters</h2>\n";
    for (name, chip) in KEY_PARAMETERS {
        let s = match db.spc(name, *chip, None, None) {
            Ok(s) => s,
            Err(_) => continue,
        };
        out += &format!(
            "<h3>{}{}</h3>\n<p>{} boards, mean {:.4e} {u}, sigma {:.4e} {u}, Cpk {}; {} beyond the control limits, {} outside the spec limits, {} runs of 8 on one side.</p>\n",
            esc(name),
            chip.map_or(String::new(), |c| format!(" (chip {c})")),
            s.n,
            s.mean,
            s.sigma,
            s.cpk.map_or("-".into(), |c| format!("{c:.2}")),
            s.beyond_control.len(),
            s.outside_spec.len(),
            s.runs.len(),
            u = esc(&s.unit),
        );
        out += &figure(&control_chart(&s)?);
        out += &figure(&distribution(&s, "station", |p| p.station_id.clone())?);
        out += &figure(&distribution(&s, "lot", |p| {
            super::record::lot_of(&p.serial)
        })?);
    }
    out += "</body>\n</html>\n";
    Ok(out)
}
