//! What the page shows: a blob, 1 to 256 robots flying it, the task they fly
//! and what the composition computed for each of them at the last step.
//!
//! One control step of the scene, for every robot `i`:
//!
//! ```text
//! s_i      = robot_i.observe()
//! w_i      = the sliders' w, or the mixture's (navigation / hover by distance)
//! a_i      = Policy::act(composer_i, s_i, w_i, mode, rng_i)   (the core's one entry point)
//! robot_i.step(a_i); r_i = phi(s'_i) . w_i; return_i += r_i
//! done?    reset robot_i and composer_i from rng_i
//! ```
//!
//! Actions are computed for all robots before any moves: an error (a
//! non-finite value anywhere in the composition) moves nothing and changes no
//! state, and says which robot and which stage.

use serde::Serialize;
use sfcomp_core::blob::OwnedBlob;
use sfcomp_core::rng::{stream, DefaultRng};
use sfcomp_core::task::{dot, FeatureMap, POINTER_GROUPS, POINTMASS_GROUPS};
use sfcomp_core::{
    with_shape, ComposeConfig, Composer, EnvId, Mixture, Mode, ModelKind, Policy, Robot, Rule,
    Shape,
};

use crate::pose::{Pose, POSE};
use crate::ViewerError;

/// Most robots one scene flies.
pub const MAX_ROBOTS: usize = 256;
/// Robots of a freshly loaded scene.
pub const DEFAULT_ROBOTS: usize = 16;

/// The task the robots fly.
#[derive(Clone, Debug)]
enum Flying {
    /// One `w` for every robot and step.
    Weights(Vec<f32>),
    /// The blob's mixture (the core's `ModelInfo::mixture`): navigation
    /// beyond its switch distance, hover within.
    Mixture,
}

/// The task of one step, typed for the model's shape.
enum TaskNow<const D: usize> {
    Fixed([f32; D]),
    Mixture(Mixture<[f32; D]>),
}

impl<const D: usize> TaskNow<D> {
    fn of<const S: usize, const A: usize>(
        flying: &Flying,
        policy: &Policy<'_, S, A, D>,
    ) -> Result<Self, ViewerError> {
        let task = |e: String| ViewerError::Task(e);
        match flying {
            // `set_weights` checked the length: the conversion cannot fail.
            Flying::Weights(w) => w
                .as_slice()
                .try_into()
                .map(TaskNow::Fixed)
                .map_err(|_| task(format!("the task has {} weights, not {D}", w.len()))),
            Flying::Mixture => policy
                .info()
                .mixture()
                .map(TaskNow::Mixture)
                .map_err(|e| task(e.to_string())),
        }
    }

    /// The weights a robot acts under at observation `obs`.
    fn weights(&self, obs: &[f32]) -> Result<[f32; D], ViewerError> {
        match self {
            TaskNow::Fixed(w) => Ok(*w),
            TaskNow::Mixture(m) => m
                .select(obs)
                .map(|(_, w)| *w)
                .map_err(|e| ViewerError::Task(e.to_string())),
        }
    }
}

/// What the last step computed, flat and row-major per robot, for the page
/// to read (as `Float32Array`s over the module's memory).
#[derive(Clone, Debug, Default)]
pub struct Frame {
    /// `[n, 8]`: x, y, z, yaw, goal x, goal y, goal z, goal yaw.
    pub pose: Vec<f32>,
    /// `[n, A]`: the action each robot flew.
    pub action: Vec<f32>,
    /// `[n, H, A]`: each primitive's candidate action (composition models).
    pub candidates: Vec<f32>,
    /// `[n, H, A]`: kappa, how much head j owns action component k (DAC, DAC-GPI).
    pub kappa: Vec<f32>,
    /// `[n, A]`: the head whose candidate gave each component (SF-GPI, DAC-GPI).
    pub chosen: Vec<f32>,
    /// `[n, d]`: the task weights each robot flew under (the mixture's phase).
    pub weights: Vec<f32>,
    /// `[n]`: the return of the running episode.
    pub ret: Vec<f32>,
    /// `[n]`: steps of the running episode.
    pub steps: Vec<f32>,
}

