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
//! Both exports state the model at the calibration's reference temperature
//! (`M`, `o`); the flat binary and the C header (layout version 2) also
//! carry the temperature part and G, so firmware can apply the whole model
//! at the chip's temperature T (dT = T - t_ref, `f_b` the chip's compensated
//! specific force in board axes):
//!
//! ```text
//! u     = M meas_c + o + dT * o_tc - Gc f_b       (board axes)
//! true  = u - dT * Ms u
//! ```
//!
//! with `o_tc = -K^-1 b_tc`, `Gc = K^-1 G` (deg/s per m/s^2; zero for the
//! accelerometer) and `Ms = K^-1 diag(s_tc)` (1/degC). This is the exact
//! inverse of the calibration file's model to first order in `dT s_tc`
//! (the second order, (dT s_tc)^2, is below 1e-7 of the value for a real chip
//! over 6 degC).
//!
//! Flat binary layout (version 2), all little-endian, n = chip count:
//!
//! | offset      | size  | content                                             |
//! |-------------|-------|-----------------------------------------------------|
//! | 0           | 8     | magic `IMUCAL02` (ASCII; version 1 had `IMUCAL01`)  |
//! | 8           | 2     | u16 layout version = 2                              |
//! | 10          | 2     | u16 n                                               |
//! | 12          | 32    | board serial, ASCII, NUL padded                     |
//! | 44          | 8     | i64 calibration time, Unix seconds UTC              |
//! | 52 + 240 i  | 1     | u8 chip index                                       |
//! | +1          | 1     | u8 flags: bit 0 calibrated (use it), bit 1 verified, bit 2 thermal model |
//! | +2          | 2     | u16 reserved, 0                                     |
//! | +4          | 4     | f32 accelerometer reference temperature, degC       |
//! | +8          | 36    | f32\[9\] accelerometer M, row-major                 |
//! | +44         | 12    | f32\[3\] accelerometer o, m/s^2                     |
//! | +56         | 12    | f32\[3\] accelerometer o_tc, m/s^2 per degC         |
//! | +68         | 36    | f32\[9\] accelerometer Ms, 1/degC, row-major        |
//! | +104        | 4     | f32 gyro reference temperature, degC                |
//! | +108        | 36    | f32\[9\] gyro M, row-major                          |
//! | +144        | 12    | f32\[3\] gyro o, deg/s                              |
//! | +156        | 12    | f32\[3\] gyro o_tc, deg/s per degC                  |
//! | +168        | 36    | f32\[9\] gyro Ms, 1/degC, row-major                 |
//! | +204        | 36    | f32\[9\] gyro Gc, deg/s per m/s^2, row-major        |
//! | 52 + 240 n  | 4     | u32 CRC-32 of bytes \[0, 52 + 240 n)                |
//!
//! An uncalibrated chip has flags bit 0 clear and every number 0. A linear
//! calibration (a version 1 file) has o_tc = Ms = Gc = 0. The CRC is
//! CRC-32/ISO-HDLC (the zlib / Ethernet one: polynomial 0x04C11DB7 reflected,
//! init 0xFFFFFFFF, final XOR 0xFFFFFFFF; check value of `123456789` is
//! 0xCBF43926). Firmware that reads version 1 checks the magic `IMUCAL01`
//! (or the version field) and so refuses a version 2 blob instead of
//! misreading it; [`flat_binary_v1`] still writes the version 1 layout
//! (the model at the reference temperature only).
//!
//! A thermal calibration (schema version 3) is exported by [`thermal`]: the
//! flat binary and C header in layout version 3 with every polynomial
//! ([`flat_binary_thermal`], [`c_header_thermal`]; [`c_header`] of a thermal
//! file is the layout 3 header), and the polynomials as a table for
//! analysis ([`thermal_json`], [`thermal_csv`]). Of a thermal file, the
//! i2Nav text and the layout 1 and 2 blobs hold the model at its reference
//! temperature (the first-order model of the version 2 fields).

pub mod thermal;
pub use thermal::{
    BLOB_V3_CHIP_LEN, BLOB_V3_MAGIC, BLOB_V3_VERSION, ThermalRow, c_header_thermal,
    flat_binary_thermal, thermal_csv, thermal_json, thermal_rows,
};

