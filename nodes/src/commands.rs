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

/// Simulated demonstrations with their ground truth, written as a dataset.
#[derive(Debug, Args)]
struct SimulateArgs {
    /// The task: peg_in_hole, bottle_lid or bimanual_bottle.
    task: String,
    /// How many trials.
    #[arg(long, default_value_t = 20)]
    trials: u64,
    /// Seed of the randomness: the same seed gives the same dataset.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The dataset folder to write (trial01, trial02, …).
    #[arg(long)]
    out: PathBuf,
    /// The demonstrator: a preset (A, B, C) whose speed, force and consistency differ.
    #[arg(long, default_value = "A")]
    demonstrator: String,
    /// Replace trials already in the folder.
    #[arg(long)]
    overwrite: bool,
}

/// `segflow simulate TASK --trials N --seed S --out DIR`: a labelled dataset from the
/// simulator, for demos, tests and the evaluation.
pub fn simulate() -> Tool {
    let command = SimulateArgs::augment_args(clap::Command::new("simulate"));
    Tool {
        command,
        run: run_simulate,
    }
}

fn run_simulate(matches: &clap::ArgMatches) -> Result<(), CliError> {
    use crate::maths::simulate::{self, Demonstrator, TASKS};
    let args =
        SimulateArgs::from_arg_matches(matches).map_err(|e| CliError::Usage(e.to_string()))?;
    if !TASKS.contains(&args.task.as_str()) {
        return Err(CliError::Usage(format!(
            "unknown task `{}`; choose one of {}",
            args.task,
            TASKS.join(", ")
        )));
    }
    let who = Demonstrator::preset(&args.demonstrator).ok_or_else(|| {
        CliError::Usage(format!(
            "unknown demonstrator `{}`; the presets are A, B and C",
            args.demonstrator
        ))
    })?;
    if args.trials == 0 || args.trials > 999 {
        return Err(CliError::Usage(format!(
            "--trials must be 1 to 999, found {}",
            args.trials
        )));
    }
    std::fs::create_dir_all(&args.out)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", args.out.display()))?;
    for trial in 0..args.trials {
        let dir = args.out.join(format!("trial{:02}", trial + 1));
        if dir.exists() && !args.overwrite {
            return Err(anyhow::anyhow!(
                "{} exists; pass --overwrite to replace it, or choose another --out",
                dir.display()
            )
            .into());
        }
        eprint!("\r{} trial {}/{}", args.task, trial + 1, args.trials);
        let sim = simulate::simulate(&args.task, &who, args.seed, trial)?;
        // Written beside, then moved in place: Ctrl-C never leaves half a trial.
        let partial = args.out.join(format!(".trial{:02}.partial", trial + 1));
        let _ = std::fs::remove_dir_all(&partial);
        sim.write(&partial)?;
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::rename(&partial, &dir)
            .map_err(|e| anyhow::anyhow!("cannot move {} into place: {e}", dir.display()))?;
    }
    eprintln!();
    println!(
        "wrote {} {} trial(s) (demonstrator {}, seed {}) to {}",
        args.trials,
        args.task,
        who.name,
        args.seed,
        args.out.display()
    );
    Ok(())
}

/// Scores a segmentation graph on a labelled dataset.
#[derive(Debug, Args)]
struct EvalArgs {
    /// The graph: node `source` reads a trial folder (`path`), node `sink` writes change
    /// points (`path`, a CSV `t,index`).
    graph: PathBuf,
    /// The dataset: a folder of labelled trials (or one trial).
    #[arg(long)]
    dataset: PathBuf,
    /// NODE.PARAM=VALUE for every run, e.g. `--set normalize.stats=DATASET/stats.toml`.
    #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
    sets: Vec<String>,
    /// Trials run at once; default the number of cores.
    #[arg(long)]
    jobs: Option<usize>,
    /// One JSON object instead of the tables.
    #[arg(long)]
    json: bool,
}

/// `segflow eval GRAPH --dataset DIR`: detection rates, false positives, precision, recall and
/// F-score (paper 000's labelled points), or timing errors, borders and undetected cues
/// (paper 001's cues), per trial and over the dataset.
pub fn eval() -> Tool {
    let command = EvalArgs::augment_args(clap::Command::new("eval"));
    Tool {
        command,
        run: run_eval,
    }
}

fn run_eval(matches: &clap::ArgMatches) -> Result<(), CliError> {
    let args = EvalArgs::from_arg_matches(matches).map_err(|e| CliError::Usage(e.to_string()))?;
    if let Some(bad) = args.sets.iter().find(|s| !s.contains('=')) {
        return Err(CliError::Usage(format!(
            "--set {bad}: expected NODE.PARAM=VALUE"
        )));
    }
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if jobs == 0 {
        return Err(CliError::Usage("--jobs must be at least 1".into()));
    }
    let report = crate::eval::evaluate(&crate::eval::Options {
        graph: args.graph,
        dataset: args.dataset,
        sets: args.sets,
        jobs,
    })?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).map_err(anyhow::Error::from)?
        );
    } else {
        print!("{}", crate::eval::table(&report));
    }
    Ok(())
}
