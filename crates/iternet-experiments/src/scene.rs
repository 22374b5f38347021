//! Loading a dataset scene's views with the depth and labels an experiment asks for.
//!
//! The rule for labels: they come from where the depth comes from — the dataset's labels for
//! ground-truth and corrupted depth, the predicted label maps `DIR/<scene>/<view>_labels.png`
//! for predicted depth `pred:DIR` — unless a [`LabelSource`] is chosen explicitly
//! ([`LabelSource::resolve`]). A predicted label map that is missing is an error naming the
//! file, never a silent fall-back to ground truth.

use iternet_views::place::ViewImage;
use std::path::{Path, PathBuf};

use iternet_core::dataset::{Dataset, Frame, FrameRef};
use iternet_core::io::{self, DepthEncoding};
use iternet_core::ply::read_ply_requiring;
use iternet_core::{DepthMap, LabelMap, PointCloud, Pose, RgbImage};
use iternet_geometry::backproject::backproject;
use iternet_geometry::voxel::voxel_downsample;
use iternet_register::corrupt::{Corruption, corrupt_depth};

use crate::ExperimentError;

/// Where view depth comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum DepthSource {
    /// The dataset's exact depth.
    GroundTruth,
    /// The dataset's depth corrupted as monocular predictions are
    /// ([`iternet_register::corrupt`]), seeded per view by [`corruption_seed`].
    Corrupted(Corruption),
    /// Predicted depth: `DIR/<scene>/<view>.png`, 16-bit millimetres, the view's size.
    Predicted(PathBuf),
}

impl DepthSource {
    /// Parses `gt`, `corrupt` or `pred:DIR`.
    pub fn parse(text: &str) -> Result<Self, ExperimentError> {
        match text {
            "gt" => Ok(DepthSource::GroundTruth),
            "corrupt" => Ok(DepthSource::Corrupted(Corruption::default())),
            other => match other.strip_prefix("pred:") {
                Some(dir) if !dir.is_empty() => Ok(DepthSource::Predicted(PathBuf::from(dir))),
                _ => Err(ExperimentError::Source(format!(
                    "--depth must be gt, corrupt or pred:DIR, got '{other}'"
                ))),
            },
        }
    }

    /// The depth of view `f` (the `index`-th view of its scene) under this source.
    pub fn depth_of(
        &self,
        frame: &Frame,
        f: &FrameRef,
        index: usize,
    ) -> Result<DepthMap, ExperimentError> {
        Ok(match self {
            DepthSource::GroundTruth => frame.depth.clone(),
            DepthSource::Predicted(dir) => read_predicted_depth(dir, f, &frame.rgb)?,
            DepthSource::Corrupted(c) => {
                corrupt_depth(&frame.depth, c, corruption_seed(&f.scene, index))
            }
        })
    }
}

/// Where view labels come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LabelSource {
    /// The dataset's labels (none where the dataset has none).
    GroundTruth,
    /// Predicted label maps `DIR/<scene>/<view>_labels.png` (8-bit NYU-40 ids, the view's
    /// size); each must exist.
    Predicted(PathBuf),
}

impl LabelSource {
    /// The label source for `depth` and an explicit choice: `None` follows the depth (predicted
    /// labels beside predicted depth, else the dataset's), `Some("gt")` is the dataset's,
    /// `Some("pred")` the predicted maps beside `--depth pred:DIR` (an error for other depth
    /// sources) and `Some("pred:DIR")` those of `DIR`.
    pub fn resolve(depth: &DepthSource, choice: Option<&str>) -> Result<Self, ExperimentError> {
        match (choice, depth) {
            (None, DepthSource::Predicted(dir)) => Ok(LabelSource::Predicted(dir.clone())),
            (None, _) | (Some("gt"), _) => Ok(LabelSource::GroundTruth),
            (Some("pred"), DepthSource::Predicted(dir)) => Ok(LabelSource::Predicted(dir.clone())),
            (Some("pred"), _) => Err(ExperimentError::Source(
                "--labels pred takes the label maps beside --depth pred:DIR; give --labels \
                 pred:DIR for another directory"
                    .into(),
            )),
            (Some(other), _) => match other.strip_prefix("pred:") {
                Some(dir) if !dir.is_empty() => Ok(LabelSource::Predicted(PathBuf::from(dir))),
                _ => Err(ExperimentError::Source(format!(
                    "--labels must be gt, pred or pred:DIR, got '{other}'"
                ))),
            },
        }
    }

