//! The array client against the simulated board over an in-process duplex
//! pipe, on tokio's paused clock (10 s of streaming take milliseconds).

use drivers::array::client::{ArrayClient, LATE_REPLY_GRACE};
use drivers::array::sim::{
    DropBurst, LateReply, RefuseCommand, SaturatingChip, ServeEnd, SimBoard, SimBoardConfig,
    SimBoardFaults, SimBoardHandle,
};
use drivers::sim::{MotionSource, StaticMotion, SyncLine};
use nalgebra::Vector3;
use procedures::board::BoardGeometry;
use procedures::device::{ArrayConfig, ArraySource, Batch, DeviceError, frame_status};
use procedures::kinematics::TableState;
use std::sync::Arc;
use std::time::Duration;
use tokio::task::JoinHandle;
use tokio::time::Instant;

const PORT: &str = "sim:array0";

struct Rig {
    client: ArrayClient,
    board: SimBoardHandle,
    serve: JoinHandle<std::io::Result<ServeEnd>>,
    cfg: SimBoardConfig,
}

fn rig_with(cfg: SimBoardConfig, motion: Arc<dyn MotionSource>, sync: SyncLine) -> Rig {
    let (host, dev) = tokio::io::duplex(64 * 1024);
    let board = SimBoard::new(cfg.clone());
    let handle = board.handle();
    let serve = tokio::spawn(board.serve(dev, motion, sync));
    Rig {
        client: ArrayClient::new(PORT.into(), host),
        board: handle,
        serve,
        cfg,
    }
}

fn level() -> Arc<dyn MotionSource> {
    Arc::new(StaticMotion(TableState::default()))
}

fn rig(cfg: SimBoardConfig) -> Rig {
    rig_with(cfg, level(), SyncLine::new())
}

/// Read until `n` frames have arrived (or the link dies).
async fn collect(client: &mut ArrayClient, n: usize) -> Result<Batch, DeviceError> {
    let mut all = Batch::default();
    while all.frames.len() < n {
        let mut b = Batch::default();
        client.read(&mut b, Duration::from_secs(1)).await?;
        assert!(
            !(b.bytes.is_empty() && b.frames.is_empty()),
            "no data for 1 s after {} frames",
            all.frames.len()
        );
        all.bytes.extend_from_slice(&b.bytes);
        all.frames.extend_from_slice(&b.frames);
    }
    Ok(all)
}

#[tokio::test(start_paused = true)]
async fn handshake_reports_identity_config_and_geometry() {
    let mut r = rig(SimBoardConfig::new(7));
    let id = r.client.identify().await.unwrap();
    assert_eq!(id.serial, "IMU16-7");
    assert_eq!(id.model, "IMUARRAY-16");
    assert_eq!(id.chips, 16);
    assert_eq!(id.part, "ICM20602");
    assert_eq!(r.client.config().await.unwrap(), ArrayConfig::DEFAULT);
    let g = r.client.geometry(16).await.unwrap();
    let reference = BoardGeometry::reference16();
    for (got, want) in g.chips.iter().zip(&reference.chips) {
        assert_eq!(got.index, want.index);
        assert_eq!(got.axes, want.axes);
        // pos_mm carries three decimals: half a micrometre.
        assert!((got.pos_m - want.pos_m).norm() < 1e-6, "{got:?}");
    }
    let up = r.client.ping().await.unwrap();
    let expect = r.board.board_time_us(Instant::now()) / 1000;
    assert!(up <= expect && expect - up < 5, "{up} vs {expect}");
    assert_eq!(r.client.counters().reply_frames, 19);
    assert_eq!(r.client.stats().unexpected_replies, 0);
}

