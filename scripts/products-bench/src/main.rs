//! candle-core 0.11.1's matrix product (the gemm crate, as the learner calls
//! it, output allocated and zero-filled each call) against faer 0.24's, at the
//! learner's shapes, f32: into a reused output, into a fresh zeroed one, and
//! into a column-major one. Rounds alternate the four, in a rotating order;
//! each prints the minimum and median ns per call over the rounds' blocks.
//! Threads: RAYON_NUM_THREADS (1: sequential everywhere). ROUNDS: rounds.
#![forbid(unsafe_code)]
use candle_core::{Device, Tensor};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};
use std::hint::black_box;
use std::time::Instant;

fn rand_vec(len: usize, seed: u64) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..len)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Which product. All buffers row-major, as candle stores them.
#[derive(Clone, Copy)]
enum Kind {
    /// out[m,n] = X[m,k] * W^T, W stored [n,k]
    XWt,
    /// out[m,n] = dZ[m,k] * W, W stored [k,n]
    ZW,
    /// out[m,n] = dZ^T * X, dZ stored [k,m], X stored [k,n]
    ZtX,
}

struct Case {
    name: &'static str,
    kind: Kind,
    m: usize,
    k: usize,
    n: usize,
    calls: usize,
}

/// Inputs: a (left operand storage), b (right operand storage), with their row-major shapes.
struct Data {
    a: Vec<f32>,
    a_shape: (usize, usize),
    b: Vec<f32>,
    b_shape: (usize, usize),
}

fn make_data(c: &Case) -> Data {
    let (a_shape, b_shape) = match c.kind {
        Kind::XWt => ((c.m, c.k), (c.n, c.k)),
        Kind::ZW => ((c.m, c.k), (c.k, c.n)),
        Kind::ZtX => ((c.k, c.m), (c.k, c.n)),
    };
    Data {
        a: rand_vec(a_shape.0 * a_shape.1, 1 + c.m as u64 * 7 + c.n as u64),
        a_shape,
        b: rand_vec(b_shape.0 * b_shape.1, 99 + c.k as u64 * 3 + c.n as u64),
        b_shape,
    }
}

/// f64 reference, row-major [m,n]
fn reference(c: &Case, d: &Data) -> Vec<f64> {
    let (m, k, n) = (c.m, c.k, c.n);
    let lhs = |i: usize, p: usize| -> f64 {
        match c.kind {
            Kind::XWt | Kind::ZW => d.a[i * k + p] as f64,
            Kind::ZtX => d.a[p * m + i] as f64,
        }
    };
    let rhs = |p: usize, j: usize| -> f64 {
        match c.kind {
            Kind::XWt => d.b[j * k + p] as f64,
            Kind::ZW | Kind::ZtX => d.b[p * n + j] as f64,
        }
    };
    let mut out = vec![0.0; m * n];
    for i in 0..m {
        for j in 0..n {
            let mut s = 0.0;
            for p in 0..k {
                s += lhs(i, p) * rhs(p, j);
            }
            out[i * n + j] = s;
        }
    }
    out
}

fn faer_views_sl<'a>(
    c: &Case,
    d: &Data,
    a: &'a [f32],
    b: &'a [f32],
) -> (MatRef<'a, f32>, MatRef<'a, f32>) {
    let a = MatRef::from_row_major_slice(a, d.a_shape.0, d.a_shape.1);
    let b = MatRef::from_row_major_slice(b, d.b_shape.0, d.b_shape.1);
    match c.kind {
        Kind::XWt => (a, b.transpose()),
        Kind::ZW => (a, b),
        Kind::ZtX => (a.transpose(), b),
    }
}

fn candle_tensors(d: &Data) -> (Tensor, Tensor) {
    let a = Tensor::from_vec(d.a.clone(), d.a_shape, &Device::Cpu).unwrap();
    let b = Tensor::from_vec(d.b.clone(), d.b_shape, &Device::Cpu).unwrap();
    (a, b)
}

