//! The core knows tables by what they do, never by make: its sources name
//! no make, no make's wire words and none of the station's files or
//! commands, and the crate depends on nothing that does (the type-level
//! half: with no path to `drivers` or `station`, no make-specific type can
//! reach the core's signatures).

use std::path::{Path, PathBuf};

/// Words that belong to a make's protocol or to the station, not the core.
/// Matched case-sensitively, except the make names (any case).
const MAKE_NAMES: &[&str] = &[
    "rtc3",
    "rtc-3",
    "acutrol",
    "acutronic",
    "p300",
    "scp220",
    "scp-220",
];
const WIRE_WORDS: &[&str] = &[
    "MARK",
    "STATUS?",
    "*IDN?",
    "AXES?",
    "LIM?",
    "HELLO",
    "! DONE",
    "DONE",
    "MOVR",
    "PROF ",
    "WDOG",
    "STOP ALL",
    "ARM ALL",
    "DISARM",
    "RESET",
    "0x18",
    "SYNC OUT",
    ":Mode:",
    ":Demand:",
    ":Interlock:",
    "stat::",
    "FAULT_BITS",
    "DRIVE_FAULT",
    "MON?",
    "TEMP?",
    "ALARM?",
    "MODE,",
    "RUN PRGM",
    "NA:",
];
const STATION_WORDS: &[&str] = &[
    "station.toml",
    "station resume",
    "/dev/serial",
    "dialout",
    "--clear-faults",
];

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Whole-word match for the all-capital wire words (so `MARK` does not
/// hit `MarkLabel` nor `REMARK`-like identifiers of the core).
fn has_word(line: &str, w: &str) -> bool {
    let is_ident = |c: char| c.is_ascii_alphanumeric() || c == '_';
    line.match_indices(w).any(|(i, _)| {
        let before = line[..i].chars().next_back();
        let after = line[i + w.len()..].chars().next();
        !before.is_some_and(|c| is_ident(c) && w.starts_with(is_ident))
            && !after.is_some_and(|c| is_ident(c) && w.ends_with(is_ident))
    })
}

fn offences(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let lower = line.to_ascii_lowercase();
        for w in MAKE_NAMES {
            if lower.contains(w) {
                out.push(format!("line {}: make name '{w}': {line}", n + 1));
            }
        }
        for w in WIRE_WORDS.iter().chain(STATION_WORDS) {
            if has_word(line, w) {
                out.push(format!("line {}: '{w}': {line}", n + 1));
            }
        }
    }
    out
}

#[test]
fn the_scan_finds_what_it_looks_for() {
    // The scan itself can fail: each kind of word is caught, word bounds hold.
    assert_eq!(offences("let t = Rtc3Client::new();").len(), 1);
    assert_eq!(offences("// speaks to an ACUTROL3000").len(), 1);
    assert_eq!(offences("wait for `! DONE`").len(), 2);
    assert_eq!(offences("send MARK now").len(), 1);
    assert_eq!(offences("see station.toml").len(), 1);
    assert!(offences("MarkLabel::MotionStart; a time mark").is_empty());
    assert!(offences("let done = true; // DONEs").is_empty());
}

#[test]
fn the_core_sources_name_no_make() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    sources(&root.join("src"), &mut files);
    assert!(files.len() > 10, "found only {files:?}");
    let mut all = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        for o in offences(&text) {
            all.push(format!("{}: {o}", f.strip_prefix(root).unwrap().display()));
        }
    }
    assert!(
        all.is_empty(),
        "the core names makes or the station:\n{}",
        all.join("\n")
    );
}

#[test]
fn the_core_depends_on_nothing_that_names_a_make() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let manifest: toml::Table = std::fs::read_to_string(root.join("Cargo.toml"))
        .unwrap()
        .parse()
        .unwrap();
    for section in ["dependencies", "dev-dependencies", "build-dependencies"] {
        let Some(deps) = manifest.get(section).and_then(|d| d.as_table()) else {
            continue;
        };
        for name in deps.keys() {
            let n = name.to_ascii_lowercase();
            assert!(
                !["drivers", "station", "reports", "tests"].contains(&n.as_str())
                    && MAKE_NAMES.iter().all(|m| !n.contains(m)),
                "procedures' {section} names '{name}'"
            );
        }
    }
}