#[tokio::test(start_paused = true)]
async fn ten_seconds_at_200_hz_match_the_truth() {
    let mut r = rig(SimBoardConfig::ideal(11));
    r.client.start().await.unwrap();
    let b = collect(&mut r.client, 2000).await.unwrap();
    let frames = &b.frames[..2000];
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.seq, k as u32);
        assert_eq!(f.chip_ok, 0xFFFF);
        assert_eq!(f.n_chips, 16);
        assert_eq!(f.status, 0, "seq {k}");
        assert_eq!(f.sync_count, 0);
        assert_eq!(f.sync_age_us, u32::MAX);
    }
    // The board clock ticks 5 ms of its own time per frame (drift included).
    let dt = (frames[1999].t_us - frames[0].t_us) as f64 / 1999.0;
    assert!((dt - 5000.0).abs() < 0.01, "{dt}");
    let c = r.client.counters();
    assert_eq!((c.lost_frames, c.crc_failures, c.resyncs), (0, 0, 0));
    // The raw bytes are everything received: the START reply "OK" (10
    // bytes), then the frames of 256 bytes each.
    assert_eq!(c.bytes as usize, b.bytes.len());
    assert_eq!(b.bytes.len(), 10 + 256 * b.frames.len());
    assert_eq!(
        &b.bytes[..8],
        &[0xA5, 0x5A, 0x01, 0x02, 0x02, 0x00, b'O', b'K']
    );

    // Level and still: every chip sees K * (0, 0, g) + b (and K * Earth rate + b).
    let cfg = ArrayConfig::DEFAULT;
    let g = r.cfg.site.gravity_mps2();
    let site = r.cfg.site;
    let m = r.cfg.table.motion(&TableState::default(), &site);
    for (i, truth) in r.board.truths().iter().enumerate() {
        let c_b_c = r.cfg.geometry.chips[i].axes.chip_to_board();
        let (mut a, mut w, mut t) = (Vector3::zeros(), Vector3::zeros(), 0.0);
        for f in frames {
            let p = cfg.to_physical(&f.chips[i]);
            a += c_b_c * p.accel_mps2;
            w += c_b_c * p.gyro_dps;
            t += p.temp_c;
        }
        let n = frames.len() as f64;
        let (a, w, t) = (a / n, w / n, t / n);
        let want_a = truth.accel.apply(&Vector3::new(0.0, 0.0, g));
        let want_w = truth.gyro.apply(&m.omega_ib_b_dps());
        assert!((a - want_a).norm() < 2e-3, "chip {i}: {a:?} vs {want_a:?}");
        assert!((w - want_w).norm() < 6e-3, "chip {i}: {w:?} vs {want_w:?}");
        let want_t = 30.0 + r.board.temp_offsets_c()[i];
        assert!((t - want_t).abs() < 0.05, "chip {i}: {t} vs {want_t}");
    }
}

#[tokio::test(start_paused = true)]
async fn rate_1000_restarts_seq_and_changes_the_period() {
    let mut r = rig(SimBoardConfig::new(3));
    r.client.start().await.unwrap();
    collect(&mut r.client, 50).await.unwrap();
    r.client.stop().await.unwrap();
    // No sample follows the STOP reply.
    let mut before = Batch::default();
    r.client
        .read(&mut before, Duration::from_millis(1))
        .await
        .unwrap();
    let mut after = Batch::default();
    r.client
        .read(&mut after, Duration::from_millis(100))
        .await
        .unwrap();
    assert!(
        after.bytes.is_empty(),
        "{} frames after STOP",
        after.frames.len()
    );

    r.client.set_rate(1000).await.unwrap();
    assert_eq!(r.client.config().await.unwrap().rate_hz, 1000);
    r.client.start().await.unwrap();
    let b = collect(&mut r.client, 1000).await.unwrap();
    assert_eq!(b.frames[0].seq, 0);
    for w in b.frames.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1);
        let dt = w[1].t_us - w[0].t_us;
        assert!((999..=1001).contains(&dt), "{dt}");
    }
    // seq restarted at 0 after the START: that is not a loss.
    assert_eq!(r.client.counters().lost_frames, 0);
    // RANGE changes the scales CONF? reports.
    r.client.stop().await.unwrap();
    r.client.set_range(500, 4).await.unwrap();
    let c = r.client.config().await.unwrap();
    assert_eq!((c.gyro_lsb_per_dps, c.accel_lsb_per_g), (65.5, 8192.0));
    assert_eq!((c.gyro_fs_dps, c.accel_fs_g), (500.0, 4.0));
}

