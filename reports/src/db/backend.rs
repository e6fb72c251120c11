//! One query layer over SQLite and PostgreSQL: every statement is written
//! once, with `?` placeholders, and always bound as parameters (never
//! formatted into the SQL). PostgreSQL gets the placeholders renumbered
//! `$1, $2, ...`; the shared column types are TEXT, BIGINT and DOUBLE
//! PRECISION, which both databases read the same way.

use std::fmt;

/// A bound parameter or a returned cell.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Null,
    Int(i64),
    Real(f64),
    Text(String),
}

impl Value {
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Int(i) => Some(*i as f64),
            Value::Real(r) => Some(*r),
            _ => None,
        }
    }
    pub fn as_i64(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Real(r) => Some(*r as i64),
            _ => None,
        }
    }
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Text(s) => Some(s),
            _ => None,
        }
    }
    pub fn text(&self) -> String {
        match self {
            Value::Null => String::new(),
            Value::Int(i) => i.to_string(),
            Value::Real(r) => r.to_string(),
            Value::Text(s) => s.clone(),
        }
    }
}

impl From<&str> for Value {
    fn from(s: &str) -> Self {
        Value::Text(s.to_string())
    }
}
impl From<String> for Value {
    fn from(s: String) -> Self {
        Value::Text(s)
    }
}
impl From<&String> for Value {
    fn from(s: &String) -> Self {
        Value::Text(s.clone())
    }
}
impl From<i64> for Value {
    fn from(i: i64) -> Self {
        Value::Int(i)
    }
}
impl From<usize> for Value {
    fn from(i: usize) -> Self {
        Value::Int(i as i64)
    }
}
impl From<bool> for Value {
    fn from(b: bool) -> Self {
        Value::Int(i64::from(b))
    }
}
impl From<f64> for Value {
    fn from(r: f64) -> Self {
        if r.is_finite() {
            Value::Real(r)
        } else {
            Value::Null
        }
    }
}
impl<T: Into<Value>> From<Option<T>> for Value {
    fn from(o: Option<T>) -> Self {
        o.map_or(Value::Null, Into::into)
    }
}

pub type Row = Vec<Value>;

/// Which database a connection talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Sqlite,
    Postgres,
}

/// What both databases do for us. Errors are the driver's words; the
/// caller adds which database and what it was doing.
pub(crate) trait Backend: Send {
    fn kind(&self) -> Kind;
    fn exec(&mut self, sql: &str, params: &[Value]) -> Result<u64, String>;
    fn query(&mut self, sql: &str, params: &[Value]) -> Result<Vec<Row>, String>;
    /// Statements without parameters (schema, BEGIN / COMMIT).
    fn batch(&mut self, sql: &str) -> Result<(), String>;
    /// Start a write transaction.
    fn begin(&mut self) -> Result<(), String> {
        self.batch("BEGIN")
    }
    /// Insert many rows of plain values into `table` (a run's thousands of
    /// parameters): inside the caller's transaction, all or none.
    fn insert_rows(&mut self, table: &str, cols: &[&str], rows: &[Row]) -> Result<u64, String> {
        // One prepared single-row statement, stepped per row: SQLite's
        // fastest way in (no parsing per row, no statement size limit).
        let sql = format!(
            "INSERT INTO {table} ({}) VALUES ({})",
            cols.join(", "),
            vec!["?"; cols.len()].join(", ")
        );
        let mut n = 0;
        for r in rows {
            n += self.exec(&sql, r)?;
        }
        Ok(n)
    }
}

// ---------------------------------------------------------------- SQLite

pub(crate) struct Sqlite {
    pub conn: rusqlite::Connection,
}

impl rusqlite::ToSql for Value {
    fn to_sql(&self) -> rusqlite::Result<rusqlite::types::ToSqlOutput<'_>> {
        use rusqlite::types::{ToSqlOutput, ValueRef};
        Ok(match self {
            Value::Null => ToSqlOutput::Borrowed(ValueRef::Null),
            Value::Int(i) => ToSqlOutput::Borrowed(ValueRef::Integer(*i)),
            Value::Real(r) => ToSqlOutput::Borrowed(ValueRef::Real(*r)),
            Value::Text(s) => ToSqlOutput::Borrowed(ValueRef::Text(s.as_bytes())),
        })
    }
}

