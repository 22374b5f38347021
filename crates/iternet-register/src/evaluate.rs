//! Registration experiments over a dataset (the paper's Table VI on our data): every method
//! registers the views of every scene; poses are compared with the true ones (DESIGN §7:
//! rotation and translation error, success = < 5° and < 0.1 m) and the fused cloud with the
//! scene's ground-truth points in the first view's frame.

use crate::corrupt::{Corruption, corrupt_depth};
use crate::fusion::{PipelineConfig, register_views};
use crate::icp::Method;
use iternet_core::dataset::{Dataset, Frame, FrameRef};
use iternet_core::ply::read_ply_requiring;
use iternet_core::{CoreError, DepthMap, PointCloud, Pose};
use iternet_geometry::GeometryError;
use iternet_geometry::backproject::backproject;
use iternet_geometry::rigid::pose_error;
use iternet_geometry::voxel::voxel_downsample;
use serde::Serialize;

/// A named registration method of the comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MethodSpec {
    /// 7D global + local per-label stage (the paper's method).
    Iternet,
    /// 7D global only.
    GlobalOnly,
    /// Colour without the semantic term.
    NoSemantic,
    /// Point-to-point ICP.
    Icp,
    /// Point-to-plane ICP.
    IcpPlane,
    /// Label-aware, gravity-constrained FPFH + RANSAC alone (no ICP).
    Ransac,
}

impl MethodSpec {
    pub const ALL: [MethodSpec; 6] = [
        MethodSpec::Iternet,
        MethodSpec::GlobalOnly,
        MethodSpec::NoSemantic,
        MethodSpec::Icp,
        MethodSpec::IcpPlane,
        MethodSpec::Ransac,
    ];

    pub fn name(self) -> &'static str {
        match self {
            MethodSpec::Iternet => "iternet",
            MethodSpec::GlobalOnly => "global-only",
            MethodSpec::NoSemantic => "no-semantic",
            MethodSpec::Icp => "icp",
            MethodSpec::IcpPlane => "icp-plane",
            MethodSpec::Ransac => "ransac",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|m| m.name() == s)
    }

    pub fn pipeline(self) -> PipelineConfig {
        let (method, local) = match self {
            MethodSpec::Iternet => (Method::SevenD, true),
            MethodSpec::GlobalOnly => (Method::SevenD, false),
            MethodSpec::NoSemantic => (Method::ColorOnly, false),
            MethodSpec::Icp => (Method::PointToPoint, false),
            MethodSpec::IcpPlane => (Method::PointToPlane, false),
            MethodSpec::Ransac => (Method::SevenD, false),
        };
        // The full method also cleans each view by the plane constraint before fusion.
        let filter = (self == MethodSpec::Iternet).then(crate::filter::FilterConfig::default);
        let ransac_only = self == MethodSpec::Ransac;
        PipelineConfig {
            method,
            local,
            filter,
            ransac_only,
            global_init: ransac_only.then(crate::global::GlobalConfig::default),
            ..PipelineConfig::default()
        }
    }
}

/// Where view depth comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum DepthSource {
    /// The dataset's exact depth.
    GroundTruth,
    /// The dataset's depth corrupted as monocular predictions are ([`crate::corrupt`]).
    Corrupted(Corruption),
    /// Predicted depth: `DIR/<scene>/<view>.png`, 16-bit millimetres, the view's size.
    Predicted(std::path::PathBuf),
}

/// Per-method results over the dataset.
#[derive(Debug, Clone, Serialize)]
pub struct MethodSummary {
    pub method: String,
    /// Views after the first of every scene.
    pub views: usize,
    pub registered: usize,
    pub successes: usize,
    /// Percent of views with rotation < 5° and translation < 0.1 m.
    pub success_rate: f64,
    pub median_rotation_deg: f64,
    pub median_translation_m: f64,
    /// Mean over scenes of the reconstruction metrics (τ = 0.1 m).
    pub accuracy: f64,
    pub completeness: f64,
    pub fscore: f64,
    pub seconds: f64,
}

/// Reads the predicted depth of view `f`: `dir/<scene>/<view>.png`, 16-bit millimetres, of the
/// colour image's size.
pub fn read_predicted_depth(
    dir: &std::path::Path,
    f: &FrameRef,
    rgb: &iternet_core::RgbImage,
) -> Result<iternet_core::DepthMap, CoreError> {
    let path = dir.join(&f.scene).join(format!("{}.png", f.view));
    let d = iternet_core::io::read_depth(&path, iternet_core::io::DepthEncoding::MILLIMETRES)?;
    iternet_core::io::check_same_size(&path, &d, "the view's colour image", rgb)?;
    Ok(d)
}

impl DepthSource {
    /// Parses `gt`, `corrupt` or `pred:DIR`.
    pub fn parse(text: &str) -> Result<Self, String> {
        match text {
            "gt" => Ok(DepthSource::GroundTruth),
            "corrupt" => Ok(DepthSource::Corrupted(Corruption::default())),
            other => match other.strip_prefix("pred:") {
                Some(dir) if !dir.is_empty() => {
                    Ok(DepthSource::Predicted(std::path::PathBuf::from(dir)))
                }
                _ => Err(format!(
                    "--depth must be gt, corrupt or pred:DIR, got '{other}'"
                )),
            },
        }
    }

