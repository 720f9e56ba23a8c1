//! Scalar functions behind one door.
//!
//! `exp`, `tanh` and `sigmoid` are the network's activations and run hundreds
//! of times per control step, so they are written here branch-free (Cephes'
//! single-precision polynomial, about 1 ulp; `tanh` absolute error below 1e-7),
//! which lets the compiler vectorise them over a layer. `sqrt`, `ln` and the
//! trigonometric functions come from libm, or from micromath's cheaper
//! approximations with the `fast-math` feature (for MCUs without an FPU budget).

#[cfg(not(feature = "fast-math"))]
#[allow(missing_docs)]
mod imp {
    #[inline(always)]
    pub fn sqrt(x: f32) -> f32 {
        // Both are IEEE correctly rounded, so host and MCU results agree bit for
        // bit; std's compiles to `vsqrtss`, libm's x86 path is a legacy-SSE
        // `sqrtss` that stalls vectorised AVX code around it.
        #[cfg(feature = "std")]
        {
            x.sqrt()
        }
        #[cfg(not(feature = "std"))]
        {
            libm::sqrtf(x)
        }
    }
    #[inline(always)]
    pub fn ln(x: f32) -> f32 {
        libm::logf(x)
    }
    #[inline(always)]
    pub fn sin(x: f32) -> f32 {
        libm::sinf(x)
    }
    #[inline(always)]
    pub fn cos(x: f32) -> f32 {
        libm::cosf(x)
    }
    #[inline(always)]
    pub fn atan2(y: f32, x: f32) -> f32 {
        libm::atan2f(y, x)
    }
}

#[cfg(feature = "fast-math")]
#[allow(missing_docs)]
mod imp {
    use micromath::F32Ext;
    #[inline(always)]
    pub fn sqrt(x: f32) -> f32 {
        x.sqrt()
    }
    #[inline(always)]
    pub fn ln(x: f32) -> f32 {
        x.ln()
    }
    #[inline(always)]
    pub fn sin(x: f32) -> f32 {
        x.sin()
    }
    #[inline(always)]
    pub fn cos(x: f32) -> f32 {
        x.cos()
    }
    #[inline(always)]
    pub fn atan2(y: f32, x: f32) -> f32 {
        y.atan2(x)
    }
}

pub use imp::{atan2, cos, ln, sin, sqrt};

/// `e^x`, branch-free: `x = n ln2 + r`, `|r| <= ln2 / 2`, degree-6 polynomial in
/// `r` (Cephes `expf`), times `2^n` built from the exponent bits. Inputs are
/// clamped to `[-87.3, 88.3]` (results stay normal and finite); NaN stays NaN.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding 1.5 * 2^23 rounds to the nearest integer in the low mantissa bits.
    const SHIFTER: f32 = 12_582_912.0;
    let xc = x.clamp(-87.3, 88.3);
    let t = xc * LOG2E + SHIFTER;
    let n = t - SHIFTER;
    let r = xc - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let poly = p * r * r + r + 1.0;
    let ni = (t.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let scale = f32::from_bits((ni.wrapping_add(127) as u32) << 23);
    let y = poly * scale;
    if x.is_nan() {
        x
    } else {
        y
    }
}

/// `tanh(x) = 1 - 2 / (e^{2x} + 1)`, branch-free, odd by construction.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 - 2.0 / (exp(2.0 * a) + 1.0);
    t.copysign(x)
}

/// `1 / sqrt(x)` for `x > 0`: the bit-level initial guess refined by three
/// Newton steps (relative error ~1e-7). Pure arithmetic: no libm call, which
/// on x86 would mix legacy-SSE `sqrtss` into AVX code and stall, and on an MCU
/// without a hardware square root would be a software routine.
#[inline(always)]
pub fn rsqrt(x: f32) -> f32 {
    let mut y = f32::from_bits(0x5f37_5a86u32.wrapping_sub(x.to_bits() >> 1));
    let h = 0.5 * x;
    y *= 1.5 - h * y * y;
    y *= 1.5 - h * y * y;
    y *= 1.5 - h * y * y;
    y
}

/// Logistic sigmoid `1 / (1 + e^-x)`; saturates cleanly (exp is clamped).
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// True when every element is finite (no NaN, no infinity).
#[inline(always)]
pub fn all_finite(xs: &[f32]) -> bool {
    xs.iter().all(|x| x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_tanh_sigmoid_match_libm() {
        let mut worst_exp = 0.0f32;
        let mut worst_tanh = 0.0f32;
        let mut x = -87.0f32;
        while x < 88.0 {
            let (e, want) = (exp(x), libm::expf(x));
            worst_exp = worst_exp.max(((e - want) / want).abs());
            x += 0.013;
        }
        let mut x = -12.0f32;
        while x < 12.0 {
            worst_tanh = worst_tanh.max((tanh(x) - libm::tanhf(x)).abs());
            let s = sigmoid(x);
            assert!(
                (s - 1.0 / (1.0 + libm::expf(-x))).abs() < 2e-7,
                "sigmoid({x})"
            );
            x += 0.0017;
        }
        assert!(worst_exp < 3e-7, "exp relative error {worst_exp}");
        let mut x = 1e-6f32;
        while x < 1e6 {
            let want = 1.0 / (x as f64).sqrt();
            let err = ((rsqrt(x) as f64 - want) / want).abs();
            assert!(err < 3e-7, "rsqrt({x}) relative error {err}");
            x *= 1.37;
        }
        assert!(worst_tanh < 2e-7, "tanh absolute error {worst_tanh}");
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(tanh(0.0), 0.0);
        assert!(exp(f32::NAN).is_nan() && tanh(f32::NAN).is_nan());
        assert!(exp(1000.0).is_finite() && exp(-1000.0) >= 0.0);
        assert_eq!(tanh(50.0), 1.0);
        assert_eq!(tanh(-50.0), -1.0);
        assert!((0.0..1e-30).contains(&sigmoid(-200.0)) && sigmoid(200.0) == 1.0);
    }
}
