//! The results database: every run's records, for a line of stations.
//!
//! The run directory stays the source of truth; the database mirrors it
//! (board history, yield, SPC, exports) and can always be rebuilt from it.
//!
//! - [`Db`]: a connection to the embedded SQLite file (WAL mode, created and
//!   migrated on first use) or to a PostgreSQL server (its schema is created
//!   or upgraded only by [`Db::migrate`], i.e. `station db migrate`); both go
//!   through one query layer with the same SQL ([`backend`]);
//! - [`record`]: the run record ([`record::RunRecord`], OpenHTF's test record:
//!   DUT, station, start / end, outcome, phases of measurements with limits
//!   and units) and its building from a board's `report.json`;
//! - [`Db::write_run`]: one transaction keyed by run id and board serial, so
//!   a run written twice is one run and a write killed halfway leaves
//!   nothing;
//! - [`query`]: `history`, `yield`, `spc`; [`export`]: OpenHTF JSON, CSV,
//!   Parquet; [`fleet`]: the fleet report page.

pub mod backend;
pub mod export;
pub mod fleet;
pub mod query;
pub mod record;
mod schema;
pub mod write;

use crate::{ReportError, Result};
use backend::{Backend, Kind, Postgres, Row, Sqlite, Value};
use std::path::{Path, PathBuf};

pub use schema::SCHEMA_VERSION;

/// Which database, as the station names it.
#[derive(Clone, PartialEq)]
pub enum Target {
    /// An SQLite file.
    Sqlite(PathBuf),
    /// A PostgreSQL server: the URL (no password in it) and the password
    /// read from an environment variable or a file.
    Postgres {
        url: String,
        password: Option<String>,
    },
}

impl std::fmt::Debug for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never the password.
        write!(f, "{}", self.describe())
    }
}

/// True when `s` names a PostgreSQL server rather than a file.
pub fn is_url(s: &str) -> bool {
    s.starts_with("postgres://") || s.starts_with("postgresql://")
}

impl Target {
    /// `--db PATH|URL` or `[database] url`. A URL carrying a password is
    /// refused: passwords come from `password_env` / `password_file` only.
    pub fn parse(s: &str, password: Option<String>) -> Result<Target> {
        if is_url(s) {
            let cfg: postgres::Config = s.parse().map_err(|e| ReportError::Database {
                db: redact(s),
                message: format!("not a valid PostgreSQL URL: {e}"),
            })?;
            if cfg.get_password().is_some() {
                return Err(ReportError::Database {
                    db: redact(s),
                    message: "the URL carries a password; remove it and give the password in the environment variable named by [database] password_env (default STATION_DB_PASSWORD) or a file named by password_file".into(),
                });
            }
            Ok(Target::Postgres {
                url: s.to_string(),
                password,
            })
        } else {
            Ok(Target::Sqlite(PathBuf::from(s)))
        }
    }

    /// What people read: the file, or the URL without any password.
    pub fn describe(&self) -> String {
        match self {
            Target::Sqlite(p) => format!("'{}'", p.display()),
            Target::Postgres { url, .. } => format!("'{}'", redact(url)),
        }
    }

    /// How to name this database on the command line.
    pub fn arg(&self) -> String {
        match self {
            Target::Sqlite(p) => p.display().to_string(),
            Target::Postgres { url, .. } => redact(url),
        }
    }
}

/// A URL with any `user:password@` reduced to `user@`.
pub fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    let (auth, host) = match rest.rsplit_once('@') {
        Some((a, h)) => (Some(a), h),
        None => (None, rest),
    };
    match auth {
        Some(a) => {
            let user = a.split(':').next().unwrap_or("");
            format!("{scheme}://{user}@{host}")
        }
        None => url.to_string(),
    }
}

/// An open database.
pub struct Db {
    backend: Box<dyn Backend>,
    target: Target,
}

impl std::fmt::Debug for Db {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Db({})", self.target.describe())
    }
}

const SQLITE_MAGIC: &[u8; 16] = b"SQLite format 3\0";

