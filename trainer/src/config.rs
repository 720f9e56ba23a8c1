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
use clap::builder::PossibleValue;
use clap::ValueEnum;
use serde::{Deserialize, Serialize};
use sfcomp_core::compose::{msf_gating, Rule};
use sfcomp_core::task::{feature_dim, EnvId, FeatureSet, Mixture, Preset, Task, Weights};
use std::fmt;
use std::path::Path;
use thiserror::Error;

/// The built-in presets: name, TOML text.
pub const PRESETS: [(&str, &str); 3] = [
    ("tiny", include_str!("../presets/tiny.toml")),
    ("quick", include_str!("../presets/quick.toml")),
    ("paper", include_str!("../presets/paper.toml")),
];

/// Which learner and which composition rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Agent {
    /// Soft actor-critic on the training task (baseline; no transfer).
    Sac,
    /// SF-GPI: GPI over SF-evaluated candidates.
    Sfgpi,
    /// MSF: product of the primitives' Gaussians gated by `w`.
    Msf,
    /// SFCPI: product of Gaussians gated by the candidates' Q values.
    Sfcpi,
    /// DAC: per-action-component product of Gaussians through the impact matrix.
    Dac,
    /// DAC-GPI: per-action-component GPI through the impact matrix.
    Dacgpi,
}

impl Agent {
    /// Every agent.
    pub const ALL: [Agent; 6] = [
        Agent::Sac,
        Agent::Sfgpi,
        Agent::Msf,
        Agent::Sfcpi,
        Agent::Dac,
        Agent::Dacgpi,
    ];

    /// Lower-case name (`sac`, `sfgpi`, `msf`, `sfcpi`, `dac`, `dacgpi`).
    pub const fn name(self) -> &'static str {
        match self {
            Agent::Sac => "sac",
            Agent::Sfgpi => "sfgpi",
            Agent::Msf => "msf",
            Agent::Sfcpi => "sfcpi",
            Agent::Dac => "dac",
            Agent::Dacgpi => "dacgpi",
        }
    }

    /// The agent called `name`.
    pub fn from_name(name: &str) -> Option<Agent> {
        Agent::ALL.into_iter().find(|a| a.name() == name)
    }

    /// The core's composition rule (`None` for SAC).
    pub const fn rule(self) -> Option<Rule> {
        match self {
            Agent::Sac => None,
            Agent::Sfgpi => Some(Rule::SfGpi),
            Agent::Msf => Some(Rule::Msf),
            Agent::Sfcpi => Some(Rule::Sfcpi),
            Agent::Dac => Some(Rule::Dac),
            Agent::Dacgpi => Some(Rule::DacGpi),
        }
    }
}

impl fmt::Display for Agent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

// By hand so that the command line spells agents as `name()` and serde do.
impl ValueEnum for Agent {
    fn value_variants<'a>() -> &'a [Self] {
        &Agent::ALL
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()))
    }
}

/// A task preset by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskName {
    /// The velocity task of the transfer experiments.
    Train,
    /// The single-task experiments' task (p 1, success 1).
    Single,
    /// Navigation weights (p 1, success 10).
    EvalNav,
    /// Hover weights.
    EvalHov,
    /// `eval-nav` while the goal is at least 3 m away, else `eval-hov`, per robot and step.
    Mixture,
}

impl ValueEnum for TaskName {
    fn value_variants<'a>() -> &'a [Self] {
        &TaskName::ALL
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()).help(self.help()))
    }
}

impl TaskName {
    /// Every task preset.
    pub const ALL: [TaskName; 5] = [
        TaskName::Train,
        TaskName::Single,
        TaskName::EvalNav,
        TaskName::EvalHov,
        TaskName::Mixture,
    ];

