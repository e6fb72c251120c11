//! The thermal section of the run report: per chip and sensor each
//! parameter of the thermal model against temperature (the points with
//! their 1-sigma error bars, the fitted polynomial, the residuals), the
//! worst residual and the model's worst 1-sigma over the valid range, and
//! the chamber's and the chips' temperature over the run.
//!
//! [`ThermalReport`] is built from the chips' [`ChipThermal`] (as fitted,
//! or read back with [`crate::calfile::CalibrationFile::chip_thermals`]),
//! the plan's temperature points as the run left them ([`PointRecord`]:
//! solved, or missing and why) and, when the run recorded it, a
//! [`TemperatureTrace`]; it renders a Markdown part (tables) and an HTML
//! part (tables and inline SVG plots). What it shows beside the
//! calibration's models is [`ThermalRecord`], kept in the sealed
//! `report.json` ([`crate::report::RunReport::thermal`]) so that `station
//! report` redraws the section from it ([`ThermalReport::of`]).
//!
//! Must not: read the run directory or fit anything (the station does).
//!
//! Display units: K as ppm (its deviation from the identity), the gyro's b
//! in deg/h, the accelerometer's b in mg, G in deg/h per m/s^2.

use crate::calfile::CalibrationFile;
use crate::plot::{self, GREY, Mark, PALETTE, PlotSpec, Series};
use crate::{MG_MPS2, Result};
use plotters::prelude::SeriesLabelPosition;
use procedures::sensor::Sensor;
use procedures::thermal::{ChipThermal, Param, ParamThermal};
use serde::{Deserialize, Serialize};

/// The chamber's and the chips' temperature over the run, on one time
/// base.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TemperatureTrace {
    /// Run time, s.
    pub t_s: Vec<f64>,
    /// The chamber's air (its own sensor), degC.
    pub chamber_c: Vec<f64>,
    /// (chip index, its temperature from the frames at each `t_s`, degC).
    pub chips_c: Vec<(usize, Vec<f64>)>,
}

/// One temperature point of the plan as the run left it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointRecord {
    /// 1-based, as the steps name it (`T2/3`).
    pub point: usize,
    /// The chamber's set point, degC.
    pub setpoint_c: f64,
    /// The chips' measured temperature at the point (the mean over the
    /// chips of each one's mean over the point's windows), degC; `None`
    /// for a missing point.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measured_c: Option<f64>,
    /// Why the point has no calibration (`None`: it was solved).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub missing: Option<String>,
}

/// The points a thermal model needs at the least.
pub const MIN_POINTS: usize = 2;

/// What the thermal section shows beside the calibration file's thermal
/// models: `report.json`'s `thermal`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThermalRecord {
    /// Every calibration point of the plan, in run order.
    pub points: Vec<PointRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trace: Option<TemperatureTrace>,
}

/// The thermal section's input.
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalReport {
    pub chips: Vec<ChipThermal>,
    /// The plan's points (empty: not known, nothing said of them).
    pub points: Vec<PointRecord>,
    pub trace: Option<TemperatureTrace>,
}

/// A parameter in its display unit.
fn display(p: Param, sensor: Sensor) -> (&'static str, f64, f64) {
    // (unit, scale, offset subtracted after scaling)
    match (p, sensor) {
        (Param::K { row, col }, _) => ("ppm", 1e6, if row == col { 1e6 } else { 0.0 }),
        (Param::B { .. }, Sensor::Gyro) => ("deg/h", 3600.0, 0.0),
        (Param::B { .. }, Sensor::Accel) => ("mg", 1.0 / MG_MPS2, 0.0),
        (Param::G { .. }, _) => ("deg/h/(m/s^2)", 3600.0, 0.0),
    }
}

/// The worst residual at the points (display unit) and the model's worst
/// 1-sigma over its valid range (every 1 degC and the edges).
fn worst(p: &ParamThermal, sensor: Sensor) -> (f64, f64) {
    let (_, s, _) = display(p.param, sensor);
    let (lo, hi) = p.fit.valid_c;
    let mut t = lo;
    let mut sigma: f64 = 0.0;
    loop {
        sigma = sigma.max(p.fit.eval(t).sigma);
        if t >= hi {
            break;
        }
        t = (t + 1.0).min(hi);
    }
    (p.fit.worst_residual * s, sigma * s)
}

fn fmt(x: f64) -> String {
    if x == 0.0 {
        "0".into()
    } else if x.abs() >= 0.01 && x.abs() < 1e5 {
        format!("{x:.3}")
    } else {
        format!("{x:.3e}")
    }
}

