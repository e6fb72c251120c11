//! The thermal calibration: its file (schema version 3), exports,
//! verification with the model applied.

use crate::calfile::{msg, tamper, without_line};
use crate::fixture::DEAD;
use crate::thermal_fixture::{TEMPS, thermal_fixture};
use nalgebra::{Matrix3, Vector3};
use procedures::sensor::Sensor;
use reports::calfile::{THERMAL_SCHEMA_VERSION, load, write};
use reports::export::{
    BLOB_HEADER_LEN, BLOB_MAGIC, BLOB_V3_CHIP_LEN, c_header, crc32, flat_binary_thermal,
    thermal_csv, thermal_json, thermal_rows,
};
use reports::verify::{VerifyLimits, verify_board_thermal};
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

/// A chip record of the layout 3 blob, decoded as firmware would.
struct Record {
    flags: u8,
    t: [f32; 3],
    axes: [f32; 9],
    groups: Vec<Vec<[f32; 4]>>,
}

fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn record(blob: &[u8], i: usize) -> Record {
    let r = &blob[BLOB_HEADER_LEN + BLOB_V3_CHIP_LEN * i..][..BLOB_V3_CHIP_LEN];
    assert_eq!(r[0] as usize, i);
    let v = f32s(&r[4..]);
    let mut at = 12;
    let mut groups = Vec::new();
    for n in [9, 3, 9, 3, 9] {
        groups.push(
            (0..n)
                .map(|e| std::array::from_fn(|k| v[at + 4 * e + k]))
                .collect(),
        );
        at += 4 * n;
    }
    assert_eq!(4 + 4 * at, BLOB_V3_CHIP_LEN);
    Record {
        flags: r[1],
        t: [v[0], v[1], v[2]],
        axes: std::array::from_fn(|k| v[3 + k]),
        groups,
    }
}

impl Record {
    /// The module docs' compensation, in f64 over the blob's f32 values.
    fn compensate(
        &self,
        temp_c: f64,
        accel_c: Vector3<f64>,
        gyro_c: Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let t = temp_c.clamp(self.t[1] as f64, self.t[2] as f64);
        let d = t - self.t[0] as f64;
        let p = |c: &[f32; 4]| c.iter().rev().fold(0.0, |acc, x| acc * d + *x as f64);
        let m9 = |g: &Vec<[f32; 4]>| Matrix3::from_fn(|r, c| p(&g[3 * r + c]));
        let v3 = |g: &Vec<[f32; 4]>| Vector3::new(p(&g[0]), p(&g[1]), p(&g[2]));
        let c = Matrix3::from_fn(|r, k| self.axes[3 * r + k] as f64);
        let a = m9(&self.groups[0]).try_inverse().unwrap() * (c * accel_c - v3(&self.groups[1]));
        let w = m9(&self.groups[2]).try_inverse().unwrap()
            * (c * gyro_c - v3(&self.groups[3]) - m9(&self.groups[4]) * a);
        (a, w)
    }
}

#[test]
fn the_layout_3_blob_carries_the_polynomials_byte_by_byte() {
    let fx = thermal_fixture();
    let b = flat_binary_thermal(&fx.file).unwrap();
    assert_eq!(b.len(), BLOB_HEADER_LEN + 16 * BLOB_V3_CHIP_LEN + 4);
    assert_eq!(b.len(), 9336);
    assert_eq!(&b[0..8], b"IMUCAL03");
    // A reader of layouts 1 and 2 tells it apart: magic and version.
    assert_ne!(&b[0..8], BLOB_MAGIC);
    assert_eq!(u16::from_le_bytes([b[8], b[9]]), 3);
    assert_eq!(u16::from_le_bytes([b[10], b[11]]), 16);
    assert_eq!(&b[12..22], b"A16-000123");
    let crc = u32::from_le_bytes(b[b.len() - 4..].try_into().unwrap());
    assert_eq!(crc, crc32(&b[..b.len() - 4]));
    let dead = record(&b, DEAD);
    assert_eq!(dead.flags & 1, 0);
    assert!(
        b[BLOB_HEADER_LEN + BLOB_V3_CHIP_LEN * DEAD + 4..][..BLOB_V3_CHIP_LEN - 4]
            .iter()
            .all(|x| *x == 0)
    );
    let geometry = &crate::fixture::fixture().ds.geometry;
    for (i, c) in fx.chips.iter().enumerate() {
        let Ok(c) = c else { continue };
        let r = record(&b, i);
        assert_eq!(r.flags & 0b1101, 0b1101, "chip {i}: calibrated, thermal, G");
        let th = &c.thermal;
        assert_eq!(
            r.t,
            [th.ref_c as f32, th.valid_c.0 as f32, th.valid_c.1 as f32]
        );
        // Compensating chip-axes outputs matches the station's model at
        // every temperature, clamped outside the range, to f32 precision.
        let to_chip = geometry.chips[i].axes.board_to_chip();
        let (accel_b, gyro_b) = (Vector3::new(0.3, -9.5, 1.2), Vector3::new(40.0, -3.0, 12.0));
        for t in [-20.0, -10.0, 3.0, 27.5, 49.0, 65.0, 80.0] {
            let m = th.models_at(t);
            let f = accel_b;
            let meas_a = to_chip * m.accel.measure(&accel_b, &f, m.temp_c);
            let meas_g = to_chip * m.gyro.measure(&gyro_b, &f, m.temp_c);
            let (a, w) = r.compensate(t, meas_a, meas_g);
            assert!((a - accel_b).norm() < 2e-5, "chip {i} at {t}: {a}");
            assert!((w - gyro_b).norm() < 2e-4, "chip {i} at {t}: {w}");
        }
    }
    // A file without a thermal model has no layout 3.
    let e = flat_binary_thermal(&crate::fixture::fixture().file).unwrap_err();
    assert!(e.to_string().contains("no thermal model"), "{e}");
}

