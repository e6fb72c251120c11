//! The calibration file: one TOML file per board and calibration run.
//!
//! Layout on disk:
//!
//! ```text
//! <output>/calibrations/<board serial>/<UTC timestamp>.toml   e.g. 20261213T093553Z.toml
//! <output>/calibrations/<board serial>/latest.toml            a copy of the newest one
//! ```
//!
//! A timestamped file is never overwritten: a second calibration within the
//! same second gets `-2`, `-3`, ... appended. Every file is written to a
//! temporary file in the same directory, fsynced, and then linked to its
//! final name (which fails rather than replacing an existing file);
//! `latest.toml` is replaced by an atomic rename, so a reader sees either the
//! old or the new calibration, never half of one.
//!
//! Content ([`CalibrationFile`]): `schema_version` ([`SCHEMA_VERSION`]), the
//! `checksum`, `[board]`, `[station]`, `[site]`, `[capture]`, `[verdict]`,
//! `[plan]`, and one `[[chip]]` per chip with `[chip.accel]` / `[chip.gyro]`
//! giving the measurement model `meas = K * true + b` (board axes after the
//! chip's nominal count scale and `GEOM?` axis map): `k` (3x3, row-major,
//! dimensionless) and `bias_mps2` / `bias_dps`, each with its 1-sigma, the
//! residual RMS before and after calibration, the decomposition (scale ppm,
//! non-orthogonality and misalignment mrad), and `[chip.verification]`.
//!
//! The checksum is `sha256:` + the hex SHA-256 of the canonical content: the
//! file as this module serialises it, without the `checksum` line and
//! without the leading comment. Loading re-serialises what it parsed and
//! compares, so any change to a value is detected, while re-indenting or
//! comments are not significant.
//!
//! [`load`] rejects, naming the file and the field: an unknown
//! `schema_version`, a missing or unknown field, NaN or infinity, a singular
//! K, a checksum mismatch, and a board serial that is not its directory's.
//!
//! A thermal calibration (the chips' parameters as polynomials in
//! temperature) is schema version 3: see [`thermal`] and
//! [`CalibrationFile::assemble_thermal`].

use crate::verify::{BoardVerification, Verdict, Worst};
use crate::{ReportError, Result, io_err};
use nalgebra::{Matrix3, Vector3};
use procedures::board::{AxisMap, BoardGeometry};
use procedures::device::BoardIdentity;
use procedures::earth::Site;
use procedures::plan::Plan;
use procedures::sensor::{ModelKind, SensorModel};
use procedures::solve::{
    ChipCalibration, Decomposition, Estimate, NotEstimated, SensorCalibration, TempRange,
};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fmt::Display;
use std::fs;
use std::path::{Path, PathBuf};

pub mod thermal;
pub use thermal::{
    ChipThermalEntry, ParamEntry, THERMAL_SCHEMA_VERSION, ThermalChip, ThermalSection,
};

/// The newest schema this version reads and writes (a thermal calibration).
pub const NEWEST_SCHEMA_VERSION: u32 = THERMAL_SCHEMA_VERSION;

/// The schema this version writes for a calibration at one temperature: 2, the sensor model with its
/// temperature part and G. It also reads version 1 (the linear model).
pub const SCHEMA_VERSION: u32 = 2;
/// The oldest schema this version reads.
pub const OLDEST_SCHEMA_VERSION: u32 = 1;
/// Longest board serial accepted as a directory name, bytes.
pub const MAX_SERIAL_LEN: usize = 64;
/// Name of the pointer copy in each board directory.
pub const LATEST: &str = "latest.toml";
/// Determinant below which a K is treated as singular (a real K is ~1).
pub const MIN_K_DET: f64 = 1e-6;

/// The board as it identified itself (`ID?`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardSection {
    pub model: String,
    pub serial: String,
    pub firmware: String,
    /// Chip part number.
    pub part: String,
    /// Chips on the board.
    pub chips: usize,
}

impl From<&BoardIdentity> for BoardSection {
    fn from(id: &BoardIdentity) -> Self {
        BoardSection {
            model: id.model.clone(),
            serial: id.serial.clone(),
            firmware: id.firmware.clone(),
            part: id.part.clone(),
            chips: id.chips,
        }
    }
}

/// Who made the calibration, and when.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationSection {
    pub id: String,
    pub software_version: String,
    pub operator: String,
    /// End of the solve, UTC, RFC 3339 with `Z` (`2026-12-13T09:35:53Z`).
    pub time_utc: String,
}

