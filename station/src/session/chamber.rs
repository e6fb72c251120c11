//! The chamber's part of a thermal session: the handshake and the alarm
//! limits before anything moves, the chips' temperatures the soaks are
//! judged from (the boards' frames, [`FrameThermometer`]), the record of
//! the chamber's and the chips' temperatures over the run
//! (`<run>/chamber.jsonl`, [`ChamberTrace`]), the chamber's safe state
//! on every way out of the session ([`ChamberLink::make_safe`]), and what
//! a stop the chamber caused means for the operator ([`chamber_stop`]).
//!
//! Must not: run steps (the executor ramps and soaks) or solve anything.

use crate::config::ChamberConfig;
use crate::hint::Hint;
use crate::session::capture::CaptureState;
use crate::session::rundir::RunDir;
use anyhow::{Context, Result, anyhow};
use procedures::device::{ArrayConfig, Chamber, ChamberInfo, ChipThermometer, DeviceError};
use procedures::exec::{CHAMBER_SAFE_LIMIT, ExecError};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::sync::{Arc, Mutex};

/// How far outside the configured range (`chamber.min_c..max_c`) the
/// chamber's own alarm limits are set: an overshoot of the air at a point
/// near the range's edge must not trip them, a runaway must.
pub const ALARM_MARGIN_C: f64 = 5.0;

/// The connected chamber of a thermal run.
pub struct ChamberLink {
    pub chamber: Box<dyn Chamber>,
    pub info: ChamberInfo,
    /// Where the chamber is now (its set point when controlling, else the
    /// air), degC: the first ramp's start.
    pub start_c: f64,
    /// The configured safe state: hold this, degC; none: standby.
    pub safe_setpoint_c: Option<f64>,
    /// The last executor on it confirmed its safe state (on the way out
    /// of a failed part, or the finish of the last one).
    pub made_safe: bool,
}

impl ChamberLink {
    /// Identify the chamber, read where it is, and set its alarm limits
    /// around the configured range. Nothing is heated or cooled.
    pub async fn connect(mut chamber: Box<dyn Chamber>, cfg: &ChamberConfig) -> Result<Self> {
        let port = chamber.port().to_string();
        let info = chamber
            .connect()
            .await
            .map_err(|e| anyhow!("{e}").context(format!("the chamber on {port}")))?;
        let st = chamber
            .status()
            .await
            .map_err(|e| anyhow!("{e}").context(format!("the chamber on {port}")))?;
        if let Some(e) = st.error(&port) {
            return Err(anyhow!("{e}").context(
                "the chamber reports an alarm before the run: clear it at its panel (and close its door), then start again; nothing moved",
            ));
        }
        chamber
            .set_alarm_limits(cfg.min_c - ALARM_MARGIN_C, cfg.max_c + ALARM_MARGIN_C)
            .await
            .map_err(|e| {
                anyhow!("{e}").context(format!("setting the chamber's alarm limits on {port}"))
            })?;
        let start_c = if st.controlling() {
            st.setpoint_c
        } else {
            st.air_c
        };
        Ok(ChamberLink {
            chamber,
            info,
            start_c,
            safe_setpoint_c: cfg.safe_setpoint_c,
            made_safe: false,
        })
    }

    /// Put the chamber in its safe state (the safe set point, else
    /// standby), bounded as the executor bounds it, unless the executor
    /// already confirmed it. Called on every way out of a thermal session.
    pub async fn make_safe(&mut self) -> Result<()> {
        if self.made_safe {
            return Ok(());
        }
        let port = self.chamber.port().to_string();
        match tokio::time::timeout(
            CHAMBER_SAFE_LIMIT,
            self.chamber.make_safe(self.safe_setpoint_c),
        )
        .await
        {
            Ok(Ok(())) => {
                self.made_safe = true;
                Ok(())
            }
            Ok(Err(e)) => Err(anyhow!("{e}")),
            Err(_) => Err(anyhow!(
                "the chamber on {port} did not confirm its safe state within {} s",
                CHAMBER_SAFE_LIMIT.as_secs()
            )),
        }
        .context("THE CHAMBER COULD NOT BE PUT IN ITS SAFE STATE: set it to standby at its panel")
    }
}

/// The remedy for a stop the chamber's link caused: reconnect, resume.
const RECONNECT: &str = "reconnect the chamber's cable (or its serial-to-Ethernet adapter) and check its power, then resume the run with `station resume <run-dir>` (the interrupted temperature point is soaked again)";

