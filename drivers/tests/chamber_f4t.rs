//! The Watlow F4T driver against its simulator over Modbus TCP on localhost
//! (on tokio's paused clock, so an hour of chamber time passes in a
//! moment): every operation and what it leaves in the controller, the
//! Modbus exceptions, every fault knob, malformed and short replies, the
//! alarms, the limit controller and the door, other devices answering on
//! the chamber's address (a P300's ASCII, a Modbus device that is not an
//! F4T), and the safe state the executor relies on.

use drivers::chamber::f4t::registers::enums;
use drivers::chamber::f4t::{
    F4tClient, F4tConfig, F4tFaults, F4tHandle, F4tOptions, F4tSim, RegKnob, alarm_code,
    registers::loop1,
};
use drivers::chamber::{Chamber, ChamberFault, ChamberMode, ChamberSnapshot, P300Config, P300Sim};
use procedures::device::DeviceError;
use std::time::Duration;

async fn tcp_rig(config: F4tConfig, opts: F4tOptions) -> (F4tClient, F4tHandle) {
    let sim = F4tSim::new(config);
    let h = sim.handle();
    let (addr, _task) = sim.serve_tcp(0).await.expect("listen");
    let c = F4tClient::connect_tcp(&addr.to_string(), opts)
        .await
        .expect("connect");
    (c, h)
}

async fn rig(config: F4tConfig) -> (F4tClient, F4tHandle) {
    tcp_rig(config, F4tOptions::default()).await
}

fn with_faults(faults: F4tFaults) -> F4tConfig {
    F4tConfig {
        faults,
        ..F4tConfig::standard()
    }
}

fn codes(s: &ChamberSnapshot) -> Vec<u16> {
    s.alarms.iter().map(|a| a.code).collect()
}

async fn minutes(m: f64) {
    tokio::time::sleep(Duration::from_secs_f64(m * 60.0)).await;
}

fn strip_port(text: &str, port: &str) -> String {
    text.replace(port, "tcp://127.0.0.1:<port>")
}

#[tokio::test(start_paused = true)]
async fn connect_hold_ramp_and_standby_over_tcp() {
    let (mut c, h) = rig(F4tConfig::standard()).await;
    let info = c.connect().await.unwrap();
    assert_eq!(info.model, "Watlow F4T");
    assert_eq!(
        info.firmware,
        "F4T1L1AAA1A1AAA, software 4.2.7 (hardware id 124)"
    );
    assert_eq!(info.temp_max_c, 150.0);
    assert_eq!(c.limit_slots(), [5]);
    let s = c.status().await.unwrap();
    assert_eq!((s.air_c, s.setpoint_c), (23.0, 23.0));
    assert_eq!((s.hi_limit_c, s.lo_limit_c), (150.0, -40.0));
    assert_eq!(s.mode, ChamberMode::Standby);
    assert!(s.alarms.is_empty() && s.product_c.is_none());

    c.hold(40.0).await.unwrap();
    assert_eq!(h.control_mode(), enums::AUTO);
    minutes(30.0).await;
    let s = c.status().await.unwrap();
    assert_eq!(s.mode, ChamberMode::Constant);
    assert!((s.air_c - 40.0).abs() < 0.01, "{}", s.air_c);
    assert_eq!(s.setpoint_c, 40.0);

    // The controller's own ramp, from where the air is, at the rate.
    let d = c.ramp(40.0, 30.0, 0.5).await.unwrap();
    assert_eq!(d, Duration::from_secs(20 * 60));
    minutes(10.0).await;
    let s = c.status().await.unwrap();
    assert_eq!(s.mode, ChamberMode::Program);
    assert!((s.setpoint_c - 35.0).abs() < 0.01, "{}", s.setpoint_c);
    assert!(
        (s.air_c - (35.0 + 0.5 / 60.0 * 90.0)).abs() < 0.05,
        "{}",
        s.air_c
    );
    minutes(15.0).await;
    let s = c.status().await.unwrap();
    assert_eq!((s.mode, s.setpoint_c), (ChamberMode::Constant, 30.0));

    // A hold after a ramp steps (the ramp action is off again).
    c.hold(50.0).await.unwrap();
    assert_eq!(c.status().await.unwrap().setpoint_c, 50.0);

    c.standby().await.unwrap();
    assert_eq!(c.status().await.unwrap().mode, ChamberMode::Standby);
    assert!(h.safe());
    let before = h.air_c();
    minutes(30.0).await;
    let expect = 23.0 + (before - 23.0) * (-1.0f64).exp();
    assert!(
        (h.air_c() - expect).abs() < 0.05,
        "drifts to the room: {}",
        h.air_c()
    );
}

