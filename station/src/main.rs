use clap::Parser;
use station::cli::Cli;

fn main() {
    let cli = Cli::parse();
    let code = station::app::main(cli);
    std::process::exit(code);
}
