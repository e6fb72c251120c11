//! The records for other tools: OpenHTF-style JSON test records (one per
//! board and run, one per line), CSV and Parquet (one row per parameter or
//! measurement).

use super::Db;
use super::backend::Value;
use crate::{ReportError, Result};
use serde_json::json;
use std::collections::BTreeMap;
use std::sync::Arc;

/// One parameter or measurement with its run and board.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatRow {
    pub run_id: String,
    pub serial: String,
    pub station_id: String,
    pub calibrated_utc: String,
    pub outcome: String,
    pub chip: i64,
    /// "parameter" or "measurement".
    pub kind: &'static str,
    pub name: String,
    pub value: Option<f64>,
    pub sigma: Option<f64>,
    pub low: Option<f64>,
    pub high: Option<f64>,
    pub unit: String,
    /// Measurements only.
    pub pass: Option<bool>,
}

pub const COLUMNS: [&str; 14] = [
    "run_id",
    "serial",
    "station_id",
    "calibrated_utc",
    "outcome",
    "chip",
    "kind",
    "name",
    "value",
    "sigma",
    "low",
    "high",
    "unit",
    "pass",
];

impl Db {
    /// Every parameter and measurement, by run, board, chip and name.
    pub fn flat_rows(&mut self) -> Result<Vec<FlatRow>> {
        let head = "SELECT t.run_id, t.serial, r.station_id, rb.calibrated_utc, rb.outcome, t.chip, t.name, t.value";
        let from = "JOIN run_boards rb ON rb.run_id = t.run_id AND rb.serial = t.serial JOIN runs r ON r.run_id = t.run_id";
        let params = self.query(
            &format!("{head}, t.sigma, t.unit FROM parameters t {from} ORDER BY t.run_id, t.serial, t.chip, t.name"),
            &[],
        )?;
        let meas = self.query(
            &format!("{head}, t.low, t.high, t.unit, t.pass FROM measurements t {from} ORDER BY t.run_id, t.serial, t.chip, t.name"),
            &[],
        )?;
        let base = |r: &[Value], kind: &'static str| FlatRow {
            run_id: r[0].text(),
            serial: r[1].text(),
            station_id: r[2].text(),
            calibrated_utc: r[3].text(),
            outcome: r[4].text(),
            chip: r[5].as_i64().unwrap_or(-1),
            kind,
            name: r[6].text(),
            value: r[7].as_f64(),
            sigma: None,
            low: None,
            high: None,
            unit: String::new(),
            pass: None,
        };
        let mut out: Vec<FlatRow> = params
            .iter()
            .map(|r| FlatRow {
                sigma: r[8].as_f64(),
                unit: r[9].text(),
                ..base(r, "parameter")
            })
            .collect();
        out.extend(meas.iter().map(|r| FlatRow {
            low: r[8].as_f64(),
            high: r[9].as_f64(),
            unit: r[10].text(),
            pass: r[11].as_i64().map(|p| p != 0),
            ..base(r, "measurement")
        }));
        out.sort_by(|a, b| {
            (&a.run_id, &a.serial, a.chip, a.kind, &a.name)
                .cmp(&(&b.run_id, &b.serial, b.chip, b.kind, &b.name))
        });
        Ok(out)
    }

    /// OpenHTF-style test records, one JSON object per board and run.
    pub fn openhtf_records(&mut self) -> Result<Vec<serde_json::Value>> {
        let boards = self.query(
            "SELECT rb.run_id, rb.serial, r.station_id, r.started_utc, r.finished_utc, rb.outcome, rb.failures, r.operator, r.software_version, r.config_hash, rb.firmware, r.table_identity, r.plan_name, r.plan_hash, rb.calibrated_utc, r.run_dir \
             FROM run_boards rb JOIN runs r ON r.run_id = rb.run_id ORDER BY rb.calibrated_utc, rb.run_id, rb.serial",
            &[],
        )?;
        let files = self.query(
            "SELECT run_id, serial, kind, path, sha256 FROM files ORDER BY run_id, serial, path",
            &[],
        )?;
        let events = self.query(
            "SELECT run_id, time_utc, kind, message FROM events ORDER BY run_id, seq",
            &[],
        )?;
        let mut by_board: BTreeMap<(String, String), Vec<FlatRow>> = BTreeMap::new();
        for r in self.flat_rows()? {
            by_board
                .entry((r.run_id.clone(), r.serial.clone()))
                .or_default()
                .push(r);
        }
        let millis = |s: &Value| {
            chrono::DateTime::parse_from_rfc3339(&s.text())
                .ok()
                .map(|t| t.timestamp_millis())
        };
        let mut out = Vec::new();
        for b in &boards {
            let key = (b[0].text(), b[1].text());
            let rows = by_board.remove(&key).unwrap_or_default();
            let phase = |kind: &str| {
                let mut m = serde_json::Map::new();
                for r in rows.iter().filter(|r| r.kind == kind) {
                    let name = if r.chip < 0 {
                        format!("board.{}", r.name)
                    } else {
                        format!("chip{:02}.{}", r.chip, r.name)
                    };
                    let mut validators = Vec::new();
                    if let Some(l) = r.low {
                        validators.push(format!("x >= {l}"));
                    }
                    if let Some(h) = r.high {
                        validators.push(format!("abs(x) <= {h}"));
                    }
                    m.insert(
                        name.clone(),
                        json!({
                            "name": name,
                            "measured_value": r.value,
                            "units": r.unit,
                            "outcome": match r.pass { Some(false) => "FAIL", _ => "PASS" },
                            "validators": validators,
                            "sigma": r.sigma,
                        }),
                    );
                }
                m
            };
            let fails: Vec<String> = b[6]
                .text()
                .lines()
                .filter(|l| !l.is_empty())
                .map(str::to_string)
                .collect();
            out.push(json!({
                "dut_id": key.1,
                "station_id": b[2].text(),
                "start_time_millis": millis(&b[3]),
                "end_time_millis": millis(&b[4]),
                "outcome": b[5].text(),
                "outcome_details": fails.iter().map(|f| json!({"code": "FAIL", "description": f})).collect::<Vec<_>>(),
                "metadata": {
                    "run_id": key.0,
                    "operator": b[7].text(),
                    "software_version": b[8].text(),
                    "config_hash": b[9].text(),
                    "firmware": b[10].text(),
                    "table_identity": b[11].text(),
                    "plan": b[12].text(),
                    "plan_hash": b[13].text(),
                    "calibrated_utc": b[14].text(),
                    "run_dir": b[15].text(),
                    "events": events.iter().filter(|e| e[0].text() == key.0)
                        .map(|e| json!({"time_utc": e[1].text(), "kind": e[2].text(), "message": e[3].text()})).collect::<Vec<_>>(),
                },
                "phases": [
                    {"name": "calibration", "outcome": "PASS", "measurements": phase("parameter")},
                    {"name": "verification", "outcome": if b[5].text() == "PASS" { "PASS" } else { "FAIL" }, "measurements": phase("measurement")},
                ],
                "attachments": files.iter().filter(|f| f[0].text() == key.0 && f[1].text() == key.1)
                    .map(|f| json!({"name": f[3].text(), "kind": f[2].text(), "sha256": f[4].text()})).collect::<Vec<_>>(),
            }));
        }
        Ok(out)
    }
}

