//! The reports crate's one integration-test binary.

mod allan;
mod calfile;
mod export;
mod fixture;
mod motion;
mod report;
mod temperature;
// The same exact test-data generator the fusion tests use (one copy).
#[path = "../../../procedures/tests/fusion_support/synth.rs"]
mod synth;
mod thermal;
mod thermal_fixture;
mod verify;
