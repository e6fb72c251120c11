//! The report's temperature sections on a realistic simulated board: a
//! short plan of the default shape on chips that warm up, drift and feel g,
//! solved with the full model; its temperature trace and what the model
//! changed against the linear solve, as the finish computes them.

use crate::fixture::meta;
use procedures::board::BoardGeometry;
use procedures::dataset::{self, BoardDataset, DatasetInput, SessionFrames};
use procedures::device::{ArrayConfig, LinkCounters};
use procedures::earth::Site;
use procedures::kinematics::TableGeometry;
use procedures::plan::Plan;
use procedures::solve::{self, ChipSums, SolveOptions};
use procedures::synth::{self, SynthOptions};
use procedures::timeline::Purpose;
use reports::calfile::CalibrationFile;
use reports::report::{
    ModelEffect, RunReport, TemperatureTrace, model_effects, rebuild_report, render_html,
    render_markdown, write_report,
};
use reports::verify::{BoardVerification, VerifyLimits};
use std::sync::OnceLock;

struct Thermal {
    ds: BoardDataset,
    sums: Vec<ChipSums>,
    report: RunReport,
}

/// The default plan's shape, short dwells, one verification pose: about
/// four minutes of a board warming up.
fn plan() -> Plan {
    let mut p = Plan::default();
    p.accel.dwell_s = 12.0;
    p.accel.settle_s = 1.0;
    p.rate.angles_deg = vec![-360.0, 360.0];
    p.rate.rate_dps = 60.0;
    p.rate.acc_dps2 = 30.0;
    p.rate.still_s = 3.0;
    p.verify.poses.truncate(1);
    p.verify.rotations.clear();
    p.verify.dwell_s = 10.0;
    p.move_profile.vel_dps = 60.0;
    p.move_profile.acc_dps2 = 60.0;
    p
}

fn thermal() -> &'static Thermal {
    static T: OnceLock<Thermal> = OnceLock::new();
    T.get_or_init(|| {
        let table = TableGeometry::standard(2);
        let geometry = BoardGeometry::reference16();
        let plan = plan();
        let truths = synth::draw_board(77);
        let run = synth::simulate_with(
            &plan,
            &table,
            &Site::REFERENCE,
            &geometry,
            &truths,
            77,
            &SynthOptions::default(),
        )
        .unwrap();
        let sessions = [SessionFrames {
            session: 1,
            frames: &run.frames,
            sync_count_before: run.sync_count_before,
        }];
        let ds = dataset::build(&DatasetInput {
            serial: "A16-000123".into(),
            steps: &run.steps,
            rejected: &[],
            sessions: &sessions,
            geometry: &geometry,
            config: ArrayConfig::DEFAULT,
            table: &table,
            site: Site::REFERENCE,
            counters: LinkCounters::default(),
        })
        .unwrap();
        let sums: Vec<ChipSums> = (0..16).map(|i| ChipSums::of(&ds, i)).collect();
        let opts = SolveOptions::default();
        let cals: Vec<Result<_, String>> = sums
            .iter()
            .map(|s| solve::solve_chip_from(&ds, s, &opts).map_err(|e| e.to_string()))
            .collect();
        let pending = BoardVerification::pending(&VerifyLimits::default(), "not driven here");
        let mut m = meta("2026-12-13T09:35:53Z");
        m.plan = plan;
        let file = CalibrationFile::assemble(m, &ds.geometry, &cals, &pending).unwrap();
        let report = RunReport {
            calibration: file,
            calibration_path: None,
            started_utc: "2026-12-13T09:30:00Z".into(),
            finished_utc: "2026-12-13T09:35:53Z".into(),
            table_time_s: None,
            counters: LinkCounters::default(),
            verification: None,
            allan: None,
            notes: Vec::new(),
            predicted: Vec::new(),
            temperature: TemperatureTrace::of_sums(&ds, &sums),
            model_effect: model_effects(&ds, &sums, &cals, &opts),
            thermal: None,
            motion: None,
        };
        Thermal { ds, sums, report }
    })
}

