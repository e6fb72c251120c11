//! A chip's thermal model: every parameter of both sensors as a polynomial
//! in temperature ([`super::fit`]), fitted from one calibration per
//! temperature point, about one reference temperature.
//!
//! At each point the value of a parameter is the point's calibration
//! restated at the point's temperature ([`SensorModel::at_reference`]: the
//! point's own first-order temperature terms move b and the diagonal of K
//! from the solve's reference, the mean of its samples, to `temp_c`), with
//! its 1-sigma (widened by the temperature terms' 1-sigma times that shift,
//! which is zero when `temp_c` is the solve's mean).
//!
//! Points taken back to back (the ramp method's repetitions, each a
//! fraction of the bias drift's correlation time to a few of it) err
//! together in their biases: the drift the solve models inside a point goes
//! on into the next. [`fit_chip_in_time`] takes each point's time span
//! ([`PointTime`], from the run's step records) and fits every bias by
//! generalized least squares with the drift's covariance between the
//! points (the drift averaged over each point's span); K and G, which the
//! drift does not move, stay independent from point to point.
//!
//! The parameters ([`Param`]) are named as the sensor model names them
//! ([`crate::sensor::PARAMS`]): `K_xy` is row x (the sensor's x output),
//! column y of K, `b_z` the z bias, `G_yx` the gyro's y output per m/s^2 of
//! specific force along x. Units are the sensor model's.
//!
//! Must not: read the run's files or its timeline (the station hands over
//! the points and their times).

use super::{Clamp, FitOptions, ThermalError, ThermalFit, ThermalPoint, fit, fit_correlated};
use crate::plan::thermal::PointSpan;
use crate::sensor::{ModelKind, PARAMS, Sensor, SensorModel, col};
use crate::signal::BiasDrift;
use crate::solve::{ChipCalibration, SensorCalibration, gm_overlap};
use crate::timeline::StepRecord;
use nalgebra::{DMatrix, Matrix3, Vector3};

const AXES: [char; 3] = ['x', 'y', 'z'];

/// One calibration of a chip at one temperature point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChipPoint {
    /// The chip's temperature at the point (its mean over the point's
    /// calibration), degC.
    pub temp_c: f64,
    pub cal: ChipCalibration,
}

impl ChipPoint {
    /// At the calibration's own mean temperature; `None` when its data
    /// carried no temperature.
    pub fn of(cal: ChipCalibration) -> Option<ChipPoint> {
        cal.temperature.map(|t| ChipPoint {
            temp_c: t.mean_c,
            cal,
        })
    }
}

/// When a point's data were taken: from its first to its last sample, s,
/// on one clock per connection session (the table controller's); points of
/// different sessions are taken as far apart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointTime {
    pub session: u32,
    pub t0_s: f64,
    pub t1_s: f64,
}

impl PointTime {
    /// When point `span`'s data were taken, from the records of its steps
    /// (`records`: the run's accepted step records, any order): its first
    /// to its last mark on the table controller's clock, in the session
    /// most of its steps ran in (a point cut by a resume). `None` when no
    /// step of the span has marks.
    pub fn of_span(records: &[StepRecord], span: &PointSpan) -> Option<PointTime> {
        let mine: Vec<&StepRecord> = records
            .iter()
            .filter(|r| span.steps.contains(&r.index) && !r.marks.is_empty())
            .collect();
        let count = |s: u32| mine.iter().filter(|r| r.session == s).count();
        let session = mine.iter().map(|r| r.session).max_by_key(|s| count(*s))?;
        let ms = mine
            .iter()
            .filter(|r| r.session == session)
            .flat_map(|r| r.marks.iter().map(|(_, m)| m.t_ms));
        let (lo, hi) = ms.fold((u64::MAX, 0), |(lo, hi), t| (lo.min(t), hi.max(t)));
        Some(PointTime {
            session,
            t0_s: lo as f64 / 1000.0,
            t1_s: hi as f64 / 1000.0,
        })
    }
}

/// The bias drift shared by points close in time: the chip's Gauss-Markov
/// bias drift (`drift`, as the solve models it inside one point) goes on
/// from one point to the next, so the biases of the points of one ramp,
/// taken back to back, err together. [`fit_chip_in_time`] fits each bias
/// with that correlation between its points.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SharedDrift<'a> {
    times: &'a [PointTime],
    drift: BiasDrift,
}

