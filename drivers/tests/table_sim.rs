//! The simulated RTC-3 against its manual: the example session byte for
//! byte, every refusal and their precedence, the watchdog, latched faults,
//! the e-stop, the abort byte, checksum mode, tags, MARK and EVT.

use drivers::sim::MotionSource;
use drivers::turntable::controller::fault_bit;
use drivers::turntable::protocol::stat;
use drivers::turntable::protocol::xor_checksum;
use drivers::turntable::{FaultPlan, FaultWhen, SimConfig, SimController, SimFaults, SimTable};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::time::Instant;

/// Send one line at `t_s`; the reply without CRLF, then the lines after it.
fn send(c: &mut SimController, t_s: f64, line: &str) -> (String, Vec<String>) {
    let r = c.handle_line(t_s, line.as_bytes());
    let reply = r.reply.expect("a reply");
    assert!(reply.ends_with("\r\n"), "{reply:?}");
    let after = r
        .after
        .iter()
        .map(|l| l.trim_end_matches("\r\n").to_string())
        .collect();
    (reply.trim_end_matches("\r\n").to_string(), after)
}

fn reply(c: &mut SimController, t_s: f64, line: &str) -> String {
    send(c, t_s, line).0
}

fn unsolicited(c: &mut SimController) -> Vec<String> {
    c.take_output()
        .iter()
        .map(|l| l.trim_end_matches("\r\n").to_string())
        .collect()
}

fn session(config: SimConfig, t_s: f64) -> SimController {
    let mut c = SimController::new(config);
    assert_eq!(
        reply(&mut c, t_s, "HELLO 1"),
        format!("OK PROTO 1 AXES {}", c.axis_count())
    );
    c
}

#[test]
fn manual_example_session_byte_exact() {
    let mut c = SimController::new(SimConfig::standard());
    // Timed so that the STATUS? of the manual lands on T=123456.
    assert_eq!(reply(&mut c, 122.000, "HELLO 1"), "OK PROTO 1 AXES 2");
    assert_eq!(reply(&mut c, 122.010, "WDOG 1000"), "OK");
    assert_eq!(reply(&mut c, 122.020, "ARM ALL"), "OK");
    assert_eq!(reply(&mut c, 122.030, "MODE 1 POS"), "OK");
    assert_eq!(reply(&mut c, 122.040, "PROF 1 30 5"), "OK");
    assert_eq!(reply(&mut c, 122.456, "MOVR 1 -1440"), "OK");
    assert_eq!(reply(&mut c, 123.200, "PING"), "OK 123200");
    assert_eq!(
        reply(&mut c, 123.456, "STATUS? 1"),
        "OK 1 MODE=POS POS=-2.5000 RATE=-5.0000 STAT=0x0003 FAULT=0x0000 T=123456"
    );
    assert_eq!(reply(&mut c, 123.700, "PING"), "OK 123700");
    // A PING every 250 ms until the move ends, 54 s after it started.
    let mut t_ms = 123_950u64;
    while t_ms < 176_456 {
        let r = reply(&mut c, t_ms as f64 / 1000.0, "PING");
        assert_eq!(r, format!("OK {t_ms}"));
        assert!(unsolicited(&mut c).is_empty(), "early line at {t_ms}");
        t_ms += 250;
    }
    c.advance_to(176.4559);
    assert!(unsolicited(&mut c).is_empty());
    c.advance_to(176.4561);
    assert_eq!(unsolicited(&mut c), vec!["! DONE 1"]);
    let (r, after) = send(&mut c, 176.5, "STOP ALL");
    assert_eq!(r, "OK");
    assert_eq!(after, vec!["! STOPPED 1", "! STOPPED 2"]);
    assert_eq!(reply(&mut c, 176.6, "DISARM ALL"), "OK");
    let s = c.status_at(176.7);
    assert_eq!(s.axes[0].pos_deg, -1440.0);
    assert!(!s.any(stat::ARMED) && !s.any(stat::MOVING));
    assert!(unsolicited(&mut c).is_empty());
}

