//! `--task` strings (and schedule entries) to on-board tasks, for a loaded model.
//!
//! | text | task |
//! | --- | --- |
//! | `mixture` | the blob's `eval_nav` while the goal is farther than `switch_distance` (3 m), else `eval_hov` |
//! | `nav` | the blob's `eval_nav` |
//! | `hov` | the blob's `eval_hov` |
//! | `train` | the blob's training task |
//! | `single` | the single-task experiments' task (core preset) |
//! | `w=v1,...,vD` | explicit weights, D = the model's feature dimension |

use sfcomp_core::compose::{msf_gating, Rule};
use sfcomp_core::nets::ModelInfo;
use sfcomp_core::task::{EnvId, FeatureMap, FeatureSet, Preset, Weights};

use crate::onboard::TaskSpec;

/// The accepted forms, for error messages.
pub const TASK_FORMS: &str = "mixture, nav, hov, train, single or w=v1,...,vD";

/// Names of the features of a model, in `w` order (e.g. `-|dx|`), for messages.
pub fn feature_names(env: EnvId, set: FeatureSet) -> Vec<String> {
    let Ok(map) = FeatureMap::new(env, set) else {
        return Vec::new();
    };
    let axes: &[&str] = match env {
        EnvId::Pointmass3d => &["x", "y", "z"],
        _ => &["x", "y"],
    };
    let mut names = Vec::new();
    for (&n, group) in map.layout().iter().zip(env.groups()) {
        if n == 0 {
            continue;
        }
        if n == 1 {
            names.push(group.to_string());
        } else {
            for a in axes.iter().take(n) {
                names.push(format!("{group}{a}"));
            }
        }
    }
    names
}

/// Parses explicit weights `v1,...,vD`.
///
/// # Errors
/// Wrong count, a non-number, or a non-finite value.
pub fn parse_weights<const D: usize>(
    text: &str,
    env: EnvId,
    set: FeatureSet,
) -> Result<[f32; D], String> {
    // `"".split(',')` yields one empty part: an empty list must count as 0 values.
    let parts: Vec<&str> = if text.trim().is_empty() {
        Vec::new()
    } else {
        text.split(',').map(str::trim).collect()
    };
    let names = feature_names(env, set);
    if parts.len() != D {
        return Err(format!(
            "task w needs {D} values for {}/{} ({}), got {}",
            env.name(),
            set.name(),
            names.join(", "),
            parts.len()
        ));
    }
    let mut w = [0.0f32; D];
    for (i, (slot, p)) in w.iter_mut().zip(&parts).enumerate() {
        let v: f32 = p
            .parse()
            .map_err(|_| format!("task w[{i}] = `{p}` is not a number"))?;
        if !v.is_finite() {
            // As written: `1e39` is finite as text, infinite as an f32.
            let why = if p.parse::<f64>().is_ok_and(f64::is_finite) {
                "is beyond f32's range (at most 3.4e38 in magnitude)"
            } else {
                "is not finite"
            };
            return Err(format!("task w[{i}] = {p} {why}"));
        }
        *slot = v;
    }
    Ok(w)
}

/// Parses a `--task` string against the model's presets.
///
/// # Errors
/// An unknown form or bad weights, with a message listing the accepted forms.
pub fn parse_task<const D: usize>(text: &str, info: &ModelInfo<D>) -> Result<TaskSpec<D>, String> {
    let t = text.trim();
    if let Some(w) = t.strip_prefix("w=") {
        return parse_weights::<D>(w, info.env, info.features).map(TaskSpec::Fixed);
    }
    match t {
        "mixture" => info
            .mixture()
            .map(TaskSpec::Mixture)
            .map_err(|e| format!("task mixture: {e}")),
        "nav" => Ok(TaskSpec::Fixed(info.eval_nav)),
        "hov" => Ok(TaskSpec::Fixed(info.eval_hov)),
        "train" => Ok(TaskSpec::Fixed(info.train)),
        "single" => Weights::preset(info.env, info.features, Preset::Single)
            .and_then(|w| w.to_array::<D>())
            .map(TaskSpec::Fixed)
            .map_err(|e| format!("task single: {e}")),
        _ => Err(format!("unknown task `{t}`: expected {TASK_FORMS}")),
    }
}

