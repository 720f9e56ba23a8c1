//! `sfcomp act`: evaluates any blob on observations given as JSON, with the
//! core's own composition code (the code the robots run).
//!
//! Input: `{"obs": [[f32; S], ...], "w": [[f32; d], ...]}` with one `w` per
//! observation or a single `w` for all (`"w": [[...]]` or `"w": [...]`); a
//! single observation may also be given flat (`"obs": [...]`). SAC models
//! take no task: `"w"` may be left out (if given it is checked, then unused).
//!
//! Output ([`ActOutput`]): the actions and, where the rule computes them, its
//! diagnostics (`q`, `impact`, `advantage`, `kappa`, `gating`, `composed_std`,
//! `chosen`); see `docs/import-act.md` for the schema.
//!
//! Each row is a fresh robot (composer state reset, own random stream seeded
//! from `(seed, row)`) unless `sequence`, where the rows are consecutive steps
//! of one robot: the smoothed impact of DAC / DAC-GPI carries over and one
//! random stream runs through.
//!
//! ```
//! use sfcomp_core::blob::writer::{random_model, BlobMeta};
//! use sfcomp_core::blob::ModelKind;
//! use sfcomp_core::compose::{Mode, Rule};
//! use sfcomp_core::task::{EnvId, FeatureSet};
//! use sfcomp_trainer::model_io::act::{act, parse_input, ActOptions, RuleChoice};
//!
//! let meta = BlobMeta::new(ModelKind::Composition, EnvId::Pointmass2d, FeatureSet::Simple).unwrap();
//! let blob = random_model(&meta, 1).unwrap();
//! let input = parse_input(r#"{"obs": [[1, 2, 0, 0, 0, 0, 0]], "w": [1, 1]}"#).unwrap();
//! let opts = ActOptions { rule: Some(RuleChoice::Compose(Rule::Dac)), ..ActOptions::default() };
//! let out = act(&blob, &input, &opts).unwrap();
//! assert_eq!(out.actions.len(), 1);
//! assert!(out.kappa.is_some() && out.gating.is_some());
//! ```

use std::fmt;

use serde::Serialize;
use sfcomp_core::rng::{seeded, DefaultRng};
use sfcomp_core::{with_shape, Agent, Blob, BlobError, ComposeConfig, ComposeError, EnvId};
use sfcomp_core::{FeatureSet, Mode, ModelKind, Policy, PolicyError, Rule, Shape, Stage};

mod cli;
mod input;
mod rows;
mod table;
#[cfg(test)]
mod tests;

pub use cli::{run, ActArgs, ModeArg, RuleArg};
pub use input::parse_input;
pub use rows::{RowShape, Rows};
pub use table::{table, write_table};

/// The observations and tasks to act on.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ActInput {
    /// One observation per row.
    pub obs: Vec<Vec<f32>>,
    /// One task per row, or a single one for all; `None` if not given.
    pub w: Option<Vec<Vec<f32>>>,
}

/// What acts: a composition rule, or a SAC policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RuleChoice {
    /// A composition rule (composition blobs).
    Compose(Rule),
    /// The SAC policy itself (SAC blobs).
    Sac,
}

impl RuleChoice {
    /// Lower-case name (`sfgpi`, ..., `sac`).
    pub const fn name(self) -> &'static str {
        match self {
            RuleChoice::Compose(r) => r.name(),
            RuleChoice::Sac => "sac",
        }
    }
}

/// How to act.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ActOptions {
    /// Rule; required for composition blobs, `None` or `Sac` for SAC blobs.
    pub rule: Option<RuleChoice>,
    /// Exploit (deterministic) or explore (sampled).
    pub mode: Mode,
    /// The published code's gating and `1/sigma` weighting.
    pub reference_compat: bool,
    /// Seed of the random streams (explore mode).
    pub seed: u64,
    /// Rows are consecutive steps of one robot.
    pub sequence: bool,
    /// Refuse blobs of another env.
    pub expect_env: Option<EnvId>,
    /// Refuse blobs of another feature set.
    pub expect_features: Option<FeatureSet>,
}

