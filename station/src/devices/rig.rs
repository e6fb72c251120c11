//! Devices: real serial ports from the configuration, or the simulated rig
//! (the drivers' RTC-3 and board simulators) in-process or on
//! pseudo-terminals.
//!
//! Fault specs (`--fault`, repeatable; boards numbered from 1, times in
//! seconds since the rig powered up):
//!
//! | spec | effect |
//! |---|---|
//! | `ber=R` | every board link: byte error rate R (half garbage bytes, half bit flips) |
//! | `drop=B@T:N` | board B drops N consecutive frames at T |
//! | `dead-chip=B:C` | chip C of board B stops answering |
//! | `saturate=B:C` | chip C of board B has a 20x gyro gain (saturates above ~100 deg/s) |
//! | `unplug=B@T` | board B's link hangs up at T |
//! | `clock-resync=B@T:MS` | board B resynchronises its clock at T: `t_us` jumps by MS ms (may be negative), status bit 3 |
//! | `array-refuse=B:KEYWORD` | board B refuses a command |
//! | `serial=B:TEXT` | board B reports serial TEXT |
//! | `mount=upside-down` / `mount=on-side` | board 1 sits on the fixture upside down / on its side |
//! | `model=ideal` / `model=realistic` | every board's chips: today's ideal ones (`meas = K u + b`, white noise) or real-like ones (the default; overrides `[simulator] chips`) |
//! | `refuse=KEYWORD[xN]` | the table refuses a command with `ERR 5 WRONG_MODE` (every time, or N times) |
//! | `no-reply=KEYWORD[xN]` | the table never answers a command |
//! | `late-reply=KEYWORD:MS[xN]` | the table answers a command MS ms late |
//! | `table-fault@T` | a DRIVE_FAULT latches on axis 1 at T |
//! | `table-fault-after=DEG` | a DRIVE_FAULT latches on axis 1 once it has turned DEG degrees |
//! | `estop@T` | the e-stop chain opens at T |
//! | `table-unplug@T` | the table's link hangs up at T |
//! | `watchdog@T` | the table's host watchdog trips at T (as if the station had gone silent) |
//! | `table-dead@T` | the table's link goes dead at T: nothing crosses it either way, the port stays open |
//! | `latched-fault` | the table powers up with a DRIVE_FAULT latched on axis 1 (as a faulted table is found on a resume) |
//! | `table-lead=N` | a motion command starts N servo ticks (ms) before the tick it arrives on (before a MARK's pulse sent just before it) |
//! | `table-jitter=DPS:MS` | STATUS? reports servo jitter of DPS deg/s, decaying over MS ms, after every motion's end |
//! | `chamber=small` / `chamber=standard` | the simulated chamber (a thermal run): a small one with a light board (the board 90 s behind the air; `--thermal --quick` uses it) or the make's bench-top one (7 min) |
//! | `chamber-alarm@T` | the chamber raises its equipment alarm at T, latched until cleared at its panel (a P300: alarm 6; an F4T: its limit controller trips) |
//! | `chamber-door@T:S` | the chamber's door opens at T for S seconds (an F4T: seen on `[chamber] door_input`, which the fault needs) |
//! | `chamber-unplug@T` | the chamber's adapter closes the connection at T |
//! | `chamber-silent@T` | the chamber's adapter stops answering at T (the link stays open) |
//!
//! On an ACUTROL3000 rig (`--table acutrol3000`) the command knobs take ACL
//! keywords (`refuse=DEMAND:DELTAPOSITION`, `late-reply=READ:POSITION?:400`),
//! `estop@T` opens axis 1's interlock string, and `watchdog@T` is refused
//! (the ACUTROL has no host watchdog).
//!
//! Faults tied to a time happen once: a resumed run rebuilds the rig without
//! them (see [`SimSpec::for_resume`]).
//!
//! With `[chamber]` configured the rig has a simulated chamber of its make
//! too (in-process, [`crate::devices::chamber::SIM_CHAMBER`]: a P300 or
//! SCP-220 over its ASCII commands, an F4T over its Modbus registers): its
//! board temperature is what every simulated board's chips take.
//!
//! Must not: run steps or keep a run's state: the session connects to
//! what this opens.

