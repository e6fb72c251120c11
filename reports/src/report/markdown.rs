//! The Markdown renderer: the sections' tables and text, no plots.

use super::RunReport;
use super::doc::Block;
use super::sections::blocks;
use crate::Result;
use crate::thermal_report::ThermalReport;
use std::fmt::Write as _;

/// The Markdown report (deterministic: everything comes from `r`).
pub fn render_markdown(r: &RunReport) -> Result<String> {
    let mut out = format!(
        "# Calibration report: board {}\n\n",
        r.calibration.board.serial
    );
    for b in blocks(r, false)? {
        match b {
            Block::Heading(h) => {
                let _ = write!(out, "## {h}\n\n");
            }
            Block::Para(p) => {
                let _ = write!(out, "{p}\n\n");
            }
            Block::List(items) => {
                for i in items {
                    let _ = writeln!(out, "- {i}");
                }
                out.push('\n');
            }
            Block::Table(t) => {
                out += &t.markdown();
                out.push('\n');
            }
            Block::Plot(_) => {}
        }
    }
    if let Some(t) = &r.thermal {
        out += &ThermalReport::of(&r.calibration, t).markdown();
        out.push('\n');
    }
    out += "Plots: see report.html beside this file.\n";
    Ok(out)
}
