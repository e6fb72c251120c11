//! The report's section on the table's moves checked by the gyros: what
//! it says of a table that moved right and of one that missed a move, and
//! that report.json keeps the check under its seal.

use crate::report::run_report;
use reports::report::{MotionCheck, MotionWindow, load_run_report, render_markdown, write_report};

fn window(step: usize, name: &str, angle: f64, heading: f64, threshold: f64) -> MotionWindow {
    MotionWindow {
        step,
        name: name.into(),
        elapsed_s: 9.5 + step as f64,
        angle_arcsec: angle,
        heading_arcsec: heading,
        tilt_arcsec: (angle * angle - heading * heading).max(0.0).sqrt(),
        threshold_arcsec: threshold,
    }
}

fn check(missed: bool) -> MotionCheck {
    let mut windows = vec![
        window(1, "accel 2/6: -Y up", 15.2, 8.7, 137.9),
        window(2, "accel 3/6: -Z up", 13.9, -12.9, 137.8),
        window(6, "rate +X -1440 deg (still after)", 95.5, -41.3, 487.0),
        window(9, "rate +Y +1440 deg (still after)", 180.7, 10.0, 487.0),
    ];
    if missed {
        windows[1] = window(2, "accel 3/6: -Z up", 3598.2, -3597.9, 137.8);
        windows.insert(2, window(3, "accel 4/6: +Y up", 3611.0, 3609.5, 137.9));
    }
    MotionCheck {
        chips: 16,
        starts: vec!["step 0 ('accel 1/6: +Z up')".into()],
        windows,
        unchecked: Vec::new(),
    }
}

/// The section of the Markdown report, heading to the next heading.
fn section(md: &str) -> String {
    let from = md
        .find("## The table's moves checked by the gyros")
        .expect("the section");
    let rest = &md[from + 3..];
    let to = rest.find("\n## ").map_or(rest.len(), |i| i + 1);
    md[from..from + 3 + to].to_string()
}

#[test]
fn a_table_that_moved_right() {
    let mut r = run_report(false);
    r.motion = Some(check(false));
    let md = render_markdown(&r).unwrap();
    assert!(!md.contains("DID NOT MOVE"));
    insta::assert_snapshot!("motion_ok_md", section(&md));
}

#[test]
fn a_table_that_missed_a_move() {
    let mut r = run_report(false);
    let m = check(true);
    let worst = m.worst().unwrap();
    assert_eq!((worst.flagged, worst.step, worst.windows), (2, 3, 5));
    r.motion = Some(m);
    let md = render_markdown(&r).unwrap();
    insta::assert_snapshot!("motion_missed_md", section(&md));
}

#[test]
fn report_json_keeps_the_check_sealed() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = run_report(false);
    r.motion = Some(check(true));
    write_report(dir.path(), &r).unwrap();
    let back = load_run_report(dir.path()).unwrap().motion.unwrap();
    let m = r.motion.as_ref().unwrap();
    assert_eq!(
        (back.chips, &back.starts, back.windows.len()),
        (m.chips, &m.starts, 5)
    );
    for (a, b) in back.windows.iter().zip(&m.windows) {
        // JSON floats need not read back to the last digit.
        assert_eq!(
            (a.step, &a.name, a.flagged()),
            (b.step, &b.name, b.flagged())
        );
        assert!((a.tilt_arcsec - b.tilt_arcsec).abs() < 1e-9);
    }
    // A disagreement edited down by hand is refused.
    let p = dir.path().join("report.json");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, text.replacen("3598.2", "35.2", 1)).unwrap();
    assert!(load_run_report(dir.path()).is_err());
}
