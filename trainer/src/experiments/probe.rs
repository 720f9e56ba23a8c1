//! Probes of a trained model (paper Fig. 4-5): what the primitives and the
//! composite do from one start state, and where kappa puts each primitive in
//! charge. Both drive the core's own [`Composer`] and robots, as the firmware would.
//!
//! A single primitive `i` is the MSF composite under the one-hot task `e_i`
//! (its gating `w / ||w||_1` is then exactly that primitive).

use super::output::write_file;
use super::plot::{self, HeatFigure, HeatMap, HeatRow, PlaneFigure, PlanePanel, Scale};
use super::ExperimentError;
use crate::config::{self, Agent};
use sfcomp_core::compose::{ComposeConfig, Composer, Mode, Rule};
use sfcomp_core::env::{Pointer2d, Pointmass2d, Robot, StepOutcome, EPISODE_STEPS};
use sfcomp_core::nets::CompositionModel;
use sfcomp_core::rng::seeded;
use sfcomp_core::task::{EnvId, FeatureSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Which probe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Probe {
    /// Trajectories of the primitives and their composite from a fixed start.
    Primitives(EnvId),
    /// Heat maps of the primitives' actions and of kappa over the plane (Pointmass2D-simple).
    Kappa,
}

/// Pointmass2D start state X0: at rest at the origin, goal at rest at (6, -4) m.
pub const PM_GOAL: [f32; 2] = [6.0, -4.0];
/// Pointer2D start state: at rest at the origin facing +x, goal at (6, 4) m with heading pi/2.
pub const PTR_GOAL: [f32; 2] = [6.0, 4.0];
/// Pointer2D goal heading (rad).
pub const PTR_GOAL_YAW: f32 = core::f32::consts::FRAC_PI_2;
/// Trajectories per Pointmass2D policy.
pub const TRAJECTORIES: usize = 20;
/// Heat map cells per side.
pub const GRID: usize = 41;
/// Heat map half-width (m).
pub const EXTENT: f32 = 20.0;

struct Traj {
    label: String,
    points: Vec<[f32; 3]>,
}

fn one_hot<const D: usize>(idx: &[usize]) -> [f32; D] {
    let mut w = [0.0; D];
    for &i in idx {
        if let Some(x) = w.get_mut(i) {
            *x = 1.0;
        }
    }
    w
}

/// Rolls `robot` for one episode with `rule` under `w`; stops early where it fails.
#[allow(clippy::too_many_arguments)]
fn rollout<const S: usize, const A: usize, const D: usize, R: Robot<S, A>>(
    model: &CompositionModel<'_, S, A, D>,
    start: &R,
    pose: impl Fn(&R) -> [f32; 3],
    w: &[f32; D],
    rule: Rule,
    mode: Mode,
    seed: u64,
    label: &str,
) -> Result<Traj, ExperimentError> {
    let mut robot = start.clone();
    let mut composer = Composer::<S, A, D>::new(ComposeConfig::default());
    let mut rng = seeded(seed);
    let mut points = vec![pose(&robot)];
    for _ in 0..EPISODE_STEPS {
        let a = composer
            .compose(model, &robot.observe(), w, rule, mode, &mut rng)
            .map_err(|source| ExperimentError::Compose {
                at: label.to_string(),
                source,
            })?;
        let out = robot.step(&a).map_err(|source| ExperimentError::Robot {
            at: label.to_string(),
            source,
        })?;
        points.push(pose(&robot));
        if out != StepOutcome::Running {
            break;
        }
    }
    Ok(Traj {
        label: label.to_string(),
        points,
    })
}

fn run_config(run: &Path) -> Result<config::Config, ExperimentError> {
    let p = run.join("config.toml");
    config::load(&p).map_err(|e| ExperimentError::SavedConfig(p, e))
}

fn read_model(run: &Path) -> Result<Vec<u8>, ExperimentError> {
    let p = run.join("model.sfc");
    crate::input::read_file(&p, crate::input::BLOB_BYTES).map_err(|e| ExperimentError::Io(p, e))
}

fn need(
    cfg: &config::Config,
    env: EnvId,
    features: FeatureSet,
    run: &Path,
) -> Result<Rule, ExperimentError> {
    if cfg.env != env || cfg.features != features {
        return Err(ExperimentError::ProbeRun {
            run: run.to_path_buf(),
            why: format!(
                "is a {}/{} run; this probe needs {env}/{features}",
                cfg.env, cfg.features
            ),
        });
    }
    cfg.agent.rule().ok_or_else(|| ExperimentError::ProbeRun {
        run: run.to_path_buf(),
        why: "is a SAC run: it has no primitives".into(),
    })
}

fn load_err(run: &Path) -> impl Fn(sfcomp_core::blob::BlobError) -> ExperimentError + '_ {
    move |e| ExperimentError::Blob(run.join("model.sfc"), e)
}