use crate::config::{BoardPort, StationConfig, TableModel};
use crate::devices::chamber::{
    SIM_CHAMBER, SimChamber, SimChamberHandle, SimChamberKnobs, SimChamberSize,
};
use crate::devices::{Devices, OperatorHook};
use crate::hint::Hint;
use anyhow::{Context, Result, anyhow, bail};
use drivers::acutrol::{
    AcutrolClient, AcutrolConfig, AcutrolHandle, AcutrolOptions, AcutrolSim, FaultKind, Knob,
    ScheduledFault, When,
};
use drivers::array::client::ArrayClient;
use drivers::array::sim::{
    ClockResync, DropBurst, RefuseCommand, SaturatingChip, SimBoard, SimBoardConfig, SimBoardHandle,
};
use drivers::sim::SyncLine;
use drivers::turntable::client::{ClientOptions, Rtc3Client};
use drivers::turntable::controller::{
    CommandKnob, EdgeJitter, FaultPlan, FaultWhen, SimConfig, fault_bit,
};
use drivers::turntable::sim::{SimHandle, SimTable};
use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// How the simulated rig was set up (so `resume` can rebuild the same boards).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSpec {
    pub seed: u64,
    pub boards: usize,
    #[serde(default)]
    pub faults: Vec<String>,
}

/// Board seed of board `i` (0-based) of a rig seeded `seed`.
pub fn board_seed(seed: u64, i: usize) -> u64 {
    seed.wrapping_mul(1000).wrapping_add(i as u64 + 1)
}

/// Point the configuration at the simulated rig's ports.
pub fn sim_config_spec(cfg: &mut StationConfig, spec: &SimSpec) -> Result<()> {
    if !(1..=4).contains(&spec.boards) {
        bail!("--boards {}: the table carries 1 to 4 boards", spec.boards);
    }
    cfg.turntable.port = "sim:turntable".into();
    cfg.boards = (0..spec.boards)
        .map(|i| BoardPort {
            port: format!("sim:array{}", i + 1),
            serial: None,
        })
        .collect();
    for f in &spec.faults {
        parse_fault(f)?;
    }
    if let Some(c) = cfg.chamber.as_mut() {
        c.host = Some(SIM_CHAMBER.into());
        c.port = None;
    }
    Ok(())
}

/// A parsed fault spec.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    Ber(f64),
    Drop {
        board: usize,
        at_s: f64,
        frames: u32,
    },
    DeadChip {
        board: usize,
        chip: usize,
    },
    Saturate {
        board: usize,
        chip: usize,
    },
    Unplug {
        board: usize,
        at_s: f64,
    },
    ClockResync {
        board: usize,
        at_s: f64,
        jump_ms: f64,
    },
    ArrayRefuse {
        board: usize,
        keyword: String,
    },
    Serial {
        board: usize,
        serial: String,
    },
    Mount(Rotation3<f64>),
    /// The simulated chips' model.
    ChipModel(procedures::signal::ChipClass),
    Refuse {
        keyword: String,
        times: Option<u32>,
    },
    NoReply {
        keyword: String,
        times: Option<u32>,
    },
    LateReply {
        keyword: String,
        ms: u64,
        times: Option<u32>,
    },
    TableFaultAt(f64),
    TableFaultAfter(f64),
    EStop(f64),
    TableUnplug(f64),
    Watchdog(f64),
    TableDead(f64),
    LatchedFault,
    TableLead(u32),
    TableJitter {
        rate_dps: f64,
        ms: u64,
    },
    ChamberSize(SimChamberSize),
    ChamberAlarm(f64),
    ChamberDoor {
        at_s: f64,
        open_s: f64,
    },
    ChamberUnplug(f64),
    ChamberSilent(f64),
}