fn sqlite_cell(v: rusqlite::types::ValueRef<'_>) -> Value {
    use rusqlite::types::ValueRef;
    match v {
        ValueRef::Null => Value::Null,
        ValueRef::Integer(i) => Value::Int(i),
        ValueRef::Real(r) => Value::Real(r),
        ValueRef::Text(t) | ValueRef::Blob(t) => {
            Value::Text(String::from_utf8_lossy(t).into_owned())
        }
    }
}

impl Backend for Sqlite {
    fn kind(&self) -> Kind {
        Kind::Sqlite
    }
    fn exec(&mut self, sql: &str, params: &[Value]) -> Result<u64, String> {
        let mut st = self.conn.prepare_cached(sql).map_err(|e| e.to_string())?;
        st.execute(rusqlite::params_from_iter(params.iter()))
            .map(|n| n as u64)
            .map_err(|e| e.to_string())
    }
    fn query(&mut self, sql: &str, params: &[Value]) -> Result<Vec<Row>, String> {
        let mut st = self.conn.prepare_cached(sql).map_err(|e| e.to_string())?;
        let n = st.column_count();
        let mut rows = st
            .query(rusqlite::params_from_iter(params.iter()))
            .map_err(|e| e.to_string())?;
        let mut out = Vec::new();
        while let Some(r) = rows.next().map_err(|e| e.to_string())? {
            let mut row = Vec::with_capacity(n);
            for i in 0..n {
                row.push(sqlite_cell(r.get_ref(i).map_err(|e| e.to_string())?));
            }
            out.push(row);
        }
        Ok(out)
    }
    fn batch(&mut self, sql: &str) -> Result<(), String> {
        self.conn.execute_batch(sql).map_err(|e| e.to_string())
    }
    fn begin(&mut self) -> Result<(), String> {
        // Take the write lock now, not at the first write: two writers never
        // deadlock upgrading a read lock.
        self.batch("BEGIN IMMEDIATE")
    }
}

// ------------------------------------------------------------ PostgreSQL

pub(crate) struct Postgres {
    pub client: postgres::Client,
}

impl postgres::types::ToSql for Value {
    fn to_sql(
        &self,
        ty: &postgres::types::Type,
        out: &mut postgres::types::private::BytesMut,
    ) -> Result<postgres::types::IsNull, Box<dyn std::error::Error + Sync + Send>> {
        use postgres::types::{IsNull, Type};
        match self {
            Value::Null => Ok(IsNull::Yes),
            Value::Int(i) if *ty == Type::FLOAT8 => (*i as f64).to_sql(ty, out),
            Value::Int(i) if *ty == Type::INT4 => i32::try_from(*i)?.to_sql(ty, out),
            Value::Int(i) => i.to_sql(ty, out),
            Value::Real(r) => r.to_sql(ty, out),
            Value::Text(s) => s.as_str().to_sql(ty, out),
        }
    }
    fn accepts(_: &postgres::types::Type) -> bool {
        true
    }
    postgres::types::to_sql_checked!();
}

/// `?` placeholders to `$n` (the shared SQL never has `?` inside a literal).
pub(crate) fn numbered(sql: &str) -> String {
    let mut out = String::with_capacity(sql.len() + 16);
    let mut n = 0;
    for c in sql.chars() {
        if c == '?' {
            n += 1;
            out.push('$');
            out.push_str(&n.to_string());
        } else {
            out.push(c);
        }
    }
    out
}

fn pg_err(e: postgres::Error) -> String {
    match e.as_db_error() {
        Some(db) => format!("{} ({})", db.message(), db.code().code()),
        None => e.to_string(),
    }
}