/// The blob's description, for the page's controls (sent as JSON).
#[derive(Clone, Debug, Serialize)]
pub struct Info {
    pub env: &'static str,
    pub features: &'static str,
    pub kind: &'static str,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub feature_dim: usize,
    /// Policy heads: one per feature (composition), one (SAC).
    pub heads: usize,
    /// One label per feature, in `w`'s order (e.g. `p x`, `|v|`, `success`).
    pub feature_labels: Vec<String>,
    /// The blob's task presets, by the page's button names.
    pub presets: Presets,
    /// Rules the blob can fly (`sac` alone for a SAC blob).
    pub rules: Vec<&'static str>,
}

/// The blob's task presets.
#[derive(Clone, Debug, Serialize)]
pub struct Presets {
    pub velocity: Vec<f32>,
    pub navigation: Vec<f32>,
    pub hover: Vec<f32>,
    /// The mixture's switch distance (m).
    pub switch_distance: f32,
}

/// A blob and the robots flying it.
pub struct Scene {
    blob: OwnedBlob,
    shape: Shape,
    kind: ModelKind,
    rule: Option<Rule>,
    mode: Mode,
    flying: Flying,
    seed: u64,
    fleet: Box<dyn Fleet>,
    frame: Frame,
}

impl Scene {
    /// `bytes` as a blob (the core's loader names what is wrong), flown by
    /// [`DEFAULT_ROBOTS`] robots with DAC-GPI (a composition blob) or its
    /// policy (SAC), deterministically, on the blob's navigation task.
    ///
    /// # Errors
    /// [`ViewerError::Blob`] with the loader's message.
    pub fn load(bytes: &[u8]) -> Result<Self, ViewerError> {
        let blob = OwnedBlob::parse(bytes).map_err(|e| ViewerError::Blob(e.to_string()))?;
        let h = blob.blob().header().clone();
        let shape = Shape::of(h.env, h.features).ok_or_else(|| {
            ViewerError::Blob(format!(
                "no model shape for {} with {} features",
                h.env.name(),
                h.features.name()
            ))
        })?;
        let rule = match h.kind {
            ModelKind::Composition => Some(Rule::DacGpi),
            ModelKind::Sac => None,
        };
        // Checked here once, so that a step cannot meet a refusal later.
        policy_check(&blob, shape, rule)?;
        let nav = h.tasks.eval_nav.to_vec();
        let mut scene = Self {
            blob,
            shape,
            kind: h.kind,
            rule,
            mode: Mode::Exploit,
            flying: Flying::Weights(nav),
            seed: 0,
            fleet: new_fleet(shape, DEFAULT_ROBOTS)?,
            frame: Frame::default(),
        };
        scene.reset(0);
        Ok(scene)
    }

    /// The blob's description.
    pub fn info(&self) -> Info {
        let blob = self.blob.blob();
        let h = blob.header();
        let heads = self.shape.heads(self.kind);
        Info {
            env: self.shape.env().name(),
            features: self.shape.features().name(),
            kind: self.kind.name(),
            obs_dim: self.shape.obs_dim(),
            action_dim: self.shape.action_dim(),
            feature_dim: self.shape.feature_dim(),
            heads,
            feature_labels: feature_labels(self.shape),
            presets: Presets {
                velocity: h.tasks.train.to_vec(),
                navigation: h.tasks.eval_nav.to_vec(),
                hover: h.tasks.eval_hov.to_vec(),
                switch_distance: h.tasks.switch_distance,
            },
            rules: match self.kind {
                ModelKind::Composition => Rule::ALL.iter().map(|r| r.name()).collect(),
                ModelKind::Sac => vec!["sac"],
            },
        }
    }

    /// Number of robots.
    pub fn robots(&self) -> usize {
        self.fleet.len()
    }

