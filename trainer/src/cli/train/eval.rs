//! `sfcomp eval`: a run's model (model.sfc, best.sfc or its checkpoint) on
//! freshly reset robots, beside random actions if asked.

use super::Res;
use crate::cli::error::CliError;
use crate::config::{self, TaskName};
use crate::running::progress;
use crate::running::rollout::Policy;
use crate::running::train;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `sfcomp eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Run folder (as written by `sfcomp train`).
    #[arg(long)]
    pub run: PathBuf,
    /// Evaluate the latest checkpoint instead of model.sfc.
    #[arg(long, conflicts_with = "best")]
    pub checkpoint: bool,
    /// Evaluate best.sfc (the networks of the run's best evaluation) instead of model.sfc.
    #[arg(long)]
    pub best: bool,
    /// Freshly reset robots [default: the run's eval_robots].
    #[arg(long)]
    pub robots: Option<usize>,
    /// Seed of the robots [default: the run's eval_seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Task [default: the run's eval_task].
    #[arg(long, value_enum)]
    pub task: Option<TaskName>,
    /// Also evaluate uniform random actions on the same robots (a baseline).
    #[arg(long)]
    pub random: bool,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `sfcomp eval`.
///
/// # Errors
/// An unreadable run folder or model.
pub fn run_eval(args: &EvalArgs) -> Res {
    train::prefer_sequential_matmul();
    let cfg = config::load(&args.run.join("config.toml"))?;
    // Before the command line's overrides, which may differ from the run's.
    train::check_run_config(&cfg, &args.run)?;
    let mut o = Vec::new();
    if let Some(r) = args.robots {
        o.push(("eval_robots".to_string(), r.to_string()));
    }
    if let Some(s) = args.seed {
        o.push(("eval_seed".to_string(), s.to_string()));
    }
    if let Some(t) = args.task {
        o.push(("eval_task".to_string(), format!("\"{}\"", t.name())));
    }
    // The checkpoint is checked against the run's own config; `--robots`,
    // `--seed` and `--task` shape this evaluation only.
    let (run_cfg, cfg) = (cfg.clone(), config::with_overrides(&cfg, &o)?);
    // Only the evaluation robots are made here (not the run's buffer).
    let need = train::memory_estimate(&cfg).eval_robots;
    if let Some(available) = train::mem_available().filter(|&a| need > a) {
        return Err(CliError::EvalMemory {
            robots: cfg.eval_robots,
            need,
            available,
        }
        .into());
    }
    let model = args.run.join("model.sfc");
    let (blob, source) = if args.best {
        // The same checks as `export --best`: this run's recorded best, no other file.
        (train::best_of_run(&cfg, &args.run)?, "best.sfc")
    } else if args.checkpoint
        || matches!(std::fs::symlink_metadata(&model), Err(e) if e.kind() == std::io::ErrorKind::NotFound)
    {
        (train::export_run(&run_cfg, &args.run)?, "checkpoint")
    } else {
        // An unfinished run has no model.sfc; one that is there but no blob
        // (a folder, a FIFO, a dangling link, a link to /dev/zero) is
        // refused naming it, not passed over for the checkpoint.
        (
            crate::input::regular_file(&model)
                .and_then(|()| crate::input::read_file(&model, crate::input::BLOB_BYTES))
                .map_err(|e| CliError::Read(model.clone(), e))?,
            "model.sfc",
        )
    };
    if source != "checkpoint" {
        // A damaged file is the loader's refusal (exit 3), not a failed evaluation.
        let path = args.run.join(source);
        let parsed = sfcomp_core::blob::Blob::parse(&blob)
            .map_err(|e| CliError::BadBlob(path.clone(), e))?;
        train::of_this_run(&cfg, &path, &parsed)?;
        if source == "model.sfc" {
            train::final_model_of_run(&run_cfg, &args.run, &path, &blob)?;
        }
    }
    let setup = train::eval_setup(&cfg)?;
    let res = train::evaluate_blob(&cfg, &setup, blob, train::actor_policy(cfg.agent))?;
    let random = if args.random {
        Some(train::evaluate_blob(
            &cfg,
            &setup,
            Vec::new(),
            Policy::Random,
        )?)
    } else {
        None
    };
    if args.json {
        let v = serde_json::json!({
            "run": args.run.display().to_string(),
            "source": source,
            "agent": cfg.agent.name(),
            "task": cfg.eval_task.name(),
            "robots": res.robots,
            "seed": cfg.eval_seed,
            "eval": res,
            "random": random,
        });
        crate::outln!("{v}");
    } else {
        crate::outln!(
            "{} ({source}): eval return {:.1} (std {:.1} over robots; {:.0}% of robots failed)",
            cfg.agent,
            res.mean_return,
            res.std_return,
            100.0 * res.failure_rate
        );
        if let Some(r) = random {
            crate::outln!(
                "uniform random actions, same robots: eval return {:.1} (std {:.1}; {:.0}% failed)",
                r.mean_return,
                r.std_return,
                100.0 * r.failure_rate
            );
        }
        crate::outln!("{}", progress::eval_notes(res.robots, &cfg));
    }
    Ok(())
}
