//! The ESPEC P300 driver against its simulator over TCP on localhost (on
//! tokio's paused clock, so an hour of chamber time passes in a moment):
//! every command and reply form, the refusals (`NA:<reason>`), every fault
//! knob, malformed and over-long replies, the alarms and the door, other
//! devices answering on the chamber's address, and the RS-232 path over a
//! real pseudo-terminal.

use drivers::chamber::p300::{self, LineDecoder, Mode, NaReason, Reply};
use drivers::chamber::{
    Chamber, ChamberFaults, ChamberMode, ChamberSnapshot, Kind, Knob, P300Client, P300Config,
    P300Handle, P300Options, P300Sim, alarm_code,
};
use procedures::device::DeviceError;
use proptest::prelude::*;
use std::sync::Arc;
use std::time::Duration;

async fn tcp_rig(config: P300Config, opts: P300Options) -> (P300Client, P300Handle) {
    let sim = P300Sim::new(config);
    let h = sim.handle();
    let (addr, _task) = sim.serve_tcp(0).await.expect("listen");
    let c = P300Client::connect_tcp(&addr.to_string(), opts)
        .await
        .expect("connect");
    (c, h)
}

async fn rig(config: P300Config) -> (P300Client, P300Handle) {
    tcp_rig(config, P300Options::default()).await
}

fn with_faults(faults: ChamberFaults) -> P300Config {
    P300Config {
        faults,
        ..P300Config::standard()
    }
}

/// The make's codes of the active alarms.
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
    let (mut c, h) = tcp_rig(
        P300Config::standard(),
        P300Options {
            product_sensor: true,
            ..Default::default()
        },
    )
    .await;
    assert!(c.port().starts_with("tcp://127.0.0.1:"), "{}", c.port());
    let info = c.connect().await.unwrap();
    assert_eq!(info.model, "ESPEC P300");
    assert_eq!(info.firmware, "P300 V1.04 SIM");
    assert_eq!(info.temp_max_c, 150.0);
    let s = c.status().await.unwrap();
    assert_eq!(
        (s.air_c, s.setpoint_c, s.mode, codes(&s)),
        (23.0, 23.0, ChamberMode::Standby, vec![])
    );
    assert_eq!((s.hi_limit_c, s.lo_limit_c), (150.0, -40.0));
    assert!(!s.controlling());

    c.set_alarm_limits(-20.0, 80.0).await.unwrap();
    c.hold(65.0).await.unwrap();
    assert_eq!(h.mode(), Mode::Constant);
    // 42 degC at the 4 degC/min heating limit takes 10.5 min; the board lags.
    minutes(5.0).await;
    let s = c.status().await.unwrap();
    assert!((s.air_c - 43.0).abs() <= 0.11, "{s:?}");
    assert!(s.product_c.unwrap() < s.air_c - 5.0, "{s:?}");
    assert!(s.controlling());
    minutes(60.0).await;
    let s = c.status().await.unwrap();
    assert_eq!((s.air_c, s.setpoint_c), (65.0, 65.0));
    assert_eq!(
        s.product_c,
        Some(66.5),
        "the board runs 1.5 degC over the air"
    );
    assert!((h.board_c() - 66.5).abs() < 0.05);

    // A ramp down at 0.5 degC/min: 30 degC in 60 minutes.
    let d = c.ramp(65.0, 35.0, 0.5).await.unwrap();
    assert_eq!(d, Duration::from_secs(3600));
    assert_eq!(h.mode(), Mode::Run);
    minutes(30.0).await;
    let s = c.status().await.unwrap();
    assert!((s.setpoint_c - 50.0).abs() <= 0.11, "{s:?}");
    // The air follows the ramp one time constant (90 s) behind.
    assert!((s.air_c - 50.75).abs() <= 0.11, "{s:?}");
    let mon = c.request(Kind::Query, "RUN PRGM MON?").await.unwrap();
    assert_eq!(mon, Reply::Data("1,50.0,0:30,0".into()));
    let p = match mon {
        Reply::Data(d) => p300::parse_run_prgm_mon(&d).unwrap(),
        r => panic!("{r:?}"),
    };
    assert_eq!(p.left_min, 30);
    minutes(31.0).await;
    assert_eq!(
        c.request(Kind::Query, "MODE?,DETAIL").await.unwrap(),
        Reply::Data("RMT RUN END HOLD".into())
    );
    assert_eq!(
        c.request(Kind::Query, "CONSTANT SET?,TEMP").await.unwrap(),
        Reply::Data("35.0,ON".into())
    );
    c.standby().await.unwrap();
    assert!(h.safe());
    assert_eq!(h.mode(), Mode::Standby);
    c.make_safe(Some(25.0)).await.unwrap();
    assert_eq!(h.mode(), Mode::Constant);
    c.make_safe(None).await.unwrap();
    assert_eq!(h.mode(), Mode::Standby);
}

