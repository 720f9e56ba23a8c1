//! Building a [`Config`] from its layers: defaults, a preset (its top-level
//! fields, then `[envs.<env>]`, then `[agents.<agent>]`), then overrides; every
//! value checked against the field's type, every field name against the known ones.

use super::error::{nearest, table_names};
use super::{field_err, Config, ConfigError, FIELD_DOCS, PRESETS};
use serde::Deserialize;
use std::path::Path;

/// The fields of [`Config`] with their default values, as a TOML table.
pub(super) fn defaults_table() -> toml::Table {
    toml::Table::try_from(Config::default()).unwrap_or_default()
}

fn check_known(field: &str, source: &str) -> Result<(), ConfigError> {
    if FIELD_DOCS.iter().any(|(n, _)| *n == field) {
        return Ok(());
    }
    let suggestion = nearest(field, FIELD_DOCS.iter().map(|(n, _)| *n), 3).map(str::to_string);
    Err(ConfigError::UnknownField {
        field: field.into(),
        origin: source.into(),
        suggestion,
    })
}

/// Whether `field` is a config field.
///
/// # Errors
/// [`ConfigError::UnknownField`], with the nearest field's name if one is close.
pub fn check_field(field: &str) -> Result<(), ConfigError> {
    check_known(field, "the search space")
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
        // A whole number past TOML's (an i64) arrives as a string: say so.
        // A number past f64 (`1e400`) arrives as a string too.
        (Some(V::Float(_)), V::String(s))
            if s.contains(|c: char| c.is_ascii_digit())
                && s.parse::<f64>().is_ok_and(f64::is_infinite) =>
        {
            Err(field_err(
                field,
                format!(
                    "must be a finite number, got {} (past the largest f64)",
                    crate::input::shown(&s, 40)
                ),
            ))
        }
        // (A quoted `"5"` is a string, refused below as such.)
        (Some(V::Integer(_)), V::String(s))
            if is_integer_literal(&s) && s.replace('_', "").parse::<i64>().is_err() =>
        {
            let bound = if s.starts_with('-') {
                "must not be negative".to_string()
            } else {
                format!("must be at most {}", i64::MAX)
            };
            Err(field_err(
                field,
                format!("{bound}, got {}", crate::input::shown(&s, 40)),
            ))
        }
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

/// Whether `s` is a whole number as written (sign, digits, `_`), whatever its size.
fn is_integer_literal(s: &str) -> bool {
    let digits = s.strip_prefix(['+', '-']).unwrap_or(s);
    digits.starts_with(|c: char| c.is_ascii_digit())
        && digits.chars().all(|c| c.is_ascii_digit() || c == '_')
}

/// Parses a `--set` value: TOML syntax (`64`, `0.5`, `true`, `"x"`), else a bare string.
pub(crate) fn parse_value(raw: &str) -> toml::Value {
    let raw = raw.trim();
    toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()))
}

/// Splits `key=value`.
///
/// # Errors
/// [`ConfigError::BadOverride`] without `=`, or with no key before it.
pub fn parse_override(s: &str) -> Result<(String, String), ConfigError> {
    let (k, v) = s
        .split_once('=')
        .filter(|(k, _)| !k.trim().is_empty())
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
    crate::input::read_text(Path::new(name), crate::input::TOML_BYTES).map_err(|e| {
        ConfigError::UnknownPreset {
            name: name.into(),
            reason: e.to_string(),
        }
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
        message: crate::input::clip_lines(&e.to_string(), crate::input::TOML_LINE_CHARS),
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
    check_tables(&envs, "env", source)?;
    check_tables(&agents, "agent", source)?;
    for (k, _) in base.iter() {
        check_known(k, &format!("preset {source}"))?;
    }
    Ok(PresetLayers { base, envs, agents })
}

/// Every table of `tables` is named after one of `known` (a typo such as
/// `[envs.pointmas2d]` would otherwise drop its fields without a word), and
/// none sets `env` or `agent`: those choose which tables apply, so a table
/// that changed them would apply the old choice's table and skip the new one's.
fn check_tables(tables: &toml::Table, kind: &'static str, source: &str) -> Result<(), ConfigError> {
    let known = table_names(kind);
    if let Some(name) = tables.keys().find(|k| !known.contains(&k.as_str())) {
        return Err(ConfigError::UnknownTable {
            kind,
            name: name.clone(),
            origin: source.into(),
        });
    }
    for (name, t) in tables {
        let Some(t) = t.as_table() else { continue };
        if let Some(key) = ["env", "agent"].into_iter().find(|k| t.contains_key(*k)) {
            return Err(ConfigError::BadToml {
                origin: source.into(),
                message: format!(
                    "[{kind}s.{name}] sets `{key}`, which chooses the tables that apply: \
                     set it at the top of the preset or on the command line"
                ),
            });
        }
    }
    Ok(())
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
    resolve_text(preset, &preset_text(preset)?, overrides)
}

/// [`resolve`] of a preset's text, named `preset` in errors: a preset checked
/// before it is written.
///
/// # Errors
/// [`ConfigError`] naming the preset or field at fault.
pub fn resolve_text(
    preset: &str,
    text: &str,
    overrides: &[(String, String)],
) -> Result<Config, ConfigError> {
    let layers = parse_preset(preset, text)?;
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
    let text = crate::input::read_text(path, crate::input::TOML_BYTES).map_err(|e| {
        ConfigError::BadToml {
            origin: path.display().to_string(),
            message: e.to_string(),
        }
    })?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::BadToml {
        origin: path.display().to_string(),
        message: crate::input::clip_lines(&e.to_string(), crate::input::TOML_LINE_CHARS),
    })?;
    let mut full = defaults_table();
    full.extend(table);
    from_table(full).map_err(|e| ConfigError::InFile {
        path: path.display().to_string(),
        source: Box::new(e),
    })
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
