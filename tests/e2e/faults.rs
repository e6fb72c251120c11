//! Faults survived: each run either completes within tolerance, or stops with
//! a clear reason, the table stopped and disarmed, and the run directory
//! consistent so that `resume` finishes it.

use crate::support::*;
use drivers::turntable::sim::{WireDir, WireLine};
use futures::FutureExt;
use procedures::exec::ExecEvent;
use procedures::timeline::MarkLabel;
use station::session::events::UiEvent;

fn assert_stopped_safely(run: &SimRun, expect: &[&str]) -> String {
    let e = run.error_text();
    for x in expect {
        assert!(e.contains(x), "error should mention {x:?}: {e}");
    }
    assert!(run.table_safe, "table left moving or armed after: {e}");
    assert!(e.contains("stopped and disarmed"), "{e}");
    // The run directory is consistent: manifest and timeline read back.
    let dir = station::session::rundir::RunDir::open(&run.run_dir()).unwrap();
    dir.read_manifest().unwrap();
    dir.read_timeline().unwrap();
    e
}

/// The run passed and board 1's calibration is within 4.5 sigma of truth.
fn passes_near_truth(run: &SimRun) {
    let res = run.results();
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
    let file = load_latest(run.out.path(), &run.serials[0]);
    let (z, what) = worst_sigma(&file, &run.truths[0]);
    assert!(z < 4.5, "{what} is {z:.2} sigma from truth");
}

#[test]
fn byte_errors_at_1e4_are_counted_and_the_calibration_holds() {
    let run = run_sim(base_config(false), spec(1, &["ber=1e-4"]), |_, _| None);
    let res = run.results();
    let b = &res.boards[0];
    assert!(b.counters.crc_failures > 100, "{:?}", b.counters);
    assert!(
        b.counters.resyncs > 0 && b.counters.lost_frames > 0,
        "{:?}",
        b.counters
    );
    passes_near_truth(&run);
}

#[test]
fn a_burst_of_lost_frames_repeats_the_step() {
    let cfg = base_config(true);
    let s = spec(1, &[]);
    let t = clean_mark_s(&cfg, &s, "accel 3/6", MarkLabel::StepStart);
    let burst = format!("drop=1@{:.3}:300", t + 1.0);
    let run = run_sim(cfg, spec(1, &[&burst]), |_, _| None);
    let reps = run.repeated();
    assert!(
        reps.iter()
            .any(|r| r.contains("frames lost") && r.contains("accel 3/6")),
        "{reps:?}"
    );
    assert!(run.results().all_pass());
    assert!(run.results().boards[0].counters.lost_frames >= 300);
}

#[test]
fn a_dead_chip_fails_alone_with_its_reason() {
    let run = run_sim(base_config(true), spec(1, &["dead-chip=1:5"]), |_, _| None);
    let res = run.results();
    let b = &res.boards[0];
    let c5 = &b.chips[5];
    assert!(!c5.pass);
    let reason = c5.reason.clone().unwrap_or_default();
    assert!(
        reason.contains("dead") || reason.contains("no valid"),
        "{reason}"
    );
    for c in b.chips.iter().filter(|c| c.index != 5) {
        assert!(c.pass, "chip {} failed: {:?}", c.index, c.reason);
    }
    assert!(!b.pass, "a board with a dead chip is not a good board");
    assert!(
        b.failures.iter().any(|f| f.contains("chip 5")),
        "{:?}",
        b.failures
    );
    assert!(
        run.warnings().iter().any(|w| w.contains("chip 5")),
        "{:?}",
        run.warnings()
    );
}

#[test]
fn array_unplugged_mid_step_stops_safely_and_resume_completes() {
    let cfg = base_config(true);
    let s = spec(1, &[]);
    let t = clean_mark_s(&cfg, &s, "rate +Y", MarkLabel::MotionStart);
    let unplug = format!("unplug=1@{:.3}", t + 0.5);
    let sp = spec(1, &[&unplug]);
    let run = run_sim(cfg, sp.clone(), |_, _| None);
    assert_stopped_safely(&run, &["link"]);
    let res = resume_sim(&run.run_dir(), &sp).expect("resume");
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
    let file = load_latest(run.out.path(), &run.serials[0]);
    let (z, what) = worst_sigma(&file, &run.truths[0]);
    assert!(z < 4.5, "{what} is {z:.2} sigma from truth");
}

