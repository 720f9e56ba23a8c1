//! One control step (batch 1) of every composition rule, exploit and explore,
//! for the two deployment shapes; plus the SAC policy for comparison.
//! `cargo bench -p sfcomp-core --bench compose`

use criterion::{criterion_group, criterion_main, Criterion};
use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::blob::{AlignedBytes, ModelKind};
use sfcomp_core::compose::{ComposeConfig, Composer, Mode, Rule};
use sfcomp_core::nets::{CompositionModel, SacModel};
use sfcomp_core::rng::seeded;
use sfcomp_core::task::{EnvId, FeatureSet};
use std::hint::black_box;

fn bench_shape<const S: usize, const D: usize>(c: &mut Criterion, env: EnvId, label: &str) {
    let blob = random_model(
        &BlobMeta::new(ModelKind::Composition, env, FeatureSet::Regular).unwrap(),
        1,
    )
    .unwrap();
    // Held cache-line aligned, as the trainer and the firmware-sim hold blobs.
    let blob = AlignedBytes::from(blob);
    let model = CompositionModel::<S, 2, D>::from_bytes(&blob).unwrap();
    let sac_blob = random_model(
        &BlobMeta::new(ModelKind::Sac, env, FeatureSet::Regular).unwrap(),
        1,
    )
    .unwrap();
    let sac_blob = AlignedBytes::from(sac_blob);
    let sac = SacModel::<S, 2, D>::from_bytes(&sac_blob).unwrap();
    let obs: [f32; S] = core::array::from_fn(|i| ((i as f32) * 0.7).sin() * 2.0);
    let w = model.info.eval_nav;
    let mut g = c.benchmark_group(label);
    for rule in Rule::ALL {
        for mode in [Mode::Exploit, Mode::Explore] {
            let mut composer = Composer::<S, 2, D>::new(ComposeConfig::default());
            let mut rng = seeded(3);
            let name = format!(
                "{}/{}",
                rule.name(),
                if mode == Mode::Exploit {
                    "exploit"
                } else {
                    "explore"
                }
            );
            g.bench_function(name, |b| {
                b.iter(|| {
                    composer
                        .compose(&model, black_box(&obs), black_box(&w), rule, mode, &mut rng)
                        .unwrap()
                })
            });
        }
    }
    g.bench_function("sac/exploit", |b| b.iter(|| sac.act(black_box(&obs))));
    g.bench_function("policy-forward", |b| {
        b.iter(|| model.policy.forward(black_box(&obs)))
    });
    g.finish();
}

/// The matrix kernel alone: 128 x 128 over 6 and 12 rows (GMAC/s = 16384 rows / ns).
fn bench_kernel(c: &mut Criterion) {
    use sfcomp_core::mlp::Matrix;
    let w: Vec<u8> = (0..128 * 128)
        .flat_map(|k| ((k as f32) * 1e-3).sin().to_le_bytes())
        .collect();
    let m = Matrix::<128>::new(&w, 128).unwrap();
    let x6 = [[0.5f32; 128]; 6];
    let x12 = [[0.5f32; 128]; 12];
    let mut g = c.benchmark_group("kernel");
    g.bench_function("matmul-128x128-rows6", |b| {
        let mut y = [[0.0f32; 128]; 6];
        b.iter(|| m.matmul_acc(black_box(&x6), y.as_flattened_mut()))
    });
    g.bench_function("matmul-128x128-rows12", |b| {
        let mut y = [[0.0f32; 128]; 12];
        b.iter(|| m.matmul_acc(black_box(&x12), y.as_flattened_mut()))
    });
    g.finish();
}

fn benches(c: &mut Criterion) {
    bench_kernel(c);
    bench_shape::<7, 6>(c, EnvId::Pointmass2d, "pointmass2d-regular");
    bench_shape::<10, 5>(c, EnvId::Pointer2d, "pointer2d-regular");
}

criterion_group! {
    name = compose;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = benches
}
criterion_main!(compose);
