//! `sfcomp export`: a run's checkpoint (or its best.sfc) as the core's blob.

use super::Res;
use crate::cli::error::CliError;
use crate::config;
use crate::running::checkpoint;
use crate::running::train;
use clap::Args;
use std::path::{Path, PathBuf};

/// Arguments of `sfcomp export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Run folder (as written by `sfcomp train`).
    #[arg(long)]
    pub run: PathBuf,
    /// Blob to write.
    #[arg(short, long, default_value = "model.sfc")]
    pub output: PathBuf,
    /// Write the networks of the run's best evaluation (its best.sfc) instead of the latest checkpoint.
    #[arg(long)]
    pub best: bool,
}

/// `sfcomp export`: the latest checkpoint's networks as the core's blob.
///
/// # Errors
/// An unreadable run folder or an unwritable output.
pub fn run_export(args: &ExportArgs) -> Res {
    // No command writes to a path it also reads.
    let canon = |p: &Path| {
        p.canonicalize().ok().or_else(|| {
            let dir = match p.parent() {
                Some(d) if !d.as_os_str().is_empty() => d.canonicalize().ok()?,
                _ => std::env::current_dir().ok()?,
            };
            Some(dir.join(p.file_name()?))
        })
    };
    if let Some(o) = canon(&args.output) {
        let inputs = [
            (args.run.join("config.toml"), "the run's config.toml"),
            (args.run.join("best.sfc"), "the run's best.sfc"),
        ];
        for (p, what) in inputs {
            if canon(&p).as_ref() == Some(&o) {
                return Err(CliError::OutputIsInput(args.output.clone(), what).into());
            }
        }
        if canon(&checkpoint::dir(&args.run)).is_some_and(|c| o.starts_with(c)) {
            return Err(
                CliError::OutputIsInput(args.output.clone(), "the run's checkpoint").into(),
            );
        }
    }
    let cfg = config::load(&args.run.join("config.toml"))?;
    let blob = if args.best {
        // Refuse a damaged or foreign file here rather than on the robot.
        train::best_of_run(&cfg, &args.run)?
    } else {
        train::export_run(&cfg, &args.run)?
    };
    checkpoint::write_atomic(&args.output, &blob)?;
    println!(
        "wrote {} ({} bytes, {} {} on {}/{})",
        args.output.display(),
        blob.len(),
        train::model_kind(cfg.agent).name(),
        cfg.agent,
        cfg.env,
        cfg.features
    );
    Ok(())
}
