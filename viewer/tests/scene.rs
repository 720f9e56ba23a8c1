//! The viewer's engine natively: what the page's controls do, and what they refuse.

use sfcomp_core::blob::writer::{random_model, write_model, BlobMeta};
use sfcomp_core::{EnvId, FeatureSet, ModelKind};
use sfcomp_viewer::{Scene, ViewerError, MAX_ROBOTS, POSE};

fn blob(kind: ModelKind, env: EnvId, features: FeatureSet) -> Vec<u8> {
    let meta = BlobMeta::new(kind, env, features).unwrap();
    random_model(&meta, 5).unwrap().to_vec()
}

fn pm2d() -> Scene {
    Scene::load(&blob(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    ))
    .unwrap()
}

#[test]
fn every_shape_and_both_kinds_load_and_fly() {
    let shapes = [
        (EnvId::Pointmass2d, FeatureSet::Simple),
        (EnvId::Pointmass2d, FeatureSet::Regular),
        (EnvId::Pointmass2d, FeatureSet::Augment),
        (EnvId::Pointer2d, FeatureSet::Regular),
        (EnvId::Pointmass3d, FeatureSet::Simple),
        (EnvId::Pointmass3d, FeatureSet::Regular),
        (EnvId::Pointmass3d, FeatureSet::Augment),
    ];
    for (env, features) in shapes {
        for kind in [ModelKind::Composition, ModelKind::Sac] {
            let mut s = Scene::load(&blob(kind, env, features)).unwrap();
            let info = s.info();
            assert_eq!(
                info.feature_labels.len(),
                info.feature_dim,
                "{env} {features}"
            );
            let rules: Vec<&str> = info.rules.clone();
            for rule in rules {
                s.set_rule(rule).unwrap();
                s.set_explore(rule == "msf");
                if rule == "msf" {
                    // MSF's gating needs w != 0 (the blob's hover task may be all zero).
                    s.set_weights(&vec![1.0; info.feature_dim]).unwrap();
                } else {
                    s.set_mixture().unwrap();
                }
                for _ in 0..3 {
                    s.step().unwrap();
                }
                let f = s.frame();
                assert_eq!(f.pose.len(), 16 * POSE);
                assert_eq!(f.action.len(), 16 * info.action_dim);
                assert!(f.action.iter().all(|a| a.is_finite() && a.abs() <= 1.0));
                assert!(f.steps.iter().all(|&t| t >= 3.0));
            }
        }
    }
}

#[test]
fn labels_name_each_feature_of_the_set() {
    let s = pm2d();
    assert_eq!(
        s.info().feature_labels,
        ["p x", "p y", "v x", "v y", "|v|", "success"]
    );
    let ptr = Scene::load(&blob(
        ModelKind::Composition,
        EnvId::Pointer2d,
        FeatureSet::Regular,
    ))
    .unwrap();
    assert_eq!(
        ptr.info().feature_labels,
        ["p", "v", "ang", "angvel", "success"]
    );
}

#[test]
fn the_same_seed_flies_the_same_and_reset_starts_over() {
    let mut a = pm2d();
    let mut b = pm2d();
    for s in [&mut a, &mut b] {
        s.set_robots(5).unwrap();
        s.set_explore(true);
        s.reset(9);
    }
    for _ in 0..40 {
        a.step().unwrap();
        b.step().unwrap();
    }
    assert_eq!(a.frame().action, b.frame().action);
    let first = a.frame().pose.clone();
    a.reset(9);
    let again = a.frame().pose.clone();
    assert_ne!(first, again);
    assert!(a.frame().ret.iter().all(|&r| r == 0.0));
}

#[test]
fn a_placed_goal_is_every_robots_goal() {
    let mut s = pm2d();
    s.set_goal(3.5, -2.0).unwrap();
    for p in s.frame().pose.chunks(POSE) {
        assert_eq!((p[4], p[5]), (3.5, -2.0));
    }
    assert!(matches!(
        s.set_goal(f32::NAN, 0.0),
        Err(ViewerError::Goal { .. })
    ));
}

#[test]
fn refusals_name_the_problem_and_change_nothing() {
    let mut s = pm2d();
    let e = s.set_robots(0).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!("need between 1 and {MAX_ROBOTS} robots, got 0")
    );
    assert!(s.set_robots(MAX_ROBOTS + 1).is_err());
    assert_eq!(s.robots(), 16);
    assert!(s.set_rule("sac").is_err());
    assert!(s
        .set_rule("gpi")
        .unwrap_err()
        .to_string()
        .contains("unknown rule `gpi`"));
    assert!(s
        .set_weights(&[1.0; 3])
        .unwrap_err()
        .to_string()
        .contains("3 weights"));
    assert!(s
        .set_weights(&[1.0, f32::INFINITY, 0.0, 0.0, 0.0, 0.0])
        .unwrap_err()
        .to_string()
        .contains("weight 1 is inf"));
    let sac = Scene::load(&blob(
        ModelKind::Sac,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    ));
    let mut sac = sac.unwrap();
    assert!(sac
        .set_rule("dac")
        .unwrap_err()
        .to_string()
        .contains("SAC blob"));
    sac.set_rule("sac").unwrap();
}

#[test]
fn damaged_blobs_are_the_loaders_refusal() {
    let good = blob(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    );
    for bad in [&good[..100], &good[..0]] {
        let e = Scene::load(bad).err().unwrap();
        assert!(
            e.to_string().starts_with("blob rejected by the loader: "),
            "{e}"
        );
    }
    let mut magic = good.clone();
    magic[0] ^= 0xff;
    assert!(Scene::load(&magic).is_err());
}

#[test]
fn a_non_finite_weight_in_the_blob_stops_the_step_and_moves_nothing() {
    let meta = BlobMeta::new(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    );
    let meta = meta.unwrap();
    // Every value 0.05 but the SF output layers' weights 1e38: a valid blob
    // (every value finite) whose successor features overflow to infinity.
    let bytes = write_model(&meta, |name| {
        let shape = sfcomp_core::Shape::Pointmass2dRegular
            .table(ModelKind::Composition, sfcomp_core::arch::Arch::REFERENCE)
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, s)| *s)?;
        let (r, c) = (shape[0] as usize, shape[1] as usize);
        let value = if name.ends_with(".6.weight") {
            1e38
        } else {
            0.05
        };
        let data = vec![value; r * c];
        let dims = if c == 1 { vec![r] } else { vec![r, c] };
        Some((dims, data))
    })
    .unwrap();
    let mut s = Scene::load(&bytes).unwrap();
    let before = s.frame().pose.clone();
    let e = s.step().unwrap_err();
    assert!(matches!(e, ViewerError::Act { robot: 0, .. }), "{e}");
    assert!(
        e.to_string()
            .starts_with("robot 0: composition produced a non-finite psi"),
        "{e}"
    );
    assert_eq!(s.frame().pose, before);
}
