//! Runs N control steps of one rule on a random model, for instruction counting:
//! `valgrind --tool=callgrind target/release/examples/steps dac pointer2d 101`
//! (instructions per step = (count at N = 101 - count at N = 1) / 100, see docs/benchmarks.md).
use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::blob::{AlignedBytes, ModelKind};
use sfcomp_core::compose::{ComposeConfig, Composer, Mode, Rule};
use sfcomp_core::nets::CompositionModel;
use sfcomp_core::task::{EnvId, FeatureSet};
use std::hint::black_box;

fn run<const S: usize, const D: usize>(env: EnvId, rule: Rule, n: usize) -> f32 {
    let blob = random_model(
        &BlobMeta::new(ModelKind::Composition, env, FeatureSet::Regular).unwrap(),
        1,
    )
    .unwrap();
    // Held cache-line aligned, as the trainer and the firmware-sim hold blobs.
    let blob = AlignedBytes::from(blob);
    let model = CompositionModel::<S, 2, D>::from_bytes(&blob).unwrap();
    let mut composer = Composer::<S, 2, D>::new(ComposeConfig::default());
    let mut rng = sfcomp_core::rng::seeded(1);
    let obs: [f32; S] = core::array::from_fn(|i| ((i as f32) * 0.7).sin() * 2.0);
    let mut acc = 0.0;
    for _ in 0..n {
        let a = composer
            .compose(
                &model,
                black_box(&obs),
                &model.info.eval_nav,
                rule,
                Mode::Exploit,
                &mut rng,
            )
            .unwrap();
        acc += a[0];
    }
    acc
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: steps <sfgpi|msf|sfcpi|dac|dacgpi> <pointmass2d|pointer2d> <N>";
    let (Some(rule), Some(env), Some(n)) = (
        args.get(1).and_then(|r| Rule::from_name(r)),
        args.get(2).map(String::as_str),
        args.get(3).and_then(|n| n.parse::<usize>().ok()),
    ) else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let out = match env {
        "pointmass2d" => run::<7, 6>(EnvId::Pointmass2d, rule, n),
        "pointer2d" => run::<10, 5>(EnvId::Pointer2d, rule, n),
        _ => {
            eprintln!("{usage}");
            std::process::exit(2);
        }
    };
    println!("{out}");
}