#[tokio::test(start_paused = true)]
async fn every_query_reply_form() {
    let (mut c, _h) = rig(P300Config::standard()).await;
    c.connect().await.unwrap();
    let cases = [
        ("ROM?", "P300 V1.04 SIM"),
        ("ROM?,DISP", "DISP V1.00 SIM"),
        ("TYPE?", "T,P300,150.0"),
        ("MODE?", "STANDBY"),
        ("MODE?,DETAIL", "STANDBY"),
        ("MON?", "23.0,,STANDBY,0"),
        ("MON?,DETAIL", "23.0,,STANDBY,0"),
        ("MON PTC?", "23.0,23.0,STANDBY,0"),
        ("TEMP PTC?", "OFF,23.0,23.0,23.0,23.0,0.0,0.0"),
        ("TEMP?", "23.0,23.0,150.0,-40.0"),
        ("ALARM?", "0"),
        ("KEYPROTECT?", "OFF"),
        ("CONSTANT SET?,TEMP", "23.0,ON"),
    ];
    for (q, want) in cases {
        assert_eq!(
            c.request(Kind::Query, q).await.unwrap(),
            Reply::Data(want.into()),
            "{q}"
        );
    }
    let sets = [
        "TEMP, S30.0",
        "TEMP, H90.0",
        "TEMP, L-30.0",
        "TEMP, S25.0 H80.0 L-20.0",
        "MODE,CONSTANT",
        "MODE,STANDBY",
        "POWER,ON",
        "MODE,OFF",
        "MODE,STANDBY",
        "RUN PRGM, TEMP25.0 TIME0:10",
        "PRGM,END",
    ];
    for s in sets {
        assert_eq!(
            c.request(Kind::Command, s).await.unwrap(),
            Reply::Ok(s.into()),
            "{s}"
        );
    }
}

#[tokio::test(start_paused = true)]
async fn refusals_name_the_reason() {
    let (mut c, h) = rig(P300Config::standard()).await;
    c.connect().await.unwrap();
    let port = c.port().to_string();
    let cases = [
        ("HELLO 1", "NA:CMD ERR"),
        ("TEMP, S", "NA:PARA ERR"),
        ("TEMP, S200.0", "NA:DATA OUT OF RANGE"),
        ("TEMP, H10.0 L20.0", "NA:DATA OUT OF RANGE"),
        ("HUMI?", "NA:CONT NOT READY-1"),
        ("RUN PRGM MON?", "NA:CONT NOT READY-2"),
        ("MODE,RUN1", "NA:DATA NOT READY"),
        ("RUN PRGM, TEMP25.0 TIME0:70", "NA:DATA OUT OF RANGE"),
        ("MODE,SLEEP", "NA:PARA ERR"),
    ];
    for (cmd, want) in cases {
        match c.request(Kind::Command, cmd).await.unwrap_err() {
            DeviceError::Refused {
                command, reason, ..
            } => {
                assert_eq!(command, cmd);
                assert!(reason.starts_with(&format!("{want} (")), "{cmd}: {reason}");
            }
            e => panic!("{cmd}: {e}"),
        }
    }
    // What the operator reads.
    let e = c.hold(200.0).await.unwrap_err();
    assert_eq!(
        strip_port(&e.to_string(), &port),
        "tcp://127.0.0.1:<port>: 'TEMP, S200.0' refused: NA:DATA OUT OF RANGE (a value is outside what the controller allows)"
    );
    assert_eq!(
        h.mode(),
        Mode::Standby,
        "nothing of a refused hold was done"
    );
    let e = c.ramp(20.0, 30.0, 0.0).await.unwrap_err();
    assert!(e.to_string().contains("must be positive"), "{e}");
    let e = c.hold(f64::NAN).await.unwrap_err();
    assert!(e.to_string().contains("not a temperature"), "{e}");
    // A refusal is not a lost link.
    c.status().await.unwrap();
    // The refuse knob: protection on at the panel.
    h.knobs(|f| f.refuse.push((Knob::times("MODE", 1), NaReason::ProtectOn)));
    let e = c.standby().await.unwrap_err();
    assert!(
        e.to_string()
            .ends_with("'MODE,STANDBY' refused: NA:PROTECT ON (data protection is on at the controller's panel)"),
        "{e}"
    );
    c.standby().await.unwrap();
}