impl Db {
    /// Open for reading and writing records. SQLite is created and migrated
    /// here; PostgreSQL must already hold this station's schema version.
    pub fn open(target: &Target) -> Result<Db> {
        let mut db = Db::connect(target)?;
        match db.backend.kind() {
            Kind::Sqlite => {
                db.migrate()?;
            }
            Kind::Postgres => db.check_version()?,
        }
        Ok(db)
    }

    /// Open without touching the schema (for `station db migrate`).
    pub fn connect(target: &Target) -> Result<Db> {
        let backend: Box<dyn Backend> = match target {
            Target::Sqlite(path) => Box::new(open_sqlite(path, target)?),
            Target::Postgres { url, password } => {
                let mut cfg: postgres::Config = url.parse().map_err(|e| ReportError::Database {
                    db: target.describe(),
                    message: format!("not a valid PostgreSQL URL: {e}"),
                })?;
                if let Some(p) = password {
                    cfg.password(p);
                }
                if cfg.get_connect_timeout().is_none() {
                    cfg.connect_timeout(std::time::Duration::from_secs(5));
                }
                let client = cfg.connect(postgres::NoTls).map_err(|e| ReportError::Database {
                    db: target.describe(),
                    message: format!(
                        "cannot connect: {}; check that the server runs and the URL, user and password are right",
                        e.as_db_error().map_or_else(|| e.to_string(), |d| d.message().to_string())
                    ),
                })?;
                Box::new(Postgres { client })
            }
        };
        Ok(Db {
            backend,
            target: target.clone(),
        })
    }

    pub fn target(&self) -> &Target {
        &self.target
    }

    pub fn kind(&self) -> Kind {
        self.backend.kind()
    }

    pub(crate) fn err(&self, doing: &str, message: String) -> ReportError {
        ReportError::Database {
            db: self.target.describe(),
            message: format!("{doing}: {message}"),
        }
    }

    pub fn exec(&mut self, sql: &str, params: &[Value]) -> Result<u64> {
        self.backend
            .exec(sql, params)
            .map_err(|m| self.err("statement failed", explain(&m)))
    }

    pub fn query(&mut self, sql: &str, params: &[Value]) -> Result<Vec<Row>> {
        self.backend
            .query(sql, params)
            .map_err(|m| self.err("query failed", explain(&m)))
    }

    /// Many rows into one table, the fastest way each database takes them.
    pub(crate) fn insert_rows(&mut self, table: &str, cols: &[&str], rows: &[Row]) -> Result<u64> {
        self.backend
            .insert_rows(table, cols, rows)
            .map_err(|m| self.err(&format!("writing {table}"), explain(&m)))
    }

    /// The schema version the database holds (0: none yet).
    pub fn schema_version(&mut self) -> Result<u32> {
        schema::version(self.backend.as_mut())
            .map_err(|m| self.err("reading the schema version", explain(&m)))
    }

    fn check_version(&mut self) -> Result<()> {
        let v = self.schema_version()?;
        if v == SCHEMA_VERSION {
            return Ok(());
        }
        let what = if v == 0 {
            format!(
                "holds no station schema; create it with `station db migrate --db {}` (as the role that may alter the schema)",
                self.target.arg()
            )
        } else if v < SCHEMA_VERSION {
            format!(
                "holds schema version {v}, older than this station's {SCHEMA_VERSION}; upgrade it with `station db migrate --db {}`",
                self.target.arg()
            )
        } else {
            format!(
                "holds schema version {v}, newer than this station's {SCHEMA_VERSION}; update this station's software (its results are spooled meanwhile)"
            )
        };
        Err(ReportError::Database {
            db: self.target.describe(),
            message: format!("refused: the database {what}"),
        })
    }

    /// Create or upgrade the schema to [`SCHEMA_VERSION`]; returns the
    /// version before. A database newer than this station is refused.
    pub fn migrate(&mut self) -> Result<u32> {
        let before = self.schema_version()?;
        if before > SCHEMA_VERSION {
            return self.check_version().map(|_| before);
        }
        if before == SCHEMA_VERSION {
            return Ok(before);
        }
        schema::migrate(self.backend.as_mut())
            .map_err(|m| self.err("migrating the schema", explain(&m)))?;
        Ok(before)
    }

