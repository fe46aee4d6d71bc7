//! The command line: `tactician reproduce`, and the service commands.

use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use crate::learn::trainer::Hyperparams;
use crate::sim::reproduce::{Experiment, render_table, run};

/// Tactician: personalised lane-change initiation, learned from each user's yes/no feedback.
#[derive(Debug, Parser)]
#[command(name = "tactician", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Replay the paper's experiment on simulated subjects and print TABLE III.
    Reproduce(ReproduceArgs),
}

/// Output format of `reproduce`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// A plain-text table beside the paper's figures.
    Table,
    /// JSON in the shape of SPEC §6.
    Json,
}

/// Settings of `reproduce`.
#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// Number of seeds to average over.
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub seed_base: u64,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

/// Runs `reproduce`, printing the report to stdout and a progress bar to stderr.
pub fn reproduce(args: &ReproduceArgs) -> Result<(), Box<dyn std::error::Error>> {
    let hyperparams = Hyperparams::default().validate()?;
    let experiment = Experiment::paper(args.seeds, args.seed_base, hyperparams);
    let total = args.seeds * experiment.subjects.len() as u64;
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} subject runs")?
            .progress_chars("=> "),
    );
    bar.set_message("reproducing");
    let report = run(&experiment, &|| bar.inc(1));
    bar.finish_and_clear();
    match args.format {
        Format::Table => print!("{}", render_table(&report)),
        Format::Json => println!("{}", serde_json::to_string_pretty(&report)?),
    }
    Ok(())
}
