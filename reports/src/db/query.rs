//! What the station answers: a board's history, the yield, SPC.

use super::Db;
use super::backend::Value;
use crate::Result;
use serde::Serialize;
use std::collections::BTreeMap;

// ---------------------------------------------------------------- history

/// One parameter of one calibration against the calibration before.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Change {
    /// -1: the board / array.
    pub chip: i64,
    pub name: String,
    pub unit: String,
    pub value: f64,
    pub sigma: Option<f64>,
    pub previous: Option<f64>,
    /// value - previous, in the parameter's unit.
    pub delta: Option<f64>,
    /// delta / sqrt(sigma^2 + sigma_previous^2).
    pub delta_sigmas: Option<f64>,
}

/// One calibration of a board.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Calibration {
    pub serial: String,
    pub run_id: String,
    pub calibrated_utc: String,
    pub station_id: String,
    pub software_version: String,
    pub operator: String,
    pub firmware: String,
    pub outcome: String,
    pub failures: Vec<String>,
    pub chips_passed: i64,
    pub chips_failed: i64,
    /// "reference", "quick", "custom", or "verify" for a verification run.
    pub plan: String,
    /// A verification run: the calibration it judged.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub verifies: Option<Verified>,
    pub parameters: Vec<Change>,
}

/// The calibration a verification run judged, and the run that made it
/// (found by the calibration file's sha256, else by its capture's).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verified {
    pub calibration_path: String,
    pub calibration_sha256: String,
    pub calibrated_utc: String,
    /// None: the calibrating run is not in this database.
    pub calibration_run_id: Option<String>,
}

fn lines(s: &Value) -> Vec<String> {
    s.text()
        .lines()
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect()
}

impl Db {
    /// Every calibration of `serial`, oldest first, each parameter with its
    /// change from the calibration before.
    pub fn history(&mut self, serial: &str) -> Result<Vec<Calibration>> {
        let rows = self.query(
            "SELECT rb.run_id, rb.calibrated_utc, r.station_id, r.software_version, r.operator, rb.firmware, rb.outcome, rb.failures, rb.chips_passed, rb.chips_failed, \
               r.plan_name, v.calibration_path, v.calibration_sha256, v.calibrated_utc, \
               COALESCE((SELECT MIN(f.run_id) FROM files f WHERE f.sha256 = v.calibration_sha256 AND f.kind = 'calibration'), \
                        (SELECT MIN(f.run_id) FROM files f WHERE f.sha256 = v.capture_sha256 AND f.kind = 'capture' AND f.serial = rb.serial)) \
             FROM run_boards rb JOIN runs r ON r.run_id = rb.run_id \
             LEFT JOIN verifications v ON v.run_id = rb.run_id AND v.serial = rb.serial \
             WHERE rb.serial = ? ORDER BY rb.calibrated_utc, rb.run_id",
            &[serial.into()],
        )?;
        let params = self.query(
            "SELECT run_id, chip, name, value, sigma, unit FROM parameters WHERE serial = ? ORDER BY chip, name",
            &[serial.into()],
        )?;
        let mut by_run: BTreeMap<String, Vec<&Vec<Value>>> = BTreeMap::new();
        for p in &params {
            by_run.entry(p[0].text()).or_default().push(p);
        }
        let mut last: BTreeMap<(i64, String), (f64, Option<f64>)> = BTreeMap::new();
        let mut out = Vec::new();
        for r in rows {
            let run_id = r[0].text();
            let mut changes = Vec::new();
            for p in by_run.get(&run_id).map(Vec::as_slice).unwrap_or(&[]) {
                let chip = p[1].as_i64().unwrap_or(-1);
                let name = p[2].text();
                let value = p[3].as_f64().unwrap_or(f64::NAN);
                let sigma = p[4].as_f64();
                let prev = last.insert((chip, name.clone()), (value, sigma));
                let delta = prev.map(|(v, _)| value - v);
                let delta_sigmas = match (delta, sigma, prev.and_then(|(_, s)| s)) {
                    (Some(d), Some(s), Some(ps)) if s.hypot(ps) > 0.0 => Some(d / s.hypot(ps)),
                    _ => None,
                };
                changes.push(Change {
                    chip,
                    name,
                    unit: p[5].text(),
                    value,
                    sigma,
                    previous: prev.map(|(v, _)| v),
                    delta,
                    delta_sigmas,
                });
            }
            out.push(Calibration {
                serial: serial.to_string(),
                run_id,
                calibrated_utc: r[1].text(),
                station_id: r[2].text(),
                software_version: r[3].text(),
                operator: r[4].text(),
                firmware: r[5].text(),
                outcome: r[6].text(),
                failures: lines(&r[7]),
                chips_passed: r[8].as_i64().unwrap_or(0),
                chips_failed: r[9].as_i64().unwrap_or(0),
                plan: r[10].text(),
                verifies: r[11].as_str().map(|path| Verified {
                    calibration_path: path.to_string(),
                    calibration_sha256: r[12].text(),
                    calibrated_utc: r[13].text(),
                    calibration_run_id: r[14].as_str().map(str::to_string),
                }),
                parameters: changes,
            });
        }
        Ok(out)
    }
}

