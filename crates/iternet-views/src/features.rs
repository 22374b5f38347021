//! Keypoints, descriptors and matches between photos (DESIGN §6b): SIFT from `kornia-imgproc`
//! on each photo at its own resolution (an upsampled first octave below
//! [`FeatureConfig::upsample_below_width`]; photos wider than [`FeatureConfig::max_width`]
//! shrunk to it), then mutual nearest neighbours with Lowe's ratio
//! test by one matrix product per pair (the descriptor distances as a GEMM).

use iternet_core::{LabelMap, RgbImage};
use kornia_imgproc::features::{
    DESCR_LEN, FirstOctave, SiftConfig, SiftWorkspace, sift_detect_and_compute,
};
use nalgebra::DMatrix;

/// Settings of feature extraction and matching.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureConfig {
    /// At most this many keypoints per photo (strongest first; 0 = all).
    pub max_features: usize,
    /// SIFT contrast threshold (OpenCV units); rendered and indoor photos need 0.01–0.02.
    pub contrast_threshold: f32,
    /// Photos narrower than this start SIFT from a 2× upsampled octave. 512: measured on the
    /// Redwood photos (640×480) with the bundled model's depth, the upsampled octave triples
    /// the keypoints but places the views worse (2.75° / 18.5 cm vs 0.18° / 5.1 cm off for a
    /// 3° / 10 cm motion) and costs 4× the time.
    pub upsample_below_width: usize,
    /// Photos wider than this are shrunk to it (area mean) for SIFT, the keypoints mapped back
    /// to the photo's pixels (the upsampling rule then applies to the shrunk photo; 0: never
    /// shrink): three 3200 px photos cost SIFT 9.3–10.0 s at their own size, 2.3–2.6 s at 1600.
    pub max_width: usize,
    /// Lowe's ratio (nearest / second nearest descriptor distance).
    pub ratio: f32,
    /// Keep only matches whose predicted labels agree (when both views have labels and both
    /// pixels are labelled).
    pub label_agreement: bool,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        FeatureConfig {
            max_features: 3000,
            contrast_threshold: 0.01,
            upsample_below_width: 512,
            max_width: 1600,
            ratio: 0.85,
            label_agreement: false,
        }
    }
}

/// SIFT keypoints of one photo: pixel positions (u = column, v = row, pixel centres at
/// integer coordinates) and L2-normalised 128-d descriptors, row-major.
#[derive(Debug, Clone, Default)]
pub struct Features {
    pub pixels: Vec<[f64; 2]>,
    pub descriptors: Vec<f32>,
}

impl Features {
    pub fn len(&self) -> usize {
        self.pixels.len()
    }
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }
}

/// Errors of feature extraction.
#[derive(Debug, thiserror::Error)]
pub enum FeatureError {
    #[error("SIFT: {0}")]
    Sift(String),
}

/// SIFT on the luminance of `rgb` (shrunk to [`FeatureConfig::max_width`] first when wider);
/// keypoints in `rgb`'s pixels.
pub fn extract(rgb: &RgbImage, cfg: &FeatureConfig) -> Result<Features, FeatureError> {
    let (w, h) = rgb.size();
    if let Some((small, back)) = rgb.shrunk_to_width(cfg.max_width) {
        let mut f = extract(&small, cfg)?;
        f.pixels.iter_mut().for_each(|p| *p = back(*p));
        return Ok(f);
    }
    let gray: Vec<f32> = rgb.data.iter().map(iternet_core::luma).collect();
    let sift = SiftConfig {
        n_features: cfg.max_features,
        contrast_threshold: cfg.contrast_threshold as f64,
        ..SiftConfig::default()
    };
    let upsample = w < cfg.upsample_below_width;
    let octave = if upsample {
        FirstOctave::Double
    } else {
        FirstOctave::Native
    };
    let mut ws = SiftWorkspace::new();
    let f = sift_detect_and_compute(&mut ws, &gray, w, h, &sift, octave, usize::MAX, false)
        .map_err(|e| FeatureError::Sift(format!("{e:?}")))?;
    // The doubled octave is a plain bilinear 2× resize, whose pixel grid sits 0.25 px off ours.
    let offset = if upsample { 0.25 } else { 0.0 };
    let mut pixels = Vec::with_capacity(f.keypoints.len());
    let mut descriptors = Vec::with_capacity(f.keypoints.len() * DESCR_LEN);
    for (i, kp) in f.keypoints.iter().enumerate() {
        let d = &f.descriptors[i * DESCR_LEN..(i + 1) * DESCR_LEN];
        // RootSIFT (Arandjelović & Zisserman 2012): L1-normalise, square root; unit L2 norm.
        let l1: f32 = d.iter().map(|v| v.abs()).sum::<f32>().max(1e-12);
        descriptors.extend(d.iter().map(|v| (v.abs() / l1).sqrt()));
        pixels.push([kp.x as f64 - offset, kp.y as f64 - offset]);
    }
    Ok(Features {
        pixels,
        descriptors,
    })
}

/// Squared distances of every descriptor pair (`a`'s keypoints in rows) by one matrix
/// product: unit descriptors, ‖x − y‖² = 2 − 2 x·y.
pub fn squared_distances(a: &Features, b: &Features) -> DMatrix<f32> {
    let ma = DMatrix::<f32>::from_row_slice(a.len(), DESCR_LEN, &a.descriptors);
    let mb = DMatrix::<f32>::from_row_slice(b.len(), DESCR_LEN, &b.descriptors);
    (ma * mb.transpose()).map(|d| (2.0 - 2.0 * d).max(0.0))
}

