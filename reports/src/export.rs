//! Exports of a calibration for other tools.
//!
//! Both exports give per chip the *compensation* `true_b = M * meas_c + o`,
//! applied to the chip's own output in its own axes, in physical units
//! (counts times the nominal scale: m/s^2, deg/s), giving the calibrated
//! value in board axes at the chip:
//!
//! `M = K^-1 * C_b_c` and `o = -K^-1 * b`, where `meas_b = K true_b + b` is the
//! calibration file's model and `C_b_c` the chip's `GEOM?` axis map
//! (`meas_b = C_b_c meas_c`). That is the convention of the public i2Nav
//! IMU-Array data set, whose compensated output is `Ka * raw + bias` per chip.
//!
//! - [`i2nav_text`]: 16 lines (one per chip, index order), each the 9 values
//!   of M row-major then the 3 offsets, as `%.18e`, space separated. An
//!   uncalibrated chip's line is 12 `nan`s, so no tool uses it by mistake.
//! - [`flat_binary`] / [`c_header`]: the layout below, little-endian, for
//!   firmware; the C header carries the same numbers as arrays and the blob
//!   itself with its CRC.
//!
//! Flat binary layout (version 1), all little-endian, n = chip count:
//!
//! | offset      | size  | content                                             |
//! |-------------|-------|-----------------------------------------------------|
//! | 0           | 8     | magic `IMUCAL01` (ASCII)                            |
//! | 8           | 2     | u16 layout version = 1                              |
//! | 10          | 2     | u16 n                                               |
//! | 12          | 32    | board serial, ASCII, NUL padded                     |
//! | 44          | 8     | i64 calibration time, Unix seconds UTC              |
//! | 52 + 100 i  | 1     | u8 chip index                                       |
//! | +1          | 1     | u8 flags: bit 0 calibrated (use it), bit 1 verified |
//! | +2          | 2     | u16 reserved, 0                                     |
//! | +4          | 36    | f32\[9\] accelerometer M, row-major                 |
//! | +40         | 12    | f32\[3\] accelerometer o, m/s^2                     |
//! | +52         | 36    | f32\[9\] gyro M, row-major                          |
//! | +88         | 12    | f32\[3\] gyro o, deg/s                              |
//! | 52 + 100 n  | 4     | u32 CRC-32 of bytes \[0, 52 + 100 n)                |
//!
//! An uncalibrated chip has flags bit 0 clear and M = 0, o = 0. The CRC is
//! CRC-32/ISO-HDLC (the zlib / Ethernet one: polynomial 0x04C11DB7 reflected,
//! init 0xFFFFFFFF, final XOR 0xFFFFFFFF; check value of `123456789` is
//! 0xCBF43926).

use crate::calfile::CalibrationFile;
use crate::{ReportError, Result};
use nalgebra::{Matrix3, Vector3};
use procedures::solve::Sensor;

/// Magic of the flat binary.
pub const BLOB_MAGIC: &[u8; 8] = b"IMUCAL01";
/// Layout version of the flat binary.
pub const BLOB_VERSION: u16 = 1;
/// Bytes before the chip records.
pub const BLOB_HEADER_LEN: usize = 52;
/// Bytes per chip record.
pub const BLOB_CHIP_LEN: usize = 100;

/// One chip's compensation: `true_b = m * meas_c + o`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compensation {
    /// Dimensionless.
    pub m: Matrix3<f64>,
    /// m/s^2 or deg/s.
    pub o: Vector3<f64>,
}

/// The compensation of `sensor` of chip `index`; `None` if the chip is not
/// calibrated.
pub fn compensation(
    cal: &CalibrationFile,
    index: usize,
    sensor: Sensor,
) -> Result<Option<Compensation>> {
    let chip = cal.chip(index).ok_or_else(|| ReportError::Input {
        what: "export",
        field: format!("chip[{index}]"),
        reason: "no such chip in the calibration".into(),
    })?;
    let (k, b) = match (sensor, &chip.accel, &chip.gyro) {
        (Sensor::Accel, Some(a), _) if chip.calibrated => (a.k_matrix(), a.bias()),
        (Sensor::Gyro, _, Some(g)) if chip.calibrated => (g.k_matrix(), g.bias()),
        _ => return Ok(None),
    };
    let bad = |reason: String| ReportError::Input {
        what: "export",
        field: format!(
            "chip[{index}].{}.k",
            if sensor == Sensor::Accel {
                "accel"
            } else {
                "gyro"
            }
        ),
        reason,
    };
    let k_inv = k.try_inverse().ok_or_else(|| bad("K is singular".into()))?;
    let c_b_c = chip.axis_map().map_err(bad)?.chip_to_board();
    Ok(Some(Compensation {
        m: k_inv * c_b_c,
        o: -(k_inv * b),
    }))
}

