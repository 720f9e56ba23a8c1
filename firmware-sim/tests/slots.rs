//! The firmware's boot decision on the host (`slots::boot`, the code the
//! Cortex-M4F image runs): the golden Pointmass2D and Pointer2D models fly from
//! either slot, the newer generation wins, and a valid model of a shape the
//! image does not fly is refused like a damaged one, with the loader's message.
//! scripts/qemu-m4.sh runs the same cases on the emulated boards.

use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::slot::{self, Choice, SlotError, SlotId, Verdict};
use sfcomp_core::{EnvId, FeatureSet, ModelKind};
use sfcomp_firmware_sim::slots::{boot, Flyable};

fn slot_image(blob: &[u8], generation: u32) -> Vec<u8> {
    let mut image = slot::header(generation, blob.len() as u32).to_vec();
    image.extend_from_slice(blob);
    image
}

fn random(kind: ModelKind, env: EnvId, features: FeatureSet) -> Vec<u8> {
    let meta = BlobMeta::new(kind, env, features).unwrap();
    random_model(&meta, 3).unwrap().to_vec()
}

#[test]
fn the_newer_flyable_slot_wins_and_other_shapes_are_refused() {
    let pm2d = sfcomp_tests::load_golden("pm2d_regular").blob;
    let ptr2d = sfcomp_tests::load_golden("ptr2d_regular").blob;
    let (a, b) = (slot_image(&pm2d, 4), slot_image(&ptr2d, 5));
    let chosen = boot(&a, &b);
    assert_eq!(chosen.choice(), Some((SlotId::B, Choice::Newer)));
    assert!(matches!(
        chosen.flown(),
        Some((SlotId::B, 5, Flyable::Pointer2d(_)))
    ));
    let chosen = boot(&b, &a);
    assert!(matches!(
        chosen.flown(),
        Some((SlotId::A, 5, Flyable::Pointer2d(_)))
    ));

    for (kind, env, features, name) in [
        (
            ModelKind::Composition,
            EnvId::Pointmass3d,
            FeatureSet::Regular,
            "pointmass3d regular composition",
        ),
        (
            ModelKind::Composition,
            EnvId::Pointmass2d,
            FeatureSet::Simple,
            "pointmass2d simple composition",
        ),
        (
            ModelKind::Sac,
            EnvId::Pointmass2d,
            FeatureSet::Regular,
            "pointmass2d regular sac",
        ),
    ] {
        let other = slot_image(&random(kind, env, features), 9);
        let chosen = boot(&other, &a);
        assert!(
            matches!(
                chosen.flown(),
                Some((SlotId::B, 4, Flyable::Pointmass2d(_)))
            ),
            "{name}"
        );
        let Verdict::Refused(e @ SlotError::Unsupported { .. }) = &chosen.a else {
            panic!("{name}: {:?}", chosen.a);
        };
        assert_eq!(
            e.to_string(),
            format!(
                "blob rejected by the loader: a {name} model; this firmware flies pointmass2d regular or pointer2d regular composition models"
            )
        );
    }
}
