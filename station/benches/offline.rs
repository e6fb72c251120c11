//! The offline solve at disk speed: `station solve --import i2nav` on a
//! 16-chip recording in the i2Nav layout the size of the published ones
//! (about 232 MB), whole process, warm page cache.
//!
//! `cargo bench -p station --bench offline -- [--scale S] [--runs N]`
//!
//! Writes the recording once (the reference procedure, dwell times scaled by
//! S so the file grows linearly; kept under the target directory), reads it
//! once to warm the page cache (and times one plain read and one SHA-256 of
//! the files, the floors of the station's pass), then runs the station
//! binary N times (default 5) and prints the median wall time, the child's
//! user and system CPU time and its peak resident memory (`ru_utime`,
//! `ru_stime`, `ru_maxrss` from `wait4`, as `/usr/bin/time -v` reports them),
//! the load average (the machine may be shared: the CPU time is the less
//! noisy number then) and the phases the solve prints with
//! `STATION_TIMINGS=1` (read, segment, build, solve, hash, write; wall and
//! CPU).

use procedures::device::ArrayConfig;
use procedures::earth::Site;
use procedures::import::i2nav;
use procedures::plan::Plan;
use procedures::synth;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn plan(scale: f64) -> Plan {
    let mut p = Plan::reference_i2nav();
    p.accel.dwell_s *= scale;
    p.accel.between_s *= scale;
    p.rate.still_s *= scale;
    p.verify.poses.clear();
    p.verify.rotations.clear();
    p
}

fn write_recording(dir: &Path, scale: f64) {
    let p = plan(scale);
    let table = drivers::turntable::geometry(3);
    let geometry = i2nav::geometry();
    let truths = synth::draw_board(7);
    let t = Instant::now();
    let run = synth::simulate(&p, &table, &Site::REFERENCE, &geometry, &truths, 7)
        .expect("the reference plan simulates");
    i2nav::write_dir(dir, &run, &geometry, &ArrayConfig::DEFAULT).expect("write the recording");
    std::fs::write(dir.join("plan.toml"), toml::to_string(&p).expect("plan")).expect("plan");
    eprintln!(
        "wrote {} ({:.1} s of simulation)",
        dir.display(),
        t.elapsed().as_secs_f64()
    );
}

fn dir_bytes(dir: &Path) -> u64 {
    (0..i2nav::CHIPS)
        .map(|i| {
            std::fs::metadata(dir.join(i2nav::file_name(i)))
                .map(|m| m.len())
                .unwrap_or(0)
        })
        .sum()
}

/// User and system CPU time of `usage`, s.
fn cpu_s(usage: &libc::rusage) -> (f64, f64) {
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    (s(usage.ru_utime), s(usage.ru_stime))
}

/// User + system CPU time of this process so far, s.
fn self_cpu_s() -> f64 {
    // SAFETY: plain FFI call with a valid out-pointer.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
    let (u, s) = cpu_s(&usage);
    u + s
}

/// One child's run: wall time (s), peak RSS (KiB), user and system CPU (s).
struct ChildRun {
    wall_s: f64,
    peak_kib: u64,
    user_s: f64,
    sys_s: f64,
}

/// One child's run and its stderr.
// The child is reaped by `wait4` (for its rusage), not `Child::wait`.
#[allow(clippy::zombie_processes)]
fn run_child(mut cmd: Command) -> (ChildRun, String) {
    let t = Instant::now();
    let child = cmd
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start the station");
    let pid = child.id() as libc::pid_t;
    let mut stderr = child.stderr.expect("stderr");
    let mut err = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut err).expect("stderr");
    let mut status = 0;
    // SAFETY: plain FFI call with valid out-pointers; `pid` is our child.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    let wall = t.elapsed().as_secs_f64();
    assert_eq!(r, pid, "wait4");
    assert!(
        libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "the station failed: {err}"
    );
    let (user_s, sys_s) = cpu_s(&usage);
    let run = ChildRun {
        wall_s: wall,
        peak_kib: usage.ru_maxrss as u64,
        user_s,
        sys_s,
    };
    (run, err)
}

