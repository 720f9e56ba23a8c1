//! The policy's fused hidden layer: bias and SiLU of rows of any width,
//! forward and backward, in chunks over rayon's pool.

use super::ROWS;
use rayon::prelude::*;
use sfcomp_core::mlp::vectorised;

/// Bias and SiLU of `rows` rows of width `h`: returns `(silu(z + b), z + b)`.
pub fn bias_silu_fwd(z: &[f32], bias: &[f32], h: usize) -> (Vec<f32>, Vec<f32>) {
    let mut pre = z.to_vec();
    let mut out = vec![0.0f32; z.len()];
    pre.par_chunks_mut(ROWS * h)
        .zip(out.par_chunks_mut(ROWS * h))
        .for_each(|(pc, oc)| {
            vectorised(
                #[inline(always)]
                || {
                    for (pr, or) in pc.chunks_exact_mut(h).zip(oc.chunks_exact_mut(h)) {
                        for ((p, o), b) in pr.iter_mut().zip(or.iter_mut()).zip(bias) {
                            *p += b;
                            // The core's branch-free sigmoid vectorises; libm's expf does not.
                            *o = *p * sfcomp_core::math::sigmoid(*p);
                        }
                    }
                },
            )
        });
    (out, pre)
}

/// Backward of SiLU: `dz = dy silu'(pre)`, and the bias gradient (column sums of `dz`).
pub fn silu_bwd(dy: &[f32], pre: &[f32], h: usize) -> (Vec<f32>, Vec<f32>) {
    let mut dz = vec![0.0f32; dy.len()];
    let parts: Vec<Vec<f32>> = dz
        .par_chunks_mut(ROWS * h)
        .zip(dy.par_chunks(ROWS * h).zip(pre.par_chunks(ROWS * h)))
        .map(|(dc, (gc, pc))| {
            vectorised(
                #[inline(always)]
                || silu_bwd_chunk(dc, gc, pc, h),
            )
        })
        .collect();
    let mut db = vec![0.0f32; h];
    for p in &parts {
        for (a, b) in db.iter_mut().zip(p) {
            *a += b;
        }
    }
    (dz, db)
}

/// One chunk of [`silu_bwd`]: fills `dc` and returns its bias gradient.
#[inline(always)]
fn silu_bwd_chunk(dc: &mut [f32], gc: &[f32], pc: &[f32], h: usize) -> Vec<f32> {
    let mut db = vec![0.0f32; h];
    for ((dr, gr), pr) in dc
        .chunks_exact_mut(h)
        .zip(gc.chunks_exact(h))
        .zip(pc.chunks_exact(h))
    {
        for (((d, g), p), b) in dr.iter_mut().zip(gr).zip(pr).zip(db.iter_mut()) {
            let s = sfcomp_core::math::sigmoid(*p);
            *d = g * s * (1.0 + p * (1.0 - s));
            *b += *d;
        }
    }
    db
}
