//! The thermal part of the calibration file: schema version 3
//! ([`THERMAL_SCHEMA_VERSION`]).
//!
//! A version 3 file is a version 2 file (every field of it, unchanged)
//! plus:
//!
//! - `[thermal]` ([`ThermalSection`]): the run's temperature set points and
//!   the fit's settings;
//! - per calibrated chip, `[chip.thermal]` ([`ChipThermalEntry`]): the
//!   polynomials' reference temperature, the valid range, the temperature of
//!   each point, and one `[[chip.thermal.accel]]` / `[[chip.thermal.gyro]]`
//!   table per parameter ([`ParamEntry`]): its name and unit as the sensor
//!   model names them (`K_xy`, `b_z`, `G_yx`, see
//!   [`procedures::thermal::Param`]), the coefficients `c0..c3` of
//!   `p(T) = sum c_k (T - reference_temperature_c)^k` (unit per degC^k)
//!   with their 1-sigma and covariance, the parameter's own valid range, the
//!   fit's residuals and the points it was fitted to.
//!
//! The chip's `[chip.accel]` / `[chip.gyro]` then hold the thermal model at
//! its reference temperature (K, b and G there; b_tc and s_tc the
//! polynomials' slopes there; 1-sigma from the coefficients' covariance),
//! so a reader of version 2 has the best single-temperature model, and
//! their residual RMS, condition and observations are those of the point
//! nearest the reference.
//!
//! A version 1 or 2 file has no thermal part (one is refused); a version 3
//! file needs it for every calibrated chip. Loading refuses, naming the
//! field: an unknown field, an unknown or repeated parameter, a wrong unit,
//! more than 4 coefficients (order > 3), a coefficient without its 1-sigma,
//! a covariance of the wrong shape, NaN, a range whose min exceeds its max.

use super::{CalibrationFile, CalibrationMeta};
use crate::verify::BoardVerification;
use crate::{ReportError, Result};
use nalgebra::Vector3;
use procedures::board::BoardGeometry;
use procedures::sensor::{Sensor, SensorModel};
use procedures::solve::{ChipCalibration, Estimate, SensorCalibration, TempRange, decompose};
use procedures::thermal::{
    ChipPoint, ChipThermal, FitOptions, Param, ParamThermal, SensorThermal, ThermalFit,
    ThermalPoint,
};
use serde::{Deserialize, Serialize};
use std::fmt::Display;
use std::path::Path;

/// The schema of a calibration file with a thermal model.
pub const THERMAL_SCHEMA_VERSION: u32 = 3;

/// `[thermal]`: how the thermal model was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThermalSection {
    /// The plan's temperature set points, degC, in run order.
    pub set_points_c: Vec<f64>,
    /// The highest polynomial order the fit tried (0..=3).
    pub max_order: usize,
    /// How much a higher order had to lower the held-out residual (0.05: 5 %).
    pub min_gain: f64,
}

impl ThermalSection {
    pub fn new(set_points_c: &[f64], opts: &FitOptions) -> Self {
        ThermalSection {
            set_points_c: set_points_c.to_vec(),
            max_order: opts.max_order,
            min_gain: opts.min_gain,
        }
    }
}

/// `[[chip.thermal.accel]]` / `[[chip.thermal.gyro]]`: one parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamEntry {
    /// `K_xy`, `b_x`, `G_zx`: see the module docs.
    pub param: String,
    /// The parameter's unit (`1`, `m/s^2`, `deg/s`, `deg/s/(m/s^2)`).
    pub unit: String,
    /// c0..c_order, unit per degC^k, about the chip's reference temperature.
    pub coeffs: Vec<f64>,
    /// 1-sigma of each coefficient.
    pub coeff_sigmas: Vec<f64>,
    /// The coefficients' covariance, (order+1) x (order+1).
    pub covariance: Vec<Vec<f64>>,
    /// The parameter's valid range (its points' span), degC.
    pub valid_min_c: f64,
    pub valid_max_c: f64,
    /// Weighted RMS of the residuals at the points, in sigmas.
    pub residual_chi_rms: f64,
    /// Worst absolute residual at the points, the parameter's unit.
    pub worst_residual: f64,
    /// Orders the fit tried (0 to this minus one).
    pub orders_tried: usize,
    /// The orders that had a held-out residual, and those residuals
    /// (weighted RMS, in sigmas).
    pub heldout_orders: Vec<usize>,
    pub heldout_rms: Vec<f64>,
    /// The points the polynomial was fitted to: temperature (degC), value
    /// and 1-sigma (the parameter's unit).
    pub point_temps_c: Vec<f64>,
    pub point_values: Vec<f64>,
    pub point_sigmas: Vec<f64>,
}

