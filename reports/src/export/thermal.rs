//! Exports of a thermal calibration (schema version 3): the flat binary and
//! C header in layout version 3, carrying every chip's polynomials, and a
//! table of the polynomials for analysis (JSON, CSV).
//!
//! Firmware applies the calibration file's model exactly: at the chip's
//! temperature T,
//!
//! ```text
//! d      = clamp(T, t_min, t_max) - t_ref
//! p(d)   = c0 + d (c1 + d (c2 + d c3))          every element of K, b, G
//! meas_b = C meas_c                              the chip's axis map
//! a      = K_a^-1 (meas_b,a - b_a)               accelerometer, m/s^2
//! w      = K_g^-1 (meas_b,g - b_g - G a)         gyro, deg/s
//! ```
//!
//! (`a` the chip's compensated specific force, board axes; a temperature
//! outside `t_min..t_max` is clamped to the edge, as the station does).
//!
//! Flat binary layout version 3, all little-endian, n = chip count, every
//! polynomial as 4 coefficients c0..c3 (zero above its order):
//!
//! | offset      | size | content                                              |
//! |-------------|------|------------------------------------------------------|
//! | 0           | 8    | magic `IMUCAL03` (ASCII; layouts 1, 2: `IMUCAL01`, `IMUCAL02`) |
//! | 8           | 2    | u16 layout version = 3                               |
//! | 10          | 2    | u16 n                                                |
//! | 12          | 32   | board serial, ASCII, NUL padded                      |
//! | 44          | 8    | i64 calibration time, Unix seconds UTC               |
//! | 52 + 580 i  | 1    | u8 chip index                                        |
//! | +1          | 1    | u8 flags: bit 0 calibrated (use it), bit 1 verified, bit 2 thermal polynomials, bit 3 gyro G |
//! | +2          | 2    | u16 reserved, 0                                      |
//! | +4          | 4    | f32 reference temperature t_ref, degC                |
//! | +8          | 4    | f32 valid range t_min, degC                          |
//! | +12         | 4    | f32 valid range t_max, degC                          |
//! | +16         | 36   | f32\[9\] axis map C (meas_b = C meas_c), row-major   |
//! | +52         | 144  | f32\[9\]\[4\] accelerometer K, element row-major, c0..c3 |
//! | +196        | 48   | f32\[3\]\[4\] accelerometer b, m/s^2, c0..c3         |
//! | +244        | 144  | f32\[9\]\[4\] gyro K                                 |
//! | +388        | 48   | f32\[3\]\[4\] gyro b, deg/s                          |
//! | +436        | 144  | f32\[9\]\[4\] gyro G, deg/s per m/s^2 (0 without bit 3) |
//! | 52 + 580 n  | 4    | u32 CRC-32 of bytes \[0, 52 + 580 n)                 |
//!
//! An uncalibrated chip has flags bit 0 clear and every number 0. The CRC
//! is the one of layout 2. A reader of layout 1 or 2 tells a layout 3 blob
//! by its magic (and version field) and refuses it.

use super::{blob_header, c_float, crc32, put_f32};
use crate::calfile::CalibrationFile;
use crate::{ReportError, Result};
use nalgebra::Matrix3;
use procedures::sensor::Sensor;
use procedures::thermal::{ChipThermal, Param, ParamThermal};
use serde::Serialize;

/// Magic of the flat binary, layout version 3.
pub const BLOB_V3_MAGIC: &[u8; 8] = b"IMUCAL03";
/// Layout version 3.
pub const BLOB_V3_VERSION: u16 = 3;
/// Bytes per chip record of layout 3.
pub const BLOB_V3_CHIP_LEN: usize = 580;

fn not_thermal() -> ReportError {
    ReportError::Input {
        what: "export",
        field: "schema_version".into(),
        reason:
            "the calibration holds no thermal model (schema version 3); use the layout 2 exports"
                .into(),
    }
}

/// One chip of the file: its index, its thermal model with its axis map
/// (none if it failed calibration), and whether it passed.
type ChipRow = (usize, Option<(ChipThermal, Matrix3<f64>)>, bool);

/// Every calibrated chip's thermal model with its axis map, file order.
fn chips(cal: &CalibrationFile) -> Result<Vec<ChipRow>> {
    if !cal.is_thermal() {
        return Err(not_thermal());
    }
    cal.chip
        .iter()
        .zip(cal.chip_thermals())
        .map(|(c, t)| {
            let axes = c.axis_map().map_err(|r| ReportError::Input {
                what: "export",
                field: format!("chip[{}].axes", c.index),
                reason: r,
            })?;
            Ok((
                c.index,
                t.filter(|_| c.calibrated)
                    .map(|t| (t, axes.chip_to_board())),
                c.verification.pass,
            ))
        })
        .collect()
}