impl Fault {
    /// Happens once, at a time (an unplug does not recur after a resume).
    pub fn is_one_shot(&self) -> bool {
        matches!(
            self,
            Fault::Drop { .. }
                | Fault::Unplug { .. }
                | Fault::ClockResync { .. }
                | Fault::TableFaultAt(_)
                | Fault::TableFaultAfter(_)
                | Fault::EStop(_)
                | Fault::TableUnplug(_)
                | Fault::Watchdog(_)
                | Fault::TableDead(_)
                | Fault::ChamberAlarm(_)
                | Fault::ChamberDoor { .. }
                | Fault::ChamberUnplug(_)
                | Fault::ChamberSilent(_)
        )
    }
}

impl SimSpec {
    /// The rig a resumed run reconnects to: the same boards, without the
    /// one-shot faults that interrupted the run.
    pub fn for_resume(&self) -> SimSpec {
        SimSpec {
            faults: self
                .faults
                .iter()
                .filter(|f| parse_fault(f).map(|f| !f.is_one_shot()).unwrap_or(true))
                .cloned()
                .collect(),
            ..self.clone()
        }
    }
}

fn num<T: std::str::FromStr>(s: &str, spec: &str, what: &str) -> Result<T> {
    s.trim()
        .parse()
        .map_err(|_| anyhow!("fault '{spec}': '{s}' is not a valid {what}"))
}

fn board_of(s: &str, spec: &str) -> Result<usize> {
    let b: usize = num(s, spec, "board number")?;
    if !(1..=4).contains(&b) {
        bail!("fault '{spec}': board {b} is outside 1..4");
    }
    Ok(b - 1)
}

fn keyword_times(s: &str, spec: &str) -> Result<(String, Option<u32>)> {
    match s.rsplit_once('x') {
        Some((k, n)) if !k.is_empty() && n.chars().all(|c| c.is_ascii_digit()) && !n.is_empty() => {
            Ok((k.to_ascii_uppercase(), Some(num(n, spec, "count")?)))
        }
        _ => Ok((s.to_ascii_uppercase(), None)),
    }
}

