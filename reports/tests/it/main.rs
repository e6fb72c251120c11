//! The reports crate's one integration-test binary.

mod allan;
mod calfile;
mod export;
mod fixture;
mod report;
mod synth;
mod verify;
