//! Which copy of the register tiles (`tiles.rs`) runs: chosen once, at run
//! time, from what the CPU has, so that one host binary is fast on a new CPU
//! and still runs on an old one. Builds without std (the firmware) have only
//! the portable copy.
//!
//! This is the crate's one module with `unsafe`: calling a function compiled
//! for instruction sets the build target does not guarantee. Each call is
//! guarded by the CPU's own report of those sets (see the SAFETY comments).
#![allow(unsafe_code)]

use super::kernel::{Arithmetic, Matrix};
use super::tiles;
use core::fmt;
use core::str::FromStr;
use core::sync::atomic::{AtomicU8, Ordering};

/// A copy of the matrix kernel, compiled for one instruction set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// The build target's own instructions (x86-64 baseline: SSE2). Always
    /// available; the only one without std.
    Portable,
    /// AVX2 (with FMA when the core's `fma` feature is on), 256-bit vectors.
    Avx2,
    /// AVX-512 F and VL with FMA, 512-bit vectors (core feature `fma` only).
    Avx512,
}

/// An unknown kernel name, or one this CPU or build cannot run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelError {
    /// Not one of [`Kernel::ALL`]'s names.
    Unknown,
    /// This CPU lacks its instructions, or the build has no copy of it.
    Unsupported(Kernel),
}

impl fmt::Display for KernelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Unknown => write!(
                f,
                "unknown matrix kernel (expected portable, avx2 or avx512)"
            ),
            Self::Unsupported(k) => write!(
                f,
                "matrix kernel `{}` is not available here (this CPU or build has {})",
                k.name(),
                Kernel::supported_names()
            ),
        }
    }
}

impl core::error::Error for KernelError {}

/// Bit `1 << k as u8` per supported kernel, plus [`DETECTED`].
static SUPPORTED: AtomicU8 = AtomicU8::new(0);
const DETECTED: u8 = 0x80;
/// `1 + k as u8` of the active kernel; 0 until chosen.
static ACTIVE: AtomicU8 = AtomicU8::new(0);

impl Kernel {
    /// Every kernel, slowest first.
    pub const ALL: [Kernel; 3] = [Kernel::Portable, Kernel::Avx2, Kernel::Avx512];

    /// The environment variable that picks a kernel for a process
    /// (`portable`, `avx2` or `avx512`), e.g. to compare paths on one machine.
    pub const ENV: &'static str = "SFCOMP_KERNEL";

