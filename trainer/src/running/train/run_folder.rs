//! The run folder: what may change on resume, the one-process lock, the
//! metrics file, and the learner, export and best.sfc of a run's checkpoint.

use super::{blob_meta, learner_config, model_kind, Metrics, TrainError};
use crate::config::Config;
use crate::input;
use crate::learning::learner::Learner;
use crate::model_io::export::export_blob;
use crate::running::checkpoint::{self, TrainState};
use std::io::Write;
use std::path::{Path, PathBuf};

pub(super) fn io(p: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::Io(p.to_path_buf(), e)
}

/// Config fields that may differ from the checkpoint's on `--resume` (set in
/// config.toml or on the command line): the run's length, how often it is
/// evaluated, what else is evaluated, threads, and whether the buffer is saved.
/// Every other field shapes the networks, the buffer or the learning and is fixed.
pub const CHANGEABLE_ON_RESUME: &[&str] = &[
    "episodes",
    "eval_every",
    "also_eval",
    "threads",
    "save_buffer",
];

/// The fields, other than [`CHANGEABLE_ON_RESUME`], in which `now` differs from
/// `ck` (the checkpoint's), as `field: now, ck`.
pub fn fixed_diff(ck: &Config, now: &Config) -> Vec<String> {
    let effective = |c: &Config| Config {
        target_action: Some(c.target_action()),
        ..c.clone()
    };
    let (Ok(a), Ok(b)) = (
        toml::Table::try_from(effective(ck)),
        toml::Table::try_from(effective(now)),
    ) else {
        return vec!["config".into()];
    };
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| !CHANGEABLE_ON_RESUME.contains(&k.as_str()) && a.get(*k) != b.get(*k))
        .map(|k| {
            let v = |t: &toml::Table| t.get(k).map_or("-".into(), ToString::to_string);
            format!("{k} = {} (checkpoint: {})", v(&b), v(&a))
        })
        .collect()
}

/// The lock file of a run folder (holds the pid of the process training there).
pub const LOCK_FILE: &str = ".sfcomp.lock";

/// An advisory lock on a run folder, held while a process trains there
/// (released by the OS when the process ends, however it ends).
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

impl RunLock {
    /// Takes the lock of `run` (creating the folder), or says who holds it.
    ///
    /// # Errors
    /// [`TrainError::Locked`] with the holder's pid, or [`TrainError::Io`].
    pub fn acquire(run: &Path) -> Result<Self, TrainError> {
        use std::io::{Read, Seek};
        std::fs::create_dir_all(run).map_err(|e| {
            // A dangling link (a link whose target has no metadata) fails
            // with a bare "File exists".
            let e = match (std::fs::read_link(run), std::fs::metadata(run)) {
                (Ok(to), Err(_)) => std::io::Error::new(
                    e.kind(),
                    format!("it is a link to {}, which does not exist", to.display()),
                ),
                _ => e,
            };
            TrainError::Io(run.to_path_buf(), e)
        })?;
        let path = run.join(LOCK_FILE);
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io(&path))?;
        match f.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut s = String::new();
                let _ = f.read_to_string(&mut s);
                return Err(TrainError::Locked {
                    dir: run.to_path_buf(),
                    pid: s.trim().parse().ok(),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io(&path)(e)),
        }
        f.set_len(0).map_err(io(&path))?;
        f.rewind().map_err(io(&path))?;
        writeln!(f, "{}", std::process::id()).map_err(io(&path))?;
        Ok(Self { _file: f })
    }
}

/// The first file of `run` other than the lock file, if any.
pub(super) fn some_file(run: &Path) -> Result<Option<PathBuf>, TrainError> {
    match std::fs::read_dir(run) {
        Ok(entries) => {
            for e in entries {
                let e = e.map_err(io(run))?;
                if e.file_name() != LOCK_FILE {
                    return Ok(Some(e.path()));
                }
            }
            Ok(None)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(io(run)(e)),
    }
}

/// Keeps the metrics lines up to `step` (a resumed run rewinds to its
/// checkpoint); returns how many it kept.
///
/// # Errors
/// [`TrainError::BadMetrics`] for a damaged line (nothing is rewritten then),
/// [`TrainError::Read`] for a file that cannot be read or is larger than
/// [`input::METRICS_BYTES`], [`TrainError::Io`] if it cannot be written.
pub(super) fn truncate_metrics(path: &Path, step: u64) -> Result<u64, TrainError> {
    let text = match input::read_text(path, input::METRICS_BYTES) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(TrainError::Read(path.to_path_buf(), e)),
    };
    let mut out = String::new();
    let mut kept = 0;
    for (line, m) in metrics_lines(path, &text)? {
        if m.step <= step {
            out.push_str(line);
            out.push('\n');
            kept += 1;
        }
    }
    checkpoint::write_atomic(path, out.as_bytes())?;
    Ok(kept)
}

