//! Task schedules (`--schedule file.toml`): new task weights at given times of
//! every episode, flown without retraining (the point of composition).
//!
//! ```toml
//! # Times are seconds after each episode start (an episode is 500 steps = 8.33 s).
//! [[segment]]
//! at = 0.0
//! task = "nav"                          # any --task form: mixture, nav, hov, train, single, w=...
//!
//! [[segment]]
//! at = 4.0
//! w = [0.0, 0.0, 0.0, 0.0, 1.0, 10.0]   # or explicit weights, one per feature
//! ```
//!
//! Rules: at least one segment, at most [`MAX_SEGMENTS`] in all; `at` finite,
//! `>= 0`, strictly increasing, and before the end of an episode; each segment
//! has exactly one of `task` and `w`; no other keys. A segment starts at the
//! first control tick at or after `at`, which must be a tick an episode has
//! (at most 499 at 60 Hz, 8 at 1 Hz; [`build_plan`] checks it at the rate).
//! If the first segment starts after 0, the `--task` task flies until then.

use std::path::Path;

use serde::Deserialize;
use sfcomp_core::env::{DT, EPISODE_STEPS};
use sfcomp_core::nets::ModelInfo;

use crate::onboard::{TaskPlan, TaskSpec, MAX_SEGMENTS};
use crate::sim::PLANT_HZ;
use crate::tasks::{parse_task, parse_weights};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    segment: Vec<Entry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    at: f64,
    task: Option<String>,
    w: Option<Vec<f64>>,
}

/// What a segment flies, before the model is known.
#[derive(Clone, Debug, PartialEq)]
pub enum TaskText {
    /// A `--task` form.
    Named(String),
    /// Explicit weights.
    Weights(Vec<f64>),
}

/// One schedule entry.
#[derive(Clone, Debug, PartialEq)]
pub struct ScheduleEntry {
    /// Seconds after episode start.
    pub at_s: f64,
    /// The task.
    pub task: TaskText,
}

/// A parsed, checked schedule.
#[derive(Clone, Debug, PartialEq)]
pub struct Schedule {
    /// Entries, by increasing time.
    pub entries: Vec<ScheduleEntry>,
}

/// Episode duration (s).
pub fn episode_seconds() -> f64 {
    f64::from(EPISODE_STEPS) * f64::from(DT)
}

impl Schedule {
    /// Parses TOML text; `origin` names the file in messages.
    ///
    /// # Errors
    /// TOML syntax (with line and column), unknown keys, or a broken rule.
    pub fn parse(text: &str, origin: &str) -> Result<Self, String> {
        let file: File = toml::from_str(text)
            .map_err(|e| format!("schedule {origin}: {}", e.to_string().trim_end()))?;
        if file.segment.is_empty() {
            return Err(format!(
                "schedule {origin}: no [[segment]] entries (write at least one, with `at` and `task` or `w`)"
            ));
        }
        if file.segment.len() > MAX_SEGMENTS {
            return Err(format!(
                "schedule {origin}: {} segments, at most {MAX_SEGMENTS}",
                file.segment.len()
            ));
        }
        let end = episode_seconds();
        let mut entries = Vec::with_capacity(file.segment.len());
        for (i, e) in file.segment.into_iter().enumerate() {
            if !(e.at.is_finite() && e.at >= 0.0) {
                return Err(format!(
                    "schedule {origin}: segment {i}: `at` must be finite and >= 0 s, got {}",
                    e.at
                ));
            }
            if e.at >= end {
                return Err(format!(
                    "schedule {origin}: segment {i} starts at {} s, after the end of an episode ({end:.3} s)",
                    e.at
                ));
            }
            if let Some(prev) = entries.last().map(|p: &ScheduleEntry| p.at_s) {
                if e.at <= prev {
                    return Err(format!(
                        "schedule {origin}: segment {i} starts at {} s, not after segment {} ({prev} s)",
                        e.at,
                        i - 1
                    ));
                }
            }
            let task = match (e.task, e.w) {
                (Some(t), None) => TaskText::Named(t),
                (None, Some(w)) => TaskText::Weights(w),
                _ => {
                    return Err(format!(
                        "schedule {origin}: segment {i} needs exactly one of `task` and `w`"
                    ))
                }
            };
            entries.push(ScheduleEntry { at_s: e.at, task });
        }
        Ok(Self { entries })
    }

    /// Reads and parses a schedule file.
    ///
    /// # Errors
    /// The file cannot be read, or [`Schedule::parse`] fails.
    pub fn load(path: &Path) -> Result<Self, String> {
        // Capped: a path to `/dev/zero` or a huge wrong file is refused, not
        // read until memory runs out.
        let cannot = |e: String| format!("cannot read schedule {}: {e}", path.display());
        let bytes = crate::input::read_limited(path, 1 << 20, "a schedule").map_err(cannot)?;
        let text = String::from_utf8(bytes)
            .map_err(|_| cannot("stream did not contain valid UTF-8".into()))?;
        Self::parse(&text, &path.display().to_string())
    }
}

