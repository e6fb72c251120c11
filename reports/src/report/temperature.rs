//! The temperature sections: each chip's temperature over the run (a plot
//! with the steps marked, and a table), the temperature coefficients and
//! the gyro's G per chip (tables, and plots with 1-sigma error bars), and
//! what the temperature model changed (the linear-model solve of the same
//! data against the full one).

use super::doc::{Block, Table, max3, uncalibrated_row, v3};
use super::{ModelEffect, RunReport, Shift, TemperatureTrace};
use crate::calfile::{AccelEntry, ChipEntry, GyroEntry};
use crate::plot::{self, GREY, Mark, PALETTE, PlotSpec, Series};
use crate::{MG_MPS2, Result};
use plotters::prelude::SeriesLabelPosition;
use procedures::earth::STANDARD_GRAVITY_MPS2;
use procedures::solve::Estimate;

/// 1 ug in m/s^2.
const UG_MPS2: f64 = MG_MPS2 * 1e-3;

/// Every temperature section, in reading order (the plots with the HTML).
pub(super) fn thermal_section(r: &RunReport, with_plots: bool) -> Result<Vec<Block>> {
    let mut b = Vec::new();
    if let Some(t) = &r.temperature {
        b.extend(trace_section(t, with_plots)?);
    }
    let coefficients = coefficients_table(r);
    if !coefficients.is_empty() {
        b.extend(coefficients);
        b.push(Block::Para(
            "Each coefficient with its 1-sigma (the HTML report plots them per chip with 1-sigma bars).".into(),
        ));
        b.push(Block::Table(sigma_table(r)));
        if with_plots {
            for g in Group::ALL {
                if let Some(spec) = group_plot(r, g) {
                    b.push(Block::Plot(plot::render(&spec)?));
                }
            }
        }
    }
    if !r.model_effect.is_empty() {
        b.extend(effect_section(&r.model_effect));
        if with_plots {
            b.push(Block::Plot(plot::render(&effect_plot(&r.model_effect))?));
        }
    }
    Ok(b)
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x;
        n += 1;
    }
    (n > 0).then(|| s / n as f64)
}

fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.prec$}"))
}

fn trace_section(t: &TemperatureTrace, with_plots: bool) -> Result<Vec<Block>> {
    let calibration = t.windows.iter().filter(|w| w.calibration).count();
    let verification = t.windows.len() - calibration;
    let run_min = t.windows.iter().map(|w| w.end_s).fold(0.0, f64::max) / 60.0;
    let mut b = vec![
        Block::Heading("Chip temperature over the run".into()),
        Block::Para(format!(
            "Each chip's mean temperature in each of the run's {} windows ({calibration} calibration, {verification} verification), over {run_min:.1} min of the board's clock. The calibration holds the biases at each chip's mean calibration temperature; the verification drive applies the model at the temperature it sees then.",
            t.windows.len()
        )),
    ];
    if with_plots {
        b.push(Block::Plot(plot::render(&trace_plot(t))?));
    }
    let mut table = Table::new(&[
        "Chip",
        "First calibration step (degC)",
        "Last calibration step (degC)",
        "Calibration mean (degC)",
        "Verification mean (degC)",
        "Rise over the run (degC)",
    ]);
    for c in &t.chips {
        let of = |cal: bool| {
            t.windows
                .iter()
                .zip(&c.temp_c)
                .filter(move |(w, _)| w.calibration == cal)
                .filter_map(|(_, t)| *t)
        };
        let all: Vec<f64> = c.temp_c.iter().flatten().copied().collect();
        table.row(vec![
            c.index.to_string(),
            opt(of(true).next(), 2),
            opt(of(true).next_back(), 2),
            opt(mean(of(true)), 2),
            opt(mean(of(false)), 2),
            opt((!all.is_empty()).then(|| all[all.len() - 1] - all[0]), 2),
        ]);
    }
    b.push(Block::Table(table));
    Ok(b)
}

