//! The run report: `report.md` and a self-contained `report.html` (inline
//! SVG plots, inline CSS, no scripts, fonts or network).
//!
//! [`RunReport`] carries everything the report shows; it is serialisable,
//! and [`write_report`] keeps it as `report.json` beside the two reports so
//! that [`rebuild_report`] (behind `station report <run-dir>`) can redraw
//! them from the run directory alone. `report.json` is sealed (its last key,
//! `seal`, is the SHA-256 of the rest of its text): [`load_run_report`] refuses a report
//! whose numbers were changed after it was written.
//!
//! Layout: a summary (verdict, board, station, date, duration, link losses),
//! the failed limits, per-chip tables for the accelerometers and the gyros
//! (parameters, residuals before/after, verification), the verification per
//! pose and rotation for the fused array, the array noise check, and the
//! Allan analysis when a long enough static record exists, and for a thermal
//! run the thermal section ([`crate::thermal_report`], from the calibration's
//! thermal models and `report.json`'s `thermal`). The HTML adds the
//! plots: the chips' parameter spread, residuals before and after
//! calibration, verification errors per pose, and the Allan deviation of
//! single chips against the fused array.
//!
//! The module's parts: [`model`] (what the report carries), `doc` (the
//! blocks and tables a report is made of, and the cell formatting),
//! `sections` (the tables and paragraphs, in reading order), `temperature`
//! (the temperature model's section), `motion` (the table's moves
//! checked by the gyros: [`MotionCheck`] and its section), `plots` (the SVG plots' specs), and
//! the two renderers `markdown` and `html`.

mod doc;
mod html;
mod markdown;
pub mod model;
mod motion;
mod plots;
mod sections;
mod temperature;

pub use doc::esc;
pub use html::render_html;
pub use markdown::render_markdown;
pub use model::{
    ChipTrace, FAR_ABOVE_PREDICTION, ModelEffect, PredictedSigma, RunReport, Shift,
    TemperatureTrace, TraceWindow, model_effects,
};
pub use motion::{MotionCheck, MotionWindow, MotionWorst};

use crate::{ReportError, Result, io_err};
use std::fs;
use std::path::{Path, PathBuf};

/// Names of the files [`write_report`] writes into the run directory.
pub const REPORT_MD: &str = "report.md";
pub const REPORT_HTML: &str = "report.html";
pub const REPORT_JSON: &str = "report.json";

/// The files written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReportPaths {
    pub markdown: PathBuf,
    pub html: PathBuf,
    pub json: PathBuf,
}

fn write_atomic(path: &Path, text: &str) -> Result<()> {
    crate::atomic::write_replacing(path, text.as_bytes())
}

/// The key of `report.json`'s seal, its last: `sha256:` + the hex SHA-256
/// of the file's text without that line (and the comma before it), so a
/// number changed by hand is refused when the report is read back. The text
/// is hashed as written (not re-encoded): JSON floats need not read back to
/// the same digits.
pub const SEAL_KEY: &str = "seal";

fn seal_of(unsealed: &str) -> String {
    format!("sha256:{}", crate::calfile::sha256_hex(unsealed.as_bytes()))
}

/// `report.json`'s text: the report, pretty-printed, with its seal as the
/// last key.
pub fn sealed_json(r: &RunReport) -> Result<String> {
    let body = serde_json::to_string_pretty(r).map_err(|e| ReportError::Input {
        what: "run report",
        field: "(serialisation)".into(),
        reason: e.to_string(),
    })?;
    let open = body
        .strip_suffix('}')
        .expect("a RunReport serialises as a JSON object")
        .trim_end();
    Ok(format!(
        "{open},\n  \"{SEAL_KEY}\": \"{}\"\n}}\n",
        seal_of(&body)
    ))
}

/// The seal at the end of `text` and the text it covers, when it is there.
fn split_seal(text: &str) -> Option<(String, String)> {
    let key = format!(",\n  \"{SEAL_KEY}\": \"");
    let at = text.rfind(&key)?;
    let seal = text[at + key.len()..].strip_suffix("\"\n}\n")?;
    if seal.contains('"') {
        return None;
    }
    Some((seal.to_string(), format!("{}\n}}", &text[..at])))
}

/// Write `report.md`, `report.html` and `report.json` (sealed) into `dir`
/// (each replaced atomically).
pub fn write_report(dir: &Path, r: &RunReport) -> Result<ReportPaths> {
    fs::create_dir_all(dir).map_err(io_err(dir, "create directory"))?;
    let md = render_markdown(r)?;
    let html = render_html(r)?;
    let json = sealed_json(r)?;
    let paths = ReportPaths {
        markdown: dir.join(REPORT_MD),
        html: dir.join(REPORT_HTML),
        json: dir.join(REPORT_JSON),
    };
    write_atomic(&paths.json, &json)?;
    write_atomic(&paths.markdown, &md)?;
    write_atomic(&paths.html, &html)?;
    Ok(paths)
}

/// Read a run directory's `report.json`: a syntax error names the line; a
/// missing seal, or one that does not match the text (a value edited by
/// hand, the file rewritten or corrupted), is refused.
pub fn load_run_report(run_dir: &Path) -> Result<RunReport> {
    let path = run_dir.join(REPORT_JSON);
    let text = fs::read_to_string(&path).map_err(io_err(&path, "read"))?;
    parse_run_report(&text, &path)
}

/// [`load_run_report`] of text already read; `path` names it in errors.
pub fn parse_run_report(text: &str, path: &Path) -> Result<RunReport> {
    let parse = |e: serde_json::Error| ReportError::Parse {
        path: path.to_path_buf(),
        message: format!("line {}: {e}", e.line()),
    };
    serde_json::from_str::<serde::de::IgnoredAny>(text).map_err(parse)?;
    let Some((stored, unsealed)) = split_seal(text) else {
        return Err(ReportError::Field {
            path: path.to_path_buf(),
            field: SEAL_KEY.into(),
            reason: "missing as the last line before the closing brace: the report was written \
                     before reports were sealed, or rewritten by hand; rebuild it from the run's \
                     captures (remove report.json, then `station report <run-dir>`)"
                .into(),
        });
    };
    let computed = seal_of(&unsealed);
    if stored != computed {
        return Err(ReportError::Checksum {
            path: path.to_path_buf(),
            stored,
            computed,
        });
    }
    serde_json::from_str(&unsealed).map_err(parse)
}

/// `station report <run-dir>`: redraw `report.md` and `report.html` from
/// the run directory's `report.json` alone.
pub fn rebuild_report(run_dir: &Path) -> Result<ReportPaths> {
    let r = load_run_report(run_dir)?;
    write_report(run_dir, &r)
}