#[tokio::test(start_paused = true)]
async fn errors_follow_the_manual() {
    let mut r = rig(SimBoardConfig::new(5));
    let refused = |e: DeviceError| match e {
        DeviceError::Refused { reason, .. } => {
            // `ERR <code> <MNEMONIC>[ (<detail>)]`
            let mut t = reason.split(' ');
            assert_eq!(t.next(), Some("ERR"), "{reason}");
            let code: u16 = t.next().and_then(|c| c.parse().ok()).expect("code");
            (code, t.next().expect("mnemonic").to_string())
        }
        other => panic!("not a refusal: {other}"),
    };
    let c = &mut r.client;
    assert_eq!(
        refused(c.set_rate(300).await.unwrap_err()),
        (4, "OUT_OF_RANGE".into())
    );
    assert_eq!(
        refused(c.set_range(300, 8).await.unwrap_err()),
        (4, "OUT_OF_RANGE".into())
    );
    assert_eq!(
        refused(c.set_range(2000, 3).await.unwrap_err()),
        (4, "OUT_OF_RANGE".into())
    );
    let e = c.geometry(17).await.unwrap_err();
    assert!(e.to_string().contains("'GEOM? 16'"), "{e}");
    assert_eq!(refused(e), (4, "OUT_OF_RANGE".into()));
    assert_eq!(c.raw_command("FROB").await.unwrap(), "ERR 1 UNKNOWN_CMD");
    assert_eq!(c.raw_command("RATE fast").await.unwrap(), "ERR 2 SYNTAX");
    assert_eq!(c.raw_command("RATE .5").await.unwrap(), "ERR 2 SYNTAX");
    assert_eq!(c.raw_command("RATE").await.unwrap(), "ERR 2 SYNTAX");
    assert_eq!(
        c.raw_command("GEOM? 1.5").await.unwrap(),
        "ERR 4 OUT_OF_RANGE"
    );
    assert_eq!(c.raw_command("ID? now").await.unwrap(), "ERR 2 SYNTAX");
    // 64 bytes are fine (an unknown command), 65 are too long.
    assert_eq!(
        c.raw_command(&"X".repeat(64)).await.unwrap(),
        "ERR 1 UNKNOWN_CMD"
    );
    assert_eq!(
        c.raw_command(&"X".repeat(65)).await.unwrap(),
        "ERR 11 LINE_TOO_LONG"
    );
    // Keywords are case-insensitive; "RATE 200.0" is 200.
    assert_eq!(c.raw_command("rate 200.0").await.unwrap(), "OK");
    assert!(
        c.raw_command("geom? 0")
            .await
            .unwrap()
            .starts_with("OK 0 pos_mm=")
    );
    // CR, LF, CRLF and empty lines.
    assert_eq!(
        c.raw_command("\r\n\nPING\r")
            .await
            .unwrap()
            .split(' ')
            .next(),
        Some("OK")
    );
    assert_eq!(
        c.raw_command("PING").await.unwrap().split(' ').next(),
        Some("OK")
    );
    // While streaming: RATE and RANGE are busy (a bad value is still ERR 4);
    // START again is OK and does not restart seq.
    c.start().await.unwrap();
    assert_eq!(
        refused(c.set_rate(1000).await.unwrap_err()),
        (9, "BUSY".into())
    );
    assert_eq!(
        refused(c.set_range(250, 2).await.unwrap_err()),
        (9, "BUSY".into())
    );
    assert_eq!(
        refused(c.set_rate(7).await.unwrap_err()),
        (4, "OUT_OF_RANGE".into())
    );
    collect(c, 20).await.unwrap();
    c.start().await.unwrap();
    let b = collect(c, 20).await.unwrap();
    assert!(b.frames[0].seq >= 20);
    assert_eq!(c.counters().lost_frames, 0);
    assert_eq!(c.stats().unexpected_replies, 0);
}

#[tokio::test(start_paused = true)]
async fn a_bad_serial_is_a_protocol_error_quoting_it() {
    let mut cfg = SimBoardConfig::new(1);
    cfg.serial = "IMU#16".into();
    let mut r = rig(cfg);
    let e = r.client.identify().await.unwrap_err();
    assert!(matches!(e, DeviceError::Protocol { .. }), "{e}");
    let text = e.to_string();
    assert!(
        text.contains("'IMU#16'") && text.contains(PORT) && text.contains("ID?"),
        "{text}"
    );
}

#[tokio::test(start_paused = true)]
async fn garbage_and_bit_flips_cost_frames_never_data() {
    // Two boards with the same seed produce the same frames; one talks over
    // a noisy link. Every frame that survives must equal the clean one.
    let mut noisy = rig(SimBoardConfig::new(21));
    let mut clean = rig(SimBoardConfig::new(21));
    noisy.client.start().await.unwrap();
    clean.client.start().await.unwrap();
    noisy.board.update_faults(|f| {
        f.garbage_byte_rate = 2e-4;
        f.bit_flip_rate = 1e-4;
    });
    let want = collect(&mut clean.client, 2400).await.unwrap();
    let got = collect(&mut noisy.client, 1900).await.unwrap();
    let mut matched = 0;
    for f in &got.frames {
        let reference = &want.frames[f.seq as usize];
        assert_eq!(f, reference, "seq {}", f.seq);
        matched += 1;
    }
    assert!(matched >= 1900);
    let c = noisy.client.counters();
    let s = noisy.board.stats();
    assert!(s.bit_flips > 10 && s.garbage_bytes > 20, "{s:?}");
    assert!(
        c.crc_failures > 0 && c.resyncs >= s.garbage_bytes,
        "{c:?} {s:?}"
    );
    // Frames hit by a flip are gaps in seq.
    let last = got.frames.last().unwrap().seq as u64;
    assert_eq!(c.lost_frames, last + 1 - got.frames.len() as u64);
    assert!(c.lost_frames > 0);
}