fn pg_cell(row: &postgres::Row, i: usize) -> Result<Value, String> {
    use postgres::types::Type;
    let ty = row.columns()[i].type_().clone();
    let e = |e: postgres::Error| pg_err(e);
    Ok(if ty == Type::INT8 {
        row.try_get::<_, Option<i64>>(i)
            .map_err(e)?
            .map_or(Value::Null, Value::Int)
    } else if ty == Type::INT4 {
        row.try_get::<_, Option<i32>>(i)
            .map_err(e)?
            .map_or(Value::Null, |v| Value::Int(v.into()))
    } else if ty == Type::FLOAT8 {
        row.try_get::<_, Option<f64>>(i)
            .map_err(e)?
            .map_or(Value::Null, Value::Real)
    } else if ty == Type::FLOAT4 {
        row.try_get::<_, Option<f32>>(i)
            .map_err(e)?
            .map_or(Value::Null, |v| Value::Real(v.into()))
    } else if ty == Type::BOOL {
        row.try_get::<_, Option<bool>>(i)
            .map_err(e)?
            .map_or(Value::Null, |b| Value::Int(b.into()))
    } else {
        row.try_get::<_, Option<String>>(i)
            .map_err(e)?
            .map_or(Value::Null, Value::Text)
    })
}

impl Backend for Postgres {
    fn kind(&self) -> Kind {
        Kind::Postgres
    }
    fn exec(&mut self, sql: &str, params: &[Value]) -> Result<u64, String> {
        let refs: Vec<&(dyn postgres::types::ToSql + Sync)> = params
            .iter()
            .map(|v| v as &(dyn postgres::types::ToSql + Sync))
            .collect();
        self.client
            .execute(numbered(sql).as_str(), &refs)
            .map_err(pg_err)
    }
    fn query(&mut self, sql: &str, params: &[Value]) -> Result<Vec<Row>, String> {
        let refs: Vec<&(dyn postgres::types::ToSql + Sync)> = params
            .iter()
            .map(|v| v as &(dyn postgres::types::ToSql + Sync))
            .collect();
        let rows = self
            .client
            .query(numbered(sql).as_str(), &refs)
            .map_err(pg_err)?;
        rows.iter()
            .map(|r| (0..r.len()).map(|i| pg_cell(r, i)).collect())
            .collect()
    }
    fn batch(&mut self, sql: &str) -> Result<(), String> {
        self.client.batch_execute(sql).map_err(pg_err)
    }
    /// COPY ... FROM STDIN: one stream, no statement to parse and plan.
    /// Multi-row INSERTs of 4,000 parameters spent most of a run's write
    /// parsing, binding and executing those statements (measured with
    /// `log_min_duration_statement = 0`); COPY takes a third of that.
    fn insert_rows(&mut self, table: &str, cols: &[&str], rows: &[Row]) -> Result<u64, String> {
        use std::io::Write;
        if rows.is_empty() {
            return Ok(0);
        }
        let mut text = String::with_capacity(rows.len() * 64);
        for r in rows {
            for (i, v) in r.iter().enumerate() {
                if i > 0 {
                    text.push('\t');
                }
                copy_field(&mut text, v);
            }
            text.push('\n');
        }
        let mut w = self
            .client
            .copy_in(format!("COPY {table} ({}) FROM STDIN", cols.join(", ")).as_str())
            .map_err(pg_err)?;
        w.write_all(text.as_bytes()).map_err(|e| e.to_string())?;
        w.finish().map_err(pg_err)
    }
}

/// One value in COPY's text format: `\N` for NULL, the escapes for
/// backslash, tab, newline and carriage return; reals in Rust's shortest
/// round-trip form, which PostgreSQL reads back to the same bits.
fn copy_field(out: &mut String, v: &Value) {
    match v {
        Value::Null => out.push_str("\\N"),
        Value::Int(i) => out.push_str(&i.to_string()),
        Value::Real(r) => out.push_str(&format!("{r:?}")),
        Value::Text(s) => {
            for c in s.chars() {
                match c {
                    '\\' => out.push_str("\\\\"),
                    '\t' => out.push_str("\\t"),
                    '\n' => out.push_str("\\n"),
                    '\r' => out.push_str("\\r"),
                    c => out.push(c),
                }
            }
        }
    }
}

impl fmt::Debug for dyn Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?} backend", self.kind())
    }
}
