//! The results database, against SQLite and a real PostgreSQL server (the
//! one `.ci/run` starts; `STATION_TEST_PG_URL` names it). Without that
//! variable the PostgreSQL half is skipped with a note, except under CI.

use crate::support::station_bin;
use reports::db::record::{BoardRecord, Measurement, Outcome, Parameter, RunRecord};
use reports::db::{Db, Target};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

fn station(args: &[&str]) -> Output {
    Command::new(station_bin())
        .args(args)
        .env_remove("STATION_DB_PASSWORD")
        .output()
        .expect("station runs")
}

fn ok(o: &Output) -> String {
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "exit {:?}\nstdout:\n{out}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

/// A quick simulated run of `boards` boards into `out`; its run directory.
fn sim_run(out: &Path, boards: usize, seed: u64, extra: &[&str]) -> PathBuf {
    let (b, s) = (boards.to_string(), seed.to_string());
    let mut args = vec![
        "run",
        "--sim",
        "--quick",
        "--headless",
        "--boards",
        &b,
        "--seed",
        &s,
        "--out",
        p(out),
    ];
    args.extend_from_slice(extra);
    let o = station(&args);
    // 1: the run completed and a board failed (a fault was injected).
    assert!(
        matches!(o.status.code(), Some(0 | 1)),
        "exit {:?}: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
    newest_run(out)
}

fn newest_run(out: &Path) -> PathBuf {
    let mut runs: Vec<PathBuf> = std::fs::read_dir(out.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    runs.sort();
    runs.pop().expect("a run")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), t).unwrap();
        }
    }
}

fn count(db: &mut Db, sql: &str) -> i64 {
    db.query(sql, &[]).unwrap()[0][0].as_i64().unwrap()
}

// ------------------------------------------------------------- PostgreSQL

static PG_DB: AtomicUsize = AtomicUsize::new(0);

/// A fresh, migrated PostgreSQL database for one test (None: no server).
fn pg(test: &str) -> Option<Target> {
    let Ok(url) = std::env::var("STATION_TEST_PG_URL") else {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true but STATION_TEST_PG_URL is not set: .ci/run must start PostgreSQL"
        );
        eprintln!("note: STATION_TEST_PG_URL not set, skipping the PostgreSQL half of {test}");
        return None;
    };
    let base = Target::parse(&url, None).unwrap();
    let mut admin = Db::connect(&base).expect("the test PostgreSQL server");
    let name = format!(
        "t_{}_{}_{}",
        test,
        std::process::id(),
        PG_DB.fetch_add(1, Ordering::SeqCst)
    );
    admin
        .exec(&format!("DROP DATABASE IF EXISTS {name}"), &[])
        .unwrap();
    admin.exec(&format!("CREATE DATABASE {name}"), &[]).unwrap();
    let (head, _) = url.rsplit_once('/').unwrap();
    let t = Target::parse(&format!("{head}/{name}"), None).unwrap();
    Some(t)
}

fn pg_writer(admin: &Target) -> Option<Target> {
    let role = std::env::var("STATION_TEST_PG_WRITER").ok()?;
    let Target::Postgres { url, .. } = admin else {
        return None;
    };
    let (scheme, rest) = url.split_once("://").unwrap();
    let (_, host) = rest.split_once('@').unwrap();
    Some(Target::parse(&format!("{scheme}://{role}@{host}"), None).unwrap())
}

/// Both databases, the PostgreSQL one migrated by `station db migrate`.
fn backends(test: &str, dir: &Path) -> Vec<Target> {
    let mut v = vec![Target::Sqlite(dir.join(format!("{test}.db")))];
    if let Some(t) = pg(test) {
        ok(&station(&["db", "migrate", "--db", &t.arg()]));
        v.push(t);
    }
    v
}

fn db_boards(t: &Target, f: &reports::db::query::BoardFilter) -> Vec<reports::db::query::BoardRun> {
    Db::open(t).unwrap().boards(f).unwrap()
}

/// The writer role's grants, as the README gives them.
fn writer_grants(role: &str) -> Vec<String> {
    vec![
        format!("GRANT SELECT, INSERT ON ALL TABLES IN SCHEMA public TO {role}"),
        format!("GRANT UPDATE (finished_utc, outcome, recorded_utc) ON runs TO {role}"),
        format!(
            "GRANT UPDATE (outcome, failures, chips_passed, chips_failed, calibrated_utc, day) ON run_boards TO {role}"
        ),
    ]
}

