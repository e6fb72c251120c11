use crate::fixture::{DEAD, fixture};
use nalgebra::{Matrix3, Vector3};
use procedures::solve::Sensor;
use reports::export::{
    BLOB_CHIP_LEN, BLOB_HEADER_LEN, BLOB_MAGIC, c_header, compensation, crc32, flat_binary,
    i2nav_text,
};

#[test]
fn crc32_check_value() {
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    assert_eq!(crc32(b""), 0);
}

/// A chip's raw output in its own axes for a true input (board axes).
fn chip_meas(i: usize, sensor: Sensor, truth: &Vector3<f64>) -> Vector3<f64> {
    let f = fixture();
    let t = &f.synth_truth[i];
    let s = if sensor == Sensor::Accel {
        t.accel
    } else {
        t.gyro
    };
    let meas_b = s.k * truth + s.b;
    f.ds.geometry.chips[i].axes.board_to_chip() * meas_b
}

#[test]
fn compensation_recovers_the_truth_from_chip_axes() {
    let f = fixture();
    let truth = Vector3::new(1.5, -7.0, 6.2);
    for i in [0, 1, 7, 15] {
        for sensor in [Sensor::Accel, Sensor::Gyro] {
            let c = compensation(&f.file, i, sensor).unwrap().unwrap();
            let back = c.m * chip_meas(i, sensor, &truth) + c.o;
            assert!((back - truth).norm() < 1e-9, "chip {i} {sensor}: {back}");
        }
    }
    assert_eq!(compensation(&f.file, DEAD, Sensor::Gyro).unwrap(), None);
    assert!(compensation(&f.file, 99, Sensor::Gyro).is_err());
}

#[test]
fn i2nav_text_has_the_dataset_layout() {
    let f = fixture();
    let text = i2nav_text(&f.file, Sensor::Gyro).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 16);
    // The number format of the published files: %.18e.
    let first = lines[0].split(' ').next().unwrap();
    assert_eq!(first.len(), "9.994038945882646185e-01".len(), "{first}");
    assert!(first.contains("e-") || first.contains("e+"));
    for (i, line) in lines.iter().enumerate() {
        let v: Vec<f64> = line.split(' ').map(|x| x.parse().unwrap()).collect();
        assert_eq!(v.len(), 12, "line {i}");
        if i == DEAD {
            assert!(v.iter().all(|x| x.is_nan()));
            continue;
        }
        // As the dataset's own script applies it: Ka * raw + bias.
        let ka = Matrix3::from_row_slice(&v[0..9]);
        let bias = Vector3::new(v[9], v[10], v[11]);
        let truth = Vector3::new(30.0, -0.2, 0.004);
        let back = ka * chip_meas(i, Sensor::Gyro, &truth) + bias;
        assert!((back - truth).norm() < 1e-12 * 100.0, "chip {i}: {back}");
    }
}

#[test]
fn flat_binary_layout_and_crc() {
    let f = fixture();
    let b = flat_binary(&f.file).unwrap();
    assert_eq!(b.len(), BLOB_HEADER_LEN + 16 * BLOB_CHIP_LEN + 4);
    assert_eq!(&b[0..8], BLOB_MAGIC);
    assert_eq!(u16::from_le_bytes([b[8], b[9]]), 2);
    assert_eq!(u16::from_le_bytes([b[10], b[11]]), 16);
    assert_eq!(&b[12..22], b"A16-000123");
    assert!(b[22..44].iter().all(|&x| x == 0));
    let t = i64::from_le_bytes(b[44..52].try_into().unwrap());
    assert_eq!(t, 1_797_154_553); // 2026-12-13T09:35:53Z
    let n = b.len();
    let crc = u32::from_le_bytes(b[n - 4..].try_into().unwrap());
    assert_eq!(crc, crc32(&b[..n - 4]));
    // Chip 7's accelerometer M[0][1] and the dead chip's flags.
    let rec = |i: usize| &b[BLOB_HEADER_LEN + BLOB_CHIP_LEN * i..];
    let c = compensation(&f.file, 7, Sensor::Accel).unwrap().unwrap();
    let m01 = f32::from_le_bytes(rec(7)[12..16].try_into().unwrap());
    assert_eq!(m01, c.m[(0, 1)] as f32);
    let t_ref = f32::from_le_bytes(rec(7)[4..8].try_into().unwrap());
    assert_eq!(t_ref, c.t_ref_c as f32);
    let go0 = f32::from_le_bytes(rec(7)[144..148].try_into().unwrap());
    let g = compensation(&f.file, 7, Sensor::Gyro).unwrap().unwrap();
    assert_eq!(go0, g.o[0] as f32);
    assert_eq!(rec(7)[0], 7);
    assert_eq!(rec(7)[1] & 1, 1);
    assert_eq!(rec(DEAD)[1] & 1, 0);
    // Any flipped bit is caught.
    let mut bad = b.clone();
    bad[BLOB_HEADER_LEN + 20] ^= 0x10;
    assert_ne!(crc32(&bad[..n - 4]), crc);
    // Version 1 firmware tells a version 2 blob from its own by the magic.
    let v1 = reports::export::flat_binary_v1(&f.file).unwrap();
    assert_eq!(&v1[0..8], b"IMUCAL01");
    assert_ne!(&b[0..8], &v1[0..8]);
    assert_eq!(v1.len(), BLOB_HEADER_LEN + 16 * 100 + 4);
    assert_eq!(u16::from_le_bytes([v1[8], v1[9]]), 1);
}