/// Parse one `--fault` spec.
pub fn parse_fault(spec: &str) -> Result<Fault> {
    let bad = || {
        anyhow!(
            "fault '{spec}' is not understood (see `station run --help` and the README's fault table)"
        )
    };
    if let Some(t) = spec.strip_prefix("table-fault@") {
        return Ok(Fault::TableFaultAt(num(t, spec, "time in s")?));
    }
    if let Some(t) = spec.strip_prefix("estop@") {
        return Ok(Fault::EStop(num(t, spec, "time in s")?));
    }
    if let Some(t) = spec.strip_prefix("watchdog@") {
        return Ok(Fault::Watchdog(num(t, spec, "time in s")?));
    }
    if let Some(t) = spec.strip_prefix("table-unplug@") {
        return Ok(Fault::TableUnplug(num(t, spec, "time in s")?));
    }
    if let Some(t) = spec.strip_prefix("table-dead@") {
        return Ok(Fault::TableDead(num(t, spec, "time in s")?));
    }
    if spec == "latched-fault" {
        return Ok(Fault::LatchedFault);
    }
    if let Some(t) = spec.strip_prefix("chamber-alarm@") {
        return Ok(Fault::ChamberAlarm(num(t, spec, "time in s")?));
    }
    if let Some(t) = spec.strip_prefix("chamber-unplug@") {
        return Ok(Fault::ChamberUnplug(num(t, spec, "time in s")?));
    }
    if let Some(t) = spec.strip_prefix("chamber-silent@") {
        return Ok(Fault::ChamberSilent(num(t, spec, "time in s")?));
    }
    if let Some(rest) = spec.strip_prefix("chamber-door@") {
        let (t, s) = rest.split_once(':').ok_or_else(bad)?;
        return Ok(Fault::ChamberDoor {
            at_s: num(t, spec, "time in s")?,
            open_s: num(s, spec, "duration in s")?,
        });
    }
    let (key, val) = spec.split_once('=').ok_or_else(bad)?;
    Ok(match key {
        "ber" => {
            let r: f64 = num(val, spec, "rate")?;
            if !(0.0..0.1).contains(&r) {
                bail!("fault '{spec}': a byte error rate must be in 0..0.1");
            }
            Fault::Ber(r)
        }
        "drop" => {
            let (b, rest) = val.split_once('@').ok_or_else(bad)?;
            let (t, n) = rest.split_once(':').ok_or_else(bad)?;
            Fault::Drop {
                board: board_of(b, spec)?,
                at_s: num(t, spec, "time in s")?,
                frames: num(n, spec, "frame count")?,
            }
        }
        "dead-chip" | "saturate" => {
            let (b, c) = val.split_once(':').ok_or_else(bad)?;
            let board = board_of(b, spec)?;
            let chip: usize = num(c, spec, "chip index")?;
            if chip >= 16 {
                bail!("fault '{spec}': chip {chip} is outside 0..15");
            }
            if key == "dead-chip" {
                Fault::DeadChip { board, chip }
            } else {
                Fault::Saturate { board, chip }
            }
        }
        "unplug" => {
            let (b, t) = val.split_once('@').ok_or_else(bad)?;
            Fault::Unplug {
                board: board_of(b, spec)?,
                at_s: num(t, spec, "time in s")?,
            }
        }
        "clock-resync" => {
            let (b, rest) = val.split_once('@').ok_or_else(bad)?;
            let (t, ms) = rest.split_once(':').ok_or_else(bad)?;
            Fault::ClockResync {
                board: board_of(b, spec)?,
                at_s: num(t, spec, "time in s")?,
                jump_ms: num(ms, spec, "clock jump in ms")?,
            }
        }
        "array-refuse" => {
            let (b, k) = val.split_once(':').ok_or_else(bad)?;
            Fault::ArrayRefuse {
                board: board_of(b, spec)?,
                keyword: k.to_ascii_uppercase(),
            }
        }
        "serial" => match val.split_once(':') {
            Some((b, s)) if b.chars().all(|c| c.is_ascii_digit()) => Fault::Serial {
                board: board_of(b, spec)?,
                serial: s.to_string(),
            },
            _ => Fault::Serial {
                board: 0,
                serial: val.to_string(),
            },
        },
        "model" => Fault::ChipModel(
            val.parse()
                .map_err(|e: String| anyhow!("fault '{spec}': {e}"))?,
        ),
        "mount" => Fault::Mount(match val {
            "upside-down" => Rotation3::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
            "on-side" => Rotation3::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0),
            _ => return Err(bad()),
        }),
        "refuse" => {
            let (keyword, times) = keyword_times(val, spec)?;
            Fault::Refuse { keyword, times }
        }
        "no-reply" => {
            let (keyword, times) = keyword_times(val, spec)?;
            Fault::NoReply { keyword, times }
        }
        "late-reply" => {
            // rsplit: ACL keywords have ':' in them.
            let (k, rest) = val.rsplit_once(':').ok_or_else(bad)?;
            let (ms, times) = keyword_times(rest, spec)?;
            Fault::LateReply {
                keyword: k.to_ascii_uppercase(),
                ms: num(&ms, spec, "delay in ms")?,
                times,
            }
        }
        "table-fault-after" => Fault::TableFaultAfter(num(val, spec, "angle in deg")?),
        "chamber" => Fault::ChamberSize(match val {
            "small" => SimChamberSize::Small,
            "standard" => SimChamberSize::Standard,
            _ => return Err(bad()),
        }),
        "table-lead" => Fault::TableLead(num(val, spec, "number of servo ticks")?),
        "table-jitter" => {
            let (r, ms) = val.split_once(':').ok_or_else(bad)?;
            Fault::TableJitter {
                rate_dps: num(r, spec, "rate in deg/s")?,
                ms: num(ms, spec, "duration in ms")?,
            }
        }
        _ => return Err(bad()),
    })
}

fn knob(keyword: &str, times: Option<u32>) -> CommandKnob {
    match times {
        Some(n) => CommandKnob::times(keyword, n),
        None => CommandKnob::always(keyword),
    }
}

