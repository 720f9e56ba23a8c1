//! Where one SF-GPI step (exploit, Pointer2D) spends its time: the whole step,
//! then each stage alone (policy, one SF twin, the 128 x 128 product over the 5
//! candidates at every 16-byte offset from a cache line, the output layer as
//! stored and in a 32-wide stride, a 32-wide product, LayerNorm), each the best
//! of 40 blocks of 2000 calls (docs/benchmarks.md).
//! `cargo run --release -p sfcomp-core --features std --example stage_times`;
//! with `loop` (whole steps) or `loopsf` (one twin) it only loops, for
//! `perf record`. With `dac` it times the stages of one DAC step (exploit,
//! Pointmass2D) instead, with the FMA peak measured before and after, and
//! prints the floor that the stages at their best times give.
mod common;
use common::{best_of, fma_peak};
use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::blob::{AlignedBytes, ModelKind};
use sfcomp_core::compose::{ComposeConfig, Composer, Mode, Rule};
use sfcomp_core::mlp::{LayerNorm, Matrix, Vector};
use sfcomp_core::nets::CompositionModel;
use sfcomp_core::task::{EnvId, FeatureSet};
use std::hint::black_box;

fn best(label: &str, f: impl FnMut()) -> f64 {
    let b = best_of(f);
    println!("{label:<28} {b:.3}");
    b
}

/// A 128-wide LayerNorm's `gamma` and `beta`, as blob bytes.
fn layer_norm_bytes() -> (Vec<u8>, Vec<u8>) {
    let bytes = |f: fn(f32) -> f32| -> Vec<u8> {
        (0..128).flat_map(|i| f(i as f32).to_le_bytes()).collect()
    };
    (bytes(|i| 1.0 + i * 1e-3), bytes(|i| i * 1e-3))
}