    /// The task called `name` (as written in a config).
    pub fn from_name(name: &str) -> Option<TaskName> {
        TaskName::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The name as written in a config.
    pub const fn name(self) -> &'static str {
        match self {
            TaskName::Train => "train",
            TaskName::Single => "single",
            TaskName::EvalNav => "eval-nav",
            TaskName::EvalHov => "eval-hov",
            TaskName::Mixture => "mixture",
        }
    }

    /// What the task is, for `--help`.
    const fn help(self) -> &'static str {
        match self {
            TaskName::Train => "The velocity task",
            TaskName::Single => "p 1, success 1",
            TaskName::EvalNav => "Navigation weights",
            TaskName::EvalHov => "Hover weights",
            TaskName::Mixture => "Navigation beyond 3 m, hover within",
        }
    }

    /// The task on `env` with `features`.
    ///
    /// # Errors
    /// Where the env has no such feature set.
    pub fn task(
        self,
        env: EnvId,
        features: FeatureSet,
    ) -> Result<Task, sfcomp_core::task::TaskError> {
        let fixed = |p| Task::preset(env, features, p);
        match self {
            TaskName::Train => fixed(Preset::Train),
            TaskName::Single => fixed(Preset::Single),
            TaskName::EvalNav => fixed(Preset::EvalNav),
            TaskName::EvalHov => fixed(Preset::EvalHov),
            TaskName::Mixture => Mixture::eval(env, features).map(Task::Mixture),
        }
    }

    /// The weight vectors the task can act under (one, or both parts of the mixture).
    ///
    /// # Errors
    /// Where the env has no such feature set.
    pub fn weight_sets(
        self,
        env: EnvId,
        features: FeatureSet,
    ) -> Result<Vec<(&'static str, Weights)>, sfcomp_core::task::TaskError> {
        Ok(match self.task(env, features)? {
            Task::Fixed(w) => vec![(self.name(), w)],
            Task::Mixture(m) => vec![
                ("mixture (navigation part)", *m.nav()),
                ("mixture (hover part)", *m.hov()),
            ],
        })
    }
}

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
    pub dropout: f64,
    pub reference_compat: bool,
    pub sync_every: usize,
    pub threads: usize,
    pub save_buffer: bool,
}

