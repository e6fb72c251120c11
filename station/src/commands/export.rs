//! `station export`: a calibration file in another tool's format.
//!
//! Owns: choosing the format and where the text goes. Must not: change the
//! calibration (reports' exporters render it).

use crate::cli::ExportFormat;
use anyhow::Result;
use std::path::Path;

/// `station export --format <f> <calibration> [--output <file>]`.
pub fn cmd_export(format: ExportFormat, cal: &Path, out: Option<&Path>) -> Result<()> {
    let file = reports::calfile::load(cal)?;
    let text = match format {
        ExportFormat::I2nav => reports::export::i2nav_export(&file)?,
        ExportFormat::CHeader => reports::export::c_header(&file)?,
    };
    match out {
        Some(p) => {
            crate::session::rundir::write_atomic(p, text.as_bytes())?;
            eprintln!("wrote {}", p.display());
        }
        None => print!("{text}"),
    }
    Ok(())
}
