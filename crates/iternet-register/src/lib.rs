//! # iternet-register — joint global and local registration of sparse views (paper §III-C)
//!
//! Views are added in order; each is aligned to the fused cloud of the views before it.
//!
//! - [`icp`]: one ICP loop shared by every method — correspondences are gated by
//!   `max_distance` (5 cm), the transform is re-solved each iteration and the loop stops when
//!   it no longer moves. Methods ([`Method`]): the paper's 7D matching (position, colour,
//!   label: `‖Δxyz‖² + w1‖Δrgb‖² + w2‖Δs‖²`, w1 = 0.1, w2 = 10) solved by Kabsch, the
//!   colour-only variant (no semantic term), and the standard point-to-point and
//!   point-to-plane ICP baselines. The 7D search is exact and fast through the per-label index
//!   of DESIGN §4.
//! - [`fusion`]: the local stage (per-label refinement from the global pose, with guards for
//!   small or degenerate subsets) and fusion by averaging overlapping same-label points.
//! - [`method`]: the named methods of the comparison ([`MethodSpec`]: the paper's method and
//!   its baselines) as pipeline settings.
//! - [`corrupt`]: the monocular-depth corruption model used by registration experiments.
//!
//! The crate knows nothing of networks or files: it works on in-memory [`PointCloud`]s
//! (datasets, ground truth and the experiment harness live in `iternet-experiments`).
//!
//! [`PointCloud`]: iternet_core::PointCloud
//!
//! ```
//! use iternet_core::{PointCloud, Pose};
//! use iternet_register::icp::{register, IcpConfig, Method};
//! use nalgebra::{Point3, Vector3};
//! // A labelled, coloured corner of a room and a copy moved by 2 cm.
//! let mut target = PointCloud::default();
//! for i in 0..30 { for j in 0..30 {
//!     let (a, b) = (i as f32 * 0.05, j as f32 * 0.05);
//!     target.push(Point3::new(a, b, 0.0), [200, 10, 10], 2);
//!     target.push(Point3::new(a, 0.0, b), [10, 200, 10], 1);
//!     target.push(Point3::new(0.0, a, b), [10, 10, 200], 1);
//! } }
//! let truth = Pose::translation(0.02, -0.01, 0.015);
//! let source = target.transformed(&truth.inverse());
//! let result = register(&source, &target, &Pose::identity(), &IcpConfig::default(), Method::SevenD).unwrap();
//! assert!((result.transformation.translation.vector - truth.translation.vector).norm() < 1e-3);
//! ```

pub mod corrupt;
pub mod features;
pub mod filter;
pub mod fusion;
pub mod global;
pub mod icp;
pub mod method;

pub use method::MethodSpec;

/// Errors of registration.
#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    /// Too few points or correspondences, or a degenerate configuration.
    #[error("cannot register: {0}")]
    Degenerate(String),
    /// A [`icp::Target`] prepared for one method was used with a method that needs more (the
    /// per-label index of 7D, the normals of point-to-plane).
    #[error(
        "the target was prepared for {} ICP and lacks what {} ICP needs; prepare it with \
         Target::new(cloud, method) for that method",
        prepared.name(),
        requested.name()
    )]
    TargetMethod {
        prepared: icp::Method,
        requested: icp::Method,
    },
}
