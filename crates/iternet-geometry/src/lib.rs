//! # iternet-geometry — geometry of RGB-D views
//!
//! The geometric building blocks every later stage uses (DESIGN §4):
//! - [`backproject`]: depth + colour + labels → camera-frame [`PointCloud`]
//!   (`X = (u − cx) Z / fx`, `Y = (v − cy) Z / fy`);
//! - [`hha`]: the HHA encoding (disparity, height, angle to gravity) of Gupta et al. 2014,
//!   with the gravity estimate that also gives each view's "up" and floor height;
//! - [`voxel`]: voxel-grid down-sampling (mean position and colour, majority label);
//! - [`normals`]: k-NN PCA normals oriented towards a viewpoint;
//! - [`rigid`]: weighted Kabsch / Umeyama fits by SVD with the reflection fix;
//! - [`spatial`]: 3D k-d tree queries and the per-label index that makes the 7D
//!   correspondence search of the registration exact and fast;
//! - [`plane`]: RANSAC + least-squares plane fitting.
//!
//! It knows nothing of networks, file formats beyond `iternet-core` types, or metrics.
//!
//! ```
//! use iternet_core::{DepthMap, Intrinsics};
//! use iternet_geometry::backproject::backproject;
//! let k = Intrinsics::from_horizontal_fov(4, 3, 1.0);
//! let cloud = backproject(&DepthMap::filled(4, 3, 2.0), &k, None, None).unwrap();
//! assert_eq!(cloud.len(), 12);
//! assert!(cloud.points.iter().all(|p| (p.z - 2.0).abs() < 1e-6));
//! ```

pub mod backproject;
pub mod hha;
pub mod normals;
pub mod plane;
pub mod rigid;
pub mod spatial;
pub mod voxel;

pub use iternet_core::PointCloud;

/// The median (upper median for an even count) of `v`; `None` when empty.
pub fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// Errors of geometric computations.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    /// Inputs that must agree in size do not.
    #[error("size mismatch: {0}")]
    SizeMismatch(String),
    /// The input is empty or too degenerate for the computation (too few points, all
    /// collinear, no valid depth, ...).
    #[error("degenerate input: {0}")]
    Degenerate(String),
}

/// A small deterministic random generator (SplitMix64) for RANSAC, so that results are
/// reproducible from a seed without a global RNG.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform integer in `0..n` (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }
    /// Uniform float in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}