#[inline(always)]
fn candle_mm(kind: Kind, a: &Tensor, b: &Tensor) -> Tensor {
    match kind {
        Kind::XWt => a.matmul(&b.t().unwrap()).unwrap(),
        Kind::ZW => a.matmul(b).unwrap(),
        Kind::ZtX => a.t().unwrap().matmul(b).unwrap(),
    }
}

fn max_rel_err(out: &[f32], r: &[f64]) -> f64 {
    let mag = r.iter().fold(0.0f64, |a, &x| a.max(x.abs()));
    let err = out
        .iter()
        .zip(r)
        .fold(0.0f64, |a, (&o, &x)| a.max((o as f64 - x).abs()));
    err / mag
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

const IMPLS: [&str; 4] = [
    "candle matmul",
    "faer prealloc (row-major out)",
    "faer fresh zeroed out",
    "faer prealloc Mat (col-major out)",
];

fn main() {
    let threads: usize = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let rounds: usize = std::env::var("ROUNDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let par_faer = if threads > 1 {
        Par::rayon(threads)
    } else {
        Par::Seq
    };
    println!(
        "threads={threads} (candle get_num_threads={}, rayon pool={}), rounds={rounds}",
        candle_core::utils::get_num_threads(),
        rayon_pool_threads(),
    );

    let cases = [
        Case {
            name: "1 fwd hidden  X[512,128]*W^T[128,128]",
            kind: Kind::XWt,
            m: 512,
            k: 128,
            n: 128,
            calls: 200,
        },
        Case {
            name: "2 fwd output  X[512,128]*W^T[128,36]",
            kind: Kind::XWt,
            m: 512,
            k: 128,
            n: 36,
            calls: 400,
        },
        Case {
            name: "3 bwd input   dZ[512,128]*W[128,128]",
            kind: Kind::ZW,
            m: 512,
            k: 128,
            n: 128,
            calls: 200,
        },
        Case {
            name: "4 wgrad       dZ^T[128,512]*X[512,128]",
            kind: Kind::ZtX,
            m: 128,
            k: 512,
            n: 128,
            calls: 200,
        },
        Case {
            name: "5 wgrad out   dZ^T[36,512]*X[512,128]",
            kind: Kind::ZtX,
            m: 36,
            k: 512,
            n: 128,
            calls: 400,
        },
        Case {
            name: "6 fwd big     X[4096,128]*W^T[128,128]",
            kind: Kind::XWt,
            m: 4096,
            k: 128,
            n: 128,
            calls: 40,
        },
    ];

    for c in &cases {
        let d = make_data(c);
        let r = reference(c, &d);
        let (ta, tb) = candle_tensors(&d);
        // faer reads its own copies of the inputs (candle's tensors own theirs).
        let (a_sl, b_sl): (&[f32], &[f32]) = (&d.a, &d.b);
        let (fl, fr) = faer_views_sl(c, &d, a_sl, b_sl);
        let mut out_rm = vec![0.0f32; c.m * c.n];
        let mut out_cm = Mat::<f32>::zeros(c.m, c.n);

        // correctness
        let mut errs = [0.0f64; 4];
        {
            let t = candle_mm(c.kind, &ta, &tb);
            assert_eq!(t.dims(), &[c.m, c.n]);
            let v: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
            errs[0] = max_rel_err(&v, &r);
            out_rm.fill(f32::NAN); // Replace must overwrite
            matmul(
                MatMut::from_row_major_slice_mut(&mut out_rm, c.m, c.n),
                Accum::Replace,
                fl,
                fr,
                1.0f32,
                par_faer,
            );
            errs[1] = max_rel_err(&out_rm, &r);
            let mut fresh = vec![0.0f32; c.m * c.n];
            matmul(
                MatMut::from_row_major_slice_mut(&mut fresh, c.m, c.n),
                Accum::Replace,
                fl,
                fr,
                1.0f32,
                par_faer,
            );
            errs[2] = max_rel_err(&fresh, &r);
            out_cm.fill(f32::NAN);
            matmul(out_cm.as_mut(), Accum::Replace, fl, fr, 1.0f32, par_faer);
            let cm: Vec<f32> = (0..c.m)
                .flat_map(|i| (0..c.n).map(move |j| (i, j)))
                .map(|(i, j)| out_cm[(i, j)])
                .collect();
            errs[3] = max_rel_err(&cm, &r);
            // candle vs faer directly
            let dcf = v
                .iter()
                .zip(&out_rm)
                .fold(0.0f32, |a, (x, y)| a.max((x - y).abs()));
            let mag = v.iter().fold(0.0f32, |a, x| a.max(x.abs()));
            let ident = v
                .iter()
                .zip(&out_rm)
                .filter(|(x, y)| x.to_bits() == y.to_bits())
                .count();
            // sequential f32 FMA chain over k, for element (0,0)
            let fma00 = (0..c.k).fold(0.0f32, |acc, p| fl[(0, p)].mul_add(fr[(p, 0)], acc));
            println!(
                "\n{}  (candle vs faer max|diff|/max|c| = {:.2e}; bitwise-identical elems {}/{}; out[0,0] candle {:e} faer {:e} seq-fma {:e})",
                c.name, dcf / mag, ident, v.len(), v[0], out_rm[0], fma00
            );
        }

        let mut run = |imp: usize, calls: usize| -> f64 {
            let t0 = Instant::now();
            match imp {
                0 => {
                    for _ in 0..calls {
                        black_box(candle_mm(c.kind, black_box(&ta), black_box(&tb)));
                    }
                }
                1 => {
                    for _ in 0..calls {
                        matmul(
                            MatMut::from_row_major_slice_mut(black_box(&mut out_rm[..]), c.m, c.n),
                            Accum::Replace,
                            black_box(fl),
                            black_box(fr),
                            1.0f32,
                            par_faer,
                        );
                    }
                }
                2 => {
                    for _ in 0..calls {
                        let mut fresh = vec![0.0f32; c.m * c.n];
                        matmul(
                            MatMut::from_row_major_slice_mut(&mut fresh, c.m, c.n),
                            Accum::Replace,
                            black_box(fl),
                            black_box(fr),
                            1.0f32,
                            par_faer,
                        );
                        black_box(fresh);
                    }
                }
                _ => {
                    for _ in 0..calls {
                        matmul(
                            black_box(out_cm.as_mut()),
                            Accum::Replace,
                            black_box(fl),
                            black_box(fr),
                            1.0f32,
                            par_faer,
                        );
                    }
                }
            }
            t0.elapsed().as_nanos() as f64 / calls as f64
        };

        // warm-up
        for imp in 0..IMPLS.len() {
            run(imp, c.calls);
        }
        let mut samples: Vec<Vec<f64>> = vec![Vec::new(); IMPLS.len()];
        for round in 0..rounds {
            for s in 0..IMPLS.len() {
                let imp = (s + round) % IMPLS.len(); // rotate order each round
                samples[imp].push(run(imp, c.calls));
            }
        }
        let macs = (c.m * c.k * c.n) as f64;
        for imp in 0..IMPLS.len() {
            let mn = samples[imp].iter().cloned().fold(f64::INFINITY, f64::min);
            println!(
                "RAW\t{threads}\t{}\t{}\t{}",
                c.name,
                IMPLS[imp],
                samples[imp]
                    .iter()
                    .map(|x| format!("{x:.0}"))
                    .collect::<Vec<_>>()
                    .join(",")
            );
            let med = median(&mut samples[imp]);
            println!(
                "  {:<34} min {:>9.0} ns  med {:>9.0} ns  {:>6.1} / {:>6.1} GMAC/s  err {:.1e}",
                IMPLS[imp],
                mn,
                med,
                macs / mn,
                macs / med,
                errs[imp]
            );
        }
    }
}

fn rayon_pool_threads() -> usize {
    rayon::current_num_threads()
}
