//! What the trainer's integration tests share: running the `sfcomp` binary
//! built for them, its output as text, a fresh scratch folder. Each test file
//! uses a part (`mod support;`), hence the `dead_code` allowance.
#![allow(dead_code)]

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the `sfcomp` binary of this build with `args` and waits for it.
pub fn sfcomp<S: AsRef<OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args(args)
        .output()
        .expect("run sfcomp")
}

/// [`sfcomp`], which must succeed (else the arguments and stderr are shown).
#[track_caller]
pub fn sfcomp_ok<S: AsRef<OsStr> + std::fmt::Debug>(args: &[S]) -> Output {
    let out = sfcomp(args);
    assert!(out.status.success(), "{args:?}: {}", text(&out.stderr));
    out
}

/// `sfcomp train --resume --out <run> <extra…> --progress quiet`, which must succeed.
#[track_caller]
pub fn resume_quietly(run: &str, extra: &[&str]) -> Output {
    let mut args = vec!["train", "--resume", "--out", run];
    args.extend_from_slice(extra);
    args.extend(["--progress", "quiet"]);
    sfcomp_ok(&args)
}

/// Bytes of stdout or stderr as text (lossy).
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// A path in the temp folder, unique to this test process and `name`; whatever
/// a former run left there is removed (the folder itself is not created).
pub fn tmp(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("sfcomp-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    p
}

/// A [`tmp`] folder that is removed when the guard is dropped, for tests
/// that should leave nothing behind however they end.
pub struct Scratch(PathBuf);

impl Scratch {
    /// The folder [`tmp`] names for `name` (not created).
    pub fn new(name: &str) -> Self {
        Self(tmp(name))
    }
}

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
