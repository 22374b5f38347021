//! Depth metrics (DESIGN §7). Each metric is computed per image over its valid pixels
//! (ground truth in (1e-3, 10) m and a finite, positive prediction), then averaged over
//! images — the protocol of Eigen et al. and of the paper's Tables I–III.

use crate::EvalError;
use crate::table;
use iternet_core::DepthMap;
use serde::{Deserialize, Serialize};

/// Region of the image that is evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Crop {
    #[default]
    None,
    /// The Eigen crop for NYUv2: rows 45..471, columns 41..601 of a 640×480 image (0-based,
    /// end-exclusive), scaled proportionally for other sizes.
    Eigen,
}

impl Crop {
    /// `(u0, u1, v0, v1)` end-exclusive bounds for an image of `w × h`.
    pub fn bounds(self, w: usize, h: usize) -> (usize, usize, usize, usize) {
        match self {
            Crop::None => (0, w, 0, h),
            Crop::Eigen => {
                let sx = w as f64 / 640.0;
                let sy = h as f64 / 480.0;
                (
                    (41.0 * sx).round() as usize,
                    (601.0 * sx).round() as usize,
                    (45.0 * sy).round() as usize,
                    (471.0 * sy).round() as usize,
                )
            }
        }
    }
}

/// Mean per-image depth metrics. δ values are fractions in [0, 1].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthMetrics {
    pub rel: f64,
    pub log10: f64,
    pub rms: f64,
    pub sq_rel: f64,
    pub rms_log: f64,
    pub silog: f64,
    pub delta1: f64,
    pub delta2: f64,
    pub delta3: f64,
    pub delta115_1: f64,
    pub delta115_2: f64,
    pub delta115_3: f64,
    /// Images that had at least one valid pixel.
    pub n_images: usize,
    /// Valid pixels over all images.
    pub n_pixels: usize,
}

const FIELDS: usize = 12;

impl DepthMetrics {
    fn from_array(a: [f64; FIELDS], n_images: usize, n_pixels: usize) -> Self {
        DepthMetrics {
            rel: a[0],
            log10: a[1],
            rms: a[2],
            sq_rel: a[3],
            rms_log: a[4],
            silog: a[5],
            delta1: a[6],
            delta2: a[7],
            delta3: a[8],
            delta115_1: a[9],
            delta115_2: a[10],
            delta115_3: a[11],
            n_images,
            n_pixels,
        }
    }

    /// Rows for [`table::render`] under [`DepthMetrics::HEADER`].
    pub fn row(&self, name: &str) -> Vec<String> {
        let f = |v: f64| format!("{v:.4}");
        vec![
            name.to_string(),
            f(self.rel),
            f(self.log10),
            f(self.rms),
            f(self.sq_rel),
            f(self.rms_log),
            format!("{:.2}", self.silog),
            f(self.delta1),
            f(self.delta2),
            f(self.delta3),
            f(self.delta115_1),
            f(self.delta115_2),
            f(self.delta115_3),
        ]
    }

    /// Column names of [`DepthMetrics::row`].
    pub const HEADER: [&'static str; 13] = [
        "",
        "rel",
        "log10",
        "rms",
        "sq_rel",
        "rms_log",
        "silog",
        "δ<1.25",
        "δ<1.25²",
        "δ<1.25³",
        "δ<1.15",
        "δ<1.15²",
        "δ<1.15³",
    ];

    /// A one-row text table.
    pub fn table(&self, name: &str) -> String {
        table::render(&Self::HEADER, &[self.row(name)])
    }
}

/// Whether a pixel pair is evaluated (DESIGN §7).
#[inline]
pub fn is_valid_pair(pred: f32, gt: f32) -> bool {
    gt > 1e-3 && gt < 10.0 && pred.is_finite() && pred > 0.0
}

/// `median(gt) / median(pred)` over the valid pixel pairs (DESIGN §7's validity rule): the
/// factor of the median scaling of monocular depth of unknown scale; `None` without a valid
/// pair.
pub fn median_scale(pred: &DepthMap, gt: &DepthMap) -> Option<f64> {
    if pred.size() != gt.size() {
        return None;
    }
    let (p, g): (Vec<f64>, Vec<f64>) = pred
        .data
        .iter()
        .zip(&gt.data)
        .filter(|(d, t)| is_valid_pair(**d, **t))
        .map(|(&d, &t)| (d as f64, t as f64))
        .unzip();
    Some(iternet_geometry::median(&g)? / iternet_geometry::median(&p)?)
}