/// The stages of one DAC step on Pointmass2D (7 observations, 2 action
/// components, 6 features: 6 candidates, each with 2 tangents, so each twin's
/// hidden product runs over 6 primal and 12 tangent rows), each alone, and the
/// floor their best times add up to, against the FMA peak of the same run.
fn dac_stages() {
    const S: usize = 7;
    const A: usize = 2;
    const D: usize = 6;
    const T: usize = D * A;
    const OUT: usize = D * D;
    // Multiply-adds per µs.
    let peak_before = fma_peak() / 1e6;
    let blob = random_model(
        &BlobMeta::new(
            ModelKind::Composition,
            EnvId::Pointmass2d,
            FeatureSet::Regular,
        )
        .unwrap(),
        1,
    )
    .unwrap();
    let blob = AlignedBytes::from(blob);
    let model = CompositionModel::<S, A, D>::from_bytes(&blob).unwrap();
    let obs: [f32; S] = core::array::from_fn(|i| ((i as f32) * 0.7).sin() * 2.0);
    let w = model.info.eval_nav;
    let mut c = Composer::<S, A, D>::new(ComposeConfig::default());
    let mut rng = sfcomp_core::rng::seeded(3);
    let step = best("compose dac exploit", || {
        black_box(
            c.compose(
                &model,
                black_box(&obs),
                black_box(&w),
                Rule::Dac,
                Mode::Exploit,
                &mut rng,
            )
            .unwrap(),
        );
    });
    let policy = best("policy.means", || {
        black_box(model.policy.means(black_box(&obs)));
    });
    let cand = model.policy.means(&obs);
    let twin = best("sf forward_jvp (1 twin)", || {
        let mut psi = [[[0.0f32; D]; D]; D];
        let mut dpsi = [[[[0.0f32; D]; D]; A]; D];
        model.sf.nets[0].forward_jvp(black_box(&obs), black_box(&cand), &mut psi, &mut dpsi);
        black_box((psi, dpsi));
    });
    let both = best("psi_min_jvp (2 twins)", || {
        let mut psi = [[[0.0f32; D]; D]; D];
        let mut dpsi = [[[[0.0f32; D]; D]; A]; D];
        model
            .sf
            .psi_min_jvp(black_box(&obs), black_box(&cand), &mut psi, &mut dpsi);
        black_box((psi, dpsi));
    });
    // Each layer's work alone, on weights of the twin's sizes.
    let wb: Vec<u8> = (0..128 * 128)
        .flat_map(|i| (((i * 7919) % 1000) as f32 * 1e-3 - 0.5).to_le_bytes())
        .collect();
    let wa = AlignedBytes::from(wb.clone());
    let row =
        |r: usize| -> [f32; 128] { core::array::from_fn(|i| ((r * 128 + i) as f32 * 0.37).sin()) };
    let x6: [[f32; 128]; D] = core::array::from_fn(row);
    let x12: [[f32; 128]; T] = core::array::from_fn(row);
    let m128 = Matrix::<128>::new(&wa, 128).unwrap();
    let hid6 = best("matmul 128x128 x6 rows", || {
        let mut y = [[0.0f32; 128]; D];
        m128.matmul_acc(black_box(&x6), y.as_flattened_mut());
        black_box(y);
    });
    let hid12 = best("matmul 128x128 x12 rows", || {
        let mut y = [[0.0f32; 128]; T];
        m128.matmul_acc(black_box(&x12), y.as_flattened_mut());
        black_box(y);
    });
    let m36 = Matrix::<128>::new(&wa[..128 * OUT * 4], OUT).unwrap();
    let out6 = best("matmul 128x36 x6 rows", || {
        let mut y = [[0.0f32; OUT]; D];
        m36.matmul_acc(black_box(&x6), y.as_flattened_mut());
        black_box(y);
    });
    let out12 = best("matmul 128x36 x12 rows", || {
        let mut y = [[0.0f32; OUT]; T];
        m36.matmul_acc(black_box(&x12), y.as_flattened_mut());
        black_box(y);
    });
    let m_obs = Matrix::<S>::new(&wa[..S * 128 * 4], 128).unwrap();
    let m_act = Matrix::<A>::new(&wa[..A * 128 * 4], 128).unwrap();
    let acts: [[f32; A]; D] = core::array::from_fn(|r| [0.3 * r as f32, -0.2]);
    let input = best("input layer (obs + 6 actions)", || {
        let mut base = [0.0f32; 128];
        m_obs.matmul_acc(core::slice::from_ref(black_box(&obs)), &mut base);
        let mut h = [base; D];
        m_act.matmul_acc(black_box(&acts), h.as_flattened_mut());
        black_box(h);
    });
    let (gb, bb) = layer_norm_bytes();
    let ln = LayerNorm::<128>::new(Vector::new(&gb).unwrap(), Vector::new(&bb).unwrap());
    let t6: [[[f32; 128]; A]; D] = core::array::from_fn(|r| [row(2 * r), row(2 * r + 1)]);
    let norm = best("layernorm+relu jvp 6 rows", || {
        let mut h = black_box(x6);
        let mut t = black_box(t6);
        ln.forward_relu_jvp_rows(&mut h, &mut t);
        black_box((h, t));
    });
    let peak = peak_before.max(fma_peak() / 1e6);
    let macs = 2.0 * (S * 128 + D * A * 128 + (D + T) * 128 * (128 + OUT)) as f64
        + (S * 64 + 64 * 64 + 64 * 2 * A * D) as f64;
    let twin_floor = input + 2.0 * norm + hid6 + hid12 + out6 + out12;
    let floor = 2.0 * twin_floor + policy;
    let pct = |us: f64| 100.0 * macs / us / peak;
    println!(
        "# fma-peak GMAC/s {:.1} (one thread, best before and after)",
        peak / 1e3
    );
    println!("# multiply-adds per step {macs:.0}");
    println!(
        "# one twin: {twin:.3} us whole, {twin_floor:.3} us as the sum of its stages; both twins {both:.3}"
    );
    println!(
        "# floor (two twins' stages + policy) {floor:.3} us = {:.0} % of the peak; the step {step:.3} us = {:.0} %; 70 % would be {:.3} us",
        pct(floor),
        pct(step),
        macs / (0.7 * peak)
    );
}

