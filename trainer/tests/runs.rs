//! Run folders survive crashes, tampering and bad input (issue 17; docs/runs.md):
//! checkpoints are one verified unit, a failed command writes nothing, one
//! process per folder, SIGTERM / SIGINT checkpoint and exit 143 / 130, best.sfc
//! is never lost nor replaced by another run's, oversized configs are refused
//! before allocating.

use sfcomp_trainer::cli::error::{EXIT_FAILURE, EXIT_REFUSED, EXIT_USAGE};
use sfcomp_trainer::config::{resolve, Config};
use sfcomp_trainer::running::checkpoint;
use sfcomp_trainer::running::train::{self, Outcome, Progress, TrainError, TrainOptions};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod support;
use support::{resume_quietly, sfcomp, sfcomp_ok, text, tmp};

fn cfg(extra: &[(&str, &str)]) -> Config {
    let mut o: Vec<(String, String)> = vec![("eval_robots".into(), "4".into())];
    o.extend(extra.iter().map(|(k, v)| (k.to_string(), v.to_string())));
    resolve("tiny", &o).unwrap()
}

fn stopped_after(steps: u64) -> TrainOptions {
    TrainOptions {
        progress: Progress::Quiet,
        stop_after: Some(steps),
        ..TrainOptions::default()
    }
}

/// A run stopped (with a checkpoint) after `steps` vector steps.
fn stopped_run(name: &str, extra: &[(&str, &str)], steps: u64) -> (PathBuf, Config) {
    let run = tmp(name);
    let c = cfg(extra);
    let s = train::train(&c, &run, false, &stopped_after(steps)).unwrap();
    assert_eq!(s.outcome, Outcome::Stopped);
    (run, c)
}

/// A refusal with exactly `status` of the exit-status table (README, `sfcomp
/// --help`): [`EXIT_USAGE`] for bad input (a run folder that is not empty,
/// locked, damaged, of another config or run), [`EXIT_REFUSED`] for a blob the
/// loader refuses, [`EXIT_FAILURE`] for an output that cannot be written. No
/// panic, every needle in stderr; returns stderr.
#[track_caller]
fn refused(status: u8, args: &[&str], needles: &[&str]) -> String {
    let out = sfcomp(args);
    let err = text(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(i32::from(status)),
        "{args:?} should exit {status}: {err}"
    );
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
    }
    err
}

/// Every file under `dir` (but the lock file) with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                todo.push(p);
            } else if e.file_name() != train::LOCK_FILE {
                out.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[track_caller]
fn unchanged(run: &Path, before: &BTreeMap<PathBuf, Vec<u8>>, what: &str) {
    let after = snapshot(run);
    assert_eq!(
        after.keys().collect::<Vec<_>>(),
        before.keys().collect::<Vec<_>>(),
        "{what}: files added or removed"
    );
    for (p, b) in before {
        assert!(after[p] == *b, "{what}: {} changed", p.display());
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let t = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), t).unwrap();
        }
    }
}

