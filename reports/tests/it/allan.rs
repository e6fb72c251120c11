use crate::synth::Synth;
use procedures::fusion::Compensator;
use procedures::rng::SimRng;
use procedures::signal::NoiseDensity;
use procedures::timeline::Purpose;
use reports::allan::{AllanCurve, board_allan, coefficients, overlapping_adev};

#[test]
fn white_noise_follows_sigma_over_sqrt_tau() {
    // Density q (units*sqrt(s)) sampled at dt: per-sample sigma q/sqrt(dt),
    // ADEV(tau) = q / sqrt(tau).
    let dt: f64 = 0.005;
    let q = 0.004;
    let mut rng = SimRng::new(17);
    let y: Vec<f64> = (0..400_000).map(|_| q / dt.sqrt() * rng.normal()).collect();
    let c = overlapping_adev("white", &y, dt).unwrap();
    assert_eq!(c.tau_s[0], dt);
    assert!(
        c.tau_s
            .windows(2)
            .all(|w| (w[1] / w[0] - 2.0).abs() < 1e-12),
        "octave spacing"
    );
    assert!(*c.tau_s.last().unwrap() <= 400_000.0 / 4.0 * dt);
    for (t, a) in c.tau_s.iter().zip(&c.adev) {
        let expect = q / t.sqrt();
        // Relative error of the estimate ~ 1/sqrt(clusters).
        let tol = 4.0 / (400_000.0 * dt / t).sqrt();
        assert!(
            (a / expect - 1.0).abs() < tol.max(0.02),
            "tau {t}: {a} vs {expect}"
        );
    }
    let k = coefficients(&c);
    assert!((k.random_walk / q - 1.0).abs() < 0.02, "{k:?}");
    assert!(k.random_walk_points >= 6, "{k:?}");
    // Pure white noise has no floor: the minimum is the last point.
    assert!(!k.floor_reached);
}

#[test]
fn random_walk_follows_k_sqrt_tau_over_3() {
    // Rate random walk K (units/sqrt(s)): y_k = y_{k-1} + K sqrt(dt) n_k,
    // ADEV(tau) = K sqrt(tau / 3).
    let dt: f64 = 0.01;
    let k = 0.02;
    let mut rng = SimRng::new(3);
    let mut acc = 0.0;
    let y: Vec<f64> = (0..400_000)
        .map(|_| {
            acc += k * dt.sqrt() * rng.normal();
            acc
        })
        .collect();
    let c = overlapping_adev("random walk", &y, dt).unwrap();
    let mut checked = 0;
    for (t, a) in c.tau_s.iter().zip(&c.adev) {
        if *t < 0.5 || *t > 25.0 {
            continue;
        }
        let expect = k * (t / 3.0).sqrt();
        assert!((a / expect - 1.0).abs() < 0.15, "tau {t}: {a} vs {expect}");
        checked += 1;
    }
    assert!(checked >= 5);
}

#[test]
fn bias_instability_is_the_floor_over_0_664() {
    let c = AllanCurve {
        tau_s: vec![0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 6.4],
        adev: vec![1.0, 0.5f64.sqrt(), 0.5, 0.36, 0.3, 0.32, 0.4],
    };
    let k = coefficients(&c);
    assert!((k.bias_instability - 0.3 / 0.664).abs() < 1e-12);
    assert_eq!(k.bias_instability_tau_s, 1.6);
    assert!(k.floor_reached);
    // The -1/2 line through the first points: 1.0 at 0.1 s is 0.316 at 1 s.
    assert!((k.random_walk - 0.1f64.sqrt()).abs() < 0.01, "{k:?}");
}

#[test]
fn bad_records_are_refused_with_their_name() {
    let e = overlapping_adev("chip 3 gyro x", &[1.0; 10], 0.005).unwrap_err();
    assert_eq!(
        e.to_string(),
        "allan deviation of 'chip 3 gyro x': 10 samples is too short (need at least 16)"
    );
    let mut y = vec![0.0; 100];
    y[42] = f64::NAN;
    let e = overlapping_adev("r", &y, 0.005).unwrap_err();
    assert_eq!(e.to_string(), "allan deviation of 'r': sample 42 is NaN");
}

#[test]
fn fused_array_improves_by_about_sqrt_16() {
    let mut s = Synth::new(99, NoiseDensity::ICM20602);
    let w = s.still("static record", Purpose::Verify, [0.0; 3], 120.0);
    let comps: Vec<Option<Compensator>> = (0..16)
        .map(|i| Some(Compensator::new(&s.truth_cal(i)).unwrap()))
        .collect();
    let a = board_allan(&w, &s.geometry, &comps, s.cfg.period_s()).unwrap();
    assert_eq!(a.chips.len(), 16);
    assert!((a.record_s - 120.0).abs() < 1e-9);
    // White noise only in the model: the fused random walk is 1/4.
    for r in [a.gyro_improvement, a.accel_improvement] {
        assert!((3.6..4.4).contains(&r), "improvement {r}");
    }
    // Single chip ARW from the datasheet density 0.004 deg/s/sqrt(Hz):
    // 0.004 * 60 = 0.24 deg/sqrt(h) (quantisation adds a little).
    let arw = a.chips[0].gyro.mean_random_walk() * 60.0;
    assert!((0.23..0.30).contains(&arw), "ARW {arw}");
}
