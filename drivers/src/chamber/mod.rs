//! Thermal chambers: what every make does ([`Chamber`]), the ESPEC
//! P300 / SCP-220 controller and the Watlow F4T ([`f4t`], Modbus TCP).
//!
//! - [`plant`]: the simulated chamber's thermal physics and knob timeline,
//!   shared by every make's simulator;
//! - [`p300`]: the pure codec (command lines, replies, `NA:<reason>`);
//! - [`P300Client`] ([`client`]): implements [`Chamber`] over TCP (a
//!   serial-to-Ethernet adapter, port 10001) or RS-232 (9600 8N1);
//! - [`ChamberSim`] / [`ChamberHandle`] ([`served`]): the shell every
//!   make's simulator is served in (built, spawned on a stream or a
//!   localhost TCP port, its ground truth and knobs);
//! - [`P300Controller`] / [`P300Sim`] / [`P300Handle`] ([`sim`]): the
//!   simulated controller and chamber (air and board temperatures, alarms,
//!   the door), in-process or on a localhost TCP port, with fault knobs.
//!
//! The trait is the core's ([`procedures::device::Chamber`], beside
//! `Turntable`): the executor drives chambers by it. The wire details and what is
//! assumed where the public sources are silent: docs/chambers/espec-p300.md.

pub mod client;
pub mod f4t;
pub mod p300;
pub mod plant;
pub mod served;
pub mod sim;

pub use client::{Kind, P300Client, P300Options};
pub use f4t::{F4tClient, F4tConfig, F4tHandle, F4tOptions, F4tSim};
pub use p300::{Controller, Mode, NaReason};
pub use plant::Physics;
pub use procedures::device::{
    Chamber, ChamberAlarm, ChamberFault, ChamberInfo, ChamberMode, ChamberSnapshot,
};
pub use served::{ChamberHandle, ChamberSim, SimController};
pub use sim::{ChamberFaults, Knob, P300Config, P300Controller, P300Handle, P300Sim, alarm_code};

/// The P300's mode word by what it means.
pub fn mode_meaning(m: Mode) -> ChamberMode {
    match m {
        Mode::Off => ChamberMode::Off,
        Mode::Standby => ChamberMode::Standby,
        Mode::Constant => ChamberMode::Constant,
        Mode::Run => ChamberMode::Program,
    }
}

/// A P300 alarm code by what it means. The public sources list the codes,
/// not their meanings: this table is the one the chamber manual
/// (docs/chambers/espec-p300.md) states as assumed, and the simulator's.
pub fn alarm_meaning(code: u16) -> ChamberAlarm {
    let fault = match code {
        alarm_code::HIGH_LIMIT => ChamberFault::HighLimit,
        alarm_code::LOW_LIMIT => ChamberFault::LowLimit,
        alarm_code::DOOR => ChamberFault::DoorOpen,
        alarm_code::EQUIPMENT => ChamberFault::Equipment,
        c => ChamberFault::Other(format!(
            "P300 alarm code {c} (see the controller's alarm list)"
        )),
    };
    ChamberAlarm { fault, code }
}
