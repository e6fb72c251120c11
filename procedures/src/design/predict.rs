//! The predicted 1-sigma of a plan: the solver's own designs
//! ([`crate::solve::Design`]) built from the plan's resolved steps and the
//! table's exact motion instead of from recorded data, then the solver's
//! generalized least squares ([`crate::solve::solve_axes`]) with the chip's
//! white noise, its Gauss-Markov drift and the class's priors. The
//! covariance is the Cramer-Rao (Bayesian, with priors) bound of that noise
//! model for the observations the solver would form.
//!
//! The timeline mirrors the executor's (and [`crate::synth`]'s): moves at
//! the plan's move profile (a continuous axis the short way round) plus the
//! wait for every axis to report its move done, the settle time, the marks on the next
//! millisecond, the rotation windows [`ROTATION_MARGIN_S`] beyond the motion
//! marks, the rest of a rotation step as its still parts.

use super::{DesignContext, DesignError, Group, Prediction};
use crate::dataset::ROTATION_MARGIN_S;
use crate::kinematics::{TableState, wrap180};
use crate::plan::{Plan, Step, StepAction, profile_duration_s};
use crate::sensor::{ModelKind, N_PARAMS, PARAMS, Sensor, SensorModel, col};
use crate::solve::{self, Design, Obs, TempRange};
use crate::synth::Trapezoid;
use crate::timeline::Purpose;
use nalgebra::{DMatrix, Vector3};

/// The executor's wait for the table to report a move done, s.
const DONE_WAIT_S: f64 = 0.05;
/// Pause between a rotation step's move and its first mark, s.
const ROTATION_LEAD_S: f64 = 0.2;
/// The turn command's turnaround after the motion-start mark, s.
const COMMAND_LATENCY_S: f64 = 0.015;
/// The end of a rotation seen on the next state poll, s.
const ROTATION_DONE_S: f64 = 0.008;

/// One window of the calibration, on the run's clock (s from its start).
#[derive(Debug, Clone)]
enum Window {
    Still {
        t0: f64,
        t1: f64,
        f_b: Vector3<f64>,
        omega_b_dps: Vector3<f64>,
    },
    Rotation {
        t0: f64,
        t1: f64,
        theta_deg: Vector3<f64>,
        f_int: Vector3<f64>,
    },
}

/// The plan's steps on the table's clock: the calibration windows and the
/// table time.
struct Timeline {
    windows: Vec<Window>,
    calibration_end_s: f64,
    end_s: f64,
}

fn mark(t: f64) -> f64 {
    (t * 1000.0).ceil() / 1000.0 + 0.001
}

