use crate::fixture::{DEAD, fixture, meta};
use reports::ReportError;
use reports::calfile::{self, CalibrationFile, LATEST, load, parse, validate_serial, write};
use std::fs;
use std::path::Path;

fn written(dir: &Path) -> std::path::PathBuf {
    write(dir, &fixture().file).unwrap().path
}

/// The fixture as a board that passed (the fixture itself has a dead chip).
fn passing() -> CalibrationFile {
    let mut f = fixture().file.clone();
    f.verdict.pass = true;
    f.verdict.failures.clear();
    f.seal().unwrap();
    f
}

/// Error text with the temporary directory replaced, for snapshots.
pub fn msg(e: &ReportError, dir: &Path) -> String {
    e.to_string().replace(&dir.display().to_string(), "<out>")
}

#[test]
fn write_then_load_round_trips_and_latest_is_a_copy() {
    let out = tempfile::tempdir().unwrap();
    let w = write(out.path(), &passing()).unwrap();
    let latest = w
        .latest
        .clone()
        .expect("a passing board becomes the latest");
    assert_eq!(
        w.path,
        out.path()
            .join("calibrations/A16-000123/20261213T093553Z.toml")
    );
    assert_eq!(
        latest,
        out.path().join("calibrations/A16-000123").join(LATEST)
    );
    let back = load(&w.path).unwrap();
    assert_eq!(back, passing());
    assert_eq!(load(&latest).unwrap(), back);
    assert_eq!(fs::read(&w.path).unwrap(), fs::read(&latest).unwrap());
    // No temporary file is left behind.
    let names: Vec<String> = fs::read_dir(w.path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
    // The dead chip is kept, uncalibrated, with its reason.
    let dead = back.chip(DEAD).unwrap();
    assert!(!dead.calibrated && dead.accel.is_none());
    assert!(dead.failure.as_deref().unwrap().contains("no valid sample"));
}

#[test]
fn a_failed_board_never_replaces_the_latest_good_calibration() {
    let out = tempfile::tempdir().unwrap();
    let good = write(out.path(), &passing()).unwrap();
    let latest = good.latest.unwrap();
    let before = fs::read(&latest).unwrap();
    let failed = write(out.path(), &fixture().file).unwrap();
    assert!(!fixture().file.verdict.pass);
    assert!(failed.latest.is_none());
    assert!(
        failed.path.is_file(),
        "the failed calibration is kept for the record"
    );
    assert_eq!(fs::read(&latest).unwrap(), before);
}

#[test]
fn a_calibration_is_never_overwritten() {
    let out = tempfile::tempdir().unwrap();
    let first = write(out.path(), &passing()).unwrap();
    let before = fs::read(&first.path).unwrap();
    // A second run in the same second, with a different operator.
    let mut m = meta("2026-12-13T09:35:53Z");
    m.station.operator = "second operator".into();
    let f = &fixture();
    let mut second_file =
        CalibrationFile::assemble(m, &f.ds.geometry, &f.cals, &f.verification).unwrap();
    second_file.verdict.pass = true;
    second_file.seal().unwrap();
    let second = write(out.path(), &second_file).unwrap();
    assert_eq!(second.path.file_name().unwrap(), "20261213T093553Z-2.toml");
    assert_eq!(
        fs::read(&first.path).unwrap(),
        before,
        "first file untouched"
    );
    assert_eq!(
        load(second.latest.as_ref().unwrap())
            .unwrap()
            .station
            .operator,
        "second operator"
    );
    let third = write(out.path(), &second_file).unwrap();
    assert_eq!(third.path.file_name().unwrap(), "20261213T093553Z-3.toml");
}

#[test]
fn the_file_reads_as_documented() {
    let text = fixture().file.to_toml().unwrap();
    assert!(text.starts_with("# IMU array calibration."));
    assert!(text.contains("\nschema_version = 2\n"));
    assert!(text.contains("\nchecksum = \"sha256:"));
    for key in [
        "[board]",
        "[station]",
        "[site]",
        "[capture]",
        "[verdict]",
        "[plan.accel]",
        "[plan.verify]",
        "[[chip]]",
        "[chip.accel]",
        "[chip.gyro]",
        "[chip.verification]",
        "bias_mps2 = ",
        "bias_dps = ",
        "gravity_mps2 = ",
        "sha256 = ",
        "position_m = ",
        "axes = ",
        "model = \"linear\"",
        "reference_temperature_c = ",
        "bias_tc_mps2_per_c = ",
        "bias_tc_sigma_dps_per_c = ",
        "scale_tc_sigma_per_c = ",
        "g_dps_per_mps2 = ",
        "g_sigma_dps_per_mps2 = ",
    ] {
        assert!(text.contains(key), "missing {key}");
    }
    // K is row-major: the first row of chip 0's K is its first array.
    let k = fixture().file.chip(0).unwrap().accel.unwrap().k;
    let truth = fixture().synth_truth[0].accel.k;
    assert_eq!(k[0], [truth[(0, 0)], truth[(0, 1)], truth[(0, 2)]]);
}

/// `text` without the first line that starts with `prefix`.
pub fn without_line(text: &str, prefix: &str) -> String {
    let start = text
        .find(&format!("\n{prefix}"))
        .unwrap_or_else(|| panic!("fixture text has no line '{prefix}'"))
        + 1;
    let end = start + text[start..].find('\n').unwrap() + 1;
    format!("{}{}", &text[..start], &text[end..])
}

#[test]
fn a_version_1_file_loads_as_the_linear_model() {
    let out = tempfile::tempdir().unwrap();
    let mut f = fixture().file.clone();
    f.schema_version = 1;
    for c in f.chip.iter_mut() {
        if let Some(a) = c.accel.as_mut() {
            a.model = None;
            a.reference_temperature_c = None;
            a.bias_tc_mps2_per_c = None;
            a.bias_tc_sigma_mps2_per_c = None;
            a.bias_tc = None;
            a.scale_tc_per_c = None;
            a.scale_tc_sigma_per_c = None;
            a.scale_tc = None;
        }
        if let Some(g) = c.gyro.as_mut() {
            g.model = None;
            g.reference_temperature_c = None;
            g.bias_tc_dps_per_c = None;
            g.bias_tc_sigma_dps_per_c = None;
            g.bias_tc = None;
            g.scale_tc_per_c = None;
            g.scale_tc_sigma_per_c = None;
            g.scale_tc = None;
            g.g_dps_per_mps2 = None;
            g.g_sigma_dps_per_mps2 = None;
            g.g = None;
        }
    }
    f.seal().unwrap();
    let text = f.to_toml().unwrap();
    assert!(text.contains("\nschema_version = 1\n") && !text.contains("\nreference_temperature_c"));
    let path = out.path().join("v1.toml");
    fs::write(&path, &text).unwrap();
    let back = load(&path).unwrap();
    let v2 = fixture().file.chip_calibrations();
    for (c, c2) in back.chip_calibrations().iter().zip(&v2) {
        let (Ok(c), Ok(c2)) = (c, c2) else { continue };
        assert_eq!(c.gyro.model.kind, procedures::sensor::ModelKind::Linear);
        assert_eq!(c.gyro.bias_tc, procedures::solve::Estimate::LINEAR);
        assert_eq!(
            (c.accel.k, c.accel.b, c.gyro.k, c.gyro.b),
            (c2.accel.k, c2.accel.b, c2.gyro.k, c2.gyro.b)
        );
        // Stated at the calibration's mean temperature.
        assert_eq!(Some(c.gyro.model.t_ref_c), c.temperature.map(|t| t.mean_c));
    }
    // A version 1 file with a version 2 field is refused, naming it.
    let mixed = text.replacen("condition = ", "model = \"linear\"\ncondition = ", 1);
    fs::write(&path, &mixed).unwrap();
    let e = load(&path).unwrap_err().to_string();
    assert!(
        e.contains("has schema version 2 fields in a version 1 file"),
        "{e}"
    );
}

pub fn tamper(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "fixture text has no '{from}'");
    text.replacen(from, to, 1)
}