/// The 4 coefficients of `p` (zero above its order; zeros when absent).
fn coeffs4(p: Option<&ParamThermal>) -> [f64; 4] {
    let mut c = [0.0; 4];
    if let Some(p) = p {
        for (k, v) in p.fit.coeffs.iter().enumerate().take(4) {
            c[k] = *v;
        }
    }
    c
}

/// The polynomials of a group in the layout's order.
fn group(t: &ChipThermal, sensor: Sensor, which: fn(&Param) -> bool) -> Vec<[f64; 4]> {
    Param::all()
        .filter(which)
        .map(|p| coeffs4(t.sensor(sensor).get(p)))
        .collect()
}

fn is_k(p: &Param) -> bool {
    matches!(p, Param::K { .. })
}
fn is_b(p: &Param) -> bool {
    matches!(p, Param::B { .. })
}
fn is_g(p: &Param) -> bool {
    matches!(p, Param::G { .. })
}

/// The flat binary, layout version 3 (module docs), CRC included.
pub fn flat_binary_thermal(cal: &CalibrationFile) -> Result<Vec<u8>> {
    let chips = chips(cal)?;
    let mut b = blob_header(cal, BLOB_V3_MAGIC, BLOB_V3_VERSION, BLOB_V3_CHIP_LEN)?;
    for (index, chip, pass) in &chips {
        let start = b.len();
        b.push(*index as u8);
        let flags = match chip {
            Some((t, _)) => 0b101 | (u8::from(*pass) << 1) | (u8::from(t.gyro.has_g()) << 3),
            None => u8::from(*pass) << 1,
        };
        b.push(flags);
        b.extend_from_slice(&0u16.to_le_bytes());
        match chip {
            Some((t, axes)) => {
                put_f32(&mut b, [t.ref_c, t.valid_c.0, t.valid_c.1]);
                put_f32(&mut b, super::rows9(axes));
                for (sensor, w) in [
                    (Sensor::Accel, is_k as fn(&Param) -> bool),
                    (Sensor::Accel, is_b),
                    (Sensor::Gyro, is_k),
                    (Sensor::Gyro, is_b),
                    (Sensor::Gyro, is_g),
                ] {
                    put_f32(&mut b, group(t, sensor, w).into_iter().flatten());
                }
            }
            None => b.resize(start + BLOB_V3_CHIP_LEN, 0),
        }
        debug_assert_eq!(b.len() - start, BLOB_V3_CHIP_LEN);
    }
    let crc = crc32(&b);
    b.extend_from_slice(&crc.to_le_bytes());
    Ok(b)
}

