use crate::fixture::fixture;
use crate::synth::Synth;
use procedures::device::LinkCounters;
use procedures::fusion::Compensator;
use procedures::signal::NoiseDensity;
use procedures::timeline::Purpose;
use reports::allan::{BoardAllan, board_allan};
use reports::report::{RunReport, rebuild_report, render_html, render_markdown, write_report};
use std::sync::OnceLock;

fn allan() -> &'static BoardAllan {
    static A: OnceLock<BoardAllan> = OnceLock::new();
    A.get_or_init(|| {
        let mut s = Synth::new(8, NoiseDensity::ICM20602);
        let w = s.still("static record", Purpose::Verify, [0.0; 3], 60.0);
        let comps: Vec<Option<Compensator>> = (0..16)
            .map(|i| Some(Compensator::new(&s.truth_cal(i)).unwrap()))
            .collect();
        board_allan(&w, &s.geometry, &comps, s.cfg.period_s()).unwrap()
    })
}

pub(crate) fn run_report(with_allan: bool) -> RunReport {
    let f = fixture();
    RunReport {
        calibration: f.file.clone(),
        calibration_path: Some("calibrations/A16-000123/20261213T093553Z.toml".into()),
        started_utc: "2026-12-13T08:31:02Z".into(),
        finished_utc: "2026-12-13T09:35:53Z".into(),
        table_time_s: Some(3601.2),
        counters: LinkCounters {
            frames: 778_812,
            sample_frames: 778_800,
            reply_frames: 12,
            crc_failures: 3,
            resyncs: 117,
            lost_frames: 4,
            overflow_flags: 0,
            link_drop_flags: 0,
            bytes: 340_000_000,
        },
        verification: Some(f.verification.clone()),
        allan: with_allan.then(|| allan().clone()),
        notes: vec!["step 'accel pose 3' repeated once: table not settled".into()],
        predicted: [
            ("accel-K", 23.8, "ppm"),
            ("accel-b", 28.34, "ug"),
            ("gyro-K", 32.37, "ppm"),
            ("gyro-b", 2.846, "dph"),
        ]
        .into_iter()
        .map(|(g, s, u)| reports::report::PredictedSigma {
            group: g.into(),
            sigma: s,
            unit: u.into(),
        })
        .collect(),
        temperature: None,
        model_effect: Vec::new(),
        thermal: None,
        motion: None,
    }
}

#[test]
fn markdown_report() {
    let md = render_markdown(&run_report(true)).unwrap();
    // Verdict first, then the tables.
    let verdict = md.find("| Verdict | FAIL |").unwrap();
    assert!(verdict < md.find("## Accelerometers").unwrap());
    insta::assert_snapshot!("report_md", md);
}

#[test]
fn a_chip_far_above_the_prediction_is_flagged() {
    let mut r = run_report(false);
    // The fixture's chips reach 0.72 deg/h; a plan predicting 0.3 flags them.
    r.predicted[3].sigma = 0.3;
    r.calibration.chip[1].gyro.as_mut().unwrap().bias_sigma_dps = [0.0; 3];
    let md = render_markdown(&r).unwrap();
    let line = |chip: &str| {
        md.lines()
            .find(|l| l.starts_with(&format!("| {chip} | 10.000")))
            .unwrap()
            .to_string()
    };
    assert!(
        line("0").contains("far above the prediction (gyro-b)"),
        "{}",
        line("0")
    );
    assert!(line("1").ends_with("| ok |"), "{}", line("1"));
}

/// Tags must nest and close (void elements excepted); returns the tag count.
fn check_well_formed(html: &str) -> usize {
    const VOID: [&str; 6] = ["meta", "br", "img", "hr", "input", "link"];
    let mut stack: Vec<String> = Vec::new();
    let mut count = 0;
    let mut rest = html;
    while let Some(start) = rest.find('<') {
        let end = rest[start..].find('>').expect("unclosed tag") + start;
        let tag = &rest[start + 1..end];
        rest = &rest[end + 1..];
        count += 1;
        if tag.starts_with('!') || tag.starts_with('?') {
            continue;
        }
        let self_closing = tag.ends_with('/');
        let name: String = tag
            .trim_start_matches('/')
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == ':')
            .collect();
        assert!(!name.is_empty(), "bad tag <{tag}>");
        if tag.starts_with('/') {
            let open = stack
                .pop()
                .unwrap_or_else(|| panic!("</{name}> closes nothing"));
            assert_eq!(open, name, "</{name}> closes <{open}>");
        } else if !self_closing && !VOID.contains(&name.as_str()) {
            stack.push(name);
        }
    }
    assert!(stack.is_empty(), "unclosed: {stack:?}");
    count
}