/// `%.18e` as C prints it (two-digit signed exponent), `nan` for NaN.
fn sci18(x: f64) -> String {
    if x.is_nan() {
        return "nan".into();
    }
    let s = format!("{x:.18e}");
    let (mant, exp) = s.split_once('e').expect("{:e} has an exponent");
    let e: i32 = exp.parse().expect("exponent is an integer");
    format!("{mant}e{}{:02}", if e < 0 { '-' } else { '+' }, e.abs())
}

/// The i2Nav IMU-Array text layout of one sensor (`AccelParam*.txt` /
/// `GyrosParam*.txt`): one line per chip, 9 values of M then 3 offsets.
pub fn i2nav_text(cal: &CalibrationFile, sensor: Sensor) -> Result<String> {
    let mut out = String::new();
    for chip in &cal.chip {
        let vals: Vec<f64> = match compensation(cal, chip.index, sensor)? {
            Some(c) => (0..3)
                .flat_map(|r| (0..3).map(move |col| (r, col)))
                .map(|(r, col)| c.m[(r, col)])
                .chain(c.o.iter().copied())
                .collect(),
            None => vec![f64::NAN; 12],
        };
        let line: Vec<String> = vals.into_iter().map(sci18).collect();
        out.push_str(&line.join(" "));
        out.push('\n');
    }
    Ok(out)
}

/// CRC-32/ISO-HDLC of `bytes` (see the module docs).
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// The flat binary (layout in the module docs), CRC included.
pub fn flat_binary(cal: &CalibrationFile) -> Result<Vec<u8>> {
    let n = cal.chip.len();
    let serial = cal.board.serial.as_bytes();
    if serial.len() > 32 {
        return Err(ReportError::Input {
            what: "export",
            field: "board.serial".into(),
            reason: format!(
                "'{}' is longer than the 32 bytes of the binary layout",
                cal.board.serial
            ),
        });
    }
    let time = chrono::DateTime::parse_from_rfc3339(&cal.station.time_utc)
        .map_err(|e| ReportError::Input {
            what: "export",
            field: "station.time_utc".into(),
            reason: format!("'{}': {e}", cal.station.time_utc),
        })?
        .timestamp();
    let mut b = Vec::with_capacity(BLOB_HEADER_LEN + BLOB_CHIP_LEN * n + 4);
    b.extend_from_slice(BLOB_MAGIC);
    b.extend_from_slice(&BLOB_VERSION.to_le_bytes());
    b.extend_from_slice(&(n as u16).to_le_bytes());
    let mut s = [0u8; 32];
    s[..serial.len()].copy_from_slice(serial);
    b.extend_from_slice(&s);
    b.extend_from_slice(&time.to_le_bytes());
    for chip in &cal.chip {
        let a = compensation(cal, chip.index, Sensor::Accel)?;
        let g = compensation(cal, chip.index, Sensor::Gyro)?;
        let flags = u8::from(a.is_some() && g.is_some()) | (u8::from(chip.verification.pass) << 1);
        b.push(chip.index as u8);
        b.push(flags);
        b.extend_from_slice(&0u16.to_le_bytes());
        for c in [a, g] {
            let c = c.unwrap_or(Compensation {
                m: Matrix3::zeros(),
                o: Vector3::zeros(),
            });
            for r in 0..3 {
                for col in 0..3 {
                    b.extend_from_slice(&(c.m[(r, col)] as f32).to_le_bytes());
                }
            }
            for v in c.o.iter() {
                b.extend_from_slice(&(*v as f32).to_le_bytes());
            }
        }
    }
    let crc = crc32(&b);
    b.extend_from_slice(&crc.to_le_bytes());
    Ok(b)
}

fn c_float(x: f64) -> String {
    format!("{:.9e}f", x as f32)
}