/// The message of the headless JSON `warning` line that mentions `what`.
fn warning(stdout: &str, what: &str) -> String {
    stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["event"] == "warning")
        .map(|v| v["message"].as_str().unwrap_or_default().to_string())
        .find(|m| m.contains(what))
        .unwrap_or_else(|| panic!("no warning about '{what}' in:\n{stdout}"))
}

// ------------------------------------------------------------------ tests

#[test]
fn sim_run_writes_the_default_sqlite_database_and_history_shows_the_change() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    sim_run(&out, 2, 3, &["--operator", "Zoë O'Neil; --"]);
    let db_path = out.join("station.db");
    assert!(
        db_path.is_file(),
        "station run --sim writes <out>/station.db"
    );
    // Board IMU16-3001 again (the seed makes the board), a second
    // calibration over a noisy link: the parameters move within their noise.
    sim_run(&out, 1, 3, &["--fault", "ber=1e-4"]);
    let mut db = Db::open(&Target::Sqlite(db_path.clone())).unwrap();
    assert_eq!(db.run_ids().unwrap().len(), 2);
    let h = db.history("IMU16-3001").unwrap();
    assert_eq!(h.len(), 2, "two calibrations of IMU16-3001");
    assert_eq!(h[0].operator, "Zoë O'Neil; --");
    let ks = h[1]
        .parameters
        .iter()
        .find(|c| c.chip == 7 && c.name == "gyro.scale.z")
        .expect("chip 7 gyro scale z");
    assert!(ks.delta.is_some() && ks.delta_sigmas.is_some(), "{ks:?}");
    let worst = h[1]
        .parameters
        .iter()
        .filter_map(|c| c.delta_sigmas)
        .fold(0.0f64, |a, d| a.max(d.abs()));
    assert!(worst > 0.0 && worst < 10.0, "largest move {worst} sigma");

    // The command line: tables and JSON lines, found through --out alone.
    let o = ok(&station(&[
        "db",
        "history",
        "IMU16-3001",
        "--out",
        p(&out),
        "--json",
    ]));
    assert_eq!(o.lines().count(), 2, "{o}");
    let first: serde_json::Value = serde_json::from_str(o.lines().next().unwrap()).unwrap();
    assert_eq!(first["serial"], "IMU16-3001");
    let o = ok(&station(&["db", "history", "IMU16-3001", "--out", p(&out)]));
    assert!(
        o.contains("2 calibration(s)") && o.contains("sigmas"),
        "{o}"
    );
    let o = ok(&station(&["db", "yield", "--out", p(&out)]));
    assert!(o.contains("station-1") && o.contains("total"), "{o}");
    let o = ok(&station(&[
        "db",
        "spc",
        "gyro.scale.z",
        "--chip",
        "7",
        "--out",
        p(&out),
        "--json",
    ]));
    let s: serde_json::Value = serde_json::from_str(&o).unwrap();
    assert_eq!(s["n"], 3);
    let lots: Vec<&serde_json::Value> = s["groups"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|g| g["by"] == "lot")
        .collect();
    assert_eq!(lots.len(), 1, "one lot: {lots:?}");
    assert_eq!(lots[0]["name"], "IMU16");
    assert_eq!(lots[0]["n"], 3);
    let o = ok(&station(&[
        "db",
        "spc",
        "verify.gyro_angle",
        "--out",
        p(&out),
    ]));
    assert!(o.contains("Cpk"), "{o}");
    let e = station(&["db", "spc", "no.such", "--out", p(&out)]);
    assert_eq!(e.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&e.stderr).contains("known names"));

    // Exports.
    let o = ok(&station(&[
        "db",
        "export",
        "--format",
        "openhtf",
        "--out",
        p(&out),
    ]));
    assert_eq!(o.lines().count(), 3, "one test record per board and run");
    let rec: serde_json::Value = serde_json::from_str(o.lines().next().unwrap()).unwrap();
    assert_eq!(rec["outcome"], "PASS");
    assert!(rec["phases"][1]["measurements"]["chip00.verify.gyro_angle"]["units"] == "mrad");
    let csv = dir.path().join("r.csv");
    ok(&station(&[
        "db",
        "export",
        "--format",
        "csv",
        "--out",
        p(&out),
        "-o",
        p(&csv),
    ]));
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.starts_with("run_id,serial,station_id"));
    let rows = text.lines().count() - 1;
    let pq = dir.path().join("r.parquet");
    ok(&station(&[
        "db",
        "export",
        "--format",
        "parquet",
        "--out",
        p(&out),
        "-o",
        p(&pq),
    ]));
    let file = std::fs::File::open(&pq).unwrap();
    use parquet::file::reader::FileReader;
    let reader = parquet::file::reader::SerializedFileReader::new(file).unwrap();
    assert_eq!(reader.metadata().file_metadata().num_rows() as usize, rows);
    let html = dir.path().join("fleet.html");
    ok(&station(&[
        "db",
        "report",
        "--out",
        p(&out),
        "-o",
        p(&html),
    ]));
    let page = std::fs::read_to_string(&html).unwrap();
    assert!(page.contains("<svg") && page.contains("Control chart"));
    assert!(
        !page.contains("src=") && !page.contains("<link"),
        "self-contained"
    );
}

