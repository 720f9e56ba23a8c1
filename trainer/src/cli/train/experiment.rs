//! `sfcomp experiment`: runs over seeds, curves, CSV and figures.

use super::{preset_stem, stop_flag, ProgressArg, Res};
use crate::cli::error::CliError;
use crate::config::{self, Agent};
use crate::running::progress::count;
use crate::running::train::{self, Progress};
use clap::Args;
use sfcomp_core::task::EnvId;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `sfcomp experiment`.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Which experiment: transfer, features, single, primitives, kappa, or suite (all five).
    #[arg(value_enum)]
    pub name: crate::experiments::Name,
    /// Robots (comma-separated) [default: the experiment's, e.g. pointmass2d,pointer2d].
    #[arg(long, value_delimiter = ',')]
    pub env: Vec<EnvId>,
    /// Agents (comma-separated) [default: the experiment's, e.g. sfgpi,msf,dac,dacgpi,sac].
    #[arg(long, value_delimiter = ',')]
    pub agents: Vec<Agent>,
    /// Seeds per curve (seeds 1..=N).
    #[arg(long, default_value_t = 5)]
    pub seeds: usize,
    /// Preset of every run: quick, paper, tiny, or a TOML file.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Output folder [default: results/<name>-<preset>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run pool shared by experiments [default: <out>/runs].
    #[arg(long)]
    pub runs: Option<PathBuf>,
    /// Runs trained at the same time (0: one per core, as `--threads 0`) [default: 0].
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Override a config field of every run, e.g. `--set episodes=4` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Train nothing: aggregate and draw from the runs that exist.
    #[arg(long)]
    pub no_train: bool,
    /// primitives / kappa: probe this run folder instead of the experiment's own run.
    #[arg(long)]
    pub from: Option<PathBuf>,
    /// Progress display.
    #[arg(long, value_enum, default_value = "auto")]
    pub progress: ProgressArg,
    /// Print the reports as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `sfcomp experiment`.
///
/// # Errors
/// A bad plan, a failed or stopped run, an unwritable output.
pub fn run_experiment(args: &ExperimentArgs) -> Res {
    use crate::experiments::{self, Plan};
    train::prefer_sequential_matmul();
    let stem = preset_stem(&args.preset);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("results/{}-{stem}", args.name.name())));
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let jobs = args.jobs.filter(|&j| j > 0).unwrap_or(cores);
    if jobs == 0 || jobs > 256 {
        return Err(CliError::Jobs(jobs).into());
    }
    let sets = args
        .set
        .iter()
        .map(|s| config::parse_override(s))
        .collect::<Result<Vec<_>, _>>()?;
    let plan = Plan {
        name: args.name,
        envs: (!args.env.is_empty()).then(|| args.env.clone()),
        agents: (!args.agents.is_empty()).then(|| args.agents.clone()),
        seeds: args.seeds,
        preset: args.preset.clone(),
        sets,
        runs: args.runs.clone().unwrap_or_else(|| out.join("runs")),
        out,
        jobs,
        no_train: args.no_train,
        from: args.from.clone(),
        progress: match args.progress {
            ProgressArg::Auto => Progress::Auto,
            ProgressArg::Lines => Progress::Lines,
            ProgressArg::Quiet => Progress::Quiet,
        },
        stop: stop_flag(),
    };
    let t = Instant::now();
    let reports = experiments::run(&plan);
    crate::cli::signals::exit_if_signalled();
    let reports = reports?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
        return Ok(());
    }
    for r in &reports {
        println!("== {} -> {}", r.experiment.name(), r.out.display());
        if !r.finals.is_empty() {
            println!("  final / best: each run's last / best eval return, mean +- 2 sd over seeds");
        }
        for p in &r.scales {
            println!("  {}:\n    {}\n    {}", p.panel, p.over, p.scale);
        }
        for f in &r.finals {
            println!(
                "  {:<24} {:<8} final {:>8.1} +- {:<7.1} best {:>8.1} +- {:<7.1} ({}, {:.0} s/run)",
                f.panel,
                f.curve,
                f.final_mean,
                f.final_two_sd,
                f.best_mean,
                f.best_two_sd,
                count(f.seeds as u64, "seed", "seeds"),
                f.wall_s
            );
        }
        for p in &r.probes {
            println!("  {p}");
        }
        // experiment.json is written next to them, after the report is made.
        let names: Vec<String> = r
            .files
            .iter()
            .map(|f| f.strip_prefix(&r.out).unwrap_or(f).display().to_string())
            .chain(std::iter::once("experiment.json".to_string()))
            .collect();
        println!("  files: {}", names.join(", "));
    }
    println!(
        "experiment took {:.1} min",
        t.elapsed().as_secs_f64() / 60.0
    );
    Ok(())
}