#[test]
fn a_refused_motion_command_stops_safely() {
    let run = run_sim(base_config(true), spec(1, &["refuse=MOVRx1"]), |_, _| None);
    assert_stopped_safely(&run, &["MOVR", "refused"]);
}

/// The station's query timeout (the RTC-3 client's default), s.
const QUERY_TIMEOUT_S: f64 = 0.25;

/// The host line after `i` in the wire log, with its index.
fn next_host_line(wire: &[WireLine], i: usize) -> (usize, &WireLine) {
    wire.iter()
        .enumerate()
        .skip(i + 1)
        .find(|(_, l)| l.dir == WireDir::Host)
        .unwrap_or_else(|| panic!("no host line after {:?}", wire[i]))
}

#[test]
fn a_query_reply_that_never_comes_is_retried() {
    let run = run_sim(
        base_config(true),
        spec(1, &["no-reply=STATUS?x2"]),
        |_, _| None,
    );
    assert!(run.results().all_pass());
    let wire = run.table.wire_log();
    // The fault fired: exactly two replies were never sent, both to STATUS?.
    let dropped: Vec<&WireLine> = wire.iter().filter(|l| l.dir == WireDir::NoReply).collect();
    assert_eq!(dropped.len(), 2, "{dropped:?}");
    assert!(dropped.iter().all(|l| l.body().starts_with("STATUS?")));
    // What the station did: once the query timeout ran out it asked the
    // same query again under a new tag, twice, and took the third reply.
    let first = wire
        .iter()
        .position(|l| l.dir == WireDir::Host && l.tag() == dropped[0].tag())
        .expect("the unanswered query was received");
    let query = wire[first].body().to_string();
    let mut tags = vec![wire[first].tag().expect("tagged")];
    let mut at = first;
    for attempt in 1..=2 {
        let (i, retry) = next_host_line(&wire, at);
        assert_eq!(retry.body(), query, "attempt {attempt} repeats the query");
        let tag = retry.tag().expect("tagged");
        assert!(
            !tags.contains(&tag),
            "attempt {attempt} has a new tag: {retry:?}"
        );
        let waited = retry.t_s - wire[at].t_s;
        assert!(
            waited >= QUERY_TIMEOUT_S - 1e-3,
            "attempt {attempt} came only {waited:.3} s after the one before: not after a timeout"
        );
        tags.push(tag);
        at = i;
    }
    assert_eq!(
        dropped[1].tag(),
        Some(tags[1]),
        "the first retry went unanswered too"
    );
    let answered = wire[at..]
        .iter()
        .find(|l| l.dir == WireDir::Controller && l.tag() == Some(tags[2]))
        .expect("the second retry was answered");
    assert!(answered.body().starts_with("OK"), "{answered:?}");
    // No reply came late: none was dropped as late.
    let link = run.table_link.as_ref().expect("an RTC-3 rig");
    assert_eq!(link.late_replies(), 0);
}

#[test]
fn a_motion_reply_that_never_comes_stops_safely() {
    let run = run_sim(base_config(true), spec(1, &["no-reply=MOVRx1"]), |_, _| {
        None
    });
    assert_stopped_safely(&run, &["MOVR", "no reply"]);
}

