//! A thermal run's chamber at the station: `station run --sim --thermal
//! --quick` as a library session on the simulated rig and its small
//! chamber, on the paused clock. A long soak holds a few seconds of frames
//! in memory while the capture file keeps every one; the chamber's door
//! opened in a soak, its link unplugged and a chamber that stops answering
//! each stop the run with an error that names the chamber and the fault and
//! says what to do, the table stopped and disarmed, the chamber in its safe
//! state (or the error saying it could not be put there); an opened door is
//! resumed at the point where the run stopped, to a PASS.

use crate::support::{SimRun, base_config, resume_sim, run_sim, spec};
use drivers::chamber::P300Handle;
use station::devices::rig::{SimRig, SimSpec};
use station::session::capture::BoardCaptures;
use station::session::events::UiEvent;
use station::session::rundir::RunDir;
use std::time::Duration;

/// The `--sim --thermal --quick` configuration and rig (the small chamber).
fn thermal_quick() -> (station::config::StationConfig, SimSpec) {
    let mut cfg = base_config(true);
    station::commands::run::thermal_config(&mut cfg, true, true);
    (cfg, spec(1, &["chamber=small"]))
}

/// Once the chamber's set point is at `setpoint_c` (the ramp to it done),
/// `after_s` seconds later: `then` on the chamber.
fn at_point(
    rig: &SimRig,
    setpoint_c: f64,
    after_s: u64,
    then: impl FnOnce(&P300Handle) + Send + 'static,
) -> Option<tokio::task::JoinHandle<()>> {
    let ch = rig.chamber.as_ref().and_then(|c| c.p300()).cloned();
    let ch = ch.expect("a P300");
    Some(tokio::spawn(async move {
        while (ch.with(|c| c.setpoint_c()) - setpoint_c).abs() > 0.05 {
            tokio::time::sleep(Duration::from_secs(5)).await;
        }
        tokio::time::sleep(Duration::from_secs(after_s)).await;
        then(&ch);
    }))
}

/// The boards' health as the run reported it, in order.
fn health(run: &SimRun) -> Vec<&station::session::events::BoardHealth> {
    run.events
        .iter()
        .filter_map(|e| match e {
            UiEvent::Health(h) => h.first(),
            _ => None,
        })
        .collect()
}

#[test]
fn a_long_soak_holds_seconds_of_frames_while_the_capture_file_keeps_every_one() {
    let (mut cfg, spec) = thermal_quick();
    // Stable for ten minutes: the first point's soak outlasts the test.
    cfg.chamber.as_mut().expect("a chamber").soak.stable_s = 600.0;
    let rate_hz = cfg.array.rate_hz as usize;
    // Six minutes into the soak at the first point (after a 4-minute ramp).
    let run = run_sim(cfg, spec, |rig, stop| {
        at_point(rig, 10.0, 360, move |_| stop.abort())
    });
    let e = run.error_text();
    assert!(e.contains("T1/3: ramp to 10 degC and soak"), "{e}");
    assert!(e.contains("operator abort"), "{e}");
    assert!(run.table_safe);
    assert!(
        run.chamber.as_ref().unwrap().safe(),
        "chamber left controlling"
    );
    let health = health(&run);
    let peak_frames = health.iter().map(|h| h.held_frames).max().unwrap();
    let peak_bytes = health.iter().map(|h| h.held_bytes).max().unwrap();
    let received = health.last().unwrap().frames;
    eprintln!(
        "a 10-minute chamber step at {rate_hz} Hz: at most {peak_frames} frames ({peak_bytes} bytes) held of {received} received, over {} health reports",
        health.len()
    );
    // Throughout the step: a few seconds of frames (the retires keep two
    // seconds' and let as many again arrive, in the link's batches), never
    // the step's (today's main held them all: 131 000 here).
    assert!(health.len() > 500, "{} health reports", health.len());
    assert!(received > 100_000, "{received} frames received");
    assert!(
        peak_frames <= 8 * rate_hz,
        "{peak_frames} frames held of {received}"
    );
    let frame = std::mem::size_of::<procedures::device::SampleFrame>();
    assert!(
        peak_bytes <= 16 * rate_hz * frame,
        "{peak_bytes} bytes held"
    );
    // The capture file has every frame received.
    let dir = RunDir::open(&run.run_dir()).unwrap();
    let captures = BoardCaptures::of_board(&dir, &dir.read_manifest().unwrap(), 0).unwrap();
    assert!(
        captures.counters.sample_frames >= received as u64,
        "the file has {} frames of {received}",
        captures.counters.sample_frames
    );
}