/// Every chip's temperature against run time; the steps' windows drawn as
/// bars below the curves (calibration and verification apart).
fn trace_plot(t: &TemperatureTrace) -> PlotSpec {
    let temps = || {
        t.chips
            .iter()
            .flat_map(|c| c.temp_c.iter().flatten().copied())
    };
    let lo = temps().fold(f64::INFINITY, f64::min);
    let hi = temps().fold(f64::NEG_INFINITY, f64::max);
    let bar_y = lo - 0.06 * (hi - lo).max(0.5);
    let mid_min = |w: &super::TraceWindow| 0.5 * (w.start_s + w.end_s) / 60.0;
    let mut series: Vec<Series> = t
        .chips
        .iter()
        .enumerate()
        .map(|(n, c)| Series {
            name: (n == 0).then(|| "chips (one line each)".into()),
            points: t
                .windows
                .iter()
                .zip(&c.temp_c)
                .filter_map(|(w, t)| t.map(|t| (mid_min(w), t)))
                .collect(),
            color: PALETTE[n % PALETTE.len()],
            mark: Mark::Line { width: 1 },
        })
        .collect();
    for cal in [true, false] {
        let mut first = true;
        for w in t.windows.iter().filter(|w| w.calibration == cal) {
            series.push(Series {
                name: first.then(|| {
                    if cal {
                        "calibration steps".into()
                    } else {
                        "verification steps".into()
                    }
                }),
                points: vec![(w.start_s / 60.0, bar_y), (w.end_s / 60.0, bar_y)],
                color: if cal { BLACK_ISH } else { GREY },
                mark: Mark::Line { width: 6 },
            });
            first = false;
        }
    }
    PlotSpec {
        title: "Chip temperature over the run".into(),
        x_label: "run time (min)".into(),
        y_label: "temperature (degC)".into(),
        log_x: false,
        log_y: false,
        integer_x: false,
        legend: SeriesLabelPosition::LowerRight,
        series,
    }
}

const BLACK_ISH: plotters::style::RGBColor = plotters::style::RGBColor(60, 60, 60);

/// Rows of 3 values (x, y, z), in a plot's unit.
type Rows = Vec<[f64; 3]>;

/// A parameter group of the temperature model, as plotted.
#[derive(Clone, Copy, PartialEq)]
enum Group {
    GyroBiasTc,
    AccelBiasTc,
    GyroScaleTc,
    AccelScaleTc,
    GyroG,
}

impl Group {
    const ALL: [Group; 5] = [
        Group::GyroBiasTc,
        Group::AccelBiasTc,
        Group::GyroScaleTc,
        Group::AccelScaleTc,
        Group::GyroG,
    ];

    fn title_unit(self) -> (&'static str, &'static str) {
        match self {
            Group::GyroBiasTc => ("Gyro bias temperature coefficient", "deg/h/degC"),
            Group::AccelBiasTc => ("Accelerometer bias temperature coefficient", "ug/degC"),
            Group::GyroScaleTc => ("Gyro scale-factor temperature coefficient", "ppm/degC"),
            Group::AccelScaleTc => (
                "Accelerometer scale-factor temperature coefficient",
                "ppm/degC",
            ),
            Group::GyroG => ("Gyro g-sensitivity G", "deg/h/g"),
        }
    }