#[test]
fn a_late_reply_after_a_timeout_is_discarded() {
    let run = run_sim(
        base_config(true),
        spec(1, &["late-reply=STATUS?:400x1"]),
        |_, _| None,
    );
    assert!(run.results().all_pass());
    let wire = run.table.wire_log();
    // The fault fired: one STATUS? was answered 400 ms late, after the
    // station's timeout had run out.
    let late: Vec<(usize, &WireLine)> = wire
        .iter()
        .enumerate()
        .filter(|(_, l)| l.dir == WireDir::Controller && l.tag().is_some())
        .filter(|(i, l)| {
            let asked = wire[..*i]
                .iter()
                .rev()
                .find(|h| h.dir == WireDir::Host && h.tag() == l.tag())
                .expect("a reply answers a host line");
            l.t_s - asked.t_s > QUERY_TIMEOUT_S
        })
        .collect();
    assert_eq!(late.len(), 1, "{late:?}");
    let (i, reply) = late[0];
    let asked = wire[..i]
        .iter()
        .rev()
        .find(|h| h.dir == WireDir::Host && h.tag() == reply.tag())
        .expect("asked");
    assert!(asked.body().starts_with("STATUS?"), "{asked:?}");
    assert!(
        reply.t_s - asked.t_s >= 0.4 - 1e-3,
        "{asked:?} -> {reply:?}"
    );
    // What the station did: it had asked again under a new tag (the
    // controller takes that line up once it has sent the late one) ...
    let (_, retry) = next_host_line(&wire, i);
    assert_eq!(retry.body(), asked.body(), "the query is asked again");
    assert_ne!(retry.tag(), asked.tag());
    assert!(
        wire[i..]
            .iter()
            .any(|l| l.dir == WireDir::Controller && l.tag() == retry.tag()),
        "the retry is answered"
    );
    // ... and dropped the late line by its tag: exactly one, this one.
    let link = run.table_link.as_ref().expect("an RTC-3 rig");
    assert_eq!(link.late_replies(), 1);
}

#[test]
fn a_fault_latched_mid_rotation_stops_the_step_at_once() {
    let run = run_sim(
        base_config(false),
        spec(1, &["table-fault-after=900"]),
        |_, _| None,
    );
    let e = assert_stopped_safely(&run, &["DRIVE_FAULT", "rate +Z"]);
    insta::with_settings!({filters => vec![
        (r"/tmp/\.tmp\w+", "<tmp>"),
        (r"\d{8}T\d{6}Z(-\d+)?", "<time>"),
    ]}, {
        insta::assert_snapshot!("fault_mid_rotation", e.lines().next().unwrap().to_string());
    });
    let res = resume_sim(&run.run_dir(), &spec(1, &["table-fault-after=900"])).expect("resume");
    assert!(res.all_pass());
}

#[test]
fn the_e_stop_stops_safely() {
    let cfg = base_config(true);
    let s = spec(1, &[]);
    let t = clean_mark_s(&cfg, &s, "rate +X", MarkLabel::MotionStart);
    let run = run_sim(cfg, spec(1, &[&format!("estop@{:.3}", t + 0.3)]), |_, _| {
        None
    });
    assert_stopped_safely(&run, &["e-stop"]);
}

#[test]
fn a_watchdog_trip_stops_safely() {
    let cfg = base_config(true);
    let s = spec(1, &[]);
    let t = clean_mark_s(&cfg, &s, "accel 2/6", MarkLabel::StepStart);
    let run = run_sim(
        cfg,
        spec(1, &[&format!("watchdog@{:.3}", t + 1.0)]),
        |_, _| None,
    );
    assert_stopped_safely(&run, &["watchdog"]);
}

#[test]
fn a_chip_saturating_during_rotations_stops_the_run_with_the_reason() {
    // 20x gain: 120 deg/s reads as 2400 deg/s, beyond the 2000 dps rails.
    let mut cfg = base_config(true);
    cfg.plan.rate.rate_dps = 120.0;
    cfg.plan.rate.angles_deg = vec![-360.0, 360.0];
    let run = run_sim(cfg, spec(1, &["saturate=1:3"]), |_, _| None);
    let e = assert_stopped_safely(&run, &["chip 3 saturated"]);
    assert!(e.contains("quality check"), "{e}");
    assert!(
        run.repeated()
            .iter()
            .any(|r| r.contains("chip 3 saturated"))
    );
}