fn ckpt_file(run: &Path, name: &str) -> PathBuf {
    let m = checkpoint::read_manifest(run).unwrap();
    checkpoint::dir(run).join(m.dir).join(name)
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

#[test]
fn a_flipped_byte_in_any_checkpoint_file_is_refused_by_export_and_resume_naming_the_file() {
    let (run, _) = stopped_run("flip", &[("agent", "dacgpi")], 30);
    let m = checkpoint::read_manifest(&run).unwrap();
    let names: Vec<String> = m.files.iter().map(|f| f.name.clone()).collect();
    assert_eq!(
        names,
        ["state.safetensors", "buffer.safetensors", "best.sfc"],
        "every file is in the manifest"
    );
    let mut tried = 0;
    for (k, name) in names
        .iter()
        .chain(["manifest".to_string()].iter())
        .enumerate()
    {
        let copy = tmp(&format!("flip-{k}"));
        copy_dir(&run, &copy);
        let path = if name == "manifest" {
            checkpoint::dir(&copy).join(checkpoint::MANIFEST)
        } else {
            ckpt_file(&copy, name)
        };
        let mut b = std::fs::read(&path).unwrap();
        // Byte 3 of the data (the flip), the middle, and the last byte.
        for at in [3.min(b.len() - 1), b.len() / 2, b.len() - 2] {
            b[at] ^= 0x10;
            std::fs::write(&path, &b).unwrap();
            let before = snapshot(&copy);
            let c = s(&copy);
            let fname = path.file_name().unwrap().to_str().unwrap();
            refused(
                EXIT_USAGE,
                &["export", "--run", &c, "-o", &s(&copy.join("x.sfc"))],
                &[fname],
            );
            refused(
                EXIT_USAGE,
                &["train", "--resume", "--out", &c, "--progress", "quiet"],
                &[fname],
            );
            unchanged(&copy, &before, "refused export / resume");
            b[at] ^= 0x10;
            std::fs::write(&path, &b).unwrap();
            tried += 2;
        }
        std::fs::remove_dir_all(&copy).ok();
    }
    assert_eq!(tried, 24);
    std::fs::remove_dir_all(&run).ok();
}

/// A checkpoint file that is a link to /dev/zero (or grew past what the
/// manifest says) is refused after reading no more than it can hold, not read
/// to the end of memory; data after the manifest's checksum line is named as
/// such.
#[test]
fn endless_or_grown_checkpoint_files_are_refused_without_reading_them_whole() {
    let (run, _) = stopped_run("endless", &[("agent", "dacgpi")], 30);
    let m = checkpoint::read_manifest(&run).unwrap();
    let manifest = checkpoint::dir(&run).join(checkpoint::MANIFEST);
    let held = std::fs::read(&manifest).unwrap();
    let r = s(&run);
    let out = s(&run.join("x.sfc"));
    let export = ["export", "--run", r.as_str(), "-o", out.as_str()];
    let restore = |path: &Path, bytes: &[u8]| {
        let _ = std::fs::remove_file(path);
        std::fs::write(path, bytes).unwrap();
    };

    let mut junk = held.clone();
    junk.extend_from_slice(b"junk\n");
    std::fs::write(&manifest, &junk).unwrap();
    refused(EXIT_USAGE, &export, &["data after its checksum line"]);
    let mut nul = held.clone();
    nul.push(0);
    std::fs::write(&manifest, &nul).unwrap();
    refused(EXIT_USAGE, &export, &["data after its checksum line"]);
    let mut not_hex = held.clone();
    let last = not_hex.len() - 2;
    not_hex[last] = b'z';
    std::fs::write(&manifest, &not_hex).unwrap();
    refused(EXIT_USAGE, &export, &["does not end in 16 hex digits"]);

    std::fs::remove_file(&manifest).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &manifest).unwrap();
    // No regular manifest: no checkpoint; --best reads it to check best.sfc.
    refused(EXIT_USAGE, &export, &["holds no checkpoint"]);
    refused(
        EXIT_USAGE,
        &["export", "--run", &r, "--best", "-o", &out],
        &["manifest.json", "more than 4194304 bytes"],
    );
    restore(&manifest, &held);

    let state = ckpt_file(&run, "state.safetensors");
    let bytes = std::fs::read(&state).unwrap();
    let said = m.files[0].bytes;
    std::fs::remove_file(&state).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &state).unwrap();
    refused(
        EXIT_USAGE,
        &export,
        &[
            "state.safetensors",
            &format!("more than the {said} bytes the manifest says"),
        ],
    );
    restore(&state, &bytes);

    let best = run.join("best.sfc");
    let blob = std::fs::read(&best).unwrap();
    std::fs::remove_file(&best).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &best).unwrap();
    refused(
        EXIT_USAGE,
        &["export", "--run", &r, "--best", "-o", &out],
        &["best.sfc", "more than 256 MiB"],
    );
    restore(&best, &blob);
    // Mended, the run exports again.
    let o = sfcomp(&export);
    assert!(o.status.success(), "{}", text(&o.stderr));
    std::fs::remove_dir_all(&run).ok();
}

/// The states a kill -9 can leave mid-save: files of the next checkpoint folder
/// written but no manifest naming them, or a manifest temp file. The previous
/// complete checkpoint is resumed, never a mix.
#[test]
fn an_interrupted_save_leaves_the_previous_checkpoint_current() {
    let (run, c) = stopped_run("torn", &[("agent", "sac")], 40);
    let m = checkpoint::read_manifest(&run).unwrap();
    let next = checkpoint::dir(&run).join(format!("g{:012}", m.generation + 1));
    std::fs::create_dir_all(&next).unwrap();
    // A newer buffer without its state (the torn pair), and a torn manifest.
    std::fs::copy(
        ckpt_file(&run, "buffer.safetensors"),
        next.join("buffer.safetensors"),
    )
    .unwrap();
    std::fs::write(next.join("state.safetensors"), b"half").unwrap();
    std::fs::write(
        checkpoint::dir(&run).join("manifest.json.tmp"),
        b"{\"format\": \"sfc",
    )
    .unwrap();
    let v = checkpoint::verify(&run).unwrap();
    assert_eq!(v.manifest.step, 40);
    let s = train::train(&c, &run, true, &stopped_after(10)).unwrap();
    assert_eq!(s.state.steps, 50, "resumed from step 40");
    let m2 = checkpoint::read_manifest(&run).unwrap();
    assert_eq!(m2.step, 50);
    // The new save replaced the leftovers; exactly one checkpoint folder remains.
    let dirs: Vec<_> = std::fs::read_dir(checkpoint::dir(&run))
        .unwrap()
        .flatten()
        .filter(|e| e.path().is_dir())
        .collect();
    assert_eq!(dirs.len(), 1);
    checkpoint::verify(&run).unwrap();
    std::fs::remove_dir_all(&run).ok();
}