/// The median of `v` (sorted in place).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse::<f64>().ok())
    };
    let scale = arg("--scale").unwrap_or(1.0);
    let runs = arg("--runs").unwrap_or(5.0).max(1.0) as usize;
    let root = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("target"))
        .join("offline-bench");
    let dir = root.join(format!("rec-x{scale}"));
    if args.iter().any(|a| a == "--write-only") {
        std::fs::create_dir_all(&dir).expect("bench directory");
        write_recording(&dir, scale);
        return;
    }
    if dir_bytes(&dir) == 0 || !dir.join("plan.toml").is_file() {
        // In a process of its own: a child's peak RSS as `wait4` reports
        // it counts the parent's peak at the `exec`, and the simulation's
        // is hundreds of MiB.
        let me = std::env::current_exe().expect("the bench's path");
        let ok = Command::new(me)
            .args(["--write-only", "--scale", &scale.to_string()])
            .status()
            .expect("start the writer");
        assert!(ok.success(), "writing the recording failed");
    }
    let bytes = dir_bytes(&dir);
    // Warm the page cache and time one plain read of every file, then one
    // SHA-256 of every file (the floor of the station's one pass, which
    // hashes what it reads), on one thread, 1 MiB at a time (the bench's
    // own peak stays small: see above).
    let each_block = |f: &mut dyn FnMut(&[u8])| {
        let mut buf = vec![0u8; 1 << 20];
        for i in 0..i2nav::CHIPS {
            let mut file = std::fs::File::open(dir.join(i2nav::file_name(i))).expect("open");
            loop {
                let k = std::io::Read::read(&mut file, &mut buf).expect("read");
                if k == 0 {
                    break;
                }
                f(&buf[..k]);
            }
        }
    };
    let (t, c) = (Instant::now(), self_cpu_s());
    let mut total = 0usize;
    each_block(&mut |b| total += b.len());
    let (read_s, read_cpu) = (t.elapsed().as_secs_f64(), self_cpu_s() - c);
    let (t, c) = (Instant::now(), self_cpu_s());
    each_block(&mut |b| {
        // A hash per block: the same work per byte as one per file.
        std::hint::black_box(<sha2::Sha256 as sha2::Digest>::digest(b));
    });
    let (hash_s, hash_cpu) = (t.elapsed().as_secs_f64(), self_cpu_s() - c);
    let station = env!("CARGO_BIN_EXE_station");
    let mut runs_out = Vec::new();
    let mut phases = String::new();
    for k in 0..runs {
        let out = root.join(format!("cal-{k}.toml"));
        let _ = std::fs::remove_file(&out);
        let mut cmd = Command::new(station);
        cmd.args(["solve", "--import", "i2nav"])
            .arg(&dir)
            .args(["--site-lat", "30.53", "--plan"])
            .arg(dir.join("plan.toml"))
            .arg("--out")
            .arg(&out)
            .env("STATION_TIMINGS", "1");
        let (run, err) = run_child(cmd);
        runs_out.push(run);
        phases = err;
        let _ = std::fs::remove_file(&out);
    }
    let mut walls: Vec<f64> = runs_out.iter().map(|r| r.wall_s).collect();
    let mut cpus: Vec<f64> = runs_out.iter().map(|r| r.user_s + r.sys_s).collect();
    let mut users: Vec<f64> = runs_out.iter().map(|r| r.user_s).collect();
    let mut syss: Vec<f64> = runs_out.iter().map(|r| r.sys_s).collect();
    let mut peaks: Vec<u64> = runs_out.iter().map(|r| r.peak_kib).collect();
    peaks.sort();
    let wall = median(&mut walls);
    let mut load = [0.0f64; 3];
    // SAFETY: plain FFI call with a valid out-pointer to 3 doubles.
    unsafe { libc::getloadavg(load.as_mut_ptr(), 3) };
    println!(
        "offline solve, 16 chips, {:.1} MB ({} samples per chip), {} runs, load average {:.2} {:.2} {:.2}:",
        bytes as f64 / 1e6,
        bytes / (i2nav::CHIPS as u64 * i2nav::SAMPLE_BYTES as u64),
        runs,
        load[0],
        load[1],
        load[2]
    );
    println!(
        "  one plain read of the files (page cache): {read_s:.3} s wall, {read_cpu:.3} s CPU ({total} bytes)"
    );
    println!(
        "  one read and SHA-256 of the files, one thread: {hash_s:.3} s wall, {hash_cpu:.3} s CPU"
    );
    println!(
        "  station solve: median wall {wall:.3} s (min {:.3}, max {:.3}), peak RSS median {:.1} MiB (max {:.1})",
        walls[0],
        walls[walls.len() - 1],
        peaks[peaks.len() / 2] as f64 / 1024.0,
        peaks[peaks.len() - 1] as f64 / 1024.0
    );
    println!(
        "  station solve CPU (user + sys of the child): median {:.3} s (min {:.3}; user {:.3}, sys {:.3})",
        median(&mut cpus),
        cpus[0],
        median(&mut users),
        median(&mut syss)
    );
    for l in phases.lines().filter(|l| l.starts_with("timing")) {
        println!("  {l}");
    }
}
