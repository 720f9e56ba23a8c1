//! What the trainer prints about a run: counted nouns, what a return is over
//! and its scale (the table of [`sfcomp_core::returns`]), and a rate and ETA
//! that appear only once they mean something.
//!
//! Every line built here fits in [`MAX_COLUMNS`] for the values a run can have.

use crate::config::{Config, TaskName};
use crate::running::train::Metrics;
use sfcomp_core::env::EPISODE_STEPS;
use sfcomp_core::returns::{return_scale, ScaleText, ScoredTask};
use sfcomp_core::task::{EnvId, FeatureSet};
use std::time::{Duration, Instant};

/// The widest line the trainer prints on purpose (a progress line, an evaluation).
pub const MAX_COLUMNS: usize = 100;

/// `1 episode`, `2 episodes`: `n` and the noun in the number it needs.
pub fn count(n: impl Into<u64>, one: &str, many: &str) -> String {
    let n = n.into();
    format!("{n} {}", if n == 1 { one } else { many })
}

/// A number in at most about 7 characters (4 significant digits).
pub fn short(x: f32) -> String {
    let a = x.abs();
    if a == 0.0 || !x.is_finite() {
        format!("{x}")
    } else if !(1e-3..1e6).contains(&a) {
        format!("{x:.1e}")
    } else if a >= 1000.0 {
        format!("{x:.0}")
    } else if a >= 100.0 {
        format!("{x:.1}")
    } else if a >= 10.0 {
        format!("{x:.2}")
    } else {
        format!("{x:.3}")
    }
}

/// What an evaluation return is over, in one line:
/// `eval: mean of 128 robots (seed 1000000), one 500-step episode, task mixture; failures respawn`
/// (a robot that fails is reset and keeps scoring to the end of the episode).
pub fn eval_over(robots: usize, seed: u64, task: TaskName) -> String {
    format!(
        "eval: mean of {robots} robots (seed {seed}), one {EPISODE_STEPS}-step episode, task {}; \
         failures respawn",
        task.name()
    )
}

/// The random-policy and best-possible returns of `env`/`features` on `task`
/// where docs/robots.md gives them: `scale: random about -5183, best about +2900 (at most 5000)`.
pub fn eval_scale(env: EnvId, features: FeatureSet, task: TaskName) -> String {
    let scale = ScoredTask::from_name(task.name()).and_then(|t| return_scale(env, features, t));
    // (Where it is not known, the text already names docs/robots.md.)
    let source = if scale.is_some() {
        " (docs/robots.md)"
    } else {
        ""
    };
    format!("scale: {}{source}", ScaleText(scale, true))
}

/// The two notes under a run's evaluation result, one per line: what it is a
/// mean over ([`eval_over`], for the `robots` that ran) and the return scale
/// of its task ([`eval_scale`]).
pub fn eval_notes(robots: usize, cfg: &Config) -> String {
    format!(
        "{}\n{}",
        eval_over(robots, cfg.eval_seed, cfg.eval_task),
        eval_scale(cfg.env, cfg.features, cfg.eval_task)
    )
}

/// The rate and the estimated time left of a run, measured from the first
/// step after warm-up only (warm-up steps take uniform actions without
/// updates and run many times faster), and shown only after [`Pace::SETTLE`]
/// and [`Pace::MIN_STEPS`] of them.
#[derive(Clone, Debug, Default)]
pub struct Pace {
    start: Option<(Instant, u64)>,
}

impl Pace {
    /// Seconds of post-warm-up steps before a rate is shown.
    pub const SETTLE: Duration = Duration::from_secs(5);
    /// Post-warm-up vector steps before a rate is shown.
    pub const MIN_STEPS: u64 = 10;

    /// The text after `steps` of `total` vector steps of `robots` robots:
    /// `warm-up`, nothing while settling, then `1234 robot-steps/s | eta 3m 05s`.
    /// `learning`: whether warm-up is over.
    pub fn text(&mut self, steps: u64, total: u64, robots: usize, learning: bool) -> String {
        if !learning {
            return "warm-up".into();
        }
        let (t0, s0) = *self.start.get_or_insert((Instant::now(), steps));
        let secs = t0.elapsed();
        let done = steps.saturating_sub(s0);
        if secs < Self::SETTLE || done < Self::MIN_STEPS {
            return String::new();
        }
        let per_s = done as f64 / secs.as_secs_f64();
        let left = total.saturating_sub(steps) as f64 / per_s;
        format!(
            "{:.0} robot-steps/s | eta {}",
            per_s * robots as f64,
            duration(left)
        )
    }
}