/// Mutual nearest neighbours passing the ratio test: pairs `(index in a, index in b)`.
pub fn match_features(
    a: &Features,
    b: &Features,
    labels: Option<(&LabelMap, &LabelMap)>,
    cfg: &FeatureConfig,
) -> Vec<(usize, usize)> {
    let (na, nb) = (a.len(), b.len());
    if na < 2 || nb < 2 {
        return Vec::new();
    }
    let dist = squared_distances(a, b);
    let mut best_a = vec![(usize::MAX, f32::MAX, f32::MAX); na];
    let mut best_b = vec![(usize::MAX, f32::MAX); nb];
    for (j, best_j) in best_b.iter_mut().enumerate() {
        let col = dist.column(j);
        for i in 0..na {
            let d = col[i];
            let e = &mut best_a[i];
            if d < e.1 {
                e.2 = e.1;
                e.1 = d;
                e.0 = j;
            } else if d < e.2 {
                e.2 = d;
            }
            if d < best_j.1 {
                *best_j = (i, d);
            }
        }
    }
    let r2 = cfg.ratio * cfg.ratio;
    let label_at = |l: &LabelMap, p: [f64; 2]| {
        let u = (p[0].round().max(0.0) as usize).min(l.width - 1);
        let v = (p[1].round().max(0.0) as usize).min(l.height - 1);
        *l.get(u, v)
    };
    best_a
        .iter()
        .enumerate()
        .filter_map(|(i, &(j, d1, d2))| {
            let mutual = j != usize::MAX && best_b[j].0 == i;
            (mutual && d1 < r2 * d2).then_some((i, j))
        })
        .filter(|&(i, j)| match (cfg.label_agreement, labels) {
            (true, Some((la, lb))) => {
                let (x, y) = (label_at(la, a.pixels[i]), label_at(lb, b.pixels[j]));
                x == 0 || y == 0 || x == y
            }
            _ => true,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn textured(w: usize, h: usize, shift: usize) -> RgbImage {
        // Deterministic blobs of varied size and brightness: plenty of SIFT extrema.
        let mut img = RgbImage::filled(w, h, [90, 90, 90]);
        let mut s = iternet_geometry::SplitMix64::new(3);
        for _ in 0..120 {
            let cx = (s.next_u64() % (w as u64 + 40)) as i64 - 20;
            let cy = (s.next_u64() % h as u64) as i64;
            let r = 3 + (s.next_u64() % 9) as i64;
            let c = (s.next_u64() % 255) as u8;
            for y in (cy - r).max(0)..(cy + r).min(h as i64) {
                for x in (cx - r).max(0)..(cx + r) {
                    let xs = x + shift as i64;
                    if (x - cx).pow(2) + (y - cy).pow(2) <= r * r && xs >= 0 && (xs as usize) < w {
                        *img.get_mut(xs as usize, y as usize) = [c, c / 2, 255 - c];
                    }
                }
            }
        }
        img
    }

    #[test]
    fn matches_a_shifted_photo_at_the_shift() {
        let cfg = FeatureConfig::default();
        let a = extract(&textured(320, 240, 0), &cfg).unwrap();
        let b = extract(&textured(320, 240, 7), &cfg).unwrap();
        assert!(a.len() > 100, "{} keypoints", a.len());
        let m = match_features(&a, &b, None, &cfg);
        assert!(m.len() > 50, "{} matches", m.len());
        let right = m
            .iter()
            .filter(|&&(i, j)| {
                let (p, q) = (a.pixels[i], b.pixels[j]);
                (q[0] - p[0] - 7.0).abs() < 0.5 && (q[1] - p[1]).abs() < 0.5
            })
            .count();
        assert!(
            right as f64 > 0.9 * m.len() as f64,
            "{right} of {}",
            m.len()
        );
    }

    #[test]
    fn a_large_photo_is_shrunk_and_its_keypoints_mapped_back() {
        // The same photo at 2× with SIFT capped at the original width: the keypoints land
        // at twice the original ones' positions.
        let small = textured(320, 240, 0);
        let big = small.resized(640, 480);
        let cfg = FeatureConfig {
            max_width: 320,
            upsample_below_width: 0,
            ..FeatureConfig::default()
        };
        let a = extract(&small, &cfg).unwrap();
        let b = extract(&big, &cfg).unwrap();
        assert!(
            b.len() > 100 && b.len().abs_diff(a.len()) * 10 < a.len(),
            "{} vs {}",
            b.len(),
            a.len()
        );
        // Each big keypoint's offset from the nearest small one mapped by the pixel-centre rule
        // (2p + 0.5; 2p would be 0.7 px off): small, and centred on zero.
        let offsets: Vec<[f64; 2]> = b
            .pixels
            .iter()
            .filter_map(|q| {
                a.pixels
                    .iter()
                    .map(|p| [q[0] - (2.0 * p[0] + 0.5), q[1] - (2.0 * p[1] + 0.5)])
                    .min_by(|x, y| x[0].hypot(x[1]).total_cmp(&y[0].hypot(y[1])))
            })
            .collect();
        let close: Vec<&[f64; 2]> = offsets.iter().filter(|o| o[0].hypot(o[1]) < 1.0).collect();
        let near = close.len();
        let mean = |c: usize| close.iter().map(|o| o[c]).sum::<f64>() / near.max(1) as f64;
        assert!(
            mean(0).abs() < 0.15 && mean(1).abs() < 0.15,
            "{} {}",
            mean(0),
            mean(1)
        );
        assert!(near * 10 > b.len() * 9, "{near} of {}", b.len());
    }
}
