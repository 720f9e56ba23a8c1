//! The input JSON of `sfcomp act`: observations and tasks, every number
//! checked to be finite and to fit an `f32`.

use super::{ActError, ActInput};
use serde_json::Value;

/// Parses the input JSON (see the module docs). Every number must be finite
/// and fit an `f32`; unknown keys are refused.
///
/// # Errors
/// Invalid JSON (with line and column; `NaN` / `Infinity` named as such),
/// missing or unknown keys, non-numbers, empty or ragged arrays.
pub fn parse_input(text: &str) -> Result<ActInput, ActError> {
    let Top(entries) = serde_json::from_str(text).map_err(|e| json_error(text, &e))?;
    let Some(entries) = entries else {
        return Err(ActError::Input(
            "expected an object {\"obs\": [[...], ...], \"w\": [[...], ...]}".into(),
        ));
    };
    if let Some((k, _)) = entries
        .iter()
        .find(|(k, _)| !matches!(k.as_str(), "obs" | "w"))
    {
        return Err(ActError::Input(format!(
            "unknown key {} (expected \"obs\" and \"w\")",
            quoted(k)
        )));
    }
    let mut obs = None;
    let mut w = None;
    for (k, v) in entries {
        let slot = if k == "obs" { &mut obs } else { &mut w };
        if slot.replace(v).is_some() {
            // serde_json's map keeps the last one: which one was meant is unknown.
            return Err(ActError::Input(format!(
                "key \"{k}\" is given twice (give it once)"
            )));
        }
    }
    let obs =
        obs.ok_or_else(|| ActError::Input("no \"obs\": expected \"obs\": [[...], ...]".into()))?;
    let obs = rows("obs", &obs)?;
    let w = w.map(|w| rows("w", &w)).transpose()?;
    Ok(ActInput { obs, w })
}

/// The top level of the input: an object's entries in order, duplicates
/// kept (`Value`'s map drops all but the last), or `None` for any other value.
struct Top(Option<Vec<(String, Value)>>);

impl<'de> serde::Deserialize<'de> for Top {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(TopVisitor)
    }
}

struct TopVisitor;

impl<'de> serde::de::Visitor<'de> for TopVisitor {
    type Value = Top;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Top, A::Error> {
        let mut entries = Vec::new();
        while let Some(entry) = map.next_entry::<String, Value>()? {
            entries.push(entry);
        }
        Ok(Top(Some(entries)))
    }

    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Top, A::Error> {
        while seq.next_element::<serde::de::IgnoredAny>()?.is_some() {}
        Ok(Top(None))
    }

    fn visit_bool<E>(self, _: bool) -> Result<Top, E> {
        Ok(Top(None))
    }

    fn visit_i64<E>(self, _: i64) -> Result<Top, E> {
        Ok(Top(None))
    }

    fn visit_u64<E>(self, _: u64) -> Result<Top, E> {
        Ok(Top(None))
    }

    fn visit_f64<E>(self, _: f64) -> Result<Top, E> {
        Ok(Top(None))
    }

    fn visit_str<E>(self, _: &str) -> Result<Top, E> {
        Ok(Top(None))
    }

    fn visit_unit<E>(self) -> Result<Top, E> {
        Ok(Top(None))
    }
}

/// Longest text of the input quoted whole in a message; a longer one is cut
/// so that a huge key still gives a readable error line.
const QUOTE_MAX: usize = 40;

/// `s` in double quotes, as [`crate::input::escaped`] shows it (cut after
/// [`QUOTE_MAX`] characters, then its size).
pub(super) fn quoted(s: &str) -> String {
    match crate::input::escaped(s, QUOTE_MAX) {
        (t, None) => format!("\"{t}\""),
        (t, Some(n)) => format!("\"{t}\" ({n} bytes)"),
    }
}

/// serde_json's message, naming a NaN / Infinity token where that is the cause.
fn json_error(text: &str, e: &serde_json::Error) -> ActError {
    let (line, col) = (e.line(), e.column());
    let at = text
        .lines()
        .nth(line.saturating_sub(1))
        .map(|l| {
            let start = l
                .char_indices()
                .nth(col.saturating_sub(1))
                .map_or(l.len(), |(i, _)| i);
            l[start..].trim_start_matches(['-', '+'])
        })
        .unwrap_or("");
    let lower = at.to_ascii_lowercase();
    if lower.starts_with("nan") || lower.starts_with("inf") {
        return ActError::Json(format!(
            "line {line} column {col}: NaN and infinities are not numbers in JSON, and observations and tasks must be finite"
        ));
    }
    ActError::Json(e.to_string())
}

/// A `[[number]]` (or a flat `[number]`, one row) as f32 rows.
pub(super) fn rows(key: &str, v: &Value) -> Result<Vec<Vec<f32>>, ActError> {
    let Value::Array(items) = v else {
        return Err(ActError::Input(format!(
            "\"{key}\" must be an array of arrays of numbers"
        )));
    };
    if items.is_empty() {
        return Err(ActError::Input(format!("\"{key}\" is empty")));
    }
    if !items.iter().any(Value::is_array) {
        return Ok(vec![numbers(key, None, items)?]);
    }
    items
        .iter()
        .enumerate()
        .map(|(i, row)| match row {
            Value::Array(xs) => numbers(key, Some(i), xs),
            other => Err(ActError::Input(format!(
                "{key}[{i}] is {}, expected an array of numbers",
                kind_of(other)
            ))),
        })
        .collect()
}

fn numbers(key: &str, row: Option<usize>, xs: &[Value]) -> Result<Vec<f32>, ActError> {
    let at = |j: usize| match row {
        Some(i) => format!("{key}[{i}][{j}]"),
        None => format!("{key}[{j}]"),
    };
    xs.iter()
        .enumerate()
        .map(|(j, x)| {
            let n = x.as_f64().ok_or_else(|| {
                ActError::Input(format!(
                    "{} is {}, expected a finite number",
                    at(j),
                    kind_of(x)
                ))
            })?;
            let f = n as f32;
            if !f.is_finite() {
                return Err(ActError::Input(format!(
                    "{} = {n:e} is not a finite f32",
                    at(j)
                )));
            }
            Ok(f)
        })
        .collect()
}

fn kind_of(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}
