//! The generalized least squares per output axis: the white noise, the
//! Gauss-Markov drift's covariance between windows, the class priors.

use super::*;
use nalgebra::{Matrix3, Vector3};

use crate::sensor::{ModelKind, Sensor, SensorModel};
use crate::sensor::{N_PARAMS, col};
use nalgebra::{DMatrix, DVector};

/// Prior knowledge of the chip class (1 sigma about zero) for the barely
/// observable parameters; 0 = no prior.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Priors {
    pub accel_bias_tc_mps2_per_c: f64,
    pub gyro_bias_tc_dps_per_c: f64,
    pub scale_tc_per_c: f64,
    pub gyro_g_dps_per_mps2: f64,
}

impl Priors {
    /// The ICM20602 class ([`crate::signal::Spreads::ICM20602_REAL`]).
    pub fn icm20602() -> Self {
        let s = crate::signal::Spreads::ICM20602_REAL;
        Priors {
            accel_bias_tc_mps2_per_c: s.accel_bias_tc_mps2_per_c,
            gyro_bias_tc_dps_per_c: s.gyro_bias_tc_dps_per_c,
            scale_tc_per_c: s.scale_tc_per_c,
            gyro_g_dps_per_mps2: s.gyro_g_dps_per_mps2,
        }
    }

    /// The prior 1-sigma of parameter column `c` of `sensor` (0: none).
    pub fn sigma(&self, sensor: Sensor, c: usize) -> f64 {
        match (sensor, c) {
            (Sensor::Accel, col::B_TC) => self.accel_bias_tc_mps2_per_c,
            (Sensor::Gyro, col::B_TC) => self.gyro_bias_tc_dps_per_c,
            (_, col::S_TC) => self.scale_tc_per_c,
            (Sensor::Gyro, c) if col::G.contains(&c) => self.gyro_g_dps_per_mps2,
            _ => 0.0,
        }
    }
}

/// One output axis' generalized least-squares solution.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisSolution {
    /// All [`N_PARAMS`] parameters (inactive ones zero).
    pub x: [f64; N_PARAMS],
    /// Their covariance (inactive rows and columns zero).
    pub cov: [[f64; N_PARAMS]; N_PARAMS],
    /// Condition number of the column-scaled, whitened data rows over K and b.
    pub condition: f64,
}

pub(crate) fn active_for(design: &Design, opts: &SolveOptions) -> (Active, Estimate, Estimate) {
    let thermal = match (opts.model, design.temperature) {
        (ModelKind::Linear, _) => Err(NotEstimated::LinearModel),
        (_, None) => Err(NotEstimated::NoTemperature),
        (_, Some(t)) if t.max_c - t.min_c < opts.min_temp_span_c => {
            Err(NotEstimated::TemperatureSpan {
                span_c: t.max_c - t.min_c,
                need_c: opts.min_temp_span_c,
            })
        }
        _ => Ok(()),
    };
    let g = match (design.sensor, opts.model) {
        (Sensor::Accel, _) => Err(NotEstimated::NotInModel),
        (_, ModelKind::Linear) => Err(NotEstimated::LinearModel),
        _ if !opts.g_sensitivity => Err(NotEstimated::Disabled),
        _ if !design.force_truth => Err(NotEstimated::NoForceTruth),
        _ => Ok(()),
    };
    let st = |r: Result<(), NotEstimated>| match r {
        Ok(()) => Estimate::Estimated,
        Err(w) => Estimate::NotEstimated(w),
    };
    (
        Active {
            thermal: thermal.is_ok(),
            g: g.is_ok(),
        },
        st(thermal),
        st(g),
    )
}

/// The GLS solution of every output axis of `design` with one sample's
/// white noise `white` (per axis) and the options' drift and priors. The
/// covariance is the Cramer-Rao (with priors: Bayesian) bound of that
/// noise model.
pub fn solve_axes(
    design: &Design,
    opts: &SolveOptions,
    white: &Vector3<f64>,
) -> Option<[AxisSolution; 3]> {
    let (active, ..) = active_for(design, opts);
    let cols = active.cols();
    let p = cols.len();
    let n = design.obs.len();
    let mut out = Vec::with_capacity(3);
    for axis in 0..3 {
        let c = design.noise_covariance(axis, white[axis], &opts.drift);
        let l = c.cholesky()?;
        let a = DMatrix::from_fn(n, p, |i, j| design.obs[i].rows[axis][cols[j]]);
        let y = DVector::from_fn(n, |i, _| design.obs[i].y[axis]);
        let aw = l.l().solve_lower_triangular(&a)?;
        let yw = l.l().solve_lower_triangular(&y)?;
        // Condition over K and b of the data alone, one scale per group.
        let mut s_k: f64 = 0.0;
        let mut s_b: f64 = 0.0;
        for i in 0..n {
            for j in 0..3 {
                s_k = s_k.max(aw[(i, j)].abs());
            }
            s_b = s_b.max(aw[(i, 3)].abs());
        }
        if !(s_k > 0.0 && s_b > 0.0 && s_k.is_finite() && s_b.is_finite()) {
            return None;
        }
        let scaled = DMatrix::from_fn(n, 4, |i, j| aw[(i, j)] / if j < 3 { s_k } else { s_b });
        let sv = scaled.singular_values();
        let condition = if sv.min() > 0.0 {
            sv.max() / sv.min()
        } else {
            f64::INFINITY
        };
        // Normal equations plus the priors (information form).
        let mut info = aw.transpose() * &aw;
        let rhs = aw.transpose() * &yw;
        for (j, &cj) in cols.iter().enumerate() {
            let s = opts.priors.sigma(design.sensor, cj);
            if s > 0.0 {
                info[(j, j)] += 1.0 / (s * s);
            }
        }
        // Scale to unit diagonal before inverting (columns differ by 1e6).
        let d = DVector::from_fn(p, |j, _| 1.0 / info[(j, j)].sqrt());
        let dm = DMatrix::from_diagonal(&d);
        let scaled_info = &dm * &info * &dm;
        let inv = scaled_info.cholesky()?.inverse();
        let cov = &dm * inv * &dm;
        let x = &cov * rhs;
        let mut xs = [0.0; N_PARAMS];
        let mut cs = [[0.0; N_PARAMS]; N_PARAMS];
        for (j, &cj) in cols.iter().enumerate() {
            xs[cj] = x[j];
            for (k, &ck) in cols.iter().enumerate() {
                cs[cj][ck] = cov[(j, k)];
            }
        }
        out.push(AxisSolution {
            x: xs,
            cov: cs,
            condition,
        });
    }
    out.try_into().ok()
}

