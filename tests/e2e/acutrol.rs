//! Whole calibrations on the simulated ACUTROL3000 (`turntable.model =
//! "acutrol3000"`): the same station, plan and checks as on the RTC-3, the
//! table driven in ACL, the boards' SYNC IN wired to its PROG_OUT output.

use crate::support::*;
use station::config::TableModel;
use std::sync::{Arc, Mutex};

fn acutrol_config(quick: bool) -> station::config::StationConfig {
    let mut cfg = base_config(quick);
    cfg.turntable.model = TableModel::Acutrol3000;
    cfg
}

type Handle = Arc<Mutex<Option<drivers::acutrol::AcutrolHandle>>>;

fn keep(h: &Handle) -> impl FnOnce(&station::rig::SimRig, station::engine::StopControl) -> Option<tokio::task::JoinHandle<()>> {
    let h = h.clone();
    move |rig, _| {
        *h.lock().unwrap() = Some(rig.acutrol.clone().expect("an ACUTROL rig"));
        None
    }
}

#[test]
fn quick_plan_on_the_acutrol3000_matches_truth() {
    let h: Handle = Default::default();
    let run = run_sim(acutrol_config(true), spec(1, &[]), keep(&h));
    let res = run.results();
    assert!(
        res.all_pass(),
        "verdict: {:#?}",
        res.boards.iter().map(|b| (&b.serial, &b.failures)).collect::<Vec<_>>()
    );
    let table = h.lock().unwrap().clone().unwrap();
    assert!(table.safe(), "table left moving or with an interlock closed");
    for (b, serial) in run.serials.iter().enumerate() {
        let file = load_latest(run.out.path(), serial);
        let (z, what) = worst_sigma(&file, &run.truths[b]);
        assert!(z < 4.0, "board {serial}: {what} is {z:.2} sigma from truth");
    }
}

#[test]
fn a_drive_fault_on_the_acutrol3000_stops_the_run_safely() {
    let h: Handle = Default::default();
    let run = run_sim(
        acutrol_config(true),
        spec(1, &["table-fault-after=200"]),
        keep(&h),
    );
    let e = run.error_text();
    assert!(e.contains("fault"), "{e}");
    let table = h.lock().unwrap().clone().unwrap();
    assert!(table.safe(), "table left moving or with an interlock closed");
}
