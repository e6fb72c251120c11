//! The calibration core of the IMU array station.
//!
//! - [`earth`]: local gravity and Earth rate at the [`earth::Site`];
//! - [`kinematics`]: exact rate-table kinematics ([`kinematics::TableGeometry`]);
//! - [`board`]: chip positions and axis maps ([`board::BoardGeometry`]);
//! - [`device`]: the [`device::Turntable`] and [`device::ArraySource`] traits
//!   the drivers implement, and the data they deliver;
//! - [`design`]: predicted accuracy of a plan and plans designed for a target;
//! - [`plan`]: calibration plans ([`plan::Plan`]) and their resolution into steps;
//! - [`exec`]: the step executor;
//! - [`plan::thermal`]: the calibration repeated at temperature points in a chamber;
//! - [`timeline`]: what the executor records;
//! - [`dataset`]: a board's data cut into still and rotation windows;
//! - [`solve`]: the per-chip least-squares solvers;
//! - [`fusion`]: compensation, size effect and averaging of the array;
//! - [`import`]: offline data (the public i2Nav IMU-Array format);
//! - [`profile`]: the table's rest-to-rest move ([`profile::Trapezoid`]), the one copy of its arithmetic;
//! - [`propagate`]: the attitude carried by the gyros (Earth rate taken out, tilt reset at rest);
//! - [`sensor`]: the one sensor model ([`sensor::SensorModel`]): measure, compensate, regressor;
//! - [`signal`]: the chips' measurement model and ground truth, for simulation;
//! - [`thermal`]: the thermal model: per parameter a polynomial in temperature
//!   fitted to calibrations at several temperature points ([`thermal::fit`]),
//!   per chip ([`thermal::fit_chip`], [`thermal::ChipThermal::models_at`]).
//!
//! Nothing here touches a serial port or a terminal, and nothing prints.

pub mod board;
pub mod dataset;
pub mod design;
pub mod device;
pub mod earth;
pub mod exec;
pub mod fusion;
pub mod import;
pub mod kinematics;
pub mod plan;
pub mod profile;
pub mod propagate;
pub mod rng;
pub mod sensor;
pub mod signal;
pub mod solve;
pub mod synth;
pub mod thermal;
pub mod timeline;