#[test]
fn the_c_header_of_a_thermal_file_compensates_as_the_station_does() {
    let fx = thermal_fixture();
    let h = c_header(&fx.file).unwrap();
    for key in [
        "#define IMUCAL_LAYOUT 3",
        "#define IMUCAL_BLOB_LEN 9336",
        "imucal_gyro_g[IMUCAL_CHIPS][9][4]",
        "imucal_accel_b[IMUCAL_CHIPS][3][4]",
        "static inline int imucal_compensate(",
        "magic \"IMUCAL03\"",
    ] {
        assert!(h.contains(key), "missing {key}");
    }
    // Built and run by the C compiler of the machine: the header's own
    // function gives the station's answer.
    let dir = tempfile::tempdir().unwrap();
    fs::write(dir.path().join("imucal.h"), &h).unwrap();
    let main = r#"
#include <stdio.h>
#include "imucal.h"
int main(void) {
    const float ac[3] = {0.5f, -9.0f, 1.5f}, gc[3] = {30.0f, -5.0f, 8.0f};
    float a[3], g[3];
    int clamped;
    const float temps[3] = {-30.0f, 12.5f, 41.0f};
    for (int k = 0; k < 3; k++) {
        int ok = imucal_compensate(7, temps[k], ac, gc, a, g, &clamped);
        printf("%d %d %.6e %.6e %.6e %.6e %.6e %.6e\n", ok, clamped, a[0], a[1], a[2], g[0], g[1], g[2]);
    }
    printf("%d\n", imucal_compensate(4, 20.0f, ac, gc, a, g, &clamped));
    return 0;
}
"#;
    fs::write(dir.path().join("main.c"), main).unwrap();
    let exe = dir.path().join("imucal");
    let built = std::process::Command::new("cc")
        .args(["-std=c99", "-Wall", "-Werror", "-O1", "-o"])
        .arg(&exe)
        .arg(dir.path().join("main.c"))
        .arg("-lm")
        .output()
        .expect("a C compiler (cc) to check the header with");
    assert!(
        built.status.success(),
        "{}",
        String::from_utf8_lossy(&built.stderr)
    );
    let out = std::process::Command::new(&exe).output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 4, "{text}");
    assert_eq!(lines[3], "0", "an uncalibrated chip is refused");
    let r = record(&flat_binary_thermal(&fx.file).unwrap(), 7);
    for (line, t) in lines[..3].iter().zip([-30.0, 12.5, 41.0]) {
        let v: Vec<f64> = line.split(' ').map(|x| x.parse().unwrap()).collect();
        assert_eq!(v[0], 1.0);
        assert_eq!(
            v[1],
            if t < -10.0 { 1.0 } else { 0.0 },
            "clamped flag at {t}"
        );
        let (a, w) = r.compensate(
            t,
            Vector3::new(0.5, -9.0, 1.5),
            Vector3::new(30.0, -5.0, 8.0),
        );
        let (ca, cw) = (
            Vector3::new(v[2], v[3], v[4]),
            Vector3::new(v[5], v[6], v[7]),
        );
        assert!(
            (ca - a).norm() < 1e-4 && (cw - w).norm() < 1e-3,
            "{t}: {ca} {a} {cw} {w}"
        );
    }
}

