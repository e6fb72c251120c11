//! A small, exact test-data generator: a simulated 16-chip board
//! (`procedures::signal::ChipModel`, 1 kHz counts averaged to 200 Hz) on a
//! simulated three-axis table (`TableGeometry::motion`), producing
//! `BoardDataset` windows with their true inputs.
#![allow(dead_code)]

use nalgebra::{Matrix3, Vector3};
use procedures::board::{BoardGeometry, SignedAxis};
use procedures::dataset::{BoardDataset, ChipSeries, RotationWindow, SampleTruth, StillWindow};
use procedures::device::{ArrayConfig, LinkCounters};
use procedures::earth::Site;
use procedures::kinematics::{TableGeometry, TableState};
use procedures::rng::SimRng;
use procedures::sensor::SensorModel;
use procedures::signal::{ChipInput, ChipModel, ChipTruth, NoiseDensity, Spreads};
use procedures::solve::{ChipCalibration, Decomposition, Estimate, SensorCalibration};
use procedures::timeline::Purpose;

pub struct Synth {
    pub geometry: BoardGeometry,
    pub table: TableGeometry,
    pub site: Site,
    pub cfg: ArrayConfig,
    pub models: Vec<ChipModel>,
    /// Board clock of the next 1 kHz instant, us.
    pub t_us: u64,
    /// Every chip's die temperature, degC.
    pub temp_c: f64,
}

fn sensor_cal(k: Matrix3<f64>, b: Vector3<f64>, sigma: f64) -> SensorCalibration {
    SensorCalibration {
        k,
        b,
        k_sigma: Matrix3::repeat(sigma),
        b_sigma: Vector3::repeat(sigma * 10.0),
        model: SensorModel::linear(k, b),
        sigma: SensorModel::linear(Matrix3::repeat(sigma), Vector3::repeat(sigma * 10.0)),
        bias_tc: Estimate::LINEAR,
        scale_tc: Estimate::LINEAR,
        g: Estimate::LINEAR,
        residual_rms: Vector3::repeat(sigma * 100.0),
        raw_residual_rms: Vector3::repeat(sigma * 1e4),
        condition: 3.5,
        observations: 36,
        decomposition: Decomposition {
            scale_ppm: Vector3::new(
                k.row(0).norm() - 1.0,
                k.row(1).norm() - 1.0,
                k.row(2).norm() - 1.0,
            ) * 1e6,
            nonorthogonality_mrad: Vector3::zeros(),
            misalignment_mrad: Vector3::new(k[(2, 1)], k[(0, 2)], k[(1, 0)]) * 1e3,
        },
    }
}

impl Synth {
    pub fn new(seed: u64, noise: NoiseDensity) -> Self {
        let geometry = BoardGeometry::reference16();
        let mut rng = SimRng::new(seed);
        let models = geometry
            .chips
            .iter()
            .map(|c| {
                let truth = ChipTruth::draw(&mut rng, &Spreads::ICM20602);
                ChipModel::new(
                    truth,
                    noise,
                    c.axes,
                    seed.wrapping_mul(31).wrapping_add(c.index as u64),
                )
            })
            .collect();
        Synth {
            geometry,
            table: TableGeometry::standard(3),
            site: Site::REFERENCE,
            cfg: ArrayConfig::DEFAULT,
            models,
            t_us: 1_000_000,
            temp_c: 30.0,
        }
    }

    /// The exact calibration of chip `i` (what a perfect solver returns).
    pub fn truth_cal(&self, i: usize) -> ChipCalibration {
        let t = self.models[i].truth;
        ChipCalibration {
            index: i,
            accel: sensor_cal(t.accel.k, t.accel.b, 1e-5),
            gyro: sensor_cal(t.gyro.k, t.gyro.b, 2e-5),
            temperature: None,
        }
    }

    pub fn truth_cals(&self) -> Vec<Result<ChipCalibration, String>> {
        (0..self.models.len())
            .map(|i| Ok(self.truth_cal(i)))
            .collect()
    }