#[tokio::test(start_paused = true)]
async fn in_process_over_a_duplex() {
    let sim = F4tSim::new(F4tConfig::standard());
    let (a, b) = tokio::io::duplex(4096);
    let _task = sim.spawn(b);
    let mut c = F4tClient::new("sim:f4t".into(), a, F4tOptions::default());
    c.connect().await.unwrap();
    c.hold(30.0).await.unwrap();
    minutes(20.0).await;
    assert!((c.status().await.unwrap().air_c - 30.0).abs() < 0.01);
    // The board lags the air and runs above it: the chips' temperature.
    let h = sim.handle();
    let src = h.board_temperature();
    let now = tokio::time::Instant::now();
    assert!(
        (src.0)(now) > 29.0 && (src.0)(now) < 31.5,
        "{}",
        (src.0)(now)
    );
}

#[tokio::test(start_paused = true)]
async fn alarm_limits_and_the_limit_alarm() {
    let (mut c, h) = rig(F4tConfig::standard()).await;
    c.connect().await.unwrap();
    c.set_alarm_limits(10.0, 30.0).await.unwrap();
    let s = c.status().await.unwrap();
    assert_eq!((s.hi_limit_c, s.lo_limit_c), (30.0, 10.0));
    c.hold(40.0).await.unwrap();
    minutes(5.0).await;
    let s = c.status().await.unwrap();
    assert_eq!(codes(&s), [1]);
    assert_eq!(s.alarms[0].fault, ChamberFault::HighLimit);
    let e = s.error(c.port()).unwrap();
    assert!(
        e.to_string()
            .ends_with("chamber alarm: alarm 1: air above the high temperature limit"),
        "{e}"
    );
    // An F4T alarm signals; it does not stop the loop.
    assert!(!h.safe());
    // Back inside the limits (non-latching): the alarm clears.
    c.set_alarm_limits(10.0, 60.0).await.unwrap();
    minutes(1.0).await;
    assert!(c.status().await.unwrap().alarms.is_empty());
    // Below the low limit.
    c.set_alarm_limits(45.0, 60.0).await.unwrap();
    minutes(1.0).await;
    let s = c.status().await.unwrap();
    assert_eq!(s.alarms[0].fault, ChamberFault::LowLimit);
    // The high not above the low: the controller refuses, nothing written.
    let e = c.set_alarm_limits(31.0, 30.0).await.unwrap_err();
    assert!(matches!(e, DeviceError::Refused { .. }), "{e}");
    assert_eq!(c.status().await.unwrap().hi_limit_c, 60.0);
}

#[tokio::test(start_paused = true)]
async fn a_limit_trip_and_an_alarm_in_error_stop_the_run() {
    let (mut c, h) = rig(with_faults(F4tFaults {
        alarms: vec![(10 * 60_000, alarm_code::LIMIT_BASE + 5), (11 * 60_000, 3)],
        ..Default::default()
    }))
    .await;
    c.connect().await.unwrap();
    c.hold(60.0).await.unwrap();
    minutes(10.5).await;
    let s = c.status().await.unwrap();
    assert_eq!(codes(&s), [25]);
    assert!(!s.controlling());
    // The limit cuts the heater and the refrigerator.
    assert!(h.safe());
    let ChamberFault::Other(text) = &s.alarms[0].fault else {
        panic!("{:?}", s.alarms)
    };
    assert!(
        text.contains("limit controller in slot 5 tripped"),
        "{text}"
    );
    minutes(1.0).await;
    let s = c.status().await.unwrap();
    assert_eq!(codes(&s), [3, 25]);
    assert!(matches!(&s.alarms[0].fault, ChamberFault::Other(t) if t.contains("alarm 3 in error")));
    // Reset at the panel: control resumes.
    h.clear_alarms();
    assert!(c.status().await.unwrap().alarms.is_empty());
    assert!(!h.safe());
}

