//! Bad input: each gives a clear error and writes nothing wrongly.

use crate::support::*;
use station::config::StationConfig;

fn load_err(text: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("station.toml");
    std::fs::write(&p, text).unwrap();
    let e = StationConfig::load(&p).unwrap_err();
    format!("{e:#}").replace(&dir.path().display().to_string(), "<dir>")
}

#[test]
fn config_unknown_field_names_file_line_and_field() {
    let text = station::config::DEFAULT_TOML.replace("baud = 115200", "baud_rate = 115200");
    let e = load_err(&text);
    assert!(e.contains("station.toml"), "{e}");
    assert!(e.contains("baud_rate"), "{e}");
    assert!(e.contains("did you mean 'baud'"), "{e}");
    insta::assert_snapshot!("config_unknown_field", e);
}

#[test]
fn config_malformed_value() {
    let text =
        station::config::DEFAULT_TOML.replace("latitude_deg = 30.53", "latitude_deg = \"north\"");
    let e = load_err(&text);
    assert!(e.contains("line"), "{e}");
    insta::assert_snapshot!("config_malformed_value", e);
}

#[test]
fn config_out_of_range() {
    let e = load_err(
        &station::config::DEFAULT_TOML.replace("latitude_deg = 30.53", "latitude_deg = 130.0"),
    );
    assert!(e.contains("site.latitude_deg"), "{e}");
    let e =
        load_err(&station::config::DEFAULT_TOML.replace("watchdog_ms = 1000", "watchdog_ms = 20"));
    assert!(e.contains("turntable.watchdog_ms"), "{e}");
    let e = load_err(&station::config::DEFAULT_TOML.replace("rate_hz = 200", "rate_hz = 333"));
    assert!(e.contains("array.rate_hz"), "{e}");
    insta::assert_snapshot!("config_out_of_range", e);
}

#[test]
fn config_version_missing_or_future() {
    let e = load_err(
        &station::config::DEFAULT_TOML.replace("config_version = 1", "config_version = 9"),
    );
    assert!(e.contains("config_version = 9 is not supported"), "{e}");
    let e = load_err(&station::config::DEFAULT_TOML.replace("config_version = 1", ""));
    assert!(e.contains("missing field 'config_version'"), "{e}");
}

#[test]
fn plan_file_unknown_field_and_bad_rate() {
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("plan.toml");
    std::fs::write(&plan, "[rate]\nrate_dps = 30\nrotations = 4\n").unwrap();
    let cfg = dir.path().join("station.toml");
    std::fs::write(&cfg, "config_version = 1\nplan_file = \"plan.toml\"\n").unwrap();
    let e = format!("{:#}", StationConfig::load(&cfg).unwrap_err());
    assert!(e.contains("plan.toml") && e.contains("rotations"), "{e}");
    // A rate above the gyro range is refused before any motion.
    let mut c = base_config(true);
    c.plan.rate.rate_dps = 1900.0;
    let run = run_sim(c, spec(1, &[]), |_, _| None);
    let e = run.error_text();
    assert!(
        e.contains("gyro range") && e.contains("nothing has moved"),
        "{e}"
    );
    assert!(run.table_safe);
}

#[test]
fn board_serial_that_would_escape_the_output_directory() {
    let run = run_sim(base_config(true), spec(1, &["serial=../../etc"]), |_, _| {
        None
    });
    let e = run.error_text();
    assert!(e.contains("'../../etc'") && e.contains("serial"), "{e}");
    assert!(!run.out.path().join("calibrations").exists());
}

#[test]
fn board_mounted_upside_down_is_caught_before_motion() {
    let run = run_sim(
        base_config(true),
        spec(1, &["mount=upside-down"]),
        |_, _| None,
    );
    let e = run.error_text();
    assert!(e.contains("mounted wrong") && e.contains("board -Z"), "{e}");
    assert!(run.table_safe);
    insta::assert_snapshot!("upside_down", e.lines().next().unwrap().to_string());
}

#[test]
fn board_rotated_on_the_fixture_is_caught() {
    let run = run_sim(base_config(true), spec(1, &["mount=on-side"]), |_, _| None);
    let e = run.error_text();
    assert!(e.contains("mounted wrong"), "{e}");
}

#[test]
fn calibration_file_tampered_future_or_nan_is_rejected() {
    let run = run_sim(base_config(true), spec(1, &[]), |_, _| None);
    let serial = &run.serials[0];
    let latest = run
        .out
        .path()
        .join("calibrations")
        .join(serial)
        .join("latest.toml");
    let text = std::fs::read_to_string(&latest).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let sub = dir.path().join(serial);
    std::fs::create_dir_all(&sub).unwrap();
    let write = |name: &str, t: &str| {
        let p = sub.join(name);
        std::fs::write(&p, t).unwrap();
        p
    };
    // Change one digit of a bias value.
    let idx = text.find("bias_mps2 = [").unwrap() + "bias_mps2 = [".len();
    let digit = text[idx..].find(|c: char| c.is_ascii_digit()).unwrap() + idx;
    let mut tampered = text.clone();
    let d = tampered.as_bytes()[digit];
    tampered.replace_range(digit..digit + 1, if d == b'9' { "8" } else { "9" });
    let e = reports::calfile::load(&write("tampered.toml", &tampered))
        .unwrap_err()
        .to_string();
    assert!(e.contains("checksum"), "{e}");
    let e = reports::calfile::load(&write(
        "future.toml",
        &text.replacen(
            &format!("schema_version = {}", reports::calfile::SCHEMA_VERSION),
            "schema_version = 7",
            1,
        ),
    ))
    .unwrap_err()
    .to_string();
    assert!(e.contains("schema_version"), "{e}");
    // A NaN where a number must be.
    let end = text[idx..].find(',').unwrap() + idx;
    let mut nan = text.clone();
    nan.replace_range(idx..end, "nan");
    let e = reports::calfile::load(&write("nan.toml", &nan))
        .unwrap_err()
        .to_string();
    assert!(e.contains("NaN") || e.contains("nan"), "{e}");
    assert!(e.contains("bias_mps2"), "{e}");
    // The original still loads: nothing was written over it.
    reports::calfile::load(&latest).expect("the real file is untouched");
}