impl Probe {
    /// Runs the probe on `run` (a finished run folder) and writes its CSV and
    /// figure into `dir`; returns the files and a one-line summary.
    ///
    /// # Errors
    /// A run of the wrong env, features or agent; an unreadable model; a file error.
    pub fn draw(&self, run: &Path, dir: &Path) -> Result<(Vec<PathBuf>, String), ExperimentError> {
        let cfg = run_config(run)?;
        let (rule, agent) = (self.rule_for(&cfg, run)?, cfg.agent);
        match self {
            Probe::Primitives(EnvId::Pointmass2d) => primitives_pointmass(run, agent, rule, dir),
            Probe::Primitives(EnvId::Pointer2d) => primitives_pointer(run, agent, rule, dir),
            Probe::Primitives(e) => Err(ExperimentError::NoProbe(*e)),
            Probe::Kappa => kappa(run, agent, rule, dir),
        }
    }

    /// Whether the probe can read the finished run folder `run`, checked
    /// before anything is trained or written where the user names the folder
    /// (`--from`): a folder with a model.sfc and a config of the probe's env,
    /// features and agent.
    ///
    /// # Errors
    /// [`ExperimentError::ProbeRun`] saying what is missing or different,
    /// [`ExperimentError::SavedConfig`] for a config.toml that does not load.
    pub fn check(&self, run: &Path) -> Result<(), ExperimentError> {
        let why = if !run.exists() {
            Some("does not exist")
        } else if !run.is_dir() {
            Some("is not a folder (--from takes a run folder of `sfcomp train`)")
        } else if !run.join("model.sfc").is_file() {
            Some("has no model.sfc: is it a finished run? (`sfcomp train --resume --out` it to finish it)")
        } else {
            None
        };
        if let Some(why) = why {
            return Err(ExperimentError::ProbeRun {
                run: run.to_path_buf(),
                why: why.into(),
            });
        }
        let cfg = run_config(run)?;
        if let Probe::Primitives(env) = self {
            // One folder is one env's run; the experiment probes every env it plans.
            if cfg.env != *env {
                return Err(ExperimentError::ProbeRun {
                    run: run.to_path_buf(),
                    why: format!(
                        "is a {} run, and primitives probes {env} too: add --env {} to probe the run's env only",
                        cfg.env, cfg.env
                    ),
                });
            }
        }
        self.rule_for(&cfg, run).map(drop)
    }

    /// The rule the probe composes the model of `run` (whose config is
    /// `cfg`) with: its agent's, where the config is of the probe's env,
    /// features and agent.
    fn rule_for(&self, cfg: &config::Config, run: &Path) -> Result<Rule, ExperimentError> {
        match self {
            Probe::Primitives(env) => need(cfg, *env, FeatureSet::Regular, run),
            Probe::Kappa => {
                let rule = need(cfg, EnvId::Pointmass2d, FeatureSet::Simple, run)?;
                if !matches!(cfg.agent, Agent::Dac | Agent::Dacgpi) {
                    return Err(ExperimentError::ProbeRun {
                        run: run.to_path_buf(),
                        why: format!("is a {} run; kappa needs dac or dacgpi", cfg.agent),
                    });
                }
                Ok(rule)
            }
        }
    }
}