#[test]
fn loading_rejects_bad_files_naming_file_and_field() {
    let out = tempfile::tempdir().unwrap();
    let path = written(out.path());
    let good = fs::read_to_string(&path).unwrap();
    let reject = |text: String| -> String {
        fs::write(&path, text).unwrap();
        msg(&load(&path).unwrap_err(), out.path())
    };
    let schema = reject(tamper(&good, "schema_version = 2", "schema_version = 4"));
    let tag = reject(tamper(&good, "model = \"linear\"", "model = \"quadratic\""));
    let no_sigma = reject(without_line(&good, "scale_tc_sigma_per_c = "));
    let accel_g = reject(tamper(
        &good,
        "scale_tc_sigma_per_c = [0.0, 0.0, 0.0]\n",
        "scale_tc_sigma_per_c = [0.0, 0.0, 0.0]\ng_dps_per_mps2 = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]\n",
    ));
    let missing = reject(tamper(&good, "firmware = \"2.4.1\"\n", ""));
    let unknown = reject(tamper(
        &good,
        "firmware = \"2.4.1\"\n",
        "firmware = \"2.4.1\"\nfirmwre = \"x\"\n",
    ));
    let k00 = fixture().file.chip(0).unwrap().accel.unwrap().k[0][0];
    let k_line = format!("k = [[{k00:?}, ");
    let nan = reject(tamper(&good, &k_line, "k = [[nan, "));
    let inf = reject(tamper(&good, "latitude_deg = 30.53", "latitude_deg = inf"));
    let edited = reject(tamper(
        &good,
        "latitude_deg = 30.53",
        "latitude_deg = 30.54",
    ));
    let syntax = reject(tamper(&good, "[board]", "[board"));
    insta::assert_snapshot!(
        "load_errors",
        [
            schema, tag, no_sigma, accel_g, missing, unknown, nan, inf, edited, syntax
        ]
        .join("\n")
    );
    fs::write(&path, &good).unwrap();
    assert!(load(&path).is_ok());
}

