//! The devices as the procedures see them: the [`Turntable`] and the
//! [`ArraySource`] traits, the data they deliver, and the one error type they
//! report. The `drivers` crate implements them for the RTC-3 controller and
//! the IMU array board (real serial ports and in-process simulators alike).

use crate::board::BoardGeometry;
use async_trait::async_trait;
use nalgebra::Vector3;
use std::sync::Arc;
use std::time::Duration;

/// Most chips one board frame can carry (`chip_ok` is 16 bits).
pub const MAX_CHIPS: usize = 16;

// ---------------------------------------------------------------- errors

/// Everything a device can do wrong, each naming the port (and the command
/// where there is one). `hint()` says what the operator should do next.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeviceError {
    #[error("device not found: {port}")]
    NotFound { port: String },
    #[error("permission denied opening {port}")]
    PermissionDenied { port: String },
    #[error("{port} is busy (opened by another program)")]
    PortBusy { port: String },
    #[error("{port}: no reply to '{command}' within {timeout_ms} ms")]
    Timeout {
        port: String,
        command: String,
        timeout_ms: u64,
    },
    #[error(
        "{port}: '{command}' refused: ERR {code} {mnemonic}{}",
        detail_suffix(detail)
    )]
    Refused {
        port: String,
        command: String,
        code: u16,
        mnemonic: String,
        detail: String,
    },
    #[error("{port}: fault latched on axis {axis}: FAULT=0x{word:04X} ({})", bits.join(", "))]
    Fault {
        port: String,
        axis: u8,
        word: u16,
        bits: Vec<String>,
    },
    #[error("{port}: emergency stop (e-stop chain open)")]
    EStop { port: String },
    #[error("{port}: host watchdog tripped; the table stopped and disarmed")]
    WatchdogTrip { port: String },
    #[error("{port}: the table was aborted")]
    Aborted { port: String },
    #[error("{port}: link lost ({reason})")]
    LinkLost { port: String, reason: String },
    #[error("{port}: protocol error after '{command}': {detail}")]
    Protocol {
        port: String,
        command: String,
        detail: String,
    },
    /// The port answers, but not in this device's protocol: most often the
    /// ports of two devices are swapped, or the baud rate is wrong.
    #[error("{port}: no reply to '{command}', but the port is not silent: {detail}")]
    WrongDevice {
        port: String,
        command: String,
        detail: String,
    },
    #[error("{port}: {detail}")]
    Io { port: String, detail: String },
    #[error("operator abort")]
    OperatorAbort,
}

fn detail_suffix(d: &str) -> String {
    if d.is_empty() {
        String::new()
    } else {
        format!(" ({d})")
    }
}

impl DeviceError {
    /// What the operator should do next.
    pub fn hint(&self) -> &'static str {
        match self {
            DeviceError::NotFound { .. } => {
                "check the cable and the port name in station.toml (ls /dev/serial/by-id)"
            }
            DeviceError::PermissionDenied { .. } => {
                "add your user to the 'dialout' group (sudo usermod -aG dialout $USER) and log in again"
            }
            DeviceError::PortBusy { .. } => {
                "close the other program using the port (fuser -v <port>)"
            }
            DeviceError::Timeout { .. } => {
                "check that the device is powered and the baud rate matches; then retry"
            }
            DeviceError::Refused { .. } => "see the device manual for the error code",
            DeviceError::Fault { .. } => {
                "inspect the table for the fault cause, then clear it (RESET) before the next run"
            }
            DeviceError::EStop { .. } => {
                "release the e-stop once the area is safe, then start the run again or resume it"
            }
            DeviceError::WatchdogTrip { .. } => {
                "the station stopped talking to the table; check the link, then resume the run"
            }
            DeviceError::Aborted { .. } => "resume the run when ready",
            DeviceError::LinkLost { .. } => {
                "check the cable and power; then resume the run with `station resume <run-dir>`"
            }
            DeviceError::Protocol { .. } => {
                "check that the device speaks the protocol version this station expects"
            }
            DeviceError::WrongDevice { .. } => {
                "check which device is on which port (ls -l /dev/serial/by-id) and the port names and baud rates in station.toml"
            }
            DeviceError::Io { .. } => "check the cable and the port",
            DeviceError::OperatorAbort => "resume with `station resume <run-dir>` when ready",
        }
    }

    /// True for errors after which the table must be considered unsafe until
    /// stopped (every error but a plain refusal or timeout of a query).
    pub fn is_link_lost(&self) -> bool {
        matches!(self, DeviceError::LinkLost { .. })
    }
}

