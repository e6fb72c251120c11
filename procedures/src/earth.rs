//! The Earth at the station: local normal gravity and the Earth's rotation,
//! both in the local navigation frame NED (x north, y east, z down).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Earth rotation rate, rad/s (WGS-84).
pub const EARTH_RATE_RADPS: f64 = 7.292115e-5;
/// Standard gravity, m/s^2: the unit of the accelerometers' nominal scale only.
pub const STANDARD_GRAVITY_MPS2: f64 = 9.80665;

// WGS-84 constants for Somigliana's closed formula and the free-air term.
const WGS84_A_M: f64 = 6_378_137.0;
const WGS84_F: f64 = 1.0 / 298.257_223_563;
const WGS84_GAMMA_E: f64 = 9.780_325_335_9;
const WGS84_K: f64 = 0.001_931_852_652_41;
const WGS84_E2: f64 = 0.006_694_379_990_14;
const WGS84_M: f64 = 0.003_449_786_506_84;

/// WGS-84 normal gravity (Somigliana) at geodetic latitude `latitude_deg` and
/// ellipsoidal height `height_m`, in m/s^2, with the second-order free-air
/// height correction.
pub fn normal_gravity_mps2(latitude_deg: f64, height_m: f64) -> f64 {
    let s2 = latitude_deg.to_radians().sin().powi(2);
    let g0 = WGS84_GAMMA_E * (1.0 + WGS84_K * s2) / (1.0 - WGS84_E2 * s2).sqrt();
    let h = height_m;
    g0 * (1.0 - 2.0 / WGS84_A_M * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) * h
        + 3.0 / (WGS84_A_M * WGS84_A_M) * h * h)
}

/// Where the station stands.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Site {
    /// Geodetic latitude, degrees north.
    pub latitude_deg: f64,
    /// Ellipsoidal height, metres.
    #[serde(default)]
    pub height_m: f64,
    /// Local gravity measured for the site, m/s^2; overrides the normal-gravity formula.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gravity_mps2: Option<f64>,
}

impl Site {
    /// The reference site of the published data set (Wuhan, 30.53 deg N) with
    /// its surveyed gravity.
    pub const REFERENCE: Site = Site {
        latitude_deg: 30.53,
        height_m: 0.0,
        gravity_mps2: Some(9.793_590_057_472_61),
    };

    /// Local gravity magnitude used for the calibration, m/s^2.
    pub fn gravity_mps2(&self) -> f64 {
        self.gravity_mps2
            .unwrap_or_else(|| normal_gravity_mps2(self.latitude_deg, self.height_m))
    }

    /// Earth rotation rate vector in NED, rad/s: Omega (cos phi, 0, -sin phi).
    pub fn earth_rate_ned_radps(&self) -> Vector3<f64> {
        let phi = self.latitude_deg.to_radians();
        Vector3::new(
            EARTH_RATE_RADPS * phi.cos(),
            0.0,
            -EARTH_RATE_RADPS * phi.sin(),
        )
    }

    /// Specific force sensed by an accelerometer at rest, in NED, m/s^2
    /// (points up: the reaction to gravity).
    pub fn rest_specific_force_ned_mps2(&self) -> Vector3<f64> {
        Vector3::new(0.0, 0.0, -self.gravity_mps2())
    }

    /// Check the numbers are physical; names the bad field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.latitude_deg.is_finite() && (-90.0..=90.0).contains(&self.latitude_deg)) {
            return Err(format!(
                "site.latitude_deg = {} is outside -90..90",
                self.latitude_deg
            ));
        }
        if !(self.height_m.is_finite() && (-500.0..=10_000.0).contains(&self.height_m)) {
            return Err(format!(
                "site.height_m = {} is outside -500..10000 m",
                self.height_m
            ));
        }
        if let Some(g) = self.gravity_mps2
            && !(g.is_finite() && (9.7..=9.9).contains(&g))
        {
            return Err(format!(
                "site.gravity_mps2 = {g} is not a plausible local gravity (9.7..9.9 m/s^2)"
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_gravity_at_equator_and_poles() {
        // Somigliana's formula reproduces the defining WGS-84 values.
        assert!((normal_gravity_mps2(0.0, 0.0) - 9.780_325_335_9).abs() < 1e-9);
        assert!((normal_gravity_mps2(90.0, 0.0) - 9.832_184_937_8).abs() < 1e-7);
        assert!((normal_gravity_mps2(-90.0, 0.0) - 9.832_184_937_8).abs() < 1e-7);
        // Free-air gradient is about -3.086e-6 s^-2 near the ground.
        let dg = normal_gravity_mps2(45.0, 100.0) - normal_gravity_mps2(45.0, 0.0);
        assert!((dg / 100.0 + 3.086e-6).abs() < 0.01e-6, "{dg}");
    }

    #[test]
    fn reference_site_gravity_is_the_configured_value() {
        assert_eq!(Site::REFERENCE.gravity_mps2(), 9.793_590_057_472_61);
        // The formula at that latitude is within 1 mGal-ish of the survey.
        let formula = normal_gravity_mps2(30.53, 0.0);
        assert!((formula - 9.793_590_057_472_61).abs() < 2e-3, "{formula}");
    }

    #[test]
    fn earth_rate_components() {
        let s = Site {
            latitude_deg: 30.0,
            height_m: 0.0,
            gravity_mps2: None,
        };
        let w = s.earth_rate_ned_radps();
        assert!((w.x - EARTH_RATE_RADPS * 3f64.sqrt() / 2.0).abs() < 1e-15);
        assert_eq!(w.y, 0.0);
        assert!((w.z + EARTH_RATE_RADPS * 0.5).abs() < 1e-15);
        // 15.04 deg/h in total.
        let dph = w.norm().to_degrees() * 3600.0;
        assert!((dph - 15.041).abs() < 1e-3, "{dph}");
        let pole = Site {
            latitude_deg: 90.0,
            ..s
        }
        .earth_rate_ned_radps();
        assert!(pole.x.abs() < 1e-18 && (pole.z + EARTH_RATE_RADPS).abs() < 1e-18);
    }
}
