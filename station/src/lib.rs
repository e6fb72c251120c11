//! Station (in progress).
pub mod tui;
