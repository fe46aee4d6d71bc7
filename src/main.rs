//! The `tactician` binary: parses the command line and dispatches.

use clap::Parser;
use tactician::cli::{Cli, Command, reproduce};

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Reproduce(args) => reproduce(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tactician: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
