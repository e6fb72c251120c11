//! `station report <run-dir>`: rebuild a run's reports from its directory.
//!
//! Owns: choosing between redrawing a finished run's reports and solving an
//! unfinished one again. Must not: write a calibration file (the finish does
//! that only for a run that completes).

use crate::session::finish::finish_run;
use crate::session::rundir::RunDir;
use anyhow::{Result, anyhow};
use std::path::{Path, PathBuf};
use tokio::sync::mpsc;

/// `station report <run-dir>`: rebuild every board's reports. A finished
/// run's reports are redrawn from the `report.json` it left (same numbers,
/// same files, same times); an unfinished one is solved from its captures
/// (no calibration file is written).
pub fn cmd_report(dir: &Path) -> Result<()> {
    let run_dir = RunDir::open(dir)?;
    let manifest = run_dir.read_manifest()?;
    let mut rebuilt = Vec::new();
    for b in &manifest.boards {
        let mut bdir = run_dir.board_dir(&b.serial);
        if manifest.verify_only {
            bdir = run_dir.verify_report_dir(&b.serial);
        }
        if bdir.join(reports::report::REPORT_JSON).is_file() {
            let p = reports::report::rebuild_report(&bdir).map_err(|e| anyhow!("{e}"))?;
            rebuilt.push((b.serial.clone(), p));
        }
    }
    if !rebuilt.is_empty() {
        for (serial, p) in rebuilt {
            println!(
                "board {serial}: rebuilt {} and {}",
                p.html.display(),
                p.markdown.display()
            );
        }
        return Ok(());
    }
    if manifest.verify_only {
        anyhow::bail!(
            "{}: the verification run did not finish; run `station verify` again",
            dir.display()
        );
    }
    let (tx, _rx) = mpsc::channel(1024);
    let out = dir
        .parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let res = finish_run(&run_dir, &out, &tx, false)?;
    for b in &res.boards {
        println!(
            "board {}: {}",
            b.serial,
            if b.pass { "PASS" } else { "FAIL" }
        );
        for r in &b.report_files {
            println!("  {r}");
        }
    }
    Ok(())
}
