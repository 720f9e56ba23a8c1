//! Training configuration: one flat struct, every field documented where it is
//! declared, resolved from layers:
//!
//! ```text
//! Config::default()                     (the published hyper-parameters, see below)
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
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use sfcomp_core::compose::{msf_gating, Rule};
use sfcomp_core::task::{feature_dim, EnvId, FeatureSet, Mixture, Preset, Task, Weights};
use std::fmt;
use std::path::Path;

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

/// A robot by name in a config (`pointmass2d`, `pointer2d`, `pointmass3d`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EnvName(pub EnvId);

/// A feature set by name in a config (`simple`, `regular`, `augment`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FeatureName(pub FeatureSet);

impl Serialize for EnvName {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.0.name())
    }
}

impl<'de> Deserialize<'de> for EnvName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        EnvId::from_name(&s).map(EnvName).ok_or_else(|| {
            serde::de::Error::custom(format!(
                "unknown env `{s}` (expected one of: {})",
                EnvId::ALL.map(|e| e.name()).join(", ")
            ))
        })
    }
}

impl Serialize for FeatureName {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.0.name())
    }
}

impl<'de> Deserialize<'de> for FeatureName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        FeatureSet::from_name(&s).map(FeatureName).ok_or_else(|| {
            serde::de::Error::custom(format!(
                "unknown feature set `{s}` (expected one of: {})",
                FeatureSet::ALL.map(|f| f.name()).join(", ")
            ))
        })
    }
}

/// Everything a training run needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Robot: `pointmass2d`, `pointer2d` or `pointmass3d`.
    pub env: EnvName,
    /// Agent: `sac` (baseline) or a composition agent `sfgpi`, `msf`, `sfcpi`, `dac`, `dacgpi`.
    pub agent: Agent,
    /// Feature set of `phi`: `simple`, `regular` or `augment` (the pointer has only `regular`).
    pub features: FeatureName,
    /// Task trained on (rewards of SAC; weights the composite explores with): `train` or `single`
    /// (or `eval-nav`, `eval-hov`, `mixture`).
    pub train_task: TaskName,
    /// Task evaluated on: `mixture` (transfer experiments), `train`, `single`, `eval-nav`, `eval-hov`.
    pub eval_task: TaskName,
    /// Further tasks evaluated at every evaluation, comma-separated (e.g. `eval-nav`; empty: none);
    /// their returns go to `eval_also` in metrics.jsonl.
    pub also_eval: String,
    /// Seed of the networks, the robots and all training noise.
    pub seed: u64,
    /// Robots stepped together.
    pub robots: usize,
    /// Training length in episodes of 500 vector steps (robot-steps = episodes x 500 x robots).
    pub episodes: usize,
    /// Evaluate and checkpoint every this many episodes (0: only at the start and the end).
    pub eval_every: usize,
    /// Freshly reset robots per evaluation (each runs one 500-step episode).
    pub eval_robots: usize,
    /// Seed of the evaluation robots: the same start states at every evaluation.
    pub eval_seed: u64,
    /// Mini-batch size of each update.
    pub batch_size: usize,
    /// Replay buffer capacity (transitions).
    pub buffer_size: usize,
    /// Learner updates per vector step (once warm-up is over).
    pub updates_per_step: usize,
    /// Robot-steps of uniform random actions at the start; learning starts after them.
    pub warmup: usize,
    /// Discount factor.
    pub gamma: f64,
    /// Polyak rate of the target SF (Q) networks, applied after every update.
    pub tau: f64,
    /// Adam learning rate of the SF networks (SAC: the Q networks).
    pub lr_sf: f64,
    /// Adam learning rate of the policy.
    pub lr_policy: f64,
    /// Adam learning rate of the per-head log temperatures.
    pub lr_alpha: f64,
    /// Adam beta1 (all optimisers).
    pub adam_beta1: f64,
    /// Adam beta2 (all optimisers).
    pub adam_beta2: f64,
    /// Adam epsilon (all optimisers).
    pub adam_eps: f64,
    /// Initial `log alpha` of every head.
    pub init_log_alpha: f64,
    /// Entropy target of every head; leave out for `-A` (minus the action size).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_entropy: Option<f64>,
    /// Bootstrap action of the SF target: `mean` (reference composition agents) or `sample`
    /// (the paper's Upsilon; the reference's SAC).
    pub target_action: TargetAction,
    /// Subtract `alpha log pi` in the target (soft target); needs `target_action = "sample"`.
    pub target_entropy_bonus: bool,
    /// Dropout after each hidden Linear of the SF networks (0 = off; the paper's UTD trick).
    pub dropout: f64,
    /// Reference-compatible composition (`softmax(g / n)` gating, `1 / sigma` weighting).
    pub reference_compat: bool,
    /// Vector steps between weight copies from the learner to the rollout composers.
    pub sync_every: usize,
    /// Worker threads (0: one per core).
    pub threads: usize,
    /// Save the replay buffer with each checkpoint, so that a resumed run keeps its data.
    pub save_buffer: bool,
}

