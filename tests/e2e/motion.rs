//! The table's moves checked by the gyros: a normal run's legs stay below
//! their thresholds, and a table that stood a degree off where it reported
//! is flagged at the step it missed.

use crate::support::{base_config, run_sim, spec};
use procedures::timeline::StepKind;
use reports::report::{MotionCheck, load_run_report};
use station::session::finish::finish_run;
use station::session::rundir::RunDir;
use std::path::Path;

fn motion_of(report_dir: &Path) -> MotionCheck {
    load_run_report(report_dir)
        .expect("report.json")
        .motion
        .expect("a motion check in the report")
}

#[test]
fn a_quick_run_moves_as_commanded_and_a_degree_off_is_flagged() {
    let run = run_sim(base_config(true), spec(1, &[]), |_, _| None);
    let res = run.results();
    let board_dir = run.run_dir().join(&run.serials[0]);
    let m = motion_of(&board_dir);
    // Every still window after the first is compared, each below its
    // threshold, and the thresholds are far below a degree.
    assert_eq!(m.chips, 16);
    assert_eq!(m.starts.len(), 1, "{:?}", m.starts);
    assert!(m.windows.len() >= 10, "{} windows", m.windows.len());
    assert!(m.unchecked.is_empty(), "{:?}", m.unchecked);
    for w in &m.windows {
        assert!(!w.flagged(), "{w:?}");
        assert!(w.threshold_arcsec < 600.0, "{w:?}");
    }
    let worst = res.boards[0].motion.as_ref().expect("the verdict's motion");
    assert_eq!(worst.flagged, 0);
    assert!(worst.angle_arcsec < worst.threshold_arcsec, "{worst:?}");

    // The table reports (and the timeline records) accel pose 3 (-Z up:
    // the inner axis 1 vertical on the two-axis table) a degree further
    // round that axis than the board stood: the accelerometers cannot see
    // it, the gyros must.
    let rd = RunDir::open(&run.run_dir()).expect("run dir");
    let mut lines = rd.read_timeline().expect("timeline");
    let missed = lines
        .iter_mut()
        .find(|l| l.accepted && l.record.name.starts_with("accel 3/6"))
        .expect("accel pose 3");
    let StepKind::Still { angles_deg, .. } = &mut missed.record.kind else {
        panic!("a still step");
    };
    angles_deg[0] += 1.0;
    for s in &mut missed.record.samples {
        s.pos_deg[0] += 1.0;
    }
    let step = missed.record.index;
    let text: String = lines
        .iter()
        .map(|l| serde_json::to_string(l).unwrap() + "\n")
        .collect();
    std::fs::write(rd.timeline_path(), text).unwrap();
    let (tx, _rx) = tokio::sync::mpsc::channel(1024);
    let again = finish_run(&rd, run.out.path(), &tx, false).expect("finish again");
    let m = motion_of(&board_dir);
    let flagged = m.flagged();
    let first = flagged.first().expect("the missed move flagged");
    assert_eq!(first.step, step, "{flagged:?}");
    assert!((first.angle_arcsec - 3600.0).abs() < 200.0, "{first:?}");
    assert!(
        (first.heading_arcsec.abs() - 3600.0).abs() < 200.0,
        "{first:?}"
    );
    assert!(first.tilt_arcsec < 200.0, "{first:?}");
    // The move away from it is the other one the table did not make.
    assert!(flagged.len() <= 2, "{flagged:?}");
    let worst = again.boards[0]
        .motion
        .as_ref()
        .expect("the verdict's motion");
    assert_eq!(worst.flagged, flagged.len());
    let md = std::fs::read_to_string(board_dir.join("report.md")).unwrap();
    assert!(md.contains("THE TABLE DID NOT MOVE AS COMMANDED"), "{md}");
}
