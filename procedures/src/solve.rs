//! Per-chip least-squares solvers (accelerometer six-position, gyro rate
//! with Earth-rate correction), their uncertainty, and the decomposition of K.

use nalgebra::{Matrix3, Vector3};

/// Which sensor of a chip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sensor {
    Accel,
    Gyro,
}

impl std::fmt::Display for Sensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Sensor::Accel => "accelerometer",
            Sensor::Gyro => "gyro",
        })
    }
}

/// K split into what people talk about. Sensitive axis i of the sensor is row
/// i of K (in board axes): its length is 1 + scale error, and the rotation
/// part of K's polar decomposition K = P C is the mounting misalignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decomposition {
    /// |row i| - 1, ppm.
    pub scale_ppm: Vector3<f64>,
    /// 90 deg minus the angle between sensitive axes (y,z), (z,x), (x,y), mrad.
    pub nonorthogonality_mrad: Vector3<f64>,
    /// Rotation vector of C (board to sensor), mrad.
    pub misalignment_mrad: Vector3<f64>,
}

/// One sensor's calibration: `meas = K * true + b` in board axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorCalibration {
    pub k: Matrix3<f64>,
    /// m/s^2 (accel) or deg/s (gyro).
    pub b: Vector3<f64>,
    /// 1-sigma of each element of K.
    pub k_sigma: Matrix3<f64>,
    /// 1-sigma of b, units of b.
    pub b_sigma: Vector3<f64>,
    /// RMS of the post-fit residuals per sample, units of b (per axis).
    pub residual_rms: Vector3<f64>,
    /// RMS of the residuals before calibration (K = I, b = 0), units of b.
    pub raw_residual_rms: Vector3<f64>,
    /// Condition number of the (column-scaled) design matrix.
    pub condition: f64,
    /// Number of equations used.
    pub observations: usize,
    pub decomposition: Decomposition,
}

/// A chip's calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChipCalibration {
    pub index: usize,
    pub accel: SensorCalibration,
    pub gyro: SensorCalibration,
}
