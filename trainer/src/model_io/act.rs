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
use std::io::Read;
use std::path::PathBuf;

use clap::{Args, ValueEnum};
use serde::Serialize;
use serde_json::Value;
use sfcomp_core::rng::{seeded, DefaultRng};
use sfcomp_core::{with_shape, Agent, Blob, BlobError, ComposeConfig, ComposeError, EnvId};
use sfcomp_core::{FeatureSet, Mode, ModelKind, Policy, PolicyError, Rule, Shape, Stage};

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

/// `q` of a row: `[candidate][SF head]` (composition) or `Q(obs, action)` (SAC).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Q {
    /// Composition: `Q[i][j] = Psi[i][j] . w`.
    Matrix(Vec<Vec<f32>>),
    /// SAC: `min(Q1, Q2)(obs, action)`.
    Scalar(f32),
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
    /// `actions[row][action]`.
    pub actions: Vec<Vec<f32>>,
    /// `q[row][candidate][head]` (SF-GPI, SFCPI, DAC, DAC-GPI) or `q[row]` (SAC).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q: Option<Vec<Q>>,
    /// `impact[row][feature][action]`, the smoothed impact used (DAC, DAC-GPI).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub impact: Option<Vec<Vec<Vec<f32>>>>,
    /// `advantage[row][head][feature]`, before clipping (DAC, DAC-GPI).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub advantage: Option<Vec<Vec<Vec<f32>>>>,
    /// `kappa[row][head][action]` (DAC, DAC-GPI).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kappa: Option<Vec<Vec<Vec<f32>>>>,
    /// `gating[row][head][action]` (MSF, SFCPI: the same for every action component; DAC).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gating: Option<Vec<Vec<Vec<f32>>>>,
    /// `composed_std[row][action]` of the composed Gaussian (MSF, SFCPI, DAC).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub composed_std: Option<Vec<Vec<f32>>>,
    /// `chosen[row][action]`: head whose candidate gave each component (SF-GPI: all equal; DAC-GPI).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub chosen: Option<Vec<Vec<u8>>>,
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

/// Parses the input JSON (see the module docs). Every number must be finite
/// and fit an `f32`; unknown keys are refused.
///
/// # Errors
/// Invalid JSON (with line and column; `NaN` / `Infinity` named as such),
/// missing or unknown keys, non-numbers, empty or ragged arrays.
pub fn parse_input(text: &str) -> Result<ActInput, ActError> {
    let v: Value = serde_json::from_str(text).map_err(|e| json_error(text, &e))?;
    let Value::Object(map) = v else {
        return Err(ActError::Input(
            "expected an object {\"obs\": [[...], ...], \"w\": [[...], ...]}".into(),
        ));
    };
    if let Some(k) = map.keys().find(|k| !matches!(k.as_str(), "obs" | "w")) {
        return Err(ActError::Input(format!(
            "unknown key \"{k}\" (expected \"obs\" and \"w\")"
        )));
    }
    let obs = map
        .get("obs")
        .ok_or_else(|| ActError::Input("no \"obs\": expected \"obs\": [[...], ...]".into()))?;
    let obs = rows("obs", obs)?;
    let w = map.get("w").map(|w| rows("w", w)).transpose()?;
    Ok(ActInput { obs, w })
}

/// serde_json's message, naming a NaN / Infinity token where that is the cause.
fn json_error(text: &str, e: &serde_json::Error) -> ActError {
    let (line, col) = (e.line(), e.column());
    let at = text
        .lines()
        .nth(line.saturating_sub(1))
        .map(|l| {
            let start = l
                .char_indices()
                .nth(col.saturating_sub(1))
                .map_or(l.len(), |(i, _)| i);
            l[start..].trim_start_matches(['-', '+'])
        })
        .unwrap_or("");
    let lower = at.to_ascii_lowercase();
    if lower.starts_with("nan") || lower.starts_with("inf") {
        return ActError::Json(format!(
            "line {line} column {col}: NaN and infinities are not numbers in JSON, and observations and tasks must be finite"
        ));
    }
    ActError::Json(e.to_string())
}

