//! Coloured, labelled point clouds (DESIGN §1): the unit of exchange between back-projection,
//! registration, fusion and evaluation.

use crate::camera::Pose;
use nalgebra::{Point3, Vector3};

/// A point cloud with per-point colour and NYU-40 label, and optional normals and view ids.
/// All per-point vectors have the same length (checked by [`PointCloud::check`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub points: Vec<Point3<f32>>,
    pub colors: Vec<[u8; 3]>,
    pub labels: Vec<u8>,
    pub normals: Option<Vec<Vector3<f32>>>,
    pub views: Option<Vec<u8>>,
}

impl PointCloud {
    /// An empty cloud with room for `n` points.
    pub fn with_capacity(n: usize) -> Self {
        PointCloud {
            points: Vec::with_capacity(n),
            colors: Vec::with_capacity(n),
            labels: Vec::with_capacity(n),
            normals: None,
            views: None,
        }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the cloud has no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Appends a point (normals and views, if present, must be pushed by the caller).
    pub fn push(&mut self, p: Point3<f32>, color: [u8; 3], label: u8) {
        self.points.push(p);
        self.colors.push(color);
        self.labels.push(label);
    }

    /// Checks that every per-point vector has the same length and every coordinate is finite.
    pub fn check(&self) -> Result<(), String> {
        let n = self.points.len();
        if self.colors.len() != n || self.labels.len() != n {
            return Err(format!(
                "cloud has {n} points but {} colours and {} labels",
                self.colors.len(),
                self.labels.len()
            ));
        }
        if self.normals.as_ref().is_some_and(|v| v.len() != n) {
            return Err("normals length differs from point count".into());
        }
        if self.views.as_ref().is_some_and(|v| v.len() != n) {
            return Err("view ids length differs from point count".into());
        }
        if let Some(i) = self
            .points
            .iter()
            .position(|p| !p.coords.iter().all(|c| c.is_finite()))
        {
            return Err(format!("point {i} has a non-finite coordinate"));
        }
        Ok(())
    }

    /// Applies a rigid transform to points (and normals) in place.
    pub fn transform(&mut self, pose: &Pose) {
        let m = pose.to_homogeneous().cast::<f32>();
        let r = m.fixed_view::<3, 3>(0, 0).into_owned();
        let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
        for p in &mut self.points {
            *p = Point3::from(r * p.coords + t);
        }
        if let Some(normals) = &mut self.normals {
            for n in normals {
                *n = r * *n;
            }
        }
    }

    /// A transformed copy.
    pub fn transformed(&self, pose: &Pose) -> Self {
        let mut c = self.clone();
        c.transform(pose);
        c
    }

    /// Keeps the points at `indices` (in that order).
    pub fn select(&self, indices: &[usize]) -> Self {
        PointCloud {
            points: indices.iter().map(|&i| self.points[i]).collect(),
            colors: indices.iter().map(|&i| self.colors[i]).collect(),
            labels: indices.iter().map(|&i| self.labels[i]).collect(),
            normals: self
                .normals
                .as_ref()
                .map(|v| indices.iter().map(|&i| v[i]).collect()),
            views: self
                .views
                .as_ref()
                .map(|v| indices.iter().map(|&i| v[i]).collect()),
        }
    }

    /// Appends `other`. Optional attributes survive only if both clouds have them (an empty
    /// `self` adopts `other`'s).
    pub fn append(&mut self, other: &PointCloud) {
        let was_empty = self.is_empty();
        let n = self.len();
        self.points.extend_from_slice(&other.points);
        self.colors.extend_from_slice(&other.colors);
        self.labels.extend_from_slice(&other.labels);
        self.normals = match (self.normals.take(), &other.normals) {
            (Some(mut a), Some(b)) => {
                a.extend_from_slice(b);
                Some(a)
            }
            (None, Some(b)) if was_empty && n == 0 => Some(b.clone()),
            _ => None,
        };
        self.views = match (self.views.take(), &other.views) {
            (Some(mut a), Some(b)) => {
                a.extend_from_slice(b);
                Some(a)
            }
            (None, Some(b)) if was_empty && n == 0 => Some(b.clone()),
            _ => None,
        };
    }

    /// Sets every point's view id.
    pub fn set_view(&mut self, view: u8) {
        self.views = Some(vec![view; self.len()]);
    }

    /// Axis-aligned bounds `(min, max)`; `None` for an empty cloud.
    pub fn bounds(&self) -> Option<(Point3<f32>, Point3<f32>)> {
        let first = *self.points.first()?;
        Some(
            self.points
                .iter()
                .fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))),
        )
    }

    /// Histogram of labels (index = NYU-40 id).
    pub fn label_histogram(&self) -> [usize; 256] {
        let mut h = [0usize; 256];
        for &l in &self.labels {
            h[l as usize] += 1;
        }
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn append_and_select_keep_attributes_aligned() {
        let mut a = PointCloud::default();
        let mut b = PointCloud::default();
        b.push(Point3::new(1.0, 2.0, 3.0), [1, 2, 3], 4);
        b.push(Point3::new(4.0, 5.0, 6.0), [4, 5, 6], 7);
        b.set_view(2);
        a.append(&b);
        assert_eq!(a.views.as_deref(), Some(&[2u8, 2][..]));
        let s = a.select(&[1]);
        assert_eq!(s.labels, vec![7]);
        assert_eq!(s.colors, vec![[4, 5, 6]]);
        assert!(s.check().is_ok());
        let (lo, hi) = a.bounds().unwrap();
        assert_eq!(lo, Point3::new(1.0, 2.0, 3.0));
        assert_eq!(hi, Point3::new(4.0, 5.0, 6.0));
    }
}
