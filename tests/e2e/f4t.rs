//! The Watlow F4T on the simulated rig: `station run --sim --thermal
//! --quick` with `[chamber] make = "f4t"` drives the in-process F4T
//! simulator over its Modbus registers to a verdict, and an open door on
//! its `door_input` stops the run with the table stopped and the chamber
//! safe.

use crate::support::{base_config, run_sim, spec};
use station::config::{ChamberConfig, ChamberMake, DoorInput, StationConfig};

/// The `--sim --thermal --quick` configuration with an F4T chamber (its
/// door switch on module 2, point 1) and the small chamber.
fn f4t_quick() -> StationConfig {
    let mut cfg = base_config(true);
    cfg.chamber = Some(ChamberConfig {
        max_ramp_c_per_min: 3.0,
        door_input: Some(DoorInput {
            module: 2,
            point: 1,
        }),
        ..ChamberConfig::simulated(ChamberMake::F4t, "192.168.53.30")
    });
    station::commands::run::thermal_config(&mut cfg, true, true);
    cfg
}

#[test]
fn a_quick_thermal_run_with_the_f4t_passes_on_the_simulated_rig() {
    let run = run_sim(f4t_quick(), spec(1, &["chamber=small"]), |_, _| None);
    let r = run.results();
    assert!(r.all_pass(), "{:?}", r.boards[0].failures);
    assert!(run.table_safe);
    let ch = run.chamber.as_ref().expect("a chamber");
    let f4t = ch.f4t().expect("the rig's chamber is the F4T");
    assert!(f4t.safe(), "chamber left controlling");
    let file = crate::support::load_latest(run.out.path(), &run.serials[0]);
    assert!(file.is_thermal(), "schema {}", file.schema_version);
}

#[test]
fn an_open_door_on_the_f4t_stops_the_run_with_the_table_stopped_and_the_chamber_safe() {
    // The door opens 4 minutes in (the first point's ramp or soak) for an hour.
    let run = run_sim(
        f4t_quick(),
        spec(1, &["chamber=small", "chamber-door@240:3600"]),
        |_, _| None,
    );
    let e = run.error_text();
    assert!(e.contains("sim:chamber: the chamber door is open"), "{e}");
    assert!(e.contains("the chamber is in its safe state"), "{e}");
    assert!(run.table_safe, "table left moving");
    let ch = run.chamber.as_ref().unwrap();
    assert!(ch.safe(), "chamber left controlling");
    assert!(ch.f4t().unwrap().with(|c| c.door_is_open()));
}

#[test]
fn a_door_fault_without_a_door_input_is_refused_naming_the_field() {
    let mut cfg = f4t_quick();
    cfg.chamber.as_mut().unwrap().door_input = None;
    let spec = spec(1, &["chamber=small", "chamber-door@240:60"]);
    station::devices::rig::sim_config_spec(&mut cfg, &spec).unwrap();
    let e = station::devices::rig::sim_parts(&spec, &cfg)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("set [chamber] door_input"), "{e}");
}
