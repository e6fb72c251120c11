//! The temperature model's section: per chip the temperature coefficients
//! and the gyro's G that the solve estimated, and how far they moved the
//! biases over the calibration's temperature range.

use super::RunReport;
use super::doc::{Block, Table, max3, uncalibrated_row, v3};
use crate::calfile::ChipEntry;

/// Per chip, the temperature part of the model and the gyro's G (only when
/// some chip holds the thermal model): what the temperature model changed.
pub(super) fn thermal_section(r: &RunReport) -> Vec<Block> {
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