#[test]
fn refusals_before_hello_and_precedence_of_parsing() {
    let mut c = SimController::new(SimConfig::standard());
    // Queries and PING work before HELLO; anything else is LOCKED.
    assert!(reply(&mut c, 0.1, "*IDN?").starts_with("OK RTC,RTC-3,"));
    assert_eq!(reply(&mut c, 0.1, "AXES?"), "OK 2 1:CONT 2:CONT");
    assert_eq!(
        reply(&mut c, 0.1, "LIM? 2"),
        "OK 2 POS=CONT RATE=400.0 ACC=200.0"
    );
    assert_eq!(reply(&mut c, 0.1, "WDOG?"), "OK 1000");
    assert_eq!(reply(&mut c, 0.1, "ERR?"), "OK 0 NONE");
    assert_eq!(reply(&mut c, 0.1, "POS? 1"), "OK 0.0000");
    assert_eq!(reply(&mut c, 0.1, "RATE? 2"), "OK 0.0000");
    assert_eq!(reply(&mut c, 0.1, "PING"), "OK 100");
    for cmd in [
        "ARM ALL", "WDOG 500", "MARK", "RESET", "ABORT", "STOP ALL", "EVT OFF",
    ] {
        assert_eq!(reply(&mut c, 0.2, cmd), "ERR 10 LOCKED", "{cmd}");
    }
    // Parsing refusals (orders 3..6) come before LOCKED (7).
    assert!(reply(&mut c, 0.2, "FROB 1").starts_with("ERR 1 UNKNOWN_CMD"));
    assert!(reply(&mut c, 0.2, "MOVE 1 .5").starts_with("ERR 2 SYNTAX"));
    assert!(reply(&mut c, 0.2, "MOVE 1 1e3").starts_with("ERR 2 SYNTAX"));
    assert!(reply(&mut c, 0.2, "MOVE 1").starts_with("ERR 2 SYNTAX"));
    assert!(reply(&mut c, 0.2, "MOVE 9 abc").starts_with("ERR 2 SYNTAX"));
    assert_eq!(reply(&mut c, 0.2, "MOVE 9 10"), "ERR 3 BAD_AXIS");
    assert_eq!(reply(&mut c, 0.2, "MOVE 0 10"), "ERR 3 BAD_AXIS");
    assert_eq!(reply(&mut c, 0.2, "POS? ALL"), "ERR 3 BAD_AXIS");
    assert!(reply(&mut c, 0.2, "PROF 1 500 10").starts_with("ERR 4 OUT_OF_RANGE"));
    assert!(reply(&mut c, 0.2, "PROF 1 10 0").starts_with("ERR 4 OUT_OF_RANGE"));
    assert!(reply(&mut c, 0.2, "RATE 1 -400.5").starts_with("ERR 4 OUT_OF_RANGE"));
    assert!(reply(&mut c, 0.2, "MOVR 1 1000000001").starts_with("ERR 4 OUT_OF_RANGE"));
    assert!(reply(&mut c, 0.2, "WDOG 99").starts_with("ERR 4 OUT_OF_RANGE"));
    assert!(reply(&mut c, 0.2, "WDOG 10001").starts_with("ERR 4 OUT_OF_RANGE"));
    assert!(reply(&mut c, 0.2, "WDOG 1000.5").starts_with("ERR 2 SYNTAX"));
    // "WDOG 1000.5" is not an integer: malformed. A negative integer is a
    // well-formed number out of range.
    assert!(reply(&mut c, 0.2, "WDOG abc").starts_with("ERR 2 SYNTAX"));
    assert!(reply(&mut c, 0.2, "HELLO 2").starts_with("ERR 4 OUT_OF_RANGE"));
    assert!(reply(&mut c, 0.2, "EVT 1 0.005").starts_with("ERR 4 OUT_OF_RANGE"));
    assert_eq!(reply(&mut c, 0.2, "ERR?"), "OK 4 OUT_OF_RANGE");
    // Keywords are case-insensitive.
    assert_eq!(reply(&mut c, 0.3, "hello 1"), "OK PROTO 1 AXES 2");
    // HELLO clears the last error.
    assert_eq!(reply(&mut c, 0.3, "ERR?"), "OK 0 NONE");
}

#[test]
fn line_too_long_and_checksum_come_first() {
    let mut c = session(SimConfig::standard(), 0.0);
    let long = format!("#42 MOVE 9 {}", "1".repeat(130));
    assert_eq!(reply(&mut c, 0.1, &long), "#42 ERR 11 LINE_TOO_LONG");
    // Exactly 128 bytes is accepted (and then judged on its content).
    let exact = format!("PING{}", " ".repeat(124));
    assert_eq!(exact.len(), 128);
    assert_eq!(reply(&mut c, 0.1, &exact), "OK 100");
    // A bad checksum beats an unknown keyword, and keeps the tag.
    assert_eq!(reply(&mut c, 0.1, "#5 FROB*00"), "#5 ERR 12 CHECKSUM");
    assert!(!c.checksum_mode());
    assert_eq!(reply(&mut c, 0.1, "ERR?"), "OK 12 CHECKSUM");
}