/// A `[[number]]` (or a flat `[number]`, one row) as f32 rows.
fn rows(key: &str, v: &Value) -> Result<Vec<Vec<f32>>, ActError> {
    let Value::Array(items) = v else {
        return Err(ActError::Input(format!(
            "\"{key}\" must be an array of arrays of numbers"
        )));
    };
    if items.is_empty() {
        return Err(ActError::Input(format!("\"{key}\" is empty")));
    }
    if !items.iter().any(Value::is_array) {
        return Ok(vec![numbers(key, None, items)?]);
    }
    items
        .iter()
        .enumerate()
        .map(|(i, row)| match row {
            Value::Array(xs) => numbers(key, Some(i), xs),
            other => Err(ActError::Input(format!(
                "{key}[{i}] is {}, expected an array of numbers",
                kind_of(other)
            ))),
        })
        .collect()
}

fn numbers(key: &str, row: Option<usize>, xs: &[Value]) -> Result<Vec<f32>, ActError> {
    let at = |j: usize| match row {
        Some(i) => format!("{key}[{i}][{j}]"),
        None => format!("{key}[{j}]"),
    };
    xs.iter()
        .enumerate()
        .map(|(j, x)| {
            let n = x.as_f64().ok_or_else(|| {
                ActError::Input(format!(
                    "{} is {}, expected a finite number",
                    at(j),
                    kind_of(x)
                ))
            })?;
            let f = n as f32;
            if !f.is_finite() {
                return Err(ActError::Input(format!(
                    "{} = {n:e} is not a finite f32",
                    at(j)
                )));
            }
            Ok(f)
        })
        .collect()
}

fn kind_of(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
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

/// The random stream of row `row` (fresh robots) or of the whole run (sequence).
fn row_rng(seed: u64, row: usize) -> DefaultRng {
    // SplitMix64 finaliser of (seed, row): unrelated streams for nearby seeds and rows.
    let mut z = seed ^ (row as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    seeded(z ^ (z >> 31))
}

fn rows_of<const N: usize, const M: usize>(x: &[[f32; M]; N]) -> Vec<Vec<f32>> {
    x.iter().map(|r| r.to_vec()).collect()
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
    let (mut q, mut impact, mut advantage, mut kappa) = (vec![], vec![], vec![], vec![]);
    let (mut gating, mut composed_std, mut chosen) = (vec![], vec![], vec![]);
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
        out.actions.push(a.to_vec());
        let Some(rule) = rule else {
            // SAC: the critics' value of the action taken, for the report.
            if let Policy::Sac(model) = &agent.policy {
                let qv = model.q(obs, &a);
                if !qv.is_finite() {
                    let error = ComposeError::NonFinite { stage: Stage::Q };
                    return Err(ActError::Compose { row: i, error });
                }
                q.push(Q::Scalar(qv));
            }
            continue;
        };
        let d = agent.diagnostics();
        if rule != Rule::Msf {
            q.push(Q::Matrix(rows_of(&d.q)));
        }
        if rule.uses_impact() {
            impact.push(rows_of(&d.impact));
            advantage.push(rows_of(&d.advantage));
            kappa.push(rows_of(&d.kappa));
        }
        if matches!(rule, Rule::Msf | Rule::Sfcpi | Rule::Dac) {
            gating.push(rows_of(&d.gating));
            composed_std.push(d.composed_std.to_vec());
        }
        if matches!(rule, Rule::SfGpi | Rule::DacGpi) {
            chosen.push(d.chosen.to_vec());
        }
    }
    let some = |v: Vec<Vec<Vec<f32>>>| (!v.is_empty()).then_some(v);
    out.q = (!q.is_empty()).then_some(q);
    out.impact = some(impact);
    out.advantage = some(advantage);
    out.kappa = some(kappa);
    out.gating = some(gating);
    out.composed_std = (!composed_std.is_empty()).then_some(composed_std);
    out.chosen = (!chosen.is_empty()).then_some(chosen);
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

/// Prints an [`ActOutput`] as a table for people.
pub fn table(out: &ActOutput) -> String {
    use std::fmt::Write;
    let vec = |v: &[f32]| {
        let parts: Vec<String> = v.iter().map(|x| format!("{x:+.5}")).collect();
        format!("[{}]", parts.join(", "))
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} model {}/{}, rule {}, {}{}, {}",
        out.kind,
        out.env,
        out.features,
        out.rule,
        out.mode,
        if out.reference_compat {
            ", reference-compatible"
        } else {
            ""
        },
        if out.sequence {
            "rows are consecutive steps of one robot"
        } else {
            "each row a fresh robot"
        }
    );
    let extra = match out.rule {
        "sfgpi" => "candidate  max q",
        "dacgpi" => "heads      max kappa",
        "msf" | "sfcpi" => "composed std",
        "dac" => "composed std           max kappa",
        _ => "q",
    };
    let _ = writeln!(s, "{:>4}  {:<28}  {extra}", "row", "action");
    for (i, a) in out.actions.iter().enumerate() {
        let mut line = format!("{i:>4}  {:<28}", vec(a));
        let max = |m: &[Vec<f32>]| {
            m.iter()
                .flatten()
                .fold(f32::NEG_INFINITY, |acc, x| acc.max(*x))
        };
        let q = out.q.as_ref().and_then(|q| q.get(i));
        let kappa = out.kappa.as_ref().and_then(|k| k.get(i)).map(|k| max(k));
        let chosen = out.chosen.as_ref().and_then(|c| c.get(i));
        let std = out.composed_std.as_ref().and_then(|c| c.get(i));
        match out.rule {
            "sfgpi" => {
                if let (Some(c), Some(Q::Matrix(q))) = (chosen, q) {
                    let _ = write!(line, "  {:<9}  {:+.5}", c[0], max(q));
                }
            }
            "dacgpi" => {
                if let (Some(c), Some(k)) = (chosen, kappa) {
                    let _ = write!(line, "  {:<9}  {k:+.5}", format!("{c:?}"));
                }
            }
            "msf" | "sfcpi" | "dac" => {
                if let Some(sd) = std {
                    let _ = write!(line, "  {:<21}", vec(sd));
                }
                if let Some(k) = kappa {
                    let _ = write!(line, "  {k:+.5}");
                }
            }
            _ => {
                if let Some(Q::Scalar(v)) = q {
                    let _ = write!(line, "  {v:+.5}");
                }
            }
        }
        let _ = writeln!(s, "{}", line.trim_end());
    }
    if out.kind == "composition" {
        let _ = writeln!(
            s,
            "(all diagnostics: q, impact, advantage, kappa, gating, composed_std, chosen: --json)"
        );
    }
    s
}

/// A rule on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RuleArg {
    /// SF-GPI.
    Sfgpi,
    /// Multiplicative composition gated by w.
    Msf,
    /// Multiplicative composition gated by Q.
    Sfcpi,
    /// DAC.
    Dac,
    /// DAC-GPI.
    Dacgpi,
    /// The SAC policy (SAC blobs only; the default for them).
    Sac,
}

