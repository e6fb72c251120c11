//! The ACUTROL3000 motion controller (Acutronic), driven in its Command
//! Language (ACL) over TCP (port 9878 of the real-time computer) or its
//! RS-232 converter, and a simulator written from the same manuals.
//!
//! - [`acl`]: the pure codec (program messages, response blocks, numbers,
//!   the command tree with abbreviations and tree traversal);
//! - [`AcutrolClient`] ([`client`]): implements
//!   [`procedures::device::Turntable`];
//! - [`AcutrolController`] / [`AcutrolSim`] / [`AcutrolHandle`] ([`sim`]):
//!   the simulated controller, in-process or on a localhost TCP port, with
//!   ground truth, the SYNC wiring to the boards and fault knobs.
//!
//! How each table operation maps to ACL, and what is assumed where the
//! manuals are silent: docs/tables/acutrol3000.md.

pub mod acl;
pub mod client;
pub mod sim;

pub use client::{AcutrolClient, AcutrolOptions, DEFAULT_TCP_PORT, Kind};
pub use sim::{
    AcutrolConfig, AcutrolController, AcutrolFaults, AcutrolHandle, AcutrolSim, FaultKind, Knob,
    ScheduledFault, When,
};
