use crate::fixture::{DEAD, fixture};
use crate::synth::Synth;
use nalgebra::Vector3;
use procedures::fusion::{Compensator, fuse_window};
use procedures::signal::NoiseDensity;
use procedures::timeline::Purpose;
use reports::verify::{VerifyLimits, VerifyStream, verify_board, white_noise_per_sample};

#[test]
fn exact_calibration_passes_every_chip_but_the_dead_one() {
    let v = &fixture().verification;
    for c in &v.chips {
        if c.index == Some(DEAD) {
            assert!(!c.verdict.pass);
            assert_eq!(
                c.verdict.failures,
                vec![
                    "chip 4: calibration failed: chip 4 delivered no valid sample (chip_ok clear in every frame)"
                ]
            );
            continue;
        }
        assert!(c.verdict.pass, "{:?}", c.verdict.failures);
        assert_eq!(c.poses.len(), 3);
        assert_eq!(c.rotations.len(), 2);
        // Far inside the limits: noise-limited numbers.
        assert!(c.worst.accel_magnitude_mg < 0.3, "{:?}", c.worst);
        assert!(c.worst.accel_direction_mrad < 0.3, "{:?}", c.worst);
        assert!(c.worst.gyro_bias_dps < 0.01, "{:?}", c.worst);
        assert!(c.worst.gyro_angle_mrad < 0.5, "{:?}", c.worst);
        assert!(c.worst.gyro_rate_ppm < 500.0, "{:?}", c.worst);
    }
    let a = v.array.as_ref().unwrap();
    assert!(a.verdict.pass, "{:?}", a.verdict.failures);
    // The array beats the mean single chip.
    let mean_angle: f64 = v
        .chips
        .iter()
        .filter(|c| c.index != Some(DEAD))
        .map(|c| c.worst.gyro_angle_mrad)
        .sum::<f64>()
        / 15.0;
    assert!(
        a.worst.gyro_angle_mrad < mean_angle,
        "{} vs {mean_angle}",
        a.worst.gyro_angle_mrad
    );
    // Only the dead chip fails the board.
    assert_eq!(v.verdict.failures.len(), 1, "{:?}", v.verdict.failures);
    assert!(!v.verdict.pass);
}

#[test]
fn array_noise_ratio_is_near_sqrt_n() {
    let n = fixture().verification.noise.unwrap();
    assert_eq!(n.chips, 15);
    assert!((n.ideal_ratio - 15f64.sqrt()).abs() < 1e-12);
    assert!((n.required_ratio - 3.3 * 15f64.sqrt() / 4.0).abs() < 1e-12);
    for r in [n.accel_ratio, n.gyro_ratio] {
        assert!(r > 0.9 * n.ideal_ratio && r < 1.1 * n.ideal_ratio, "{n:?}");
    }
    // The single chip's per-sample white noise is the datasheet density's.
    let (sa, sg) = NoiseDensity::ICM20602.output_sigma(&fixture().ds.config);
    assert!(
        (n.single_accel_mps2 / sa - 1.0).abs() < 0.1,
        "{} vs {sa}",
        n.single_accel_mps2
    );
    assert!(
        (n.single_gyro_dps / sg - 1.0).abs() < 0.1,
        "{} vs {sg}",
        n.single_gyro_dps
    );
}