/// The history as people read it: one block per calibration, the
/// parameters that moved most (in sigmas) listed under it.
pub fn render_history(serial: &str, h: &[Calibration], top: usize) -> String {
    let mut s = String::new();
    if h.is_empty() {
        s.push_str(&format!("board '{serial}': no calibration recorded\n"));
        return s;
    }
    let verifications = h.iter().filter(|c| c.verifies.is_some()).count();
    s.push_str(&format!(
        "board '{serial}': {} calibration(s){}\n",
        h.len() - verifications,
        if verifications > 0 {
            format!(", {verifications} verification run(s)")
        } else {
            String::new()
        }
    ));
    for (i, c) in h.iter().enumerate() {
        s.push_str(&format!(
            "\n#{} {}  {}  station {} (software {})  operator '{}'  firmware {}  chips {} pass / {} fail  run {}\n",
            i + 1,
            c.calibrated_utc,
            c.outcome,
            c.station_id,
            c.software_version,
            c.operator,
            c.firmware,
            c.chips_passed,
            c.chips_failed,
            c.run_id
        ));
        for f in &c.failures {
            s.push_str(&format!("   failure: {f}\n"));
        }
        if let Some(v) = &c.verifies {
            s.push_str(&format!(
                "   verification of the calibration made {} ('{}', sha256 {}), calibrated by run {}\n",
                v.calibrated_utc,
                v.calibration_path,
                v.calibration_sha256.get(..12).unwrap_or(&v.calibration_sha256),
                v.calibration_run_id.as_deref().unwrap_or("(not in this database)")
            ));
            continue;
        }
        if c.parameters.iter().all(|p| p.previous.is_none()) {
            s.push_str(&format!(
                "   {} parameters recorded (first calibration)\n",
                c.parameters.len()
            ));
            continue;
        }
        let mut moved: Vec<&Change> = c.parameters.iter().filter(|p| p.delta.is_some()).collect();
        moved.sort_by(|a, b| {
            let k = |p: &Change| p.delta_sigmas.map_or(-1.0, f64::abs);
            k(b).total_cmp(&k(a))
        });
        s.push_str(&format!(
            "   {:<6} {:<26} {:>14} {:>14} {:>10}  unit\n",
            "chip", "parameter", "value", "change", "sigmas"
        ));
        for p in moved.iter().take(top) {
            s.push_str(&format!(
                "   {:<6} {:<26} {:>14.6e} {:>+14.3e} {:>10}  {}\n",
                if p.chip < 0 {
                    "board".to_string()
                } else {
                    p.chip.to_string()
                },
                p.name,
                p.value,
                p.delta.unwrap_or(0.0),
                p.delta_sigmas
                    .map_or("-".to_string(), |d| format!("{d:+.2}")),
                p.unit
            ));
        }
        if moved.len() > top {
            s.push_str(&format!(
                "   ... {} more (--json lists every parameter)\n",
                moved.len() - top
            ));
        }
    }
    s
}

