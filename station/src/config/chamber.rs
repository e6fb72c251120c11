//! `[chamber]`: the thermal chamber around the table, the makes of
//! controller the station drives, how it is reached, the temperatures and
//! ramp it allows and when a temperature point counts as reached
//! (`[chamber.soak]`), with the range checks serde cannot express.
//!
//! Must not: speak a controller's protocol (the drivers do) or know the
//! plan (`thermal` checks the plan against these limits).

use serde::{Deserialize, Serialize};

/// `[chamber]`: the thermal chamber around the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChamberConfig {
    /// The make of controller: `p300` or `scp220` (ESPEC), or `f4t`
    /// (Watlow, Modbus TCP).
    pub make: ChamberMake,
    /// `host:port` of the serial-to-Ethernet adapter (the port defaults to
    /// 10001), or of the F4T's Modbus TCP server (port 502 by default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host: Option<String>,
    /// Or the RS-232 port.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub port: Option<String>,
    /// RS-232 speed (8N1): 4800, 9600 (the controller's default) or 19200.
    #[serde(default = "default_chamber_baud")]
    pub baud: u32,
    /// The controller's RS-485 address, when on a bus (1..16).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rs485_address: Option<u8>,
    /// The temperatures a run may ask for (what the boards and the table
    /// tolerate), degC.
    #[serde(default = "default_chamber_min_c")]
    pub min_c: f64,
    #[serde(default = "default_chamber_max_c")]
    pub max_c: f64,
    /// Fastest set-point ramp, degC/min (limits the boards' thermal stress).
    #[serde(default = "default_chamber_ramp")]
    pub max_ramp_c_per_min: f64,
    /// Where the chamber goes on every way out of a run; none: standby.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub safe_setpoint_c: Option<f64>,
    /// The F4T's digital input its door switch is wired to (on while the
    /// door is open); unset: the station does not see the door.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub door_input: Option<DoorInput>,
    #[serde(default)]
    pub soak: SoakCriteria,
}

/// `[chamber] door_input = { module = M, point = P }`: an F4T I/O point
/// (module slot 1..6, point 1..6), read on while the door is open.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DoorInput {
    pub module: u8,
    pub point: u8,
}

fn default_chamber_baud() -> u32 {
    9600
}
fn default_chamber_min_c() -> f64 {
    -20.0
}
fn default_chamber_max_c() -> f64 {
    70.0
}
fn default_chamber_ramp() -> f64 {
    1.0
}

/// `[chamber.soak]`: when a temperature point counts as reached, judged
/// from the chips' own temperatures in the frames (not the chamber's sensor).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SoakCriteria {
    /// Every chip's temperature stays within this band, degC ...
    pub band_c: f64,
    /// ... for this long, s.
    pub stable_s: f64,
    /// Give up (and stop the run safely) after this long at a point, s.
    pub timeout_s: f64,
}

impl Default for SoakCriteria {
    fn default() -> Self {
        SoakCriteria {
            band_c: 0.2,
            stable_s: 300.0,
            timeout_s: 7200.0,
        }
    }
}

/// The makes of chamber controller the station drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ChamberMake {
    #[serde(rename = "p300")]
    P300,
    #[serde(rename = "scp220")]
    Scp220,
    /// Watlow F4T, over Modbus TCP.
    #[serde(rename = "f4t")]
    F4t,
}

impl ChamberMake {
    pub const NAMES: [&str; 3] = ["p300", "scp220", "f4t"];

    pub fn name(self) -> &'static str {
        match self {
            ChamberMake::P300 => "p300",
            ChamberMake::Scp220 => "scp220",
            ChamberMake::F4t => "f4t",
        }
    }

    /// The TCP port `host` means when it names none.
    pub fn default_tcp_port(self) -> u16 {
        match self {
            ChamberMake::P300 | ChamberMake::Scp220 => 10001,
            ChamberMake::F4t => 502,
        }
    }
}

impl std::str::FromStr for ChamberMake {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "p300" => Ok(ChamberMake::P300),
            "scp220" => Ok(ChamberMake::Scp220),
            "f4t" => Ok(ChamberMake::F4t),
            _ => Err(format!(
                "unknown chamber make '{s}' (known: {})",
                ChamberMake::NAMES.join(", ")
            )),
        }
    }
}

