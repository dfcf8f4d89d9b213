//! Commands the `segflow` binary adds to the framework's.

use std::path::{Path, PathBuf};

use clap::{Args, FromArgMatches};
use segflow::Registry;
use segflow::graph::Includes;
use segflow_runtime::cli::{CliError, Tool};

use segflow_nodes::dataset::DatasetStats;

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

fn run_stats(matches: &clap::ArgMatches, _: &Registry) -> Result<(), CliError> {
    let args = StatsArgs::from_arg_matches(matches).map_err(|e| CliError::Usage(e.to_string()))?;
    let output = args
        .output
        .unwrap_or_else(|| args.dataset.join("stats.toml"));
    println!("{}", write_stats(&args.dataset, &args.streams, &output)?);
    Ok(())
}

/// Computes and writes a dataset's statistics file; says what it wrote.
fn write_stats(dataset: &Path, streams: &[String], output: &Path) -> anyhow::Result<String> {
    let bar = crate::progress::bar(0, "trials");
    let stats = DatasetStats::compute(dataset, streams, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    let text = format!(
        "# Per-channel statistics written by `segflow stats`; signal.normalize reads them.\n{}",
        toml::to_string(&stats)?
    );
    // Written whole or not at all: a stopped run leaves no half file.
    let partial = output.with_extension("toml.partial");
    std::fs::write(&partial, text)
        .and_then(|()| std::fs::rename(&partial, output))
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", output.display()))?;
    let channels: Vec<String> = stats
        .streams
        .iter()
        .map(|(s, c)| format!("{s} ({} channels)", c.len()))
        .collect();
    Ok(format!(
        "wrote {}: {} trials, {}",
        output.display(),
        stats.trials.len(),
        channels.join(", ")
    ))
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

fn run_simulate(matches: &clap::ArgMatches, _: &Registry) -> Result<(), CliError> {
    use segflow_nodes::maths::simulate::{self, Demonstrator, TASKS};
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
    let bar = crate::progress::bar(args.trials, &format!("{} trials", args.task));
    for trial in 0..args.trials {
        bar.set_position(trial);
        let dir = args.out.join(format!("trial{:02}", trial + 1));
        if dir.exists() && !args.overwrite {
            return Err(anyhow::anyhow!(
                "{} exists; pass --overwrite to replace it, or choose another --out",
                dir.display()
            )
            .into());
        }
        let sim = simulate::simulate(&args.task, &who, args.seed, trial)?;
        // Written beside, then moved in place: Ctrl-C never leaves half a trial.
        let partial = args.out.join(format!(".trial{:02}.partial", trial + 1));
        let _ = std::fs::remove_dir_all(&partial);
        sim.write(&partial)?;
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::rename(&partial, &dir)
            .map_err(|e| anyhow::anyhow!("cannot move {} into place: {e}", dir.display()))?;
    }
    bar.finish_and_clear();
    println!(
        "wrote {} {} trial(s) (demonstrator {}, seed {}) to {}",
        args.trials,
        args.task,
        who.name,
        args.seed,
        args.out.display()
    );
    // The deviations over all trials that paper 000's graphs normalise by.
    let first = segflow_nodes::dataset::Trial::load(&args.out.join("trial01"))?;
    println!(
        "{}",
        write_stats(&args.out, &first.csv_streams, &args.out.join("stats.toml"))?
    );
    Ok(())
}

/// Options shared by `eval` and `tune`.
#[derive(Debug, Args)]
struct DatasetArgs {
    /// The dataset: a folder of labelled trials (or one trial).
    #[arg(long)]
    dataset: PathBuf,
    /// NODE.PARAM=VALUE for every run, e.g. `--set detector.segment_s=3`. Repeatable.
    #[arg(long = "set", value_name = "NODE.PARAM=VALUE")]
    sets: Vec<String>,
    /// NODE.PARAM removed from the graph for every run (after the settings files, before the
    /// `--set`s), e.g. after `--set NODE.kind=KIND`. Repeatable.
    #[arg(long = "unset", value_name = "NODE.PARAM")]
    unsets: Vec<String>,
    /// A settings file for every run (`[NODE]` tables, as `segflow tune` writes). Repeatable.
    #[arg(long = "set-file", value_name = "FILE")]
    set_files: Vec<PathBuf>,
    /// Runs at once; default the number of cores.
    #[arg(long)]
    jobs: Option<usize>,
    /// Also write the results as one self-contained HTML page (signals, change points,
    /// labels, tables and charts).
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
    /// Let the graphs include files outside their own folder (by default an include must be
    /// in the graph file's folder or below it).
    #[arg(long)]
    allow_outside_includes: bool,
}

impl DatasetArgs {
    fn setup(&self, registry: &Registry) -> Result<crate::eval::Setup, CliError> {
        if let Some(bad) = self.sets.iter().find(|s| !s.contains('=')) {
            return Err(CliError::Usage(format!(
                "--set {bad}: expected NODE.PARAM=VALUE"
            )));
        }
        for unset in &self.unsets {
            segflow::graph::Override::unset(unset).map_err(CliError::Usage)?;
        }
        let jobs = self
            .jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        if jobs == 0 {
            return Err(CliError::Usage("--jobs must be at least 1".into()));
        }
        Ok(crate::eval::Setup {
            sets: self.sets.clone(),
            unsets: self.unsets.clone(),
            set_files: self.set_files.clone(),
            jobs,
            tuned: None,
            includes: match self.allow_outside_includes {
                true => Includes::Anywhere,
                false => Includes::WithinFolder,
            },
            registry: registry.clone(),
        })
    }
}

/// Scores segmentation graphs on a labelled dataset.
#[derive(Debug, Args)]
struct EvalArgs {
    /// The graphs, one per method: node `source` reads a trial folder (`path`), node `sink`
    /// writes change points (`path`, a CSV `t,index`). Or dataset graphs: `source` is a
    /// replay.dataset, `sink` writes cluster labels and `trials` the trials' spans; the
    /// classes are scored against the labelled phases.
    #[arg(required = true, num_args = 1..)]
    graphs: Vec<PathBuf>,
    #[command(flatten)]
    dataset: DatasetArgs,
    /// A folder of per-graph settings files, as `segflow tune --out DIR/GRAPH_FILE` writes
    /// them: each graph runs with DIR/<its file name> when there is one.
    #[arg(long, value_name = "DIR")]
    tuned: Option<PathBuf>,
    /// One JSON object instead of the tables.
    #[arg(long)]
    json: bool,
}

/// `segflow eval GRAPH… --dataset DIR`: detection rates, false positives, precision, recall
/// and F-score (paper 000's labelled points), or timing errors, borders and undetected cues
/// (paper 001's cues), per trial and over the dataset, for each graph and side by side.
pub fn eval() -> Tool {
    let command = EvalArgs::augment_args(clap::Command::new("eval"));
    Tool {
        command,
        run: run_eval,
    }
}

fn run_eval(matches: &clap::ArgMatches, registry: &Registry) -> Result<(), CliError> {
    let args = EvalArgs::from_arg_matches(matches).map_err(|e| CliError::Usage(e.to_string()))?;
    let mut setup = args.dataset.setup(registry)?;
    if let Some(dir) = &args.tuned {
        if !dir.is_dir() {
            return Err(CliError::Usage(format!(
                "--tuned {}: not a folder of settings files",
                dir.display()
            )));
        }
        setup.tuned = Some(dir.clone());
    }
    let dataset = &args.dataset.dataset;
    let dataset_graphs = args
        .graphs
        .iter()
        .filter(|g| crate::eval::dataset::is_dataset_graph(g, setup.includes))
        .count();
    if dataset_graphs > 0 {
        if dataset_graphs < args.graphs.len() {
            return Err(CliError::Usage(
                "give either trial graphs (node `source` a replay.trial) or dataset graphs \
                 (node `source` a replay.dataset), not both in one evaluation"
                    .into(),
            ));
        }
        return eval_datasets(&args, &setup);
    }
    let reports = crate::eval::evaluate(&args.graphs, dataset, &setup)?;
    if args.json {
        print_json(&reports)?;
    } else {
        for r in &reports {
            println!("{}", crate::eval::table(r));
        }
        if reports.len() > 1 {
            print!("{}", crate::eval::comparison(&reports));
        }
    }
    if let Some(path) = &args.dataset.report {
        crate::report::write(path, &crate::report::Page::evaluation(&reports))?;
        eprintln!("wrote the report to {}", path.display());
    }
    Ok(())
}

/// One report as a JSON object, several as `{"methods": [...]}`.
fn print_json<R: serde::Serialize>(reports: &[R]) -> Result<(), CliError> {
    let json = match reports {
        [one] => serde_json::to_value(one),
        all => serde_json::to_value(serde_json::json!({ "methods": all })),
    }
    .map_err(anyhow::Error::from)?;
    println!(
        "{}",
        serde_json::to_string_pretty(&json).map_err(anyhow::Error::from)?
    );
    Ok(())
}

/// `eval` of dataset graphs: one run over the whole dataset each, classes scored.
fn eval_datasets(args: &EvalArgs, setup: &crate::eval::Setup) -> Result<(), CliError> {
    use crate::eval::dataset;
    let reports = dataset::evaluate(&args.graphs, &args.dataset.dataset, setup)?;
    if args.json {
        print_json(&reports)?;
    } else {
        for r in &reports {
            println!("{}", dataset::table(r));
        }
    }
    if let Some(path) = &args.dataset.report {
        crate::report::write(path, &crate::report::Page::dataset_evaluation(&reports)?)?;
        eprintln!("wrote the report to {}", path.display());
    }
    Ok(())
}

/// Grid search over a segmentation graph's parameters on a labelled dataset.
#[derive(Debug, Args)]
struct TuneArgs {
    /// The graph (node `source` reads a trial, node `sink` writes change points).
    graph: PathBuf,
    #[command(flatten)]
    dataset: DatasetArgs,
    /// The grid: `[NODE]` tables of `PARAM = [candidate, …]`.
    #[arg(long)]
    grid: PathBuf,
    /// What to maximise (f_score, precision, recall) or minimise (the others); default
    /// f_score for labelled points, timing_error for cues.
    #[arg(long, value_enum)]
    metric: Option<crate::eval::Metric>,
    /// Test the best setting on this separate dataset.
    #[arg(long, value_name = "DIR", conflicts_with = "holdout")]
    test_dataset: Option<PathBuf>,
    /// Or hold out this fraction of the dataset's trials (spread evenly) for testing.
    #[arg(long, value_name = "FRACTION")]
    holdout: Option<f64>,
    /// Where to write the best setting; default out/tune/GRAPH_NAME.toml.
    #[arg(long, short)]
    out: Option<PathBuf>,
    /// Settings shown in the ranking.
    #[arg(long, default_value_t = 10)]
    top: usize,
    /// One JSON object instead of the tables.
    #[arg(long)]
    json: bool,
}

/// `segflow tune GRAPH --dataset DIR --grid GRID.toml`: ranks every combination of the grid,
/// writes the best as a settings file for `--set-file`, scores it on held-out trials.
pub fn tune() -> Tool {
    let command = TuneArgs::augment_args(clap::Command::new("tune"));
    Tool {
        command,
        run: run_tune,
    }
}

fn run_tune(matches: &clap::ArgMatches, registry: &Registry) -> Result<(), CliError> {
    use crate::tune::{self, Options};
    let args = TuneArgs::from_arg_matches(matches).map_err(|e| CliError::Usage(e.to_string()))?;
    let setup = args.dataset.setup(registry)?;
    if crate::eval::dataset::is_dataset_graph(&args.graph, setup.includes) {
        return Err(CliError::Usage(format!(
            "{}: `tune` searches the settings of trial graphs (node `source` a replay.trial); \
             a dataset graph is scored by `segflow eval` with --set or --set-file",
            args.graph.display()
        )));
    }
    let tuning = tune::tune(
        &Options {
            graph: args.graph.clone(),
            dataset: args.dataset.dataset.clone(),
            grid: args.grid.clone(),
            metric: args.metric,
            test_dataset: args.test_dataset.clone(),
            holdout: args.holdout,
        },
        &setup,
    )?;
    let command: Vec<String> = std::env::args().collect();
    let best = tune::best_file(&tuning, &command.join(" "))?;
    let out = args.out.clone().unwrap_or_else(|| {
        let name = tuning.ranking[0].report.method.clone();
        PathBuf::from("out/tune").join(format!("{name}.toml"))
    });
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", dir.display()))?;
    }
    std::fs::write(&out, &best)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", out.display()))?;
    if args.json {
        let mut json = serde_json::to_value(&tuning).map_err(anyhow::Error::from)?;
        json["best_file"] = out.display().to_string().into();
        println!(
            "{}",
            serde_json::to_string_pretty(&json).map_err(anyhow::Error::from)?
        );
    } else {
        println!(
            "{} settings of {} on {} training trials, by {}:\n",
            tuning.ranking.len(),
            tuning.parameters.join(", "),
            tuning.train.len(),
            tuning.metric.name()
        );
        print!(
            "{}",
            tune::text_table(&tune::ranking_rows(&tuning, args.top))
        );
        if let Some(test) = &tuning.test_report {
            println!("\nthe best setting on {} test trials:\n", tuning.test.len());
            print!("{}", crate::eval::table(test));
        }
    }
    eprintln!("wrote the best setting to {}", out.display());
    if let Some(path) = &args.dataset.report {
        crate::report::write(path, &tune::page(&tuning))?;
        eprintln!("wrote the report to {}", path.display());
    }
    Ok(())
}