    /// Its name, as [`FromStr`] reads it.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Portable => "portable",
            Self::Avx2 => "avx2",
            Self::Avx512 => "avx512",
        }
    }

    /// How this kernel multiplies and adds.
    pub fn arithmetic(self) -> Arithmetic {
        match self {
            #[cfg(all(feature = "std", target_arch = "x86_64"))]
            Self::Avx2 => tiles::avx2::ARITHMETIC,
            #[cfg(all(feature = "fma", target_arch = "x86_64"))]
            Self::Avx512 => tiles::avx512::ARITHMETIC,
            _ => tiles::portable::ARITHMETIC,
        }
    }

    /// Whether this CPU and build can run it (detected once).
    pub fn is_supported(self) -> bool {
        let mut bits = SUPPORTED.load(Ordering::Relaxed);
        if bits & DETECTED == 0 {
            bits = DETECTED | detect();
            SUPPORTED.store(bits, Ordering::Relaxed);
        }
        bits & (1 << self as u8) != 0
    }

    /// The fastest kernel this CPU and build can run.
    pub fn best() -> Kernel {
        Self::ALL
            .into_iter()
            .rev()
            .find(|k| k.is_supported())
            .unwrap_or(Kernel::Portable)
    }

    /// The kernel every [`Matrix::matmul_acc`] runs: set by [`Kernel::select`],
    /// else by [`Kernel::ENV`] when it names a supported kernel, else
    /// [`Kernel::best`]. Front ends check the variable with [`Kernel::from_env`]
    /// to report a bad value.
    pub fn active() -> Kernel {
        Self::from_index(active_code()).unwrap_or(Kernel::Portable)
    }

    /// Makes `self` the active kernel of this process.
    ///
    /// # Errors
    /// [`KernelError::Unsupported`] if this CPU or build cannot run it.
    pub fn select(self) -> Result<(), KernelError> {
        if !self.is_supported() {
            return Err(KernelError::Unsupported(self));
        }
        ACTIVE.store(1 + self as u8, Ordering::Relaxed);
        Ok(())
    }

    /// The kernel [`Kernel::ENV`] asks for: `Ok(None)` when it is unset or
    /// empty (and always without std).
    ///
    /// # Errors
    /// An unknown name, or a kernel this CPU or build cannot run.
    pub fn from_env() -> Result<Option<Kernel>, KernelError> {
        #[cfg(feature = "std")]
        {
            match std::env::var(Self::ENV) {
                Ok(v) if !v.trim().is_empty() => {
                    let k: Kernel = v.parse()?;
                    if k.is_supported() {
                        Ok(Some(k))
                    } else {
                        Err(KernelError::Unsupported(k))
                    }
                }
                _ => Ok(None),
            }
        }
        #[cfg(not(feature = "std"))]
        {
            Ok(None)
        }
    }

    fn from_index(i: u8) -> Option<Kernel> {
        Self::ALL.get(usize::from(i).checked_sub(1)?).copied()
    }

    /// The supported kernels' names, for messages.
    fn supported_names() -> SupportedNames {
        SupportedNames
    }
}

/// [`Kernel`]s this machine can run, comma-separated.
struct SupportedNames;

impl fmt::Display for SupportedNames {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut first = true;
        for k in Kernel::ALL.into_iter().filter(|k| k.is_supported()) {
            if !first {
                f.write_str(", ")?;
            }
            f.write_str(k.name())?;
            first = false;
        }
        Ok(())
    }
}

impl fmt::Display for Kernel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Kernel {
    type Err = KernelError;
    fn from_str(s: &str) -> Result<Self, KernelError> {
        let s = s.trim();
        Self::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or(KernelError::Unknown)
    }
}

/// The supported-kernel bits of this CPU and build.
fn detect() -> u8 {
    #[allow(unused_mut)]
    let mut bits = 1 << Kernel::Portable as u8;
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    {
        let fma = !cfg!(feature = "fma") || std::is_x86_feature_detected!("fma");
        if std::is_x86_feature_detected!("avx2") && fma {
            bits |= 1 << Kernel::Avx2 as u8;
        }
        #[cfg(feature = "fma")]
        if std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512vl")
            && std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma")
        {
            bits |= 1 << Kernel::Avx512 as u8;
        }
    }
    bits
}

/// `1 + k as u8` of the active kernel. [`ACTIVE`] only ever holds a kernel
/// that [`Kernel::is_supported`] (`init_active` and `select` check), which
/// is what lets the calls below trust it without asking the CPU again.
#[inline(always)]
fn active_code() -> u8 {
    match ACTIVE.load(Ordering::Relaxed) {
        0 => init_active(),
        code => code,
    }
}

#[cold]
fn init_active() -> u8 {
    let k = match Kernel::from_env() {
        Ok(Some(k)) => k,
        _ => Kernel::best(),
    };
    // A concurrent `select` wins over the default.
    let _ = ACTIVE.compare_exchange(0, 1 + k as u8, Ordering::Relaxed, Ordering::Relaxed);
    ACTIVE.load(Ordering::Relaxed)
}

#[cfg(all(feature = "std", target_arch = "x86_64"))]
const AVX2: u8 = 1 + Kernel::Avx2 as u8;
#[cfg(all(feature = "fma", target_arch = "x86_64"))]
const AVX512: u8 = 1 + Kernel::Avx512 as u8;