/// `1h 02m`, `3m 05s`, `42s`.
pub fn duration(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h {:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m {:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// The progress line of one evaluation, within [`MAX_COLUMNS`]: episode, eval
/// return (sd over robots, failed robots), training return, losses, temperature.
pub fn eval_line(m: &Metrics) -> String {
    let opt = |x: Option<f32>| x.map_or("-".into(), short);
    format!(
        "ep {:>6.1} | eval {:>8.1} sd {} fail {:.0}% | train {} | loss sf {} pi {} | alpha {}",
        m.episode,
        m.eval_return,
        short(m.eval_return_std),
        100.0 * m.eval_failure_rate,
        opt(m.train_return),
        opt(m.loss_sf),
        opt(m.loss_policy),
        opt(m.alpha),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nouns_are_counted() {
        assert_eq!(count(1u64, "episode", "episodes"), "1 episode");
        assert_eq!(count(0u64, "episode", "episodes"), "0 episodes");
        assert_eq!(count(2u32, "seed", "seeds"), "2 seeds");
    }

    #[test]
    fn lines_fit() {
        let over = eval_over(16384, 1_000_000_000, TaskName::EvalNav);
        assert!(over.len() <= MAX_COLUMNS, "{} {over}", over.len());
        for env in [EnvId::Pointmass2d, EnvId::Pointer2d, EnvId::Pointmass3d] {
            for t in TaskName::ALL {
                let s = eval_scale(env, FeatureSet::Regular, t);
                assert!(s.len() <= MAX_COLUMNS, "{s}");
            }
        }
        let s = eval_scale(EnvId::Pointmass2d, FeatureSet::Regular, TaskName::Mixture);
        assert!(
            s.contains("random about -5183") && s.contains("+2900"),
            "{s}"
        );
        assert!(
            eval_scale(EnvId::Pointmass2d, FeatureSet::Simple, TaskName::Mixture)
                .contains("not known")
        );
        for (env, features, task) in [
            (EnvId::Pointmass2d, FeatureSet::Regular, TaskName::Mixture),
            (EnvId::Pointmass2d, FeatureSet::Simple, TaskName::Mixture),
        ] {
            let s = eval_scale(env, features, task);
            assert_eq!(s.matches("docs/robots.md").count(), 1, "{s}");
        }
        for x in [-123_456.8f32, 0.000_12, -5183.2, 12.345, 1e30, f32::NAN] {
            assert!(short(x).len() <= 9, "{}", short(x));
        }
    }

    #[test]
    fn eval_lines_fit() {
        let m = Metrics {
            step: 5_000_000,
            robot_steps: 1 << 40,
            episode: 10_000.0,
            updates: 1 << 30,
            wall_s: 1e6,
            // Returns are above -12000 (500 steps of at least -20, a failing step a little lower).
            train_return: Some(-12_345.6),
            train_episodes: 100_000,
            eval_return: -12_345.6,
            eval_return_std: 12_345.6,
            eval_failure_rate: 1.0,
            eval_also: Default::default(),
            loss_sf: Some(12_345.678),
            loss_policy: Some(-1234.5678),
            loss_alpha: Some(0.1),
            alpha: Some(0.000_012_3),
            entropy: Some(-2.0),
            robot_steps_per_s: 1e7,
            updates_per_s: 100.0,
            time_act_s: 1.0,
            time_env_s: 1.0,
            time_learn_s: 1.0,
            time_eval_s: 1.0,
        };
        let l = eval_line(&m);
        assert!(l.len() <= MAX_COLUMNS, "{} columns: {l}", l.len());
    }

    #[test]
    fn no_rate_before_it_means_something() {
        let mut p = Pace::default();
        assert_eq!(p.text(5, 100, 16, false), "warm-up");
        assert_eq!(p.text(6, 100, 16, true), "");
        assert_eq!(p.text(50, 100, 16, true), "");
        assert_eq!(duration(3725.0), "1h 02m");
        assert_eq!(duration(185.0), "3m 05s");
        assert_eq!(duration(4.4), "4s");
    }
}
