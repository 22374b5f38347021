//! Dataset layouts (DESIGN §2).
//!
//! - `iternet-rgbd` version 1, written by the generator:
//!   `dataset.json`, `scenes/<id>/scene.json`, `scenes/<id>/gt_points.ply`,
//!   `scenes/<id>/views/<vv>/{rgb,depth,label}.png` and `camera.json`.
//! - The plain layout most NYUv2 / SUN RGB-D exports use: `rgb/`, `depth/` (16-bit mm) and
//!   optionally `label/` folders of images sharing file stems, with one intrinsics file
//!   (`intrinsics.json`, `intrinsics.txt` or `camera.json`) at the root; optional
//!   `train.txt` / `val.txt` / `test.txt` list the stems of each split.
//!
//! [`Dataset::open`] detects the layout; [`Dataset::frames`] lists the frames of a split and
//! [`Dataset::load`] reads one with all sizes checked against each other.

use crate::atomic::{read_json, write_json_atomic};
use crate::camera::{Camera, Pose, read_intrinsics_file};
use crate::error::{CoreError, Result};
use crate::image_buf::{DepthMap, LabelMap, RgbImage};
use crate::io::{self, DepthEncoding};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Format name written in `dataset.json`.
pub const FORMAT_NAME: &str = "iternet-rgbd";
/// Format version written in `dataset.json`.
pub const FORMAT_VERSION: u32 = 1;

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    pub format: String,
    pub version: u32,
    /// Class names, index = NYU-40 id.
    pub classes: Vec<String>,
    /// Depth PNG units per metre (1000).
    pub depth_scale: f64,
    /// The generator's settings (free-form, compared on rerun).
    #[serde(default)]
    pub generator: serde_json::Value,
    #[serde(default)]
    pub counts: BTreeMap<String, usize>,
    /// Scene ids per split (`train`, `val`, `test`).
    #[serde(default)]
    pub splits: BTreeMap<String, Vec<String>>,
}

impl DatasetInfo {
    /// A new info with the NYU-40 class list and millimetre depth.
    pub fn new(generator: serde_json::Value) -> Self {
        DatasetInfo {
            format: FORMAT_NAME.into(),
            version: FORMAT_VERSION,
            classes: crate::labels::NAMES.iter().map(|s| s.to_string()).collect(),
            depth_scale: 1000.0,
            generator,
            counts: BTreeMap::new(),
            splits: BTreeMap::new(),
        }
    }
}

/// An oriented bounding box: centre, half extents along its own axes, rotation about world z.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OrientedBox {
    pub center: [f64; 3],
    pub half_extents: [f64; 3],
    /// Rotation about the world z axis, radians.
    pub yaw: f64,
}

/// One object of a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneObject {
    /// Instance id (as in `instance.png`).
    pub id: u32,
    /// NYU-40 class id.
    pub class: u8,
    pub class_name: String,
    pub obb: OrientedBox,
}

/// `scene.json` (fields beyond these are kept in `extra`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneInfo {
    pub seed: u64,
    pub room_type: String,
    /// Floor polygon (x, y) in metres, counter-clockwise.
    pub polygon: Vec<[f64; 2]>,
    pub height: f64,
    #[serde(default)]
    pub objects: Vec<SceneObject>,
    #[serde(default)]
    pub lights: Vec<serde_json::Value>,
    /// Fraction of pixels of view i seen by view i+1.
    #[serde(default)]
    pub view_overlaps: Vec<f64>,
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

/// One RGB-D(-semantic) frame with its camera.
#[derive(Debug, Clone)]
pub struct Frame {
    pub rgb: RgbImage,
    pub depth: DepthMap,
    /// `None` where the dataset has no labels.
    pub labels: Option<LabelMap>,
    pub camera: Camera,
}

/// Where a frame lives: a scene id and a view id (the plain layout uses an empty scene id and
/// the file stem as view id).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct FrameRef {
    pub scene: String,
    pub view: String,
}

/// An opened dataset of either layout.
#[derive(Debug, Clone)]
pub enum Dataset {
    Rgbd { root: PathBuf, info: DatasetInfo },
    Plain(PlainLayout),
}