fn write_trajs(path: &Path, trajs: &[(usize, Traj)]) -> Result<(), ExperimentError> {
    let mut csv = String::from("policy,trajectory,step,x,y,yaw\n");
    for (k, t) in trajs {
        for (i, p) in t.points.iter().enumerate() {
            let _ = writeln!(
                csv,
                "{},{k},{i},{:.4},{:.4},{:.4}",
                t.label, p[0], p[1], p[2]
            );
        }
    }
    write_file(path, &csv)
}

fn primitives_pointmass(
    run: &Path,
    agent: Agent,
    rule: Rule,
    dir: &Path,
) -> Result<(Vec<PathBuf>, String), ExperimentError> {
    let blob = read_model(run)?;
    let model = CompositionModel::<7, 2, 6>::from_bytes(&blob).map_err(load_err(run))?;
    let start = Pointmass2d::new([0.0; 2], [0.0; 2], PM_GOAL, [0.0; 2]);
    let pose = |r: &Pointmass2d| [r.pos[0], r.pos[1], 0.0];
    // Features 0 and 1 are -|dx| and -|dy|: the x and y primitives; both together is "p 1".
    let policies = [
        ("x-primitive", one_hot::<6>(&[0]), Rule::Msf),
        ("y-primitive", one_hot::<6>(&[1]), Rule::Msf),
        ("composite", one_hot::<6>(&[0, 1]), rule),
    ];
    let mut trajs = Vec::new();
    for (p, (label, w, r)) in policies.iter().enumerate() {
        for k in 0..TRAJECTORIES {
            let seed = 1000 * p as u64 + k as u64;
            trajs.push((
                k,
                rollout(&model, &start, pose, w, *r, Mode::Explore, seed, label)?,
            ));
        }
    }
    let csv = dir.join("primitives-pointmass2d.csv");
    write_trajs(&csv, &trajs)?;
    let mut summary = format!(
        "primitives pointmass2d ({} composite, goal {:?} m):",
        agent, PM_GOAL
    );
    let mut panels = Vec::new();
    for (label, _, _) in &policies {
        let ends: Vec<[f32; 3]> = trajs
            .iter()
            .filter(|(_, t)| t.label == *label)
            .filter_map(|(_, t)| t.points.last().copied())
            .collect();
        let stat = |i: usize| {
            let v: Vec<f64> = ends.iter().map(|e| f64::from(e[i])).collect();
            super::mean_sd(&v)
        };
        let ((mx, sx), (my, sy)) = (stat(0), stat(1));
        let dist = ends
            .iter()
            .map(|e| f64::from((e[0] - PM_GOAL[0]).hypot(e[1] - PM_GOAL[1])))
            .sum::<f64>()
            / ends.len().max(1) as f64;
        let _ = write!(
            summary,
            " {label} end x {mx:.2}+-{sx:.2}, y {my:.2}+-{sy:.2}, mean distance to goal {dist:.2} m;"
        );
        panels.push(PlanePanel {
            title: format!("{label}: {} sampled trajectories", ends.len()),
            paths: trajs
                .iter()
                .filter(|(_, t)| t.label == *label)
                .map(|(_, t)| {
                    (
                        (*label).to_string(),
                        t.points
                            .iter()
                            .map(|p| (f64::from(p[0]), f64::from(p[1])))
                            .collect(),
                    )
                })
                .collect(),
            points: vec![
                (
                    "end positions".into(),
                    4,
                    ends.iter()
                        .map(|e| (f64::from(e[0]), f64::from(e[1])))
                        .collect(),
                ),
                ("start X0".into(), 6, vec![(0.0, 0.0)]),
                (
                    "goal".into(),
                    7,
                    vec![(f64::from(PM_GOAL[0]), f64::from(PM_GOAL[1]))],
                ),
            ],
        });
    }
    let fig = PlaneFigure {
        title: format!(
            "Pointmass2D primitives and their {} composite (w = e_x, e_y, e_x + e_y)",
            agent
        ),
        panels,
    };
    let mut files = plot::save(&fig, &dir.join("primitives-pointmass2d")).map_err(|e| {
        ExperimentError::Figure {
            figure: "primitives-pointmass2d".into(),
            message: e.to_string(),
        }
    })?;
    files.push(csv);
    Ok((files, summary))
}

