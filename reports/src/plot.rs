//! SVG plots (plotters' SVG backend into strings, embedded inline in the
//! HTML report). Text is drawn as SVG `<text>` in the generic `sans-serif`
//! family: no font file, no network.

use crate::{ReportError, Result};
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;

/// How a series is drawn.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Mark {
    Line {
        width: u32,
    },
    Points,
    /// Points with vertical 1-sigma error bars: one sigma per point (same
    /// unit as y).
    PointsWithErrors(Vec<f64>),
}

impl Series {
    /// The y extent of point `i` (the error bar's ends where it has one).
    fn y_extent(&self, i: usize) -> [f64; 2] {
        let y = self.points[i].1;
        match &self.mark {
            Mark::PointsWithErrors(sigma) => {
                let s = sigma.get(i).copied().unwrap_or(0.0).abs();
                [y - s, y + s]
            }
            _ => [y, y],
        }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct Series {
    pub name: Option<String>,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    pub mark: Mark,
}

#[derive(Debug, Clone)]
pub(crate) struct PlotSpec {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    /// x values are counts (chip index, pose number): label them as integers.
    pub integer_x: bool,
    /// Where the legend goes (away from the data).
    pub legend: SeriesLabelPosition,
    pub series: Vec<Series>,
}

pub(crate) const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];
pub(crate) const GREY: RGBColor = RGBColor(170, 170, 170);

const SIZE: (u32, u32) = (720, 380);

fn bounds(values: impl Iterator<Item = f64>, log: bool) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite() && (!log || *v > 0.0)) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return None;
    }
    if log {
        Some((lo / 1.5, hi * 1.5))
    } else {
        let pad = if hi > lo {
            (hi - lo) * 0.08
        } else {
            lo.abs().max(1.0) * 0.1
        };
        Some((lo - pad, hi + pad))
    }
}

/// Render `spec` to an SVG document (a string starting with `<svg`).
pub(crate) fn render(spec: &PlotSpec) -> Result<String> {
    let err = |m: String| ReportError::Plot {
        plot: spec.title.clone(),
        message: m,
    };
    let pts = || spec.series.iter().flat_map(|s| s.points.iter());
    let x =
        bounds(pts().map(|p| p.0), spec.log_x).ok_or_else(|| err("no finite x values".into()))?;
    let ys = spec
        .series
        .iter()
        .flat_map(|s| (0..s.points.len()).flat_map(|i| s.y_extent(i)));
    let y = bounds(ys, spec.log_y).ok_or_else(|| err("no finite y values".into()))?;
    let r = match (spec.log_x, spec.log_y) {
        (false, false) => draw(spec, x.0..x.1, y.0..y.1),
        (true, true) => draw(spec, (x.0..x.1).log_scale(), (y.0..y.1).log_scale()),
        (false, true) => draw(spec, x.0..x.1, (y.0..y.1).log_scale()),
        (true, false) => draw(spec, (x.0..x.1).log_scale(), y.0..y.1),
    };
    r.map_err(err)
}

fn draw<X, Y>(spec: &PlotSpec, x: X, y: Y) -> Result<String, String>
where
    X: AsRangedCoord<Value = f64>,
    Y: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&spec.title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x, y)
            .map_err(|e| e.to_string())?;
        let int_fmt = |x: &f64| format!("{x:.0}");
        let mut mesh = chart.configure_mesh();
        if spec.integer_x {
            mesh.x_label_formatter(&int_fmt);
        }
        mesh.x_desc(spec.x_label.as_str())
            .y_desc(spec.y_label.as_str())
            .label_style(("sans-serif", 12))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| e.to_string())?;
        let mut any_legend = false;
        for s in &spec.series {
            let shown = |p: &(f64, f64)| {
                p.0.is_finite()
                    && p.1.is_finite()
                    && (!spec.log_x || p.0 > 0.0)
                    && (!spec.log_y || p.1 > 0.0)
            };
            let pts: Vec<(f64, f64)> = s.points.iter().copied().filter(shown).collect();
            let color = s.color;
            let anno = match &s.mark {
                Mark::Line { width } => chart
                    .draw_series(LineSeries::new(pts, color.stroke_width(*width)))
                    .map_err(|e| e.to_string())?,
                Mark::Points => chart
                    .draw_series(PointSeries::of_element(
                        pts,
                        3,
                        color.filled(),
                        &|c, sz, st| EmptyElement::at(c) + Circle::new((0, 0), sz, st),
                    ))
                    .map_err(|e| e.to_string())?,
                Mark::PointsWithErrors(_) => {
                    let bars: Vec<(f64, [f64; 2], f64)> = (0..s.points.len())
                        .filter(|i| shown(&s.points[*i]))
                        .map(|i| (s.points[i].0, s.y_extent(i), s.points[i].1))
                        .filter(|(_, e, _)| e.iter().all(|v| v.is_finite()))
                        .collect();
                    chart
                        .draw_series(bars.iter().map(|(x, [lo, hi], y)| {
                            ErrorBar::new_vertical(*x, *lo, *y, *hi, color.stroke_width(1), 6)
                        }))
                        .map_err(|e| e.to_string())?;
                    chart
                        .draw_series(PointSeries::of_element(
                            pts,
                            3,
                            color.filled(),
                            &|c, sz, st| EmptyElement::at(c) + Circle::new((0, 0), sz, st),
                        ))
                        .map_err(|e| e.to_string())?
                }
            };
            if let Some(name) = &s.name {
                any_legend = true;
                anno.label(name.as_str()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
                });
            }
        }
        if any_legend {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 12))
                .position(spec.legend.clone())
                .draw()
                .map_err(|e| e.to_string())?;
        }
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}