/// The plain `rgb/ depth/ label/` layout.
#[derive(Debug, Clone)]
pub struct PlainLayout {
    pub root: PathBuf,
    pub intrinsics_path: PathBuf,
    /// File of each stem per folder.
    pub rgb: BTreeMap<String, PathBuf>,
    pub depth: BTreeMap<String, PathBuf>,
    pub label: BTreeMap<String, PathBuf>,
    pub depth_encoding: DepthEncoding,
}

fn list_images(dir: &Path) -> Result<BTreeMap<String, PathBuf>> {
    let mut out = BTreeMap::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    for entry in std::fs::read_dir(dir).map_err(|e| CoreError::io(dir, e))? {
        let path = entry.map_err(|e| CoreError::io(dir, e))?.path();
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        if let (true, Some(stem)) = (
            matches!(ext.as_str(), "png" | "jpg" | "jpeg" | "ppm" | "pgm"),
            path.file_stem(),
        ) {
            out.insert(stem.to_string_lossy().into_owned(), path);
        }
    }
    Ok(out)
}

impl Dataset {
    /// Opens a dataset directory, detecting its layout.
    pub fn open(root: &Path) -> Result<Dataset> {
        if !root.is_dir() {
            return Err(CoreError::invalid(root, "dataset directory does not exist"));
        }
        let info_path = root.join("dataset.json");
        if info_path.exists() {
            let info: DatasetInfo = read_json(&info_path)?;
            if info.format != FORMAT_NAME || info.version != FORMAT_VERSION {
                return Err(CoreError::format(
                    &info_path,
                    format!(
                        "format '{}' version {} is not {FORMAT_NAME} version {FORMAT_VERSION}",
                        info.format, info.version
                    ),
                ));
            }
            return Ok(Dataset::Rgbd {
                root: root.to_path_buf(),
                info,
            });
        }
        let rgb = list_images(&root.join("rgb"))?;
        let depth = list_images(&root.join("depth"))?;
        if rgb.is_empty() || depth.is_empty() {
            return Err(CoreError::invalid(
                root,
                "neither dataset.json nor non-empty rgb/ and depth/ folders found",
            ));
        }
        let mut label = list_images(&root.join("label"))?;
        if label.is_empty() {
            label = list_images(&root.join("labels"))?;
        }
        let intrinsics_path = ["intrinsics.json", "intrinsics.txt", "camera.json"]
            .iter()
            .map(|n| root.join(n))
            .find(|p| p.exists())
            .ok_or_else(|| {
                CoreError::invalid(
                    root,
                    "plain layout needs an intrinsics file (intrinsics.json, intrinsics.txt or camera.json)",
                )
            })?;
        Ok(Dataset::Plain(PlainLayout {
            root: root.to_path_buf(),
            intrinsics_path,
            rgb,
            depth,
            label,
            depth_encoding: DepthEncoding::MILLIMETRES,
        }))
    }

    /// The dataset's root directory.
    pub fn root(&self) -> &Path {
        match self {
            Dataset::Rgbd { root, .. } => root,
            Dataset::Plain(p) => &p.root,
        }
    }

    /// Scene ids of a split (`None` or `"all"` = all scenes). For the plain layout, one pseudo-scene `""`.
    pub fn scenes(&self, split: Option<&str>) -> Result<Vec<String>> {
        match self {
            // `all` (no such split is ever written) means every scene, as `None` does.
            Dataset::Rgbd { root, info } => match split.filter(|&s| s != "all") {
                Some(s) => info.splits.get(s).cloned().ok_or_else(|| {
                    CoreError::invalid(
                        &root.join("dataset.json"),
                        format!(
                            "no split '{s}' (available: {})",
                            info.splits.keys().cloned().collect::<Vec<_>>().join(", ")
                        ),
                    )
                }),
                None => {
                    let dir = root.join("scenes");
                    let mut ids: Vec<String> = std::fs::read_dir(&dir)
                        .map_err(|e| CoreError::io(&dir, e))?
                        .filter_map(|e| e.ok())
                        .filter(|e| e.path().join("scene.json").exists())
                        .map(|e| e.file_name().to_string_lossy().into_owned())
                        .collect();
                    ids.sort();
                    Ok(ids)
                }
            },
            Dataset::Plain(_) => Ok(vec![String::new()]),
        }
    }

