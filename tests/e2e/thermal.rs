//! The executor on a thermal plan against the real drivers and the
//! simulators, in-process on the paused clock: the RTC-3 client and its
//! simulated table, the P300 client and its simulated chamber, and a
//! simulated board whose chips take the chamber's board temperature, read
//! through the array client (the soak is judged from those frames). A
//! point is reached, soaked and calibrated; a chamber alarm in a soak
//! leaves the table stopped and disarmed and the chamber safe.
//!
//! (`station run --thermal` is not wired yet: these drive the core's
//! executor directly.)

use drivers::array::client::ArrayClient;
use drivers::array::sim::{SimBoard, SimBoardConfig};
use drivers::chamber::{P300Client, P300Config, P300Handle, P300Options, P300Sim, alarm_code};
use drivers::sim::SyncLine;
use drivers::turntable::client::{ClientOptions, Rtc3Client};
use drivers::turntable::controller::SimConfig;
use drivers::turntable::sim::SimTable;
use procedures::device::{
    ArrayConfig, ArraySource, Batch, ChipThermometer, DeviceError, Turntable,
};
use procedures::exec::{ExecError, ExecOptions, Executor, Quality, StepSink, ThermalRig};
use procedures::plan::thermal::{ChamberLimits, Soak, ThermalPlan, point_spans};
use procedures::plan::{Plan, PlanLimits, Step};
use procedures::timeline::StepRecord;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// The latest chip temperatures from the board's frames.
#[derive(Default)]
struct Frames(Mutex<Option<Vec<f64>>>);
impl ChipThermometer for Frames {
    fn chip_temps_c(&self) -> Option<Vec<f64>> {
        self.0.lock().unwrap().clone()
    }
}

struct Accept(Vec<StepRecord>);
#[async_trait::async_trait]
impl StepSink for Accept {
    async fn step_done(&mut self, r: &StepRecord) -> Result<Quality, ExecError> {
        self.0.push(r.clone());
        Ok(Quality::Accept)
    }
}

/// A small chamber with a light board (so that a soak takes minutes of
/// simulated time, not hours: the simulated chips cost their 1 kHz samples).
fn fast_chamber() -> P300Config {
    P300Config {
        air_tau_s: 30.0,
        heat_c_per_min: 10.0,
        cool_c_per_min: 8.0,
        board_tau_s: 90.0,
        ..P300Config::standard()
    }
}

struct Rig {
    table: Rtc3Client,
    chamber: P300Client,
    chamber_sim: P300Handle,
    frames: Arc<Frames>,
}

async fn rig(chamber_cfg: P300Config) -> Rig {
    let sync = SyncLine::new();
    let table_sim = SimTable::with_sync(SimConfig::rtc3(2), sync.clone());
    let (host, dev) = tokio::io::duplex(1 << 16);
    table_sim.spawn(dev);
    let table = Rtc3Client::new("sim:turntable".into(), host, ClientOptions::default());
    let sim = P300Sim::new(chamber_cfg);
    let chamber_sim = sim.handle();
    let (host, dev) = tokio::io::duplex(1 << 16);
    sim.spawn(dev);
    let chamber = P300Client::new("sim:chamber".into(), host, P300Options::default());
    let mut board_cfg = SimBoardConfig::new(5);
    board_cfg.external_temp = Some(chamber_sim.board_temperature());
    let board = SimBoard::new(board_cfg);
    let (host, dev) = tokio::io::duplex(1 << 20);
    let motion = table_sim.motion();
    tokio::spawn(async move {
        let _ = board.serve(dev, motion, sync).await;
    });
    let mut array = ArrayClient::new("sim:array1".into(), host);
    array.start().await.unwrap();
    let frames = Arc::new(Frames::default());
    let f2 = frames.clone();
    tokio::spawn(async move {
        let conf = ArrayConfig::DEFAULT;
        let mut b = Batch::default();
        loop {
            b.clear();
            if array.read(&mut b, Duration::from_secs(1)).await.is_err() {
                return;
            }
            if let Some(f) = b.frames.last() {
                let t: Vec<f64> = (0..f.n_chips as usize)
                    .map(|i| conf.to_physical(&f.chips[i]).temp_c)
                    .collect();
                *f2.0.lock().unwrap() = Some(t);
            }
        }
    });
    Rig {
        table,
        chamber,
        chamber_sim,
        frames,
    }
}