use crate::calfile::CalibrationFile;
use crate::{ReportError, Result};
use nalgebra::{Matrix3, Vector3};
use procedures::sensor::ModelKind;
use procedures::solve::Sensor;

/// Magic of the flat binary (layout version 2).
pub const BLOB_MAGIC: &[u8; 8] = b"IMUCAL02";
/// Layout version of the flat binary.
pub const BLOB_VERSION: u16 = 2;
/// Bytes before the chip records.
pub const BLOB_HEADER_LEN: usize = 52;
/// Bytes per chip record.
pub const BLOB_CHIP_LEN: usize = 240;
/// Magic, version and record length of layout version 1.
pub const BLOB_V1_MAGIC: &[u8; 8] = b"IMUCAL01";
pub const BLOB_V1_CHIP_LEN: usize = 100;

/// One chip's compensation: `true_b = m * meas_c + o` at the reference
/// temperature, and the terms of the temperature part and G (see the module
/// docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compensation {
    /// Dimensionless.
    pub m: Matrix3<f64>,
    /// m/s^2 or deg/s.
    pub o: Vector3<f64>,
    /// Reference temperature, degC.
    pub t_ref_c: f64,
    /// `-K^-1 b_tc`: units of o per degC.
    pub o_tc: Vector3<f64>,
    /// `K^-1 diag(s_tc)`, 1/degC.
    pub ms: Matrix3<f64>,
    /// `K^-1 G`, units of o per m/s^2 (zero for the accelerometer).
    pub gc: Matrix3<f64>,
}

