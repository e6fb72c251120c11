//! The report as a document: [`Block`]s (headings, paragraphs, lists,
//! tables, plots) that the Markdown and HTML renderers both draw, and the
//! cell formatting the sections share.

use crate::calfile::ChipEntry;

pub(crate) fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x * x;
        n += 1;
    }
    (s / n.max(1) as f64).sqrt()
}

pub(crate) fn hms(s: i64) -> String {
    format!("{} h {:02} min {:02} s", s / 3600, (s / 60) % 60, s % 60)
}

pub(crate) fn v3(v: &[f64; 3], prec: usize) -> String {
    format!("{:.p$} / {:.p$} / {:.p$}", v[0], v[1], v[2], p = prec)
}

pub(crate) fn max3(v: &[f64; 3]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

pub(crate) fn verdict_word(pass: bool) -> &'static str {
    if pass { "PASS" } else { "FAIL" }
}

pub(crate) fn chip_status(c: &ChipEntry) -> String {
    if !c.calibrated {
        "not calibrated".into()
    } else {
        verdict_word(c.verification.pass).into()
    }
}

/// A chip without a calibration: its index, status and why, then blanks.
pub(crate) fn uncalibrated_row(c: &ChipEntry, columns: usize) -> Vec<String> {
    let mut row = vec![
        c.index.to_string(),
        chip_status(c),
        c.failure.clone().unwrap_or_default(),
    ];
    row.resize(columns, String::new());
    row
}

/// A table: header and rows of cells (plain text; escaped for HTML).
pub(crate) struct Table {
    pub(crate) header: Vec<String>,
    pub(crate) rows: Vec<Vec<String>>,
}

impl Table {
    pub(crate) fn new(header: &[&str]) -> Self {
        Table {
            header: header.iter().map(|s| s.to_string()).collect(),
            rows: Vec::new(),
        }
    }
    pub(crate) fn row(&mut self, cells: Vec<String>) {
        self.rows.push(cells);
    }
    pub(crate) fn markdown(&self) -> String {
        let cell = |s: &str| s.replace('|', "\\|");
        let mut out = format!(
            "| {} |\n",
            self.header
                .iter()
                .map(|h| cell(h))
                .collect::<Vec<_>>()
                .join(" | ")
        );
        out += &format!("|{}\n", "---|".repeat(self.header.len()));
        for r in &self.rows {
            out += &format!(
                "| {} |\n",
                r.iter().map(|h| cell(h)).collect::<Vec<_>>().join(" | ")
            );
        }
        out
    }
    pub(crate) fn html(&self) -> String {
        let mut out = String::from("<table>\n<thead><tr>");
        for h in &self.header {
            out += &format!("<th>{}</th>", esc(h));
        }
        out += "</tr></thead>\n<tbody>\n";
        for r in &self.rows {
            out += "<tr>";
            for c in r {
                let class = match c.as_str() {
                    "PASS" => " class=\"pass\"",
                    "FAIL" | "not calibrated" => " class=\"fail\"",
                    _ => "",
                };
                out += &format!("<td{class}>{}</td>", esc(c));
            }
            out += "</tr>\n";
        }
        out + "</tbody>\n</table>\n"
    }
}

/// Escape text for HTML element content and attribute values (`&`, `<`,
/// `>`, both quotes), by the `html-escape` crate.
pub fn esc(s: &str) -> String {
    html_escape::encode_quoted_attribute(s).into_owned()
}

/// A section of the report: heading, paragraphs, tables, plots (HTML only).
pub(crate) enum Block {
    Heading(String),
    Para(String),
    List(Vec<String>),
    Table(Table),
    Plot(String),
}
