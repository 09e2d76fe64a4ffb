//! `lumel`: parse the command line and hand it to [`lumel::cli`].
use clap::Parser;

fn main() {
    let cli = lumel::cli::Cli::parse();
    std::process::exit(lumel::cli::run(cli));
}