fn steps() -> Vec<Step> {
    ThermalPlan {
        points_c: vec![30.0, 40.0],
        ..ThermalPlan::quick()
    }
    .resolve(
        &Plan::quick(),
        &procedures::kinematics::TableGeometry::standard(2),
        &PlanLimits {
            table: None,
            gyro_fs_dps: 2000.0,
        },
        &ChamberLimits {
            min_c: -20.0,
            max_c: 70.0,
            max_ramp_c_per_min: 3.0,
            start_c: 23.0,
        },
        &Soak {
            band_c: 0.3,
            stable_s: 60.0,
            timeout_s: 1800.0,
        },
    )
    .unwrap()
}

#[tokio::test(start_paused = true)]
async fn a_point_is_ramped_to_soaked_on_the_frames_and_calibrated_with_the_real_drivers() {
    let mut r = rig(fast_chamber()).await;
    r.table.connect().await.unwrap();
    use procedures::device::Chamber;
    r.chamber.connect().await.unwrap();
    let steps = steps();
    let first = &point_spans(&steps)[0];
    let todo: Vec<usize> = (first.chamber_step..first.steps.end).collect();
    let (tx, _rx) = mpsc::channel(1 << 16);
    let mut sink = Accept(Vec::new());
    let (res, table_safe) = {
        let mut exec = Executor::new(
            &mut r.table,
            2,
            tx,
            CancellationToken::new(),
            ExecOptions::default(),
        )
        .with_chamber(ThermalRig {
            chamber: &mut r.chamber,
            thermometer: r.frames.clone(),
            safe_setpoint_c: None,
        });
        let res = exec.run_steps(&steps, &todo, 1, &mut sink).await;
        (res, exec.table_made_safe())
    };
    res.unwrap();
    assert_eq!(table_safe, Some(true));
    assert_eq!(sink.0.len(), todo.len());
    // The chips soaked at the point: the board within a few tenths of its
    // steady state (the air at 30 degC, the board 1.5 above it), and what
    // the frames said is what the chamber's board is.
    let board = r.chamber_sim.board_c();
    assert!((board - 31.5).abs() < 0.6, "board {board}");
    let chips = r.frames.chip_temps_c().unwrap();
    let mean = chips.iter().sum::<f64>() / chips.len() as f64;
    assert!((mean - board).abs() < 0.5, "chips {mean} board {board}");
    // A success leaves the chamber holding the point for the next part.
    assert!(!r.chamber_sim.safe());
    assert!(!r.table.state().await.unwrap().armed());
}

#[tokio::test(start_paused = true)]
async fn a_chamber_alarm_in_a_soak_leaves_the_table_disarmed_and_the_chamber_safe() {
    let mut cfg = fast_chamber();
    // Four minutes in: the chamber is ramping to the first point.
    cfg.faults.alarms = vec![(240_000, alarm_code::EQUIPMENT)];
    let mut r = rig(cfg).await;
    r.table.connect().await.unwrap();
    use procedures::device::Chamber;
    r.chamber.connect().await.unwrap();
    let steps = steps();
    let todo: Vec<usize> = (0..steps.len()).collect();
    let (tx, _rx) = mpsc::channel(1 << 16);
    let mut sink = Accept(Vec::new());
    let (res, table_safe, chamber_safe) = {
        let mut exec = Executor::new(
            &mut r.table,
            2,
            tx,
            CancellationToken::new(),
            ExecOptions::default(),
        )
        .with_chamber(ThermalRig {
            chamber: &mut r.chamber,
            thermometer: r.frames.clone(),
            safe_setpoint_c: Some(23.0),
        });
        let res = exec.run_steps(&steps, &todo, 1, &mut sink).await;
        (res, exec.table_made_safe(), exec.chamber_made_safe())
    };
    let e = res.unwrap_err();
    assert!(
        matches!(&e, ExecError::Device { source: DeviceError::ChamberAlarm { .. }, step } if step.starts_with("T1/2")),
        "{e}"
    );
    assert!(e.to_string().contains("alarm 6: equipment fault"), "{e}");
    assert_eq!((table_safe, chamber_safe), (Some(true), Some(true)));
    assert!(!r.table.state().await.unwrap().armed());
    // The safe set point cannot be held with the alarm active: standby.
    assert!(r.chamber_sim.safe());
    assert_eq!(r.chamber_sim.mode(), drivers::chamber::Mode::Standby);
    assert!(sink.0.is_empty(), "nothing recorded: the soak never ended");
}
