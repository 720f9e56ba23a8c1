//! The command line of `sfcomp act`.

use std::io::Write;
use std::path::PathBuf;

use super::{act, parse_input, write_table, ActError, ActOptions, RuleChoice};
use clap::{Args, ValueEnum};
use sfcomp_core::EnvId;
use sfcomp_core::{FeatureSet, Mode, Rule};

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
    use crate::input::{read_file, read_limited, read_text, text, ACT_INPUT_BYTES, BLOB_BYTES};
    let blob = read_file(&args.model, BLOB_BYTES)
        .map_err(|e| Failure::Input(format!("model {}: {e}", args.model.display())))?;
    let text = if args.input.as_os_str() == "-" {
        read_limited(std::io::stdin().lock(), ACT_INPUT_BYTES)
            .and_then(text)
            .map_err(|e| Failure::Input(format!("standard input: {e}")))?
    } else {
        read_text(&args.input, ACT_INPUT_BYTES)
            .map_err(|e| Failure::Input(format!("input {}: {e}", args.input.display())))?
    };
    // Named as every input error here is: `input FILE: ...` or `standard input: ...`.
    let named = |m: &dyn std::fmt::Display| {
        if args.input.as_os_str() == "-" {
            Failure::Input(format!("standard input: {m}"))
        } else {
            Failure::Input(format!("input {}: {m}", args.input.display()))
        }
    };
    let input = parse_input(&text).map_err(|e| named(&e))?;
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
        ActError::Input(m) => named(&m),
        other => Failure::Input(other.to_string()),
    })?;
    if out.kind == "sac" && input.w.is_some() {
        crate::errln!("note: SAC models act without a task; \"w\" was checked and not used");
    }
    crate::cli::write_stdout_with(|o| {
        if args.json {
            serde_json::to_writer(&mut *o, &out)?;
            writeln!(o)
        } else {
            write_table(&out, o)
        }
    });
    Ok(())
}