impl From<RuleArg> for RuleChoice {
    fn from(r: RuleArg) -> Self {
        match r {
            RuleArg::Sfgpi => RuleChoice::Compose(Rule::SfGpi),
            RuleArg::Msf => RuleChoice::Compose(Rule::Msf),
            RuleArg::Sfcpi => RuleChoice::Compose(Rule::Sfcpi),
            RuleArg::Dac => RuleChoice::Compose(Rule::Dac),
            RuleArg::Dacgpi => RuleChoice::Compose(Rule::DacGpi),
            RuleArg::Sac => RuleChoice::Sac,
        }
    }
}

/// A mode on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ModeArg {
    /// Deterministic: candidates are the means.
    Exploit,
    /// Sampled.
    Explore,
}

/// Arguments of `sfcomp act`.
#[derive(Debug, Args)]
pub struct ActArgs {
    /// Blob to evaluate.
    #[arg(long, value_name = "PATH")]
    pub model: PathBuf,
    /// Composition rule (required for composition models; SAC models: leave out or `sac`).
    #[arg(long)]
    pub rule: Option<RuleArg>,
    /// Deterministic means or samples.
    #[arg(long, default_value = "exploit")]
    pub mode: ModeArg,
    /// The published code's gating (softmax(g / n)) and 1/sigma weighting.
    #[arg(long)]
    pub reference_compat: bool,
    /// Seed of the random streams (explore mode).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Rows are consecutive steps of one robot (impact state carries over).
    #[arg(long)]
    pub sequence: bool,
    /// Input JSON file (`-`: standard input).
    #[arg(long, value_name = "PATH")]
    pub input: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Refuse a model of another env.
    #[arg(long)]
    pub env: Option<EnvId>,
    /// Refuse a model of another feature set.
    #[arg(long)]
    pub features: Option<FeatureSet>,
}