pub type DeviceResult<T> = Result<T, DeviceError>;

// ---------------------------------------------------------------- turntable

/// An axis' kind as `AXES?` reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AxisKind {
    Continuous,
    Limited { lo_deg: f64, hi_deg: f64 },
}

/// Factory limits of one axis (`LIM?`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisLimits {
    pub kind: AxisKind,
    pub max_rate_dps: f64,
    pub max_acc_dps2: f64,
}

/// What the handshake learned about the table.
#[derive(Debug, Clone, PartialEq)]
pub struct TableInfo {
    /// `*IDN?` text: vendor,model,serial,firmware.
    pub identity: String,
    /// Indexed by axis number - 1.
    pub axes: Vec<AxisLimits>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AxisMode {
    Off,
    Pos,
    Rate,
}

/// Status word bits (STAT).
pub mod stat {
    pub const ARMED: u16 = 1 << 0;
    pub const MOVING: u16 = 1 << 1;
    pub const IN_POSITION: u16 = 1 << 2;
    pub const AT_RATE: u16 = 1 << 3;
    pub const LIMITING: u16 = 1 << 4;
    pub const FAULT: u16 = 1 << 5;
    pub const ESTOP: u16 = 1 << 6;
    pub const WDOG_TRIPPED: u16 = 1 << 7;
    pub const ABORTED: u16 = 1 << 8;
}

/// Fault word bit names, bit 0 first.
pub const FAULT_BITS: [&str; 10] = [
    "ESTOP_CHAIN",
    "DRIVE_FAULT",
    "FOLLOWING_ERROR",
    "RATE_TRIP",
    "SOFT_POS_LIMIT",
    "HW_LIMIT_SWITCH",
    "FEEDBACK_LOST",
    "OVERTEMP",
    "COMM_WATCHDOG",
    "POWER",
];

/// Names of the bits set in a FAULT word.
pub fn fault_bit_names(word: u16) -> Vec<String> {
    (0..16)
        .filter(|b| word & (1 << b) != 0)
        .map(|b| {
            FAULT_BITS
                .get(b)
                .map(|s| s.to_string())
                .unwrap_or_else(|| format!("BIT{b}"))
        })
        .collect()
}

/// One axis in a `STATUS?` reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisStatus {
    pub mode: AxisMode,
    pub pos_deg: f64,
    pub rate_dps: f64,
    pub stat: u16,
    pub fault: u16,
}

/// All axes sampled in one servo tick.
#[derive(Debug, Clone, PartialEq)]
pub struct TableStatus {
    /// Controller clock, ms since power-up.
    pub t_ms: u64,
    /// Indexed by axis number - 1.
    pub axes: Vec<AxisStatus>,
}

impl TableStatus {
    pub fn any(&self, bit: u16) -> bool {
        self.axes.iter().any(|a| a.stat & bit != 0)
    }
    pub fn pos_deg(&self) -> [f64; 3] {
        let mut p = [0.0; 3];
        for (k, a) in self.axes.iter().enumerate().take(3) {
            p[k] = a.pos_deg;
        }
        p
    }
    pub fn rate_dps(&self) -> [f64; 3] {
        let mut p = [0.0; 3];
        for (k, a) in self.axes.iter().enumerate().take(3) {
            p[k] = a.rate_dps;
        }
        p
    }
}

/// A `MARK` pulse: its number and the controller time it went out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Mark {
    pub no: u32,
    pub t_ms: u64,
}

/// Unsolicited controller lines.
#[derive(Debug, Clone, PartialEq)]
pub enum TableEvent {
    Done {
        axis: u8,
    },
    Stopped {
        axis: u8,
    },
    Fault {
        axis: u8,
        word: u16,
        mnemonic: String,
    },
    EStop,
    Watchdog,
    Aborted,
}

