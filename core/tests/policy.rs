//! The one acting entry point: `Policy` / `Agent` act exactly as the composer
//! and the SAC policy do, refuse models and rules that do not fit, and never
//! turn an overflow into an action.

use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::compose::{ComposeConfig, ComposeError, Composer, Mode, Rule, Stage};
use sfcomp_core::nets::{CompositionModel, SacModel};
use sfcomp_core::rng::seeded;
use sfcomp_core::{with_shape, Agent, Blob, BlobError, EnvId, FeatureSet, ModelKind, Policy};
use sfcomp_core::{PolicyError, Shape};

fn blob(kind: ModelKind, env: EnvId, features: FeatureSet, seed: u64) -> Vec<u8> {
    random_model(&BlobMeta::new(kind, env, features).unwrap(), seed).unwrap()
}

fn obs<const S: usize>(k: usize) -> [f32; S] {
    core::array::from_fn(|i| ((i * 7 + k * 3) as f32 * 0.37).sin() * 3.0)
}

fn bits<const N: usize>(a: &[f32; N]) -> [u32; N] {
    a.map(f32::to_bits)
}

/// For every shape and rule, in both modes, over a sequence of steps: the
/// agent's actions are the composer's, bit for bit, and so is its state.
fn agent_is_the_composer<const S: usize, const A: usize, const D: usize>(shape: Shape) {
    let bytes = blob(ModelKind::Composition, shape.env(), shape.features(), 11);
    let model = CompositionModel::<S, A, D>::from_bytes(&bytes).unwrap();
    let w: [f32; D] = core::array::from_fn(|i| 0.5 + i as f32);
    for rule in Rule::ALL {
        for mode in [Mode::Exploit, Mode::Explore] {
            let policy = Policy::<S, A, D>::from_bytes(&bytes, Some(rule)).unwrap();
            assert_eq!(policy.rule(), Some(rule));
            let mut agent = Agent::new(policy, ComposeConfig::default());
            let mut composer = Composer::<S, A, D>::new(ComposeConfig::default());
            let (mut r1, mut r2) = (seeded(3), seeded(3));
            for k in 0..6 {
                let o = obs::<S>(k);
                let a = agent.act(&o, &w, mode, &mut r1).unwrap();
                let b = composer
                    .compose(&model, &o, &w, rule, mode, &mut r2)
                    .unwrap();
                assert_eq!(bits(&a), bits(&b), "{shape:?} {rule:?} {mode:?} step {k}");
                assert_eq!(agent.diagnostics(), composer.diagnostics());
                assert_eq!(agent.state().impact_state(), composer.impact_state());
            }
        }
    }
}

#[test]
fn agent_acts_as_the_composer_for_every_shape_rule_and_mode() {
    for shape in Shape::ALL {
        with_shape!(shape, |S, A, D, R| agent_is_the_composer::<S, A, D>(shape));
    }
}

#[test]
fn sac_policy_acts_with_its_mean_or_a_sample_of_its_head() {
    let bytes = blob(ModelKind::Sac, EnvId::Pointer2d, FeatureSet::Regular, 4);
    let model = SacModel::<10, 2, 5>::from_bytes(&bytes).unwrap();
    let policy = Policy::<10, 2, 5>::from_bytes(&bytes, None).unwrap();
    assert_eq!(policy.rule(), None);
    let mut state = Composer::new(ComposeConfig::default());
    let w = [1.0; 5];
    for k in 0..4 {
        let o = obs::<10>(k);
        let a = policy
            .act(&mut state, &o, &w, Mode::Exploit, &mut seeded(0))
            .unwrap();
        assert_eq!(bits(&a), bits(&model.act(&o)));
        let pi = model.policy.forward(&o);
        let sampled = policy
            .act(&mut state, &o, &w, Mode::Explore, &mut seeded(9))
            .unwrap();
        let expected =
            sfcomp_core::compose::sample_candidates(&pi.mean, &pi.log_std, &mut seeded(9))[0];
        assert_eq!(bits(&sampled), bits(&expected));
    }
    let mut nan = obs::<10>(0);
    nan[3] = f32::NAN;
    assert_eq!(
        policy.act(&mut state, &nan, &w, Mode::Exploit, &mut seeded(0)),
        Err(ComposeError::NonFiniteObservation { index: 3 })
    );
    assert_eq!(
        policy.act(
            &mut state,
            &obs(0),
            &[1.0, f32::INFINITY, 0.0, 0.0, 0.0],
            Mode::Exploit,
            &mut seeded(0)
        ),
        Err(ComposeError::NonFiniteTask { index: 1 })
    );
}

