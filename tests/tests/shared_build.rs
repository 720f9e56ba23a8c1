//! The quickstart's builds are the tests' builds.
//!
//! `./scripts/quickstart.sh` runs `cargo build -p sfcomp-firmware-sim`, then
//! `cargo build -p sfcomp-trainer`; `bash scripts/test.sh` then runs `cargo
//! test -p sfcomp-firmware-sim` and `cargo test --workspace --exclude
//! sfcomp-firmware-sim`, all in the dev profile. Cargo reuses a compiled
//! crate only if it was resolved with the same features, and a test build
//! also resolves the dev-dependencies: one that turns on a feature of a
//! dependency the binaries share (proptest turns on getrandom's `std`, which
//! reaches candle through ahash) makes the tests compile candle and the
//! trainer a second time, minutes of a first build. Each package of a
//! quickstart build must therefore appear, with the same features, in the
//! matching test build; this test names the ones that do not.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// `name version (source)|features` of every package `cargo tree` resolves
/// for `args` on this host.
fn resolved(args: &[&str]) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(&cargo)
        .arg("tree")
        .args(args)
        .args(["--prefix", "none", "--format", "{p}|{f}"])
        .current_dir(root())
        .output()
        .expect("run cargo tree");
    assert!(
        out.status.success(),
        "cargo tree {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .expect("cargo tree prints UTF-8")
        .lines()
        .map(|l| l.replace(" (*)", "").replace(" (proc-macro)", ""))
        .filter(|l| !l.trim().is_empty())
        .collect()
}

fn assert_reused(build: &[&str], test: &[&str]) {
    let built = resolved(&[build, &["-e", "normal,build"]].concat());
    let tested = resolved(&[test, &["-e", "normal,build,dev"]].concat());
    assert!(built.len() > 10, "cargo tree listed only {built:?}");
    let missing: Vec<String> = built
        .difference(&tested)
        .map(|b| {
            let name = b.split(' ').next().unwrap_or(b);
            let theirs: Vec<&String> = tested
                .iter()
                .filter(|t| t.split(' ').next() == Some(name))
                .collect();
            format!("  {b}\n    the tests resolve it as {theirs:?}")
        })
        .collect();
    assert!(
        missing.is_empty(),
        "`cargo build {}` resolves packages with features that `cargo test {}` \
         does not give them, so the tests would compile them (and what depends \
         on them) again; align the features in the manifests:\n{}",
        build.join(" "),
        test.join(" "),
        missing.join("\n")
    );
}

#[test]
fn the_quickstarts_trainer_build_is_reused_by_the_tests() {
    assert_reused(
        &["-p", "sfcomp-trainer"],
        &["--workspace", "--exclude", "sfcomp-firmware-sim"],
    );
}

#[test]
fn the_quickstarts_simulator_build_is_reused_by_the_tests() {
    assert_reused(
        &["-p", "sfcomp-firmware-sim"],
        &["-p", "sfcomp-firmware-sim"],
    );
}