impl SharedDrift<'_> {
    /// The covariance of the biases of `sensor` at the points `used`
    /// (indices into the times), whose own 1-sigmas are `sigmas`: each
    /// point's bias error carries the drift averaged over its time span,
    /// so two points share `sigma_d^2` times the mean of the drift's
    /// correlation `exp(-|s - t| / tau)` over their spans. A point's
    /// variance is its own, or that share if larger.
    fn bias_covariance(&self, sensor: Sensor, used: &[usize], sigmas: &[f64]) -> DMatrix<f64> {
        let sd = self.drift.sigma(sensor);
        let tau = self.drift.tau_s.max(1e-9);
        let n = used.len();
        let mut c = DMatrix::from_fn(n, n, |a, b| {
            let (p, q) = (self.times[used[a]], self.times[used[b]]);
            if p.session != q.session || sd <= 0.0 {
                return 0.0;
            }
            let (lp, lq) = ((p.t1_s - p.t0_s).max(1e-3), (q.t1_s - q.t0_s).max(1e-3));
            sd * sd * gm_overlap(p.t0_s, p.t0_s + lp, q.t0_s, q.t0_s + lq, tau) / (lp * lq)
        });
        for (i, s) in sigmas.iter().enumerate() {
            c[(i, i)] = c[(i, i)].max(s * s);
        }
        c
    }
}

/// One parameter of a sensor model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Param {
    /// Element (row, col) of K, dimensionless.
    K { row: usize, col: usize },
    /// The bias of an output axis, the sensor's unit.
    B { axis: usize },
    /// Element (row, col) of G, the sensor's unit per m/s^2.
    G { row: usize, col: usize },
}

impl Param {
    /// K row-major, then b, then G row-major: the order of a
    /// [`SensorThermal`]'s parameters and of the exports.
    pub fn all() -> impl Iterator<Item = Param> {
        let k = (0..9).map(|i| Param::K {
            row: i / 3,
            col: i % 3,
        });
        let b = (0..3).map(|axis| Param::B { axis });
        let g = (0..9).map(|i| Param::G {
            row: i / 3,
            col: i % 3,
        });
        k.chain(b).chain(g)
    }

    /// The output axis and the column of [`PARAMS`] the parameter is.
    pub fn column(&self) -> (usize, usize) {
        match *self {
            Param::K { row, col } => (row, col::K.start + col),
            Param::B { axis } => (axis, col::B),
            Param::G { row, col } => (row, col::G.start + col),
        }
    }

    /// Its name: `K_xy`, `b_x`, `G_zx` (see the module docs).
    pub fn name(&self) -> String {
        let (axis, c) = self.column();
        let base = PARAMS[c].0;
        match base.split_once('_') {
            // "K_y" names column y of output axis `axis`'s row.
            Some((group, input)) => format!("{group}_{}{input}", AXES[axis]),
            None => format!("{base}_{}", AXES[axis]),
        }
    }

    /// The inverse of [`Param::name`].
    pub fn parse(name: &str) -> Option<Param> {
        Param::all().find(|p| p.name() == name)
    }

    /// Its unit for `sensor` (the sensor model's).
    pub fn unit(&self, sensor: Sensor) -> String {
        PARAMS[self.column().1].1.replace("{u}", sensor.unit())
    }

    /// Its value in `m`.
    pub fn get(&self, m: &SensorModel) -> f64 {
        let (axis, c) = self.column();
        m.params(axis)[c]
    }

    /// Set its value in `m`.
    pub fn set(&self, m: &mut SensorModel, value: f64) {
        let (axis, c) = self.column();
        let mut p = m.params(axis);
        p[c] = value;
        m.set_params(axis, &p);
    }

    /// The temperature-coefficient column of the sensor model that moves
    /// this parameter with temperature (b: b_tc; a diagonal K element:
    /// s_tc), if any.
    fn tc_column(&self) -> Option<usize> {
        match *self {
            Param::B { .. } => Some(col::B_TC),
            Param::K { row, col } if row == col => Some(col::S_TC),
            _ => None,
        }
    }
}

impl std::fmt::Display for Param {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name())
    }
}

/// One parameter's points and its fitted polynomial.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamThermal {
    pub param: Param,
    /// Its value and 1-sigma at each temperature point that estimated it.
    pub points: Vec<ThermalPoint>,
    pub fit: ThermalFit,
}

/// One sensor's thermal model: K (9 elements, row-major) and b (3), then G
/// (9) where the points estimated it (the gyro's).
#[derive(Debug, Clone, PartialEq)]
pub struct SensorThermal {
    pub sensor: Sensor,
    pub params: Vec<ParamThermal>,
}

