//! Why a config could not be built.

use super::PRESETS;
use thiserror::Error;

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
    /// A preset table `[envs.<name>]` or `[agents.<name>]` for a robot or agent
    /// that does not exist: its fields would never apply.
    #[error(
        "unknown {kind} `{name}` in preset {origin}: its table [{kind}s.{name}] would never apply{}",
        table_hint(kind, name)
    )]
    UnknownTable {
        /// `env` or `agent`.
        kind: &'static str,
        /// The table's name.
        name: String,
        /// The preset.
        origin: String,
    },
    /// A config file whose fields do not make a config (the file named).
    #[error("{path}: {source}")]
    InFile {
        /// The file.
        path: String,
        /// What is wrong in it.
        source: Box<ConfigError>,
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

pub(super) fn field_err(field: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::Field {
        field: field.into(),
        message: message.into(),
    }
}

/// The names a preset table of `kind` (`env`, `agent`) may have.
pub(super) fn table_names(kind: &str) -> Vec<&'static str> {
    match kind {
        "env" => sfcomp_core::task::EnvId::ALL.map(|e| e.name()).to_vec(),
        _ => super::Agent::ALL.map(super::Agent::name).to_vec(),
    }
}

/// The name of `known` nearest to `name` (edit distance), if it is at most
/// `max` edits away: the `did you mean` of the config's messages.
pub(super) fn nearest<'a>(
    name: &str,
    known: impl IntoIterator<Item = &'a str>,
    max: usize,
) -> Option<&'a str> {
    known
        .into_iter()
        .map(|n| (strsim::levenshtein(name, n), n))
        .filter(|(d, _)| *d <= max)
        .min()
        .map(|(_, n)| n)
}

/// The valid names of a preset table's `kind` and the nearest to `name`:
/// ` (the envs are ...; did you mean `x`?)`.
fn table_hint(kind: &str, name: &str) -> String {
    let known = table_names(kind);
    // A third of the name's letters at most: `foo` is no typo of `dac`.
    let near = nearest(name, known.iter().copied(), (name.len() / 3).max(1))
        .map(|n| format!("; did you mean `{n}`?"))
        .unwrap_or_default();
    format!(" (the {kind}s are {}{near})", known.join(", "))
}