#[test]
fn state_refusals_in_order() {
    let mut c = session(SimConfig::standard(), 0.0);
    let t = 0.01;
    assert_eq!(reply(&mut c, t, "WDOG 10000"), "OK");
    // NOT_ARMED (10) before WRONG_MODE (11).
    assert_eq!(reply(&mut c, t, "MOVE 1 10"), "ERR 6 NOT_ARMED");
    assert_eq!(reply(&mut c, t, "MODE 1 POS"), "ERR 6 NOT_ARMED");
    assert_eq!(reply(&mut c, t, "ARM ALL"), "OK");
    assert_eq!(reply(&mut c, t, "MOVE 1 10"), "ERR 5 WRONG_MODE");
    assert_eq!(reply(&mut c, t, "RATE 1 10"), "ERR 5 WRONG_MODE");
    assert_eq!(reply(&mut c, t, "MODE 1 POS"), "OK");
    assert_eq!(reply(&mut c, t, "PROF 1 30 5"), "OK");
    assert_eq!(reply(&mut c, t, "MOVE 1 100"), "OK");
    // BUSY while the move executes (12); a mode change while moving (11).
    assert_eq!(reply(&mut c, 1.0, "MOVE 1 10"), "ERR 9 BUSY");
    assert_eq!(reply(&mut c, 1.0, "MOVR 1 10"), "ERR 9 BUSY");
    assert_eq!(reply(&mut c, 1.0, "PROF 1 10 10"), "ERR 9 BUSY");
    assert_eq!(reply(&mut c, 1.0, "MODE 1 RATE"), "ERR 5 WRONG_MODE");
    // NOT_STOPPED (13) for RESET while armed or moving.
    assert_eq!(reply(&mut c, 1.0, "RESET"), "ERR 13 NOT_STOPPED");
    // E-stop: ESTOP (8) beats FAULT_LATCHED (9) for ARM, motion and RESET.
    c.set_estop(1.1, true);
    assert_eq!(unsolicited(&mut c), vec!["! ESTOP"]);
    assert_eq!(reply(&mut c, 1.2, "ARM 1"), "ERR 8 ESTOP");
    assert_eq!(reply(&mut c, 1.2, "MOVE 1 10"), "ERR 8 ESTOP");
    assert_eq!(reply(&mut c, 1.2, "RESET"), "ERR 8 ESTOP");
    // Still LOCKED-free, parsing first: a bad axis stays BAD_AXIS.
    assert_eq!(reply(&mut c, 1.2, "ARM 3"), "ERR 3 BAD_AXIS");
    let s = c.status_at(1.2);
    assert!(s.any(stat::ESTOP));
    assert_eq!(s.axes[0].fault, 1 << fault_bit::ESTOP_CHAIN);
    c.set_estop(1.3, false);
    // Released, but the fault stays latched until RESET.
    assert_eq!(reply(&mut c, 3.0, "ARM ALL"), "ERR 7 FAULT_LATCHED");
    assert_eq!(reply(&mut c, 3.0, "RESET"), "OK");
    assert_eq!(reply(&mut c, 3.0, "ARM ALL"), "OK");
    let s = c.status_at(3.0);
    assert!(!s.any(stat::ESTOP) && !s.any(stat::FAULT));
    assert!(unsolicited(&mut c).is_empty());
}

#[test]
fn watchdog_trips_when_not_fed_and_not_when_fed() {
    let mut c = session(SimConfig::standard(), 1.0);
    assert_eq!(reply(&mut c, 1.0, "WDOG 200"), "OK");
    assert_eq!(reply(&mut c, 1.0, "ARM ALL"), "OK");
    // Fed every 150 ms: no trip. ERR replies do not feed.
    for k in 1..=10 {
        assert!(reply(&mut c, 1.0 + 0.15 * k as f64, "PING").starts_with("OK"));
    }
    assert!(unsolicited(&mut c).is_empty());
    let last = 2.5;
    assert!(reply(&mut c, last + 0.1, "FROB").starts_with("ERR 1"));
    c.advance_to(last + 0.1999);
    assert!(unsolicited(&mut c).is_empty());
    c.advance_to(last + 0.2001);
    assert_eq!(unsolicited(&mut c), vec!["! WDOG"]);
    let s = c.status_at(last + 0.3);
    assert!(s.any(stat::WDOG_TRIPPED) && !s.any(stat::ARMED));
    assert_eq!(s.axes[1].fault, 1 << fault_bit::COMM_WATCHDOG);
    assert_eq!(s.axes[1].stat & 0x01FF, stat::FAULT | stat::WDOG_TRIPPED);
    assert_eq!(reply(&mut c, 3.0, "ARM ALL"), "ERR 7 FAULT_LATCHED");
    assert_eq!(reply(&mut c, 3.0, "RESET"), "OK");
    assert_eq!(reply(&mut c, 3.0, "ARM ALL"), "OK");
    // Disarmed, it never trips.
    assert_eq!(reply(&mut c, 3.0, "DISARM ALL"), "OK");
    c.advance_to(30.0);
    assert!(unsolicited(&mut c).is_empty());
}

