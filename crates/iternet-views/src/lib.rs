//! # iternet-views — placing sparse views from image features and predicted depth
//!
//! 3-D↔3-D registration of monocular depth fails because every view's depth has its own scale
//! error and warp (DESIGN §6b). This crate places the views by image geometry instead and
//! makes every view's depth consistent before fusion:
//!
//! - [`features`]: SIFT (`kornia-imgproc`) per photo at its own resolution; mutual nearest
//!   neighbours with Lowe's ratio test.
//! - [`twoview`]: per pair, PnP from each view's predicted depth (`kornia-3d`, AP3P + LM), the
//!   5-point essential matrix as the rotation check and the homography for degeneracy, with
//!   recorded acceptance rules.
//! - [`lines`], [`manhattan`]: each photo's Manhattan frame from the vanishing points of its
//!   line segments; for pairs too match-starved for full PnP, the rotation from two frames'
//!   candidates and the translation from two matches; rotation priors for the refinement.
//! - [`guided`]: guided matching for pairs still unverified — keypoints matched near where a
//!   pose hypothesis predicts them, the hypothesis kept when it explains clearly more matches
//!   than any other.
//! - [`graph`]: the view graph over all pairs and its maximum spanning tree (initial poses).
//! - [`refine`]: one joint refinement of all views — reprojection + robust depth residuals
//!   with a per-view depth scale and shift as unknowns (hand-written: kornia's bundle
//!   adjustment has one camera for all views and a depth scale but no shift).
//! - [`dense`]: dense patch correspondences between placed photos (corners tracked by ZNCC
//!   from the geometry's prediction) for a second pass of the refinement.
//! - [`place`]: the whole feature pipeline ([`place::place_views`]).
//! - [`stereo`]: multi-view stereo (plane sweep, ZNCC) on the placed views, with each view's
//!   corrected predicted depth as the prior; refines the depth that is fused.
//!
//! The crate reads no files; it works on in-memory photos, depth maps and intrinsics.
pub mod dense;
pub mod features;
pub mod graph;
pub mod guided;
pub mod lines;
pub mod manhattan;
pub mod place;
pub mod refine;
pub mod scene;
pub mod stereo;
pub mod twoview;
