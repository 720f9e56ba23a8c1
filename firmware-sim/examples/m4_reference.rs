//! Host side of `scripts/qemu-m4.sh`: runs the Cortex-M4F firmware's scenario
//! (`firmware-sim/cortex-m4/src/scenario.rs`, the same file the image is built
//! from) with the host build of sfcomp-core and prints the same `R` lines
//! (observation and action bits per control step), for the script to compare
//! with what QEMU printed.
//!
//! It lives in sfcomp-firmware-sim, whose build of sfcomp-core has no `fma`
//! feature, so its products are unfused multiply-adds like the M4's (a build
//! that pulls in the trainer gets `fma` and, on an FMA host, fused ones: the
//! results then differ in the last bits). It refuses to run on such a build.
//!
//! ```text
//! cargo run -p sfcomp-firmware-sim --example m4_reference -- PM2D.sfc PTR2D.sfc [STEPS]
//! cargo run -p sfcomp-firmware-sim --example m4_reference -- --blob-error BAD_PM2D.sfc
//! ```
//! The second form prints the line the firmware prints for a Pointmass2D blob
//! the loader refuses (exit 0 only if the loader did refuse it).
use std::fmt::Write as _;
use std::process::ExitCode;

#[path = "../cortex-m4/src/scenario.rs"]
mod scenario;

use sfcomp_core::nets::Pointmass2dRegular;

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
        [flag, bad] if flag == "--blob-error" => blob_error(bad),
        [pm2d, ptr2d] => reference(pm2d, ptr2d, scenario::DEFAULT_STEPS),
        [pm2d, ptr2d, steps] => match steps.parse() {
            Ok(n) => reference(pm2d, ptr2d, n),
            Err(e) => Err(format!("steps `{steps}`: {e}")),
        },
        _ => {
            Err("usage: m4_reference PM2D.sfc PTR2D.sfc [STEPS] | --blob-error BAD_PM2D.sfc".into())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("m4_reference: {e}");
            ExitCode::FAILURE
        }
    }
}

fn reference(pm2d: &str, ptr2d: &str, steps: usize) -> Result<(), String> {
    let (pm2d, ptr2d) = (read(pm2d)?, read(ptr2d)?);
    let blobs = scenario::Blobs {
        pm2d: &pm2d,
        ptr2d: &ptr2d,
    };
    let mut out = String::new();
    let run = scenario::run(&mut out, &mut HostProbe, blobs, steps);
    print!("{out}");
    run.map_err(|e| format!("error: {e}"))
}

fn blob_error(bad: &str) -> Result<(), String> {
    let bytes = read(bad)?;
    match Pointmass2dRegular::from_bytes(&bytes) {
        Ok(_) => Err(format!("{bad}: the loader accepts this blob")),
        Err(e) => {
            let mut line = String::new();
            let _ = write!(line, "error: {}", scenario::Error::Blob("pm2d", e));
            println!("{line}");
            Ok(())
        }
    }
}