#[test]
fn fault_latched_mid_rotation_stops_everything() {
    let faults = SimFaults {
        faults: vec![FaultPlan {
            axis: 1,
            bit: fault_bit::DRIVE_FAULT,
            when: FaultWhen::AfterDeg(100.0),
        }],
        ..Default::default()
    };
    let mut c = session(SimConfig::standard().with_faults(faults), 0.0);
    assert_eq!(reply(&mut c, 0.0, "WDOG 10000"), "OK");
    for l in [
        "ARM ALL",
        "MODE 1 POS",
        "PROF 1 30 5",
        "MODE 2 RATE",
        "RATE 2 20",
    ] {
        assert_eq!(reply(&mut c, 0.0, l), "OK", "{l}");
    }
    assert_eq!(reply(&mut c, 0.0, "MOVR 1 1440"), "OK");
    // 90 deg of ramp in 6 s, then 10 deg at 30 deg/s: 100 deg at 6.3333 s.
    let t_fault = 6.0 + 10.0 / 30.0;
    for k in 1..=6 {
        assert_eq!(
            reply(&mut c, k as f64, "PING").split(' ').next(),
            Some("OK")
        );
    }
    c.advance_to(t_fault - 1e-6);
    assert_eq!(unsolicited(&mut c), vec!["! DONE 2"]);
    c.advance_to(t_fault + 1e-6);
    assert_eq!(unsolicited(&mut c), vec!["! FAULT 1 0x0002 DRIVE_FAULT"]);
    // Both axes on the 200 deg/s^2 abort ramp: axis 1 stops 2.25 deg later.
    let s = c.state_at(t_fault);
    assert!((s.pos_deg[0] - 100.0).abs() < 1e-6);
    assert_eq!(s.rate_dps[0], 30.0);
    let st = c.status_at(t_fault + 0.1);
    assert!(st.any(stat::MOVING) && st.axes[0].stat & stat::FAULT != 0);
    assert_eq!(st.axes[1].fault, 0, "the word is per axis");
    c.advance_to(t_fault + 1.0);
    let s = c.state_at(t_fault + 1.0);
    assert!((s.pos_deg[0] - 102.25).abs() < 1e-6, "{:?}", s.pos_deg);
    assert_eq!(s.rate_dps, [0.0; 3]);
    let st = c.status_at(t_fault + 1.0);
    assert!(!st.any(stat::ARMED) && !st.any(stat::MOVING));
    assert_eq!(st.axes[0].mode, procedures::device::AxisMode::Off);
    // The fault blocks ARM and motion on every axis until RESET.
    assert_eq!(reply(&mut c, t_fault + 1.0, "ARM 2"), "ERR 7 FAULT_LATCHED");
    assert_eq!(reply(&mut c, t_fault + 1.0, "RESET"), "OK");
    assert_eq!(reply(&mut c, t_fault + 1.0, "ARM ALL"), "OK");
    assert!(unsolicited(&mut c).is_empty());
}

#[test]
fn abort_ramp_latches_aborted() {
    let mut c = session(SimConfig::standard(), 0.0);
    for l in [
        "WDOG 10000",
        "ARM ALL",
        "MODE 1 RATE",
        "PROF 1 100 200",
        "RATE 1 100",
    ] {
        assert_eq!(reply(&mut c, 0.0, l), "OK");
    }
    c.advance_to(1.0);
    assert_eq!(unsolicited(&mut c), vec!["! DONE 1"]);
    c.abort_byte(1.0);
    assert_eq!(unsolicited(&mut c), vec!["! ABORTED"]);
    // 100 deg/s on the 200 deg/s^2 ramp: still after 0.5 s, then disarmed.
    assert!(c.status_at(1.4).any(stat::ARMED));
    c.advance_to(1.6);
    let s = c.status_at(1.6);
    assert!(!s.any(stat::ARMED) && s.any(stat::ABORTED) && !s.any(stat::FAULT));
    assert_eq!(reply(&mut c, 1.7, "ARM ALL"), "ERR 7 FAULT_LATCHED");
    // The ABORT command: OK, then `! ABORTED`.
    assert_eq!(
        send(&mut c, 1.8, "ABORT"),
        ("OK".into(), vec!["! ABORTED".into()])
    );
    assert_eq!(reply(&mut c, 1.9, "RESET"), "OK");
    assert_eq!(reply(&mut c, 1.9, "ARM ALL"), "OK");
}

