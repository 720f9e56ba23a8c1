//! `sfcomp experiment`: runs over seeds, curves, CSV and figures.

use super::{preset_stem, stop_flag, ProgressArg, Res};
use crate::cli::error::CliError;
use crate::config::{self, Agent};
use crate::running::progress::count;
use crate::running::train::{self, Progress};
use crate::slurm::{self, Batch};
use clap::Args;
use sfcomp_core::task::EnvId;
use std::path::{Path, PathBuf};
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
    /// Write Slurm batch scripts instead of training here: a job array with one
    /// task per run of the pool, and the aggregation job that runs after it
    /// (<out>/slurm/runs.sbatch, aggregate.sbatch, submit.sh).
    #[arg(long, conflicts_with_all = ["no_train", "only_run"])]
    pub slurm: bool,
    /// With --slurm: also submit both (the aggregation with --dependency=afterok).
    #[arg(long, requires = "slurm")]
    pub submit: bool,
    /// CPUs of each Slurm array task (1 to 1024).
    #[arg(long, default_value_t = 1, requires = "slurm", value_parser = clap::value_parser!(u16).range(1..=1024))]
    pub slurm_cpus: u16,
    /// Train only run N of the pool (1-based, the order of --slurm's array) and
    /// write no outputs: what each Slurm array task runs.
    #[arg(long, value_name = "N")]
    pub only_run: Option<usize>,
}

impl ExperimentArgs {
    /// The arguments that name the same experiment elsewhere (absolute paths),
    /// without the Slurm flags.
    fn replay(&self, out: &Path, runs: &Path) -> Vec<String> {
        let mut a = vec![self.name.name().to_string()];
        let list = |v: Vec<String>| v.join(",");
        if !self.env.is_empty() {
            a.extend([
                "--env".into(),
                list(self.env.iter().map(|e| e.name().to_string()).collect()),
            ]);
        }
        if !self.agents.is_empty() {
            a.extend([
                "--agents".into(),
                list(self.agents.iter().map(|x| x.name().to_string()).collect()),
            ]);
        }
        let preset = if crate::config::PRESETS
            .iter()
            .any(|(n, _)| *n == self.preset)
        {
            self.preset.clone()
        } else {
            slurm::absolute(Path::new(&self.preset))
                .display()
                .to_string()
        };
        a.extend([
            "--seeds".into(),
            self.seeds.to_string(),
            "--preset".into(),
            preset,
            "--out".into(),
            out.display().to_string(),
            "--runs".into(),
            runs.display().to_string(),
        ]);
        for s in &self.set {
            a.extend(["--set".into(), s.clone()]);
        }
        if let Some(f) = &self.from {
            a.extend(["--from".into(), slurm::absolute(f).display().to_string()]);
        }
        a
    }
}

