//! `sfcomp act` through the core's one acting entry point: a huge but finite
//! task `w` gives the choice of the same `w` scaled down, or a row error
//! naming the stage that overflowed; never `q = null` and another head.

use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::compose::{ComposeError, Mode, Rule};
use sfcomp_core::{EnvId, FeatureSet, ModelKind};
use sfcomp_trainer::model_io::act::{act, ActError, ActInput, ActOptions, RuleChoice};

fn input(w: [f32; 6]) -> ActInput {
    ActInput {
        obs: (0..6)
            .map(|k| {
                (0..7)
                    .map(|i| ((i * 5 + k) as f32 * 0.41).sin() * 4.0)
                    .collect()
            })
            .collect(),
        w: Some(vec![w.to_vec()]),
    }
}

#[test]
fn a_huge_task_is_the_scaled_down_choice_or_a_named_error() {
    let meta = BlobMeta::new(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    )
    .unwrap();
    let blob = random_model(&meta, 3).unwrap();
    let dir = [1.0f32, 0.0, 0.0, 0.5, 0.25, 1.0];
    let mut errors = 0;
    for rule in Rule::ALL {
        let opts = ActOptions {
            rule: Some(RuleChoice::Compose(rule)),
            mode: Mode::Exploit,
            ..ActOptions::default()
        };
        let small = act(&blob, &input(dir.map(|v| v * 1e-2)), &opts).unwrap();
        match act(&blob, &input(dir.map(|v| v * 3e38)), &opts) {
            Ok(huge) => {
                assert!(huge.actions.iter().flatten().all(|v| v.is_finite()));
                if let (Some(a), Some(b)) = (&huge.chosen, &small.chosen) {
                    assert_eq!(a, b, "{rule:?}: another head for the same direction");
                }
                let json = serde_json::to_string(&huge).unwrap();
                assert!(!json.contains("null"), "{rule:?}: {json}");
            }
            Err(ActError::Compose {
                error: ComposeError::NonFinite { stage },
                ..
            }) => {
                errors += 1;
                let msg = ActError::Compose {
                    row: 0,
                    error: ComposeError::NonFinite { stage },
                }
                .to_string();
                assert!(
                    msg.contains(stage.name()) && msg.contains("scale w down"),
                    "{msg}"
                );
            }
            Err(e) => panic!("{rule:?}: unexpected error {e}"),
        }
    }
    assert!(
        errors > 0,
        "3e38 overflowed in no rule: the test does not test"
    );
}
