//! Training configuration: one flat struct, every field documented in
//! [`FIELD_DOCS`] (what `--help-config` prints), resolved from layers:
//!
//! ```text
//! Config::default()                     (the published hyper-parameters, see below;
//!                                        `target_action` left to the agent's method value)
//!   <- preset (trainer/presets/NAME.toml, or a TOML file path): its top-level fields,
//!      then its [envs.<env>] table, then its [agents.<agent>] table
//!   <- command-line overrides (`--env`, `--robots`, ..., `--set key=value`), in order
//! ```
//!
//! Every field can be overridden; unknown fields, wrong types and values out of
//! range are errors that name the field. A preset file is a TOML table of
//! fields plus optional `[envs.<env>]` and `[agents.<agent>]` tables:
//!
//! ```
//! use sfcomp_trainer::config::{resolve, Agent};
//! let cfg = resolve("quick", &[("agent".into(), "sac".into()), ("robots".into(), "64".into())]).unwrap();
//! assert_eq!(cfg.agent, Agent::Sac);
//! assert_eq!(cfg.robots, 64);
//! let err = resolve("quick", &[("robot".into(), "64".into())]).unwrap_err();
//! assert!(err.to_string().contains("unknown field `robot`"));
//! ```

use crate::learning::learner::TargetAction;
use serde::{Deserialize, Serialize};
use sfcomp_core::arch::{Activation, Arch, NetOptions};
use sfcomp_core::compose::msf_gating;
use sfcomp_core::task::{feature_dim, EnvId, FeatureSet};

mod error;
mod fields;
mod layers;
mod names;
#[cfg(test)]
mod tests;

use error::field_err;
pub use error::ConfigError;
pub use fields::{field_docs, field_names, FIELD_DOCS};
pub(crate) use layers::parse_value;
pub use layers::{
    check_field, from_table, load, parse_override, preset_text, resolve, resolve_text,
    with_overrides,
};
pub use names::{Agent, TaskName};

/// The largest mini-batch (`batch_size`) a config takes.
pub const MAX_BATCH_SIZE: usize = 1 << 22;

/// The fields that say which run a config is (robot, agent, feature set,
/// tasks, seed), as a run folder's name does: what an experiment sets per run
/// and a tuning study never searches.
pub const RUN_IDENTITY: [&str; 7] = [
    "env",
    "agent",
    "features",
    "train_task",
    "eval_task",
    "also_eval",
    "seed",
];

/// The built-in presets: name, TOML text.
pub const PRESETS: [(&str, &str); 3] = [
    ("tiny", include_str!("../../presets/tiny.toml")),
    ("quick", include_str!("../../presets/quick.toml")),
    ("paper", include_str!("../../presets/paper.toml")),
];

/// Everything a training run needs.
///
/// Each field is documented in [`FIELD_DOCS`] (what `sfcomp train
/// --help-config` prints), so that the documentation is data the binary can
/// show rather than text it would have to parse out of this file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub env: EnvId,
    pub agent: Agent,
    pub features: FeatureSet,
    pub train_task: TaskName,
    pub eval_task: TaskName,
    pub also_eval: Vec<TaskName>,
    pub seed: u64,
    pub robots: usize,
    pub episodes: usize,
    pub eval_every: usize,
    pub eval_robots: usize,
    pub eval_seed: u64,
    pub batch_size: usize,
    pub buffer_size: usize,
    pub updates_per_step: usize,
    pub warmup: usize,
    pub gamma: f64,
    pub tau: f64,
    pub lr_sf: f64,
    pub lr_policy: f64,
    pub lr_alpha: f64,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_eps: f64,
    pub init_log_alpha: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_entropy: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_action: Option<TargetAction>,
    pub target_entropy_bonus: bool,
    #[serde(default = "learn_alpha")]
    pub entropy_tuning: bool,
    pub dropout: f64,
    #[serde(default)]
    pub prioritized_replay: bool,
    #[serde(default = "per_alpha")]
    pub per_alpha: f64,
    #[serde(default = "per_beta")]
    pub per_beta: f64,
    #[serde(default)]
    pub policy_layer_norm: bool,
    #[serde(default = "policy_activation")]
    pub policy_activation: Activation,
    #[serde(default = "sf_layer_norm")]
    pub sf_layer_norm: bool,
    #[serde(default = "sf_activation")]
    pub sf_activation: Activation,
    pub reference_compat: bool,
    pub sync_every: usize,
    pub threads: usize,
    pub save_buffer: bool,
}

/// Run folders written before `entropy_tuning` existed learned their temperatures.
fn learn_alpha() -> bool {
    true
}

/// Prioritised replay's exponents as Schaul et al. (2016) give them for
/// proportional prioritisation.
fn per_alpha() -> f64 {
    0.6
}

fn per_beta() -> f64 {
    0.4
}

