//! `sfcomp import-torch` and `sfcomp act`, run as the built binary on the golden
//! fixtures of the published implementation (`tests/data/golden`, see its
//! README): the PyTorch files import to exactly the weights of
//! `weights.safetensors`, and `act --reference-compat` reproduces every rule's
//! golden actions and diagnostics within 1e-5 (absolute; relative above
//! magnitude 1), including the 6-step DAC / DAC-GPI sequence. Plus the error
//! paths: each gives a message naming the problem and a non-zero exit, never a
//! panic.

use std::collections::HashMap;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Output;

mod support;
use support::sfcomp;

use safetensors::{Dtype, SafeTensors};
use serde_json::{json, Value};
use sfcomp_core::blob::Blob;

const TOL: f32 = 1e-5;

/// The three golden sets: name, `--env`, `--features`.
const SETS: [(&str, &str, &str); 3] = [
    ("pm2d_regular", "pointmass2d", "regular"),
    ("ptr2d_regular", "pointer2d", "regular"),
    ("pm2d_simple", "pointmass2d", "simple"),
];

fn golden_dir(set: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/golden")
        .join(set)
}

fn golden(set: &str) -> Value {
    let text = std::fs::read(golden_dir(set).join("golden.json")).expect("golden.json");
    serde_json::from_slice(&text).expect("golden.json parses")
}

/// A fresh scratch directory for one test.
fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sfcomp-import-act-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[track_caller]
fn ok(o: Output) -> Output {
    assert!(o.status.success(), "sfcomp failed: {}", stderr(&o));
    o
}

/// Runs a command that must fail cleanly on bad input (exit 2); returns its stderr.
#[track_caller]
fn fails(o: Output) -> String {
    fails_with_code(o, 2)
}

/// Runs a command that must fail cleanly with exit status `code`; returns its stderr.
#[track_caller]
fn fails_with_code(o: Output, code: i32) -> String {
    let err = stderr(&o);
    assert!(!o.status.success(), "expected a failure, got success");
    assert_eq!(o.status.code(), Some(code), "exit code; stderr: {err}");
    assert!(!err.contains("panicked"), "panicked: {err}");
    assert!(err.starts_with("error: "), "message: {err}");
    err
}

/// `sfcomp import-torch <flag> <file>… --env <env> --features <features> -o <out>`.
fn import_files(files: &[(&str, &Path)], env: &str, features: &str, out: &Path) -> Output {
    let mut args: Vec<&OsStr> = vec!["import-torch".as_ref()];
    for (flag, file) in files {
        args.extend([flag.as_ref(), file.as_os_str()]);
    }
    args.extend([
        "--env".as_ref(),
        env.as_ref(),
        "--features".as_ref(),
        features.as_ref(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    sfcomp(&args)
}

/// [`import_files`] for a Pointmass2D model with the regular feature set.
fn import_pm2d(files: &[(&str, &Path)], out: &Path) -> Output {
    import_files(files, "pointmass2d", "regular", out)
}

fn import_torch(set: &str, env: &str, features: &str, out: &Path) -> Output {
    let t = golden_dir(set).join("torch");
    let (policy, sf1, sf2) = (t.join("policy"), t.join("sf1"), t.join("sf2"));
    import_files(
        &[("--policy", &policy), ("--sf1", &sf1), ("--sf2", &sf2)],
        env,
        features,
        out,
    )
}

/// The arguments of `sfcomp act --model <model> --input <input> <extra…>`.
fn act_args<'a>(model: &'a Path, input: &'a Path, extra: &[&'a str]) -> Vec<&'a OsStr> {
    let mut args: Vec<&OsStr> = vec![
        "act".as_ref(),
        "--model".as_ref(),
        model.as_os_str(),
        "--input".as_ref(),
        input.as_os_str(),
    ];
    args.extend(extra.iter().map(|s| OsStr::new(*s)));
    args
}

fn act_json(model: &Path, input: &Path, extra: &[&str]) -> Value {
    act_json_on(&Cpu::Host, model, input, extra)
}

