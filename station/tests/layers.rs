//! The station crate's layers, checked from its source: every module imports
//! only from its own layer or the layers below it, and no two modules import
//! each other in a circle (inside a layer too).
//!
//! The order is written once, in [`LAYERS`]; a new top-level module of
//! `station/src` must be placed in it. Imports are read as `crate::` and
//! `super::` paths (grouped `use crate::{a, b::{c, d}}` too), comments and
//! `#[cfg(test)]` parts left out.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The layers from the top down: each may import those after it, never
/// those before it.
const LAYERS: &[&str] = &[
    // One small function per `station` subcommand; nothing imports them.
    "commands", // The argument types: parsed by `main`, read by the commands only.
    "cli", // Consumers of the session's event stream: JSON lines, the terminal UI.
    "outputs", // The one place that owns a run.
    "session", // Real or simulated devices opened from the configuration.
    "devices", "config", "hint", // Exit codes and error printing.
    "exit",
];

/// A module's path inside the crate: `session/engine.rs` is
/// `["session", "engine"]`, `outputs/tui/mod.rs` is `["outputs", "tui"]`.
fn module_path(rel: &str) -> Vec<String> {
    let rel = rel.strip_suffix(".rs").unwrap_or(rel);
    let mut parts: Vec<String> = rel.split('/').map(str::to_string).collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    parts
}