/// A segment of a resolved plan, for reports.
#[derive(Clone, Debug, PartialEq)]
pub struct SegmentInfo {
    /// Start (s after episode start), as given.
    pub start_s: f64,
    /// First control tick of the segment.
    pub start_tick: u32,
    /// The task, as given (`--task` text or the schedule's).
    pub label: String,
    /// The resolved task.
    pub description: String,
    /// Where the task came from, for messages: `--task nav` or
    /// `schedule segment 2 (at 4 s)`.
    pub origin: String,
}

fn resolve<const D: usize>(
    task: &TaskText,
    info: &ModelInfo<D>,
) -> Result<(TaskSpec<D>, String), String> {
    match task {
        TaskText::Named(t) => parse_task::<D>(t, info).map(|s| (s, t.trim().to_string())),
        TaskText::Weights(w) => {
            // As the messages write weights: 1e300 would otherwise be
            // quoted as 301 digits.
            let text = w
                .iter()
                .map(|&v| crate::tasks::weight_text(v))
                .collect::<Vec<_>>()
                .join(",");
            parse_weights::<D>(&text, info.env, info.features)
                .map(|s| (TaskSpec::Fixed(s), format!("w={text}")))
        }
    }
}

/// The latest `at`, in milliseconds rounded down, that still starts on
/// `last_tick`: the hint of the refusal, which must itself be accepted (8.317 s,
/// rounded to nearest, lands on tick 500 at 60 Hz; 8.316 s on tick 499).
fn latest_at(last_tick: u32, rate: u32) -> f64 {
    (f64::from(last_tick) * 1000.0 / f64::from(rate)).floor() / 1000.0
}