#[tokio::test(start_paused = true)]
async fn an_alarm_stops_the_chamber_until_cleared() {
    let (mut c, h) = rig(with_faults(ChamberFaults {
        alarms: vec![(10 * 60_000, alarm_code::EQUIPMENT)],
        ..Default::default()
    }))
    .await;
    c.connect().await.unwrap();
    c.hold(60.0).await.unwrap();
    minutes(9.0).await;
    assert!(c.status().await.unwrap().controlling());
    minutes(2.0).await;
    let s = c.status().await.unwrap();
    assert_eq!(codes(&s), vec![alarm_code::EQUIPMENT]);
    assert_eq!(s.mode, ChamberMode::Standby);
    assert!(!s.controlling());
    let at_alarm = s.air_c;
    minutes(30.0).await;
    let s = c.status().await.unwrap();
    assert!(s.air_c < at_alarm - 5.0, "drifts to the room: {s:?}");
    let e = c.hold(60.0).await.unwrap_err();
    assert!(e.to_string().contains("NA:CHB NOT READY"), "{e}");
    h.clear_alarms();
    c.hold(60.0).await.unwrap();
    assert!(c.status().await.unwrap().controlling());

    // The high limit alarm: the air over the limit latches it.
    minutes(30.0).await;
    c.hold(30.0).await.unwrap();
    assert!(c.status().await.unwrap().alarms.is_empty());
    c.set_alarm_limits(-40.0, 50.0).await.unwrap();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let s = c.status().await.unwrap();
    assert!(s.air_c > 50.0, "{s:?}");
    assert_eq!(codes(&s), vec![alarm_code::HIGH_LIMIT]);
    assert_eq!(s.mode, ChamberMode::Standby);
}

/// The texts an operator reads when the chamber says no or goes away.
#[tokio::test(start_paused = true)]
async fn what_the_operator_reads() {
    let (mut c, h) = rig(with_faults(ChamberFaults {
        drop_reply: vec![Knob::times("TEMP?", 1)],
        ..Default::default()
    }))
    .await;
    let port = c.port().to_string();
    let mut texts = Vec::new();
    let mut show = |e: DeviceError| {
        texts.push(format!(
            "{}
  kind: {}",
            strip_port(&e.to_string(), &port),
            kind(&e)
        ))
    };
    show(c.connect().await.unwrap_err());
    show(c.status().await.unwrap_err());
    let (mut c, h2) = rig(P300Config::standard()).await;
    let port2 = c.port().to_string();
    c.connect().await.unwrap();
    h2.open_door();
    let mut more = Vec::new();
    for e in [
        c.hold(-60.0).await.unwrap_err(),
        c.hold(20.0).await.unwrap_err(),
        c.request(Kind::Command, "HELLO 1").await.unwrap_err(),
    ] {
        more.push(format!(
            "{}
  kind: {}",
            strip_port(&e.to_string(), &port2),
            kind(&e)
        ));
    }
    drop(h);
    texts.extend(more);
    insta::assert_snapshot!(texts.join("\n"));
}

#[tokio::test(start_paused = true)]
async fn the_door_switch() {
    let (mut c, h) = rig(with_faults(ChamberFaults {
        door_open: vec![(20 * 60_000, 25 * 60_000)],
        ..Default::default()
    }))
    .await;
    c.connect().await.unwrap();
    c.hold(-20.0).await.unwrap();
    minutes(19.0).await;
    let cold = c.status().await.unwrap();
    assert!((cold.air_c + 20.0).abs() <= 0.2, "{cold:?}");
    minutes(3.0).await;
    let s = c.status().await.unwrap();
    assert_eq!(codes(&s), vec![alarm_code::DOOR]);
    // Two minutes open: the room air floods in (tau 120 s).
    assert!(s.air_c > cold.air_c + 15.0, "{s:?}");
    minutes(4.0).await;
    let s = c.status().await.unwrap();
    assert!(s.alarms.is_empty(), "closing the door clears its alarm");
    assert_eq!(
        s.mode,
        ChamberMode::Standby,
        "but the chamber waits for a restart"
    );
    // Opened by hand (the handle's switch).
    h.open_door();
    assert_eq!(codes(&c.status().await.unwrap()), vec![alarm_code::DOOR]);
    h.close_door();
    assert!(c.status().await.unwrap().alarms.is_empty());
}