/// Every field of [`Config`] with its documentation, in declaration order.
pub const FIELD_DOCS: [(&str, &str); 33] = [
    (
        "env",
        "Robot: `pointmass2d`, `pointer2d` or `pointmass3d`.",
    ),
    (
        "agent",
        "Agent: `sac` (baseline) or a composition agent `sfgpi`, `msf`, `sfcpi`, `dac`, `dacgpi`.",
    ),
    (
        "features",
        "Feature set of `phi`: `simple`, `regular` or `augment` (the pointer has only `regular`).",
    ),
    (
        "train_task",
        "Task trained on (rewards of SAC; weights the composite explores with): `train` or `single` (or `eval-nav`, `eval-hov`, `mixture`).",
    ),
    (
        "eval_task",
        "Task evaluated on: `mixture` (transfer experiments), `train`, `single`, `eval-nav`, `eval-hov`.",
    ),
    (
        "also_eval",
        "Further tasks evaluated at every evaluation, a list of task names (e.g. `[\"eval-nav\"]`; empty: none); their returns go to `eval_also` in metrics.jsonl.",
    ),
    (
        "seed",
        "Seed of the networks, the robots and all training noise.",
    ),
    (
        "robots",
        "Robots stepped together.",
    ),
    (
        "episodes",
        "Training length in episodes of 500 vector steps (robot-steps = episodes x 500 x robots).",
    ),
    (
        "eval_every",
        "Evaluate and checkpoint every this many episodes (0: only at the start and the end).",
    ),
    (
        "eval_robots",
        "Freshly reset robots per evaluation (each runs one 500-step episode).",
    ),
    (
        "eval_seed",
        "Seed of the evaluation robots: the same start states at every evaluation.",
    ),
    (
        "batch_size",
        "Mini-batch size of each update.",
    ),
    (
        "buffer_size",
        "Replay buffer capacity (transitions).",
    ),
    (
        "updates_per_step",
        "Learner updates per vector step (once warm-up is over).",
    ),
    (
        "warmup",
        "Robot-steps of uniform random actions at the start; learning starts after them.",
    ),
    (
        "gamma",
        "Discount factor.",
    ),
    (
        "tau",
        "Polyak rate of the target SF (Q) networks, applied after every update.",
    ),
    (
        "lr_sf",
        "Adam learning rate of the SF networks (SAC: the Q networks).",
    ),
    (
        "lr_policy",
        "Adam learning rate of the policy.",
    ),
    (
        "lr_alpha",
        "Adam learning rate of the per-head log temperatures.",
    ),
    (
        "adam_beta1",
        "Adam beta1 (all optimisers).",
    ),
    (
        "adam_beta2",
        "Adam beta2 (all optimisers).",
    ),
    (
        "adam_eps",
        "Adam epsilon (all optimisers).",
    ),
    (
        "init_log_alpha",
        "Initial `log alpha` of every head.",
    ),
    (
        "target_entropy",
        "Entropy target of every head; leave out for `-A` (minus the action size).",
    ),
    (
        "target_action",
        "Bootstrap action of the SF target: `mean` (the reference's composition agents) or `sample` (the paper's Upsilon; the reference's SAC); leave out for the method's value: `sample` for SAC, `mean` otherwise.",
    ),
    (
        "target_entropy_bonus",
        "Subtract `alpha log pi` in the target (soft target); needs `target_action = \"sample\"`.",
    ),
    (
        "dropout",
        "Dropout after each hidden Linear of the SF networks (0 = off; the paper's UTD trick).",
    ),
    (
        "reference_compat",
        "Reference-compatible composition (`softmax(g / n)` gating, `1 / sigma` weighting).",
    ),
    (
        "sync_every",
        "Vector steps between weight copies from the learner to the rollout composers.",
    ),
    (
        "threads",
        "Worker threads (0: one per core).",
    ),
    (
        "save_buffer",
        "Save the replay buffer with each checkpoint, so that a resumed run keeps its data.",
    ),
];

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
            dropout: 0.0,
            reference_compat: false,
            sync_every: 1,
            threads: 0,
            save_buffer: true,
        }
    }
}

/// A config that could not be built.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum ConfigError {
    /// Neither a built-in preset nor a readable file.
    #[error(
        "unknown preset `{name}`: not one of {} and not a readable TOML file ({reason})",
        PRESETS.map(|p| p.0).join(", ")
    )]
    UnknownPreset {
        /// What was asked for.
        name: String,
        /// Why the file could not be read, if it looked like a path.
        reason: String,
    },
    /// The preset (or config file) is not valid TOML, or not a table of fields.
    #[error("cannot read config `{origin}`: {}", message.trim_end())]
    BadToml {
        /// Which preset / file.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A field that does not exist.
    #[error(
        "unknown field `{field}` (in {origin}){} (`sfcomp train --help-config` lists the fields)",
        suggestion.as_ref().map(|s| format!("; did you mean `{s}`?")).unwrap_or_default()
    )]
    UnknownField {
        /// The field.
        field: String,
        /// Where it came from (`--set`, a preset, a table).
        origin: String,
        /// The closest known field, if any.
        suggestion: Option<String>,
    },
    /// A `--set` argument without `=`.
    #[error("override `{0}` is not of the form key=value")]
    BadOverride(String),
    /// A field of the wrong type or with an unusable value.
    #[error("field `{field}`: {message}")]
    Field {
        /// The field.
        field: String,
        /// What is wrong.
        message: String,
    },
}

fn field_err(field: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::Field {
        field: field.into(),
        message: message.into(),
    }
}

/// The fields of [`Config`] with their default values, as a TOML table.
fn defaults_table() -> toml::Table {
    toml::Table::try_from(Config::default()).unwrap_or_default()
}

