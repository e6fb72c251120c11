//! The configuration read whole: the `[chamber]` section with its defaults
//! and bad values, and the thermal plan checked against it.

use super::*;

fn with(chamber: &str) -> Result<StationConfig, String> {
    let text = format!("{DEFAULT_TOML}\n{chamber}");
    let cfg: StationConfig = parse_toml(&text, "station.toml").map_err(|e| e.text.clone())?;
    cfg.validate()?;
    Ok(cfg)
}

#[test]
fn a_chamber_section_with_its_defaults() {
    let cfg = with("[chamber]\nmake = \"p300\"\nhost = \"192.168.53.20\"\n").unwrap();
    let c = cfg.chamber().unwrap();
    assert_eq!(c.make, ChamberMake::P300);
    assert_eq!((c.min_c, c.max_c, c.max_ramp_c_per_min), (-20.0, 70.0, 1.0));
    assert_eq!(c.soak, SoakCriteria::default());
    assert_eq!(c.baud, 9600);
    let cfg = with(
        "[chamber]\nmake = \"scp220\"\nport = \"/dev/ttyUSB3\"\nbaud = 19200\n\
         rs485_address = 2\nsafe_setpoint_c = 23.0\n\
         [chamber.soak]\nband_c = 0.1\nstable_s = 600.0\ntimeout_s = 5400.0\n",
    )
    .unwrap();
    let c = cfg.chamber().unwrap();
    assert_eq!(c.make, ChamberMake::Scp220);
    assert_eq!(c.soak.band_c, 0.1);
    assert_eq!(c.safe_setpoint_c, Some(23.0));
}

#[test]
fn a_watlow_f4t_over_modbus_tcp() {
    let cfg = with("[chamber]\nmake = \"f4t\"\nhost = \"192.168.53.30\"\n").unwrap();
    let c = cfg.chamber().unwrap();
    assert_eq!(c.door_input, None);
    let cfg = with(
        "[chamber]\nmake = \"f4t\"\nhost = \"192.168.53.30\"\ndoor_input = { module = 2, point = 1 }\n",
    )
    .unwrap();
    assert_eq!(
        cfg.chamber().unwrap().door_input,
        Some(crate::config::DoorInput {
            module: 2,
            point: 1
        })
    );
    let c = cfg.chamber().unwrap();
    assert_eq!(c.make, ChamberMake::F4t);
    assert_eq!(c.make.default_tcp_port(), 502);
    assert_eq!("f4t".parse::<ChamberMake>(), Ok(ChamberMake::F4t));
    let e = with("[chamber]\nmake = \"f4t\"\nport = \"/dev/ttyUSB3\"\n").unwrap_err();
    assert!(e.contains("over Modbus TCP only: set chamber.host"), "{e}");
}

#[test]
fn no_chamber_no_thermal_plan() {
    let cfg = StationConfig::builtin();
    assert_eq!(cfg.chamber, None);
    let e = cfg.chamber().unwrap_err();
    assert!(e.contains("no [chamber] section"), "{e}");
    let e = cfg.thermal_steps(false, &limits(), 23.0).unwrap_err();
    assert!(e.starts_with("a thermal plan needs a chamber"), "{e}");
}

fn limits() -> procedures::plan::PlanLimits {
    procedures::plan::PlanLimits {
        table: None,
        gyro_fs_dps: 2000.0,
    }
}

const CHAMBER: &str = "[chamber]\nmake = \"p300\"\nhost = \"192.168.53.20\"\n";

#[test]
fn the_thermal_plan_is_checked_against_the_chamber() {
    use procedures::plan::thermal::point_spans;
    let cfg = with(CHAMBER).unwrap();
    let steps = cfg.thermal_steps(false, &limits(), 23.0).unwrap();
    let sp: Vec<f64> = point_spans(&steps).iter().map(|p| p.setpoint_c).collect();
    assert_eq!(sp, [-10.0, 5.0, 20.0, 35.0, 50.0, 65.0, 27.5]);
    // The quick version ramps no faster than this chamber's 1 degC/min.
    let quick = cfg.thermal_steps(true, &limits(), 23.0).unwrap();
    assert_eq!(point_spans(&quick).len(), 4);
    assert!(quick.iter().all(|s| match &s.action {
        procedures::plan::StepAction::Chamber(c) => c.ramp_c_per_min == 1.0,
        _ => true,
    }));
    // [plan.thermal] in the configuration, checked against [chamber].
    let text = format!("{DEFAULT_TOML}\n[plan.thermal]\npoints_c = [0.0, 40.0, 75.0]\n{CHAMBER}");
    let cfg: StationConfig = parse_toml(&text, "station.toml").unwrap();
    let e = cfg.thermal_steps(false, &limits(), 23.0).unwrap_err();
    assert!(
        e.contains(
            "plan.thermal.points_c[2]': 75 degC is outside the chamber's allowed range -20..70 degC"
        ),
        "{e}"
    );
    let text = format!("{DEFAULT_TOML}\n[plan.thermal]\nramp_c_per_min = 2.0\n{CHAMBER}");
    let cfg: StationConfig = parse_toml(&text, "station.toml").unwrap();
    let e = cfg.thermal_steps(false, &limits(), 23.0).unwrap_err();
    assert!(
        e.contains("faster than the chamber's maximum of 1 degC/min"),
        "{e}"
    );
    let text = format!("{DEFAULT_TOML}\n[plan.thermal]\npoint = [1.0]\n{CHAMBER}");
    let e = parse_toml::<StationConfig>(&text, "station.toml").unwrap_err();
    assert!(e.text.contains("unknown field `point`"), "{}", e.text);
}

#[test]
fn bad_chamber_settings_name_the_field() {
    let cases = [
        (
            "make = \"vt4002\"\nhost = \"h\"",
            "unknown variant `vt4002`",
        ),
        ("make = \"p300\"", "set chamber.host"),
        (
            "make = \"p300\"\nhost = \"h\"\nport = \"/dev/ttyUSB3\"",
            "both set",
        ),
        (
            "make = \"p300\"\nhost = \"h\"\nbaud = 115200",
            "chamber.baud = 115200",
        ),
        (
            "make = \"p300\"\nhost = \"h\"\nmin_c = 80.0",
            "chamber.min_c = 80",
        ),
        (
            "make = \"p300\"\nhost = \"h\"\nmax_ramp_c_per_min = 0.0",
            "chamber.max_ramp_c_per_min = 0",
        ),
        (
            "make = \"p300\"\nhost = \"h\"\nsafe_setpoint_c = 90.0",
            "chamber.safe_setpoint_c = 90",
        ),
        (
            "make = \"p300\"\nhost = \"h\"\n[chamber.soak]\nstable_s = 5.0",
            "chamber.soak.stable_s = 5",
        ),
        (
            "make = \"p300\"\nhost = \"h\"\nramp = 2.0",
            "unknown field `ramp`",
        ),
        (
            "make = \"p300\"\nhost = \"h\"\ndoor_input = { module = 2, point = 1 }",
            "remove chamber.door_input",
        ),
        (
            "make = \"f4t\"\nhost = \"h\"\ndoor_input = { module = 7, point = 1 }",
            "chamber.door_input = { module = 7, point = 1 }: the F4T's I/O points are module 1..6",
        ),
        (
            "make = \"f4t\"\nhost = \"h\"\ndoor_input = { module = 2 }",
            "missing field `point`",
        ),
    ];
    for (body, want) in cases {
        let e = with(&format!("[chamber]\n{body}\n")).unwrap_err();
        assert!(e.contains(want), "{body}: {e}");
    }
}