    /// Frames of a split, in order (`None` = all).
    pub fn frames(&self, split: Option<&str>) -> Result<Vec<FrameRef>> {
        let mut out = Vec::new();
        match self {
            Dataset::Rgbd { root, .. } => {
                for scene in self.scenes(split)? {
                    let views_dir = root.join("scenes").join(&scene).join("views");
                    let mut views: Vec<String> = std::fs::read_dir(&views_dir)
                        .map_err(|e| CoreError::io(&views_dir, e))?
                        .filter_map(|e| e.ok())
                        .filter(|e| e.path().join("camera.json").exists())
                        .map(|e| e.file_name().to_string_lossy().into_owned())
                        .collect();
                    views.sort();
                    out.extend(views.into_iter().map(|view| FrameRef {
                        scene: scene.clone(),
                        view,
                    }));
                }
            }
            Dataset::Plain(p) => {
                let stems: Vec<String> = match split {
                    Some(s) if p.root.join(format!("{s}.txt")).exists() => {
                        let path = p.root.join(format!("{s}.txt"));
                        std::fs::read_to_string(&path)
                            .map_err(|e| CoreError::io(&path, e))?
                            .lines()
                            .map(|l| l.trim().to_string())
                            .filter(|l| !l.is_empty())
                            .collect()
                    }
                    Some(s) if s != "all" => {
                        return Err(CoreError::invalid(
                            &p.root,
                            format!("no split file {s}.txt in the plain layout"),
                        ));
                    }
                    _ => p
                        .rgb
                        .keys()
                        .filter(|k| p.depth.contains_key(*k))
                        .cloned()
                        .collect(),
                };
                out.extend(stems.into_iter().map(|view| FrameRef {
                    scene: String::new(),
                    view,
                }));
            }
        }
        Ok(out)
    }

    /// Directory of a scene (`iternet-rgbd` only).
    pub fn scene_dir(&self, scene: &str) -> PathBuf {
        self.root().join("scenes").join(scene)
    }

    /// Reads a scene's `scene.json`.
    pub fn scene_info(&self, scene: &str) -> Result<SceneInfo> {
        read_json(&self.scene_dir(scene).join("scene.json"))
    }

    /// Loads one frame; sizes of depth and labels are checked against the colour image.
    pub fn load(&self, frame: &FrameRef) -> Result<Frame> {
        match self {
            Dataset::Rgbd { info, .. } => {
                let dir = self.scene_dir(&frame.scene).join("views").join(&frame.view);
                let enc = DepthEncoding::Scaled {
                    units_per_metre: info.depth_scale,
                };
                let label_path = dir.join("label.png");
                load_frame(
                    &dir.join("rgb.png"),
                    &dir.join("depth.png"),
                    label_path.exists().then_some(label_path.as_path()),
                    enc,
                    |w, h| {
                        let cam = Camera::read(&dir.join("camera.json"))?;
                        if (cam.intrinsics.width, cam.intrinsics.height) != (w, h) {
                            return Err(CoreError::SizeMismatch {
                                path: dir.join("camera.json"),
                                what: "rgb.png".into(),
                                expected: (w, h),
                                found: (cam.intrinsics.width, cam.intrinsics.height),
                            });
                        }
                        Ok(cam)
                    },
                )
            }
            Dataset::Plain(p) => {
                let missing = |what: &str| {
                    CoreError::invalid(
                        &p.root,
                        format!("frame '{}' has no {what} image", frame.view),
                    )
                };
                let rgb = p.rgb.get(&frame.view).ok_or_else(|| missing("rgb"))?;
                let depth = p.depth.get(&frame.view).ok_or_else(|| missing("depth"))?;
                let label = p.label.get(&frame.view).map(|p| p.as_path());
                load_frame(rgb, depth, label, p.depth_encoding, |w, h| {
                    Ok(Camera {
                        intrinsics: read_intrinsics_file(&p.intrinsics_path, w, h)?,
                        world_from_camera: Pose::identity(),
                    })
                })
            }
        }
    }
}