/// `--slurm`: the array of the pool's runs and the aggregation after it.
fn write_slurm(args: &ExperimentArgs, plan: &crate::experiments::Plan) -> Res {
    let (_, runs) = crate::experiments::pool(plan)?;
    let out = slurm::absolute(&plan.out);
    let pool = slurm::absolute(&plan.runs);
    let exe = std::env::current_exe()?.display().to_string();
    let cwd = slurm::absolute(Path::new("."));
    let dir = out.join("slurm");
    let name = format!("sfcomp-{}", args.name.name());
    let mut train: Vec<String> = vec![exe.clone(), "experiment".into()];
    train.extend(args.replay(&out, &pool));
    train.extend([
        "--only-run".into(),
        "$SLURM_ARRAY_TASK_ID".into(),
        "--jobs".into(),
        "1".into(),
        "--progress".into(),
        "lines".into(),
    ]);
    let mut gather: Vec<String> = vec![exe, "experiment".into()];
    gather.extend(args.replay(&out, &pool));
    gather.extend(["--no-train".into(), "--progress".into(), "lines".into()]);
    let array = Batch {
        name: format!("{name}-runs"),
        array: Some(runs.len()),
        cpus: usize::from(args.slurm_cpus),
        log: dir.join("run-%a.log"),
        cwd: cwd.clone(),
        command: train,
    };
    let aggregate = Batch {
        name: format!("{name}-aggregate"),
        array: None,
        cpus: 1,
        log: dir.join("aggregate.log"),
        cwd,
        command: gather,
    };
    let (runs_path, agg_path) = (dir.join("runs.sbatch"), dir.join("aggregate.sbatch"));
    array.write(&runs_path)?;
    aggregate.write(&agg_path)?;
    let listing: String = runs
        .iter()
        .enumerate()
        .map(|(i, r)| format!("{}\t{}\n", i + 1, r.dir_name()))
        .collect();
    std::fs::write(dir.join("runs.txt"), listing)
        .map_err(|e| crate::slurm::SlurmError::Io(dir.join("runs.txt"), e))?;
    let submit = format!(
        "#!/bin/bash\n# Submits the runs' array, then the aggregation once every run succeeded.\nset -euo pipefail\njob=$(sbatch --parsable {})\njob=${{job%%;*}}\nsbatch --parsable --dependency=afterok:$job {}\n",
        slurm::quote(&runs_path.display().to_string()),
        slurm::quote(&agg_path.display().to_string())
    );
    let submit_path = dir.join("submit.sh");
    std::fs::write(&submit_path, submit)
        .map_err(|e| crate::slurm::SlurmError::Io(submit_path.clone(), e))?;
    crate::outln!(
        "wrote {}: an array of {} (one per run, listed in runs.txt) and the aggregation into {}",
        dir.display(),
        count(runs.len() as u64, "run", "runs"),
        out.display()
    );
    if args.submit {
        let job = slurm::submit(&runs_path, None)?;
        let after = slurm::submit(&agg_path, Some(&job))?;
        crate::outln!(
            "submitted: runs job {job}, aggregation job {after} (after every run succeeded)"
        );
    } else {
        // A command to paste: quoted as the shell reads it.
        crate::outln!(
            "submit both with: bash {}",
            slurm::quote(&submit_path.display().to_string())
        );
    }
    Ok(())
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
        only_run: args.only_run,
    };
    if args.slurm {
        return write_slurm(args, &plan);
    }
    let t = Instant::now();
    let reports = experiments::run(&plan);
    // Stopped by a signal: say how to go on, then exit with the signal's code.
    if let Err(e) = &reports {
        if crate::cli::signals::signalled() {
            crate::errln!("{e}");
        }
    }
    crate::cli::signals::exit_if_signalled();
    let reports = reports?;
    if let Some(i) = args.only_run {
        crate::outln!("run {i} of the pool trained (no outputs: `--no-train` writes them)");
        return Ok(());
    }
    if args.json {
        crate::outln!("{}", serde_json::to_string_pretty(&reports)?);
        return Ok(());
    }
    for r in &reports {
        crate::outln!("== {} -> {}", r.experiment.name(), r.out.display());
        if !r.finals.is_empty() {
            crate::outln!(
                "  final / best: each run's last / best eval return, mean +- 2 sd over seeds"
            );
        }
        for p in &r.scales {
            crate::outln!("  {}:\n    {}\n    {}", p.panel, p.over, p.scale);
        }
        for f in &r.finals {
            crate::outln!(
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
        let unfinished: Vec<String> = r
            .runs
            .iter()
            .filter(|x| !x.finished())
            .map(|x| format!("{} ({})", x.run, x.status))
            .collect();
        if !unfinished.is_empty() {
            crate::outln!(
                "  not finished, so not in final / best (their evaluations so far are in the curves): {}",
                unfinished.join(", ")
            );
        }
        for p in &r.probes {
            crate::outln!("  {p}");
        }
        // experiment.json is written next to them, after the report is made.
        let names: Vec<String> = r
            .files
            .iter()
            .map(|f| f.strip_prefix(&r.out).unwrap_or(f).display().to_string())
            .chain(std::iter::once("experiment.json".to_string()))
            .collect();
        crate::outln!("  files: {}", names.join(", "));
    }
    crate::outln!(
        "experiment took {:.1} min",
        t.elapsed().as_secs_f64() / 60.0
    );
    Ok(())
}
