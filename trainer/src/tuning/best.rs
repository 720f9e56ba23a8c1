//! best.toml: the best trial as a preset that `sfcomp train --preset FILE`
//! (and `sfcomp experiment --preset FILE`) accepts. It is the study's preset
//! with the trial's values (and the study's `--set` overrides) in the tuned
//! agent's `[agents.<agent>]` table, so that the other agents keep their
//! values and a second study can start from it (`--preset <dir>/best.toml`).

use super::{write_atomic, Spec, TuneError};
use crate::config;
use std::path::PathBuf;

/// Writes `<out>/best.toml` from `<out>/best.json` (the driver's report), and
/// checks that it resolves for the study's agent and env. Returns its path, or
/// `None` when no trial is complete.
///
/// # Errors
/// [`TuneError::Io`] for unreadable or unwritable files, [`TuneError::Config`]
/// if the preset would not resolve.
pub fn write_best_preset(spec: &Spec) -> Result<Option<PathBuf>, TuneError> {
    let json_path = spec.out.join("best.json");
    let text =
        std::fs::read_to_string(&json_path).map_err(|e| TuneError::Io(json_path.clone(), e))?;
    let summary: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| TuneError::Io(json_path.clone(), std::io::Error::other(e)))?;
    let best = &summary["best"];
    let Some(params) = best["params"].as_object() else {
        return Ok(None);
    };
    let mut table: toml::Table =
        toml::from_str(&config::preset_text(&spec.preset)?).map_err(|e| {
            config::ConfigError::BadToml {
                origin: spec.preset.clone(),
                message: e.to_string(),
            }
        })?;
    let agents = table
        .entry("agents")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let agent = agents
        .as_table_mut()
        .ok_or_else(|| config::ConfigError::BadToml {
            origin: spec.preset.clone(),
            message: "`agents` is not a table".into(),
        })?
        .entry(spec.agent.clone())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let agent = agent
        .as_table_mut()
        .ok_or_else(|| config::ConfigError::BadToml {
            origin: spec.preset.clone(),
            message: format!("`agents.{}` is not a table", spec.agent),
        })?;
    for s in &spec.sets {
        let (k, v) = config::parse_override(s)?;
        agent.insert(k, config::parse_value(&v));
    }
    for (k, v) in params {
        if let Some(v) = toml_of_json(v) {
            agent.insert(k.clone(), v);
        }
    }
    let header = format!(
        "# The best trial of study {study} (trial {number}, {objective} {value:.1}), tuned\n\
         # for agent {agent} on {env} from preset {preset}: the preset's fields, with\n\
         # the trial's values in [agents.{agent}].\n\
         #   sfcomp train --preset {path} --agent {agent} --env {env}\n\n",
        study = spec.study,
        number = best["number"],
        objective = "final eval return",
        value = best["value"].as_f64().unwrap_or(f64::NAN),
        agent = spec.agent,
        env = spec.env,
        preset = spec.preset,
        path = spec.out.join("best.toml").display(),
    );
    let body = toml::to_string(&table)
        .map_err(|e| TuneError::Io(spec.out.join("best.toml"), std::io::Error::other(e)))?;
    let path = spec.out.join("best.toml");
    let preset = format!("{header}{body}");
    // Refuse to leave a preset behind that `sfcomp train` would refuse.
    if preset.len() as u64 > crate::input::TOML_BYTES {
        return Err(TuneError::Io(
            path,
            std::io::Error::other(format!(
                "would be {} bytes, more than the {} a preset may have",
                preset.len(),
                crate::input::TOML_BYTES
            )),
        ));
    }
    config::resolve_text(
        &path.display().to_string(),
        &preset,
        &[
            ("agent".into(), spec.agent.clone()),
            ("env".into(), spec.env.clone()),
        ],
    )?;
    write_atomic(&path, &preset)?;
    Ok(Some(path))
}

fn toml_of_json(v: &serde_json::Value) -> Option<toml::Value> {
    use serde_json::Value as J;
    match v {
        J::Bool(b) => Some(toml::Value::Boolean(*b)),
        J::Number(n) => n
            .as_i64()
            .map(toml::Value::Integer)
            .or_else(|| n.as_f64().map(toml::Value::Float)),
        J::String(s) => Some(toml::Value::String(s.clone())),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::toml_of_json;

    /// Optuna's values reach best.toml through JSON: each must arrive as the
    /// same f64 (serde_json's default float parser can be one ulp off) and
    /// survive the TOML round trip that `sfcomp train --preset` makes.
    #[test]
    fn a_trial_value_keeps_every_bit_from_json_to_toml() {
        for text in [
            "0.0018367954511949779",
            "0.1",
            "3e-4",
            "1.2345678901234567e-5",
        ] {
            let want: f64 = text.parse().unwrap();
            let json: serde_json::Value = serde_json::from_str(text).unwrap();
            let Some(toml::Value::Float(got)) = toml_of_json(&json) else {
                panic!("{text}: not a float");
            };
            assert_eq!(got.to_bits(), want.to_bits(), "{text} from JSON");
            let mut table = toml::Table::new();
            table.insert("lr_sf".into(), toml::Value::Float(got));
            let back: toml::Table = toml::from_str(&toml::to_string(&table).unwrap()).unwrap();
            assert_eq!(
                back["lr_sf"].as_float().map(f64::to_bits),
                Some(want.to_bits()),
                "{text} through TOML"
            );
        }
    }
}
