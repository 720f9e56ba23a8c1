//! `sfcomp train`, `eval`, `export` as a user runs them: artefacts, Ctrl-C with
//! a checkpoint and `--resume`, and clear errors for bad input.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod support;
use support::{resume_quietly, sfcomp, sfcomp_ok, text, tmp};

fn fails_with(args: &[&str], needles: &[&str]) {
    let out = sfcomp(args);
    let err = text(&out.stderr);
    // Bad config or input: exit 2 (the table in `sfcomp --help`).
    assert_eq!(
        out.status.code(),
        Some(2),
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
    // Inside the range in f64, on its bound in the learner's f32.
    for (set, field) in [
        ("adam_beta1=0.99999999", "adam_beta1"),
        ("adam_eps=1e-50", "adam_eps"),
        ("tau=1e-50", "tau"),
        ("dropout=0.999999999", "dropout"),
    ] {
        let a = with(&["--set", set]);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        fails_with(&a, &[&format!("field `{field}`"), "in f32"]);
    }
    run(
        &["--env", "pointer2d", "--features", "simple"],
        &["field `features`", "pointer2d", "regular"],
    );
    run(&["--set", "eval_task=moon"], &["field `eval_task`"]);
    run(&["--set", "robots"], &["key=value"]);
    run(&["--set", "=3"], &["key=value"]);
    run(
        &["--set", r#"also_eval=["mixture", "single", "mixture"]"#],
        &[
            "field `also_eval`",
            "task mixture is listed twice (entries 0 and 2)",
        ],
    );
    // bench train names its flags' values in the report: a --set of one is refused.
    fails_with(
        &["bench", "train", "--set", "agent=sac"],
        &["--set agent: give it as --agent"],
    );
    fails_with(
        &["bench", "train", "--set", " robots = 4"],
        &["--set robots: give it as --robots"],
    );
    fails_with(
        &["bench", "train", "--loop-batch", "0"],
        &["--loop-batch: 0"],
    );
    fails_with(&["train", "--resume", "--out", &out], &["no checkpoint"]);
    fails_with(&["eval", "--run", &out], &["config.toml"]);
    // A run folder's config.toml at fault is named.
    let bad = tmp("bad-config");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("config.toml"), "bogus = 1\n").unwrap();
    let named = format!(
        "{}: unknown field `bogus`",
        bad.join("config.toml").display()
    );
    fails_with(&["eval", "--run", &bad.display().to_string()], &[&named]);
    std::fs::remove_dir_all(&bad).ok();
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
    let o = sfcomp_ok(&["train", "--help-config"]);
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
    let o = sfcomp_ok(&[
        "train",
        "--preset",
        "paper",
        "--agent",
        "sfgpi",
        "--set",
        "seed=4",
        "--dry-run",
    ]);
    let s = text(&o.stdout);
    assert!(
        s.contains("robots = 1024") && s.contains("lr_sf = 0.004976") && s.contains("seed = 4"),
        "{s}"
    );
}

/// Trains in the background, interrupts it like Ctrl-C once the first
/// evaluation is on disk, checks the checkpoint, resumes, evaluates and exports.
/// Waits for the first evaluation of the training into `run`, then sends
/// `signal` (`-INT`, `-TERM`) to process `pid` a moment later, mid-training.
fn signal_after_first_evaluation(run: &Path, signal: &str, pid: u32) {
    let t = Instant::now();
    while !run.join("metrics.jsonl").exists() {
        assert!(t.elapsed() < Duration::from_secs(60), "no first evaluation");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
    let killed = Command::new("kill")
        .args([signal, &pid.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
}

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
    signal_after_first_evaluation(&run, "-INT", child.id());
    let out = child.wait_with_output().unwrap();
    let (so, se) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(130), "SIGINT exits 130: {se}");
    assert!(
        so.contains("stopped at step") && so.contains("--resume"),
        "{so}\n{se}"
    );
    assert!(run.join("checkpoint/manifest.json").is_file());
    assert!(!run.join("model.sfc").exists());

    // Shortening the run below where it stopped is fine: it finishes at once... unless it
    // stopped before episode 1; either way it must succeed and write the model.
    let o = resume_quietly(&r, &["--episodes", "1"]);
    assert!(text(&o.stdout).contains("finished"), "{}", text(&o.stdout));
    assert!(run.join("model.sfc").is_file());

    let o = sfcomp_ok(&["eval", "--run", &r, "--random", "--json", "--robots", "4"]);
    let v: serde_json::Value = serde_json::from_str(text(&o.stdout).trim()).unwrap();
    assert!(v["eval"]["mean_return"].as_f64().unwrap().is_finite());
    assert!(v["random"]["mean_return"].as_f64().unwrap().is_finite());
    assert_eq!(v["robots"], 4);
    // The most robots a config takes, 16777216, need about 70 GiB: refused
    // from the estimate where that is more than the memory available (it
    // filled 12 GB before), not made.
    let available = std::fs::read_to_string("/proc/meminfo")
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix("MemAvailable:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .unwrap();
    if available < 60 << 20 {
        let o = sfcomp(&["eval", "--run", &r, "--robots", "16777216"]);
        assert_eq!(o.status.code(), Some(2));
        let e = text(&o.stderr);
        assert!(
            e.contains("16777216 evaluation robots would need about")
                && e.contains("evaluate fewer (--robots)"),
            "{e}"
        );
    }

    let blob = run.join("exported.sfc");
    sfcomp_ok(&["export", "--run", &r, "-o", &blob.display().to_string()]);
    let bytes = std::fs::read(&blob).unwrap();
    assert!(sfcomp_core::nets::Pointmass2dRegular::from_bytes(&bytes).is_ok());
    std::fs::remove_dir_all(&run).ok();
}

/// A replay buffer smaller than a mini-batch trains (sampling is with
/// replacement, as in the published code) and says so once; a buffer of at
/// least a mini-batch says nothing.
#[test]
fn a_buffer_smaller_than_a_mini_batch_is_noted() {
    let note = "note: buffer_size 32 is below batch_size 64: every mini-batch repeats transitions";
    for (buffer, noted) in [("32", true), ("64", false)] {
        let run = tmp(&format!("small-buffer-{buffer}"));
        let r = run.display().to_string();
        let set = format!("buffer_size={buffer}");
        let o = sfcomp_ok(&[
            "train",
            "--preset",
            "tiny",
            "--set",
            &set,
            "--out",
            &r,
            "--progress",
            "lines",
        ]);
        let (so, se) = (text(&o.stdout), text(&o.stderr));
        assert!(so.contains("finished: 500 steps"), "{so}");
        // With the header, on the progress stream.
        assert_eq!(
            se.matches("note: buffer_size").count(),
            usize::from(noted),
            "{se}"
        );
        if noted {
            assert!(se.contains(note), "{se}");
        }
    }
}

/// A finished run resumed again is reported as finished, with its last
/// evaluation from metrics.jsonl; every printed return says what it is over
/// and gives the scale; no line is wider than 100 columns.
#[test]
fn a_finished_run_is_reported_as_finished_with_its_last_evaluation() {
    let run = tmp("finished");
    let r = run.display().to_string();
    let args = [
        "train",
        "--preset",
        "tiny",
        "--episodes",
        "1",
        "--out",
        &r,
        "--progress",
        "lines",
    ];
    let o = sfcomp(&args);
    let (so, se) = (text(&o.stdout), text(&o.stderr));
    assert!(o.status.success(), "{se}");
    assert!(so.contains("finished: 500 steps"), "{so}");
    assert!(
        !so.contains("1 episodes") && !se.contains("1 episodes"),
        "{so}\n{se}"
    );
    for want in [
        "eval: mean of 8 robots",
        "one 500-step episode",
        "failures respawn",
        "scale:",
    ] {
        assert!(
            so.contains(want) && se.contains(want),
            "`{want}` not in\n{so}\n{se}"
        );
    }
    assert!(se.contains("1 episode,"), "{se}");
    // (A line that names the run folder is as wide as its path.)
    for l in so.lines().chain(se.lines()).filter(|l| !l.contains(&r)) {
        assert!(
            l.chars().count() <= 100,
            "{} columns: {l}",
            l.chars().count()
        );
    }
    let o = sfcomp_ok(&["train", "--resume", "--out", &r]);
    let so = text(&o.stdout);
    assert!(so.starts_with("already finished"), "{so}");
    assert!(
        !so.contains("resum") || so.contains("nothing to resume"),
        "{so}"
    );
    let line = so
        .lines()
        .find(|l| l.starts_with("last eval return "))
        .expect(&so);
    let v: f64 = line["last eval return ".len()..]
        .split_whitespace()
        .next()
        .and_then(|x| x.parse().ok())
        .expect(line);
    assert!(v.is_finite(), "{line}");
    assert!(
        so.contains("scale: random about -5183, best about +2900 (at most 5000)"),
        "{so}"
    );

    let o = sfcomp_ok(&["eval", "--run", &r, "--random", "--robots", "4"]);
    let so = text(&o.stdout);
    assert!(so.contains("eval: mean of 4 robots (seed 1000000)"), "{so}");
    assert!(so.contains("scale: random about -5183"), "{so}");
    std::fs::remove_dir_all(&run).ok();
}

/// A stderr that cannot be written (its reader gone, as in `2>&1 | head -1`,
/// or a full device) drops the progress lines: the run trains to its end and
/// writes its files, where a panic used to exit 101 and lose the run.
#[test]
fn a_broken_stderr_drops_the_progress_and_the_run_finishes() {
    for (name, full) in [("stderr-pipe", false), ("stderr-full", true)] {
        let run = tmp(name);
        let r = run.display().to_string();
        let stderr = if full {
            Stdio::from(std::fs::File::create("/dev/full").unwrap())
        } else {
            let (reader, writer) = std::io::pipe().unwrap();
            drop(reader);
            Stdio::from(writer)
        };
        let o = Command::new(env!("CARGO_BIN_EXE_sfcomp"))
            .args(["train", "--preset", "tiny", "--episodes", "1"])
            .args(["--out", &r, "--progress", "lines"])
            .stderr(stderr)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{name}: {:?} {}",
            o.status,
            text(&o.stdout)
        );
        assert!(text(&o.stdout).contains("finished: 500 steps"), "{name}");
        assert!(run.join("model.sfc").is_file(), "{name}");
        assert!(run.join("checkpoint").is_dir(), "{name}");
        std::fs::remove_dir_all(&run).ok();
    }
}

/// GNU `timeout`, itself stopped with SIGTERM, sends SIGTERM to sfcomp and
/// then again to sfcomp's process group: that is one signal passed on twice,
/// and the run still checkpoints. (It used to exit at the echo, without one,
/// whenever sfcomp had taken the first before the second came; the rule
/// itself is tested in `cli::signals`.)
#[test]
fn sigterm_through_timeout_checkpoints_despite_its_echo() {
    let run = tmp("term-timeout");
    let r = run.display().to_string();
    let child = Command::new("timeout")
        .args([
            "600",
            env!("CARGO_BIN_EXE_sfcomp"),
            "train",
            "--preset",
            "tiny",
        ])
        .args(["--episodes", "6", "--out", &r, "--progress", "lines"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("GNU timeout (coreutils)");
    signal_after_first_evaluation(&run, "-TERM", child.id());
    let out = child.wait_with_output().unwrap();
    let (so, se) = (text(&out.stdout), text(&out.stderr));
    assert!(!se.contains("second signal"), "{se}");
    assert_eq!(out.status.code(), Some(143), "{se}");
    assert!(so.contains("stopped at step"), "{so}\n{se}");
    assert!(run.join("checkpoint/manifest.json").is_file());
    std::fs::remove_dir_all(&run).ok();
}