#[test]
fn the_analysis_table_has_a_row_per_chip_sensor_and_parameter() {
    let fx = thermal_fixture();
    let rows = thermal_rows(&fx.file).unwrap();
    // 15 calibrated chips, 12 accelerometer and 21 gyro parameters each.
    assert_eq!(rows.len(), 15 * 33);
    let json: serde_json::Value = serde_json::from_str(&thermal_json(&fx.file).unwrap()).unwrap();
    assert_eq!(json["board"], "A16-000123");
    assert_eq!(json["rows"].as_array().unwrap().len(), rows.len());
    let r0 = &json["rows"][0];
    let want = &fx.chips[0].as_ref().unwrap().thermal.accel.params[0];
    assert_eq!(r0["param"], "K_xx");
    assert_eq!(r0["coeffs"][0].as_f64().unwrap(), want.fit.coeffs[0]);
    let csv = thermal_csv(&fx.file).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), rows.len() + 1);
    let mut rd = csv::Reader::from_reader(csv.as_bytes());
    for (rec, row) in rd.records().zip(&rows) {
        let rec = rec.unwrap();
        assert_eq!(rec.len(), 19);
        assert_eq!(rec[2], row.param);
        for k in 0..4 {
            match row.coeffs.get(k) {
                Some(c) => assert_eq!(rec[5 + k].parse::<f64>().unwrap(), *c),
                None => assert_eq!(&rec[5 + k], ""),
            }
        }
    }
    insta::assert_snapshot!("thermal_csv_head", lines[..4].join("\n"));
    let e = thermal_csv(&crate::fixture::fixture().file).unwrap_err();
    insta::assert_snapshot!("thermal_export_of_a_linear_file", e.to_string());
}

/// The fixture's board on a verification drive at `temp_c`, its chips
/// measuring with their thermal truth there.
fn drive_at(temp_c: f64) -> procedures::dataset::BoardDataset {
    let fx = thermal_fixture();
    let mut s = crate::synth::Synth::new(42, procedures::signal::NoiseDensity::ICM20602);
    s.models[DEAD].dead = true;
    s.temp_c = temp_c;
    for (m, t) in s.models.iter_mut().zip(&fx.truth) {
        m.truth.accel = t.at(Sensor::Accel, temp_c);
        m.truth.gyro = t.at(Sensor::Gyro, temp_c);
    }
    let (still, rotations) = s.verify_drive(4.0);
    s.dataset("A16-000123", still, rotations)
}

fn thermals() -> Vec<Result<procedures::thermal::ChipThermal, String>> {
    thermal_fixture()
        .chips
        .iter()
        .map(|c| c.as_ref().map(|c| c.thermal.clone()).map_err(Clone::clone))
        .collect()
}

#[test]
fn verification_between_points_passes_with_the_thermal_model_applied() {
    let limits = VerifyLimits::default();
    // Midway between the 35 and 50 degC points: a temperature no point used.
    let ds = drive_at(42.5);
    let v = verify_board_thermal(&ds, &thermals(), &limits);
    let others: Vec<&String> = v
        .board
        .verdict
        .failures
        .iter()
        .filter(|f| !f.starts_with("chip 4:"))
        .collect();
    assert!(others.is_empty(), "{others:#?}");
    assert!(v.flags().is_empty(), "{:?}", v.flags());
    assert_eq!(v.applied.len(), 15);
    for a in &v.applied {
        assert_eq!(a.verify_temp_c, Some(42.5));
        assert_eq!((a.model_temp_c, a.clamped), (42.5, None));
    }
    // The gyro bias left (per chip, the mean over the poses, which
    // averages the noise down) is the fit's uncertainty there, not the
    // 75 deg/h that 15 degC of the bias tempco would leave.
    let thermal = systematic_gyro_dph(&v.board);
    assert!(thermal < 15.0, "gyro bias left {thermal} deg/h RMS");
    // The reference model (what a schema 2 reader gets, first order about
    // 27.5 degC) applied the same way leaves the second-order term.
    let cals = thermal_fixture().file.chip_calibrations();
    let single = systematic_gyro_dph(&reports::verify::verify_board(&ds, &cals, &limits));
    assert!(single > 2.0 * thermal, "{single} vs {thermal} deg/h");
}

/// RMS over the calibrated chips of |mean over the poses of the gyro bias
/// residual|, deg/h.
fn systematic_gyro_dph(v: &reports::verify::BoardVerification) -> f64 {
    let per_chip: Vec<f64> = v
        .chips
        .iter()
        .filter(|c| !c.poses.is_empty())
        .map(|c| {
            let n = c.poses.len() as f64;
            let m: Vector3<f64> = c
                .poses
                .iter()
                .map(|p| Vector3::from(p.gyro_bias_residual_dph))
                .sum::<Vector3<f64>>()
                / n;
            m.norm()
        })
        .collect();
    (per_chip.iter().map(|x| x * x).sum::<f64>() / per_chip.len() as f64).sqrt()
}

