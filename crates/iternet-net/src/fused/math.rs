//! Vectorisable `exp`, `σ` and `tanh` for the fused kernels, and [`vectorised_kernel!`], which
//! compiles a kernel for AVX2 + FMA as well and runs that version where the CPU has them.

use std::sync::atomic::{AtomicBool, Ordering};

/// Set by tests to run the baseline versions of the kernels (see [`avx2_enabled`]).
static BASELINE_ONLY: AtomicBool = AtomicBool::new(false);

/// Whether the kernels of [`vectorised_kernel!`] run their AVX2 + FMA versions: the CPU has
/// both (detected once and cached by std) and tests have not asked for the baseline ones.
pub(crate) fn avx2_enabled() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        !BASELINE_ONLY.load(Ordering::Relaxed)
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Makes [`avx2_enabled`] false (`true`) or CPU-dependent again (`false`), for the tests that
/// compare the two versions of a kernel.
#[cfg(test)]
pub(crate) fn set_baseline_only(on: bool) {
    BASELINE_ONLY.store(on, Ordering::Relaxed);
}

/// Defines a kernel function whose body is compiled twice: for AVX2 + FMA, run where
/// [`avx2_enabled`], and for the build's baseline target (x86-64: SSE2, whose loops vectorise
/// 4 wide instead of 8). The body is an `#[inline(always)]` function called from a
/// `#[target_feature]` one, so it — and the `#[inline(always)]` helpers it calls — is
/// compiled with those features. (A closure handed to such a function is inlined only when
/// LLVM finds it small enough, and a kernel's closure usually is not: it then runs as
/// baseline code behind the feature check.) No reassociation and no contraction into FMAs
/// happen implicitly, so both versions give the same bits.
///
/// Arguments must be plain identifiers with types (no patterns, no `mut`).
macro_rules! vectorised_kernel {
    (
        $(#[$meta:meta])*
        $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block
    ) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn kernel($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn avx2($($arg: $ty),*) $(-> $ret)? {
                    kernel($($arg),*)
                }
                if $crate::fused::math::avx2_enabled() {
                    // SAFETY: the CPU has AVX2 and FMA (`avx2_enabled` checked).
                    return unsafe { avx2($($arg),*) };
                }
            }
            kernel($($arg),*)
        }
    };
}
pub(crate) use vectorised_kernel;

/// Independent f32 partial sums a reduction keeps (one AVX-512 or two AVX2 registers): the
/// loops below then vectorise without reassociating anything, so the result is the same on
/// every CPU — a single running sum would be one dependent add per value.
pub(crate) const LANES: usize = 16;
/// Values per block whose lane sums are carried into the f64 total (keeps the f32 partial sums
/// short enough to stay accurate over the millions of values of a channel).
pub(crate) const BLOCK: usize = 1024;

/// `Σ term(v)` over `xs`: [`LANES`] f32 partial sums per [`BLOCK`], blocks added in f64.
/// (`#[inline(always)]`: compiled into the kernels that call it, AVX2 included.)
#[inline(always)]
pub(crate) fn lane_sum(xs: &[f32], term: impl Fn(f32) -> f32) -> f64 {
    let mut total = 0f64;
    for block in xs.chunks(BLOCK) {
        let (chunks, rest) = block.as_chunks::<LANES>();
        let mut lanes = [0f32; LANES];
        for chunk in chunks {
            for l in 0..LANES {
                lanes[l] += term(chunk[l]);
            }
        }
        total += lanes.iter().map(|&l| l as f64).sum::<f64>();
        total += rest.iter().map(|&v| term(v) as f64).sum::<f64>();
    }
    total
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
