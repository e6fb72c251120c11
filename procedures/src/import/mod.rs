//! Offline data: the public i2Nav IMU-Array raw recordings.
//!
//! See [`i2nav`]: read a recording directory, find its still and rotation
//! windows from the data alone, check them against a plan, build a
//! [`BoardDataset`](crate::dataset::BoardDataset) and solve it.

pub mod i2nav;

pub use i2nav::{ImportError, read_dir, solve_i2nav, solve_recording, write_dir};
