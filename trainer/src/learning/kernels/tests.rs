//! The row kernels' own checks (the learner's tests compare them with candle).

use super::*;

#[test]
fn dropout_mask_is_reproducible_and_has_the_right_rate() {
    let d = Dropout { p: 0.25, seed: 9 };
    let mut kept = 0;
    for r in 0..200 {
        for c in 0..128 {
            let f = d.factor(r, c);
            assert_eq!(f, d.factor(r, c));
            assert!(f == 0.0 || (f - 1.0 / 0.75).abs() < 1e-6);
            kept += usize::from(f > 0.0);
        }
    }
    let rate = kept as f64 / (200.0 * 128.0);
    assert!((rate - 0.75).abs() < 0.01, "kept {rate}");
}

#[test]
fn layer_norm_rows_are_normalised() {
    let h = H;
    let z: Vec<f32> = (0..3 * h).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
    let zero = [0.0; H];
    let one = [1.0; H];
    let p = LnParams {
        bias: &zero,
        gamma: &one,
        beta: &zero,
    };
    let (_, cache) = ln_relu_fwd(PreAct::Rows(&z), 3, p, None, true);
    let c = cache.unwrap();
    for r in c.xhat.chunks(h) {
        let m: f32 = r.iter().sum::<f32>() / h as f32;
        let v: f32 = r.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / h as f32;
        assert!(m.abs() < 1e-5 && (v - 1.0).abs() < 1e-3, "{m} {v}");
    }
}

#[test]
fn normals_do_not_depend_on_threads() {
    let a = normals(10_000, 3);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let b = pool.install(|| normals(10_000, 3));
    assert_eq!(a, b);
    let mean: f32 = a.iter().sum::<f32>() / a.len() as f32;
    assert!(mean.abs() < 0.05);
}
