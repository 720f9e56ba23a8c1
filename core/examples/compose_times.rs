//! One control step of every rule and mode, timed as the best of 40 blocks of
//! 2000 calls: on a shared machine the minimum is far steadier than criterion's
//! median, so two builds can be compared by running them alternately. Then
//! 5000 calls timed one by one, for the statistics the reference's harness
//! reports (per-call minimum and median), so that a ratio to it compares like
//! with like. `cargo run --release -p sfcomp-core --example compose_times`
//! (prints `shape rule mode best-block-us per-call-min-us per-call-median-us`;
//! see docs/benchmarks.md). Rule names
//! as arguments time only those rules, e.g. `-- msf dac`. Lines starting with
//! `#` name the kernel and the FMA peak measured before and after (`fma_loop`).
mod common;
use common::{best_of, fma_peak};
use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::blob::{AlignedBytes, ModelKind};
use sfcomp_core::compose::{ComposeConfig, Composer, Mode, Rule};
use sfcomp_core::nets::CompositionModel;
use sfcomp_core::task::{EnvId, FeatureSet};
use std::hint::black_box;
use std::time::Instant;

fn shape<const S: usize, const D: usize>(env: EnvId, label: &str) {
    let blob = random_model(
        &BlobMeta::new(ModelKind::Composition, env, FeatureSet::Regular).unwrap(),
        1,
    )
    .unwrap();
    // Held cache-line aligned, as the trainer and the firmware-sim hold blobs.
    let blob = AlignedBytes::from(blob);
    let model = CompositionModel::<S, 2, D>::from_bytes(&blob).unwrap();
    let obs: [f32; S] = core::array::from_fn(|i| ((i as f32) * 0.7).sin() * 2.0);
    let w = model.info.eval_nav;
    let only: Vec<String> = std::env::args().skip(1).collect();
    for rule in Rule::ALL {
        if !only.is_empty() && !only.iter().any(|r| r == rule.name()) {
            continue;
        }
        for mode in [Mode::Exploit, Mode::Explore] {
            let mut c = Composer::<S, 2, D>::new(ComposeConfig::default());
            let mut rng = sfcomp_core::rng::seeded(3);
            let mut step = || {
                black_box(
                    c.compose(&model, black_box(&obs), black_box(&w), rule, mode, &mut rng)
                        .unwrap(),
                );
            };
            let best = best_of(&mut step);
            let mut calls: Vec<f64> = (0..5000)
                .map(|_| {
                    let s = Instant::now();
                    step();
                    s.elapsed().as_secs_f64() * 1e6
                })
                .collect();
            calls.sort_by(f64::total_cmp);
            let (min, median) = (calls[0], calls[calls.len() / 2]);
            println!(
                "{label} {} {:?} {best:.3} {min:.3} {median:.3}",
                rule.name(),
                mode
            );
        }
    }
}
fn main() {
    let k = sfcomp_core::Kernel::active();
    println!("# kernel {k} ({:?} multiply-add)", k.arithmetic());
    println!("# fma-peak GMAC/s {:.1}", fma_peak() / 1e9);
    shape::<7, 6>(EnvId::Pointmass2d, "pointmass2d");
    shape::<10, 5>(EnvId::Pointer2d, "pointer2d");
    println!("# fma-peak GMAC/s {:.1}", fma_peak() / 1e9);
}
