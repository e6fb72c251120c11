//! The one sensor model of the station: what a chip's accelerometer or gyro
//! outputs for a true input, in board axes, physical units.
//!
//! ```text
//! meas = K u + b + dT (b_tc + s_tc o u) + G f,    dT = temp - t_ref
//! ```
//!
//! - `u` the true input (specific force m/s^2, or inertial rate deg/s);
//! - `K` (3x3, dimensionless) scale, cross-axis coupling and mounting;
//! - `b` the bias at the reference temperature `t_ref_c` (m/s^2 or deg/s);
//! - `b_tc` the bias temperature coefficient per axis (units of b per degC);
//! - `s_tc` the scale-factor temperature coefficient per axis (1/degC;
//!   `s_tc o u` is the element-wise product: axis i's scale moves by
//!   `s_tc[i] dT`);
//! - `G` the g-sensitivity (units of b per m/s^2 of specific force `f`; the
//!   gyro's, zero for the accelerometer).
//!
//! [`ModelKind::Linear`] is `K u + b` alone (the temperature part and G are
//! zero); [`ModelKind::Thermal`] the whole equation. The model is linear in
//! its parameters, so each output axis i has one regressor row
//! ([`SensorModel::regressor`]) against its nine parameters
//! `[K_i0, K_i1, K_i2, b_i, b_tc_i, s_tc_i, G_i0, G_i1, G_i2]`
//! ([`PARAMS`] names them with their units). The simulators
//! [`SensorModel::measure`]; fusion, verification and the exports
//! [`SensorModel::compensate`].

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Which sensor of a chip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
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

impl Sensor {
    /// Unit of the sensor's output and bias.
    pub fn unit(self) -> &'static str {
        match self {
            Sensor::Accel => "m/s^2",
            Sensor::Gyro => "deg/s",
        }
    }
}

/// The model a calibration holds (the calibration file's `model` tag).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// `meas = K u + b`.
    Linear,
    /// `meas = K u + b + dT (b_tc + s_tc o u) + G f`.
    Thermal,
}

impl std::fmt::Display for ModelKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ModelKind::Linear => "linear",
            ModelKind::Thermal => "thermal",
        })
    }
}

/// Parameters per output axis.
pub const N_PARAMS: usize = 9;

/// Name and unit of each of an axis' parameters (`{u}` is the sensor's unit).
pub const PARAMS: [(&str, &str); N_PARAMS] = [
    ("K_x", "1"),
    ("K_y", "1"),
    ("K_z", "1"),
    ("b", "{u}"),
    ("b_tc", "{u}/degC"),
    ("s_tc", "1/degC"),
    ("G_x", "{u}/(m/s^2)"),
    ("G_y", "{u}/(m/s^2)"),
    ("G_z", "{u}/(m/s^2)"),
];

/// Column ranges of the parameter groups in a row of [`PARAMS`].
pub mod col {
    pub const K: std::ops::Range<usize> = 0..3;
    pub const B: usize = 3;
    pub const B_TC: usize = 4;
    pub const S_TC: usize = 5;
    pub const G: std::ops::Range<usize> = 6..9;
}

/// One sensor's systematic errors (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModel {
    pub kind: ModelKind,
    /// Dimensionless.
    pub k: Matrix3<f64>,
    /// At `t_ref_c`; m/s^2 (accel) or deg/s (gyro).
    pub b: Vector3<f64>,
    /// Reference temperature of `b` and `k`, degC.
    pub t_ref_c: f64,
    /// Bias temperature coefficient, units of b per degC.
    pub b_tc: Vector3<f64>,
    /// Scale temperature coefficient per axis, 1/degC.
    pub s_tc: Vector3<f64>,
    /// g-sensitivity, units of b per m/s^2.
    pub g: Matrix3<f64>,
}

