//! Planning: an experiment's figures, panels and curves, and the runs (one per
//! seed) behind every curve.

use super::{probe, ExperimentError, Name, Plan};
use crate::config::{Agent, TaskName};
use serde::Deserialize;
use sfcomp_core::task::{EnvId, FeatureSet};
use std::collections::BTreeMap;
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

impl Measure {
    /// The name of the measure in the tables (`measure` of curves.csv):
    /// `eval_return` or `eval_also.<task>`.
    pub fn column(&self) -> String {
        match self {
            Measure::Eval => "eval_return".to_string(),
            Measure::Also(t) => format!("eval_also.{}", t.name()),
        }
    }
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

/// The experiment files: what each experiment trains and draws, as data.
const SPECS: [(Name, &str); 5] = [
    (
        Name::Transfer,
        include_str!("../../experiments/transfer.toml"),
    ),
    (
        Name::Features,
        include_str!("../../experiments/features.toml"),
    ),
    (Name::Single, include_str!("../../experiments/single.toml")),
    (
        Name::Primitives,
        include_str!("../../experiments/primitives.toml"),
    ),
    (Name::Kappa, include_str!("../../experiments/kappa.toml")),
];

/// One experiment file (`trainer/experiments/<name>.toml`).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecFile {
    /// Robots unless `--env` says otherwise.
    envs: Vec<EnvId>,
    /// Agents unless `--agents` says otherwise.
    agents: Vec<Agent>,
    /// What every run trains.
    run: RunTemplate,
    /// Learning-curve figures.
    #[serde(default)]
    figure: Vec<FigureTemplate>,
    /// The probe the experiment draws, if any.
    probe: Option<ProbeTemplate>,
}

/// The part of a run that the experiment fixes (agent, env and seed vary).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunTemplate {
    /// Feature sets; the first unless the curves are over feature sets.
    features: Vec<FeatureSet>,
    /// Task trained on.
    train: TaskName,
    /// Task evaluated on.
    eval: TaskName,
    /// Further tasks evaluated, by env name.
    #[serde(default)]
    also: BTreeMap<String, Vec<TaskName>>,
}

/// What one figure, panel or curve stands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Axis {
    /// One per robot.
    Env,
    /// One per agent.
    Agent,
    /// One per feature set of [`RunTemplate::features`].
    Features,
}

/// A figure; `{env}`, `{Env}` and `{agent}` in its texts name what it stands for.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FigureTemplate {
    /// `env`: one figure per robot; absent: one figure.
    per: Option<Axis>,
    /// File stem.
    stem: String,
    /// Title.
    title: String,
    /// What a panel stands for (`env`, or `agent` in a figure per env).
    panels: Axis,
    /// What a curve stands for (`agent` in panels per env, `features` in panels per agent).
    curves: Axis,
    /// The panels drawn for each value of `panels`, in order.
    panel: Vec<PanelTemplate>,
}

/// A panel drawn for each value of its figure's `panels`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PanelTemplate {
    /// Short id.
    id: String,
    /// Caption.
    title: String,
    /// Captions for particular envs, by env name.
    #[serde(default)]
    titles: BTreeMap<String, String>,
    /// A further task of the runs to plot instead of their evaluation task.
    measure: Option<TaskName>,
    /// Only for these envs (absent: every env).
    only: Option<Vec<EnvId>>,
}

/// The probe an experiment draws.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProbeTemplate {
    kind: ProbeKind,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
enum ProbeKind {
    /// Trajectories of the primitives and the composite, one probe per env.
    Primitives,
    /// The impact matrix's kappa on a grid (one env).
    Kappa,
}

fn pretty(env: EnvId) -> &'static str {
    match env {
        EnvId::Pointmass2d => "Pointmass2D",
        EnvId::Pointer2d => "Pointer2D",
        EnvId::Pointmass3d => "Pointmass3D",
    }
}