#[test]
fn wrong_calibrations_fail_and_are_named() {
    let f = fixture();
    let mut cals = f.cals.clone();
    // Chip 5: gyro z scale 0.3 % off; chip 9: accelerometer bias 5 mg off in x;
    // chip 11: gyro bias 0.1 deg/s off in y.
    cals[5].as_mut().unwrap().gyro.k[(2, 2)] *= 1.003;
    cals[9].as_mut().unwrap().accel.b.x += 5.0 * reports::MG_MPS2;
    cals[11].as_mut().unwrap().gyro.b.y += 0.1;
    let v = verify_board(&f.ds, &cals, &VerifyLimits::default());
    let failed: Vec<usize> = v
        .chips
        .iter()
        .filter(|c| !c.verdict.pass)
        .map(|c| c.index.unwrap())
        .collect();
    assert_eq!(failed, vec![DEAD, 5, 9, 11]);
    // Seeded simulation: the numbers are reproducible.
    insta::assert_snapshot!("verdict_failures", v.verdict.failures.join("\n"));
    assert!(
        v.verdict
            .failures
            .iter()
            .any(|l| l.starts_with("chip 5: gyro rate error"))
    );
    assert!(
        v.verdict
            .failures
            .iter()
            .any(|l| l.starts_with("chip 5: gyro angle error"))
    );
    assert!(
        v.verdict
            .failures
            .iter()
            .any(|l| l.starts_with("chip 9: accelerometer magnitude error")
                || l.starts_with("chip 9: accelerometer direction error"))
    );
    assert!(
        v.verdict
            .failures
            .iter()
            .any(|l| l.starts_with("chip 11: residual gyro bias"))
    );
}

#[test]
fn shared_noise_fails_the_array_noise_check() {
    // Every chip reports chip 0's samples: the "array" is one chip 16 times.
    let f = fixture();
    let mut ds = f.ds.clone();
    for w in &mut ds.still {
        let c0 = w.chips[0].clone();
        w.chips.iter_mut().for_each(|c| *c = c0.clone());
    }
    let cals: Vec<Result<_, String>> = (0..16)
        .map(|i| {
            let mut c = f.cals[0].clone().unwrap();
            c.index = i;
            Ok(c)
        })
        .collect();
    let v = verify_board(&ds, &cals, &VerifyLimits::default());
    let n = v.noise.unwrap();
    // (The accelerometers differ by the size-effect term only.)
    assert!(
        (n.gyro_ratio - 1.0).abs() < 1e-9 && (n.accel_ratio - 1.0).abs() < 1e-3,
        "{n:?}"
    );
    let lines: Vec<&String> = v
        .verdict
        .failures
        .iter()
        .filter(|l| l.contains("noise ratio"))
        .collect();
    assert_eq!(lines.len(), 2, "{:?}", v.verdict.failures);
    assert_eq!(
        lines[0],
        "array: accelerometer noise ratio 1.00 is below the limit of 3.30 for 16 chips (ideal 4.00)"
    );
}

#[test]
fn no_verification_windows_fails_the_board() {
    let s = Synth::new(1, NoiseDensity::ICM20602);
    let ds = s.dataset("A16-1", Vec::new(), Vec::new());
    let v = verify_board(&ds, &s.truth_cals(), &VerifyLimits::default());
    assert!(!v.verdict.pass);
    assert!(
        v.verdict.failures[0].contains("no verification windows"),
        "{:?}",
        v.verdict.failures
    );
}

#[test]
fn limits_have_documented_defaults_and_are_strict() {
    let l: VerifyLimits = toml::from_str("").unwrap();
    assert_eq!(l, VerifyLimits::default());
    assert_eq!(
        (
            l.accel_magnitude_mg,
            l.accel_direction_mrad,
            l.gyro_angle_mrad
        ),
        (2.0, 2.0, 2.5)
    );
    assert_eq!(
        (l.gyro_rate_ppm, l.gyro_bias_dps, l.array_noise_ratio_16),
        (2000.0, 0.05, 3.3)
    );
    assert!((l.array_noise_ratio_for(4) - 1.65).abs() < 1e-12);
    let l: VerifyLimits = toml::from_str("gyro_rate_ppm = 500").unwrap();
    assert_eq!(l.gyro_rate_ppm, 500.0);
    let e = toml::from_str::<VerifyLimits>("gyro_rate = 500").unwrap_err();
    assert!(e.to_string().contains("gyro_rate"), "{e}");
    let bad = VerifyLimits {
        gyro_bias_dps: -1.0,
        ..VerifyLimits::default()
    };
    assert_eq!(
        bad.validate().unwrap_err(),
        "limits.gyro_bias_dps = -1 must be a positive number"
    );
}

