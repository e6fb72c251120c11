//! `station resume`: continue an interrupted run from its run directory,
//! optionally on new ports.
//!
//! Owns: reading the run directory back into a run request and the rule
//! that a resume may change the ports only. Must not: run the steps (the
//! session does, through [`crate::commands::drive`]).

use crate::cli::ResumeArgs;
use crate::commands::drive::drive;
use crate::config::StationConfig;
use crate::devices::rig::SimSpec;
use crate::exit::EXIT_ERROR;
use crate::outputs::headless::report_error;
use crate::session::run::RunRequest;
use crate::session::rundir::RunDir;
use anyhow::{Result, bail};
use std::path::{Path, PathBuf};

/// The ports `new` changes from `run` (`turntable.port`, `board[i].port`);
/// `Err` names the first other field that differs, with both values.
pub fn new_ports_only(
    run: &StationConfig,
    new: &StationConfig,
) -> std::result::Result<Vec<String>, String> {
    if run.boards.len() != new.boards.len() {
        return Err(format!(
            "the number of boards ({} in the run, {} in the file)",
            run.boards.len(),
            new.boards.len()
        ));
    }
    let mut changed = Vec::new();
    let mut same = new.clone();
    // Where the output goes follows from the run directory itself (`--out`
    // when the run started): not a difference.
    same.output.dir = run.output.dir.clone();
    if same.turntable.port != run.turntable.port {
        changed.push(format!(
            "turntable.port {} -> {}",
            run.turntable.port, same.turntable.port
        ));
        same.turntable.port = run.turntable.port.clone();
    }
    for (i, (a, b)) in run.boards.iter().zip(same.boards.iter_mut()).enumerate() {
        if a.port != b.port {
            changed.push(format!("board[{i}].port {} -> {}", a.port, b.port));
            b.port = a.port.clone();
        }
    }
    if same == *run {
        return Ok(changed);
    }
    let (a, b) = (
        toml::Value::try_from(run).map_err(|e| e.to_string())?,
        toml::Value::try_from(&same).map_err(|e| e.to_string())?,
    );
    Err(first_difference(&a, &b, "").unwrap_or_else(|| "a value".into()))
}

/// The dotted path of the first value that differs, with both values.
fn first_difference(a: &toml::Value, b: &toml::Value, at: &str) -> Option<String> {
    use toml::Value;
    let join = |k: &str| {
        if at.is_empty() {
            k.to_string()
        } else {
            format!("{at}.{k}")
        }
    };
    match (a, b) {
        (Value::Table(x), Value::Table(y)) => {
            for k in x.keys().chain(y.keys()) {
                match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) => {
                        if let Some(d) = first_difference(p, q, &join(k)) {
                            return Some(d);
                        }
                    }
                    (p, q) => {
                        let show =
                            |v: Option<&Value>| v.map_or("(unset)".into(), |v| v.to_string());
                        return Some(format!("{} (run: {}, file: {})", join(k), show(p), show(q)));
                    }
                }
            }
            None
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (p, q))| first_difference(p, q, &format!("{at}[{i}]"))),
        _ if a == b => None,
        _ => Some(format!("{at} (run: {a}, file: {b})")),
    }
}

/// `station resume <run-dir>`; returns the exit code.
pub fn cmd_resume(args: ResumeArgs) -> i32 {
    let r = (|| -> Result<RunRequest> {
        let dir = RunDir::open(&args.run_dir)?;
        let m = dir.read_manifest()?;
        if m.verify_only {
            bail!(
                "{} is a verification-only run (`station verify`); it cannot be resumed into a calibration: run `station verify <calibration>` again",
                dir.path.display()
            );
        }
        if m.finished {
            bail!(
                "run {} is already finished; rebuild its reports with `station report {}`",
                dir.path.display(),
                dir.path.display()
            );
        }
        let mut m = m;
        if let Some(file) = &args.config {
            if m.sim.is_some() {
                bail!(
                    "{} is a run on the simulated rig: its ports are the simulator's, --config cannot change them",
                    dir.path.display()
                );
            }
            let new = StationConfig::load(file)?;
            let changed = new_ports_only(&m.config, &new).map_err(|e| {
                anyhow::anyhow!(
                    "'{}' differs from the configuration of run {} in {e}; a resume takes new ports only (turntable.port, [[board]] port): fix the file, or start a new run",
                    file.display(),
                    dir.path.display()
                )
            })?;
            if !changed.is_empty() {
                m.config.turntable.port = new.turntable.port.clone();
                for (i, port) in new.boards.iter().enumerate() {
                    m.config.boards[i].port = port.port.clone();
                    if let Some(b) = m.boards.get_mut(i) {
                        b.port = port.port.clone();
                    }
                }
                dir.write_manifest(&m)?;
                eprintln!(
                    "station: resuming on new ports ({}), recorded in {}",
                    changed.join(", "),
                    dir.manifest_path().display()
                );
            }
        }
        // The output directory is the one holding runs/<this run>.
        let out = dir
            .path
            .parent()
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("station-out"));
        Ok(RunRequest {
            cfg: m.config.clone(),
            out_dir: out,
            sim: m.sim.as_ref().map(SimSpec::for_resume),
            resume: Some(dir),
        })
    })();
    match r {
        Ok(req) => drive(req, args.headless, args.speed, args.yes, args.clear_faults),
        Err(e) => {
            report_error(args.headless, &e);
            EXIT_ERROR
        }
    }
}
