//! Train the `tiny` preset for a few seconds, export, reload the blob in the
//! core, and get finite actions from every composition rule.

use std::path::PathBuf;

use sfcomp_core::compose::{Composer, Mode, Rule};
use sfcomp_core::nets::Pointmass2dRegular;
use sfcomp_core::rng::seeded;
use sfcomp_trainer::config::{resolve, Config};
use sfcomp_trainer::running::train::{self, Outcome, Progress, Summary, TrainOptions};

/// Trains the `tiny` preset with DAC-GPI, quietly, in a fresh temp folder
/// `<prefix>-<pid>`; returns the config, the folder and the summary.
fn train_tiny(prefix: &str) -> (Config, PathBuf, Summary) {
    let run = std::env::temp_dir().join(format!("{prefix}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run);
    let cfg = resolve("tiny", &[("agent".into(), "dacgpi".into())]).unwrap();
    let opts = TrainOptions {
        progress: Progress::Quiet,
        ..TrainOptions::default()
    };
    let summary = train::train(&cfg, &run, false, &opts).unwrap();
    (cfg, run, summary)
}

#[test]
fn train_tiny_export_load_in_core_and_act() {
    let (cfg, run, summary) = train_tiny("sfcomp-e2e");
    assert_eq!(summary.outcome, Outcome::Finished);
    let blob = std::fs::read(run.join("model.sfc")).unwrap();
    // `sfcomp export` writes the same bytes as the end of training.
    assert_eq!(train::export_run(&cfg, &run).unwrap(), blob);
    let model = Pointmass2dRegular::from_bytes(&blob).unwrap();
    let obs = [4.0, -3.0, 1.0, 0.5, -0.2, 0.3, -0.1];
    for rule in Rule::ALL {
        let mut c = Composer::<7, 2, 6>::new(Default::default());
        for mode in [Mode::Exploit, Mode::Explore] {
            let a = c
                .compose(
                    &model,
                    &obs,
                    &model.info.eval_nav,
                    rule,
                    mode,
                    &mut seeded(1),
                )
                .unwrap();
            assert!(
                a.iter().all(|x| x.is_finite() && x.abs() <= 1.0),
                "{rule:?}: {a:?}"
            );
        }
    }
    std::fs::remove_dir_all(&run).ok();
}

/// The whole path of the product: train `tiny` -> export -> the firmware
/// simulator loads the blob and flies 2 episodes; its `--json` report parses,
/// has the episode count asked for and only finite numbers.
#[test]
fn train_tiny_export_and_fly_in_the_firmware_simulator() {
    let (cfg, run, _) = train_tiny("sfcomp-e2e-fly");
    let blob = run.join("exported.sfc");
    std::fs::write(&blob, train::export_run(&cfg, &run).unwrap()).unwrap();
    let (mut out, mut err) = (Vec::new(), Vec::new());
    let code = sfcomp_firmware_sim::cli::run_cli(
        [
            "sfcomp-firmware-sim",
            "run",
            "--model",
            blob.to_str().unwrap(),
            "--rule",
            "dacgpi",
            "--task",
            "mixture",
            "--episodes",
            "2",
            "--json",
        ],
        &mut out,
        &mut err,
    );
    assert_eq!(code, 0, "{}", String::from_utf8_lossy(&err));
    let report: serde_json::Value = serde_json::from_slice(&out).unwrap();
    let episodes = report["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 2);
    for e in episodes {
        for key in ["return", "success_fraction", "final_distance"] {
            assert!(e[key].as_f64().unwrap().is_finite(), "{key}: {e}");
        }
    }
    let step = &report["loop"]["step_us"];
    for key in ["min", "median", "p99", "max"] {
        assert!(step[key].as_f64().unwrap().is_finite(), "step_us {key}");
    }
    assert!(report["loop"]["deadline_misses"].as_u64().is_some());
    std::fs::remove_dir_all(&run).ok();
}