#[test]
fn white_noise_estimate_ignores_drift() {
    let mut rng = procedures::rng::SimRng::new(5);
    let v: Vec<nalgebra::Vector3<f64>> = (0..20_000)
        .map(|k| {
            nalgebra::Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.5
                + nalgebra::Vector3::repeat(k as f64 * 1e-3)
        })
        .collect();
    let s = white_noise_per_sample(&v).unwrap();
    assert!((s - 0.5).abs() < 0.01, "{s}");
}

/// Drop the samples `which(k)` of one series (a lost frame or a clear
/// `chip_ok` bit: the sample is simply not there).
fn drop_samples(c: &mut procedures::dataset::ChipSeries, which: impl Fn(usize) -> bool) {
    fn retain<T>(v: &mut Vec<T>, keep: &[bool]) {
        let mut k = keep.iter();
        v.retain(|_| *k.next().unwrap());
    }
    let keep: Vec<bool> = (0..c.len()).map(|k| !which(k)).collect();
    retain(&mut c.t_us, &keep);
    retain(&mut c.accel_mps2, &keep);
    retain(&mut c.gyro_dps, &keep);
    retain(&mut c.temp_c, &keep);
    c.invalid += keep.iter().filter(|k| !**k).count();
}

#[test]
fn rotation_angles_are_checked_over_the_samples_received() {
    let f = fixture();
    let clean = &f.verification;
    let mut ds = f.ds.clone();
    // Lost frames (every chip) every 37th period, and chip 2's own failed
    // reads every 13th: 3 % and 10 % of the turn never measured.
    for w in ds.rotations.iter_mut() {
        for c in w.chips.iter_mut() {
            drop_samples(c, |k| k % 37 == 36);
        }
        drop_samples(&mut w.chips[2], |k| k % 13 == 5);
    }
    let v = verify_board(&ds, &f.cals, &VerifyLimits::default());
    for (c, c0) in v.chips.iter().zip(&clean.chips) {
        if c.index == Some(DEAD) {
            continue;
        }
        assert!(c.verdict.pass, "{:?}", c.verdict.failures);
        // The truth leaves out exactly what the samples leave out: the
        // angle error stays at the noise level (a 360 deg turn short by 3 %
        // would be off by 190 mrad).
        assert!(
            c.worst.gyro_angle_mrad < 0.5,
            "chip {:?}: {} mrad (clean {})",
            c.index,
            c.worst.gyro_angle_mrad,
            c0.worst.gyro_angle_mrad
        );
        assert!(c.rotations[0].samples < c0.rotations[0].samples);
    }
    let a = v.array.as_ref().unwrap();
    assert!(a.verdict.pass, "{:?}", a.verdict.failures);
    assert!(a.worst.gyro_angle_mrad < 0.5, "{:?}", a.worst);

    // A 0.6 s hole in chip 7's data mid-turn: the angle cannot be checked.
    let mut ds = f.ds.clone();
    let c = &mut ds.rotations[0].chips[7];
    let mid = c.len() / 2;
    drop_samples(c, |k| (mid..mid + 120).contains(&k));
    let v = verify_board(&ds, &f.cals, &VerifyLimits::default());
    let c7 = &v.chips[7];
    assert!(!c7.verdict.pass);
    assert_eq!(
        c7.verdict.failures,
        vec![
            "chip 7: the angle on 'verify rotation +Z' cannot be checked: a gap of 0.600 s without samples (limit 0.5 s)"
        ]
    );
    assert!(v.chips[6].verdict.pass, "{:?}", v.chips[6].verdict.failures);
}