impl SensorThermal {
    pub fn get(&self, p: Param) -> Option<&ParamThermal> {
        self.params.iter().find(|q| q.param == p)
    }

    /// Whether G is part of the model.
    pub fn has_g(&self) -> bool {
        self.params
            .iter()
            .any(|p| matches!(p.param, Param::G { .. }))
    }

    /// The sensor model at `temp_c` (see [`ChipThermal::models_at`]).
    fn model_at(&self, temp_c: f64) -> SensorModel {
        let mut m = SensorModel {
            kind: ModelKind::Thermal,
            t_ref_c: temp_c,
            k: Matrix3::zeros(),
            ..SensorModel::IDEAL
        };
        for p in &self.params {
            p.param.set(&mut m, p.fit.eval(temp_c).value);
            let slope = p.fit.slope(temp_c);
            match p.param {
                Param::B { axis } => m.b_tc[axis] = slope,
                Param::K { row, col } if row == col => m.s_tc[row] = slope,
                _ => {}
            }
        }
        m
    }
}

/// A chip's thermal model.
#[derive(Debug, Clone, PartialEq)]
pub struct ChipThermal {
    /// The chip's index on the board.
    pub index: usize,
    /// The polynomials' reference temperature, degC.
    pub ref_c: f64,
    /// The valid range (the points' span), degC.
    pub valid_c: (f64, f64),
    /// The temperature of each point, degC, in the order given.
    pub points_c: Vec<f64>,
    pub accel: SensorThermal,
    pub gyro: SensorThermal,
}

/// A chip's sensor models at one temperature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalModels {
    pub accel: SensorModel,
    pub gyro: SensorModel,
    /// The temperature asked for, degC.
    pub asked_c: f64,
    /// The temperature the models are evaluated at (the asked one clamped
    /// to the valid range), degC.
    pub temp_c: f64,
    /// Set when the asked temperature was outside the valid range.
    pub clamped: Option<Clamp>,
}

impl ChipThermal {
    pub fn sensor(&self, s: Sensor) -> &SensorThermal {
        match s {
            Sensor::Accel => &self.accel,
            Sensor::Gyro => &self.gyro,
        }
    }

    /// The chip's accel and gyro [`SensorModel`] at `temp_c` (clamped to
    /// the valid range, flagged), for compensation: each model's reference
    /// is the evaluated temperature, its K, b and G the polynomials' values
    /// there, its b_tc and s_tc their slopes (zero when clamped), so that
    /// [`SensorModel::compensate`] at `temp_c` applies exactly the
    /// polynomials, and near it their first-order expansion.
    pub fn models_at(&self, temp_c: f64) -> ThermalModels {
        let (lo, hi) = self.valid_c;
        let (t, clamped) = if temp_c < lo {
            (lo, Some(Clamp::Below))
        } else if temp_c > hi {
            (hi, Some(Clamp::Above))
        } else {
            (temp_c, None)
        };
        let mut accel = self.accel.model_at(t);
        let mut gyro = self.gyro.model_at(t);
        if clamped.is_some() {
            // A G fitted over fewer points has a narrower range of its own,
            // so its slope can be nonzero; the chip's edge is what counts.
            for m in [&mut accel, &mut gyro] {
                m.b_tc = Vector3::zeros();
                m.s_tc = Vector3::zeros();
            }
        }
        ThermalModels {
            accel,
            gyro,
            asked_c: temp_c,
            temp_c: t,
            clamped,
        }
    }
}

/// The value and 1-sigma of `p` in `cal`, restated at `temp_c`.
fn point_of(p: Param, cal: &SensorCalibration, temp_c: f64) -> ThermalPoint {
    let dt = temp_c - cal.model.t_ref_c;
    let at = cal.model.at_reference(temp_c);
    let (axis, _) = p.column();
    let mut var = p.get(&cal.sigma).powi(2);
    if let Some(tc) = p.tc_column() {
        var += (dt * cal.sigma.params(axis)[tc]).powi(2);
    }
    ThermalPoint {
        temp_c,
        value: p.get(&at),
        sigma: var.sqrt(),
    }
}