/// Where the station stands and the gravity the solve used.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteSection {
    /// Geodetic latitude, deg north.
    pub latitude_deg: f64,
    /// Ellipsoidal height, m.
    pub height_m: f64,
    /// Local gravity used, m/s^2.
    pub gravity_mps2: f64,
    /// True if `gravity_mps2` was configured (surveyed), false if it is the
    /// WGS-84 normal gravity at the latitude and height.
    pub gravity_configured: bool,
}

impl From<&Site> for SiteSection {
    fn from(s: &Site) -> Self {
        SiteSection {
            latitude_deg: s.latitude_deg,
            height_m: s.height_m,
            gravity_mps2: s.gravity_mps2(),
            gravity_configured: s.gravity_mps2.is_some(),
        }
    }
}

/// The raw capture the calibration was solved from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureSection {
    /// File name of the capture in the run directory.
    pub file: String,
    /// Lower-case hex SHA-256 of the capture's bytes.
    pub sha256: String,
}

macro_rules! sensor_entry {
    ($name:ident, $unit:literal, $bias:ident, $bias_sigma:ident, $res:ident, $raw:ident, $btc:ident, $btc_sigma:ident) => {
        #[doc = concat!("One sensor of a chip: its [`SensorModel`], b in ", $unit, ", board axes.")]
        ///
        /// The fields from `model` on are schema version 2 (required there,
        /// absent in version 1, which loads as the linear model).
        #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct $name {
            /// K, row-major (`k[row][col]`), dimensionless, at the reference temperature.
            pub k: [[f64; 3]; 3],
            /// 1-sigma of each element of K.
            pub k_sigma: [[f64; 3]; 3],
            #[doc = concat!("b at the reference temperature, ", $unit, ".")]
            pub $bias: [f64; 3],
            #[doc = concat!("1-sigma of b, ", $unit, ".")]
            pub $bias_sigma: [f64; 3],
            #[doc = concat!("Post-fit residual RMS per axis, ", $unit, ".")]
            pub $res: [f64; 3],
            #[doc = concat!("Residual RMS before calibration (K = I, b = 0), ", $unit, ".")]
            pub $raw: [f64; 3],
            /// Condition number of the design matrix.
            pub condition: f64,
            /// Equations used.
            pub observations: usize,
            /// |row i of K| - 1, ppm.
            pub scale_ppm: [f64; 3],
            /// 90 deg minus the angles between the sensitive axes (y,z), (z,x), (x,y), mrad.
            pub nonorthogonality_mrad: [f64; 3],
            /// Rotation vector of the mounting misalignment, mrad.
            pub misalignment_mrad: [f64; 3],
            /// The model tag: `linear` or `thermal`.
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub model: Option<ModelKind>,
            /// The temperature b and K are stated at, degC.
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub reference_temperature_c: Option<f64>,
            #[doc = concat!("Bias temperature coefficient per axis, ", $unit, " per degC.")]
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub $btc: Option<[f64; 3]>,
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub $btc_sigma: Option<[f64; 3]>,
            /// How the bias temperature coefficients were found.
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub bias_tc: Option<Estimate>,
            /// Scale-factor temperature coefficient per axis, 1/degC.
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub scale_tc_per_c: Option<[f64; 3]>,
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub scale_tc_sigma_per_c: Option<[f64; 3]>,
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub scale_tc: Option<Estimate>,
            /// The gyro's g-sensitivity G, row-major, deg/s per m/s^2
            /// (absent for the accelerometer).
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub g_dps_per_mps2: Option<[[f64; 3]; 3]>,
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub g_sigma_dps_per_mps2: Option<[[f64; 3]; 3]>,
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub g: Option<Estimate>,
        }

        impl $name {
            const HAS_G: bool = $unit.as_bytes()[0] == b'd';

            pub fn from_calibration(c: &SensorCalibration) -> Self {
                let g = Self::HAS_G;
                $name {
                    k: rows(&c.k),
                    k_sigma: rows(&c.k_sigma),
                    $bias: arr(&c.b),
                    $bias_sigma: arr(&c.b_sigma),
                    $res: arr(&c.residual_rms),
                    $raw: arr(&c.raw_residual_rms),
                    condition: c.condition,
                    observations: c.observations,
                    scale_ppm: arr(&c.decomposition.scale_ppm),
                    nonorthogonality_mrad: arr(&c.decomposition.nonorthogonality_mrad),
                    misalignment_mrad: arr(&c.decomposition.misalignment_mrad),
                    model: Some(c.model.kind),
                    reference_temperature_c: Some(c.model.t_ref_c),
                    $btc: Some(arr(&c.model.b_tc)),
                    $btc_sigma: Some(arr(&c.sigma.b_tc)),
                    bias_tc: Some(c.bias_tc),
                    scale_tc_per_c: Some(arr(&c.model.s_tc)),
                    scale_tc_sigma_per_c: Some(arr(&c.sigma.s_tc)),
                    scale_tc: Some(c.scale_tc),
                    g_dps_per_mps2: g.then(|| rows(&c.model.g)),
                    g_sigma_dps_per_mps2: g.then(|| rows(&c.sigma.g)),
                    g: g.then_some(c.g),
                }
            }

            /// Back into the solver's type (exactly: TOML keeps every f64).
            /// A version 1 entry is the linear model at `t_ref_c`.
            pub fn to_calibration(&self, t_ref_c: f64) -> SensorCalibration {
                let v3 = |a: Option<[f64; 3]>| a.map(Vector3::from).unwrap_or_else(Vector3::zeros);
                let m3 =
                    |a: Option<[[f64; 3]; 3]>| a.map(|m| matrix(&m)).unwrap_or_else(Matrix3::zeros);
                let model = SensorModel {
                    kind: self.model.unwrap_or(ModelKind::Linear),
                    k: matrix(&self.k),
                    b: Vector3::from(self.$bias),
                    t_ref_c: self.reference_temperature_c.unwrap_or(t_ref_c),
                    b_tc: v3(self.$btc),
                    s_tc: v3(self.scale_tc_per_c),
                    g: m3(self.g_dps_per_mps2),
                };
                let sigma = SensorModel {
                    k: matrix(&self.k_sigma),
                    b: Vector3::from(self.$bias_sigma),
                    b_tc: v3(self.$btc_sigma),
                    s_tc: v3(self.scale_tc_sigma_per_c),
                    g: m3(self.g_sigma_dps_per_mps2),
                    ..model
                };
                SensorCalibration {
                    k: model.k,
                    b: model.b,
                    k_sigma: sigma.k,
                    b_sigma: sigma.b,
                    model,
                    sigma,
                    bias_tc: self.bias_tc.unwrap_or(Estimate::LINEAR),
                    scale_tc: self.scale_tc.unwrap_or(Estimate::LINEAR),
                    g: if Self::HAS_G {
                        self.g.unwrap_or(Estimate::LINEAR)
                    } else {
                        Estimate::NotEstimated(NotEstimated::NotInModel)
                    },
                    residual_rms: Vector3::from(self.$res),
                    raw_residual_rms: Vector3::from(self.$raw),
                    condition: self.condition,
                    observations: self.observations,
                    decomposition: Decomposition {
                        scale_ppm: Vector3::from(self.scale_ppm),
                        nonorthogonality_mrad: Vector3::from(self.nonorthogonality_mrad),
                        misalignment_mrad: Vector3::from(self.misalignment_mrad),
                    },
                }
            }

            /// The schema version 2 fields: which are missing, which must
            /// not be there (dotted names under the entry).
            fn v2_fields(&self) -> (Vec<&'static str>, Vec<&'static str>) {
                let mut missing = Vec::new();
                let mut extra = Vec::new();
                let mut need = |present: bool, name: &'static str| {
                    if !present {
                        missing.push(name);
                    }
                };
                need(self.model.is_some(), "model");
                need(
                    self.reference_temperature_c.is_some(),
                    "reference_temperature_c",
                );
                need(self.$btc.is_some(), stringify!($btc));
                need(self.$btc_sigma.is_some(), stringify!($btc_sigma));
                need(self.bias_tc.is_some(), "bias_tc");
                need(self.scale_tc_per_c.is_some(), "scale_tc_per_c");
                need(self.scale_tc_sigma_per_c.is_some(), "scale_tc_sigma_per_c");
                need(self.scale_tc.is_some(), "scale_tc");
                let g = [
                    (self.g_dps_per_mps2.is_some(), "g_dps_per_mps2"),
                    (self.g_sigma_dps_per_mps2.is_some(), "g_sigma_dps_per_mps2"),
                    (self.g.is_some(), "g"),
                ];
                for (present, name) in g {
                    if Self::HAS_G {
                        need(present, name);
                    } else if present {
                        extra.push(name);
                    }
                }
                (missing, extra)
            }

            /// Whether any schema version 2 field is present.
            fn has_v2_fields(&self) -> bool {
                let (missing, extra) = self.v2_fields();
                missing.len() < if Self::HAS_G { 11 } else { 8 } || !extra.is_empty()
            }

            /// K as a matrix.
            pub fn k_matrix(&self) -> Matrix3<f64> {
                matrix(&self.k)
            }

            /// b as a vector, units of the sensor.
            pub fn bias(&self) -> Vector3<f64> {
                Vector3::from(self.$bias)
            }

            /// Post-fit residual RMS, units of the sensor.
            pub fn residual_rms(&self) -> Vector3<f64> {
                Vector3::from(self.$res)
            }

            /// Residual RMS before calibration, units of the sensor.
            pub fn raw_residual_rms(&self) -> Vector3<f64> {
                Vector3::from(self.$raw)
            }
        }
    };
}

