//! The terminal UI in a real terminal: tmux runs `station run --sim`, the
//! test reads the screen with `capture-pane`, confirms the set-up, watches
//! the run and results screens, and aborts a run mid-rotation.

use crate::support::station_bin;
use std::process::Command;
use std::time::{Duration, Instant};

struct Tmux {
    name: String,
}

impl Tmux {
    fn start(name: &str, cmd: &str) -> Option<Tmux> {
        if Command::new("tmux").arg("-V").output().is_err() {
            if std::env::var_os("CI").is_some() {
                panic!("tmux is required in CI (.ci/run installs it)");
            }
            eprintln!("tmux not installed: skipping the terminal UI test");
            return None;
        }
        let ok = Command::new("tmux")
            .args([
                "new-session",
                "-d",
                "-x",
                "100",
                "-y",
                "32",
                "-s",
                name,
                cmd,
            ])
            .status()
            .expect("tmux")
            .success();
        assert!(ok, "tmux new-session failed");
        Some(Tmux { name: name.into() })
    }
    fn screen(&self) -> String {
        let out = Command::new("tmux")
            .args(["capture-pane", "-p", "-t", &self.name])
            .output()
            .expect("capture-pane");
        String::from_utf8_lossy(&out.stdout).into_owned()
    }
    fn keys(&self, k: &str) {
        Command::new("tmux")
            .args(["send-keys", "-t", &self.name, k])
            .status()
            .unwrap();
    }
    /// Wait (bounded) until the screen contains `text`.
    fn wait_for(&self, text: &str, limit: Duration) -> String {
        let t0 = Instant::now();
        loop {
            let s = self.screen();
            if s.contains(text) {
                return s;
            }
            if t0.elapsed() > limit {
                panic!("screen never showed {text:?}; last screen:\n{s}");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["kill-session", "-t", &self.name])
            .status();
    }
}

#[test]
fn setup_run_and_results_screens_then_abort_mid_rotation() {
    let dir = tempfile::tempdir().unwrap();
    let bin = station_bin();
    let out = dir.path().join("out");
    let name = format!("station-e2e-{}", std::process::id());
    // A complete run, as fast as the simulation goes.
    let cmd = format!(
        "{} run --sim --quick --out {} ; sleep 30",
        bin.display(),
        out.display()
    );
    let Some(t) = Tmux::start(&name, &cmd) else {
        return;
    };
    let s = t.wait_for("confirm", Duration::from_secs(60));
    assert!(
        s.contains("IMU16-"),
        "set-up screen shows the board serial:\n{s}"
    );
    t.keys("Enter");
    let s = t.wait_for("PASS", Duration::from_secs(120));
    assert!(
        s.contains("chip") || s.contains("Chip"),
        "results screen:\n{s}"
    );
    t.keys("q");
    drop(t);

    // A run at 2x real time, aborted during a rotation.
    let out2 = dir.path().join("out2");
    let name2 = format!("station-e2e-abort-{}", std::process::id());
    let cmd = format!(
        "{} run --sim --quick --speed 2 --out {} ; sleep 30",
        bin.display(),
        out2.display()
    );
    let t = Tmux::start(&name2, &cmd).unwrap();
    t.wait_for("confirm", Duration::from_secs(60));
    t.keys("Enter");
    t.wait_for("rate +X", Duration::from_secs(120));
    // Let the rotation get going.
    std::thread::sleep(Duration::from_millis(1500));
    t.keys("a");
    let s = t.wait_for("stopped and disarmed", Duration::from_secs(60));
    assert!(
        s.contains("resume"),
        "aborted screen names the resume command:\n{s}"
    );
    // The run directory is consistent: its timeline is readable.
    let runs = out2.join("runs");
    let run = std::fs::read_dir(&runs)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    assert!(run.join("run.toml").is_file());
}