/// Runs `sfcomp act`: prints the table or JSON to stdout.
///
/// # Errors
/// Unreadable files and everything [`act`] or [`parse_input`] refuses.
pub fn run(args: &ActArgs) -> Result<(), Box<dyn std::error::Error>> {
    use crate::cli::error::Failure;
    let blob = std::fs::read(&args.model)
        .map_err(|e| Failure::Input(format!("model {}: {e}", args.model.display())))?;
    let text = if args.input.as_os_str() == "-" {
        let mut s = String::new();
        std::io::stdin()
            .read_to_string(&mut s)
            .map_err(|e| Failure::Input(format!("standard input: {e}")))?;
        s
    } else {
        std::fs::read_to_string(&args.input)
            .map_err(|e| Failure::Input(format!("input {}: {e}", args.input.display())))?
    };
    let input =
        parse_input(&text).map_err(|e| Failure::Input(format!("{}: {e}", args.input.display())))?;
    let opts = ActOptions {
        rule: args.rule.map(RuleChoice::from),
        mode: match args.mode {
            ModeArg::Exploit => Mode::Exploit,
            ModeArg::Explore => Mode::Explore,
        },
        reference_compat: args.reference_compat,
        seed: args.seed,
        sequence: args.sequence,
        expect_env: args.env,
        expect_features: args.features,
    };
    let out = act(&blob, &input, &opts).map_err(|e| match e {
        ActError::Blob(b) => Failure::Refused(format!("{}: {b}", args.model.display())),
        other => Failure::Input(other.to_string()),
    })?;
    if out.kind == "sac" && input.w.is_some() {
        eprintln!("note: SAC models act without a task; \"w\" was checked and not used");
    }
    if args.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        print!("{}", table(&out));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use sfcomp_core::blob::writer::{random_model, BlobMeta};

    fn blob(kind: ModelKind, env: EnvId, features: FeatureSet) -> Vec<u8> {
        random_model(&BlobMeta::new(kind, env, features).unwrap(), 3).unwrap()
    }

    fn opts(rule: Option<RuleChoice>) -> ActOptions {
        ActOptions {
            rule,
            ..ActOptions::default()
        }
    }

    #[test]
    fn parse_accepts_nested_and_flat() {
        let a = parse_input(r#"{"obs": [[1, 2], [3, 4.5]], "w": [1, -2]}"#).unwrap();
        assert_eq!(a.obs, vec![vec![1.0, 2.0], vec![3.0, 4.5]]);
        assert_eq!(a.w, Some(vec![vec![1.0, -2.0]]));
        let b = parse_input(r#"{"obs": [1, 2]}"#).unwrap();
        assert_eq!(b.obs, vec![vec![1.0, 2.0]]);
        assert_eq!(b.w, None);
    }

    #[test]
    fn parse_errors_name_the_problem() {
        let msg = |t: &str| parse_input(t).unwrap_err().to_string();
        assert!(msg(r#"{"obs": [[1, NaN]]}"#).contains("NaN"));
        assert!(msg("{\"obs\": [[1,\n -Infinity]]}").contains("line 2"));
        assert!(msg(r#"{"obs": [[1, null]]}"#).contains("obs[0][1] is null"));
        assert!(msg(r#"{"obs": [[1, 1e39]]}"#).contains("not a finite f32"));
        assert!(msg(r#"{"obs": [[1], 2]}"#).contains("obs[1] is a number"));
        assert!(msg(r#"{"obs": []}"#).contains("empty"));
        assert!(msg(r#"{"ob": [[1]]}"#).contains("unknown key \"ob\""));
        assert!(msg(r#"{"w": [[1]]}"#).contains("no \"obs\""));
        assert!(msg(r#"[1]"#).contains("expected an object"));
        assert!(msg(r#"{"obs": [[1]"#).contains("not valid JSON"));
    }

    #[test]
    fn lengths_and_rules_are_checked() {
        let b = blob(
            ModelKind::Composition,
            EnvId::Pointmass2d,
            FeatureSet::Simple,
        );
        let dac = Some(RuleChoice::Compose(Rule::Dac));
        let run = |t: &str, o: ActOptions| {
            act(&b, &parse_input(t).unwrap(), &o)
                .unwrap_err()
                .to_string()
        };
        let ok_obs = "[0, 0, 0, 0, 0, 0, 0]";
        assert!(run(r#"{"obs": [[1, 2]], "w": [1, 1]}"#, opts(dac)).contains("observes 7"));
        assert!(run(&format!(r#"{{"obs": {ok_obs}, "w": [1]}}"#), opts(dac)).contains("2 features"));
        assert!(run(&format!(r#"{{"obs": {ok_obs}}}"#), opts(dac)).contains("no \"w\""));
        assert!(run(
            &format!(r#"{{"obs": [{ok_obs}, {ok_obs}, {ok_obs}], "w": [[1, 1], [1, 1]]}}"#),
            opts(dac)
        )
        .contains("2 rows"));
        let input = format!(r#"{{"obs": {ok_obs}, "w": [1, 1]}}"#);
        assert!(run(&input, opts(None)).contains("needs --rule"));
        assert!(run(&input, opts(Some(RuleChoice::Sac))).contains("needs --rule"));
        let wrong_env = ActOptions {
            expect_env: Some(EnvId::Pointer2d),
            ..opts(dac)
        };
        assert!(run(&input, wrong_env).contains("for pointmass2d, not pointer2d"));
        // Paper-mode MSF refuses a negative task, naming the row.
        let neg = format!(r#"{{"obs": [{ok_obs}, {ok_obs}], "w": [[1, 1], [1, -1]]}}"#);
        assert!(run(&neg, opts(Some(RuleChoice::Compose(Rule::Msf)))).starts_with("row 1:"));
    }

    #[test]
    fn sac_blobs_act_with_their_policy() {
        let b = blob(ModelKind::Sac, EnvId::Pointer2d, FeatureSet::Regular);
        let input = parse_input(r#"{"obs": [[0, 0, 0, 0, 0, 0, 0, 0, 1, 2]]}"#).unwrap();
        let out = act(&b, &input, &opts(None)).unwrap();
        assert_eq!(out.rule, "sac");
        assert_eq!(out.actions.len(), 1);
        assert!(matches!(out.q.as_deref(), Some([Q::Scalar(_)])));
        let err = act(&b, &input, &opts(Some(RuleChoice::Compose(Rule::SfGpi)))).unwrap_err();
        assert!(err.to_string().contains("SAC model"));
        let sampled = ActOptions {
            mode: Mode::Explore,
            ..opts(Some(RuleChoice::Sac))
        };
        let a = act(&b, &input, &sampled).unwrap();
        let b2 = act(&b, &input, &sampled).unwrap();
        assert_eq!(a, b2, "same seed, same samples");
    }

    #[test]
    fn fresh_rows_do_not_depend_on_their_neighbours() {
        let b = blob(
            ModelKind::Composition,
            EnvId::Pointmass3d,
            FeatureSet::Regular,
        );
        let o = "[0.5, -1, 0.2, 0, 0, 0, 0.1, 0, 0, 0]";
        let w = "[1, 0, 0, 0, 0, 1, 0, 10]";
        let explore = ActOptions {
            mode: Mode::Explore,
            seed: 9,
            ..opts(Some(RuleChoice::Compose(Rule::DacGpi)))
        };
        let two = parse_input(&format!(r#"{{"obs": [{o}, {o}], "w": {w}}}"#)).unwrap();
        let one = parse_input(&format!(r#"{{"obs": [{o}], "w": {w}}}"#)).unwrap();
        let det = opts(Some(RuleChoice::Compose(Rule::DacGpi)));
        let d2 = act(&b, &two, &det).unwrap();
        assert_eq!(
            d2.impact.as_ref().unwrap()[0],
            d2.impact.as_ref().unwrap()[1]
        );
        let seq = act(
            &b,
            &two,
            &ActOptions {
                sequence: true,
                ..det
            },
        )
        .unwrap();
        assert_ne!(
            seq.impact.as_ref().unwrap()[0],
            seq.impact.as_ref().unwrap()[1],
            "the smoothed impact carries over in a sequence"
        );
        let e2 = act(&b, &two, &explore).unwrap();
        let e1 = act(&b, &one, &explore).unwrap();
        assert_eq!(e2.actions[0], e1.actions[0]);
        assert_ne!(
            e2.actions[0], e2.actions[1],
            "rows draw from their own streams"
        );
    }
}