    /// `n` robots (1 to [`MAX_ROBOTS`]), all freshly reset from the scene's seed.
    ///
    /// # Errors
    /// [`ViewerError::Robots`] outside that range; nothing changes then.
    pub fn set_robots(&mut self, n: usize) -> Result<(), ViewerError> {
        if !(1..=MAX_ROBOTS).contains(&n) {
            return Err(ViewerError::Robots { got: n });
        }
        self.fleet = new_fleet(self.shape, n)?;
        self.reset(self.seed);
        Ok(())
    }

    /// Every robot reset: robot `i` draws its start, its goal and its
    /// exploration noise from the core's stream `(seed, i)`.
    pub fn reset(&mut self, seed: u64) {
        self.seed = seed;
        self.fleet.reset(seed);
        self.fleet.observe(&mut self.frame);
    }

    /// The composition rule, by name (`sfgpi`, `msf`, `sfcpi`, `dac`,
    /// `dacgpi`; `sac` for a SAC blob). The robots keep flying; DAC's
    /// smoothed impact starts from zero.
    ///
    /// # Errors
    /// [`ViewerError::Rule`] for an unknown name or one the blob cannot fly.
    pub fn set_rule(&mut self, name: &str) -> Result<(), ViewerError> {
        let rule = match (name, self.kind) {
            ("sac", ModelKind::Sac) => None,
            (_, ModelKind::Composition) => Some(Rule::from_name(name).ok_or_else(|| {
                ViewerError::Rule(format!(
                    "unknown rule `{name}` (expected sfgpi, msf, sfcpi, dac or dacgpi)"
                ))
            })?),
            (_, ModelKind::Sac) => {
                return Err(ViewerError::Rule(format!(
                    "a SAC blob flies its own policy, not `{name}`"
                )))
            }
        };
        policy_check(&self.blob, self.shape, rule)?;
        self.rule = rule;
        self.fleet.reset_composers();
        Ok(())
    }

    /// Deterministic (`false`) or sampled (`true`) actions.
    pub fn set_explore(&mut self, explore: bool) {
        self.mode = if explore {
            Mode::Explore
        } else {
            Mode::Exploit
        };
    }

    /// One `w` for every robot from now on.
    ///
    /// # Errors
    /// [`ViewerError::Task`] for a wrong length or a non-finite weight.
    pub fn set_weights(&mut self, w: &[f32]) -> Result<(), ViewerError> {
        let d = self.shape.feature_dim();
        if w.len() != d {
            return Err(ViewerError::Task(format!(
                "the task has {} weights, the blob's features {d}",
                w.len()
            )));
        }
        if let Some(i) = w.iter().position(|v| !v.is_finite()) {
            return Err(ViewerError::Task(format!("weight {i} is {}", w[i])));
        }
        self.flying = Flying::Weights(w.to_vec());
        Ok(())
    }

    /// The blob's mixture task: navigation while the goal is farther than the
    /// blob's switch distance, hover within it.
    ///
    /// # Errors
    /// [`ViewerError::Task`] if the core refuses the blob's mixture (only a
    /// blob the loader would refuse has such presets).
    pub fn set_mixture(&mut self) -> Result<(), ViewerError> {
        let b = self.blob.blob();
        with_shape!(self.shape, |S, A, D, Rb| {
            let policy = Policy::<S, A, D>::from_blob(&b, self.rule)
                .map_err(|e| ViewerError::Rule(e.to_string()))?;
            TaskNow::of(&Flying::Mixture, &policy)?;
        });
        self.flying = Flying::Mixture;
        Ok(())
    }

    /// Every robot's goal to `(x, y)` (metres, world frame; a 3-D goal keeps
    /// its height). Robots keep their state.
    ///
    /// # Errors
    /// [`ViewerError::Goal`] for a non-finite point.
    pub fn set_goal(&mut self, x: f32, y: f32) -> Result<(), ViewerError> {
        if !(x.is_finite() && y.is_finite()) {
            return Err(ViewerError::Goal { x, y });
        }
        self.fleet.set_goal(x, y);
        self.fleet.observe(&mut self.frame);
        Ok(())
    }