#[test]
fn operator_abort_mid_rotation_sends_the_abort_at_once() {
    let cfg = base_config(false);
    let s = spec(1, &[]);
    let t = clean_mark_s(&cfg, &s, "rate +Z -1440", MarkLabel::MotionStart);
    let run = run_sim(cfg, s.clone(), move |rig, stop| {
        let table = rig.table.clone();
        Some(tokio::spawn(async move {
            let at = table.instant_of(t + 20.0);
            tokio::time::sleep_until(at).await;
            let before = table.status();
            assert!(
                before.axes[0].rate_dps.abs() > 29.0,
                "not rotating: {before:?}"
            );
            stop.abort();
            // The abort ramp stops 30 deg/s within 0.2 s: nothing waits for
            // the executor's next poll.
            tokio::time::sleep(std::time::Duration::from_millis(300)).await;
            let after = table.status();
            assert!(
                after.axes.iter().all(|a| a.rate_dps == 0.0),
                "still turning: {after:?}"
            );
            assert!(
                after.axes.iter().any(|a| a.stat & (1 << 8) != 0),
                "ABORTED not latched: {after:?}"
            );
        }))
    });
    let e = assert_stopped_safely(&run, &["operator abort"]);
    assert!(e.contains("rate +Z -1440"), "{e}");
    assert!(!run.events.iter().any(|e| matches!(e, UiEvent::Exec(ExecEvent::StepFinished { record, .. }) if record.name.starts_with("rate +Z -1440"))));
    // The interrupted rotation is done again from its start on resume.
    let res = resume_sim(&run.run_dir(), &s).expect("resume");
    assert!(res.all_pass());
    let file = load_latest(run.out.path(), &run.serials[0]);
    let (z, what) = worst_sigma(&file, &run.truths[0]);
    assert!(z < 4.5, "{what} is {z:.2} sigma from truth");
}

// `station resume` after a kill: tests/e2e/makes.rs, on every make.

use procedures::device::{DeviceResult, Profile};

/// A table whose driver crashes (panics) once, during a rotation.
struct CrashingTable {
    inner: Box<dyn procedures::device::Turntable>,
    polls_while_moving: u32,
    crashed: bool,
}

#[async_trait::async_trait]
impl procedures::device::Turntable for CrashingTable {
    fn port(&self) -> &str {
        self.inner.port()
    }
    async fn connect(&mut self) -> DeviceResult<procedures::device::TableInfo> {
        self.inner.connect().await
    }
    async fn state(&mut self) -> DeviceResult<procedures::device::TableSnapshot> {
        let s = self.inner.state().await?;
        if !self.crashed && s.axes.iter().any(|a| a.rate_dps.abs() > 10.0) {
            self.polls_while_moving += 1;
            if self.polls_while_moving > 20 {
                self.crashed = true;
                panic!("simulated crash inside a step");
            }
        }
        Ok(s)
    }
    async fn arm(&mut self) -> DeviceResult<()> {
        self.inner.arm().await
    }
    async fn move_to(&mut self, axis: u8, deg: f64, p: Profile) -> DeviceResult<()> {
        self.inner.move_to(axis, deg, p).await
    }
    async fn turn_by(&mut self, axis: u8, deg: f64, p: Profile) -> DeviceResult<()> {
        self.inner.turn_by(axis, deg, p).await
    }
    async fn hold_rate(&mut self, axis: u8, dps: f64, acc: f64) -> DeviceResult<()> {
        self.inner.hold_rate(axis, dps, acc).await
    }
    async fn stop(&mut self) -> DeviceResult<()> {
        self.inner.stop().await
    }
    async fn disarm(&mut self) -> DeviceResult<()> {
        self.inner.disarm().await
    }
    async fn clear_faults(&mut self) -> DeviceResult<()> {
        self.inner.clear_faults().await
    }
    async fn time_mark(&mut self) -> DeviceResult<procedures::device::Mark> {
        self.inner.time_mark().await
    }
    fn subscribe(&self) -> tokio::sync::broadcast::Receiver<procedures::device::TableEvent> {
        self.inner.subscribe()
    }
    fn abort_switch(&self) -> std::sync::Arc<dyn procedures::device::AbortSwitch> {
        self.inner.abort_switch()
    }
}

