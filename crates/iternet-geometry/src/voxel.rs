//! Voxel-grid down-sampling: one point per occupied voxel with the mean position, mean
//! colour and normal, the majority label (ties → smallest id) and the first point's view.

use crate::GeometryError;
use iternet_core::PointCloud;
use nalgebra::{Point3, Vector3};
use std::collections::HashMap;

#[derive(Default)]
struct Cell {
    first: usize,
    n: u32,
    sum: Vector3<f64>,
    color: [u32; 3],
    normal: Vector3<f64>,
    labels: Vec<(u8, u32)>,
}

/// Down-samples `cloud` on a grid of cubic voxels of side `size` metres (> 0). Output points
/// are ordered by the first input point of each voxel, so the result is deterministic.
pub fn voxel_downsample(cloud: &PointCloud, size: f64) -> Result<PointCloud, GeometryError> {
    if !(size.is_finite() && size > 0.0) {
        return Err(GeometryError::Degenerate(format!(
            "voxel size must be a positive number of metres, got {size}"
        )));
    }
    let mut cells: HashMap<(i64, i64, i64), Cell> = HashMap::new();
    for (i, p) in cloud.points.iter().enumerate() {
        let key = (
            (p.x as f64 / size).floor() as i64,
            (p.y as f64 / size).floor() as i64,
            (p.z as f64 / size).floor() as i64,
        );
        let cell = cells.entry(key).or_insert_with(|| Cell {
            first: i,
            ..Cell::default()
        });
        cell.n += 1;
        cell.sum += p.coords.cast::<f64>();
        for k in 0..3 {
            cell.color[k] += cloud.colors[i][k] as u32;
        }
        if let Some(normals) = &cloud.normals {
            cell.normal += normals[i].cast::<f64>();
        }
        let l = cloud.labels[i];
        match cell.labels.iter_mut().find(|(id, _)| *id == l) {
            Some(entry) => entry.1 += 1,
            None => cell.labels.push((l, 1)),
        }
    }
    let mut cells: Vec<Cell> = cells.into_values().collect();
    cells.sort_by_key(|c| c.first);
    let mut out = PointCloud::with_capacity(cells.len());
    let mut normals = cloud
        .normals
        .as_ref()
        .map(|_| Vec::with_capacity(cells.len()));
    let mut views = cloud
        .views
        .as_ref()
        .map(|_| Vec::with_capacity(cells.len()));
    for c in &cells {
        let n = c.n as f64;
        let mean = c.sum / n;
        let label = c
            .labels
            .iter()
            .max_by(|a, b| a.1.cmp(&b.1).then(b.0.cmp(&a.0)))
            .map(|x| x.0)
            .unwrap_or(0);
        out.push(
            Point3::from(mean.cast::<f32>()),
            [
                (c.color[0] as f64 / n).round() as u8,
                (c.color[1] as f64 / n).round() as u8,
                (c.color[2] as f64 / n).round() as u8,
            ],
            label,
        );
        if let Some(v) = &mut normals {
            let nn = c.normal.try_normalize(1e-12).unwrap_or(Vector3::z());
            v.push(nn.cast::<f32>());
        }
        if let (Some(v), Some(src)) = (&mut views, &cloud.views) {
            v.push(src[c.first]);
        }
    }
    out.normals = normals;
    out.views = views;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn averages_and_majority_label() {
        let mut c = PointCloud::default();
        c.push(Point3::new(0.01, 0.01, 0.01), [0, 0, 0], 3);
        c.push(Point3::new(0.03, 0.03, 0.03), [100, 50, 10], 3);
        c.push(Point3::new(0.02, 0.02, 0.02), [200, 100, 20], 5);
        c.push(Point3::new(0.5, 0.5, 0.5), [9, 9, 9], 1);
        let d = voxel_downsample(&c, 0.1).unwrap();
        assert_eq!(d.len(), 2);
        assert!((d.points[0] - Point3::new(0.02, 0.02, 0.02)).norm() < 1e-6);
        assert_eq!(d.colors[0], [100, 50, 10]);
        assert_eq!(d.labels, vec![3, 1]);
        assert!(voxel_downsample(&c, 0.0).is_err());
    }
}