fn num(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| v.to_string())
}

/// CSV with a header line.
pub fn write_csv<W: std::io::Write>(rows: &[FlatRow], out: W) -> Result<()> {
    let mut w = csv::Writer::from_writer(out);
    let err = |e: csv::Error| ReportError::Input {
        what: "csv export",
        field: "output".into(),
        reason: e.to_string(),
    };
    w.write_record(COLUMNS).map_err(err)?;
    for r in rows {
        w.write_record([
            r.run_id.as_str(),
            &r.serial,
            &r.station_id,
            &r.calibrated_utc,
            &r.outcome,
            &r.chip.to_string(),
            r.kind,
            &r.name,
            &num(r.value),
            &num(r.sigma),
            &num(r.low),
            &num(r.high),
            &r.unit,
            &r.pass.map_or(String::new(), |p| p.to_string()),
        ])
        .map_err(err)?;
    }
    w.flush().map_err(|e| ReportError::Input {
        what: "csv export",
        field: "output".into(),
        reason: e.to_string(),
    })
}

const PARQUET_SCHEMA: &str = "message station_records {
    REQUIRED BYTE_ARRAY run_id (UTF8);
    REQUIRED BYTE_ARRAY serial (UTF8);
    REQUIRED BYTE_ARRAY station_id (UTF8);
    REQUIRED BYTE_ARRAY calibrated_utc (UTF8);
    REQUIRED BYTE_ARRAY outcome (UTF8);
    REQUIRED INT64 chip;
    REQUIRED BYTE_ARRAY kind (UTF8);
    REQUIRED BYTE_ARRAY name (UTF8);
    OPTIONAL DOUBLE value;
    OPTIONAL DOUBLE sigma;
    OPTIONAL DOUBLE low;
    OPTIONAL DOUBLE high;
    REQUIRED BYTE_ARRAY unit (UTF8);
    OPTIONAL BOOLEAN pass;
}";