/// Reads colour, depth and optional labels and checks that their sizes agree.
pub fn load_frame(
    rgb_path: &Path,
    depth_path: &Path,
    label_path: Option<&Path>,
    encoding: DepthEncoding,
    camera: impl FnOnce(usize, usize) -> Result<Camera>,
) -> Result<Frame> {
    let rgb = io::read_rgb(rgb_path)?;
    let depth = io::read_depth(depth_path, encoding)?;
    io::check_same_size(depth_path, &depth, "the colour image", &rgb)?;
    let labels = match label_path {
        Some(p) => {
            let l = io::read_labels(p)?;
            io::check_same_size(p, &l, "the colour image", &rgb)?;
            Some(l)
        }
        None => None,
    };
    let camera = camera(rgb.width, rgb.height)?;
    Ok(Frame {
        rgb,
        depth,
        labels,
        camera,
    })
}

/// Writes one view of the `iternet-rgbd` layout (`rgb.png`, `depth.png`, `label.png`,
/// `camera.json`), each file atomically; `camera.json` last so that its presence marks a
/// finished view.
pub fn write_view(dir: &Path, frame: &Frame) -> Result<()> {
    io::write_rgb_png(&dir.join("rgb.png"), &frame.rgb)?;
    io::write_depth_png(&dir.join("depth.png"), &frame.depth)?;
    if let Some(l) = &frame.labels {
        io::write_labels_png(&dir.join("label.png"), l)?;
    }
    frame.camera.write(&dir.join("camera.json"))
}

/// Writes `dataset.json` atomically.
pub fn write_info(root: &Path, info: &DatasetInfo) -> Result<()> {
    write_json_atomic(&root.join("dataset.json"), info)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::image_buf::ImageBuf;

    fn frame(w: usize, h: usize) -> Frame {
        Frame {
            rgb: ImageBuf::filled(w, h, [10, 20, 30]),
            depth: ImageBuf::filled(w, h, 1.5),
            labels: Some(ImageBuf::filled(w, h, 2)),
            camera: Camera {
                intrinsics: Intrinsics::from_horizontal_fov(w, h, 1.0),
                world_from_camera: Pose::translation(1.0, 2.0, 3.0),
            },
        }
    }

    #[test]
    fn rgbd_layout_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut info = DatasetInfo::new(serde_json::json!({"seed": 1}));
        info.splits.insert("test".into(), vec!["000000".into()]);
        write_info(dir.path(), &info).unwrap();
        let scene = dir.path().join("scenes/000000");
        let scene_info = SceneInfo {
            seed: 1,
            room_type: "bedroom".into(),
            polygon: vec![[0.0, 0.0], [3.0, 0.0], [3.0, 4.0], [0.0, 4.0]],
            height: 2.6,
            objects: vec![],
            lights: vec![],
            view_overlaps: vec![0.4],
            extra: BTreeMap::new(),
        };
        write_json_atomic(&scene.join("scene.json"), &scene_info).unwrap();
        write_view(&scene.join("views/00"), &frame(8, 6)).unwrap();
        write_view(&scene.join("views/01"), &frame(8, 6)).unwrap();
        let ds = Dataset::open(dir.path()).unwrap();
        let frames = ds.frames(Some("test")).unwrap();
        assert_eq!(frames.len(), 2);
        let f = ds.load(&frames[1]).unwrap();
        assert_eq!(f.depth.data[0], 1.5);
        assert_eq!(f.labels.unwrap().data[0], 2);
        assert_eq!(ds.scene_info("000000").unwrap(), scene_info);
        assert!(ds.frames(Some("nope")).is_err());
    }

    #[test]
    fn plain_layout_and_size_mismatch() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let f = frame(8, 6);
        io::write_rgb_png(&root.join("rgb/a.png"), &f.rgb).unwrap();
        io::write_depth_png(&root.join("depth/a.png"), &f.depth).unwrap();
        io::write_rgb_png(&root.join("rgb/b.png"), &f.rgb).unwrap();
        io::write_depth_png(&root.join("depth/b.png"), &ImageBuf::filled(4, 3, 1.0)).unwrap();
        std::fs::write(root.join("intrinsics.txt"), "500 0 3.5\n0 500 2.5\n0 0 1\n").unwrap();
        let ds = Dataset::open(root).unwrap();
        let frames = ds.frames(None).unwrap();
        assert_eq!(frames.len(), 2);
        let a = ds.load(&frames[0]).unwrap();
        assert_eq!(a.camera.intrinsics.fx, 500.0);
        assert!(a.labels.is_none());
        let err = ds.load(&frames[1]).unwrap_err().to_string();
        assert!(
            err.contains("b.png") && err.contains("does not match"),
            "{err}"
        );
    }
}
