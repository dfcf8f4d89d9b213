//! Commands the `segflow` binary adds to the framework's.

use std::path::PathBuf;

use clap::{Args, FromArgMatches};
use segflow::cli::{CliError, Tool};

use crate::dataset::DatasetStats;

/// Per-channel mean and standard deviation of streams over a dataset, for signal.normalize.
#[derive(Debug, Args)]
struct StatsArgs {
    /// The dataset: a folder of trial folders (or one trial folder).
    dataset: PathBuf,
    /// The streams (CSV file names without `.csv`), comma-separated: `--streams ft,pose`.
    #[arg(long, value_delimiter = ',', required = true)]
    streams: Vec<String>,
    /// Where to write the statistics; default DATASET/stats.toml.
    #[arg(long, short)]
    output: Option<PathBuf>,
}

/// `segflow stats DATASET --streams ft,pose`: per-channel mean and standard deviation over
/// every trial, the file `signal.normalize` reads with `stats = "FILE"`.
pub fn stats() -> Tool {
    let command = StatsArgs::augment_args(clap::Command::new("stats"));
    Tool {
        command,
        run: run_stats,
    }
}

fn run_stats(matches: &clap::ArgMatches) -> Result<(), CliError> {
    let args = StatsArgs::from_arg_matches(matches).map_err(|e| CliError::Usage(e.to_string()))?;
    let stats = DatasetStats::compute(&args.dataset, &args.streams, |done, total| {
        eprint!("\rtrial {done}/{total}");
        if done == total {
            eprintln!();
        }
    })?;
    let output = args
        .output
        .unwrap_or_else(|| args.dataset.join("stats.toml"));
    let text = format!(
        "# Per-channel statistics written by `segflow stats`; signal.normalize reads them.\n{}",
        toml::to_string(&stats).map_err(anyhow::Error::from)?
    );
    // Written whole or not at all: a stopped run leaves no half file.
    let partial = output.with_extension("toml.partial");
    std::fs::write(&partial, text)
        .and_then(|()| std::fs::rename(&partial, &output))
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", output.display()))?;
    let channels: Vec<String> = stats
        .streams
        .iter()
        .map(|(s, c)| format!("{s} ({} channels)", c.len()))
        .collect();
    println!(
        "wrote {}: {} trials, {}",
        output.display(),
        stats.trials.len(),
        channels.join(", ")
    );
    Ok(())
}
