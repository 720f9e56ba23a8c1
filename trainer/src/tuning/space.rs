//! The search space of `sfcomp tune`: a TOML file with one table per config
//! field, checked against the config before any trial runs (every endpoint and
//! every choice must be a value `sfcomp train` accepts).
//!
//! ```toml
//! [lr_sf]
//! low = 1e-4
//! high = 3e-2
//! log = true
//!
//! [batch_size]
//! choices = [128, 256, 512]
//! ```

use crate::config::{self, Config, ConfigError};
use serde::Serialize;
use thiserror::Error;

/// The built-in search space (`trainer/tune/space.toml`).
pub const DEFAULT_SPACE: &str = include_str!("../../tune/space.toml");

/// Fields that decide what a trial measures, not how it learns: never
/// searched (with the run's identity, [`crate::config::RUN_IDENTITY`]).
const FIXED: [&str; 6] = [
    "episodes",
    "eval_every",
    "eval_robots",
    "eval_seed",
    "threads",
    "save_buffer",
];

/// Why a search space is refused.
#[derive(Debug, Error)]
pub enum SpaceError {
    /// Not TOML.
    #[error("search space {origin}: {message}")]
    BadToml {
        /// The file (or `built-in`).
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// No parameter at all.
    #[error("search space {0} has no parameter (one table per config field, e.g. [lr_sf] low = 1e-4 high = 1e-2)")]
    Empty(String),
    /// A parameter that is no config field.
    #[error("search space {origin}: {source}")]
    Unknown {
        /// The file.
        origin: String,
        /// The config's refusal (it suggests the nearest field).
        source: Box<ConfigError>,
    },
    /// A field that decides what a trial measures.
    #[error("search space {origin}: `{name}` cannot be searched: it decides what a trial measures ({})", fixed_by(.name))]
    Fixed {
        /// The file.
        origin: String,
        /// The field.
        name: String,
    },
    /// A table that describes no range and no choice list.
    #[error("search space {origin}: [{name}] {message}")]
    Shape {
        /// The file.
        origin: String,
        /// The field.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// An endpoint or a choice the config refuses.
    #[error("search space {origin}: [{name}] value {value}: {source}")]
    Value {
        /// The file.
        origin: String,
        /// The field.
        name: String,
        /// The value.
        value: String,
        /// The config's refusal.
        source: Box<ConfigError>,
    },
}

/// Where a study fixes a field it does not search: the study's own flags for
/// its agent, robot and seed (a `--set` of them is refused), else `--set` or
/// the preset.
fn fixed_by(name: &str) -> String {
    if ["agent", "env", "seed"].contains(&name) {
        format!("give it with `sfcomp tune --{name}`")
    } else {
        "pass it with --set or --preset".into()
    }
}

/// How one parameter is sampled (Optuna's `suggest_float`, `suggest_int`,
/// `suggest_categorical`).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Sampled {
    /// A real range.
    Float {
        /// Lower end.
        low: f64,
        /// Upper end.
        high: f64,
        /// Sampled uniformly in `log`.
        log: bool,
        /// Grid step (none: continuous).
        step: Option<f64>,
    },
    /// A range of whole numbers.
    Int {
        /// Lower end.
        low: i64,
        /// Upper end.
        high: i64,
        /// Sampled uniformly in `log`.
        log: bool,
        /// Step (none: 1).
        step: Option<i64>,
    },
    /// One of a list.
    Categorical {
        /// The values (numbers, booleans or names).
        choices: Vec<serde_json::Value>,
    },
}

/// One searched config field.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Param {
    /// The config field.
    pub name: String,
    /// How it is sampled.
    #[serde(flatten)]
    pub sampled: Sampled,
}

/// The parameters of a search, sorted by name.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(transparent)]
pub struct SearchSpace {
    /// One per searched field.
    pub params: Vec<Param>,
}