    /// One control step of every robot.
    ///
    /// # Errors
    /// [`ViewerError::Act`] naming the robot and the core's reason; then no
    /// robot moved and no state changed.
    pub fn step(&mut self) -> Result<(), ViewerError> {
        let blob = self.blob.blob();
        let step = Step {
            blob: &blob,
            rule: self.rule,
            mode: self.mode,
            flying: &self.flying,
        };
        self.fleet.step(&step, &mut self.frame)
    }

    /// What the last step (or reset) computed.
    pub fn frame(&self) -> &Frame {
        &self.frame
    }
}

/// The policy this blob and rule give, or the core's refusal.
fn policy_check(blob: &OwnedBlob, shape: Shape, rule: Option<Rule>) -> Result<(), ViewerError> {
    let b = blob.blob();
    with_shape!(shape, |S, A, D, Rb| {
        Policy::<S, A, D>::from_blob(&b, rule)
            .map(|_| ())
            .map_err(|e| ViewerError::Rule(e.to_string()))
    })
}

fn feature_labels(shape: Shape) -> Vec<String> {
    let Ok(map) = FeatureMap::new(shape.env(), shape.features()) else {
        return Vec::new();
    };
    let names = match shape.env() {
        EnvId::Pointer2d => POINTER_GROUPS,
        EnvId::Pointmass2d | EnvId::Pointmass3d => POINTMASS_GROUPS,
    };
    let axes = ["x", "y", "z"];
    let mut out = Vec::new();
    for (name, count) in names.iter().zip(map.layout()) {
        if count == 1 {
            out.push((*name).to_string());
        } else {
            out.extend(axes.iter().take(count).map(|a| format!("{name} {a}")));
        }
    }
    out
}

/// What one step needs besides the robots.
struct Step<'a, 'b> {
    blob: &'a sfcomp_core::Blob<'b>,
    rule: Option<Rule>,
    mode: Mode,
    flying: &'a Flying,
}

/// The robots of one model shape.
trait Fleet {
    fn len(&self) -> usize;
    fn reset(&mut self, seed: u64);
    fn reset_composers(&mut self);
    fn set_goal(&mut self, x: f32, y: f32);
    fn observe(&self, frame: &mut Frame);
    fn step(&mut self, step: &Step<'_, '_>, frame: &mut Frame) -> Result<(), ViewerError>;
}

fn new_fleet(shape: Shape, n: usize) -> Result<Box<dyn Fleet>, ViewerError> {
    let map = FeatureMap::new(shape.env(), shape.features())
        .map_err(|e| ViewerError::Blob(e.to_string()))?;
    Ok(with_shape!(shape, |S, A, D, Rb| {
        Box::new(Robots::<Rb, S, A, D>::new(map, n)) as Box<dyn Fleet>
    }))
}

/// One robot: its body, its composition state and its random stream.
#[derive(Clone)]
struct Unit<Rb, const S: usize, const A: usize, const D: usize> {
    robot: Rb,
    composer: Composer<S, A, D>,
    rng: DefaultRng,
    ret: f32,
}

struct Robots<Rb, const S: usize, const A: usize, const D: usize> {
    map: FeatureMap,
    units: Vec<Unit<Rb, S, A, D>>,
    /// The units as they will be after the step, committed only if every
    /// robot's action was computed.
    next: Vec<Unit<Rb, S, A, D>>,
    /// Each robot's action and task weights of the step being computed.
    actions: Vec<([f32; A], [f32; D])>,
}

impl<Rb, const S: usize, const A: usize, const D: usize> Robots<Rb, S, A, D>
where
    Rb: Robot<S, A> + Pose + Default + Clone,
{
    fn new(map: FeatureMap, n: usize) -> Self {
        let unit = Unit {
            robot: Rb::default(),
            composer: Composer::new(ComposeConfig::default()),
            rng: stream(0, 0),
            ret: 0.0,
        };
        Self {
            map,
            units: vec![unit.clone(); n],
            next: vec![unit; n],
            actions: vec![([0.0; A], [0.0; D]); n],
        }
    }
}