/// `text` with `{env}`, `{Env}` and `{agent}` filled in.
fn fill(text: &str, env: Option<EnvId>, agent: Option<Agent>) -> String {
    let mut t = text.to_string();
    if let Some(e) = env {
        t = t.replace("{env}", e.name()).replace("{Env}", pretty(e));
    }
    if let Some(a) = agent {
        t = t.replace("{agent}", a.name());
    }
    t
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

fn spec_file(name: Name) -> Result<SpecFile, ExperimentError> {
    let text = SPECS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .ok_or(ExperimentError::SuiteIsNoPart)?;
    parse_spec(name, text)
}

fn parse_spec(name: Name, text: &str) -> Result<SpecFile, ExperimentError> {
    toml::from_str(text).map_err(|e| ExperimentError::BadSpec {
        experiment: name.name(),
        message: e.to_string(),
    })
}

fn bad_spec(name: Name, message: &str) -> ExperimentError {
    ExperimentError::BadSpec {
        experiment: name.name(),
        message: message.into(),
    }
}

/// The figures, curves and runs of one experiment (not the suite), from its
/// experiment file and the plan's robots, agents and seeds.
///
/// # Errors
/// An env or agent the experiment does not support.
pub fn plan_experiment(name: Name, plan: &Plan) -> Result<ExperimentSpec, ExperimentError> {
    let spec = spec_file(name)?;
    let envs = plan.envs.clone().unwrap_or_else(|| spec.envs.clone());
    let agents = plan.agents.clone().unwrap_or_else(|| spec.agents.clone());
    let n = plan.seeds;
    let t = &spec.run;
    let also = |env: EnvId| t.also.get(env.name()).cloned().unwrap_or_default();
    let run = |agent, env, features| RunSpec {
        agent,
        env,
        features,
        train: t.train,
        eval: t.eval,
        also: also(env),
        seed: 1,
    };
    let first_set = *t
        .features
        .first()
        .ok_or_else(|| bad_spec(name, "[run] features is empty"))?;
    // Every feature set of the experiment must exist on every robot it runs.
    let sets_on = |env: EnvId| -> Result<Vec<FeatureSet>, ExperimentError> {
        let has: Vec<FeatureSet> = t
            .features
            .iter()
            .copied()
            .filter(|f| sfcomp_core::task::feature_dim(env, *f).is_some())
            .collect();
        if has.len() < t.features.len() {
            return Err(ExperimentError::FeatureSets {
                experiment: name.name(),
                wanted: t
                    .features
                    .iter()
                    .map(|f| f.name())
                    .collect::<Vec<_>>()
                    .join(", "),
                env,
                has: has.iter().map(|f| f.name()).collect::<Vec<_>>().join(", "),
            });
        }
        Ok(has)
    };
    let mut figures = Vec::new();
    for fig in &spec.figure {
        let per_figure: Vec<Option<EnvId>> = match fig.per {
            None => vec![None],
            Some(Axis::Env) => envs.iter().copied().map(Some).collect(),
            Some(_) => return Err(bad_spec(name, "a figure is per env or one figure")),
        };
        for fig_env in per_figure {
            // (env, agent) of each panel.
            let owners: Vec<(EnvId, Option<Agent>)> = match (fig.panels, fig_env) {
                (Axis::Env, None) => envs.iter().map(|e| (*e, None)).collect(),
                (Axis::Agent, Some(e)) => agents.iter().map(|a| (e, Some(*a))).collect(),
                _ => {
                    return Err(bad_spec(
                        name,
                        "panels are per env in one figure, or per agent in a figure per env",
                    ))
                }
            };
            if let Some(e) = fig_env {
                sets_on(e)?;
            }
            let mut panels = Vec::new();
            for (env, agent) in owners {
                let sets = sets_on(env)?;
                for p in &fig.panel {
                    if p.only.as_ref().is_some_and(|o| !o.contains(&env)) {
                        continue;
                    }
                    let measure = p.measure.map_or(Measure::Eval, Measure::Also);
                    let curves = match (fig.curves, agent) {
                        (Axis::Agent, None) => agents
                            .iter()
                            .map(|a| curve(a.name(), &run(*a, env, first_set), n, measure.clone()))
                            .collect(),
                        (Axis::Features, Some(a)) => sets
                            .iter()
                            .map(|f| curve(f.name(), &run(a, env, *f), n, measure.clone()))
                            .collect(),
                        _ => {
                            return Err(bad_spec(
                                name,
                                "curves are per agent in panels per env, or per feature set in panels per agent",
                            ))
                        }
                    };
                    let title = p.titles.get(env.name()).unwrap_or(&p.title);
                    panels.push(PanelSpec {
                        id: fill(&p.id, Some(env), agent),
                        title: fill(title, Some(env), agent),
                        curves,
                    });
                }
            }
            figures.push(FigureSpec {
                stem: fill(&fig.stem, fig_env, None),
                title: fill(&fig.title, fig_env, None),
                panels,
            });
        }
    }
    let mut probes = Vec::new();
    if let Some(p) = &spec.probe {
        let agent = *agents.first().ok_or(ExperimentError::NoAgents)?;
        let source = |env| match &plan.from {
            Some(f) => ProbeSource::Folder(f.clone()),
            None => ProbeSource::Pool(run(agent, env, first_set)),
        };
        match p.kind {
            ProbeKind::Primitives => {
                if agent == Agent::Sac {
                    return Err(ExperimentError::PrimitivesNeedComposition);
                }
                for env in envs {
                    probes.push((probe::Probe::Primitives(env), source(env)));
                }
            }
            ProbeKind::Kappa => {
                if !matches!(agent, Agent::Dac | Agent::Dacgpi) {
                    return Err(ExperimentError::KappaNeedsDac);
                }
                // The probe's grid and model shape are those of the file's one env.
                if plan.envs.as_ref().is_some_and(|e| e != &spec.envs) {
                    return Err(ExperimentError::KappaEnv);
                }
                let env = *spec
                    .envs
                    .first()
                    .ok_or_else(|| bad_spec(name, "envs is empty"))?;
                probes.push((probe::Probe::Kappa, source(env)));
            }
        }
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

    #[test]
    fn every_experiment_file_parses_and_typos_are_refused() {
        for (name, text) in SPECS {
            let spec = parse_spec(name, text).unwrap_or_else(|e| panic!("{e}"));
            assert!(!spec.figure.is_empty() || spec.probe.is_some(), "{name:?}");
        }
        let e = parse_spec(Name::Single, &SPECS[2].1.replace("curves =", "curve ="))
            .unwrap_err()
            .to_string();
        assert!(e.contains("single.toml") && e.contains("curve"), "{e}");
    }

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
            seeds: 5,
            no_train: true,
            ..Plan::new(Name::Suite, std::path::Path::new("unused"))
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
