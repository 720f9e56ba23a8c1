//! What a run is built from: the learner's config, the blob's header, the
//! evaluation set-up and the actor, all derived from the [`Config`].

use super::TrainError;
use crate::config::{Agent, Config};
use crate::learning::adam::AdamParams;
use crate::learning::learner::LearnerConfig;
use crate::model_io::export::model_meta;
use crate::running::rollout::{evaluate, make_actor, EvalResult, EvalSetup, Policy};
use sfcomp_core::blob::writer::BlobMeta;
use sfcomp_core::blob::ModelKind;
use sfcomp_core::compose::{ComposeConfig, Mode};
use sfcomp_core::env::EPISODE_STEPS;
use sfcomp_core::task::Task;

/// Makes candle run each matrix product on the calling thread (unless the user
/// set `RAYON_NUM_THREADS`): the learner already runs its chunks in parallel,
/// and candle otherwise re-reads the CPU topology (`/proc/cpuinfo`) before
/// every product to size its split (the gain is in docs/benchmarks.md, "Trainer
/// figures formerly in code comments"). Call it before starting threads (it sets
/// an environment variable).
pub fn prefer_sequential_matmul() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
}

/// The blob kind of an agent.
pub fn model_kind(agent: Agent) -> ModelKind {
    if agent == Agent::Sac {
        ModelKind::Sac
    } else {
        ModelKind::Composition
    }
}

/// The learner's sizes and hyper-parameters for `cfg`.
pub fn learner_config(cfg: &Config) -> LearnerConfig {
    let env = cfg.env;
    let d = cfg.feature_dim();
    // SAC learns one Q: one head, one "feature", the reward phi . w.
    let (heads, features) = if cfg.agent == Agent::Sac {
        (1, 1)
    } else {
        (d, d)
    };
    let adam = |lr| AdamParams {
        lr,
        beta1: cfg.adam_beta1,
        beta2: cfg.adam_beta2,
        eps: cfg.adam_eps,
    };
    LearnerConfig {
        obs_dim: env.obs_dim(),
        act_dim: env.action_dim(),
        heads,
        features,
        gamma: cfg.gamma as f32,
        tau: cfg.tau as f32,
        sf_adam: adam(cfg.lr_sf),
        policy_adam: adam(cfg.lr_policy),
        alpha_adam: adam(cfg.lr_alpha),
        init_log_alpha: cfg.init_log_alpha as f32,
        target_entropy: cfg.target_entropy() as f32,
        target_action: cfg.target_action(),
        target_entropy_bonus: cfg.target_entropy_bonus,
        entropy_tuning: cfg.entropy_tuning,
        dropout: cfg.dropout as f32,
        arch: cfg.arch(),
        seed: cfg.seed,
    }
}

/// The blob header of `cfg`'s model: the core's presets, with the run's own
/// training and evaluation tasks.
///
/// # Errors
/// [`TrainError::Export`] where the env has no such feature set.
pub fn blob_meta(cfg: &Config) -> Result<BlobMeta, TrainError> {
    let (env, features) = (cfg.env, cfg.features);
    let mut meta = model_meta(model_kind(cfg.agent), env, features)?;
    meta.arch = cfg.arch();
    let task = |t: crate::config::TaskName| t.task(env, features).map_err(TrainError::from);
    if let Task::Fixed(w) = task(cfg.train_task)? {
        meta.train = w.as_slice().to_vec();
    }
    match task(cfg.eval_task)? {
        Task::Fixed(w) => {
            meta.eval_nav = w.as_slice().to_vec();
            meta.eval_hov = w.as_slice().to_vec();
        }
        Task::Mixture(m) => {
            meta.eval_nav = m.nav().as_slice().to_vec();
            meta.eval_hov = m.hov().as_slice().to_vec();
        }
    }
    Ok(meta)
}

/// The evaluation setup of `cfg`.
///
/// # Errors
/// Where the env has no such feature set.
pub fn eval_setup(cfg: &Config) -> Result<EvalSetup, TrainError> {
    let (env, features) = (cfg.env, cfg.features);
    Ok(EvalSetup {
        env,
        features,
        task: cfg.eval_task.task(env, features)?,
        robots: cfg.eval_robots,
        seed: cfg.eval_seed,
        steps: EPISODE_STEPS as usize,
    })
}

/// The actor policy of an agent.
pub fn actor_policy(agent: Agent) -> Policy {
    agent.rule().map_or(Policy::Sac, Policy::Compose)
}

/// Evaluates `blob` (a model of `cfg`) with the deterministic composite.
///
/// # Errors
/// [`TrainError`] from the actor or the robots.
pub fn evaluate_blob(
    cfg: &Config,
    setup: &EvalSetup,
    blob: Vec<u8>,
    policy: Policy,
) -> Result<EvalResult, TrainError> {
    let compose = ComposeConfig {
        reference_compat: cfg.reference_compat,
    };
    let mut actor = make_actor(
        policy,
        setup.env,
        setup.features,
        setup.robots,
        setup.seed,
        compose,
    )?;
    actor.load(blob)?;
    Ok(evaluate(actor.as_mut(), setup, Mode::Exploit)?)
}