/// One table row per parameter: name, unit, order, value at the reference
/// and slope there, the worst residual and 1-sigma.
fn rows(p: &ParamThermal, sensor: Sensor, ref_c: f64) -> [String; 8] {
    let (unit, s, off) = display(p.param, sensor);
    let (res, sig) = worst(p, sensor);
    [
        p.param.name(),
        unit.to_string(),
        p.fit.order().to_string(),
        fmt(p.fit.eval(ref_c).value * s - off),
        fmt(p.fit.slope(ref_c) * s),
        fmt(res),
        format!("{:.2}", p.fit.residual_chi_rms),
        fmt(sig),
    ]
}

const HEAD: [&str; 8] = [
    "parameter",
    "unit",
    "order",
    "at t_ref",
    "slope /degC",
    "worst residual",
    "residual chi RMS",
    "worst 1-sigma over the range",
];

impl ThermalReport {
    /// The section of a report: the thermal models `file` holds (its
    /// calibrated chips') and `record`.
    pub fn of(file: &CalibrationFile, record: &ThermalRecord) -> Self {
        ThermalReport {
            chips: file.chip_thermals().into_iter().flatten().collect(),
            points: record.points.clone(),
            trace: record.trace.clone(),
        }
    }

    /// The points' table (point, set point, measured, status).
    fn points_table(&self) -> (Vec<String>, Vec<Vec<String>>) {
        let head = ["point", "set point (degC)", "chips at (degC)", "status"];
        let rows = self
            .points
            .iter()
            .map(|p| {
                vec![
                    p.point.to_string(),
                    format!("{:.1}", p.setpoint_c),
                    p.measured_c.map_or("-".into(), |t| format!("{t:.2}")),
                    match &p.missing {
                        None => "solved".into(),
                        Some(why) => format!("missing: {why}"),
                    },
                ]
            })
            .collect();
        (head.map(String::from).to_vec(), rows)
    }

    /// What the points allow, in words: nothing when every point was
    /// solved.
    pub fn points_note(&self) -> Option<String> {
        let solved = self.points.iter().filter(|p| p.missing.is_none()).count();
        let missing: Vec<String> = self
            .points
            .iter()
            .filter(|p| p.missing.is_some())
            .map(|p| format!("point {} ({} degC)", p.point, p.setpoint_c))
            .collect();
        if missing.is_empty() {
            return None;
        }
        let of = format!(
            "{solved} of {} temperature points solved, missing {}",
            self.points.len(),
            missing.join(", ")
        );
        Some(if solved < MIN_POINTS {
            format!(
                "Too few points for a thermal model: {of}; a thermal model needs {MIN_POINTS} or more. Resume the run to calibrate the missing points."
            )
        } else {
            format!(
                "The thermal model covers only the solved points: {of}. Resume the run to calibrate the missing points."
            )
        })
    }

    /// The Markdown part: the points, per chip its range and one table per
    /// sensor.
    pub fn markdown(&self) -> String {
        let mut s = String::from("## Thermal model\n\n");
        s.push_str(
            "Per chip and parameter a polynomial in temperature about the chip's reference, its order chosen by the held-out residual; the worst residual is at the points, the worst 1-sigma the model's over its valid range (compensation clamps outside it).\n\n",
        );
        if !self.points.is_empty() {
            let (head, rows) = self.points_table();
            s.push_str(&format!(
                "| {} |\n|{}\n",
                head.join(" | "),
                "---|".repeat(head.len())
            ));
            for r in rows {
                s.push_str(&format!("| {} |\n", r.join(" | ")));
            }
            s.push('\n');
        }
        if let Some(note) = self.points_note() {
            s.push_str(&note);
            s.push_str("\n\n");
        }
        if self.chips.is_empty() {
            s.push_str("No chip has a thermal model.\n\n");
        } else {
            s.push_str(&self.summary_md());
        }
        for c in &self.chips {
            s.push_str(&format!(
                "### Chip {}: reference {:.2} degC, valid {:.2}..{:.2} degC, {} points\n\n",
                c.index,
                c.ref_c,
                c.valid_c.0,
                c.valid_c.1,
                c.points_c.len()
            ));
            for st in [&c.accel, &c.gyro] {
                s.push_str(&format!(
                    "{}:\n\n| {} |\n|{}\n",
                    st.sensor,
                    HEAD.join(" | "),
                    "---|".repeat(8)
                ));
                for p in &st.params {
                    s.push_str(&format!(
                        "| {} |\n",
                        rows(p, st.sensor, c.ref_c).join(" | ")
                    ));
                }
                s.push('\n');
            }
        }
        if let Some(t) = &self.trace {
            s.push_str(&format!(
                "Temperatures over the run: chamber {:.1}..{:.1} degC, chips {:.1}..{:.1} degC over {:.1} h.\n",
                min(&t.chamber_c),
                max(&t.chamber_c),
                t.chips_c.iter().map(|c| min(&c.1)).fold(f64::INFINITY, f64::min),
                t.chips_c.iter().map(|c| max(&c.1)).fold(f64::NEG_INFINITY, f64::max),
                t.t_s.last().copied().unwrap_or(0.0) / 3600.0
            ));
        }
        s
    }