/// Metrics of one image; `None` when it has no valid pixel.
pub fn image_metrics(
    pred: &DepthMap,
    gt: &DepthMap,
    crop: Crop,
) -> Result<Option<(DepthMetrics, usize)>, EvalError> {
    if pred.size() != gt.size() {
        return Err(EvalError::SizeMismatch(format!(
            "prediction is {}x{}, ground truth is {}x{}",
            pred.width, pred.height, gt.width, gt.height
        )));
    }
    let (u0, u1, v0, v1) = crop.bounds(gt.width, gt.height);
    let mut s = [0f64; FIELDS];
    let (mut sum_e, mut sum_e2) = (0f64, 0f64);
    let mut n = 0usize;
    for v in v0..v1 {
        for u in u0..u1 {
            let i = v * gt.width + u;
            let (d, t) = (pred.data[i], gt.data[i]);
            if !is_valid_pair(d, t) {
                continue;
            }
            let (d, t) = (d as f64, t as f64);
            n += 1;
            let diff = d - t;
            s[0] += diff.abs() / t;
            s[1] += (d.log10() - t.log10()).abs();
            s[2] += diff * diff;
            s[3] += diff * diff / t;
            let e = d.ln() - t.ln();
            s[4] += e * e;
            sum_e += e;
            sum_e2 += e * e;
            let ratio = (d / t).max(t / d);
            for (k, base) in [1.25f64, 1.15].iter().enumerate() {
                for p in 1..=3 {
                    if ratio < base.powi(p) {
                        s[6 + 3 * k + (p as usize - 1)] += 1.0;
                    }
                }
            }
        }
    }
    if n == 0 {
        return Ok(None);
    }
    let nf = n as f64;
    let mut m = s.map(|x| x / nf);
    m[2] = m[2].sqrt();
    m[4] = m[4].sqrt();
    let mean_e = sum_e / nf;
    m[5] = 100.0 * (sum_e2 / nf - mean_e * mean_e).max(0.0).sqrt();
    Ok(Some((DepthMetrics::from_array(m, 1, n), n)))
}

/// Accumulates per-image depth metrics over a set of images.
#[derive(Debug, Clone)]
pub struct DepthEvaluator {
    crop: Crop,
    sums: [f64; FIELDS],
    n_images: usize,
    n_pixels: usize,
    /// Images skipped because they had no valid pixel.
    pub skipped: usize,
}

impl DepthEvaluator {
    pub fn new(crop: Crop) -> Self {
        DepthEvaluator {
            crop,
            sums: [0.0; FIELDS],
            n_images: 0,
            n_pixels: 0,
            skipped: 0,
        }
    }

    /// Adds one image; returns its own metrics (`None` if it had no valid pixel).
    pub fn add(
        &mut self,
        pred: &DepthMap,
        gt: &DepthMap,
    ) -> Result<Option<DepthMetrics>, EvalError> {
        let Some((m, n)) = image_metrics(pred, gt, self.crop)? else {
            self.skipped += 1;
            return Ok(None);
        };
        let a = [
            m.rel,
            m.log10,
            m.rms,
            m.sq_rel,
            m.rms_log,
            m.silog,
            m.delta1,
            m.delta2,
            m.delta3,
            m.delta115_1,
            m.delta115_2,
            m.delta115_3,
        ];
        for (s, v) in self.sums.iter_mut().zip(a) {
            *s += v;
        }
        self.n_images += 1;
        self.n_pixels += n;
        Ok(Some(m))
    }