#[test]
fn a_crash_inside_a_rotation_leaves_the_table_stopped() {
    let cfg = base_config(true);
    let mut cfg2 = cfg.clone();
    let s = spec(1, &[]);
    station::devices::rig::sim_config_spec(&mut cfg2, &s).unwrap();
    let rt = runtime();
    rt.block_on(async move {
        let rig = station::devices::rig::SimRig::new(&s, &cfg2).unwrap();
        let handle = rig.table.clone();
        let devices = rig.into_devices();
        let mut table = CrashingTable {
            inner: devices.table,
            polls_while_moving: 0,
            crashed: false,
        };
        use procedures::device::Turntable;
        let info = table.connect().await.unwrap();
        let steps = cfg2
            .plan
            .resolve(
                &cfg2.turntable.geometry(),
                &procedures::plan::PlanLimits {
                    table: Some(info),
                    gyro_fs_dps: 2000.0,
                },
            )
            .unwrap();
        struct Accept;
        #[async_trait::async_trait]
        impl procedures::exec::StepSink for Accept {
            async fn step_done(
                &mut self,
                _: &procedures::timeline::StepRecord,
            ) -> Result<procedures::exec::Quality, procedures::exec::ExecError> {
                Ok(procedures::exec::Quality::Accept)
            }
        }
        let (tx, _rx) = tokio::sync::mpsc::channel(1 << 16);
        let first_rate = steps
            .iter()
            .position(|s| s.name.starts_with("rate"))
            .unwrap();
        let crash = {
            let mut exec = procedures::exec::Executor::new(
                &mut table,
                2,
                tx,
                tokio_util::sync::CancellationToken::new(),
                procedures::exec::ExecOptions::default(),
            );
            let mut sink = Accept;
            std::panic::AssertUnwindSafe(exec.run(&steps, first_rate, 1, &mut sink))
                .catch_unwind()
                .await
        };
        assert!(
            crash.is_err(),
            "the crash propagates after the table is made safe"
        );
        let st = handle.status();
        assert!(
            st.axes
                .iter()
                .all(|a| a.rate_dps == 0.0 && a.stat & 0b11 == 0),
            "{st:?}"
        );
    });
}

#[test]
fn a_stop_in_the_verification_drive_resumes_with_the_calibration_solved_before_it() {
    let cfg = base_config(true);
    let s = spec(1, &[]);
    let t = clean_mark_s(&cfg, &s, "verify rate", MarkLabel::MotionStart);
    let sp = spec(1, &[&format!("unplug=1@{:.3}", t + 1.0)]);
    let run = run_sim(cfg, sp.clone(), |_, _| None);
    assert_stopped_safely(&run, &["link"]);
    let serial = &run.serials[0];
    // The solve was written before the drive; no calibration file yet.
    let solved = run
        .run_dir()
        .join(serial)
        .join(station::session::finish::SOLVED_FILE);
    let before = std::fs::read(&solved).expect("solved calibration written before the drive");
    assert!(
        !run.out.path().join("calibrations").join(serial).exists(),
        "a calibration file before its verification"
    );
    // A report of the stopped run judges only what was driven: no pass.
    station::commands::report::cmd_report(&run.run_dir()).unwrap();
    let md = std::fs::read_to_string(run.run_dir().join(serial).join("report.md")).unwrap();
    assert!(
        md.contains("| Verdict | FAIL |") && md.contains("the verification drive is incomplete"),
        "{md}"
    );
    let res = resume_sim(&run.run_dir(), &sp).expect("resume");
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
    // The resume applied the same file, untouched, and the final calibration
    // carries exactly its values.
    assert_eq!(std::fs::read(&solved).unwrap(), before);
    let file = load_latest(run.out.path(), serial);
    let solved = reports::calfile::load(&solved).unwrap();
    assert_eq!(solved.chip_calibrations(), file.chip_calibrations());
}

/// The first step of a session numbers its SYNC pulses: when it is repeated,
/// the repeat is still placed on the board clock (its marks count from the
/// rejected attempt's).
#[test]
fn a_burst_in_the_first_step_repeats_it_and_the_run_completes() {
    let cfg = base_config(true);
    let s = spec(1, &[]);
    let t = clean_mark_s(&cfg, &s, "accel 1/6", MarkLabel::StepStart);
    let burst = format!("drop=1@{:.3}:300", t + 1.0);
    let run = run_sim(cfg, spec(1, &[&burst]), |_, _| None);
    let reps = run.repeated();
    assert_eq!(reps.len(), 1, "{reps:?}");
    assert!(reps[0].contains("accel 1/6"), "{reps:?}");
    passes_near_truth(&run);
}