    /// Per sensor and group (K, b, G) the worst residual and 1-sigma over
    /// every chip.
    fn summary_md(&self) -> String {
        let mut s = String::from(
            "| sensor | group | unit | worst residual | worst 1-sigma over the range | chip |\n|---|---|---|---|---|---|\n",
        );
        for sensor in [Sensor::Accel, Sensor::Gyro] {
            for (group, pick) in [
                (
                    "K",
                    (|p: &Param| matches!(p, Param::K { .. })) as fn(&Param) -> bool,
                ),
                ("b", |p| matches!(p, Param::B { .. })),
                ("G", |p| matches!(p, Param::G { .. })),
            ] {
                let mut best: Option<(f64, f64, usize, &str)> = None;
                for c in &self.chips {
                    for p in c.sensor(sensor).params.iter().filter(|p| pick(&p.param)) {
                        let (r, sg) = worst(p, sensor);
                        let (unit, _, _) = display(p.param, sensor);
                        let b = best.get_or_insert((0.0, 0.0, c.index, unit));
                        if r > b.0 {
                            *b = (r, b.1.max(sg), c.index, unit);
                        } else {
                            b.1 = b.1.max(sg);
                        }
                    }
                }
                if let Some((r, sg, chip, unit)) = best {
                    s.push_str(&format!(
                        "| {sensor} | {group} | {unit} | {} | {} | {chip} |\n",
                        fmt(r),
                        fmt(sg)
                    ));
                }
            }
        }
        s.push('\n');
        s
    }

    /// The HTML part: the tables and, per chip and sensor, the biases
    /// against temperature and every parameter's residuals; the
    /// temperatures over the run.
    pub fn html(&self) -> Result<String> {
        let mut h = String::from("<section id=\"thermal\">\n<h2>Thermal model</h2>\n");
        if !self.points.is_empty() {
            let (head, rows) = self.points_table();
            h.push_str(&format!(
                "<table>\n<tr><th>{}</th></tr>\n",
                head.iter()
                    .map(|c| esc(c))
                    .collect::<Vec<_>>()
                    .join("</th><th>")
            ));
            for r in rows {
                h.push_str(&format!(
                    "<tr><td>{}</td></tr>\n",
                    r.iter()
                        .map(|c| esc(c))
                        .collect::<Vec<_>>()
                        .join("</td><td>")
                ));
            }
            h.push_str("</table>\n");
        }
        if let Some(note) = self.points_note() {
            h.push_str(&format!("<p>{}</p>\n", esc(&note)));
        }
        if self.chips.is_empty() {
            h.push_str("<p>No chip has a thermal model.</p>\n");
        }
        if let Some(t) = &self.trace {
            h.push_str(&plot::render(&trace_plot(t))?);
            h.push('\n');
        }
        for c in &self.chips {
            h.push_str(&format!(
                "<h3>Chip {}: reference {:.2} degC, valid {:.2}..{:.2} degC</h3>\n",
                c.index, c.ref_c, c.valid_c.0, c.valid_c.1
            ));
            for st in [&c.accel, &c.gyro] {
                h.push_str(&format!(
                    "<table>\n<tr><th>{}</th></tr>\n",
                    HEAD.join("</th><th>")
                ));
                for p in &st.params {
                    h.push_str(&format!(
                        "<tr><td>{}</td></tr>\n",
                        rows(p, st.sensor, c.ref_c).join("</td><td>")
                    ));
                }
                h.push_str("</table>\n");
                h.push_str(&plot::render(&bias_plot(c, st.sensor))?);
                h.push('\n');
                h.push_str(&plot::render(&residual_plot(c, st.sensor))?);
                h.push('\n');
            }
        }
        h.push_str("</section>\n");
        Ok(h)
    }
}

/// Text for HTML (as the report's own cells are escaped).
fn esc(s: &str) -> String {
    html_escape::encode_quoted_attribute(s).into_owned()
}