    /// Run `ms` 1 kHz instants with table state `state(t_s)` (t_s from the
    /// start of the segment), appending 200 Hz samples to `chips`. Returns the
    /// integral of the board's inertial rate over the segment, deg (board
    /// frame), by the midpoint rule at 0.1 ms.
    fn run(
        &mut self,
        ms: u64,
        chips: &mut [ChipSeries],
        state: &dyn Fn(f64) -> TableState,
    ) -> (Vector3<f64>, Vec<(u64, Vector3<f64>)>) {
        let per = (1000 / self.cfg.rate_hz) as u64;
        // A still segment: one motion for all of it (and a faster test).
        let s0 = state(0.0);
        let still =
            (s0.rate_dps == [0.0; 3] && s0.acc_dps2 == [0.0; 3] && state(ms as f64 * 1e-3) == s0)
                .then(|| self.table.motion(&s0, &self.site));
        let mut theta = Vector3::zeros();
        // The true angle of each output period, (period end, deg).
        let mut periods = Vec::new();
        let mut period_start = theta;
        for k in 0..ms {
            // The chip samples mid-millisecond, so the 200 Hz output times dt
            // is the midpoint rule of the true rate.
            let t_s = (k as f64 + 0.5) * 1e-3;
            let m = match still {
                Some(m) => m,
                None => self.table.motion(&state(t_s), &self.site),
            };
            if still.is_some() {
                theta += m.omega_ib_b_dps() * 1e-3;
            } else {
                for j in 0..10 {
                    let ts = k as f64 * 1e-3 + (j as f64 + 0.5) * 1e-4;
                    theta += self.table.motion(&state(ts), &self.site).omega_ib_b_dps() * 1e-4;
                }
            }
            for (i, model) in self.models.iter_mut().enumerate() {
                let input = ChipInput {
                    f_mps2: m.specific_force_at(&self.geometry.chips[i].pos_m),
                    omega_dps: m.omega_ib_b_dps(),
                    temp_c: self.temp_c,
                };
                model.sample_1khz(&input, &self.cfg);
            }
            self.t_us += 1000;
            if (k + 1) % per == 0 {
                periods.push((self.t_us, theta - period_start));
                period_start = theta;
                for (i, model) in self.models.iter_mut().enumerate() {
                    let dead = model.dead;
                    let raw = model.output(&self.cfg);
                    if dead {
                        chips[i].invalid += 1;
                        continue;
                    }
                    let p = self.cfg.to_physical(&raw);
                    let c = self.geometry.chips[i].axes.chip_to_board();
                    chips[i].t_us.push(self.t_us);
                    chips[i].accel_mps2.push(c * p.accel_mps2);
                    chips[i].gyro_dps.push(c * p.gyro_dps);
                    chips[i].temp_c.push(p.temp_c);
                }
            }
        }
        (theta, periods)
    }

    fn empty(&self) -> Vec<ChipSeries> {
        vec![ChipSeries::default(); self.models.len()]
    }

    /// A still window of `dwell_s` at table angles `angles_deg`.
    pub fn still(
        &mut self,
        name: &str,
        purpose: Purpose,
        angles_deg: [f64; 3],
        dwell_s: f64,
    ) -> StillWindow {
        let mut chips = self.empty();
        let t0_us = self.t_us;
        let s = TableState::at_rest(angles_deg);
        let m = self.table.motion(&s, &self.site);
        self.run((dwell_s * 1000.0) as u64, &mut chips, &|_| s);
        StillWindow {
            step: 0,
            name: name.into(),
            purpose,
            angles_deg,
            c_n_b: m.c_n_b,
            f_centre_b_mps2: m.f_centre_b,
            omega_b_dps: m.omega_ib_b_dps(),
            f_chip_b_mps2: self
                .geometry
                .chips
                .iter()
                .map(|c| m.specific_force_at(&c.pos_m))
                .collect(),
            t0_us,
            t1_us: self.t_us,
            chips,
            lost_frames: 0,
        }
    }

