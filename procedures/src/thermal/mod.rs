//! The thermal model: per chip and parameter (a bias, a scale factor, an
//! entry of K or G) a polynomial in temperature about a reference,
//!
//! `p(T) = c0 + c1 (T - T_ref) + c2 (T - T_ref)^2 + c3 (T - T_ref)^3`,
//!
//! fitted to the parameter's values from calibrations at several
//! temperature points ([`ThermalPoint`]: the point's mean chip temperature,
//! the value and its 1-sigma from that point's solve).
//!
//! [`fit`] is a pure function: weighted least squares for every order from
//! 0 up to 3 (as far as the points allow), the order chosen by the
//! leave-one-out (held-out) residual: a higher order only when it lowers
//! the held-out residual by more than [`FitOptions::min_gain`]. Each
//! coefficient carries its 1-sigma (the weighted least-squares covariance,
//! inflated by the reduced chi-square when the points scatter more than
//! their sigmas say). The model is valid over the span of the points;
//! [`ThermalFit::eval`] clamps outside it to the nearest edge and says so.
//! Degenerate input is a typed [`ThermalError`], never NaN.
//! [`fit_correlated`] is the same fit by generalized least squares, for
//! points whose errors are correlated (given as their covariance).
//!
//! Per chip ([`chip`]): [`fit_chip`] fits every parameter of both sensors
//! ([`Param`]: the biases, every element of K, the gyro's G where the
//! points estimated it) from one [`ChipCalibration`](crate::solve::ChipCalibration)
//! per temperature point ([`ChipPoint`]), about one reference temperature,
//! into a [`ChipThermal`]. [`fit_chip_in_time`] does the same for points
//! taken back to back ([`PointTime`]: a ramp's repetitions), whose biases
//! share the chip's bias drift: each bias fitted with that correlation
//! between its points, so that its 1-sigma (at the ends of the range too)
//! says what the shared drift leaves. [`ChipThermal::models_at`] gives back the
//! chip's [`SensorModel`](crate::sensor::SensorModel)s at a temperature for
//! compensation.

use nalgebra::{DMatrix, DVector};

pub mod chip;
pub use chip::{
    ChipPoint, ChipThermal, Param, ParamThermal, PointTime, SensorThermal, ThermalModels, fit_chip,
    fit_chip_in_time,
};

/// One calibration point of one parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalPoint {
    /// The chip's mean temperature over the point's calibration, degC.
    pub temp_c: f64,
    /// The parameter's value there (its unit: the parameter's).
    pub value: f64,
    /// Its 1-sigma (same unit), > 0.
    pub sigma: f64,
}

/// Fit settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// The reference temperature, degC (`None`: the mean of the points'
    /// temperature span's ends).
    pub ref_c: Option<f64>,
    /// Highest order tried (0..=3).
    pub max_order: usize,
    /// A higher order must lower the held-out residual by more than this
    /// fraction (0.05: 5 %), so that noise does not buy a wiggle.
    pub min_gain: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            ref_c: None,
            max_order: 3,
            min_gain: 0.05,
        }
    }
}

/// Why no polynomial can be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ThermalError {
    #[error("no calibration points")]
    NoPoints,
    #[error("point {index}: {what} = {value} is not a finite number")]
    NotFinite {
        index: usize,
        what: &'static str,
        value: f64,
    },
    #[error("point {index}: sigma = {sigma} must be positive")]
    BadSigma { index: usize, sigma: f64 },
    #[error("max_order = {0} is outside 0..3")]
    BadOrder(usize),
    #[error(
        "the fit of order {order} is singular (the points' temperatures do not separate its terms)"
    )]
    Singular { order: usize },
    #[error("the points' covariance is unusable: {reason}")]
    BadCovariance { reason: String },
    #[error("{times} point times for {points} points: one time span per point")]
    TimesMismatch { points: usize, times: usize },
    #[error("point {index} is chip {got}'s calibration, point 0 chip {want}'s: one chip per fit")]
    MixedChips {
        index: usize,
        want: usize,
        got: usize,
    },
    #[error("chip {chip} {sensor} {param}: {source}")]
    InParam {
        chip: usize,
        sensor: crate::sensor::Sensor,
        param: String,
        source: Box<ThermalError>,
    },
}

/// Which edge a temperature was clamped to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clamp {
    Below,
    Above,
}