/// A C header with the compensation as float arrays, the chip flags, and
/// the flat binary with its CRC-32 (for firmware that stores the blob in
/// flash and checks it at boot).
pub fn c_header(cal: &CalibrationFile) -> Result<String> {
    let blob = flat_binary(cal)?;
    let crc = u32::from_le_bytes(blob[blob.len() - 4..].try_into().expect("4 bytes"));
    let n = cal.chip.len();
    let guard = "IMUCAL_CALIBRATION_H";
    let mut h = String::new();
    h.push_str(&format!(
        "/* IMU array calibration of board {} ({}), {} UTC.\n\
         * Generated by the calibration station from its calibration file\n\
         * (checksum {}). Do not edit.\n\
         *\n\
         * Per chip i and sensor: true_b = M[i] * meas_c + o[i], where meas_c is the\n\
         * chip's output in its own axes in physical units (counts times the nominal\n\
         * scale: m/s^2, deg/s) and true_b the calibrated value in board axes at the\n\
         * chip. M is row-major. A chip with bit 0 of imucal_chip_flags clear is not\n\
         * calibrated (M = 0) and must be left out of the average.\n\
         *\n\
         * imucal_blob is the same data as a flat little-endian binary:\n\
         *   0   char[8]  magic \"IMUCAL01\"\n\
         *   8   u16      layout version (1)\n\
         *   10  u16      chip count n\n\
         *   12  char[32] board serial, NUL padded\n\
         *   44  i64      calibration time, Unix seconds UTC\n\
         *   52 + 100*i   chip record i:\n\
         *        +0 u8 index, +1 u8 flags (bit 0 calibrated, bit 1 verified),\n\
         *        +2 u16 reserved, +4 f32[9] accel M, +40 f32[3] accel o (m/s^2),\n\
         *        +52 f32[9] gyro M, +88 f32[3] gyro o (deg/s)\n\
         *   52 + 100*n   u32 CRC-32 (poly 0x04C11DB7 reflected, init and final XOR\n\
         *                0xFFFFFFFF, as zlib) of all bytes before it\n\
         */\n",
        cal.board.serial,
        cal.board.model,
        cal.station.time_utc,
        cal.checksum.as_deref().unwrap_or("none"),
    ));
    h.push_str(&format!(
        "#ifndef {guard}\n#define {guard}\n\n#include <stdint.h>\n\n"
    ));
    h.push_str(&format!("#define IMUCAL_CHIPS {n}\n"));
    h.push_str(&format!("#define IMUCAL_BLOB_LEN {}\n", blob.len()));
    h.push_str(&format!("#define IMUCAL_BLOB_CRC32 0x{crc:08X}u\n\n"));
    h.push_str("static const uint8_t imucal_chip_flags[IMUCAL_CHIPS] = {");
    let flags: Vec<String> = (0..n)
        .map(|i| format!("0x{:02X}", blob[BLOB_HEADER_LEN + BLOB_CHIP_LEN * i + 1]))
        .collect();
    h.push_str(&flags.join(", "));
    h.push_str("};\n\n");
    for (sensor, name, unit) in [
        (Sensor::Accel, "accel", "m/s^2"),
        (Sensor::Gyro, "gyro", "deg/s"),
    ] {
        let comps: Vec<Option<Compensation>> = cal
            .chip
            .iter()
            .map(|c| compensation(cal, c.index, sensor))
            .collect::<Result<_>>()?;
        h.push_str(&format!("/* {name}: M, row-major, dimensionless */\nstatic const float imucal_{name}_m[IMUCAL_CHIPS][9] = {{\n"));
        for c in &comps {
            let m = c.map(|c| c.m).unwrap_or_else(Matrix3::zeros);
            let v: Vec<String> = (0..9).map(|k| c_float(m[(k / 3, k % 3)])).collect();
            h.push_str(&format!("    {{{}}},\n", v.join(", ")));
        }
        h.push_str(&format!("}};\n/* {name}: o, {unit} */\nstatic const float imucal_{name}_o[IMUCAL_CHIPS][3] = {{\n"));
        for c in &comps {
            let o = c.map(|c| c.o).unwrap_or_else(Vector3::zeros);
            let v: Vec<String> = o.iter().map(|x| c_float(*x)).collect();
            h.push_str(&format!("    {{{}}},\n", v.join(", ")));
        }
        h.push_str("};\n\n");
    }
    h.push_str("static const uint8_t imucal_blob[IMUCAL_BLOB_LEN] = {\n");
    for chunk in blob.chunks(16) {
        let v: Vec<String> = chunk.iter().map(|x| format!("0x{x:02X}")).collect();
        h.push_str(&format!("    {},\n", v.join(", ")));
    }
    h.push_str(&format!("}};\n\n#endif /* {guard} */\n"));
    Ok(h)
}
