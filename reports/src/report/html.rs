//! The HTML renderer: one self-contained file, inline CSS and SVG.

use super::RunReport;
use super::doc::{Block, esc, verdict_word};
use super::sections::blocks;
use crate::Result;
use crate::thermal_report::ThermalReport;

const CSS: &str = "body{font-family:sans-serif;margin:2em;color:#222}\
table{border-collapse:collapse;margin:1em 0;font-size:0.9em}\
th,td{border:1px solid #bbb;padding:3px 8px;text-align:left}\
th{background:#eee}td.pass{color:#070;font-weight:bold}td.fail{color:#b00;font-weight:bold}\
.verdict{font-size:1.4em;font-weight:bold}.pass{color:#070}.fail{color:#b00}\
figure{margin:1em 0}svg{max-width:100%;height:auto}";

/// The HTML report: one file, inline CSS and SVG, no scripts or links.
pub fn render_html(r: &RunReport) -> Result<String> {
    let c = &r.calibration;
    let title = format!("Calibration report: board {}", c.board.serial);
    let mut out = format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<h1>{}</h1>\n<p class=\"verdict {}\">{}</p>\n",
        esc(&title),
        esc(&title),
        if c.verdict.pass { "pass" } else { "fail" },
        verdict_word(c.verdict.pass)
    );
    for b in blocks(r, true)? {
        match b {
            Block::Heading(h) => out += &format!("<h2>{}</h2>\n", esc(&h)),
            Block::Para(p) => out += &format!("<p>{}</p>\n", esc(&p)),
            Block::List(items) => {
                out += "<ul>\n";
                for i in items {
                    out += &format!("<li>{}</li>\n", esc(&i));
                }
                out += "</ul>\n";
            }
            Block::Table(t) => out += &t.html(),
            Block::Plot(svg) => {
                // Drop any XML prolog: inline SVG in HTML starts at <svg.
                let start = svg.find("<svg").unwrap_or(0);
                out += &format!("<figure>\n{}\n</figure>\n", &svg[start..]);
            }
        }
    }
    if let Some(t) = &r.thermal {
        out += &ThermalReport::of(&r.calibration, t).html()?;
    }
    out += "</body>\n</html>\n";
    Ok(out)
}
