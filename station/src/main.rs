//! The `station` binary: parses the command line and runs the command
//! ([`station::commands::dispatch`]); everything else is the library.

use clap::Parser;
use station::cli::Cli;

fn main() {
    let cli = Cli::parse();
    let code = station::commands::dispatch(cli);
    std::process::exit(code);
}
