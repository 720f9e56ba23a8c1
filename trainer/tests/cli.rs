//! The `sfcomp` binary: the bench prints its figure, bad arguments give clear errors.

mod support;
use support::{sfcomp, sfcomp_ok, text};

#[test]
fn bench_env_prints_robot_steps_per_second() {
    for env in ["pointmass2d", "pointer2d", "pointmass3d"] {
        let out = sfcomp(&[
            "bench",
            "env",
            "--env",
            env,
            "--robots",
            "300",
            "--seconds",
            "0.05",
        ]);
        assert!(out.status.success(), "{env}: {}", text(&out.stderr));
        let stdout = text(&out.stdout);
        let line = stdout
            .lines()
            .find(|l| l.starts_with("robot-steps/s: "))
            .expect(&stdout);
        let rate: f64 = line["robot-steps/s: ".len()..].parse().expect(line);
        assert!(rate > 0.0, "{line}");
    }
    for threads in ["1", "0"] {
        // 0: one per core, as in `train` and `bench train`.
        sfcomp_ok(&[
            "bench",
            "env",
            "--env",
            "pointmass2d",
            "--robots",
            "1",
            "--seconds",
            "0.02",
            "--threads",
            threads,
            "--features",
            "augment",
        ]);
    }
}

/// `bench train` states each update's multiply-adds and their share of the
/// FMA peak it measured in the same run, consistently with its update rate.
#[test]
fn bench_train_states_the_share_of_the_fma_peak() {
    let out = text(
        &sfcomp_ok(&[
            "bench",
            "train",
            "--agent",
            "dac",
            "--robots",
            "8",
            "--batch-sizes",
            "64",
            "--loop-batch",
            "64",
            "--seconds",
            "0.05",
            "--threads",
            "1",
        ])
        .stdout,
    );
    // The number in `line` between `after` and `until` (the line's end if empty).
    let number = |line: &str, after: &str, until: &str| -> f64 {
        let rest = &line[line.find(after).expect(line) + after.len()..];
        let end = if until.is_empty() {
            rest.len()
        } else {
            rest.find(until).expect(line)
        };
        rest[..end].trim().parse().expect(line)
    };
    let line = |prefix: &str| {
        out.lines()
            .find(|l| l.starts_with(prefix))
            .unwrap_or_else(|| panic!("no line `{prefix}...` in\n{out}"))
            .to_string()
    };
    let peak = number(&line("FMA peak, 1 thread: "), ": ", " GMAC/s");
    let rate = number(&line("updates/s at mini-batch 64: "), ": ", "");
    let work = line("multiply-adds per update at mini-batch 64: ");
    let (m, gmacs, share) = (
        number(&work, "64: ", " M ("),
        number(&work, " M (", " GMAC/s"),
        number(&work, "GMAC/s, ", " % of the FMA peak)"),
    );
    assert!(peak > 0.0 && rate > 0.0 && m > 0.0, "{out}");
    // Each printed figure is rounded (1, 1 and 0 decimals): half a unit of its
    // last digit, carried through the products.
    let rel = 0.05 / m + 0.05 / rate;
    assert!(
        (gmacs - m * rate / 1e3).abs() <= 0.05 + gmacs * rel + 1e-9,
        "{out}"
    );
    assert!(
        (share - 100.0 * m * rate / 1e3 / peak).abs() <= 0.5 + share * (rel + 0.05 / peak) + 1e-9,
        "{out}"
    );
}

