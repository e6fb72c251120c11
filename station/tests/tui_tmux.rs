//! The terminal UI in a real terminal, as a new user first meets it:
//! `station run --sim --yes --speed 3` in a 120x40 tmux window. No key is
//! pressed until the abort: the screen must follow the run by itself (it
//! never says that nothing moves once the engine has the go-ahead) and the
//! table panel lists the simulated table's two axes only.
//!
//! `station verify` shows the same screens: the set-up waits for the
//! confirmation, then the run screen follows the verification drive, then
//! the verdict.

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
                "120",
                "-y",
                "40",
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
            .expect("send-keys");
    }

    /// Every screen until one contains `text` (bounded by `limit`), each
    /// checked by `each` as it comes.
    fn watch_until(&self, text: &str, limit: Duration, mut each: impl FnMut(&str)) -> String {
        let t0 = Instant::now();
        loop {
            let s = self.screen();
            each(&s);
            if s.contains(text) {
                return s;
            }
            assert!(
                t0.elapsed() < limit,
                "screen never showed {text:?}; last screen:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(50));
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
fn with_yes_the_screen_follows_the_moving_table_without_a_key() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("out");
    let name = format!("station-tui-yes-{}", std::process::id());
    let cmd = format!(
        "{} run --sim --yes --quick --speed 3 --out {} ; sleep 30",
        env!("CARGO_BIN_EXE_station"),
        out.display()
    );
    let Some(t) = Tmux::start(&name, &cmd) else {
        return;
    };
    let mut screens = 0;
    let no_setup_screen = |s: &str| {
        assert!(
            !s.contains("Nothing moves until you confirm"),
            "the set-up screen shows while the engine has the go-ahead:\n{s}"
        );
    };
    // The table turns to the first pose: the run screen says so, untouched.
    let s = t.watch_until("MOVING", Duration::from_secs(90), |s| {
        no_setup_screen(s);
        screens += 1;
    });
    assert!(s.contains(" RUN "), "the run screen:\n{s}");
    assert!(
        s.contains("the run started: the table may move"),
        "the log says the run started:\n{s}"
    );
    // The built-in simulated table has two axes: no axis 3 listed.
    assert!(
        s.contains("axis 1 ") && s.contains("axis 2 "),
        "both axes listed:\n{s}"
    );
    assert!(
        !s.contains("axis 3 "),
        "a two-axis table lists no axis 3:\n{s}"
    );
    // Abort: the table is left stopped and disarmed, the screen says so.
    t.keys("a");
    let s = t.watch_until("stopped and disarmed", Duration::from_secs(60), |s| {
        no_setup_screen(s)
    });
    assert!(s.contains("resume"), "the resume command is named:\n{s}");
    assert!(screens > 0);
}

#[test]
fn verify_shows_the_set_up_then_the_run_then_the_verdict() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("out");
    // A calibration to verify: a quick simulated run, headless.
    let run = Command::new(env!("CARGO_BIN_EXE_station"))
        .args(["run", "--sim", "--quick", "--headless", "--out"])
        .arg(&out)
        .output()
        .expect("station run");
    assert!(
        run.status.success(),
        "the quick run failed:\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let cal = std::fs::read_dir(out.join("calibrations"))
        .expect("calibrations written")
        .filter_map(|e| e.ok())
        .map(|e| e.path().join("latest.toml"))
        .find(|p| p.is_file())
        .expect("a latest.toml");
    let name = format!("station-tui-verify-{}", std::process::id());
    let cmd = format!(
        "{} verify --sim --quick --speed 3 --out {} {} ; sleep 30",
        env!("CARGO_BIN_EXE_station"),
        out.display(),
        cal.display()
    );
    let Some(t) = Tmux::start(&name, &cmd) else {
        return;
    };
    // Nothing moves before the confirmation: the set-up screen waits.
    let s = t.watch_until(
        "Nothing moves until you confirm",
        Duration::from_secs(90),
        |_| {},
    );
    assert!(s.contains(" SET-UP "), "the set-up screen:\n{s}");
    assert!(
        s.contains("verification: "),
        "the plan is the verification drive:\n{s}"
    );
    assert!(
        !s.contains("six-position") && !s.contains("rotations "),
        "a verification names no calibration steps:\n{s}"
    );
    t.keys("Enter");
    let s = t.watch_until(" RUN ", Duration::from_secs(60), |_| {});
    assert!(
        !s.contains("Nothing moves until you confirm"),
        "the run screen replaced the set-up:\n{s}"
    );
    // The verdict of the one board, and its report.
    let s = t.watch_until(" RESULTS ", Duration::from_secs(120), |_| {});
    assert!(s.contains("1 of 1 boards PASS"), "the verdict:\n{s}");
    assert!(s.contains("-verify"), "the verification run's files:\n{s}");
}
