//! The commands: one file per `station` subcommand, each a small function
//! from its parsed arguments to an exit code or an error.
//!
//! Owns: what each command does with its arguments, and [`dispatch`], the
//! one place a parsed command line becomes a call. Must not: own a run (that
//! is the session's), open devices itself (the devices layer does), or draw
//! a screen (the outputs do). Nothing in the crate imports this layer.

pub mod db;
pub mod drive;
pub mod export;
pub mod init;
pub mod plan;
pub mod report;
pub mod resume;
pub mod run;
pub mod sim;
pub mod solve;
pub mod verify;

use crate::cli::{Cli, Command, PlanCommand};
use crate::exit::{EXIT_ERROR, print_error};

/// Run the parsed command line; returns the process exit code.
pub fn dispatch(cli: Cli) -> i32 {
    let r = match cli.command {
        Command::Run(args) => return run::cmd_run(args),
        Command::Resume(args) => return resume::cmd_resume(args),
        Command::Sim(args) => sim::cmd_sim(&args),
        Command::Solve(args) => solve::cmd_solve(&args),
        Command::Verify(args) => return verify::cmd_verify(&args),
        Command::Report(args) => report::cmd_report(&args.run_dir),
        Command::Init(args) => init::cmd_init(&args.path, args.force),
        Command::Export(args) => {
            export::cmd_export(args.format, &args.calibration, args.output.as_deref())
        }
        Command::Db(args) => db::cmd_db(args),
        Command::Plan(args) => match args.command {
            PlanCommand::Design(a) => plan::run_design(&a).map(|text| print!("{text}")),
        },
    };
    match r {
        Ok(()) => 0,
        Err(e) => {
            print_error(&e);
            EXIT_ERROR
        }
    }
}
