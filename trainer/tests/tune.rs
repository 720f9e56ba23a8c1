//! `sfcomp tune` and `sfcomp experiment --slurm` where no Python is needed: a
//! search space refused before anything is written, and the Slurm files and
//! printed commands of a folder whose path has spaces. The searches themselves
//! (Optuna, workers, faults) are scripts/tune-test.py's.

mod support;
use support::{sfcomp, sfcomp_ok, text, Scratch};

/// `sfcomp tune` with the search space `space` (a file in `dir`): exit 2 with
/// the message, and no study folder made.
#[track_caller]
fn refused_space(dir: &Scratch, space: &str) -> String {
    std::fs::create_dir_all(&**dir).unwrap();
    let file = dir.join("space.toml");
    std::fs::write(&file, space).unwrap();
    refused_space_file(dir, &file)
}

/// `sfcomp tune --space file`: exit 2 with the message, and no study folder
/// made in `dir`.
#[track_caller]
fn refused_space_file(dir: &Scratch, file: &std::path::Path) -> String {
    std::fs::create_dir_all(&**dir).unwrap();
    let out = dir.join("study");
    let r = sfcomp(&[
        "tune".as_ref(),
        "--agent".as_ref(),
        "sac".as_ref(),
        "--env".as_ref(),
        "pointmass2d".as_ref(),
        "--trials".as_ref(),
        "1".as_ref(),
        "--preset".as_ref(),
        "tiny".as_ref(),
        "--space".as_ref(),
        file.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        // Never reached: the space is refused first.
        "--python".as_ref(),
        "/nonexistent/python3".as_ref(),
    ]);
    let stderr = text(&r.stderr);
    let file = file.display();
    assert_eq!(r.status.code(), Some(2), "{file}: {stderr}");
    assert!(!out.exists(), "{file}: the study folder was made");
    stderr
}

/// Flags that would name files outside the folder, break the Slurm script,
/// or train another search than the study records: exit 2 before anything
/// is written.
#[test]
fn a_study_name_a_set_of_its_flags_and_an_out_for_no_url_are_refused() {
    let dir = Scratch::new("tune-flags");
    std::fs::create_dir_all(&*dir).unwrap();
    let out = dir.join("study");
    let odd = dir.join("q?x");
    let file = dir.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let damaged = dir.join("damaged");
    std::fs::create_dir_all(&damaged).unwrap();
    std::fs::write(damaged.join("tune.json"), b"{\"study\": \"sac-po").unwrap();
    // A training's run folder (its config and history), and one that holds a checkpoint.
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("config.toml"), b"").unwrap();
    std::fs::write(run.join("metrics.jsonl"), b"").unwrap();
    let resumable = dir.join("resumable");
    std::fs::create_dir_all(resumable.join("checkpoint")).unwrap();
    let in_run = run.join("study");
    let (out, odd) = (out.to_str().unwrap(), odd.to_str().unwrap());
    let (file, damaged) = (file.to_str().unwrap(), damaged.to_str().unwrap());
    let (run_s, in_run_s) = (run.to_str().unwrap(), in_run.to_str().unwrap());
    let resumable_s = resumable.to_str().unwrap();
    let below = std::path::Path::new(file).join("study");
    let below_file = below.to_str().unwrap();
    let link = dir.join("dangling");
    std::os::unix::fs::symlink(dir.join("nowhere"), &link).unwrap();
    let dangling = link.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (
            &["--study", "../escape"],
            "--study ../escape: a study name is 1 to 100 letters",
        ),
        (
            &["--study", "line1\nline2"],
            "--study line1\\nline2: a study name",
        ),
        (&["--study", ""], "a study name is 1 to 100"),
        (
            &["--set", "agent=dac"],
            "--set agent=...: the study's agent is its --agent flag",
        ),
        (
            &["--set", " seed = 7"],
            "the study's seed is its --seed flag",
        ),
        (
            &["--out", odd],
            "cannot be named by a URL there (`?` is special in URLs)",
        ),
        (&["--out", file], "is a file, not a folder"),
        (&["--out", run_s], "is the run folder of a training"),
        (&["--out", in_run_s], "is the run folder of a training"),
        (&["--out", resumable_s], "is the run folder of a training"),
        (
            &["--out", damaged],
            "tune.json: not the description of a study (EOF",
        ),
        // The built-in space searches tau: a fixed one would be replaced.
        (
            &["--set", "tau=0.5"],
            "--set tau=...: `tau` is searched by the search space (built-in)",
        ),
        (
            &["--storage", "sqlite:///:memory:"],
            "an in-memory SQLite database lives and dies with one process",
        ),
        (
            &["--out", "/tmp/line1\nline2", "--slurm", "2"],
            "a study folder's path has no control characters",
        ),
        (
            &["--slurm", "2", "--workers", "4"],
            "--workers 4 with --slurm: each task of the Slurm array runs one worker",
        ),
        (
            &["--out", below_file],
            "a-file, which is a file, not a folder",
        ),
        (
            &["--out", dangling],
            "is a link to a path that does not exist",
        ),
    ];
    for (extra, want) in cases {
        let mut a = vec![
            "tune",
            "--agent",
            "sac",
            "--env",
            "pointmass2d",
            "--preset",
            "tiny",
        ];
        a.extend(["--python", "/nonexistent/python3"]);
        if !extra.contains(&"--out") {
            a.extend(["--out", out]);
        }
        a.extend_from_slice(extra);
        let r = sfcomp(&a);
        let stderr = text(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{extra:?}: {stderr}");
        assert!(stderr.contains(want), "{extra:?}: `{want}` not in {stderr}");
        assert!(
            !std::path::Path::new(out).exists() && !std::path::Path::new(odd).exists(),
            "{extra:?}: a folder was made"
        );
    }
    assert!(!dir.parent().unwrap().join("escape").exists());
    assert!(!in_run.exists() && !resumable.join(".tune.lock").exists());
}

