//! One suite, every table make: the same calibration run, a fault and its
//! resume, a dead link, a refusal and a `station resume` after the station
//! was killed, each on the simulated RTC-3 and on the simulated ACUTROL3000.
//! Only the make and its wire keywords differ; what is asserted is the same.

use crate::support::*;
use station::config::TableModel;

/// The makes the station drives, and what differs between them in a test.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Make {
    Rtc3,
    Acutrol3000,
}

const MAKES: [Make; 2] = [Make::Rtc3, Make::Acutrol3000];

impl Make {
    fn model(self) -> TableModel {
        match self {
            Make::Rtc3 => TableModel::Rtc3,
            Make::Acutrol3000 => TableModel::Acutrol3000,
        }
    }
    fn cli_name(self) -> &'static str {
        match self {
            Make::Rtc3 => "rtc3",
            Make::Acutrol3000 => "acutrol3000",
        }
    }
    /// The command that starts a rotation, as the make's refusal knob names it.
    fn turn_keyword(self) -> &'static str {
        match self {
            Make::Rtc3 => "MOVR",
            Make::Acutrol3000 => "DEMAND:DELTAPOSITION",
        }
    }
    fn config(self) -> station::config::StationConfig {
        let mut cfg = base_config(true);
        cfg.turntable.model = self.model();
        cfg
    }
}

/// The run stopped with an error naming `expect`, the table is at rest
/// with its drives off (interlocks open), and the run directory reads back.
fn stopped_safely(make: Make, run: &SimRun, expect: &[&str]) -> String {
    let e = run.error_text();
    for x in expect {
        assert!(e.contains(x), "{make:?}: error should mention {x:?}: {e}");
    }
    assert!(
        run.table_safe,
        "{make:?}: table left moving or armed after: {e}"
    );
    let dir = station::session::rundir::RunDir::open(&run.run_dir()).unwrap();
    dir.read_manifest().unwrap();
    dir.read_timeline().unwrap();
    e
}

#[test]
fn the_quick_calibration_passes_on_every_make() {
    for make in MAKES {
        let run = run_sim(make.config(), spec(1, &[]), |_, _| None);
        let res = run.results();
        assert!(res.all_pass(), "{make:?}: {:?}", res.boards[0].failures);
        assert!(run.table_safe, "{make:?}: table not left safe");
        let file = load_latest(run.out.path(), &run.serials[0]);
        let (z, what) = worst_sigma(&file, &run.truths[0]);
        assert!(z < 4.5, "{make:?}: {what} is {z:.2} sigma from truth");
    }
}

#[test]
fn a_drive_fault_mid_run_stops_safely_and_a_resume_completes_on_every_make() {
    for make in MAKES {
        let s = spec(1, &["table-fault@20"]);
        let run = run_sim(make.config(), s.clone(), |_, _| None);
        stopped_safely(make, &run, &["fault latched on axis 1"]);
        let res = resume_sim(&run.run_dir(), &s).unwrap_or_else(|e| panic!("{make:?}: {e:#}"));
        assert!(res.all_pass(), "{make:?}: {:?}", res.boards[0].failures);
    }
}

#[test]
fn a_table_link_that_hangs_up_stops_the_run_and_a_resume_completes_on_every_make() {
    for make in MAKES {
        let s = spec(1, &["table-unplug@20"]);
        let run = run_sim(make.config(), s.clone(), |_, _| None);
        let e = run.error_text();
        assert!(e.contains("link lost"), "{make:?}: {e}");
        let res = resume_sim(&run.run_dir(), &s).unwrap_or_else(|e| panic!("{make:?}: {e:#}"));
        assert!(res.all_pass(), "{make:?}: {:?}", res.boards[0].failures);
    }
}

#[test]
fn a_refused_turn_stops_the_run_safely_on_every_make() {
    for make in MAKES {
        let knob = format!("refuse={}x1", make.turn_keyword());
        let run = run_sim(make.config(), spec(1, &[&knob]), |_, _| None);
        let e = stopped_safely(make, &run, &["refused"]);
        assert!(
            e.contains("rate"),
            "{make:?}: the refusal names the rotation: {e}"
        );
    }
}

#[test]
fn station_killed_mid_step_resumes_to_completion_on_every_make() {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    for make in MAKES {
        let dir = tempfile::tempdir().unwrap();
        let mut child = Command::new(station_bin())
            .args([
                "run",
                "--sim",
                "--table",
                make.cli_name(),
                "--headless",
                "--quick",
                "--speed",
                "4",
                "--out",
            ])
            .arg(dir.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut run_dir = None;
        for line in BufReader::new(child.stdout.take().unwrap()).lines() {
            let line = line.unwrap();
            let v: serde_json::Value = serde_json::from_str(&line).unwrap();
            if v["event"] == "setup" {
                run_dir = Some(v["run_dir"].as_str().unwrap().to_string());
            }
            if v["event"] == "progress" && v["index"] == 4 && v["fraction"].as_f64().unwrap() > 0.3
            {
                break;
            }
        }
        // SIGKILL: no clean-up at all.
        child.kill().unwrap();
        child.wait().unwrap();
        let run_dir = run_dir.expect("setup event");
        let out = Command::new(station_bin())
            .args(["resume", "--headless", &run_dir])
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_eq!(
            out.status.code(),
            Some(0),
            "{make:?}: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(stdout.contains("resuming at step 5"), "{make:?}: {stdout}");
        let verdict = stdout.lines().find(|l| l.contains("\"verdict\"")).unwrap();
        assert!(verdict.contains("\"pass\":true"), "{make:?}: {verdict}");
        // The resumed run drove the same make.
        let m = station::session::rundir::RunDir::open(std::path::Path::new(&run_dir))
            .unwrap()
            .read_manifest()
            .unwrap();
        assert_eq!(m.config.turntable.model, make.model());
    }
}