/// A stop that the chamber on `port` caused (its door, an alarm, its
/// link, its silence, a reply it refused or garbled): what happened in
/// words, and what the operator does next. `None` for any other stop.
pub fn chamber_stop(e: &ExecError, port: &str) -> Option<(&'static str, &'static str)> {
    let ExecError::Device { source, .. } = e else {
        return None;
    };
    if source.port() != Some(port) {
        return None;
    }
    Some(match source {
        DeviceError::DoorOpen { .. } => ("its door was opened", source.hint()),
        DeviceError::ChamberAlarm { .. } => ("it raised an alarm", source.hint()),
        DeviceError::LinkLost { .. } => ("the link to it was lost", RECONNECT),
        e if e.is_silence() => (
            "it stopped answering",
            "check the chamber's power and its link (the cable or serial-to-Ethernet adapter, and chamber.host or chamber.port in station.toml), then resume the run with `station resume <run-dir>` (the interrupted temperature point is soaked again)",
        ),
        _ => (
            "it refused or garbled a command",
            "see the chamber make's manual (docs/chambers/) for its reply, check the chamber at its panel, then resume the run with `station resume <run-dir>`",
        ),
    })
}

/// The chips' temperatures from the boards' frames as they arrive, every
/// board's answering chips in board order.
pub struct FrameThermometer {
    boards: Vec<(ArrayConfig, Arc<Mutex<CaptureState>>)>,
}

impl FrameThermometer {
    pub fn new(boards: Vec<(ArrayConfig, Arc<Mutex<CaptureState>>)>) -> Self {
        FrameThermometer { boards }
    }

    /// Per board, each chip that delivered a valid sample: (chip, degC).
    pub fn per_board(&self) -> Vec<Vec<(usize, f64)>> {
        self.boards
            .iter()
            .map(|(cfg, st)| {
                let s = st.lock().expect("capture");
                s.chips
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| c.valid > 0)
                    .map(|(i, c)| {
                        (
                            i,
                            c.last_temp_raw as f64 / cfg.temp_lsb_per_c + cfg.temp_offset_c,
                        )
                    })
                    .collect()
            })
            .collect()
    }
}

impl ChipThermometer for FrameThermometer {
    fn chip_temps_c(&self) -> Option<Vec<f64>> {
        let t: Vec<f64> = self
            .per_board()
            .into_iter()
            .flatten()
            .map(|(_, t)| t)
            .collect();
        (!t.is_empty()).then_some(t)
    }
}

/// One line of `<run>/chamber.jsonl`: the chamber and every chip at one
/// time of a soak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TraceLine {
    /// Run time, s: the session's time since its captures started, after
    /// the previous sessions' last line (a resume continues the axis).
    pub t_s: f64,
    /// The chamber's air (its own sensor) and set point, degC.
    pub air_c: f64,
    pub setpoint_c: f64,
    /// Per board (manifest order), each answering chip: (chip, degC).
    pub chips_c: Vec<Vec<(usize, f64)>>,
}

/// The trace file of a run.
pub fn trace_path(run_dir: &RunDir) -> std::path::PathBuf {
    run_dir.path.join("chamber.jsonl")
}

/// Appends the chamber's and the chips' temperatures during the soaks.
pub struct ChamberTrace {
    file: std::fs::File,
    t0: tokio::time::Instant,
    offset_s: f64,
}

impl ChamberTrace {
    /// Open (append) the run's trace; its time axis continues after the
    /// last line already there.
    pub fn open(run_dir: &RunDir) -> Result<Self> {
        let path = trace_path(run_dir);
        let offset_s = read_trace(run_dir)?.last().map_or(0.0, |l| l.t_s + 1.0);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("cannot open '{}'", path.display()))?;
        Ok(ChamberTrace {
            file,
            t0: tokio::time::Instant::now(),
            offset_s,
        })
    }

    pub fn push(&mut self, air_c: f64, setpoint_c: f64, chips_c: Vec<Vec<(usize, f64)>>) {
        let line = TraceLine {
            t_s: self.offset_s + self.t0.elapsed().as_secs_f64(),
            air_c,
            setpoint_c,
            chips_c,
        };
        if let Ok(text) = serde_json::to_string(&line) {
            // A lost trace line costs a point of a plot, never the run.
            let _ = writeln!(self.file, "{text}");
        }
    }
}

/// The run's trace as written (none: empty). A torn last line (a crash in
/// the middle of a write) is left out; any other bad line is an error
/// naming it.
pub fn read_trace(run_dir: &RunDir) -> Result<Vec<TraceLine>> {
    let path = trace_path(run_dir);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(anyhow!("cannot read '{}': {e}", path.display())),
    };
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        match serde_json::from_str::<TraceLine>(l) {
            Ok(t) => out.push(t),
            Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => {}
            Err(e) => {
                return Err(anyhow!(
                    "'{}' line {}: {e}; delete the file to go without the chamber's trace",
                    path.display(),
                    i + 1
                ));
            }
        }
    }
    Ok(out)
}
