//! The thermal chamber a thermal run drives, opened from `[chamber]`: a real
//! controller over TCP (its serial-to-Ethernet adapter, or an F4T's
//! Modbus TCP port) or RS-232, or the simulated rig's chamber of the
//! configured make in-process ([`SimChamber`], `chamber.host =
//! "sim:chamber"`), whose board temperature the simulated boards take.
//!
//! Must not: run steps or decide the chamber's safe state (the executor and
//! the session do); it only opens what the configuration names.

use crate::config::{ChamberConfig, ChamberMake};
use crate::hint::Hint;
use anyhow::{Result, anyhow};
use drivers::array::sim::ExternalTemperature;
use drivers::chamber::{
    F4tClient, F4tConfig, F4tHandle, F4tOptions, F4tSim, P300Client, P300Config, P300Handle,
    P300Options, P300Sim, Physics,
};
use procedures::device::Chamber;

/// The address of the simulated rig's in-process chamber.
pub const SIM_CHAMBER: &str = "sim:chamber";

/// How big the simulated chamber is (`--fault chamber=small|standard`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimChamberSize {
    /// The bench-top chamber of the make's simulator (the board about 7
    /// minutes behind the air).
    Standard,
    /// A small chamber with a light board (the board 90 s behind the air):
    /// a `--quick` thermal run soaks in minutes of simulated time.
    Small,
}

impl SimChamberSize {
    fn physics(self) -> Physics {
        match self {
            SimChamberSize::Standard => Physics::bench_top(),
            SimChamberSize::Small => Physics::small(),
        }
    }
}

/// A simulated chamber's timed knobs, in controller ms.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimChamberKnobs {
    /// The equipment alarm (P300: alarm 6; F4T: its limit controller trips).
    pub alarm_at_ms: Vec<u64>,
    /// The door open from the first time to the second.
    pub door_open: Vec<(u64, u64)>,
    pub hang_up_at_ms: Option<u64>,
    pub go_silent_at_ms: Option<u64>,
}

/// The simulated chamber `[chamber]` names, of a size, not yet serving.
pub enum SimChamber {
    P300(P300Sim),
    F4t(F4tSim),
}

/// A handle on the simulated rig's chamber, whatever its make.
#[derive(Clone)]
pub enum SimChamberHandle {
    P300(P300Handle),
    F4t(F4tHandle),
}

impl SimChamber {
    /// The make's simulator with the rig's size and knobs; an F4T has its
    /// door switch on `chamber.door_input` (none: the door is not wired,
    /// and a door knob is refused as one the station could not see).
    pub fn new(c: &ChamberConfig, size: SimChamberSize, knobs: SimChamberKnobs) -> Result<Self> {
        let physics = size.physics();
        Ok(match c.make {
            ChamberMake::P300 | ChamberMake::Scp220 => {
                let base = match c.make {
                    ChamberMake::Scp220 => P300Config::scp220(),
                    _ => P300Config::standard(),
                };
                let mut config = P300Config { physics, ..base };
                let f = &mut config.faults;
                let equipment = drivers::chamber::alarm_code::EQUIPMENT;
                f.alarms = knobs.alarm_at_ms.iter().map(|t| (*t, equipment)).collect();
                f.door_open = knobs.door_open;
                f.hang_up_at_ms = knobs.hang_up_at_ms;
                f.go_silent_at_ms = knobs.go_silent_at_ms;
                SimChamber::P300(P300Sim::new(config))
            }
            ChamberMake::F4t => {
                if !knobs.door_open.is_empty() && c.door_input.is_none() {
                    return Err(anyhow!(
                        "fault 'chamber-door@': the f4t sees its door only on a digital input: set [chamber] door_input = {{ module = 1, point = 1 }} (the simulated F4T wires its door switch there)"
                    ));
                }
                let mut config = F4tConfig {
                    physics,
                    door_io: c.door_input.map(|d| (d.module, d.point)),
                    ..F4tConfig::standard()
                };
                let limit = drivers::chamber::f4t::alarm_code::LIMIT_BASE
                    + config.limit_slot.unwrap_or(1) as u16;
                let f = &mut config.faults;
                f.alarms = knobs.alarm_at_ms.iter().map(|t| (*t, limit)).collect();
                f.door_open = knobs.door_open;
                f.hang_up_at_ms = knobs.hang_up_at_ms;
                f.go_silent_at_ms = knobs.go_silent_at_ms;
                SimChamber::F4t(F4tSim::new(config))
            }
        })
    }

    pub fn handle(&self) -> SimChamberHandle {
        match self {
            SimChamber::P300(s) => SimChamberHandle::P300(s.handle()),
            SimChamber::F4t(s) => SimChamberHandle::F4t(s.handle()),
        }
    }