/// The verification streamed a window at a time (each window alone in its
/// part, every other window's samples absent, the parts in reverse order)
/// judges as the whole dataset does, and its numbers are the ones the
/// samples give when computed here directly: the pose means, the rotation
/// integrals and the array noise over the compensated and fused series.
#[test]
fn streamed_verification_equals_the_sample_based_one() {
    let f = fixture();
    let limits = VerifyLimits::default();
    let mut stream = VerifyStream::of_calibrations(&f.ds.geometry, &f.cals, &limits);
    let alone = || {
        let mut part = f.ds.clone();
        part.still.clear();
        part.rotations.clear();
        part
    };
    for (k, w) in f.ds.rotations.iter().enumerate().rev() {
        let mut part = alone();
        part.rotations.push(w.clone());
        stream.add(k, &part);
    }
    for (k, w) in f.ds.still.iter().enumerate().rev() {
        let mut part = alone();
        part.still.push(w.clone());
        stream.add(k, &part);
    }
    let streamed = stream.finish();
    assert_eq!(streamed, verify_board(&f.ds, &f.cals, &limits));

    let comps: Vec<Option<Compensator>> = f
        .cals
        .iter()
        .map(|c| c.as_ref().ok().map(|c| Compensator::new(c).unwrap()))
        .collect();
    let close = |a: f64, b: f64, what: &str| {
        assert!(
            (a - b).abs() <= 1e-9 * b.abs().max(1e-6),
            "{what}: {a} vs {b}"
        );
    };
    let still: Vec<_> = f.ds.still_for(Purpose::Verify).collect();
    let chip = 3;
    let comp = comps[chip].unwrap();
    for (w, p) in still.iter().zip(&streamed.chips[chip].poses) {
        let s = comp.series(&w.chips[chip]);
        let mean = |v: &[Vector3<f64>]| v.iter().sum::<Vector3<f64>>() / v.len() as f64;
        let bias = (mean(&s.accel_mps2) - w.f_chip_b_mps2[chip]) / reports::MG_MPS2;
        let gyro = (mean(&s.gyro_dps) - w.omega_b_dps) * 3600.0;
        for k in 0..3 {
            close(p.accel_bias_residual_mg[k], bias[k], "accelerometer bias");
            close(p.gyro_bias_residual_dph[k], gyro[k], "gyro bias");
        }
        assert_eq!(p.samples, s.len());
    }
    let rotations: Vec<_> = f.ds.rotations_for(Purpose::Verify).collect();
    for (w, r) in rotations.iter().zip(&streamed.chips[chip].rotations) {
        let s = comp.series(&w.chips[chip]);
        let truth = w.received_truth(&s.t_us).unwrap().theta_true_deg;
        let theta = s.gyro_dps.iter().sum::<Vector3<f64>>() * w.dt_s;
        let err = (theta - truth).map(f64::to_radians) * 1e3;
        close(r.angle_error_mrad, err.norm(), "angle error");
    }
    // The array noise: per still window, the fused series' white noise and
    // the mean of the chips', averaged over the windows.
    let (mut single, mut fused) = ([0.0; 2], [0.0; 2]);
    for w in &still {
        let fz = fuse_window(&w.chips, &f.ds.geometry, &comps).unwrap();
        fused[0] += white_noise_per_sample(&fz.accel_mps2).unwrap();
        fused[1] += white_noise_per_sample(&fz.gyro_dps).unwrap();
        let each: Vec<_> = comps
            .iter()
            .zip(&w.chips)
            .filter_map(|(c, s)| c.map(|c| c.series(s)))
            .filter_map(|s| {
                Some((
                    white_noise_per_sample(&s.accel_mps2)?,
                    white_noise_per_sample(&s.gyro_dps)?,
                ))
            })
            .collect();
        single[0] += each.iter().map(|x| x.0).sum::<f64>() / each.len() as f64;
        single[1] += each.iter().map(|x| x.1).sum::<f64>() / each.len() as f64;
    }
    let k = still.len() as f64;
    let n = streamed.noise.unwrap();
    close(n.single_accel_mps2, single[0] / k, "single accel noise");
    close(n.single_gyro_dps, single[1] / k, "single gyro noise");
    close(n.fused_accel_mps2, fused[0] / k, "fused accel noise");
    close(n.fused_gyro_dps, fused[1] / k, "fused gyro noise");
}