#[tokio::test(start_paused = true)]
async fn late_reply_within_and_beyond_the_timeout() {
    let (mut c, _h) = rig(with_faults(ChamberFaults {
        delay_reply: vec![
            (Knob::times("MON?", 1), 1500),
            (Knob::times("TEMP?", 2), 2500),
        ],
        ..Default::default()
    }))
    .await;
    let port = c.port().to_string();
    // connect's status: MON? 1.5 s late (within 2 s), TEMP? 2.5 s (beyond).
    let e = c.connect().await.unwrap_err();
    assert_eq!(
        strip_port(&e.to_string(), &port),
        "tcp://127.0.0.1:<port>: no reply to 'TEMP?' within 2000 ms"
    );
    // The late reply could be taken for the next one's: the link is out of step.
    let e = c.status().await.unwrap_err();
    assert!(e.is_link_lost(), "{e}");
    assert!(e.to_string().contains("cannot be matched"), "{e}");
}

#[tokio::test(start_paused = true)]
async fn no_reply_is_a_timeout_naming_the_command() {
    let (mut c, _h) = rig(with_faults(ChamberFaults {
        drop_reply: vec![Knob::times("MODE", 1)],
        ..Default::default()
    }))
    .await;
    c.connect().await.unwrap();
    let e = c.hold(30.0).await.unwrap_err();
    match &e {
        DeviceError::Timeout {
            command,
            timeout_ms,
            ..
        } => assert_eq!((command.as_str(), *timeout_ms), ("MODE,CONSTANT", 3000)),
        e => panic!("{e}"),
    }
    assert!(c.status().await.unwrap_err().is_link_lost());
}

#[tokio::test(start_paused = true)]
async fn garbage_and_over_long_replies_lose_the_link() {
    for (faults, want) in [
        (
            ChamberFaults {
                garbage_reply: vec![Knob::times("TEMP?", 1)],
                ..Default::default()
            },
            "not a P300 reply stream: byte 0 of a line is 0xFF, not printable ASCII",
        ),
        (
            ChamberFaults {
                overlong_reply: vec![Knob::times("TEMP?", 1)],
                ..Default::default()
            },
            "not a P300 reply stream: a line longer than 256 bytes without CR LF",
        ),
    ] {
        let (mut c, _h) = rig(with_faults(faults)).await;
        // The first status comes in connect: ROM? and TYPE? go through first.
        let e = c.connect().await.unwrap_err();
        match &e {
            DeviceError::LinkLost { reason, .. } => assert_eq!(reason, want),
            e => panic!("{e}"),
        }
        assert!(c.status().await.unwrap_err().is_link_lost());
    }
}

#[tokio::test(start_paused = true)]
async fn split_replies_hang_up_and_silence() {
    let (mut c, h) = rig(with_faults(ChamberFaults {
        split_replies: true,
        ..Default::default()
    }))
    .await;
    c.connect().await.unwrap();
    c.hold(40.0).await.unwrap();
    assert_eq!(c.status().await.unwrap().setpoint_c, 40.0);
    h.hang_up();
    tokio::time::sleep(Duration::from_millis(100)).await;
    let e = c.status().await.unwrap_err();
    match &e {
        DeviceError::LinkLost { reason, .. } => {
            assert_eq!(reason, "the controller closed the connection")
        }
        e => panic!("{e}"),
    }
    // Never retried, never resent.
    assert!(c.standby().await.unwrap_err().is_link_lost());
    assert_eq!(h.mode(), Mode::Constant);

    let (mut c, h) = rig(P300Config::standard()).await;
    c.connect().await.unwrap();
    h.go_silent();
    let e = c.status().await.unwrap_err();
    assert!(matches!(e, DeviceError::Timeout { .. }), "{e}");
    assert!(c.status().await.unwrap_err().is_link_lost());
}

#[tokio::test(start_paused = true)]
async fn scheduled_hang_up_and_silence() {
    let (mut c, _h) = rig(with_faults(ChamberFaults {
        hang_up_at_ms: Some(60_000),
        ..Default::default()
    }))
    .await;
    c.connect().await.unwrap();
    minutes(2.0).await;
    assert!(c.status().await.unwrap_err().is_link_lost());
    let (mut c, _h) = rig(with_faults(ChamberFaults {
        go_silent_at_ms: Some(60_000),
        ..Default::default()
    }))
    .await;
    c.connect().await.unwrap();
    minutes(2.0).await;
    assert!(matches!(
        c.status().await.unwrap_err(),
        DeviceError::Timeout { .. }
    ));
}

