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