/// A C header with the polynomials as float arrays, the flags, the flat
/// binary (layout 3) and a compensation function applying them (module
/// docs).
pub fn c_header_thermal(cal: &CalibrationFile) -> Result<String> {
    let chips = chips(cal)?;
    let blob = flat_binary_thermal(cal)?;
    let crc = u32::from_le_bytes(blob[blob.len() - 4..].try_into().expect("4 bytes"));
    let n = chips.len();
    let guard = "IMUCAL_CALIBRATION_H";
    let mut h = format!(
        "/* IMU array thermal calibration of board {} ({}), {} UTC.\n\
         * Generated by the calibration station from its calibration file\n\
         * (checksum {}). Do not edit.\n\
         *\n\
         * Per chip i, at the chip's temperature T:\n\
         *   d      = clamp(T, imucal_t_min[i], imucal_t_max[i]) - imucal_t_ref[i]\n\
         *   p(d)   = c0 + d*(c1 + d*(c2 + d*c3))   for every element of K, b, G\n\
         *   meas_b = imucal_axes[i] * meas_c         (the chip's axis map)\n\
         *   a      = K_a^-1 * (meas_b - b_a)          accelerometer, m/s^2\n\
         *   w      = K_g^-1 * (meas_b - b_g - G * a)  gyro, deg/s\n\
         * meas_c is the chip's output in its own axes in physical units (counts\n\
         * times the nominal scale), a and w the calibrated values in board axes\n\
         * at the chip. imucal_compensate() below does exactly this. A chip with\n\
         * bit 0 of imucal_chip_flags clear is not calibrated and must be left out.\n\
         *\n\
         * imucal_blob is the same data as a flat little-endian binary (layout 3):\n\
         *   0   char[8]  magic \"IMUCAL03\" (layouts 1, 2: \"IMUCAL01\", \"IMUCAL02\")\n\
         *   8   u16      layout version (3)\n\
         *   10  u16      chip count n\n\
         *   12  char[32] board serial, NUL padded\n\
         *   44  i64      calibration time, Unix seconds UTC\n\
         *   52 + 580*i   chip record i:\n\
         *        +0 u8 index, +1 u8 flags (bit 0 calibrated, bit 1 verified,\n\
         *        bit 2 thermal polynomials, bit 3 gyro G), +2 u16 reserved,\n\
         *        +4 f32 t_ref, +8 f32 t_min, +12 f32 t_max (degC),\n\
         *        +16 f32[9] axis map, +52 f32[9][4] accel K, +196 f32[3][4] accel b,\n\
         *        +244 f32[9][4] gyro K, +388 f32[3][4] gyro b, +436 f32[9][4] gyro G\n\
         *        (coefficients c0..c3 of each element, row-major elements)\n\
         *   52 + 580*n   u32 CRC-32 (poly 0x04C11DB7 reflected, init and final XOR\n\
         *                0xFFFFFFFF, as zlib) of all bytes before it\n\
         */\n",
        cal.board.serial,
        cal.board.model,
        cal.station.time_utc,
        cal.checksum.as_deref().unwrap_or("none"),
    );
    h.push_str(&format!(
        "#ifndef {guard}\n#define {guard}\n\n#include <stdint.h>\n\n"
    ));
    h.push_str(&format!("#define IMUCAL_LAYOUT {BLOB_V3_VERSION}\n"));
    h.push_str(&format!("#define IMUCAL_CHIPS {n}\n"));
    h.push_str(&format!("#define IMUCAL_BLOB_LEN {}\n", blob.len()));
    h.push_str(&format!("#define IMUCAL_BLOB_CRC32 0x{crc:08X}u\n\n"));
    let flags: Vec<String> = (0..n)
        .map(|i| {
            format!(
                "0x{:02X}",
                blob[super::BLOB_HEADER_LEN + BLOB_V3_CHIP_LEN * i + 1]
            )
        })
        .collect();
    h.push_str(&format!(
        "static const uint8_t imucal_chip_flags[IMUCAL_CHIPS] = {{{}}};\n\n",
        flags.join(", ")
    ));
    let scalar = |h: &mut String, name: &str, doc: &str, f: &dyn Fn(&ChipThermal) -> f64| {
        let v: Vec<String> = chips
            .iter()
            .map(|(_, c, _)| c_float(c.as_ref().map_or(0.0, |(t, _)| f(t))))
            .collect();
        h.push_str(&format!(
            "/* {doc} */\nstatic const float imucal_{name}[IMUCAL_CHIPS] = {{{}}};\n",
            v.join(", ")
        ));
    };
    scalar(&mut h, "t_ref", "reference temperature, degC", &|t| t.ref_c);
    scalar(&mut h, "t_min", "valid range, lower edge, degC", &|t| {
        t.valid_c.0
    });
    scalar(&mut h, "t_max", "valid range, upper edge, degC", &|t| {
        t.valid_c.1
    });
    h.push_str("/* axis map C: meas_b = C * meas_c, row-major */\nstatic const float imucal_axes[IMUCAL_CHIPS][9] = {\n");
    for (_, c, _) in &chips {
        let m = c.as_ref().map_or_else(Matrix3::zeros, |(_, a)| *a);
        let v: Vec<String> = super::rows9(&m).into_iter().map(c_float).collect();
        h.push_str(&format!("    {{{}}},\n", v.join(", ")));
    }
    h.push_str("};\n");
    for (sensor, name, rows, doc, w) in [
        (
            Sensor::Accel,
            "accel_k",
            9,
            "accelerometer K, dimensionless",
            is_k as fn(&Param) -> bool,
        ),
        (Sensor::Accel, "accel_b", 3, "accelerometer b, m/s^2", is_b),
        (Sensor::Gyro, "gyro_k", 9, "gyro K, dimensionless", is_k),
        (Sensor::Gyro, "gyro_b", 3, "gyro b, deg/s", is_b),
        (Sensor::Gyro, "gyro_g", 9, "gyro G, deg/s per m/s^2", is_g),
    ] {
        h.push_str(&format!(
            "/* {doc}: per element (row-major) c0..c3 */\nstatic const float imucal_{name}[IMUCAL_CHIPS][{rows}][4] = {{\n"
        ));
        for (_, c, _) in &chips {
            let g = match c {
                Some((t, _)) => group(t, sensor, w),
                None => vec![[0.0; 4]; rows],
            };
            let els: Vec<String> = g
                .iter()
                .map(|e| {
                    let v: Vec<String> = e.iter().map(|x| c_float(*x)).collect();
                    format!("{{{}}}", v.join(", "))
                })
                .collect();
            h.push_str(&format!("    {{{}}},\n", els.join(", ")));
        }
        h.push_str("};\n");
    }
    h.push_str(C_FUNCTIONS);
    h.push_str("\nstatic const uint8_t imucal_blob[IMUCAL_BLOB_LEN] = {\n");
    for chunk in blob.chunks(16) {
        let v: Vec<String> = chunk.iter().map(|x| format!("0x{x:02X}")).collect();
        h.push_str(&format!("    {},\n", v.join(", ")));
    }
    h.push_str(&format!("}};\n\n#endif /* {guard} */\n"));
    Ok(h)
}