/// The model's value at a temperature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluated {
    pub value: f64,
    /// Its 1-sigma from the coefficients' covariance.
    pub sigma: f64,
    /// The temperature used, degC (the asked one, or the edge).
    pub temp_c: f64,
    /// Set when the asked temperature was outside the valid range.
    pub clamped: Option<Clamp>,
}

/// One parameter's fitted polynomial.
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalFit {
    /// degC.
    pub ref_c: f64,
    /// c0..c_order, in the parameter's unit per degC^k.
    pub coeffs: Vec<f64>,
    /// Their 1-sigma.
    pub sigmas: Vec<f64>,
    /// Their covariance (order+1 square, row-major).
    pub covariance: Vec<f64>,
    /// The valid range: the points' temperature span, degC.
    pub valid_c: (f64, f64),
    /// Weighted RMS of the residuals at the points (in sigmas).
    pub residual_chi_rms: f64,
    /// Worst absolute residual at the points (parameter unit).
    pub worst_residual: f64,
    /// Held-out (leave-one-out) weighted RMS residual per order tried
    /// (index = order; `None` where the points are too few to hold one out).
    pub heldout: Vec<Option<f64>>,
}

impl ThermalFit {
    pub fn order(&self) -> usize {
        self.coeffs.len() - 1
    }

    /// The value at `temp_c`, clamped to the valid range (and flagged).
    pub fn eval(&self, temp_c: f64) -> Evaluated {
        let (lo, hi) = self.valid_c;
        let (t, clamped) = if temp_c < lo {
            (lo, Some(Clamp::Below))
        } else if temp_c > hi {
            (hi, Some(Clamp::Above))
        } else {
            (temp_c, None)
        };
        let row = powers(t - self.ref_c, self.coeffs.len());
        let value = row.iter().zip(&self.coeffs).map(|(a, c)| a * c).sum();
        let n = self.coeffs.len();
        let mut var = 0.0;
        for i in 0..n {
            for j in 0..n {
                var += row[i] * self.covariance[i * n + j] * row[j];
            }
        }
        Evaluated {
            value,
            sigma: var.max(0.0).sqrt(),
            temp_c: t,
            clamped,
        }
    }

    /// The slope dp/dT at `temp_c` (parameter unit per degC); zero outside
    /// the valid range, where the model is clamped to its edge.
    pub fn slope(&self, temp_c: f64) -> f64 {
        self.slope_row(temp_c)
            .iter()
            .zip(&self.coeffs)
            .map(|(a, c)| a * c)
            .sum()
    }

    /// The 1-sigma of [`ThermalFit::slope`] from the coefficients' covariance.
    pub fn slope_sigma(&self, temp_c: f64) -> f64 {
        let row = self.slope_row(temp_c);
        let n = self.coeffs.len();
        let mut var = 0.0;
        for i in 0..n {
            for j in 0..n {
                var += row[i] * self.covariance[i * n + j] * row[j];
            }
        }
        var.max(0.0).sqrt()
    }

    /// d/dT of the powers of (T - ref) at `temp_c`; zeros outside the range.
    fn slope_row(&self, temp_c: f64) -> Vec<f64> {
        let (lo, hi) = self.valid_c;
        let n = self.coeffs.len();
        if temp_c < lo || temp_c > hi {
            return vec![0.0; n];
        }
        let x = temp_c - self.ref_c;
        (0..n)
            .map(|k| {
                if k == 0 {
                    0.0
                } else {
                    k as f64 * x.powi(k as i32 - 1)
                }
            })
            .collect()
    }
}

fn powers(x: f64, n: usize) -> Vec<f64> {
    let mut v = Vec::with_capacity(n);
    let mut p = 1.0;
    for _ in 0..n {
        v.push(p);
        p *= x;
    }
    v
}

/// The points' error covariance, factored: the 1-sigmas on the diagonal
/// (independent points) or the lower Cholesky factor of a full covariance.
#[derive(Debug, Clone)]
enum Noise {
    Independent,
    Correlated(DMatrix<f64>),
}

impl Noise {
    /// For the points `keep` (indices into the fit's points).
    fn of(cov: Option<&DMatrix<f64>>, keep: &[usize]) -> Option<Noise> {
        let Some(c) = cov else {
            return Some(Noise::Independent);
        };
        let sub = DMatrix::from_fn(keep.len(), keep.len(), |i, j| c[(keep[i], keep[j])]);
        sub.cholesky().map(|l| Noise::Correlated(l.l()))
    }

