//! `station report <run-dir>`: rebuild a run's reports from its directory.
//!
//! Owns: choosing between redrawing a finished run's reports and solving an
//! unfinished one again (a thermal run as a thermal run: its steps resolved
//! from its manifest, [`thermal::offline_steps`]), and saying on standard
//! output what was rebuilt. Must not: write a calibration file (the finish
//! does that only for a run that completes).

use crate::session::events::RunResults;
use crate::session::finish::finish_run;
use crate::session::rundir::RunDir;
use crate::session::thermal;
use anyhow::{Result, anyhow};
use reports::thermal_report::{ThermalRecord, ThermalReport};
use std::path::{Path, PathBuf};
use tokio::sync::mpsc;

/// `station report <run-dir>`: rebuild every board's reports. A finished
/// run's reports are redrawn from the `report.json` it left (same numbers,
/// same files, same times, the thermal section included); an unfinished
/// one is solved from its captures (no calibration file is written), a
/// thermal run at each temperature point it completed.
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
    let res = if manifest.config.thermal {
        let steps = thermal::offline_steps(&run_dir, &manifest)?;
        thermal::finish_run(&run_dir, &out, &steps, &tx, false)?
    } else {
        finish_run(&run_dir, &out, &tx, false)?
    };
    print_results(&res, manifest.config.thermal)
}

/// Each board's verdict and report files; of a thermal run, what its
/// points allowed (the missing points, too few for a model).
fn print_results(res: &RunResults, thermal: bool) -> Result<()> {
    for b in &res.boards {
        println!(
            "board {}: {}",
            b.serial,
            if b.pass { "PASS" } else { "FAIL" }
        );
        for r in &b.report_files {
            println!("  {r}");
        }
        if !thermal {
            continue;
        }
        // What the report just written says of its points.
        let report = reports::report::load_run_report(&Path::new(&res.run_dir).join(&b.serial))
            .map_err(|e| anyhow!("{e}"))?;
        if let Some(t) = &report.thermal {
            print_thermal(&report.calibration, t);
        }
    }
    Ok(())
}

fn print_thermal(file: &reports::calfile::CalibrationFile, t: &ThermalRecord) {
    let section = ThermalReport::of(file, t);
    let solved = t.points.iter().filter(|p| p.missing.is_none()).count();
    println!(
        "  thermal: {solved} of {} temperature points solved, {} of {} chips with a thermal model",
        t.points.len(),
        section.chips.len(),
        file.chip.len()
    );
    if let Some(note) = section.points_note() {
        println!("  {note}");
    }
}
