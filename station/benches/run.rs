//! A whole simulated run of the reference plan, whole process:
//! `station run --sim --headless --yes` with 1 and 4 boards, median wall
//! time and peak resident memory of the child (`ru_maxrss` from `wait4`, as
//! `/usr/bin/time -v` reports it).
//!
//! `cargo bench -p station --bench run -- [--runs N] [--quick]`

use std::process::Command;
use std::time::Instant;

/// Wall time (s) and peak RSS (KiB) of one child.
// The child is reaped by `wait4` (for its rusage), not `Child::wait`.
#[allow(clippy::zombie_processes)]
fn run_child(mut cmd: Command) -> (f64, u64) {
    let t = Instant::now();
    let child = cmd
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start the station");
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: plain FFI call with valid out-pointers; `pid` is our child.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    let wall = t.elapsed().as_secs_f64();
    assert_eq!(r, pid, "wait4");
    assert!(libc::WIFEXITED(status), "the station was killed");
    (wall, usage.ru_maxrss as u64)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let runs = args
        .iter()
        .position(|a| a == "--runs")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse::<usize>().ok())
        .unwrap_or(3)
        .max(1);
    let quick = args.iter().any(|a| a == "--quick");
    let station = env!("CARGO_BIN_EXE_station");
    for boards in [1usize, 4] {
        let mut walls = Vec::new();
        let mut peaks = Vec::new();
        for _ in 0..runs {
            let out = tempfile::tempdir().expect("temp dir");
            let mut cmd = Command::new(station);
            cmd.args(["run", "--sim", "--headless", "--yes", "--boards"])
                .arg(boards.to_string())
                .arg("--out")
                .arg(out.path());
            if quick {
                cmd.arg("--quick");
            }
            let (w, p) = run_child(cmd);
            walls.push(w);
            peaks.push(p);
        }
        walls.sort_by(f64::total_cmp);
        peaks.sort();
        println!(
            "station run --sim --headless{} --boards {boards}: median wall {:.2} s, peak RSS median {:.1} MiB (max {:.1}), {runs} runs",
            if quick { " --quick" } else { "" },
            walls[runs / 2],
            peaks[runs / 2] as f64 / 1024.0,
            peaks[runs - 1] as f64 / 1024.0
        );
    }
}