#[test]
fn the_thermal_model_survives_the_export() {
    use procedures::sensor::{ModelKind, SensorModel};
    use reports::calfile::GyroEntry;
    let f = fixture();
    let mut file = f.file.clone();
    let i = 7;
    let mut cal = file.chip_calibrations()[i].clone().unwrap();
    // A realistic gyro at 28 degC: tempcos and G.
    cal.gyro.model = SensorModel {
        kind: ModelKind::Thermal,
        t_ref_c: 28.0,
        b_tc: Vector3::new(0.004, -0.006, 0.005),
        s_tc: Vector3::new(30e-6, -25e-6, 40e-6),
        g: nalgebra::Matrix3::new(0.01, -0.004, 0.002, 0.003, 0.008, -0.01, 0.0, 0.006, -0.009),
        ..cal.gyro.model
    };
    file.chip[i].gyro = Some(GyroEntry::from_calibration(&cal.gyro));
    file.seal().unwrap();
    let c = compensation(&file, i, Sensor::Gyro).unwrap().unwrap();
    let axes = file.chip(i).unwrap().axis_map().unwrap();
    let truth = Vector3::new(30.0, -12.0, 0.5);
    let f_b = Vector3::new(0.3, -9.7, 1.1);
    for temp in [28.0, 34.0, 22.5] {
        let meas_b = cal.gyro.model.measure(&truth, &f_b, temp);
        let meas_c = axes.board_to_chip() * meas_b;
        let back = c.apply(&meas_c, &f_b, temp);
        // First order in dT s_tc: below 1e-7 of the value over 6 degC.
        assert!(
            (back - truth).norm() < 1e-7 * truth.norm(),
            "{temp}: {back} {truth}"
        );
    }
    let b = flat_binary(&file).unwrap();
    let rec = &b[BLOB_HEADER_LEN + BLOB_CHIP_LEN * i..];
    assert_eq!(rec[1] & 4, 4, "thermal flag");
    let o_tc = f32::from_le_bytes(rec[156..160].try_into().unwrap());
    let ms = f32::from_le_bytes(rec[168..172].try_into().unwrap());
    let gc = f32::from_le_bytes(rec[204..208].try_into().unwrap());
    assert_eq!(
        (o_tc, ms, gc),
        (c.o_tc[0] as f32, c.ms[(0, 0)] as f32, c.gc[(0, 0)] as f32)
    );
    assert_eq!(b.len(), BLOB_HEADER_LEN + 16 * 240 + 4);
    let h = c_header(&file).unwrap();
    assert!(h.contains("static const float imucal_gyro_gc[IMUCAL_CHIPS][9]"));
    assert!(h.contains("static const float imucal_accel_t_ref[IMUCAL_CHIPS]"));
    let text = reports::export::i2nav_export(&file).unwrap();
    assert!(
        text.starts_with("# the model at the reference temperature"),
        "{text}"
    );
    assert_eq!(text.lines().count(), 1 + 2 * 17);
}

#[test]
fn c_header_compiles_and_its_blob_checks() {
    let f = fixture();
    let h = c_header(&f.file).unwrap();
    assert!(h.contains("#define IMUCAL_CHIPS 16"));
    assert!(h.contains("static const float imucal_gyro_m[IMUCAL_CHIPS][9]"));
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("imucal.h"), &h).unwrap();
    let c = dir.path().join("check.c");
    std::fs::write(
        &c,
        r#"#include <stdio.h>
#include "imucal.h"
static uint32_t crc32(const uint8_t *p, unsigned n) {
    uint32_t c = 0xFFFFFFFFu;
    for (unsigned i = 0; i < n; i++) { c ^= p[i]; for (int k = 0; k < 8; k++) c = (c & 1) ? (c >> 1) ^ 0xEDB88320u : c >> 1; }
    return ~c;
}
int main(void) {
    uint32_t stored = imucal_blob[IMUCAL_BLOB_LEN-4] | (uint32_t)imucal_blob[IMUCAL_BLOB_LEN-3] << 8
        | (uint32_t)imucal_blob[IMUCAL_BLOB_LEN-2] << 16 | (uint32_t)imucal_blob[IMUCAL_BLOB_LEN-1] << 24;
    uint32_t computed = crc32(imucal_blob, IMUCAL_BLOB_LEN - 4);
    printf("%08X %08X %08X %u %.6f\n", stored, computed, IMUCAL_BLOB_CRC32, imucal_chip_flags[4], imucal_accel_m[0][0]);
    return stored == computed && computed == IMUCAL_BLOB_CRC32 ? 0 : 1;
}
"#,
    )
    .unwrap();
    let exe = dir.path().join("check");
    let cc = std::process::Command::new("cc")
        .args(["-std=c99", "-Wall", "-Werror", "-o"])
        .arg(&exe)
        .arg(&c)
        .output()
        .expect("a C compiler (cc) is needed for this test");
    assert!(
        cc.status.success(),
        "{}",
        String::from_utf8_lossy(&cc.stderr)
    );
    let run = std::process::Command::new(&exe).output().unwrap();
    let out = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{out}");
    let m00 = compensation(&f.file, 0, Sensor::Accel).unwrap().unwrap().m[(0, 0)];
    let printed: f64 = out.split_whitespace().nth(4).unwrap().parse().unwrap();
    assert!((printed - m00).abs() < 1e-6, "{out}");
    assert_eq!(out.split_whitespace().nth(3), Some("0"), "dead chip flags");
}
