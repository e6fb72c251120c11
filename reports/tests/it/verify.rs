use crate::fixture::{DEAD, fixture};
use crate::synth::Synth;
use procedures::signal::NoiseDensity;
use reports::verify::{VerifyLimits, verify_board, white_noise_per_sample};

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
