//! `sfcomp tune` where no Python is needed: a search space refused before
//! anything is written. The searches themselves (Optuna, workers, faults) are
//! scripts/tune-test.py's.

mod support;
use support::{sfcomp, text, Scratch};

/// `sfcomp tune` with the search space `space` (a file in `dir`): exit 2 with
/// the message, and no study folder made.
#[track_caller]
fn refused_space(dir: &Scratch, space: &str) -> String {
    std::fs::create_dir_all(&**dir).unwrap();
    let file = dir.join("space.toml");
    std::fs::write(&file, space).unwrap();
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
    assert_eq!(r.status.code(), Some(2), "{space}: {stderr}");
    assert!(!out.exists(), "{space}: the study folder was made");
    stderr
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