/// The compensation in C (module docs), for the header.
const C_FUNCTIONS: &str = r#"
static inline float imucal_poly(const float c[4], float d)
{
    return c[0] + d * (c[1] + d * (c[2] + d * c[3]));
}

/* x = M^-1 r for a 3x3 M (row-major); returns 0 if M is singular. */
static inline int imucal_solve3(const float m[9], const float r[3], float x[3])
{
    float c0 = m[4] * m[8] - m[5] * m[7];
    float c1 = m[5] * m[6] - m[3] * m[8];
    float c2 = m[3] * m[7] - m[4] * m[6];
    float det = m[0] * c0 + m[1] * c1 + m[2] * c2;
    if (det == 0.0f) {
        return 0;
    }
    float inv[9] = {
        c0, m[2] * m[7] - m[1] * m[8], m[1] * m[5] - m[2] * m[4],
        c1, m[0] * m[8] - m[2] * m[6], m[2] * m[3] - m[0] * m[5],
        c2, m[1] * m[6] - m[0] * m[7], m[0] * m[4] - m[1] * m[3],
    };
    for (int i = 0; i < 3; i++) {
        x[i] = (inv[3 * i] * r[0] + inv[3 * i + 1] * r[1] + inv[3 * i + 2] * r[2]) / det;
    }
    return 1;
}

/* Chip i's accelerometer (m/s^2) and gyro (deg/s) outputs in its own axes,
 * at temperature temp_c, to calibrated values in board axes. Returns 0 for a
 * chip that is not calibrated (or a singular K), 1 otherwise; *clamped is set
 * to 1 when temp_c was outside the valid range (the edge was used). */
static inline int imucal_compensate(int i, float temp_c, const float accel_c[3],
                                    const float gyro_c[3], float accel_b[3],
                                    float gyro_b[3], int *clamped)
{
    if (i < 0 || i >= IMUCAL_CHIPS || !(imucal_chip_flags[i] & 1u)) {
        return 0;
    }
    float t = temp_c;
    *clamped = 0;
    if (t < imucal_t_min[i]) {
        t = imucal_t_min[i];
        *clamped = 1;
    } else if (t > imucal_t_max[i]) {
        t = imucal_t_max[i];
        *clamped = 1;
    }
    float d = t - imucal_t_ref[i];
    const float *c = imucal_axes[i];
    float ka[9], kg[9], g[9], ra[3], rg[3];
    for (int e = 0; e < 9; e++) {
        ka[e] = imucal_poly(imucal_accel_k[i][e], d);
        kg[e] = imucal_poly(imucal_gyro_k[i][e], d);
        g[e] = imucal_poly(imucal_gyro_g[i][e], d);
    }
    for (int r = 0; r < 3; r++) {
        ra[r] = c[3 * r] * accel_c[0] + c[3 * r + 1] * accel_c[1] + c[3 * r + 2] * accel_c[2]
                - imucal_poly(imucal_accel_b[i][r], d);
    }
    if (!imucal_solve3(ka, ra, accel_b)) {
        return 0;
    }
    for (int r = 0; r < 3; r++) {
        rg[r] = c[3 * r] * gyro_c[0] + c[3 * r + 1] * gyro_c[1] + c[3 * r + 2] * gyro_c[2]
                - imucal_poly(imucal_gyro_b[i][r], d)
                - (g[3 * r] * accel_b[0] + g[3 * r + 1] * accel_b[1] + g[3 * r + 2] * accel_b[2]);
    }
    return imucal_solve3(kg, rg, gyro_b);
}
"#;

