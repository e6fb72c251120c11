//! `station plan design`: the shortest plan found that meets a target
//! accuracy on the configured table, written as a plan file, with the
//! designed and the reference plan side by side.
//!
//! Must not: predict for a run (the session's
//! [`crate::session::design`] does, with the same model).

use crate::cli::PlanDesignArgs;
use crate::config::StationConfig;
use crate::session::design::context;
use anyhow::{Context, Result, bail};
use procedures::design::{self, DesignOutcome, Group, Prediction, TargetSpec};
use std::path::{Path, PathBuf};

/// Largest calibration table time searched by default, s.
pub const DEFAULT_MAX_TIME_S: f64 = 3600.0;

/// The configuration `plan design` uses: `--config`, else ./station.toml
/// (as `station run`).
fn load_config(path: Option<&Path>) -> Result<StationConfig> {
    match path {
        Some(p) => StationConfig::load(p),
        None => {
            let p = PathBuf::from("station.toml");
            if !p.exists() {
                bail!(
                    "no station.toml here: write one with `station init` or pass --config <file>"
                );
            }
            StationConfig::load(&p)
        }
    }
}

/// The line specification behind the verification limits: every group's
/// 1-sigma a third of the error its limit allows (3 sigma inside the
/// limit). The gyro scale and bias also from the angle limit over the
/// largest verification rotation.
pub fn verify_limits_spec(cfg: &StationConfig) -> TargetSpec {
    let l = &cfg.limits;
    let rot = cfg
        .plan
        .verify
        .rotations
        .iter()
        .map(|r| {
            let t = procedures::plan::profile_duration_s(r.angle_deg, r.rate_dps, r.acc_dps2);
            (r.angle_deg.abs().to_radians(), t)
        })
        .fold((0.0f64, 0.0f64), |a, b| (a.0.max(b.0), a.1.max(b.1)));
    let mut gyro_k_ppm = l.gyro_rate_ppm;
    let mut gyro_b_dph = l.gyro_bias_dps * 3600.0;
    if rot.0 > 0.0 {
        gyro_k_ppm = gyro_k_ppm.min(l.gyro_angle_mrad * 1e-3 / rot.0 * 1e6);
        gyro_b_dph = gyro_b_dph.min((l.gyro_angle_mrad * 1e-3).to_degrees() / rot.1 * 3600.0);
    }
    TargetSpec {
        targets: vec![
            (
                Group::AccelK,
                (l.accel_magnitude_mg * 1e3).min(l.accel_direction_mrad * 1e3) / 3.0,
            ),
            (Group::AccelB, l.accel_magnitude_mg * 1e3 / 3.0),
            (Group::GyroK, gyro_k_ppm / 3.0),
            (Group::GyroB, gyro_b_dph / 3.0),
        ],
    }
}

fn mmss(s: f64) -> String {
    let s = s.round() as u64;
    format!("{}:{:02}", s / 60, s % 60)
}

fn cell(p: &Prediction, g: Group) -> String {
    p.sigma(g).map_or("-".into(), design::fmt_value)
}

