use super::*;
use crate::board::BoardGeometry;
use crate::dataset::{self, DatasetInput, SessionFrames};
use crate::device::LinkCounters;
use crate::plan::Plan;
use crate::solve;
use crate::synth;

fn site() -> Site {
    Site {
        latitude_deg: 30.53,
        height_m: 0.0,
        gravity_mps2: Some(9.793_590_057_472_61),
    }
}

fn ctx() -> DesignContext {
    DesignContext::for_class(TableGeometry::rtc3(2), site(), ChipClass::Realistic)
}

/// A shorter plan than the reference, with tilted poses and a warm-up span
/// that lets the temperature part in.
fn short_plan() -> Plan {
    let mut p = Plan::default();
    p.accel.dwell_s = 40.0;
    p.accel.poses.push(crate::plan::PoseSpec {
        up: Some(crate::plan::Direction::Vector([0.5774, 0.5774, 0.5774])),
        reference: None,
        angles_deg: None,
    });
    p.rate.angles_deg = vec![-720.0, 720.0];
    p.rate.rate_dps = 60.0;
    p.rate.acc_dps2 = 30.0;
    p
}

/// The solver's designs from a simulated recording of `plan`, solved with
/// the true white noise: what the prediction claims to reproduce.
fn from_recording(plan: &Plan, ctx: &DesignContext) -> Prediction {
    let geometry = BoardGeometry::reference16();
    let truths = synth::draw_chips_of(7, geometry.len(), ChipClass::Realistic);
    let opts = synth::SynthOptions {
        warmup: Warmup {
            chip_spread_c: 0.0,
            ..ctx.warmup
        },
        ..synth::SynthOptions::default()
    };
    let run =
        synth::simulate_with(plan, &ctx.table, &ctx.site, &geometry, &truths, 7, &opts).unwrap();
    let sessions = [SessionFrames {
        session: 1,
        frames: &run.frames,
        sync_count_before: run.sync_count_before,
    }];
    let ds = dataset::build(&DatasetInput {
        serial: "P".into(),
        steps: &run.steps,
        rejected: &[],
        sessions: &sessions,
        geometry: &geometry,
        config: ctx.config,
        table: &ctx.table,
        site: ctx.site,
        counters: LinkCounters::default(),
    })
    .unwrap();
    let (sa, sg) = ctx.noise.output_sigma(&ctx.config);
    let mut a = solve::accel_design(&ds, 0).unwrap();
    let mut g = solve::gyro_design(&ds, 0, &ctx.opts).unwrap();
    a.white_sigma = nalgebra::Vector3::repeat(sa);
    g.white_sigma = nalgebra::Vector3::repeat(sg);
    let mut sigma_si = Vec::new();
    super::predict::group_sigmas_for_test(&a, ctx, &mut sigma_si);
    super::predict::group_sigmas_for_test(&g, ctx, &mut sigma_si);
    Prediction {
        sigma_si,
        table_time_s: 0.0,
        calibration_time_s: 0.0,
        temperature_span_c: a.temperature.map_or(0.0, |t| t.max_c - t.min_c),
    }
}

#[test]
fn prediction_matches_the_solvers_design_of_a_recording() {
    let ctx = ctx();
    let plan = short_plan();
    let p = predict(&plan, &ctx).unwrap();
    let r = from_recording(&plan, &ctx);
    assert!(
        (p.temperature_span_c - r.temperature_span_c).abs() < 0.2,
        "{} {}",
        p.temperature_span_c,
        r.temperature_span_c
    );
    for g in Group::ALL {
        let (a, b) = (p.sigma(g), r.sigma(g));
        match (a, b) {
            (Some(a), Some(b)) => assert!(
                (a / b - 1.0).abs() < 0.02,
                "{g}: predicted {a}, recording {b}"
            ),
            (None, None) => {}
            _ => panic!("{g}: predicted {a:?}, recording {b:?}"),
        }
    }
}

#[test]
fn reference_plan_prediction() {
    let p = predict(&Plan::default(), &ctx()).unwrap();
    for g in Group::ALL {
        eprintln!("{g}: {:?} {}", p.sigma(g), g.unit());
    }
    eprintln!(
        "time {} cal {} span {}",
        p.table_time_s, p.calibration_time_s, p.temperature_span_c
    );
}
