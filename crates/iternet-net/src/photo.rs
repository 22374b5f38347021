//! Camera effects of real phone photos, applied to rendered training images (issue #11: the
//! renders are clean, photos are not): exposure, white balance, vignetting, defocus or motion
//! blur, sensor noise and JPEG compression. Each effect is drawn independently with its own
//! probability from one seed, so an augmented batch is reproducible (and a resumed training
//! run equals an uninterrupted one).

use iternet_core::RgbImage;
use iternet_geometry::SplitMix64;

/// Probability that each effect is applied to a training image.
const P_EXPOSURE: f64 = 0.5;
const P_WHITE_BALANCE: f64 = 0.5;
const P_VIGNETTE: f64 = 0.3;
const P_BLUR: f64 = 0.3;
const P_NOISE: f64 = 0.5;
const P_JPEG: f64 = 0.3;

/// sRGB-like display gamma used to apply exposure and white balance in linear light.
const GAMMA: f32 = 2.2;

/// A standard normal draw (Box–Muller).
fn normal(rng: &mut SplitMix64) -> f32 {
    let u1 = rng.unit().max(1e-12);
    let u2 = rng.unit();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Random camera effects on `rgb`, reproducible from `rng`'s state.
pub fn camera_effects(rgb: &RgbImage, rng: &mut SplitMix64) -> RgbImage {
    let mut img: Vec<[f32; 3]> = rgb
        .data
        .iter()
        .map(|p| p.map(|c| c as f32 / 255.0))
        .collect();
    let (w, h) = rgb.size();
    // Exposure (±0.6 stops) and white balance (per-channel gains ±10 %) in linear light.
    let mut gains = [1f32; 3];
    if rng.unit() < P_EXPOSURE {
        let stops = (rng.unit() * 1.2 - 0.6) as f32;
        gains = gains.map(|g| g * stops.exp2());
    }
    if rng.unit() < P_WHITE_BALANCE {
        for g in &mut gains {
            *g *= 0.9 + 0.2 * rng.unit() as f32;
        }
    }
    if gains != [1.0; 3] {
        for p in &mut img {
            for (c, g) in p.iter_mut().zip(gains) {
                *c = ((c.powf(GAMMA) * g).min(1.0)).powf(1.0 / GAMMA);
            }
        }
    }
    if rng.unit() < P_VIGNETTE {
        let strength = 0.1 + 0.3 * rng.unit() as f32;
        vignette(&mut img, w, h, strength);
    }
    if rng.unit() < P_BLUR {
        img = if rng.unit() < 0.5 {
            let sigma = 0.4 + 0.6 * rng.unit() as f32;
            defocus(&img, w, h, sigma)
        } else {
            let length = 1.0 + 2.0 * rng.unit() as f32;
            let angle = (rng.unit() * std::f64::consts::PI) as f32;
            motion_blur(&img, w, h, length, angle)
        };
    }
    if rng.unit() < P_NOISE {
        // Shot + read noise: σ² = a·x + b², a few grey levels at mid-grey.
        let read = (1.0 + 3.0 * rng.unit() as f32) / 255.0;
        let shot = (0.5 + 2.0 * rng.unit() as f32) / 255.0;
        for p in &mut img {
            for c in p.iter_mut() {
                let sigma = (shot * *c + read * read).sqrt();
                *c += sigma * normal(rng);
            }
        }
    }
    let mut out = RgbImage::from_vec(
        w,
        h,
        img.iter()
            .map(|p| p.map(|c| (c * 255.0).round().clamp(0.0, 255.0) as u8))
            .collect(),
    )
    .expect("same size");
    if rng.unit() < P_JPEG {
        let quality = 50 + rng.below(46) as u8;
        out = jpeg_round_trip(&out, quality);
    }
    out
}

/// Darkens towards the corners: `1 − strength · r²`, with r = 1 at the corners.
pub fn vignette(img: &mut [[f32; 3]], w: usize, h: usize, strength: f32) {
    let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
    let r2max = (cx * cx + cy * cy).max(1e-6);
    for (i, p) in img.iter_mut().enumerate() {
        let (x, y) = ((i % w) as f32 - cx, (i / w) as f32 - cy);
        let f = 1.0 - strength * (x * x + y * y) / r2max;
        *p = p.map(|c| c * f);
    }
}

/// Convolution with a small kernel of `(dx, dy, weight)` taps (weights sum to 1), clamped at
/// the borders.
fn convolve(img: &[[f32; 3]], w: usize, h: usize, taps: &[(i64, i64, f32)]) -> Vec<[f32; 3]> {
    let mut out = vec![[0f32; 3]; img.len()];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let mut acc = [0f32; 3];
            for &(dx, dy, wt) in taps {
                let xx = (x + dx).clamp(0, w as i64 - 1) as usize;
                let yy = (y + dy).clamp(0, h as i64 - 1) as usize;
                let p = img[yy * w + xx];
                (0..3).for_each(|c| acc[c] += wt * p[c]);
            }
            out[y as usize * w + x as usize] = acc;
        }
    }
    out
}