fn main() {
    if std::env::args().nth(1).as_deref() == Some("dac") {
        dac_stages();
        return;
    }
    const S: usize = 10;
    const D: usize = 5;
    let blob = random_model(
        &BlobMeta::new(
            ModelKind::Composition,
            EnvId::Pointer2d,
            FeatureSet::Regular,
        )
        .unwrap(),
        1,
    )
    .unwrap();
    // Held cache-line aligned, as the trainer and the firmware-sim hold blobs.
    let blob = AlignedBytes::from(blob);
    let model = CompositionModel::<S, 2, D>::from_bytes(&blob).unwrap();
    let obs: [f32; S] = core::array::from_fn(|i| ((i as f32) * 0.7).sin() * 2.0);
    let w = model.info.eval_nav;
    let mut c = Composer::<S, 2, D>::new(ComposeConfig::default());
    let mut rng = sfcomp_core::rng::seeded(3);
    let mut step = || {
        black_box(
            c.compose(
                &model,
                black_box(&obs),
                black_box(&w),
                Rule::SfGpi,
                Mode::Exploit,
                &mut rng,
            )
            .unwrap(),
        );
    };
    if std::env::args().nth(1).as_deref() == Some("loop") {
        for _ in 0..3_000_000 {
            step();
        }
        return;
    }
    best("compose sfgpi exploit", &mut step);
    best("policy.means", || {
        black_box(model.policy.means(black_box(&obs)));
    });
    best("policy.forward", || {
        black_box(model.policy.forward(black_box(&obs)));
    });
    let cand = model.policy.means(&obs);
    if std::env::args().nth(1).as_deref() == Some("loopsf") {
        for _ in 0..6_000_000 {
            let mut psi = [[[0.0f32; D]; D]; D];
            model.sf.nets[0].forward(black_box(&obs), black_box(&cand), &mut psi);
            black_box(psi);
        }
        return;
    }
    best("sf net forward (1 twin)", || {
        let mut psi = [[[0.0f32; D]; D]; D];
        model.sf.nets[0].forward(black_box(&obs), black_box(&cand), &mut psi);
        black_box(psi);
    });
    best("psi_min", || {
        let mut psi = [[[0.0f32; D]; D]; D];
        model
            .sf
            .psi_min(black_box(&obs), black_box(&cand), &mut psi);
        black_box(psi);
    });
    let wb: Vec<u8> = (0..128 * 128)
        .flat_map(|i| (((i * 7919) % 1000) as f32 * 1e-3 - 0.5).to_le_bytes())
        .collect();
    let x: [[f32; 128]; D] =
        core::array::from_fn(|r| core::array::from_fn(|i| ((r * 128 + i) as f32 * 0.37).sin()));
    {
        // The same product with the weights at every 16-byte offset from a cache line.
        let mut store = vec![0u8; wb.len() + 128];
        let base = store.as_ptr() as usize;
        let skew = (64 - base % 64) % 64;
        for off in [0usize, 4, 16, 32, 48] {
            let start = skew + off;
            store[start..start + wb.len()].copy_from_slice(&wb);
            let m = Matrix::<128>::new(&store[start..start + wb.len()], 128).unwrap();
            best(&format!("matmul 128x128 x5 align+{off}"), || {
                let mut y = [[0.0f32; 128]; D];
                m.matmul_acc(black_box(&x), y.as_flattened_mut());
                black_box(y);
            });
        }
        let blob_addr = blob.as_ptr() as usize;
        println!("blob start mod 64 = {}", blob_addr % 64);
    }
    let m25 = Matrix::<128>::new(&wb[..128 * 25 * 4], 25).unwrap();
    best("matmul 128x25 x5 rows", || {
        let mut y = [[0.0f32; 25]; D];
        m25.matmul_acc(black_box(&x), y.as_flattened_mut());
        black_box(y);
    });
    // The output layer's floor: the same weights cache-aligned, as 25 columns
    // of rows 32 apart (still a padded tile) and as a full 32-wide matrix.
    let wa = AlignedBytes::from(wb[..128 * 32 * 4].to_vec());
    let m25w = Matrix::<128>::window(&wa, 32, 0, 0, 25).unwrap();
    best("matmul 128x25 x5 stride 32", || {
        let mut y = [[0.0f32; 25]; D];
        m25w.matmul_acc(black_box(&x), y.as_flattened_mut());
        black_box(y);
    });
    let m32 = Matrix::<128>::new(&wa, 32).unwrap();
    best("matmul 128x32 x5 rows", || {
        let mut y = [[0.0f32; 32]; D];
        m32.matmul_acc(black_box(&x), y.as_flattened_mut());
        black_box(y);
    });
    let m64 = Matrix::<64>::new(&wb[..64 * 64 * 4], 64).unwrap();
    let x64: [f32; 64] = core::array::from_fn(|i| (i as f32 * 0.37).sin());
    best("matmul 64x64 x1 row", || {
        let mut y = [0.0f32; 64];
        m64.matmul_acc(core::slice::from_ref(black_box(&x64)), &mut y);
        black_box(y);
    });
    let (gb, bb) = layer_norm_bytes();
    let ln = LayerNorm::<128>::new(Vector::new(&gb).unwrap(), Vector::new(&bb).unwrap());
    best("layernorm+relu 5 rows", || {
        let mut h = black_box(x);
        ln.forward_relu_rows(&mut h);
        black_box(h);
    });
}
