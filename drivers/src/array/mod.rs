//! The IMU array board's serial link (see the array-link manual).
//!
//! - [`codec`]: the CRC-16/IBM-3740, the frame encoder and the streaming
//!   [`codec::FrameDecoder`] (pure functions over bytes);
//! - [`client`]: [`client::ArrayClient`], the station's side of the link,
//!   implementing [`procedures::device::ArraySource`] over any async byte
//!   stream;
//! - [`sim`]: [`sim::SimBoard`], a simulated board that serves the protocol
//!   over any async byte stream, with seeded ground truth and fault knobs.

pub mod client;
pub mod codec;
pub mod sim;

pub use client::ArrayClient;
pub use codec::{Decoded, FrameDecoder};
pub use sim::{SimBoard, SimBoardConfig, SimBoardFaults, SimBoardHandle};