    /// `m` whitened: `L^-1 m`, or each row over its point's sigma.
    fn whiten(&self, pts: &[ThermalPoint], mut m: DMatrix<f64>) -> Option<DMatrix<f64>> {
        match self {
            Noise::Independent => {
                for (i, p) in pts.iter().enumerate() {
                    m.row_mut(i).unscale_mut(p.sigma);
                }
                Some(m)
            }
            Noise::Correlated(l) => l.solve_lower_triangular(&m),
        }
    }
}

/// A generalized least-squares fit of `order` over `pts` with their
/// `noise` (x = T - ref, scaled by `scale` for conditioning). Returns the
/// coefficients in the scaled variable and the inverse normal matrix.
fn wls(
    pts: &[ThermalPoint],
    noise: &Noise,
    ref_c: f64,
    scale: f64,
    order: usize,
) -> Option<(DVector<f64>, DMatrix<f64>)> {
    let n = order + 1;
    let a = DMatrix::from_fn(pts.len(), n, |i, j| {
        ((pts[i].temp_c - ref_c) / scale).powi(j as i32)
    });
    let y = DMatrix::from_fn(pts.len(), 1, |i, _| pts[i].value);
    let a = noise.whiten(pts, a)?;
    let y = noise.whiten(pts, y)?;
    let ata = a.transpose() * &a;
    let inv = ata.clone().try_inverse()?;
    // Reject a near-singular normal matrix (distinct temperatures too few).
    let cond = ata.norm() * inv.norm();
    if !cond.is_finite() || cond > 1e12 {
        return None;
    }
    let c = &inv * a.transpose() * y.column(0);
    Some((c, inv))
}

fn distinct_temps(pts: &[ThermalPoint]) -> usize {
    let mut t: Vec<f64> = pts.iter().map(|p| p.temp_c).collect();
    t.sort_by(f64::total_cmp);
    t.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
    t.len()
}

/// Fit one parameter's polynomial (see the module docs), the points'
/// errors independent.
pub fn fit(points: &[ThermalPoint], opts: &FitOptions) -> Result<ThermalFit, ThermalError> {
    fit_with(points, None, opts)
}

/// [`fit`] with the points' errors correlated: `covariance` (points
/// square, the parameter's unit squared) is their error covariance, its
/// diagonal their variances (so each point's `sigma` should be the square
/// root of its diagonal element); the fit is then generalized least
/// squares, and the held-out residuals and the chi-square are taken with
/// it. A point's error shared with its neighbours (a bias drift slower than
/// the points are apart) then averages down no faster than it really does.
pub fn fit_correlated(
    points: &[ThermalPoint],
    covariance: &DMatrix<f64>,
    opts: &FitOptions,
) -> Result<ThermalFit, ThermalError> {
    fit_with(points, Some(covariance), opts)
}

fn check_points(points: &[ThermalPoint], cov: Option<&DMatrix<f64>>) -> Result<(), ThermalError> {
    if points.is_empty() {
        return Err(ThermalError::NoPoints);
    }
    for (index, p) in points.iter().enumerate() {
        for (what, value) in [("temp_c", p.temp_c), ("value", p.value), ("sigma", p.sigma)] {
            if !value.is_finite() {
                return Err(ThermalError::NotFinite { index, what, value });
            }
        }
        if p.sigma <= 0.0 {
            return Err(ThermalError::BadSigma {
                index,
                sigma: p.sigma,
            });
        }
    }
    let Some(c) = cov else {
        return Ok(());
    };
    let n = points.len();
    let bad = |reason: String| Err(ThermalError::BadCovariance { reason });
    if c.shape() != (n, n) {
        return bad(format!("{}x{} for {n} points", c.nrows(), c.ncols()));
    }
    if let Some(v) = c.iter().find(|v| !v.is_finite()) {
        return bad(format!("an element is {v}"));
    }
    for i in 0..n {
        for j in 0..i {
            let (a, b) = (c[(i, j)], c[(j, i)]);
            if (a - b).abs() > 1e-9 * (c[(i, i)] * c[(j, j)]).sqrt() {
                return bad(format!("element ({i}, {j}) = {a} but ({j}, {i}) = {b}"));
            }
        }
    }
    if c.clone().cholesky().is_none() {
        return bad("it is not positive definite".into());
    }
    Ok(())
}