// Run folders written before the architecture switches existed trained the
// reference's networks.
fn policy_activation() -> Activation {
    NetOptions::POLICY_REFERENCE.activation
}

fn sf_layer_norm() -> bool {
    NetOptions::SF_REFERENCE.layer_norm
}

fn sf_activation() -> Activation {
    NetOptions::SF_REFERENCE.activation
}

impl Default for Config {
    /// The reference's DAC configuration on Pointmass2D (`spec/method.md` section 5),
    /// at a small size: the `paper` preset sets the published sizes.
    fn default() -> Self {
        Self {
            env: EnvId::Pointmass2d,
            agent: Agent::Dacgpi,
            features: FeatureSet::Regular,
            train_task: TaskName::Train,
            eval_task: TaskName::Mixture,
            also_eval: Vec::new(),
            seed: 1,
            robots: 128,
            episodes: 20,
            eval_every: 2,
            eval_robots: 128,
            eval_seed: 1_000_000,
            batch_size: 512,
            buffer_size: 1_000_000,
            updates_per_step: 1,
            warmup: 1024,
            gamma: 0.99,
            tau: 0.005,
            lr_sf: 0.009145,
            lr_policy: 0.001234,
            lr_alpha: 3e-4,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            init_log_alpha: 0.0,
            target_entropy: None,
            target_action: None,
            target_entropy_bonus: false,
            entropy_tuning: true,
            dropout: 0.0,
            prioritized_replay: false,
            per_alpha: per_alpha(),
            per_beta: per_beta(),
            policy_layer_norm: NetOptions::POLICY_REFERENCE.layer_norm,
            policy_activation: policy_activation(),
            sf_layer_norm: sf_layer_norm(),
            sf_activation: sf_activation(),
            reference_compat: false,
            sync_every: 1,
            threads: 0,
            save_buffer: true,
        }
    }
}

impl Config {
    /// The resolved config as TOML (every field).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Feature dimension d.
    pub fn feature_dim(&self) -> usize {
        feature_dim(self.env, self.features).unwrap_or(0)
    }

    /// The networks' LayerNorm and activation switches.
    pub fn arch(&self) -> Arch {
        Arch {
            policy: NetOptions {
                layer_norm: self.policy_layer_norm,
                activation: self.policy_activation,
            },
            sf: NetOptions {
                layer_norm: self.sf_layer_norm,
                activation: self.sf_activation,
            },
        }
    }

    /// The entropy target of every head.
    pub fn target_entropy(&self) -> f64 {
        self.target_entropy
            .unwrap_or(-(self.env.action_dim() as f64))
    }

    /// Vector steps of the whole run.
    pub fn total_steps(&self) -> u64 {
        self.episodes as u64 * u64::from(sfcomp_core::env::EPISODE_STEPS)
    }

    /// Prioritised replay's importance exponent after `steps` of
    /// [`total_steps`](Self::total_steps): `per_beta` at the start, annealed
    /// linearly to 1 at the end.
    pub fn per_beta_at(&self, steps: u64) -> f64 {
        let f = (steps as f64 / self.total_steps().max(1) as f64).min(1.0);
        self.per_beta + (1.0 - self.per_beta) * f
    }

    /// The bootstrap action of the SF target: the config's, else the method's
    /// (`spec/method.md` section 5: a sample for SAC, the mean for the composition agents).
    pub fn target_action(&self) -> TargetAction {
        self.target_action.unwrap_or(if self.agent == Agent::Sac {
            TargetAction::Sample
        } else {
            TargetAction::Mean
        })
    }