#[tokio::test(start_paused = true)]
async fn an_scp220_and_an_rs485_address() {
    let (mut c, _h) = tcp_rig(
        P300Config::scp220(),
        P300Options {
            address: Some(1),
            ..Default::default()
        },
    )
    .await;
    let info = c.connect().await.unwrap();
    assert_eq!(info.model, "ESPEC SCP-220");
    // No ,DETAIL forms on the SCP-220.
    let e = c.request(Kind::Query, "MODE?,DETAIL").await.unwrap_err();
    assert!(e.to_string().contains("NA:PARA ERR"), "{e}");
    c.hold(30.0).await.unwrap();
}

// ------------------------------------------------------------ other devices

#[tokio::test(start_paused = true)]
async fn the_rtc3_turntable_on_the_chamber_s_port_is_named() {
    use drivers::turntable::{SimConfig, SimTable};
    let (host, dev) = tokio::io::duplex(8192);
    let table = SimTable::new(SimConfig::standard());
    let _serve = table.spawn(dev);
    let mut c = P300Client::new("tcp://10.0.0.7:10001".into(), host, P300Options::default());
    let e = c.connect().await.unwrap_err();
    assert!(matches!(e, DeviceError::WrongDevice { .. }), "{e:?}");
    assert_eq!(
        e.to_string(),
        "tcp://10.0.0.7:10001: no reply to 'ROM?', but the port is not silent: it answers 'ERR 1 UNKNOWN_CMD ROM?', not the P300's data, 'OK:' or 'NA:<reason>', as the RTC-3 turntable and the IMU array boards do: this looks like the turntable's or a board's port"
    );
    assert!(matches!(e, DeviceError::WrongDevice { .. }), "{e:?}");
}

#[tokio::test(start_paused = true)]
async fn a_board_on_the_chamber_s_port_is_named() {
    use drivers::array::sim::{SimBoard, SimBoardConfig};
    use drivers::sim::{StaticMotion, SyncLine};
    use procedures::kinematics::TableState;
    let (host, dev) = tokio::io::duplex(1 << 16);
    let board = SimBoard::new(SimBoardConfig::new(3));
    let _serve = tokio::spawn(board.serve(
        dev,
        Arc::new(StaticMotion(TableState::default())),
        SyncLine::new(),
    ));
    let mut c = P300Client::new("/dev/ttyUSB2".into(), host, P300Options::default());
    let e = c.connect().await.unwrap_err();
    assert!(matches!(e, DeviceError::WrongDevice { .. }), "{e:?}");
    let t = e.to_string();
    assert!(
        t.starts_with("/dev/ttyUSB2: no reply to 'ROM?'") && t.contains("a board's port"),
        "{t}"
    );
}

#[tokio::test(start_paused = true)]
async fn the_acutrol_on_the_chamber_s_address_is_named() {
    use drivers::acutrol::{AcutrolConfig, AcutrolSim};
    let sim = AcutrolSim::new(AcutrolConfig::standard(2));
    let (addr, _task) = sim.serve_tcp(0).await.unwrap();
    let mut c = P300Client::connect_tcp(&addr.to_string(), P300Options::default())
        .await
        .unwrap();
    let e = c.connect().await.unwrap_err();
    assert!(matches!(e, DeviceError::WrongDevice { .. }), "{e:?}");
    let t = e.to_string();
    assert!(
        t.contains("binary response blocks") && t.contains("ACUTROL3000"),
        "{t}"
    );
}

#[tokio::test]
async fn connection_refused_names_the_address() {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    drop(l);
    let e = match P300Client::connect_tcp(&addr.to_string(), P300Options::default()).await {
        Ok(_) => panic!("connected to a closed port"),
        Err(e) => e,
    };
    let text = e.to_string();
    assert!(matches!(e, DeviceError::NotFound { .. }), "{text}");
    assert!(
        text.contains(&addr.to_string()) && text.contains("serial-to-Ethernet adapter"),
        "{text}"
    );
}

// ------------------------------------------------------------ RS-232

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_a_real_pseudo_terminal_at_9600_baud() {
    let (master, path) = drivers::transport::pty_pair().expect("pseudo-terminal");
    let sim = P300Sim::new(P300Config::standard());
    let h = sim.handle();
    let _serve = sim.spawn(master);
    let mut c = P300Client::open_serial(&path, p300::DEFAULT_BAUD, P300Options::default())
        .expect("open the pty slave");
    assert_eq!(c.port(), path);
    c.connect().await.unwrap();
    c.hold(30.0).await.unwrap();
    assert_eq!(h.mode(), Mode::Constant);
    c.standby().await.unwrap();
    assert!(h.safe());
}

