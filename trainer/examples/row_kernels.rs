//! Times the learner's LayerNorm + ReLU row kernels on one chunk of rows, on
//! one thread, beside a `[rows, H] x [H, H]` product of the same chunk (candle),
//! so that a row kernel's cost reads against the product it follows.
//!
//! `cargo run --release -p sfcomp-trainer --example row_kernels [rows] [fwd|bwd]`
use sfcomp_trainer::learning::kernels::{
    ln_relu_bwd, ln_relu_fwd, matmul, tensor, GradIn, LnParams, PreAct, RowSet, H,
};
use std::hint::black_box;
use std::time::Instant;

fn wave(n: usize, a: f32, b: f32) -> Vec<f32> {
    (0..n).map(|i| (i as f32 * a + b).sin()).collect()
}

/// Best of 7 blocks, microseconds per call.
fn best_us(mut f: impl FnMut()) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..7 {
        let t = Instant::now();
        for _ in 0..20 {
            f();
        }
        best = best.min(t.elapsed().as_secs_f64() * 1e6 / 20.0);
    }
    best
}

fn main() {
    let mut args = std::env::args().skip(1);
    let rows = match args.next().map(|s| s.parse::<usize>()) {
        None => 512,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("row_kernels: ROWS must be a whole number above 0 (usage: row_kernels [ROWS] [fwd|bwd])");
            std::process::exit(2);
        }
    };
    let spin = args.next();
    if spin.as_deref().is_some_and(|k| k != "fwd" && k != "bwd") {
        eprintln!("row_kernels: the kernel to spin on is fwd or bwd");
        std::process::exit(2);
    }
    sfcomp_trainer::learning::kernels::prime_allocator();
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global()
        .ok();
    let z = wave(rows * H, 0.37, 0.1);
    let dy = wave(rows * H, 0.61, 0.3);
    let (bias, gamma, beta) = ([0.01f32; H], [1.1f32; H], [0.05f32; H]);
    let p = LnParams {
        bias: &bias,
        gamma: &gamma,
        beta: &beta,
    };
    let (y, cache) = ln_relu_fwd(PreAct::Rows(&z), rows, p, None, true);
    let cache = cache.expect("cache asked for");
    let fwd = |with_cache: bool| {
        black_box(ln_relu_fwd(
            PreAct::Rows(black_box(&z)),
            rows,
            p,
            None,
            with_cache,
        ));
    };
    let bwd = || {
        black_box(ln_relu_bwd(
            GradIn::Rows(black_box(&dy)),
            &y,
            &cache,
            &gamma,
            RowSet::All(rows),
            None,
            true,
        ));
    };
    // `row_kernels ROWS fwd|bwd`: only that kernel, for 3 s (to sample with perf).
    if let Some(k) = spin {
        let t = Instant::now();
        while t.elapsed().as_secs() < 3 {
            if k == "fwd" {
                fwd(false)
            } else {
                bwd()
            }
        }
        return;
    }
    let (fwd_c, fwd_nc, bwd) = (best_us(|| fwd(true)), best_us(|| fwd(false)), best_us(bwd));
    let x = tensor(z.clone(), &[rows, H]).expect("tensor");
    let w = tensor(wave(H * H, 0.11, 0.7), &[H, H]).expect("tensor");
    let mm = best_us(|| {
        black_box(matmul(&x, &w).expect("matmul"));
    });
    let per_row = |us: f64| us * 1e3 / rows as f64;
    println!("rows {rows}, one thread, best of 7 blocks of 20 calls");
    println!(
        "ln_relu_fwd (cache)   {fwd_c:9.2} us  {:7.1} ns/row",
        per_row(fwd_c)
    );
    println!(
        "ln_relu_fwd (no cache){fwd_nc:9.2} us  {:7.1} ns/row",
        per_row(fwd_nc)
    );
    println!(
        "ln_relu_bwd (grads)   {bwd:9.2} us  {:7.1} ns/row",
        per_row(bwd)
    );
    println!(
        "matmul [rows,{H}]x[{H},{H}] {mm:9.2} us  {:7.1} ns/row  {:.1} GMAC/s",
        per_row(mm),
        (rows * H * H) as f64 / mm / 1e3
    );
}
