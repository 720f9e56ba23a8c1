//! Planning: an experiment's figures, panels and curves, and the runs (one per
//! seed) behind every curve.

use super::{probe, ExperimentError, Name, Plan};
use crate::config::{Agent, TaskName};
use sfcomp_core::task::{EnvId, FeatureSet};
use std::fmt::Write as _;
use std::path::PathBuf;

/// One training run of an experiment.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunSpec {
    /// Agent.
    pub agent: Agent,
    /// Robot.
    pub env: EnvId,
    /// Feature set.
    pub features: FeatureSet,
    /// Task trained on.
    pub train: TaskName,
    /// Task evaluated on.
    pub eval: TaskName,
    /// Further tasks evaluated.
    pub also: Vec<TaskName>,
    /// Seed.
    pub seed: u64,
}

impl RunSpec {
    /// Folder name in the run pool.
    pub fn dir_name(&self) -> String {
        let mut s = format!(
            "{}-{}-{}-{}-{}",
            self.agent.name(),
            self.env.name(),
            self.features.name(),
            self.train.name(),
            self.eval.name()
        );
        for t in &self.also {
            s.push('+');
            s.push_str(t.name());
        }
        let _ = write!(s, "-s{}", self.seed);
        s
    }

    pub(super) fn overrides(&self) -> Vec<(String, String)> {
        let q = |s: &str| format!("\"{s}\"");
        vec![
            ("env".into(), self.env.name().into()),
            ("agent".into(), self.agent.name().into()),
            ("features".into(), self.features.name().into()),
            ("train_task".into(), q(self.train.name())),
            ("eval_task".into(), q(self.eval.name())),
            (
                "also_eval".into(),
                format!(
                    "[{}]",
                    self.also
                        .iter()
                        .map(|t| q(t.name()))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ),
            ("seed".into(), self.seed.to_string()),
        ]
    }
}

/// Which number of the metrics a curve follows.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Measure {
    /// `eval_return`: the run's evaluation task.
    Eval,
    /// `eval_also[task]`.
    Also(TaskName),
}

/// One curve: a label and the runs (one per seed) it averages.
#[derive(Clone, Debug)]
pub struct CurveSpec {
    /// Legend label.
    pub label: String,
    /// The runs.
    pub runs: Vec<RunSpec>,
    /// What is plotted.
    pub measure: Measure,
}

/// One chart.
#[derive(Clone, Debug)]
pub struct PanelSpec {
    /// Short id (CSV column `panel`).
    pub id: String,
    /// Caption.
    pub title: String,
    /// Its curves.
    pub curves: Vec<CurveSpec>,
}

/// One figure of curve panels.
#[derive(Clone, Debug)]
pub struct FigureSpec {
    /// File stem (`transfer` -> transfer.png, transfer.svg).
    pub stem: String,
    /// Title.
    pub title: String,
    /// Panels.
    pub panels: Vec<PanelSpec>,
}

/// An experiment planned: its figures and the probes it draws.
#[derive(Clone, Debug)]
pub struct ExperimentSpec {
    /// Which.
    pub name: Name,
    /// Learning-curve figures.
    pub figures: Vec<FigureSpec>,
    /// Probe runs (the primitives / kappa probe reads them), with the probe.
    pub probes: Vec<(probe::Probe, ProbeSource)>,
}

/// The run a probe reads.
#[derive(Clone, Debug)]
pub enum ProbeSource {
    /// A run of the pool (trained if missing).
    Pool(RunSpec),
    /// A run folder given by the user.
    Folder(PathBuf),
}

impl ExperimentSpec {
    /// Every run it needs, without repeats.
    pub fn runs(&self) -> Vec<RunSpec> {
        let mut v: Vec<RunSpec> = self
            .figures
            .iter()
            .flat_map(|f| &f.panels)
            .flat_map(|p| &p.curves)
            .flat_map(|c| c.runs.iter().cloned())
            .chain(self.probes.iter().filter_map(|(_, s)| match s {
                ProbeSource::Pool(r) => Some(r.clone()),
                ProbeSource::Folder(_) => None,
            }))
            .collect();
        v.sort_by_key(RunSpec::dir_name);
        v.dedup_by_key(|r| r.dir_name());
        v
    }
}

const COMPOSITION: [Agent; 4] = [Agent::Sfgpi, Agent::Msf, Agent::Dac, Agent::Dacgpi];
const WITH_SAC: [Agent; 5] = [
    Agent::Sfgpi,
    Agent::Msf,
    Agent::Dac,
    Agent::Dacgpi,
    Agent::Sac,
];

