//! The names a config chooses from: the agents and the tasks.

use clap::builder::PossibleValue;
use clap::ValueEnum;
use serde::{Deserialize, Serialize};
use sfcomp_core::compose::Rule;
use sfcomp_core::task::{EnvId, FeatureSet, Mixture, Preset, Task, Weights};
use std::fmt;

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

// By hand so that the command line spells agents as `name()` and serde do.
impl ValueEnum for Agent {
    fn value_variants<'a>() -> &'a [Self] {
        &Agent::ALL
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()))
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

impl ValueEnum for TaskName {
    fn value_variants<'a>() -> &'a [Self] {
        &TaskName::ALL
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()).help(self.help()))
    }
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

    /// What the task is, for `--help`.
    const fn help(self) -> &'static str {
        match self {
            TaskName::Train => "The velocity task",
            TaskName::Single => "p 1, success 1",
            TaskName::EvalNav => "Navigation weights",
            TaskName::EvalHov => "Hover weights",
            TaskName::Mixture => "Navigation beyond 3 m, hover within",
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