impl Default for ActOptions {
    fn default() -> Self {
        Self {
            rule: None,
            mode: Mode::Exploit,
            reference_compat: false,
            seed: 0,
            sequence: false,
            expect_env: None,
            expect_features: None,
        }
    }
}

/// Actions and diagnostics, one entry per input row. Diagnostics a rule does
/// not compute are `None` (left out of the JSON).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ActOutput {
    /// `composition` or `sac`.
    pub kind: &'static str,
    /// Env of the blob.
    pub env: &'static str,
    /// Feature set of the blob.
    pub features: &'static str,
    /// Rule used (`sac` for SAC blobs).
    pub rule: &'static str,
    /// `exploit` or `explore`.
    pub mode: &'static str,
    /// Reference-compatible gating.
    pub reference_compat: bool,
    /// Rows were one robot's consecutive steps.
    pub sequence: bool,
    /// The core's matrix kernel that computed the rows (`portable`, `avx2`,
    /// `avx512`: chosen for this CPU at run time, see `sfcomp_core::Kernel`).
    pub kernel: &'static str,
    /// The networks' LayerNorm and activation switches, from the blob's header.
    pub networks: sfcomp_core::arch::Arch,
    /// `actions[row][action]`.
    pub actions: Rows<f32>,
    /// `q[row][candidate][head]` (SF-GPI, SFCPI, DAC, DAC-GPI: `Psi[i][j] . w`)
    /// or `q[row]` (SAC: `min(Q1, Q2)(obs, action)`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q: Option<Rows<f32>>,
    /// `impact[row][feature][action]`, the smoothed impact used (DAC, DAC-GPI).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub impact: Option<Rows<f32>>,
    /// `advantage[row][head][feature]`, before clipping (DAC, DAC-GPI).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub advantage: Option<Rows<f32>>,
    /// `kappa[row][head][action]` (DAC, DAC-GPI).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kappa: Option<Rows<f32>>,
    /// `gating[row][head][action]` (MSF, SFCPI: the same for every action component; DAC).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gating: Option<Rows<f32>>,
    /// `composed_std[row][action]` of the composed Gaussian (MSF, SFCPI, DAC).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub composed_std: Option<Rows<f32>>,
    /// `chosen[row][action]`: head whose candidate gave each component (SF-GPI: all equal; DAC-GPI).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub chosen: Option<Rows<u8>>,
}

/// Why no actions were computed.
#[derive(Debug)]
pub enum ActError {
    /// The input is not valid JSON.
    Json(String),
    /// The JSON does not have the expected structure or values.
    Input(String),
    /// The blob does not load.
    Blob(BlobError),
    /// The blob is of another env / feature set than asked for.
    WrongModel(String),
    /// The rule does not fit the model.
    Rule(String),
    /// The core refused a row.
    Compose {
        /// Row index.
        row: usize,
        /// Why.
        error: ComposeError,
    },
}

impl fmt::Display for ActError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ActError::Json(m) => write!(f, "input is not valid JSON: {m}"),
            ActError::Input(m) => write!(f, "input: {m}"),
            ActError::Blob(e) => write!(f, "model: {e}"),
            ActError::WrongModel(m) | ActError::Rule(m) => write!(f, "{m}"),
            ActError::Compose { row, error } => write!(f, "row {row}: {error}"),
        }
    }
}

impl std::error::Error for ActError {}

impl From<BlobError> for ActError {
    fn from(e: BlobError) -> Self {
        ActError::Blob(e)
    }
}

/// One input row: observation and task.
type Row<const S: usize, const D: usize> = ([f32; S], [f32; D]);