#[test]
fn loading_rejects_a_serial_that_is_not_the_directory_s() {
    let out = tempfile::tempdir().unwrap();
    let path = written(out.path());
    let other = out.path().join("calibrations/A16-999999");
    fs::create_dir_all(&other).unwrap();
    let moved = other.join("20261213T093553Z.toml");
    fs::copy(&path, &moved).unwrap();
    let e = load(&moved).unwrap_err();
    insta::assert_snapshot!("serial_not_directory", msg(&e, out.path()));
    // parse() alone does not look at the directory.
    assert!(parse(&fs::read_to_string(&moved).unwrap(), &moved).is_ok());
}

#[test]
fn loading_rejects_a_singular_k_even_with_a_valid_checksum() {
    let out = tempfile::tempdir().unwrap();
    let path = written(out.path());
    let mut f = fixture().file.clone();
    f.chip[2].gyro.as_mut().unwrap().k = [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
    f.seal().unwrap();
    fs::write(&path, f.to_toml().unwrap()).unwrap();
    let e = load(&path).unwrap_err();
    insta::assert_snapshot!("singular_k", msg(&e, out.path()));
    // And writing one is refused before anything reaches the disk.
    let e = write(&out.path().join("second"), &f).unwrap_err();
    assert!(e.to_string().contains("chip[2].gyro.k"), "{e}");
    assert!(!out.path().join("second/calibrations").exists());
}

#[test]
fn an_unsealed_or_stale_file_is_not_written() {
    let out = tempfile::tempdir().unwrap();
    let mut f = fixture().file.clone();
    f.station.operator = "changed after sealing".into();
    let e = write(out.path(), &f).unwrap_err();
    assert!(e.to_string().contains("checksum"), "{e}");
    f.checksum = None;
    assert!(
        write(out.path(), &f)
            .unwrap_err()
            .to_string()
            .contains("not sealed")
    );
}

#[test]
fn serials_are_validated_before_they_become_paths() {
    for ok in ["A16-000123", "imu_array.rev2", "X", &"9".repeat(64)] {
        assert!(validate_serial(ok).is_ok(), "{ok}");
    }
    let bad = [
        "",
        "../etc",
        "..",
        ".hidden",
        "a/b",
        "a\\b",
        "tab\there",
        "nl\n",
        "a b",
        "ser\u{0}ial",
        &"9".repeat(65),
        "é",
    ];
    let msgs: Vec<String> = bad
        .iter()
        .map(|s| validate_serial(s).unwrap_err().to_string())
        .collect();
    insta::assert_snapshot!("bad_serials", msgs.join("\n"));
    assert!(calfile::board_dir(Path::new("/out"), "../x").is_err());
    // A device reporting such a serial cannot get a calibration written.
    let f = &fixture();
    let mut m = meta("2026-12-13T09:35:53Z");
    m.board.serial = "../../boot".into();
    assert!(CalibrationFile::assemble(m, &f.ds.geometry, &f.cals, &f.verification).is_err());
}

#[test]
#[ignore]
fn dump_calibration_file() {
    let out = std::env::var("REPORT_DUMP_DIR").unwrap_or_else(|_| "/tmp/report-dump".into());
    let p = write(Path::new(&out), &fixture().file).unwrap();
    assert!(p.path.exists());
}

proptest::proptest! {
    /// Whatever the device reports, an accepted serial is exactly one plain
    /// path component under the output directory.
    #[test]
    fn accepted_serials_stay_inside_the_output(serial in "\\PC{0,70}|[-._a-zA-Z0-9/]{0,10}") {
        if validate_serial(&serial).is_ok() {
            let p = calfile::board_dir(Path::new("/out"), &serial).unwrap();
            let comps: Vec<_> = p.strip_prefix("/out/calibrations").unwrap().components().collect();
            proptest::prop_assert_eq!(comps.len(), 1);
            proptest::prop_assert!(matches!(comps[0], std::path::Component::Normal(_)));
            proptest::prop_assert!(!serial.contains('/') && !serial.starts_with('.'));
        }
    }
}

#[test]
fn the_calibration_temperature_is_kept_and_checked() {
    let f = fixture().file.clone();
    let t = f
        .chip(2)
        .unwrap()
        .temperature
        .expect("temperature recorded");
    assert_eq!((t.min_c, t.mean_c, t.max_c), (30.8, 31.2, 31.7));
    assert!(f.chip(DEAD).unwrap().temperature.is_none());
    let out = tempfile::tempdir().unwrap();
    let path = written(out.path());
    let mut bad = f.clone();
    bad.chip[3].temperature.as_mut().unwrap().min_c = 40.0;
    bad.seal().unwrap();
    fs::write(&path, bad.to_toml().unwrap()).unwrap();
    let e = msg(&load(&path).unwrap_err(), out.path());
    assert!(
        e.contains("chip[3].temperature") && e.contains("not an ordered range"),
        "{e}"
    );
}