#[tokio::test(start_paused = true)]
async fn dropped_frames_and_fifo_overflow_are_flagged_and_counted() {
    let mut cfg = SimBoardConfig::new(4);
    cfg.faults.drop_bursts = vec![DropBurst {
        at: Duration::from_secs(2),
        frames: 7,
    }];
    cfg.faults.fifo_overflows = vec![Duration::from_secs(3)];
    let mut r = rig(cfg);
    r.client.start().await.unwrap();
    let b = collect(&mut r.client, 900).await.unwrap();
    let c = r.client.counters();
    assert_eq!(c.lost_frames, 7);
    assert_eq!(c.link_drop_flags, 1);
    assert_eq!(c.overflow_flags, 1);
    let gap = b
        .frames
        .windows(2)
        .find(|w| w[1].seq != w[0].seq + 1)
        .unwrap();
    assert_eq!(gap[1].seq - gap[0].seq, 8);
    assert_eq!(
        gap[1].status & frame_status::LINK_DROP,
        frame_status::LINK_DROP
    );
    assert_eq!(r.board.stats().frames_dropped, 7);
    let flagged: Vec<_> = b
        .frames
        .iter()
        .filter(|f| f.status & frame_status::FIFO_OVERFLOW != 0)
        .collect();
    assert_eq!(flagged.len(), 1);
}

#[tokio::test(start_paused = true)]
async fn a_dead_chip_is_flagged_invalid() {
    let mut r = rig(SimBoardConfig::new(6));
    r.client.start().await.unwrap();
    collect(&mut r.client, 10).await.unwrap();
    r.board.update_faults(|f| f.dead_chip = Some(5));
    // Frames already on their way may predate the fault.
    let b = collect(&mut r.client, 50).await.unwrap();
    let f = b.frames.last().unwrap();
    assert!(!f.chip_valid(5) && f.chip_valid(4) && f.chip_valid(6));
    assert_eq!(f.chip_ok, !(1u16 << 5));
    assert_ne!(f.status & frame_status::CHIP_READ_FAIL, 0);
    assert_eq!(f.chips[5], Default::default());
}

/// The table's axis 1 (vertical) turning at a constant rate.
struct Spin {
    t0: Instant,
    rate_dps: f64,
}

impl MotionSource for Spin {
    fn state_at(&self, t: Instant) -> TableState {
        let s = t.saturating_duration_since(self.t0).as_secs_f64();
        TableState {
            pos_deg: [self.rate_dps * s % 360.0, 0.0, 0.0],
            rate_dps: [self.rate_dps, 0.0, 0.0],
            acc_dps2: [0.0; 3],
        }
    }
}

#[tokio::test(start_paused = true)]
async fn a_saturating_chip_hits_the_rails_in_rotation() {
    let mut cfg = SimBoardConfig::new(8);
    cfg.faults.saturating_chip = Some(SaturatingChip {
        chip: 2,
        gyro_gain: 20.0,
    });
    let motion = Arc::new(Spin {
        t0: Instant::now(),
        rate_dps: 200.0,
    });
    let mut r = rig_with(cfg, motion, SyncLine::new());
    r.client.start().await.unwrap();
    let b = collect(&mut r.client, 200).await.unwrap();
    for f in &b.frames {
        assert!(f.chips[2].saturated(), "{:?}", f.chips[2]);
        for i in (0..16).filter(|i| *i != 2) {
            assert!(!f.chips[i].saturated());
        }
    }
    // The healthy chips see the rotation: 200 deg/s about board z.
    let cfg = ArrayConfig::DEFAULT;
    let z = cfg.to_physical(&b.frames[100].chips[0]).gyro_dps.z;
    assert!((z - 200.0).abs() < 5.0, "{z}");
}

