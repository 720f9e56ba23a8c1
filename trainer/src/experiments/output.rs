//! Output: curves.csv, final.csv and the curve figures of an experiment, and the
//! report of what was written.

use super::aggregate::{aggregate, mean_sd, measure_of, FinalRow};
use super::plan::{ExperimentSpec, Measure, PanelSpec};
use super::plot::{self, Curve, CurveFigure, CurvePanel};
use super::pool::RunRecord;
use super::{ExperimentError, Name, Plan};
use crate::config;
use crate::running::progress;
use crate::running::train::{self, Metrics};
use serde::Serialize;
use sfcomp_core::env::EPISODE_STEPS;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What an experiment wrote.
#[derive(Clone, Debug, Serialize)]
pub struct ExperimentReport {
    /// Which.
    pub experiment: Name,
    /// Its folder.
    pub out: PathBuf,
    /// Files written.
    pub files: Vec<PathBuf>,
    /// Final returns per curve.
    pub finals: Vec<FinalRow>,
    /// The runs and how they went.
    pub runs: Vec<RunRecord>,
    /// Probe summaries.
    pub probes: Vec<String>,
    /// Per panel, what its returns are over and their scale.
    pub scales: Vec<PanelScale>,
}

/// What the returns of one panel are over, and the random and best figures.
#[derive(Clone, Debug, Serialize)]
pub struct PanelScale {
    /// Panel id.
    pub panel: String,
    /// `eval: mean of 128 robots (seed 1000000), one 500-step episode, ...`.
    pub over: String,
    /// `scale: random about -5183, best about +2900 (at most 5000) (docs/robots.md)`.
    pub scale: String,
}