impl SearchSpace {
    /// Parses `text` (from `origin`, for messages) and checks every value
    /// against `base`, the config every trial starts from.
    ///
    /// # Errors
    /// [`SpaceError`] naming the file, the field and the problem.
    pub fn parse(text: &str, origin: &str, base: &Config) -> Result<Self, SpaceError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| SpaceError::BadToml {
            origin: origin.into(),
            message: crate::input::clip_lines(&e.to_string(), crate::input::TOML_LINE_CHARS),
        })?;
        let defaults = toml::Table::try_from(base).unwrap_or_default();
        let mut params = Vec::new();
        for (name, spec) in &table {
            let shape = |message: String| SpaceError::Shape {
                origin: origin.into(),
                name: name.clone(),
                message,
            };
            if let Err(source) = config::check_field(name) {
                return Err(SpaceError::Unknown {
                    origin: origin.into(),
                    source: Box::new(source),
                });
            }
            if FIXED.contains(&name.as_str())
                || crate::config::RUN_IDENTITY.contains(&name.as_str())
            {
                return Err(SpaceError::Fixed {
                    origin: origin.into(),
                    name: name.clone(),
                });
            }
            let spec = spec.as_table().ok_or_else(|| {
                shape("must be a table: low = ..., high = ... or choices = [...]".into())
            })?;
            if let Some(k) = spec
                .keys()
                .find(|k| !["low", "high", "log", "step", "choices"].contains(&k.as_str()))
            {
                return Err(shape(format!(
                    "unknown key `{k}` (known: low, high, log, step, choices)"
                )));
            }
            let sampled = match (spec.get("choices"), spec.get("low"), spec.get("high")) {
                (Some(c), None, None) => {
                    let list = c
                        .as_array()
                        .filter(|a| !a.is_empty())
                        .ok_or_else(|| shape("`choices` must be a non-empty list".into()))?;
                    if spec.contains_key("log") || spec.contains_key("step") {
                        return Err(shape(
                            "`log` and `step` go with a range, not `choices`".into(),
                        ));
                    }
                    let choices = list
                        .iter()
                        .map(|v| {
                            json_of(v).ok_or_else(|| {
                                shape(format!("choice {v} is not a number, true/false or a name"))
                            })
                        })
                        .collect::<Result<Vec<_>, _>>()?;
                    Sampled::Categorical { choices }
                }
                (None, Some(lo), Some(hi)) => {
                    let log = match spec.get("log") {
                        None => false,
                        Some(toml::Value::Boolean(b)) => *b,
                        Some(v) => {
                            return Err(shape(format!("`log` must be true or false, got {v}")))
                        }
                    };
                    let whole = matches!(defaults.get(name), Some(toml::Value::Integer(_)));
                    range(lo, hi, log, spec.get("step"), whole).map_err(shape)?
                }
                // Each message says what the table has and what it lacks.
                (Some(_), _, _) => return Err(shape(
                    "has `choices` and a range's `low` or `high`: give a range or a list, not both"
                        .into(),
                )),
                (None, low, high) if low.is_some() != high.is_some() => {
                    let (has, lacks) = if low.is_some() {
                        ("low", "high")
                    } else {
                        ("high", "low")
                    };
                    return Err(shape(format!(
                        "has `{has}` but no `{lacks}`: a range needs both (or give `choices`, a list)"
                    )));
                }
                (None, _, _) => {
                    return Err(shape(
                        "needs `low` and `high` (a range) or `choices` (a list)".into(),
                    ))
                }
            };
            let param = Param {
                name: name.clone(),
                sampled,
            };
            for value in param.probes() {
                config::with_overrides(base, &[(name.clone(), value.clone())]).map_err(
                    |source| SpaceError::Value {
                        origin: origin.into(),
                        name: name.clone(),
                        value,
                        source: Box::new(source),
                    },
                )?;
            }
            params.push(param);
        }
        if params.is_empty() {
            return Err(SpaceError::Empty(origin.into()));
        }
        Ok(Self { params })
    }
}

impl Param {
    /// The values a check must try: both ends of a range, every choice (as
    /// `--set` text).
    fn probes(&self) -> Vec<String> {
        match &self.sampled {
            Sampled::Float { low, high, .. } => vec![format!("{low:?}"), format!("{high:?}")],
            Sampled::Int { low, high, .. } => vec![low.to_string(), high.to_string()],
            Sampled::Categorical { choices } => choices.iter().map(ToString::to_string).collect(),
        }
    }
}

