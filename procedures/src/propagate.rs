//! The attitude carried by the gyros: a board's C_n_b integrated sample
//! by sample from calibrated gyro readings, the Earth's turn taken out,
//! and the tilt reset a still run's accelerometers allow.
//!
//! Owns the one copy of that arithmetic, used by the importer (to find
//! each window's attitude from the data) and by the station (to check
//! that the table moved as commanded). It must not know where the
//! samples come from (files, captures), hold them, or decide what a
//! disagreement means.
//!
//! The step of every sample is C(k+1) = E C(k) R(w_k), E the NED frame's
//! turn with the Earth over dt (about w_ie_n, fixed), so C(k) = E^k P(k)
//! with P(k) = C(0) R(w_1)..R(w_k); and since E turns about w_ie_n,
//! C(k)^T w_ie_n = P(k)^T w_ie_n. One quaternion product per sample, the
//! Earth's turn once at the end.

use crate::board::SignedAxis;
use crate::earth::Site;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// A gyro calibration and a sample period: what turns readings into
/// attitude increments (`K^-1 (meas - b)`, rad per sample).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Propagation {
    /// Earth rate in NED, rad/s.
    w_ie_n: Vector3<f64>,
    /// Sample period, s.
    dt_s: f64,
    /// K^-1 dt, deg/s to rad per sample.
    scale: Matrix3<f64>,
    /// K^-1 b dt, rad per sample.
    bias: Vector3<f64>,
}

impl Propagation {
    /// Readings (deg/s) calibrated as `k_inv (meas - b_dps)`, one every
    /// `dt_s` seconds, at `site`.
    pub fn new(site: &Site, dt_s: f64, k_inv: &Matrix3<f64>, b_dps: &Vector3<f64>) -> Self {
        Propagation {
            w_ie_n: site.earth_rate_ned_radps(),
            dt_s,
            scale: k_inv * dt_s.to_radians(),
            bias: k_inv * b_dps * dt_s.to_radians(),
        }
    }

    /// Sample period, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Start carrying from attitude `c_n_b` (board to NED).
    pub fn start(&self, c_n_b: &Rotation3<f64>) -> Carrying {
        let p = UnitQuaternion::from_rotation_matrix(c_n_b);
        Carrying {
            prop: *self,
            e_prev: p.inverse_transform_vector(&self.w_ie_n),
            p,
            earth_sum: Vector3::zeros(),
            samples: 0,
        }
    }
}

/// An attitude being carried through gyro samples (see [`Propagation`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Carrying {
    prop: Propagation,
    /// P(k): the attitude without the Earth's turn.
    p: UnitQuaternion<f64>,
    /// Twice the trapezoid sum of the Earth rate in the board frame, rad/s.
    earth_sum: Vector3<f64>,
    e_prev: Vector3<f64>,
    samples: usize,
}

impl Carrying {
    /// One gyro reading, deg/s (the turn over one sample period).
    pub fn push(&mut self, gyro_dps: &Vector3<f64>) {
        let w = self.prop.scale * gyro_dps - self.prop.bias;
        self.p *= UnitQuaternion::from_scaled_axis(w);
        let e = self.p.inverse_transform_vector(&self.prop.w_ie_n);
        self.earth_sum += self.e_prev + e;
        self.e_prev = e;
        self.samples += 1;
    }

    /// Samples pushed so far.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// The attitude now, C_n_b (the Earth's turn over the samples applied).
    pub fn attitude(&self) -> Rotation3<f64> {
        let t = self.prop.dt_s * self.samples as f64;
        let turn = UnitQuaternion::from_scaled_axis(-self.prop.w_ie_n * t);
        (turn * self.p).to_rotation_matrix()
    }

    /// The Earth rate integrated in the board frame over the samples
    /// (trapezoid), rad.
    pub fn earth_integral_rad(&self) -> Vector3<f64> {
        self.earth_sum * (0.5 * self.prop.dt_s)
    }
}

/// The board axis the attitude `c_n_b` holds up (nearest to NED up).
pub fn up_axis(c_n_b: &Rotation3<f64>) -> SignedAxis {
    SignedAxis::nearest(&(c_n_b.inverse() * -Vector3::z()))
}

/// The tilt reset of a still run: `c_n_b` turned by the smallest rotation
/// that makes board axis `up` exactly vertical (up), its heading kept.
pub fn level(c_n_b: &Rotation3<f64>, up: SignedAxis) -> Rotation3<f64> {
    let tilt = Rotation3::rotation_between(&(c_n_b * up.vector()), &-Vector3::z())
        .unwrap_or_else(Rotation3::identity);
    tilt * c_n_b
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site() -> Site {
        Site::REFERENCE
    }

    #[test]
    fn still_board_stays_put_when_it_reads_the_earth_rate() {
        let s = site();
        let c0 = Rotation3::from_euler_angles(0.1, -0.2, 1.0);
        // A still board's gyros read the Earth rate in its own frame.
        let w_b_dps = (c0.inverse() * s.earth_rate_ned_radps()).map(f64::to_degrees);
        let prop = Propagation::new(&s, 0.01, &Matrix3::identity(), &Vector3::zeros());
        let mut c = prop.start(&c0);
        for _ in 0..100_000 {
            c.push(&w_b_dps);
        }
        // (The matrices compared, not their angle: acos near 0 loses
        // half the digits.)
        let off = (c.attitude().matrix() - c0.matrix()).norm();
        assert!(off < 1e-9, "{off}");
        let expect = w_b_dps.map(f64::to_radians) * 1000.0;
        assert!((c.earth_integral_rad() - expect).norm() < 1e-9);
    }

    #[test]
    fn a_turn_is_carried_and_a_bias_is_taken_out() {
        let s = site();
        let prop = Propagation::new(
            &s,
            0.01,
            &Matrix3::from_diagonal_element(0.5),
            &Vector3::new(0.0, 0.0, 2.0),
        );
        let c0 = Rotation3::identity();
        let mut c = prop.start(&c0);
        // Reads 2 (K = 2) * 90 deg/s + 2 deg/s bias about z for 1 s.
        for _ in 0..100 {
            c.push(&Vector3::new(0.0, 0.0, 182.0));
        }
        let expect = Rotation3::from_axis_angle(&Vector3::z_axis(), 90f64.to_radians());
        // Off by the Earth rate not read (0.01 deg over 1 s at most).
        assert!(c.attitude().angle_to(&expect).to_degrees() < 0.01);
        assert_eq!(up_axis(&c.attitude()), SignedAxis::NZ);
    }

    #[test]
    fn level_keeps_the_heading() {
        let tilted = Rotation3::from_euler_angles(0.01, -0.02, 0.7);
        let l = level(&tilted, SignedAxis::NZ);
        assert!((l * Vector3::z() - Vector3::z()).norm() < 1e-12);
        let x = l * Vector3::x();
        assert!((x.y.atan2(x.x) - 0.7).abs() < 1e-3);
    }
}