impl ParamEntry {
    fn of(p: &ParamThermal, sensor: Sensor) -> Self {
        let f = &p.fit;
        let n = f.coeffs.len();
        let (heldout_orders, heldout_rms) = f
            .heldout
            .iter()
            .enumerate()
            .filter_map(|(k, h)| h.map(|h| (k, h)))
            .unzip();
        ParamEntry {
            param: p.param.name(),
            unit: p.param.unit(sensor),
            coeffs: f.coeffs.clone(),
            coeff_sigmas: f.sigmas.clone(),
            covariance: f.covariance.chunks(n).map(<[f64]>::to_vec).collect(),
            valid_min_c: f.valid_c.0,
            valid_max_c: f.valid_c.1,
            residual_chi_rms: f.residual_chi_rms,
            worst_residual: f.worst_residual,
            orders_tried: f.heldout.len(),
            heldout_orders,
            heldout_rms,
            point_temps_c: p.points.iter().map(|q| q.temp_c).collect(),
            point_values: p.points.iter().map(|q| q.value).collect(),
            point_sigmas: p.points.iter().map(|q| q.sigma).collect(),
        }
    }

    /// Check the entry (`at` its dotted name) and give back the parameter.
    fn check(&self, sensor: Sensor, at: &str) -> std::result::Result<Param, (String, String)> {
        let bad = |f: &str, r: String| Err((format!("{at}.{f}"), r));
        let Some(param) = Param::parse(&self.param) else {
            return bad(
                "param",
                format!(
                    "'{}' is not a parameter of the sensor model (K_xx..K_zz, b_x..b_z, G_xx..G_zz)",
                    self.param
                ),
            );
        };
        if sensor == Sensor::Accel && matches!(param, Param::G { .. }) {
            return bad(
                "param",
                format!(
                    "'{}': G is not part of the accelerometer's model",
                    self.param
                ),
            );
        }
        let unit = param.unit(sensor);
        if self.unit != unit {
            return bad(
                "unit",
                format!(
                    "'{}' where {} {} is in '{unit}'",
                    self.unit, sensor, self.param
                ),
            );
        }
        let n = self.coeffs.len();
        if n == 0 {
            return bad("coeffs", "empty (at least c0)".into());
        }
        if n > 4 {
            return bad(
                "coeffs",
                format!(
                    "{n} coefficients is order {}; the model is at most order 3",
                    n - 1
                ),
            );
        }
        if self.coeff_sigmas.len() != n {
            return bad(
                "coeff_sigmas",
                format!(
                    "{} 1-sigmas for {n} coefficients (every coefficient needs its 1-sigma)",
                    self.coeff_sigmas.len()
                ),
            );
        }
        if let Some(s) = self.coeff_sigmas.iter().find(|s| **s < 0.0) {
            return bad("coeff_sigmas", format!("{s} is negative"));
        }
        if self.covariance.len() != n || self.covariance.iter().any(|r| r.len() != n) {
            return bad("covariance", format!("not {n} x {n}"));
        }
        if self.valid_min_c > self.valid_max_c {
            return bad(
                "valid_min_c",
                format!(
                    "{} degC is above valid_max_c = {} degC",
                    self.valid_min_c, self.valid_max_c
                ),
            );
        }
        if !(n..=4).contains(&self.orders_tried) {
            return bad(
                "orders_tried",
                format!(
                    "{} for a polynomial of order {} (n..=4 expected)",
                    self.orders_tried,
                    n - 1
                ),
            );
        }
        if self.heldout_orders.len() != self.heldout_rms.len()
            || self.heldout_orders.iter().any(|k| *k >= self.orders_tried)
        {
            return bad(
                "heldout_orders",
                "does not pair with heldout_rms within the orders tried".into(),
            );
        }
        let m = self.point_temps_c.len();
        if m == 0 || self.point_values.len() != m || self.point_sigmas.len() != m {
            return bad(
                "point_temps_c",
                format!(
                    "{m} temperatures, {} values, {} sigmas: one of each per point, at least one point",
                    self.point_values.len(),
                    self.point_sigmas.len()
                ),
            );
        }
        if let Some(s) = self.point_sigmas.iter().find(|s| **s <= 0.0) {
            return bad("point_sigmas", format!("{s} is not positive"));
        }
        Ok(param)
    }