fn json_of(v: &toml::Value) -> Option<serde_json::Value> {
    match v {
        toml::Value::Integer(i) => Some((*i).into()),
        toml::Value::Float(f) if f.is_finite() => Some((*f).into()),
        toml::Value::Boolean(b) => Some((*b).into()),
        toml::Value::String(s) => Some(s.clone().into()),
        _ => None,
    }
}

fn range(
    lo: &toml::Value,
    hi: &toml::Value,
    log: bool,
    step: Option<&toml::Value>,
    whole: bool,
) -> Result<Sampled, String> {
    use toml::Value as V;
    let sampled = match (lo, hi, step) {
        (V::Integer(l), V::Integer(h), None | Some(V::Integer(_))) if whole => Sampled::Int {
            low: *l,
            high: *h,
            log,
            step: step.and_then(V::as_integer),
        },
        _ if whole => {
            return Err("is a whole-number field: `low`, `high` and `step` must be integers".into())
        }
        _ => {
            let num = |v: &V, what: &str| match v {
                V::Float(f) if f.is_finite() => Ok(*f),
                V::Integer(i) => Ok(*i as f64),
                _ => Err(format!("`{what}` must be a number, got {v}")),
            };
            let step = step.map(|s| num(s, "step")).transpose()?;
            Sampled::Float {
                low: num(lo, "low")?,
                high: num(hi, "high")?,
                log,
                step,
            }
        }
    };
    let (low, high, step) = match &sampled {
        Sampled::Float {
            low, high, step, ..
        } => (*low, *high, *step),
        Sampled::Int {
            low, high, step, ..
        } => (*low as f64, *high as f64, step.map(|s| s as f64)),
        Sampled::Categorical { .. } => unreachable!("a range is no choice list"),
    };
    if low >= high {
        return Err(format!("`low` ({low}) must be below `high` ({high})"));
    }
    if log && low <= 0.0 {
        return Err(format!("`log = true` needs `low` above 0, got {low}"));
    }
    if let Some(s) = step {
        if s <= 0.0 {
            return Err(format!("`step` must be above 0, got {s}"));
        }
        if log {
            return Err("`step` and `log = true` do not go together".into());
        }
        // Optuna's grid of a float range is computed in decimal arithmetic,
        // which fails past its precision (a step of 1e-300 failed every trial).
        if (high - low) / s > MAX_STEPS {
            return Err(format!(
                "`step` ({s}) cuts the range from `low` ({low}) to `high` ({high}) into more than {MAX_STEPS:e} steps: leave `step` out for a continuous range"
            ));
        }
        // Optuna samples low, low + step, ... up to high, and where the steps
        // do not reach high it shrinks the range with a warning: the search
        // would not be the one the file asks for.
        let fits = match &sampled {
            Sampled::Int {
                low,
                high,
                step: Some(s),
                ..
            } => (high - low) % s == 0,
            // Decimal steps are not exact in binary (0.3 / 0.1 is 2.9999999999999996).
            _ => {
                // At least one step: a step past the range rounds to 0 steps,
                // and Optuna would search `low` alone.
                let n = (high - low) / s;
                n.round() >= 1.0 && (n - n.round()).abs() <= 1e-9 * n.max(1.0)
            }
        };
        if !fits {
            return Err(format!(
                "`step` ({s}) does not divide the range from `low` ({low}) to `high` ({high}): \
                 high - low must be a whole number of steps"
            ));
        }
    }
    Ok(sampled)
}

