//! A device on the wrong port: each client, facing the other kind of device,
//! says what it found there instead of a bare timeout.

use drivers::array::client::ArrayClient;
use drivers::array::sim::{SimBoard, SimBoardConfig};
use drivers::sim::{StaticMotion, SyncLine};
use drivers::transport::diagnose_other_device;
use drivers::turntable::{ClientOptions, Rtc3Client, SimConfig, SimTable};
use procedures::device::{ArraySource, DeviceError, Turntable};
use procedures::kinematics::TableState;
use std::sync::Arc;

#[tokio::test(start_paused = true)]
async fn the_turntable_client_on_a_board_s_port_says_so() {
    let (host, dev) = tokio::io::duplex(64 * 1024);
    let board = SimBoard::new(SimBoardConfig::new(3));
    let _serve = tokio::spawn(board.serve(
        dev,
        Arc::new(StaticMotion(TableState::default())),
        SyncLine::new(),
    ));
    let mut table = Rtc3Client::new("/dev/ttyACM0".into(), host, ClientOptions::default());
    let e = table.connect().await.unwrap_err();
    assert!(matches!(e, DeviceError::WrongDevice { .. }), "{e:?}");
    let text = e.to_string();
    assert!(
        text.starts_with("/dev/ttyACM0: no reply to 'HELLO 1'")
            && text.contains("A5 5A")
            && text.contains("a board's port"),
        "{text}"
    );
    // What to do next (check /dev/serial/by-id) is the station's hint.
    assert!(matches!(e, DeviceError::WrongDevice { .. }), "{e:?}");
}

#[tokio::test(start_paused = true)]
async fn the_array_client_on_the_turntable_s_port_says_so() {
    let (host, dev) = tokio::io::duplex(8192);
    let table = SimTable::new(SimConfig::standard());
    let _serve = table.spawn(dev);
    let mut board = ArrayClient::new("/dev/ttyUSB0".into(), host);
    let e = board.identify().await.unwrap_err();
    assert!(matches!(e, DeviceError::WrongDevice { .. }), "{e:?}");
    let text = e.to_string();
    assert!(
        text.starts_with("/dev/ttyUSB0: no reply to 'ID?'")
            && text.contains("ERR")
            && text.contains("the turntable's port"),
        "{text}"
    );
}

#[test]
fn what_the_first_bytes_say() {
    // Silence is a plain timeout.
    assert_eq!(diagnose_other_device(b"", false), None);
    // Text lines are the turntable's own protocol: no diagnosis for it.
    assert_eq!(diagnose_other_device(b"OK RTC-3\r\n", true), None);
    let t = diagnose_other_device(b"ERR 1 UNKNOWN_CMD\r\n", false).unwrap();
    assert!(t.contains("'ERR 1 UNKNOWN_CMD'"), "{t}");
    let b = diagnose_other_device(&[0x00, 0xA5, 0x5A, 0x01], true).unwrap();
    assert!(b.contains("00 A5 5A 01") && b.contains("board"), "{b}");
    // Noise (a wrong baud rate) is neither.
    let n = diagnose_other_device(&[0xF0, 0x0F, 0xE3, 0x80], true).unwrap();
    assert!(n.contains("baud rate") && n.contains("F0 0F E3 80"), "{n}");
}