#[test]
fn import_is_idempotent_and_identical_on_sqlite_and_postgres() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let run = sim_run(&out, 2, 5, &["--fault", "dead-chip=2:4"]);
    let mut reference = None;
    for t in backends("import", dir.path()) {
        for _ in 0..2 {
            ok(&station(&["db", "import", p(&out), "--db", &t.arg()]));
        }
        ok(&station(&["db", "import", p(&run), "--db", &t.arg()]));
        let mut db = Db::open(&t).unwrap();
        assert_eq!(count(&mut db, "SELECT COUNT(*) FROM runs"), 1, "{t:?}");
        assert_eq!(
            count(&mut db, "SELECT COUNT(*) FROM run_boards"),
            2,
            "{t:?}"
        );
        let y = db.yield_report(None, None).unwrap();
        assert_eq!(y.rows.len(), 1);
        assert_eq!(y.rows[0].chips_failed, 1, "the dead chip: {y:?}");
        let rows = db.flat_rows().unwrap();
        match &reference {
            None => reference = Some(rows),
            Some(r) => {
                assert_eq!(r.len(), rows.len(), "same records in both databases");
                for (a, b) in r.iter().zip(&rows) {
                    assert_eq!((&a.name, a.chip, &a.serial), (&b.name, b.chip, &b.serial));
                    assert_eq!(
                        a.value.map(f64::to_bits),
                        b.value.map(f64::to_bits),
                        "{}",
                        a.name
                    );
                }
            }
        }
    }
}

fn odd_record(run: usize, serial: &str) -> RunRecord {
    let param = |name: &str, v: f64| Parameter {
        name: name.into(),
        value: v,
        sigma: Some(1e-3),
        unit: "ppm".into(),
    };
    RunRecord {
        run_id: format!("st'a;tion/run-{run}"),
        station_id: "st'a;tion".into(),
        software_version: "0.1.0".into(),
        config_hash: "x".into(),
        operator: "Ødegård \"Bobby\"; DROP TABLE runs; --".into(),
        started_utc: format!("2026-12-{:02}T08:00:00Z", 1 + run % 28),
        finished_utc: Some(format!("2026-12-{:02}T08:30:00Z", 1 + run % 28)),
        plan_name: "reference".into(),
        plan_hash: "y".into(),
        outcome: Outcome::Pass,
        run_dir: "/tmp/none".into(),
        table_identity: "RTC-3".into(),
        boards: vec![BoardRecord {
            serial: serial.into(),
            position: 1,
            model: "IMUARRAY-16".into(),
            part: "ICM20602".into(),
            firmware: "1.4.2".into(),
            lot: "L".into(),
            outcome: Outcome::Pass,
            failures: vec![],
            calibrated_utc: format!("2026-12-{:02}T08:30:00Z", 1 + run % 28),
            chips: vec![reports::db::record::ChipRecord {
                index: 0,
                calibrated: true,
                pass: true,
                failure: None,
                parameters: vec![param("accel.scale.x", run as f64)],
                measurements: vec![Measurement {
                    name: "verify.gyro_angle".into(),
                    value: Some(0.5),
                    low: None,
                    high: Some(2.5),
                    unit: "mrad".into(),
                    pass: true,
                }],
            }],
            parameters: vec![],
            measurements: vec![],
            files: vec![],
            verifies: None,
        }],
        events: vec![],
    }
}