sensor_entry!(
    AccelEntry,
    "m/s^2",
    bias_mps2,
    bias_sigma_mps2,
    residual_rms_mps2,
    raw_residual_rms_mps2,
    bias_tc_mps2_per_c,
    bias_tc_sigma_mps2_per_c
);
sensor_entry!(
    GyroEntry,
    "deg/s",
    bias_dps,
    bias_sigma_dps,
    residual_rms_dps,
    raw_residual_rms_dps,
    bias_tc_dps_per_c,
    bias_tc_sigma_dps_per_c
);

fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]])
}

fn matrix(k: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| k[r][c])
}

fn arr(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// A chip's verification result as kept in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChipVerificationEntry {
    pub pass: bool,
    pub failures: Vec<String>,
    /// Worst value of each metric over the verification drive.
    pub worst: Worst,
}

/// One chip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChipEntry {
    /// 0-based index as the board numbers its chips (0..15).
    pub index: usize,
    /// Proof-mass centre in the board frame, m.
    pub position_m: [f64; 3],
    /// The `GEOM?` axis map (chip axes in board axes), e.g. `+Y-X+Z`.
    pub axes: String,
    /// False if the chip could not be calibrated (`failure` says why; no
    /// `accel` / `gyro` then): firmware must leave such a chip out.
    pub calibrated: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel: Option<AccelEntry>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gyro: Option<GyroEntry>,
    /// The chip's temperature over the calibration data (absent when the
    /// data had none, e.g. an imported recording).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temperature: Option<TempRange>,
    pub verification: ChipVerificationEntry,
    /// The chip's thermal model (schema version 3 only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thermal: Option<ChipThermalEntry>,
}