/// Names of every field of [`Config`], sorted.
pub fn field_names() -> Vec<String> {
    let mut names: Vec<String> = FIELD_DOCS.iter().map(|(n, _)| (*n).to_string()).collect();
    names.sort();
    names
}

/// The field docs, one `name  doc` line each, in declaration order.
pub fn field_docs() -> String {
    FIELD_DOCS
        .iter()
        .map(|(name, doc)| format!("{name:<22} {doc}\n"))
        .collect()
}

fn check_known(field: &str, source: &str) -> Result<(), ConfigError> {
    if FIELD_DOCS.iter().any(|(n, _)| *n == field) {
        return Ok(());
    }
    let suggestion = FIELD_DOCS
        .iter()
        .map(|(n, _)| (strsim::levenshtein(field, n), *n))
        .filter(|(d, _)| *d <= 3)
        .min()
        .map(|(_, n)| n.to_string());
    Err(ConfigError::UnknownField {
        field: field.into(),
        origin: source.into(),
        suggestion,
    })
}

/// Checks `value` against the type of field `field` (from the defaults) and
/// returns it in that type (an integer where a float is expected becomes a float).
fn typed(field: &str, value: toml::Value) -> Result<toml::Value, ConfigError> {
    use toml::Value as V;
    let defaults = defaults_table();
    // The optional fields are absent from the defaults: stand in a value of their type.
    let optional = match field {
        "target_entropy" => Some(V::Float(0.0)),
        "target_action" => Some(V::String(String::new())),
        _ => None,
    };
    let want = defaults.get(field).or(optional.as_ref());
    let got_kind = value.type_str();
    match (want, value) {
        (Some(V::Float(_)), V::Float(x)) => {
            if x.is_finite() {
                Ok(V::Float(x))
            } else {
                Err(field_err(
                    field,
                    format!("must be a finite number, got {x}"),
                ))
            }
        }
        (Some(V::Float(_)), V::Integer(i)) => Ok(V::Float(i as f64)),
        (Some(V::Integer(_)), V::Integer(i)) => {
            if i < 0 {
                Err(field_err(field, format!("must not be negative, got {i}")))
            } else {
                Ok(V::Integer(i))
            }
        }
        (Some(V::Boolean(_)), V::Boolean(b)) => Ok(V::Boolean(b)),
        (Some(V::String(_)), V::String(s)) => Ok(V::String(s)),
        (Some(V::Array(_)), V::Array(a)) => Ok(V::Array(a)),
        // A list of names given as one string: `also_eval = "eval-nav,eval-hov"` as
        // run folders written before it became a list have it, and `--set
        // also_eval=eval-nav,eval-hov`.
        (Some(V::Array(_)), V::String(s)) => Ok(V::Array(
            s.split(',')
                .map(str::trim)
                .filter(|t| !t.is_empty())
                .map(|t| V::String(t.to_string()))
                .collect(),
        )),
        (w, v) => {
            let want = match w {
                None | Some(V::Float(_)) => "a number",
                Some(V::Array(_)) => "a list of names",
                Some(V::Integer(_)) => "a whole number",
                Some(V::Boolean(_)) => "true or false",
                Some(V::String(_)) => "a name (string)",
                Some(_) => "another type",
            };
            Err(field_err(
                field,
                format!("expects {want}, got {got_kind} `{v}`"),
            ))
        }
    }
}

/// Parses a `--set` value: TOML syntax (`64`, `0.5`, `true`, `"x"`), else a bare string.
fn parse_value(raw: &str) -> toml::Value {
    let raw = raw.trim();
    toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()))
}

/// Splits `key=value`.
///
/// # Errors
/// [`ConfigError::BadOverride`] without `=`.
pub fn parse_override(s: &str) -> Result<(String, String), ConfigError> {
    let (k, v) = s
        .split_once('=')
        .ok_or_else(|| ConfigError::BadOverride(s.into()))?;
    Ok((k.trim().to_string(), v.trim().to_string()))
}