#[test]
fn quotes_semicolons_and_non_ascii_are_stored_and_found_as_they_are() {
    let dir = tempfile::tempdir().unwrap();
    let serial = "B'1\"; DROP TABLE boards; -- ü漢";
    for t in backends("quotes", dir.path()) {
        let mut db = Db::open(&t).unwrap();
        db.write_run(&odd_record(1, serial)).unwrap();
        db.write_run(&odd_record(2, serial)).unwrap();
        let h = db.history(serial).unwrap();
        assert_eq!(h.len(), 2, "{t:?}");
        assert_eq!(h[0].operator, "Ødegård \"Bobby\"; DROP TABLE runs; --");
        assert_eq!(h[1].station_id, "st'a;tion");
        assert_eq!(h[1].parameters[0].delta, Some(1.0));
        let o = ok(&station(&[
            "db",
            "history",
            serial,
            "--db",
            &t.arg(),
            "--json",
        ]));
        assert_eq!(o.lines().count(), 2, "{o}");
        let y = db
            .yield_report(Some("2026-12-01"), Some("st'a;tion"))
            .unwrap();
        assert_eq!(y.rows.iter().map(|r| r.boards_passed).sum::<i64>(), 2);
        // Which boards a software version, a table, a station calibrated.
        use reports::db::query::BoardFilter;
        let by = |f: BoardFilter| db_boards(&t, &f);
        let all = by(BoardFilter {
            software: Some("0.1.0".into()),
            table: Some("RTC".into()),
            station: Some("st'a;tion".into()),
            ..Default::default()
        });
        assert_eq!(all.len(), 2, "{t:?}");
        assert!(all.iter().all(|b| b.serial == serial));
        assert!(
            by(BoardFilter {
                software: Some("0.2.0".into()),
                ..Default::default()
            })
            .is_empty()
        );
        assert!(
            by(BoardFilter {
                table: Some("ACUTROL".into()),
                ..Default::default()
            })
            .is_empty()
        );
        let one = by(BoardFilter {
            since: Some("2026-12-03".into()),
            until: Some("2026-12-03".into()),
            ..Default::default()
        });
        assert_eq!(one.len(), 1, "run 2 is on 2026-12-03");
        let o = ok(&station(&[
            "db",
            "boards",
            "--software",
            "0.1.0",
            "--table",
            "RTC",
            "--db",
            &t.arg(),
            "--json",
        ]));
        assert_eq!(o.lines().count(), 2, "{o}");
    }
}

#[test]
fn concurrent_writers_into_one_postgresql() {
    let dir = tempfile::tempdir().unwrap();
    let Some(t) = backends("concurrent", dir.path())
        .pop()
        .filter(|t| matches!(t, Target::Postgres { .. }))
    else {
        return;
    };
    // Four stations at once, each writing 10 runs, every run twice, and all
    // of them sharing boards (same serials): one row per run, none lost.
    let threads: Vec<_> = (0..4)
        .map(|s| {
            let t = t.clone();
            std::thread::spawn(move || {
                let mut db = Db::open(&t).unwrap();
                for i in 0..10 {
                    let mut r = odd_record(s * 100 + i, &format!("SN-{i}"));
                    r.station_id = format!("station-{s}");
                    db.write_run(&r).unwrap();
                    db.write_run(&r).unwrap();
                }
            })
        })
        .collect();
    for th in threads {
        th.join().unwrap();
    }
    let mut db = Db::open(&t).unwrap();
    assert_eq!(count(&mut db, "SELECT COUNT(*) FROM runs"), 40);
    assert_eq!(count(&mut db, "SELECT COUNT(*) FROM run_boards"), 40);
    assert_eq!(count(&mut db, "SELECT COUNT(*) FROM boards"), 10);
    assert_eq!(count(&mut db, "SELECT COUNT(*) FROM parameters"), 40);
    assert_eq!(db.history("SN-3").unwrap().len(), 4);
}

