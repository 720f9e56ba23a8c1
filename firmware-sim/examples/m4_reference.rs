//! Host side of `scripts/qemu-m4.sh`: runs the Cortex-M4F firmware's scenario
//! (`firmware-sim/cortex-m4/src/scenario.rs`, the same file the image is built
//! from) with the host build of sfcomp-core on the same two slot images the
//! image reads from flash, and prints the same lines: the boot decision (`B`)
//! and the observation and action bits of every control step (`R`), for the
//! script to compare with what QEMU printed.
//!
//! It lives in sfcomp-firmware-sim, whose build of sfcomp-core has no `fma`
//! feature, so its products are unfused multiply-adds like the M4's (a build
//! that pulls in the trainer gets `fma` and, on an FMA host, fused ones: the
//! results then differ in the last bits). It refuses to run on such a build.
//!
//! ```text
//! cargo run -p sfcomp-firmware-sim --example m4_reference -- SLOT_A.bin SLOT_B.bin [STEPS]
//! cargo run -p sfcomp-firmware-sim --example m4_reference -- --random-blob ENV FEATURES SEED OUT.sfc [POLICY SF]
//! ```
//! A slot image is what `sfcomp export --format bin` writes (slot header and
//! blob), or any bytes (a file of `0xff` is erased flash). The second form
//! writes a composition blob with random weights (the core's `random_model`),
//! e.g. a model of a robot the firmware does not fly; POLICY and SF choose its
//! networks' switches, an activation name with `ln-` in front for a LayerNorm
//! in each hidden layer (the reference's: `silu ln-relu`).
use std::process::ExitCode;

#[path = "../cortex-m4/src/scenario.rs"]
mod scenario;

use sfcomp_core::arch::{Activation, Arch, NetOptions};
use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::{EnvId, FeatureSet, ModelKind};

/// No instruction counter and no stack paint on the host.
struct HostProbe;

impl scenario::Probe for HostProbe {
    fn begin(&mut self) {}
    fn end(&mut self) {}
    fn stack_reset(&mut self) {}
    fn stack_peak(&mut self) -> Option<usize> {
        None
    }
}

fn read(path: &str) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("cannot read {path}: {e}"))
}

const USAGE: &str =
    "usage: m4_reference SLOT_A.bin SLOT_B.bin [STEPS] | --random-blob ENV FEATURES SEED OUT.sfc [POLICY SF]";

fn main() -> ExitCode {
    if sfcomp_core::arithmetic() != sfcomp_core::Arithmetic::Separate {
        eprintln!(
            "m4_reference: this build's core fuses multiply-adds (cargo unified the trainer's \
             `fma` feature into it), so it cannot reproduce the M4's bits; build it alone: \
             cargo run -p sfcomp-firmware-sim --example m4_reference -- ..."
        );
        return ExitCode::FAILURE;
    }
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.as_slice() {
        [flag, env, features, seed, out] if flag == "--random-blob" => {
            random_blob(env, features, seed, out, Arch::REFERENCE)
        }
        [flag, env, features, seed, out, policy, sf] if flag == "--random-blob" => {
            match (net_options(policy), net_options(sf)) {
                (Ok(policy), Ok(sf)) => random_blob(env, features, seed, out, Arch { policy, sf }),
                (Err(e), _) | (_, Err(e)) => Err(e),
            }
        }
        [a, b] => reference(a, b, scenario::DEFAULT_STEPS),
        [a, b, steps] => match steps.parse() {
            Ok(n) => reference(a, b, n),
            Err(e) => Err(format!("steps `{steps}`: {e}")),
        },
        _ => Err(USAGE.into()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("m4_reference: {e}");
            ExitCode::FAILURE
        }
    }
}

fn reference(a: &str, b: &str, steps: usize) -> Result<(), String> {
    let (a, b) = (read(a)?, read(b)?);
    let slots = scenario::Slots { a: &a, b: &b };
    let mut out = String::new();
    let run = scenario::run(&mut out, &mut HostProbe, slots, steps);
    print!("{out}");
    run.map(|_| ()).map_err(|e| format!("error: {e}"))
}

/// `relu`, `ln-relu`, ...: an activation, with a LayerNorm when `ln-` comes first.
fn net_options(s: &str) -> Result<NetOptions, String> {
    let (layer_norm, act) = match s.strip_prefix("ln-") {
        Some(act) => (true, act),
        None => (false, s),
    };
    let activation = Activation::from_name(act)
        .ok_or_else(|| format!("unknown activation `{act}` (silu, relu, tanh, selu)"))?;
    Ok(NetOptions {
        layer_norm,
        activation,
    })
}

fn random_blob(env: &str, features: &str, seed: &str, out: &str, arch: Arch) -> Result<(), String> {
    let env = EnvId::from_name(env).ok_or_else(|| format!("unknown robot `{env}`"))?;
    let features = FeatureSet::from_name(features)
        .ok_or_else(|| format!("unknown feature set `{features}`"))?;
    let seed: u64 = seed.parse().map_err(|e| format!("seed `{seed}`: {e}"))?;
    let mut meta =
        BlobMeta::new(ModelKind::Composition, env, features).map_err(|e| e.to_string())?;
    meta.arch = arch;
    let bytes = random_model(&meta, seed).map_err(|e| e.to_string())?;
    std::fs::write(out, &bytes).map_err(|e| format!("cannot write {out}: {e}"))?;
    println!(
        "{out}: {} bytes, random {} {}, networks: {arch}",
        bytes.len(),
        env.name(),
        features.name()
    );
    Ok(())
}
