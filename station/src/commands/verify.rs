//! `station verify <calibration>`: the verification drive judged with an
//! existing calibration file (which is not modified).
//!
//! Owns: the run request of a verification and its printed verdict. Must
//! not: run the steps (the session's [`crate::session::run::verify_only`]
//! does).

use crate::cli::{RunArgs, VerifyArgs};
use crate::commands::run::run_config;
use crate::devices::rig::SimSpec;
use crate::exit::{EXIT_ERROR, EXIT_FAIL, EXIT_PASS, print_error};
use crate::session::engine::StopControl;
use crate::session::run::{RunRequest, verify_only};
use anyhow::{Result, anyhow};

/// `station verify <calibration>`: run the verification plan with it.
pub fn cmd_verify(args: &VerifyArgs) -> i32 {
    let r = (|| -> Result<i32> {
        let file = reports::calfile::load(&args.calibration).map_err(|e| anyhow!("{e}"))?;
        let calibration_file = args.calibration.clone();
        let run_args = RunArgs {
            sim: args.sim,
            speed: None,
            quick: args.quick,
            plan: None,
            rig: args.rig.clone(),
            headless: true,
            config: args.config.clone(),
            out: args.out.clone(),
            operator: None,
            yes: true,
        };
        let cfg = run_config(&run_args)?;
        let sim = args.sim.then(|| SimSpec {
            seed: args.rig.seed,
            boards: args.rig.boards,
            faults: args.rig.faults.clone(),
        });
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .start_paused(args.sim)
            .build()?;
        rt.block_on(async move {
            let devices = match &sim {
                Some(s) => crate::devices::rig::build(s, &cfg)?.0,
                None => crate::devices::rig::open_real(&cfg)?,
            };
            let (tx, rx) = tokio::sync::mpsc::channel(1024);
            let printer = tokio::spawn(crate::outputs::headless::print_events(rx));
            let req = RunRequest {
                out_dir: cfg.output.dir.clone(),
                cfg,
                sim,
                resume: None,
            };
            let r = verify_only(
                req,
                devices,
                tx,
                StopControl::default(),
                file,
                &calibration_file,
            )
            .await;
            let _ = printer.await;
            let v = r?;
            println!(
                "verification of board {}: {}",
                v.serial,
                if v.pass { "PASS" } else { "FAIL" }
            );
            for f in &v.failures {
                println!("  failed: {f}");
            }
            for f in &v.report_files {
                println!("  report {f}");
            }
            Ok(if v.pass { EXIT_PASS } else { EXIT_FAIL })
        })
    })();
    match r {
        Ok(c) => c,
        Err(e) => {
            print_error(&e);
            EXIT_ERROR
        }
    }
}
