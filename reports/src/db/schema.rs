//! Versioned migrations, the same SQL for SQLite and PostgreSQL.

use super::backend::Backend;

/// The schema this station writes and reads.
pub const SCHEMA_VERSION: u32 = 2;

/// Migration `n` takes the schema from version `n - 1` to `n`.
const MIGRATIONS: &[&str] = &[
    // 1: the OpenHTF-shaped record. chip = -1 holds board / array values.
    r#"
CREATE TABLE stations (
    station_id TEXT NOT NULL,
    software_version TEXT NOT NULL,
    config_hash TEXT NOT NULL,
    first_seen_utc TEXT NOT NULL,
    PRIMARY KEY (station_id, software_version, config_hash)
);
CREATE TABLE operators (
    name TEXT PRIMARY KEY,
    first_seen_utc TEXT NOT NULL
);
CREATE TABLE runs (
    run_id TEXT PRIMARY KEY,
    station_id TEXT NOT NULL,
    software_version TEXT NOT NULL,
    config_hash TEXT NOT NULL,
    operator TEXT NOT NULL,
    started_utc TEXT NOT NULL,
    finished_utc TEXT,
    plan_name TEXT NOT NULL,
    plan_hash TEXT NOT NULL,
    outcome TEXT NOT NULL,
    run_dir TEXT NOT NULL,
    table_identity TEXT NOT NULL,
    recorded_utc TEXT NOT NULL
);
CREATE TABLE boards (
    serial TEXT PRIMARY KEY,
    model TEXT NOT NULL,
    part TEXT NOT NULL,
    lot TEXT NOT NULL,
    first_seen_utc TEXT NOT NULL
);
CREATE TABLE run_boards (
    run_id TEXT NOT NULL REFERENCES runs (run_id),
    serial TEXT NOT NULL REFERENCES boards (serial),
    position BIGINT NOT NULL,
    firmware TEXT NOT NULL,
    outcome TEXT NOT NULL,
    failures TEXT NOT NULL,
    chips_passed BIGINT NOT NULL,
    chips_failed BIGINT NOT NULL,
    calibrated_utc TEXT NOT NULL,
    day TEXT NOT NULL,
    PRIMARY KEY (run_id, serial)
);
CREATE TABLE chips (
    run_id TEXT NOT NULL,
    serial TEXT NOT NULL,
    chip BIGINT NOT NULL,
    calibrated BIGINT NOT NULL,
    pass BIGINT NOT NULL,
    failure TEXT,
    PRIMARY KEY (run_id, serial, chip),
    FOREIGN KEY (run_id, serial) REFERENCES run_boards (run_id, serial)
);
CREATE TABLE parameters (
    run_id TEXT NOT NULL,
    serial TEXT NOT NULL,
    chip BIGINT NOT NULL,
    name TEXT NOT NULL,
    value DOUBLE PRECISION NOT NULL,
    sigma DOUBLE PRECISION,
    unit TEXT NOT NULL,
    PRIMARY KEY (run_id, serial, chip, name),
    FOREIGN KEY (run_id, serial) REFERENCES run_boards (run_id, serial)
);
CREATE TABLE measurements (
    run_id TEXT NOT NULL,
    serial TEXT NOT NULL,
    chip BIGINT NOT NULL,
    name TEXT NOT NULL,
    value DOUBLE PRECISION,
    low DOUBLE PRECISION,
    high DOUBLE PRECISION,
    unit TEXT NOT NULL,
    pass BIGINT NOT NULL,
    PRIMARY KEY (run_id, serial, chip, name),
    FOREIGN KEY (run_id, serial) REFERENCES run_boards (run_id, serial)
);
CREATE TABLE files (
    run_id TEXT NOT NULL,
    serial TEXT NOT NULL,
    kind TEXT NOT NULL,
    path TEXT NOT NULL,
    sha256 TEXT NOT NULL,
    PRIMARY KEY (run_id, serial, path),
    FOREIGN KEY (run_id, serial) REFERENCES run_boards (run_id, serial)
);
CREATE TABLE events (
    run_id TEXT NOT NULL REFERENCES runs (run_id),
    seq BIGINT NOT NULL,
    time_utc TEXT NOT NULL,
    kind TEXT NOT NULL,
    message TEXT NOT NULL,
    PRIMARY KEY (run_id, seq)
);
CREATE INDEX run_boards_serial ON run_boards (serial, calibrated_utc);
CREATE INDEX run_boards_day ON run_boards (day, run_id);
CREATE INDEX parameters_name ON parameters (name, chip);
CREATE INDEX measurements_name ON measurements (name, chip);
"#,
    // 2: `spc` reads one parameter over every board from an index alone
    // (name, chip, then the board and the value: no table look-up per
    // point), and a verification run names the calibration it verified.
    r#"
DROP INDEX parameters_name;
DROP INDEX measurements_name;
CREATE INDEX parameters_spc ON parameters (name, chip, run_id, serial, value);
CREATE INDEX measurements_spc ON measurements (name, chip, run_id, serial, value, low, high);
CREATE TABLE verifications (
    run_id TEXT NOT NULL,
    serial TEXT NOT NULL,
    calibration_path TEXT NOT NULL,
    calibration_sha256 TEXT NOT NULL,
    calibrated_utc TEXT NOT NULL,
    capture_sha256 TEXT NOT NULL,
    PRIMARY KEY (run_id, serial),
    FOREIGN KEY (run_id, serial) REFERENCES run_boards (run_id, serial)
);
CREATE INDEX verifications_capture ON verifications (capture_sha256);
CREATE INDEX files_sha256 ON files (sha256);
"#,
];