impl ChipEntry {
    /// The axis map, parsed.
    pub fn axis_map(&self) -> Result<AxisMap, String> {
        self.axes.parse()
    }
}

/// The whole calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    pub schema_version: u32,
    /// `sha256:<hex>` of the canonical content without this line; `None`
    /// only while the file is being assembled ([`CalibrationFile::seal`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checksum: Option<String>,
    pub board: BoardSection,
    pub station: StationSection,
    pub site: SiteSection,
    pub capture: CaptureSection,
    /// The board verdict of the verification drive.
    pub verdict: Verdict,
    /// The plan the run followed.
    pub plan: Plan,
    /// How the thermal model was made (schema version 3 only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thermal: Option<ThermalSection>,
    pub chip: Vec<ChipEntry>,
}

/// What the station knows about the run, besides the chips.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationMeta {
    pub board: BoardSection,
    pub station: StationSection,
    pub site: Site,
    pub plan: Plan,
    pub capture: CaptureSection,
}

/// Hex SHA-256 of `bytes` (for [`CaptureSection::sha256`]).
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

const HEADER: &str = "# IMU array calibration. Measurement model per chip and sensor, board axes:\n\
# meas = K * true + b + dT * (b_tc + s_tc o true) + G * f, dT = temp - reference_temperature_c\n\
# (K, G row-major; o element-wise; G the gyro's, f the specific force; model = linear: K and b\n\
# only). Written by the calibration station; do not edit: the checksum covers every value.\n";