/// Solve one design (generalized least squares per output axis, see the
/// module docs), with every parameter's 1-sigma from the noise model.
pub fn solve_design(
    design: &Design,
    chip: usize,
    opts: &SolveOptions,
) -> Result<SensorCalibration, SolveError> {
    let sensor = design.sensor;
    let singular = |condition: f64| SolveError::Singular {
        chip,
        sensor,
        condition,
    };
    if design.obs.len() < 4 || !design.white_sigma.iter().all(|s| s.is_finite() && *s > 0.0) {
        return Err(singular(f64::INFINITY));
    }
    let axes = solve_axes(design, opts, &design.white_sigma).ok_or(singular(f64::INFINITY))?;
    let condition = axes.iter().map(|a| a.condition).fold(0.0, f64::max);
    if condition.is_nan() || condition > opts.max_condition {
        return Err(singular(condition));
    }
    let (active, thermal, g_status) = active_for(design, opts);
    let mut model = SensorModel {
        kind: if active.thermal || active.g {
            ModelKind::Thermal
        } else {
            ModelKind::Linear
        },
        t_ref_c: design.t_ref_c,
        ..SensorModel::IDEAL
    };
    let mut sigma = SensorModel {
        t_ref_c: design.t_ref_c,
        k: Matrix3::zeros(),
        ..SensorModel::IDEAL
    };
    for (i, a) in axes.iter().enumerate() {
        model.set_params(i, &a.x);
        let sd: [f64; N_PARAMS] = std::array::from_fn(|j| a.cov[j][j].max(0.0).sqrt());
        sigma.set_params(i, &sd);
    }
    // A group whose posterior 1-sigma is at least half its prior's is
    // carried by the prior.
    let prior_share = |c: usize, est: Estimate| -> Estimate {
        if !est.is_estimated() {
            return est;
        }
        let ps = opts.priors.sigma(sensor, c);
        let worst = (0..3)
            .map(|i| axes[i].cov[c][c].max(0.0).sqrt())
            .fold(0.0, f64::max);
        if ps > 0.0 && worst >= 0.5 * ps {
            Estimate::WithPrior
        } else {
            Estimate::Estimated
        }
    };
    let bias_tc = prior_share(col::B_TC, thermal);
    let scale_tc = prior_share(col::S_TC, thermal);
    let g = prior_share(col::G.start, g_status);
    // Residuals per sample (still windows: the scatter inside the window
    // plus the window mean's residual; integrals scaled to one sample's).
    let mut rss = Vector3::<f64>::zeros();
    let mut raw = Vector3::<f64>::zeros();
    let mut rows = 0usize;
    for o in &design.obs {
        for i in 0..3 {
            let p = model.params(i);
            let pred: f64 = o.rows[i].iter().zip(&p).map(|(r, x)| r * x).sum();
            let lin_raw = o.rows[i][i];
            match o.integral_dt_s {
                None => {
                    let nn = o.n as f64;
                    rss[i] += o.ss_within[i] + nn * (o.y[i] - pred).powi(2);
                    raw[i] += o.ss_within[i] + nn * (o.y[i] - lin_raw).powi(2);
                }
                Some(dt) => {
                    let s2 = 1.0 / (dt * dt * o.n as f64);
                    rss[i] += (o.y[i] - pred).powi(2) * s2;
                    raw[i] += (o.y[i] - lin_raw).powi(2) * s2;
                }
            }
        }
        rows += match o.integral_dt_s {
            None => o.n,
            Some(_) => 1,
        };
    }
    let k = model.k;
    let b = model.b;
    let all_finite = [
        model.params(0),
        model.params(1),
        model.params(2),
        sigma.params(0),
        sigma.params(1),
        sigma.params(2),
    ]
    .iter()
    .flatten()
    .all(|v| v.is_finite());
    if !all_finite {
        return Err(singular(condition));
    }
    let dev = (k - Matrix3::identity()).abs().max();
    if dev > opts.max_k_deviation || k.determinant() <= 0.0 {
        return Err(SolveError::Implausible {
            chip,
            sensor,
            detail: format!(
                "K differs from the identity by up to {dev:.3} (det {:.3}); check the chip's axis map (GEOM?) and the plan's poses",
                k.determinant()
            ),
        });
    }
    let nf = rows.max(1) as f64;
    Ok(SensorCalibration {
        k,
        b,
        k_sigma: sigma.k,
        b_sigma: sigma.b,
        model,
        sigma,
        bias_tc,
        scale_tc,
        g,
        residual_rms: rss.map(|v| (v / nf).sqrt()),
        raw_residual_rms: raw.map(|v| (v / nf).sqrt()),
        condition,
        observations: rows,
        decomposition: decompose(&k),
    })
}