/// Where `sfcomp act` runs: this machine, or the same binary under Debian's
/// user-mode `qemu-x86_64` emulating an older CPU (its instruction set only:
/// `Nehalem` has SSE4.2 and no AVX, `Haswell` AVX2 and FMA), so that each of the
/// core's matrix kernels is the one picked at run time.
enum Cpu {
    Host,
    Qemu(&'static str),
}

impl Cpu {
    /// The kernel `sfcomp` must pick there.
    fn kernel(&self) -> Option<&'static str> {
        match self {
            Cpu::Host => None,
            Cpu::Qemu("Nehalem") => Some("portable"),
            Cpu::Qemu(_) => Some("avx2"),
        }
    }

    fn name(&self) -> &'static str {
        match self {
            Cpu::Host => "this CPU",
            Cpu::Qemu(model) => model,
        }
    }
}

fn act_json_on(cpu: &Cpu, model: &Path, input: &Path, extra: &[&str]) -> Value {
    let extra: Vec<&str> = std::iter::once("--json")
        .chain(extra.iter().copied())
        .collect();
    let args = act_args(model, input, &extra);
    let o = match cpu {
        Cpu::Host => sfcomp(&args),
        Cpu::Qemu(model) => std::process::Command::new("qemu-x86_64")
            .args(["-cpu", model, env!("CARGO_BIN_EXE_sfcomp")])
            .args(&args)
            .output()
            .expect("run qemu-x86_64"),
    };
    let o = ok(o);
    serde_json::from_slice(&o.stdout).expect("act prints JSON")
}

/// A JSON array, flattened in order to its numbers.
fn flat(v: &Value) -> Vec<f32> {
    fn go(v: &Value, out: &mut Vec<f32>) {
        match v {
            Value::Array(a) => a.iter().for_each(|x| go(x, out)),
            other => out.push(other.as_f64().expect("number") as f32),
        }
    }
    let mut out = Vec::new();
    go(v, &mut out);
    out
}

/// Largest error seen per compared quantity, for the report in docs/import-act.md.
#[derive(Default)]
struct MaxErr(HashMap<String, f32>);

impl MaxErr {
    /// Asserts `got` and `want` agree within `tol` (absolute; relative where |want| > 1).
    #[track_caller]
    fn check(&mut self, what: &str, key: &str, got: &[f32], want: &[f32], tol: f32) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        let e = self.0.entry(key.to_string()).or_insert(0.0);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let err = (g - w).abs() / w.abs().max(1.0);
            *e = e.max(err);
            assert!(
                err <= tol,
                "{what}[{i}]: got {g}, want {w} (err {err:e} > {tol:e})"
            );
        }
    }

    fn print(&self, title: &str) {
        let mut keys: Vec<_> = self.0.iter().collect();
        keys.sort_by(|a, b| a.0.cmp(b.0));
        eprintln!("{title}: max error (abs, relative above 1):");
        for (k, v) in keys {
            eprintln!("  {k}: {v:.2e}");
        }
    }
}

/// Little-endian f32s, four bytes each.
fn le_f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn tensors_of(bytes: &[u8]) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let st = SafeTensors::deserialize(bytes).expect("safetensors");
    st.tensors()
        .into_iter()
        .map(|(name, view)| {
            assert_eq!(view.dtype(), Dtype::F32);
            (name, (view.shape().to_vec(), le_f32s(view.data())))
        })
        .collect()
}

fn write_safetensors(path: &Path, tensors: &[(String, Vec<usize>, Vec<f32>)]) {
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                d.iter().flat_map(|v| v.to_le_bytes()).collect(),
                s.clone(),
            )
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
        .iter()
        .map(|(n, b, s)| {
            let v = safetensors::tensor::TensorView::new(Dtype::F32, s.clone(), b).expect("view");
            (n.clone(), v)
        })
        .collect();
    std::fs::write(
        path,
        safetensors::serialize(views, None).expect("serialize"),
    )
    .expect("write");
}