#[test]
fn models_and_rules_that_do_not_fit_are_refused() {
    let comp = blob(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
        1,
    );
    let sac = blob(ModelKind::Sac, EnvId::Pointmass2d, FeatureSet::Regular, 1);
    assert_eq!(
        Policy::<7, 2, 6>::from_bytes(&comp, None).unwrap_err(),
        PolicyError::NeedsRule
    );
    assert_eq!(
        Policy::<7, 2, 6>::from_bytes(&sac, Some(Rule::Dac)).unwrap_err(),
        PolicyError::SacHasNoRule { rule: Rule::Dac }
    );
    // Another shape's sizes: the loader's own error.
    assert!(matches!(
        Policy::<7, 2, 2>::from_bytes(&comp, Some(Rule::SfGpi)),
        Err(PolicyError::Blob(BlobError::DimMismatch { .. }))
    ));
    assert!(matches!(
        Policy::<7, 2, 6>::from_bytes(&comp[..100], Some(Rule::SfGpi)),
        Err(PolicyError::Blob(_))
    ));
    let blob = Blob::parse(&comp).unwrap();
    for e in [
        PolicyError::NeedsRule,
        PolicyError::SacHasNoRule { rule: Rule::Msf },
    ] {
        assert!(!e.to_string().is_empty());
    }
    assert!(Policy::<7, 2, 6>::from_blob(&blob, Some(Rule::Msf)).is_ok());
}

/// A huge but finite `w` (3e38) must give the same choice as the same
/// direction scaled down, or a typed error naming where the overflow
/// appeared; never another head or an action computed from infinities.
#[test]
fn a_huge_task_gives_the_scaled_down_choice_or_an_error() {
    let bytes = blob(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
        7,
    );
    let dir = [1.0f32, 0.5, 0.0, 0.25, 0.0, 1.0];
    let huge = dir.map(|v| v * 3e38);
    let small = dir.map(|v| v * 1e-3);
    let mut refused = 0;
    for rule in Rule::ALL {
        let policy = Policy::<7, 2, 6>::from_bytes(&bytes, Some(rule)).unwrap();
        for k in 0..8 {
            let o = obs::<7>(k);
            let mut state = Composer::new(ComposeConfig::default());
            let before = *state.impact_state();
            match policy.act(&mut state, &o, &huge, Mode::Exploit, &mut seeded(0)) {
                Ok(a) => {
                    assert!(a.iter().all(|v| v.is_finite()));
                    let d = *state.diagnostics();
                    assert!(d.q.as_flattened().iter().all(|v| v.is_finite()));
                    assert!(d.kappa.as_flattened().iter().all(|v| v.is_finite()));
                    let mut s2 = Composer::new(ComposeConfig::default());
                    let b = policy
                        .act(&mut s2, &o, &small, Mode::Exploit, &mut seeded(0))
                        .unwrap();
                    if matches!(rule, Rule::SfGpi | Rule::DacGpi) {
                        assert_eq!(d.chosen, s2.diagnostics().chosen, "{rule:?} obs {k}");
                        assert_eq!(bits(&a), bits(&b), "{rule:?} obs {k}");
                    }
                    if rule == Rule::Msf {
                        // The gating w / ||w||_1 is the same for any positive scale.
                        for (x, y) in a.iter().zip(b) {
                            assert!((x - y).abs() <= 1e-6, "{rule:?} obs {k}: {a:?} vs {b:?}");
                        }
                    }
                }
                Err(ComposeError::NonFinite { stage }) => {
                    refused += 1;
                    assert_ne!(stage, Stage::Action, "{rule:?}: caught before the action");
                    assert_eq!(*state.impact_state(), before, "state unchanged on an error");
                    assert!(ComposeError::NonFinite { stage }
                        .to_string()
                        .contains(stage.name()));
                }
                Err(e) => panic!("{rule:?}: unexpected {e}"),
            }
        }
    }
    // Q = Psi . w overflows f32 at 3e38 for any SF of magnitude > 1.
    assert!(
        refused > 0,
        "3e38 overflowed nowhere: the test does not test"
    );
}