    /// A short name for tables and JSON: `gt` or `pred:DIR`.
    pub fn describe(&self) -> String {
        match self {
            LabelSource::GroundTruth => "gt".into(),
            LabelSource::Predicted(dir) => format!("pred:{}", dir.display()),
        }
    }

    /// The labels of view `f` under this source.
    pub fn labels_of(
        &self,
        frame: &Frame,
        f: &FrameRef,
    ) -> Result<Option<LabelMap>, ExperimentError> {
        match self {
            LabelSource::GroundTruth => Ok(frame.labels.clone()),
            LabelSource::Predicted(dir) => read_predicted_labels(dir, f, &frame.rgb).map(Some),
        }
    }
}

/// The seed of the depth corruption of the `index`-th view of `scene`: from the scene id's
/// content (FNV-1a) and the view index, so that every view of every scene gets its own draw.
pub fn corruption_seed(scene: &str, index: usize) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in scene.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    // SplitMix64 finaliser over the scene hash and the index.
    let mut z = h ^ (index as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Reads the predicted depth of view `f`: `dir/<scene>/<view>.png`, 16-bit millimetres, of the
/// colour image's size.
pub fn read_predicted_depth(
    dir: &Path,
    f: &FrameRef,
    rgb: &RgbImage,
) -> Result<DepthMap, ExperimentError> {
    let path = dir.join(&f.scene).join(format!("{}.png", f.view));
    let d = io::read_depth(&path, DepthEncoding::MILLIMETRES)?;
    io::check_same_size(&path, &d, "the view's colour image", rgb)?;
    Ok(d)
}

/// Reads the predicted labels of view `f`: `dir/<scene>/<view>_labels.png`, of the colour
/// image's size; a missing file is [`ExperimentError::MissingPredictedLabels`].
pub fn read_predicted_labels(
    dir: &Path,
    f: &FrameRef,
    rgb: &RgbImage,
) -> Result<LabelMap, ExperimentError> {
    let path = dir.join(&f.scene).join(format!("{}_labels.png", f.view));
    if !path.exists() {
        return Err(ExperimentError::MissingPredictedLabels { path });
    }
    let l = io::read_labels(&path)?;
    io::check_same_size(&path, &l, "the view's colour image", rgb)?;
    Ok(l)
}

/// One view of a loaded scene: its id and its frame, whose depth and labels are those of the
/// chosen sources.
#[derive(Debug, Clone)]
pub struct SceneView {
    pub id: FrameRef,
    pub frame: Frame,
}

/// The views of one scene, in order.
#[derive(Debug, Clone)]
pub struct SceneViews {
    pub scene: String,
    pub views: Vec<SceneView>,
}

impl SceneViews {
    /// View ids in order.
    pub fn names(&self) -> Vec<String> {
        self.views.iter().map(|v| v.id.view.clone()).collect()
    }

    /// The dataset's poses `T_world_from_camera`.
    pub fn world_poses(&self) -> Vec<Pose> {
        self.views
            .iter()
            .map(|v| v.frame.camera.world_from_camera)
            .collect()
    }

    /// The true poses `T_first_from_view` (what registration estimates).
    pub fn relative_truth(&self) -> Vec<Pose> {
        let poses = self.world_poses();
        let first_inv = poses
            .first()
            .map(Pose::inverse)
            .unwrap_or_else(Pose::identity);
        poses.iter().map(|p| first_inv * p).collect()
    }

    /// The views as photos with their (chosen) depth and labels, for the feature placement of
    /// `iternet_views`.
    pub fn images(&self) -> Vec<ViewImage<'_>> {
        self.views
            .iter()
            .map(|v| ViewImage {
                rgb: &v.frame.rgb,
                intrinsics: v.frame.camera.intrinsics,
                depth: &v.frame.depth,
                labels: v.frame.labels.as_ref(),
            })
            .collect()
    }

    /// Every view's camera-frame cloud, down-sampled on `voxel`-metre voxels.
    pub fn clouds(&self, voxel: f64) -> Result<Vec<PointCloud>, ExperimentError> {
        self.views
            .iter()
            .map(|v| {
                view_cloud(&v.frame, &v.frame.depth, voxel).map_err(|cause| {
                    ExperimentError::Cloud {
                        scene: v.id.scene.clone(),
                        view: v.id.view.clone(),
                        cause,
                    }
                })
            })
            .collect()
    }
}

