//! A corruption model for depth maps that imitates single-image (monocular) depth predictions,
//! for registration experiments before trained networks exist (issue #5):
//!
//! `D'(u, v) = s · D(u, v) · (1 + W(u, v)) · (1 + σ·n(u, v))`
//!
//! - `s` — a per-view global scale error, uniform in `[1 − scale, 1 + scale]` (monocular depth
//!   is only known up to an uncertain scale);
//! - `W` — a smooth low-frequency warp: the sum of three random plane waves with wavelengths of
//!   0.6–2 image widths, random orientations and phases, scaled so that `|W| ≤ warp`
//!   (predictions bend large surfaces);
//! - `n` — white Gaussian noise with relative standard deviation `σ = noise`.
//!
//! Defaults (scale 0.05, warp 0.04, noise 0.01) are in the range of the errors of the paper's
//! network on its own data (rel ≈ 0.14 includes far larger local errors). Deterministic for a
//! seed.

use iternet_core::DepthMap;
use iternet_core::image_buf::is_valid_depth;
use iternet_geometry::SplitMix64;

/// Strength of each corruption term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corruption {
    pub scale: f64,
    pub warp: f64,
    pub noise: f64,
}

impl Default for Corruption {
    fn default() -> Self {
        Corruption {
            scale: 0.05,
            warp: 0.04,
            noise: 0.01,
        }
    }
}

/// Corrupts `depth` (invalid pixels stay invalid).
pub fn corrupt_depth(depth: &DepthMap, c: &Corruption, seed: u64) -> DepthMap {
    let mut rng = SplitMix64::new(seed ^ 0xc0_44_u64.rotate_left(17));
    let s = 1.0 + c.scale * (2.0 * rng.unit() - 1.0);
    let (w, h) = (depth.width as f64, depth.height as f64);
    let waves: Vec<(f64, f64, f64)> = (0..3)
        .map(|_| {
            let theta = rng.unit() * std::f64::consts::TAU;
            let wavelength = w * (0.6 + 1.4 * rng.unit());
            let k = std::f64::consts::TAU / wavelength;
            (
                k * theta.cos(),
                k * theta.sin(),
                rng.unit() * std::f64::consts::TAU,
            )
        })
        .collect();
    let mut out = depth.clone();
    for v in 0..depth.height {
        for u in 0..depth.width {
            let i = v * depth.width + u;
            let d = depth.data[i];
            if !is_valid_depth(d) {
                continue;
            }
            let (x, y) = (u as f64 - w / 2.0, v as f64 - h / 2.0);
            let warp = c.warp / 3.0
                * waves
                    .iter()
                    .map(|(kx, ky, p)| (kx * x + ky * y + p).cos())
                    .sum::<f64>();
            // Box–Muller from two uniforms.
            let (u1, u2) = (rng.unit().max(1e-12), rng.unit());
            let n = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            out.data[i] = (s * d as f64 * (1.0 + warp) * (1.0 + c.noise * n)).max(1e-3) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corruption_is_bounded_smooth_and_deterministic() {
        let depth = DepthMap::filled(64, 48, 2.0);
        let c = Corruption {
            scale: 0.05,
            warp: 0.04,
            noise: 0.0,
        };
        let a = corrupt_depth(&depth, &c, 3);
        assert_eq!(a, corrupt_depth(&depth, &c, 3));
        assert_ne!(a, corrupt_depth(&depth, &c, 4));
        for &d in &a.data {
            let r = d as f64 / 2.0;
            assert!(
                (0.95 * 0.96 - 1e-6..=1.05 * 1.04 + 1e-6).contains(&r),
                "{r}"
            );
        }
        // Low frequency: neighbouring pixels differ by far less than the full range.
        let max_step = a
            .data
            .chunks(64)
            .flat_map(|row| row.windows(2).map(|p| (p[0] - p[1]).abs()))
            .fold(0.0, f32::max);
        assert!(max_step < 0.01, "{max_step}");
    }
}