/// A board that resynchronises its clock (status bit 3) in the middle of a
/// rotation: that step cannot be placed on the board's clock and is
/// repeated; the steps after it are placed on the new clock, and the
/// calibration holds. A jump back in time between steps needs no repeat.
#[test]
fn a_board_clock_resync_repeats_the_step_it_falls_in() {
    let cfg = base_config(true);
    let s = spec(1, &[]);
    let t = clean_mark_s(&cfg, &s, "rate +Y -90", MarkLabel::MotionStart);
    let t_between = clean_mark_s(&cfg, &s, "accel 3/6", MarkLabel::StepStart) - 0.3;
    let forward = format!("clock-resync=1@{:.3}:7.5", t + 0.5);
    let back = format!("clock-resync=1@{t_between:.3}:-40");
    let run = run_sim(cfg, spec(1, &[&forward, &back]), |_, _| None);
    let reps = run.repeated();
    assert_eq!(reps.len(), 1, "{reps:?}");
    assert!(
        reps[0].contains("resynchronised its clock during 'rate +Y -90 deg'"),
        "{reps:?}"
    );
    passes_near_truth(&run);
}

// ------------------------------------------------------------ fault campaign
//
// One test per fault: the fault hits a quick run at a known point, the run
// either reaches a verdict or stops safely with its reason, and a resume on
// the rig as it is then (the one-shot fault gone) reaches a verdict.

use procedures::timeline::StepRecord;
use std::sync::OnceLock;

/// The step records of a clean quick run of `spec(1, &[])` (deterministic:
/// faults are aimed at its marks).
fn clean_quick() -> &'static [StepRecord] {
    static CLEAN: OnceLock<Vec<StepRecord>> = OnceLock::new();
    CLEAN.get_or_init(|| {
        let run = run_sim(base_config(true), spec(1, &[]), |_, _| None);
        let dir = station::session::rundir::RunDir::open(&run.run_dir()).unwrap();
        dir.read_timeline()
            .unwrap()
            .into_iter()
            .map(|l| l.record)
            .collect()
    })
}

/// Controller time (s) of a mark of the first step named `prefix*` in the
/// clean quick run.
fn quick_mark_s(prefix: &str, label: MarkLabel) -> f64 {
    let rec = clean_quick()
        .iter()
        .find(|r| r.name.starts_with(prefix))
        .unwrap_or_else(|| panic!("no step named {prefix}*"));
    rec.mark(label).expect("mark").t_ms as f64 / 1000.0
}

/// What the first run of a case must do.
enum First {
    /// Reach a verdict (the fault is survived).
    Verdict,
    /// Stop with an error naming all of these, table made safe.
    Stops(&'static [&'static str]),
    /// Stop because the table went silent: the error says it could not be
    /// confirmed stopped.
    StopsUnconfirmed,
}

/// Run one fault case; returns the first run and the resume's results (the
/// first run's results when it reached a verdict).
fn fault_case(faults: &[String], first: First) -> (SimRun, station::session::events::RunResults) {
    let f: Vec<&str> = faults.iter().map(String::as_str).collect();
    let sp = spec(1, &f);
    let run = run_sim(base_config(true), sp.clone(), |_, _| None);
    match first {
        First::Verdict => {
            let res = run.results().clone();
            (run, res)
        }
        First::Stops(expect) => {
            assert_stopped_safely(&run, expect);
            let res = resume_sim(&run.run_dir(), &sp).expect("resume to a verdict");
            (run, res)
        }
        First::StopsUnconfirmed => {
            let e = run.error_text();
            assert!(e.contains("COULD NOT BE CONFIRMED STOPPED"), "{e}");
            let res = resume_sim(&run.run_dir(), &sp).expect("resume to a verdict");
            (run, res)
        }
    }
}

#[test]
fn campaign_link_noise() {
    let (run, res) = fault_case(&["ber=1e-4".into()], First::Verdict);
    assert!(
        res.boards[0].counters.crc_failures > 0,
        "{:?}",
        res.boards[0].counters
    );
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
    drop(run);
}

#[test]
fn campaign_frame_drops() {
    let t = quick_mark_s("accel 3/6", MarkLabel::StepStart);
    let (run, res) = fault_case(&[format!("drop=1@{:.3}:300", t + 1.0)], First::Verdict);
    assert!(
        run.repeated().iter().any(|r| r.contains("accel 3/6")),
        "{:?}",
        run.repeated()
    );
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
}