impl<Rb, const S: usize, const A: usize, const D: usize> Fleet for Robots<Rb, S, A, D>
where
    Rb: Robot<S, A> + Pose + Default + Clone,
{
    fn len(&self) -> usize {
        self.units.len()
    }

    fn reset(&mut self, seed: u64) {
        for (i, u) in self.units.iter_mut().enumerate() {
            u.rng = stream(seed, i as u64);
            u.robot.reset(&mut u.rng);
            u.composer.reset();
            u.ret = 0.0;
        }
        self.actions.fill(([0.0; A], [0.0; D]));
    }

    fn reset_composers(&mut self) {
        for u in &mut self.units {
            u.composer.reset();
        }
    }

    fn set_goal(&mut self, x: f32, y: f32) {
        for u in &mut self.units {
            u.robot.set_goal(x, y);
        }
    }

    fn observe(&self, frame: &mut Frame) {
        let n = self.units.len();
        let h = D;
        resize(frame, n, A, h, D);
        for (i, u) in self.units.iter().enumerate() {
            frame.pose[i * POSE..(i + 1) * POSE].copy_from_slice(&u.robot.pose());
            frame.ret[i] = u.ret;
            frame.steps[i] = u.robot.steps() as f32;
        }
    }

    fn step(&mut self, step: &Step<'_, '_>, frame: &mut Frame) -> Result<(), ViewerError> {
        let policy = Policy::<S, A, D>::from_blob(step.blob, step.rule)
            .map_err(|e| ViewerError::Rule(e.to_string()))?;
        let task = TaskNow::of(step.flying, &policy)?;
        // Every action first, on copies: an error leaves the scene (and the
        // frame) as it was.
        for (i, (u, next)) in self.units.iter().zip(self.next.iter_mut()).enumerate() {
            next.clone_from(u);
            let obs = u.robot.observe();
            let w = task.weights(&obs)?;
            let a = policy
                .act(&mut next.composer, &obs, &w, step.mode, &mut next.rng)
                .map_err(|e| ViewerError::Act {
                    robot: i,
                    reason: e.to_string(),
                })?;
            self.actions[i] = (a, w);
        }
        core::mem::swap(&mut self.units, &mut self.next);
        resize(frame, self.units.len(), A, D, D);
        let mut phi = [0.0; D];
        for (i, (u, (a, w))) in self.units.iter_mut().zip(&self.actions).enumerate() {
            frame.action[i * A..(i + 1) * A].copy_from_slice(a);
            frame.weights[i * D..(i + 1) * D].copy_from_slice(w);
            let diag = u.composer.diagnostics();
            for j in 0..D {
                let at = (i * D + j) * A;
                frame.candidates[at..at + A].copy_from_slice(&diag.candidates[j]);
                frame.kappa[at..at + A].copy_from_slice(&diag.kappa[j]);
            }
            for (k, c) in diag.chosen.iter().enumerate() {
                frame.chosen[i * A + k] = f32::from(*c);
            }
            // The actions are finite (the core checked them): the step cannot fail.
            let outcome = u.robot.step(a).unwrap_or(sfcomp_core::StepOutcome::Running);
            // Reward `phi(s') . w(s)`, as the trainer counts it.
            if let Ok(r) = self
                .map
                .phi(&u.robot.observe(), &mut phi)
                .and_then(|()| dot(&phi, w))
            {
                u.ret += r;
            }
            if outcome.is_done() {
                u.robot.reset(&mut u.rng);
                u.composer.reset();
                u.ret = 0.0;
            }
        }
        self.observe(frame);
        Ok(())
    }
}

fn resize(frame: &mut Frame, n: usize, a: usize, h: usize, d: usize) {
    frame.pose.resize(n * POSE, 0.0);
    frame.action.resize(n * a, 0.0);
    frame.candidates.resize(n * h * a, 0.0);
    frame.kappa.resize(n * h * a, 0.0);
    frame.chosen.resize(n * a, 0.0);
    frame.weights.resize(n * d, 0.0);
    frame.ret.resize(n, 0.0);
    frame.steps.resize(n, 0.0);
}