// ------------------------------------------------------------------ yield

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct YieldRow {
    pub day: String,
    pub station_id: String,
    pub boards_passed: i64,
    pub boards_failed: i64,
    pub chips_passed: i64,
    pub chips_failed: i64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Reason {
    /// The failure with its numbers replaced by `#`.
    pub reason: String,
    pub count: i64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Yield {
    pub rows: Vec<YieldRow>,
    pub reasons: Vec<Reason>,
}

/// A failure text with its numbers as `#`, so "chip 3: 2.4 mg > 2 mg" and
/// "chip 9: 3.1 mg > 2 mg" rank as one reason.
pub fn reason_kind(s: &str) -> String {
    let mut out = String::new();
    let mut in_num = false;
    for c in s.chars() {
        let numeric = c.is_ascii_digit() || (in_num && (c == '.' || c == 'e'));
        if numeric {
            if !in_num {
                out.push('#');
            }
            in_num = true;
        } else {
            in_num = false;
            out.push(c);
        }
    }
    out
}

impl Db {
    /// Boards and chips passed and failed per day and station, failure
    /// reasons ranked. `since`: a date (YYYY-MM-DD), inclusive.
    pub fn yield_report(&mut self, since: Option<&str>, station: Option<&str>) -> Result<Yield> {
        let since = since.unwrap_or("");
        let st = station.unwrap_or("");
        let params: Vec<Value> = vec![since.into(), st.into(), st.into()];
        let rows = self.query(
            "SELECT rb.day, r.station_id, \
               CAST(SUM(CASE WHEN rb.outcome = 'PASS' THEN 1 ELSE 0 END) AS BIGINT), \
               CAST(SUM(CASE WHEN rb.outcome = 'PASS' THEN 0 ELSE 1 END) AS BIGINT), \
               CAST(SUM(rb.chips_passed) AS BIGINT), CAST(SUM(rb.chips_failed) AS BIGINT) \
             FROM run_boards rb JOIN runs r ON r.run_id = rb.run_id \
             WHERE rb.day >= ? AND (? = '' OR r.station_id = ?) \
             GROUP BY rb.day, r.station_id ORDER BY rb.day, r.station_id",
            &params,
        )?;
        let rows = rows
            .into_iter()
            .map(|r| YieldRow {
                day: r[0].text(),
                station_id: r[1].text(),
                boards_passed: r[2].as_i64().unwrap_or(0),
                boards_failed: r[3].as_i64().unwrap_or(0),
                chips_passed: r[4].as_i64().unwrap_or(0),
                chips_failed: r[5].as_i64().unwrap_or(0),
            })
            .collect();
        let failed = self.query(
            "SELECT rb.failures FROM run_boards rb JOIN runs r ON r.run_id = rb.run_id \
             WHERE rb.outcome <> 'PASS' AND rb.day >= ? AND (? = '' OR r.station_id = ?)",
            &params,
        )?;
        let mut counts: BTreeMap<String, i64> = BTreeMap::new();
        for f in &failed {
            for l in lines(&f[0]) {
                *counts.entry(reason_kind(&l)).or_default() += 1;
            }
        }
        let mut reasons: Vec<Reason> = counts
            .into_iter()
            .map(|(reason, count)| Reason { reason, count })
            .collect();
        reasons.sort_by(|a, b| b.count.cmp(&a.count).then(a.reason.cmp(&b.reason)));
        Ok(Yield { rows, reasons })
    }
}

fn pct(p: i64, f: i64) -> String {
    if p + f == 0 {
        "-".into()
    } else {
        format!("{:.1} %", 100.0 * p as f64 / (p + f) as f64)
    }
}

pub fn render_yield(y: &Yield) -> String {
    let mut s = format!(
        "{:<10}  {:<16} {:>7} {:>7} {:>8}   {:>7} {:>7} {:>8}\n",
        "day", "station", "boards", "failed", "yield", "chips", "failed", "yield"
    );
    let (mut bp, mut bf, mut cp, mut cf) = (0, 0, 0, 0);
    for r in &y.rows {
        s.push_str(&format!(
            "{:<10}  {:<16} {:>7} {:>7} {:>8}   {:>7} {:>7} {:>8}\n",
            r.day,
            r.station_id,
            r.boards_passed + r.boards_failed,
            r.boards_failed,
            pct(r.boards_passed, r.boards_failed),
            r.chips_passed + r.chips_failed,
            r.chips_failed,
            pct(r.chips_passed, r.chips_failed)
        ));
        bp += r.boards_passed;
        bf += r.boards_failed;
        cp += r.chips_passed;
        cf += r.chips_failed;
    }
    s.push_str(&format!(
        "{:<10}  {:<16} {:>7} {:>7} {:>8}   {:>7} {:>7} {:>8}\n",
        "total",
        "",
        bp + bf,
        bf,
        pct(bp, bf),
        cp + cf,
        cf,
        pct(cp, cf)
    ));
    if !y.reasons.is_empty() {
        s.push_str("\nfailure reasons (boards):\n");
        for r in &y.reasons {
            s.push_str(&format!("{:>7}  {}\n", r.count, r.reason));
        }
    }
    s
}

// ----------------------------------------------------------------- boards

/// Which runs `boards` lists; empty fields match every run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BoardFilter {
    pub software: Option<String>,
    /// Text the table identity contains.
    pub table: Option<String>,
    pub station: Option<String>,
    /// Days, YYYY-MM-DD, inclusive.
    pub since: Option<String>,
    pub until: Option<String>,
}

/// One board in one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BoardRun {
    pub serial: String,
    pub run_id: String,
    pub calibrated_utc: String,
    pub station_id: String,
    pub software_version: String,
    pub table_identity: String,
    pub operator: String,
    pub plan: String,
    pub outcome: String,
}