    /// Serve it in-process and the driver that talks to it
    /// ([`SIM_CHAMBER`]), as `[chamber]` configures the driver.
    pub fn connect(&self, c: &ChamberConfig) -> Box<dyn Chamber> {
        let (host, dev) = tokio::io::duplex(1 << 16);
        match self {
            SimChamber::P300(s) => {
                s.spawn(dev);
                Box::new(P300Client::new(SIM_CHAMBER.into(), host, p300_options(c)))
            }
            SimChamber::F4t(s) => {
                s.spawn(dev);
                Box::new(F4tClient::new(SIM_CHAMBER.into(), host, f4t_options(c)))
            }
        }
    }
}

impl SimChamberHandle {
    /// The board simulators' temperature source: this chamber's board.
    pub fn board_temperature(&self) -> ExternalTemperature {
        match self {
            SimChamberHandle::P300(h) => h.board_temperature(),
            SimChamberHandle::F4t(h) => h.board_temperature(),
        }
    }
    /// True board temperature now, degC.
    pub fn board_c(&self) -> f64 {
        match self {
            SimChamberHandle::P300(h) => h.board_c(),
            SimChamberHandle::F4t(h) => h.board_c(),
        }
    }
    /// Safe: not heating or cooling to anything but the room.
    pub fn safe(&self) -> bool {
        match self {
            SimChamberHandle::P300(h) => h.safe(),
            SimChamberHandle::F4t(h) => h.safe(),
        }
    }
    pub fn open_door(&self) {
        match self {
            SimChamberHandle::P300(h) => h.open_door(),
            SimChamberHandle::F4t(h) => h.open_door(),
        }
    }
    pub fn close_door(&self) {
        match self {
            SimChamberHandle::P300(h) => h.close_door(),
            SimChamberHandle::F4t(h) => h.close_door(),
        }
    }
    /// The P300's handle, on a P300 or SCP-220 rig.
    pub fn p300(&self) -> Option<&P300Handle> {
        match self {
            SimChamberHandle::P300(h) => Some(h),
            SimChamberHandle::F4t(_) => None,
        }
    }
    /// The F4T's handle, on an F4T rig.
    pub fn f4t(&self) -> Option<&F4tHandle> {
        match self {
            SimChamberHandle::F4t(h) => Some(h),
            SimChamberHandle::P300(_) => None,
        }
    }
}

fn p300_options(c: &ChamberConfig) -> P300Options {
    P300Options {
        address: c.rs485_address,
        ..P300Options::default()
    }
}

fn f4t_options(c: &ChamberConfig) -> F4tOptions {
    F4tOptions {
        door_io: c.door_input.map(|d| (d.module, d.point)),
        ..F4tOptions::default()
    }
}

/// The real chamber `[chamber]` names (inside the runtime; every wait
/// bounded by the driver's timeouts).
pub async fn open_real(c: &ChamberConfig) -> Result<Box<dyn Chamber>> {
    if c.make == ChamberMake::F4t {
        return open_f4t(c).await;
    }
    let opts = p300_options(c);
    let client = match (&c.host, &c.port) {
        (Some(host), _) => P300Client::connect_tcp(host, opts).await.map_err(|e| {
            anyhow!("{e}").context(format!(
                "connecting to the {} chamber at {host} (chamber.host); hint: {}",
                c.make.name(),
                e.hint()
            ))
        })?,
        (None, Some(port)) => P300Client::open_serial(port, c.baud, opts).map_err(|e| {
            anyhow!("{e}").context(format!(
                "opening the {} chamber's port '{port}' (chamber.port); hint: {}",
                c.make.name(),
                e.hint()
            ))
        })?,
        (None, None) => {
            return Err(anyhow!(
                "chamber: set chamber.host or chamber.port (see the README, 'A thermal chamber')"
            ));
        }
    };
    Ok(Box::new(client))
}

/// A Watlow F4T over Modbus TCP (`chamber.host`; the configuration refuses
/// `chamber.port` for it).
async fn open_f4t(c: &ChamberConfig) -> Result<Box<dyn Chamber>> {
    let Some(host) = &c.host else {
        return Err(anyhow!(
            "chamber: the f4t is reached over Modbus TCP: set chamber.host (see docs/chambers/watlow-f4t.md)"
        ));
    };
    let door = match c.door_input {
        Some(d) => format!(
            ", its door on module {} point {} (chamber.door_input)",
            d.module, d.point
        ),
        None => String::new(),
    };
    let client = F4tClient::connect_tcp(host, f4t_options(c))
        .await
        .map_err(|e| {
            anyhow!("{e}").context(format!(
                "connecting to the f4t chamber at {host} (chamber.host){door}; hint: {}",
                e.hint()
            ))
        })?;
    Ok(Box::new(client))
}