/// The simulated rig: a table and its boards, wired in-process.
pub struct SimRig {
    /// The simulated RTC-3 (idle on an ACUTROL3000 rig).
    pub table: SimHandle,
    /// The simulated ACUTROL3000 of an ACUTROL3000 rig.
    pub acutrol: Option<AcutrolHandle>,
    pub boards: Vec<SimBoardHandle>,
    pub board_serials: Vec<String>,
    /// The RTC-3 client's link counters (late replies dropped, bad lines);
    /// `None` on an ACUTROL3000 rig.
    pub table_link: Option<drivers::turntable::client::LinkStats>,
    /// The simulated chamber (a rig with `[chamber]` configured).
    pub chamber: Option<SimChamberHandle>,
    devices: Devices,
}

impl SimRig {
    /// Install the simulated operator (remounts for one-axis tables).
    pub fn operator(&self) -> OperatorHook {
        sim_operator(self.boards.clone())
    }
}

/// The simulators of a rig, before they are connected to anything.
pub struct SimParts {
    pub table: SimTable,
    /// The table of an ACUTROL3000 rig (the boards then see its motion).
    pub acutrol: Option<AcutrolSim>,
    pub boards: Vec<SimBoard>,
    pub sync: SyncLine,
    /// The chamber of a rig with `[chamber]` configured.
    pub chamber: Option<SimChamber>,
}

/// Build the simulators for a spec and configuration.
pub fn sim_parts(spec: &SimSpec, cfg: &StationConfig) -> Result<SimParts> {
    let faults = spec
        .faults
        .iter()
        .map(|f| parse_fault(f))
        .collect::<Result<Vec<_>>>()?;
    let mut tcfg = SimConfig::rtc3(cfg.turntable.axes.len());
    for f in &faults {
        match f {
            Fault::Refuse { keyword, times } => tcfg.faults.refuse.push((knob(keyword, *times), 5)),
            Fault::NoReply { keyword, times } => tcfg.faults.drop_reply.push(knob(keyword, *times)),
            Fault::LateReply { keyword, ms, times } => {
                tcfg.faults.delay_reply.push((knob(keyword, *times), *ms))
            }
            Fault::TableFaultAt(t) => tcfg.faults.faults.push(FaultPlan {
                axis: 1,
                bit: fault_bit::DRIVE_FAULT,
                when: FaultWhen::AtMs((t * 1000.0) as u64),
            }),
            Fault::TableFaultAfter(deg) => tcfg.faults.faults.push(FaultPlan {
                axis: 1,
                bit: fault_bit::DRIVE_FAULT,
                when: FaultWhen::AfterDeg(*deg),
            }),
            Fault::EStop(t) => tcfg.faults.estop_at_ms.push(((t * 1000.0) as u64, true)),
            Fault::TableUnplug(t) => tcfg.faults.hang_up_at_ms = Some((t * 1000.0) as u64),
            Fault::Watchdog(t) => tcfg.faults.faults.push(FaultPlan {
                axis: 1,
                bit: fault_bit::COMM_WATCHDOG,
                when: FaultWhen::AtMs((t * 1000.0) as u64),
            }),
            Fault::TableDead(t) => tcfg.faults.dead_link_at_ms = Some((t * 1000.0) as u64),
            Fault::LatchedFault => tcfg.faults.faults.push(FaultPlan {
                axis: 1,
                bit: fault_bit::DRIVE_FAULT,
                when: FaultWhen::AtMs(0),
            }),
            Fault::TableLead(n) => tcfg.faults.motion_lead_ticks = *n,
            Fault::TableJitter { rate_dps, ms } => {
                tcfg.faults.edge_jitter = Some(EdgeJitter {
                    rate_dps: *rate_dps,
                    ms: *ms,
                })
            }
            _ => {}
        }
    }
    let sync = SyncLine::new();
    let table = SimTable::with_sync(tcfg, sync.clone());
    let acutrol = match cfg.turntable.model {
        TableModel::Rtc3 => None,
        TableModel::Acutrol3000 => Some(AcutrolSim::with_sync(
            acutrol_config(cfg.turntable.axes.len(), &faults)?,
            sync.clone(),
        )),
    };
    let chamber = sim_chamber(cfg, &faults)?;
    let mut boards = Vec::new();
    for i in 0..spec.boards {
        let class = faults
            .iter()
            .rev()
            .find_map(|f| match f {
                Fault::ChipModel(c) => Some(*c),
                _ => None,
            })
            .unwrap_or(cfg.simulator.chips);
        let mut bc = SimBoardConfig::with_class(board_seed(spec.seed, i), class);
        bc.table = cfg.turntable.geometry();
        bc.site = cfg.site;
        bc.external_temp = chamber.as_ref().map(|c| c.handle().board_temperature());
        for f in &faults {
            match f {
                Fault::Ber(r) => {
                    bc.faults.garbage_byte_rate = r / 2.0;
                    bc.faults.bit_flip_rate = r / 2.0;
                }
                Fault::Drop {
                    board,
                    at_s,
                    frames,
                } if *board == i => bc.faults.drop_bursts.push(DropBurst {
                    at: Duration::from_secs_f64(*at_s),
                    frames: *frames,
                }),
                Fault::DeadChip { board, chip } if *board == i => bc.faults.dead_chip = Some(*chip),
                Fault::Saturate { board, chip } if *board == i => {
                    bc.faults.saturating_chip = Some(SaturatingChip {
                        chip: *chip,
                        gyro_gain: 20.0,
                    })
                }
                Fault::Unplug { board, at_s } if *board == i => {
                    bc.faults.hang_up_at = Some(Duration::from_secs_f64(*at_s))
                }
                Fault::ClockResync {
                    board,
                    at_s,
                    jump_ms,
                } if *board == i => bc.faults.clock_resyncs.push(ClockResync {
                    at: Duration::from_secs_f64(*at_s),
                    jump_us: (*jump_ms * 1000.0).round() as i64,
                }),
                Fault::ArrayRefuse { board, keyword } if *board == i => {
                    bc.faults.refuse = Some(RefuseCommand {
                        keyword: keyword.clone(),
                        code: 1,
                        mnemonic: "UNKNOWN_CMD".into(),
                    })
                }
                Fault::Serial { board, serial } if *board == i => bc.serial = serial.clone(),
                Fault::Mount(r) if i == 0 => bc.table.fixture *= r,
                _ => {}
            }
        }
        boards.push(SimBoard::new(bc));
    }
    Ok(SimParts {
        table,
        acutrol,
        boards,
        sync,
        chamber,
    })
}