/// One row of the analysis table: a chip's sensor's parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ThermalRow {
    pub chip: usize,
    pub sensor: Sensor,
    pub param: String,
    pub unit: String,
    pub order: usize,
    /// c0..c_order, unit per degC^k.
    pub coeffs: Vec<f64>,
    /// Their 1-sigma.
    pub sigmas: Vec<f64>,
    pub ref_c: f64,
    pub valid_min_c: f64,
    pub valid_max_c: f64,
    /// Weighted RMS residual at the points, in sigmas.
    pub residual_chi_rms: f64,
    /// Worst residual at the points, the parameter's unit.
    pub worst_residual: f64,
    pub points: usize,
}

/// The analysis table: one row per calibrated chip, sensor and parameter,
/// in file order (accelerometer K, b; gyro K, b, G).
pub fn thermal_rows(cal: &CalibrationFile) -> Result<Vec<ThermalRow>> {
    let mut rows = Vec::new();
    for (index, chip, _) in chips(cal)? {
        let Some((t, _)) = chip else { continue };
        for s in [&t.accel, &t.gyro] {
            for p in &s.params {
                rows.push(ThermalRow {
                    chip: index,
                    sensor: s.sensor,
                    param: p.param.name(),
                    unit: p.param.unit(s.sensor),
                    order: p.fit.order(),
                    coeffs: p.fit.coeffs.clone(),
                    sigmas: p.fit.sigmas.clone(),
                    ref_c: p.fit.ref_c,
                    valid_min_c: p.fit.valid_c.0,
                    valid_max_c: p.fit.valid_c.1,
                    residual_chi_rms: p.fit.residual_chi_rms,
                    worst_residual: p.fit.worst_residual,
                    points: p.points.len(),
                });
            }
        }
    }
    Ok(rows)
}

#[derive(Serialize)]
struct ThermalTable<'a> {
    board: &'a str,
    time_utc: &'a str,
    checksum: &'a str,
    /// p(T) = sum c_k (T - ref_c)^k, valid over valid_min_c..valid_max_c.
    model: &'static str,
    rows: Vec<ThermalRow>,
}

/// The analysis table as JSON: the board, time and checksum of the file,
/// and the rows.
pub fn thermal_json(cal: &CalibrationFile) -> Result<String> {
    let t = ThermalTable {
        board: &cal.board.serial,
        time_utc: &cal.station.time_utc,
        checksum: cal.checksum.as_deref().unwrap_or(""),
        model: "p(T) = sum over k of coeffs[k] * (T - ref_c)^k, clamped to valid_min_c..valid_max_c",
        rows: thermal_rows(cal)?,
    };
    let mut s = serde_json::to_string_pretty(&t).map_err(|e| ReportError::Input {
        what: "export",
        field: "(json)".into(),
        reason: e.to_string(),
    })?;
    s.push('\n');
    Ok(s)
}

/// The analysis table as CSV: a header line, then one line per row with
/// `c0..c3` and `s0..s3` (empty above the order).
pub fn thermal_csv(cal: &CalibrationFile) -> Result<String> {
    let err = |e: String| ReportError::Input {
        what: "export",
        field: "(csv)".into(),
        reason: e,
    };
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "chip",
        "sensor",
        "param",
        "unit",
        "order",
        "c0",
        "c1",
        "c2",
        "c3",
        "s0",
        "s1",
        "s2",
        "s3",
        "ref_c",
        "valid_min_c",
        "valid_max_c",
        "residual_chi_rms",
        "worst_residual",
        "points",
    ])
    .map_err(|e| err(e.to_string()))?;
    let opt = |v: &[f64], k: usize| v.get(k).map(|x| format!("{x:e}")).unwrap_or_default();
    for r in thermal_rows(cal)? {
        let sensor = match r.sensor {
            Sensor::Accel => "accel",
            Sensor::Gyro => "gyro",
        };
        let mut rec = vec![
            r.chip.to_string(),
            sensor.to_string(),
            r.param.clone(),
            r.unit.clone(),
            r.order.to_string(),
        ];
        rec.extend((0..4).map(|k| opt(&r.coeffs, k)));
        rec.extend((0..4).map(|k| opt(&r.sigmas, k)));
        rec.extend([
            r.ref_c.to_string(),
            r.valid_min_c.to_string(),
            r.valid_max_c.to_string(),
            format!("{:e}", r.residual_chi_rms),
            format!("{:e}", r.worst_residual),
            r.points.to_string(),
        ]);
        w.write_record(&rec).map_err(|e| err(e.to_string()))?;
    }
    let bytes = w.into_inner().map_err(|e| err(e.to_string()))?;
    String::from_utf8(bytes).map_err(|e| err(e.to_string()))
}