#[test]
fn verification_outside_the_range_is_clamped_and_flagged() {
    let ds = drive_at(80.0);
    let v = verify_board_thermal(&ds, &thermals(), &VerifyLimits::default());
    let a = v.applied[0];
    assert_eq!(a.model_temp_c, 65.05);
    assert_eq!(a.clamped, Some(reports::verify::ClampSide::Above));
    assert_eq!(a.samples_outside, a.samples);
    let flags = v.flags();
    assert_eq!(flags.len(), 15);
    insta::assert_snapshot!("thermal_verify_clamped", flags[0]);
    // 15 degC beyond the edge, the bias tempco shows in the verdict.
    assert!(!v.board.verdict.pass);
    assert!(
        v.board
            .verdict
            .failures
            .iter()
            .any(|f| f.contains("gyro bias")),
        "{:#?}",
        v.board.verdict.failures
    );
}

#[test]
fn the_thermal_report_section_shows_every_parameter_against_temperature() {
    use reports::thermal_report::{PointRecord, TemperatureTrace, ThermalReport};
    let fx = thermal_fixture();
    let chips: Vec<_> = fx
        .chips
        .iter()
        .filter_map(|c| c.as_ref().ok())
        .map(|c| c.thermal.clone())
        .take(2)
        .collect();
    // A run's temperatures: the chamber stepping through the points, the
    // chips a few minutes behind it.
    let t_s: Vec<f64> = (0..=120).map(|k| k as f64 * 300.0).collect();
    let chamber_c: Vec<f64> = t_s
        .iter()
        .map(|t| TEMPS[((t / 6000.0) as usize).min(5)])
        .collect();
    let chip_c: Vec<f64> = chamber_c
        .iter()
        .scan(23.0, |b, a| {
            *b += (a - *b) * 0.5;
            Some(*b + 1.5)
        })
        .collect();
    let points = TEMPS
        .iter()
        .enumerate()
        .map(|(k, &t)| PointRecord {
            point: k + 1,
            setpoint_c: t,
            measured_c: Some(t + 1.5),
            missing: None,
        })
        .collect();
    let report = ThermalReport {
        chips,
        points,
        trace: Some(TemperatureTrace {
            t_s,
            chamber_c,
            chips_c: vec![(0, chip_c.clone()), (1, chip_c)],
        }),
    };
    let md = report.markdown();
    insta::assert_snapshot!("thermal_report_md", md);
    let html = report.html().unwrap();
    // The run's temperatures, then per chip and sensor the biases and the
    // residuals.
    assert_eq!(html.matches("<svg").count(), 1 + 2 * 2 * 2);
    assert!(html.contains("chamber and chip temperatures over the run"));
    assert!(html.contains("chip 0 gyro bias against temperature"));
    assert!(html.contains("chip 1 accelerometer: residuals at the points"));
    // The points' table, then two per chip.
    assert_eq!(html.matches("<table>").count(), 1 + 4);
    assert!(!md.contains("missing"), "{md}");
}

/// A thermal run stopped before its second point: the section names the
/// missing points and says that no model can be fitted.
#[test]
fn the_thermal_section_of_a_run_with_too_few_points_names_the_missing_ones() {
    use reports::thermal_report::{PointRecord, ThermalReport};
    let point = |k: usize, t: f64, missing: Option<&str>| PointRecord {
        point: k,
        setpoint_c: t,
        measured_c: missing.is_none().then_some(t + 1.5),
        missing: missing.map(String::from),
    };
    let report = ThermalReport {
        chips: Vec::new(),
        points: vec![
            point(1, 10.0, None),
            point(2, 25.0, Some("incomplete (3 of 9 steps accepted)")),
            point(3, 40.0, Some("incomplete (0 of 9 steps accepted)")),
        ],
        trace: None,
    };
    let md = report.markdown();
    insta::assert_snapshot!("thermal_report_too_few_points_md", md);
    assert!(md.contains("Too few points for a thermal model"), "{md}");
    let html = report.html().unwrap();
    assert!(html.contains("missing: incomplete (0 of 9"), "{html}");
    assert!(
        html.contains("point 2 (25 degC), point 3 (40 degC)"),
        "{html}"
    );
    assert_eq!(html.matches("<svg").count(), 0);
}