impl CalibrationFile {
    /// Assemble the file from the solve and the verification, and seal it.
    /// `cals` is indexed by chip index like `geometry.chips`; an `Err` is
    /// kept as an uncalibrated chip with its reason.
    pub fn assemble<E: Display>(
        meta: CalibrationMeta,
        geometry: &BoardGeometry,
        cals: &[Result<ChipCalibration, E>],
        verification: &BoardVerification,
    ) -> Result<Self> {
        validate_serial(&meta.board.serial)?;
        let input = |field: String, reason: String| ReportError::Input {
            what: "calibration file",
            field,
            reason,
        };
        if cals.len() != geometry.len() {
            return Err(input(
                "chip".into(),
                format!(
                    "{} calibrations for a board of {} chips",
                    cals.len(),
                    geometry.len()
                ),
            ));
        }
        let mut chip = Vec::with_capacity(cals.len());
        for (g, cal) in geometry.chips.iter().zip(cals) {
            let v = verification.chips.iter().find(|v| v.index == Some(g.index));
            let verification = match v {
                Some(v) => ChipVerificationEntry {
                    pass: v.verdict.pass,
                    failures: v.verdict.failures.clone(),
                    worst: v.worst,
                },
                None => ChipVerificationEntry {
                    pass: false,
                    failures: vec![format!("chip {}: not verified", g.index)],
                    worst: Worst::default(),
                },
            };
            let (calibrated, failure, accel, gyro) = match cal {
                Ok(c) => {
                    if c.index != g.index {
                        return Err(input(
                            format!("chip[{}].index", g.index),
                            format!("calibration is for chip {}", c.index),
                        ));
                    }
                    (
                        true,
                        None,
                        Some(AccelEntry::from_calibration(&c.accel)),
                        Some(GyroEntry::from_calibration(&c.gyro)),
                    )
                }
                Err(e) => (false, Some(e.to_string()), None, None),
            };
            chip.push(ChipEntry {
                index: g.index,
                position_m: arr(&g.pos_m),
                axes: g.axes.to_string(),
                calibrated,
                failure,
                accel,
                gyro,
                temperature: cal.as_ref().ok().and_then(|c| c.temperature),
                verification,
                thermal: None,
            });
        }
        let mut f = CalibrationFile {
            schema_version: SCHEMA_VERSION,
            checksum: None,
            board: meta.board,
            station: meta.station,
            site: SiteSection::from(&meta.site),
            capture: meta.capture,
            verdict: verification.verdict.clone(),
            plan: meta.plan,
            thermal: None,
            chip,
        };
        let here = PathBuf::from("<new calibration>");
        f.check_values(&here)?;
        f.seal()?;
        Ok(f)
    }

    /// The canonical content the checksum covers: the TOML of this file
    /// without the `checksum` line.
    pub fn canonical(&self) -> Result<String> {
        let mut body = self.clone();
        body.checksum = None;
        toml::to_string(&body).map_err(|e| ReportError::Input {
            what: "calibration file",
            field: "(serialisation)".into(),
            reason: e.to_string(),
        })
    }

    /// `sha256:<hex>` of [`CalibrationFile::canonical`].
    pub fn compute_checksum(&self) -> Result<String> {
        Ok(format!(
            "sha256:{}",
            sha256_hex(self.canonical()?.as_bytes())
        ))
    }

    /// Set the checksum from the content.
    pub fn seal(&mut self) -> Result<()> {
        self.checksum = Some(self.compute_checksum()?);
        Ok(())
    }

    /// The file's text: a comment header and the TOML with its checksum.
    pub fn to_toml(&self) -> Result<String> {
        let body = toml::to_string(self).map_err(|e| ReportError::Input {
            what: "calibration file",
            field: "(serialisation)".into(),
            reason: e.to_string(),
        })?;
        Ok(format!("{HEADER}{body}"))
    }

    /// The chip entry with index `i`.
    pub fn chip(&self, i: usize) -> Option<&ChipEntry> {
        self.chip.iter().find(|c| c.index == i)
    }

    /// The chips as the solver's results, in file order; an uncalibrated
    /// chip carries its recorded failure.
    pub fn chip_calibrations(&self) -> Vec<std::result::Result<ChipCalibration, String>> {
        self.chip
            .iter()
            .map(|c| match (&c.accel, &c.gyro) {
                (Some(a), Some(g)) if c.calibrated => Ok(ChipCalibration {
                    index: c.index,
                    accel: a.to_calibration(c.temperature.map_or(25.0, |t| t.mean_c)),
                    gyro: g.to_calibration(c.temperature.map_or(25.0, |t| t.mean_c)),
                    temperature: c.temperature,
                }),
                _ => Err(c.failure.clone().unwrap_or_else(|| "not calibrated".into())),
            })
            .collect()
    }