/// Loads the views of `scene` with depth from `depth` and labels from `labels`.
pub fn load_scene(
    ds: &Dataset,
    scene: &str,
    depth: &DepthSource,
    labels: &LabelSource,
) -> Result<SceneViews, ExperimentError> {
    let frames: Vec<FrameRef> = ds
        .frames(None)?
        .into_iter()
        .filter(|f| f.scene == scene)
        .collect();
    if frames.is_empty() {
        return Err(ExperimentError::NoScene {
            root: ds.root().to_path_buf(),
            scene: scene.into(),
        });
    }
    load_frames(ds, scene, &frames, depth, labels)
}

pub(crate) fn load_frames(
    ds: &Dataset,
    scene: &str,
    frames: &[FrameRef],
    depth: &DepthSource,
    labels: &LabelSource,
) -> Result<SceneViews, ExperimentError> {
    let mut views = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        let mut frame = ds.load(f)?;
        let d = depth.depth_of(&frame, f, i)?;
        let l = labels.labels_of(&frame, f)?;
        frame.depth = d;
        frame.labels = l;
        views.push(SceneView {
            id: f.clone(),
            frame,
        });
    }
    Ok(SceneViews {
        scene: scene.into(),
        views,
    })
}

/// The scene's ground-truth surface samples (`gt_points.ply`, world frame) moved into the frame
/// of the camera `world_from_first`; `color` / `label` require those properties.
pub fn gt_points_in_frame(
    ds: &Dataset,
    scene: &str,
    world_from_first: &Pose,
    color: bool,
    label: bool,
) -> Result<PointCloud, ExperimentError> {
    let path = ds.scene_dir(scene).join("gt_points.ply");
    Ok(read_ply_requiring(&path, color, label)?.transformed(&world_from_first.inverse()))
}

/// A view's camera-frame cloud from `depth` with the frame's colour and labels, down-sampled on
/// `voxel`-metre voxels (no down-sampling for `voxel <= 0`).
pub fn view_cloud(
    frame: &Frame,
    depth: &DepthMap,
    voxel: f64,
) -> Result<PointCloud, iternet_geometry::GeometryError> {
    let cloud = backproject(
        depth,
        &frame.camera.intrinsics,
        Some(&frame.rgb),
        frame.labels.as_ref(),
    )?;
    if voxel > 0.0 {
        voxel_downsample(&cloud, voxel)
    } else {
        Ok(cloud)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corruption_seeds_differ_across_scenes_of_equal_id_length() {
        // The old seed, (index + 1) * 7919 + scene.len(), was equal for these.
        for i in 0..4 {
            assert_ne!(corruption_seed("000001", i), corruption_seed("000002", i));
            assert_ne!(
                corruption_seed("000001", i),
                corruption_seed("000001", i + 1)
            );
        }
        assert_eq!(corruption_seed("000003", 2), corruption_seed("000003", 2));
    }

    #[test]
    fn labels_follow_the_depth_unless_chosen() {
        let pred = DepthSource::Predicted("p".into());
        assert_eq!(
            LabelSource::resolve(&pred, None).unwrap(),
            LabelSource::Predicted("p".into())
        );
        assert_eq!(
            LabelSource::resolve(&pred, Some("gt")).unwrap(),
            LabelSource::GroundTruth
        );
        assert_eq!(
            LabelSource::resolve(&DepthSource::GroundTruth, None).unwrap(),
            LabelSource::GroundTruth
        );
        assert!(LabelSource::resolve(&DepthSource::GroundTruth, Some("pred")).is_err());
        assert_eq!(
            LabelSource::resolve(&DepthSource::GroundTruth, Some("pred:q")).unwrap(),
            LabelSource::Predicted("q".into())
        );
        assert!(LabelSource::resolve(&pred, Some("predicted")).is_err());
    }
}