#[test]
fn the_trace_is_each_windows_mean_temperature_in_time_order() {
    let t = thermal();
    let trace = t.report.temperature.as_ref().unwrap();
    assert_eq!(trace.windows.len(), t.ds.still.len() + t.ds.rotations.len());
    assert_eq!(trace.chips.len(), 16);
    assert!(
        trace
            .windows
            .windows(2)
            .all(|w| w[0].start_s <= w[1].start_s)
    );
    assert_eq!(trace.windows[0].start_s, 0.0);
    assert_eq!(
        trace.windows.iter().filter(|w| !w.calibration).count(),
        1,
        "one verification pose"
    );
    // Against the samples themselves (this dataset keeps them all).
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    for (chip, c) in trace.chips.iter().enumerate() {
        for (w, temp) in trace.windows.iter().zip(&c.temp_c) {
            let samples =
                t.ds.still
                    .iter()
                    .find(|s| s.name == w.name)
                    .map(|s| &s.chips[chip].temp_c)
                    .or_else(|| {
                        t.ds.rotations
                            .iter()
                            .find(|r| r.name == w.name)
                            .map(|r| &r.chips[chip].temp_c)
                    })
                    .unwrap();
            let want = mean(samples);
            assert!(
                (temp.unwrap() - want).abs() < 1e-9,
                "{} {temp:?} {want}",
                w.name
            );
        }
        // The board warms up: later windows are warmer.
        let first = c.temp_c.first().unwrap().unwrap();
        let last = c.temp_c.last().unwrap().unwrap();
        assert!(last - first > 0.5, "chip {chip}: {first} -> {last}");
    }
    // Verification windows are the dataset's own.
    let verify =
        t.ds.still
            .iter()
            .filter(|w| w.purpose == Purpose::Verify)
            .count();
    assert_eq!(verify, 1);
}

#[test]
fn the_model_effect_is_the_linear_solve_less_the_full_one() {
    let t = thermal();
    let e = &t.report.model_effect;
    assert_eq!(e.len(), 16, "every chip holds the thermal model");
    // Recomputed by hand for one chip.
    let opts = SolveOptions::default();
    let full = solve::solve_chip_from(&t.ds, &t.sums[3], &opts).unwrap();
    let lin = solve::solve_chip_from(
        &t.ds,
        &t.sums[3],
        &SolveOptions {
            model: procedures::sensor::ModelKind::Linear,
            ..opts
        },
    )
    .unwrap();
    let d = (lin.gyro.b - full.gyro.b).abs().max() * 3600.0;
    assert!((e[3].gyro_b_dph.largest - d).abs() < 1e-9);
    assert_eq!(e[3], ModelEffect::of(&lin, &full));
    // A board warming during the plan, with g-sensitive gyros: the linear
    // model misses the gyro bias by many of the full solve's 1-sigma.
    let big = e.iter().filter(|m| m.gyro_b_dph.sigmas > 3.0).count();
    assert!(big >= 12, "{e:?}");
    // The same chip against itself changes nothing.
    let none = ModelEffect::of(&full, &full);
    assert_eq!(none.gyro_k_ppm.largest, 0.0);
    assert_eq!(none.accel_b_ug.sigmas, 0.0);
}

#[test]
fn the_report_json_carries_the_trace_and_the_effect() {
    let r = &thermal().report;
    let dir = tempfile::tempdir().unwrap();
    let p = write_report(dir.path(), r).unwrap();
    let md = std::fs::read_to_string(&p.markdown).unwrap();
    let back = reports::report::load_run_report(dir.path()).unwrap();
    assert_eq!(back.temperature.as_ref().unwrap().windows.len(), 25);
    assert_eq!(back.model_effect.len(), 16);
    // Redrawn from report.json alone, the temperature sections are the same.
    let q = rebuild_report(dir.path()).unwrap();
    assert!(std::fs::read_to_string(&q.markdown).unwrap() == md);
    assert!(md.contains("## What the temperature model changed"));
}

/// The Markdown from the first temperature heading to the next section.
fn temperature_markdown(md: &str) -> String {
    let start = md.find("## Chip temperature over the run").unwrap();
    let end = md[start..]
        .find("## Verification drive")
        .map_or(md.len(), |e| start + e);
    md[start..end].to_string()
}

#[test]
fn markdown_temperature_sections() {
    let md = render_markdown(&thermal().report).unwrap();
    let text = temperature_markdown(&md);
    for h in [
        "## Chip temperature over the run",
        "## Temperature model",
        "## What the temperature model changed",
    ] {
        assert!(text.contains(h), "{h}");
    }
    insta::assert_snapshot!("report_temperature_md", text);
}

#[test]
fn html_temperature_plots() {
    let html = render_html(&thermal().report).unwrap();
    // The heading and the plot's title.
    assert!(html.matches("Chip temperature over the run").count() >= 2);
    assert!(html.contains("calibration steps"));
    assert!(html.contains("verification steps"));
    for title in [
        "Gyro bias temperature coefficient per chip (1-sigma bars)",
        "Accelerometer bias temperature coefficient per chip (1-sigma bars)",
        "Gyro g-sensitivity G per chip (1-sigma bars)",
        "Linear-model solve less the full solve, in 1-sigma",
    ] {
        assert!(html.contains(title), "{title}");
    }
    // Error bars: plotters draws each as a polyline of its ends and caps.
    assert!(html.matches("<polyline").count() > 100);
}