    /// The chip's values and 1-sigmas in the plot's unit: rows of 3 (one
    /// row for the vectors, G's three rows), if the group was estimated.
    fn values(self, a: &AccelEntry, g: &GyroEntry) -> Option<(Rows, Rows)> {
        let est = |e: Option<Estimate>| e.is_some_and(|e| e.is_estimated());
        let one = |v: Option<[f64; 3]>, s: Option<[f64; 3]>, unit: f64| {
            Some((vec![v?.map(|x| x * unit)], vec![s?.map(|x| x * unit)]))
        };
        match self {
            Group::GyroBiasTc if est(g.bias_tc) => {
                one(g.bias_tc_dps_per_c, g.bias_tc_sigma_dps_per_c, 3600.0)
            }
            Group::AccelBiasTc if est(a.bias_tc) => one(
                a.bias_tc_mps2_per_c,
                a.bias_tc_sigma_mps2_per_c,
                1.0 / UG_MPS2,
            ),
            Group::GyroScaleTc if est(g.scale_tc) => {
                one(g.scale_tc_per_c, g.scale_tc_sigma_per_c, 1e6)
            }
            Group::AccelScaleTc if est(a.scale_tc) => {
                one(a.scale_tc_per_c, a.scale_tc_sigma_per_c, 1e6)
            }
            Group::GyroG if est(g.g) => {
                let unit = 3600.0 * STANDARD_GRAVITY_MPS2;
                let m = |m: [[f64; 3]; 3]| m.iter().map(|r| r.map(|x| x * unit)).collect();
                Some((m(g.g_dps_per_mps2?), m(g.g_sigma_dps_per_mps2?)))
            }
            _ => None,
        }
    }
}

/// One group per chip with 1-sigma error bars: the x, y, z elements side by
/// side around the chip's index (G: a colour per row, its columns x, y, z
/// side by side). `None` when no chip estimated the group.
fn group_plot(r: &RunReport, group: Group) -> Option<PlotSpec> {
    let rows = if group == Group::GyroG { 3 } else { 1 };
    // series[row or axis]: points and sigmas
    let mut pts = vec![(Vec::new(), Vec::new()); 3];
    for c in &r.calibration.chip {
        let (Some(a), Some(g)) = (&c.accel, &c.gyro) else {
            continue;
        };
        let Some((v, s)) = group.values(a, g) else {
            continue;
        };
        for (row, (v, s)) in v.iter().zip(&s).enumerate() {
            for k in 0..3 {
                let (series, slot) = if rows == 1 { (k, k) } else { (row, k) };
                let x = c.index as f64 + (slot as f64 - 1.0) * 0.22;
                pts[series].0.push((x, v[k]));
                pts[series].1.push(s[k]);
            }
        }
    }
    if pts.iter().all(|p| p.0.is_empty()) {
        return None;
    }
    let (what, unit) = group.title_unit();
    let names: [&str; 3] = if rows == 1 {
        ["x", "y", "z"]
    } else {
        ["row x (columns x, y, z)", "row y", "row z"]
    };
    Some(PlotSpec {
        title: format!("{what} per chip (1-sigma bars)"),
        x_label: "chip".into(),
        y_label: unit.to_string(),
        log_x: false,
        log_y: false,
        integer_x: true,
        legend: SeriesLabelPosition::UpperRight,
        series: pts
            .into_iter()
            .zip(names)
            .enumerate()
            .map(|(k, ((points, sigma), name))| Series {
                name: Some(name.into()),
                points,
                color: PALETTE[k],
                mark: Mark::PointsWithErrors(sigma),
            })
            .collect(),
    })
}

