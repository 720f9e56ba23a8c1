//! Random numbers for exploration and robot resets, over any `rand_core::Rng`.
//!
//! The default generator is xoshiro128++ (32-bit state words, cheap on an MCU);
//! any other `Rng` works. Sampling costs a fixed number of draws per call.

use rand_core::Rng;

/// The generator sfcomp uses by default (onboard and in the trainer).
pub type DefaultRng = rand_xoshiro::Xoshiro128PlusPlus;

/// A [`DefaultRng`] from a 64-bit seed (SplitMix64 expansion of the seed).
pub fn seeded(seed: u64) -> DefaultRng {
    rand_core::SeedableRng::seed_from_u64(seed)
}

/// The `index`-th of a family of unrelated streams under one `seed` (the
/// SplitMix64 finaliser of `(seed, index)`, so nearby seeds and indices give
/// unrelated streams): one per robot or per input row. `sfcomp act` and the
/// Python package draw row `i`'s exploration from `stream(seed, i)`.
pub fn stream(seed: u64, index: u64) -> DefaultRng {
    let mut z = seed ^ (index + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    seeded(z ^ (z >> 31))
}

/// Uniform sample in `[0, 1)` with 24 bits of resolution.
#[inline]
pub fn unit<R: Rng + ?Sized>(rng: &mut R) -> f32 {
    (rng.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Uniform sample in `[lo, hi)`.
#[inline]
pub fn uniform<R: Rng + ?Sized>(rng: &mut R, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * unit(rng)
}

/// Standard normal sample (Box–Muller, one of the pair; always two draws).
#[inline]
pub fn normal<R: Rng + ?Sized>(rng: &mut R) -> f32 {
    // u1 in (0, 1]: never ln(0).
    let u1 = 1.0 - unit(rng);
    let u2 = unit(rng);
    crate::math::sqrt(-2.0 * crate::math::ln(u1)) * crate::math::cos(core::f32::consts::TAU * u2)
}