const META: &str =
    "CREATE TABLE IF NOT EXISTS schema_meta (name TEXT PRIMARY KEY, value TEXT NOT NULL)";

pub(crate) fn version(b: &mut dyn Backend) -> Result<u32, String> {
    // Look the table up first: reading a missing table would abort a
    // PostgreSQL transaction.
    let exists = match b.kind() {
        super::backend::Kind::Sqlite => b.query(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name = 'schema_meta'",
            &[],
        )?,
        super::backend::Kind::Postgres => b.query(
            "SELECT table_name::text FROM information_schema.tables WHERE table_schema = current_schema() AND table_name = 'schema_meta'",
            &[],
        )?,
    };
    if exists.is_empty() {
        return Ok(0);
    }
    let rows = b.query("SELECT value FROM schema_meta WHERE name = 'version'", &[])?;
    match rows
        .first()
        .and_then(|r| r.first())
        .and_then(|v| v.as_str())
    {
        None => Ok(0),
        Some(s) => s
            .parse()
            .map_err(|_| format!("schema_meta holds version '{s}', not a number")),
    }
}

/// Apply every migration past the current version, in one transaction.
pub(crate) fn migrate(b: &mut dyn Backend) -> Result<(), String> {
    migrate_to(b, SCHEMA_VERSION)
}

/// Apply the migrations past the current version up to `target`.
pub(crate) fn migrate_to(b: &mut dyn Backend, target: u32) -> Result<(), String> {
    b.begin()?;
    let r = (|| {
        b.batch(META)?;
        let rows = b.query("SELECT value FROM schema_meta WHERE name = 'version'", &[])?;
        let from: usize = rows
            .first()
            .and_then(|r| r.first())
            .and_then(|v| v.as_str())
            .and_then(|s| s.parse().ok())
            .unwrap_or(0);
        for sql in MIGRATIONS.iter().take(target as usize).skip(from) {
            b.batch(sql)?;
        }
        b.exec("DELETE FROM schema_meta WHERE name = 'version'", &[])?;
        b.exec(
            "INSERT INTO schema_meta (name, value) VALUES ('version', ?)",
            &[target.to_string().into()],
        )?;
        Ok(())
    })();
    match r {
        Ok(()) => b.batch("COMMIT"),
        Err(e) => {
            let _ = b.batch("ROLLBACK");
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn one_migration_per_version() {
        assert_eq!(super::MIGRATIONS.len() as u32, super::SCHEMA_VERSION);
    }
}
