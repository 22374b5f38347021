//! Spatial indices (DESIGN §4).
//!
//! [`PointIndex`] wraps a kiddo k-d tree over 3D points. [`LabelIndex`] keeps one tree per
//! semantic label: with the registration's 7D metric
//! `‖Δxyz‖² + w1‖Δrgb‖² + w2‖Δs‖²` (w2 = 10) and a 5 cm gate, any pair with different labels
//! is at least √10 m apart, so the gated 7D nearest neighbour is exactly the best same-label
//! candidate within the gate by the 6D (position + colour) distance.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

/// A 3D k-d tree over a fixed set of points; items are indices into the original slice.
pub struct PointIndex {
    tree: Option<ImmutableKdTree<f32, 3>>,
    len: usize,
}

impl PointIndex {
    /// Builds the index (an empty slice gives an index that finds nothing).
    pub fn new(points: &[Point3<f32>]) -> Self {
        let coords: Vec<[f32; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = if coords.is_empty() {
            None
        } else {
            ImmutableKdTree::new_from_slice(&coords).ok()
        };
        PointIndex {
            tree,
            len: points.len(),
        }
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is indexed.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Nearest point: `(index, squared distance)`.
    pub fn nearest(&self, p: &Point3<f32>) -> Option<(usize, f32)> {
        let tree = self.tree.as_ref()?;
        let q = [p.x, p.y, p.z];
        let nn = tree
            .query(&q)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        Some((nn.item as usize, nn.distance))
    }

    /// All points within `radius`, unsorted: `(index, squared distance)`.
    pub fn within(&self, p: &Point3<f32>, radius: f32) -> Vec<(usize, f32)> {
        let Some(tree) = self.tree.as_ref() else {
            return Vec::new();
        };
        let q = [p.x, p.y, p.z];
        tree.query(&q)
            .within::<SquaredEuclidean<f32>>(radius * radius)
            .unsorted()
            .execute()
            .into_iter()
            .map(|r| (r.item as usize, r.distance))
            .collect()
    }

    /// The `k` nearest points, nearest first: `(index, squared distance)`.
    pub fn nearest_k(&self, p: &Point3<f32>, k: usize) -> Vec<(usize, f32)> {
        let (Some(tree), Some(k)) = (self.tree.as_ref(), std::num::NonZeroUsize::new(k)) else {
            return Vec::new();
        };
        let q = [p.x, p.y, p.z];
        tree.query(&q)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|r| (r.item as usize, r.distance))
            .collect()
    }

    /// The `k` nearest points within `radius`, nearest first: `(index, squared distance)`
    /// (fewer than `k` when fewer lie within `radius`). Cheaper than [`Self::nearest_k`] when
    /// the radius is small: the search prunes everything beyond it.
    pub fn nearest_k_within(&self, p: &Point3<f32>, k: usize, radius: f32) -> Vec<(usize, f32)> {
        let (Some(tree), Some(k)) = (self.tree.as_ref(), std::num::NonZeroUsize::new(k)) else {
            return Vec::new();
        };
        let q = [p.x, p.y, p.z];
        tree.query(&q)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .within(radius * radius)
            .execute()
            .into_iter()
            .map(|r| (r.item as usize, r.distance))
            .collect()
    }
}

/// One 3D index per label (DESIGN §4), for exact gated 7D correspondence search.
pub struct LabelIndex {
    /// `per_label[l]` indexes the points with label `l`; `members[l]` maps its items back to
    /// indices of the full cloud.
    per_label: Vec<Option<(PointIndex, Vec<usize>)>>,
}

/// A correspondence found by [`LabelIndex::best_match`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Index into the indexed cloud.
    pub index: usize,
    /// Squared 3D distance (m²).
    pub dist2_xyz: f32,
    /// Squared 6D distance `‖Δxyz‖² + w1 ‖Δrgb‖²` (rgb in [0, 1]).
    pub dist2_6d: f32,
}