impl ChamberConfig {
    /// A chamber on the simulator's adapter at `addr` (`host:port`).
    pub fn simulated(make: ChamberMake, addr: &str) -> Self {
        ChamberConfig {
            make,
            host: Some(addr.to_string()),
            port: None,
            baud: default_chamber_baud(),
            rs485_address: None,
            min_c: default_chamber_min_c(),
            max_c: default_chamber_max_c(),
            max_ramp_c_per_min: default_chamber_ramp(),
            safe_setpoint_c: None,
            door_input: None,
            soak: SoakCriteria::default(),
        }
    }

    /// Range checks serde cannot express. Names the field.
    pub fn validate(&self) -> Result<(), String> {
        match (&self.host, &self.port) {
            (None, None) => {
                return Err(
                    "chamber: set chamber.host (\"host:port\" of the serial-to-Ethernet adapter) \
                     or chamber.port (the RS-232 port)"
                        .into(),
                );
            }
            (Some(_), Some(_)) => {
                return Err("chamber.host and chamber.port are both set: keep one".into());
            }
            (Some(h), None) if h.trim().is_empty() || h.contains(char::is_whitespace) => {
                return Err(format!(
                    "chamber.host = '{h}' is not host:port (e.g. \"192.168.53.20:10001\")"
                ));
            }
            _ => {}
        }
        if self.make == ChamberMake::F4t && self.port.is_some() {
            return Err(
                "chamber.port is set, but the station drives the Watlow F4T over Modbus TCP only: \
                 set chamber.host (\"host\", port 502 by default)"
                    .into(),
            );
        }
        if let Some(d) = self.door_input {
            if self.make != ChamberMake::F4t {
                return Err(format!(
                    "chamber.door_input is set, but the {} reports its door switch itself (an alarm): \
                     remove chamber.door_input (it names an F4T's digital input)",
                    self.make.name()
                ));
            }
            if !(1..=6).contains(&d.module) || !(1..=6).contains(&d.point) {
                return Err(format!(
                    "chamber.door_input = {{ module = {}, point = {} }}: the F4T's I/O points are \
                     module 1..6 (its slot), point 1..6: name the input the door switch is wired to",
                    d.module, d.point
                ));
            }
        }
        if ![4800, 9600, 19_200].contains(&self.baud) {
            return Err(format!(
                "chamber.baud = {} (the controller takes 4800, 9600 or 19200)",
                self.baud
            ));
        }
        if let Some(a) = self.rs485_address
            && !(1..=16).contains(&a)
        {
            return Err(format!("chamber.rs485_address = {a} is outside 1..16"));
        }
        let t = |v: f64| v.is_finite() && (-100.0..=200.0).contains(&v);
        if !t(self.min_c) || !t(self.max_c) || self.min_c >= self.max_c {
            return Err(format!(
                "chamber.min_c = {} and chamber.max_c = {}: need -100 <= min_c < max_c <= 200 degC",
                self.min_c, self.max_c
            ));
        }
        let r = self.max_ramp_c_per_min;
        if !(r.is_finite() && r > 0.0 && r <= 20.0) {
            return Err(format!(
                "chamber.max_ramp_c_per_min = {r} is outside (0, 20] degC/min"
            ));
        }
        if let Some(sp) = self.safe_setpoint_c
            && !(sp.is_finite() && (self.min_c..=self.max_c).contains(&sp))
        {
            return Err(format!(
                "chamber.safe_setpoint_c = {sp} is outside chamber.min_c..max_c ({}..{} degC)",
                self.min_c, self.max_c
            ));
        }
        let s = &self.soak;
        if !(s.band_c.is_finite() && s.band_c > 0.0 && s.band_c <= 5.0) {
            return Err(format!(
                "chamber.soak.band_c = {} is outside (0, 5] degC",
                s.band_c
            ));
        }
        if !(s.stable_s.is_finite() && (10.0..=7200.0).contains(&s.stable_s)) {
            return Err(format!(
                "chamber.soak.stable_s = {} is outside 10..7200 s",
                s.stable_s
            ));
        }
        if !(s.timeout_s.is_finite() && s.timeout_s > s.stable_s && s.timeout_s <= 86_400.0) {
            return Err(format!(
                "chamber.soak.timeout_s = {} must be longer than chamber.soak.stable_s ({} s) and at most 86400 s",
                s.timeout_s, s.stable_s
            ));
        }
        Ok(())
    }
}