/// The records of a `metrics.jsonl` text with their lines. Every line must be
/// a record, but for a last line without its newline that does not parse: the
/// write that a crash cut short (the evaluation after the last checkpoint).
fn metrics_lines<'a>(path: &Path, text: &'a str) -> Result<Vec<(&'a str, Metrics)>, TrainError> {
    let torn = !text.is_empty() && !text.ends_with('\n');
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::with_capacity(lines.len());
    for (i, l) in lines.iter().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<Metrics>(l) {
            Ok(m) => out.push((*l, m)),
            Err(_) if torn && i + 1 == lines.len() => {}
            Err(e) => {
                return Err(TrainError::BadMetrics {
                    path: path.to_path_buf(),
                    line: i + 1,
                    reason: e.to_string(),
                })
            }
        }
    }
    Ok(out)
}

/// Reads every line of a run's `metrics.jsonl`.
///
/// # Errors
/// [`TrainError::Read`] if the file cannot be read or is larger than
/// [`input::METRICS_BYTES`], [`TrainError::BadMetrics`] for a line that is
/// not a record.
pub fn read_metrics(run: &Path) -> Result<Vec<Metrics>, TrainError> {
    let path = run.join("metrics.jsonl");
    let text = input::read_text(&path, input::METRICS_BYTES)
        .map_err(|e| TrainError::Read(path.clone(), e))?;
    Ok(metrics_lines(&path, &text)?
        .into_iter()
        .map(|(_, m)| m)
        .collect())
}

/// `cfg` (the run's config.toml) agrees with the checkpoint's config `ck` in
/// every field that cannot change on resume.
pub(super) fn agrees(ck: &Config, cfg: &Config, run: &Path) -> Result<(), TrainError> {
    let d = fixed_diff(ck, cfg);
    if d.is_empty() {
        Ok(())
    } else {
        Err(TrainError::ConfigMismatch {
            what: run.join("config.toml").display().to_string(),
            fields: d,
        })
    }
}

/// Whether `cfg` (read from the run's config.toml) is the run's config, where
/// the run has a checkpoint to tell: a damaged or edited config.toml would
/// otherwise evaluate a model under other settings (robots, seed, task).
/// Reads the checkpoint's manifest only (no checksums of its files).
///
/// # Errors
/// [`TrainError::ConfigMismatch`], or an unreadable manifest.
pub fn check_run_config(cfg: &Config, run: &Path) -> Result<(), TrainError> {
    if !checkpoint::exists(run) {
        return Ok(());
    }
    let m = checkpoint::read_manifest(run)?;
    let ck = m.config(&checkpoint::dir(run).join(checkpoint::MANIFEST))?;
    agrees(&ck, cfg, run)
}

/// The learner of a run folder, restored from its checkpoint.
///
/// # Errors
/// [`TrainError`] if the folder has no usable checkpoint.
pub fn load_learner(cfg: &Config, run: &Path) -> Result<(Learner, TrainState), TrainError> {
    if !checkpoint::exists(run) {
        return Err(TrainError::NoCheckpoint(run.to_path_buf()));
    }
    let verified = checkpoint::verify(run)?;
    let ck = verified
        .manifest
        .config(&checkpoint::dir(run).join(checkpoint::MANIFEST))?;
    agrees(&ck, cfg, run)?;
    let mut learner = Learner::new(learner_config(cfg))?;
    let state = checkpoint::load(&verified, model_kind(cfg.agent), &mut learner, None)?;
    Ok((learner, state))
}

/// Whether a model of the run folder at `path` is of the run's kind, robot and
/// features (a file copied in from another run would be scored as this one's).
///
/// # Errors
/// [`TrainError::NotThisRunsModel`] naming what differs.
pub fn of_this_run(
    cfg: &Config,
    path: &Path,
    blob: &sfcomp_core::blob::Blob<'_>,
) -> Result<(), TrainError> {
    let not = |reason: String| TrainError::NotThisRunsModel {
        path: path.to_path_buf(),
        reason,
    };
    let h = blob.header();
    let want = model_kind(cfg.agent);
    if h.kind != want {
        return Err(not(format!(
            "a {} model, but the run's agent {} makes {} models",
            h.kind.name(),
            cfg.agent,
            want.name()
        )));
    }
    if (h.env, h.features) != (cfg.env, cfg.features) {
        return Err(not(format!(
            "a model of {}/{}, but the run is on {}/{}",
            h.env, h.features, cfg.env, cfg.features
        )));
    }
    Ok(())
}