fn spawn_train(run: &Path, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args(["train", "--preset", "tiny"])
        .args(["--out", &s(run), "--progress", "lines"])
        .args(["--set", "eval_robots=4"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn wait_for(p: &Path, secs: u64) {
    let t = Instant::now();
    while !p.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(secs),
            "{} never appeared",
            p.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// kill -9 at many points of a run that checkpoints often: every time, the
/// checkpoint on disk verifies, its state and buffer are of the same step, and
/// the run resumes.
#[test]
fn kill_9_at_any_point_leaves_a_verified_checkpoint_that_resumes() {
    let run = tmp("kill9");
    let mut child = spawn_train(
        &run,
        &[
            "--agent",
            "sac",
            "--episodes",
            "40",
            "--eval-every",
            "1",
            "--set",
            "eval_robots=1",
        ],
    );
    wait_for(&run.join("checkpoint").join(checkpoint::MANIFEST), 60);
    let mut kills = 0;
    let mut steps = Vec::new();
    for k in 0..6u64 {
        std::thread::sleep(Duration::from_millis(150 + 97 * k));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        kills += 1;
        let v = checkpoint::verify(&run).unwrap_or_else(|e| panic!("after kill {k}: {e}"));
        let buf = safetensors::SafeTensors::read_metadata(&v.files["buffer.safetensors"])
            .unwrap()
            .1
            .metadata()
            .clone()
            .unwrap();
        assert_eq!(buf["steps"], v.manifest.step.to_string(), "torn pair");
        steps.push(v.manifest.step);
        child = spawn_train(&run, &["--resume", "--episodes", "40"]);
    }
    child.kill().ok();
    child.wait().ok();
    assert_eq!(kills, 6);
    assert!(steps.windows(2).all(|w| w[0] <= w[1]), "{steps:?}");
    std::fs::remove_dir_all(&run).ok();
}

#[test]
fn a_second_process_on_a_run_folder_is_refused_naming_the_folder_and_pid() {
    let run = tmp("lock");
    let lock = train::RunLock::acquire(&run).unwrap();
    match train::RunLock::acquire(&run) {
        Err(TrainError::Locked { dir, pid }) => {
            assert_eq!(dir, run);
            assert_eq!(pid, Some(std::process::id()));
        }
        other => panic!("{other:?}"),
    }
    drop(lock);
    std::fs::remove_dir_all(&run).ok();

    // Two processes: the second one's train and resume are refused.
    let run = tmp("lock2");
    let mut child = spawn_train(&run, &["--episodes", "200"]);
    wait_for(&run.join("checkpoint").join(checkpoint::MANIFEST), 60);
    let pid = child.id().to_string();
    let r = s(&run);
    let e = refused(
        EXIT_USAGE,
        &["train", "--resume", "--out", &r, "--progress", "quiet"],
        &["is in use by another sfcomp process", &r, &pid],
    );
    assert!(e.contains("one process per run folder"), "{e}");
    refused(
        EXIT_USAGE,
        &["train", "--preset", "tiny", "--force", "--out", &r],
        &["in use", &pid],
    );
    child.kill().unwrap();
    child.wait().unwrap();
    std::fs::remove_dir_all(&run).ok();
}

fn signal_stops_with_a_checkpoint(sig: &str, code: i32) {
    let run = tmp(&format!("sig{code}"));
    let child = spawn_train(&run, &["--episodes", "200"]);
    wait_for(&run.join("checkpoint").join(checkpoint::MANIFEST), 60);
    std::thread::sleep(Duration::from_millis(200));
    let before = checkpoint::read_manifest(&run).unwrap().generation;
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let t = Instant::now();
    let out = child.wait_with_output().unwrap();
    assert!(t.elapsed() < Duration::from_secs(30));
    let (so, se) = (text(&out.stdout), text(&out.stderr));
    assert_eq!(out.status.code(), Some(code), "{sig}: {se}");
    assert!(so.contains("stopped at step"), "{so}\n{se}");
    let v = checkpoint::verify(&run).unwrap();
    assert!(
        v.manifest.generation > before,
        "a new checkpoint at the stop"
    );
    assert!(!run.join("model.sfc").exists());
    std::fs::remove_dir_all(&run).ok();
}

#[test]
fn sigterm_checkpoints_and_exits_143() {
    signal_stops_with_a_checkpoint("-TERM", 143);
}

#[test]
fn sigint_checkpoints_and_exits_130() {
    signal_stops_with_a_checkpoint("-INT", 130);
}

#[test]
fn a_new_run_refuses_a_non_empty_folder_unless_forced() {
    let run = tmp("nonempty");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("metrics.jsonl"), b"{\"mine\": 1}\n").unwrap();
    std::fs::write(run.join("notes.txt"), b"keep me").unwrap();
    let before = snapshot(&run);
    let r = s(&run);
    refused(
        EXIT_USAGE,
        &["train", "--preset", "tiny", "--out", &r],
        &["is not empty", "--force"],
    );
    unchanged(&run, &before, "refused new run");
    assert!(!run.join(train::LOCK_FILE).exists(), "not even a lock file");
    // In-process, the same refusal as a value.
    let e = train::train(&cfg(&[]), &run, false, &stopped_after(1)).unwrap_err();
    assert!(matches!(e, TrainError::NotEmpty { .. }), "{e}");
    // --force: the run's artefacts are replaced, other files stay.
    sfcomp_ok(&[
        "train",
        "--preset",
        "tiny",
        "--out",
        &r,
        "--force",
        "--episodes",
        "1",
        "--set",
        "eval_robots=2",
        "--progress",
        "quiet",
    ]);
    assert_eq!(std::fs::read(run.join("notes.txt")).unwrap(), b"keep me");
    assert!(!std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .contains("mine"));
    // A finished run: a new one there is refused too.
    refused(
        EXIT_USAGE,
        &["train", "--preset", "tiny", "--out", &r],
        &["is not empty"],
    );
    std::fs::remove_dir_all(&run).ok();
}

#[test]
fn a_failed_resume_leaves_every_file_as_it_was() {
    let (run, _) = stopped_run("failresume", &[("agent", "dac")], 30);
    let r = s(&run);
    let before = snapshot(&run);
    let resume = |extra: &[&str], needles: &[&str]| {
        let mut a = vec!["train", "--resume", "--out", &r, "--progress", "quiet"];
        a.extend_from_slice(extra);
        refused(EXIT_USAGE, &a, needles);
        unchanged(&run, &before, &format!("{extra:?}"));
    };
    resume(
        &["--set", "lr_sf=0.5"],
        &["the command line", "lr_sf = 0.5", "may change on resume"],
    );
    resume(&["--set", "buffer_size=2147483648"], &["buffer_size"]);
    resume(&["--robots", "8"], &["robots"]);
    resume(&["--set", "lr_sff=1"], &["unknown field `lr_sff`"]);
    // A damaged checkpoint with a changeable override: nothing written either.
    let state = ckpt_file(&run, "state.safetensors");
    let mut b = std::fs::read(&state).unwrap();
    b[100] ^= 1;
    std::fs::write(&state, &b).unwrap();
    let before_damaged = snapshot(&run);
    let mut a = vec!["train", "--resume", "--out", &r, "--set", "episodes=3"];
    a.push("--progress");
    a.push("quiet");
    refused(EXIT_USAGE, &a, &["state.safetensors", "damaged"]);
    unchanged(&run, &before_damaged, "damaged checkpoint");
    b[100] ^= 1;
    std::fs::write(&state, &b).unwrap();
    // A config.toml that is not the checkpoint's (empty: all defaults) is refused, naming fields.
    let cfg_path = run.join("config.toml");
    let good = std::fs::read(&cfg_path).unwrap();
    std::fs::write(&cfg_path, b"").unwrap();
    let before_empty = snapshot(&run);
    let e = refused(
        EXIT_USAGE,
        &["train", "--resume", "--out", &r, "--progress", "quiet"],
        &["config.toml disagrees with the checkpoint", "robots"],
    );
    assert!(e.contains("buffer_size"), "{e}");
    refused(
        EXIT_USAGE,
        &["export", "--run", &r, "-o", &s(&run.join("x.sfc"))],
        &["config.toml disagrees"],
    );
    unchanged(&run, &before_empty, "empty config.toml");
    std::fs::write(&cfg_path, &good).unwrap();
    // A changeable field differs: the resume goes on.
    resume_quietly(&r, &["--episodes", "1", "--set", "threads=1"]);
    std::fs::remove_dir_all(&run).ok();
}

#[test]
fn oversized_buffers_are_refused_before_allocating_with_the_estimate() {
    let out = tmp("huge");
    let o = s(&out);
    for (set, field) in [
        ("buffer_size=2147483648", "buffer_size 2147483648"),
        ("robots=16777216", "robots 16777216"),
        ("eval_robots=16777216", "eval_robots 16777216"),
        ("batch_size=4194304", "batch_size 4194304"),
    ] {
        let t = Instant::now();
        refused(
            EXIT_USAGE,
            &["train", "--preset", "tiny", "--out", &o, "--set", set],
            &["would need about", "MemAvailable", field, "bytes"],
        );
        assert!(t.elapsed() < Duration::from_secs(10), "{set}: refused late");
        assert!(!out.exists(), "{set}: nothing may be written");
    }
    // Deterministic: against a given amount of memory.
    let c = cfg(&[("buffer_size", "100000")]);
    let e = train::memory_estimate(&c);
    assert_eq!(e.buffer, 100_000 * (2 * 7 + 2 + 6 + 1) * 4);
    assert!(train::check_memory(&c, Some(e.total())).is_ok());
    let err = train::check_memory(&c, Some(e.total() - 1)).unwrap_err();
    assert!(err.to_string().contains("buffer_size 100000"), "{err}");
    assert!(train::check_memory(&c, None).is_ok(), "no figure: no check");
}

#[test]
fn threads_above_the_cores_are_clamped() {
    let c = cfg(&[("threads", "1024")]);
    assert_eq!(train::worker_threads(&c, 2), 2);
    assert_eq!(train::worker_threads(&cfg(&[("threads", "0")]), 3), 3);
    assert_eq!(train::worker_threads(&cfg(&[("threads", "1")]), 3), 1);
}

#[test]
fn best_sfc_follows_the_checkpoint_and_export_best_refuses_another_runs() {
    let (dacgpi, _) = stopped_run("best-dacgpi", &[("agent", "dacgpi")], 20);
    let (sac, _) = stopped_run("best-sac", &[("agent", "sac")], 20);
    let (dac, _) = stopped_run("best-dac", &[("agent", "dac"), ("seed", "2")], 20);
    let r = s(&dacgpi);
    let out = dacgpi.join("exported.sfc");
    sfcomp_ok(&["export", "--run", &r, "--best", "-o", &s(&out)]);
    assert_eq!(
        std::fs::read(&out).unwrap(),
        std::fs::read(dacgpi.join("best.sfc")).unwrap()
    );
    let own = std::fs::read(dacgpi.join("best.sfc")).unwrap();
    assert_eq!(own, std::fs::read(ckpt_file(&dacgpi, "best.sfc")).unwrap());
    std::fs::remove_file(&out).unwrap();
    // A SAC best.sfc in a DAC-GPI run, and another composition run's.
    std::fs::copy(sac.join("best.sfc"), dacgpi.join("best.sfc")).unwrap();
    refused(
        EXIT_USAGE,
        &["export", "--run", &r, "--best", "-o", &s(&out)],
        &["best.sfc", "sac model", "dacgpi"],
    );
    std::fs::copy(dac.join("best.sfc"), dacgpi.join("best.sfc")).unwrap();
    refused(
        EXIT_USAGE,
        &["export", "--run", &r, "--best", "-o", &s(&out)],
        &[
            "best.sfc",
            "not the best model this run's checkpoint recorded",
        ],
    );
    assert!(!out.exists());
    // As after a crash between best.sfc and the checkpoint: resume puts the
    // checkpoint's best back, never another (or worse) one.
    let c = sfcomp_trainer::config::load(&dacgpi.join("config.toml")).unwrap();
    train::train(&c, &dacgpi, true, &stopped_after(5)).unwrap();
    assert_eq!(std::fs::read(dacgpi.join("best.sfc")).unwrap(), own);
    // No command writes to a path it also reads.
    refused(
        EXIT_USAGE,
        &["export", "--run", &r, "-o", &s(&dacgpi.join("config.toml"))],
        &["reads"],
    );
    // A best.sfc that is no blob: the loader's refusal, for export and eval.
    std::fs::write(dacgpi.join("best.sfc"), b"not a blob").unwrap();
    refused(
        EXIT_REFUSED,
        &["export", "--run", &r, "--best", "-o", &s(&out)],
        &["best.sfc"],
    );
    refused(
        EXIT_REFUSED,
        &["eval", "--run", &r, "--best"],
        &["best.sfc"],
    );
    assert!(!out.exists());
    std::fs::write(dacgpi.join("best.sfc"), &own).unwrap();
    // An output that cannot be written (its folder is a file): a failure, not bad input.
    refused(
        EXIT_FAILURE,
        &[
            "export",
            "--run",
            &r,
            "-o",
            &s(&sac.join("config.toml").join("x.sfc")),
        ],
        &["config.toml is a file, not a folder"],
    );
    for d in [dacgpi, sac, dac] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn eval_and_resume_check_the_finished_runs_files_they_read() {
    let run = tmp("finished-files");
    let c = cfg(&[("agent", "dacgpi")]);
    let quiet = TrainOptions {
        progress: Progress::Quiet,
        ..TrainOptions::default()
    };
    assert_eq!(
        train::train(&c, &run, false, &quiet).unwrap().outcome,
        Outcome::Finished
    );
    let (sac, _) = stopped_run("finished-files-sac", &[("agent", "sac")], 20);
    let r = s(&run);
    sfcomp_ok(&["eval", "--run", &r]);
    // eval's own settings are not the run's fixed fields, whatever it scores.
    for source in [&[][..], &["--checkpoint"][..], &["--best"][..]] {
        let mut a = vec!["eval", "--run", &r, "--robots", "2", "--seed", "7"];
        a.extend_from_slice(source);
        sfcomp_ok(&a);
    }
    let before = snapshot(&run);
    // A config.toml that is not the run's (empty: every default) would score
    // the model under other settings: refused, as by export and resume.
    let cfg_path = run.join("config.toml");
    std::fs::write(&cfg_path, b"").unwrap();
    refused(
        EXIT_USAGE,
        &["eval", "--run", &r],
        &["config.toml disagrees with the checkpoint", "robots"],
    );
    let exported = tmp("finished-files-best.sfc");
    refused(
        EXIT_USAGE,
        &["export", "--run", &r, "--best", "-o", &s(&exported)],
        &["config.toml disagrees with the checkpoint"],
    );
    assert!(!exported.exists());
    std::fs::write(&cfg_path, &before[&cfg_path]).unwrap();
    // Another kind of model copied in as model.sfc or best.sfc.
    for name in ["model.sfc", "best.sfc"] {
        let p = run.join(name);
        std::fs::copy(sac.join("best.sfc"), &p).unwrap();
        let mut a = vec!["eval", "--run", &r];
        if name == "best.sfc" {
            a.push("--best");
        }
        refused(EXIT_USAGE, &a, &[name, "sac model", "dacgpi"]);
        std::fs::write(&p, &before[&p]).unwrap();
    }
    // A model of the same kind that is not the one the run finished with:
    // another run's, or this run's own best.sfc copied over model.sfc.
    let (other, _) = stopped_run("finished-files-other", &[("agent", "dacgpi")], 20);
    let model = run.join("model.sfc");
    let own_best = &before[&run.join("best.sfc")];
    let mut copies = vec![std::fs::read(other.join("best.sfc")).unwrap()];
    // (Unless its best evaluation was the final one: then it is the same model.)
    if own_best != &before[&model] {
        copies.push(own_best.clone());
    }
    for bytes in copies {
        assert_ne!(
            bytes, before[&model],
            "another run's model equals this one's"
        );
        std::fs::write(&model, &bytes).unwrap();
        refused(
            EXIT_USAGE,
            &["eval", "--run", &r],
            &[
                "model.sfc",
                "not the model this run finished with",
                "--checkpoint",
            ],
        );
        // What the refusal points to works: the checkpoint scores, and a
        // resume of the finished run writes model.sfc again from it.
        sfcomp_ok(&["eval", "--run", &r, "--checkpoint", "--robots", "2"]);
        let out = sfcomp_ok(&["train", "--resume", "--out", &r, "--progress", "quiet"]);
        let said = text(&out.stdout);
        assert!(
            said.contains("written again from the checkpoint") && said.contains("already finished"),
            "{said}"
        );
        assert_eq!(std::fs::read(&model).unwrap(), before[&model]);
    }
    // A model.sfc that is there but no blob is refused, not passed over for
    // the checkpoint (eval scored the checkpoint and said so in a word).
    std::fs::remove_file(&model).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &model).unwrap();
    refused(
        EXIT_USAGE,
        &["eval", "--run", &r],
        &["model.sfc", "not a regular file"],
    );
    std::fs::remove_file(&model).unwrap();
    // A FIFO would be waited on for ever; a dangling link is no model either.
    assert!(Command::new("mkfifo")
        .arg(&model)
        .status()
        .unwrap()
        .success());
    refused(
        EXIT_USAGE,
        &["eval", "--run", &r],
        &["model.sfc", "not a regular file"],
    );
    std::fs::remove_file(&model).unwrap();
    std::os::unix::fs::symlink("gone.sfc", &model).unwrap();
    refused(EXIT_USAGE, &["eval", "--run", &r], &["model.sfc"]);
    std::fs::remove_file(&model).unwrap();
    std::fs::create_dir(&model).unwrap();
    refused(EXIT_USAGE, &["eval", "--run", &r], &["model.sfc"]);
    std::fs::remove_dir(&model).unwrap();
    // A deleted model.sfc makes the run unfinished: the resume exports the
    // final checkpoint's model again.
    sfcomp_ok(&["train", "--resume", "--out", &r, "--progress", "quiet"]);
    assert_eq!(std::fs::read(&model).unwrap(), before[&model]);
    // One past the blob limit (a sparse file: no disk taken) is written again.
    std::fs::File::create(&model)
        .unwrap()
        .set_len((256 << 20) + 1)
        .unwrap();
    let out = sfcomp_ok(&["train", "--resume", "--out", &r, "--progress", "quiet"]);
    let said = text(&out.stdout);
    assert!(
        said.contains("model.sfc was larger than any model: written again from the checkpoint"),
        "{said}"
    );
    assert_eq!(std::fs::read(&model).unwrap(), before[&model]);
    // The repair writes under the run's lock: while another process holds
    // it (an extension training there), the resume is refused and model.sfc
    // is left as it is.
    let foreign = std::fs::read(other.join("best.sfc")).unwrap();
    std::fs::write(&model, &foreign).unwrap();
    let lock = train::RunLock::acquire(&run).unwrap();
    refused(
        EXIT_USAGE,
        &["train", "--resume", "--out", &r, "--progress", "quiet"],
        &["in use by another sfcomp process"],
    );
    assert_eq!(std::fs::read(&model).unwrap(), foreign);
    drop(lock);
    sfcomp_ok(&["train", "--resume", "--out", &r, "--progress", "quiet"]);
    assert_eq!(std::fs::read(&model).unwrap(), before[&model]);
    unchanged(&run, &before, "eval's refusals");
    // A damaged line of the history: the resume refuses it, naming the line,
    // and rewinds nothing (it used to drop the line and every one after it).
    let metrics = run.join("metrics.jsonl");
    let good = before[&metrics].clone();
    let first_end = good.iter().position(|&b| b == b'\n').unwrap();
    let mut damaged = b"garbage".to_vec();
    damaged.extend_from_slice(&good[first_end..]);
    std::fs::write(&metrics, &damaged).unwrap();
    let before_damaged = snapshot(&run);
    refused(
        EXIT_USAGE,
        &["train", "--resume", "--out", &r, "--progress", "quiet"],
        &["metrics.jsonl line 1", "not a metrics record"],
    );
    unchanged(&run, &before_damaged, "damaged metrics.jsonl");
    std::fs::write(&metrics, &good).unwrap();
    // The config check holds for a finished run too: its answer must not
    // describe other settings (edited config.toml, or a fixed field on the
    // command line).
    let edited = String::from_utf8(before[&cfg_path].clone())
        .unwrap()
        .replace("eval_robots = 4", "eval_robots = 5");
    assert_ne!(edited.as_bytes(), &before[&cfg_path][..]);
    std::fs::write(&cfg_path, &edited).unwrap();
    refused(
        EXIT_USAGE,
        &["train", "--resume", "--out", &r, "--progress", "quiet"],
        &["config.toml disagrees", "eval_robots"],
    );
    std::fs::write(&cfg_path, &before[&cfg_path]).unwrap();
    refused(
        EXIT_USAGE,
        &[
            "train",
            "--resume",
            "--out",
            &r,
            "--set",
            "robots=8",
            "--progress",
            "quiet",
        ],
        &["robots"],
    );
    unchanged(&run, &before, "a finished run's refused resumes");
    // The final evaluation's line cut off (no newline): the checkpoint says the
    // run is finished, so nothing is rewound and the answer says what is missing.
    let cut = &good[..good.len() - 10];
    std::fs::write(&metrics, cut).unwrap();
    let out = resume_quietly(&r, &[]);
    let said = text(&out.stdout);
    assert!(
        said.contains("already finished") && said.contains("no record of the final evaluation"),
        "{said}"
    );
    assert_eq!(std::fs::read(&metrics).unwrap(), cut, "nothing rewound");
    // A last line cut short by a crash (no newline) is what a resume rewinds past.
    let mut torn = good.clone();
    torn.extend_from_slice(b"{\"step\":");
    std::fs::write(&metrics, &torn).unwrap();
    let out = resume_quietly(&r, &[]);
    assert!(
        text(&out.stdout).contains("already finished"),
        "{}",
        text(&out.stdout)
    );
    std::fs::write(&metrics, &good).unwrap();
    // An extension stopped before its end: model.sfc is the model of the
    // run's earlier end, and eval says so and what to do.
    let mut longer = c.clone();
    longer.episodes += 2;
    let stopped = train::train(&longer, &run, true, &stopped_after(1)).unwrap();
    assert_eq!(stopped.outcome, Outcome::Stopped);
    refused(
        EXIT_USAGE,
        &["eval", "--run", &r],
        &[
            "model.sfc",
            "an earlier end of the run",
            "--resume",
            "--checkpoint",
        ],
    );
    sfcomp_ok(&["eval", "--run", &r, "--checkpoint", "--robots", "2"]);
    for d in [run, sac, other] {
        std::fs::remove_dir_all(&d).ok();
    }
}

/// A resume cannot shorten a run: fewer episodes than the checkpoint has
/// trained would end it unevaluated at the checkpoint's step, under a
/// config.toml that says it stopped earlier. metrics.jsonl is read up to its
/// limit. A history lost since the checkpoint (emptied) is said once, and the
/// resume goes on.
#[test]
fn a_resume_refuses_to_shorten_the_run_and_says_a_history_was_lost() {
    let (run, _) = stopped_run("shorten", &[("episodes", "2")], 520);
    let r = s(&run);
    let before = snapshot(&run);
    refused(
        EXIT_USAGE,
        &["train", "--resume", "--out", &r, "--episodes", "1"],
        &[
            "--episodes 1 ends at step 500, before the checkpoint's step 520",
            "--episodes 2 or more",
        ],
    );
    unchanged(&run, &before, "--episodes 1");
    let metrics = run.join("metrics.jsonl");
    std::fs::remove_file(&metrics).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &metrics).unwrap();
    refused(
        EXIT_USAGE,
        &["train", "--resume", "--out", &r, "--progress", "quiet"],
        &[
            "metrics.jsonl",
            "more than 1024 MiB, the limit for this input",
        ],
    );
    std::fs::remove_file(&metrics).unwrap();
    std::fs::write(&metrics, b"").unwrap();
    let out = resume_quietly(&r, &[]);
    let err = text(&out.stderr);
    assert!(
        err.contains("holds 0 evaluation records up to step 520, but the run made 2"),
        "{err}"
    );
    // The new session's records follow: its final evaluation at step 1000.
    let m = train::read_metrics(&run).unwrap();
    assert_eq!(m.last().map(|m| m.step), Some(1000), "{m:?}");
    std::fs::remove_dir_all(&run).ok();
}

/// A checkpoint without its replay buffer (`save_buffer = false`, or removed
/// as `sfcomp experiment` does) resumes from an empty buffer: said on stderr,
/// and the updates wait for a warm-up's worth of transitions again.
#[test]
fn a_resume_without_the_replay_buffer_says_so_and_warms_up_again() {
    let run = tmp("no-buffer");
    let r = s(&run);
    // One tiny episode into a fresh folder.
    let first_episode = |extra: &[&str]| {
        std::fs::remove_dir_all(&run).ok();
        let mut a = vec!["train", "--preset", "tiny", "--episodes", "1", "--out", &r];
        a.extend(extra);
        a.extend(["--progress", "quiet"]);
        sfcomp_ok(&a);
    };
    first_episode(&["--set", "save_buffer=false"]);
    let first = checkpoint::read_manifest(&run).unwrap();
    // A preset on a resume must give the run's own settings: another one is
    // refused with the fields it changes, a missing one as such.
    for (preset, needle) in [
        ("paper", "--preset paper with --resume"),
        (
            "/no/such/preset.toml",
            "unknown preset `/no/such/preset.toml`",
        ),
    ] {
        let o = sfcomp(&["train", "--resume", "--out", &r, "--preset", preset]);
        assert_eq!(o.status.code(), Some(i32::from(EXIT_USAGE)));
        let err = text(&o.stderr);
        assert!(err.contains(needle), "{err}");
        if preset == "paper" {
            assert!(err.contains("robots = 1024 (checkpoint: 16)"), "{err}");
        }
    }
    assert_eq!(checkpoint::read_manifest(&run).unwrap().step, first.step);
    // The first command again, --resume and a longer run added: resumes.
    let o = sfcomp_ok(&[
        "train",
        "--resume",
        "--preset",
        "tiny",
        "--set",
        "save_buffer=false",
        "--out",
        &r,
        "--episodes",
        "2",
        "--progress",
        "quiet",
    ]);
    let err = text(&o.stderr);
    assert!(
        err.contains("no replay buffer is resumed")
            && err.contains("updates wait for 256 transitions"),
        "{err}"
    );
    // One update per step once warm: the resumed episode waits as the first
    // one did (without the wait it would update on each of its 500 steps).
    let second = checkpoint::read_manifest(&run).unwrap();
    let (a, b) = (first.state.updates, second.state.updates);
    assert!(a > 0 && a < 500, "{a}");
    assert_eq!(b - a, a);
    // A checkpoint with its buffer, resumed with save_buffer = false (which
    // does not load it): the same.
    first_episode(&[]);
    let with = checkpoint::verify(&run).unwrap();
    assert!(with.files.contains_key("buffer.safetensors"));
    let a = with.manifest.state.updates;
    let o = sfcomp_ok(&[
        "train",
        "--resume",
        "--out",
        &r,
        "--episodes",
        "2",
        "--set",
        "save_buffer=false",
        "--progress",
        "quiet",
    ]);
    assert!(text(&o.stderr).contains("no replay buffer is resumed"));
    let b = checkpoint::read_manifest(&run).unwrap().state.updates;
    assert_eq!(b - a, a);
    std::fs::remove_dir_all(&run).ok();
}

/// An `--out` that is a link to nothing names the link and its target (the
/// OS says only "File exists"), and creates neither.
#[test]
fn an_out_that_is_a_dangling_link_is_named_as_one() {
    let dir = tmp("dangling-out");
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("run");
    let target = dir.join("nowhere");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let o = sfcomp(&["train", "--preset", "tiny", "--out", &s(&link)]);
    assert_eq!(o.status.code(), Some(i32::from(EXIT_FAILURE)));
    let err = text(&o.stderr);
    assert!(
        err.contains(&format!(
            "it is a link to {}, which does not exist",
            target.display()
        )),
        "{err}"
    );
    assert!(!target.exists());
    std::fs::remove_dir_all(&dir).ok();
}
