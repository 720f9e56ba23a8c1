//! The `sfcomp-firmware-sim` binary as a process: exit statuses, messages on
//! stderr, never a panic, JSON on stdout, the trace file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::blob::ModelKind;
use sfcomp_core::task::{EnvId, FeatureSet};

fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("firmware-sim-cli");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A [`tmp`] file holding `text` (a schedule, a damaged blob).
fn written(name: &str, text: impl AsRef<[u8]>) -> PathBuf {
    let path = tmp(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn blob(kind: ModelKind, env: EnvId, features: FeatureSet, name: &str) -> PathBuf {
    let meta = BlobMeta::new(kind, env, features).unwrap();
    let path = tmp(name);
    // Tests run in parallel and share these files: each writes its own
    // temporary and renames it into place, so that another test's binary never
    // reads a file half-written (the bytes are the same every time).
    let part = written(
        &format!("{name}.{:?}.part", std::thread::current().id()),
        random_model(&meta, 11).unwrap(),
    );
    std::fs::rename(&part, &path).unwrap();
    path
}

fn pm2d() -> PathBuf {
    blob(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
        "pm2d.sfc",
    )
}

fn sim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sfcomp-firmware-sim"))
        .args(args)
        .output()
        .unwrap()
}

/// Runs `run --model <model> <extra…>`, which must succeed.
#[track_caller]
fn run_ok(model: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["run", "--model", model.to_str().unwrap()];
    args.extend_from_slice(extra);
    let out = sim(&args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// [`run_ok`] with `--json`: the report, parsed.
#[track_caller]
fn run_json(model: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = extra.to_vec();
    args.push("--json");
    serde_json::from_slice(&run_ok(model, &args).stdout).unwrap()
}

/// Asserts `text` contains every one of `wants`.
#[track_caller]
fn assert_has_all(text: &str, wants: &[&str]) {
    for want in wants {
        assert!(text.contains(want), "`{want}` not in:\n{text}");
    }
}

#[track_caller]
fn fails_with(args: &[&str], code: i32, needle: &str) {
    let out = sim(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{args:?}: {err}");
    assert!(
        err.contains(needle),
        "{args:?}: stderr lacks `{needle}`: {err}"
    );
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    assert!(out.stdout.is_empty(), "{args:?}: stdout not empty");
}

#[test]
fn json_report_of_a_short_flight() {
    let model = pm2d();
    let v = run_json(&model, &["--episodes", "2"]);
    assert_eq!(v["schema"], "sfcomp-firmware-sim/report/v1");
    assert_eq!(v["episodes"].as_array().unwrap().len(), 2);
    for e in v["episodes"].as_array().unwrap() {
        for k in ["return", "success_fraction", "final_distance"] {
            assert!(e[k].as_f64().unwrap().is_finite(), "{k}");
        }
    }
    for k in ["min", "median", "p99", "max"] {
        assert!(v["loop"]["step_us"][k].as_f64().unwrap() >= 0.0);
    }
    assert!(v["loop"]["deadline_misses"].is_u64());
    for k in [
        "sensor-nan",
        "sensor-dropout",
        "sensor-stuck",
        "noise",
        "saturate",
        "safe_actions",
    ] {
        assert_eq!(v["faults"][k], 0, "{k}");
    }
}

#[test]
fn text_report_and_trace() {
    let model = pm2d();
    let trace = tmp("trace.csv");
    let out = run_ok(
        &model,
        &[
            "--episodes",
            "1",
            "--task",
            "nav",
            "--trace",
            trace.to_str().unwrap(),
            "--fault",
            "sensor-nan@0.2",
        ],
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert_has_all(
        &text,
        &[
            "episode",
            "timing",
            "deadline",
            "faults",
            "safe action",
            // What the returns are over, and their scale (docs/robots.md).
            "returns  one robot, 1 episode of up to 500 plant steps from seed 0",
            "at its first failure: no respawn",
            "best about +3800 (at most 5000)",
            "1 plant step of 1/60 s",
        ],
    );
    for plural in ["(s)", "(es)", "1 episodes", "1 failures"] {
        assert!(!text.contains(plural), "{plural}: {text}");
    }
    let csv = std::fs::read_to_string(&trace).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header.len(), 5 + 7 + 7 + 6 + 2 + 2 + 1 + 2 + 12 + 3);
    assert!(header.contains(&"kappa_5_1") && header.contains(&"chosen_0"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(!rows.is_empty());
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    for r in &rows {
        assert_eq!(r.len(), header.len());
        for k in 0..2 {
            let v: f32 = r[col(&format!("applied_{k}"))].parse().unwrap();
            assert!(v.is_finite());
        }
    }
    assert!(
        rows.iter().any(|r| r[col("safe")] == "1"),
        "a NaN reading gives a safe tick"
    );
}

#[test]
fn the_sample_schedule_flies() {
    let model = pm2d();
    let schedule = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/nav_then_hov.toml");
    let v = run_json(&model, &["--episodes", "1", "--schedule", schedule]);
    assert_eq!(v["segments"].as_array().unwrap().len(), 3);
}

#[test]
fn every_model_shape_flies() {
    for (kind, env, features) in [
        (
            ModelKind::Composition,
            EnvId::Pointmass2d,
            FeatureSet::Simple,
        ),
        (
            ModelKind::Composition,
            EnvId::Pointmass2d,
            FeatureSet::Augment,
        ),
        (
            ModelKind::Composition,
            EnvId::Pointer2d,
            FeatureSet::Regular,
        ),
        (
            ModelKind::Composition,
            EnvId::Pointmass3d,
            FeatureSet::Regular,
        ),
        (ModelKind::Sac, EnvId::Pointmass2d, FeatureSet::Regular),
        (ModelKind::Sac, EnvId::Pointer2d, FeatureSet::Regular),
    ] {
        let name = format!("{}-{}-{}.sfc", kind.name(), env.name(), features.name());
        let model = blob(kind, env, features, &name);
        let v = run_json(&model, &["--episodes", "1"]);
        assert_eq!(v["model"]["env"], env.name());
        let policy = if kind == ModelKind::Sac {
            "sac"
        } else {
            "dacgpi"
        };
        assert_eq!(v["config"]["policy"], policy);
        // The report says what was flown: SAC flies its mean, and has no
        // reference-compatible gating.
        let v = run_json(
            &model,
            &["--episodes", "1", "--mode", "explore", "--reference-compat"],
        );
        let sac = kind == ModelKind::Sac;
        assert_eq!(v["config"]["mode"], if sac { "exploit" } else { "explore" });
        assert_eq!(v["config"]["reference_compat"], !sac);
        let info = sim(&["info", "--model", model.to_str().unwrap()]);
        assert!(info.status.success());
    }
}

#[test]
fn help_has_examples_the_other_binary_and_the_exit_table() {
    let out = sim(&["--help"]);
    assert!(out.status.success());
    let help = String::from_utf8(out.stdout).unwrap();
    assert_has_all(
        &help,
        &[
            "run --model firmware-sim/assets/pm2d_regular.sfc",
            "info --model firmware-sim/assets/pm2d_regular.sfc",
            "--fault sensor-nan",
            "sfcomp --help",
            "README.md",
        ],
    );
    assert!(
        help.contains(sfcomp_firmware_sim::cli::EXIT_TABLE),
        "the help's table is EXIT_TABLE:\n{help}"
    );
    // The examples run as printed (from the workspace root).
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    for line in help
        .lines()
        .filter_map(|l| l.trim().strip_prefix("sfcomp-firmware-sim "))
    {
        let args: Vec<&str> = line.split_whitespace().collect();
        if args.first().is_some_and(|a| *a == "run" || *a == "info") {
            let out = Command::new(env!("CARGO_BIN_EXE_sfcomp-firmware-sim"))
                .args(&args)
                .current_dir(root)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{line}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
}

#[test]
fn bad_inputs_fail_cleanly() {
    let model = pm2d();
    let m = model.to_str().unwrap();
    let garbage = written("garbage.sfc", b"definitely not a blob");
    let bad_toml = written("bad.toml", "[[segment]]\nat = 0\ntask = \"warp\"\n");
    let g = garbage.to_str().unwrap();
    let s = bad_toml.to_str().unwrap();
    fails_with(&["run", "--model", m, "--task", "fly"], 2, "unknown task");
    fails_with(&["run", "--model", m, "--task", "w=1,2"], 2, "6 values");
    fails_with(
        &["run", "--model", m, "--task", "w=1,0,0,0,0,NaN"],
        2,
        "not finite",
    );
    fails_with(
        &["run", "--model", m, "--fault", "cosmic-ray"],
        2,
        "unknown fault",
    );
    fails_with(&["run", "--model", m, "--fault", "noise=NaN"], 2, "noise");
    fails_with(
        &[
            "run", "--model", m, "--fault", "noise=1", "--fault", "noise=2",
        ],
        2,
        "twice",
    );
    fails_with(&["run", "--model", m, "--budget-us", "NaN"], 2, "budget");
    // It would print as a budget of 0.0 us.
    fails_with(
        &["run", "--model", m, "--budget-us", "0.00001"],
        2,
        "at least 0.1 us",
    );
    // It would be flown as 0.
    fails_with(
        &["run", "--model", m, "--fault", "sensor-nan@1e-50"],
        2,
        "below the smallest float32",
    );
    fails_with(
        &["run", "--model", m, "--budget-us", "18446744073709551615"],
        2,
        "at most 1000000 us",
    );
    fails_with(&["run", "--model", m, "--rate", "50"], 2, "divide");
    fails_with(&["run", "--model", m, "--rule", "best"], 2, "unknown rule");
    fails_with(&["run", "--model", m, "--episodes", "0"], 2, "episodes");
    fails_with(&["run", "--model", m, "--schedule", s], 2, "unknown task");
    fails_with(
        &["run", "--model", m, "--schedule", "/nonexistent.toml"],
        2,
        "cannot read schedule",
    );
    fails_with(
        &[
            "run",
            "--model",
            m,
            "--rule",
            "msf",
            "--task",
            "w=1,-1,0,0,0,0",
        ],
        2,
        "msf",
    );
    fails_with(
        &["run", "--model", "/nonexistent.sfc"],
        2,
        "cannot read model",
    );
    fails_with(
        &["run", "--model", m, "--fault", "blob-bitflip=99999999999"],
        2,
        "bits",
    );
    fails_with(
        &["run", "--model", m, "--nonsense"],
        2,
        "unexpected argument",
    );
    fails_with(
        &["run", "--model", m, "--trace", "/nonexistent-dir/t.csv"],
        1,
        "trace",
    );
    // Endless inputs are read up to their limit, then refused (they used to
    // fill memory until the kernel killed the process).
    fails_with(
        &["run", "--model", "/dev/zero"],
        2,
        "more than 256 MiB, the limit for a blob",
    );
    fails_with(
        &["run", "--model", m, "--schedule", "/dev/zero"],
        2,
        "more than 1 MiB, the limit for a schedule",
    );
    fails_with(&["run", "--model", g], 3, "not an sfcomp blob");
    fails_with(&["info", "--model", g], 3, "refused by the loader");
    // A slot image (as `sfcomp export --format bin` writes) is named as one.
    let slot = written("slot.bin", [b"SFSL".as_slice(), &[0u8; 60]].concat());
    fails_with(
        &["run", "--model", slot.to_str().unwrap()],
        3,
        "not an sfcomp blob but a flash slot image",
    );
    fails_with(
        &["run", "--model", m, "--fault", "blob-bitflip=4000"],
        3,
        "checksum mismatch",
    );
}

/// No command writes to a path it also reads: `--trace` naming the model (also
/// through another spelling of the same path) or the schedule is refused, and
/// the input is left as it was.
#[test]
fn trace_onto_an_input_is_refused() {
    let model = blob(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
        "trace-self.sfc",
    );
    let before = std::fs::read(&model).unwrap();
    let m = model.to_str().unwrap();
    let dir = model.parent().unwrap();
    let other = dir.join(".").join("trace-self.sfc");
    fails_with(
        &["run", "--model", m, "--trace", m],
        2,
        "is the file given as --model",
    );
    fails_with(
        &["run", "--model", m, "--trace", other.to_str().unwrap()],
        2,
        "--model",
    );
    let sched = written("trace-self.toml", "");
    let s = sched.to_str().unwrap();
    fails_with(
        &["run", "--model", m, "--schedule", s, "--trace", s],
        2,
        "--schedule",
    );
    assert_eq!(std::fs::read(&model).unwrap(), before);
}

/// Runs `run --model <model> <extra…>`, which must fail with `code`, and
/// returns its stderr.
#[track_caller]
fn run_fails(model: &Path, extra: &[&str], code: i32) -> String {
    let mut args = vec!["run", "--model", model.to_str().unwrap()];
    args.extend_from_slice(extra);
    let out = sim(&args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(code), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    assert!(out.stdout.is_empty(), "{args:?}: stdout not empty");
    err
}

/// A fresh, empty folder for one test's files.
fn fresh_dir(name: &str) -> PathBuf {
    let dir = tmp(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The names of the files in `dir`, sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// Task weights that are finite but so large that `Psi . w` (or the reward)
/// overflows f32 would make every tick fly the safe action and the returns
/// `inf`/`null`: refused before flying, exit 2, naming the task or segment,
/// with no trace written. A large weight that still composes flies.
#[test]
fn tasks_that_overflow_are_refused_before_flying() {
    let model = pm2d();
    let dir = fresh_dir("overflow");
    let trace = dir.join("t.csv");
    let t = trace.to_str().unwrap();
    let err = run_fails(
        &model,
        &[
            "--episodes",
            "1",
            "--task",
            "w=1,1,0,3e38,0,10",
            "--trace",
            t,
        ],
        2,
    );
    assert_has_all(
        &err,
        &[
            "--task w=1,1,0,3e38,0,10 cannot be flown",
            "w=1,1,0,3e38,0,10",
            "non-finite q",
            "scale w down",
        ],
    );
    assert!(listing(&dir).is_empty(), "{:?}", listing(&dir));

    let sched = dir.join("huge.toml");
    std::fs::write(
        &sched,
        "[[segment]]\nat = 0\ntask = \"nav\"\n[[segment]]\nat = 4.0\nw = [1, 1, 0, 3e38, 0, 10]\n",
    )
    .unwrap();
    let err = run_fails(
        &model,
        &["--episodes", "1", "--schedule", sched.to_str().unwrap()],
        2,
    );
    assert_has_all(
        &err,
        &[
            "schedule segment 1 (at 4 s) cannot be flown",
            "scale w down",
        ],
    );

    // SAC ignores w when acting; the reward phi(s') . w still overflows.
    let sac = blob(
        ModelKind::Sac,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
        "overflow-sac.sfc",
    );
    let err = run_fails(
        &sac,
        &["--episodes", "1", "--task", "w=3e38,0,0,0,0,0", "--json"],
        2,
    );
    assert_has_all(&err, &["--task w=3e38,0,0,0,0,0 cannot be flown", "reward"]);

    // A blob that passes the loader (finite presets, valid CRC) but whose
    // navigation preset can never be composed: the mixture names it.
    let mut meta = BlobMeta::new(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    )
    .unwrap();
    meta.eval_nav[3] = -1.7e38;
    let bad = written("bad-preset.sfc", random_model(&meta, 11).unwrap());
    assert!(sim(&["info", "--model", bad.to_str().unwrap()])
        .status
        .success());
    let err = run_fails(&bad, &["--episodes", "1", "--json"], 2);
    assert_has_all(
        &err,
        &[
            "--task mixture cannot be flown",
            "nav weights",
            "-1.7e38",
            "eval_nav preset is unusable",
        ],
    );
    // Its other presets still fly.
    let v = run_json(&bad, &["--episodes", "1", "--task", "hov"]);
    assert!(v["summary"]["mean_return"].as_f64().unwrap().is_finite());

    // Large but composable weights are no reason to refuse.
    let v = run_json(&model, &["--episodes", "1", "--task", "w=1,1,0,1e6,0,10"]);
    assert!(v["summary"]["mean_return"].as_f64().unwrap().is_finite());
}

/// Weights that pass the first tick's check but overflow the composition at
/// states met later (this blob: the last feature at 8e37) leave the robot on
/// safe actions for most of the flight: with no fault injected, that is no
/// flight of the task, so the run is refused after it instead of reported.
#[test]
fn a_composition_that_fails_in_flight_without_faults_is_refused() {
    let model = pm2d();
    let err = run_fails(
        &model,
        &["--episodes", "2", "--task", "w=0,0,0,0,0,8e37"],
        2,
    );
    assert_has_all(
        &err,
        &[
            "the composition failed on",
            "no fault injected",
            "scale w down",
        ],
    );
    // The same blob with ordinary weights flies, composing on every tick.
    let v = run_json(&model, &["--episodes", "2", "--task", "w=0,0,0,0,0,10"]);
    assert_eq!(v["faults"]["compose_errors"], 0, "{v}");
}

/// A blob whose policy network overflows at every observation (finite
/// weights of 3e38, accepted by the loader) cannot be flown under any task:
/// the message says so, instead of blaming the task's preset.
#[test]
fn a_blob_whose_networks_overflow_is_refused_as_unflyable_under_any_task() {
    use sfcomp_core::blob::writer::write_model;
    let meta = BlobMeta::new(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    )
    .unwrap();
    let table = sfcomp_core::arch::model_table(
        meta.kind,
        meta.obs_dim,
        meta.action_dim,
        meta.feature_dim,
        meta.arch,
    );
    let bytes = write_model(&meta, |name| {
        let &(_, [r, c]) = table.iter().find(|(n, _)| *n == name)?;
        let (r, c) = (r as usize, c as usize);
        let value = if name == "policy.fc1.weight" {
            3e38
        } else {
            0.1
        };
        let dims = if c > 1 { vec![r, c] } else { vec![r] };
        Some((dims, vec![value; r * c]))
    })
    .unwrap();
    let model = written("overflowing-policy.sfc", bytes);
    for task in ["hov", "w=0,0,0,0,0,1"] {
        let err = run_fails(&model, &["--episodes", "1", "--task", task], 2);
        assert_has_all(&err, &["non-finite policy", "no task can fly this blob"]);
        assert!(!err.contains("preset is unusable"), "{err}");
    }
}

/// A reward that overflows only later in the flight (the first step is
/// finite) is refused after it, naming the episode and the task, instead of
/// being reported as `inf` / `null` with exit 0; the trace is not left behind.
#[test]
fn a_return_that_overflows_in_flight_is_refused() {
    let sac = blob(
        ModelKind::Sac,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
        "overflow-late-sac.sfc",
    );
    let dir = fresh_dir("overflow-late");
    let trace = dir.join("t.csv");
    let err = run_fails(
        &sac,
        &[
            "--episodes",
            "2",
            "--task",
            "w=0,0,0,0,2e37,0",
            "--trace",
            trace.to_str().unwrap(),
        ],
        2,
    );
    assert_has_all(
        &err,
        &[
            "episode 0: the return under --task w=0,0,0,0,2e37,0",
            "not finite",
            "scale w down",
        ],
    );
    assert!(listing(&dir).is_empty(), "{:?}", listing(&dir));
}

/// `w=` and a schedule's `w = []` give no values: the message counts 0.
#[test]
fn an_empty_weight_list_counts_zero_values() {
    let model = pm2d();
    let m = model.to_str().unwrap();
    fails_with(&["run", "--model", m, "--task", "w="], 2, "6 values");
    let out = sim(&["run", "--model", m, "--task", "w="]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("got 0"), "{err}");
    let sched = written("wempty.toml", "[[segment]]\nat = 0.0\nw = []\n");
    let out = sim(&["run", "--model", m, "--schedule", sched.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_has_all(&err, &["schedule segment 0", "6 values", "got 0"]);
}

/// A segment whose `at` rounds up to a tick after the episode's last one can
/// never fly: refused by ticks, not seconds, at the rate given.
#[test]
fn a_segment_after_the_last_tick_is_refused() {
    let model = pm2d();
    let late60 = written(
        "late60.toml",
        "[[segment]]\nat = 0.0\ntask = \"hov\"\n[[segment]]\nat = 8.33\ntask = \"nav\"\n",
    );
    let err = run_fails(
        &model,
        &["--episodes", "1", "--schedule", late60.to_str().unwrap()],
        2,
    );
    assert_has_all(
        &err,
        &[
            "schedule segment 1 (at 8.33 s)",
            "tick 500",
            "last tick at 60 Hz is tick 499 (8.317 s)",
        ],
    );
    let late = written("late.toml", "[[segment]]\nat = 8.3\ntask = \"nav\"\n");
    let l = late.to_str().unwrap();
    let err = run_fails(
        &model,
        &["--episodes", "1", "--schedule", l, "--rate", "1"],
        2,
    );
    assert_has_all(
        &err,
        &[
            "schedule segment 0 (at 8.3 s)",
            "tick 9",
            "last tick at 1 Hz is tick 8 (8.000 s)",
        ],
    );
    // At 60 Hz the same 8.3 s is tick 498, which flies.
    let v = run_json(&model, &["--episodes", "1", "--schedule", l]);
    assert_eq!(v["segments"][1]["start_tick"], 498);
    // The latest `at` each refusal suggests is itself accepted, on the last tick.
    for (rate, last) in [("60", 499), ("15", 124), ("6", 49), ("1", 8)] {
        let e = run_fails(
            &model,
            &[
                "--episodes",
                "1",
                "--schedule",
                late60.to_str().unwrap(),
                "--rate",
                rate,
            ],
            2,
        );
        let hint = e
            .split("an `at` of at most ")
            .nth(1)
            .and_then(|t| t.split(' ').next())
            .unwrap_or_else(|| panic!("no hint in: {e}"));
        let ok = written(
            &format!("latest{rate}.toml"),
            format!(
                "[[segment]]\nat = 0.0\ntask = \"hov\"\n[[segment]]\nat = {hint}\ntask = \"nav\"\n"
            ),
        );
        let v = run_json(
            &model,
            &[
                "--episodes",
                "1",
                "--schedule",
                ok.to_str().unwrap(),
                "--rate",
                rate,
            ],
        );
        assert_eq!(
            v["segments"][1]["start_tick"], last,
            "rate {rate}, at {hint}"
        );
    }
}

/// A segment no episode reached (each failed before it starts) has no mean
/// return: `null` in JSON and `-` in text, never a made-up 0.0.
#[test]
fn a_segment_no_episode_reached_has_no_mean() {
    let model = pm2d();
    let sched = written(
        "unreached.toml",
        "[[segment]]\nat = 0.0\ntask = \"nav\"\n[[segment]]\nat = 8.0\ntask = \"hov\"\n",
    );
    let s = sched.to_str().unwrap();
    let v = run_json(&model, &["--episodes", "2", "--schedule", s]);
    assert!(
        v["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .all(|e| e["outcome"] == "failure" && e["steps"].as_u64().unwrap() < 480),
        "the test needs episodes that fail before 8 s: {}",
        v["episodes"]
    );
    let seg = &v["segments"][1];
    assert_eq!(seg["episodes_reached"], 0);
    assert!(seg["mean_return"].is_null(), "{seg}");
    assert!(v["segments"][0]["mean_return"]
        .as_f64()
        .unwrap()
        .is_finite());
    let text =
        String::from_utf8(run_ok(&model, &["--episodes", "2", "--schedule", s]).stdout).unwrap();
    let line = text
        .lines()
        .find(|l| l.contains("from  8.000 s"))
        .unwrap_or_else(|| panic!("{text}"));
    assert!(
        line.contains("mean return          -  (0 episodes)"),
        "{line}"
    );
}

/// A trace that cannot be written completely (here: over the file-size limit,
/// as on a full disk) fails with exit 1 and leaves neither a partial trace nor
/// a temporary behind; an older trace at the path is kept as it was.
#[test]
fn a_failed_trace_write_leaves_no_partial_file() {
    let model = pm2d();
    let dir = fresh_dir("trace-fsize");
    let trace = dir.join("t.csv");
    // With SIGXFSZ ignored by the shell, and with its default action (which
    // would kill the process, leaving the temporary): the write past the limit
    // fails with EFBIG either way.
    for trap in ["trap '' XFSZ; ", ""] {
        let limited = |trace: &Path| {
            Command::new("sh")
                .arg("-c")
                .arg(format!("{trap}ulimit -f 8; exec \"$0\" \"$@\""))
                .arg(env!("CARGO_BIN_EXE_sfcomp-firmware-sim"))
                .args(["run", "--model", model.to_str().unwrap(), "--episodes", "3"])
                .arg("--trace")
                .arg(trace)
                .output()
                .unwrap()
        };
        let _ = std::fs::remove_file(&trace);
        let out = limited(&trace);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{trap}: {err}");
        assert!(err.contains("trace") && err.contains("too large"), "{err}");
        assert!(listing(&dir).is_empty(), "{:?}", listing(&dir));

        std::fs::write(&trace, "an earlier trace\n").unwrap();
        let out = limited(&trace);
        assert_eq!(out.status.code(), Some(1));
        assert_eq!(
            std::fs::read_to_string(&trace).unwrap(),
            "an earlier trace\n"
        );
        assert_eq!(listing(&dir), ["t.csv"]);
    }

    // Without the limit the same run replaces it with the whole trace.
    run_ok(
        &model,
        &["--episodes", "3", "--trace", trace.to_str().unwrap()],
    );
    let csv = std::fs::read_to_string(&trace).unwrap();
    assert!(csv.starts_with("episode,tick,"), "{csv}");
    assert_eq!(listing(&dir), ["t.csv"]);
}

/// A trace onto a device node or through a symlink writes through it: the node
/// or link is never replaced by a regular file.
#[test]
fn a_trace_writes_through_devices_and_symlinks() {
    use std::os::unix::fs::FileTypeExt;
    let model = pm2d();
    run_ok(&model, &["--episodes", "1", "--trace", "/dev/null"]);
    let meta = std::fs::symlink_metadata("/dev/null").unwrap();
    assert!(meta.file_type().is_char_device());

    let dir = fresh_dir("trace-link");
    let target = dir.join("target.csv");
    // Longer than the new trace: what is left of it would show.
    std::fs::write(&target, "old\n".repeat(1 << 16)).unwrap();
    let link = dir.join("link.csv");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    run_ok(
        &model,
        &["--episodes", "1", "--trace", link.to_str().unwrap()],
    );
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    let csv = std::fs::read_to_string(&target).unwrap();
    assert!(csv.starts_with("episode,tick,"), "{csv}");
    assert!(!csv.contains("old"), "the target was not truncated");
    assert_eq!(listing(&dir), ["link.csv", "target.csv"]);

    // The file a link leads to is written as a plain path is: a flight that
    // is refused (here a task whose composition overflows mid-flight) leaves it as
    // it was, and no temporary behind.
    std::fs::write(&target, "an earlier trace\n").unwrap();
    let err = run_fails(
        &model,
        &[
            "--episodes",
            "2",
            "--task",
            "w=0,0,0,0,0,8e37",
            "--trace",
            link.to_str().unwrap(),
        ],
        2,
    );
    assert!(err.contains("the composition failed on"), "{err}");
    assert_eq!(
        std::fs::read_to_string(&target).unwrap(),
        "an earlier trace\n"
    );
    assert_eq!(listing(&dir), ["link.csv", "target.csv"]);

    // A folder is refused before flying.
    let err = run_fails(
        &model,
        &["--episodes", "1", "--trace", dir.to_str().unwrap()],
        1,
    );
    assert!(err.contains("directory"), "{err}");
}

/// `--trace /dev/stderr` with stderr redirected to a log (`2>>log`) is
/// written through stderr's descriptor: the log is not truncated, and what the
/// run says on stderr comes after the trace instead of over it.
#[test]
fn a_trace_onto_stderr_appends_to_its_file() {
    let model = pm2d();
    let dir = fresh_dir("trace-stderr");
    let log = dir.join("log.txt");
    std::fs::write(&log, "PRECIOUS\n").unwrap();
    let out = Command::new("sh")
        .arg("-c")
        .arg("exec \"$0\" \"$@\" 2>>\"$LOG\"")
        .arg(env!("CARGO_BIN_EXE_sfcomp-firmware-sim"))
        .args(["run", "--model", model.to_str().unwrap(), "--episodes", "1"])
        .args(["--trace", "/dev/stderr"])
        .env("LOG", &log)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0));
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.starts_with("PRECIOUS\nepisode,tick,"),
        "{}",
        text.chars().take(200).collect::<String>()
    );
    // The report went to stdout, as without a trace.
    assert!(String::from_utf8_lossy(&out.stdout).contains("timing"));
}

/// `--trace /dev/fd/3` onto a pipe (as `>(cmd)` gives) is written through
/// the descriptor: the kernel's link names no path to follow.
#[test]
fn a_trace_onto_an_inherited_pipe_descriptor_is_written_through() {
    let model = pm2d();
    let out = Command::new("sh")
        .arg("-c")
        .arg("exec \"$0\" \"$@\" 3>&1 1>/dev/null")
        .arg(env!("CARGO_BIN_EXE_sfcomp-firmware-sim"))
        .args(["run", "--model", model.to_str().unwrap(), "--episodes", "1"])
        .args(["--trace", "/dev/fd/3"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("episode,tick,"));
}

/// A trace name as long as a folder takes (255 bytes) still gets its
/// temporary beside it.
#[test]
fn a_trace_with_the_longest_name_is_written() {
    let model = pm2d();
    let dir = fresh_dir("trace-long");
    let trace = dir.join(format!("{}.csv", "a".repeat(251)));
    run_ok(
        &model,
        &["--episodes", "1", "--trace", trace.to_str().unwrap()],
    );
    let csv = std::fs::read_to_string(&trace).unwrap();
    assert!(csv.starts_with("episode,tick,"));
    assert_eq!(listing(&dir).len(), 1);
}

/// A run stopped by SIGINT, SIGTERM or SIGHUP while it writes its trace exits
/// 130, 143 or 129 (128 + the signal, as shells report it), says so, and leaves neither a
/// partial trace nor the hidden temporary; an earlier trace at the path stays
/// as it was.
#[cfg(unix)]
#[test]
fn a_signal_mid_run_removes_the_unfinished_trace() {
    use std::io::Read;
    use std::process::Stdio;
    use std::time::{Duration, Instant};
    let model = pm2d();
    for (signal, code) in [("INT", 130), ("TERM", 143), ("HUP", 129)] {
        let dir = fresh_dir(&format!("trace-sig{signal}"));
        let trace = dir.join("t.csv");
        std::fs::write(&trace, "an earlier trace\n").unwrap();
        // 10 000 episodes: far longer than the test waits for the temporary.
        let mut child = Command::new(env!("CARGO_BIN_EXE_sfcomp-firmware-sim"))
            .args(["run", "--model", model.to_str().unwrap()])
            .args(["--episodes", "10000", "--trace"])
            .arg(&trace)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let pid = child.id().to_string();
        let deadline = Instant::now() + Duration::from_secs(60);
        let wait_for = |what: &str, done: &mut dyn FnMut() -> bool| {
            while !done() {
                if Instant::now() > deadline {
                    let _ = Command::new("kill").args(["-KILL", &pid]).status();
                    panic!("{signal}: {what} within 60 s");
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        // The flight is under way once its temporary is beside the trace.
        wait_for("no temporary appeared", &mut || listing(&dir).len() == 2);
        let sent = Command::new("kill")
            .args([&format!("-{signal}"), &pid])
            .status()
            .unwrap();
        assert!(sent.success());
        let mut status = None;
        wait_for("the run did not stop", &mut || {
            status = child.try_wait().unwrap();
            status.is_some()
        });
        let mut err = String::new();
        child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        assert_eq!(status.unwrap().code(), Some(code), "{signal}: {err}");
        assert!(
            err.contains("the unfinished trace was removed"),
            "{signal}: {err}"
        );
        assert_eq!(listing(&dir), ["t.csv"], "{signal}");
        assert_eq!(
            std::fs::read_to_string(&trace).unwrap(),
            "an earlier trace\n"
        );
    }
}