/// Parquet, one row group, the same columns as the CSV.
pub fn write_parquet<W: std::io::Write + Send>(rows: &[FlatRow], out: W) -> Result<()> {
    use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DoubleType, Int64Type};
    use parquet::file::properties::WriterProperties;
    use parquet::file::writer::SerializedFileWriter;
    let err = |e: parquet::errors::ParquetError| ReportError::Input {
        what: "parquet export",
        field: "output".into(),
        reason: e.to_string(),
    };
    let schema =
        Arc::new(parquet::schema::parser::parse_message_type(PARQUET_SCHEMA).map_err(err)?);
    let props = Arc::new(WriterProperties::builder().build());
    let mut w = SerializedFileWriter::new(out, schema, props).map_err(err)?;
    let mut rg = w.next_row_group().map_err(err)?;
    let mut col = 0;
    while let Some(mut c) = rg.next_column().map_err(err)? {
        let text = |f: &dyn Fn(&FlatRow) -> &str| -> Vec<ByteArray> {
            rows.iter().map(|r| ByteArray::from(f(r))).collect()
        };
        let opt = |f: &dyn Fn(&FlatRow) -> Option<f64>| -> (Vec<f64>, Vec<i16>) {
            let vals = rows.iter().filter_map(f).collect();
            let defs = rows.iter().map(|r| i16::from(f(r).is_some())).collect();
            (vals, defs)
        };
        match col {
            0..=4 | 6 | 7 | 12 => {
                let v = match col {
                    0 => text(&|r| &r.run_id),
                    1 => text(&|r| &r.serial),
                    2 => text(&|r| &r.station_id),
                    3 => text(&|r| &r.calibrated_utc),
                    4 => text(&|r| &r.outcome),
                    6 => text(&|r| r.kind),
                    7 => text(&|r| &r.name),
                    _ => text(&|r| &r.unit),
                };
                c.typed::<ByteArrayType>()
                    .write_batch(&v, None, None)
                    .map_err(err)?;
            }
            5 => {
                let v: Vec<i64> = rows.iter().map(|r| r.chip).collect();
                c.typed::<Int64Type>()
                    .write_batch(&v, None, None)
                    .map_err(err)?;
            }
            8..=11 => {
                let (v, d) = match col {
                    8 => opt(&|r| r.value),
                    9 => opt(&|r| r.sigma),
                    10 => opt(&|r| r.low),
                    _ => opt(&|r| r.high),
                };
                c.typed::<DoubleType>()
                    .write_batch(&v, Some(&d), None)
                    .map_err(err)?;
            }
            _ => {
                let v: Vec<bool> = rows.iter().filter_map(|r| r.pass).collect();
                let d: Vec<i16> = rows.iter().map(|r| i16::from(r.pass.is_some())).collect();
                c.typed::<BoolType>()
                    .write_batch(&v, Some(&d), None)
                    .map_err(err)?;
            }
        }
        c.close().map_err(err)?;
        col += 1;
    }
    rg.close().map_err(err)?;
    w.close().map_err(err)?;
    Ok(())
}