    /// The mean over images; an error when no image had a valid pixel.
    pub fn finish(&self) -> Result<DepthMetrics, EvalError> {
        if self.n_images == 0 {
            return Err(EvalError::Empty(
                "no image had a valid pixel (ground truth in (0.001, 10) m and a positive prediction)".into(),
            ));
        }
        let n = self.n_images as f64;
        Ok(DepthMetrics::from_array(
            self.sums.map(|s| s / n),
            self.n_images,
            self.n_pixels,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_scale_is_the_ratio_of_medians_over_valid_pairs() {
        let gt = DepthMap::from_vec(4, 1, vec![1.0, 2.0, 3.0, 0.0]).unwrap();
        // The invalid ground-truth pixel's huge prediction must not count.
        let pred = DepthMap::from_vec(4, 1, vec![0.5, 1.0, 1.5, 100.0]).unwrap();
        assert_eq!(median_scale(&pred, &gt), Some(2.0));
        let empty = DepthMap::from_vec(4, 1, vec![0.0; 4]).unwrap();
        assert_eq!(median_scale(&pred, &empty), None);
    }

    #[test]
    fn hand_computed_values_with_invalid_pixels() {
        // gt: 1, 2, 4, invalid (0), invalid (12 m); pred: 2, 2, 3, 5, 5 (+ one NaN prediction)
        let gt = DepthMap::from_vec(3, 2, vec![1.0, 2.0, 4.0, 0.0, 12.0, 3.0]).unwrap();
        let pred = DepthMap::from_vec(3, 2, vec![2.0, 2.0, 3.0, 5.0, 5.0, f32::NAN]).unwrap();
        let mut eval = DepthEvaluator::new(Crop::None);
        eval.add(&pred, &gt).unwrap();
        let m = eval.finish().unwrap();
        assert_eq!(m.n_pixels, 3);
        let close = |a: f64, b: f64| assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        close(m.rel, (1.0 + 0.0 + 0.25) / 3.0);
        close(m.log10, (2f64.log10() + 0.0 + (4f64 / 3.0).log10()) / 3.0);
        close(m.rms, ((1.0 + 0.0 + 1.0) / 3.0f64).sqrt());
        close(m.sq_rel, (1.0 + 0.0 + 0.25) / 3.0);
        let e = [2f64.ln(), 0.0, (0.75f64).ln()];
        close(
            m.rms_log,
            (e.iter().map(|x| x * x).sum::<f64>() / 3.0).sqrt(),
        );
        let mean = e.iter().sum::<f64>() / 3.0;
        close(
            m.silog,
            100.0 * (e.iter().map(|x| x * x).sum::<f64>() / 3.0 - mean * mean).sqrt(),
        );
        // ratios 2, 1, 4/3: δ<1.25 → 1/3; δ<1.5625 → 2/3; δ<1.953 → 2/3 (2 is not < 1.953)
        close(m.delta1, 1.0 / 3.0);
        close(m.delta2, 2.0 / 3.0);
        close(m.delta3, 2.0 / 3.0);
        // 1.15: 1.15, 1.3225, 1.520875 → 1/3, 2/3 (4/3 < 1.3225? no → 1/3), 2/3
        close(m.delta115_1, 1.0 / 3.0);
        close(m.delta115_2, 1.0 / 3.0);
        close(m.delta115_3, 2.0 / 3.0);
    }

    #[test]
    fn mean_is_over_images_and_empty_images_are_skipped() {
        let gt = DepthMap::filled(2, 2, 1.0);
        let mut eval = DepthEvaluator::new(Crop::None);
        eval.add(&DepthMap::filled(2, 2, 1.5), &gt).unwrap();
        eval.add(&DepthMap::filled(2, 2, 1.1), &gt).unwrap();
        eval.add(&DepthMap::filled(2, 2, 1.0), &DepthMap::filled(2, 2, 0.0))
            .unwrap();
        let m = eval.finish().unwrap();
        assert_eq!((m.n_images, eval.skipped), (2, 1));
        assert!((m.rel - 0.3).abs() < 1e-6);
        assert!(DepthEvaluator::new(Crop::None).finish().is_err());
        assert!(eval.add(&DepthMap::filled(3, 2, 1.0), &gt).is_err());
    }

    #[test]
    fn eigen_crop_bounds() {
        assert_eq!(Crop::Eigen.bounds(640, 480), (41, 601, 45, 471));
        assert_eq!(Crop::Eigen.bounds(320, 240), (21, 301, 23, 236));
    }
}