impl Compensation {
    const ZERO: Compensation = Compensation {
        m: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        o: Vector3::new(0.0, 0.0, 0.0),
        t_ref_c: 0.0,
        o_tc: Vector3::new(0.0, 0.0, 0.0),
        ms: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        gc: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// The firmware's compensation (module docs) of the chip-axes
    /// measurement `meas_c` at `temp_c`, with `f_b` the specific force.
    pub fn apply(&self, meas_c: &Vector3<f64>, f_b: &Vector3<f64>, temp_c: f64) -> Vector3<f64> {
        let dt = temp_c - self.t_ref_c;
        let u = self.m * meas_c + self.o + self.o_tc * dt - self.gc * f_b;
        u - self.ms * u * dt
    }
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
    let t_ref = chip.temperature.map_or(25.0, |t| t.mean_c);
    let model = match (sensor, &chip.accel, &chip.gyro) {
        (Sensor::Accel, Some(a), _) if chip.calibrated => a.to_calibration(t_ref).model,
        (Sensor::Gyro, _, Some(g)) if chip.calibrated => g.to_calibration(t_ref).model,
        _ => return Ok(None),
    };
    let (k, b) = (model.k, model.b);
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
    let thermal = model.kind == ModelKind::Thermal;
    Ok(Some(Compensation {
        m: k_inv * c_b_c,
        o: -(k_inv * b),
        t_ref_c: model.t_ref_c,
        o_tc: if thermal {
            -(k_inv * model.b_tc)
        } else {
            Vector3::zeros()
        },
        ms: if thermal {
            k_inv * Matrix3::from_diagonal(&model.s_tc)
        } else {
            Matrix3::zeros()
        },
        gc: if thermal {
            k_inv * model.g
        } else {
            Matrix3::zeros()
        },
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

/// The whole i2Nav export: a comment line saying what it holds, then per
/// sensor a `# gyro` / `# accel` line and [`i2nav_text`] (split at the `#`
/// lines for the i2Nav tools' two files).
pub fn i2nav_export(cal: &CalibrationFile) -> Result<String> {
    let t: Vec<f64> = cal
        .chip
        .iter()
        .filter_map(|c| c.gyro.as_ref()?.reference_temperature_c)
        .collect();
    let at = match (
        t.iter().copied().reduce(f64::min),
        t.iter().copied().reduce(f64::max),
    ) {
        (Some(lo), Some(hi)) if hi - lo < 0.05 => format!("{lo:.1} degC"),
        (Some(lo), Some(hi)) => format!("{lo:.1} to {hi:.1} degC (per chip)"),
        _ => "the calibration's temperature".into(),
    };
    let mut s = format!(
        "# the model at the reference temperature {at}, without its temperature coefficients and G (the calibration file and the C header carry them)\n"
    );
    for (sensor, name) in [(Sensor::Gyro, "gyro"), (Sensor::Accel, "accel")] {
        s.push_str(&format!("# {name}\n"));
        s.push_str(&i2nav_text(cal, sensor)?);
    }
    Ok(s)
}

/// CRC-32/ISO-HDLC of `bytes` (see the module docs).
pub fn crc32(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

fn blob_header(
    cal: &CalibrationFile,
    magic: &[u8; 8],
    version: u16,
    rec: usize,
) -> Result<Vec<u8>> {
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
    let mut b = Vec::with_capacity(BLOB_HEADER_LEN + rec * n + 4);
    b.extend_from_slice(magic);
    b.extend_from_slice(&version.to_le_bytes());
    b.extend_from_slice(&(n as u16).to_le_bytes());
    let mut s = [0u8; 32];
    s[..serial.len()].copy_from_slice(serial);
    b.extend_from_slice(&s);
    b.extend_from_slice(&time.to_le_bytes());
    Ok(b)
}

fn put_f32(b: &mut Vec<u8>, vals: impl IntoIterator<Item = f64>) {
    for v in vals {
        b.extend_from_slice(&(v as f32).to_le_bytes());
    }
}

fn rows9(m: &Matrix3<f64>) -> [f64; 9] {
    std::array::from_fn(|k| m[(k / 3, k % 3)])
}

/// The flat binary, layout version 2 (module docs), CRC included.
pub fn flat_binary(cal: &CalibrationFile) -> Result<Vec<u8>> {
    let mut b = blob_header(cal, BLOB_MAGIC, BLOB_VERSION, BLOB_CHIP_LEN)?;
    for chip in &cal.chip {
        let a = compensation(cal, chip.index, Sensor::Accel)?;
        let g = compensation(cal, chip.index, Sensor::Gyro)?;
        let thermal = chip
            .gyro
            .as_ref()
            .is_some_and(|g| g.model == Some(ModelKind::Thermal))
            || chip
                .accel
                .as_ref()
                .is_some_and(|a| a.model == Some(ModelKind::Thermal));
        let flags = u8::from(a.is_some() && g.is_some())
            | (u8::from(chip.verification.pass) << 1)
            | (u8::from(thermal && a.is_some() && g.is_some()) << 2);
        b.push(chip.index as u8);
        b.push(flags);
        b.extend_from_slice(&0u16.to_le_bytes());
        for (c, with_g) in [(a, false), (g, true)] {
            let c = c.unwrap_or(Compensation::ZERO);
            put_f32(&mut b, [c.t_ref_c]);
            put_f32(&mut b, rows9(&c.m));
            put_f32(&mut b, c.o.iter().copied());
            put_f32(&mut b, c.o_tc.iter().copied());
            put_f32(&mut b, rows9(&c.ms));
            if with_g {
                put_f32(&mut b, rows9(&c.gc));
            }
        }
    }
    let crc = crc32(&b);
    b.extend_from_slice(&crc.to_le_bytes());
    Ok(b)
}

/// The flat binary in layout version 1 (magic `IMUCAL01`, 100-byte chip
/// records: index, flags, reserved, accel M and o, gyro M and o): the model
/// at the reference temperature only, for firmware that reads version 1.
pub fn flat_binary_v1(cal: &CalibrationFile) -> Result<Vec<u8>> {
    let mut b = blob_header(cal, BLOB_V1_MAGIC, 1, BLOB_V1_CHIP_LEN)?;
    for chip in &cal.chip {
        let a = compensation(cal, chip.index, Sensor::Accel)?;
        let g = compensation(cal, chip.index, Sensor::Gyro)?;
        let flags = u8::from(a.is_some() && g.is_some()) | (u8::from(chip.verification.pass) << 1);
        b.push(chip.index as u8);
        b.push(flags);
        b.extend_from_slice(&0u16.to_le_bytes());
        for c in [a, g] {
            let c = c.unwrap_or(Compensation::ZERO);
            put_f32(&mut b, rows9(&c.m));
            put_f32(&mut b, c.o.iter().copied());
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
    if cal.is_thermal() {
        return c_header_thermal(cal);
    }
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
         * Per chip i and sensor, at the chip's temperature T (dT = T - t_ref[i]):\n\
         *   u    = M[i] * meas_c + o[i] + dT * o_tc[i] - Gc[i] * f_b   (gyro only: Gc)\n\
         *   true = u - dT * Ms[i] * u\n\
         * where meas_c is the chip's output in its own axes in physical units\n\
         * (counts times the nominal scale: m/s^2, deg/s), f_b the chip's compensated\n\
         * specific force (m/s^2, board axes) and true the calibrated value in board\n\
         * axes at the chip. M, Ms and Gc are row-major. A chip with bit 0 of\n\
         * imucal_chip_flags clear is not calibrated (all 0) and must be left out.\n\
         *\n\
         * imucal_blob is the same data as a flat little-endian binary (layout 2):\n\
         *   0   char[8]  magic \"IMUCAL02\" (layout 1 had \"IMUCAL01\")\n\
         *   8   u16      layout version (2)\n\
         *   10  u16      chip count n\n\
         *   12  char[32] board serial, NUL padded\n\
         *   44  i64      calibration time, Unix seconds UTC\n\
         *   52 + 240*i   chip record i:\n\
         *        +0 u8 index, +1 u8 flags (bit 0 calibrated, bit 1 verified,\n\
         *        bit 2 thermal model), +2 u16 reserved,\n\
         *        +4 f32 accel t_ref (degC), +8 f32[9] accel M, +44 f32[3] accel o,\n\
         *        +56 f32[3] accel o_tc (per degC), +68 f32[9] accel Ms (1/degC),\n\
         *        +104 f32 gyro t_ref, +108 f32[9] gyro M, +144 f32[3] gyro o,\n\
         *        +156 f32[3] gyro o_tc, +168 f32[9] gyro Ms,\n\
         *        +204 f32[9] gyro Gc (deg/s per m/s^2)\n\
         *   52 + 240*n   u32 CRC-32 (poly 0x04C11DB7 reflected, init and final XOR\n\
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
        h.push_str("};\n");
        let comps: Vec<Compensation> = comps
            .iter()
            .map(|c| c.unwrap_or(Compensation::ZERO))
            .collect();
        let t: Vec<String> = comps.iter().map(|c| c_float(c.t_ref_c)).collect();
        h.push_str(&format!(
            "/* {name}: reference temperature, degC */\nstatic const float imucal_{name}_t_ref[IMUCAL_CHIPS] = {{{}}};\n",
            t.join(", ")
        ));
        let mut table = |what: &str, doc: &str, vals: &dyn Fn(&Compensation) -> Vec<f64>| {
            let len = vals(&Compensation::ZERO).len();
            h.push_str(&format!(
                "/* {name}: {doc} */\nstatic const float imucal_{name}_{what}[IMUCAL_CHIPS][{len}] = {{\n"
            ));
            for c in &comps {
                let v: Vec<String> = vals(c).into_iter().map(c_float).collect();
                h.push_str(&format!("    {{{}}},\n", v.join(", ")));
            }
            h.push_str("};\n");
        };
        table("o_tc", &format!("o_tc, {unit} per degC"), &|c| {
            c.o_tc.iter().copied().collect()
        });
        table("ms", "Ms, 1/degC, row-major", &|c| rows9(&c.ms).to_vec());
        if sensor == Sensor::Gyro {
            table("gc", "Gc, deg/s per m/s^2, row-major", &|c| {
                rows9(&c.gc).to_vec()
            });
        }
        h.push('\n');
    }
    h.push_str("static const uint8_t imucal_blob[IMUCAL_BLOB_LEN] = {\n");
    for chunk in blob.chunks(16) {
        let v: Vec<String> = chunk.iter().map(|x| format!("0x{x:02X}")).collect();
        h.push_str(&format!("    {},\n", v.join(", ")));
    }
    h.push_str(&format!("}};\n\n#endif /* {guard} */\n"));
    Ok(h)
}
