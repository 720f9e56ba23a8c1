//! Where one SF-GPI step (exploit, Pointer2D) spends its time: the whole step,
//! then each stage alone (policy, one SF twin, the 128 x 128 product over the 5
//! candidates at every 16-byte offset from a cache line, the output layer as
//! stored and in a 32-wide stride, a 32-wide product, LayerNorm), each the best
//! of 40 blocks of 2000 calls (docs/benchmarks.md).
//! `cargo run --release -p sfcomp-core --features std --example stage_times`;
//! with `loop` (whole steps) or `loopsf` (one twin) it only loops, for
//! `perf record`.
use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::blob::{AlignedBytes, ModelKind};
use sfcomp_core::compose::{ComposeConfig, Composer, Mode, Rule};
use sfcomp_core::mlp::{LayerNorm, Matrix, Vector};
use sfcomp_core::nets::CompositionModel;
use sfcomp_core::task::{EnvId, FeatureSet};
use std::hint::black_box;
use std::time::Instant;

fn best(label: &str, mut f: impl FnMut()) {
    let mut b = f64::MAX;
    for _ in 0..40 {
        let n = 2000;
        let s = Instant::now();
        for _ in 0..n {
            f();
        }
        b = b.min(s.elapsed().as_secs_f64() / n as f64 * 1e6);
    }
    println!("{label:<28} {b:.3}");
}

fn main() {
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
    best("compose sfgpi exploit", step);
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
    let gb: Vec<u8> = (0..128)
        .flat_map(|i| (1.0 + i as f32 * 1e-3).to_le_bytes())
        .collect();
    let bb: Vec<u8> = (0..128)
        .flat_map(|i| (i as f32 * 1e-3).to_le_bytes())
        .collect();
    let ln = LayerNorm::<128>::new(Vector::new(&gb).unwrap(), Vector::new(&bb).unwrap());
    best("layernorm+relu 5 rows", || {
        let mut h = black_box(x);
        ln.forward_relu_rows(&mut h);
        black_box(h);
    });
}
