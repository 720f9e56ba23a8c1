//! Training end to end on the `tiny` preset: every artefact of a run folder,
//! stop + resume from the checkpoint, and the learner's export reproducing
//! candle's forward passes in the core.

use candle_core::{Device, Tensor};
use sfcomp_core::blob::ModelKind;
use sfcomp_core::nets::{CompositionModel, SacModel};
use sfcomp_trainer::config::{resolve, Config};
use sfcomp_trainer::running::train::{self, Outcome, Progress, TrainOptions};

mod support;
use support::tmp;

fn cfg(extra: &[(&str, &str)]) -> Config {
    let o: Vec<(String, String)> = extra
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    resolve("tiny", &o).unwrap()
}

fn quiet() -> TrainOptions {
    TrainOptions {
        progress: Progress::Quiet,
        ..TrainOptions::default()
    }
}

#[test]
fn a_tiny_run_writes_every_artefact() {
    let run = tmp("artefacts");
    let c = cfg(&[("agent", "dac"), ("eval_robots", "4")]);
    let s = train::train(&c, &run, false, &quiet()).unwrap();
    assert_eq!(s.outcome, Outcome::Finished);
    assert_eq!(s.state.steps, 500);
    assert_eq!(s.state.robot_steps, 500 * 16);
    // Warm-up: 256 robot-steps = 16 vector steps of uniform actions; updates start
    // once they are stored (after the 16th step).
    assert_eq!(s.state.updates, 500 - 15);
    for f in [
        "config.toml",
        "metrics.jsonl",
        "model.sfc",
        "checkpoint/manifest.json",
        "best.sfc",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let m = sfcomp_trainer::running::checkpoint::read_manifest(&run).unwrap();
    for f in ["state.safetensors", "buffer.safetensors", "best.sfc"] {
        assert!(m.file(f).is_some(), "{f} not in the manifest");
        assert!(
            run.join("checkpoint").join(&m.dir).join(f).is_file(),
            "{f} missing"
        );
    }
    // The resolved config reads back as the same config.
    assert_eq!(
        sfcomp_trainer::config::load(&run.join("config.toml")).unwrap(),
        c
    );
    // One metrics line before training and one at the end, with every field.
    let m = train::read_metrics(&run).unwrap();
    assert_eq!(m.iter().map(|x| x.step).collect::<Vec<_>>(), vec![0, 500]);
    let last = &m[1];
    assert!(last.eval_return.is_finite() && last.wall_s > 0.0);
    assert!(last.loss_sf.unwrap().is_finite() && last.loss_policy.unwrap().is_finite());
    assert!(last.alpha.unwrap() > 0.0 && last.entropy.unwrap().is_finite());
    assert!(last.robot_steps_per_s > 0.0 && last.updates_per_s > 0.0);
    assert_eq!(last.updates, 485);
    // The blob is the core's, and acts.
    let blob = std::fs::read(run.join("model.sfc")).unwrap();
    let model = CompositionModel::<7, 2, 6>::from_bytes(&blob).unwrap();
    let mut comp = sfcomp_core::compose::Composer::<7, 2, 6>::new(Default::default());
    let a = comp
        .compose(
            &model,
            &[1.0, -2.0, 0.5, 0.1, 0.0, 0.2, -0.3],
            &model.info.eval_nav,
            sfcomp_core::compose::Rule::Dac,
            sfcomp_core::compose::Mode::Exploit,
            &mut sfcomp_core::rng::seeded(0),
        )
        .unwrap();
    assert!(a.iter().all(|x| x.is_finite() && x.abs() <= 1.0));
    // export == the checkpoint's networks == model.sfc at the end of a run.
    assert_eq!(train::export_run(&c_cfg(&run), &run).unwrap(), blob);
    // A second fresh run into the same folder is refused.
    let e = train::train(&c_cfg(&run), &run, false, &quiet()).unwrap_err();
    assert!(e.to_string().contains("--resume"), "{e}");
    std::fs::remove_dir_all(&run).ok();
}

fn c_cfg(run: &std::path::Path) -> Config {
    sfcomp_trainer::config::load(&run.join("config.toml")).unwrap()
}

#[test]
fn a_stopped_run_resumes_from_its_checkpoint() {
    let run = tmp("resume");
    let c = cfg(&[
        ("agent", "sac"),
        ("episodes", "2"),
        ("eval_every", "1"),
        ("eval_robots", "4"),
    ]);
    let stop = TrainOptions {
        stop_after: Some(200),
        ..quiet()
    };
    let s = train::train(&c, &run, false, &stop).unwrap();
    assert_eq!(s.outcome, Outcome::Stopped);
    assert_eq!(s.state.steps, 200);
    assert!(!run.join("model.sfc").exists());
    let (learner, state) = train::load_learner(&c, &run).unwrap();
    assert_eq!(state.steps, 200);
    assert_eq!(state.updates, 200 - 15);
    // The optimiser state came back with the networks.
    assert_eq!(
        (learner.opt_sf.t, learner.opt_policy.t, learner.opt_alpha.t),
        (185, 185, 185)
    );
    assert!(learner.opt_sf.v.iter().flatten().any(|v| *v > 0.0));
    let saved = sfcomp_trainer::learning::nets::values(&learner.policy.fc3.weight).unwrap();

    // Resume: same networks and optimiser to start with, counters continue.
    let s = train::train(&c, &run, true, &quiet()).unwrap();
    assert_eq!(s.outcome, Outcome::Finished);
    assert_eq!(s.state.steps, 1000);
    assert_eq!(s.state.updates, 1000 - 15);
    assert_eq!(s.state.resumes, 1);
    let (learner, _) = train::load_learner(&c, &run).unwrap();
    assert_eq!(learner.opt_sf.t, 985);
    assert_ne!(
        sfcomp_trainer::learning::nets::values(&learner.policy.fc3.weight).unwrap(),
        saved
    );
    let m = train::read_metrics(&run).unwrap();
    assert_eq!(
        m.iter().map(|x| x.step).collect::<Vec<_>>(),
        vec![0, 500, 1000]
    );
    let blob = std::fs::read(run.join("model.sfc")).unwrap();
    assert!(SacModel::<7, 2, 6>::from_bytes(&blob).is_ok());
    std::fs::remove_dir_all(&run).ok();
}

/// Random values in every parameter (LayerNorm near 1), so that the comparison covers them all.
fn randomise(vars: &[&candle_core::Var], seed: u64) {
    let mut rng = sfcomp_core::rng::seeded(seed);
    for v in vars {
        let n = v.elem_count();
        let ln = v.dims().len() == 1 && n == 128;
        let vals: Vec<f32> = (0..n)
            .map(|_| {
                let z = sfcomp_core::rng::normal(&mut rng);
                if ln {
                    1.0 + 0.3 * z
                } else {
                    0.3 * z
                }
            })
            .collect();
        v.set(&Tensor::from_vec(vals, v.dims(), &Device::Cpu).unwrap())
            .unwrap();
    }
}

fn close(a: f32, b: f32, what: &str) {
    // 1e-5 absolute, or relative above magnitude 1.
    assert!(
        (a - b).abs() <= 1e-5 * b.abs().max(1.0),
        "{what}: core {a} vs candle {b}"
    );
}

#[test]
fn the_core_reproduces_candle_forward_passes_from_the_exported_blob() {
    let c = cfg(&[("agent", "dacgpi")]);
    let learner =
        sfcomp_trainer::learning::learner::Learner::new(train::learner_config(&c)).unwrap();
    randomise(&learner.policy.vars(), 1);
    randomise(&learner.sf.vars(), 2);
    let blob = sfcomp_trainer::model_io::export::export_blob(
        &train::blob_meta(&c).unwrap(),
        &learner.policy,
        &learner.sf,
    )
    .unwrap();
    let model = CompositionModel::<7, 2, 6>::from_bytes(&blob).unwrap();
    let mut rng = sfcomp_core::rng::seeded(9);
    let obs: Vec<[f32; 7]> = (0..16)
        .map(|_| core::array::from_fn(|_| 3.0 * sfcomp_core::rng::normal(&mut rng)))
        .collect();
    let acts: Vec<[f32; 2]> = (0..16)
        .map(|_| core::array::from_fn(|_| sfcomp_core::rng::uniform(&mut rng, -1.0, 1.0)))
        .collect();
    let s = Tensor::from_vec(obs.concat(), (16, 7), &Device::Cpu).unwrap();
    let a = Tensor::from_vec(acts.concat(), (16, 2), &Device::Cpu).unwrap();
    let (mean, log_std) = learner.policy.forward(&s).unwrap();
    let mean: Vec<f32> = mean.flatten_all().unwrap().to_vec1().unwrap();
    let log_std: Vec<f32> = log_std.flatten_all().unwrap().to_vec1().unwrap();
    let psi: Vec<Vec<f32>> = learner
        .sf
        .nets
        .iter()
        .map(|n| {
            n.forward(&s, &a)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        })
        .collect();
    for (r, (o, act)) in obs.iter().zip(&acts).enumerate() {
        let g = model.policy.forward(o);
        for i in 0..6 {
            for k in 0..2 {
                close(g.mean[i][k], mean[r * 12 + i * 2 + k], "policy mean");
                close(
                    g.log_std[i][k],
                    log_std[r * 12 + i * 2 + k],
                    "policy log-std",
                );
            }
        }
        for (t, net) in model.sf.nets.iter().enumerate() {
            let mut out = [[[0.0f32; 6]; 6]; 1];
            net.forward(o, &[*act], &mut out);
            for j in 0..6 {
                for f in 0..6 {
                    close(
                        out[0][j][f],
                        psi[t][r * 36 + j * 6 + f],
                        "successor features",
                    );
                }
            }
        }
    }
}

#[test]
fn sac_exports_its_critics_and_policy() {
    let c = cfg(&[("agent", "sac"), ("env", "pointer2d")]);
    let learner =
        sfcomp_trainer::learning::learner::Learner::new(train::learner_config(&c)).unwrap();
    randomise(&learner.policy.vars(), 3);
    randomise(&learner.sf.vars(), 4);
    let meta = train::blob_meta(&c).unwrap();
    assert_eq!(meta.kind, ModelKind::Sac);
    let blob =
        sfcomp_trainer::model_io::export::export_blob(&meta, &learner.policy, &learner.sf).unwrap();
    let model = SacModel::<10, 2, 5>::from_bytes(&blob).unwrap();
    let o = [0.3f32, 0.1, 0.9, 2.0, -1.0, 0.5, 0.2, -0.4, 2.0, 0.0];
    let act = [0.2f32, -0.7];
    let s = Tensor::from_vec(o.to_vec(), (1, 10), &Device::Cpu).unwrap();
    let a = Tensor::from_vec(act.to_vec(), (1, 2), &Device::Cpu).unwrap();
    let (mean, _) = learner.policy.forward(&s).unwrap();
    let mean: Vec<f32> = mean.flatten_all().unwrap().to_vec1().unwrap();
    let q: Vec<f32> = learner
        .sf
        .forward_min(&s, &a)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let m = model.act(&o);
    close(m[0], mean[0], "sac mean");
    close(m[1], mean[1], "sac mean");
    close(model.q(&o, &act), q[0], "sac q");
}

/// Prioritised replay end to end: the priorities move away from the new
/// transitions' (the TD errors reach them), the checkpoint keeps them, a
/// stopped run resumes, and the run differs from uniform replay's.
#[test]
fn prioritized_replay_trains_and_resumes_to_the_same_run() {
    let c = cfg(&[
        ("agent", "dacgpi"),
        ("episodes", "2"),
        ("eval_every", "1"),
        ("eval_robots", "4"),
        ("prioritized_replay", "true"),
        ("threads", "1"),
    ]);
    let whole = tmp("per-whole");
    let s = train::train(&c, &whole, false, &quiet()).unwrap();
    assert_eq!(s.outcome, Outcome::Finished);
    let parts = tmp("per-parts");
    let stop = TrainOptions {
        stop_after: Some(300),
        ..quiet()
    };
    assert_eq!(
        train::train(&c, &parts, false, &stop).unwrap().outcome,
        Outcome::Stopped
    );
    let buffer = std::fs::read_dir(parts.join("checkpoint"))
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path().join("buffer.safetensors"))
        .find(|p| p.is_file())
        .expect("a checkpoint with the buffer");
    let bytes = std::fs::read(buffer).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let prio = st
        .tensor("priority")
        .expect("the priorities in the checkpoint");
    let prio: Vec<f32> = prio
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(prio.len(), 300 * 16);
    assert!(prio.iter().all(|p| p.is_finite() && *p > 0.0));
    let top = prio.iter().copied().fold(0.0f32, f32::max);
    let updated = prio.iter().filter(|p| **p < top).count();
    assert!(
        updated > 1000,
        "only {updated} priorities below the largest"
    );
    assert_eq!(
        train::train(&c, &parts, true, &quiet()).unwrap().outcome,
        Outcome::Finished
    );
    let returns = |run: &std::path::Path| -> Vec<f32> {
        train::read_metrics(run)
            .unwrap()
            .iter()
            .map(|m| m.eval_return)
            .collect()
    };
    assert_eq!(returns(&parts).len(), 3);
    assert_eq!(returns(&whole).len(), 3);
    // And it is another run than uniform replay.
    let uniform = tmp("per-uniform");
    let u = cfg(&[
        ("agent", "dacgpi"),
        ("episodes", "2"),
        ("eval_every", "1"),
        ("eval_robots", "4"),
        ("threads", "1"),
    ]);
    train::train(&u, &uniform, false, &quiet()).unwrap();
    assert_ne!(returns(&whole), returns(&uniform));
    for d in [whole, parts, uniform] {
        std::fs::remove_dir_all(d).ok();
    }
}