impl Default for Config {
    /// The reference's DAC configuration on Pointmass2D (`spec/method.md` section 5),
    /// at a small size: the `paper` preset sets the published sizes.
    fn default() -> Self {
        Self {
            env: EnvName(EnvId::Pointmass2d),
            agent: Agent::Dacgpi,
            features: FeatureName(FeatureSet::Regular),
            train_task: TaskName::Train,
            eval_task: TaskName::Mixture,
            also_eval: String::new(),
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
            target_action: TargetAction::Mean,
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
#[derive(Clone, Debug, PartialEq)]
pub enum ConfigError {
    /// Neither a built-in preset nor a readable file.
    UnknownPreset {
        /// What was asked for.
        name: String,
        /// Why the file could not be read, if it looked like a path.
        reason: String,
    },
    /// The preset (or config file) is not valid TOML, or not a table of fields.
    BadToml {
        /// Which preset / file.
        source: String,
        /// The parser's message.
        message: String,
    },
    /// A field that does not exist.
    UnknownField {
        /// The field.
        field: String,
        /// Where it came from (`--set`, a preset, a table).
        source: String,
        /// The closest known field, if any.
        suggestion: Option<String>,
    },
    /// A `--set` argument without `=`.
    BadOverride(String),
    /// A field of the wrong type or with an unusable value.
    Field {
        /// The field.
        field: String,
        /// What is wrong.
        message: String,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::UnknownPreset { name, reason } => {
                write!(
                    f,
                    "unknown preset `{name}`: not one of {} and not a readable TOML file ({reason})",
                    PRESETS.map(|p| p.0).join(", ")
                )
            }
            ConfigError::BadToml { source, message } => {
                write!(f, "cannot read config `{source}`: {}", message.trim_end())
            }
            ConfigError::UnknownField {
                field,
                source,
                suggestion,
            } => {
                write!(f, "unknown field `{field}` (in {source})")?;
                if let Some(s) = suggestion {
                    write!(f, "; did you mean `{s}`?")?;
                }
                write!(f, " (`sfcomp train --help-config` lists the fields)")
            }
            ConfigError::BadOverride(s) => {
                write!(f, "override `{s}` is not of the form key=value")
            }
            ConfigError::Field { field, message } => write!(f, "field `{field}`: {message}"),
        }
    }
}

impl std::error::Error for ConfigError {}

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

/// Names of every field of [`Config`].
pub fn field_names() -> Vec<String> {
    let mut names: Vec<String> = defaults_table().keys().cloned().collect();
    names.push("target_entropy".into());
    names.sort();
    names
}

/// The field docs, one `name: doc` line each, parsed from this file's declarations.
pub fn field_docs() -> String {
    let src = include_str!("config.rs");
    let body = src
        .split("pub struct Config {")
        .nth(1)
        .and_then(|s| s.split("\n}\n").next())
        .unwrap_or("");
    let mut out = String::new();
    let mut doc = String::new();
    for line in body.lines() {
        let t = line.trim();
        if let Some(d) = t.strip_prefix("///") {
            if !doc.is_empty() {
                doc.push(' ');
            }
            doc.push_str(d.trim());
        } else if let Some(rest) = t.strip_prefix("pub ") {
            let name = rest.split(':').next().unwrap_or("").trim();
            out.push_str(&format!("{name:<22} {doc}\n"));
            doc.clear();
        }
    }
    out
}

fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1];
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != *cb);
            cur.push(sub.min(prev[j + 1] + 1).min(cur[j] + 1));
        }
        prev = cur;
    }
    prev[b.len()]
}