/// The on-board plan for `--task` (and the schedule, if any), with the first
/// tick of each segment at a control rate of `rate_hz`.
///
/// # Errors
/// A task that does not fit the model, or two segments on the same tick.
pub fn build_plan<const D: usize>(
    task: &str,
    schedule: Option<&Schedule>,
    info: &ModelInfo<D>,
    rate_hz: u32,
) -> Result<(TaskPlan<D>, Vec<SegmentInfo>), String> {
    let first = parse_task::<D>(task, info).map_err(|e| format!("--task: {e}"))?;
    let mut plan = TaskPlan::new(info.env, first).map_err(|e| format!("--task: {e}"))?;
    let mut segments = vec![SegmentInfo {
        start_s: 0.0,
        start_tick: 0,
        label: task.trim().to_string(),
        description: crate::tasks::describe(&first),
        origin: format!("--task {}", task.trim()),
    }];
    let Some(schedule) = schedule else {
        return Ok((plan, segments));
    };
    // The episode's last control tick, as the plant loop counts them: a segment
    // is checked against it in ticks, since `at` before the episode's end in
    // seconds can still round up to a tick that never comes (8.33 s at 60 Hz).
    let rate = rate_hz.max(1);
    let hold = (PLANT_HZ / rate).max(1);
    let last_tick = EPISODE_STEPS.div_ceil(hold).saturating_sub(1);
    for (i, e) in schedule.entries.iter().enumerate() {
        let (spec, label) =
            resolve::<D>(&e.task, info).map_err(|m| format!("schedule segment {i}: {m}"))?;
        // First tick at or after `at` (a little slack for decimal times).
        let start_tick = (e.at_s * f64::from(rate) - 1e-9).ceil().max(0.0) as u32;
        if start_tick > last_tick {
            return Err(format!(
                "schedule segment {i} (at {} s) would start on control tick {start_tick}, but an episode's last tick at {rate} Hz is tick {last_tick} ({:.3} s): it would never fly; give it an `at` of at most {:.3} s",
                e.at_s,
                f64::from(last_tick) / f64::from(rate),
                latest_at(last_tick, rate),
            ));
        }
        let seg = SegmentInfo {
            start_s: e.at_s,
            start_tick,
            label,
            description: crate::tasks::describe(&spec),
            origin: format!("schedule segment {i} (at {} s)", e.at_s),
        };
        if start_tick == 0 {
            plan.set_first(spec)
                .map_err(|m| format!("schedule segment {i}: {m}"))?;
            segments[0] = seg;
        } else {
            plan.push(start_tick, spec).map_err(|m| match m {
                crate::onboard::PlanError::NotIncreasing { .. } => format!(
                    "schedule segment {i} (at {} s) starts on the same control tick as the one before it at {rate_hz} Hz",
                    e.at_s
                ),
                other => format!("schedule segment {i}: {other}"),
            })?;
            segments.push(seg);
        }
    }
    Ok((plan, segments))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::test_info as info;

    #[test]
    fn parse_and_build() {
        let s = Schedule::parse(
            "[[segment]]\nat = 0\ntask = \"nav\"\n[[segment]]\nat = 2.5\nw = [0, 0, 0, 0, 1, 10]\n",
            "t",
        )
        .unwrap();
        assert_eq!(s.entries.len(), 2);
        let (plan, segs) = build_plan::<6>("mixture", Some(&s), &info(), 60).unwrap();
        assert_eq!(plan.len(), 2);
        assert_eq!(segs[0].label, "nav");
        assert_eq!(segs[1].start_tick, 150);
        assert_eq!(
            plan.segment(1).unwrap().1,
            &TaskSpec::Fixed([0.0, 0.0, 0.0, 0.0, 1.0, 10.0])
        );
        // A first segment after 0: --task flies until then.
        let s = Schedule::parse("[[segment]]\nat = 1.0\ntask = \"hov\"\n", "t").unwrap();
        let (plan, segs) = build_plan::<6>("nav", Some(&s), &info(), 30).unwrap();
        assert_eq!(plan.len(), 2);
        assert_eq!((segs[0].label.as_str(), segs[1].start_tick), ("nav", 30));
    }

    #[test]
    fn refuses_bad_schedules() {
        for (text, want) in [
            ("", "segment"),
            ("[[segment]]\nat = 0\n", "exactly one"),
            (
                "[[segment]]\nat = 0\ntask = \"nav\"\nw = [1]\n",
                "exactly one",
            ),
            ("[[segment]]\nat = nan\ntask = \"nav\"\n", "finite"),
            ("[[segment]]\nat = -1\ntask = \"nav\"\n", "finite"),
            ("[[segment]]\nat = 9\ntask = \"nav\"\n", "end of an episode"),
            (
                "[[segment]]\nat = 1\ntask = \"nav\"\n[[segment]]\nat = 1\ntask = \"hov\"\n",
                "not after",
            ),
            (
                "[[segment]]\nat = 0\ntask = \"nav\"\nspeed = 3\n",
                "unknown field",
            ),
            (
                "[[segment]]\nat = \"soon\"\ntask = \"nav\"\n",
                "invalid type",
            ),
            ("[[segment]\nat = 0\n", "schedule t"),
        ] {
            let e = Schedule::parse(text, "t").expect_err(text);
            assert!(e.contains(want), "{text:?}: {e}");
        }
        let many: String = (0..17)
            .map(|i| format!("[[segment]]\nat = {}\ntask = \"nav\"\n", i as f64 * 0.1))
            .collect();
        assert!(Schedule::parse(&many, "t").unwrap_err().contains("at most"));
        // Model-dependent errors come from build_plan.
        for (text, want) in [
            ("[[segment]]\nat = 0\ntask = \"fly\"\n", "unknown task"),
            ("[[segment]]\nat = 0\nw = [1, 2]\n", "6 values"),
            ("[[segment]]\nat = 0.001\ntask = \"nav\"\n[[segment]]\nat = 0.002\ntask = \"hov\"\n", "same control tick"),
        ] {
            let s = Schedule::parse(text, "t").unwrap();
            let e = build_plan::<6>("mixture", Some(&s), &info(), 60).expect_err(text);
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }

    #[test]
    fn a_segment_past_the_last_tick_is_refused() {
        let late = |at: f64| {
            Schedule::parse(
                &format!(
                    "[[segment]]\nat = 0\ntask = \"hov\"\n[[segment]]\nat = {at}\ntask = \"nav\"\n"
                ),
                "t",
            )
            .unwrap()
        };
        // Ticks 0..=499 at 60 Hz: 8.3 s is tick 498, 8.33 s rounds up to tick 500.
        assert_eq!(
            build_plan::<6>("mixture", Some(&late(8.3)), &info(), 60)
                .unwrap()
                .1[1]
                .start_tick,
            498
        );
        let e = build_plan::<6>("mixture", Some(&late(8.33)), &info(), 60).unwrap_err();
        assert!(
            e.contains("segment 1") && e.contains("tick 500") && e.contains("tick 499"),
            "{e}"
        );
        // At 1 Hz the ticks are 0..=8 (the last at 8 s); 8.3 s would be tick 9.
        let e = build_plan::<6>("mixture", Some(&late(8.3)), &info(), 1).unwrap_err();
        assert!(
            e.contains("tick 9") && e.contains("tick 8 (8.000 s)"),
            "{e}"
        );
        assert!(build_plan::<6>("mixture", Some(&late(8.0)), &info(), 1).is_ok());
    }
}