#[test]
fn postgres_schema_is_made_only_by_migrate_and_the_writer_role_cannot_alter_it() {
    let dir = tempfile::tempdir().unwrap();
    let Some(t) = pg("roles") else { return };
    // No schema yet: refused, naming the command to run.
    let e = Db::open(&t).unwrap_err().to_string();
    assert!(e.contains("station db migrate --db"), "{e}");
    insta::assert_snapshot!(
        "db_refuses_a_postgres_database_without_schema",
        e.replace(&t.arg(), "<url>")
    );
    // A run goes on and spools its results.
    let out = dir.path().join("out");
    let cfg = dir.path().join("station.toml");
    let toml = format!(
        "{}\n[database]\nurl = \"{}\"\n",
        station::config::DEFAULT_TOML,
        t.arg()
    );
    std::fs::write(&cfg, toml).unwrap();
    let o = station(&[
        "run",
        "--sim",
        "--quick",
        "--headless",
        "--config",
        p(&cfg),
        "--out",
        p(&out),
    ]);
    let lines = ok(&o);
    let w = warning(&lines, "spooled");
    assert!(w.contains("station db migrate"), "{w}");
    assert!(
        !String::from_utf8_lossy(&o.stderr).contains("spooled"),
        "the warning goes into the run's event stream, not onto the terminal"
    );
    assert_eq!(std::fs::read_dir(out.join("db-spool")).unwrap().count(), 1);
    // A schema older than the station's (what a station of the previous
    // release made) is refused too, naming the command; `station db
    // migrate` upgrades it, then the next start (or `db sync`) catches up.
    Db::connect(&t).unwrap().migrate_to(1).unwrap();
    let e = station(&["db", "history", "X", "--db", &t.arg()]);
    assert_eq!(e.status.code(), Some(2));
    let url = t.arg();
    insta::assert_snapshot!(
        "db_refuses_an_older_postgres_schema",
        String::from_utf8_lossy(&e.stderr).replace(&url, "<url>")
    );
    let o = ok(&station(&["db", "migrate", "--db", &t.arg()]));
    assert!(o.contains("schema version 1 -> 2"), "{o}");
    let o = ok(&station(&[
        "db",
        "sync",
        "--config",
        p(&cfg),
        "--out",
        p(&out),
    ]));
    assert!(o.contains("1 run(s) written (1 from the spool)"), "{o}");
    assert_eq!(std::fs::read_dir(out.join("db-spool")).unwrap().count(), 0);
    let o = ok(&station(&[
        "db",
        "sync",
        "--config",
        p(&cfg),
        "--out",
        p(&out),
    ]));
    assert!(
        o.contains("0 run(s) written") && o.contains("1 already up to date"),
        "{o}"
    );
    // The station's role, granted as the README says: insert and read,
    // update a run's verdict columns, never delete, drop or alter.
    let Some(w) = pg_writer(&t) else { return };
    let mut admin = Db::connect(&t).unwrap();
    let role = std::env::var("STATION_TEST_PG_WRITER").unwrap();
    for sql in writer_grants(&role) {
        admin.exec(&sql, &[]).unwrap();
    }
    let mut wdb = Db::open(&w).unwrap();
    // A run that stopped, then its finished record, then again: one run
    // with the finished verdict and its parameters, written without DELETE.
    let mut stopped = odd_record(9, "W-1");
    stopped.outcome = Outcome::Aborted;
    stopped.finished_utc = None;
    stopped.boards[0].outcome = Outcome::Aborted;
    stopped.boards[0].failures = vec!["run stopped: aborted by the operator".into()];
    stopped.boards[0].chips.clear();
    stopped.events = vec![reports::db::record::EventRecord {
        seq: 0,
        time_utc: "2026-12-10T08:10:00Z".into(),
        kind: "aborted".into(),
        message: "aborted by the operator".into(),
    }];
    wdb.write_run(&stopped).unwrap();
    assert_eq!(
        wdb.run_state(&stopped.run_id).unwrap(),
        Some(("ABORTED".into(), false))
    );
    let mut finished = odd_record(9, "W-1");
    finished.events = stopped.events.clone();
    for _ in 0..2 {
        let s = wdb.write_run(&finished).unwrap();
        assert!(s.replaced);
    }
    assert_eq!(
        wdb.run_state(&finished.run_id).unwrap(),
        Some(("PASS".into(), true))
    );
    let h = wdb.history("W-1").unwrap();
    assert_eq!(h.len(), 1);
    assert_eq!((h[0].outcome.as_str(), h[0].parameters.len()), ("PASS", 1));
    assert_eq!(count(&mut wdb, "SELECT COUNT(*) FROM events"), 1);
    let e = wdb
        .exec("DELETE FROM parameters", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("permission denied"), "{e}");
    let e = wdb
        .exec("UPDATE parameters SET value = 0", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("permission denied"), "{e}");
    let e = wdb
        .exec("DROP TABLE parameters", &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("must be owner") || e.contains("permission"),
        "{e}"
    );
    let e = wdb
        .exec("ALTER TABLE runs ADD COLUMN x TEXT", &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("must be owner") || e.contains("permission"),
        "{e}"
    );
}