impl Db {
    /// The boards of the runs a filter selects, in time order: which boards
    /// a software version calibrated, which ones a table did before it was
    /// replaced.
    pub fn boards(&mut self, f: &BoardFilter) -> Result<Vec<BoardRun>> {
        let o = |v: &Option<String>| -> Value { v.clone().unwrap_or_default().into() };
        let (sw, table, station) = (o(&f.software), o(&f.table), o(&f.station));
        let until = f.until.clone().unwrap_or_else(|| "9999-12-31".into());
        let rows = self.query(
            "SELECT rb.serial, rb.run_id, rb.calibrated_utc, r.station_id, r.software_version, r.table_identity, r.operator, r.plan_name, rb.outcome \
             FROM run_boards rb JOIN runs r ON r.run_id = rb.run_id \
             WHERE (? = '' OR r.software_version = ?) AND (? = '' OR r.table_identity LIKE '%' || ? || '%') \
               AND (? = '' OR r.station_id = ?) AND rb.day >= ? AND rb.day <= ? \
             ORDER BY rb.calibrated_utc, rb.run_id, rb.serial",
            &[
                sw.clone(),
                sw,
                table.clone(),
                table,
                station.clone(),
                station,
                o(&f.since),
                until.into(),
            ],
        )?;
        Ok(rows
            .into_iter()
            .map(|r| {
                let mut it = r.into_iter().map(|v| v.text());
                let mut next = || it.next().unwrap_or_default();
                BoardRun {
                    serial: next(),
                    run_id: next(),
                    calibrated_utc: next(),
                    station_id: next(),
                    software_version: next(),
                    table_identity: next(),
                    operator: next(),
                    plan: next(),
                    outcome: next(),
                }
            })
            .collect())
    }
}

pub fn render_boards(b: &[BoardRun]) -> String {
    let mut s = format!(
        "{:<20} {:<20} {:<7} {:<9} {:<16} {:<9} {:<24} run\n",
        "serial", "time", "outcome", "plan", "station", "software", "table"
    );
    for r in b {
        s.push_str(&format!(
            "{:<20} {:<20} {:<7} {:<9} {:<16} {:<9} {:<24} {}\n",
            r.serial,
            r.calibrated_utc,
            r.outcome,
            r.plan,
            r.station_id,
            r.software_version,
            r.table_identity,
            r.run_id
        ));
    }
    let distinct: std::collections::BTreeSet<&str> = b.iter().map(|r| r.serial.as_str()).collect();
    s.push_str(&format!(
        "{} board(s) in {} record(s)\n",
        distinct.len(),
        b.len()
    ));
    s
}

