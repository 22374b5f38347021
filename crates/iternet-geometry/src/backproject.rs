//! Back-projection of a depth map to a camera-frame point cloud (DESIGN §4):
//! `X = (u − cx) Z / fx`, `Y = (v − cy) Z / fy`, `Z = depth(u, v)`.

use crate::GeometryError;
use iternet_core::image_buf::is_valid_depth;
use iternet_core::{DepthMap, Intrinsics, LabelMap, PointCloud, RgbImage};
use nalgebra::Point3;

/// Back-projects every valid pixel (finite, > 0) of `depth` into the camera frame, carrying
/// the pixel's colour (grey without `rgb`) and label (void without `labels`). Points appear in
/// row-major pixel order.
pub fn backproject(
    depth: &DepthMap,
    k: &Intrinsics,
    rgb: Option<&RgbImage>,
    labels: Option<&LabelMap>,
) -> Result<PointCloud, GeometryError> {
    Ok(backproject_with_pixels(depth, k, rgb, labels)?.0)
}

/// As [`backproject`], also returning the pixel index `v * width + u` of each point.
pub fn backproject_with_pixels(
    depth: &DepthMap,
    k: &Intrinsics,
    rgb: Option<&RgbImage>,
    labels: Option<&LabelMap>,
) -> Result<(PointCloud, Vec<usize>), GeometryError> {
    let size = depth.size();
    if let Some(img) = rgb.filter(|i| i.size() != size) {
        return Err(GeometryError::SizeMismatch(format!(
            "colour image is {}x{}, depth map is {}x{}",
            img.width, img.height, size.0, size.1
        )));
    }
    if let Some(l) = labels.filter(|l| l.size() != size) {
        return Err(GeometryError::SizeMismatch(format!(
            "label map is {}x{}, depth map is {}x{}",
            l.width, l.height, size.0, size.1
        )));
    }
    if (k.width, k.height) != size {
        return Err(GeometryError::SizeMismatch(format!(
            "intrinsics are for {}x{}, depth map is {}x{}",
            k.width, k.height, size.0, size.1
        )));
    }
    let n_valid = depth.valid_count();
    let mut cloud = PointCloud::with_capacity(n_valid);
    let mut pixels = Vec::with_capacity(n_valid);
    for v in 0..depth.height {
        for u in 0..depth.width {
            let i = v * depth.width + u;
            let z = depth.data[i];
            if !is_valid_depth(z) {
                continue;
            }
            let p = k.backproject(u as f64, v as f64, z as f64);
            cloud.push(
                Point3::new(p[0] as f32, p[1] as f32, p[2] as f32),
                rgb.map_or([128, 128, 128], |img| img.data[i]),
                labels.map_or(0, |l| l.data[i]),
            );
            pixels.push(i);
        }
    }
    Ok((cloud, pixels))
}

/// Removes flying pixels: a valid pixel whose depth differs from a valid 4-neighbour by more
/// than `relative` × its depth lies on a depth discontinuity, where sensors and networks
/// interpolate between foreground and background; it is set invalid.
pub fn remove_flying_pixels(depth: &DepthMap, relative: f32) -> DepthMap {
    let (w, h) = depth.size();
    let mut out = depth.clone();
    for v in 0..h {
        for u in 0..w {
            let z = *depth.get(u, v);
            if !is_valid_depth(z) {
                continue;
            }
            let jump = [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|(du, dv)| {
                    let (uu, vv) = (u as i64 + du, v as i64 + dv);
                    if uu < 0 || vv < 0 || uu >= w as i64 || vv >= h as i64 {
                        return false;
                    }
                    let zn = *depth.get(uu as usize, vv as usize);
                    is_valid_depth(zn) && (zn - z).abs() > relative * z
                });
            if jump {
                *out.get_mut(u, v) = 0.0;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use iternet_core::ImageBuf;

    #[test]
    fn pixels_project_back_to_themselves() {
        let k = Intrinsics::parse("100,110,3.5,2.5", 8, 6).unwrap();
        let mut depth = DepthMap::filled(8, 6, 1.5);
        depth.data[3] = 0.0;
        depth.data[4] = f32::NAN;
        let labels = ImageBuf::filled(8, 6, 7u8);
        let (cloud, pix) = backproject_with_pixels(&depth, &k, None, Some(&labels)).unwrap();
        assert_eq!(cloud.len(), 46);
        for (p, &i) in cloud.points.iter().zip(&pix) {
            let q = k.project([p.x as f64, p.y as f64, p.z as f64]).unwrap();
            assert!((q[0] - (i % 8) as f64).abs() < 1e-5 && (q[1] - (i / 8) as f64).abs() < 1e-5);
        }
        assert!(cloud.labels.iter().all(|&l| l == 7));
        let mut step = DepthMap::filled(8, 6, 1.0);
        for v in 0..6 {
            for u in 4..8 {
                *step.get_mut(u, v) = 3.0;
            }
        }
        let cleaned = remove_flying_pixels(&step, 0.05);
        assert_eq!(
            cleaned.valid_count(),
            48 - 12,
            "both sides of the edge are dropped"
        );
        let bad = ImageBuf::filled(4, 6, [0u8; 3]);
        assert!(backproject(&depth, &k, Some(&bad), None).is_err());
    }
}