#[test]
fn checksum_mode_and_tags() {
    let mut c = session(SimConfig::standard(), 0.0);
    let with_cs = |body: &str| format!("{body}*{:02X}", xor_checksum(body.as_bytes()));
    // Tags come back; unsolicited lines carry none.
    assert_eq!(reply(&mut c, 0.001, "#7 PING"), "#7 OK 1");
    assert_eq!(
        reply(&mut c, 0.001, "#65535 FROB"),
        "#65535 ERR 1 UNKNOWN_CMD FROB"
    );
    assert_eq!(reply(&mut c, 0.001, "#x PING"), "ERR 2 SYNTAX bad tag");
    // The first correctly checksummed line turns checksum mode on...
    let r = reply(&mut c, 0.002, &with_cs("#8 PING"));
    assert_eq!(r, with_cs("#8 OK 2"));
    // ...for every controller line after it, checksummed input or not.
    assert_eq!(reply(&mut c, 0.003, "PING"), with_cs("OK 3"));
    assert_eq!(
        reply(&mut c, 0.003, "#9 PING*00"),
        with_cs("#9 ERR 12 CHECKSUM")
    );
    let (r, after) = send(&mut c, 0.004, "STOP 1");
    assert_eq!((r, after), (with_cs("OK"), vec![with_cs("! STOPPED 1")]));
    // HELLO ends it; a checksummed HELLO turns it straight back on.
    assert_eq!(reply(&mut c, 0.005, "HELLO 1"), "OK PROTO 1 AXES 2");
    assert_eq!(reply(&mut c, 0.005, "PING"), "OK 5");
    assert_eq!(
        reply(&mut c, 0.006, &with_cs("HELLO 1")),
        with_cs("OK PROTO 1 AXES 2")
    );
    // Lower-case hex is accepted on input.
    let lower = format!("PING*{:02x}", xor_checksum(b"PING"));
    assert_eq!(reply(&mut c, 0.007, &lower), with_cs("OK 7"));
}

#[test]
fn mark_and_evt_pulses() {
    let mut c = session(SimConfig::standard(), 0.0);
    // On the next 1 ms tick after the command.
    assert_eq!(reply(&mut c, 0.0105, "MARK"), "OK 1 T=11");
    assert_eq!(reply(&mut c, 0.0200, "MARK"), "OK 2 T=21");
    assert_eq!(c.take_pulses(), vec![0.011, 0.021]);
    for l in [
        "WDOG 10000",
        "ARM ALL",
        "MODE 1 RATE",
        "PROF 1 100 200",
        "RATE 1 100",
        "EVT 1 10",
    ] {
        assert_eq!(reply(&mut c, 0.1, l), "OK");
    }
    // 0.5 s to reach 100 deg/s (25 deg), then 10 deg every 0.1 s.
    c.advance_to(1.0);
    let p = c.take_pulses();
    // 100 t^2 deg while accelerating: 10 deg at 0.1 + sqrt(0.1) s; 65 deg at 1 s.
    assert_eq!(p.len(), 6, "{p:?}");
    assert!((p[0] - (0.1 + 0.1f64.sqrt())).abs() < 1e-9);
    assert!((p[1] - (0.1 + 0.2f64.sqrt())).abs() < 1e-9);
    assert!((p[2] - 0.65).abs() < 1e-9);
    assert!((p[5] - 0.95).abs() < 1e-9);
    assert_eq!(reply(&mut c, 1.0, "EVT OFF"), "OK");
    c.advance_to(2.0);
    assert!(c.take_pulses().is_empty());
    assert_eq!(reply(&mut c, 2.0, "MARK"), "OK 3 T=2001");
}

#[test]
fn limited_axis_brakes_at_its_limit() {
    let config = SimConfig::standard().with_limits(2, -95.0, 95.0);
    let mut c = session(config, 0.0);
    assert_eq!(reply(&mut c, 0.0, "AXES?"), "OK 2 1:CONT 2:LIM:-95.0:95.0");
    assert_eq!(
        reply(&mut c, 0.0, "LIM? 2"),
        "OK 2 POS=-95.0:95.0 RATE=400.0 ACC=200.0"
    );
    assert_eq!(reply(&mut c, 0.0, "WDOG 10000"), "OK");
    for l in ["ARM ALL", "MODE 2 POS"] {
        assert_eq!(reply(&mut c, 0.0, l), "OK");
    }
    assert!(reply(&mut c, 0.0, "MOVE 2 95.5").starts_with("ERR 4"));
    assert!(reply(&mut c, 0.0, "MOVR 2 -100").starts_with("ERR 4"));
    for l in ["MODE 2 RATE", "PROF 2 50 100", "RATE 2 50"] {
        assert_eq!(reply(&mut c, 0.0, l), "OK");
    }
    // At rate after 0.5 s; braking (12.5 deg) starts at 82.5 deg.
    c.advance_to(1.0);
    assert_eq!(unsolicited(&mut c), vec!["! DONE 2"]);
    assert!(c.status_at(1.0).axes[1].stat & stat::AT_RATE != 0);
    let t_brake = 0.5 + (82.5 - 12.5) / 50.0;
    let s = c.status_at(t_brake + 0.1);
    assert!(s.axes[1].stat & stat::LIMITING != 0 && s.axes[1].stat & stat::AT_RATE == 0);
    c.advance_to(t_brake + 2.0);
    let s = c.status_at(t_brake + 2.0);
    assert_eq!(s.axes[1].pos_deg, 95.0);
    assert_eq!(s.axes[1].rate_dps, 0.0);
}