fn primitives_pointer(
    run: &Path,
    agent: Agent,
    rule: Rule,
    dir: &Path,
) -> Result<(Vec<PathBuf>, String), ExperimentError> {
    let blob = read_model(run)?;
    let model = CompositionModel::<10, 2, 5>::from_bytes(&blob).map_err(load_err(run))?;
    let start = Pointer2d::new([0.0; 2], [0.0; 2], 0.0, 0.0, PTR_GOAL, 0.0, PTR_GOAL_YAW);
    let pose = |r: &Pointer2d| [r.pos[0], r.pos[1], r.yaw];
    // Feature 0 is -||dp|| (position), feature 2 is -|yaw error| (angle).
    let policies = [
        ("position-primitive", one_hot::<5>(&[0]), Rule::Msf),
        ("angle-primitive", one_hot::<5>(&[2]), Rule::Msf),
        ("composite", one_hot::<5>(&[0, 2]), rule),
    ];
    let mut trajs = Vec::new();
    for (p, (label, w, r)) in policies.iter().enumerate() {
        trajs.push((
            0,
            rollout(&model, &start, pose, w, *r, Mode::Exploit, p as u64, label)?,
        ));
    }
    let csv = dir.join("primitives-pointer2d.csv");
    write_trajs(&csv, &trajs)?;
    let mut summary = format!(
        "primitives pointer2d ({} composite, goal {:?} m, heading {:.2} rad):",
        agent, PTR_GOAL, PTR_GOAL_YAW
    );
    let mut panels = Vec::new();
    for (_, t) in &trajs {
        let end = t.points.last().copied().unwrap_or([0.0; 3]);
        let dist = (end[0] - PTR_GOAL[0]).hypot(end[1] - PTR_GOAL[1]);
        let yaw_err = sfcomp_core::env::wrap_angle(end[2] - PTR_GOAL_YAW).abs();
        let _ = write!(
            summary,
            " {} ends {dist:.2} m from the goal, heading error {yaw_err:.2} rad;",
            t.label
        );
        let mut paths = vec![(
            t.label.clone(),
            t.points
                .iter()
                .map(|p| (f64::from(p[0]), f64::from(p[1])))
                .collect(),
        )];
        // Heading ticks every 25 steps.
        for p in t.points.iter().step_by(25) {
            let (x, y, a) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            paths.push((
                t.label.clone(),
                vec![(x, y), (x + 0.8 * a.cos(), y + 0.8 * a.sin())],
            ));
        }
        panels.push(PlanePanel {
            title: format!(
                "{}: end {dist:.1} m, heading error {yaw_err:.2} rad",
                t.label
            ),
            paths,
            points: vec![
                ("start".into(), 6, vec![(0.0, 0.0)]),
                (
                    "goal".into(),
                    7,
                    vec![(f64::from(PTR_GOAL[0]), f64::from(PTR_GOAL[1]))],
                ),
            ],
        });
    }
    let fig = PlaneFigure {
        title: format!(
            "Pointer2D position and angle primitives and their {} composite (ticks: heading)",
            agent
        ),
        panels,
    };
    let mut files = plot::save(&fig, &dir.join("primitives-pointer2d")).map_err(|e| {
        ExperimentError::Figure {
            figure: "primitives-pointer2d".into(),
            message: e.to_string(),
        }
    })?;
    files.push(csv);
    Ok((files, summary))
}