impl SensorModel {
    pub const IDEAL: SensorModel = SensorModel {
        kind: ModelKind::Linear,
        k: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        b: Vector3::new(0.0, 0.0, 0.0),
        t_ref_c: 25.0,
        b_tc: Vector3::new(0.0, 0.0, 0.0),
        s_tc: Vector3::new(0.0, 0.0, 0.0),
        g: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// The linear model `K u + b`.
    pub fn linear(k: Matrix3<f64>, b: Vector3<f64>) -> Self {
        SensorModel {
            k,
            b,
            ..Self::IDEAL
        }
    }

    /// `K u + b` only (the linear part; what the model is at `t_ref_c`
    /// without specific force).
    pub fn apply(&self, u: &Vector3<f64>) -> Vector3<f64> {
        self.k * u + self.b
    }

    /// K at temperature `temp_c`: `K + dT diag(s_tc)`.
    pub fn k_at(&self, temp_c: f64) -> Matrix3<f64> {
        let dt = temp_c - self.t_ref_c;
        self.k + Matrix3::from_diagonal(&(self.s_tc * dt))
    }

    /// b at temperature `temp_c`: `b + dT b_tc`.
    pub fn b_at(&self, temp_c: f64) -> Vector3<f64> {
        self.b + self.b_tc * (temp_c - self.t_ref_c)
    }

    /// The same model stated about another reference temperature.
    pub fn at_reference(&self, t_ref_c: f64) -> Self {
        SensorModel {
            k: self.k_at(t_ref_c),
            b: self.b_at(t_ref_c),
            t_ref_c,
            ..*self
        }
    }

    /// Truth to measurement: `u` the true input, `f_mps2` the specific force
    /// (for G), at die temperature `temp_c`.
    pub fn measure(&self, u: &Vector3<f64>, f_mps2: &Vector3<f64>, temp_c: f64) -> Vector3<f64> {
        let lin = self.k * u + self.b;
        if self.kind == ModelKind::Linear {
            return lin;
        }
        let dt = temp_c - self.t_ref_c;
        lin + (self.b_tc + self.s_tc.component_mul(u)) * dt + self.g * f_mps2
    }

    /// Measurement to truth: the `u` that [`SensorModel::measure`] maps to
    /// `meas`. `None` when K at that temperature cannot be inverted.
    pub fn compensate(
        &self,
        meas: &Vector3<f64>,
        f_mps2: &Vector3<f64>,
        temp_c: f64,
    ) -> Option<Vector3<f64>> {
        let (k, rhs) = match self.kind {
            ModelKind::Linear => (self.k, meas - self.b),
            ModelKind::Thermal => (
                self.k_at(temp_c),
                meas - self.b_at(temp_c) - self.g * f_mps2,
            ),
        };
        let inv = k.try_inverse()?;
        let u = inv * rhs;
        u.iter().all(|x| x.is_finite()).then_some(u)
    }

    /// Output axis `axis`'s regressor row at one instant: `meas[axis] =
    /// row . params(axis)`.
    pub fn regressor(
        axis: usize,
        u: &Vector3<f64>,
        f_mps2: &Vector3<f64>,
        dt_c: f64,
    ) -> [f64; N_PARAMS] {
        [
            u.x,
            u.y,
            u.z,
            1.0,
            dt_c,
            dt_c * u[axis],
            f_mps2.x,
            f_mps2.y,
            f_mps2.z,
        ]
    }

    /// Axis `axis`'s parameters in the order of [`PARAMS`].
    pub fn params(&self, axis: usize) -> [f64; N_PARAMS] {
        let i = axis;
        [
            self.k[(i, 0)],
            self.k[(i, 1)],
            self.k[(i, 2)],
            self.b[i],
            self.b_tc[i],
            self.s_tc[i],
            self.g[(i, 0)],
            self.g[(i, 1)],
            self.g[(i, 2)],
        ]
    }

    /// Set axis `axis`'s parameters (order of [`PARAMS`]).
    pub fn set_params(&mut self, axis: usize, p: &[f64; N_PARAMS]) {
        let i = axis;
        for j in 0..3 {
            self.k[(i, j)] = p[j];
            self.g[(i, j)] = p[6 + j];
        }
        self.b[i] = p[3];
        self.b_tc[i] = p[4];
        self.s_tc[i] = p[5];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> SensorModel {
        SensorModel {
            kind: ModelKind::Thermal,
            k: Matrix3::new(
                1.002, 0.01, -0.004, 0.003, 0.998, 0.012, -0.006, 0.002, 1.001,
            ),
            b: Vector3::new(0.3, -0.7, 0.2),
            t_ref_c: 27.0,
            b_tc: Vector3::new(0.005, -0.004, 0.006),
            s_tc: Vector3::new(30e-6, -20e-6, 45e-6),
            g: Matrix3::new(0.01, -0.002, 0.004, 0.003, 0.008, -0.01, 0.0, 0.006, -0.009),
        }
    }

    #[test]
    fn measure_then_compensate_is_the_identity() {
        let m = sample();
        let f = Vector3::new(1.0, -3.0, 9.2);
        for (u, t) in [
            (Vector3::new(10.0, -200.0, 33.0), 25.0),
            (Vector3::new(-0.01, 0.004, 0.002), 33.5),
            (Vector3::new(0.0, 0.0, 0.0), 27.0),
        ] {
            let meas = m.measure(&u, &f, t);
            let back = m.compensate(&meas, &f, t).unwrap();
            assert!((back - u).norm() < 1e-10 * (1.0 + u.norm()), "{back} {u}");
        }
        // The linear model ignores temperature and f.
        let lin = SensorModel {
            kind: ModelKind::Linear,
            ..m
        };
        assert_eq!(lin.measure(&f, &f, 99.0), m.apply(&f));
    }

    #[test]
    fn regressor_matches_finite_differences() {
        let m = sample();
        let u = Vector3::new(3.0, -9.0, 1.5);
        let f = Vector3::new(0.5, 9.7, -1.2);
        let t = 31.0;
        for axis in 0..3 {
            let row = SensorModel::regressor(axis, &u, &f, t - m.t_ref_c);
            let p0 = m.params(axis);
            // The model is linear in its parameters: the row dotted with the
            // parameters is the measurement.
            let dot: f64 = row.iter().zip(&p0).map(|(a, b)| a * b).sum();
            assert!((dot - m.measure(&u, &f, t)[axis]).abs() < 1e-12);
            for j in 0..N_PARAMS {
                let h = 1e-6;
                let mut p = p0;
                p[j] += h;
                let mut mp = m;
                mp.set_params(axis, &p);
                let d = (mp.measure(&u, &f, t)[axis] - m.measure(&u, &f, t)[axis]) / h;
                assert!(
                    (d - row[j]).abs() < 1e-6 * (1.0 + row[j].abs()),
                    "axis {axis} param {} {d} {}",
                    PARAMS[j].0,
                    row[j]
                );
            }
        }
    }

    #[test]
    fn restating_the_reference_keeps_the_model() {
        let m = sample();
        let r = m.at_reference(31.0);
        let (u, f) = (Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.0, 0.0, 9.8));
        assert!((m.measure(&u, &f, 29.0) - r.measure(&u, &f, 29.0)).norm() < 1e-12);
    }
}
