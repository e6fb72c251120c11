//! `station solve`: a calibration from a recording made elsewhere (the
//! i2Nav group's 16-chip recordings), without the table.
//!
//! Owns: the site and plan given on the command line, the calibration file
//! written, the per-chip summary printed. Must not: touch a device.

use crate::cli::SolveArgs;
use anyhow::{Context, Result, anyhow, bail};
use procedures::earth::Site;
use procedures::import::i2nav;
use reports::calfile::{CalibrationFile, CalibrationMeta, CaptureSection, StationSection};

/// `station solve --import i2nav <dir> ... --out <calibration.toml>`
pub fn cmd_solve(args: &SolveArgs) -> Result<()> {
    if args.out.exists() {
        bail!(
            "'{}' exists; a calibration is never overwritten (choose another --out)",
            args.out.display()
        );
    }
    let plan = read_plan(args)?;
    let site = Site {
        latitude_deg: args.site_lat,
        height_m: 0.0,
        gravity_mps2: args.gravity,
    };
    site.validate()
        .map_err(|e| anyhow!("--site-lat/--gravity: {e}"))?;
    let t = std::time::Instant::now();
    let solved = i2nav::solve_recording(
        &args.dir,
        plan.as_ref(),
        site,
        args.heading,
        &procedures::solve::SolveOptions::default(),
    )
    .map_err(|e| anyhow!("{e}"))
    .with_context(|| format!("solving the i2Nav recording in '{}'", args.dir.display()))?;
    let solve_s = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    let cals = solved.calibrations();
    let file = calibration_file(args, &solved, &cals, plan, site)?;
    crate::session::rundir::write_atomic(
        &args.out,
        file.to_toml().map_err(|e| anyhow!("{e}"))?.as_bytes(),
    )?;
    let write_s = t.elapsed().as_secs_f64();
    if std::env::var_os("STATION_TIMINGS").is_some() {
        print_timings(&solved, cals.len(), solve_s, write_s);
    }
    print_summary(args, &cals);
    Ok(())
}

/// The `--plan` file, if one is given.
fn read_plan(args: &SolveArgs) -> Result<Option<procedures::plan::Plan>> {
    let Some(p) = &args.plan else {
        return Ok(None);
    };
    let text = std::fs::read_to_string(p)
        .with_context(|| format!("cannot read plan '{}'", p.display()))?;
    Ok(Some(crate::config::parse_toml::<procedures::plan::Plan>(
        &text,
        &p.display().to_string(),
    )?))
}

/// The sealed calibration file of a solved recording (verified against no
/// drive: a recording has none, and its verdict says so).
fn calibration_file(
    args: &SolveArgs,
    solved: &i2nav::RecordingSolve,
    cals: &[Result<procedures::solve::ChipCalibration, procedures::solve::SolveError>],
    plan: Option<procedures::plan::Plan>,
    site: Site,
) -> Result<CalibrationFile> {
    let ds = &solved.dataset;
    // The recording's identity: the SHA-256 of its 16 files' SHA-256s, in
    // chip order (each file hashed in the one pass that reads it).
    let digests: Vec<u8> = solved.file_sha256.iter().flatten().copied().collect();
    let serial = args
        .dir
        .file_name()
        .and_then(|n| n.to_str())
        .filter(|s| reports::calfile::validate_serial(s).is_ok())
        .unwrap_or("i2nav")
        .to_string();
    let verification =
        reports::verify::verify_board(ds, cals, &reports::verify::VerifyLimits::default());
    let meta = CalibrationMeta {
        board: reports::calfile::BoardSection {
            model: "i2Nav IMU-Array (imported)".into(),
            serial,
            firmware: "unknown".into(),
            part: "ICM20602".into(),
            chips: ds.geometry.len(),
        },
        station: StationSection {
            id: "offline".into(),
            software_version: env!("CARGO_PKG_VERSION").into(),
            operator: String::new(),
            time_utc: reports::utc_now(),
        },
        site,
        plan: plan.unwrap_or_else(procedures::plan::Plan::reference_i2nav),
        capture: CaptureSection {
            file: args.dir.display().to_string(),
            sha256: reports::calfile::sha256_hex(&digests),
        },
    };
    CalibrationFile::assemble(meta, &ds.geometry, cals, &verification).map_err(|e| anyhow!("{e}"))
}

/// The phases' times (`STATION_TIMINGS` set), on stderr: wall, and the
/// process's CPU time (every thread).
fn print_timings(solved: &i2nav::RecordingSolve, chips: usize, solve_s: f64, write_s: f64) {
    let tm = &solved.timings;
    let [read, segment, build, solve] = tm.cpu_s;
    eprintln!(
        "timing read (one pass over the files: read, check, board mean; the plan resolved beside): {:.3} s, CPU {read:.3} s",
        tm.read_s
    );
    eprintln!(
        "timing segment (windows, first attitudes): {:.3} s, CPU {segment:.3} s",
        tm.segment_s
    );
    eprintln!(
        "timing build ({chips} chips' window sums over the cores): {:.3} s, CPU {build:.3} s",
        tm.build_s
    );
    eprintln!(
        "timing solve ({} attitude propagations of the board, every chip solved per iteration): {:.3} s, CPU {solve:.3} s",
        tm.propagations, tm.solve_s
    );
    eprintln!(
        "timing hash (the files' SHA-256, its own thread beside the phases above): {:.3} s, CPU {:.3} s",
        tm.hash_s, tm.hash_cpu_s
    );
    eprintln!(
        "timing write (verify, assemble, file): {write_s:.3} s; total {:.3} s, CPU {:.3} s",
        solve_s + write_s,
        i2nav::process_cpu_s()
    );
    let it: Vec<usize> = solved.chips.iter().map(|c| c.iterations).collect();
    eprintln!("attitude iterations per chip: {it:?}");
}

/// One line per chip on stdout.
fn print_summary(
    args: &SolveArgs,
    cals: &[Result<procedures::solve::ChipCalibration, procedures::solve::SolveError>],
) {
    let ok = cals.iter().filter(|c| c.is_ok()).count();
    println!(
        "solved {ok} of {} chips from '{}' -> {}",
        cals.len(),
        args.dir.display(),
        args.out.display()
    );
    for (i, c) in cals.iter().enumerate() {
        match c {
            Ok(c) => println!(
                "chip {i:2}: accel scale {:>7.0} {:>7.0} {:>7.0} ppm, gyro scale {:>7.0} {:>7.0} {:>7.0} ppm, gyro bias {:>8.4} {:>8.4} {:>8.4} deg/s",
                c.accel.decomposition.scale_ppm.x,
                c.accel.decomposition.scale_ppm.y,
                c.accel.decomposition.scale_ppm.z,
                c.gyro.decomposition.scale_ppm.x,
                c.gyro.decomposition.scale_ppm.y,
                c.gyro.decomposition.scale_ppm.z,
                c.gyro.b.x,
                c.gyro.b.y,
                c.gyro.b.z
            ),
            Err(e) => println!("chip {i:2}: {e}"),
        }
    }
    println!("(no verification drive in a recording: the file's verdict says so)");
}
