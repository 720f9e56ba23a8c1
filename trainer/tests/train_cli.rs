//! `sfcomp train`, `eval`, `export` as a user runs them: artefacts, Ctrl-C with
//! a checkpoint and `--resume`, and clear errors for bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn sfcomp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args(args)
        .output()
        .expect("run sfcomp")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn tmp(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("sfcomp-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    p
}

fn fails_with(args: &[&str], needles: &[&str]) {
    let out = sfcomp(args);
    let err = text(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{args:?} should fail cleanly: {err}"
    );
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
    }
}

#[test]
fn bad_config_and_arguments_give_clear_errors() {
    let out = tmp("never").display().to_string();
    let base = ["train", "--preset", "tiny", "--out", &out];
    let with = |extra: &[&'static str]| -> Vec<String> {
        base.iter()
            .map(|s| s.to_string())
            .chain(extra.iter().map(|s| s.to_string()))
            .collect()
    };
    let run = |extra: &[&'static str], needles: &[&str]| {
        let a = with(extra);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        fails_with(&a, needles);
    };
    fails_with(
        &["train", "--preset", "nope", "--dry-run"],
        &["unknown preset `nope`", "tiny, quick, paper"],
    );
    run(
        &["--set", "robotz=3"],
        &["unknown field `robotz`", "did you mean `robots`"],
    );
    run(
        &["--set", "lr_sf=fast"],
        &["field `lr_sf`", "expects a number"],
    );
    run(
        &["--set", "batch_size=-1"],
        &["field `batch_size`", "negative"],
    );
    run(&["--robots", "0"], &["field `robots`"]);
    run(&["--set", "gamma=1.5"], &["field `gamma`"]);
    run(
        &["--env", "pointer2d", "--features", "simple"],
        &["field `features`", "pointer2d", "regular"],
    );
    run(&["--set", "eval_task=moon"], &["field `eval_task`"]);
    run(&["--set", "robots"], &["key=value"]);
    fails_with(&["train", "--resume", "--out", &out], &["no checkpoint"]);
    fails_with(&["eval", "--run", &out], &["config.toml"]);
    // clap's own errors (exit 2) for unknown agents and envs.
    let o = sfcomp(&["train", "--agent", "ppo"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("dacgpi"));
    assert!(
        !Path::new(&out).exists(),
        "a failed config must not create the run folder"
    );
}

#[test]
fn help_config_and_dry_run_show_the_fields() {
    let o = sfcomp(&["train", "--help-config"]);
    assert!(o.status.success());
    let s = text(&o.stdout);
    for f in [
        "robots",
        "batch_size",
        "lr_sf",
        "target_action",
        "eval_task",
    ] {
        assert!(s.lines().any(|l| l.starts_with(f)), "{f}");
    }
    let o = sfcomp(&[
        "train",
        "--preset",
        "paper",
        "--agent",
        "sfgpi",
        "--set",
        "seed=4",
        "--dry-run",
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let s = text(&o.stdout);
    assert!(
        s.contains("robots = 1024") && s.contains("lr_sf = 0.004976") && s.contains("seed = 4"),
        "{s}"
    );
}

/// Trains in the background, interrupts it like Ctrl-C once the first
/// evaluation is on disk, checks the checkpoint, resumes, evaluates and exports.
#[test]
fn ctrl_c_checkpoints_then_resume_eval_and_export() {
    let run = tmp("ctrlc");
    let r = run.display().to_string();
    let child = Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args([
            "train",
            "--preset",
            "tiny",
            "--agent",
            "sfgpi",
            "--episodes",
            "4",
            "--out",
            &r,
            "--progress",
            "lines",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !run.join("metrics.jsonl").exists() {
        assert!(t.elapsed() < Duration::from_secs(60), "no first evaluation");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    let (so, se) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(130), "SIGINT exits 130: {se}");
    assert!(
        so.contains("stopped at step") && so.contains("--resume"),
        "{so}\n{se}"
    );
    assert!(run.join("checkpoint/manifest.json").is_file());
    assert!(!run.join("model.sfc").exists());

    let o = sfcomp(&[
        "train",
        "--resume",
        "--out",
        &r,
        "--episodes",
        "1",
        "--progress",
        "quiet",
    ]);
    // Shortening the run below where it stopped is fine: it finishes at once... unless it
    // stopped before episode 1; either way it must succeed and write the model.
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(text(&o.stdout).contains("finished"), "{}", text(&o.stdout));
    assert!(run.join("model.sfc").is_file());

    let o = sfcomp(&["eval", "--run", &r, "--random", "--json", "--robots", "4"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_str(text(&o.stdout).trim()).unwrap();
    assert!(v["eval"]["mean_return"].as_f64().unwrap().is_finite());
    assert!(v["random"]["mean_return"].as_f64().unwrap().is_finite());
    assert_eq!(v["robots"], 4);

    let blob = run.join("exported.sfc");
    let o = sfcomp(&["export", "--run", &r, "-o", &blob.display().to_string()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let bytes = std::fs::read(&blob).unwrap();
    assert!(sfcomp_core::nets::Pointmass2dRegular::from_bytes(&bytes).is_ok());
    std::fs::remove_dir_all(&run).ok();
}