    /// Everything about the values that the types cannot say: schema
    /// version, time, hashes, indices, K non-singular, calibrated chips
    /// complete. `path` names the file in the error.
    fn check_values(&self, path: &Path) -> Result<()> {
        let field = |f: String, reason: String| ReportError::Field {
            path: path.to_path_buf(),
            field: f,
            reason,
        };
        if !(OLDEST_SCHEMA_VERSION..=NEWEST_SCHEMA_VERSION).contains(&self.schema_version) {
            return Err(field(
                "schema_version".into(),
                format!(
                    "unknown schema version {} (this station reads {OLDEST_SCHEMA_VERSION} to {NEWEST_SCHEMA_VERSION})",
                    self.schema_version
                ),
            ));
        }
        validate_serial(&self.board.serial)
            .map_err(|e| field("board.serial".into(), e.to_string()))?;
        parse_time(&self.station.time_utc).map_err(|r| field("station.time_utc".into(), r))?;
        let h = &self.capture.sha256;
        if h.len() != 64
            || !h
                .bytes()
                .all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase())
        {
            return Err(field(
                "capture.sha256".into(),
                format!("'{h}' is not a lower-case hex SHA-256"),
            ));
        }
        if self.chip.len() != self.board.chips {
            return Err(field(
                "chip".into(),
                format!(
                    "{} [[chip]] entries for a board of {} chips",
                    self.chip.len(),
                    self.board.chips
                ),
            ));
        }
        for (n, c) in self.chip.iter().enumerate() {
            let at = |f: &str| format!("chip[{n}].{f}");
            if c.index != n {
                return Err(field(
                    at("index"),
                    format!("{} where {n} was expected (chips in index order)", c.index),
                ));
            }
            c.axis_map().map_err(|r| field(at("axes"), r))?;
            match (c.calibrated, &c.accel, &c.gyro, &c.failure) {
                (true, Some(a), Some(g), None) => {
                    let v2 = self.schema_version >= 2;
                    for (sensor, (missing, extra), any) in [
                        ("accel", a.v2_fields(), a.has_v2_fields()),
                        ("gyro", g.v2_fields(), g.has_v2_fields()),
                    ] {
                        if v2 {
                            if let Some(m) = missing.first() {
                                return Err(field(
                                    at(&format!("{sensor}.{m}")),
                                    "missing (schema version 2 states the whole model with its 1-sigma)".into(),
                                ));
                            }
                            if let Some(x) = extra.first() {
                                return Err(field(
                                    at(&format!("{sensor}.{x}")),
                                    "not part of the accelerometer's model".into(),
                                ));
                            }
                        } else if any {
                            return Err(field(
                                at(sensor),
                                "has schema version 2 fields in a version 1 file".into(),
                            ));
                        }
                    }
                    for (name, k) in [("accel.k", a.k_matrix()), ("gyro.k", g.k_matrix())] {
                        let det = k.determinant();
                        if det.is_nan() || det.abs() <= MIN_K_DET {
                            return Err(field(
                                at(name),
                                format!("K is singular (determinant {det:e})"),
                            ));
                        }
                    }
                }
                (true, None, _, _) => {
                    return Err(field(at("accel"), "missing for a calibrated chip".into()));
                }
                (true, _, None, _) => {
                    return Err(field(at("gyro"), "missing for a calibrated chip".into()));
                }
                (true, _, _, Some(_)) => {
                    return Err(field(at("failure"), "present on a calibrated chip".into()));
                }
                (false, _, _, None) => {
                    return Err(field(
                        at("failure"),
                        "missing: an uncalibrated chip must say why".into(),
                    ));
                }
                (false, Some(_), _, _) | (false, _, Some(_), _) => {
                    return Err(field(
                        at("calibrated"),
                        "false, but the chip has accel/gyro values".into(),
                    ));
                }
                (false, None, None, Some(_)) => {}
            }
            if let Some(t) = &c.temperature {
                // (a micro-degree of slack for the rounding of a mean)
                let ordered = t.min_c <= t.mean_c + 1e-6 && t.mean_c <= t.max_c + 1e-6;
                // Beyond any MEMS chip's operating range: not a temperature.
                let plausible = t.min_c >= -80.0 && t.max_c <= 150.0;
                if !(ordered && plausible) {
                    return Err(field(
                        at("temperature"),
                        format!(
                            "min {} / mean {} / max {} degC is not an ordered range within -80..150",
                            t.min_c, t.mean_c, t.max_c
                        ),
                    ));
                }
            }
        }
        self.check_thermal(path)
    }
}