/// The text of preset `name`: a built-in one, or a TOML file at that path.
///
/// # Errors
/// [`ConfigError::UnknownPreset`] if it is neither.
pub fn preset_text(name: &str) -> Result<String, ConfigError> {
    if let Some((_, text)) = PRESETS.iter().find(|(n, _)| *n == name) {
        return Ok((*text).to_string());
    }
    std::fs::read_to_string(Path::new(name)).map_err(|e| ConfigError::UnknownPreset {
        name: name.into(),
        reason: e.to_string(),
    })
}

/// A preset's layers: its fields, `[envs.*]` and `[agents.*]` tables.
struct PresetLayers {
    base: toml::Table,
    envs: toml::Table,
    agents: toml::Table,
}

fn parse_preset(source: &str, text: &str) -> Result<PresetLayers, ConfigError> {
    let mut base: toml::Table = toml::from_str(text).map_err(|e| ConfigError::BadToml {
        origin: source.into(),
        message: e.to_string(),
    })?;
    let mut take = |key: &str| -> Result<toml::Table, ConfigError> {
        match base.remove(key) {
            None => Ok(toml::Table::new()),
            Some(toml::Value::Table(t)) => Ok(t),
            Some(_) => Err(ConfigError::BadToml {
                origin: source.into(),
                message: format!("`{key}` must be a table of tables"),
            }),
        }
    };
    let envs = take("envs")?;
    let agents = take("agents")?;
    for (k, _) in base.iter() {
        check_known(k, &format!("preset {source}"))?;
    }
    Ok(PresetLayers { base, envs, agents })
}

fn apply(dst: &mut toml::Table, layer: &toml::Table, source: &str) -> Result<(), ConfigError> {
    for (k, v) in layer {
        check_known(k, source)?;
        dst.insert(k.clone(), typed(k, v.clone())?);
    }
    Ok(())
}

fn sub_table<'a>(
    t: &'a toml::Table,
    key: &str,
    source: &str,
) -> Result<Option<&'a toml::Table>, ConfigError> {
    match t.get(key) {
        None => Ok(None),
        Some(toml::Value::Table(x)) => Ok(Some(x)),
        Some(_) => Err(ConfigError::BadToml {
            origin: source.into(),
            message: format!("`{key}` must be a table"),
        }),
    }
}

/// Builds and validates the config of preset `preset` (a built-in name or a
/// TOML file) with `overrides` (`(field, value)`, applied in order).
///
/// # Errors
/// [`ConfigError`] naming the preset or field at fault.
pub fn resolve(preset: &str, overrides: &[(String, String)]) -> Result<Config, ConfigError> {
    let layers = parse_preset(preset, &preset_text(preset)?)?;
    let mut table = defaults_table();
    apply(&mut table, &layers.base, &format!("preset {preset}"))?;
    let mut cli = toml::Table::new();
    for (k, v) in overrides {
        check_known(k, "the command line")?;
        cli.insert(k.clone(), typed(k, parse_value(v))?);
    }
    // The env and agent decide which preset tables apply.
    let pick = |key: &str| -> Option<String> {
        cli.get(key)
            .or_else(|| table.get(key))
            .and_then(|v| v.as_str().map(str::to_string))
    };
    let (env, agent) = (
        pick("env").unwrap_or_default(),
        pick("agent").unwrap_or_default(),
    );
    if let Some(t) = sub_table(&layers.envs, &env, preset)? {
        apply(&mut table, t, &format!("preset {preset} [envs.{env}]"))?;
    }
    if let Some(t) = sub_table(&layers.agents, &agent, preset)? {
        apply(&mut table, t, &format!("preset {preset} [agents.{agent}]"))?;
    }
    for (k, v) in cli {
        table.insert(k, v);
    }
    from_table(table)
}