/// Sends the out-of-band abort at once, from any task, even while another
/// command is outstanding.
pub trait AbortSwitch: Send + Sync {
    fn abort_now(&self);
}

/// The rate table. One command outstanding at a time; the implementation
/// keeps the watchdog fed while any axis is armed.
#[async_trait]
pub trait Turntable: Send {
    /// The port (or simulator) name, for messages.
    fn port(&self) -> &str;
    /// Handshake: `HELLO 1`, `*IDN?`, `AXES?`, `LIM?` per axis, watchdog set-up.
    async fn connect(&mut self) -> DeviceResult<TableInfo>;
    async fn status(&mut self) -> DeviceResult<TableStatus>;
    async fn arm_all(&mut self) -> DeviceResult<()>;
    async fn set_mode(&mut self, axis: u8, mode: AxisMode) -> DeviceResult<()>;
    async fn set_profile(&mut self, axis: u8, vel_dps: f64, acc_dps2: f64) -> DeviceResult<()>;
    async fn move_abs(&mut self, axis: u8, deg: f64) -> DeviceResult<()>;
    async fn move_rel(&mut self, axis: u8, deg: f64) -> DeviceResult<()>;
    async fn set_rate(&mut self, axis: u8, dps: f64) -> DeviceResult<()>;
    async fn stop_all(&mut self) -> DeviceResult<()>;
    async fn disarm_all(&mut self) -> DeviceResult<()>;
    /// `RESET`: clear latched faults (only when stopped and disarmed).
    async fn reset(&mut self) -> DeviceResult<()>;
    async fn mark(&mut self) -> DeviceResult<Mark>;
    /// Unsolicited events, as they arrive.
    fn subscribe(&self) -> tokio::sync::broadcast::Receiver<TableEvent>;
    fn abort_switch(&self) -> Arc<dyn AbortSwitch>;

    /// Leave the table stopped and disarmed: the abort byte first on an
    /// operator abort, then `STOP ALL`, wait (bounded) until nothing moves,
    /// then `DISARM ALL`. Best effort: every step is tried even if one fails;
    /// the first error is returned.
    async fn make_safe(&mut self, operator_abort: bool) -> DeviceResult<()> {
        if operator_abort {
            self.abort_switch().abort_now();
        }
        let mut first_err = None;
        if let Err(e) = self.stop_all().await {
            first_err.get_or_insert(e);
        }
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        loop {
            match self.status().await {
                Ok(s) if !s.any(stat::MOVING) => break,
                Ok(_) => {}
                Err(e) => {
                    let lost = e.is_link_lost();
                    first_err.get_or_insert(e);
                    if lost {
                        break;
                    }
                }
            }
            if tokio::time::Instant::now() > deadline {
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        if let Err(e) = self.disarm_all().await {
            first_err.get_or_insert(e);
        }
        match first_err {
            None => Ok(()),
            Some(e) => Err(e),
        }
    }
}

// ---------------------------------------------------------------- array board

/// `ID?` of a board.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardIdentity {
    pub model: String,
    pub serial: String,
    pub firmware: String,
    pub chips: usize,
    pub part: String,
}

/// `CONF?`: the rate and the raw-count scales.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArrayConfig {
    pub rate_hz: u32,
    pub gyro_fs_dps: f64,
    pub accel_fs_g: f64,
    pub gyro_lsb_per_dps: f64,
    pub accel_lsb_per_g: f64,
    pub temp_lsb_per_c: f64,
    pub temp_offset_c: f64,
}

impl ArrayConfig {
    /// The board's power-up configuration: 200 Hz, 2000 dps, 8 g.
    pub const DEFAULT: ArrayConfig = ArrayConfig {
        rate_hz: 200,
        gyro_fs_dps: 2000.0,
        accel_fs_g: 8.0,
        gyro_lsb_per_dps: 16.4,
        accel_lsb_per_g: 4096.0,
        temp_lsb_per_c: 326.8,
        temp_offset_c: 25.0,
    };