fn parse_time(s: &str) -> Result<chrono::DateTime<chrono::Utc>, String> {
    if !s.ends_with('Z') {
        return Err(format!("'{s}' is not a UTC time (RFC 3339 ending in Z)"));
    }
    chrono::DateTime::parse_from_rfc3339(s)
        .map(|t| t.with_timezone(&chrono::Utc))
        .map_err(|e| format!("'{s}' is not an RFC 3339 time: {e}"))
}

/// Check that a board serial (as the device reported it) can name a
/// directory: 1..=64 bytes of ASCII letters, digits, `-`, `_` and `.`, not
/// starting with `.` (so no `..`, no hidden files), no `/`, `\`, spaces or
/// control characters.
pub fn validate_serial(serial: &str) -> Result<()> {
    let bad = |reason: String| {
        Err(ReportError::Serial {
            serial: serial.escape_default().to_string(),
            reason,
        })
    };
    if serial.is_empty() {
        return bad("it is empty".into());
    }
    if serial.len() > MAX_SERIAL_LEN {
        return bad(format!(
            "it is {} bytes long (at most {MAX_SERIAL_LEN})",
            serial.len()
        ));
    }
    if serial.starts_with('.') {
        return bad("it starts with '.' (would be hidden or a parent directory)".into());
    }
    if let Some(c) = serial
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        let what = match c {
            '/' | '\\' => "a path separator".to_string(),
            c if c.is_control() => format!("the control character {:?}", c),
            c => format!("the character {c:?}"),
        };
        return bad(format!("it contains {what} (allowed: A-Z a-z 0-9 - _ .)"));
    }
    Ok(())
}

/// `<output>/calibrations/<serial>`, after validating the serial.
pub fn board_dir(output: &Path, serial: &str) -> Result<PathBuf> {
    validate_serial(serial)?;
    Ok(output.join("calibrations").join(serial))
}

/// The file stem for a calibration made at `time_utc` (RFC 3339):
/// `20261213T093553Z`.
pub fn timestamp_stem(time_utc: &str) -> Result<String> {
    let t = parse_time(time_utc).map_err(|reason| ReportError::Input {
        what: "calibration file",
        field: "station.time_utc".into(),
        reason,
    })?;
    Ok(t.format("%Y%m%dT%H%M%SZ").to_string())
}

/// Where [`write`] put the calibration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WrittenCalibration {
    /// The timestamped file.
    pub path: PathBuf,
    /// `latest.toml` beside it, now a copy of `path`: only when the board
    /// passed (a failed calibration never replaces the latest good one).
    pub latest: Option<PathBuf>,
}

/// Write `file` (sealed) under `<output>/calibrations/<serial>/` and replace
/// `latest.toml`; never overwrites an existing timestamped file.
pub fn write(output: &Path, file: &CalibrationFile) -> Result<WrittenCalibration> {
    let dir = board_dir(output, &file.board.serial)?;
    file.check_values(&dir)?;
    let Some(sum) = &file.checksum else {
        return Err(ReportError::Input {
            what: "calibration file",
            field: "checksum".into(),
            reason: "not sealed (call CalibrationFile::seal)".into(),
        });
    };
    let computed = file.compute_checksum()?;
    if *sum != computed {
        return Err(ReportError::Input {
            what: "calibration file",
            field: "checksum".into(),
            reason: format!(
                "{sum} does not match the content ({computed}); seal it again after changes"
            ),
        });
    }
    fs::create_dir_all(&dir).map_err(io_err(&dir, "create directory"))?;
    let text = file.to_toml()?;
    let stem = timestamp_stem(&file.station.time_utc)?;
    let mut placed = None;
    for n in 1..=999 {
        let name = if n == 1 {
            format!("{stem}.toml")
        } else {
            format!("{stem}-{n}.toml")
        };
        let target = dir.join(name);
        if crate::atomic::write_new(&target, text.as_bytes())? {
            placed = Some(target);
            break;
        }
    }
    let path = placed.ok_or_else(|| ReportError::Io {
        path: dir.join(format!("{stem}.toml")),
        action: "create",
        source: std::io::Error::new(
            std::io::ErrorKind::AlreadyExists,
            "999 calibrations in the same second",
        ),
    })?;
    // Firmware loads latest.toml: only a board that passed its verification
    // becomes the latest; a failed calibration is kept for the record only.
    let latest = if file.verdict.pass {
        let latest = dir.join(LATEST);
        crate::atomic::write_replacing(&latest, text.as_bytes())?;
        Some(latest)
    } else {
        None
    };
    Ok(WrittenCalibration { path, latest })
}