fn fit_sensor(
    chip: usize,
    sensor: Sensor,
    points: &[ChipPoint],
    shared: Option<&SharedDrift>,
    opts: &FitOptions,
) -> Result<SensorThermal, ThermalError> {
    let cal_of = |p: &ChipPoint| match sensor {
        Sensor::Accel => p.cal.accel,
        Sensor::Gyro => p.cal.gyro,
    };
    let mut params = Vec::new();
    for param in Param::all() {
        let used: Vec<usize> = (0..points.len())
            .filter(|i| !matches!(param, Param::G { .. }) || cal_of(&points[*i]).g.is_estimated())
            .collect();
        if used.is_empty() {
            // G not estimated at any point: not in the model.
            continue;
        }
        let mut pts: Vec<ThermalPoint> = used
            .iter()
            .map(|i| point_of(param, &cal_of(&points[*i]), points[*i].temp_c))
            .collect();
        let in_param = |e: ThermalError| ThermalError::InParam {
            chip,
            sensor,
            param: param.name(),
            source: Box::new(e),
        };
        let fitted = match shared {
            // The drift is a bias's: the other parameters' errors stay
            // independent from point to point.
            Some(shared) if matches!(param, Param::B { .. }) => {
                let sigmas: Vec<f64> = pts.iter().map(|p| p.sigma).collect();
                let cov = shared.bias_covariance(sensor, &used, &sigmas);
                for (i, p) in pts.iter_mut().enumerate() {
                    p.sigma = cov[(i, i)].sqrt();
                }
                fit_correlated(&pts, &cov, opts)
            }
            _ => fit(&pts, opts),
        };
        params.push(ParamThermal {
            param,
            points: pts,
            fit: fitted.map_err(in_param)?,
        });
    }
    Ok(SensorThermal { sensor, params })
}

/// Fit a chip's thermal model from its calibrations at the temperature
/// points (one chip; at least one point), the points' errors independent
/// (points far apart in time, as a point method's soaks put them). The
/// reference temperature is `opts.ref_c`, or the middle of the points'
/// span; every parameter's order is chosen by its own held-out residual.
pub fn fit_chip(points: &[ChipPoint], opts: &FitOptions) -> Result<ChipThermal, ThermalError> {
    fit_chip_with(points, None, opts)
}

/// [`fit_chip`] for points taken at `times` (one per point, in the same
/// order), whose biases share the chip's bias `drift` ([`SharedDrift`]):
/// the ramp method's repetitions, back to back, each a few drift
/// correlation times long at most. Every bias is fitted by generalized
/// least squares with that correlation, so its 1-sigma says what the
/// points' shared drift leaves, where independent points would average it
/// down as if each repetition drew it afresh.
pub fn fit_chip_in_time(
    points: &[ChipPoint],
    times: &[PointTime],
    drift: &BiasDrift,
    opts: &FitOptions,
) -> Result<ChipThermal, ThermalError> {
    if times.len() != points.len() {
        return Err(ThermalError::TimesMismatch {
            points: points.len(),
            times: times.len(),
        });
    }
    for (index, t) in times.iter().enumerate() {
        for (what, value) in [("t0_s", t.t0_s), ("t1_s", t.t1_s)] {
            if !value.is_finite() {
                return Err(ThermalError::NotFinite { index, what, value });
            }
        }
    }
    let shared = SharedDrift {
        times,
        drift: *drift,
    };
    fit_chip_with(points, Some(&shared), opts)
}

fn fit_chip_with(
    points: &[ChipPoint],
    shared: Option<&SharedDrift>,
    opts: &FitOptions,
) -> Result<ChipThermal, ThermalError> {
    let first = points.first().ok_or(ThermalError::NoPoints)?;
    let chip = first.cal.index;
    for (index, p) in points.iter().enumerate() {
        if p.cal.index != chip {
            return Err(ThermalError::MixedChips {
                index,
                want: chip,
                got: p.cal.index,
            });
        }
        if !p.temp_c.is_finite() {
            return Err(ThermalError::NotFinite {
                index,
                what: "temp_c",
                value: p.temp_c,
            });
        }
    }
    let lo = points
        .iter()
        .map(|p| p.temp_c)
        .fold(f64::INFINITY, f64::min);
    let hi = points
        .iter()
        .map(|p| p.temp_c)
        .fold(f64::NEG_INFINITY, f64::max);
    let opts = FitOptions {
        ref_c: Some(opts.ref_c.unwrap_or(0.5 * (lo + hi))),
        ..*opts
    };
    Ok(ChipThermal {
        index: chip,
        ref_c: opts.ref_c.unwrap_or_default(),
        valid_c: (lo, hi),
        points_c: points.iter().map(|p| p.temp_c).collect(),
        accel: fit_sensor(chip, Sensor::Accel, points, shared, &opts)?,
        gyro: fit_sensor(chip, Sensor::Gyro, points, shared, &opts)?,
    })
}

#[cfg(test)]
mod tests;