#[tokio::test(start_paused = true)]
async fn the_door_on_an_io_point() {
    let door = Some((2, 1));
    let (mut c, h) = tcp_rig(
        F4tConfig {
            door_io: door,
            faults: F4tFaults {
                door_open: vec![(60_000, 120_000)],
                ..Default::default()
            },
            ..F4tConfig::standard()
        },
        F4tOptions {
            door_io: door,
            ..Default::default()
        },
    )
    .await;
    c.connect().await.unwrap();
    minutes(1.5).await;
    let s = c.status().await.unwrap();
    assert_eq!(codes(&s), [alarm_code::DOOR]);
    assert!(s.door_open());
    assert!(matches!(
        s.error(c.port()),
        Some(DeviceError::DoorOpen { .. })
    ));
    minutes(1.0).await;
    assert!(c.status().await.unwrap().alarms.is_empty());
    h.open_door();
    assert!(c.status().await.unwrap().door_open());

    // Without a door point configured, the door is not read.
    let (mut c, h) = rig(F4tConfig {
        door_io: door,
        ..F4tConfig::standard()
    })
    .await;
    c.connect().await.unwrap();
    h.open_door();
    assert!(c.status().await.unwrap().alarms.is_empty());

    // A door point the controller does not have fails the connect, naming
    // the register.
    let (mut c, _h) = tcp_rig(
        F4tConfig {
            door_io: door,
            ..F4tConfig::standard()
        },
        F4tOptions {
            door_io: Some((3, 4)),
            ..Default::default()
        },
    )
    .await;
    let e = c.connect().await.unwrap_err().to_string();
    assert!(e.contains("34318 (module 3 I/O point 4)"), "{e}");
    assert!(e.contains("Modbus exception 2"), "{e}");
}

#[tokio::test(start_paused = true)]
async fn the_safe_state_the_executor_relies_on() {
    // None: standby.
    let (mut c, h) = rig(F4tConfig::standard()).await;
    c.connect().await.unwrap();
    c.ramp(23.0, 60.0, 1.0).await.unwrap();
    minutes(5.0).await;
    c.make_safe(None).await.unwrap();
    assert_eq!(h.control_mode(), enums::OFF);
    assert!(h.safe());
    // A safe set point: held, the ramp ended (the set point steps).
    c.ramp(23.0, 60.0, 1.0).await.unwrap();
    c.make_safe(Some(25.0)).await.unwrap();
    let s = c.status().await.unwrap();
    assert_eq!((s.mode, s.setpoint_c), (ChamberMode::Constant, 25.0));
    // A profile started at the panel is terminated first.
    h.with(|c| c.start_profile_at_panel());
    assert_eq!(c.status().await.unwrap().mode, ChamberMode::Program);
    c.make_safe(Some(25.0)).await.unwrap();
    assert_eq!(c.status().await.unwrap().mode, ChamberMode::Constant);
    // A controller that refuses the set point: standby instead.
    h.knobs(|f| f.exception = vec![(RegKnob::always(loop1::SET_POINT), 4)]);
    c.make_safe(Some(25.0)).await.unwrap();
    assert!(h.safe());
    // A lost link cannot be told anything: the error says so.
    h.hang_up();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let e = c.make_safe(Some(25.0)).await.unwrap_err();
    assert!(e.is_link_lost(), "{e}");
}

#[tokio::test(start_paused = true)]
async fn modbus_exceptions_are_named() {
    let (mut c, h) = rig(F4tConfig::standard()).await;
    c.connect().await.unwrap();
    let e = c.hold(200.0).await.unwrap_err();
    assert_eq!(
        strip_port(&e.to_string(), c.port()),
        "tcp://127.0.0.1:<port>: 'write 200 to 2782 (loop 1 set point)' refused: Modbus exception 3 (illegal data value: the value is outside what the controller accepts)"
    );
    h.knobs(|f| f.exception = vec![(RegKnob::times(loop1::PROCESS_VALUE, 1), 2)]);
    let e = c.status().await.unwrap_err();
    assert_eq!(
        strip_port(&e.to_string(), c.port()),
        "tcp://127.0.0.1:<port>: 'read 2 registers at 2820 (loop 1 process value)' refused: Modbus exception 2 (illegal data address: no such register here (or it is read-only))"
    );
    // A refusal leaves the link in step.
    c.status().await.unwrap();
    let e = c.ramp(23.0, 30.0, 0.0).await.unwrap_err();
    assert!(e.to_string().contains("must be positive"), "{e}");
}