fn fit_with(
    points: &[ThermalPoint],
    cov: Option<&DMatrix<f64>>,
    opts: &FitOptions,
) -> Result<ThermalFit, ThermalError> {
    if opts.max_order > 3 {
        return Err(ThermalError::BadOrder(opts.max_order));
    }
    check_points(points, cov)?;
    let lo = points
        .iter()
        .map(|p| p.temp_c)
        .fold(f64::INFINITY, f64::min);
    let hi = points
        .iter()
        .map(|p| p.temp_c)
        .fold(f64::NEG_INFINITY, f64::max);
    let ref_c = opts.ref_c.unwrap_or(0.5 * (lo + hi));
    let scale = (0.5 * (hi - lo)).max(1.0);
    let distinct = distinct_temps(points);
    let all: Vec<usize> = (0..points.len()).collect();
    let noise = Noise::of(cov, &all).ok_or(ThermalError::BadCovariance {
        reason: "it is not positive definite".into(),
    })?;
    // An order needs order+1 distinct temperatures to be fitted at all.
    let top = opts.max_order.min(distinct - 1);
    let mut heldout = vec![None; top + 1];
    for (order, slot) in heldout.iter_mut().enumerate() {
        // Held out one at a time: the rest must still determine the order.
        if distinct < order + 2 {
            continue;
        }
        *slot = heldout_rms(points, cov, ref_c, scale, order);
    }
    let mut order = 0;
    let mut best = heldout[0];
    for (k, h) in heldout.iter().enumerate().skip(1) {
        if let (Some(h), Some(b)) = (h, best)
            && *h < b * (1.0 - opts.min_gain)
        {
            order = k;
            best = Some(*h);
        }
    }
    let (c, inv) =
        wls(points, &noise, ref_c, scale, order).ok_or(ThermalError::Singular { order })?;
    let n = order + 1;
    // Residuals and the (generalized) chi-square.
    let mut worst: f64 = 0.0;
    let resid = DMatrix::from_fn(points.len(), 1, |i, _| {
        let p = points[i];
        let row = powers((p.temp_c - ref_c) / scale, n);
        let pred: f64 = row.iter().zip(c.iter()).map(|(a, b)| a * b).sum();
        worst = worst.max((p.value - pred).abs());
        p.value - pred
    });
    let chi2 = noise
        .whiten(points, resid)
        .map_or(f64::INFINITY, |r| r.norm_squared());
    let dof = points.len().saturating_sub(n);
    let inflate = if dof > 0 {
        (chi2 / dof as f64).max(1.0)
    } else {
        1.0
    };
    // Back from the scaled variable: c_k(T) = c_k(x) / scale^k.
    let unscale: Vec<f64> = (0..n).map(|k| scale.powi(-(k as i32))).collect();
    let coeffs: Vec<f64> = (0..n).map(|k| c[k] * unscale[k]).collect();
    let mut covariance = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            covariance[i * n + j] = inv[(i, j)] * inflate * unscale[i] * unscale[j];
        }
    }
    let sigmas = (0..n).map(|k| covariance[k * n + k].sqrt()).collect();
    Ok(ThermalFit {
        ref_c,
        coeffs,
        sigmas,
        covariance,
        valid_c: (lo, hi),
        residual_chi_rms: (chi2 / points.len() as f64).sqrt(),
        worst_residual: worst,
        heldout,
    })
}

