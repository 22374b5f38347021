//! # iternet-core — shared types and file formats
//!
//! Every stage of the IterNet pipeline (generator → networks → registration → scene) exchanges
//! data through the types of this crate, in the conventions fixed by `../shared/DESIGN.md` §1–§2:
//! metres, OpenCV camera frame (x right, y down, z forward), planar z-depth, NYU-40 label ids,
//! `T_world_from_camera` poses, 16-bit millimetre depth PNGs, 8-bit label PNGs and PLY clouds.
//!
//! It owns:
//! - image containers ([`ImageBuf`], with [`RgbImage`], [`DepthMap`], [`LabelMap`]) and their
//!   PNG/JPEG/PNM readers and writers ([`io`]), including the depth encodings of the real
//!   datasets (NYU raw Kinect PGM, SUN RGB-D bit-rotated PNG, TUM ×5000, Redwood mm);
//! - the NYU-40 label set, its colours and the 40→13 grouping ([`labels`]);
//! - cameras: [`Intrinsics`], poses as `nalgebra::Isometry3<f64>`, `camera.json` and the
//!   `trajectory.log` format ([`camera`]);
//! - point clouds and PLY I/O ([`cloud`], [`ply`]);
//! - the `iternet-rgbd` dataset layout and the plain `rgb/ depth/ label/` layout ([`dataset`]);
//! - atomic output files ([`atomic`]): every writer writes a temporary file and renames it;
//!   stale temporaries of killed runs are recognised by their owner's process id;
//! - whole output directories ([`outdir`]): assembled aside, marked, replaced only if marked.
//!
//! It deliberately knows nothing of geometry algorithms, networks or metrics.
//!
//! ```
//! use iternet_core::{DepthMap, Intrinsics, labels};
//! let k = Intrinsics::from_horizontal_fov(320, 240, 60f64.to_radians());
//! assert!((k.fx - 277.128).abs() < 1e-3);
//! let depth = DepthMap::filled(320, 240, 2.5);
//! assert_eq!(depth.valid_count(), 320 * 240);
//! assert_eq!(labels::name(1), "wall");
//! assert_eq!(labels::to13(1), 12); // wall → 13-class "wall"
//! ```

pub mod atomic;
pub mod camera;
pub mod cloud;
pub mod dataset;
pub mod error;
pub mod image_buf;
pub mod io;
pub mod labels;
pub mod outdir;
pub mod ply;
pub mod reference;
pub mod viz;

pub use camera::{Intrinsics, Pose};
pub use cloud::PointCloud;
pub use error::{CoreError, Result};
pub use image_buf::{DepthMap, ImageBuf, LabelMap, RgbImage, is_valid_depth, luma};

/// The values at `ranks` (0-based, ascending order) of `values` sorted by [`f32::total_cmp`],
/// found by selection instead of a sort (`values` is reordered). The value at each rank is the
/// sorted slice's, ties and all: what `sorted[rank]` gives, in linear time — the colour
/// ranges of the depth pictures take two quantiles of 300 000 values per picture.
///
/// # Panics
/// When a rank is out of bounds or `ranks` is not ascending.
pub fn ranks<const N: usize>(values: &mut [f32], ranks: [usize; N]) -> [f32; N] {
    let mut out = [0f32; N];
    let mut start = 0;
    for (o, &r) in out.iter_mut().zip(&ranks) {
        assert!(r >= start, "ranks must ascend: {ranks:?}");
        // Everything before `start` is ≤ everything after it (an earlier selection).
        let (_, v, _) = values[start..].select_nth_unstable_by(r - start, f32::total_cmp);
        *o = *v;
        start = r;
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn ranks_are_those_of_the_sorted_values() {
        let mut state = 7u64;
        let values: Vec<f32> = (0..1001)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((state >> 40) % 97) as f32 * 0.5 // many ties
            })
            .collect();
        let mut sorted = values.clone();
        sorted.sort_by(f32::total_cmp);
        for ranks in [[0, 1000], [20, 980], [500, 500], [3, 4]] {
            let mut v = values.clone();
            assert_eq!(
                super::ranks(&mut v, ranks),
                ranks.map(|r| sorted[r]),
                "{ranks:?}"
            );
        }
        assert_eq!(super::ranks(&mut [3.0, 1.0, 2.0], [1]), [2.0]);
    }
}