#[tokio::test(start_paused = true)]
async fn lost_and_late_replies() {
    // One lost reply: the request is sent again, in step.
    let (mut c, _h) = rig(with_faults(F4tFaults {
        drop_reply: vec![RegKnob::times(loop1::PROCESS_VALUE, 1)],
        ..Default::default()
    }))
    .await;
    c.connect().await.unwrap();
    c.status().await.unwrap();
    // Every reply lost: a timeout naming the request, then the link is lost.
    let (mut c, h) = rig(F4tConfig::standard()).await;
    c.connect().await.unwrap();
    h.knobs(|f| f.drop_reply = vec![RegKnob::always(loop1::SET_POINT)]);
    let e = c.hold(30.0).await.unwrap_err();
    assert_eq!(
        strip_port(&e.to_string(), c.port()),
        "tcp://127.0.0.1:<port>: no reply to 'write 30 to 2782 (loop 1 set point)' within 1000 ms"
    );
    assert!(c.status().await.unwrap_err().is_link_lost());
    // Late within the timeout: fine.
    let (mut c, h) = rig(F4tConfig::standard()).await;
    c.connect().await.unwrap();
    h.knobs(|f| f.delay_reply = vec![(RegKnob::always(loop1::PROCESS_VALUE), 800)]);
    c.status().await.unwrap();
    // Beyond it: the retry's reply slot gets the first try's reply, whose
    // transaction id does not match: the link is lost, never mismatched.
    h.knobs(|f| f.delay_reply = vec![(RegKnob::times(loop1::PROCESS_VALUE, 1), 1500)]);
    let e = c.status().await.unwrap_err();
    match &e {
        DeviceError::LinkLost { reason, .. } => assert!(
            reason.starts_with(
                "the reply to 'read 2 registers at 2820 (loop 1 process value)' does not match it"
            ),
            "{reason}"
        ),
        e => panic!("{e}"),
    }
}

#[tokio::test(start_paused = true)]
async fn garbage_short_and_split_replies() {
    let (mut c, h) = rig(F4tConfig::standard()).await;
    c.connect().await.unwrap();
    h.knobs(|f| f.short_reply = vec![RegKnob::times(loop1::PROCESS_VALUE, 1)]);
    let e = c.status().await.unwrap_err();
    assert!(
        e.to_string()
            .ends_with("protocol error after 'read 2 registers at 2820 (loop 1 process value)': 1 registers in the reply where 2 were asked"),
        "{e}"
    );
    c.status().await.unwrap();
    h.knobs(|f| f.garbage_reply = vec![RegKnob::times(loop1::PROCESS_VALUE, 1)]);
    let e = c.status().await.unwrap_err();
    match &e {
        DeviceError::LinkLost { reason, .. } => {
            assert!(
                reason.starts_with("not Modbus TCP framing after 'read 2 registers at 2820"),
                "{reason}"
            )
        }
        e => panic!("{e}"),
    }
    assert!(c.status().await.unwrap_err().is_link_lost());

    let (mut c, _h) = rig(with_faults(F4tFaults {
        split_replies: true,
        ..Default::default()
    }))
    .await;
    c.connect().await.unwrap();
    c.hold(40.0).await.unwrap();
    assert_eq!(c.status().await.unwrap().setpoint_c, 40.0);
}