// -------------------------------------------------------------------- SPC

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpcPoint {
    pub serial: String,
    pub run_id: String,
    pub chip: i64,
    pub calibrated_utc: String,
    pub station_id: String,
    pub value: f64,
}

/// Consecutive points on one side of the centre line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SideRun {
    /// "above" or "below".
    pub side: String,
    pub first: usize,
    pub len: usize,
    pub serials: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Spc {
    pub parameter: String,
    pub chip: Option<i64>,
    pub unit: String,
    pub n: usize,
    pub mean: f64,
    /// Sample standard deviation.
    pub sigma: f64,
    /// Short-term sigma from the mean moving range (MR / 1.128), what the
    /// individuals chart's control limits use.
    pub sigma_within: f64,
    pub ucl: f64,
    pub lcl: f64,
    /// Specification limits (from the run's `[limits]`, or given).
    pub low: Option<f64>,
    pub high: Option<f64>,
    pub cpk: Option<f64>,
    /// Rule 1: beyond the control limits.
    pub beyond_control: Vec<SpcPoint>,
    /// Outside the specification limits.
    pub outside_spec: Vec<SpcPoint>,
    /// Rule 2: `RUN_LENGTH` or more points in a row on one side.
    pub runs: Vec<SideRun>,
    /// The distribution per lot and per station (drift across lots shows
    /// as moving means), in name order.
    pub groups: Vec<SpcGroup>,
    /// Every point in time order (for the control chart).
    pub points: Vec<SpcPoint>,
}

/// A parameter's distribution over one lot or one station.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpcGroup {
    /// "lot" or "station".
    pub by: String,
    pub name: String,
    pub n: usize,
    pub mean: f64,
    pub sigma: f64,
}

fn groups_of(points: &[SpcPoint]) -> Vec<SpcGroup> {
    let mut out = Vec::new();
    for by in ["lot", "station"] {
        let mut acc: BTreeMap<&str, (usize, f64, f64)> = BTreeMap::new();
        for p in points {
            let key = if by == "lot" {
                p.serial
                    .rsplit_once('-')
                    .map_or(p.serial.as_str(), |(l, _)| l)
            } else {
                p.station_id.as_str()
            };
            // Welford: K elements near 1 keep their spread in the sums.
            let e = acc.entry(key).or_default();
            e.0 += 1;
            let d = p.value - e.1;
            e.1 += d / e.0 as f64;
            e.2 += d * (p.value - e.1);
        }
        for (name, (n, mean, m2)) in acc {
            let var = if n > 1 { m2 / (n - 1) as f64 } else { 0.0 };
            out.push(SpcGroup {
                by: by.into(),
                name: name.to_string(),
                n,
                mean,
                sigma: var.sqrt(),
            });
        }
    }
    out
}

/// Points in a row on one side of the centre that break rule 2.
pub const RUN_LENGTH: usize = 8;

