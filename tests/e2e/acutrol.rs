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

fn keep(
    h: &Handle,
) -> impl FnOnce(
    &station::devices::rig::SimRig,
    station::session::engine::StopControl,
) -> Option<tokio::task::JoinHandle<()>> {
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
        res.boards
            .iter()
            .map(|b| (&b.serial, &b.failures))
            .collect::<Vec<_>>()
    );
    let table = h.lock().unwrap().clone().unwrap();
    assert!(
        table.safe(),
        "table left moving or with an interlock closed"
    );
    // The same rig on the RTC-3: the estimates agree with truth alike (the
    // quick plan is short: some 400 estimates per board, the worst near 4
    // sigma on either make).
    let rtc3 = run_sim(base_config(true), spec(1, &[]), |_, _| None);
    assert!(rtc3.results().all_pass());
    for (b, serial) in run.serials.iter().enumerate() {
        let file = load_latest(run.out.path(), serial);
        let (z, what) = worst_sigma(&file, &run.truths[b]);
        let (z3, what3) = worst_sigma(&load_latest(rtc3.out.path(), serial), &rtc3.truths[b]);
        eprintln!("worst |z|: ACUTROL3000 {z:.2} ({what}), RTC-3 {z3:.2} ({what3})");
        assert!(
            z < 4.5 && z < z3 + 0.5,
            "board {serial}: {what} is {z:.2} sigma from truth (RTC-3: {z3:.2}, {what3})"
        );
    }
}

fn parse(turntable: &str) -> Result<station::config::StationConfig, String> {
    let text = format!("config_version = 1\n[turntable]\n{turntable}\n");
    let cfg: station::config::StationConfig =
        station::config::parse_toml(&text, "station.toml").map_err(|e| e.to_string())?;
    cfg.validate()?;
    Ok(cfg)
}

#[test]
fn the_configuration_names_the_make() {
    // Today's files keep working: the model defaults to the RTC-3.
    assert_eq!(
        parse("port = \"/dev/ttyUSB1\"").unwrap().turntable.model,
        TableModel::Rtc3
    );
    let c = parse("model = \"acutrol3000\"\nhost = \"192.168.53.1:9878\"").unwrap();
    assert_eq!(c.turntable.model, TableModel::Acutrol3000);
    assert_eq!(c.turntable.host.as_deref(), Some("192.168.53.1:9878"));
    // Unknown makes are refused with the list of known ones, naming the line.
    let e = parse("model = \"acutrol2000\"").unwrap_err();
    assert!(
        e.contains("station.toml' line 3") && e.contains("rtc3") && e.contains("acutrol3000"),
        "{e}"
    );
    // An RTC-3 has no Ethernet.
    let e = parse("host = \"10.0.0.1\"").unwrap_err();
    assert!(
        e.contains("turntable.host") && e.contains("acutrol3000"),
        "{e}"
    );
    // The RTC-3's baud rule does not apply to an ACUTROL's RS-232 converter.
    assert!(parse("model = \"acutrol3000\"\nbaud = 38400").is_ok());
}
