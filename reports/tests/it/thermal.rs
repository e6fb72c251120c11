//! The thermal calibration: its file (schema version 3), exports,
//! verification with the model applied.

use crate::calfile::{msg, tamper, without_line};
use crate::fixture::DEAD;
use crate::thermal_fixture::{TEMPS, thermal_fixture};
use procedures::sensor::Sensor;
use reports::calfile::{THERMAL_SCHEMA_VERSION, load, write};
use std::fs;
use std::path::Path;

#[test]
#[ignore]
fn dump_thermal_file() {
    let out = std::env::var("REPORT_DUMP_DIR").unwrap_or_else(|_| "/tmp/report-dump".into());
    let p = write(Path::new(&out), &thermal_fixture().file).unwrap();
    assert!(p.path.exists());
}

#[test]
fn a_thermal_file_round_trips_every_polynomial() {
    let fx = thermal_fixture();
    let out = tempfile::tempdir().unwrap();
    let w = write(out.path(), &fx.file).unwrap();
    let text = fs::read_to_string(&w.path).unwrap();
    assert!(text.contains("\nschema_version = 3\n"));
    for key in [
        "[thermal]",
        "set_points_c = [-10.0, 5.0, 20.0, 35.0, 50.0, 65.0]",
        "[chip.thermal]",
        "[[chip.thermal.accel]]",
        "[[chip.thermal.gyro]]",
        "param = \"G_zx\"",
        "unit = \"deg/s/(m/s^2)\"",
        "coeff_sigmas = ",
        "point_temps_c = ",
    ] {
        assert!(text.contains(key), "missing {key}");
    }
    let back = load(&w.path).unwrap();
    assert_eq!(back, fx.file);
    assert_eq!(back.schema_version, THERMAL_SCHEMA_VERSION);
    assert!(back.is_thermal());
    let thermals = back.chip_thermals();
    let cals = back.chip_calibrations();
    for (i, c) in fx.chips.iter().enumerate() {
        match c {
            Ok(c) => {
                // Exactly: TOML keeps every f64.
                assert_eq!(thermals[i].as_ref(), Some(&c.thermal), "chip {i}");
                assert_eq!(c.thermal.points_c.len(), TEMPS.len());
                // The version 2 fields: the model at its reference.
                let at = c.thermal.models_at(c.thermal.ref_c);
                let cal = cals[i].as_ref().unwrap();
                assert_eq!(cal.gyro.model, at.gyro);
                assert_eq!(cal.accel.model.b, at.accel.b);
                let t = cal.temperature.unwrap();
                assert_eq!((t.min_c, t.max_c), (-10.1, 65.2));
            }
            Err(_) => {
                assert!(thermals[i].is_none() && cals[i].is_err());
                assert!(back.chip(DEAD).unwrap().thermal.is_none());
            }
        }
    }
}

#[test]
fn the_fitted_model_is_the_truth_within_its_sigma() {
    let fx = thermal_fixture();
    let mut pulls = Vec::new();
    for (truth, c) in fx.truth.iter().zip(&fx.chips) {
        let Ok(c) = c else { continue };
        for t in [-10.0, 0.0, 27.5, 42.5, 65.0] {
            for sensor in [Sensor::Accel, Sensor::Gyro] {
                let want = truth.at(sensor, t);
                for p in &c.thermal.sensor(sensor).params {
                    let e = p.fit.eval(t);
                    pulls.push((e.value - p.param.get(&want)) / e.sigma);
                }
            }
        }
    }
    let rms = (pulls.iter().map(|p| p * p).sum::<f64>() / pulls.len() as f64).sqrt();
    let worst = pulls.iter().fold(0.0f64, |a, p| a.max(p.abs()));
    // The 1-sigmas are honest: the errors scatter as they say.
    assert!((0.7..1.5).contains(&rms), "pull rms {rms}");
    assert!(worst < 6.0, "worst pull {worst}");
}

#[test]
fn loading_a_bad_thermal_part_names_the_field() {
    let fx = thermal_fixture();
    let out = tempfile::tempdir().unwrap();
    let path = write(out.path(), &fx.file).unwrap().path;
    let good = fs::read_to_string(&path).unwrap();
    let reject = |text: String| -> String {
        fs::write(&path, text).unwrap();
        msg(&load(&path).unwrap_err(), out.path())
    };
    let first = "param = \"K_xx\"\n";
    let unknown = reject(tamper(&good, first, "param = \"K_xx\"\ncolour = 1\n"));
    let name = reject(tamper(&good, first, "param = \"K_xw\"\n"));
    let unit = reject(tamper(&good, "unit = \"1\"\n", "unit = \"ppm\"\n"));
    let order = reject(tamper(&good, "coeffs = [", "coeffs = [1.0, 2.0, 3.0, "));
    let no_sigma = reject(without_line(&good, "coeff_sigmas = "));
    let short_sigma = reject(tamper(
        &without_line(&good, "coeff_sigmas = "),
        "covariance = ",
        "coeff_sigmas = [1.0]\ncovariance = ",
    ));
    let nan = reject(tamper(&good, "coeffs = [", "coeffs = [nan, "));
    let min_max = reject(tamper(
        &good,
        "valid_min_c = -9.95\n",
        "valid_min_c = 70.0\n",
    ));
    let v2 = reject(tamper(&good, "schema_version = 3", "schema_version = 2"));
    let edited = reject(tamper(&good, "min_gain = 0.05", "min_gain = 0.06"));
    let mut f = fx.file.clone();
    f.chip[1].thermal = None;
    f.seal().unwrap();
    let missing = reject(f.to_toml().unwrap());
    let mut f = fx.file.clone();
    f.chip[2]
        .thermal
        .as_mut()
        .unwrap()
        .gyro
        .retain(|p| p.param != "G_yz");
    f.seal().unwrap();
    let partial_g = reject(f.to_toml().unwrap());
    insta::assert_snapshot!(
        "thermal_load_errors",
        [
            unknown,
            name,
            unit,
            order,
            no_sigma,
            short_sigma,
            nan,
            min_max,
            v2,
            edited,
            missing,
            partial_g
        ]
        .join("\n")
    );
    fs::write(&path, &good).unwrap();
    assert!(load(&path).is_ok());
}