/// A config from a complete table of fields (e.g. a run's `config.toml`), validated.
///
/// # Errors
/// [`ConfigError`] naming the field at fault.
pub fn from_table(table: toml::Table) -> Result<Config, ConfigError> {
    let mut checked = toml::Table::new();
    for (k, v) in table {
        check_known(&k, "the config")?;
        let v = typed(&k, v)?;
        checked.insert(k, v);
    }
    let table = checked;
    let cfg = Config::deserialize(toml::Value::Table(table)).map_err(|e| {
        // The only failures left are names (env, agent, ...); toml's message ends
        // with "in `field`", which becomes the error's field.
        let msg = e.to_string();
        let mut lines: Vec<&str> = msg.lines().filter(|l| !l.trim().is_empty()).collect();
        let field = lines
            .last()
            .and_then(|l| l.trim().strip_prefix("in `"))
            .and_then(|l| l.strip_suffix('`'))
            .map(str::to_string);
        if field.is_some() {
            lines.pop();
        }
        field_err(field.as_deref().unwrap_or("config"), lines.join(" "))
    })?;
    cfg.validate()?;
    Ok(cfg)
}

/// Reads a resolved config file (`config.toml` of a run folder).
///
/// # Errors
/// [`ConfigError`] for an unreadable or invalid file.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::BadToml {
        origin: path.display().to_string(),
        message: e.to_string(),
    })?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::BadToml {
        origin: path.display().to_string(),
        message: e.to_string(),
    })?;
    let mut full = defaults_table();
    full.extend(table);
    from_table(full)
}