    fn to_param(&self, param: Param) -> ParamThermal {
        let mut heldout = vec![None; self.orders_tried];
        for (k, h) in self.heldout_orders.iter().zip(&self.heldout_rms) {
            heldout[*k] = Some(*h);
        }
        ParamThermal {
            param,
            points: (0..self.point_temps_c.len())
                .map(|i| ThermalPoint {
                    temp_c: self.point_temps_c[i],
                    value: self.point_values[i],
                    sigma: self.point_sigmas[i],
                })
                .collect(),
            fit: ThermalFit {
                ref_c: 0.0,
                coeffs: self.coeffs.clone(),
                sigmas: self.coeff_sigmas.clone(),
                covariance: self.covariance.concat(),
                valid_c: (self.valid_min_c, self.valid_max_c),
                residual_chi_rms: self.residual_chi_rms,
                worst_residual: self.worst_residual,
                heldout,
            },
        }
    }
}

/// `[chip.thermal]`: one chip's thermal model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChipThermalEntry {
    /// The polynomials' reference temperature, degC.
    pub reference_temperature_c: f64,
    /// The valid range (the points' span), degC; compensation clamps to it.
    pub valid_min_c: f64,
    pub valid_max_c: f64,
    /// The chip's temperature at each point, degC, in run order.
    pub points_c: Vec<f64>,
    pub accel: Vec<ParamEntry>,
    pub gyro: Vec<ParamEntry>,
}

impl ChipThermalEntry {
    pub fn from_thermal(t: &ChipThermal) -> Self {
        let params = |s: &SensorThermal| {
            s.params
                .iter()
                .map(|p| ParamEntry::of(p, s.sensor))
                .collect()
        };
        ChipThermalEntry {
            reference_temperature_c: t.ref_c,
            valid_min_c: t.valid_c.0,
            valid_max_c: t.valid_c.1,
            points_c: t.points_c.clone(),
            accel: params(&t.accel),
            gyro: params(&t.gyro),
        }
    }

    /// Check the entry (`at`: `chip[n].thermal`) and give back the model of
    /// chip `index`.
    fn to_thermal(
        &self,
        index: usize,
        at: &str,
    ) -> std::result::Result<ChipThermal, (String, String)> {
        let bad = |f: &str, r: String| Err((format!("{at}.{f}"), r));
        if self.valid_min_c > self.valid_max_c {
            return bad(
                "valid_min_c",
                format!(
                    "{} degC is above valid_max_c = {} degC",
                    self.valid_min_c, self.valid_max_c
                ),
            );
        }
        if self.valid_min_c < -80.0 || self.valid_max_c > 150.0 {
            return bad(
                "valid_min_c",
                format!(
                    "{}..{} degC is beyond any MEMS chip's range (-80..150)",
                    self.valid_min_c, self.valid_max_c
                ),
            );
        }
        if self.points_c.is_empty() {
            return bad("points_c", "empty (at least one temperature point)".into());
        }
        let span = self
            .points_c
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| {
                (lo.min(*t), hi.max(*t))
            });
        if span != (self.valid_min_c, self.valid_max_c) {
            return bad(
                "points_c",
                format!(
                    "span {}..{} degC, but the valid range is {}..{} degC",
                    span.0, span.1, self.valid_min_c, self.valid_max_c
                ),
            );
        }
        let mut sensors = Vec::new();
        for (sensor, entries, name) in [
            (Sensor::Accel, &self.accel, "accel"),
            (Sensor::Gyro, &self.gyro, "gyro"),
        ] {
            let mut params = Vec::new();
            for (i, e) in entries.iter().enumerate() {
                let here = format!("{at}.{name}[{i}]");
                let param = e.check(sensor, &here)?;
                if params.iter().any(|p: &ParamThermal| p.param == param) {
                    return Err((format!("{here}.param"), format!("'{}' repeated", e.param)));
                }
                let mut p = e.to_param(param);
                p.fit.ref_c = self.reference_temperature_c;
                let (lo, hi) = p.fit.valid_c;
                if lo < self.valid_min_c || hi > self.valid_max_c {
                    return bad(
                        &format!("{name}[{i}].valid_min_c"),
                        format!(
                            "{lo}..{hi} degC is outside the chip's valid range {}..{} degC",
                            self.valid_min_c, self.valid_max_c
                        ),
                    );
                }
                params.push(p);
            }
            let g = params
                .iter()
                .filter(|p| matches!(p.param, Param::G { .. }))
                .count();
            if let Some(want) = Param::all()
                .filter(|p| !matches!(p, Param::G { .. }))
                .find(|want| !params.iter().any(|p| p.param == *want))
            {
                return bad(
                    name,
                    format!("no entry for {want} (K and b are always fitted)"),
                );
            }
            if g != 0 && g != 9 {
                return bad(name, format!("{g} of the 9 elements of G (all or none)"));
            }
            // The order of the model's parameters, whatever the file's.
            params.sort_by_key(|p| p.param);
            sensors.push(SensorThermal { sensor, params });
        }
        let gyro = sensors.pop().expect("two sensors");
        let accel = sensors.pop().expect("two sensors");
        Ok(ChipThermal {
            index,
            ref_c: self.reference_temperature_c,
            valid_c: (self.valid_min_c, self.valid_max_c),
            points_c: self.points_c.clone(),
            accel,
            gyro,
        })
    }
}

