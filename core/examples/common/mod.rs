//! What the timing examples share: the best of many blocks of calls, and the
//! FMA peak of the same run to set a time against.

use std::hint::black_box;
use std::time::Instant;

/// Best of 40 blocks of 2000 calls, in µs per call.
pub fn best_of(mut f: impl FnMut()) -> f64 {
    let mut b = f64::MAX;
    for _ in 0..40 {
        let n = 2000;
        let s = Instant::now();
        for _ in 0..n {
            f();
        }
        b = b.min(s.elapsed().as_secs_f64() / n as f64 * 1e6);
    }
    b
}

/// Best of 20 blocks of the core's FMA loop on this thread, in multiply-adds
/// per second.
pub fn fma_peak() -> f64 {
    let mut best = 0.0f64;
    for _ in 0..20 {
        let s = Instant::now();
        let (v, macs) = sfcomp_core::mlp::fma_loop(black_box(200_000), black_box(0.5));
        black_box(v);
        best = best.max(macs as f64 / s.elapsed().as_secs_f64());
    }
    best
}