fn timeline(steps: &[Step], plan: &Plan, ctx: &DesignContext) -> Result<Timeline, DesignError> {
    let table = &ctx.table;
    let continuous = table.continuous_axes();
    let mv = plan.move_profile;
    let mut t = 0.5;
    let mut pos = [0.0f64; 3];
    let mut windows = Vec::new();
    let mut calibration_end_s = t;
    let move_to = |t: &mut f64, pos: &mut [f64; 3], target: &[f64; 3]| {
        let mut dur: f64 = 0.0;
        for k in 0..3 {
            let d = target[k] - pos[k];
            let d = if continuous[k] { wrap180(d) } else { d };
            if d.abs() > 1e-12 {
                dur = dur.max(profile_duration_s(d, mv.vel_dps, mv.acc_dps2));
            }
            pos[k] += d;
        }
        if dur > 0.0 {
            *t += dur + DONE_WAIT_S;
        }
    };
    for step in steps {
        let calibration = step.purpose != Purpose::Verify;
        match &step.action {
            StepAction::Still {
                angles_deg,
                settle_s,
                dwell_s,
                ..
            } => {
                move_to(&mut t, &mut pos, angles_deg);
                t = mark(t + settle_s);
                let t0 = t;
                t = mark(t + dwell_s);
                if calibration {
                    let m = table.motion(&TableState::at_rest(*angles_deg), &ctx.site);
                    windows.push(Window::Still {
                        t0,
                        t1: t,
                        f_b: m.f_centre_b,
                        omega_b_dps: m.omega_ib_b_dps(),
                    });
                }
            }
            StepAction::Rotation {
                table_axis,
                table_angle_deg,
                rate_dps,
                acc_dps2,
                start_angles_deg,
                still_before_s,
                still_after_s,
                ..
            } => {
                move_to(&mut t, &mut pos, start_angles_deg);
                let s0 = mark(t + ROTATION_LEAD_S);
                let m0 = mark(s0 + still_before_s);
                let motion_start = m0 + COMMAND_LATENCY_S;
                let profile = Trapezoid::new(*table_angle_deg, *rate_dps, *acc_dps2);
                let m1 = mark(motion_start + profile.duration_s() + ROTATION_DONE_S);
                let s1 = mark(m1 + still_after_s);
                let k = *table_axis as usize - 1;
                let start = pos;
                pos[k] += table_angle_deg;
                t = s1;
                if calibration {
                    let w0 = (m0 - ROTATION_MARGIN_S).max(s0);
                    let w1 = (m1 + ROTATION_MARGIN_S).min(s1);
                    let rest = |p: [f64; 3]| {
                        let m = table.motion(&TableState::at_rest(p), &ctx.site);
                        (m.f_centre_b, m.omega_ib_b_dps())
                    };
                    let (f0, w_0) = rest(start);
                    if w0 > s0 {
                        windows.push(Window::Still {
                            t0: s0,
                            t1: w0,
                            f_b: f0,
                            omega_b_dps: w_0,
                        });
                    }
                    let state = |tt: f64| {
                        let (p, r, a) = profile.eval(tt - motion_start);
                        let mut s = TableState::at_rest(start);
                        s.pos_deg[k] += p;
                        s.rate_dps[k] = r;
                        s.acc_dps2[k] = a;
                        s
                    };
                    // Midpoint rule, fine enough for the regressors (the
                    // board turns at most a degree per step: 1e-5 relative).
                    let h = (1.0 / rate_dps.abs().max(1.0)).min(0.05);
                    let n = ((w1 - w0) / h).ceil().max(1.0) as usize;
                    let h = (w1 - w0) / n as f64;
                    let (mut theta, mut f_int) = (Vector3::zeros(), Vector3::zeros());
                    for i in 0..n {
                        let m = table.motion(&state(w0 + (i as f64 + 0.5) * h), &ctx.site);
                        theta += m.omega_ib_b_dps() * h;
                        f_int += m.f_centre_b * h;
                    }
                    windows.push(Window::Rotation {
                        t0: w0,
                        t1: w1,
                        theta_deg: theta,
                        f_int,
                    });
                    if s1 > w1 {
                        let (f1, w_1) = rest(pos);
                        windows.push(Window::Still {
                            t0: w1,
                            t1: s1,
                            f_b: f1,
                            omega_b_dps: w_1,
                        });
                    }
                }
            }
            // A thermal plan's chamber steps are not designed here.
            StepAction::Chamber(_) => {}
            StepAction::Operator { .. } => {
                return Err(DesignError::Operator {
                    step: step.name.clone(),
                });
            }
        }
        if calibration {
            calibration_end_s = t;
        }
    }
    Ok(Timeline {
        windows,
        calibration_end_s,
        end_s: t,
    })
}

/// Mean warm-up temperature over `[t0, t1]` (run s), degC.
fn mean_temp_c(ctx: &DesignContext, t0: f64, t1: f64) -> f64 {
    let w = ctx.warmup;
    let tau = w.tau_s.max(1e-9);
    if t1 - t0 <= 1e-9 {
        return w.temp_c(t0, 0.0);
    }
    w.start_c + w.rise_c * (1.0 - tau * ((-t0 / tau).exp() - (-t1 / tau).exp()) / (t1 - t0))
}

fn samples(ctx: &DesignContext, t0: f64, t1: f64) -> usize {
    ((t1 - t0) * ctx.config.rate_hz as f64).round().max(0.0) as usize
}