/// The simulated chamber of a configuration with `[chamber]` (its make),
/// its size and its timed faults from the rig's fault specs (times from
/// power-up).
fn sim_chamber(cfg: &StationConfig, faults: &[Fault]) -> Result<Option<SimChamber>> {
    let Some(c) = cfg.chamber.as_ref() else {
        return Ok(None);
    };
    let size = faults
        .iter()
        .rev()
        .find_map(|f| match f {
            Fault::ChamberSize(s) => Some(*s),
            _ => None,
        })
        .unwrap_or(SimChamberSize::Standard);
    let ms = |t: &f64| (t * 1000.0) as u64;
    let mut knobs = SimChamberKnobs::default();
    for f in faults {
        match f {
            Fault::ChamberAlarm(t) => knobs.alarm_at_ms.push(ms(t)),
            Fault::ChamberDoor { at_s, open_s } => {
                knobs.door_open.push((ms(at_s), ms(&(at_s + open_s))))
            }
            Fault::ChamberUnplug(t) => knobs.hang_up_at_ms = Some(ms(t)),
            Fault::ChamberSilent(t) => knobs.go_silent_at_ms = Some(ms(t)),
            _ => {}
        }
    }
    SimChamber::new(c, size, knobs).map(Some)
}

/// The simulated ACUTROL3000 of `n` axes with the table faults of a spec.
fn acutrol_config(n: usize, faults: &[Fault]) -> Result<AcutrolConfig> {
    let mut c = AcutrolConfig::standard(n);
    let k = |keyword: &str, times: &Option<u32>| match times {
        Some(n) => Knob::times(keyword, *n),
        None => Knob::always(keyword),
    };
    let at = |t: &f64| When::AtMs((t * 1000.0) as u64);
    for f in faults {
        match f {
            Fault::Refuse { keyword, times } => c
                .faults
                .refuse
                .push((k(keyword, times), drivers::acutrol::acl::code::EXECUTION)),
            Fault::NoReply { keyword, times } => c.faults.drop_reply.push(k(keyword, times)),
            Fault::LateReply { keyword, ms, times } => {
                c.faults.delay_reply.push((k(keyword, times), *ms))
            }
            Fault::TableFaultAt(t) => c.faults.faults.push(ScheduledFault {
                axis: 1,
                kind: FaultKind::Drive,
                when: at(t),
            }),
            Fault::TableFaultAfter(d) => c.faults.faults.push(ScheduledFault {
                axis: 1,
                kind: FaultKind::Drive,
                when: When::AfterDeg(*d),
            }),
            Fault::EStop(t) => c.faults.faults.push(ScheduledFault {
                axis: 1,
                kind: FaultKind::InterlockOpened,
                when: at(t),
            }),
            Fault::TableUnplug(t) => c.faults.hang_up_at_ms = Some((t * 1000.0) as u64),
            Fault::Watchdog(_) => bail!(
                "fault 'watchdog@': the ACUTROL3000 has no host watchdog (use table-unplug@ or estop@)"
            ),
            _ => {}
        }
    }
    Ok(c)
}

