//! `station.toml`: the station's configuration. Strict (unknown fields are
//! errors), versioned (`config_version = 1`), every field documented with its
//! default in [`DEFAULT_TOML`] (what `station init` writes).

use anyhow::Context;
use nalgebra::Rotation3;
use procedures::earth::Site;
use procedures::kinematics::{GimbalAxis, TableGeometry};
use procedures::plan::Plan;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const CONFIG_VERSION: u32 = 1;

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationConfig {
    pub config_version: u32,
    #[serde(default = "default_station_id")]
    pub station_id: String,
    #[serde(default)]
    pub operator: String,
    #[serde(default = "default_site")]
    pub site: Site,
    #[serde(default)]
    pub turntable: TurntableConfig,
    #[serde(default)]
    pub array: ArraySettings,
    #[serde(default = "default_boards", rename = "board")]
    pub boards: Vec<BoardPort>,
    /// Path of a plan file (relative to this file); overrides `[plan]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan_file: Option<PathBuf>,
    #[serde(default)]
    pub plan: Plan,
    #[serde(default)]
    pub quality: QualityLimits,
    #[serde(default)]
    pub limits: reports::verify::VerifyLimits,
    #[serde(default)]
    pub output: OutputConfig,
    /// The simulated rig's chips (`station run --sim`).
    #[serde(default)]
    pub simulator: SimulatorConfig,
    #[serde(default, skip_serializing_if = "DatabaseConfig::is_default")]
    pub database: DatabaseConfig,
}

/// `[simulator]`: what the simulated rig simulates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SimulatorConfig {
    /// `realistic` (temperature coefficients, g-sensitivity, bias drift,
    /// board tilt, a 6 degC warm-up) or `ideal` (`meas = K u + b`).
    pub chips: procedures::signal::ChipClass,
}

/// `[database]`: where the station records its results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DatabaseConfig {
    /// Empty: `<output dir>/station.db` (SQLite); a file path; or
    /// `postgres://user@host:port/dbname` (no password in it).
    pub url: String,
    /// Environment variable holding the PostgreSQL password.
    pub password_env: String,
    /// File holding the PostgreSQL password (wins over `password_env`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub password_file: Option<PathBuf>,
    /// Record runs at all.
    pub enabled: bool,
}

impl Default for DatabaseConfig {
    fn default() -> Self {
        DatabaseConfig {
            url: String::new(),
            password_env: "STATION_DB_PASSWORD".into(),
            password_file: None,
            enabled: true,
        }
    }
}

impl DatabaseConfig {
    pub fn is_default(&self) -> bool {
        *self == DatabaseConfig::default()
    }
}

fn default_station_id() -> String {
    "station-1".into()
}
fn default_site() -> Site {
    Site::REFERENCE
}
fn default_boards() -> Vec<BoardPort> {
    vec![BoardPort {
        port: "/dev/ttyACM0".into(),
        serial: None,
    }]
}

/// The rate table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TurntableConfig {
    /// The make of controller: `rtc3` (default) or `acutrol3000`.
    pub model: TableModel,
    /// The serial port: the RTC-3's, or the ACUTROL3000's RS-232 converter
    /// when `host` is not set.
    pub port: String,
    /// ACUTROL3000 over Ethernet: `host:port` of the real-time computer
    /// (the port defaults to 9878).
    pub host: Option<String>,
    /// 115200 or 9600.
    pub baud: u32,
    /// Host watchdog, ms (100..10000).
    pub watchdog_ms: u32,
    /// Azimuth of the table's reference direction, clockwise from north, deg.
    pub heading_deg: f64,
    /// The gimbal chain, outermost first.
    #[serde(rename = "axis")]
    pub axes: Vec<GimbalAxis>,
    /// Fixture: board-to-platform rotation as roll, pitch, yaw (deg, about
    /// platform x, y, z), identity when the board sits square on the platform.
    pub fixture_rpy_deg: [f64; 3],
}

impl Default for TurntableConfig {
    fn default() -> Self {
        TurntableConfig {
            model: TableModel::Rtc3,
            port: "/dev/ttyUSB0".into(),
            host: None,
            baud: 115_200,
            watchdog_ms: 1000,
            heading_deg: 0.0,
            axes: drivers::turntable::geometry(2).chain,
            fixture_rpy_deg: [0.0; 3],
        }
    }
}

/// The makes of rate-table controller the station drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum TableModel {
    #[default]
    #[serde(rename = "rtc3")]
    Rtc3,
    #[serde(rename = "acutrol3000")]
    Acutrol3000,
}

impl TableModel {
    pub const NAMES: [&str; 2] = ["rtc3", "acutrol3000"];

    pub fn name(self) -> &'static str {
        match self {
            TableModel::Rtc3 => "rtc3",
            TableModel::Acutrol3000 => "acutrol3000",
        }
    }
}