impl Db {
    /// The distribution of a parameter (or verification measurement) over
    /// boards. `low` / `high` override the stored specification limits.
    pub fn spc(
        &mut self,
        parameter: &str,
        chip: Option<i64>,
        low: Option<f64>,
        high: Option<f64>,
    ) -> Result<Spc> {
        // Two statements whatever the chip selection, never one per chip:
        // the values straight from the (name, chip, run_id, serial, value)
        // index, and each board's time and station. Joining 160,000 points
        // to their boards inside SQLite (no hash join: one index look-up
        // per point, then a sort) took ten times longer than doing it here.
        let (lo, hi) = chip.map_or((i64::MIN, i64::MAX), |c| (c, c));
        let params = [parameter.into(), lo.into(), hi.into()];
        let mut rows = self.query(
            "SELECT run_id, serial, chip, value FROM parameters WHERE name = ? AND chip >= ? AND chip <= ?",
            &params,
        )?;
        let mut table = "parameters";
        if rows.is_empty() {
            table = "measurements";
            rows = self.query(
                "SELECT run_id, serial, chip, value, low, high FROM measurements WHERE name = ? AND chip >= ? AND chip <= ? AND value IS NOT NULL",
                &params,
            )?;
        }
        if rows.is_empty() {
            let known = self.query(
                "SELECT DISTINCT name FROM parameters UNION SELECT DISTINCT name FROM measurements ORDER BY 1",
                &[],
            )?;
            let names: Vec<String> = known.iter().map(|r| r[0].text()).collect();
            return Err(self.err(
                "spc",
                format!(
                    "no values of '{parameter}'{}; known names: {}",
                    chip.map_or(String::new(), |c| format!(" for chip {c}")),
                    if names.is_empty() {
                        "none (the database is empty)".into()
                    } else {
                        names.join(", ")
                    }
                ),
            ));
        }
        let unit = self
            .query(
                &format!("SELECT unit FROM {table} WHERE name = ? LIMIT 1"),
                &[parameter.into()],
            )?
            .first()
            .map_or(String::new(), |r| r[0].text());
        // Every board's time and station, and its place in time order
        // (calibration time, then run and serial), keyed by (run, serial).
        let mut boards: Vec<(String, String, String, String)> = self
            .query(
                "SELECT rb.run_id, rb.serial, rb.calibrated_utc, r.station_id FROM run_boards rb JOIN runs r ON r.run_id = rb.run_id",
                &[],
            )?
            .into_iter()
            .map(|b| {
                let mut it = b.into_iter().map(|v| v.text());
                let mut next = || it.next().unwrap_or_default();
                (next(), next(), next(), next())
            })
            .collect();
        boards.sort_by(|a, b| (&a.2, &a.0, &a.1).cmp(&(&b.2, &b.0, &b.1)));
        let mut place: std::collections::HashMap<(String, String), usize> =
            std::collections::HashMap::with_capacity(boards.len());
        for (i, b) in boards.iter().enumerate() {
            place.insert((b.0.clone(), b.1.clone()), i);
        }
        let mut points: Vec<(usize, SpcPoint, Option<f64>, Option<f64>)> = rows
            .into_iter()
            .map(|r| {
                let mut it = r.into_iter();
                let key = (
                    it.next().map(|v| v.text()).unwrap_or_default(),
                    it.next().map(|v| v.text()).unwrap_or_default(),
                );
                let chip = it.next().and_then(|v| v.as_i64()).unwrap_or(-1);
                let value = it.next().and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
                let (low, high) = (
                    it.next().and_then(|v| v.as_f64()),
                    it.next().and_then(|v| v.as_f64()),
                );
                let at = place.get(&key).copied().unwrap_or(usize::MAX);
                let (calibrated_utc, station_id) = boards
                    .get(at)
                    .map(|b| (b.2.clone(), b.3.clone()))
                    .unwrap_or_default();
                let (run_id, serial) = key;
                (
                    at,
                    SpcPoint {
                        serial,
                        run_id,
                        chip,
                        calibrated_utc,
                        station_id,
                        value,
                    },
                    low,
                    high,
                )
            })
            .collect();
        // Time order (the control chart's), a board's chips in order.
        points.sort_unstable_by_key(|p| (p.0, p.1.chip));
        // The specification limits the newest record was judged with.
        let low = low.or_else(|| points.last().and_then(|p| p.2));
        let high = high.or_else(|| points.last().and_then(|p| p.3));
        let points: Vec<SpcPoint> = points.into_iter().map(|p| p.1).collect();
        Ok(spc_of(parameter, chip, unit, points, low, high))
    }
}

