//! The report's sections in reading order, as [`Block`]s: the summary, the
//! per-chip tables, the achieved 1-sigma against the plan's prediction, the
//! verification drive, the array noise and the Allan analysis; [`blocks`]
//! assembles them with the plots.

use super::doc::{Block, Table, chip_status, hms, max3, rms, uncalibrated_row, v3, verdict_word};
use super::plots::{Param, allan_plot, pose_plot, residual_plot, rotation_plot, spread_plot};
use super::temperature::thermal_section;
use super::{FAR_ABOVE_PREDICTION, PredictedSigma, RunReport};
use crate::allan::BoardAllan;
use crate::plot;
use crate::verify::{BoardVerification, ChipVerification};
use crate::{MG_MPS2, Result};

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

pub(super) fn blocks(r: &RunReport, with_plots: bool) -> Result<Vec<Block>> {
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
    b.extend(thermal_section(r, with_plots)?);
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
    if let Some(m) = &r.motion {
        b.extend(super::motion::motion_section(m));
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