    /// Predicted labels of view `f` where the source has them: `DIR/<scene>/<view>_labels.png`
    /// next to a predicted depth (then the clouds carry predicted, not ground-truth, labels).
    pub fn labels_of(
        &self,
        f: &FrameRef,
        rgb: &iternet_core::RgbImage,
    ) -> Result<Option<iternet_core::LabelMap>, CoreError> {
        let DepthSource::Predicted(dir) = self else {
            return Ok(None);
        };
        let path = dir.join(&f.scene).join(format!("{}_labels.png", f.view));
        if !path.exists() {
            return Ok(None);
        }
        let l = iternet_core::io::read_labels(&path)?;
        iternet_core::io::check_same_size(&path, &l, "the view's colour image", rgb)?;
        Ok(Some(l))
    }

    /// The depth of view `f` (the `index`-th view of its scene) under this source.
    pub fn depth_of(
        &self,
        frame: &Frame,
        f: &FrameRef,
        index: usize,
    ) -> Result<DepthMap, CoreError> {
        Ok(match self {
            DepthSource::GroundTruth => frame.depth.clone(),
            DepthSource::Predicted(dir) => read_predicted_depth(dir, f, &frame.rgb)?,
            DepthSource::Corrupted(c) => corrupt_depth(
                &frame.depth,
                c,
                (index as u64 + 1) * 7919 + f.scene.len() as u64,
            ),
        })
    }
}

/// A view's camera-frame cloud from `depth` with the frame's colour and labels, down-sampled on
/// `voxel`-metre voxels (no down-sampling for `voxel <= 0`).
pub fn view_cloud(
    frame: &Frame,
    depth: &DepthMap,
    voxel: f64,
) -> Result<PointCloud, GeometryError> {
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

/// Loads a scene's views as down-sampled camera-frame clouds with their true poses.
pub fn load_scene(
    ds: &Dataset,
    frames: &[FrameRef],
    depth: &DepthSource,
    voxel: f64,
) -> Result<(Vec<PointCloud>, Vec<Pose>), CoreError> {
    let mut clouds = Vec::new();
    let mut poses = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        let mut frame = ds.load(f)?;
        let d = depth.depth_of(&frame, f, i)?;
        if let Some(labels) = depth.labels_of(f, &frame.rgb)? {
            frame.labels = Some(labels);
        }
        let cloud = view_cloud(&frame, &d, voxel)
            .map_err(|e| CoreError::invalid(&ds.scene_dir(&f.scene), e.to_string()))?;
        clouds.push(cloud);
        poses.push(frame.camera.world_from_camera);
    }
    Ok((clouds, poses))
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs every method on every scene of `scenes`.
pub fn evaluate(
    ds: &Dataset,
    scenes: &[String],
    methods: &[MethodSpec],
    depth: &DepthSource,
    voxel: f64,
    global_init: Option<&crate::global::GlobalConfig>,
    on_scene: &dyn Fn(&str),
) -> Result<Vec<MethodSummary>, CoreError> {
    let frames_all = ds.frames(None)?;
    #[derive(Default)]
    struct Accum {
        rotations: Vec<f64>,
        translations: Vec<f64>,
        views: usize,
        registered: usize,
        successes: usize,
        recon: Vec<[f64; 3]>,
        seconds: f64,
    }
    let mut acc: Vec<Accum> = methods.iter().map(|_| Accum::default()).collect();
    for scene in scenes {
        on_scene(scene);
        let frames: Vec<FrameRef> = frames_all
            .iter()
            .filter(|f| &f.scene == scene)
            .cloned()
            .collect();
        if frames.len() < 2 {
            continue;
        }
        let (clouds, truth) = load_scene(ds, &frames, depth, voxel)?;
        let gt = read_ply_requiring(&ds.scene_dir(scene).join("gt_points.ply"), false, false)?
            .transformed(&truth[0].inverse());
        for (mi, m) in methods.iter().enumerate() {
            let t = std::time::Instant::now();
            let base = m.pipeline();
            let cfg = PipelineConfig {
                global_init: global_init.cloned().or(base.global_init.clone()),
                ..base
            };
            let result = register_views(&clouds, &cfg);
            let a = &mut acc[mi];
            a.seconds += t.elapsed().as_secs_f64();
            let Ok(result) = result else {
                a.views += clouds.len() - 1;
                continue;
            };
            for (vi, v) in result.views.iter().enumerate().skip(1) {
                a.views += 1;
                if let Some(p) = &v.pose {
                    a.registered += 1;
                    let (rot, tr) = pose_error(p, &(truth[0].inverse() * truth[vi]));
                    a.rotations.push(rot);
                    a.translations.push(tr);
                    if rot < 5.0 && tr < 0.1 {
                        a.successes += 1;
                    }
                } else {
                    a.rotations.push(180.0);
                    a.translations.push(f64::INFINITY);
                }
            }
            if let Ok(r) = iternet_eval::recon::evaluate(&result.fused.points, &gt.points, 0.1) {
                a.recon.push([r.accuracy, r.completeness, r.fscore]);
            }
        }
    }
    Ok(methods
        .iter()
        .zip(acc)
        .map(|(m, a)| {
            let n = a.recon.len().max(1) as f64;
            MethodSummary {
                method: m.name().into(),
                views: a.views,
                registered: a.registered,
                successes: a.successes,
                success_rate: 100.0 * a.successes as f64 / a.views.max(1) as f64,
                median_rotation_deg: median(a.rotations),
                median_translation_m: median(a.translations),
                accuracy: a.recon.iter().map(|r| r[0]).sum::<f64>() / n,
                completeness: a.recon.iter().map(|r| r[1]).sum::<f64>() / n,
                fscore: a.recon.iter().map(|r| r[2]).sum::<f64>() / n,
                seconds: a.seconds,
            }
        })
        .collect())
}