/// The accelerometer and gyro designs the solver would form from a run of
/// the plan (a chip at the board's centre).
fn designs(tl: &Timeline, ctx: &DesignContext) -> (Design, Design) {
    let dt = 1.0 / ctx.config.rate_hz.max(1) as f64;
    // Reference temperature: the mean over every calibration sample.
    let (mut n_all, mut sum) = (0usize, 0.0);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for w in &tl.windows {
        let (t0, t1) = match w {
            Window::Still { t0, t1, .. } | Window::Rotation { t0, t1, .. } => (*t0, *t1),
        };
        let n = samples(ctx, t0, t1);
        n_all += n;
        sum += n as f64 * mean_temp_c(ctx, t0, t1);
        lo = lo.min(ctx.warmup.temp_c(t0, 0.0));
        hi = hi.max(ctx.warmup.temp_c(t1, 0.0));
    }
    let t_ref = if n_all > 0 {
        (sum / n_all as f64).clamp(lo, hi)
    } else {
        ctx.warmup.start_c
    };
    let temperature = (n_all > 0).then_some(TempRange {
        mean_c: t_ref,
        min_c: lo,
        max_c: hi,
    });
    let (sa, sg) = ctx.noise.output_sigma(&ctx.config);
    let mut accel = Vec::new();
    let mut gyro_rot = Vec::new();
    let mut gyro_still = Vec::new();
    for w in &tl.windows {
        match w {
            Window::Still {
                t0,
                t1,
                f_b,
                omega_b_dps,
            } => {
                let n = samples(ctx, *t0, *t1);
                if n == 0 {
                    continue;
                }
                let dtc = mean_temp_c(ctx, *t0, *t1) - t_ref;
                let obs = |u: &Vector3<f64>| Obs {
                    t0_s: *t0,
                    t1_s: *t1,
                    n,
                    integral_dt_s: None,
                    rows: [0, 1, 2].map(|i| SensorModel::regressor(i, u, f_b, dtc)),
                    y: Vector3::zeros(),
                    ss_within: Vector3::zeros(),
                };
                accel.push(obs(f_b));
                gyro_still.push(obs(omega_b_dps));
            }
            Window::Rotation {
                t0,
                t1,
                theta_deg,
                f_int,
            } => {
                let n = samples(ctx, *t0, *t1);
                let tt = n as f64 * dt;
                let dtc = mean_temp_c(ctx, *t0, *t1) - t_ref;
                let row = |i: usize| {
                    let mut r = SensorModel::regressor(i, theta_deg, f_int, dtc);
                    r[col::B] = tt;
                    r[col::B_TC] = dtc * tt;
                    r
                };
                gyro_rot.push(Obs {
                    t0_s: *t0,
                    t1_s: *t1,
                    n,
                    integral_dt_s: Some(dt),
                    rows: [row(0), row(1), row(2)],
                    y: Vector3::zeros(),
                    ss_within: Vector3::zeros(),
                });
            }
        }
    }
    let count = |o: &[Obs]| o.iter().map(|o| o.n).sum::<usize>();
    let accel_samples = count(&accel);
    let integral_rows = gyro_rot.len();
    let gyro_samples = count(&gyro_rot) + count(&gyro_still);
    gyro_rot.extend(gyro_still);
    let a = Design {
        sensor: Sensor::Accel,
        obs: accel,
        t_ref_c: t_ref,
        temperature,
        force_truth: false,
        white_sigma: Vector3::repeat(sa),
        samples: accel_samples,
        integral_rows: 0,
    };
    let g = Design {
        sensor: Sensor::Gyro,
        obs: gyro_rot,
        t_ref_c: t_ref,
        temperature,
        force_truth: true,
        white_sigma: Vector3::repeat(sg),
        samples: gyro_samples,
        integral_rows,
    };
    (a, g)
}

/// The parameter columns the solver estimates for `design` (as its
/// `active_for`: the temperature part needs the span, G the gyro).
fn active_cols(design: &Design, ctx: &DesignContext) -> Vec<usize> {
    let o = &ctx.opts;
    let mut c = vec![0, 1, 2, col::B];
    let thermal = o.model == ModelKind::Thermal
        && design
            .temperature
            .is_some_and(|t| t.max_c - t.min_c >= o.min_temp_span_c);
    if thermal {
        c.extend([col::B_TC, col::S_TC]);
    }
    if design.sensor == Sensor::Gyro && o.model == ModelKind::Thermal && o.g_sensitivity {
        c.extend(col::G);
    }
    c
}

