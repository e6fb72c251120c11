//! Soak: the station runs the quick plan several times in one process
//! (in-process simulated rig, tokio's paused clock) and its memory stays
//! flat. Its own test binary, one test, so nothing else shares the process.
//!
//! Memory is the process's resident set (`VmRSS` of /proc/self/status)
//! after each run; the allocator keeps what it once had, so a leak or a
//! buffer that grows with the runs shows as growth after the first run.

use station::config::StationConfig;
use station::devices::rig::SimRig;
use station::devices::rig::SimSpec;
use station::session::run::{self, Confirm, RunRequest};
use station::session::{engine::StopControl, events::UiEvent};
use tokio::sync::mpsc;

/// The process's resident memory, KiB.
fn rss_kib() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS in /proc/self/status")
}

/// One whole quick run of `boards` simulated boards; whether every board passed.
fn quick_run(boards: usize, seed: u64) -> bool {
    let out = tempfile::tempdir().expect("temp dir");
    let mut cfg = StationConfig::builtin();
    cfg.plan = procedures::plan::Plan::quick();
    cfg.output.dir = out.path().to_path_buf();
    let spec = SimSpec {
        seed,
        boards,
        faults: Vec::new(),
    };
    station::devices::rig::sim_config_spec(&mut cfg, &spec).expect("sim config");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .expect("runtime");
    rt.block_on(async move {
        let rig = SimRig::new(&spec, &cfg).expect("rig");
        let stop = StopControl::default();
        *stop.operator_hook.lock().unwrap() = Some(rig.operator());
        let (tx, mut rx) = mpsc::channel::<UiEvent>(4096);
        // The events are read as a UI would, and dropped.
        let drain = tokio::spawn(async move { while rx.recv().await.is_some() {} });
        let req = RunRequest {
            out_dir: cfg.output.dir.clone(),
            cfg,
            sim: Some(spec),
            resume: None,
        };
        let r = run::run(req, rig.into_devices(), tx, stop, Confirm::Auto).await;
        let _ = drain.await;
        r.expect("the quick run completes").all_pass()
    })
}

#[test]
fn memory_is_flat_over_several_runs_in_one_process() {
    const RUNS: usize = 5;
    let mut rss = Vec::with_capacity(RUNS);
    for k in 0..RUNS {
        assert!(quick_run(2, 7 + k as u64), "run {k} passes");
        rss.push(rss_kib());
    }
    eprintln!("resident memory after each run, KiB: {rss:?}");
    // Growth after the first run (which sets the allocator's pools up):
    // the last run may not hold more than the first by more than 10 % or
    // 16 MiB, and the later runs may not climb steadily.
    let first = rss[0];
    let last = rss[RUNS - 1];
    let allowed = (first / 10).max(16 * 1024);
    assert!(
        last <= first + allowed,
        "memory grew from {first} KiB after the first run to {last} KiB after run {RUNS} (allowed {allowed} KiB): {rss:?}"
    );
    let climbs = rss.windows(2).filter(|w| w[1] > w[0] + 1024).count();
    assert!(climbs < RUNS - 1, "memory climbed after every run: {rss:?}");
}