/// The model the run finished with (the export of its checkpoint's networks)
/// when `model`, the bytes of its model.sfc, is not that model; `None` when it
/// is, or when the run has no checkpoint to compare with. The one comparison
/// behind both [`final_model_of_run`] (eval refuses another file) and the
/// repair of a finished run's model.sfc on `train --resume`.
///
/// # Errors
/// An unverifiable checkpoint.
pub fn final_model_if_other(
    cfg: &Config,
    run: &Path,
    model: &[u8],
) -> Result<Option<Vec<u8>>, TrainError> {
    if !checkpoint::exists(run) {
        return Ok(None);
    }
    let fin = export_run(cfg, run)?;
    Ok((fin != model).then_some(fin))
}

/// Whether `blob`, read from the run's model.sfc at `path`, is the model the
/// run finished with: the export of its checkpoint's networks, byte for byte
/// (a finished run's last checkpoint holds the networks model.sfc was exported
/// from). Another run's model of the same kind, or this run's best.sfc copied
/// over it, would otherwise be scored as this run's. Without a checkpoint
/// (model.sfc and config.toml copied elsewhere) there is nothing to compare
/// with, and the kind check of [`of_this_run`] is all there is.
///
/// # Errors
/// [`TrainError::NotThisRunsModel`], or an unverifiable checkpoint.
pub fn final_model_of_run(
    cfg: &Config,
    run: &Path,
    path: &Path,
    blob: &[u8],
) -> Result<(), TrainError> {
    if final_model_if_other(cfg, run, blob)?.is_none() {
        return Ok(());
    }
    let step = checkpoint::read_manifest(run)?.step;
    let reason = if step < cfg.total_steps() {
        // An extension (`--resume --episodes N`) stopped before its end: the
        // file is the model of the run's earlier end.
        format!(
            "the model of an earlier end of the run, which has been extended and is at \
             step {step} of {}; `sfcomp train --resume --out {}` finishes it, \
             `sfcomp eval --checkpoint` scores the checkpoint",
            cfg.total_steps(),
            run.display()
        )
    } else {
        format!(
            "not the model this run finished with (its checkpoint's networks export to \
             other bytes); `sfcomp train --resume --out {}` writes it again from the \
             checkpoint, `sfcomp eval --checkpoint` scores the checkpoint",
            run.display()
        )
    };
    Err(TrainError::NotThisRunsModel {
        path: path.to_path_buf(),
        reason,
    })
}

/// The run's best.sfc, checked to be the best model its checkpoint recorded
/// (same bytes as the checkpoint's copy, same agent and blob kind).
///
/// # Errors
/// [`TrainError::NotThisRunsModel`], [`TrainError::BestRefused`] for a file the
/// loader refuses, or an unverifiable checkpoint.
pub fn best_of_run(cfg: &Config, run: &Path) -> Result<Vec<u8>, TrainError> {
    let path = run.join("best.sfc");
    // At most a blob's limit: a link to /dev/zero is refused, not read.
    let b = crate::input::read_file(&path, crate::input::BLOB_BYTES)
        .map_err(|e| TrainError::Read(path.clone(), e))?;
    let not = |reason: String| TrainError::NotThisRunsModel {
        path: path.clone(),
        reason,
    };
    let blob =
        sfcomp_core::blob::Blob::parse(&b).map_err(|e| TrainError::BestRefused(path.clone(), e))?;
    of_this_run(cfg, &path, &blob)?;
    let m = checkpoint::read_manifest(run)?;
    if m.agent != cfg.agent.name() {
        return Err(not(format!(
            "the checkpoint is of agent {}, config.toml says {}",
            m.agent, cfg.agent
        )));
    }
    match m.file("best.sfc") {
        Some(f) if f.crc64 == checkpoint::crc64(&b) && f.bytes == b.len() as u64 => Ok(b),
        Some(_) => Err(not(format!(
            "not the best model this run's checkpoint recorded (agent {}, best eval {})",
            m.agent,
            m.state.best_eval.map_or("-".into(), |e| format!("{e:.1}"))
        ))),
        None => Err(not("the run's checkpoint records no best model".into())),
    }
}

/// The blob of a run: its checkpoint's networks, exported.
///
/// # Errors
/// [`TrainError`] if the folder has no usable checkpoint.
pub fn export_run(cfg: &Config, run: &Path) -> Result<Vec<u8>, TrainError> {
    let (learner, _) = load_learner(cfg, run)?;
    Ok(export_blob(&blob_meta(cfg)?, &learner.policy, &learner.sf)?)
}
