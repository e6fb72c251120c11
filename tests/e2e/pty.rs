//! The same flow over real pseudo-terminals: `station sim` in another process
//! serves the table and a board; `station run --config` drives them in real
//! time with a short plan.

use crate::support::station_bin;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Instant;

struct Child(std::process::Child);
impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn calibration_over_pseudo_terminals_in_real_time() {
    let mut sim = Child(
        Command::new(station_bin())
            .args(["sim", "--seed", "3"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start station sim"),
    );
    let mut lines = BufReader::new(sim.0.stdout.take().unwrap()).lines();
    let table = lines.next().unwrap().unwrap();
    let array = lines.next().unwrap().unwrap();
    let table = table.strip_prefix("turntable ").expect(&table).to_string();
    let array = array.strip_prefix("array 1 ").expect(&array).to_string();
    let dir = tempfile::tempdir().unwrap();
    let cfg = station::config::DEFAULT_TOML
        .replace("port = \"/dev/ttyUSB0\"", &format!("port = \"{table}\""))
        .replace("port = \"/dev/ttyACM0\"", &format!("port = \"{array}\""))
        .replace("dwell_s = 120.0", "dwell_s = 2.0")
        .replace("settle_s = 5.0", "settle_s = 0.5")
        .replace("angles_deg = [-1440.0, 1440.0]", "angles_deg = [-180.0, 180.0]")
        .replace("rate_dps = 30.0\nacc_dps2 = 5.0\nstill_s = 10.0", "rate_dps = 120.0\nacc_dps2 = 150.0\nstill_s = 1.0")
        .replace("dwell_s = 30.0\nsettle_s = 3.0\nstill_s = 5.0", "dwell_s = 2.0\nsettle_s = 0.5\nstill_s = 1.0\nrotations = [{ axis = \"+Z\", angle_deg = 180.0, rate_dps = 120.0, acc_dps2 = 150.0 }]")
        .replace("vel_dps = 30.0           # moves between poses\nacc_dps2 = 20.0", "vel_dps = 180.0\nacc_dps2 = 200.0");
    let cfg_path = dir.path().join("station.toml");
    std::fs::write(&cfg_path, cfg).unwrap();
    let t0 = Instant::now();
    let out = Command::new(station_bin())
        .args(["run", "--headless", "--config"])
        .arg(&cfg_path)
        .arg("--out")
        .arg(dir.path().join("out"))
        .output()
        .expect("station run");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.code() == Some(0) || out.status.code() == Some(1),
        "exit {:?}\n{stdout}\n{stderr}",
        out.status.code()
    );
    let verdict = stdout
        .lines()
        .find(|l| l.contains("\"verdict\""))
        .unwrap_or_else(|| panic!("{stdout}\n{stderr}"));
    let v: serde_json::Value = serde_json::from_str(verdict).unwrap();
    let cal = v["boards"][0]["calibration"]
        .as_str()
        .expect("calibration path");
    reports::calfile::load(std::path::Path::new(cal)).expect("loadable calibration");
    let _ = t0;
}
