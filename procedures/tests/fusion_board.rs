//! The array fused after compensation equals the truth within noise / sqrt(16).

#[path = "fusion_support/synth.rs"]
mod synth;

use nalgebra::Vector3;
use procedures::board::SignedAxis;
use procedures::fusion::{Compensator, FusionError, fuse_window};
use procedures::signal::NoiseDensity;
use procedures::timeline::Purpose;
use synth::Synth;

fn compensators(s: &Synth) -> Vec<Option<Compensator>> {
    (0..16)
        .map(|i| Some(Compensator::new(&s.truth_cal(i)).unwrap()))
        .collect()
}

fn mean(v: &[Vector3<f64>]) -> Vector3<f64> {
    v.iter().sum::<Vector3<f64>>() / v.len() as f64
}

fn sd(v: &[Vector3<f64>]) -> Vector3<f64> {
    let m = mean(v);
    (v.iter()
        .map(|x| (x - m).component_mul(&(x - m)))
        .sum::<Vector3<f64>>()
        / v.len() as f64)
        .map(f64::sqrt)
}

#[test]
fn fused_still_matches_truth_within_noise_over_sqrt_n() {
    let mut s = Synth::new(7, NoiseDensity::ICM20602);
    let angles = s.pose_for(Vector3::new(0.3, -0.5, 0.8));
    let w = s.still("tilted", Purpose::Verify, angles, 10.0);
    let fused = fuse_window(&w.chips, &s.geometry, &compensators(&s)).unwrap();
    assert_eq!(fused.len(), 2000);
    assert!(fused.chips_used.iter().all(|&n| n == 16));
    let (sa, sg) = NoiseDensity::ICM20602.output_sigma(&s.cfg);
    // Per-sample scatter of the fused output is the single chip's / 4.
    let fsd = sd(&fused.accel_mps2);
    let gsd = sd(&fused.gyro_dps);
    for k in 0..3 {
        assert!(
            (fsd[k] / (sa / 4.0) - 1.0).abs() < 0.1,
            "accel sd {fsd} vs {}",
            sa / 4.0
        );
        assert!(
            (gsd[k] / (sg / 4.0) - 1.0).abs() < 0.1,
            "gyro sd {gsd} vs {}",
            sg / 4.0
        );
    }
    // The mean equals the truth at the centre within 4 sigma of the mean.
    let n = fused.len() as f64;
    let ea = mean(&fused.accel_mps2) - w.f_centre_b_mps2;
    let eg = mean(&fused.gyro_dps) - w.omega_b_dps;
    assert!(ea.amax() < 4.0 * sa / 4.0 / n.sqrt(), "accel error {ea}");
    assert!(eg.amax() < 4.0 * sg / 4.0 / n.sqrt(), "gyro error {eg}");
    // Without compensation the average is off by the chips' biases.
    let raw: Vec<Option<Compensator>> = (0..16)
        .map(|i| {
            let mut c = s.truth_cal(i);
            c.accel.k = nalgebra::Matrix3::identity();
            c.accel.b = Vector3::zeros();
            Some(Compensator::new(&c).unwrap())
        })
        .collect();
    let unfused = fuse_window(&w.chips, &s.geometry, &raw).unwrap();
    assert!((mean(&unfused.accel_mps2) - w.f_centre_b_mps2).amax() > 10.0 * ea.amax());
}

#[test]
fn size_effect_is_removed_during_rotation() {
    // Noise-free chips: what is left is the kinematics alone.
    let mut s = Synth::new(11, NoiseDensity::NONE);
    let r = s.rotation("spin", Purpose::Verify, SignedAxis::PZ, 720.0, 360.0, 720.0);
    let comps = compensators(&s);
    let fused = fuse_window(&r.chips, &s.geometry, &comps).unwrap();
    let (c0, c1, rate) = r.constant_rate.unwrap();
    let g = s.site.gravity_mps2();
    // At 360 deg/s the centripetal term at the outer chips is
    // w^2 r = 39.5 * 0.025 = 1 m/s^2: without eq. 5 the average would still
    // cancel it by symmetry, so check a single chip too.
    let mut worst_fused = 0.0f64;
    let mut worst_single = 0.0f64;
    let corner = 15;
    let single = comps[corner].unwrap().series(&r.chips[corner]);
    for (k, t) in fused.t_us.iter().enumerate() {
        if *t < c0 + 20_000 || *t > c1 {
            continue;
        }
        // At constant rate about the vertical the centre feels gravity only.
        worst_fused = worst_fused.max((fused.accel_mps2[k].norm() - g).abs());
        let j = single.t_us.binary_search(t).unwrap();
        worst_single = worst_single.max((single.accel_mps2[j].norm() - g).abs());
    }
    assert!(
        worst_single > 0.05,
        "the corner chip feels the centripetal force: {worst_single}"
    );
    // Quantisation of the counts (2.4 mg) dominates what is left.
    assert!(worst_fused < 5e-3, "fused |f| - g = {worst_fused}");
    // The corner chip alone, moved to the centre by eq. 5, sees gravity only.
    let only_corner: Vec<Option<Compensator>> = (0..16)
        .map(|i| if i == corner { comps[i] } else { None })
        .collect();
    let moved = fuse_window(&r.chips, &s.geometry, &only_corner).unwrap();
    let worst_moved = moved
        .t_us
        .iter()
        .zip(&moved.accel_mps2)
        .filter(|(t, _)| **t >= c0 + 20_000 && **t <= c1)
        .map(|(_, f)| (f.norm() - g).abs())
        .fold(0.0, f64::max);
    assert!(
        worst_moved < 1e-2,
        "corner chip at the centre: |f| - g = {worst_moved}"
    );
    let mid = fused.t_us.iter().position(|t| *t >= (c0 + c1) / 2).unwrap();
    assert!(
        (fused.gyro_dps[mid] - rate).norm() < 0.02,
        "{} vs {rate}",
        fused.gyro_dps[mid]
    );
}

#[test]
fn excluded_and_missing_chips() {
    let mut s = Synth::new(3, NoiseDensity::ICM20602);
    s.models[4].dead = true;
    let w = s.still("flat", Purpose::Verify, [0.0; 3], 1.0);
    let mut comps = compensators(&s);
    comps[9] = None;
    let fused = fuse_window(&w.chips, &s.geometry, &comps).unwrap();
    // Chip 4 delivered nothing, chip 9 is excluded: 14 remain.
    assert!(fused.chips_used.iter().all(|&n| n == 14));
    // A chip that misses some samples: those instants average the others.
    let mut chips = w.chips.clone();
    chips[0].t_us.truncate(50);
    chips[0].accel_mps2.truncate(50);
    chips[0].gyro_dps.truncate(50);
    let fused = fuse_window(&chips, &s.geometry, &comps).unwrap();
    assert_eq!(fused.chips_used[10], 14);
    assert_eq!(fused.chips_used[100], 13);
    let none: Vec<Option<Compensator>> = vec![None; 16];
    assert_eq!(
        fuse_window(&w.chips, &s.geometry, &none),
        Err(FusionError::NoChips)
    );
}