fn min(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::INFINITY, f64::min)
}
fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
}

/// The three biases against temperature: points with 1-sigma bars, the
/// fitted curves.
fn bias_plot(c: &ChipThermal, sensor: Sensor) -> PlotSpec {
    let mut series = Vec::new();
    for (axis, &color) in PALETTE.iter().enumerate().take(3) {
        let Some(p) = c.sensor(sensor).get(Param::B { axis }) else {
            continue;
        };
        let (_, s, _) = display(p.param, sensor);
        series.push(Series {
            name: Some(p.param.name()),
            points: p.points.iter().map(|q| (q.temp_c, q.value * s)).collect(),
            color,
            mark: Mark::Points,
        });
        for q in &p.points {
            series.push(Series {
                name: None,
                points: vec![
                    (q.temp_c, (q.value - q.sigma) * s),
                    (q.temp_c, (q.value + q.sigma) * s),
                ],
                color,
                mark: Mark::Line { width: 1 },
            });
        }
        let (lo, hi) = p.fit.valid_c;
        let curve = (0..=60)
            .map(|k| {
                let t = lo + (hi - lo) * k as f64 / 60.0;
                (t, p.fit.eval(t).value * s)
            })
            .collect();
        series.push(Series {
            name: None,
            points: curve,
            color,
            mark: Mark::Line { width: 2 },
        });
    }
    let unit = display(Param::B { axis: 0 }, sensor).0;
    PlotSpec {
        title: format!("chip {} {sensor} bias against temperature", c.index),
        x_label: "temperature (degC)".into(),
        y_label: format!("bias ({unit})"),
        log_x: false,
        log_y: false,
        integer_x: false,
        legend: SeriesLabelPosition::UpperLeft,
        series,
    }
}

/// Every parameter's residuals at the points, in its own sigmas.
fn residual_plot(c: &ChipThermal, sensor: Sensor) -> PlotSpec {
    let st = c.sensor(sensor);
    type Pick = fn(&Param) -> bool;
    let groups: [(&str, Pick); 3] = [
        ("K", |p| matches!(p, Param::K { .. })),
        ("b", |p| matches!(p, Param::B { .. })),
        ("G", |p| matches!(p, Param::G { .. })),
    ];
    let mut series = Vec::new();
    for (k, (name, pick)) in groups.iter().enumerate() {
        let pts: Vec<(f64, f64)> = st
            .params
            .iter()
            .filter(|p| pick(&p.param))
            .flat_map(|p| {
                p.points
                    .iter()
                    .map(|q| (q.temp_c, (q.value - p.fit.eval(q.temp_c).value) / q.sigma))
            })
            .collect();
        if !pts.is_empty() {
            series.push(Series {
                name: Some(format!("{name} residuals")),
                points: pts,
                color: PALETTE[k],
                mark: Mark::Points,
            });
        }
    }
    let (lo, hi) = c.valid_c;
    series.push(Series {
        name: None,
        points: vec![(lo, 0.0), (hi, 0.0)],
        color: GREY,
        mark: Mark::Line { width: 1 },
    });
    PlotSpec {
        title: format!("chip {} {sensor}: residuals at the points", c.index),
        x_label: "temperature (degC)".into(),
        y_label: "residual (sigma)".into(),
        log_x: false,
        log_y: false,
        integer_x: false,
        legend: SeriesLabelPosition::UpperRight,
        series,
    }
}

/// The chamber's and the chips' temperature over the run.
fn trace_plot(t: &TemperatureTrace) -> PlotSpec {
    let h = |i: usize| t.t_s[i] / 3600.0;
    let mut series = vec![Series {
        name: Some("chamber air".into()),
        points: (0..t.t_s.len().min(t.chamber_c.len()))
            .map(|i| (h(i), t.chamber_c[i]))
            .collect(),
        color: GREY,
        mark: Mark::Line { width: 2 },
    }];
    for (k, (index, temps)) in t.chips_c.iter().enumerate() {
        series.push(Series {
            name: (k == 0).then(|| "chips".to_string()),
            points: (0..t.t_s.len().min(temps.len()))
                .map(|i| (h(i), temps[i]))
                .collect(),
            color: PALETTE[(1 + index) % PALETTE.len()],
            mark: Mark::Line { width: 1 },
        });
    }
    PlotSpec {
        title: "chamber and chip temperatures over the run".into(),
        x_label: "run time (h)".into(),
        y_label: "temperature (degC)".into(),
        log_x: false,
        log_y: false,
        integer_x: false,
        legend: SeriesLabelPosition::LowerRight,
        series,
    }
}