/// One chip's thermal result as the run's finish hands it over: the model
/// and the points it was fitted from.
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalChip {
    pub thermal: ChipThermal,
    pub points: Vec<ChipPoint>,
}

impl ThermalChip {
    /// The chip's single-temperature calibration for the version 2 fields
    /// (see the module docs): the thermal model at its reference.
    pub fn reference_calibration(&self) -> Result<ChipCalibration> {
        let th = &self.thermal;
        let nearest = self
            .points
            .iter()
            .min_by(|a, b| {
                (a.temp_c - th.ref_c)
                    .abs()
                    .total_cmp(&(b.temp_c - th.ref_c).abs())
            })
            .ok_or_else(|| ReportError::Input {
                what: "thermal calibration",
                field: format!("chip[{}].points", th.index),
                reason: "no temperature point".into(),
            })?;
        if nearest.cal.index != th.index {
            return Err(ReportError::Input {
                what: "thermal calibration",
                field: format!("chip[{}].points", th.index),
                reason: format!("the points are chip {}'s", nearest.cal.index),
            });
        }
        if th.valid_c.0 == th.valid_c.1 {
            // One temperature: the model is that point's calibration.
            return Ok(nearest.cal);
        }
        let models = th.models_at(th.ref_c);
        let sensor = |s: Sensor, model: SensorModel, point: &SensorCalibration| {
            let st = th.sensor(s);
            let mut sigma = SensorModel {
                k: nalgebra::Matrix3::zeros(),
                ..model
            };
            sigma.b_tc = Vector3::zeros();
            sigma.s_tc = Vector3::zeros();
            sigma.g = nalgebra::Matrix3::zeros();
            for p in &st.params {
                p.param.set(&mut sigma, p.fit.eval(th.ref_c).sigma);
                let ss = p.fit.slope_sigma(th.ref_c);
                match p.param {
                    Param::B { axis } => sigma.b_tc[axis] = ss,
                    Param::K { row, col } if row == col => sigma.s_tc[row] = ss,
                    _ => {}
                }
            }
            SensorCalibration {
                k: model.k,
                b: model.b,
                k_sigma: sigma.k,
                b_sigma: sigma.b,
                model,
                sigma,
                bias_tc: Estimate::Estimated,
                scale_tc: Estimate::Estimated,
                g: if st.has_g() {
                    Estimate::Estimated
                } else {
                    point.g
                },
                decomposition: decompose(&model.k),
                ..*point
            }
        };
        let ranges: Vec<TempRange> = self
            .points
            .iter()
            .filter_map(|p| p.cal.temperature)
            .collect();
        let temperature = (!ranges.is_empty()).then(|| {
            let lo = ranges.iter().map(|r| r.min_c).fold(f64::INFINITY, f64::min);
            let hi = ranges
                .iter()
                .map(|r| r.max_c)
                .fold(f64::NEG_INFINITY, f64::max);
            let mean = ranges.iter().map(|r| r.mean_c).sum::<f64>() / ranges.len() as f64;
            TempRange {
                mean_c: mean.clamp(lo, hi),
                min_c: lo,
                max_c: hi,
            }
        });
        Ok(ChipCalibration {
            index: th.index,
            accel: sensor(Sensor::Accel, models.accel, &nearest.cal.accel),
            gyro: sensor(Sensor::Gyro, models.gyro, &nearest.cal.gyro),
            temperature,
        })
    }
}