    /// A rotation of the board by `angle_deg` about `axis` at `rate_dps`
    /// (trapezoid profile with `acc_dps2`), 0.5 s still at both ends.
    pub fn rotation(
        &mut self,
        name: &str,
        purpose: Purpose,
        axis: SignedAxis,
        angle_deg: f64,
        rate_dps: f64,
        acc_dps2: f64,
    ) -> RotationWindow {
        let (angles, number, sign) = self.table.rotation_setup(axis).expect("rotation axis");
        let idx = number as usize - 1;
        let dist = angle_deg.abs();
        let dir = sign * angle_deg.signum();
        let t_acc = rate_dps / acc_dps2;
        assert!(
            dist >= rate_dps * t_acc,
            "test rotations have a constant-rate part"
        );
        let t_const = (dist - rate_dps * t_acc) / rate_dps;
        let still = 0.5;
        let t_move = 2.0 * t_acc + t_const;
        let total = 2.0 * still + t_move;
        let profile = move |t_s: f64| -> TableState {
            let mut s = TableState::at_rest(angles);
            let tm = (t_s - still).clamp(0.0, t_move);
            let (p, v, a) = if t_s < still || t_s > still + t_move {
                let p = if t_s < still { 0.0 } else { dist };
                (p, 0.0, 0.0)
            } else if tm < t_acc {
                (0.5 * acc_dps2 * tm * tm, acc_dps2 * tm, acc_dps2)
            } else if tm < t_acc + t_const {
                (
                    0.5 * rate_dps * t_acc + rate_dps * (tm - t_acc),
                    rate_dps,
                    0.0,
                )
            } else {
                let td = t_move - tm;
                (dist - 0.5 * acc_dps2 * td * td, acc_dps2 * td, -acc_dps2)
            };
            s.pos_deg[idx] += dir * p;
            s.rate_dps[idx] = dir * v;
            s.acc_dps2[idx] = dir * a;
            s
        };
        let mut chips = self.empty();
        let t0_us = self.t_us;
        let (theta, periods) = self.run((total * 1000.0).round() as u64, &mut chips, &profile);
        let c0 = (t0_us as f64 + (still + t_acc) * 1e6).ceil() as u64;
        let c1 = (t0_us as f64 + (still + t_acc + t_const) * 1e6).floor() as u64;
        let mid = profile(still + t_acc + 0.5 * t_const);
        let rate = self.table.motion(&mid, &self.site).omega_ib_b_dps();
        let earth = self
            .table
            .motion(&TableState::at_rest(angles), &self.site)
            .omega_ib_b_dps();
        let period_s = self.cfg.period_s();
        let sample_truth = periods
            .iter()
            .map(|(t_us, theta_deg)| SampleTruth {
                t_us: *t_us,
                theta_deg: *theta_deg,
                earth_deg: earth * period_s,
            })
            .collect();
        let earth = earth * total;
        RotationWindow {
            f_integral_chip_b: Vec::new(),
            step: 0,
            name: name.into(),
            purpose,
            board_axis: axis,
            board_angle_deg: angle_deg,
            rate_dps,
            theta_true_deg: theta,
            theta_earth_deg: earth,
            t0_us,
            t1_us: self.t_us,
            dt_s: self.cfg.period_s(),
            constant_rate: Some((c0, c1, rate)),
            chips,
            lost_frames: 0,
            sample_truth,
        }
    }

    pub fn dataset(
        &self,
        serial: &str,
        still: Vec<StillWindow>,
        rotations: Vec<RotationWindow>,
    ) -> BoardDataset {
        BoardDataset {
            serial: serial.into(),
            geometry: self.geometry.clone(),
            config: self.cfg,
            site: self.site,
            still,
            rotations,
            counters: LinkCounters::default(),
        }
    }

    /// Angles that put board `up` (unit, board frame) vertical, found by a
    /// coarse search on the three-axis table.
    pub fn pose_for(&self, up_b: Vector3<f64>) -> [f64; 3] {
        let up_b = up_b.normalize();
        let mut best = ([0.0; 3], f64::MAX);
        for a in -12..12 {
            for b in -12..12 {
                let ang = [a as f64 * 15.0, b as f64 * 15.0, 0.0];
                let c_t_b = self.table.c_t_b(&ang);
                let err = (c_t_b * up_b - Vector3::z()).norm();
                if err < best.1 {
                    best = (ang, err);
                }
            }
        }
        best.0
    }

    /// A verification drive: three tilted poses and two rotations.
    pub fn verify_drive(&mut self, dwell_s: f64) -> (Vec<StillWindow>, Vec<RotationWindow>) {
        let poses = [
            ("verify pose 1", Vector3::new(0.0, 1.0, 1.0)),
            ("verify pose 2", Vector3::new(1.0, 0.0, -1.0)),
            ("verify pose 3", Vector3::new(-0.5, 0.5, 0.7)),
        ];
        let still = poses
            .iter()
            .map(|(n, up)| {
                let ang = self.pose_for(*up);
                self.still(n, Purpose::Verify, ang, dwell_s)
            })
            .collect();
        let rotations = vec![
            self.rotation(
                "verify rotation +Z",
                Purpose::Verify,
                SignedAxis::PZ,
                360.0,
                90.0,
                180.0,
            ),
            self.rotation(
                "verify rotation -X",
                Purpose::Verify,
                SignedAxis::NX,
                180.0,
                90.0,
                180.0,
            ),
        ];
        (still, rotations)
    }
}