/// The side-by-side table people read.
pub fn render_table(spec: &TargetSpec, o: &DesignOutcome, out: &Path) -> String {
    let mut s = String::new();
    s.push_str(&format!("designed plan for {spec}\n"));
    s.push_str(&format!(
        "{:<12} {:<6} {:>10} {:>10} {:>10}\n",
        "group", "unit", "target", "designed", "reference"
    ));
    for g in Group::ALL {
        let t = spec.get(g).map_or("-".into(), design::fmt_value);
        let mark = match (spec.get(g), o.predicted.sigma(g)) {
            (Some(t), Some(v)) if v <= t * 1.000001 => " ok",
            _ => "",
        };
        s.push_str(&format!(
            "{:<12} {:<6} {:>10} {:>10} {:>10}{mark}\n",
            g.name(),
            g.unit(),
            t,
            cell(&o.predicted, g),
            cell(&o.reference_predicted, g)
        ));
    }
    let row = |s: &mut String, what: &str, a: f64, b: f64| {
        s.push_str(&format!(
            "{:<12} {:<6} {:>10} {:>10} {:>10}\n",
            what,
            "min:s",
            "",
            mmss(a),
            mmss(b)
        ));
    };
    row(
        &mut s,
        "calibration",
        o.predicted.calibration_time_s,
        o.reference_predicted.calibration_time_s,
    );
    row(
        &mut s,
        "table time",
        o.predicted.table_time_s,
        o.reference_predicted.table_time_s,
    );
    let p = &o.plan;
    s.push_str(&format!(
        "\n{} poses x {} s, rotations {} deg at {} deg/s ({} deg/s^2), {} s still around each; moves at {} deg/s\n",
        p.accel.poses.len(),
        p.accel.dwell_s,
        p.rate
            .angles_deg
            .iter()
            .map(|a| format!("{a:+}"))
            .collect::<Vec<_>>()
            .join("/"),
        p.rate.rate_dps,
        p.rate.acc_dps2,
        p.rate.still_s,
        p.move_profile.vel_dps,
    ));
    s.push_str(&format!(
        "1-sigma predicted per group (RMS over its elements) for the ICM20602 board: white noise, bias drift, warm-up; table time includes the moves and the verification drive\nwrote {} (run it with `station run --plan {}`)\n",
        out.display(),
        out.display()
    ));
    s
}

fn groups_json(p: &Prediction) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for g in Group::ALL {
        m.insert(
            g.name().into(),
            p.sigma(g).map_or(serde_json::Value::Null, |v| v.into()),
        );
    }
    serde_json::json!({
        "sigma": m,
        "table_time_s": p.table_time_s,
        "calibration_time_s": p.calibration_time_s,
    })
}

/// The comparison as one JSON object.
pub fn render_json(spec: &TargetSpec, o: &DesignOutcome, out: &Path) -> serde_json::Value {
    let units: serde_json::Map<String, serde_json::Value> = Group::ALL
        .iter()
        .map(|g| (g.name().to_string(), g.unit().into()))
        .collect();
    let target: serde_json::Map<String, serde_json::Value> = spec
        .targets
        .iter()
        .map(|(g, v)| (g.name().to_string(), (*v).into()))
        .collect();
    serde_json::json!({
        "target": target,
        "units": units,
        "designed": groups_json(&o.predicted),
        "reference": groups_json(&o.reference_predicted),
        "plan_file": out.display().to_string(),
    })
}

/// `station plan design`: returns what it prints.
pub fn run_design(args: &PlanDesignArgs) -> Result<String> {
    let cfg = load_config(args.config.as_deref())?;
    let spec = if args.target.trim() == "verify-limits" {
        verify_limits_spec(&cfg)
    } else {
        TargetSpec::parse(&args.target).map_err(|e| anyhow::anyhow!("--target: {e}"))?
    };
    let max_time = args.max_time.unwrap_or(DEFAULT_MAX_TIME_S);
    if !(max_time.is_finite() && max_time > 0.0) {
        bail!("--max-time {max_time}: give the longest calibration in seconds (e.g. 1800)");
    }
    let ctx = context(&cfg);
    let mut outcome = design::design(&spec, &ctx, max_time).context("no plan designed")?;
    // The verification drive stays the configuration's (its limits are the line's).
    outcome.plan.verify = cfg.plan.verify.clone();
    outcome.predicted = design::predict(&outcome.plan, &ctx)?;
    outcome.reference = procedures::plan::Plan {
        verify: cfg.plan.verify.clone(),
        ..procedures::plan::Plan::default()
    };
    outcome.reference_predicted = design::predict(&outcome.reference, &ctx)?;
    let text = format!(
        "# Calibration plan designed by `station plan design --target {spec}`\n# (max time {max_time:.0} s). Run it with `station run --plan <this file>`\n# or set plan_file in station.toml.\n{}",
        toml::to_string(&outcome.plan).context("cannot write the plan as TOML")?
    );
    crate::session::rundir::write_atomic(&args.out, text.as_bytes())
        .with_context(|| format!("cannot write the plan file '{}'", args.out.display()))?;
    Ok(if args.json {
        format!("{}\n", render_json(&spec, &outcome, &args.out))
    } else {
        render_table(&spec, &outcome, &args.out)
    })
}
