//! Vectorisable `exp`, `σ` and `tanh` for the fused kernels, and [`vectorised`], which runs a
//! kernel compiled for AVX2 + FMA where the CPU has them.

/// Runs `kernel` compiled for AVX2 + FMA when the CPU has them, else as the build targets it
/// (baseline x86-64: SSE2, whose loops vectorise 4 wide instead of 8). `kernel` is inlined into a
/// function with those target features, so its loops (and the `#[inline(always)]` helpers it
/// calls) are compiled for them.
#[inline(always)]
pub(super) fn vectorised<R>(kernel: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        #[target_feature(enable = "avx2,fma")]
        fn with_avx2<R>(kernel: impl FnOnce() -> R) -> R {
            kernel()
        }
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        return unsafe { with_avx2(kernel) };
    }
    kernel()
}

/// `eˣ` for `x ≤ 0` (the log-softmax's shifted scores), to a few ulp: `x = n·ln 2 + r` with
/// |r| ≤ ½ ln 2 (Cody–Waite, ln 2 in two parts), `eʳ` as its degree-7 Taylor polynomial, `2ⁿ`
/// set in the exponent bits. Branch-free, so the class loops vectorise (libm's `expf` does
/// not); below e⁻⁸⁷ it gives 0, not a denormal.
#[inline(always)]
pub(super) fn exp_nonpositive(x: f32) -> f32 {
    const ROUND: f32 = 12_582_912.0; // 1.5·2²³: adding and subtracting it rounds to an integer
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.max(-87.0);
    let n = (x * std::f32::consts::LOG2_E + ROUND) - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.0 / 5040.0;
    for c in [
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p * r + c;
    }
    let e = p * f32::from_bits((((n as i32) + 127) as u32) << 23);
    if x <= -87.0 { 0.0 } else { e }
}

/// `σ(x)` from [`exp_nonpositive`] (of −|x|, so nothing overflows).
#[inline(always)]
pub(super) fn sigmoid(x: f32) -> f32 {
    let e = exp_nonpositive(-x.abs());
    let s = 1.0 / (1.0 + e);
    if x >= 0.0 { s } else { 1.0 - s }
}

/// `tanh(x)` from [`exp_nonpositive`]: `sign(x)·(1 − e^−2|x|) / (1 + e^−2|x|)`.
#[inline(always)]
pub(super) fn tanh(x: f32) -> f32 {
    let e = exp_nonpositive(-2.0 * x.abs());
    let t = (1.0 - e) / (1.0 + e);
    t.copysign(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigmoid_and_tanh_match_libm() {
        for i in -4000..=4000 {
            let x = i as f32 * 0.005;
            assert!(
                (sigmoid(x) - 1.0 / (1.0 + (-x).exp())).abs() < 1e-6,
                "σ({x})"
            );
            assert!((tanh(x) - x.tanh()).abs() < 1e-6, "tanh({x})");
        }
        assert_eq!(
            (sigmoid(200.0), sigmoid(-200.0), tanh(-50.0)),
            (1.0, 0.0, -1.0)
        );
    }

    #[test]
    fn exp_nonpositive_is_exp() {
        let mut worst = 0f64;
        for i in 0..200_000 {
            let x = -(i as f32) * 1e-3 * 0.5; // 0 … −100
            let (ours, libm) = (exp_nonpositive(x) as f64, (x as f64).exp());
            if libm > 1e-37 {
                worst = worst.max((ours - libm).abs() / libm);
            } else {
                assert!(ours < 1e-36, "e^{x} = {ours}");
            }
        }
        assert!(worst < 5e-7, "relative error {worst}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(f32::NEG_INFINITY), 0.0);
    }
}
