//! A run of a plan file (`station run --sim --plan FILE`) stopped by a fault
//! mid-plan is resumed by `station resume` on the same plan and passes: the
//! plan is a designed-style `[[sequence]]` (statics and rotations
//! interleaved, each with its own durations), so the resume has to find the
//! sequence's steps again from the run directory alone.

use crate::support::*;
use procedures::plan::Plan;
use std::process::Command;

/// Statics and rotations interleaved, up/down pairs back to back, each step
/// its own dwell or rate; the verification drive of the quick plan.
const PLAN: &str = r#"
[verify]
poses = [{ up = [0.0, 0.7071, 0.7071] }, { up = [0.7071, 0.0, -0.7071] }]
dwell_s = 3.0
settle_s = 0.5
rotations = [{ axis = "+Z", angle_deg = 180.0, rate_dps = 90.0, acc_dps2 = 90.0 }]
still_s = 1.0

[move]
vel_dps = 120.0
acc_dps2 = 180.0

[[sequence]]
up = "+Z"
dwell_s = 5.0
settle_s = 0.5

[[sequence]]
up = "-Z"
dwell_s = 4.0
settle_s = 0.5

[[sequence]]
rotate = "+X"
angle_deg = -180.0
rate_dps = 90.0
acc_dps2 = 90.0
still_s = 1.0

[[sequence]]
up = "+X"
dwell_s = 4.0
settle_s = 0.5

[[sequence]]
up = "-X"
dwell_s = 4.0
settle_s = 0.5

[[sequence]]
rotate = "+Y"
angle_deg = 180.0
rate_dps = 60.0
acc_dps2 = 90.0
still_s = 1.0

[[sequence]]
up = "+Y"
dwell_s = 4.0
settle_s = 0.5

[[sequence]]
up = "-Y"
dwell_s = 4.0
settle_s = 0.5

[[sequence]]
rotate = "+Z"
angle_deg = 180.0
rate_dps = 90.0
acc_dps2 = 90.0
still_s = 1.0

[[sequence]]
rotate = "+X"
angle_deg = 180.0
rate_dps = 90.0
acc_dps2 = 90.0
still_s = 1.0

[[sequence]]
rotate = "+Y"
angle_deg = -180.0
rate_dps = 60.0
acc_dps2 = 90.0
still_s = 1.0

[[sequence]]
rotate = "+Z"
angle_deg = -180.0
rate_dps = 90.0
acc_dps2 = 90.0
still_s = 1.0
"#;

fn json_lines(stdout: &[u8]) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(stdout)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

#[test]
fn a_plan_file_run_stopped_by_a_fault_resumes_on_the_same_plan_and_passes() {
    let dir = tempfile::tempdir().unwrap();
    let plan_path = dir.path().join("designed.toml");
    std::fs::write(&plan_path, PLAN).unwrap();
    let plan = Plan::from_toml(PLAN).unwrap();
    let out = dir.path().join("runs");
    // The e-stop 25 s into the run: inside the sequence (after the first
    // rotation, before the last).
    let first = Command::new(station_bin())
        .args([
            "run",
            "--sim",
            "--headless",
            "--fault",
            "estop@25",
            "--plan",
        ])
        .arg(&plan_path)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&first.stdout).to_string();
    assert_ne!(
        first.status.code(),
        Some(0),
        "the e-stop stops the run: {stdout}"
    );
    let events = json_lines(&first.stdout);
    let run_dir = events
        .iter()
        .find(|v| v["event"] == "setup")
        .and_then(|v| v["run_dir"].as_str())
        .expect("setup event")
        .to_string();
    assert!(
        stdout.contains("e-stop") || stdout.contains("E-STOP") || stdout.contains("estop"),
        "{stdout}"
    );
    // The run directory holds the plan file's plan, sequence and all.
    let m = station::session::rundir::RunDir::open(std::path::Path::new(&run_dir))
        .unwrap()
        .read_manifest()
        .unwrap();
    assert_eq!(m.config.plan, plan);

    let res = Command::new(station_bin())
        .args(["resume", "--headless", "--clear-faults", &run_dir])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&res.stdout);
    assert_eq!(
        res.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&res.stderr)
    );
    // Resumed inside the sequence, not from its start.
    let at = stdout
        .lines()
        .find_map(|l| l.split("resuming at step ").nth(1))
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse::<usize>().ok())
        .unwrap_or_else(|| panic!("no resume line: {stdout}"));
    assert!(at > 1 && at < 12, "resumed at step {at}: {stdout}");
    let verdict = stdout
        .lines()
        .find(|l| l.contains("\"verdict\""))
        .unwrap_or_else(|| panic!("no verdict: {stdout}"));
    assert!(verdict.contains("\"pass\":true"), "{verdict}");
    // The calibration file of the resumed run is the board's latest.
    let file = load_latest(&out, &m.boards[0].serial);
    assert_eq!(file.board.chips, 16);
}