/// `y += W x` with `kernel`, or the portable copy where it is not supported.
#[inline]
pub(super) fn matmul_acc<const IN: usize>(
    kernel: Kernel,
    m: &Matrix<'_, IN>,
    x: &[[f32; IN]],
    y: &mut [f32],
) {
    let code = if kernel.is_supported() {
        1 + kernel as u8
    } else {
        0
    };
    matmul_acc_any(code, m, x, y);
}

/// `y += W x` with the active kernel.
#[inline]
pub(super) fn matmul_acc_active<const IN: usize>(
    m: &Matrix<'_, IN>,
    x: &[[f32; IN]],
    y: &mut [f32],
) {
    matmul_acc_any(active_code(), m, x, y);
}

/// In builds with debug assertions (the dev profile, which `cargo test`,
/// the scripts and the quickstart use): the products for the input widths
/// of the networks (observations and actions of every
/// [`Shape`](crate::Shape), the hidden layers), each compiled once, here. A
/// generic call of another crate then calls this copy instead of compiling
/// the register tiles of every instruction set for every width again;
/// without it, every crate that ran a network carried its own copies, a
/// quarter of the code the trainer generated. Release builds keep the tiles
/// inlined into the caller's network code, as before: out-of-line products
/// might cost a few percent per control step (docs/benchmarks.md, "Build
/// time: the products compiled once in the core"). Other widths compile
/// where they are used. The same functions run either way, so the bits are
/// the same.
macro_rules! compiled_here {
    ($($width:expr => $name:ident),* $(,)?) => {
        $(
            #[cfg(debug_assertions)]
            fn $name(code: u8, m: &Matrix<'_, { $width }>, x: &[[f32; $width]], y: &mut [f32]) {
                matmul_acc_code(code, m, x, y);
            }
        )*

        /// The widths [`matmul_acc_any`] hands to a copy compiled here.
        #[cfg(all(test, debug_assertions))]
        pub(super) const COMPILED_WIDTHS: &[usize] = &[$($width),*];

        /// `matmul_acc_code`, through the copy compiled here where there is
        /// one. One `if const .. else` chain, so that the generic copy is not
        /// reachable (hence not compiled) for such a width; `same_width`
        /// cannot fail inside its branch (IN is the width).
        #[cfg(debug_assertions)]
        #[inline(always)]
        fn matmul_acc_any<const IN: usize>(code: u8, m: &Matrix<'_, IN>, x: &[[f32; IN]], y: &mut [f32]) {
            $(
                if const { IN == $width } {
                    if let Some((m, x)) = same_width::<IN, { $width }>(m, x) {
                        $name(code, &m, x, y);
                    }
                } else
            )* {
                matmul_acc_code(code, m, x, y);
            }
        }
    };
}

/// `matmul_acc_code`, inlined into the caller (see `compiled_here!`).
#[cfg(not(debug_assertions))]
#[inline(always)]
fn matmul_acc_any<const IN: usize>(code: u8, m: &Matrix<'_, IN>, x: &[[f32; IN]], y: &mut [f32]) {
    matmul_acc_code(code, m, x, y);
}

compiled_here! {
    2 => matmul_acc_2,
    3 => matmul_acc_3,
    7 => matmul_acc_7,
    10 => matmul_acc_10,
    crate::arch::POLICY_HIDDEN => matmul_acc_policy_hidden,
    crate::arch::SF_HIDDEN => matmul_acc_sf_hidden,
}

/// `m` and `x` typed with width `N`, where `N` is `IN`.
#[cfg(debug_assertions)]
#[inline(always)]
fn same_width<'m, 'a, const IN: usize, const N: usize>(
    m: &Matrix<'a, IN>,
    x: &'m [[f32; IN]],
) -> Option<(Matrix<'a, N>, &'m [[f32; N]])> {
    if IN != N {
        return None;
    }
    let (rows, rest) = x.as_flattened().as_chunks::<N>();
    rest.is_empty().then_some((
        Matrix {
            bytes: m.bytes,
            stride: m.stride,
            col_offset: m.col_offset,
            out: m.out,
        },
        rows,
    ))
}