/// `--report DIR` reports the folder's own study: a flag of a search given
/// beside it would be ignored, so it is refused.
#[test]
fn a_report_takes_no_flag_of_a_search() {
    let dir = Scratch::new("tune-report-flags");
    std::fs::create_dir_all(&*dir).unwrap();
    let d = dir.to_str().unwrap();
    for extra in [
        ["--trials", "3"],
        ["--set", "episodes=2"],
        ["--study", "x"],
        ["--storage", "sqlite:///x.db"],
        ["--seed", "2"],
    ] {
        let mut a = vec!["tune", "--report", d];
        a.extend(extra);
        let r = sfcomp(&a);
        let stderr = text(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{extra:?}: {stderr}");
        assert!(
            stderr.contains("cannot be used with") && stderr.contains(extra[0]),
            "{extra:?}: {stderr}"
        );
    }
}

#[test]
fn an_endless_space_file_is_refused_at_the_limit() {
    // `/dev/zero` never ends: read whole, it would fill memory.
    let dir = Scratch::new("tune-endless");
    let m = refused_space_file(&dir, "/dev/zero".as_ref());
    assert!(
        m.contains("--space /dev/zero: more than 1 MiB, the limit for this input"),
        "{m}"
    );
}

#[test]
fn a_step_that_does_not_divide_its_range_is_refused() {
    let dir = Scratch::new("tune-step");
    let m = refused_space(&dir, "[batch_size]\nlow = 128\nhigh = 256\nstep = 1000\n");
    assert!(
        m.contains(
            "[batch_size] `step` (1000) does not divide the range from `low` (128) to `high` (256)"
        ),
        "{m}"
    );
    let m = refused_space(&dir, "[tau]\nlow = 0.01\nhigh = 0.05\nstep = 0.03\n");
    assert!(
        m.contains(
            "[tau] `step` (0.03) does not divide the range from `low` (0.01) to `high` (0.05)"
        ),
        "{m}"
    );
}

#[test]
fn a_range_without_an_end_says_which() {
    let dir = Scratch::new("tune-ends");
    let m = refused_space(&dir, "[tau]\nlow = 0.001\n");
    assert!(m.contains("[tau] has `low` but no `high`"), "{m}");
    let m = refused_space(&dir, "[tau]\nhigh = 0.01\n");
    assert!(m.contains("[tau] has `high` but no `low`"), "{m}");
}

/// What bash makes of `words`: one line per word.
fn shell_words(words: &str) -> Vec<String> {
    let out = std::process::Command::new("bash")
        .arg("-c")
        .arg(format!("printf '%s\\n' {words}"))
        .output()
        .expect("run bash");
    text(&out.stdout).lines().map(str::to_string).collect()
}

#[test]
fn slurm_files_and_the_printed_command_quote_a_folder_with_spaces() {
    let dir = Scratch::new("slurm space");
    // A space, a quote and a `%`, which sbatch would expand.
    let out = dir.join("my \"exp\" 100%");
    let r = sfcomp_ok(&[
        "experiment".as_ref(),
        "transfer".as_ref(),
        "--env".as_ref(),
        "pointmass2d".as_ref(),
        "--agents".as_ref(),
        "sac".as_ref(),
        "--seeds".as_ref(),
        "1".as_ref(),
        "--preset".as_ref(),
        "tiny".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
        "--slurm".as_ref(),
    ]);
    let slurm = out.join("slurm");
    let shown = out.display().to_string();
    let runs = std::fs::read_to_string(slurm.join("runs.sbatch")).unwrap();
    // sbatch's own reading of the line: quotes group, `\` escapes, `%%` is `%`.
    let want = format!(
        "#SBATCH --output=\"{}/slurm/run-%a.log\"\n",
        shown.replace('"', "\\\"").replace('%', "%%")
    );
    assert!(runs.contains(&want), "{want} not in:\n{runs}");
    let aggregate = std::fs::read_to_string(slurm.join("aggregate.sbatch")).unwrap();
    assert!(
        aggregate.contains(&want.replace("run-%a", "aggregate")),
        "{aggregate}"
    );
    // The printed command pastes into a shell as one word: the script's path.
    let stdout = text(&r.stdout);
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("submit both with: bash "))
        .unwrap_or_else(|| panic!("no submit line in:\n{stdout}"));
    let submit = slurm.join("submit.sh").display().to_string();
    assert_eq!(shell_words(line), [submit.as_str()], "{line}");
    // And so do the script's paths in submit.sh.
    let script = std::fs::read_to_string(&submit).unwrap();
    let first = script
        .lines()
        .find_map(|l| l.strip_prefix("job=$(sbatch --parsable "))
        .and_then(|l| l.strip_suffix(')'))
        .unwrap_or_else(|| panic!("{script}"));
    assert_eq!(
        shell_words(first),
        [slurm.join("runs.sbatch").display().to_string()]
    );
}