/// Rows as fixed-size arrays, with the length checks the model needs.
fn fixed_rows<const S: usize, const D: usize>(
    input: &ActInput,
    env: EnvId,
    features: FeatureSet,
    need_w: bool,
) -> Result<Vec<Row<S, D>>, ActError> {
    let n = input.obs.len();
    let obs: Vec<[f32; S]> = input
        .obs
        .iter()
        .enumerate()
        .map(|(i, o)| {
            <[f32; S]>::try_from(o.as_slice()).map_err(|_| {
                ActError::Input(format!(
                    "obs[{i}] has {} values, but a {env} model observes {S}",
                    o.len()
                ))
            })
        })
        .collect::<Result<_, _>>()?;
    let ws: Vec<[f32; D]> = match &input.w {
        None if need_w => {
            return Err(ActError::Input(format!(
            "no \"w\": a composition model needs a task of {D} weights ({env}/{features} features)"
        )))
        }
        None => vec![[0.0; D]],
        Some(ws) => {
            if ws.len() != 1 && ws.len() != n {
                return Err(ActError::Input(format!(
                    "\"w\" has {} rows but \"obs\" has {n}: give one w per observation or a single w for all",
                    ws.len()
                )));
            }
            ws.iter()
                .enumerate()
                .map(|(i, w)| {
                    <[f32; D]>::try_from(w.as_slice()).map_err(|_| {
                        ActError::Input(format!(
                            "w[{i}] has {} values, but {env}/{features} has {D} features",
                            w.len()
                        ))
                    })
                })
                .collect::<Result<_, _>>()?
        }
    };
    Ok(obs
        .into_iter()
        .enumerate()
        .map(|(i, o)| (o, if ws.len() == 1 { ws[0] } else { ws[i] }))
        .collect())
}

/// The random stream of row `row` (fresh robots).
fn row_rng(seed: u64, row: usize) -> DefaultRng {
    sfcomp_core::rng::stream(seed, row as u64)
}

/// Appends a `[N][M]` diagnostic to its rows, made at the first row.
fn push_matrix<T: Copy, const N: usize, const M: usize>(to: &mut Option<Rows<T>>, x: &[[T; M]; N]) {
    to.get_or_insert_with(|| Rows::new(RowShape::Matrix(N, M)))
        .push_matrix(x);
}

/// Appends an `[N]` diagnostic to its rows, made at the first row.
fn push_vector<T: Copy, const N: usize>(to: &mut Option<Rows<T>>, x: &[T; N]) {
    to.get_or_insert_with(|| Rows::new(RowShape::Vector(N)))
        .push(x);
}

/// Acts on every row through the core's one entry point, [`Policy::act`],
/// and collects what the rule computed.
fn act_rows<const S: usize, const A: usize, const D: usize>(
    blob: &Blob<'_>,
    input: &ActInput,
    opts: &ActOptions,
    rule: Option<Rule>,
    out: &mut ActOutput,
) -> Result<(), ActError> {
    let policy = Policy::<S, A, D>::from_blob(blob, rule).map_err(|e| match e {
        PolicyError::Blob(e) => ActError::Blob(e),
        other => ActError::Rule(other.to_string()),
    })?;
    let info = policy.info();
    let rows = fixed_rows::<S, D>(input, info.env, info.features, rule.is_some())?;
    let mut agent = Agent::new(
        policy,
        ComposeConfig {
            reference_compat: opts.reference_compat,
        },
    );
    let mut run_rng = seeded(opts.seed);
    out.actions = Rows::new(RowShape::Vector(A));
    for (i, (obs, w)) in rows.iter().enumerate() {
        let mut fresh;
        let rng = if opts.sequence {
            &mut run_rng
        } else {
            agent.reset();
            fresh = row_rng(opts.seed, i);
            &mut fresh
        };
        let a = agent
            .act(obs, w, opts.mode, rng)
            .map_err(|error| ActError::Compose { row: i, error })?;
        out.actions.push(&a);
        let Some(rule) = rule else {
            // SAC: the critics' value of the action taken, for the report.
            if let Policy::Sac(model) = &agent.policy {
                let qv = model.q(obs, &a);
                if !qv.is_finite() {
                    let error = ComposeError::NonFinite { stage: Stage::Q };
                    return Err(ActError::Compose { row: i, error });
                }
                out.q
                    .get_or_insert_with(|| Rows::new(RowShape::Scalar))
                    .push(&[qv]);
            }
            continue;
        };
        let d = agent.diagnostics();
        if rule != Rule::Msf {
            push_matrix(&mut out.q, &d.q);
        }
        if rule.uses_impact() {
            push_matrix(&mut out.impact, &d.impact);
            push_matrix(&mut out.advantage, &d.advantage);
            push_matrix(&mut out.kappa, &d.kappa);
        }
        if matches!(rule, Rule::Msf | Rule::Sfcpi | Rule::Dac) {
            push_matrix(&mut out.gating, &d.gating);
            push_vector(&mut out.composed_std, &d.composed_std);
        }
        if matches!(rule, Rule::SfGpi | Rule::DacGpi) {
            push_vector(&mut out.chosen, &d.chosen);
        }
    }
    Ok(())
}

