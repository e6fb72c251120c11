//! The RTC-3 client over REAL pseudo-terminals, in real time: the slave is
//! opened with the same `open_serial` production uses, the simulator serves
//! the master side. Each test takes a few seconds at most.

use drivers::transport::{SerialLink, open_serial, pty_pair};
use drivers::turntable::controller::fault_bit;
use drivers::turntable::protocol::stat;
use drivers::turntable::{
    ClientOptions, FaultPlan, FaultWhen, Rtc3Client, ServeEnd, SimConfig, SimHandle, SimTable,
};
use procedures::device::{AxisMode, DeviceError, TableEvent, TableFault, Turntable};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

struct PtyRig {
    client: Rtc3Client,
    sim: SimHandle,
    serve: tokio::task::JoinHandle<std::io::Result<ServeEnd>>,
    path: String,
}

fn pty_rig(opts: ClientOptions) -> PtyRig {
    let (master, path) = pty_pair().expect("pseudo-terminal");
    let table = SimTable::new(SimConfig::standard());
    let serve = table.spawn(master);
    let link = open_serial(&path, 115_200).expect("open the pty slave");
    PtyRig {
        client: Rtc3Client::new(path.clone(), link, opts),
        sim: table.handle(),
        serve,
        path,
    }
}

/// CPU time of this process, s (user + system).
fn cpu_s() -> f64 {
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage fills the struct we own.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn handshake_and_a_1440_deg_rotation() {
    let mut r = pty_rig(ClientOptions::default());
    let info = r.client.connect().await.unwrap();
    assert_eq!(info.axes.len(), 2);
    assert!(info.identity.starts_with("RTC,RTC-3,"));
    r.client.arm_all().await.unwrap();
    r.client.set_mode(1, AxisMode::Pos).await.unwrap();
    // Four turns at the table's top rate, in real time: 2 s of ramps and
    // 2.6 s at 400 deg/s, with the keep-alive feeding the watchdog throughout.
    r.client.set_profile(1, 400.0, 200.0).await.unwrap();
    r.client.move_rel(1, 1440.0).await.unwrap();
    r.client
        .wait_done(1, Duration::from_secs(10))
        .await
        .unwrap();
    let s = r.client.status().await.unwrap();
    assert_eq!(s.axes[0].pos_deg, 1440.0);
    assert!(s.axes[0].stat & stat::IN_POSITION != 0 && !s.any(stat::WDOG_TRIPPED));
    let m = r.client.mark().await.unwrap();
    assert_eq!(m.no, 1);
    let pulses = r.sim.sync_line().pulses_between(
        r.sim.power_up(),
        r.sim.power_up() + Duration::from_secs(3600),
    );
    assert_eq!(
        pulses,
        vec![r.sim.power_up() + Duration::from_millis(m.t_ms)]
    );
    r.client.make_safe(false).await.unwrap();
    assert!(!r.sim.status().any(stat::ARMED));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fault_mid_rotation_over_a_pty() {
    let mut r = pty_rig(ClientOptions::default());
    r.client.connect().await.unwrap();
    r.client.arm_all().await.unwrap();
    r.client.set_mode(1, AxisMode::Pos).await.unwrap();
    r.client.set_profile(1, 90.0, 200.0).await.unwrap();
    r.sim.schedule_fault(FaultPlan {
        axis: 1,
        bit: fault_bit::OVERTEMP,
        when: FaultWhen::AfterDeg(90.0),
    });
    let mut events = r.client.subscribe();
    r.client.move_rel(1, 360.0).await.unwrap();
    let e = r
        .client
        .wait_done(1, Duration::from_secs(5))
        .await
        .unwrap_err();
    assert!(
        matches!(&e, DeviceError::Fault { axis: 1, faults, detail, .. } if faults == &[TableFault::OverTemperature] && detail == "FAULT=0x0080 (OVERTEMP)"),
        "{e}"
    );
    let ev = events.recv().await.unwrap();
    assert_eq!(
        ev,
        TableEvent::Fault {
            axis: 1,
            faults: vec![TableFault::OverTemperature],
            detail: "FAULT=0x0080 (OVERTEMP)".into(),
        }
    );
    // On the abort ramp: 90 deg/s stops within 0.45 s, 20.25 deg further.
    tokio::time::sleep(Duration::from_millis(600)).await;
    let s = r.client.status().await.unwrap();
    assert!(!s.any(stat::ARMED) && !s.any(stat::MOVING));
    assert!(
        (s.axes[0].pos_deg - 110.25).abs() < 1e-3,
        "{}",
        s.axes[0].pos_deg
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unplugging_is_link_lost_without_spinning() {
    let mut r = pty_rig(ClientOptions::default());
    r.client.connect().await.unwrap();
    r.client.arm_all().await.unwrap();
    // Close the master side: the simulator hangs up.
    r.sim.hang_up();
    let end = tokio::time::timeout(Duration::from_secs(2), &mut r.serve)
        .await
        .expect("the simulator stops serving")
        .unwrap()
        .unwrap();
    assert_eq!(end, ServeEnd::HungUp);
    let cpu0 = cpu_s();
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let e = r.client.status().await.unwrap_err();
    let DeviceError::LinkLost { port, reason } = &e else {
        panic!("{e}")
    };
    assert_eq!(port, &r.path);
    assert!(reason.contains("hang-up"), "{reason}");
    // Nothing busy-loops on the dead port (the whole test process, 1 s).
    let cpu = cpu_s() - cpu0;
    assert!(cpu < 0.5, "{cpu} s of CPU in 1 s after the hang-up");
    assert!(r.client.arm_all().await.unwrap_err().is_link_lost());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watchdog_trips_when_the_host_stops_feeding() {
    let opts = ClientOptions {
        watchdog_ms: 300,
        keepalive: false,
        ..Default::default()
    };
    let mut r = pty_rig(opts);
    r.client.connect().await.unwrap();
    let mut events = r.client.subscribe();
    r.client.arm_all().await.unwrap();
    let ev = tokio::time::timeout(Duration::from_secs(3), events.recv())
        .await
        .expect("! WDOG within 3 s")
        .unwrap();
    assert_eq!(ev, TableEvent::Watchdog);
    let s = r.client.status().await.unwrap();
    assert!(s.any(stat::WDOG_TRIPPED) && !s.any(stat::ARMED));
    let e = r.client.arm_all().await.unwrap_err();
    assert!(
        matches!(e, DeviceError::Refused { ref reason, .. } if reason.starts_with("ERR 7 ")),
        "{e}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_same_client_keeps_the_table_fed_over_a_pty() {
    let mut r = pty_rig(ClientOptions {
        watchdog_ms: 200,
        ..Default::default()
    });
    r.client.connect().await.unwrap();
    r.client.arm_all().await.unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let s = r.client.status().await.unwrap();
    assert!(s.any(stat::ARMED) && !s.any(stat::WDOG_TRIPPED));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_open_is_busy_and_closing_frees_the_port() {
    let (master, path) = pty_pair().unwrap();
    let first = open_serial(&path, 115_200).unwrap();
    let e = open_serial(&path, 115_200).unwrap_err();
    assert_eq!(e, DeviceError::PortBusy { port: path.clone() });
    drop(first);
    // The pump threads let go of the port within their poll period.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut again: SerialLink = open_serial(&path, 9600).unwrap();
    // Raw bytes both ways through the bridge.
    let mut master = master;
    again.write_all(b"PING\n").await.unwrap();
    let mut buf = [0u8; 16];
    let n = tokio::time::timeout(Duration::from_secs(2), master.read(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(&buf[..n], b"PING\n");
    master.write_all(b"OK 1\r\n").await.unwrap();
    let n = tokio::time::timeout(Duration::from_secs(2), again.read(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(&buf[..n], b"OK 1\r\n");
    assert!(again.lost_reason().is_none());
}