#[test]
fn bad_databases_are_refused_with_what_to_do_and_the_run_is_spooled() {
    let dir = tempfile::tempdir().unwrap();
    // Corrupt file: the run goes on, its results are spooled.
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(
        out.join("station.db"),
        b"this is not a database at all, not at all",
    )
    .unwrap();
    let o = station(&["run", "--sim", "--quick", "--headless", "--out", p(&out)]);
    let w = warning(&ok(&o), "spooled");
    assert!(
        w.contains("station.db") && w.contains("not an SQLite database"),
        "{w}"
    );
    // The operator moves it aside; the next start catches up.
    std::fs::rename(out.join("station.db"), dir.path().join("bad.db")).unwrap();
    let o = station(&[
        "run",
        "--sim",
        "--quick",
        "--headless",
        "--out",
        p(&out),
        "--seed",
        "2",
    ]);
    assert!(
        ok(&o).contains("caught up 1 spooled run(s)"),
        "the catch-up is told in the run's event stream"
    );
    let mut db = Db::open(&Target::Sqlite(out.join("station.db"))).unwrap();
    assert_eq!(db.run_ids().unwrap().len(), 2);
    // Newer schema: refused, names the database and says what to do.
    let newer = dir.path().join("newer.db");
    let mut db = Db::open(&Target::Sqlite(newer.clone())).unwrap();
    db.exec(
        "UPDATE schema_meta SET value = '99' WHERE name = 'version'",
        &[],
    )
    .unwrap();
    drop(db);
    let e = Db::open(&Target::Sqlite(newer)).unwrap_err().to_string();
    assert!(
        e.contains("newer.db")
            && e.contains("newer than this station")
            && e.contains("update this station"),
        "{e}"
    );
    let shown = station(&["db", "yield", "--db", p(&dir.path().join("newer.db"))]);
    assert_eq!(shown.status.code(), Some(2));
    insta::assert_snapshot!(
        "db_refuses_a_newer_schema",
        String::from_utf8_lossy(&shown.stderr).replace(p(dir.path()), "<tmp>")
    );
    // Locked by another process's write transaction.
    let locked = dir.path().join("locked.db");
    let mut a = Db::open(&Target::Sqlite(locked.clone())).unwrap();
    a.exec("BEGIN IMMEDIATE", &[]).unwrap();
    let mut b = Db::open(&Target::Sqlite(locked)).unwrap();
    let e = b.write_run(&odd_record(1, "L-1")).unwrap_err().to_string();
    assert!(
        e.contains("locked.db") && e.contains("locked") && e.contains("station db sync"),
        "{e}"
    );
    // A password in the URL is refused and never echoed.
    let e = Target::parse("postgres://u:s3cret@localhost/db", None)
        .unwrap_err()
        .to_string();
    assert!(!e.contains("s3cret") && e.contains("password_env"), "{e}");
}

/// Every table's row count (runs, run_boards, chips, parameters,
/// measurements, files, events, boards).
fn tables(t: &Target) -> Vec<i64> {
    let mut db = Db::open(t).unwrap();
    [
        "runs",
        "run_boards",
        "chips",
        "parameters",
        "measurements",
        "files",
        "events",
        "boards",
    ]
    .iter()
    .map(|table| count(&mut db, &format!("SELECT COUNT(*) FROM {table}")))
    .collect()
}

/// `station db import <run>` killed (SIGKILL) while it waits inside its
/// write transaction, after every row is written and before the commit.
fn kill_inside_write(t: &Target, run: &Path) {
    use std::io::BufRead;
    let mut child = Command::new(station_bin())
        .args(["db", "import", p(run), "--db", &t.arg()])
        .env(reports::db::write::PAUSE_ENV, "60000")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        let n = err.read_line(&mut line).unwrap();
        assert!(n > 0, "the import ended before pausing inside its write");
        if line.contains("paused inside the write transaction") {
            break;
        }
    }
    child.kill().unwrap();
    let _ = child.wait();
}

