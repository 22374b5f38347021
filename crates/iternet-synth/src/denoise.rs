//! Edge-avoiding à-trous wavelet denoising (Dammertz et al. 2010; the SVGF form of Schied et
//! al. 2017 without the temporal part), the modern form of the paper's wavelet denoising
//! (DESIGN §3).
//!
//! The radiance is demodulated by the primary albedo (directly seen emission is kept aside),
//! filtered with the 5×5 B3-spline kernel `[1/16, 1/4, 3/8, 1/4, 1/16]` whose taps are spread
//! `2^i` pixels apart in pass `i`, and re-modulated. Edge-stopping weights come from the
//! normal (`max(0, n·n')^σn`), depth (relative difference), albedo, instance id (a hard stop,
//! so label edges stay sharp) and luminance (scaled by the filtered per-pixel variance).

use crate::render::RenderOutput;

/// Denoiser settings.
#[derive(Debug, Clone, PartialEq)]
pub struct DenoiseSettings {
    pub passes: u32,
    pub sigma_normal: f32,
    /// Relative depth tolerance.
    pub sigma_depth: f32,
    pub sigma_albedo: f32,
    pub sigma_luminance: f32,
}

impl Default for DenoiseSettings {
    fn default() -> Self {
        DenoiseSettings {
            passes: 5,
            sigma_normal: 64.0,
            sigma_depth: 0.03,
            sigma_albedo: 0.1,
            sigma_luminance: 4.0,
        }
    }
}

const KERNEL: [f32; 5] = [1.0 / 16.0, 1.0 / 4.0, 3.0 / 8.0, 1.0 / 4.0, 1.0 / 16.0];

fn lum(c: &[f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// Returns the denoised radiance of a render.
pub fn denoise(r: &RenderOutput, s: &DenoiseSettings) -> Vec<[f32; 3]> {
    let (w, h) = (r.width, r.height);
    let n = w * h;
    // Demodulate: irradiance-like signal E = (L − Le) / albedo.
    let mut signal: Vec<[f32; 3]> = (0..n)
        .map(|i| {
            let mut e = [0f32; 3];
            for c in 0..3 {
                let a = r.mean_albedo[i][c].max(1e-3);
                e[c] = (r.radiance[i][c] - r.mean_emission[i][c]).max(0.0) / a;
            }
            e
        })
        .collect();
    // Variance of the demodulated luminance of the pixel mean.
    let mut variance: Vec<f32> = (0..n)
        .map(|i| {
            let a = lum(&r.mean_albedo[i]).max(1e-3);
            r.luminance_variance[i] / (a * a)
        })
        .collect();
    for pass in 0..s.passes {
        let step = 1usize << pass;
        let mut out = vec![[0f32; 3]; n];
        let mut out_var = vec![0f32; n];
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                if r.instance[i] == 0 || r.primary_emission[i] != [0.0; 3] {
                    out[i] = signal[i];
                    out_var[i] = variance[i];
                    continue;
                }
                let (ni, zi, ai, li) = (r.normal[i], r.depth[i], r.albedo[i], lum(&signal[i]));
                let sigma_l = s.sigma_luminance * variance[i].sqrt() + 1e-4;
                let mut acc = [0f32; 3];
                let mut acc_var = 0f32;
                let mut wsum = 0f32;
                for (dy, ky) in KERNEL.iter().enumerate() {
                    let vv = v as isize + (dy as isize - 2) * step as isize;
                    if vv < 0 || vv >= h as isize {
                        continue;
                    }
                    for (dx, kx) in KERNEL.iter().enumerate() {
                        let uu = u as isize + (dx as isize - 2) * step as isize;
                        if uu < 0 || uu >= w as isize {
                            continue;
                        }
                        let j = vv as usize * w + uu as usize;
                        if r.instance[j] != r.instance[i] || r.primary_emission[j] != [0.0; 3] {
                            continue;
                        }
                        let nj = r.normal[j];
                        let ndot = (ni[0] * nj[0] + ni[1] * nj[1] + ni[2] * nj[2]).max(0.0);
                        let wn = ndot.powf(s.sigma_normal);
                        let wz = (-(zi - r.depth[j]).abs()
                            / (s.sigma_depth * zi * step as f32 + 1e-6))
                            .exp();
                        let da: f32 = (0..3).map(|c| (ai[c] - r.albedo[j][c]).powi(2)).sum();
                        let wa = (-da / (s.sigma_albedo * s.sigma_albedo)).exp();
                        let wl = (-(li - lum(&signal[j])).abs() / sigma_l).exp();
                        let wgt = ky * kx * wn * wz * wa * wl;
                        for c in 0..3 {
                            acc[c] += wgt * signal[j][c];
                        }
                        acc_var += wgt * wgt * variance[j];
                        wsum += wgt;
                    }
                }
                if wsum > 0.0 {
                    out[i] = [acc[0] / wsum, acc[1] / wsum, acc[2] / wsum];
                    out_var[i] = acc_var / (wsum * wsum);
                } else {
                    out[i] = signal[i];
                    out_var[i] = variance[i];
                }
            }
        }
        signal = out;
        variance = out_var;
    }
    (0..n)
        .map(|i| {
            let mut c = [0f32; 3];
            for k in 0..3 {
                c[k] = r.mean_emission[i][k] + signal[i][k] * r.mean_albedo[i][k].max(1e-3);
            }
            if r.instance[i] == 0 { r.radiance[i] } else { c }
        })
        .collect()
}

/// Filmic tone mapping (ACES fit of Narkowicz 2015) of linear radiance × exposure, then the
/// sRGB transfer curve, to 8-bit.
pub fn tonemap(radiance: &[[f32; 3]], exposure: f32) -> Vec<[u8; 3]> {
    radiance
        .iter()
        .map(|c| {
            let mut o = [0u8; 3];
            for k in 0..3 {
                let x = (c[k] * exposure).max(0.0);
                let y = (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14);
                o[k] = (crate::texture::linear_to_srgb(y) * 255.0).round() as u8;
            }
            o
        })
        .collect()
}

/// Exposure that maps the log-average luminance of `radiance` to middle grey (0.18).
pub fn auto_exposure(radiance: &[[f32; 3]]) -> f32 {
    let n = radiance.len().max(1) as f64;
    let log_mean = radiance
        .iter()
        .map(|c| ((lum(c) as f64) + 1e-4).ln())
        .sum::<f64>()
        / n;
    (0.18 / log_mean.exp()) as f32
}