#[test]
fn disarm_ramp_reports_stopped_and_arm_cancels_drive_off() {
    let mut c = session(SimConfig::standard(), 0.0);
    for l in [
        "WDOG 10000",
        "ARM ALL",
        "MODE 1 RATE",
        "PROF 1 100 100",
        "RATE 1 100",
    ] {
        assert_eq!(reply(&mut c, 0.0, l), "OK");
    }
    c.advance_to(2.0);
    assert_eq!(unsolicited(&mut c), vec!["! DONE 1"]);
    assert_eq!(send(&mut c, 2.0, "DISARM 1"), ("OK".into(), vec![]));
    assert_eq!(reply(&mut c, 2.5, "ARM 1"), "OK");
    c.advance_to(3.5);
    assert_eq!(unsolicited(&mut c), vec!["! STOPPED 1"]);
    let s = c.status_at(3.5);
    assert!(
        s.axes[0].stat & stat::ARMED != 0 && s.axes[0].mode == procedures::device::AxisMode::Off
    );
    assert_eq!(reply(&mut c, 3.5, "DISARM ALL"), "OK");
    assert!(!c.status_at(3.5).any(stat::ARMED));
}

#[test]
fn command_knobs() {
    let mut faults = SimFaults::default();
    faults
        .refuse
        .push((drivers::turntable::CommandKnob::times("ARM", 1), 7));
    faults
        .drop_reply
        .push(drivers::turntable::CommandKnob::always("MARK"));
    faults
        .delay_reply
        .push((drivers::turntable::CommandKnob::always("PING"), 400));
    let mut c = session(SimConfig::standard().with_faults(faults), 0.0);
    assert_eq!(
        reply(&mut c, 0.0, "ARM ALL"),
        "ERR 7 FAULT_LATCHED (simulated)"
    );
    assert_eq!(reply(&mut c, 0.0, "ARM ALL"), "OK");
    let r = c.handle_line(0.1, b"MARK");
    assert_eq!(r.reply, None);
    assert_eq!(c.mark_count(), 1, "executed, only the reply is lost");
    assert_eq!(c.handle_line(0.1, b"PING").delay_ms, 400);
}

/// The served simulator: 0x18 in the middle of a line, tags, reply order.
#[tokio::test(start_paused = true)]
async fn abort_byte_mid_line_over_a_stream() {
    let sim = SimTable::new(SimConfig::standard());
    let h = sim.handle();
    let (mut host, dev) = tokio::io::duplex(4096);
    let _task = sim.spawn(dev);
    host.write_all(b"HELLO 1\r\nARM ALL\nMODE 1 RATE\rPROF 1 100 200\r\nRATE 1 50\n")
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    // The partial MOVR is thrown away; no reply for the byte itself.
    host.write_all(b"#3 MOVR 1 \x18").await.unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    host.write_all(b"#4 PING\r\n").await.unwrap();
    tokio::time::sleep(Duration::from_millis(400)).await;
    let mut buf = vec![0u8; 4096];
    let n = host.read(&mut buf).await.unwrap();
    let text = String::from_utf8_lossy(&buf[..n]).to_string();
    let lines: Vec<&str> = text.split("\r\n").filter(|l| !l.is_empty()).collect();
    assert_eq!(lines[..5], ["OK PROTO 1 AXES 2", "OK", "OK", "OK", "OK"]);
    assert_eq!(lines[5], "! DONE 1");
    assert_eq!(lines[6], "! ABORTED");
    assert!(lines[7].starts_with("#4 OK "), "{lines:?}");
    assert_eq!(lines.len(), 8, "{lines:?}");
    let st = h.status();
    assert!(st.any(stat::ABORTED));
    // 50 deg/s on the abort ramp: still within 0.25 s, then disarmed.
    assert!(!st.any(stat::MOVING) && !st.any(stat::ARMED));
    // Ground truth for the boards: the rotation up to the abort.
    let abort_at = h.power_up() + Duration::from_millis(500);
    let s = h.state_at(abort_at - Duration::from_millis(100));
    assert!((s.rate_dps[0] - 50.0).abs() < 1e-9);
}