fn kappa(
    run: &Path,
    agent: Agent,
    rule: Rule,
    dir: &Path,
) -> Result<(Vec<PathBuf>, String), ExperimentError> {
    let blob = read_model(run)?;
    let model = CompositionModel::<7, 2, 2>::from_bytes(&blob).map_err(load_err(run))?;
    let w = [1.0f32, 1.0];
    let n = GRID;
    let step = 2.0 * EXTENT / n as f32;
    // maps[0..4]: action of head h, component k; maps[4..8]: kappa[h][k].
    let mut maps = vec![vec![0.0f64; n * n]; 8];
    let mut csv = String::from("dx,dy,head,component,action,kappa\n");
    let mut own = [0usize; 2];
    let mut rng = seeded(0);
    for iy in 0..n {
        for ix in 0..n {
            let dx = -EXTENT + (ix as f32 + 0.5) * step;
            let dy = -EXTENT + (iy as f32 + 0.5) * step;
            let robot = Pointmass2d::new([0.0; 2], [0.0; 2], [dx, dy], [0.0; 2]);
            let obs = robot.observe();
            let mut c = Composer::<7, 2, 2>::new(ComposeConfig::default());
            c.compose(&model, &obs, &w, rule, Mode::Exploit, &mut rng)
                .map_err(|source| ExperimentError::Compose {
                    at: format!("composing at ({dx}, {dy})"),
                    source,
                })?;
            // The smoothed impact of a robot held at this state: P = P_now.
            let p_now = c.diagnostics().impact.map(|r| r.map(|v| 2.0 * v));
            c.set_impact_state(p_now);
            c.compose(&model, &obs, &w, rule, Mode::Exploit, &mut rng)
                .map_err(|source| ExperimentError::Compose {
                    at: format!("composing at ({dx}, {dy})"),
                    source,
                })?;
            let d = c.diagnostics();
            for h in 0..2 {
                for k in 0..2 {
                    let cell = iy * n + ix;
                    maps[2 * h + k][cell] = f64::from(d.candidates[h][k]);
                    maps[4 + 2 * h + k][cell] = f64::from(d.kappa[h][k]);
                    let _ = writeln!(
                        csv,
                        "{dx:.3},{dy:.3},{h},{k},{:.5},{:.5}",
                        d.candidates[h][k], d.kappa[h][k]
                    );
                }
            }
            for (k, o) in own.iter_mut().enumerate() {
                // Does head k (the k-axis primitive) hold the largest kappa for component k?
                if d.kappa[k][k] >= d.kappa[1 - k][k] {
                    *o += 1;
                }
            }
        }
    }
    let path = dir.join("kappa.csv");
    write_file(&path, &csv)?;
    let axis = ["x", "y"];
    let row = |first: usize, title: &dyn Fn(&str, &str) -> String| -> Vec<HeatMap> {
        let mut v = Vec::new();
        for h in 0..2 {
            for k in 0..2 {
                v.push(HeatMap {
                    title: title(axis[h], axis[k]),
                    n,
                    extent: f64::from(EXTENT),
                    values: maps[first + 2 * h + k].clone(),
                });
            }
        }
        v
    };
    let fig = HeatFigure {
        title: format!(
            "Pointmass2D-simple ({}): primitives' actions and kappa, w = (1, 1), robot at rest",
            agent
        ),
        axes: ("goal dx (m)".into(), "goal dy (m)".into()),
        rows: vec![
            // Actions live in [-1, 1]: one fixed scale, so the panels compare.
            HeatRow {
                label: "action component".into(),
                scale: Scale::Fixed(-1.0, 1.0),
                maps: row(0, &|h, k| format!("{h}-primitive: action a_{k}")),
            },
            HeatRow {
                label: "kappa".into(),
                scale: Scale::ZeroToMax,
                maps: row(4, &|h, k| format!("kappa: {h}-primitive, a_{k}")),
            },
        ],
    };
    let mut files = plot::save(&fig, &dir.join("kappa")).map_err(|e| ExperimentError::Figure {
        figure: "kappa".into(),
        message: e.to_string(),
    })?;
    files.push(path);
    let cells = (n * n) as f64;
    let summary = format!(
        "kappa ({}, pointmass2d/simple): the x-primitive has the larger kappa on a_x at {:.0}% of {} grid points, the y-primitive on a_y at {:.0}%",
        agent,
        100.0 * own[0] as f64 / cells,
        n * n,
        100.0 * own[1] as f64 / cells
    );
    Ok((files, summary))
}
