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
    let cfg_path = dir.path().join("station.toml");
    write_short_config(&cfg_path, &table, &array);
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

/// A station.toml for these ports with a plan short enough for real time.
fn write_short_config(path: &std::path::Path, table: &str, array: &str) {
    let cfg = station::config::DEFAULT_TOML
        .replace("port = \"/dev/ttyUSB0\"", &format!("port = \"{table}\""))
        .replace("port = \"/dev/ttyACM0\"", &format!("port = \"{array}\""))
        .replace("dwell_s = 120.0", "dwell_s = 2.0")
        .replace("settle_s = 5.0", "settle_s = 0.5")
        .replace("angles_deg = [-1440.0, 1440.0]", "angles_deg = [-180.0, 180.0]")
        .replace("rate_dps = 30.0\nacc_dps2 = 5.0\nstill_s = 10.0", "rate_dps = 120.0\nacc_dps2 = 150.0\nstill_s = 1.0")
        .replace("dwell_s = 30.0\nsettle_s = 3.0\nstill_s = 5.0", "dwell_s = 2.0\nsettle_s = 0.5\nstill_s = 1.0\nrotations = [{ axis = \"+Z\", angle_deg = 180.0, rate_dps = 120.0, acc_dps2 = 150.0 }]")
        .replace("vel_dps = 30.0           # moves between poses\nacc_dps2 = 20.0", "vel_dps = 180.0\nacc_dps2 = 200.0");
    std::fs::write(path, cfg).unwrap();
}

/// `station sim` on fresh pseudo-terminals: (process, table port, array port).
fn start_sim() -> (Child, String, String) {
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
    (sim, table, array)
}

/// The rig dies mid-run (its adapters gone), comes back on other
/// pseudo-terminals; `station resume RUN/ --config NEW` takes the new ports
/// (nothing else), and the run reaches its verdict.
#[test]
fn a_replugged_rig_resumes_on_new_ports_over_pseudo_terminals() {
    let (mut sim, table, array) = start_sim();
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("station.toml");
    write_short_config(&cfg_path, &table, &array);
    let mut run = Child(
        Command::new(station_bin())
            .args(["run", "--headless", "--config"])
            .arg(&cfg_path)
            .arg("--out")
            .arg(dir.path().join("out"))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("station run"),
    );
    // Pull the plug once the third step is under way.
    let mut out = BufReader::new(run.0.stdout.take().unwrap()).lines();
    let mut seen = Vec::new();
    for line in out.by_ref() {
        let line = line.unwrap();
        let third = line.contains("\"step_started\"") && line.contains("\"index\":2");
        seen.push(line);
        if third {
            break;
        }
    }
    // The rig comes back on other ports (started first, so that the kernel
    // cannot hand out the old pseudo-terminal numbers again).
    let (_sim2, table2, array2) = start_sim();
    let _ = sim.0.kill();
    let _ = sim.0.wait();
    seen.extend(out.map_while(|l| l.ok()));
    let status = run.0.wait().unwrap();
    let text = seen.join("\n");
    assert_eq!(status.code(), Some(2), "{text}");
    let runs = dir.path().join("out").join("runs");
    let run_dir = std::fs::read_dir(&runs)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    assert_ne!((&table, &array), (&table2, &array2));
    let new_cfg = dir.path().join("replugged.toml");
    write_short_config(&new_cfg, &table2, &array2);
    // Any other difference is refused, naming it.
    let other = dir.path().join("other.toml");
    write_short_config(&other, &table2, &array2);
    let t = std::fs::read_to_string(&other).unwrap();
    std::fs::write(&other, t.replacen("dwell_s = 2.0", "dwell_s = 3.0", 1)).unwrap();
    let refused = Command::new(station_bin())
        .args(["resume", "--headless", "--config"])
        .arg(&other)
        .arg(&run_dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert_ne!(refused.status.code(), Some(0));
    assert!(
        err.contains("dwell_s") && err.contains("new ports only"),
        "{err}"
    );
    // With a trailing slash, and the new ports.
    let slashed = format!("{}/", run_dir.display());
    let res = Command::new(station_bin())
        .args(["resume", "--headless", "--config"])
        .arg(&new_cfg)
        .arg(&slashed)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&res.stdout);
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(
        res.status.code() == Some(0) || res.status.code() == Some(1),
        "exit {:?}\n{stdout}\n{stderr}",
        res.status.code()
    );
    assert!(stdout.contains("\"verdict\""), "{stdout}");
    assert!(stderr.contains("resuming on new ports"), "{stderr}");
    let m = station::session::rundir::RunDir::open(&run_dir)
        .unwrap()
        .read_manifest()
        .unwrap();
    assert_eq!(m.config.turntable.port, table2);
    assert_eq!(m.boards[0].port, array2);
}