/// The parameter of `design`'s axis `axis` the observations determine
/// least: the largest entry of the column-scaled design's weakest direction.
fn weakest(design: &Design, axis: usize, cols: &[usize]) -> (usize, f64) {
    let n = design.obs.len();
    let p = cols.len();
    let a = DMatrix::from_fn(n.max(p), p, |i, j| {
        if i < n {
            let o = &design.obs[i];
            let s = match o.integral_dt_s {
                Some(dt) => 1.0 / (dt * (o.n.max(1) as f64).sqrt()),
                None => (o.n as f64).sqrt(),
            };
            o.rows[axis][cols[j]] * s
        } else {
            0.0
        }
    });
    let norms: Vec<f64> = (0..p).map(|j| a.column(j).norm().max(1e-300)).collect();
    let scaled = DMatrix::from_fn(a.nrows(), p, |i, j| a[(i, j)] / norms[j]);
    let svd = scaled.svd(false, true);
    let Some(v_t) = svd.v_t else {
        return (cols[0], f64::INFINITY);
    };
    let (k, smin) = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))
        .map(|(k, s)| (k, *s))
        .unwrap_or((0, 0.0));
    let smax = svd.singular_values.max();
    let j = (0..p)
        .max_by(|x, y| v_t[(k, *x)].abs().total_cmp(&v_t[(k, *y)].abs()))
        .unwrap_or(0);
    (
        cols[j],
        if smin > 0.0 {
            smax / smin
        } else {
            f64::INFINITY
        },
    )
}

fn param_name(sensor: Sensor, axis: usize, c: usize) -> String {
    let s = match sensor {
        Sensor::Accel => "accel",
        Sensor::Gyro => "gyro",
    };
    format!("{s} {} of axis {}", PARAMS[c].0, ['x', 'y', 'z'][axis])
}

/// Per group, the RMS over its elements of the 1-sigma (SI units of the
/// sensor model); `None` where the solver would not estimate it.
fn group_sigmas(
    design: &Design,
    ctx: &DesignContext,
    out: &mut Vec<(Group, Option<f64>)>,
) -> Result<(), DesignError> {
    let cols = active_cols(design, ctx);
    let singular = |axis: usize| {
        let (c, condition) = weakest(design, axis, &cols);
        DesignError::Unobservable {
            parameter: param_name(design.sensor, axis, c),
            condition,
        }
    };
    let Some(axes) = solve::solve_axes(design, &ctx.opts, &design.white_sigma) else {
        return Err(singular(0));
    };
    for (i, a) in axes.iter().enumerate() {
        if !a.condition.is_finite() || a.condition > ctx.opts.max_condition {
            return Err(singular(i));
        }
    }
    for g in Group::ALL.iter().filter(|g| g.sensor() == design.sensor) {
        let range = g.columns();
        if !cols.contains(&range.start) {
            out.push((*g, None));
            continue;
        }
        let (mut v, mut n) = (0.0, 0usize);
        for a in &axes {
            for c in range.clone() {
                v += a.cov[c][c].max(0.0);
                n += 1;
            }
        }
        out.push((*g, Some((v / n.max(1) as f64).sqrt())));
    }
    let _ = N_PARAMS;
    Ok(())
}

/// The predicted 1-sigma of every group for `plan` on the context's table,
/// and its table time.
pub fn predict(plan: &Plan, ctx: &DesignContext) -> Result<Prediction, DesignError> {
    let steps = plan.resolve(&ctx.table, &ctx.limits)?;
    predict_steps(&steps, plan, ctx)
}

pub(super) fn predict_steps(
    steps: &[Step],
    plan: &Plan,
    ctx: &DesignContext,
) -> Result<Prediction, DesignError> {
    let tl = timeline(steps, plan, ctx)?;
    let (a, g) = designs(&tl, ctx);
    let mut sigma_si = Vec::new();
    group_sigmas(&a, ctx, &mut sigma_si)?;
    group_sigmas(&g, ctx, &mut sigma_si)?;
    Ok(Prediction {
        sigma_si,
        table_time_s: tl.end_s,
        calibration_time_s: tl.calibration_end_s,
        temperature_span_c: a.temperature.map_or(0.0, |t| t.max_c - t.min_c),
    })
}

#[cfg(test)]
pub(super) fn group_sigmas_for_test(
    design: &Design,
    ctx: &DesignContext,
    out: &mut Vec<(Group, Option<f64>)>,
) {
    group_sigmas(design, ctx, out).unwrap();
}

#[cfg(test)]
pub(super) fn group_sigmas_checked(
    design: &Design,
    ctx: &DesignContext,
    out: &mut Vec<(Group, Option<f64>)>,
) -> Result<(), DesignError> {
    group_sigmas(design, ctx, out)
}
