//! The specs of the report's plots (drawn by [`crate::plot::render`]): the
//! chips' parameter spread, the residuals before and after calibration, the
//! verification errors per pose and rotation, and the Allan deviation.

use super::RunReport;
use super::doc::max3;
use crate::MG_MPS2;
use crate::allan::BoardAllan;
use crate::calfile::ChipEntry;
use crate::plot::{GREY, Mark, PALETTE, PlotSpec, Series};
use crate::verify::{BoardVerification, ChipVerification};
use plotters::prelude::SeriesLabelPosition;

/// Which calibration parameter a spread plot shows.
#[derive(Clone, Copy)]
pub(super) enum Param {
    Scale,
    Misalignment,
    Bias,
}

pub(super) fn spread_plot(r: &RunReport, accel: bool, param: Param) -> PlotSpec {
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

pub(super) fn residual_plot(r: &RunReport, accel: bool) -> PlotSpec {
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

pub(super) fn pose_plot(v: &BoardVerification) -> PlotSpec {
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

pub(super) fn rotation_plot(v: &BoardVerification) -> PlotSpec {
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

pub(super) fn allan_plot(a: &BoardAllan, gyro: bool) -> PlotSpec {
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