#[tokio::test(start_paused = true)]
async fn sync_pulses_place_the_mark_on_the_board_clock() {
    let sync = SyncLine::new();
    let mut r = rig_with(SimBoardConfig::new(9), level(), sync.clone());
    r.client.start().await.unwrap();
    collect(&mut r.client, 100).await.unwrap();
    let t_mark = Instant::now() + Duration::from_micros(1_234_567);
    sync.pulse(t_mark);
    let b = collect(&mut r.client, 400).await.unwrap();
    let first = b.frames.iter().find(|f| f.sync_count == 1).unwrap();
    assert_ne!(first.status & frame_status::SYNC_IN, 0);
    let mark_us = first.t_us - first.sync_age_us as u64;
    let want = r.board.board_time_us(t_mark);
    assert!(mark_us.abs_diff(want) <= 1, "{mark_us} vs {want}");
    let later: Vec<_> = b.frames.iter().filter(|f| f.sync_count == 1).collect();
    assert!(later.len() > 10);
    assert!(
        later[1..]
            .iter()
            .all(|f| f.status & frame_status::SYNC_IN == 0)
    );
}

#[tokio::test(start_paused = true)]
async fn refused_late_and_missing_replies() {
    let mut cfg = SimBoardConfig::new(10);
    cfg.faults.refuse = Some(RefuseCommand {
        keyword: "start".into(),
        code: 9,
        mnemonic: "BUSY".into(),
    });
    let mut r = rig(cfg);
    let e = r.client.start().await.unwrap_err();
    match &e {
        DeviceError::Refused {
            port,
            command,
            reason,
        } => {
            assert_eq!((port.as_str(), command.as_str()), (PORT, "START"));
            assert_eq!(reason, "ERR 9 BUSY");
        }
        other => panic!("{other}"),
    }
    assert_eq!(e.to_string(), "sim:array0: 'START' refused: ERR 9 BUSY");

    // A reply 400 ms late: the command times out, the late reply is counted
    // as unexpected and not taken for the next command's.
    r.board.update_faults(|f| {
        f.refuse = None;
        f.late_reply = Some(LateReply {
            keyword: "CONF?".into(),
            delay: Duration::from_millis(400),
        });
    });
    let t0 = Instant::now();
    let e = r.client.config().await.unwrap_err();
    assert_eq!(
        e,
        DeviceError::Timeout {
            port: PORT.into(),
            command: "CONF?".into(),
            timeout_ms: 250
        }
    );
    assert_eq!(Instant::now() - t0, Duration::from_millis(250));
    let id = r.client.identify().await.unwrap();
    assert_eq!(id.serial, "IMU16-10");
    assert!(Instant::now() - t0 >= Duration::from_millis(250) + LATE_REPLY_GRACE);
    let s = r.client.stats();
    assert_eq!(s.unexpected_replies, 1);
    assert!(s.recent_unexpected[0].starts_with("OK rate=200"), "{s:?}");

    // A reply that never comes.
    r.board
        .update_faults(|f| f.missing_reply = Some("PING".into()));
    let e = r.client.ping().await.unwrap_err();
    assert!(matches!(e, DeviceError::Timeout { ref command, .. } if command == "PING"));
    r.board.update_faults(|f| f.missing_reply = None);
    r.client.ping().await.unwrap();
    assert_eq!(r.client.stats().unexpected_replies, 1);
}

#[tokio::test(start_paused = true)]
async fn a_hang_up_is_link_lost() {
    let mut cfg = SimBoardConfig::new(12);
    cfg.faults.hang_up_at = Some(Duration::from_secs(3));
    let mut r = rig(cfg);
    r.client.start().await.unwrap();
    let e = collect(&mut r.client, 100_000).await.unwrap_err();
    assert!(e.is_link_lost(), "{e}");
    assert!(e.to_string().contains(PORT), "{e}");
    // Every later call says the same at once, without waiting.
    let t0 = Instant::now();
    assert!(r.client.identify().await.unwrap_err().is_link_lost());
    let mut b = Batch::default();
    assert!(
        r.client
            .read(&mut b, Duration::from_secs(5))
            .await
            .unwrap_err()
            .is_link_lost()
    );
    assert_eq!(Instant::now(), t0);
    assert_eq!(r.serve.await.unwrap().unwrap(), ServeEnd::HungUp);
    let frames = r.client.counters().sample_frames;
    // About 3 s of 200 Hz (the board powered on with the rig).
    assert!((590..=600).contains(&frames), "{frames}");
}