#[test]
fn html_report_is_self_contained_and_well_formed() {
    let html = render_html(&run_report(true)).unwrap();
    assert!(html.starts_with("<!DOCTYPE html>"));
    assert!(check_well_formed(&html) > 500);
    let lower = html.to_lowercase();
    for forbidden in [
        "<script", "<link", "<img", "<iframe", "src=", "@import", "url(", "href=",
    ] {
        assert!(!lower.contains(forbidden), "contains {forbidden}");
    }
    // The only URL allowed is the SVG namespace name (not fetched).
    let urls = lower.matches("http").count();
    let ns = lower
        .matches("xmlns=\"http://www.w3.org/2000/svg\"")
        .count();
    assert_eq!(urls, ns);
    // Plots: spread x6, residuals x2, poses, rotations, Allan x2.
    assert_eq!(html.matches("<svg").count(), 12);
    assert!(html.contains("Allan deviation: single chips vs fused array"));
    // Text from the device and the operator is escaped.
    assert!(html.contains("J. O&#x27;Neil &lt;line 3&gt;"));
    assert!(!html.contains("<line 3>"));
    // Without a long static record there is no Allan plot.
    let html = render_html(&run_report(false)).unwrap();
    check_well_formed(&html);
    assert_eq!(html.matches("<svg").count(), 10);
}

#[test]
fn the_report_is_rebuilt_from_the_run_directory_alone() {
    let dir = tempfile::tempdir().unwrap();
    let r = run_report(true);
    let p = write_report(dir.path(), &r).unwrap();
    let md = std::fs::read_to_string(&p.markdown).unwrap();
    let html = std::fs::read_to_string(&p.html).unwrap();
    std::fs::remove_file(&p.markdown).unwrap();
    std::fs::remove_file(&p.html).unwrap();
    let q = rebuild_report(dir.path()).unwrap();
    assert_eq!(std::fs::read_to_string(&q.markdown).unwrap(), md);
    assert_eq!(std::fs::read_to_string(&q.html).unwrap(), html);
    // A damaged report.json is named.
    std::fs::write(&p.json, "{").unwrap();
    let e = rebuild_report(dir.path()).unwrap_err().to_string();
    assert!(e.contains("report.json") && e.contains("line 1"), "{e}");
}

/// `report.json` is sealed: one digit changed by hand, or the seal removed,
/// is refused by name.
#[test]
fn a_report_json_changed_by_hand_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = write_report(dir.path(), &run_report(false)).unwrap();
    let text = std::fs::read_to_string(&p.json).unwrap();
    assert!(text.contains("\"seal\": \"sha256:"));
    reports::report::load_run_report(dir.path()).expect("the written report loads");
    // One digit of the first accelerometer K, the next digit up.
    let at = text.find("\"k\": [").unwrap();
    let d = at + text[at..].find(|c: char| c.is_ascii_digit()).unwrap();
    let digit = text.as_bytes()[d];
    let changed = if digit == b'9' {
        '8'
    } else {
        (digit + 1) as char
    };
    let mut edited = text.clone();
    edited.replace_range(d..d + 1, &changed.to_string());
    std::fs::write(&p.json, &edited).unwrap();
    let e = rebuild_report(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("report.json") && e.contains("checksum mismatch"),
        "{e}"
    );
    // Without its seal.
    let unsealed: String = text
        .lines()
        .filter(|l| !l.contains("\"seal\""))
        .collect::<Vec<_>>()
        .join("\n")
        .replace(",\n}", "\n}");
    std::fs::write(&p.json, &unsealed).unwrap();
    let e = rebuild_report(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("report.json") && e.contains("'seal': missing"),
        "{e}"
    );
}

/// Writes the fixture's report to $REPORT_DUMP_DIR (default /tmp/report-dump)
/// for a person to look at: `cargo test -p reports -- --ignored dump`.
#[test]
#[ignore]
fn dump_for_inspection() {
    let dir = std::env::var("REPORT_DUMP_DIR").unwrap_or_else(|_| "/tmp/report-dump".into());
    let p = write_report(std::path::Path::new(&dir), &run_report(true)).unwrap();
    assert!(p.html.exists());
}