/// Find the first NaN or infinity in a TOML tree, with its dotted path.
fn non_finite(prefix: &str, v: &toml::Value) -> Option<(String, f64)> {
    match v {
        toml::Value::Float(f) if !f.is_finite() => Some((prefix.to_string(), *f)),
        toml::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, x)| non_finite(&format!("{prefix}[{i}]"), x)),
        toml::Value::Table(t) => t.iter().find_map(|(k, x)| {
            let p = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            non_finite(&p, x)
        }),
        _ => None,
    }
}

fn line_of(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    match span {
        Some(s) => format!(
            "line {}: ",
            text[..s.start.min(text.len())].matches('\n').count() + 1
        ),
        None => String::new(),
    }
}

/// Parse a calibration file's text. `path` names it in errors. Does not
/// check the directory (see [`load`]).
pub fn parse(text: &str, path: &Path) -> Result<CalibrationFile> {
    let field = |f: &str, reason: String| ReportError::Field {
        path: path.to_path_buf(),
        field: f.into(),
        reason,
    };
    let tree: toml::Table = toml::from_str(text).map_err(|e| ReportError::Parse {
        path: path.to_path_buf(),
        message: format!("{}{}", line_of(text, e.span()), e.message().trim()),
    })?;
    match tree.get("schema_version") {
        None => return Err(field("schema_version", "missing".into())),
        Some(toml::Value::Integer(v))
            if (OLDEST_SCHEMA_VERSION as i64..=NEWEST_SCHEMA_VERSION as i64).contains(v) => {}
        Some(v) => {
            return Err(field(
                "schema_version",
                format!(
                    "unknown schema version {v} (this station reads {OLDEST_SCHEMA_VERSION} to {NEWEST_SCHEMA_VERSION})"
                ),
            ));
        }
    }
    if let Some((p, v)) = non_finite("", &toml::Value::Table(tree)) {
        return Err(field(&p, format!("{v} is not a finite number")));
    }
    let file: CalibrationFile = toml::from_str(text).map_err(|e| ReportError::Parse {
        path: path.to_path_buf(),
        message: format!("{}{}", line_of(text, e.span()), e.message().trim()),
    })?;
    let Some(stored) = file.checksum.clone() else {
        return Err(field("checksum", "missing".into()));
    };
    // The values first: a missing field of schema version 2 is named as
    // such, not as the checksum mismatch its absence also causes.
    file.check_values(path)?;
    let computed = file.compute_checksum()?;
    if stored != computed {
        return Err(ReportError::Checksum {
            path: path.to_path_buf(),
            stored,
            computed,
        });
    }
    Ok(file)
}

/// Load and check a calibration file. Inside a station's calibration tree
/// (`.../calibrations/<serial>/<file>.toml`) its directory must be named
/// after `board.serial`, so a file copied under the wrong board is refused; a
/// file elsewhere (written by `station solve --out`, or handed to firmware
/// engineers) has no directory to agree with.
pub fn load(path: &Path) -> Result<CalibrationFile> {
    let text = fs::read_to_string(path).map_err(io_err(path, "read"))?;
    let file = parse(&text, path)?;
    let parent = path.parent();
    let dir = parent.and_then(|p| p.file_name()).and_then(|n| n.to_str());
    let in_tree = parent
        .and_then(|p| p.parent())
        .and_then(|p| p.file_name())
        .is_some_and(|n| n == "calibrations");
    if in_tree && dir != Some(file.board.serial.as_str()) {
        return Err(ReportError::Field {
            path: path.to_path_buf(),
            field: "board.serial".into(),
            reason: format!(
                "'{}' is not the serial of the directory '{}' it is in",
                file.board.serial,
                dir.unwrap_or("")
            ),
        });
    }
    Ok(file)
}