/// Per chip every estimated coefficient with its 1-sigma.
fn sigma_table(r: &RunReport) -> Table {
    let mut t = Table::new(&[
        "Chip",
        "Gyro bias tempco x/y/z (deg/h/degC)",
        "Accel bias tempco x/y/z (ug/degC)",
        "Gyro scale tempco x/y/z (ppm/degC)",
        "Accel scale tempco x/y/z (ppm/degC)",
        "Gyro G diagonal xx/yy/zz (deg/h/g)",
        "Gyro G largest off-diagonal (deg/h/g)",
    ]);
    let pm = |v: f64, s: f64, p: usize| format!("{v:.p$} ± {s:.p$}");
    for c in &r.calibration.chip {
        let (Some(a), Some(g)) = (&c.accel, &c.gyro) else {
            t.row(uncalibrated_row(c, t.header.len()));
            continue;
        };
        let mut row = vec![c.index.to_string()];
        for (group, p) in [
            (Group::GyroBiasTc, 1),
            (Group::AccelBiasTc, 1),
            (Group::GyroScaleTc, 1),
            (Group::AccelScaleTc, 1),
        ] {
            row.push(match group.values(a, g) {
                Some((v, s)) => (0..3)
                    .map(|k| pm(v[0][k], s[0][k], p))
                    .collect::<Vec<_>>()
                    .join(" / "),
                None => "not estimated".into(),
            });
        }
        match Group::GyroG.values(a, g) {
            Some((v, s)) => {
                row.push(
                    (0..3)
                        .map(|k| pm(v[k][k], s[k][k], 1))
                        .collect::<Vec<_>>()
                        .join(" / "),
                );
                let (mut at, mut big) = ((0, 1), -1.0);
                for (i, j) in [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)] {
                    if v[i][j].abs() > big {
                        (at, big) = ((i, j), v[i][j].abs());
                    }
                }
                let axis = ["x", "y", "z"];
                row.push(format!(
                    "{}{}: {}",
                    axis[at.0],
                    axis[at.1],
                    pm(v[at.0][at.1], s[at.0][at.1], 1)
                ));
            }
            None => row.extend(["not estimated".to_string(), String::new()]),
        }
        t.row(row);
    }
    t
}

fn shift_cell(s: &Shift, p: usize) -> String {
    format!("{:.p$} ({:.1} sigma)", s.largest, s.sigmas)
}

fn effect_section(e: &[ModelEffect]) -> Vec<Block> {
    let mut t = Table::new(&[
        "Chip",
        "Accel K (ppm)",
        "Accel bias (ug)",
        "Gyro K (ppm)",
        "Gyro bias (deg/h)",
    ]);
    for m in e {
        t.row(vec![
            m.index.to_string(),
            shift_cell(&m.accel_k_ppm, 1),
            shift_cell(&m.accel_b_ug, 1),
            shift_cell(&m.gyro_k_ppm, 1),
            shift_cell(&m.gyro_b_dph, 2),
        ]);
    }
    vec![
        Block::Heading("What the temperature model changed".into()),
        Block::Para(
            "Per chip, the linear-model solve (K and b only) of the same calibration data less the full solve, both at the chip's mean calibration temperature: the largest difference over each group's elements, and in units of the full solve's 1-sigma. This is what a calibration ignoring the temperature and G would have got wrong.".into(),
        ),
        Block::Table(t),
    ]
}

fn effect_plot(e: &[ModelEffect]) -> PlotSpec {
    type Sigmas = fn(&ModelEffect) -> f64;
    let groups: [(&str, Sigmas); 4] = [
        ("accel K", |m| m.accel_k_ppm.sigmas),
        ("accel b", |m| m.accel_b_ug.sigmas),
        ("gyro K", |m| m.gyro_k_ppm.sigmas),
        ("gyro b", |m| m.gyro_b_dph.sigmas),
    ];
    PlotSpec {
        title: "Linear-model solve less the full solve, in 1-sigma".into(),
        x_label: "chip".into(),
        y_label: "largest |difference| / 1-sigma".into(),
        log_x: false,
        log_y: false,
        integer_x: true,
        legend: SeriesLabelPosition::UpperRight,
        series: groups
            .iter()
            .enumerate()
            .map(|(k, (name, f))| Series {
                name: Some(name.to_string()),
                points: e.iter().map(|m| (m.index as f64, f(m))).collect(),
                color: PALETTE[k],
                mark: Mark::Points,
            })
            .collect(),
    }
}

/// Per chip, the temperature part of the model and the gyro's G (only when
/// some chip holds the thermal model), and how far it moved the biases.
fn coefficients_table(r: &RunReport) -> Vec<Block> {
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
