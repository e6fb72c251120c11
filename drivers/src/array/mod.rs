//! The IMU array board's serial link (see the array-link manual).
//!
//! - [`codec`]: the CRC-16/IBM-3740, the frame encoder and the streaming
//!   [`codec::FrameDecoder`] (pure functions over bytes, no allocation per
//!   frame);
//! - [`client`]: [`client::ArrayClient`], the station's side of the link,
//!   implementing [`procedures::device::ArraySource`] over any async byte
//!   stream;
//! - [`sim`]: [`sim::SimBoard`], a simulated board that serves the protocol
//!   over any async byte stream, with seeded ground truth and fault knobs
//!   ([`sim::SimBoardFaults`], changeable at run time through a
//!   [`sim::SimBoardHandle`]).
//!
//! Where the manual is silent, this is what the board and the station do:
//!
//! - A SAMPLE frame carries 1 to 16 chips (a length of 24 bytes, no chip, is
//!   rejected as implausible); a REPLY payload may be empty.
//! - Every byte the decoder skips counts as one resync (garbage before a sync
//!   and the one byte skipped after each failed check alike); a failed CRC
//!   also counts one CRC failure.
//! - `seq` gaps: the host tells the decoder when it sends START to a stopped
//!   board; the first frame then counts `seq` lost frames (0 when it is 0),
//!   unless it simply continues the previous seq. A backward jump without a
//!   START is a board restart, counted apart, never as lost frames.
//! - A command waits 250 ms for its reply. After a timeout the client sends
//!   nothing for another 500 ms, so a late reply is counted as unexpected and
//!   never taken for the next command's.
//! - The board: `GEOM?` positions are printed with three decimals (mm), the
//!   numbers of `CONF?` in their shortest form (`gyro_lsb=16.4`,
//!   `accel_lsb=4096`); `PING` answers the board clock in ms; extra arguments
//!   to an argument-less command are `ERR 2 SYNTAX`; a chip index that is not
//!   a whole number 0..n-1 is `ERR 4`; a range check comes before `ERR 9 BUSY`
//!   (the turntable's precedence); SYNC IN pulses count while stopped too.

pub mod client;
pub mod codec;
pub mod sim;

pub use client::ArrayClient;
pub use codec::{Decoded, FrameDecoder};
pub use sim::{SimBoard, SimBoardConfig, SimBoardFaults, SimBoardHandle};