/// The simulated operator: remounts every simulated board on the new fixture
/// (as a technician would) and confirms.
pub fn sim_operator(boards: Vec<SimBoardHandle>) -> OperatorHook {
    std::sync::Arc::new(move |_instruction: String, [r, p, y]: [f64; 3]| {
        let f = Rotation3::from_euler_angles(r.to_radians(), p.to_radians(), y.to_radians());
        for b in &boards {
            b.remount(f);
        }
        Box::pin(async move {
            // A remount takes the technician a while; the boards keep streaming.
            tokio::time::sleep(Duration::from_secs(20)).await;
            Ok(())
        })
    })
}

impl SimRig {
    /// Build and start the rig in the current tokio runtime.
    pub fn new(spec: &SimSpec, cfg: &StationConfig) -> Result<SimRig> {
        let parts = sim_parts(spec, cfg)?;
        let table_handle = parts.table.handle();
        let (host, dev) = tokio::io::duplex(1 << 16);
        let mut table_link = None;
        let (motion, table, acutrol): (_, Box<dyn procedures::device::Turntable>, _) =
            match &parts.acutrol {
                None => {
                    parts.table.spawn(dev);
                    let client = Rtc3Client::new(
                        "sim:turntable".into(),
                        host,
                        ClientOptions {
                            watchdog_ms: cfg.turntable.watchdog_ms,
                            ..ClientOptions::default()
                        },
                    );
                    table_link = Some(client.link_stats());
                    (parts.table.motion(), Box::new(client), None)
                }
                Some(a) => {
                    a.spawn(dev);
                    let client =
                        AcutrolClient::new("sim:turntable".into(), host, AcutrolOptions::default());
                    (a.motion(), Box::new(client), Some(a.handle()))
                }
            };
        let mut clients: Vec<Box<dyn procedures::device::ArraySource>> = Vec::new();
        let mut handles = Vec::new();
        let mut serials = Vec::new();
        for (i, board) in parts.boards.into_iter().enumerate() {
            let h = board.handle();
            serials.push(board.config().serial.clone());
            let (host, dev) = tokio::io::duplex(1 << 20);
            let motion = motion.clone();
            let sync = parts.sync.clone();
            tokio::spawn(async move {
                let _ = board.serve(dev, motion, sync).await;
            });
            clients.push(Box::new(ArrayClient::new(
                format!("sim:array{}", i + 1),
                host,
            )));
            handles.push(h);
        }
        let (chamber_handle, chamber) = match (&parts.chamber, &cfg.chamber) {
            (Some(sim), Some(c)) => (Some(sim.handle()), Some(sim.connect(c))),
            _ => (None, None),
        };
        Ok(SimRig {
            table: table_handle,
            acutrol,
            boards: handles,
            board_serials: serials,
            table_link,
            chamber: chamber_handle,
            devices: Devices {
                table,
                boards: clients,
                chamber,
            },
        })
    }