    /// Create or upgrade the schema only up to `version` (an older
    /// station's schema: for the tests of the upgrade path).
    #[doc(hidden)]
    pub fn migrate_to(&mut self, version: u32) -> Result<()> {
        let version = version.min(SCHEMA_VERSION);
        schema::migrate_to(self.backend.as_mut(), version)
            .map_err(|m| self.err("migrating the schema", explain(&m)))
    }

    /// Run `f` in one transaction: all of it or nothing.
    pub(crate) fn transaction<T>(&mut self, f: impl FnOnce(&mut Db) -> Result<T>) -> Result<T> {
        self.backend
            .begin()
            .map_err(|m| self.err("starting a transaction", explain(&m)))?;
        match f(self) {
            Ok(v) => {
                if let Err(m) = self.backend.batch("COMMIT") {
                    let _ = self.backend.batch("ROLLBACK");
                    return Err(self.err("committing", explain(&m)));
                }
                Ok(v)
            }
            Err(e) => {
                let _ = self.backend.batch("ROLLBACK");
                Err(e)
            }
        }
    }
}

/// Add what to do to the driver's words for the failures people meet.
fn explain(m: &str) -> String {
    let l = m.to_lowercase();
    if l.contains("database is locked") || l.contains("database is busy") {
        format!(
            "{m}; another process holds the database locked: let it finish or stop it, then run `station db sync`"
        )
    } else if l.contains("disk is full") || l.contains("no space") {
        format!("{m}; the disk is full: free space, then run `station db sync`")
    } else if l.contains("not a database") || l.contains("malformed") {
        format!(
            "{m}; the file is corrupt: move it aside and rebuild it with `station db sync` (the run directories hold every record)"
        )
    } else if l.contains("permission denied") {
        format!(
            "{m}; this role may not do that: the station writes with the insert/read role, `station db migrate` needs the schema owner"
        )
    } else {
        m.to_string()
    }
}

fn open_sqlite(path: &Path, target: &Target) -> Result<Sqlite> {
    let refuse = |message: String| ReportError::Database {
        db: target.describe(),
        message,
    };
    if let Ok(bytes) = std::fs::read(path).map(|b| b.into_iter().take(16).collect::<Vec<u8>>())
        && !bytes.is_empty()
        && bytes.as_slice() != SQLITE_MAGIC
    {
        return Err(refuse(
            "is not an SQLite database (corrupt, or another file): move it aside and rebuild it with `station db sync` (the run directories hold every record)".into(),
        ));
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| refuse(format!("cannot create its directory: {e}")))?;
    }
    let conn = rusqlite::Connection::open(path)
        .map_err(|e| refuse(format!("cannot open: {}", explain(&e.to_string()))))?;
    conn.busy_timeout(std::time::Duration::from_secs(5))
        .map_err(|e| refuse(e.to_string()))?;
    conn.execute_batch("PRAGMA foreign_keys = ON;")
        .map_err(|e| refuse(explain(&e.to_string())))?;
    let mode: String = conn
        .query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))
        .map_err(|e| refuse(format!("cannot open: {}", explain(&e.to_string()))))?;
    if !mode.eq_ignore_ascii_case("wal") {
        return Err(refuse(format!(
            "cannot switch to WAL mode (the journal stays '{mode}'); put the database on a local disk"
        )));
    }
    // WAL with NORMAL sync keeps every committed transaction atomic across a
    // crash of the station (only a power loss can lose the last commit,
    // which the run directory still holds and `db sync` restores).
    conn.execute_batch("PRAGMA synchronous = NORMAL;")
        .map_err(|e| refuse(explain(&e.to_string())))?;
    // Queries over a fleet read a hundred thousand index entries: mapped
    // pages and a 64 MiB cache instead of a read() call per 4 KiB page
    // (what the profile of `spc` over every chip showed first).
    conn.execute_batch("PRAGMA mmap_size = 268435456; PRAGMA cache_size = -65536;")
        .map_err(|e| refuse(explain(&e.to_string())))?;
    Ok(Sqlite { conn })
}