fn check_known(field: &str, source: &str) -> Result<(), ConfigError> {
    let names = field_names();
    if names.iter().any(|n| n == field) {
        return Ok(());
    }
    let suggestion = names
        .iter()
        .map(|n| (edit_distance(field, n), n))
        .filter(|(d, _)| *d <= 3)
        .min()
        .map(|(_, n)| n.clone());
    Err(ConfigError::UnknownField {
        field: field.into(),
        source: source.into(),
        suggestion,
    })
}

/// Checks `value` against the type of field `field` (from the defaults) and
/// returns it in that type (an integer where a float is expected becomes a float).
fn typed(field: &str, value: toml::Value) -> Result<toml::Value, ConfigError> {
    use toml::Value as V;
    let defaults = defaults_table();
    let want = defaults.get(field);
    let got_kind = value.type_str();
    match (want, value) {
        // Optional float (target_entropy): absent from the defaults.
        (None, V::Float(x)) => Ok(V::Float(x)),
        (None, V::Integer(i)) => Ok(V::Float(i as f64)),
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
        (w, v) => {
            let want = match w {
                None | Some(V::Float(_)) => "a number",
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
        source: source.into(),
        message: e.to_string(),
    })?;
    let mut take = |key: &str| -> Result<toml::Table, ConfigError> {
        match base.remove(key) {
            None => Ok(toml::Table::new()),
            Some(toml::Value::Table(t)) => Ok(t),
            Some(_) => Err(ConfigError::BadToml {
                source: source.into(),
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
            source: source.into(),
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
    for (k, v) in &table {
        check_known(k, "the config")?;
        typed(k, v.clone())?;
    }
    let cfg = Config::deserialize(toml::Value::Table(table.clone())).map_err(|e| {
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
        source: path.display().to_string(),
        message: e.to_string(),
    })?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::BadToml {
        source: path.display().to_string(),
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
        feature_dim(self.env.0, self.features.0).unwrap_or(0)
    }

    /// The entropy target of every head.
    pub fn target_entropy(&self) -> f64 {
        self.target_entropy
            .unwrap_or(-(self.env.0.action_dim() as f64))
    }

    /// Vector steps of the whole run.
    pub fn total_steps(&self) -> u64 {
        self.episodes as u64 * u64::from(sfcomp_core::env::EPISODE_STEPS)
    }

    /// The tasks of `also_eval`, in order.
    ///
    /// # Errors
    /// [`ConfigError::Field`] naming an unknown task.
    pub fn also_eval_tasks(&self) -> Result<Vec<TaskName>, ConfigError> {
        self.also_eval
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| {
                TaskName::from_name(s).ok_or_else(|| {
                    field_err(
                        "also_eval",
                        format!(
                            "unknown task `{s}` (expected a comma-separated list of: {})",
                            TaskName::ALL.map(TaskName::name).join(", ")
                        ),
                    )
                })
            })
            .collect()
    }

    /// Checks ranges and combinations; each error names its field.
    ///
    /// # Errors
    /// [`ConfigError::Field`].
    pub fn validate(&self) -> Result<(), ConfigError> {
        let (env, features) = (self.env.0, self.features.0);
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
                    "is {} but the run has only {} episodes",
                    self.eval_every, self.episodes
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
        if self.target_entropy_bonus && self.target_action != TargetAction::Sample {
            return Err(field_err(
                "target_entropy_bonus",
                "the entropy bonus needs a sampled bootstrap action: set target_action = \"sample\"",
            ));
        }
        let also = self.also_eval_tasks()?;
        for t in &also {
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
        assert_eq!(sac.target_action, TargetAction::Sample);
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
        assert!(e(&[set("env", "quadrotor")]).contains("unknown env `quadrotor`"));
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
        let docs = field_docs();
        for f in field_names() {
            assert!(
                docs.lines()
                    .any(|l| l.starts_with(&f) && l.len() > f.len() + 5),
                "{f}"
            );
        }
    }
}