impl std::str::FromStr for TableModel {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "rtc3" => Ok(TableModel::Rtc3),
            "acutrol3000" => Ok(TableModel::Acutrol3000),
            _ => Err(format!(
                "unknown table model '{s}' (known: {})",
                TableModel::NAMES.join(", ")
            )),
        }
    }
}

impl TurntableConfig {
    pub fn geometry(&self) -> TableGeometry {
        let [r, p, y] = self.fixture_rpy_deg.map(f64::to_radians);
        TableGeometry {
            chain: self.axes.clone(),
            heading_deg: self.heading_deg,
            fixture: Rotation3::from_euler_angles(r, p, y),
        }
    }
}

/// Settings every board gets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArraySettings {
    /// Output rate, Hz: 200 or 1000.
    pub rate_hz: u32,
    /// Gyro full scale, deg/s: 250, 500, 1000 or 2000.
    pub gyro_range_dps: u32,
    /// Accelerometer full scale, g: 2, 4, 8 or 16.
    pub accel_range_g: u32,
    /// Chips every board must have.
    pub chips: usize,
}

impl Default for ArraySettings {
    fn default() -> Self {
        ArraySettings {
            rate_hz: 200,
            gyro_range_dps: 2000,
            accel_range_g: 8,
            chips: 16,
        }
    }
}

/// One board on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardPort {
    pub port: String,
    /// Expected serial number; the run refuses a different board.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub serial: Option<String>,
}

/// Per-step data quality limits; a step that fails one is repeated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QualityLimits {
    /// Lost or corrupt frames allowed in a step, fraction of its frames (a
    /// link at a byte error rate of 1e-4 loses about 2.5 % of 256-byte frames).
    pub max_lost_fraction: f64,
    /// Longest run of consecutive lost frames allowed in a step, s: a burst
    /// means the link or the board stalled, so the step is repeated.
    pub max_gap_s: f64,
    /// Largest gyro excursion (deg/s, 1 s means) from the window mean while still.
    pub still_motion_dps: f64,
    /// Largest temperature change within a step, degC.
    pub max_temp_drift_c: f64,
    /// Repeats of a failing step before the run stops.
    pub max_repeats: u32,
}

impl Default for QualityLimits {
    fn default() -> Self {
        QualityLimits {
            max_lost_fraction: 0.05,
            max_gap_s: 0.5,
            still_motion_dps: 0.2,
            max_temp_drift_c: 3.0,
            max_repeats: 2,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    pub dir: PathBuf,
}

impl Default for OutputConfig {
    fn default() -> Self {
        OutputConfig {
            dir: PathBuf::from("station-out"),
        }
    }
}

/// The commented default configuration `station init` writes.
pub const DEFAULT_TOML: &str = include_str!("default_station.toml");

/// A configuration error with the file, line and field.
#[derive(Debug, thiserror::Error)]
#[error("{}", self.text)]
pub struct ConfigError {
    pub text: String,
}

fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1];
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != *cb);
            cur.push(sub.min(prev[j + 1] + 1).min(cur[j] + 1));
        }
        prev = cur;
    }
    prev[b.len()]
}

/// "did you mean" for toml's "unknown field `x`, expected one of `a`, `b`".
fn suggestion(message: &str) -> Option<String> {
    let rest = message.strip_prefix("unknown field `")?;
    let (bad, rest) = rest.split_once('`')?;
    let candidates: Vec<&str> = rest.split('`').skip(1).step_by(2).collect();
    candidates
        .iter()
        .map(|c| {
            // A known field with a suffix or prefix added counts as close.
            let d = if bad.starts_with(c) || c.starts_with(bad) {
                1
            } else {
                levenshtein(bad, c)
            };
            (d, *c)
        })
        .filter(|(d, _)| *d <= 3)
        .min()
        .map(|(_, c)| format!(" (did you mean '{c}'?)"))
}

/// Parse TOML text strictly, with errors naming the file, line and field.
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    file: &str,
) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e: toml::de::Error| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        let msg = e.message().trim().to_string();
        let hint = suggestion(&msg).unwrap_or_default();
        let at = match line {
            Some(l) => format!(" line {l}"),
            None => String::new(),
        };
        let snippet = line
            .and_then(|l| text.lines().nth(l - 1))
            .map(|s| format!("\n  | {}", s.trim_end()))
            .unwrap_or_default();
        ConfigError {
            text: format!("error reading '{file}'{at}: {msg}{hint}{snippet}"),
        }
    })
}

impl StationConfig {
    /// The built-in configuration (the simulated rig uses it as is).
    pub fn builtin() -> Self {
        parse_toml(DEFAULT_TOML, "<built-in station.toml>")
            .expect("the built-in configuration parses")
    }

