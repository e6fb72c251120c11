//! Drivers (in progress).