#[test]
fn three_axis_build() {
    let mut c = session(SimConfig::rtc3(3), 0.0);
    assert_eq!(reply(&mut c, 0.0, "AXES?"), "OK 3 1:CONT 2:CONT 3:CONT");
    for l in [
        "WDOG 10000",
        "ARM ALL",
        "MODE 3 POS",
        "PROF 3 90 200",
        "MOVE 3 -90",
    ] {
        assert_eq!(reply(&mut c, 0.0, l), "OK", "{l}");
    }
    c.advance_to(5.0);
    assert_eq!(unsolicited(&mut c), vec!["! DONE 3"]);
    let s = c.status_at(5.0);
    assert_eq!(s.axes.len(), 3);
    assert_eq!(s.snapshot().pos_deg(), [0.0, 0.0, -90.0]);
    assert!(
        reply(&mut c, 5.0, "STATUS? ALL")
            .contains("; 3 MODE=POS POS=-90.0000 RATE=0.0000 STAT=0x0005 FAULT=0x0000")
    );
    assert_eq!(reply(&mut c, 5.0, "ARM 4"), "ERR 3 BAD_AXIS");
}

/// The served simulator puts EVT and MARK pulses on the SYNC line at their
/// exact instants, and e-stop knobs fire on time.
#[tokio::test(start_paused = true)]
async fn served_sync_pulses_and_scheduled_estop() {
    let sim = SimTable::new(SimConfig::standard());
    let h = sim.handle();
    let sync = h.sync_line();
    let (mut host, dev) = tokio::io::duplex(4096);
    let _task = sim.spawn(dev);
    host.write_all(
        b"HELLO 1\nWDOG 10000\nARM ALL\nMODE 1 RATE\nPROF 1 100 200\nEVT 1 10\nRATE 1 100\n",
    )
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let t0 = h.power_up();
    let pulses = sync.pulses_between(t0, Instant::now());
    // RATE starts a few ms after power-up (7 lines, 1 ms each); from then on
    // 100 t^2 deg until 0.5 s, then 100 deg/s: crossings 10 deg apart.
    assert!((5..=8).contains(&pulses.len()), "{}", pulses.len());
    let gaps: Vec<f64> = pulses
        .windows(2)
        .map(|w| (w[1] - w[0]).as_secs_f64())
        .collect();
    assert!(
        gaps.iter().rev().take(2).all(|g| (g - 0.1).abs() < 1e-6),
        "{gaps:?}"
    );
    // Each pulse is where the true motion crosses a multiple of 10 deg.
    for p in &pulses {
        let pos = h.state_at(*p).pos_deg[0];
        assert!((pos / 10.0 - (pos / 10.0).round()).abs() < 1e-6, "{pos}");
    }
    let before = Instant::now();
    host.write_all(b"EVT OFF\nMARK\n").await.unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let late = sync.pulses_between(before, Instant::now());
    assert_eq!(late.len(), 1, "the MARK pulse only");
    // An e-stop at T = 1200 ms stops everything.
    h.estop_at_ms(1200, true);
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let mut buf = vec![0u8; 4096];
    let n = host.read(&mut buf).await.unwrap();
    let text = String::from_utf8_lossy(&buf[..n]).to_string();
    assert!(text.contains("! ESTOP\r\n"), "{text}");
    let s = h.status();
    assert!(s.any(stat::ESTOP) && !s.any(stat::ARMED) && !s.any(stat::MOVING));
}

proptest::proptest! {
    /// Exactly one reply line per command, whatever the line: `OK` or `ERR`,
    /// one CRLF, within 512 bytes; and an `ERR` never changes the state.
    #[test]
    fn one_reply_per_line(
        words in proptest::collection::vec(
            proptest::sample::select(vec![
                "HELLO", "1", "2", "ALL", "ARM", "DISARM", "MODE", "POS", "RATE", "OFF", "MOVE",
                "MOVR", "PROF", "STOP", "ABORT", "RESET", "STATUS?", "PING", "WDOG", "WDOG?",
                "MARK", "EVT", "-12", "+0.5", "30.25", ".5", "1e3", "400", "1440", "#3", "*IDN?",
                "AXES?", "LIM?", "ERR?", "POS?", "RATE?", "x", "",
            ]),
            1..6,
        ),
        t_ms in 0u64..100_000,
    ) {
        let mut c = SimController::new(SimConfig::standard());
        let _ = c.handle_line(0.0, b"HELLO 1");
        let line = words.join(" ");
        let before = c.status_at(t_ms as f64 / 1000.0);
        let r = c.handle_line(t_ms as f64 / 1000.0, line.as_bytes());
        let reply = r.reply.expect("one reply");
        proptest::prop_assert!(reply.ends_with("\r\n") && reply.matches("\r\n").count() == 1);
        proptest::prop_assert!(reply.len() <= 514);
        let body = reply.trim_end().trim_start_matches(|ch: char| ch != 'O' && ch != 'E');
        proptest::prop_assert!(body.starts_with("OK") || body.starts_with("ERR "), "{}", reply);
        if body.starts_with("ERR ") {
            let after = c.status_at(t_ms as f64 / 1000.0);
            proptest::prop_assert_eq!(before, after, "{} changed the state", line);
        }
    }
}

