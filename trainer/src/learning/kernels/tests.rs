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

/// The kernels work on rows two at a time, with a last row alone when the
/// count is odd: every row's results must be those of a one-row call, bit for
/// bit, and the parameter sums those of the rows added in order.
#[test]
fn paired_rows_equal_one_row_at_a_time() {
    let rows = 7;
    let z: Vec<f32> = (0..rows * H)
        .map(|i| (i as f32 * 0.37).sin() * 3.0)
        .collect();
    let dy: Vec<f32> = (0..rows * H)
        .map(|i| (i as f32 * 0.61 + 0.3).cos())
        .collect();
    let bias: Row = std::array::from_fn(|c| (c as f32 * 0.1).sin() * 0.2);
    let gamma: Row = std::array::from_fn(|c| 1.0 + (c as f32 * 0.2).cos() * 0.3);
    let beta: Row = std::array::from_fn(|c| (c as f32 * 0.3).sin() * 0.1);
    let p = LnParams {
        bias: &bias,
        gamma: &gamma,
        beta: &beta,
    };
    for drop in [None, Some(Dropout { p: 0.2, seed: 5 })] {
        let (y, cache) = ln_relu_fwd(PreAct::Rows(&z), rows, p, drop, true);
        let cache = cache.unwrap();
        let (y_nc, none) = ln_relu_fwd(PreAct::Rows(&z), rows, p, drop, false);
        assert!(none.is_none());
        assert_eq!(y, y_nc, "the cache changes nothing");
        // One row at a time: row r alone is row 0 of its own call, so its
        // dropout mask (keyed by the row number) differs; compare without.
        if drop.is_none() {
            for r in 0..rows {
                let zr = &z[r * H..(r + 1) * H];
                let (y1, c1) = ln_relu_fwd(PreAct::Rows(zr), 1, p, None, true);
                let c1 = c1.unwrap();
                assert_eq!(y1, y[r * H..(r + 1) * H], "forward row {r}");
                assert_eq!(c1.xhat, cache.xhat[r * H..(r + 1) * H], "xhat row {r}");
                assert_eq!(c1.rstd[0], cache.rstd[r], "rstd row {r}");
            }
        }
        // Backward: all rows against picked rows in another order and count.
        let (dz, g) = ln_relu_bwd(
            GradIn::Rows(&dy),
            &y,
            &cache,
            &gamma,
            RowSet::All(rows),
            drop,
            true,
        );
        let picked = [6, 1, 4];
        let dy_picked: Vec<f32> = picked
            .iter()
            .flat_map(|&r| dy[r * H..(r + 1) * H].to_vec())
            .collect();
        let (dzp, _) = ln_relu_bwd(
            GradIn::Rows(&dy_picked),
            &y,
            &cache,
            &gamma,
            RowSet::Picked(&picked),
            drop,
            false,
        );
        for (k, &r) in picked.iter().enumerate() {
            assert_eq!(
                dzp[k * H..(k + 1) * H],
                dz[r * H..(r + 1) * H],
                "picked row {r}"
            );
        }
        // The sums: each row's share added in row order.
        let mut dbias = [0.0f32; H];
        for r in 0..rows {
            let (dz1, g1) = ln_relu_bwd(
                GradIn::Rows(&dy[r * H..(r + 1) * H]),
                &y,
                &cache,
                &gamma,
                RowSet::Picked(&[r]),
                drop,
                true,
            );
            assert_eq!(dz1, dz[r * H..(r + 1) * H], "backward row {r}");
            for c in 0..H {
                dbias[c] += g1.bias[c];
            }
        }
        assert_eq!(dbias.to_vec(), g.bias, "bias gradient");
    }
}