/// The statistics and control-chart rules over points in time order.
pub fn spc_of(
    parameter: &str,
    chip: Option<i64>,
    unit: String,
    points: Vec<SpcPoint>,
    low: Option<f64>,
    high: Option<f64>,
) -> Spc {
    let n = points.len();
    let mean = points.iter().map(|p| p.value).sum::<f64>() / n as f64;
    let sigma = if n > 1 {
        (points.iter().map(|p| (p.value - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    let mr = if n > 1 {
        points
            .windows(2)
            .map(|w| (w[1].value - w[0].value).abs())
            .sum::<f64>()
            / (n - 1) as f64
    } else {
        0.0
    };
    let sigma_within = mr / 1.128;
    let (ucl, lcl) = (mean + 3.0 * sigma_within, mean - 3.0 * sigma_within);
    let cpk = {
        let s = sigma;
        let up = high.map(|h| (h - mean) / (3.0 * s));
        let dn = low.map(|l| (mean - l) / (3.0 * s));
        match (up, dn) {
            _ if s <= 0.0 => None,
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    };
    let beyond_control = points
        .iter()
        .filter(|p| sigma_within > 0.0 && (p.value > ucl || p.value < lcl))
        .cloned()
        .collect();
    let outside_spec = points
        .iter()
        .filter(|p| high.is_some_and(|h| p.value > h) || low.is_some_and(|l| p.value < l))
        .cloned()
        .collect();
    let mut runs = Vec::new();
    let mut i = 0;
    while i < n {
        let side = (points[i].value - mean).signum();
        let mut j = i;
        while j < n && side != 0.0 && (points[j].value - mean).signum() == side {
            j += 1;
        }
        if j - i >= RUN_LENGTH {
            runs.push(SideRun {
                side: if side > 0.0 { "above" } else { "below" }.into(),
                first: i,
                len: j - i,
                serials: points[i..j].iter().map(|p| p.serial.clone()).collect(),
            });
        }
        i = j.max(i + 1);
    }
    Spc {
        parameter: parameter.to_string(),
        chip,
        unit,
        n,
        mean,
        sigma,
        sigma_within,
        ucl,
        lcl,
        low,
        high,
        cpk,
        beyond_control,
        outside_spec,
        runs,
        groups: groups_of(&points),
        points,
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.6e}"))
}

pub fn render_spc(s: &Spc, list: usize) -> String {
    let mut o = format!(
        "{}{} ({}): {} points\n  mean {:.6e}  sigma {:.6e}  sigma within (MR/1.128) {:.6e}\n  control limits {:.6e} .. {:.6e}\n  spec limits {} .. {}  Cpk {}\n",
        s.parameter,
        s.chip
            .map_or(" (all chips)".to_string(), |c| format!(" chip {c}")),
        s.unit,
        s.n,
        s.mean,
        s.sigma,
        s.sigma_within,
        s.lcl,
        s.ucl,
        opt(s.low),
        opt(s.high),
        s.cpk.map_or("-".into(), |c| format!("{c:.2}"))
    );
    let list_points = |o: &mut String, title: &str, pts: &[SpcPoint]| {
        o.push_str(&format!("{title}: {}\n", pts.len()));
        for p in pts.iter().take(list) {
            o.push_str(&format!(
                "  {:<20} chip {:>3}  {:.6e}  {}  {}  {}\n",
                p.serial, p.chip, p.value, p.calibrated_utc, p.station_id, p.run_id
            ));
        }
        if pts.len() > list {
            o.push_str(&format!(
                "  ... {} more (--json lists all)\n",
                pts.len() - list
            ));
        }
    };
    list_points(&mut o, "beyond the control limits", &s.beyond_control);
    list_points(&mut o, "outside the spec limits", &s.outside_spec);
    o.push_str(&format!(
        "runs of {RUN_LENGTH}+ points on one side of the mean: {}\n",
        s.runs.len()
    ));
    for r in s.runs.iter().take(list) {
        o.push_str(&format!(
            "  {} points {} from #{}: {}\n",
            r.len,
            r.side,
            r.first + 1,
            r.serials.join(", ")
        ));
    }
    for by in ["lot", "station"] {
        let g: Vec<&SpcGroup> = s.groups.iter().filter(|g| g.by == by).collect();
        o.push_str(&format!("per {by}: {}\n", g.len()));
        for g in g.iter().take(list) {
            o.push_str(&format!(
                "  {:<20} {:>7} points  mean {:.6e}  sigma {:.6e}\n",
                g.name, g.n, g.mean, g.sigma
            ));
        }
        if g.len() > list {
            o.push_str(&format!(
                "  ... {} more (--json lists all)\n",
                g.len() - list
            ));
        }
    }
    o
}