    /// Raw counts (chip axes) to physical units (chip axes).
    pub fn to_physical(&self, raw: &ChipRaw) -> ChipSample {
        let a = crate::earth::STANDARD_GRAVITY_MPS2 / self.accel_lsb_per_g;
        let g = 1.0 / self.gyro_lsb_per_dps;
        ChipSample {
            accel_mps2: Vector3::new(
                raw.accel[0] as f64,
                raw.accel[1] as f64,
                raw.accel[2] as f64,
            ) * a,
            gyro_dps: Vector3::new(raw.gyro[0] as f64, raw.gyro[1] as f64, raw.gyro[2] as f64) * g,
            temp_c: raw.temp as f64 / self.temp_lsb_per_c + self.temp_offset_c,
        }
    }

    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz as f64
    }
}

/// One chip's raw sample, chip axes, int16 counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ChipRaw {
    pub accel: [i16; 3],
    pub gyro: [i16; 3],
    pub temp: i16,
}

impl ChipRaw {
    /// Any inertial channel at the int16 rails.
    pub fn saturated(&self) -> bool {
        self.accel
            .iter()
            .chain(self.gyro.iter())
            .any(|&c| c == i16::MAX || c == i16::MIN)
    }
}

/// One chip's sample in physical units (still in the chip's own axes unless stated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChipSample {
    pub accel_mps2: Vector3<f64>,
    pub gyro_dps: Vector3<f64>,
    pub temp_c: f64,
}

/// Frame status bits.
pub mod frame_status {
    pub const FIFO_OVERFLOW: u16 = 1 << 0;
    pub const LINK_DROP: u16 = 1 << 1;
    pub const SYNC_IN: u16 = 1 << 2;
    pub const CLOCK_RESYNC: u16 = 1 << 3;
    pub const CHIP_READ_FAIL: u16 = 1 << 4;
}

/// A decoded SAMPLE frame. Fixed size: decoding allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleFrame {
    pub seq: u32,
    /// Board clock at the end of the averaging window, microseconds.
    pub t_us: u64,
    pub sync_count: u32,
    pub sync_age_us: u32,
    pub status: u16,
    pub chip_ok: u16,
    pub n_chips: u8,
    pub chips: [ChipRaw; MAX_CHIPS],
}

impl SampleFrame {
    pub fn chip_valid(&self, i: usize) -> bool {
        i < self.n_chips as usize && self.chip_ok & (1 << i) != 0
    }
}

/// Link counters, kept with every capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct LinkCounters {
    /// Good frames of any type.
    pub frames: u64,
    pub sample_frames: u64,
    pub reply_frames: u64,
    pub crc_failures: u64,
    /// Bytes skipped while searching for a frame.
    pub resyncs: u64,
    /// Frames missing according to `seq` gaps.
    pub lost_frames: u64,
    pub overflow_flags: u64,
    pub link_drop_flags: u64,
    pub bytes: u64,
}

/// What one read of the array link delivered: the raw bytes exactly as they
/// arrived (for the capture file) and the sample frames decoded from them.
#[derive(Debug, Default, Clone)]
pub struct Batch {
    pub bytes: Vec<u8>,
    pub frames: Vec<SampleFrame>,
}

impl Batch {
    pub fn clear(&mut self) {
        self.bytes.clear();
        self.frames.clear();
    }
}

/// One IMU array board.
#[async_trait]
pub trait ArraySource: Send {
    fn port(&self) -> &str;
    /// `ID?`
    async fn identify(&mut self) -> DeviceResult<BoardIdentity>;
    /// `CONF?`
    async fn config(&mut self) -> DeviceResult<ArrayConfig>;
    /// `GEOM? i` for every chip.
    async fn geometry(&mut self, chips: usize) -> DeviceResult<BoardGeometry>;
    /// `RATE <hz>`
    async fn set_rate(&mut self, hz: u32) -> DeviceResult<()>;
    /// `RANGE <dps> <g>`
    async fn set_range(&mut self, gyro_dps: u32, accel_g: u32) -> DeviceResult<()>;
    async fn start(&mut self) -> DeviceResult<()>;
    async fn stop(&mut self) -> DeviceResult<()>;
    /// Wait (at most `timeout`) for data; append what arrived to `batch`.
    /// Returns Ok with an empty batch on timeout; `LinkLost` when the link died.
    async fn read(&mut self, batch: &mut Batch, timeout: Duration) -> DeviceResult<()>;
    fn counters(&self) -> LinkCounters;
}
