//! Shared helpers of the end-to-end tests (`tests/tests/*.rs`): the golden
//! fixtures of the published implementation and blob construction.
//!
//! `tests/data/golden/` is a read-only copy of the project lead's
//! `shared/golden/` (see its README for how every number was produced).
#![forbid(unsafe_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::SafeTensors;
use serde_json::Value;
use sfcomp_core::blob::writer::{write_model, BlobMeta};
use sfcomp_core::blob::ModelKind;
use sfcomp_core::task::{EnvId, FeatureSet};

/// The three golden shapes.
pub const GOLDEN_SETS: [&str; 3] = ["pm2d_regular", "ptr2d_regular", "pm2d_simple"];

/// `tests/data/golden/<set>`.
pub fn golden_dir(set: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("data/golden")
        .join(set)
}

/// Env and feature set of a golden set name.
pub fn golden_shape(set: &str) -> (EnvId, FeatureSet) {
    match set {
        "pm2d_regular" => (EnvId::Pointmass2d, FeatureSet::Regular),
        "ptr2d_regular" => (EnvId::Pointer2d, FeatureSet::Regular),
        "pm2d_simple" => (EnvId::Pointmass2d, FeatureSet::Simple),
        other => panic!("unknown golden set {other}"),
    }
}

/// All tensors of a safetensors file as (shape, f32 values), by name.
pub fn read_safetensors(bytes: &[u8]) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let st = SafeTensors::deserialize(bytes).expect("valid safetensors");
    st.tensors()
        .into_iter()
        .map(|(name, view)| {
            let data = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            (name, (view.shape().to_vec(), data))
        })
        .collect()
}

/// A golden set: its JSON and a blob of its weights.
pub struct Golden {
    /// `golden.json`, parsed.
    pub json: Value,
    /// The weights as an sfcomp blob.
    pub blob: Vec<u8>,
}

/// Loads a golden set and converts its `weights.safetensors` into a blob.
pub fn load_golden(set: &str) -> Golden {
    let dir = golden_dir(set);
    let json: Value =
        serde_json::from_slice(&std::fs::read(dir.join("golden.json")).expect("golden.json"))
            .expect("golden.json parses");
    let st = std::fs::read(dir.join("weights.safetensors")).expect("weights.safetensors");
    let tensors = read_safetensors(&st);
    let (env, features) = golden_shape(set);
    let d = json["feature_dim"].as_u64().expect("feature_dim") as usize;
    let eval_nav = f32s(&json["eval_nav_w"]);
    let meta = BlobMeta {
        kind: ModelKind::Composition,
        env,
        features,
        obs_dim: json["observation_dim"].as_u64().expect("S") as usize,
        action_dim: json["action_dim"].as_u64().expect("A") as usize,
        feature_dim: d,
        n_heads: d,
        train: vec![0.0; d],
        eval_nav: eval_nav.clone(),
        eval_hov: eval_nav,
        switch_distance: 3.0,
        // The published code's networks.
        arch: sfcomp_core::arch::Arch::REFERENCE,
    };
    let blob = write_model(&meta, |name| tensors.get(name).cloned()).expect("golden weights fit");
    Golden { json, blob }
}

/// A JSON array of numbers.
pub fn f32s(v: &Value) -> Vec<f32> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

/// A JSON array, flattened in order to its numbers (any nesting).
pub fn flat(v: &Value) -> Vec<f32> {
    let mut out = Vec::new();
    fn go(v: &Value, out: &mut Vec<f32>) {
        match v {
            Value::Array(a) => a.iter().for_each(|x| go(x, out)),
            other => out.push(other.as_f64().expect("number") as f32),
        }
    }
    go(v, &mut out);
    out
}

/// Asserts `got` and `want` agree within `tol` (absolute; relative where |want| > 1).
#[track_caller]
pub fn assert_close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let err = (g - w).abs() / w.abs().max(1.0);
        assert!(
            err <= tol,
            "{what}[{i}]: got {g}, want {w} (err {err:e} > {tol:e})"
        );
    }
}

/// A golden set's weights as a blob with the core's task presets
/// ([`BlobMeta::new`]: train, eval nav, eval hov, 3 m switch) rather than
/// [`load_golden`]'s (eval nav for both halves of the mixture, no train task).
/// `firmware-sim/assets/pm2d_regular.sfc` is this blob of `pm2d_regular`.
pub fn golden_blob_with_presets(set: &str) -> Vec<u8> {
    let st =
        std::fs::read(golden_dir(set).join("weights.safetensors")).expect("weights.safetensors");
    let tensors = read_safetensors(&st);
    let (env, features) = golden_shape(set);
    let meta = BlobMeta::new(ModelKind::Composition, env, features).expect("golden shape exists");
    write_model(&meta, |name| tensors.get(name).cloned()).expect("golden weights fit")
}

/// The folder with the `sfcomp` and `sfcomp-firmware-sim` binaries the tests
/// run: `SFCOMP_BIN_DIR`, else the test's own profile folder, else `release`.
///
/// # Panics
/// If neither holds both (with what to build).
pub fn bin_dir() -> PathBuf {
    let has_both = |d: &Path| d.join("sfcomp").is_file() && d.join("sfcomp-firmware-sim").is_file();
    if let Some(dir) = std::env::var_os("SFCOMP_BIN_DIR") {
        let dir = PathBuf::from(dir);
        assert!(
            has_both(&dir),
            "SFCOMP_BIN_DIR={} lacks the binaries",
            dir.display()
        );
        return dir;
    }
    // A test runs as target/<profile>/deps/<name>-<hash>.
    let exe = std::env::current_exe().expect("test executable");
    let profile = exe.parent().and_then(Path::parent).map(Path::to_path_buf);
    let target = profile
        .as_ref()
        .and_then(|p| p.parent())
        .map(Path::to_path_buf);
    for dir in [profile, target.map(|t| t.join("release"))]
        .into_iter()
        .flatten()
    {
        if has_both(&dir) {
            return dir;
        }
    }
    panic!(
        "sfcomp and sfcomp-firmware-sim are not built: run \
         `cargo build -p sfcomp-firmware-sim && cargo build -p sfcomp-trainer` \
         (what ./scripts/quickstart.sh builds), or set SFCOMP_BIN_DIR"
    );
}
