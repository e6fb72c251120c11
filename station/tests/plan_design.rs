//! `station plan design`, `station run --plan` and the template `station
//! init` writes.

use station::cli::PlanDesignArgs;
use station::config::{DEFAULT_TOML, StationConfig};
use std::path::Path;

fn write_config(dir: &Path) -> std::path::PathBuf {
    let p = dir.join("station.toml");
    std::fs::write(&p, DEFAULT_TOML).unwrap();
    p
}

/// Every commented option of the generated file, switched on alone, loads
/// (a commented key under a commented table header switches both on).
#[test]
fn each_commented_option_of_the_template_loads() {
    let dir = tempfile::tempdir().unwrap();
    let quick = toml::to_string(&procedures::plan::Plan::quick()).unwrap();
    std::fs::write(dir.path().join("plan.toml"), quick).unwrap();
    let lines: Vec<&str> = DEFAULT_TOML.lines().collect();
    let is_option = |l: &str| {
        let l = l.trim_start_matches("# ");
        l.starts_with('[')
            || l.split_once(" = ").is_some_and(|(k, _)| {
                !k.is_empty() && k.chars().all(|c| c.is_ascii_lowercase() || c == '_')
            })
    };
    let mut tried = 0;
    for (i, l) in lines.iter().enumerate() {
        if !(l.starts_with("# ") && is_option(l)) || l.starts_with("# [") {
            continue;
        }
        let mut v: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        v[i] = l[2..].to_string();
        // Its table's header, if that is commented out too: then the whole
        // commented block that header opens (a table whose keys go together,
        // such as `[chamber]` with its make and address, and its sub-tables)
        // is switched on with it.
        if let Some(h) = (0..i)
            .rev()
            .find(|j| lines[*j].starts_with('[') || lines[*j].starts_with("# ["))
            && lines[h].starts_with("# [")
        {
            let mut first = h;
            while first > 0 && lines[first - 1].starts_with("# ") {
                first -= 1;
            }
            let first = (first..=h)
                .find(|j| lines[*j].starts_with("# ["))
                .unwrap_or(h);
            let mut j = first;
            while j < lines.len() && lines[j].starts_with("# ") {
                if is_option(lines[j]) {
                    v[j] = lines[j][2..].to_string();
                }
                j += 1;
            }
        }
        let p = dir.path().join("station.toml");
        std::fs::write(&p, v.join("\n")).unwrap();
        let cfg = StationConfig::load(&p)
            .unwrap_or_else(|e| panic!("line {} `{}` switched on: {e:#}", i + 1, &l[2..]));
        if l.contains("plan_file") {
            assert_eq!(cfg.plan, procedures::plan::Plan::quick());
        }
        tried += 1;
    }
    // plan_file, the accel poses, the verify poses and rotations, the
    // database url and password.
    assert!(tried >= 6, "{tried} options found");
}

#[test]
fn run_plan_replaces_the_configured_plan() {
    use clap::Parser;
    let dir = tempfile::tempdir().unwrap();
    let cfgp = write_config(dir.path());
    let planp = dir.path().join("p.toml");
    std::fs::write(
        &planp,
        toml::to_string(&procedures::plan::Plan::quick()).unwrap(),
    )
    .unwrap();
    let cli = station::cli::Cli::try_parse_from([
        "station",
        "run",
        "--config",
        cfgp.to_str().unwrap(),
        "--plan",
        planp.to_str().unwrap(),
    ])
    .unwrap();
    let station::cli::Command::Run(args) = cli.command else {
        panic!()
    };
    let cfg = station::commands::run::run_config(&args).unwrap();
    assert_eq!(cfg.plan, procedures::plan::Plan::quick());
    // A bad plan file names the file and the field.
    std::fs::write(&planp, "[accel]\ndwel_s = 3\n").unwrap();
    let e = station::commands::run::run_config(&args).unwrap_err();
    let text = format!("{e:#}").replace(dir.path().to_str().unwrap(), "<dir>");
    insta::assert_snapshot!("run_plan_bad_file", text);
}

fn design(dir: &Path, target: &str, max_time: Option<f64>, json: bool) -> anyhow::Result<String> {
    let config = write_config(dir);
    let out = dir.join("designed.toml");
    station::commands::plan::run_design(&PlanDesignArgs {
        target: target.into(),
        config: Some(config),
        max_time,
        out,
        json,
    })
    .map(|s| s.replace(dir.to_str().unwrap(), "<dir>"))
}

#[test]
fn plan_design_prints_the_comparison_and_writes_a_plan_the_station_runs() {
    let dir = tempfile::tempdir().unwrap();
    let text = design(dir.path(), "verify-limits", None, false).unwrap();
    insta::assert_snapshot!("plan_design_verify_limits", text);
    // The file loads as a plan_file of the configuration.
    let cfgp = dir.path().join("station.toml");
    let with = DEFAULT_TOML.replace(
        "# plan_file = \"plan.toml\"",
        "plan_file = \"designed.toml\"",
    );
    std::fs::write(&cfgp, with).unwrap();
    let cfg = StationConfig::load(&cfgp).unwrap();
    let steps = cfg
        .plan
        .resolve(
            &cfg.turntable.geometry(),
            &procedures::plan::PlanLimits {
                table: None,
                gyro_fs_dps: 2000.0,
            },
        )
        .unwrap();
    assert!(!steps.is_empty());
    let json = design(dir.path(), "verify-limits", None, true).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert!(
        v["designed"]["table_time_s"].as_f64().unwrap()
            < v["reference"]["table_time_s"].as_f64().unwrap()
    );
    assert!(
        v["designed"]["sigma"]["gyro-K"].as_f64().unwrap()
            <= v["target"]["gyro-K"].as_f64().unwrap()
    );
}

#[test]
fn plan_design_refusals_name_the_group() {
    let dir = tempfile::tempdir().unwrap();
    let e = design(dir.path(), "gyro-b=0.5dph", Some(900.0), false).unwrap_err();
    insta::assert_snapshot!("plan_design_unreachable", format!("{e:#}"));
    let e = design(dir.path(), "gyro-b=0.5ug", None, false).unwrap_err();
    insta::assert_snapshot!("plan_design_bad_unit", format!("{e:#}"));
    let e = design(dir.path(), "accel-q=1ppm", None, false).unwrap_err();
    insta::assert_snapshot!("plan_design_bad_group", format!("{e:#}"));
}