/// One weight for reports and messages: the exponent form for huge values,
/// which Display would spell out in up to 39 digits (`3e38`), or 309 for a
/// schedule's f64 (`1e300`).
pub fn weight_text<T>(v: T) -> String
where
    T: Copy + Into<f64> + std::fmt::Display + std::fmt::LowerExp,
{
    if v.into().abs() >= 1e7 {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

/// Weights as `v1,...,vD` ([`weight_text`] each).
pub fn weights_text(w: &[f32]) -> String {
    w.iter()
        .map(|&v| weight_text(v))
        .collect::<Vec<_>>()
        .join(",")
}

/// A short text of a task for reports.
pub fn describe<const D: usize>(task: &TaskSpec<D>) -> String {
    let list = |w: &[f32; D]| weights_text(w);
    match task {
        TaskSpec::Fixed(w) => format!("w={}", list(w)),
        TaskSpec::Mixture(m) => format!(
            "mixture(nav w={} while > {} m, else hov w={})",
            list(m.nav()),
            m.switch_distance(),
            list(m.hov())
        ),
    }
}

/// Checks up front that `rule` accepts every weight vector of `task` (MSF's
/// paper gating needs `w >= 0` and `w != 0`), so that the flight does not
/// refuse every tick.
///
/// # Errors
/// The composition error, with the segment.
pub fn check_rule<const D: usize>(
    rule: Rule,
    reference_compat: bool,
    task: &TaskSpec<D>,
    segment: usize,
) -> Result<(), String> {
    if rule != Rule::Msf {
        return Ok(());
    }
    for w in task.weight_vectors().into_iter().flatten() {
        msf_gating(w, reference_compat)
            .map_err(|e| format!("task segment {segment} cannot be flown with --rule msf: {e}"))?;
    }
    Ok(())
}

/// The presets of a Pointmass2D/regular blob, for the host modules' tests.
#[cfg(test)]
pub(crate) fn test_info() -> ModelInfo<6> {
    ModelInfo {
        env: EnvId::Pointmass2d,
        features: FeatureSet::Regular,
        train: [0.0, 0.0, 1.0, 1.0, 0.0, 0.0],
        eval_nav: [1.0, 1.0, 0.0, 0.0, 0.0, 10.0],
        eval_hov: [0.0, 0.0, 0.0, 0.0, 1.0, 10.0],
        switch_distance: 3.0,
        arch: sfcomp_core::arch::Arch::REFERENCE,
    }
}

#[cfg(test)]
mod tests {
    use super::test_info as info;
    use super::*;

    #[test]
    fn forms() {
        let i = info();
        assert_eq!(parse_task("nav", &i).unwrap(), TaskSpec::Fixed(i.eval_nav));
        assert_eq!(
            parse_task(" hov ", &i).unwrap(),
            TaskSpec::Fixed(i.eval_hov)
        );
        assert_eq!(parse_task("train", &i).unwrap(), TaskSpec::Fixed(i.train));
        assert_eq!(
            parse_task("single", &i).unwrap(),
            TaskSpec::Fixed([1.0, 1.0, 0.0, 0.0, 0.0, 1.0])
        );
        assert!(matches!(
            parse_task("mixture", &i).unwrap(),
            TaskSpec::Mixture(m) if m.switch_distance() == 3.0
        ));
        assert_eq!(
            parse_task("w=1, 0,0,0,0,-2.5", &i).unwrap(),
            TaskSpec::Fixed([1.0, 0.0, 0.0, 0.0, 0.0, -2.5])
        );
        for bad in [
            "",
            "navigate",
            "w=",
            "w=1,2",
            "w=1,2,3,4,5,x",
            "w=1,2,3,4,5,NaN",
            "w=1,2,3,4,5,inf",
            "w=1,2,3,4,5,6,7",
        ] {
            let e = parse_task(bad, &i).expect_err(bad);
            assert!(!e.is_empty());
        }
        assert!(parse_task("w=1,2", &i).unwrap_err().contains("px, py"));
        assert!(parse_task("w=", &i).unwrap_err().ends_with("got 0"));
        assert!(parse_task("w= ", &i).unwrap_err().ends_with("got 0"));
        assert!(parse_task("w=1,", &i).unwrap_err().ends_with("got 2"));
        // Named as written: 1e39 is a finite number that f32 cannot hold.
        let e = parse_task("w=1,2,3,4,5,1e39", &i).unwrap_err();
        assert!(e.contains("w[5] = 1e39 is beyond f32's range"), "{e}");
        let e = parse_task("w=1,2,3,4,5,-inf", &i).unwrap_err();
        assert!(e.contains("w[5] = -inf is not finite"), "{e}");
    }

    #[test]
    fn names() {
        assert_eq!(
            feature_names(EnvId::Pointmass2d, FeatureSet::Regular),
            ["px", "py", "vx", "vy", "|v|", "success"]
        );
        assert_eq!(
            feature_names(EnvId::Pointer2d, FeatureSet::Regular),
            ["p", "v", "ang", "angvel", "success"]
        );
        assert_eq!(
            feature_names(EnvId::Pointmass3d, FeatureSet::Augment).len(),
            9
        );
    }

    #[test]
    fn msf_rule_check() {
        let neg = TaskSpec::Fixed([1.0, -1.0, 0.0, 0.0, 0.0, 0.0]);
        assert!(check_rule(Rule::Msf, false, &neg, 0).is_err());
        assert!(check_rule(Rule::Msf, true, &neg, 0).is_ok());
        assert!(check_rule(Rule::DacGpi, false, &neg, 0).is_ok());
        assert!(check_rule(Rule::Msf, false, &TaskSpec::Fixed([0.0; 6]), 0).is_err());
    }
}