/// Evaluates the blob on every row of `input` (see the module docs).
///
/// # Errors
/// A blob that does not load or is not of the expected env / feature set, a
/// rule that does not fit the model, input of the wrong lengths, a row the
/// core refuses (non-finite values; MSF in paper mode with a negative or zero w).
pub fn act(blob_bytes: &[u8], input: &ActInput, opts: &ActOptions) -> Result<ActOutput, ActError> {
    let blob = Blob::parse(blob_bytes)?;
    let h = blob.header();
    let (kind, env, features) = (h.kind, h.env, h.features);
    if let Some(e) = opts.expect_env.filter(|e| *e != env) {
        return Err(ActError::WrongModel(format!(
            "the model is for {env}, not {e} (its feature set: {features})"
        )));
    }
    if let Some(s) = opts.expect_features.filter(|s| *s != features) {
        return Err(ActError::WrongModel(format!(
            "the model uses the {features} feature set, not {s} (env {env})"
        )));
    }
    if input.obs.is_empty() {
        return Err(ActError::Input("\"obs\" is empty".into()));
    }
    let rule = match (kind, opts.rule) {
        (ModelKind::Composition, Some(RuleChoice::Compose(r))) => RuleChoice::Compose(r),
        (ModelKind::Composition, None | Some(RuleChoice::Sac)) => {
            return Err(ActError::Rule(
                "a composition model needs --rule sfgpi, msf, sfcpi, dac or dacgpi".into(),
            ))
        }
        (ModelKind::Sac, None | Some(RuleChoice::Sac)) => RuleChoice::Sac,
        (ModelKind::Sac, Some(RuleChoice::Compose(r))) => {
            return Err(ActError::Rule(format!(
                "this is a SAC model: it has one policy and no composition rules (got --rule {}; leave --rule out or pass --rule sac)",
                r.name()
            )))
        }
    };
    let mut out = ActOutput {
        kind: kind.name(),
        env: env.name(),
        features: features.name(),
        rule: rule.name(),
        mode: match opts.mode {
            Mode::Exploit => "exploit",
            Mode::Explore => "explore",
        },
        reference_compat: opts.reference_compat,
        sequence: opts.sequence,
        kernel: sfcomp_core::Kernel::active().name(),
        networks: h.arch,
        ..ActOutput::default()
    };
    let shape = Shape::of(env, features).ok_or(BlobError::BadEnv { env, features })?;
    let rule = match rule {
        RuleChoice::Compose(r) => Some(r),
        RuleChoice::Sac => None,
    };
    with_shape!(shape, |S, A, D, Robot| act_rows::<S, A, D>(
        &blob, input, opts, rule, &mut out
    ))?;
    Ok(out)
}
