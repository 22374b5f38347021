//! # iternet-synth — synthetic RGB-D + semantic dataset generator (DESIGN §3)
//!
//! The paper's first contribution, made procedural: rooms of seven types are laid out by rules
//! ([`layout`]), built from parametric boxes and prisms with procedural materials
//! ([`scene`], [`texture`]), and rendered by a path tracer with next-event estimation,
//! multiple importance sampling and Russian roulette over a binned-SAH BVH ([`bvh`],
//! [`render`]); the primary hit gives exact depth, NYU-40 labels, instance ids, normals and
//! albedo; an edge-avoiding à-trous wavelet filter denoises ([`denoise`]); 3–5 sparse views
//! per room are chosen by baseline and overlap ([`cameras`]); surfaces are sampled into the
//! ground-truth cloud ([`gt`]); [`generate`] writes everything in the `iternet-rgbd` format
//! with sharding and resumption; [`obj`] exports the mesh.
//!
//! It does not train or evaluate anything.
//!
//! ```
//! use iternet_synth::layout::{generate, RoomType};
//! use iternet_synth::render::{RenderScene, RenderSettings};
//! use iternet_synth::cameras::{choose_views, Baseline};
//! use iternet_core::Intrinsics;
//! let layout = generate(7, RoomType::Bedroom);
//! let scene = RenderScene::new(&layout.geometry);
//! let k = Intrinsics::from_horizontal_fov(32, 24, 60f64.to_radians());
//! let views = choose_views(&layout, &scene, &k, 3, Baseline::Wide, 7);
//! let out = scene.render(&k, &views.poses[0], &RenderSettings { spp: 2, max_depth: 3, seed: 1 });
//! assert!(out.depth.iter().all(|&d| d > 0.0)); // a closed room: every pixel sees a surface
//! ```

// Pixel/channel loops index several parallel buffers; explicit indices read best there.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

pub mod bench;
pub mod bvh;
pub mod cameras;
pub mod denoise;
pub mod generate;
pub mod gt;
pub mod layout;
pub mod obj;
pub mod render;
pub mod scene;
pub mod texture;

/// Errors of the generator.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// Settings that cannot produce a useful dataset, or a conflicting output directory.
    #[error("{0}")]
    Settings(String),
    #[error(transparent)]
    Io(#[from] iternet_core::CoreError),
}