    pub fn into_devices(self) -> Devices {
        self.devices
    }
}

/// The simulated rig's devices (in-process) and its simulated operator.
pub fn build(spec: &SimSpec, cfg: &StationConfig) -> Result<(Devices, OperatorHook)> {
    let rig = SimRig::new(spec, cfg)?;
    let op = rig.operator();
    Ok((rig.into_devices(), op))
}

/// Real devices on the configured serial ports (and the chamber, when
/// `[chamber]` is configured).
pub async fn open_real(cfg: &StationConfig) -> Result<Devices> {
    let t = &cfg.turntable;
    let table: Box<dyn procedures::device::Turntable> = match (t.model, &t.host) {
        (TableModel::Acutrol3000, Some(host)) => Box::new(connect_acutrol_tcp(host)?),
        _ => {
            let link = drivers::transport::open_serial(&t.port, t.baud)
                .map_err(|e| anyhow!("{e}").context(format!("hint: {}", e.hint())))
                .with_context(|| {
                    format!("opening the turntable port '{}' (turntable.port)", t.port)
                })?;
            match t.model {
                TableModel::Rtc3 => Box::new(Rtc3Client::new(
                    t.port.clone(),
                    link,
                    ClientOptions {
                        watchdog_ms: t.watchdog_ms,
                        ..ClientOptions::default()
                    },
                )),
                // The ACUTROL's RS-232 converter carries the same ACL stream.
                TableModel::Acutrol3000 => Box::new(AcutrolClient::new(
                    t.port.clone(),
                    link,
                    AcutrolOptions::default(),
                )),
            }
        }
    };
    let mut boards: Vec<Box<dyn procedures::device::ArraySource>> = Vec::new();
    for (i, b) in cfg.boards.iter().enumerate() {
        let link = drivers::transport::open_serial(&b.port, 921_600)
            .map_err(|e| anyhow!("{e}").context(format!("hint: {}", e.hint())))
            .with_context(|| format!("opening board[{i}].port '{}'", b.port))?;
        boards.push(Box::new(ArrayClient::new(b.port.clone(), link)));
    }
    let chamber = match &cfg.chamber {
        Some(c) => Some(crate::devices::chamber::open_real(c).await?),
        None => None,
    };
    Ok(Devices {
        table,
        boards,
        chamber,
    })
}

/// A TCP connection to an ACUTROL3000 (inside the runtime; bounded).
fn connect_acutrol_tcp(host: &str) -> Result<AcutrolClient> {
    use std::net::ToSocketAddrs;
    let target = if host
        .rsplit_once(':')
        .is_some_and(|(_, p)| p.parse::<u16>().is_ok())
    {
        host.to_string()
    } else {
        format!("{host}:{}", drivers::acutrol::DEFAULT_TCP_PORT)
    };
    let addr = target
        .to_socket_addrs()
        .with_context(|| format!("turntable.host '{host}' does not resolve"))?
        .next()
        .ok_or_else(|| anyhow!("turntable.host '{host}' has no address"))?;
    let s =
        std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(5)).with_context(|| {
            format!(
                "connecting to the ACUTROL3000 at {target} (turntable.host); \
                 hint: check the Ethernet link and that the real-time computer is on"
            )
        })?;
    s.set_nonblocking(true)?;
    let _ = s.set_nodelay(true);
    let s = tokio::net::TcpStream::from_std(s)?;
    Ok(AcutrolClient::new(
        format!("tcp://{target}"),
        s,
        AcutrolOptions::default(),
    ))
}