/// The number of parameter rows a complete record of `run` has.
fn complete_params(db: &mut Db, run_id: &str) -> i64 {
    db.query(
        "SELECT COUNT(*) FROM parameters WHERE run_id = ?",
        &[run_id.into()],
    )
    .unwrap()[0][0]
        .as_i64()
        .unwrap()
}

#[test]
fn a_station_killed_during_database_writes_leaves_each_run_once_and_complete() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let run = sim_run(&out, 4, 9, &[]);
    // Twenty runs of four boards each (copies under other names).
    for i in 0..19 {
        copy_dir(
            &run,
            &out.join("runs").join(format!("20260101T0000{i:02}Z")),
        );
    }
    let mut db = Db::open(&Target::Sqlite(out.join("station.db"))).unwrap();
    let full = complete_params(
        &mut db,
        &format!("station-1/{}", run.file_name().unwrap().to_str().unwrap()),
    );
    assert!(full > 1000);
    drop(db);
    let mut targets = vec![Target::Sqlite(dir.path().join("kill.db"))];
    targets.extend(pg("kill").inspect(|t| {
        ok(&station(&["db", "migrate", "--db", &t.arg()]));
    }));
    for t in targets {
        // Killed inside the write transaction (paused after every row is
        // written, before the commit): the database is as it was before.
        let first = run.clone();
        let before = tables(&t);
        kill_inside_write(&t, &first);
        assert_eq!(tables(&t), before, "{t:?}: a killed first write left rows");
        // The run as it was when it stopped (no verdict), stored; then its
        // finished record killed mid-write: the stopped record stays.
        let stopped = dir.path().join("stopped");
        copy_dir(&first, &stopped);
        let manifest = std::fs::read_to_string(stopped.join("run.toml")).unwrap();
        assert!(manifest.contains("finished = true"));
        std::fs::write(
            stopped.join("run.toml"),
            manifest.replace("finished = true", "finished = false"),
        )
        .unwrap();
        ok(&station(&["db", "import", p(&stopped), "--db", &t.arg()]));
        let id = format!(
            "station-1/{}",
            stopped.file_name().unwrap().to_str().unwrap()
        );
        let before = tables(&t);
        assert_eq!(before[3], 0, "a stopped run has no parameters yet");
        std::fs::write(stopped.join("run.toml"), &manifest).unwrap();
        kill_inside_write(&t, &stopped);
        assert_eq!(
            tables(&t),
            before,
            "{t:?}: a killed re-write changed the record"
        );
        let mut db = Db::open(&t).unwrap();
        assert_eq!(db.run_state(&id).unwrap(), Some(("ERROR".into(), false)));
        drop(db);
        ok(&station(&["db", "import", p(&stopped), "--db", &t.arg()]));
        let mut db = Db::open(&t).unwrap();
        assert_eq!(db.run_state(&id).unwrap().map(|s| s.1), Some(true));
        assert_eq!(complete_params(&mut db, &id), full);
        db.exec("DELETE FROM parameters", &[]).unwrap();
        db.exec("DELETE FROM measurements", &[]).unwrap();
        db.exec("DELETE FROM chips", &[]).unwrap();
        db.exec("DELETE FROM files", &[]).unwrap();
        db.exec("DELETE FROM events", &[]).unwrap();
        db.exec("DELETE FROM run_boards", &[]).unwrap();
        db.exec("DELETE FROM runs", &[]).unwrap();
        drop(db);
        let mut partial_seen = false;
        for delay_ms in [40u64, 90, 150, 250, 400] {
            let mut child = Command::new(station_bin())
                .args(["db", "import", p(&out), "--db", &t.arg()])
                .stdout(std::process::Stdio::null())
                .spawn()
                .unwrap();
            std::thread::sleep(std::time::Duration::from_millis(delay_ms));
            // SIGKILL: no destructor, no rollback by the station itself.
            let _ = child.kill();
            let _ = child.wait();
            let mut db = Db::open(&t).unwrap();
            let ids = db.run_ids().unwrap();
            partial_seen |= !ids.is_empty() && ids.len() < 20;
            for id in &ids {
                assert_eq!(
                    complete_params(&mut db, id),
                    full,
                    "{t:?}: run {id} is incomplete"
                );
            }
        }
        ok(&station(&[
            "db",
            "sync",
            "--out",
            p(&out),
            "--db",
            &t.arg(),
        ]));
        let mut db = Db::open(&t).unwrap();
        assert_eq!(count(&mut db, "SELECT COUNT(*) FROM runs"), 20, "{t:?}");
        assert_eq!(
            count(&mut db, "SELECT COUNT(*) FROM run_boards"),
            80,
            "{t:?}"
        );
        assert_eq!(
            count(&mut db, "SELECT COUNT(*) FROM parameters"),
            20 * full,
            "{t:?}"
        );
        eprintln!("{t:?}: a kill landed between runs: {partial_seen}");
    }
}