/// The [`PanelScale`] of a panel, from the config of its first run that exists.
fn panel_scale(p: &PanelSpec, runs: &Path) -> Option<PanelScale> {
    let (c, dir) = p
        .curves
        .iter()
        .flat_map(|c| c.runs.iter().map(move |r| (c, runs.join(r.dir_name()))))
        .find(|(_, d)| d.join("config.toml").is_file())?;
    let cfg = config::load(&dir.join("config.toml")).ok()?;
    let task = match c.measure {
        Measure::Also(t) => t,
        Measure::Eval => cfg.eval_task,
    };
    Some(PanelScale {
        panel: p.id.clone(),
        over: progress::eval_over(cfg.eval_robots, cfg.eval_seed, task),
        scale: progress::eval_scale(cfg.env, cfg.features, task),
    })
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

pub(super) fn write_file(path: &Path, text: &str) -> Result<(), ExperimentError> {
    crate::running::checkpoint::write_atomic(path, text.as_bytes())
        .map_err(|e| ExperimentError::Write(path.to_path_buf(), e))
}

/// The x axis of every curve: training episodes.
fn x_label(cfg_robots: Option<usize>) -> String {
    match cfg_robots {
        Some(n) => format!("training episodes ({EPISODE_STEPS} steps of {n} robots)"),
        None => format!("training episodes ({EPISODE_STEPS} steps)"),
    }
}

/// The return of uniform random actions on a panel's evaluation (the same
/// robots as its runs' evaluations), from the config of its first trained run.
fn random_return(p: &PanelSpec, runs: &Path) -> Result<Option<f32>, ExperimentError> {
    // Any trained run of the panel: they share the evaluation robots and task.
    let Some((c, dir)) = p
        .curves
        .iter()
        .flat_map(|c| c.runs.iter().map(move |r| (c, runs.join(r.dir_name()))))
        .find(|(_, d)| d.join("config.toml").is_file())
    else {
        return Ok(None);
    };
    let path = dir.join("config.toml");
    let mut cfg = config::load(&path).map_err(|e| ExperimentError::SavedConfig(path.clone(), e))?;
    if let Measure::Also(t) = c.measure {
        cfg.eval_task = t;
    }
    let setup = train::eval_setup(&cfg)?;
    let r = train::evaluate_blob(
        &cfg,
        &setup,
        Vec::new(),
        crate::running::rollout::Policy::Random,
    )
    .map_err(|source| ExperimentError::RandomBaseline {
        panel: p.id.clone(),
        source,
    })?;
    Ok(Some(r.mean_return))
}

/// What [`write_curves`] wrote: the files, the final rows, each panel's scale.
pub(super) type Written = (Vec<PathBuf>, Vec<FinalRow>, Vec<PanelScale>);

/// Aggregates and draws the curve figures of `exp` into `dir`. The curves
/// show every run's evaluations so far; the final and best returns
/// (final.csv) come from the runs `finished` says have trained to their end
/// only, so that a stopped or missing run's last evaluation is never
/// reported as its final one.
pub(super) fn write_curves(
    exp: &ExperimentSpec,
    plan: &Plan,
    dir: &Path,
    robots: Option<usize>,
    finished: &dyn Fn(&str) -> bool,
) -> Result<Written, ExperimentError> {
    let mut files = Vec::new();
    let mut finals = Vec::new();
    let mut scales = Vec::new();
    let mut csv = String::from(
        "experiment,figure,panel,curve,measure,episode,robot_steps,seeds,mean,sd,two_sd,lower,upper,wall_s\n",
    );
    for fig in &exp.figures {
        let mut panels = Vec::new();
        for p in &fig.panels {
            let mut curves = Vec::new();
            for c in &p.curves {
                let (points, metrics) = aggregate(c, &plan.runs)?;
                let measure = c.measure.column();
                for q in &points {
                    let _ = writeln!(
                        csv,
                        "{},{},{},{},{},{},{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.1}",
                        exp.name.name(),
                        fig.stem,
                        p.id,
                        csv_field(&c.label),
                        measure,
                        q.episode,
                        q.robot_steps,
                        q.seeds,
                        q.mean,
                        q.sd,
                        2.0 * q.sd,
                        q.mean - 2.0 * q.sd,
                        q.mean + 2.0 * q.sd,
                        q.wall_s
                    );
                }
                let per_seed = |pick: &dyn Fn(&[Metrics]) -> Option<f64>| -> Vec<f64> {
                    metrics
                        .iter()
                        .filter(|(run, _)| finished(run))
                        .filter_map(|(_, m)| pick(m))
                        .collect()
                };
                let last = per_seed(&|m| m.last().and_then(|x| measure_of(x, &c.measure)));
                let first = per_seed(&|m| m.first().and_then(|x| measure_of(x, &c.measure)));
                let best = per_seed(&|m| {
                    m.iter()
                        .filter_map(|x| measure_of(x, &c.measure))
                        .max_by(f64::total_cmp)
                });
                let wall = per_seed(&|m| m.last().map(|x| x.wall_s));
                let (fm, fsd) = mean_sd(&last);
                let (bm, bsd) = mean_sd(&best);
                if !last.is_empty() {
                    finals.push(FinalRow {
                        figure: fig.stem.clone(),
                        panel: p.id.clone(),
                        curve: c.label.clone(),
                        seeds: last.len(),
                        first_mean: mean_sd(&first).0,
                        final_mean: fm,
                        final_two_sd: 2.0 * fsd,
                        best_mean: bm,
                        best_two_sd: 2.0 * bsd,
                        wall_s: mean_sd(&wall).0,
                    });
                }
                if !points.is_empty() {
                    curves.push(Curve {
                        label: c.label.clone(),
                        seeds: points.iter().map(|q| q.seeds).max().unwrap_or(0),
                        x: points.iter().map(|q| q.episode).collect(),
                        mean: points.iter().map(|q| q.mean).collect(),
                        lower: points.iter().map(|q| q.mean - 2.0 * q.sd).collect(),
                        upper: points.iter().map(|q| q.mean + 2.0 * q.sd).collect(),
                    });
                }
            }
            scales.extend(panel_scale(p, &plan.runs));
            let random = random_return(p, &plan.runs)?;
            if let Some(r) = random {
                let _ = writeln!(
                    csv,
                    "{},{},{},random,{},0,0,1,{r:.3},0,0,{r:.3},{r:.3},0",
                    exp.name.name(),
                    fig.stem,
                    p.id,
                    p.curves
                        .first()
                        .map_or_else(|| Measure::Eval.column(), |c| c.measure.column())
                );
                finals.push(FinalRow {
                    figure: fig.stem.clone(),
                    panel: p.id.clone(),
                    curve: "random".into(),
                    seeds: 1,
                    first_mean: f64::from(r),
                    final_mean: f64::from(r),
                    final_two_sd: 0.0,
                    best_mean: f64::from(r),
                    best_two_sd: 0.0,
                    wall_s: 0.0,
                });
            }
            panels.push(CurvePanel {
                title: p.title.clone(),
                x_label: x_label(robots),
                y_label: "eval return (mean over robots, one episode)".into(),
                curves,
                reference: random.map(|r| ("uniform random actions".to_string(), f64::from(r))),
            });
        }
        let figure = CurveFigure {
            title: format!("{} (mean and +-2 sd over seeds)", fig.title),
            columns: if panels.len() == 4 { 2 } else { 3 },
            panels,
        };
        let paths =
            plot::save(&figure, &dir.join(&fig.stem)).map_err(|e| ExperimentError::Figure {
                figure: fig.stem.clone(),
                message: e.to_string(),
            })?;
        files.extend(paths);
    }
    if !exp.figures.is_empty() {
        let path = dir.join("curves.csv");
        write_file(&path, &csv)?;
        files.push(path);
        let mut t = String::from(
            "experiment,figure,panel,curve,seeds,first_mean,final_mean,final_two_sd,best_mean,best_two_sd,wall_s\n",
        );
        for r in &finals {
            let _ = writeln!(
                t,
                "{},{},{},{},{},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1}",
                exp.name.name(),
                r.figure,
                r.panel,
                csv_field(&r.curve),
                r.seeds,
                r.first_mean,
                r.final_mean,
                r.final_two_sd,
                r.best_mean,
                r.best_two_sd,
                r.wall_s
            );
        }
        let path = dir.join("final.csv");
        write_file(&path, &t)?;
        files.push(path);
    }
    Ok((files, finals, scales))
}