/// The most grid points a range with a `step` has.
const MAX_STEPS: f64 = 1e9;

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> Config {
        config::resolve("tiny", &[]).unwrap()
    }

    fn err(text: &str) -> String {
        SearchSpace::parse(text, "s.toml", &base())
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn the_default_space_parses_with_every_kind() {
        let s = SearchSpace::parse(DEFAULT_SPACE, "built-in", &base()).unwrap();
        let names: Vec<&str> = s.params.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "batch_size",
                "dropout",
                "entropy_tuning",
                "lr_alpha",
                "lr_policy",
                "lr_sf",
                "policy_activation",
                "policy_layer_norm",
                "prioritized_replay",
                "sf_activation",
                "sf_layer_norm",
                "target_entropy",
                "tau"
            ]
        );
        assert!(matches!(
            s.params[5].sampled,
            Sampled::Float { log: true, .. }
        ));
        assert!(matches!(s.params[0].sampled, Sampled::Categorical { .. }));
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json[5]["kind"], "float");
        assert_eq!(json[5]["low"], 1e-4);
        assert_eq!(json[2]["choices"], serde_json::json!([true, false]));
        assert_eq!(
            json[9]["choices"],
            serde_json::json!(["relu", "silu", "tanh", "selu"])
        );
    }

    #[test]
    fn whole_number_fields_get_integer_ranges() {
        let s = SearchSpace::parse(
            "[batch_size]\nlow = 64\nhigh = 512\nstep = 64",
            "s",
            &base(),
        )
        .unwrap();
        assert_eq!(
            s.params[0].sampled,
            Sampled::Int {
                low: 64,
                high: 512,
                log: false,
                step: Some(64)
            }
        );
        assert!(err("[batch_size]\nlow = 64.5\nhigh = 512").contains("whole-number field"));
    }

    #[test]
    fn a_step_must_divide_the_range() {
        let m = err("[batch_size]\nlow = 128\nhigh = 256\nstep = 1000");
        assert!(
            m.contains("[batch_size] `step` (1000) does not divide the range from `low` (128) to `high` (256)"),
            "{m}"
        );
        assert!(err("[batch_size]\nlow = 64\nhigh = 500\nstep = 64").contains("does not divide"));
        // A step far past the range is no step of it.
        let m = err("[tau]\nlow = 0.001\nhigh = 0.01\nstep = 1e300");
        assert!(m.contains("does not divide"), "{m}");
        // Too fine a grid for Optuna's decimal arithmetic.
        let m = err("[tau]\nlow = 0.01\nhigh = 0.1\nstep = 1e-300");
        assert!(m.contains("more than 1e9 steps"), "{m}");
        let m = err("[tau]\nlow = 0.01\nhigh = 0.1\nstep = 0.04");
        assert!(
            m.contains("[tau] `step` (0.04)") && m.contains("does not divide"),
            "{m}"
        );
        // Decimal steps that divide the range, though not exactly in binary.
        for ok in [
            "[dropout]\nlow = 0.0\nhigh = 0.3\nstep = 0.1",
            "[tau]\nlow = 0.01\nhigh = 0.05\nstep = 0.01",
            "[target_entropy]\nlow = -4.0\nhigh = 0.0\nstep = 0.5",
        ] {
            SearchSpace::parse(ok, "s", &base()).unwrap();
        }
    }

    #[test]
    fn bad_spaces_name_the_field_and_the_problem() {
        assert!(err("[lr_sff]\nlow = 1e-4\nhigh = 1e-2").contains("unknown field `lr_sff`"));
        assert!(err("[lr_sff]\nlow = 1e-4\nhigh = 1e-2").contains("lr_sf"));
        let m = err("[seed]\nchoices = [1, 2]");
        assert!(
            m.contains("`seed` cannot be searched") && m.contains("`sfcomp tune --seed`"),
            "{m}"
        );
        assert!(err("[tau]\nlow = 0.1\nhigh = 0.01").contains("must be below `high`"));
        assert!(err("[tau]\nlow = 0.0\nhigh = 0.1\nlog = true").contains("needs `low` above 0"));
        assert!(err("[tau]\nlow = 0.01").contains("has `low` but no `high`"));
        assert!(err("[tau]\nhigh = 0.01").contains("has `high` but no `low`"));
        assert!(err("[tau]\nlog = true").contains("needs `low` and `high`"));
        assert!(err("[tau]\nlow = 0.01\nhigh = 0.1\nchoices = [0.1]").contains("not both"));
        assert!(err("[tau]\nlow = 0.01\nhigh = 0.1\nlg = true").contains("unknown key `lg`"));
        assert!(err("[batch_size]\nchoices = []").contains("non-empty list"));
        // The config's own checks reach the endpoints and the choices.
        assert!(err("[batch_size]\nchoices = [0, 64]").contains("[batch_size] value 0"));
        assert!(err("[entropy_tuning]\nchoices = [1, 2]").contains("true or false"));
        assert!(err("[sf_activation]\nchoices = [\"relu\", \"gelu\"]").contains("gelu"));
        assert!(err("tau = 3").contains("must be a table"));
        assert!(err("").contains("has no parameter"));
        assert!(err("[tau\n").contains("search space s.toml"));
    }
}