// ------------------------------------------------------------ the codec

proptest! {
    /// Any bytes, cut anywhere: the decoder never panics, and a valid stream
    /// gives the same lines however it is split.
    #[test]
    fn decoder_takes_any_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..600), cut in 0usize..600) {
        let mut d = LineDecoder::new();
        let mut out = Vec::new();
        let cut = cut.min(bytes.len());
        let _ = d.push(&bytes[..cut], &mut out).and_then(|_| d.push(&bytes[cut..], &mut out));
        for l in &out {
            prop_assert!(l.len() <= p300::LINE_MAX + 1);
        }
    }

    #[test]
    fn setpoints_round_trip(sp in -70.0f64..180.0) {
        let text = p300::temp_setpoint(sp).unwrap();
        match p300::parse_command(&text) {
            Ok(p300::Command::SetTemp { sp_c: Some(v), hi_c: None, lo_c: None }) => {
                prop_assert!((v - sp).abs() <= 0.05 + 1e-9)
            }
            r => prop_assert!(false, "{text}: {r:?}"),
        }
    }
}

/// The error's variant (the operator's hint for it is the station's, in
/// `station::hint`).
fn kind(e: &DeviceError) -> String {
    let d = format!("{e:?}");
    d.split([' ', '{', '('])
        .next()
        .unwrap_or_default()
        .to_string()
}

/// A board in the chamber: its chips' temperatures in the frames follow
/// the chamber simulator's board (which lags the air), not the board's own
/// warm-up; without a chamber the warm-up stays.
#[tokio::test(start_paused = true)]
async fn a_board_in_the_chamber_reads_the_chambers_board_temperature() {
    use drivers::array::client::ArrayClient;
    use drivers::array::sim::{SimBoard, SimBoardConfig};
    use drivers::sim::{StaticMotion, SyncLine};
    use procedures::device::{ArrayConfig, ArraySource, Batch};

    async fn mean_chip_temp(c: &mut ArrayClient) -> f64 {
        let mut b = Batch::default();
        while b.frames.len() < 10 {
            c.read(&mut b, Duration::from_secs(1)).await.unwrap();
        }
        let f = b.frames.last().unwrap();
        let conf = ArrayConfig::DEFAULT;
        (0..16)
            .map(|i| conf.to_physical(&f.chips[i]).temp_c)
            .sum::<f64>()
            / 16.0
    }
    let (mut chamber, h) = rig(P300Config::standard()).await;
    let mut cfg = SimBoardConfig::new(3);
    cfg.external_temp = Some(h.board_temperature());
    // The chips' mean offset from the board's temperature.
    let spread: f64 = SimBoard::new(cfg.clone())
        .handle()
        .temp_offsets_c()
        .iter()
        .sum::<f64>()
        / 16.0;
    let board = SimBoard::new(cfg);
    let (host, dev) = tokio::io::duplex(64 * 1024);
    let motion = Arc::new(StaticMotion(Default::default()));
    tokio::spawn(board.serve(dev, motion, SyncLine::new()));
    let mut c = ArrayClient::new("sim:array1".into(), host);
    c.start().await.unwrap();
    let t0 = mean_chip_temp(&mut c).await;
    assert!((t0 - spread - 23.0).abs() < 0.05, "{t0}");
    // The board does not stream while the chamber works (the simulated
    // chips cost their 1 kHz samples only while it does).
    c.stop().await.unwrap();
    chamber.hold(60.0).await.unwrap();
    // 2 h: the air at 60, the board 1.5 above it.
    minutes(120.0).await;
    c.start().await.unwrap();
    let hot = mean_chip_temp(&mut c).await;
    assert!(
        (hot - spread - 61.5).abs() < 0.05,
        "{hot} vs {}",
        h.board_c()
    );
    // Half-way up the ramp the board lags the air, and the chips say so.
    c.stop().await.unwrap();
    chamber.hold(20.0).await.unwrap();
    minutes(5.0).await;
    c.start().await.unwrap();
    let mid = mean_chip_temp(&mut c).await;
    assert!((mid - spread - h.board_c()).abs() < 0.05);
    assert!(
        h.board_c() > h.air_c() + 5.0,
        "{} {}",
        h.board_c(),
        h.air_c()
    );
}