#[test]
fn campaign_dead_chip() {
    let (_run, res) = fault_case(&["dead-chip=1:5".into()], First::Verdict);
    let b = &res.boards[0];
    assert!(!b.chips[5].pass && !b.pass);
    assert!(b.chips.iter().filter(|c| c.index != 5).all(|c| c.pass));
}

/// The drive faults mid-rotation; the resume finds the table still faulted:
/// nobody clears it but the operator, and the run record says who did.
#[test]
fn campaign_drive_fault_mid_rotation_is_cleared_only_by_the_operator() {
    let t = quick_mark_s("rate +Z", MarkLabel::MotionStart);
    let sp = spec(1, &[&format!("table-fault@{:.3}", t + 0.3)]);
    let run = run_sim(base_config(true), sp.clone(), |_, _| None);
    assert_stopped_safely(&run, &["DRIVE_FAULT", "rate +Z"]);
    let dir = run.run_dir();
    let lines_before = station::session::rundir::RunDir::open(&dir)
        .unwrap()
        .read_timeline()
        .unwrap()
        .len();
    // The table as found: the drive fault still latched.
    let faulted = spec(1, &["latched-fault"]);
    let (r, events) = resume_on(&dir, &faulted, None);
    let e = format!(
        "{:#}",
        r.map(drop)
            .expect_err("a resume that clears nothing by itself")
    );
    assert!(
        e.contains("latched faults") && e.contains("DRIVE_FAULT") && e.contains("--clear-faults"),
        "{e}"
    );
    assert!(
        !warnings_of(&events).iter().any(|w| w.contains("RESET")),
        "{:?}",
        warnings_of(&events)
    );
    let d = station::session::rundir::RunDir::open(&dir).unwrap();
    assert_eq!(
        d.read_timeline().unwrap().len(),
        lines_before,
        "nothing ran"
    );
    assert!(d.read_manifest().unwrap().fault_clears.is_empty());
    // The operator says so.
    let (r, _) = resume_on(&dir, &faulted, Some("operator T. Tester (--clear-faults)"));
    let res = r.expect("resume after the operator's clear");
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
    let m = d.read_manifest().unwrap();
    assert_eq!(m.fault_clears.len(), 1, "{:?}", m.fault_clears);
    let c = &m.fault_clears[0];
    assert!(
        c.by.contains("T. Tester") && c.by.contains("--clear-faults"),
        "{c:?}"
    );
    assert!(
        c.cleared.contains("axis 1") && c.cleared.contains("DRIVE_FAULT"),
        "{c:?}"
    );
    assert!(!c.time_utc.is_empty());
}

#[test]
fn campaign_board_hang_up() {
    let t = quick_mark_s("rate +Y", MarkLabel::MotionStart);
    let (_run, res) = fault_case(
        &[format!("unplug=1@{:.3}", t + 0.5)],
        First::Stops(&["link"]),
    );
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
}

#[test]
fn campaign_e_stop() {
    let t = quick_mark_s("rate +X", MarkLabel::MotionStart);
    let (_run, res) = fault_case(
        &[format!("estop@{:.3}", t + 0.3)],
        First::Stops(&["e-stop"]),
    );
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
}

#[test]
fn campaign_watchdog() {
    let t = quick_mark_s("accel 2/6", MarkLabel::StepStart);
    let (_run, res) = fault_case(
        &[format!("watchdog@{:.3}", t + 1.0)],
        First::Stops(&["watchdog"]),
    );
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
}

/// The table's link dies at `t_s`: the abort byte goes out at once, the
/// operator is told at once, the station gives up within a few seconds with
/// the error that the table could not be confirmed stopped, and a resume
/// finishes the run.
fn table_link_dead_at(t_s: f64) {
    let (run, res) = fault_case(&[format!("table-dead@{t_s:.3}")], First::StopsUnconfirmed);
    assert!(run.table.abort_bytes_sent() >= 1, "no abort byte sent");
    let w = run.warnings();
    assert!(
        w.iter()
            .any(|w| w.contains("not answering") && w.contains("abort sent")),
        "{w:?}"
    );
    // Simulated controller time, not wall-clock: the give-up is bounded.
    let took = run.ended_s - t_s;
    assert!(took < 8.0, "gave up {took:.1} s after the link died");
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
}

