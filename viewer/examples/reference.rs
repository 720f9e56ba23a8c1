//! The native side of the browser test (scripts/viewer-test.py): flies a
//! scene exactly as the page's module does and prints, per step, the bits of
//! every robot's action, the chosen heads and kappa, as one JSON line each.
//!
//! ```text
//! cargo run -p sfcomp-viewer --example reference -- BLOB RULE SEED ROBOTS STEPS TASK [explore]
//!   TASK: velocity, navigation, hover, mixture, or weights w1,w2,...
//! cargo run -p sfcomp-viewer --example reference -- --check BLOB   (the loader's verdict)
//! ```
//!
//! Built alone (`-p sfcomp-viewer`) the core has no fused multiply-add, as in
//! the browser; it refuses to run if a feature unification gave it one.
use sfcomp_core::{arithmetic, Arithmetic};
use sfcomp_viewer::{Scene, ViewerError};
use std::io::Write;
use std::process::ExitCode;

fn main() -> ExitCode {
    match run(std::env::args().skip(1).collect()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn run(args: Vec<String>) -> Result<(), String> {
    if arithmetic() != Arithmetic::Separate {
        return Err("this build has fused multiply-add; build it alone: cargo run -p sfcomp-viewer --example reference".into());
    }
    if let [flag, blob] = args.as_slice() {
        if flag == "--check" {
            let bytes = std::fs::read(blob).map_err(|e| format!("{blob}: {e}"))?;
            let verdict = match Scene::load(&bytes) {
                Ok(_) => "ok".to_string(),
                Err(e) => e.to_string(),
            };
            println!("{}", serde_json::json!({ "verdict": verdict }));
            return Ok(());
        }
    }
    let [blob, rule, seed, robots, steps, task, rest @ ..] = args.as_slice() else {
        return Err("usage: reference BLOB RULE SEED ROBOTS STEPS TASK [explore]".into());
    };
    let num = |s: &str, what: &str| s.parse::<u64>().map_err(|e| format!("{what} `{s}`: {e}"));
    let bytes = std::fs::read(blob).map_err(|e| format!("{blob}: {e}"))?;
    let err = |e: ViewerError| e.to_string();
    let mut scene = Scene::load(&bytes).map_err(err)?;
    scene
        .set_robots(num(robots, "robots")? as usize)
        .map_err(err)?;
    scene.set_rule(rule).map_err(err)?;
    scene.set_explore(rest.first().is_some_and(|m| m == "explore"));
    let info = scene.info();
    match task.as_str() {
        "mixture" => scene.set_mixture().map_err(err)?,
        "velocity" => scene.set_weights(&info.presets.velocity).map_err(err)?,
        "navigation" => scene.set_weights(&info.presets.navigation).map_err(err)?,
        "hover" => scene.set_weights(&info.presets.hover).map_err(err)?,
        w => {
            let w: Vec<f32> = w
                .trim_start_matches("weights")
                .trim()
                .split(',')
                .map(|v| {
                    v.trim()
                        .parse::<f32>()
                        .map_err(|e| format!("weight `{v}`: {e}"))
                })
                .collect::<Result<_, _>>()?;
            scene.set_weights(&w).map_err(err)?;
        }
    }
    scene.reset(num(seed, "seed")?);
    let mut out = std::io::stdout().lock();
    for _ in 0..num(steps, "steps")? {
        scene.step().map_err(err)?;
        let f = scene.frame();
        writeln!(
            out,
            "{}",
            serde_json::json!({
                "action": bits(&f.action),
                "chosen": f.chosen,
                "kappa": bits(&f.kappa),
            })
        )
        .map_err(|e| format!("stdout: {e}"))?;
    }
    Ok(())
}