#[test]
fn torch_files_import_to_the_safetensors_weights() {
    let dir = scratch("weights");
    for (set, env, features) in SETS {
        let a = dir.join(format!("{set}-torch.sfc"));
        let b = dir.join(format!("{set}-st.sfc"));
        ok(import_torch(set, env, features, &a));
        let st_path = golden_dir(set).join("weights.safetensors");
        ok(import_files(&[("--weights", &st_path)], env, features, &b));
        let (blob_a, blob_b) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert!(
            blob_a == blob_b,
            "{set}: torch and safetensors blobs differ"
        );

        // Every tensor's bits equal the safetensors source (2-D stored transposed).
        let src = tensors_of(&std::fs::read(&st_path).unwrap());
        let blob = Blob::parse(&blob_a).expect("blob parses");
        assert_eq!(blob.header().tensors.len(), 26);
        assert_eq!(src.len(), 26, "{set}: every source tensor is used");
        for (i, t) in blob.header().tensors.iter().enumerate() {
            let (shape, data) = &src[t.name.as_str()];
            let stored = le_f32s(blob.tensor_bytes(i).unwrap());
            let want: Vec<f32> = match shape[..] {
                [_] => data.clone(),
                [r, c] => (0..c)
                    .flat_map(|j| (0..r).map(move |i| (i, j)))
                    .map(|(i, j)| data[i * c + j])
                    .collect(),
                _ => panic!("rank"),
            };
            assert!(
                stored
                    .iter()
                    .zip(&want)
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "{set}: tensor {} differs",
                t.name
            );
        }

        // Per-network safetensors without prefixes import to the same bytes.
        let per: Vec<PathBuf> = ["policy", "sf1", "sf2"]
            .iter()
            .map(|net| {
                let p = dir.join(format!("{set}-{net}.safetensors"));
                let ts: Vec<_> = src
                    .iter()
                    .filter_map(|(n, (s, d))| {
                        n.strip_prefix(&format!("{net}."))
                            .map(|k| (k.to_string(), s.clone(), d.clone()))
                    })
                    .collect();
                write_safetensors(&p, &ts);
                p
            })
            .collect();
        let c = dir.join(format!("{set}-per.sfc"));
        ok(import_files(
            &[
                ("--policy", &per[0]),
                ("--sf1", &per[1]),
                ("--sf2", &per[2]),
            ],
            env,
            features,
            &c,
        ));
        assert!(
            std::fs::read(&c).unwrap() == blob_a,
            "{set}: per-network safetensors"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn act_reproduces_every_rule_of_the_reference() {
    every_rule_reproduces_the_reference(&Cpu::Host);
}

/// The same release of `sfcomp` on CPUs older than this one: the portable
/// kernel (SSE only) and the AVX2 one are what the binary picks there, and each
/// reproduces the reference. Needs `qemu-x86_64` (Debian's `qemu-user`, which
/// `.ci/run` installs); elsewhere the test says it did not run, and fails
/// under CI.
#[test]
fn act_reproduces_the_reference_on_older_cpus() {
    let have_qemu = std::process::Command::new("qemu-x86_64")
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !have_qemu {
        assert!(
            std::env::var_os("CI").is_none(),
            "qemu-x86_64 is missing (apt-get install qemu-user); CI must run this test"
        );
        eprintln!("NOT RUN: qemu-x86_64 is missing (apt-get install qemu-user)");
        return;
    }
    for cpu in [Cpu::Qemu("Nehalem"), Cpu::Qemu("Haswell")] {
        every_rule_reproduces_the_reference(&cpu);
    }
}

fn every_rule_reproduces_the_reference(cpu: &Cpu) {
    let dir = scratch(&format!("rules-{}", cpu.name().replace(' ', "-")));
    let mut err = MaxErr::default();
    for (set, env, features) in SETS {
        let g = golden(set);
        let model = dir.join(format!("{set}.sfc"));
        ok(import_torch(set, env, features, &model));
        let cases = g["cases"].as_array().unwrap();
        let input = dir.join(format!("{set}-in.json"));
        let obs: Vec<&Value> = cases.iter().map(|c| &c["obs"]).collect();
        let w: Vec<&Value> = cases.iter().map(|c| &c["w"]).collect();
        std::fs::write(&input, json!({"obs": obs, "w": w}).to_string()).unwrap();
        for rule in ["sfgpi", "msf", "sfcpi", "dac", "dacgpi"] {
            let out = act_json_on(cpu, &model, &input, &["--rule", rule, "--reference-compat"]);
            assert_eq!(out["rule"], rule);
            if let Some(kernel) = cpu.kernel() {
                assert_eq!(out["kernel"], kernel, "{set} {rule} on {}", cpu.name());
            }
            assert_eq!(out["actions"].as_array().unwrap().len(), cases.len());
            for (i, case) in cases.iter().enumerate() {
                let tag = |what: &str| format!("{set} {rule} case {i} {what}");
                let row = |key: &str| flat(&out[key][i]);
                err.check(
                    &tag("action"),
                    &format!("{rule} action"),
                    &row("actions"),
                    &flat(&case["actions"][rule]),
                    TOL,
                );
                if rule != "msf" {
                    // q = psi . w: psi's rounding scales with |w| (up to 10).
                    let w_max = flat(&case["w"]).iter().fold(1.0f32, |m, v| m.max(v.abs()));
                    err.check(
                        &tag("q"),
                        "q (tolerance 1e-5 max|w|)",
                        &row("q"),
                        &flat(&case["q"]),
                        TOL * w_max,
                    );
                } else {
                    assert!(out.get("q").is_none(), "MSF computes no q");
                }
                match rule {
                    "sfgpi" => {
                        let want = case["sfgpi_candidate_index"].as_f64().unwrap() as f32;
                        assert!(
                            row("chosen").iter().all(|c| *c == want),
                            "{}",
                            tag("chosen")
                        );
                    }
                    "msf" | "sfcpi" => {
                        let gating: Vec<f32> = out["gating"][i]
                            .as_array()
                            .unwrap()
                            .iter()
                            .map(|h| h[0].as_f64().unwrap() as f32)
                            .collect();
                        let key = format!("{rule}_gating");
                        err.check(&tag("gating"), &key, &gating, &flat(&case[&key]), TOL);
                        let key = format!("{rule}_composed_std");
                        err.check(
                            &tag("std"),
                            &key,
                            &row("composed_std"),
                            &flat(&case[&key]),
                            TOL,
                        );
                    }
                    _ => {
                        for key in ["impact", "advantage", "kappa"] {
                            err.check(&tag(key), key, &row(key), &flat(&case[key]), TOL);
                        }
                        if rule == "dac" {
                            err.check(
                                &tag("gating"),
                                "dac_gating",
                                &row("gating"),
                                &flat(&case["dac_gating"]),
                                TOL,
                            );
                            err.check(
                                &tag("std"),
                                "dac_composed_std",
                                &row("composed_std"),
                                &flat(&case["dac_composed_std"]),
                                TOL,
                            );
                        } else {
                            assert_eq!(
                                row("chosen"),
                                flat(&case["dacgpi_head_index"]),
                                "{}",
                                tag("chosen")
                            );
                        }
                    }
                }
            }
        }
    }
    err.print(&format!(
        "golden cases, 3 sets x 32 cases, on {}",
        cpu.name()
    ));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn act_sequence_reproduces_the_reference() {
    let dir = scratch("sequence");
    let mut err = MaxErr::default();
    let set = "pm2d_regular";
    let g = golden(set);
    let seq = &g["sequence"];
    let steps = seq["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 6);
    let model = dir.join("model.sfc");
    ok(import_torch(set, "pointmass2d", "regular", &model));
    let input = dir.join("in.json");
    let obs: Vec<&Value> = steps.iter().map(|s| &s["obs"]).collect();
    std::fs::write(&input, json!({"obs": obs, "w": [seq["w"]]}).to_string()).unwrap();
    for rule in ["dac", "dacgpi"] {
        let out = act_json(
            &model,
            &input,
            &["--rule", rule, "--reference-compat", "--sequence"],
        );
        assert_eq!(out["sequence"], true);
        for (t, step) in steps.iter().enumerate() {
            let want = &step[rule];
            let tag = |what: &str| format!("sequence {rule} step {t} {what}");
            let row = |key: &str| flat(&out[key][t]);
            let k = |what: &str| format!("sequence {rule} {what}");
            err.check(
                &tag("action"),
                &k("action"),
                &row("actions"),
                &flat(&want["action"]),
                TOL,
            );
            for key in ["impact", "advantage", "kappa"] {
                err.check(&tag(key), &k(key), &row(key), &flat(&want[key]), TOL);
            }
            if rule == "dac" {
                err.check(
                    &tag("gating"),
                    &k("gating"),
                    &row("gating"),
                    &flat(&want["gating"]),
                    TOL,
                );
                err.check(
                    &tag("std"),
                    &k("composed_std"),
                    &row("composed_std"),
                    &flat(&want["composed_std"]),
                    TOL,
                );
            } else {
                assert_eq!(
                    row("chosen"),
                    flat(&want["head_index"]),
                    "{}",
                    tag("chosen")
                );
            }
        }
        // Without --sequence every row is a fresh robot: impact = cur_impact / 2.
        let fresh = act_json(&model, &input, &["--rule", rule, "--reference-compat"]);
        for (t, step) in steps.iter().enumerate() {
            let half: Vec<f32> = flat(&step["cur_impact"]).iter().map(|v| v / 2.0).collect();
            err.check(
                &format!("fresh {rule} step {t} impact"),
                &format!("fresh-robot {rule} impact"),
                &flat(&fresh["impact"][t]),
                &half,
                TOL,
            );
        }
    }
    err.print("golden sequence, 6 steps");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A table row printed without --json, and the same rows in explore mode.
#[test]
fn act_prints_a_table_and_explores_reproducibly() {
    let dir = scratch("table");
    let model = dir.join("model.sfc");
    ok(import_torch("pm2d_simple", "pointmass2d", "simple", &model));
    let input = dir.join("in.json");
    std::fs::write(
        &input,
        r#"{"obs": [[1, 2, 0, 0, 0, 0, 0], [0, 0, 1, 1, 0, 0, 0]], "w": [1, 1]}"#,
    )
    .unwrap();
    let o = ok(sfcomp(&act_args(&model, &input, &["--rule", "sfgpi"])));
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(text.contains("rule sfgpi"), "{text}");
    assert_eq!(
        text.lines()
            .filter(|l| l.trim_start().starts_with('1'))
            .count(),
        1,
        "{text}"
    );
    let explore = |seed: &str| {
        act_json(
            &model,
            &input,
            &["--rule", "dac", "--mode", "explore", "--seed", seed],
        )
    };
    assert_eq!(explore("4")["actions"], explore("4")["actions"]);
    assert_ne!(explore("4")["actions"], explore("5")["actions"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Deterministic small pseudo-random values.
fn values(n: usize, seed: u32) -> Vec<f32> {
    let mut x = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            (x as f32 / u32::MAX as f32 - 0.5) * 0.4
        })
        .collect()
}

/// SAC state dicts as the reference names them: `fc1..fc3` (policy, 2A outputs)
/// and `Q.0 .. Q.6` (critic, Linear / LayerNorm / ReLU, 1 output); with
/// `dropout`, the indices of a network trained with droprate > 0.
fn sac_files(dir: &Path, s: usize, a: usize, dropout: bool) -> [PathBuf; 3] {
    let policy = vec![
        ("fc1.weight".to_string(), vec![64, s]),
        ("fc1.bias".to_string(), vec![64]),
        ("fc2.weight".to_string(), vec![64, 64]),
        ("fc2.bias".to_string(), vec![64]),
        ("fc3.weight".to_string(), vec![2 * a, 64]),
        ("fc3.bias".to_string(), vec![2 * a]),
    ];
    let idx = if dropout {
        [0, 2, 4, 6, 8]
    } else {
        [0, 1, 3, 4, 6]
    };
    let critic: Vec<(String, Vec<usize>)> = [
        (idx[0], vec![128, s + a]),
        (idx[1], vec![128]),
        (idx[2], vec![128, 128]),
        (idx[3], vec![128]),
        (idx[4], vec![1, 128]),
    ]
    .into_iter()
    .flat_map(|(i, w)| {
        let b = vec![w[0]];
        [(format!("Q.{i}.weight"), w), (format!("Q.{i}.bias"), b)]
    })
    .collect();
    let tag = if dropout { "dropout" } else { "plain" };
    let mut seed = 0;
    let mut write = |name: &str, spec: &[(String, Vec<usize>)]| {
        let ts: Vec<_> = spec
            .iter()
            .map(|(n, sh)| {
                seed += 1;
                let mut v = values(sh.iter().product(), seed);
                if n.starts_with("Q.") && sh.len() == 1 && n.ends_with("weight") {
                    v.iter_mut().for_each(|x| *x += 1.0); // LayerNorm gain
                }
                (n.clone(), sh.clone(), v)
            })
            .collect();
        let p = dir.join(format!("{tag}-{name}.safetensors"));
        write_safetensors(&p, &ts);
        p
    };
    [
        write("policy", &policy),
        write("critic1", &critic),
        write("critic2", &critic),
    ]
}

fn import_sac(files: &[PathBuf; 3], env: &str, out: &Path) -> Output {
    let [policy, critic1, critic2] = files;
    import_files(
        &[
            ("--policy", policy),
            ("--critic1", critic1),
            ("--critic2", critic2),
        ],
        env,
        "regular",
        out,
    )
}

#[test]
fn sac_models_import_and_act() {
    let dir = scratch("sac");
    let plain = sac_files(&dir, 10, 2, false);
    let dropout = sac_files(&dir, 10, 2, true);
    let (a, b) = (dir.join("plain.sfc"), dir.join("dropout.sfc"));
    ok(import_sac(&plain, "pointer2d", &a));
    ok(import_sac(&dropout, "pointer2d", &b));
    assert!(
        std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(),
        "dropout indices map onto the dropout-free names"
    );
    let blob = std::fs::read(&a).unwrap();
    let parsed = Blob::parse(&blob).unwrap();
    assert_eq!(
        parsed.header().tensors[6].name.as_str(),
        "critic1.Q.0.weight"
    );

    let input = dir.join("in.json");
    std::fs::write(
        &input,
        r#"{"obs": [[1, 2, 0, 0, 0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 0, 0, 0, 0, 1]]}"#,
    )
    .unwrap();
    let out = act_json(&a, &input, &[]);
    assert_eq!(out["kind"], "sac");
    assert_eq!(out["rule"], "sac");
    assert_eq!(out["actions"].as_array().unwrap().len(), 2);
    assert!(out["q"][1].is_number());
    assert_eq!(
        act_json(&a, &input, &["--rule", "sac"])["actions"],
        out["actions"]
    );
    let e = fails(sfcomp(&act_args(&a, &input, &["--rule", "dac"])));
    assert!(e.contains("SAC model"), "{e}");
    // SAC critics of another robot: the shapes say which.
    let e = fails(import_sac(&plain, "pointmass2d", &dir.join("x.sfc")));
    assert!(
        e.contains("critic1.Q.0.weight: shape [128, 12], expected [128, 9]"),
        "{e}"
    );
    assert!(e.contains("fit --env pointer2d"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn import_lists_missing_unexpected_and_misshaped_tensors() {
    let dir = scratch("tensors");
    let set = "pm2d_regular";
    let src = tensors_of(&std::fs::read(golden_dir(set).join("weights.safetensors")).unwrap());
    // The policy without fc2.bias, with an extra fc4.weight and a short fc3.bias.
    let mut policy: Vec<(String, Vec<usize>, Vec<f32>)> = src
        .iter()
        .filter_map(|(n, (s, d))| {
            let k = n.strip_prefix("policy.")?;
            (k != "fc2.bias").then(|| (k.to_string(), s.clone(), d.clone()))
        })
        .collect();
    for t in policy.iter_mut().filter(|t| t.0 == "fc3.bias") {
        t.1 = vec![20];
        t.2.truncate(20);
    }
    policy.push(("fc4.weight".into(), vec![2, 2], vec![0.0; 4]));
    let p = dir.join("policy.safetensors");
    write_safetensors(&p, &policy);
    let t = golden_dir(set).join("torch");
    let out = dir.join("bad.sfc");
    let e = fails(import_pm2d(
        &[("--policy", &p), ("--sf1", &t.join("sf1"))],
        &out,
    ));
    assert!(
        e.contains("(11 missing, 1 unexpected, 1 mis-shaped)"),
        "{e}"
    );
    assert!(
        e.contains("missing:\n    policy.fc2.bias\n    sf2.SF.0.weight"),
        "{e}"
    );
    assert!(
        e.contains("unexpected:\n    policy.fc4.weight (from --policy"),
        "{e}"
    );
    assert!(
        e.contains("mis-shaped:\n    policy.fc3.bias: shape [20], expected [24]"),
        "{e}"
    );
    assert!(!out.exists(), "nothing is written on error");

    // A combined file passed as one network: told to use --weights.
    let st = golden_dir(set).join("weights.safetensors");
    let e = fails(import_pm2d(&[("--policy", &st)], &out));
    assert!(e.contains("pass such a file as --weights"), "{e}");

    // A NaN weight is refused, naming the tensor.
    let mut nan: Vec<(String, Vec<usize>, Vec<f32>)> = src
        .iter()
        .map(|(n, (s, d))| (n.clone(), s.clone(), d.clone()))
        .collect();
    for t in nan.iter_mut().filter(|t| t.0 == "sf2.SF.3.weight") {
        t.2[7] = f32::NAN;
    }
    let p = dir.join("nan.safetensors");
    write_safetensors(&p, &nan);
    let e = fails(import_pm2d(&[("--weights", &p)], &out));
    assert!(
        e.contains("`sf2.SF.3.weight` has a non-finite value"),
        "{e}"
    );
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn import_refuses_another_env_and_bad_files() {
    let dir = scratch("env");
    let out = dir.join("m.sfc");
    for (env, features, misshaped) in [
        // pm2d files declared as a Pointer2D model: mis-shaped, and the fitting env named.
        (
            "pointer2d",
            "regular",
            "policy.fc1.weight: shape [64, 7], expected [64, 10]",
        ),
        // ... or with the wrong feature set.
        (
            "pointmass2d",
            "simple",
            "sf1.SF.6.weight: shape [36, 128], expected [4, 128]",
        ),
    ] {
        let e = fails(import_torch("pm2d_regular", env, features, &out));
        assert!(e.contains(misshaped), "{e}");
        assert!(
            e.contains("fit --env pointmass2d --features regular"),
            "{e}"
        );
    }
    let e = fails(import_torch("ptr2d_regular", "pointer2d", "simple", &out));
    assert!(e.contains("pointer2d has no feature set simple"), "{e}");
    // Not a state dict at all.
    let junk = dir.join("junk");
    std::fs::write(&junk, b"hello, world").unwrap();
    let e = fails(import_pm2d(&[("--weights", &junk)], &out));
    assert!(
        e.contains("neither a PyTorch zip file (torch.save) nor safetensors"),
        "{e}"
    );
    let missing = dir.join("nope");
    let e = fails(import_pm2d(&[("--policy", &missing)], &out));
    assert!(e.contains("nope"), "{e}");
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn act_refuses_bad_input_with_a_clear_message() {
    let dir = scratch("input");
    let model = dir.join("model.sfc");
    ok(import_torch(
        "pm2d_regular",
        "pointmass2d",
        "regular",
        &model,
    ));
    let run = |name: &str, text: &str, extra: &[&str]| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        fails(sfcomp(&act_args(&model, &p, extra)))
    };
    let dac: &[&str] = &["--rule", "dac"];
    let obs7 = "[0.1, 0.2, 0.3, 0, 0, 0, 0]";
    let w6 = "[1, 1, 0, 0, 0, 10]";
    let doc = |obs: &str, w: &str| format!(r#"{{"obs": {obs}, "w": {w}}}"#);
    let good = doc(obs7, w6);
    // (file, its text, extra flags, what stderr must contain)
    let long_key = "k".repeat(1_000_000);
    let cases: [(&str, String, &[&str], &[&str]); 14] = [
        (
            "nan.json",
            doc("[[NaN, 0, 0, 0, 0, 0, 0]]", w6),
            dac,
            &["NaN", "line 1"],
        ),
        (
            "null.json",
            doc("[[null, 0, 0, 0, 0, 0, 0]]", w6),
            dac,
            &["obs[0][0] is null"],
        ),
        (
            "big.json",
            doc(obs7, "[1, 1, 0, 0, 0, 1e300]"),
            dac,
            &["w[5] = 1e300 is not a finite f32"],
        ),
        (
            "short.json",
            doc(&format!("[{obs7}, [1, 2]]"), w6),
            dac,
            // Named with its file, as every other input error is.
            &["short.json: obs[1] has 2 values, but a pointmass2d model observes 7"],
        ),
        (
            "w.json",
            doc(obs7, "[1, 1]"),
            dac,
            &["w[0] has 2 values, but pointmass2d/regular has 6 features"],
        ),
        (
            "rows.json",
            doc(
                &format!("[{obs7}, {obs7}, {obs7}]"),
                &format!("[{w6}, {w6}]"),
            ),
            dac,
            &["\"w\" has 2 rows but \"obs\" has 3"],
        ),
        (
            "syntax.json",
            r#"{"obs": [[1, 2"#.into(),
            dac,
            &["not valid JSON"],
        ),
        ("norule.json", good.clone(), &[], &["needs --rule"]),
        // A key given twice: which one was meant is unknown, so neither is used.
        (
            "dupw.json",
            format!(r#"{{"obs": {obs7}, "w": {w6}, "w": [0, 0, 0, 0, 0, 1]}}"#),
            dac,
            &["key \"w\" is given twice"],
        ),
        (
            "dupobs.json",
            format!(r#"{{"obs": {obs7}, "w": {w6}, "obs": {obs7}}}"#),
            dac,
            &["key \"obs\" is given twice"],
        ),
        // A huge unknown key is quoted cut, with its size.
        (
            "longkey.json",
            format!(r#"{{"obs": {obs7}, "w": {w6}, "{long_key}": 1}}"#),
            dac,
            &[&format!(
                "unknown key \"{}...\" (1000000 bytes)",
                &long_key[..40]
            )],
        ),
        (
            "env.json",
            good.clone(),
            &["--rule", "dac", "--env", "pointer2d"],
            &["the model is for pointmass2d, not pointer2d"],
        ),
        (
            "feat.json",
            good.clone(),
            &["--rule", "dac", "--features", "augment"],
            &["regular feature set, not augment"],
        ),
        // Paper-mode MSF needs w >= 0; the failing row is named.
        (
            "neg.json",
            doc(
                &format!("[{obs7}, {obs7}]"),
                &format!("[{w6}, [1, -1, 0, 0, 0, 0]]"),
            ),
            &["--rule", "msf"],
            &["row 1: MSF gating"],
        ),
    ];
    for (name, text, extra, wants) in cases {
        let e = run(name, &text, extra);
        assert!(wants.iter().all(|w| e.contains(w)), "{name}: {e}");
        assert!(e.len() < 500, "{name}: a message of {} bytes", e.len());
    }
    // A file that is no blob: refused by the loader (exit 3).
    let torch = golden_dir("pm2d_regular").join("torch/policy");
    let input = dir.join("good.json");
    std::fs::write(&input, &good).unwrap();
    let e = fails_with_code(sfcomp(&act_args(&torch, &input, &["--rule", "dac"])), 3);
    assert!(e.contains("not an sfcomp blob"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