/// The source without comments, string literals and test modules.
fn code_of(text: &str) -> String {
    let text = text.split("#[cfg(test)]").next().unwrap_or("");
    let mut out = String::with_capacity(text.len());
    let b = text.as_bytes();
    let mut i = 0;
    while i < b.len() {
        if b[i..].starts_with(b"//") {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if b[i..].starts_with(b"/*") {
            let end = text[i + 2..].find("*/").map_or(b.len(), |e| i + 2 + e + 2);
            i = end;
        } else if b[i] == b'"' {
            i += 1;
            while i < b.len() && b[i] != b'"' {
                if b[i] == b'\\' {
                    i += 1;
                }
                i += 1;
            }
            i += 1;
            out.push_str("\"\"");
        } else if b[i] == b'\'' && i + 2 < b.len() && (b[i + 2] == b'\'' || b[i + 1] == b'\\') {
            // A char literal ('"', '\n'), not a lifetime.
            let end = text[i + 1..].find('\'').map_or(b.len(), |e| i + 1 + e + 1);
            i = end.max(i + 3);
        } else {
            out.push(b[i] as char);
            i += 1;
        }
    }
    out
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// The paths of one use tree at `s` (after `crate::` or `super::`):
/// `a::b::C` is one path, `a::{b, c::d}` two.
fn use_tree(s: &str) -> (Vec<Vec<String>>, usize) {
    let mut prefix = Vec::new();
    let mut i = 0;
    let chars: Vec<char> = s.chars().collect();
    loop {
        if chars.get(i) == Some(&'{') {
            i += 1;
            let mut paths = Vec::new();
            loop {
                while chars.get(i).is_some_and(|c| c.is_whitespace() || *c == ',') {
                    i += 1;
                }
                if chars.get(i).is_none_or(|c| *c == '}') {
                    i += 1;
                    break;
                }
                let rest: String = chars[i..].iter().collect();
                let (inner, used) = use_tree(&rest);
                i += used.max(1);
                for p in inner {
                    let mut full = prefix.clone();
                    full.extend(p.into_iter().filter(|x| x != "self"));
                    paths.push(full);
                }
                // Skip `as name` and anything else up to the next item.
                while chars.get(i).is_some_and(|c| *c != ',' && *c != '}') {
                    i += 1;
                }
            }
            return (paths, i);
        }
        let start = i;
        while i < chars.len() && is_ident(chars[i]) {
            i += 1;
        }
        if i > start {
            prefix.push(chars[start..i].iter().collect::<String>());
        }
        if chars[i..].starts_with(&[':', ':']) {
            i += 2;
            continue;
        }
        return (vec![prefix], i);
    }
}

/// Every module path `code` refers to, as written (not yet resolved).
fn references(code: &str, here: &[String]) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    for (anchor, base) in [("crate::", Vec::new()), ("super::", here_parent(here))] {
        let mut from = 0;
        while let Some(k) = code[from..].find(anchor) {
            let at = from + k;
            from = at + anchor.len();
            if at > 0 && code[..at].chars().last().is_some_and(is_ident) {
                continue;
            }
            for p in use_tree(&code[from..]).0 {
                let mut full = base.clone();
                full.extend(p);
                out.push(full);
            }
        }
    }
    out
}

fn here_parent(here: &[String]) -> Vec<String> {
    here[..here.len().saturating_sub(1)].to_vec()
}

/// Problems of a crate given as (path under src, text): unknown top-level
/// modules, imports from a layer above, cycles between modules.
fn check(files: &[(String, String)], layers: &[&str]) -> Vec<String> {
    let modules: BTreeMap<Vec<String>, &str> = files
        .iter()
        .map(|(rel, _)| (module_path(rel), rel.as_str()))
        .collect();
    let rank = |m: &[String]| {
        layers
            .iter()
            .position(|l| m.first().is_some_and(|f| f == l))
    };
    let mut problems = Vec::new();
    let mut graph: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for (rel, text) in files {
        let here = module_path(rel);
        if matches!(here.as_slice(), [m] if m == "lib" || m == "main") {
            continue;
        }
        let Some(my_rank) = rank(&here) else {
            problems.push(format!(
                "{rel}: top-level module '{}' is in no layer: place it in LAYERS",
                here[0]
            ));
            continue;
        };
        for path in references(&code_of(text), &here) {
            // The longest prefix that names a module of this crate.
            let Some(target) = (1..=path.len())
                .rev()
                .map(|n| path[..n].to_vec())
                .find(|p| modules.contains_key(p))
            else {
                continue;
            };
            if target == here {
                continue;
            }
            match rank(&target) {
                Some(r) if r < my_rank => problems.push(format!(
                    "{rel} imports crate::{} from layer '{}', above its own layer '{}'",
                    path.join("::"),
                    layers[r],
                    layers[my_rank]
                )),
                _ => {}
            }
            graph.entry(here.clone()).or_default().insert(target);
        }
    }
    for cycle in cycles(&graph) {
        let names: Vec<String> = cycle.iter().map(|m| modules[m].to_string()).collect();
        problems.push(format!(
            "modules import each other in a circle: {}",
            names.join(" -> ")
        ));
    }
    problems
}

/// One cycle per strongly connected component of more than one module.
fn cycles(graph: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>) -> Vec<Vec<Vec<String>>> {
    // Reachability by depth-first search: small graphs, clarity over speed.
    let reach = |from: &Vec<String>| {
        let mut seen = BTreeSet::new();
        let mut stack = vec![from.clone()];
        while let Some(m) = stack.pop() {
            for n in graph.get(&m).into_iter().flatten() {
                if seen.insert(n.clone()) {
                    stack.push(n.clone());
                }
            }
        }
        seen
    };
    let reached: BTreeMap<_, _> = graph.keys().map(|m| (m.clone(), reach(m))).collect();
    let mut done = BTreeSet::new();
    let mut out = Vec::new();
    for m in graph.keys() {
        if done.contains(m) || !reached[m].contains(m) {
            continue;
        }
        let comp: Vec<Vec<String>> = reached[m]
            .iter()
            .filter(|n| reached.get(*n).is_some_and(|r| r.contains(m)))
            .cloned()
            .collect();
        done.extend(comp.iter().cloned());
        out.push(comp);
    }
    out
}

fn sources(dir: &Path, root: &Path, out: &mut Vec<(String, String)>) {
    for e in std::fs::read_dir(dir).expect("read station/src") {
        let p = e.expect("dir entry").path();
        if p.is_dir() {
            sources(&p, root, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            let rel = p.strip_prefix(root).expect("under src");
            let rel = rel.to_string_lossy().replace('\\', "/");
            out.push((rel, std::fs::read_to_string(&p).expect("read source")));
        }
    }
}

#[test]
fn the_station_crate_imports_only_downwards_and_has_no_cycles() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&root, &root, &mut files);
    assert!(files.len() > 20, "found only {} source files", files.len());
    let problems = check(&files, LAYERS);
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

fn f(rel: &str, text: &str) -> (String, String) {
    (rel.to_string(), text.to_string())
}

#[test]
fn an_upward_import_is_found_with_the_file_and_both_layers() {
    let files = [
        f("lower/a.rs", "use crate::upper::b::Thing;\n"),
        f("upper/b.rs", "use crate::lower::a::Other;\n"),
        f("upper/mod.rs", "pub mod b;\n"),
        f("lower/mod.rs", "pub mod a;\n"),
    ];
    let p = check(&files, &["upper", "lower"]);
    assert!(
        p.iter().any(|p| p
            == "lower/a.rs imports crate::upper::b::Thing from layer 'upper', above its own layer 'lower'"),
        "{p:#?}"
    );
    assert!(
        p.iter()
            .any(|p| p.contains("circle") && p.contains("lower/a.rs") && p.contains("upper/b.rs")),
        "{p:#?}"
    );
}

#[test]
fn grouped_super_and_expression_paths_count_comments_and_strings_do_not() {
    let files = [
        f(
            "low/x.rs",
            "// crate::high::y is only mentioned\n/// see [`crate::high::y`]\nfn a() { let s = \"crate::high::y\"; }\n",
        ),
        f("high/y.rs", "fn b() { super::z::go(); }\n"),
        f("high/z.rs", "use crate::{low::x, high::{y as why}};\n"),
        f("low/w.rs", "fn c() { crate::high::z::go(); }\n"),
    ];
    let p = check(&files, &["high", "low"]);
    assert_eq!(
        p,
        vec![
            "low/w.rs imports crate::high::z::go from layer 'high', above its own layer 'low'"
                .to_string(),
            "modules import each other in a circle: high/y.rs -> high/z.rs".to_string(),
        ]
    );
}

#[test]
fn a_module_in_no_layer_is_named() {
    let files = [f("stray.rs", "pub fn x() {}\n")];
    assert_eq!(
        check(&files, &["a"]),
        vec!["stray.rs: top-level module 'stray' is in no layer: place it in LAYERS".to_string()]
    );
}