impl LabelIndex {
    /// Indexes `points` by `labels` (same length).
    pub fn new(points: &[Point3<f32>], labels: &[u8]) -> Self {
        assert_eq!(
            points.len(),
            labels.len(),
            "points and labels differ in length"
        );
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); 256];
        for (i, &l) in labels.iter().enumerate() {
            members[l as usize].push(i);
        }
        let per_label = members
            .into_iter()
            .map(|m| {
                (!m.is_empty()).then(|| {
                    let pts: Vec<Point3<f32>> = m.iter().map(|&i| points[i]).collect();
                    (PointIndex::new(&pts), m)
                })
            })
            .collect();
        LabelIndex { per_label }
    }

    /// Points of label `label` within `radius` of `p`: `(index, squared distance)`.
    pub fn within(&self, label: u8, p: &Point3<f32>, radius: f32) -> Vec<(usize, f32)> {
        match &self.per_label[label as usize] {
            Some((index, members)) => index
                .within(p, radius)
                .into_iter()
                .map(|(i, d)| (members[i], d))
                .collect(),
            None => Vec::new(),
        }
    }

    /// Nearest point of label `label` to `p`: `(index, squared distance)`.
    pub fn nearest(&self, label: u8, p: &Point3<f32>) -> Option<(usize, f32)> {
        let (index, members) = self.per_label[label as usize].as_ref()?;
        index.nearest(p).map(|(i, d)| (members[i], d))
    }

    /// The same-label point within `radius` (3D) that minimises the 6D distance
    /// `‖Δxyz‖² + w1 ‖Δrgb‖²`; `colors` are those of the indexed cloud, rgb in 0..=255.
    ///
    /// Exact, and usually cheap: the 6D cost of a candidate is at least its squared 3D
    /// distance, so once the `k` nearest same-label points have been scored, any farther point
    /// can only win if the `k`-th distance is still below the best cost; only then are all
    /// points within `radius` enumerated.
    pub fn best_match(
        &self,
        label: u8,
        p: &Point3<f32>,
        color: [u8; 3],
        colors: &[[u8; 3]],
        w1: f32,
        radius: f32,
    ) -> Option<Match> {
        const K: usize = 8;
        let (index, members) = self.per_label[label as usize].as_ref()?;
        let score = |best: &mut Option<Match>, local: usize, d2: f32| {
            let gi = members[local];
            let c = colors[gi];
            let dc: f32 = (0..3)
                .map(|k| {
                    let d = (c[k] as f32 - color[k] as f32) / 255.0;
                    d * d
                })
                .sum();
            let d6 = d2 + w1 * dc;
            if best.is_none_or(|b| d6 < b.dist2_6d || (d6 == b.dist2_6d && gi < b.index)) {
                *best = Some(Match {
                    index: gi,
                    dist2_xyz: d2,
                    dist2_6d: d6,
                });
            }
        };
        let near = index.nearest_k_within(p, K, radius);
        let mut best = None;
        for &(i, d2) in &near {
            score(&mut best, i, d2);
        }
        let exhausted = near.len() < K;
        let settled =
            best.is_some_and(|b: Match| near.last().is_some_and(|&(_, d2)| d2 > b.dist2_6d));
        if exhausted || settled {
            return best;
        }
        let mut best = None;
        for (i, d2) in index.within(p, radius) {
            score(&mut best, i, d2);
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SplitMix64;

    fn random_points(n: usize, seed: u64) -> Vec<Point3<f32>> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|_| Point3::new(rng.unit() as f32, rng.unit() as f32, rng.unit() as f32))
            .collect()
    }

    #[test]
    fn queries_agree_with_brute_force() {
        let pts = random_points(2000, 1);
        let index = PointIndex::new(&pts);
        for q in random_points(50, 2) {
            let brute = pts
                .iter()
                .enumerate()
                .map(|(i, p)| (i, (p - q).norm_squared()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            let (i, d) = index.nearest(&q).unwrap();
            assert!((d - brute.1).abs() < 1e-6, "{i} vs {}", brute.0);
            let mut within: Vec<usize> = index.within(&q, 0.1).into_iter().map(|x| x.0).collect();
            within.sort();
            let expect: Vec<usize> = (0..pts.len())
                .filter(|&i| (pts[i] - q).norm() <= 0.1)
                .collect();
            assert_eq!(within, expect);
            let k = index.nearest_k(&q, 5);
            assert_eq!(k.len(), 5);
            assert!((k[0].1 - brute.1).abs() < 1e-6);
            // The radius-bounded k nearest: the k nearest, cut at the radius.
            for radius in [0.03, 0.06, 0.2] {
                let bounded = index.nearest_k_within(&q, 8, radius);
                let expect: Vec<(usize, f32)> = index
                    .nearest_k(&q, 8)
                    .into_iter()
                    .filter(|(_, d2)| *d2 <= radius * radius)
                    .collect();
                assert_eq!(bounded, expect, "radius {radius}");
            }
        }
        assert!(PointIndex::new(&[]).nearest(&Point3::origin()).is_none());
    }

    #[test]
    fn label_index_equals_gated_7d_brute_force() {
        let pts = random_points(3000, 3);
        let mut rng = SplitMix64::new(4);
        let labels: Vec<u8> = (0..pts.len()).map(|_| 1 + rng.below(3) as u8).collect();
        let colors: Vec<[u8; 3]> = (0..pts.len())
            .map(|_| {
                [
                    rng.below(256) as u8,
                    rng.below(256) as u8,
                    rng.below(256) as u8,
                ]
            })
            .collect();
        let index = LabelIndex::new(&pts, &labels);
        let (w1, w2, gate) = (0.1f32, 10.0f32, 0.05f32);
        for (qi, q) in random_points(300, 5).into_iter().enumerate() {
            let ql = 1 + (qi % 3) as u8;
            let qc = [
                rng.below(256) as u8,
                rng.below(256) as u8,
                rng.below(256) as u8,
            ];
            // Brute force over the full 7D metric with the 3D gate.
            let brute = (0..pts.len())
                .filter(|&i| (pts[i] - q).norm() <= gate)
                .map(|i| {
                    let dc: f32 = (0..3)
                        .map(|k| ((colors[i][k] as f32 - qc[k] as f32) / 255.0).powi(2))
                        .sum();
                    let ds = if labels[i] == ql { 0.0 } else { 1.0 };
                    (i, (pts[i] - q).norm_squared() + w1 * dc + w2 * ds)
                })
                .filter(|&(_, d)| d <= gate * gate + w1 * 3.0)
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
            let fast = index.best_match(ql, &q, qc, &colors, w1, gate);
            assert_eq!(brute.map(|b| b.0), fast.map(|m| m.index));
        }
    }
}