impl CalibrationFile {
    /// Assemble a thermal calibration file (schema version 3) and seal it.
    /// `chips` is indexed by chip index like `geometry.chips`; an `Err` is
    /// kept as an uncalibrated chip with its reason. `verification` is the
    /// verification drive's, judged with the thermal model.
    pub fn assemble_thermal<E: Display>(
        meta: CalibrationMeta,
        geometry: &BoardGeometry,
        chips: &[std::result::Result<ThermalChip, E>],
        verification: &BoardVerification,
        section: ThermalSection,
    ) -> Result<Self> {
        let mut cals = Vec::with_capacity(chips.len());
        for c in chips {
            cals.push(match c {
                Ok(t) => Ok(t.reference_calibration()?),
                Err(e) => Err(e.to_string()),
            });
        }
        let mut f = CalibrationFile::assemble(meta, geometry, &cals, verification)?;
        f.schema_version = THERMAL_SCHEMA_VERSION;
        f.thermal = Some(section);
        for (entry, c) in f.chip.iter_mut().zip(chips) {
            if let Ok(t) = c {
                entry.thermal = Some(ChipThermalEntry::from_thermal(&t.thermal));
            }
        }
        f.check_values(Path::new("<new calibration>"))?;
        f.seal()?;
        Ok(f)
    }

    /// Whether the file holds a thermal model.
    pub fn is_thermal(&self) -> bool {
        self.schema_version >= THERMAL_SCHEMA_VERSION
    }

    /// Each chip's thermal model, in file order (`None`: uncalibrated, or
    /// a file without a thermal model).
    pub fn chip_thermals(&self) -> Vec<Option<ChipThermal>> {
        self.chip
            .iter()
            .map(|c| {
                c.thermal
                    .as_ref()
                    .and_then(|t| t.to_thermal(c.index, "").ok())
            })
            .collect()
    }

    /// The thermal part's checks (see the module docs).
    pub(super) fn check_thermal(&self, path: &Path) -> Result<()> {
        let field = |f: String, reason: String| ReportError::Field {
            path: path.to_path_buf(),
            field: f,
            reason,
        };
        let v3 = self.is_thermal();
        match (&self.thermal, v3) {
            (None, true) => {
                return Err(field(
                    "thermal".into(),
                    "missing (schema version 3 holds a thermal model)".into(),
                ));
            }
            (Some(_), false) => {
                return Err(field(
                    "thermal".into(),
                    format!(
                        "a thermal model in a schema version {} file (thermal files are version {THERMAL_SCHEMA_VERSION})",
                        self.schema_version
                    ),
                ));
            }
            (Some(s), true) if s.max_order > 3 => {
                return Err(field(
                    "thermal.max_order".into(),
                    format!("{}: the model is at most order 3", s.max_order),
                ));
            }
            _ => {}
        }
        for (n, c) in self.chip.iter().enumerate() {
            let at = format!("chip[{n}].thermal");
            match (&c.thermal, c.calibrated && v3) {
                (Some(t), true) => {
                    t.to_thermal(c.index, &at).map_err(|(f, r)| field(f, r))?;
                }
                (None, true) => {
                    return Err(field(
                        at,
                        "missing for a calibrated chip of a thermal file".into(),
                    ));
                }
                (Some(_), false) => {
                    return Err(field(
                        at,
                        if v3 {
                            "present on an uncalibrated chip".into()
                        } else {
                            format!(
                                "a thermal model in a schema version {} file",
                                self.schema_version
                            )
                        },
                    ));
                }
                (None, false) => {}
            }
        }
        Ok(())
    }
}