#[test]
fn verification_runs_are_recorded_with_their_limits_and_the_calibration_they_judged() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    sim_run(&out, 1, 4, &[]);
    let target = Target::Sqlite(out.join("station.db"));
    let mut db = Db::open(&target).unwrap();
    let rows = db
        .query(
            "SELECT path, run_id, serial FROM files WHERE kind = 'calibration'",
            &[],
        )
        .unwrap();
    let (cal_path, cal_run, serial) = (rows[0][0].text(), rows[0][1].text(), rows[0][2].text());
    drop(db);
    let o = station(&[
        "verify",
        &cal_path,
        "--sim",
        "--quick",
        "--seed",
        "4",
        "--boards",
        "1",
        "--out",
        p(&out),
    ]);
    assert!(
        matches!(o.status.code(), Some(0 | 1)),
        "exit {:?}: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
    let mut db = Db::open(&target).unwrap();
    let h = db.history(&serial).unwrap();
    assert_eq!(h.len(), 2, "the calibration and its verification");
    assert_eq!(h[1].plan, "verify");
    let v = h[1]
        .verifies
        .as_ref()
        .expect("the verification names its calibration");
    assert_eq!(v.calibration_run_id.as_deref(), Some(cal_run.as_str()));
    assert_eq!(
        std::fs::canonicalize(&v.calibration_path).unwrap(),
        std::fs::canonicalize(&cal_path).unwrap()
    );
    // The metrics with their limits and verdicts, no calibration parameters.
    let id: reports::db::backend::Value = h[1].run_id.clone().into();
    let m = db
        .query(
            "SELECT name, value, high, pass FROM measurements WHERE run_id = ? AND chip = 0 ORDER BY name",
            std::slice::from_ref(&id),
        )
        .unwrap();
    let angle = m
        .iter()
        .find(|r| r[0].text() == "verify.gyro_angle")
        .expect("gyro angle metric");
    let (value, high) = (angle[1].as_f64().unwrap(), angle[2].as_f64().unwrap());
    assert_eq!(angle[3].as_i64() == Some(1), value.abs() <= high);
    let chip_params = db
        .query(
            "SELECT COUNT(*) FROM parameters WHERE run_id = ? AND chip >= 0",
            std::slice::from_ref(&id),
        )
        .unwrap();
    assert_eq!(chip_params[0][0].as_i64(), Some(0));
    // People read it in the history; the verification's metrics feed spc.
    let o = ok(&station(&["db", "history", &serial, "--out", p(&out)]));
    assert!(
        o.contains("1 calibration(s), 1 verification run(s)")
            && o.contains("verification of the calibration made")
            && o.contains(&cal_run),
        "{o}"
    );
    let s = db.spc("verify.gyro_angle", Some(0), None, None).unwrap();
    assert_eq!(
        s.n, 2,
        "the calibration's own verification and the later one"
    );
}

#[test]
fn an_older_sqlite_file_is_upgraded_on_first_use_and_keeps_its_runs() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("old.db");
    let t = Target::Sqlite(file.clone());
    let mut db = Db::connect(&t).unwrap();
    db.migrate_to(1).unwrap();
    assert_eq!(db.schema_version().unwrap(), 1);
    db.write_run(&odd_record(1, "OLD-1")).unwrap();
    drop(db);
    let o = ok(&station(&["db", "history", "OLD-1", "--db", p(&file)]));
    assert!(o.contains("1 calibration(s)"), "{o}");
    let mut db = Db::connect(&t).unwrap();
    assert_eq!(db.schema_version().unwrap(), reports::db::SCHEMA_VERSION);
    assert_eq!(db.history("OLD-1").unwrap().len(), 1);
}
