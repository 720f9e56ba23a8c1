//! The learner's bridge to candle: borrowing a tensor's values without a copy,
//! making a tensor from a `Vec` without one, and the matrix product that
//! counts its multiply-adds.

use candle_core::{Device, Storage, Tensor};
use std::sync::atomic::{AtomicU64, Ordering};

/// Multiply-adds of the learner's products since the process started: the
/// work `sfcomp bench train` divides by the time (and by the CPU's peak) to
/// say how close to the hardware an update runs. Counted where the products
/// are made, so the figure cannot drift from the passes.
static MULTIPLY_ADDS: AtomicU64 = AtomicU64::new(0);

/// Adds `n` multiply-adds to [`multiply_adds`].
#[inline]
pub fn count_multiply_adds(n: usize) {
    MULTIPLY_ADDS.fetch_add(n as u64, Ordering::Relaxed);
}

/// Multiply-adds of the learner's matrix products (and of the input layer's
/// fused product) in this process so far, over every thread.
pub fn multiply_adds() -> u64 {
    MULTIPLY_ADDS.load(Ordering::Relaxed)
}

/// `a b` for `a` `[m, k]` and `b` `[k, n]` (candle's product), counting its
/// `m k n` multiply-adds.
///
/// # Errors
/// candle's (shapes that do not match, a tensor that is not 2-D).
pub fn matmul(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    let (m, k) = a.dims2()?;
    let (_, n) = b.dims2()?;
    count_multiply_adds(m * k * n);
    a.matmul(b)
}

/// Error of a kernel: a tensor that is not a contiguous f32 CPU tensor.
pub fn not_cpu(what: &str) -> candle_core::Error {
    candle_core::Error::Msg(format!(
        "learner kernel: `{what}` must be a contiguous f32 tensor on the CPU"
    ))
}

/// Runs `f` on the values of a contiguous f32 CPU tensor (no copy).
///
/// # Errors
/// If the tensor is not contiguous, not f32, or not on the CPU.
pub fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> candle_core::Result<R> {
    let (storage, layout) = t.storage_and_layout();
    let (a, b) = layout
        .contiguous_offsets()
        .ok_or_else(|| not_cpu("input"))?;
    match &*storage {
        Storage::Cpu(cpu) => {
            let s = cpu.as_slice::<f32>()?;
            Ok(f(&s[a..b]))
        }
        _ => Err(not_cpu("input")),
    }
}

/// Runs `f` on the values of two contiguous f32 CPU tensors (no copy).
///
/// # Errors
/// As [`with_f32`].
pub fn with_f32_2<R>(
    a: &Tensor,
    b: &Tensor,
    f: impl FnOnce(&[f32], &[f32]) -> R,
) -> candle_core::Result<R> {
    with_f32(a, |x| with_f32(b, |y| f(x, y)))?
}

/// The values of a tensor as a `Vec` (copy; any layout, any device).
///
/// # Errors
/// candle's, for a non-f32 tensor.
pub fn to_vec(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

/// A CPU tensor that takes ownership of `v` (no copy).
///
/// # Errors
/// If `v` does not have `dims`' number of elements.
pub fn tensor(v: Vec<f32>, dims: &[usize]) -> candle_core::Result<Tensor> {
    Tensor::from_vec(v, dims, &Device::Cpu)
}
