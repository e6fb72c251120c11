//! `station solve --import i2nav` on a recording in the public i2Nav format
//! (made here by the synthetic reference procedure on a three-axis table),
//! then `station export` of the result.

use crate::support::station_bin;
use procedures::device::ArrayConfig;
use procedures::earth::Site;
use procedures::import::i2nav;
use procedures::kinematics::TableGeometry;
use procedures::plan::Plan;
use procedures::synth;
use std::process::Command;

#[test]
fn solve_an_i2nav_recording_and_export_it() {
    let mut plan = Plan::reference_i2nav();
    plan.accel.dwell_s = 30.0;
    plan.accel.between_s = 5.0;
    plan.rate.angles_deg = vec![-360.0, 360.0];
    // A recording holds the calibration procedure only.
    plan.verify.poses.clear();
    plan.verify.rotations.clear();
    let table = TableGeometry::rtc3(3);
    let geometry = i2nav::geometry();
    let truths = synth::draw_board(11);
    let run = synth::simulate(&plan, &table, &Site::REFERENCE, &geometry, &truths, 11).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("group1");
    std::fs::create_dir(&rec).unwrap();
    i2nav::write_dir(&rec, &run, &geometry, &ArrayConfig::DEFAULT).unwrap();
    let plan_path = dir.path().join("plan.toml");
    std::fs::write(&plan_path, toml::to_string(&plan).unwrap()).unwrap();
    let out = dir.path().join("cal.toml");
    let o = Command::new(station_bin())
        .args(["solve", "--import", "i2nav"])
        .arg(&rec)
        .args([
            "--site-lat",
            "30.53",
            "--gravity",
            "9.79359005747261",
            "--plan",
        ])
        .arg(&plan_path)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("solved 16 of 16 chips"), "{stdout}");
    let file = reports::calfile::load(&out).unwrap();
    assert_eq!(file.board.serial, "group1");
    let (z, what) = crate::support::worst_sigma(&file, &truths);
    assert!(z < 4.5, "{what} is {z:.2} sigma from truth");
    // Never overwritten.
    let again = Command::new(station_bin())
        .args(["solve", "--import", "i2nav"])
        .arg(&rec)
        .args(["--site-lat", "30.53", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("never overwritten"));
    // Exports: the i2Nav 16-line layout per sensor and a C header.
    let text = Command::new(station_bin())
        .args(["export", "--format", "i2nav"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        text.status.success(),
        "{}",
        String::from_utf8_lossy(&text.stderr)
    );
    let t = String::from_utf8_lossy(&text.stdout);
    let data_lines: Vec<_> = t
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .collect();
    assert_eq!(data_lines.len(), 32, "{t}");
    assert!(
        data_lines
            .iter()
            .all(|l| l.split_whitespace().count() == 12),
        "{t}"
    );
    let h = Command::new(station_bin())
        .args(["export", "--format", "c-header"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&h.stdout).contains("#define"));
}
