//! Thermal chambers: what every make does ([`Chamber`]), and the ESPEC
//! P300 / SCP-220 controller.
//!
//! - [`p300`]: the pure codec (command lines, replies, `NA:<reason>`);
//! - [`P300Client`] ([`client`]): implements [`Chamber`] over TCP (a
//!   serial-to-Ethernet adapter, port 10001) or RS-232 (9600 8N1);
//! - [`P300Controller`] / [`P300Sim`] / [`P300Handle`] ([`sim`]): the
//!   simulated controller and chamber (air and board temperatures, alarms,
//!   the door), in-process or on a localhost TCP port, with fault knobs.
//!
//! The trait lives here until the executor drives chambers; then it moves
//! beside `Turntable` in `procedures::device`. The wire details and what is
//! assumed where the public sources are silent: docs/chambers/espec-p300.md.

pub mod client;
pub mod p300;
pub mod sim;

use async_trait::async_trait;
use procedures::device::DeviceResult;
use std::time::Duration;

pub use client::{Kind, P300Client, P300Options};
pub use p300::{Controller, Mode, NaReason};
pub use sim::{ChamberFaults, Knob, P300Config, P300Controller, P300Handle, P300Sim, alarm_code};

/// What a chamber says about itself on connect.
#[derive(Debug, Clone, PartialEq)]
pub struct ChamberInfo {
    /// Make and controller, e.g. `ESPEC P300`.
    pub model: String,
    /// Firmware, as the controller reports it.
    pub firmware: String,
    /// Highest temperature the chamber is built for, degC.
    pub temp_max_c: f64,
}

/// One poll of the chamber.
#[derive(Debug, Clone, PartialEq)]
pub struct ChamberStatus {
    /// The chamber's own air sensor, degC.
    pub air_c: f64,
    /// The set point it controls to now (in a ramp: where the ramp is), degC.
    pub setpoint_c: f64,
    /// The high and low temperature alarm limits, degC.
    pub hi_limit_c: f64,
    pub lo_limit_c: f64,
    pub mode: Mode,
    /// Active alarm codes (the make's numbers); empty when none.
    pub alarms: Vec<u16>,
    /// The product sensor (a probe on the board), degC, when fitted.
    pub product_c: Option<f64>,
}

impl ChamberStatus {
    /// True while the chamber controls temperature (no alarm, running).
    pub fn controlling(&self) -> bool {
        self.alarms.is_empty() && matches!(self.mode, Mode::Constant | Mode::Run)
    }
}

/// What the station needs of a chamber. Every call is bounded by a timeout
/// and never retried; after a lost link every call fails with `LinkLost`.
#[async_trait]
pub trait Chamber: Send {
    /// Where the chamber is (`tcp://host:port` or the serial device).
    fn port(&self) -> &str;

    /// Identify the controller (and say so if another device answers).
    async fn connect(&mut self) -> DeviceResult<ChamberInfo>;

    async fn status(&mut self) -> DeviceResult<ChamberStatus>;

    /// Set the high and low temperature alarm limits, degC.
    async fn set_alarm_limits(&mut self, lo_c: f64, hi_c: f64) -> DeviceResult<()>;

    /// Control to `sp_c` and hold it (reached as fast as the chamber can).
    async fn hold(&mut self, sp_c: f64) -> DeviceResult<()>;

    /// Ramp linearly from `from_c` to `to_c` at no more than
    /// `rate_c_per_min`, then hold `to_c`. Returns the ramp's duration.
    async fn ramp(&mut self, from_c: f64, to_c: f64, rate_c_per_min: f64)
    -> DeviceResult<Duration>;

    /// Stop controlling (the chamber drifts back to the room).
    async fn standby(&mut self) -> DeviceResult<()>;

    /// The safe state on every way out of a run: hold `safe_sp_c` when one
    /// is configured, else standby.
    async fn make_safe(&mut self, safe_sp_c: Option<f64>) -> DeviceResult<()> {
        match safe_sp_c {
            Some(sp) => self.hold(sp).await,
            None => self.standby().await,
        }
    }
}