fn pretty(env: EnvId) -> &'static str {
    match env {
        EnvId::Pointmass2d => "Pointmass2D",
        EnvId::Pointer2d => "Pointer2D",
        EnvId::Pointmass3d => "Pointmass3D",
    }
}

/// A curve over seeds `1..=n` of the run `base` (whose own seed is ignored).
fn curve(label: &str, base: &RunSpec, n: usize, measure: Measure) -> CurveSpec {
    CurveSpec {
        label: label.into(),
        runs: (1..=n as u64)
            .map(|seed| RunSpec {
                seed,
                ..base.clone()
            })
            .collect(),
        measure,
    }
}

/// The figures, curves and runs of one experiment (not the suite).
///
/// # Errors
/// An env or agent the experiment does not support.
pub fn plan_experiment(name: Name, plan: &Plan) -> Result<ExperimentSpec, ExperimentError> {
    let envs = |default: &[EnvId]| plan.envs.clone().unwrap_or_else(|| default.to_vec());
    let agents = |default: &[Agent]| plan.agents.clone().unwrap_or_else(|| default.to_vec());
    let n = plan.seeds;
    let run = |agent, env, features, train, eval, also: Vec<TaskName>| RunSpec {
        agent,
        env,
        features,
        train,
        eval,
        also,
        seed: 1,
    };
    let mut figures = Vec::new();
    let mut probes = Vec::new();
    match name {
        Name::Transfer => {
            let mut panels = Vec::new();
            for env in envs(&[EnvId::Pointmass2d, EnvId::Pointer2d]) {
                // Pointer2D is also scored on position control, w = (1, 0, 0, 0, 10).
                let also = if env == EnvId::Pointer2d {
                    vec![TaskName::EvalNav]
                } else {
                    Vec::new()
                };
                let curves = |measure: Measure| -> Vec<CurveSpec> {
                    agents(&WITH_SAC)
                        .into_iter()
                        .map(|a| {
                            let base = run(
                                a,
                                env,
                                FeatureSet::Regular,
                                TaskName::Train,
                                TaskName::Mixture,
                                also.clone(),
                            );
                            curve(a.name(), &base, n, measure.clone())
                        })
                        .collect()
                };
                panels.push(PanelSpec {
                    id: format!("{}-mixture", env.name()),
                    title: format!("{}: velocity task -> mixture task", pretty(env)),
                    curves: curves(Measure::Eval),
                });
                if env == EnvId::Pointer2d {
                    panels.push(PanelSpec {
                        id: format!("{}-position", env.name()),
                        title: format!("{}: velocity task -> position w=(1,0,0,0,10)", pretty(env)),
                        curves: curves(Measure::Also(TaskName::EvalNav)),
                    });
                }
            }
            figures.push(FigureSpec {
                stem: "transfer".into(),
                title: "Transfer: trained on the velocity task, evaluated on unseen tasks".into(),
                panels,
            });
        }
        Name::Features => {
            for env in envs(&[EnvId::Pointmass2d]) {
                let sets: Vec<FeatureSet> = [FeatureSet::Regular, FeatureSet::Augment]
                    .into_iter()
                    .filter(|f| sfcomp_core::task::feature_dim(env, *f).is_some())
                    .collect();
                if sets.len() < 2 {
                    return Err(ExperimentError::FeatureSets {
                        env,
                        has: sets.iter().map(|f| f.name()).collect::<Vec<_>>().join(", "),
                    });
                }
                let panels = agents(&COMPOSITION)
                    .into_iter()
                    .map(|a| PanelSpec {
                        id: format!("{}-{}", env.name(), a.name()),
                        title: format!("{}: {a}, velocity -> mixture", pretty(env)),
                        curves: sets
                            .iter()
                            .map(|f| {
                                let base =
                                    run(a, env, *f, TaskName::Train, TaskName::Mixture, Vec::new());
                                curve(f.name(), &base, n, Measure::Eval)
                            })
                            .collect(),
                    })
                    .collect();
                figures.push(FigureSpec {
                    stem: format!("features-{}", env.name()),
                    title: format!(
                        "Feature sets on {}: regular vs augment (transfer to the mixture task)",
                        pretty(env)
                    ),
                    panels,
                });
            }
        }
        Name::Single => {
            let panels = envs(&[EnvId::Pointmass2d, EnvId::Pointer2d])
                .into_iter()
                .map(|env| PanelSpec {
                    id: format!("{}-single", env.name()),
                    title: format!(
                        "{}: single task w = {}",
                        pretty(env),
                        if env == EnvId::Pointer2d {
                            "(1,0,0,0,1)"
                        } else {
                            "p 1, success 1"
                        }
                    ),
                    curves: agents(&WITH_SAC)
                        .into_iter()
                        .map(|a| {
                            let base = run(
                                a,
                                env,
                                FeatureSet::Regular,
                                TaskName::Single,
                                TaskName::Single,
                                Vec::new(),
                            );
                            curve(a.name(), &base, n, Measure::Eval)
                        })
                        .collect(),
                })
                .collect();
            figures.push(FigureSpec {
                stem: "single".into(),
                title: "Single task: composition agents against SAC".into(),
                panels,
            });
        }
        Name::Primitives => {
            let agent = agents(&[Agent::Dacgpi]);
            let agent = *agent.first().ok_or(ExperimentError::NoAgents)?;
            if agent == Agent::Sac {
                return Err(ExperimentError::PrimitivesNeedComposition);
            }
            for env in envs(&[EnvId::Pointmass2d, EnvId::Pointer2d]) {
                let source = match &plan.from {
                    Some(f) => ProbeSource::Folder(f.clone()),
                    None => ProbeSource::Pool(run(
                        agent,
                        env,
                        FeatureSet::Regular,
                        TaskName::Train,
                        TaskName::Mixture,
                        if env == EnvId::Pointer2d {
                            vec![TaskName::EvalNav]
                        } else {
                            Vec::new()
                        },
                    )),
                };
                probes.push((probe::Probe::Primitives(env), source));
            }
        }
        Name::Kappa => {
            let agent = agents(&[Agent::Dac]);
            let agent = *agent.first().ok_or(ExperimentError::NoAgents)?;
            if !matches!(agent, Agent::Dac | Agent::Dacgpi) {
                return Err(ExperimentError::KappaNeedsDac);
            }
            if plan
                .envs
                .as_ref()
                .is_some_and(|e| e != &[EnvId::Pointmass2d])
            {
                return Err(ExperimentError::KappaEnv);
            }
            let source = match &plan.from {
                Some(f) => ProbeSource::Folder(f.clone()),
                // The simple set has only the position group: the velocity task would be w = 0,
                // so the run trains and evaluates on navigation (w = (1, 1)).
                None => ProbeSource::Pool(run(
                    agent,
                    EnvId::Pointmass2d,
                    FeatureSet::Simple,
                    TaskName::EvalNav,
                    TaskName::EvalNav,
                    Vec::new(),
                )),
            };
            probes.push((probe::Probe::Kappa, source));
        }
        Name::Suite => return Err(ExperimentError::SuiteIsNoPart),
    }
    Ok(ExperimentSpec {
        name,
        figures,
        probes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::running::train::Progress;
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;

    #[test]
    fn run_names_say_what_was_trained() {
        let r = RunSpec {
            agent: Agent::Dacgpi,
            env: EnvId::Pointer2d,
            features: FeatureSet::Regular,
            train: TaskName::Train,
            eval: TaskName::Mixture,
            also: vec![TaskName::EvalNav],
            seed: 3,
        };
        assert_eq!(
            r.dir_name(),
            "dacgpi-pointer2d-regular-train-mixture+eval-nav-s3"
        );
    }
    #[test]
    fn the_suite_shares_runs_between_experiments() {
        let plan = Plan {
            name: Name::Suite,
            envs: None,
            agents: None,
            seeds: 5,
            preset: "quick".into(),
            sets: Vec::new(),
            out: PathBuf::from("unused"),
            runs: PathBuf::from("unused"),
            jobs: 1,
            no_train: true,
            from: None,
            progress: Progress::Quiet,
            stop: Arc::new(AtomicBool::new(false)),
        };
        let mut all: Vec<String> = Vec::new();
        let mut per_part = 0;
        for n in Name::Suite.parts() {
            let runs = plan_experiment(n, &plan).unwrap().runs();
            per_part += runs.len();
            all.extend(runs.iter().map(RunSpec::dir_name));
        }
        all.sort();
        all.dedup();
        // transfer 2 x 5 x 5, features 4 x 2 x 5, single 2 x 5 x 5, primitives 2, kappa 1;
        // features' regular runs and the primitives' runs are transfer runs.
        assert_eq!(per_part, 50 + 40 + 50 + 2 + 1);
        assert_eq!(all.len(), 50 + 20 + 50 + 1);
    }
}