fn scratch(name: &str) -> std::path::PathBuf {
    let p = std::env::temp_dir().join(format!("sfcomp-cli-exit-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    std::fs::create_dir_all(&p).unwrap();
    p
}

/// The exit-status table of `--help`: 2 for bad input (a missing or unreadable
/// file included, as in sfcomp-firmware-sim), 3 for a blob the loader refuses.
#[test]
fn exit_statuses_follow_the_table() {
    let dir = scratch("codes");
    let input = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../docs/examples/act-input.json"
    );
    let missing = dir.join("nope.sfc");
    let missing = missing.to_str().unwrap();
    let junk = dir.join("junk.sfc");
    std::fs::write(&junk, b"not a blob at all, just some bytes").unwrap();
    let junk = junk.to_str().unwrap();
    let bad_json = dir.join("bad.json");
    std::fs::write(&bad_json, b"{\"obs\": [[1, 2").unwrap();
    let bad_json = bad_json.to_str().unwrap();
    let no_input = dir.join("none.json");
    let no_input = no_input.to_str().unwrap();
    let no_run = dir.join("no-run");
    let no_run = no_run.to_str().unwrap();
    // A run folder whose model.sfc is damaged: eval refuses it as the loader does.
    let bad_run = dir.join("bad-run");
    std::fs::create_dir_all(&bad_run).unwrap();
    let cfg = sfcomp_ok(&["train", "--preset", "tiny", "--dry-run"]);
    std::fs::write(bad_run.join("config.toml"), &cfg.stdout).unwrap();
    std::fs::write(bad_run.join("model.sfc"), b"SFCB but not really").unwrap();
    let bad_run = bad_run.to_str().unwrap();
    let cases: &[(&[&str], i32, &str)] = &[
        (&["eval", "--run", bad_run], 3, "model.sfc"),
        (&["eval", "--run", bad_run, "--best"], 2, "best.sfc"),
        (
            &["act", "--model", missing, "--rule", "dac", "--input", input],
            2,
            "nope.sfc",
        ),
        (
            &["act", "--model", junk, "--rule", "dac", "--input", input],
            3,
            "junk.sfc",
        ),
        (
            &["act", "--model", junk, "--rule", "dac", "--input", no_input],
            2,
            "none.json",
        ),
        (
            &["act", "--model", junk, "--rule", "dac", "--input", bad_json],
            2,
            "not valid JSON",
        ),
        (&["eval", "--run", no_run], 2, "config.toml"),
        (
            &["export", "--run", no_run, "-o", missing],
            2,
            "config.toml",
        ),
        (
            &["train", "--preset", "nope", "--dry-run"],
            2,
            "unknown preset",
        ),
        (&["bench", "train", "--seconds", "0"], 2, "seconds"),
        // Refused before the robots or the buffer are made (the first
        // aborted allocating 56 GB; 0 failed in the learner, exit 1).
        (
            &["bench", "train", "--batch-sizes", "256,500000000"],
            2,
            "--batch-sizes: 500000000 is not a mini-batch size (batch_size must be between 1 and 4194304)",
        ),
        (
            &["bench", "train", "--batch-sizes", "0"],
            2,
            "--batch-sizes: 0 is not a mini-batch size",
        ),
        (
            &["bench", "env", "--env", "pointer2d", "--threads", "many"],
            2,
            "threads",
        ),
    ];
    for (args, code, hint) in cases {
        let out = sfcomp(args);
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(*code), "{args:?}: {stderr}");
        assert!(stderr.contains(hint), "{args:?}: `{hint}` not in {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn top_level_help_has_examples_the_other_binary_and_the_exit_table() {
    let out = sfcomp_ok(&["--help"]);
    let help = text(&out.stdout);
    for want in [
        "sfcomp train --env pointmass2d --agent dacgpi --preset tiny",
        "sfcomp eval --run runs/tiny --random",
        "--input docs/examples/act-input.json",
        "sfcomp-firmware-sim --help",
        "README.md",
        "Exit status (the same for sfcomp and sfcomp-firmware-sim):",
        "  2    bad command line or input, including a missing or unreadable input file",
        "  3    blob refused by the loader",
        "  130  interrupted (SIGINT, Ctrl-C)",
        "  143  terminated (SIGTERM)",
    ] {
        assert!(help.contains(want), "`{want}` not in:\n{help}");
    }
    assert!(
        help.contains(sfcomp_trainer::cli::error::EXIT_TABLE),
        "the help's table is EXIT_TABLE:\n{help}"
    );
}

#[test]
fn bad_arguments_are_explained() {
    let cases: &[(&[&str], &str)] = &[
        (
            &["bench", "env", "--env", "pointmass2d", "--robots", "0"],
            "between 1 and",
        ),
        (
            &["bench", "env", "--env", "pointmass2d", "--robots", "many"],
            "not a whole number",
        ),
        (&["bench", "env", "--env", "cartpole"], "pointmass2d"),
        (
            &["bench", "env", "--env", "pointer2d", "--seconds", "-1"],
            "seconds",
        ),
        (
            &["bench", "env", "--env", "pointer2d", "--seconds", "NaN"],
            "seconds",
        ),
        (
            &["bench", "env", "--env", "pointer2d", "--threads", "2000"],
            "threads",
        ),
        (
            &["bench", "env", "--env", "pointer2d", "--features", "fancy"],
            "regular",
        ),
        (&["bench", "env"], "--env"),
        (&["bench"], "env"),
        (&["fly"], "unrecognized subcommand"),
        // Past a config integer's range: the range, not "got string".
        (
            &["train", "--dry-run", "--seed", "9223372036854775808"],
            "field `seed`: must be at most 9223372036854775807, got 9223372036854775808",
        ),
        (
            &[
                "train",
                "--dry-run",
                "--set",
                "episodes=-99999999999999999999",
            ],
            "field `episodes`: must not be negative",
        ),
        // A float out of range as written, not as its 309 digits.
        (
            &["train", "--dry-run", "--set", "init_log_alpha=1e308"],
            "must be in [-20, 20], got 1e308",
        ),
        (&["export"], "<--run <RUN>|--blob <BLOB>>"),
        (
            &["experiment", "transfer", "--slurm", "--slurm-cpus", "0"],
            "--slurm-cpus",
        ),
        (
            &[
                "tune",
                "--agent",
                "sac",
                "--slurm",
                "4",
                "--slurm-cpus",
                "1025",
            ],
            "--slurm-cpus",
        ),
    ];
    for (args, hint) in cases {
        let out = sfcomp(args);
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(hint), "{args:?}: `{hint}` not in {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
    // Parsed fine, refused by the library as bad input: exit 2 with the reason.
    let out = sfcomp(&[
        "bench",
        "env",
        "--env",
        "pointer2d",
        "--features",
        "simple",
        "--seconds",
        "0.01",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(
        text(&out.stderr).trim(),
        "error: env pointer2d has no feature set simple (it has: regular)"
    );
}

#[test]
fn endless_or_huge_input_files_are_refused_at_their_limit() {
    // /dev/zero never ends: each input is read up to its limit, then refused
    // as bad input, naming the file and the limit (it used to fill memory
    // until the kernel killed the process).
    let dir = support::tmp("endless-inputs");
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("input.json");
    std::fs::write(
        &input,
        r#"{"obs": [[0, 0, 0, 0, 0, 0, 0]], "w": [[1, 0, 0, 0, 0, 0]]}"#,
    )
    .unwrap();
    let input = input.display().to_string();
    let model = dir.join("model.sfc");
    let meta = sfcomp_core::blob::writer::BlobMeta::new(
        sfcomp_core::blob::ModelKind::Composition,
        sfcomp_core::task::EnvId::Pointmass2d,
        sfcomp_core::task::FeatureSet::Regular,
    )
    .unwrap();
    std::fs::write(
        &model,
        sfcomp_core::blob::writer::random_model(&meta, 1).unwrap(),
    )
    .unwrap();
    let model = model.display().to_string();
    let out = dir.join("run").display().to_string();
    let cases: [(&[&str], &[&str]); 6] = [
        (
            &[
                "act",
                "--model",
                &model,
                "--rule",
                "dac",
                "--input",
                "/dev/zero",
            ],
            &["/dev/zero", "more than 16 MiB"],
        ),
        (
            &["act", "--model", "/dev/zero", "--input", &input],
            &["/dev/zero", "more than 256 MiB"],
        ),
        (
            &["act", "--model", "/dev/zero", "--input", "/dev/zero"],
            &["more than 256 MiB"],
        ),
        (
            &["train", "--preset", "/dev/zero", "--out", &out],
            &["/dev/zero", "more than 1 MiB"],
        ),
        (
            &[
                "export",
                "--blob",
                "/dev/zero",
                "--format",
                "bin",
                "--generation",
                "1",
                "-o",
                &out,
            ],
            &["/dev/zero", "more than 256 MiB"],
        ),
        (
            &[
                "experiment",
                "single",
                "--env",
                "pointmass2d",
                "--agents",
                "sac",
                "--seeds",
                "1",
                "--preset",
                "/dev/zero",
                "--out",
                &out,
            ],
            &["/dev/zero", "more than 1 MiB"],
        ),
    ];
    for (args, wants) in cases {
        let o = sfcomp(args);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(wants.iter().all(|w| err.contains(w)), "{args:?}: {err}");
    }
    assert!(!dir.join("run").exists(), "nothing may be written");
    let _ = std::fs::remove_dir_all(&dir);
}