/// Gaussian defocus of standard deviation `sigma` pixels.
pub fn defocus(img: &[[f32; 3]], w: usize, h: usize, sigma: f32) -> Vec<[f32; 3]> {
    let r = (2.0 * sigma).ceil() as i64;
    let mut taps = Vec::new();
    for dy in -r..=r {
        for dx in -r..=r {
            let d2 = (dx * dx + dy * dy) as f32;
            taps.push((dx, dy, (-d2 / (2.0 * sigma * sigma)).exp()));
        }
    }
    let total: f32 = taps.iter().map(|t| t.2).sum();
    taps.iter_mut().for_each(|t| t.2 /= total);
    convolve(img, w, h, &taps)
}

/// Motion blur: the mean along a segment of `length` pixels at `angle` radians.
pub fn motion_blur(img: &[[f32; 3]], w: usize, h: usize, length: f32, angle: f32) -> Vec<[f32; 3]> {
    let n = (length.ceil() as i64).max(1) * 2 + 1;
    let (s, c) = angle.sin_cos();
    let taps: Vec<(i64, i64, f32)> = (0..n)
        .map(|i| {
            let t = (i as f32 / (n - 1) as f32 - 0.5) * length;
            (
                (t * c).round() as i64,
                (t * s).round() as i64,
                1.0 / n as f32,
            )
        })
        .collect();
    convolve(img, w, h, &taps)
}

/// Encodes `img` as a JPEG of `quality` (1–100) and decodes it again.
pub fn jpeg_round_trip(img: &RgbImage, quality: u8) -> RgbImage {
    let (w, h) = img.size();
    let raw: Vec<u8> = img.data.iter().flatten().copied().collect();
    let mut bytes = Vec::new();
    let encoded = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality).encode(
        &raw,
        w as u32,
        h as u32,
        image::ExtendedColorType::Rgb8,
    );
    let decoded = encoded
        .ok()
        .and_then(|_| image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg).ok())
        .map(|d| d.to_rgb8());
    match decoded {
        Some(d) if d.width() as usize == w && d.height() as usize == h => {
            RgbImage::from_vec(w, h, d.pixels().map(|p| p.0).collect()).expect("same size")
        }
        // An encoder failure on an in-memory image would be a bug of the codec; the image
        // without compression is still a valid training sample.
        _ => img.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(w: usize, h: usize) -> RgbImage {
        RgbImage::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| {
                    let v = if ((i % w) / 4 + (i / w) / 4).is_multiple_of(2) {
                        200
                    } else {
                        60
                    };
                    [v, v, v]
                })
                .collect(),
        )
        .unwrap()
    }

    #[test]
    fn effects_are_reproducible_and_vary_with_the_seed() {
        let img = checker(32, 24);
        let a = camera_effects(&img, &mut SplitMix64::new(5));
        let b = camera_effects(&img, &mut SplitMix64::new(5));
        assert_eq!(a.data, b.data);
        let differs = (0..20).any(|s| camera_effects(&img, &mut SplitMix64::new(s)).data != a.data);
        assert!(differs);
        assert_eq!(a.size(), img.size());
    }

    #[test]
    fn vignette_darkens_corners_and_keeps_the_centre() {
        let mut img = vec![[0.5f32; 3]; 9 * 7];
        vignette(&mut img, 9, 7, 0.3);
        assert!((img[3 * 9 + 4][0] - 0.5).abs() < 1e-6);
        assert!((img[0][0] - 0.35).abs() < 1e-6);
    }

    #[test]
    fn blurs_keep_flat_regions_and_soften_edges() {
        let img = checker(16, 16);
        let f: Vec<[f32; 3]> = img.data.iter().map(|p| p.map(|c| c as f32)).collect();
        let flat = vec![[100f32; 3]; 64];
        for out in [
            defocus(&flat, 8, 8, 0.8),
            motion_blur(&flat, 8, 8, 3.0, 0.7),
        ] {
            assert!(out.iter().all(|p| (p[0] - 100.0).abs() < 1e-3));
        }
        let blurred = defocus(&f, 16, 16, 1.0);
        let range = |v: &[[f32; 3]]| {
            let (lo, hi) = v
                .iter()
                .fold((f32::MAX, f32::MIN), |a, p| (a.0.min(p[0]), a.1.max(p[0])));
            hi - lo
        };
        assert!(range(&blurred) < range(&f));
    }

    #[test]
    fn jpeg_round_trip_stays_close() {
        let img = checker(32, 32);
        let out = jpeg_round_trip(&img, 90);
        let err: f64 = img
            .data
            .iter()
            .zip(&out.data)
            .map(|(a, b)| (a[0] as f64 - b[0] as f64).abs())
            .sum::<f64>()
            / img.len() as f64;
        assert!(err > 0.0 && err < 12.0, "mean error {err}");
    }
}