    /// Load and check a configuration file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read configuration '{}'", path.display()))?;
        let name = path.display().to_string();
        // Version first, so an old or future file says so rather than failing on a field.
        let raw: toml::Table = parse_toml(&text, &name)?;
        match raw.get("config_version") {
            Some(toml::Value::Integer(v)) if *v == CONFIG_VERSION as i64 => {}
            Some(v) => {
                return Err(ConfigError {
                    text: format!(
                        "error reading '{name}': config_version = {v} is not supported (this station reads version {CONFIG_VERSION}); run `station init` for a current file"
                    ),
                }
                .into());
            }
            None => {
                return Err(ConfigError {
                    text: format!(
                        "error reading '{name}': missing field 'config_version' (add `config_version = {CONFIG_VERSION}` at the top)"
                    ),
                }
                .into());
            }
        }
        let mut cfg: StationConfig = parse_toml(&text, &name)?;
        if let Some(pf) = cfg.plan_file.clone() {
            let p = if pf.is_relative() {
                path.parent().unwrap_or(Path::new(".")).join(&pf)
            } else {
                pf.clone()
            };
            let ptext = std::fs::read_to_string(&p).with_context(|| {
                format!(
                    "cannot read plan file '{}' (plan_file in '{name}')",
                    p.display()
                )
            })?;
            cfg.plan = parse_toml(&ptext, &p.display().to_string())?;
        }
        cfg.validate().map_err(|e| ConfigError {
            text: format!("error in '{name}': {e}"),
        })?;
        Ok(cfg)
    }

    /// Range checks that serde cannot express. Names the field.
    pub fn validate(&self) -> Result<(), String> {
        self.site.validate()?;
        let t = &self.turntable;
        if t.model == TableModel::Rtc3 && t.host.is_some() {
            return Err(
                "turntable.host is set, but the RTC-3 has only a serial port (turntable.port); \
                 set turntable.model = \"acutrol3000\" for an ACUTROL on Ethernet"
                    .into(),
            );
        }
        if let Some(h) = &t.host
            && (h.trim().is_empty() || h.contains(char::is_whitespace))
        {
            return Err(format!(
                "turntable.host = '{h}' is not host:port (e.g. \"192.168.53.1:9878\")"
            ));
        }
        if t.model == TableModel::Rtc3 && ![9600, 115_200].contains(&t.baud) {
            return Err(format!(
                "turntable.baud = {} (the RTC-3 takes 115200 or 9600)",
                t.baud
            ));
        }
        if !(100..=10_000).contains(&t.watchdog_ms) {
            return Err(format!(
                "turntable.watchdog_ms = {} is outside 100..10000",
                t.watchdog_ms
            ));
        }
        if !t.heading_deg.is_finite() || t.heading_deg.abs() > 360.0 {
            return Err(format!(
                "turntable.heading_deg = {} is outside -360..360",
                t.heading_deg
            ));
        }
        t.geometry()
            .validate()
            .map_err(|e| format!("turntable.axis: {e}"))?;
        let a = &self.array;
        if ![200, 1000].contains(&a.rate_hz) {
            return Err(format!(
                "array.rate_hz = {} (the board offers 200 or 1000)",
                a.rate_hz
            ));
        }
        if ![250, 500, 1000, 2000].contains(&a.gyro_range_dps) {
            return Err(format!(
                "array.gyro_range_dps = {} (250, 500, 1000 or 2000)",
                a.gyro_range_dps
            ));
        }
        if ![2, 4, 8, 16].contains(&a.accel_range_g) {
            return Err(format!(
                "array.accel_range_g = {} (2, 4, 8 or 16)",
                a.accel_range_g
            ));
        }
        if !(1..=16).contains(&a.chips) {
            return Err(format!("array.chips = {} is outside 1..16", a.chips));
        }
        if self.boards.is_empty() || self.boards.len() > 4 {
            return Err(format!(
                "board: {} boards configured; the table carries 1 to 4",
                self.boards.len()
            ));
        }
        for (i, b) in self.boards.iter().enumerate() {
            if self.boards[..i].iter().any(|o| o.port == b.port) {
                return Err(format!("board[{i}].port = '{}' is used twice", b.port));
            }
            if b.port == t.port {
                return Err(format!(
                    "board[{i}].port = '{}' is the turntable's port",
                    b.port
                ));
            }
        }
        self.limits.validate()?;
        let q = &self.quality;
        if !(0.0..=0.5).contains(&q.max_lost_fraction) {
            return Err(format!(
                "quality.max_lost_fraction = {} is outside 0..0.5",
                q.max_lost_fraction
            ));
        }
        if q.max_gap_s.is_nan() || q.max_gap_s <= 0.0 || q.max_gap_s > 10.0 {
            return Err(format!(
                "quality.max_gap_s = {} is outside 0..10 s",
                q.max_gap_s
            ));
        }
        if q.still_motion_dps.is_nan() || q.still_motion_dps <= 0.0 {
            return Err("quality.still_motion_dps must be positive".into());
        }
        if q.max_repeats > 10 {
            return Err(format!(
                "quality.max_repeats = {} is over 10",
                q.max_repeats
            ));
        }
        Ok(())
    }
}