/// Manual, `EVT <n> <deg>`: a SYNC OUT pulse each time floor(position / deg)
/// changes. A 720 deg `MOVR` from 90 deg passes 120, 160, ..., 800: 18
/// multiples of 40 deg, so 18 pulses, whatever the profile.
#[test]
fn evt_pulses_once_per_multiple_of_step_passed() {
    for prof in [
        "PROF 1 100 200",
        "PROF 1 30 5",
        "PROF 1 10 10",
        "PROF 1 40 40",
    ] {
        let mut c = session(SimConfig::standard(), 0.0);
        for l in ["WDOG 10000", "ARM ALL", "MODE 1 POS", prof, "MOVE 1 90"] {
            assert_eq!(reply(&mut c, 0.1, l), "OK");
        }
        c.advance_to(9.0);
        assert!(reply(&mut c, 9.0, "PING").starts_with("OK"));
        c.advance_to(12.0);
        assert_eq!(c.status_at(12.0).axes[0].pos_deg, 90.0);
        c.take_pulses();
        assert_eq!(reply(&mut c, 12.0, "EVT 1 40"), "OK");
        assert_eq!(reply(&mut c, 12.0, "MOVR 1 720"), "OK");
        // Fed by the server in small steps, as SimTable does.
        let mut t = 12.0;
        for i in 1..=100_000 {
            t = 12.0 + i as f64 * 0.001;
            c.evt_pulses_until(t + 0.002);
            c.advance_to(t);
            if i % 1000 == 0 {
                assert!(reply(&mut c, t, "PING").starts_with("OK"));
            }
        }
        assert_eq!(c.status_at(t).axes[0].pos_deg, 810.0);
        let p = c.take_pulses();
        assert_eq!(p.len(), 18, "{prof}: {p:?}");
    }
}

/// The same rule on the served simulator, the SYNC line counted as a board
/// does, with `EVT` sent just before and just after the `MOVR` starts.
#[tokio::test(start_paused = true)]
async fn served_evt_pulses_once_per_multiple_of_step_passed() {
    for order in [
        &b"EVT 1 40\nMOVR 1 720\n"[..],
        &b"MOVR 1 720\nEVT 1 40\n"[..],
    ] {
        let sim = SimTable::new(SimConfig::standard());
        let h = sim.handle();
        let sync = h.sync_line();
        let (mut host, dev) = tokio::io::duplex(4096);
        let _task = sim.spawn(dev);
        host.write_all(b"HELLO 1\nWDOG 10000\nARM ALL\nMODE 1 POS\nPROF 1 30 5\nMOVE 1 90\n")
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_secs(9)).await;
        let t0 = Instant::now();
        host.write_all(order).await.unwrap();
        let mut sink = vec![0u8; 4096];
        for _ in 0..60 {
            tokio::time::sleep(Duration::from_secs(1)).await;
            host.write_all(b"PING\n").await.unwrap();
            let _ = host.read(&mut sink).await.unwrap();
        }
        assert_eq!(h.status().axes[0].pos_deg, 810.0);
        let pulses = sync.pulses_between(t0, Instant::now());
        assert_eq!(pulses.len(), 18);
    }
}

/// Manual, numbers: "a malformed number is ERR 2; a well-formed value outside
/// its range is ERR 4" (WDOG: 100..10000 ms).
#[test]
fn wdog_well_formed_value_out_of_range_is_err_4() {
    let mut c = session(SimConfig::standard(), 0.0);
    assert_eq!(
        reply(&mut c, 0.1, "WDOG -100"),
        "ERR 4 OUT_OF_RANGE 100..10000 ms"
    );
    assert_eq!(
        reply(&mut c, 0.1, "WDOG -5"),
        "ERR 4 OUT_OF_RANGE 100..10000 ms"
    );
    assert_eq!(reply(&mut c, 0.1, "WDOG +500"), "OK");
    assert_eq!(reply(&mut c, 0.1, "WDOG?"), "OK 500");
    assert!(reply(&mut c, 0.1, "WDOG 1e3").starts_with("ERR 2 SYNTAX"));
    assert!(reply(&mut c, 0.1, "WDOG -").starts_with("ERR 2 SYNTAX"));
}