    /// Checks ranges and combinations; each error names its field.
    ///
    /// # Errors
    /// [`ConfigError::Field`].
    pub fn validate(&self) -> Result<(), ConfigError> {
        let (env, features) = (self.env, self.features);
        if feature_dim(env, features).is_none() {
            let valid: Vec<&str> = FeatureSet::ALL
                .iter()
                .filter(|f| feature_dim(env, **f).is_some())
                .map(|f| f.name())
                .collect();
            return Err(field_err(
                "features",
                format!(
                    "env {env} has no feature set `{features}` (it has: {})",
                    valid.join(", ")
                ),
            ));
        }
        let max = crate::running::vecenv::MAX_ROBOTS;
        for (name, v, lo, hi) in [
            ("robots", self.robots, 1, max),
            ("eval_robots", self.eval_robots, 1, max),
            ("episodes", self.episodes, 1, 1_000_000),
            ("batch_size", self.batch_size, 1, MAX_BATCH_SIZE),
            ("buffer_size", self.buffer_size, 1, 1 << 31),
            ("updates_per_step", self.updates_per_step, 1, 1000),
            ("sync_every", self.sync_every, 1, 1 << 30),
            ("threads", self.threads, 0, 1024),
        ] {
            if v < lo || v > hi {
                return Err(field_err(
                    name,
                    format!("must be between {lo} and {hi}, got {v}"),
                ));
            }
        }
        if self.eval_every > self.episodes {
            return Err(field_err(
                "eval_every",
                format!(
                    "is {} but the run has only {} episode{}",
                    self.eval_every,
                    self.episodes,
                    if self.episodes == 1 { "" } else { "s" }
                ),
            ));
        }
        let open = |name: &str, v: f64, lo: f64, hi: f64, incl_lo: bool, incl_hi: bool| {
            let inside = |x: f64| {
                (if incl_lo { x >= lo } else { x > lo }) && (if incl_hi { x <= hi } else { x < hi })
            };
            let (l, h) = (
                if incl_lo { "[" } else { "(" },
                if incl_hi { "]" } else { ")" },
            );
            // The learner computes in f32: 0.99999999 is 1 there (Adam's
            // moments stay zero, dropout divides by 0) and 1e-50 is 0.
            let f = f64::from(v as f32);
            if !inside(v) {
                // `{:?}`: 1e308 as written, not as its 309 digits.
                Err(field_err(
                    name,
                    format!("must be in {l}{lo}, {hi}{h}, got {v:?}"),
                ))
            } else if !inside(f) {
                Err(field_err(
                    name,
                    format!(
                        "must be in {l}{lo}, {hi}{h} as the learner's f32 too, got {v:?}, which is {f:?} in f32"
                    ),
                ))
            } else {
                Ok(())
            }
        };
        open("gamma", self.gamma, 0.0, 1.0, true, false)?;
        open("tau", self.tau, 0.0, 1.0, false, true)?;
        open("lr_sf", self.lr_sf, 0.0, 10.0, false, true)?;
        open("lr_policy", self.lr_policy, 0.0, 10.0, false, true)?;
        open("lr_alpha", self.lr_alpha, 0.0, 10.0, false, true)?;
        open("adam_beta1", self.adam_beta1, 0.0, 1.0, true, false)?;
        open("adam_beta2", self.adam_beta2, 0.0, 1.0, true, false)?;
        open("adam_eps", self.adam_eps, 0.0, 1.0, false, true)?;
        open("dropout", self.dropout, 0.0, 1.0, true, false)?;
        open("per_alpha", self.per_alpha, 0.0, 1.0, true, true)?;
        open("per_beta", self.per_beta, 0.0, 1.0, true, true)?;
        open(
            "init_log_alpha",
            self.init_log_alpha,
            -20.0,
            20.0,
            true,
            true,
        )?;
        if let Some(t) = self.target_entropy {
            open("target_entropy", t, -1000.0, 1000.0, true, true)?;
        }
        if self.target_entropy_bonus && self.target_action() != TargetAction::Sample {
            return Err(field_err(
                "target_entropy_bonus",
                "the entropy bonus needs a sampled bootstrap action: set target_action = \"sample\"",
            ));
        }
        let also = &self.also_eval;
        // The first entry that repeats an earlier one, with that one's index.
        let repeat = also
            .iter()
            .enumerate()
            .find_map(|(i, t)| Some((also[..i].iter().position(|u| u == t)?, i, t)));
        if let Some((first, i, t)) = repeat {
            return Err(field_err(
                "also_eval",
                format!(
                    "task {} is listed twice (entries {first} and {i}); give each task once",
                    t.name()
                ),
            ));
        }
        for t in also {
            t.task(env, features)
                .map_err(|e| field_err("also_eval", format!("task {}: {e}", t.name())))?;
        }
        // MSF's paper gating w / ||w||_1 needs w >= 0, w != 0 for every task it acts under.
        if self.agent == Agent::Msf && !self.reference_compat {
            let tasks = [
                ("train_task", self.train_task),
                ("eval_task", self.eval_task),
            ]
            .into_iter()
            .chain(also.iter().map(|t| ("also_eval", *t)));
            for (field, task) in tasks {
                let sets = task
                    .weight_sets(env, features)
                    .map_err(|e| field_err(field, e.to_string()))?;
                for (what, w) in sets {
                    if let Err(e) = msf_gating_dyn(w.as_slice()) {
                        return Err(field_err(
                            field,
                            format!(
                                "agent msf cannot act under task {what} on {env}/{features} (w = {:?}): {e}; \
                                 use another task or feature set, or reference_compat = true",
                                w.as_slice()
                            ),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

/// [`msf_gating`] on a slice (up to 9 features).
fn msf_gating_dyn(w: &[f32]) -> Result<(), sfcomp_core::compose::ComposeError> {
    let mut a = [0.0f32; sfcomp_core::task::MAX_FEATURES];
    a[..w.len()].copy_from_slice(w);
    // Padding zeros do not change the sign or zero checks.
    msf_gating(&a, false).map(|_| ())
}
