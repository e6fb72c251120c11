//! Device adapters for the calibration station.
//!
//! - [`chamber`]: thermal chambers: the [`chamber::Chamber`] trait, the
//!   ESPEC P300 / SCP-220 client (TCP or RS-232) and its simulator;
//! - [`acutrol`]: the ACUTROL3000 client (ACL over TCP or RS-232) and its
//!   simulator;
//! - [`turntable`]: the RTC-3 rate-table client ([`turntable::Rtc3Client`],
//!   implementing [`procedures::device::Turntable`]) and its simulator;
//! - [`array`]: the IMU array link: the streaming frame decoder, the board
//!   client (implementing [`procedures::device::ArraySource`]) and the board
//!   simulator;
//! - [`transport`]: opening serial ports (with meaningful errors) and bridging
//!   them to async byte streams; pseudo-terminal pairs for tests and `station sim`;
//! - [`sim`]: what the two simulators share (the table's true motion, the
//!   SYNC line between them).

pub mod acutrol;
pub mod array;
pub mod chamber;
pub mod sim;
pub mod transport;
pub mod turntable;