#[tokio::test(start_paused = true)]
async fn hang_up_and_silence_now_and_scheduled() {
    let (mut c, h) = rig(F4tConfig::standard()).await;
    c.connect().await.unwrap();
    c.hold(40.0).await.unwrap();
    h.hang_up();
    tokio::time::sleep(Duration::from_millis(100)).await;
    match c.status().await.unwrap_err() {
        DeviceError::LinkLost { reason, .. } => {
            assert_eq!(reason, "the controller closed the connection")
        }
        e => panic!("{e}"),
    }
    assert!(c.standby().await.unwrap_err().is_link_lost());
    assert_eq!(h.control_mode(), enums::AUTO);

    let (mut c, h) = rig(F4tConfig::standard()).await;
    c.connect().await.unwrap();
    h.go_silent();
    assert!(matches!(
        c.status().await.unwrap_err(),
        DeviceError::Timeout { .. }
    ));
    assert!(c.status().await.unwrap_err().is_link_lost());

    for faults in [
        F4tFaults {
            hang_up_at_ms: Some(60_000),
            ..Default::default()
        },
        F4tFaults {
            go_silent_at_ms: Some(60_000),
            ..Default::default()
        },
    ] {
        let (mut c, _h) = rig(with_faults(faults)).await;
        c.connect().await.unwrap();
        minutes(2.0).await;
        let e = c.status().await.unwrap_err();
        assert!(
            matches!(
                e,
                DeviceError::LinkLost { .. } | DeviceError::Timeout { .. }
            ),
            "{e}"
        );
        assert!(c.status().await.unwrap_err().is_link_lost());
    }
}

#[tokio::test(start_paused = true)]
async fn a_p300_on_the_f4t_s_address_is_named() {
    let sim = P300Sim::new(P300Config::standard());
    let (addr, _task) = sim.serve_tcp(0).await.unwrap();
    let mut c = F4tClient::connect_tcp(&addr.to_string(), F4tOptions::default())
        .await
        .unwrap();
    let e = c.connect().await.unwrap_err();
    assert!(matches!(e, DeviceError::WrongDevice { .. }), "{e}");
    assert!(
        e.to_string().ends_with(
            "it answers 'NA:CMD ERR', a reply in the ESPEC P300 / SCP-220 ASCII command set, not Modbus TCP: this looks like a P300 controller's port (make = \"p300\", port 10001)"
        ),
        "{e}"
    );
    assert!(c.status().await.unwrap_err().is_link_lost());
}

#[tokio::test(start_paused = true)]
async fn what_the_operator_reads() {
    let mut out = Vec::new();
    // A Modbus device that is not an F4T.
    let (mut c, _h) = rig(F4tConfig {
        part_number: "PM6C1CA-AAAAAAA".into(),
        ..F4tConfig::standard()
    })
    .await;
    out.push(strip_port(
        &c.connect().await.unwrap_err().to_string(),
        c.port(),
    ));
    // Temperatures in degF.
    let (mut c, _h) = rig(F4tConfig {
        units: enums::F,
        ..F4tConfig::standard()
    })
    .await;
    out.push(strip_port(
        &c.connect().await.unwrap_err().to_string(),
        c.port(),
    ));
    // A device that sends text.
    let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = l.local_addr().unwrap();
    tokio::spawn(async move {
        use tokio::io::AsyncWriteExt;
        let (mut s, _) = l.accept().await.unwrap();
        s.write_all(b"ERR 1 UNKNOWN_CMD\r\n").await.unwrap();
        tokio::time::sleep(Duration::from_secs(60)).await;
    });
    let mut c = F4tClient::connect_tcp(&addr.to_string(), F4tOptions::default())
        .await
        .unwrap();
    out.push(strip_port(
        &c.connect().await.unwrap_err().to_string(),
        c.port(),
    ));
    // The alarms as the run's error.
    let (mut c, h) = rig(F4tConfig::standard()).await;
    c.connect().await.unwrap();
    c.set_alarm_limits(10.0, 30.0).await.unwrap();
    c.hold(40.0).await.unwrap();
    minutes(5.0).await;
    h.raise_alarm(alarm_code::LIMIT_BASE + 5);
    let s = c.status().await.unwrap();
    out.push(strip_port(
        &s.error(c.port()).unwrap().to_string(),
        c.port(),
    ));
    insta::assert_snapshot!(out.join("\n"));
}

#[tokio::test]
async fn connection_refused_names_the_address() {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    drop(l);
    let e = F4tClient::connect_tcp(&addr.to_string(), F4tOptions::default())
        .await
        .err()
        .unwrap();
    assert_eq!(
        e.to_string(),
        format!(
            "device not found: tcp://{addr} (connection refused: is the controller on, its Modbus TCP server enabled and the port right?)"
        )
    );
}