#[test]
fn a_door_opened_in_a_soak_stops_the_run_safe_and_the_resume_soaks_that_point_to_a_pass() {
    let (cfg, spec) = thermal_quick();
    // Half a minute into the soak at the second point (25 degC).
    let run = run_sim(cfg, spec.clone(), |rig, _| {
        at_point(rig, 25.0, 30, P300Handle::open_door)
    });
    let e = run.error_text();
    assert!(e.contains("T2/3: ramp to 25 degC and soak"), "{e}");
    assert!(
        e.contains("run stopped by the chamber on sim:chamber: its door was opened"),
        "{e}"
    );
    assert!(e.contains("the chamber door is open"), "{e}");
    assert!(
        e.contains("close the chamber door, then resume the run"),
        "{e}"
    );
    assert!(e.contains("the table is stopped and disarmed"), "{e}");
    assert!(e.contains("the chamber is in its safe state"), "{e}");
    assert!(run.table_safe);
    assert!(
        run.chamber.as_ref().unwrap().safe(),
        "chamber left controlling"
    );
    // The door closed, the resume soaks point 2 again and finishes.
    let dir = run.run_dir();
    let results = resume_sim(&dir, &spec).expect("resume");
    assert!(results.all_pass(), "{:?}", results.boards[0].failures);
    let lines = RunDir::open(&dir).unwrap().read_timeline().unwrap();
    let accepted = |name: &str, session: u32| {
        lines
            .iter()
            .any(|l| l.accepted && l.record.session == session && l.record.name.starts_with(name))
    };
    assert!(accepted("T1/3: ramp", 1) && !accepted("T1/3", 2));
    assert!(accepted("T2/3: ramp to 25 degC and soak", 2));
}

/// What a stop by a chamber the station cannot reach any more must say:
/// the chamber's fault in words, the table safe, the chamber not safe and
/// what the operator must do about it, and the remedy. The simulated
/// chamber still holds the point.
fn assert_unreachable(run: &SimRun, fault: &str, remedy: &str) {
    let e = run.error_text();
    assert!(e.contains("T1/3: ramp to 10 degC and soak"), "{e}");
    assert!(
        e.contains(&format!(
            "run stopped by the chamber on sim:chamber: {fault}"
        )),
        "{e}"
    );
    assert!(e.contains("the table is stopped and disarmed"), "{e}");
    assert!(
        e.contains(
            "THE CHAMBER COULD NOT BE PUT IN ITS SAFE STATE: set it to standby at its panel"
        ),
        "{e}"
    );
    assert!(e.contains(remedy), "{e}");
    assert!(e.contains("station resume"), "{e}");
    assert!(run.table_safe);
    let ch = run.chamber.as_ref().and_then(|c| c.p300()).unwrap();
    assert!(!ch.safe() && (ch.with(|c| c.setpoint_c()) - 10.0).abs() < 0.05);
}

#[test]
fn an_unplugged_chamber_stops_the_run_and_says_it_could_not_be_made_safe() {
    let (cfg, spec) = thermal_quick();
    let run = run_sim(cfg, spec, |rig, _| {
        at_point(rig, 10.0, 30, P300Handle::hang_up)
    });
    assert_unreachable(
        &run,
        "the link to it was lost",
        "reconnect the chamber's cable",
    );
    assert!(run.error_text().contains("sim:chamber: link lost"));
}

#[test]
fn a_silent_chamber_stops_the_run_and_says_it_could_not_be_made_safe() {
    let (cfg, spec) = thermal_quick();
    let run = run_sim(cfg, spec, |rig, _| {
        at_point(rig, 10.0, 30, P300Handle::go_silent)
    });
    assert_unreachable(
        &run,
        "it stopped answering",
        "check the chamber's power and its link",
    );
    assert!(run.error_text().contains("sim:chamber: no reply to"));
}