/// The leave-one-out weighted RMS residual of `order` (in sigmas), `None`
/// where a held-out set does not determine it.
fn heldout_rms(
    points: &[ThermalPoint],
    cov: Option<&DMatrix<f64>>,
    ref_c: f64,
    scale: f64,
    order: usize,
) -> Option<f64> {
    let mut sum = 0.0;
    for k in 0..points.len() {
        let keep: Vec<usize> = (0..points.len()).filter(|i| *i != k).collect();
        let rest: Vec<ThermalPoint> = keep.iter().map(|i| points[*i]).collect();
        if distinct_temps(&rest) < order + 1 {
            return None;
        }
        let noise = Noise::of(cov, &keep)?;
        let (c, _) = wls(&rest, &noise, ref_c, scale, order)?;
        let p = points[k];
        let row = powers((p.temp_c - ref_c) / scale, order + 1);
        let pred: f64 = row.iter().zip(c.iter()).map(|(a, b)| a * b).sum();
        sum += ((p.value - pred) / p.sigma).powi(2);
    }
    Some((sum / points.len() as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SimRng;

    /// Points of `truth` at `temps`, with noise of `sigma` (seeded).
    fn points(
        truth: impl Fn(f64) -> f64,
        temps: &[f64],
        sigma: f64,
        seed: u64,
    ) -> Vec<ThermalPoint> {
        let mut r = SimRng::new(seed);
        temps
            .iter()
            .map(|&t| ThermalPoint {
                temp_c: t,
                value: truth(t) + sigma * r.normal(),
                sigma,
            })
            .collect()
    }

    const TEMPS: [f64; 6] = [-10.0, 5.0, 20.0, 35.0, 50.0, 65.0];

    #[test]
    fn a_linear_bias_is_fitted_at_order_one_within_its_sigma() {
        // A gyro bias, deg/h: 18 deg/h per degC about 27.5 degC.
        let truth = |t: f64| 40.0 + 18.0 * (t - 27.5);
        let mut pulls = Vec::new();
        let mut orders = [0usize; 4];
        for seed in 1..=200 {
            let f = fit(&points(truth, &TEMPS, 2.0, seed), &FitOptions::default()).unwrap();
            orders[f.order()] += 1;
            if f.order() == 1 {
                pulls.push((f.coeffs[1] - 18.0) / f.sigmas[1]);
            }
        }
        assert!(orders[1] > 150, "order picked: {orders:?}");
        assert_eq!(orders[0], 0, "{orders:?}");
        let rms = (pulls.iter().map(|p| p * p).sum::<f64>() / pulls.len() as f64).sqrt();
        assert!((0.7..1.3).contains(&rms), "pull rms {rms}");
    }

    #[test]
    fn a_cubic_is_found_and_recovered() {
        // An accelerometer bias, mg, with realistic second- and third-order terms.
        let truth = |t: f64| {
            3.0 + 0.15 * (t - 27.5) + 2e-3 * (t - 27.5).powi(2) - 6e-5 * (t - 27.5).powi(3)
        };
        let f = fit(&points(truth, &TEMPS, 0.005, 7), &FitOptions::default()).unwrap();
        assert_eq!(f.order(), 3, "{:?}", f.heldout);
        let want = [3.0, 0.15, 2e-3, -6e-5];
        for (k, w) in want.iter().enumerate() {
            assert!(
                (f.coeffs[k] - w).abs() < 4.0 * f.sigmas[k],
                "c{k} = {} +- {}",
                f.coeffs[k],
                f.sigmas[k]
            );
        }
        for t in [-10.0, 0.0, 12.5, 42.0, 65.0] {
            assert!((f.eval(t).value - truth(t)).abs() < 0.02);
        }
        // A quadratic one is mostly a quadratic, never less (with six
        // points the held-out residual of order 3 is itself noisy).
        let q = |t: f64| 1.0 + 0.1 * (t - 27.5) + 3e-3 * (t - 27.5).powi(2);
        let mut orders = [0usize; 4];
        for seed in 1..=100 {
            let f = fit(&points(q, &TEMPS, 0.005, seed), &FitOptions::default()).unwrap();
            orders[f.order()] += 1;
        }
        assert!(orders[2] > 50 && orders[0] + orders[1] == 0, "{orders:?}");
    }

    #[test]
    fn a_constant_stays_order_zero() {
        let mut orders = [0usize; 4];
        for seed in 1..=100 {
            let f = fit(&points(|_| 5.0, &TEMPS, 1.0, seed), &FitOptions::default()).unwrap();
            orders[f.order()] += 1;
        }
        assert!(orders[0] > 70, "{orders:?}");
    }

    #[test]
    fn outside_the_range_clamps_and_says_so() {
        let f = fit(
            &points(|t| 2.0 * t, &TEMPS, 0.01, 1),
            &FitOptions::default(),
        )
        .unwrap();
        assert_eq!(f.valid_c, (-10.0, 65.0));
        let e = f.eval(80.0);
        assert_eq!((e.temp_c, e.clamped), (65.0, Some(Clamp::Above)));
        assert!((e.value - 130.0).abs() < 0.05);
        assert_eq!(f.eval(-30.0).clamped, Some(Clamp::Below));
        let inside = f.eval(20.0);
        assert_eq!(inside.clamped, None);
        assert!(inside.sigma > 0.0 && inside.sigma < 0.01);
    }

    #[test]
    fn few_points_limit_the_order() {
        // Two temperatures: a line at most, no held-out residual for it.
        let pts = points(|t| 1.0 + 0.5 * t, &[0.0, 40.0], 0.1, 1);
        let f = fit(&pts, &FitOptions::default()).unwrap();
        assert_eq!(f.order(), 0);
        assert_eq!(f.heldout.len(), 2);
        assert!(f.heldout[1].is_none());
        // One point: a constant, valid at that temperature only.
        let f = fit(&pts[..1], &FitOptions::default()).unwrap();
        assert_eq!((f.order(), f.valid_c), (0, (0.0, 0.0)));
        assert_eq!(f.eval(10.0).clamped, Some(Clamp::Above));
    }

    #[test]
    fn the_correlated_fit_is_the_weighted_one_for_a_diagonal_covariance() {
        let pts = points(|t| 1.0 + 0.02 * t, &TEMPS, 0.05, 9);
        let diag = DMatrix::from_fn(6, 6, |i, j| if i == j { 0.05 * 0.05 } else { 0.0 });
        let (a, b) = (
            fit(&pts, &FitOptions::default()).unwrap(),
            fit_correlated(&pts, &diag, &FitOptions::default()).unwrap(),
        );
        assert_eq!(a.order(), b.order());
        for (x, y) in a.coeffs.iter().zip(&b.coeffs) {
            assert!((x - y).abs() < 1e-12 * x.abs().max(1.0), "{x} {y}");
        }
        // An error every point shares does not average down: the constant
        // keeps its 1-sigma whatever the number of points.
        let shared = DMatrix::from_fn(6, 6, |i, j| {
            0.05f64.powi(2) + if i == j { 1e-6 } else { 0.0 }
        });
        let mut flat = pts.clone();
        for p in &mut flat {
            p.value = 1.0;
            p.sigma = shared[(0, 0)].sqrt();
        }
        let c = fit_correlated(&flat, &shared, &FitOptions::default()).unwrap();
        assert!((c.sigmas[0] - 0.05).abs() < 1e-3, "{:?}", c.sigmas);
        let i = fit(&flat, &FitOptions::default()).unwrap();
        assert!(i.sigmas[0] < 0.021, "{:?}", i.sigmas);
    }

    #[test]
    fn a_bad_covariance_is_a_typed_error() {
        let pts = points(|t| t, &TEMPS, 0.1, 1);
        let o = FitOptions::default();
        let err = |c: DMatrix<f64>| fit_correlated(&pts, &c, &o).unwrap_err().to_string();
        assert_eq!(
            err(DMatrix::identity(5, 5)),
            "the points' covariance is unusable: 5x5 for 6 points"
        );
        let mut c = DMatrix::identity(6, 6) * 0.01;
        c[(1, 0)] = 0.005;
        assert_eq!(
            err(c.clone()),
            "the points' covariance is unusable: element (1, 0) = 0.005 but (0, 1) = 0"
        );
        c[(0, 1)] = 0.005;
        c[(2, 2)] = -0.01;
        assert_eq!(
            err(c),
            "the points' covariance is unusable: it is not positive definite"
        );
    }

    #[test]
    fn bad_input_is_a_typed_error() {
        assert_eq!(
            fit(&[], &FitOptions::default()),
            Err(ThermalError::NoPoints)
        );
        let mut pts = points(|t| t, &TEMPS, 0.1, 1);
        pts[2].sigma = 0.0;
        assert_eq!(
            fit(&pts, &FitOptions::default()).unwrap_err().to_string(),
            "point 2: sigma = 0 must be positive"
        );
        pts[2].sigma = 0.1;
        pts[4].value = f64::NAN;
        assert!(matches!(
            fit(&pts, &FitOptions::default()),
            Err(ThermalError::NotFinite {
                index: 4,
                what: "value",
                ..
            })
        ));
        let o = FitOptions {
            max_order: 4,
            ..Default::default()
        };
        assert_eq!(fit(&pts, &o), Err(ThermalError::BadOrder(4)));
    }
}