/// `code` is 0 or that of a supported kernel (see [`active_code`]).
#[inline(always)]
fn matmul_acc_code<const IN: usize>(code: u8, m: &Matrix<'_, IN>, x: &[[f32; IN]], y: &mut [f32]) {
    match code {
        #[cfg(all(feature = "fma", target_arch = "x86_64"))]
        // SAFETY: `avx512::matmul_acc` is compiled for avx512f, avx512vl, avx2
        // and fma; the code is that of a supported kernel, i.e. the running CPU
        // reported all four (`detect`).
        AVX512 => unsafe { tiles::avx512::matmul_acc(m, x, y) },
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        // SAFETY: `avx2::matmul_acc` is compiled for avx2 (and fma with the
        // `fma` feature); the running CPU reported those (`detect`).
        AVX2 => unsafe { tiles::avx2::matmul_acc(m, x, y) },
        _ => tiles::portable::matmul_acc(m, x, y),
    }
}

/// Runs `f` compiled for the active kernel's instruction set: `f` and what it
/// inlines (activations, LayerNorm rows, the product of Gaussians) get the
/// vector width of the matrix products, not only the products themselves.
#[inline(always)]
pub(crate) fn with_active_kernel<R>(f: impl FnOnce() -> R) -> R {
    match active_code() {
        #[cfg(all(feature = "fma", target_arch = "x86_64"))]
        // SAFETY: as in `matmul_acc_code`, for `avx512::run`.
        AVX512 => unsafe { tiles::avx512::run(f) },
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        // SAFETY: as in `matmul_acc_code`, for `avx2::run`.
        AVX2 => unsafe { tiles::avx2::run(f) },
        _ => f(),
    }
}

/// Runs `f` compiled for the active kernel's instruction set (AVX2 or AVX-512
/// on CPUs that have them), for host code outside the core with loops worth
/// vectorising (the trainer's row kernels). What `f` calls gets it only where
/// inlined: mark such helpers `#[inline(always)]`. Safe: `f` runs in a copy
/// compiled for instructions the CPU was checked to have.
#[inline(always)]
pub fn vectorised<R>(f: impl FnOnce() -> R) -> R {
    with_active_kernel(f)
}

/// A benchmark's yardstick: `rounds` rounds of independent fused multiply-add
/// chains (10 vector registers' worth, enough to keep two FMA units busy at
/// their latency), compiled for the active kernel like the products. Returns
/// the result (to keep it from being optimised away) and the multiply-adds
/// done; multiply-adds per second of this loop are the CPU's peak against
/// which `examples/compose_times` states each rule's share.
#[cfg(feature = "fma")]
pub fn fma_loop(rounds: u64, x: f32) -> (f32, u64) {
    #[inline(always)]
    fn chains<const L: usize>(rounds: u64, x: f32) -> (f32, u64) {
        let mut acc = [x; L];
        for _ in 0..rounds {
            for v in acc.iter_mut() {
                *v = v.mul_add(0.999, 1e-3);
            }
        }
        (acc.iter().sum(), rounds * L as u64)
    }
    match Kernel::active() {
        Kernel::Avx512 => with_active_kernel(
            #[inline(always)]
            || chains::<160>(rounds, x),
        ),
        Kernel::Avx2 => with_active_kernel(
            #[inline(always)]
            || chains::<80>(rounds, x),
        ),
        Kernel::Portable => chains::<40>(rounds, x),
    }
}

/// How the active kernel multiplies and adds: firmware builds, and everything
/// that claims to reproduce them bit for bit (firmware-sim, the QEMU parity
/// checks), have [`Arithmetic::Separate`].
pub fn arithmetic() -> Arithmetic {
    Kernel::active().arithmetic()
}
