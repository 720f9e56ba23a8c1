//! The training loop (`sfcomp train`), readable top to bottom as the algorithm:
//!
//! ```text
//! for every vector step:
//!     act     uniform actions during warm-up, else the composite (explore) of the current
//!             networks, composed per robot by the core (its Composer), under the training task
//!     step    N robots; store (s, a, phi(s'), s', terminal) with s' the TRUE final observation
//!             of robots whose episode ended, and timeouts not terminal
//!     reset   the composer state of robots that start a new episode
//!     learn   `updates_per_step` updates on mini-batches (once warm-up is over)
//!     every `eval_every` episodes: evaluate the deterministic composite on freshly reset
//!             robots (own seed) on the evaluation task, log a metrics line, checkpoint
//! finally: model.sfc, the core's blob
//! ```
//!
//! Run folder (`--out`): `config.toml` (the resolved config), `metrics.jsonl`
//! (one JSON object per evaluation, see [`Metrics`]), `checkpoint/` (see
//! [`crate::running::checkpoint`]), `best.sfc` (the networks of the best evaluation so
//! far), `model.sfc` (the final networks) at the end. A stop request (Ctrl-C)
//! writes a checkpoint before returning; [`train`] with `resume` continues from it.

use crate::config::{Agent, Config};
use crate::learning::learner::{BatchRef, Learner};
use crate::model_io::export::export_blob;
use crate::running::buffer::{Batch, ReplayBuffer};
use crate::running::checkpoint::{self, TrainState};
use crate::running::progress::{count, eval_line, eval_over, eval_scale, Pace};
use crate::running::rollout::{make_actor, Actor, EvalResult, EvalSetup};
use crate::running::vecenv::AnyVecEnv;
use sfcomp_core::compose::{ComposeConfig, Mode};
use sfcomp_core::env::EPISODE_STEPS;
use sfcomp_core::rng::{seeded, uniform};
use sfcomp_core::task::{Task, Weights};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::Instant;

mod display;
mod error;
mod memory;
mod options;
mod run_folder;
mod setup;

use display::{Display, Window};
pub use error::TrainError;
pub use memory::{
    bytes, check_memory, mem_available, memory_estimate, worker_threads, MemoryEstimate,
};
pub use options::{Metrics, Outcome, Progress, Summary, TrainOptions};
use run_folder::{agrees, io, some_file, truncate_metrics};
pub use run_folder::{
    best_of_run, check_run_config, export_run, final_model_if_other, final_model_of_run,
    fixed_diff, load_learner, of_this_run, read_metrics, RunLock, CHANGEABLE_ON_RESUME, LOCK_FILE,
};
pub use setup::{
    actor_policy, blob_meta, eval_setup, evaluate_blob, learner_config, model_kind,
    prefer_sequential_matmul,
};

/// Trains `cfg` into the run folder `run` (fresh: the folder must not hold a
/// checkpoint; `resume`: continue from the folder's checkpoint with `cfg`,
/// which the caller read from the folder's `config.toml`).
///
/// # Errors
/// [`TrainError`]; configuration errors before anything is written.
pub fn train(
    cfg: &Config,
    run: &Path,
    resume: bool,
    opts: &TrainOptions,
) -> Result<Summary, TrainError> {
    // Everything that can be refused is refused before anything is written.
    cfg.validate()?;
    check_memory(cfg, mem_available())?;
    if resume {
        if !checkpoint::exists(run) {
            return Err(TrainError::NoCheckpoint(run.to_path_buf()));
        }
    } else if let (Some(file), false) = (some_file(run)?, opts.force) {
        return Err(TrainError::NotEmpty {
            dir: run.to_path_buf(),
            file,
        });
    }
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let threads = worker_threads(cfg, cores);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|source| TrainError::Threads { threads, source })?;
    let _lock = RunLock::acquire(run)?;
    if !resume {
        match some_file(run)? {
            Some(file) if !opts.force => {
                return Err(TrainError::NotEmpty {
                    dir: run.to_path_buf(),
                    file,
                })
            }
            Some(_) => {
                // --force: the run's own artefacts go; other files stay.
                for f in ["metrics.jsonl", "best.sfc", "model.sfc", "config.toml"] {
                    let p = run.join(f);
                    if p.is_file() {
                        std::fs::remove_file(&p).map_err(io(&p))?;
                    }
                }
                let c = checkpoint::dir(run);
                if c.is_dir() {
                    std::fs::remove_dir_all(&c).map_err(io(&c))?;
                }
            }
            None => {}
        }
    }
    // The whole loop runs on the pool's threads: the vector env, the composers and
    // the learner's chunks then never hand work across to the pool and back.
    pool.install(|| train_loop(cfg, run, resume, opts))
}

