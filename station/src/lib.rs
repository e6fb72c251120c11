//! Station (in progress).
