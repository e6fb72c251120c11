//! A thermal calibration of the shared fixture's board: every chip drawn
//! like a real one (the realistic spreads' temperature coefficients and G,
//! plus a second-order bias term of realistic size), "calibrated" at the
//! six default temperature points as a solver would (the truth there plus
//! noise of each parameter's 1-sigma), fitted per chip, and assembled into
//! a schema version 3 file.

use crate::fixture::{DEAD, fixture, meta};
use nalgebra::{Matrix3, Vector3};
use procedures::rng::SimRng;
use procedures::sensor::{ModelKind, Sensor, SensorModel};
use procedures::signal::{ChipTruth, Spreads};
use procedures::solve::{ChipCalibration, Estimate, SensorCalibration, TempRange, decompose};
use procedures::thermal::{ChipPoint, FitOptions, Param, fit_chip};
use reports::calfile::{CalibrationFile, ThermalChip, ThermalSection};
use std::sync::OnceLock;

pub const TEMPS: [f64; 6] = [-10.0, 5.0, 20.0, 35.0, 50.0, 65.0];

/// A chip's truth: the realistic linear-in-temperature model and a
/// second-order bias term per axis (units of b per degC^2 about the truth's
/// reference).
#[derive(Debug, Clone, Copy)]
pub struct ThermalTruth {
    pub chip: ChipTruth,
    pub accel_q: Vector3<f64>,
    pub gyro_q: Vector3<f64>,
}

impl ThermalTruth {
    /// The sensor's exact model at `t_c` (stated there).
    pub fn at(&self, sensor: Sensor, t_c: f64) -> SensorModel {
        let (m, q) = match sensor {
            Sensor::Accel => (self.chip.accel, self.accel_q),
            Sensor::Gyro => (self.chip.gyro, self.gyro_q),
        };
        let d = t_c - m.t_ref_c;
        let mut at = m.at_reference(t_c);
        at.b += q * d * d;
        at.b_tc += q * 2.0 * d;
        at
    }
}

pub struct ThermalFixture {
    pub truth: Vec<ThermalTruth>,
    pub chips: Vec<Result<ThermalChip, String>>,
    pub file: CalibrationFile,
}

fn sensor_cal(
    truth: &SensorModel,
    sensor: Sensor,
    rng: &mut SimRng,
    t_ref_c: f64,
) -> SensorCalibration {
    // Per-point 1-sigmas as the solver reaches them on a thermal subset.
    let (sk, sb, sbtc, sg) = match sensor {
        Sensor::Accel => (30e-6, 3e-4, 2e-4, 0.0),
        Sensor::Gyro => (60e-6, 1e-3, 1e-3, 2e-4),
    };
    let sigma = SensorModel {
        kind: ModelKind::Thermal,
        k: Matrix3::repeat(sk),
        b: Vector3::repeat(sb),
        t_ref_c,
        b_tc: Vector3::repeat(sbtc),
        s_tc: Vector3::repeat(5e-6),
        g: Matrix3::repeat(sg),
    };
    let mut model = *truth;
    for p in Param::all() {
        let v = p.get(truth) + p.get(&sigma) * rng.normal();
        p.set(&mut model, v);
    }
    let model = model.at_reference(t_ref_c);
    let g = if sensor == Sensor::Gyro {
        Estimate::Estimated
    } else {
        Estimate::NotEstimated(procedures::solve::NotEstimated::NotInModel)
    };
    SensorCalibration {
        k: model.k,
        b: model.b,
        k_sigma: sigma.k,
        b_sigma: sigma.b,
        model,
        sigma,
        bias_tc: Estimate::Estimated,
        scale_tc: Estimate::WithPrior,
        g,
        residual_rms: Vector3::repeat(sb * 20.0),
        raw_residual_rms: Vector3::repeat(sb * 2e3),
        condition: 4.0,
        observations: 1200,
        decomposition: decompose(&model.k),
    }
}

/// Chip `index`'s point at `t_c` (its samples' mean `t_c + 0.05`).
pub fn point(truth: &ThermalTruth, index: usize, t_c: f64, rng: &mut SimRng) -> ChipPoint {
    let mean = t_c + 0.05;
    ChipPoint {
        temp_c: mean,
        cal: ChipCalibration {
            index,
            accel: sensor_cal(&truth.at(Sensor::Accel, t_c), Sensor::Accel, rng, mean),
            gyro: sensor_cal(&truth.at(Sensor::Gyro, t_c), Sensor::Gyro, rng, mean),
            temperature: Some(TempRange {
                mean_c: mean,
                min_c: t_c - 0.1,
                max_c: t_c + 0.2,
            }),
        },
    }
}

pub fn thermal_fixture() -> &'static ThermalFixture {
    static F: OnceLock<ThermalFixture> = OnceLock::new();
    F.get_or_init(|| {
        let base = fixture();
        let mut rng = SimRng::new(2026);
        let truth: Vec<ThermalTruth> = (0..base.ds.geometry.len())
            .map(|_| {
                let chip = ChipTruth::draw(&mut rng, &Spreads::ICM20602_REAL);
                // About 1 % of the linear coefficient per degC.
                let accel_q = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 1.5e-5;
                let gyro_q = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 5e-5;
                ThermalTruth {
                    chip,
                    accel_q,
                    gyro_q,
                }
            })
            .collect();
        let chips: Vec<Result<ThermalChip, String>> = truth
            .iter()
            .enumerate()
            .map(|(i, t)| {
                if i == DEAD {
                    return Err(
                        "chip 4 delivered no valid sample (chip_ok clear in every frame)"
                            .to_string(),
                    );
                }
                let points: Vec<ChipPoint> =
                    TEMPS.iter().map(|&tc| point(t, i, tc, &mut rng)).collect();
                let thermal =
                    fit_chip(&points, &FitOptions::default()).map_err(|e| e.to_string())?;
                Ok(ThermalChip { thermal, points })
            })
            .collect();
        let file = CalibrationFile::assemble_thermal(
            meta("2026-12-13T09:35:53Z"),
            &base.ds.geometry,
            &chips,
            &base.verification,
            ThermalSection::new(&TEMPS, &FitOptions::default()),
        )
        .expect("assemble a thermal file");
        ThermalFixture { truth, chips, file }
    })
}
