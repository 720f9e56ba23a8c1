//! The scale of a return: per robot, feature set and task, what a perfect
//! episode could score, what a good hand-written controller scores and what
//! uniform random actions score, so that a printed return can be judged.
//!
//! One table, the figures of `docs/robots.md` ("Best possible, random, and how
//! to read a return"); both binaries print from it. A figure the document does
//! not give is `None` ("not known").

use crate::task::{EnvId, FeatureSet, Preset};
use core::fmt;

/// The task a return is scored on: a preset, or the nav/hover mixture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScoredTask {
    /// One of the fixed presets.
    Preset(Preset),
    /// `eval-nav` beyond the switch distance, `eval-hov` within.
    Mixture,
}

impl ScoredTask {
    /// The task called `name` (`train`, `single`, `eval-nav`, `eval-hov`,
    /// `mixture`; firmware-sim's `nav` and `hov` too), if any.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "mixture" => Some(Self::Mixture),
            "nav" => Some(Self::Preset(Preset::EvalNav)),
            "hov" => Some(Self::Preset(Preset::EvalHov)),
            n => Preset::from_name(n).map(Self::Preset),
        }
    }
}

/// What one episode of 500 steps can score on one robot and task.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReturnScale {
    /// 500 times the largest per-step reward: reachable only by a robot that
    /// starts on its goal.
    pub upper_bound: f32,
    /// Mean return of the approach-and-stop controller of
    /// `docs/examples/best-returns.py` (a realistic best), if known.
    pub best: Option<f32>,
    /// Mean return of uniform random actions in `sfcomp eval --random`
    /// (128 robots of evaluation seed 1,000,000, a failed robot respawns), if known.
    pub random: Option<f32>,
}

const fn scale(upper_bound: f32, best: Option<f32>, random: Option<f32>) -> ReturnScale {
    ReturnScale {
        upper_bound,
        best,
        random,
    }
}

/// The scale of returns of `env` with `features` on `task`, where
/// `docs/robots.md` gives one (`None`: not known).
///
/// Pointmass2D's `regular` and `augment` sets score the same rewards on these
/// tasks (the extra `-‖dp‖` feature has weight 0), so they share figures;
/// `simple` (no velocity or success features) and Pointmass3D have none.
pub const fn return_scale(
    env: EnvId,
    features: FeatureSet,
    task: ScoredTask,
) -> Option<ReturnScale> {
    use ScoredTask::{Mixture, Preset as P};
    match (env, features) {
        (EnvId::Pointmass2d, FeatureSet::Regular | FeatureSet::Augment) => match task {
            P(Preset::Train) => Some(scale(0.0, Some(-19.0), None)),
            P(Preset::EvalNav) => Some(scale(5000.0, Some(3800.0), None)),
            P(Preset::EvalHov) => Some(scale(5000.0, None, None)),
            Mixture => Some(scale(5000.0, Some(2900.0), Some(-5183.0))),
            P(Preset::Single) => Some(scale(500.0, Some(-31.0), Some(-5235.0))),
        },
        (EnvId::Pointer2d, FeatureSet::Regular) => match task {
            P(Preset::Train) => Some(scale(0.0, None, None)),
            P(Preset::EvalNav) => Some(scale(5000.0, Some(2400.0), Some(-4005.0))),
            P(Preset::EvalHov) => Some(scale(5000.0, None, None)),
            Mixture => Some(scale(5000.0, Some(1600.0), Some(-3992.0))),
            P(Preset::Single) => Some(scale(500.0, Some(-450.0), Some(-4024.0))),
        },
        _ => None,
    }
}

/// The scale as one short text: `random about -5183, best about +2900 (at most 5000)`.
/// `respawn`: whether the printed returns respawn failed robots, as
/// `sfcomp eval` does (the random figure is only comparable then).
#[derive(Clone, Copy, Debug)]
pub struct ScaleText(pub Option<ReturnScale>, pub bool);

impl fmt::Display for ScaleText {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let Some(s) = self.0 else {
            return write!(f, "random and best returns not known (docs/robots.md)");
        };
        match (s.random, self.1) {
            (Some(r), true) => write!(f, "random about {r:.0}")?,
            (Some(_), false) => write!(f, "random not known without respawns")?,
            (None, _) => write!(f, "random not known")?,
        }
        match s.best {
            Some(b) => write!(f, ", best about {b:+.0} (at most {:.0})", s.upper_bound),
            None => write!(f, ", best not known (at most {:.0})", s.upper_bound),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_of_the_docs() {
        let m = return_scale(EnvId::Pointmass2d, FeatureSet::Regular, ScoredTask::Mixture);
        assert_eq!(m.and_then(|s| s.random), Some(-5183.0));
        assert_eq!(
            return_scale(EnvId::Pointmass2d, FeatureSet::Simple, ScoredTask::Mixture),
            None
        );
        assert_eq!(
            ScoredTask::from_name("nav"),
            Some(ScoredTask::Preset(Preset::EvalNav))
        );
        assert_eq!(ScoredTask::from_name("w=1,2"), None);
    }
}