#[test]
fn campaign_table_link_dead_during_a_move() {
    // Right after 'accel 2/6' ends the table moves to the next pose.
    table_link_dead_at(quick_mark_s("accel 2/6", MarkLabel::StepEnd) + 0.3);
}

#[test]
fn campaign_table_link_dead_during_a_rotation() {
    table_link_dead_at(quick_mark_s("rate +Y", MarkLabel::MotionStart) + 0.5);
}

#[test]
fn campaign_table_link_dead_while_still() {
    table_link_dead_at(quick_mark_s("accel 3/6", MarkLabel::StepStart) + 1.0);
}

/// Where the manual leaves room: a motion that starts a servo tick before
/// the MARK sent just before it, and servo jitter after every motion's end,
/// cost no repeat and no accuracy.
#[test]
fn motion_edges_a_tick_early_and_servo_jitter_are_tolerated() {
    let run = run_sim(
        base_config(true),
        spec(1, &["table-lead=1", "table-jitter=0.4:40"]),
        |_, _| None,
    );
    assert!(run.repeated().is_empty(), "{:?}", run.repeated());
    passes_near_truth(&run);
    // The knobs did act: status samples right after a rotation's end show
    // the jitter, beyond the at-rest limit.
    let dir = station::session::rundir::RunDir::open(&run.run_dir()).unwrap();
    let jitter = dir.read_timeline().unwrap().iter().any(|l| {
        let Some(m1) = l.record.mark(MarkLabel::MotionEnd) else {
            return false;
        };
        l.record
            .samples
            .iter()
            .filter(|s| s.t_ms >= m1.t_ms && s.t_ms <= m1.t_ms + 40)
            .any(|s| s.rate_dps.iter().any(|r| r.abs() > 0.05))
    });
    assert!(jitter, "no jitter seen after any MotionEnd");
}

/// A run recorded with a step the solve refuses (checked only at the solve
/// by older stations, or data refused there for any reason) is not lost: a
/// resume repeats that step, says which, and finishes.
#[test]
fn a_resume_repeats_a_step_whose_data_the_solve_refuses() {
    let t = quick_mark_s("rate +X", MarkLabel::MotionStart);
    let sp = spec(1, &[&format!("estop@{:.3}", t + 0.3)]);
    let run = run_sim(base_config(true), sp.clone(), |_, _| None);
    assert_stopped_safely(&run, &["e-stop"]);
    // The accepted 'accel 2/6' now shows the table turning inside its window.
    let dir = run.run_dir();
    let path = dir.join("timeline.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut out = String::new();
    for line in text.lines() {
        let mut l: station::session::rundir::TimelineLine = serde_json::from_str(line).unwrap();
        if l.record.name.starts_with("accel 2/6") && l.accepted {
            for s in &mut l.record.samples {
                s.rate_dps[0] = 0.2;
            }
        }
        out.push_str(&serde_json::to_string(&l).unwrap());
        out.push('\n');
    }
    std::fs::write(&path, out).unwrap();
    let (r, events) = resume_on(&dir, &sp.for_resume(), None);
    let res = r.expect("the resume finishes the run");
    assert!(res.all_pass(), "{:?}", res.boards[0].failures);
    let w = warnings_of(&events);
    assert!(
        w.iter()
            .any(|w| w.contains("repeating 1 step(s) whose data the solve refused: 'accel 2/6")),
        "{w:?}"
    );
    let lines = station::session::rundir::RunDir::open(&dir)
        .unwrap()
        .read_timeline()
        .unwrap();
    let a2: Vec<_> = lines
        .iter()
        .filter(|l| l.record.name.starts_with("accel 2/6"))
        .collect();
    assert!(
        a2.iter().any(|l| !l.accepted
            && l.record.session == 1
            && l.reason
                .as_deref()
                .unwrap_or("")
                .contains("the solve refused")),
        "{a2:?}"
    );
    assert!(
        a2.iter().any(|l| l.accepted && l.record.session == 2),
        "{a2:?}"
    );
}