#[tokio::test(start_paused = true)]
async fn the_board_stops_when_the_host_closes() {
    let mut r = rig(SimBoardConfig::new(13));
    r.client.start().await.unwrap();
    collect(&mut r.client, 10).await.unwrap();
    drop(r.client);
    let end = tokio::time::timeout(Duration::from_secs(1), r.serve)
        .await
        .expect("the board noticed the close")
        .unwrap()
        .unwrap();
    assert_eq!(end, ServeEnd::HostClosed);
}

#[tokio::test(start_paused = true)]
async fn faults_are_deterministic_per_seed() {
    let faults = SimBoardFaults {
        bit_flip_rate: 3e-4,
        ..Default::default()
    };
    let mut counters = Vec::new();
    for _ in 0..2 {
        let mut cfg = SimBoardConfig::new(33);
        cfg.faults = faults.clone();
        let mut r = rig(cfg);
        r.client.start().await.ok();
        let _ = collect(&mut r.client, 300).await;
        counters.push(r.board.stats().bit_flips);
    }
    assert_eq!(counters[0], counters[1]);
    assert!(counters[0] > 0);
}

#[tokio::test(start_paused = true)]
async fn a_board_keeps_its_state_across_sessions() {
    let mut board = SimBoard::new(SimBoardConfig::new(14));
    let handle = board.handle();
    for session in 0..2 {
        let (host, dev) = tokio::io::duplex(64 * 1024);
        let mut client = ArrayClient::new(PORT.into(), host);
        let served = async {
            let end = board.serve_session(dev, level(), SyncLine::new()).await;
            assert_eq!(end.unwrap(), ServeEnd::HostClosed);
        };
        let host_side = async move {
            if session == 0 {
                client.set_rate(1000).await.unwrap();
                client.start().await.unwrap();
                collect(&mut client, 10).await.unwrap();
            } else {
                // The rate stuck; streaming stopped with the last session.
                assert_eq!(client.config().await.unwrap().rate_hz, 1000);
                let mut b = Batch::default();
                client
                    .read(&mut b, Duration::from_millis(50))
                    .await
                    .unwrap();
                assert!(b.frames.is_empty());
                client.start().await.unwrap();
                let b = collect(&mut client, 5).await.unwrap();
                assert_eq!(b.frames[0].seq, 0);
            }
            drop(client);
        };
        tokio::join!(served, host_side);
    }
    assert!(handle.stats().frames_sent >= 15);
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    /// Random text, or a real keyword (any case) with arguments that look
    /// like numbers more often than not.
    fn line() -> impl Strategy<Value = String> {
        let keyword = prop_oneof![
            Just("ID?"),
            Just("CONF?"),
            Just("GEOM?"),
            Just("RATE"),
            Just("RANGE"),
            Just("START"),
            Just("STOP"),
            Just("PING"),
            Just("rate"),
            Just("Geom?"),
        ];
        let arg = prop_oneof![
            "[+-]?[0-9]{1,4}(\\.[0-9]{1,2})?",
            Just("200".to_string()),
            Just("1000".to_string()),
            Just("16".to_string()),
            Just("2000".to_string()),
            Just("8".to_string()),
            "[ -~]{0,6}",
        ];
        prop_oneof![
            1 => "[ -~]{0,80}",
            3 => (keyword, proptest::collection::vec(arg, 0..3))
                .prop_map(|(k, a)| format!("{k} {}", a.join(" "))),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(60))]

        /// Any printable line gets exactly one reply, `OK...` or one of the
        /// manual's errors, and the board keeps answering.
        #[test]
        fn every_line_gets_one_well_formed_reply(
            lines in proptest::collection::vec(line(), 1..8)
        ) {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_time()
                .start_paused(true)
                .build()
                .unwrap();
            rt.block_on(async {
                let mut r = rig(SimBoardConfig::new(2));
                for line in lines.iter().filter(|l| !l.trim().is_empty()) {
                    let reply = r.client.raw_command(line).await.unwrap();
                    let ok = reply == "OK" || reply.starts_with("OK ");
                    let err = ["ERR 1 UNKNOWN_CMD", "ERR 2 SYNTAX", "ERR 4 OUT_OF_RANGE",
                        "ERR 9 BUSY", "ERR 11 LINE_TOO_LONG"].contains(&reply.as_str());
                    assert!(ok || err, "'{line}' -> '{reply}'");
                    if line.len() > 64 {
                        assert_eq!(reply, "ERR 11 LINE_TOO_LONG", "'{line}'");
                    }
                }
                r.client.ping().await.unwrap();
                assert_eq!(r.client.stats().unexpected_replies, 0);
            });
        }
    }
}