/// Applies `overrides` to an existing config (e.g. when resuming), validated.
///
/// # Errors
/// [`ConfigError`] naming the field at fault.
pub fn with_overrides(cfg: &Config, overrides: &[(String, String)]) -> Result<Config, ConfigError> {
    let mut table = toml::Table::try_from(cfg).map_err(|e| field_err("config", e.to_string()))?;
    for (k, v) in overrides {
        check_known(k, "the command line")?;
        table.insert(k.clone(), typed(k, parse_value(v))?);
    }
    from_table(table)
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

    /// The entropy target of every head.
    pub fn target_entropy(&self) -> f64 {
        self.target_entropy
            .unwrap_or(-(self.env.action_dim() as f64))
    }

    /// Vector steps of the whole run.
    pub fn total_steps(&self) -> u64 {
        self.episodes as u64 * u64::from(sfcomp_core::env::EPISODE_STEPS)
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
            ("batch_size", self.batch_size, 1, 1 << 22),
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
            let ok = (if incl_lo { v >= lo } else { v > lo })
                && (if incl_hi { v <= hi } else { v < hi });
            if ok {
                Ok(())
            } else {
                let (l, h) = (
                    if incl_lo { "[" } else { "(" },
                    if incl_hi { "]" } else { ")" },
                );
                Err(field_err(
                    name,
                    format!("must be in {l}{lo}, {hi}{h}, got {v}"),
                ))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn set(k: &str, v: &str) -> (String, String) {
        (k.into(), v.into())
    }

    #[test]
    fn every_builtin_preset_resolves_for_every_agent_and_env() {
        for (p, _) in PRESETS {
            for agent in Agent::ALL {
                for env in EnvId::ALL {
                    let features = "regular";
                    let cfg = resolve(
                        p,
                        &[
                            set("agent", agent.name()),
                            set("env", env.name()),
                            set("features", features),
                        ],
                    )
                    .unwrap_or_else(|e| panic!("{p} {agent} {env}: {e}"));
                    assert_eq!(cfg.agent, agent);
                }
            }
        }
    }

    #[test]
    fn paper_preset_mirrors_the_published_configuration() {
        let dac = resolve("paper", &[set("agent", "dac")]).unwrap();
        assert_eq!(
            (dac.robots, dac.batch_size, dac.buffer_size),
            (1024, 4096, 2_000_000)
        );
        assert_eq!(
            (dac.lr_sf, dac.lr_policy, dac.lr_alpha),
            (0.009145, 0.001234, 3e-4)
        );
        assert_eq!((dac.episodes, dac.eval_every), (50, 2));
        let gpi = resolve("paper", &[set("agent", "sfgpi")]).unwrap();
        assert_eq!((gpi.lr_sf, gpi.lr_policy), (0.004976, 0.001527));
        let sac = resolve("paper", &[set("agent", "sac")]).unwrap();
        assert_eq!((sac.lr_sf, sac.lr_policy), (0.00818, 0.003568));
        assert_eq!(sac.target_action(), TargetAction::Sample);
        let ptr = resolve("paper", &[set("env", "pointer2d")]).unwrap();
        assert_eq!((ptr.episodes, ptr.eval_every), (100, 4));
    }

    #[test]
    fn overrides_apply_in_order_and_keep_types() {
        let c = resolve(
            "tiny",
            &[set("robots", "7"), set("gamma", "1"), set("robots", "9")],
        )
        .unwrap_err();
        assert!(c.to_string().contains("gamma"), "{c}");
        let c = resolve(
            "tiny",
            &[set("robots", "7"), set("gamma", "0.5"), set("robots", "9")],
        )
        .unwrap();
        assert_eq!((c.robots, c.gamma), (9, 0.5));
        let c = resolve("tiny", &[set("target_entropy", "-1")]).unwrap();
        assert_eq!(c.target_entropy(), -1.0);
        let back = load_str(&c.to_toml());
        assert_eq!(back, c);
    }

    fn load_str(s: &str) -> Config {
        let t: toml::Table = toml::from_str(s).unwrap();
        from_table(t).unwrap()
    }

    #[test]
    fn bad_input_names_the_problem() {
        let e = |o: &[(String, String)]| resolve("tiny", o).unwrap_err().to_string();
        let s = e(&[set("robotz", "3")]);
        assert!(
            s.contains("unknown field `robotz`") && s.contains("did you mean `robots`?"),
            "{s}"
        );
        assert!(e(&[set("robots", "many")])
            .contains("field `robots`: expects a whole number, got string"));
        assert!(e(&[set("robots", "-4")]).contains("field `robots`: must not be negative"));
        assert!(e(&[set("robots", "0")]).contains("field `robots`: must be between 1"));
        assert!(e(&[set("agent", "ppo")]).contains("field `agent`"));
        let s = e(&[set("env", "quadrotor")]);
        assert!(
            s.contains("field `env`") && s.contains("`quadrotor`") && s.contains("pointer2d"),
            "{s}"
        );
        let s = e(&[set("also_eval", "eval-nav,eval-hoover")]);
        assert!(
            s.contains("also_eval") && s.contains("`eval-hoover`") && s.contains("eval-hov"),
            "{s}"
        );
        assert!(e(&[set("also_eval", "3")]).contains("field `also_eval`: expects a list of names"));
        let s = e(&[set("env", "pointer2d"), set("features", "simple")]);
        assert!(
            s.contains("field `features`") && s.contains("has: regular"),
            "{s}"
        );
        let s = e(&[set("agent", "msf"), set("features", "simple")]);
        assert!(
            s.contains("field `train_task`") && s.contains("w != 0"),
            "{s}"
        );
        let s = e(&[
            set("agent", "msf"),
            set("features", "simple"),
            set("train_task", "single"),
        ]);
        assert!(
            s.contains("field `eval_task`") && s.contains("hover part"),
            "{s}"
        );
        assert!(e(&[set("target_entropy_bonus", "true")]).contains("target_action"));
        let s = resolve("nosuchpreset", &[]).unwrap_err().to_string();
        assert!(
            s.contains("unknown preset `nosuchpreset`") && s.contains("tiny, quick, paper"),
            "{s}"
        );
        assert!(parse_override("robots").is_err());
    }

    #[test]
    fn preset_files_are_checked_too() {
        let dir = std::env::temp_dir().join(format!("sfcomp-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("mine.toml");
        std::fs::write(&p, "robots = 3\n[agents.sac]\nlr_sf = 0.1\n").unwrap();
        let c = resolve(p.to_str().unwrap(), &[set("agent", "sac")]).unwrap();
        assert_eq!((c.robots, c.lr_sf), (3, 0.1));
        std::fs::write(&p, "robots = 3\n[agents.sac]\nlr_sff = 0.1\n").unwrap();
        let s = resolve(p.to_str().unwrap(), &[set("agent", "sac")])
            .unwrap_err()
            .to_string();
        assert!(
            s.contains("unknown field `lr_sff`") && s.contains("[agents.sac]"),
            "{s}"
        );
        std::fs::write(&p, "robots = [").unwrap();
        assert!(resolve(p.to_str().unwrap(), &[])
            .unwrap_err()
            .to_string()
            .contains("cannot read config"));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn field_docs_cover_every_field() {
        // Every serialised field plus the optional ones left out of the defaults.
        let mut fields: Vec<String> = defaults_table().keys().cloned().collect();
        fields.extend(["target_entropy".to_string(), "target_action".to_string()]);
        fields.sort();
        assert_eq!(field_names(), fields);
        for (name, doc) in FIELD_DOCS {
            assert!(doc.len() > 5, "{name}");
        }
        let docs = field_docs();
        for f in field_names() {
            assert!(
                docs.lines()
                    .any(|l| l.starts_with(&f) && l.len() > f.len() + 5),
                "{f}"
            );
        }
    }

    #[test]
    fn sac_bootstraps_with_a_sample_unless_told_otherwise() {
        let sac = Config {
            agent: Agent::Sac,
            ..Config::default()
        };
        assert_eq!(sac.target_action(), TargetAction::Sample);
        assert_eq!(Config::default().target_action(), TargetAction::Mean);
        // A user preset without [agents.sac] gets the method's value.
        let dir = std::env::temp_dir().join(format!("sfcomp-cfg-sac-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("nosac.toml");
        std::fs::write(&p, "robots = 3\n[agents.dac]\nlr_sf = 0.1\n").unwrap();
        let path = p.to_str().unwrap();
        let c = resolve(path, &[set("agent", "sac")]).unwrap();
        assert_eq!(c.target_action(), TargetAction::Sample);
        let c = resolve(path, &[set("agent", "dac")]).unwrap();
        assert_eq!(c.target_action(), TargetAction::Mean);
        let c = resolve(path, &[set("agent", "sac"), set("target_action", "mean")]).unwrap();
        assert_eq!(c.target_action(), TargetAction::Mean);
        assert_eq!(load_str(&c.to_toml()), c);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn also_eval_is_a_list_and_reads_old_comma_strings() {
        let c = resolve("tiny", &[set("also_eval", "[\"eval-nav\", \"eval-hov\"]")]).unwrap();
        assert_eq!(c.also_eval, vec![TaskName::EvalNav, TaskName::EvalHov]);
        assert!(c
            .to_toml()
            .contains("also_eval = [\"eval-nav\", \"eval-hov\"]"));
        let c2 = resolve("tiny", &[set("also_eval", "eval-nav, eval-hov")]).unwrap();
        assert_eq!(c2, c);
        // A run folder's config.toml from before the list.
        let mut t: toml::Table = toml::from_str(&Config::default().to_toml()).unwrap();
        t.insert("also_eval".into(), toml::Value::String("eval-nav".into()));
        assert_eq!(from_table(t).unwrap().also_eval, vec![TaskName::EvalNav]);
        let none = resolve("tiny", &[set("also_eval", "")]).unwrap();
        assert!(none.also_eval.is_empty());
    }
}