/// [`check_resume_config`] against the run's current checkpoint (its manifest
/// only), for a resume that may train nothing: a finished run's answer must
/// not describe other settings than the run's.
///
/// # Errors
/// [`TrainError::ConfigMismatch`] naming config.toml or the command line, or
/// an unreadable manifest.
pub fn check_resume(cfg: &Config, run: &Path) -> Result<(), TrainError> {
    check_resume_config(cfg, run, &checkpoint::read_manifest(run)?)
}

/// Refuses a resume whose config.toml or command line disagree with the
/// checkpoint's config outside [`CHANGEABLE_ON_RESUME`].
fn check_resume_config(
    cfg: &Config,
    run: &Path,
    m: &checkpoint::Manifest,
) -> Result<(), TrainError> {
    let ck = m.config(&checkpoint::dir(run).join(checkpoint::MANIFEST))?;
    agrees(&ck, &crate::config::load(&run.join("config.toml"))?, run)?;
    let d = fixed_diff(&ck, cfg);
    if !d.is_empty() {
        return Err(TrainError::ConfigMismatch {
            what: "the command line".into(),
            fields: d,
        });
    }
    Ok(())
}

#[allow(clippy::too_many_lines)]
fn train_loop(
    cfg: &Config,
    run: &Path,
    resume: bool,
    opts: &TrainOptions,
) -> Result<Summary, TrainError> {
    // ---------------- setup ----------------
    let (env_id, features) = (cfg.env, cfg.features);
    let (s_dim, a_dim, d) = (env_id.obs_dim(), env_id.action_dim(), cfg.feature_dim());
    let kind = model_kind(cfg.agent);
    // A checkpoint of the whole state: at each evaluation, at a stop between
    // them, and at the end where no evaluation wrote one.
    let save =
        |learner: &Learner, state: &TrainState, buffer: &ReplayBuffer, best: Option<&[u8]>| {
            checkpoint::save(
                run,
                cfg,
                kind,
                learner,
                state,
                cfg.save_buffer.then_some(buffer),
                best,
            )
        };
    let cfg_path = run.join("config.toml");
    let metrics_path = run.join("metrics.jsonl");
    let best_path = run.join("best.sfc");

    let mut learner = Learner::new(learner_config(cfg))?;
    let mut buffer = ReplayBuffer::new(cfg.buffer_size, s_dim, a_dim, d)?;
    if cfg.prioritized_replay {
        buffer = buffer.prioritized(cfg.per_alpha);
    }
    let (mut slots, mut weights) = (Vec::new(), Vec::new());
    let mut state = TrainState::default();
    // The networks of the best evaluation so far, as a blob (kept in every checkpoint).
    let mut best_blob: Option<Vec<u8>> = None;
    // Transitions the buffer must hold before updates (re)start: a resume
    // without the checkpoint's buffer waits for a warm-up's worth again.
    let mut refill = 0;
    if resume {
        let verified = checkpoint::verify(run)?;
        check_resume_config(cfg, run, &verified.manifest)?;
        let buf = if cfg.save_buffer {
            Some(&mut buffer)
        } else {
            None
        };
        state = checkpoint::load(&verified, kind, &mut learner, buf)?;
        // (A buffer is loaded only with save_buffer, which a resume may turn off.)
        let loaded = cfg.save_buffer && verified.files.contains_key("buffer.safetensors");
        if !loaded && state.steps < cfg.total_steps() {
            // Updates on the first few transitions would overfit them.
            refill = cfg.warmup.min(cfg.buffer_size);
            crate::errln!(
                "note: no replay buffer is resumed (save_buffer = false, or the checkpoint's \
                 removed as `sfcomp experiment` does for finished runs): the robots refill it, \
                 and updates wait for {refill} transitions (warmup), as at a fresh start"
            );
        }
        best_blob = verified.files.get("best.sfc").cloned();
        drop(verified);
        state.resumes += 1;
        // Every check passed: now the folder may change. The metrics first:
        // rewinding them is also their last check (a damaged line refuses the
        // resume before anything else is written).
        let kept = truncate_metrics(&metrics_path, state.steps)?;
        if kept < state.evals {
            // The records are not the checkpoint's to restore: say so once,
            // and let the history go on from here.
            crate::errln!(
                "warning: {} holds {kept} evaluation records up to step {}, but the run made {} \
                 (deleted, emptied or edited?); the lost ones cannot be written again",
                metrics_path.display(),
                state.steps,
                state.evals
            );
        }
        checkpoint::write_atomic(&cfg_path, cfg.to_toml().as_bytes())?;
        if let Some(b) = &best_blob {
            // best.sfc is the checkpoint's best (a crash may have left an older or newer one).
            let held = crate::input::read_file(&best_path, b.len() as u64).ok();
            if held.as_ref() != Some(b) {
                checkpoint::write_atomic(&best_path, b)?;
            }
        }
    } else {
        checkpoint::write_atomic(&cfg_path, cfg.to_toml().as_bytes())?;
        if metrics_path.exists() {
            std::fs::remove_file(&metrics_path).map_err(io(&metrics_path))?;
        }
    }
    let total = cfg.total_steps();
    let eval_period = cfg.eval_every as u64 * u64::from(EPISODE_STEPS);

    // Robots and exploration noise; a resumed session reseeds them (its robots start fresh episodes).
    let session = crate::learning::kernels::mix64(cfg.seed ^ state.resumes.wrapping_mul(0x9E37));
    let train_task = cfg.train_task.task(env_id, features)?;
    let mut env = AnyVecEnv::new(env_id, cfg.robots, session, features, train_task)?;
    let compose = ComposeConfig {
        reference_compat: cfg.reference_compat,
    };
    let policy = actor_policy(cfg.agent);
    let mut actor: Box<dyn Actor> = make_actor(
        policy,
        env_id,
        features,
        cfg.robots,
        session ^ 0xAC,
        compose,
    )?;
    let mut rng = seeded(session ^ 0xBA7C);
    let meta = blob_meta(cfg)?;
    let setup = eval_setup(cfg)?;
    let also: Vec<(String, EvalSetup)> = cfg
        .also_eval
        .iter()
        .map(|t| {
            let task = t.task(env_id, features)?;
            Ok((t.name().to_string(), EvalSetup { task, ..setup }))
        })
        .collect::<Result<_, TrainError>>()?;

    let n = cfg.robots;
    let mut obs = vec![0.0f32; n * s_dim];
    let mut w = vec![0.0f32; n * d];
    let mut actions = vec![0.0f32; n * a_dim];
    let mut batch = Batch::default();
    let mut reward = Vec::new();
    let mut window = Window::default();
    let mut display = Display::new(opts.progress, total, state.steps);
    let mut last_eval: Option<EvalResult> = None;
    let session_start = Instant::now();
    let wall_before = state.wall_secs;
    let mut session_steps = 0u64;
    let mut blob_step: Option<u64> = None;
    let mut pace = Pace::default();
    display.line(&format!(
        "{} {} on {} ({}), {}, {}, mini-batch {}, run folder {}{}",
        if resume { "resuming" } else { "training" },
        cfg.agent,
        env_id,
        features,
        count(n as u64, "robot", "robots"),
        count(cfg.episodes as u64, "episode", "episodes"),
        cfg.batch_size,
        run.display(),
        if resume {
            format!(" at step {}", state.steps)
        } else {
            String::new()
        }
    ));
    if cfg.buffer_size < cfg.batch_size {
        // Allowed (mini-batches are drawn with replacement, as in the
        // published code), but more likely a slip than a plan.
        display.line(&format!(
            "note: buffer_size {} is below batch_size {}: every mini-batch repeats transitions",
            cfg.buffer_size, cfg.batch_size
        ));
    }
    let robot_steps = cfg.total_steps() * cfg.robots as u64;
    if cfg.warmup as u64 > robot_steps {
        display.line(&format!(
            "note: warmup {} robot-steps is longer than the run ({robot_steps}): it makes no updates",
            cfg.warmup
        ));
    }
    display.line(&eval_over(cfg.eval_robots, cfg.eval_seed, cfg.eval_task));
    display.line(&eval_scale(env_id, features, cfg.eval_task));
    display.line(&format!(
        "train: mean return of the training episodes ended since the last line ({} task)",
        cfg.train_task.name()
    ));

    // Evaluate, log a metrics line and checkpoint.
    let report = |learner: &Learner,
                  buffer: &ReplayBuffer,
                  state: &mut TrainState,
                  window: &mut Window,
                  display: &mut Display,
                  best_blob: &mut Option<Vec<u8>>|
     -> Result<EvalResult, TrainError> {
        let t = Instant::now();
        let blob = export_blob(&meta, &learner.policy, &learner.sf)?;
        let mut eval_also = BTreeMap::new();
        for (name, s) in &also {
            let r = evaluate_blob(cfg, s, blob.clone(), policy)?;
            eval_also.insert(name.clone(), r.mean_return);
        }
        let ev = evaluate_blob(cfg, &setup, blob.clone(), policy)?;
        let improved = state.best_eval.is_none_or(|b| ev.mean_return > b);
        if improved {
            *best_blob = Some(blob.clone());
        }
        let eval_s = t.elapsed().as_secs_f64();
        state.evals += 1;
        state.wall_secs = wall_before + session_start.elapsed().as_secs_f64();
        state.best_eval = Some(
            state
                .best_eval
                .map_or(ev.mean_return, |b| b.max(ev.mean_return)),
        );
        let secs = window
            .started
            .map_or(0.0, |s| s.elapsed().as_secs_f64() - eval_s)
            .max(1e-9);
        let returns = &window.returns;
        let m = Metrics {
            step: state.steps,
            robot_steps: state.robot_steps,
            episode: state.steps as f64 / f64::from(EPISODE_STEPS),
            updates: state.updates,
            wall_s: state.wall_secs,
            train_return: (!returns.is_empty())
                .then(|| returns.iter().sum::<f32>() / returns.len() as f32),
            train_episodes: returns.len(),
            eval_return: ev.mean_return,
            eval_return_std: ev.std_return,
            eval_failure_rate: ev.failure_rate,
            eval_also,
            loss_sf: window.mean(window.loss_sf),
            loss_policy: window.mean(window.loss_policy),
            loss_alpha: window.mean(window.loss_alpha),
            alpha: window.last.map(|s| s.alpha),
            entropy: window.last.map(|s| s.entropy),
            robot_steps_per_s: window.robot_steps as f64 / secs,
            updates_per_s: window.updates as f64 / secs,
            time_act_s: window.act.as_secs_f64(),
            time_env_s: window.env.as_secs_f64(),
            time_learn_s: window.learn.as_secs_f64(),
            time_eval_s: eval_s,
        };
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&metrics_path)
            .map_err(io(&metrics_path))?;
        let line = serde_json::to_string(&m)?;
        writeln!(f, "{line}").map_err(io(&metrics_path))?;
        display.line(&eval_line(&m));
        // The checkpoint (which holds the best networks) first, then best.sfc: a
        // crash between the two is repaired by the resume.
        save(learner, state, buffer, best_blob.as_deref())?;
        if improved {
            checkpoint::write_atomic(&best_path, &blob)?;
        }
        *window = Window {
            started: Some(Instant::now()),
            ..Window::default()
        };
        Ok(ev)
    };

    if state.steps == 0 && state.evals == 0 {
        // The starting point of every curve: the untrained networks.
        last_eval = Some(report(
            &learner,
            &buffer,
            &mut state,
            &mut window,
            &mut display,
            &mut best_blob,
        )?);
    }
    window.started = Some(Instant::now());

    // ---------------- the loop ----------------
    let mut outcome = Outcome::Finished;
    while state.steps < total {
        // 1. Act: uniform actions during warm-up, then the composite of the current networks.
        let t = Instant::now();
        obs.copy_from_slice(env.obs());
        if state.robot_steps < cfg.warmup as u64 {
            for a in actions.iter_mut() {
                *a = uniform(&mut rng, -1.0, 1.0);
            }
        } else {
            if blob_step.is_none_or(|s| state.steps >= s + cfg.sync_every as u64) {
                actor.load(export_blob(&meta, &learner.policy, &learner.sf)?)?;
                blob_step = Some(state.steps);
            }
            env.task_weights(&mut w)?;
            actor.act(&obs, &w, Mode::Explore, &mut actions)?;
        }
        window.act += t.elapsed();

        // 2. Step the robots and store the transitions. For a robot whose episode ended,
        //    next_obs() is its true final observation (the robot is already reset), and
        //    only a failure is terminal: timeouts bootstrap.
        let t = Instant::now();
        env.step(&actions)?;
        buffer.push_many(&obs, env.phi(), &actions, env.next_obs(), env.outcomes())?;
        // 3. A robot that starts a new episode starts with fresh composer state.
        for e in env.finished() {
            actor.reset(e.robot);
            window.returns.push(e.ret);
        }
        state.steps += 1;
        state.robot_steps += n as u64;
        session_steps += 1;
        if let Some(c) = &opts.steps_done {
            c.fetch_add(1, Ordering::Relaxed);
        }
        window.steps += 1;
        window.robot_steps += n as u64;
        window.env += t.elapsed();

        // 4. Learn, once warm-up is over.
        let t = Instant::now();
        if state.robot_steps >= cfg.warmup as u64 && !buffer.is_empty() && buffer.len() >= refill {
            for _ in 0..cfg.updates_per_step {
                if cfg.prioritized_replay {
                    let beta = cfg.per_beta_at(state.steps);
                    buffer.sample_prioritized(
                        cfg.batch_size,
                        beta,
                        &mut rng,
                        &mut batch,
                        &mut slots,
                        &mut weights,
                    )?;
                } else {
                    buffer.sample(cfg.batch_size, &mut rng, &mut batch)?;
                }
                let feat = if cfg.agent == Agent::Sac {
                    // SAC's single "feature" is the reward phi(s') . w(s) of the training task.
                    rewards(&train_task, &batch, s_dim, d, &mut reward)?;
                    &reward[..]
                } else {
                    &batch.phi[..]
                };
                let stats = learner.update(&BatchRef {
                    obs: &batch.obs,
                    act: &batch.act,
                    feat,
                    next_obs: &batch.next_obs,
                    terminal: &batch.terminal,
                    weights: cfg.prioritized_replay.then_some(&weights[..]),
                })?;
                buffer.update_priorities(&slots, &learner.td_errors);
                if !(stats.loss_sf.is_finite() && stats.loss_policy.is_finite()) {
                    return Err(TrainError::Diverged {
                        step: state.steps,
                        loss_sf: stats.loss_sf,
                        loss_policy: stats.loss_policy,
                    });
                }
                window.add(&stats);
                state.updates += 1;
            }
        }
        window.learn += t.elapsed();

        let learning = state.robot_steps >= cfg.warmup as u64;
        display.update(
            state.steps,
            format!(
                "{:.1}/{} | eval {}{}",
                state.steps as f64 / f64::from(EPISODE_STEPS),
                cfg.episodes,
                last_eval.map_or("-".into(), |e| format!("{:.1}", e.mean_return)),
                Some(pace.text(state.steps, total, n, learning))
                    .filter(|t| !t.is_empty())
                    .map(|t| format!(" | {t}"))
                    .unwrap_or_default()
            ),
        );
        // 5. Evaluate and checkpoint every `eval_every` episodes, and at the end.
        let stop = opts.stop.load(Ordering::Relaxed)
            || opts.stop_after.is_some_and(|k| session_steps >= k);
        let due = (eval_period > 0 && state.steps % eval_period == 0) || state.steps == total;
        if due {
            last_eval = Some(report(
                &learner,
                &buffer,
                &mut state,
                &mut window,
                &mut display,
                &mut best_blob,
            )?);
        } else if stop {
            state.wall_secs = wall_before + session_start.elapsed().as_secs_f64();
            save(&learner, &state, &buffer, best_blob.as_deref())?;
        }
        if stop && state.steps < total {
            outcome = Outcome::Stopped;
            break;
        }
    }
    display.finish();

    if outcome == Outcome::Finished {
        let blob = export_blob(&meta, &learner.policy, &learner.sf)?;
        checkpoint::write_atomic(&run.join("model.sfc"), &blob)?;
        if !checkpoint::exists(run) {
            save(&learner, &state, &buffer, best_blob.as_deref())?;
        }
    }
    Ok(Summary {
        outcome,
        state,
        last_eval,
        run: run.to_path_buf(),
    })
}

/// `r = phi(s') . w(s)` of each transition of `batch` under `task`, into `out`.
fn rewards(
    task: &Task,
    batch: &Batch,
    s_dim: usize,
    d: usize,
    out: &mut Vec<f32>,
) -> Result<(), TrainError> {
    out.clear();
    for (s, phi) in batch.obs.chunks_exact(s_dim).zip(batch.phi.chunks_exact(d)) {
        let w: &Weights = task.weights(s)?;
        out.push(w.reward(phi)?);
    }
    Ok(())
}
