//! `station db ...`: the results database's commands (migrate, import,
//! sync, history, yield, boards, SPC, export, fleet report).
//!
//! Owns: each subcommand's output (text or JSON lines). Must not: build run
//! records itself ([`crate::session::db`] builds them from run directories).

use crate::cli::{DbArgs, DbCommand, DbExportFormat};
use crate::config::StationConfig;
use crate::session::db::{import_one, run_dirs, sync, target};
use crate::session::rundir::write_atomic;
use anyhow::{Context, Result, bail};
use reports::db::Db;
use std::path::Path;

fn config_for(args: &DbArgs) -> Result<StationConfig> {
    match &args.config {
        Some(p) => StationConfig::load(p),
        None if Path::new("station.toml").is_file() => {
            StationConfig::load(Path::new("station.toml"))
        }
        None => Ok(StationConfig::builtin()),
    }
}

fn write_out(path: Option<&Path>, bytes: &[u8]) -> Result<()> {
    match path {
        Some(p) => {
            write_atomic(p, bytes)?;
            eprintln!("wrote {}", p.display());
        }
        None => {
            use std::io::Write;
            std::io::stdout().write_all(bytes)?;
        }
    }
    Ok(())
}

/// `station db ...`.
pub fn cmd_db(args: DbArgs) -> Result<()> {
    let cfg = config_for(&args)?;
    let out = args.out.clone().unwrap_or_else(|| cfg.output.dir.clone());
    let target = target(&cfg.database, &out, args.db.as_deref())?;
    let open = || -> Result<Db> { Ok(Db::open(&target)?) };
    match args.command {
        DbCommand::Migrate => {
            let mut db = Db::connect(&target)?;
            let before = db.migrate()?;
            if before == reports::db::SCHEMA_VERSION {
                println!(
                    "database {} already at schema version {}",
                    target.describe(),
                    reports::db::SCHEMA_VERSION
                );
            } else {
                println!(
                    "database {}: schema version {before} -> {}",
                    target.describe(),
                    reports::db::SCHEMA_VERSION
                );
            }
        }
        DbCommand::Import { paths } => {
            let mut db = open()?;
            let (mut runs, mut replaced) = (0, 0);
            for p in &paths {
                for dir in run_dirs(p)? {
                    let s = import_one(&mut db, &dir)?;
                    runs += 1;
                    replaced += usize::from(s.replaced);
                    if args.json {
                        println!(
                            "{}",
                            serde_json::json!({"run_dir": dir.display().to_string(), "boards": s.boards, "parameters": s.parameters, "measurements": s.measurements, "replaced": s.replaced})
                        );
                    }
                }
            }
            if !args.json {
                println!(
                    "imported {runs} run(s) into {} ({replaced} already there, replaced)",
                    target.describe()
                );
            }
        }
        DbCommand::Sync => {
            let mut db = open()?;
            let s = sync(&mut db, &out)?;
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({"written": s.written, "unchanged": s.unchanged, "spooled_cleared": s.spooled_cleared})
                );
            } else {
                println!(
                    "{}: {} run(s) written ({} from the spool), {} already up to date",
                    target.describe(),
                    s.written,
                    s.spooled_cleared,
                    s.unchanged
                );
            }
        }
        DbCommand::History { serial, top } => {
            let h = open()?.history(&serial)?;
            if args.json {
                for c in &h {
                    println!("{}", serde_json::to_string(c)?);
                }
            } else {
                print!("{}", reports::db::query::render_history(&serial, &h, top));
            }
        }
        DbCommand::Yield { since, station } => {
            if let Some(d) = &since {
                chrono::NaiveDate::parse_from_str(d, "%Y-%m-%d")
                    .with_context(|| format!("--since '{d}': give a date as YYYY-MM-DD"))?;
            }
            let y = open()?.yield_report(since.as_deref(), station.as_deref())?;
            if args.json {
                for r in &y.rows {
                    println!("{}", serde_json::to_string(r)?);
                }
                for r in &y.reasons {
                    println!(
                        "{}",
                        serde_json::json!({"reason": r.reason, "count": r.count})
                    );
                }
            } else {
                print!("{}", reports::db::query::render_yield(&y));
            }
        }
        DbCommand::Boards {
            software,
            table,
            station,
            since,
            until,
        } => {
            for d in since.iter().chain(until.iter()) {
                chrono::NaiveDate::parse_from_str(d, "%Y-%m-%d")
                    .with_context(|| format!("--since/--until '{d}': give a date as YYYY-MM-DD"))?;
            }
            let b = open()?.boards(&reports::db::query::BoardFilter {
                software,
                table,
                station,
                since,
                until,
            })?;
            if args.json {
                for r in &b {
                    println!("{}", serde_json::to_string(r)?);
                }
            } else {
                print!("{}", reports::db::query::render_boards(&b));
            }
        }
        DbCommand::Spc {
            parameter,
            chip,
            low,
            high,
            list,
        } => {
            let s = open()?.spc(&parameter, chip, low, high)?;
            if args.json {
                println!("{}", serde_json::to_string(&s)?);
            } else {
                print!("{}", reports::db::query::render_spc(&s, list));
            }
        }
        DbCommand::Export { format, output } => {
            let mut db = open()?;
            let mut bytes = Vec::new();
            match format {
                DbExportFormat::Openhtf => {
                    for r in db.openhtf_records()? {
                        bytes.extend(serde_json::to_string(&r)?.into_bytes());
                        bytes.push(b'\n');
                    }
                }
                DbExportFormat::Csv => {
                    reports::db::export::write_csv(&db.flat_rows()?, &mut bytes)?
                }
                DbExportFormat::Parquet => {
                    if output.is_none() {
                        bail!("parquet is binary: name the file with --output <file.parquet>");
                    }
                    reports::db::export::write_parquet(&db.flat_rows()?, &mut bytes)?
                }
            }
            write_out(output.as_deref(), &bytes)?;
        }
        DbCommand::Report { output, since } => {
            let mut db = open()?;
            let html = reports::db::fleet::fleet_report(&mut db, since.as_deref())?;
            let p = output.unwrap_or_else(|| out.join("fleet-report.html"));
            write_out(Some(&p), html.as_bytes())?;
        }
    }
    Ok(())
}
