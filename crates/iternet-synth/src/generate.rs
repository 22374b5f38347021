//! The dataset driver: scenes → layouts → cameras → path-traced views, written in the
//! `iternet-rgbd` format (DESIGN §2) with sharding and resumption (DESIGN §3).
//!
//! Every output is a pure function of the settings and the scene index, so shards
//! (`index`, `count`: scenes `k` with `k % count == index`) are disjoint and together equal
//! the unsharded run byte for byte. Files are written atomically and each view's
//! `camera.json` is written last, so a rerun skips finished views and a killed job loses at
//! most the views in flight.

use crate::SynthError;
use crate::cameras::{Baseline, CameraStyle, choose_styled_views};
use crate::denoise::{DenoiseSettings, auto_exposure, denoise, tonemap};
use crate::gt::sample_surfaces;
use crate::layout::{RoomType, generate as generate_layout};
use crate::render::{RenderScene, RenderSettings};
use iternet_core::atomic::{read_json, remove_stale_temporaries, write_json_atomic};
use iternet_core::camera::Camera;
use iternet_core::dataset::{DatasetInfo, Frame, SceneInfo, write_info};
use iternet_core::io::{write_gray_png, write_rgb_png, write_u16_png};
use iternet_core::ply::{PlyFormat, write_ply};
use iternet_core::{ImageBuf, Intrinsics};
use iternet_geometry::SplitMix64;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Generator settings (all of them are recorded in `dataset.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthConfig {
    pub scenes: usize,
    pub views: usize,
    pub width: usize,
    pub height: usize,
    pub spp: u32,
    pub max_depth: u32,
    pub seed: u64,
    pub denoise: bool,
    pub baseline: String,
    /// Horizontal field of view (degrees); with `hfov_max_deg` the lower end of the range each
    /// scene draws its own from.
    pub hfov_deg: f64,
    /// Upper end of the per-scene field-of-view range (none: every scene uses `hfov_deg`).
    /// Omitted from `dataset.json` when unset, so datasets made before it keep their settings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hfov_max_deg: Option<f64>,
    /// Camera placement style: `room` (the paper's) or `handheld` (see [`CameraStyle`]).
    #[serde(default = "room_style", skip_serializing_if = "is_room_style")]
    pub cameras: String,
    /// Room types the scenes draw from: `standard` (the seven of [`RoomType::STANDARD`]),
    /// `all` (with corridors and open-plan rooms) or a comma-separated list of
    /// [`RoomType::name`]s. Omitted from `dataset.json` when `standard`, so datasets made
    /// before it keep their settings (and their seeds their rooms).
    #[serde(default = "standard_rooms", skip_serializing_if = "is_standard_rooms")]
    pub rooms: String,
    /// Grid spacing of `gt_points.ply` (m).
    pub gt_spacing: f32,
    pub export_obj: bool,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            scenes: 4,
            views: 4,
            width: 320,
            height: 240,
            spp: 64,
            max_depth: 5,
            seed: 0,
            denoise: true,
            baseline: "wide".into(),
            hfov_deg: 60.0,
            hfov_max_deg: None,
            cameras: room_style(),
            rooms: standard_rooms(),
            gt_spacing: 0.012,
            export_obj: false,
        }
    }
}

fn room_style() -> String {
    CameraStyle::Room.name().into()
}

fn is_room_style(s: &str) -> bool {
    s == CameraStyle::Room.name()
}

fn standard_rooms() -> String {
    "standard".into()
}

fn is_standard_rooms(s: &str) -> bool {
    s == "standard"
}

impl SynthConfig {
    /// Rejects settings that cannot give a useful dataset.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::Settings(m));
        if self.scenes == 0 {
            return bad("--scenes must be at least 1".into());
        }
        if !(1..=16).contains(&self.views) {
            return bad(format!(
                "--views must be 1..=16 (3–5 as in the paper), got {}",
                self.views
            ));
        }
        if self.spp == 0 || self.spp > 1 << 16 {
            return bad(format!("--spp must be 1..=65536, got {}", self.spp));
        }
        if !(16..=4096).contains(&self.width) || !(16..=4096).contains(&self.height) {
            return bad(format!(
                "resolution {}x{} is outside 16..=4096 per side",
                self.width, self.height
            ));
        }
        if self.max_depth == 0 || self.max_depth > 64 {
            return bad(format!("max depth must be 1..=64, got {}", self.max_depth));
        }
        if !(20.0..=120.0).contains(&self.hfov_deg) {
            return bad(format!(
                "horizontal field of view must be 20–120°, got {}",
                self.hfov_deg
            ));
        }
        if let Some(max) = self.hfov_max_deg
            && !(max >= self.hfov_deg && max <= 120.0)
        {
            return bad(format!(
                "field-of-view range {}–{max}° must be increasing and within 20–120°",
                self.hfov_deg
            ));
        }
        self.camera_style()?;
        self.room_types()?;
        if !(0.002..=0.05).contains(&self.gt_spacing) {
            return bad(format!(
                "ground-truth spacing must be 0.002–0.05 m, got {}",
                self.gt_spacing
            ));
        }
        self.baseline_kind()?;
        Ok(())
    }

    pub fn baseline_kind(&self) -> Result<Baseline, SynthError> {
        match self.baseline.as_str() {
            "narrow" => Ok(Baseline::Narrow),
            "wide" => Ok(Baseline::Wide),
            other => Err(SynthError::Settings(format!(
                "--baseline must be narrow or wide, got '{other}'"
            ))),
        }
    }

    pub fn camera_style(&self) -> Result<CameraStyle, SynthError> {
        CameraStyle::parse(&self.cameras).ok_or_else(|| {
            SynthError::Settings(format!(
                "--cameras must be room or handheld, got '{}'",
                self.cameras
            ))
        })
    }

    /// The room types of `rooms`, in a fixed order.
    pub fn room_types(&self) -> Result<Vec<RoomType>, SynthError> {
        match self.rooms.as_str() {
            "standard" => return Ok(RoomType::STANDARD.to_vec()),
            "all" => return Ok(RoomType::ALL.to_vec()),
            _ => {}
        }
        let mut types = Vec::new();
        for name in self.rooms.split(',').map(str::trim) {
            let room = RoomType::parse(name).ok_or_else(|| {
                SynthError::Settings(format!(
                    "--rooms: unknown room type '{name}' (standard, all, or a list of {})",
                    RoomType::ALL.map(RoomType::name).join(", ")
                ))
            })?;
            if !types.contains(&room) {
                types.push(room);
            }
        }
        Ok(types)
    }

    /// Seed and room type of scene `k` ([`scene_seed`] over [`SynthConfig::room_types`]).
    pub fn scene(&self, k: usize) -> Result<(u64, RoomType), SynthError> {
        Ok(scene_seed_among(self.seed, k, &self.room_types()?))
    }

    /// The intrinsics at `hfov_deg` (the fixed field of view, or the lower end of the range).
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::from_horizontal_fov(self.width, self.height, self.hfov_deg.to_radians())
    }

    /// The intrinsics of the scene with seed `scene_seed`: its field of view drawn uniformly
    /// from `hfov_deg..=hfov_max_deg` (one lens per room, like one phone), or the fixed one.
    pub fn scene_intrinsics(&self, scene_seed: u64) -> Intrinsics {
        let hfov = match self.hfov_max_deg {
            Some(max) => {
                let u = SplitMix64::new(scene_seed ^ 0x0f0f_1e45).unit();
                self.hfov_deg + (max - self.hfov_deg) * u
            }
            None => self.hfov_deg,
        };
        Intrinsics::from_horizontal_fov(self.width, self.height, hfov.to_radians())
    }
}

/// Which scenes this process renders.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const ALL: Shard = Shard { index: 0, count: 1 };
    pub fn contains(&self, scene: usize) -> bool {
        scene % self.count == self.index
    }
}

/// Scene id string of scene `k`.
pub fn scene_id(k: usize) -> String {
    format!("{k:06}")
}

/// Deterministic seed and room type of scene `k` among the standard room types.
pub fn scene_seed(seed: u64, k: usize) -> (u64, RoomType) {
    scene_seed_among(seed, k, &RoomType::STANDARD)
}

/// Deterministic seed and room type of scene `k`, the type drawn from `types` (not empty).
pub fn scene_seed_among(seed: u64, k: usize, types: &[RoomType]) -> (u64, RoomType) {
    let mut rng = SplitMix64::new(seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let s = rng.next_u64();
    (s, types[(rng.next_u64() % types.len() as u64) as usize])
}

/// Train / val / test scene ids: the last ~10 % of scenes are test, the ~10 % before them
/// validation (at least one each once there are three scenes).
pub fn splits(n: usize) -> BTreeMap<String, Vec<String>> {
    let held = if n >= 3 { n.div_ceil(10).max(1) } else { 0 };
    let mut m = BTreeMap::new();
    m.insert(
        "train".to_string(),
        (0..n - 2 * held).map(scene_id).collect(),
    );
    m.insert(
        "val".to_string(),
        (n - 2 * held..n - held).map(scene_id).collect(),
    );
    m.insert("test".to_string(), (n - held..n).map(scene_id).collect());
    m
}

/// What happened to one view (for progress reporting).
#[derive(Debug, Clone, Copy)]
pub struct ViewEvent {
    pub scene: usize,
    pub view: usize,
    /// Paths traced for this view (0 when skipped).
    pub samples: u64,
    pub skipped: bool,
}

/// Writes (or checks) `dataset.json` for `config`; fails when `out` holds a dataset made with
/// other settings.
pub fn prepare(out: &Path, config: &SynthConfig) -> Result<(), SynthError> {
    config.validate()?;
    let info_path = out.join("dataset.json");
    let mut info = DatasetInfo::new(serde_json::to_value(config).expect("settings serialise"));
    info.counts.insert("scenes".into(), config.scenes);
    info.counts
        .insert("views".into(), config.scenes * config.views);
    info.splits = splits(config.scenes);
    if info_path.exists() {
        let existing: DatasetInfo = read_json(&info_path)?;
        if existing.generator != info.generator {
            return Err(SynthError::Settings(format!(
                "{} holds a dataset made with other settings ({}); choose another --out or the same settings",
                info_path.display(),
                existing.generator
            )));
        }
        // A dataset of ours: temporaries of killed runs (dead process ids) can go.
        remove_stale_temporaries(out, None)?;
        return Ok(());
    }
    if out.exists()
        && std::fs::read_dir(out)
            .map(|mut d| d.next().is_some())
            .unwrap_or(false)
    {
        return Err(SynthError::Settings(format!(
            "{} exists, is not empty and holds no dataset.json; refusing to write into it",
            out.display()
        )));
    }
    write_info(out, &info)?;
    Ok(())
}

/// Generates the scenes of `shard`, calling `on_view` after every view.
pub fn generate_dataset(
    out: &Path,
    config: &SynthConfig,
    shard: Shard,
    on_view: &(dyn Fn(ViewEvent) + Sync),
) -> Result<(), SynthError> {
    prepare(out, config)?;
    for k in (0..config.scenes).filter(|&k| shard.contains(k)) {
        generate_scene(out, config, k, on_view)?;
    }
    Ok(())
}

/// Generates (or completes) scene `k`.
pub fn generate_scene(
    out: &Path,
    config: &SynthConfig,
    k: usize,
    on_view: &(dyn Fn(ViewEvent) + Sync),
) -> Result<(), SynthError> {
    let dir = out.join("scenes").join(scene_id(k));
    // A killed run leaves `.NAME.<pid>.tmp` files behind; those of dead processes go (a live
    // shard's are kept).
    remove_stale_temporaries(&dir, None)?;
    let (seed, room) = config.scene(k)?;
    let layout = generate_layout(seed, room);
    let scene = RenderScene::new(&layout.geometry);
    let kmat = config.scene_intrinsics(seed);
    let views = choose_styled_views(
        &layout,
        &scene,
        &kmat,
        config.views,
        config.baseline_kind()?,
        config.camera_style()?,
        seed,
    );
    // Exposure from a quick low-resolution preview of the first view, shared by all views.
    let preview_k = kmat.scaled_to((config.width / 4).max(8), (config.height / 4).max(8));
    let preview = scene.render(
        &preview_k,
        &views.poses[0],
        &RenderSettings {
            spp: 8,
            max_depth: config.max_depth,
            seed,
        },
    );
    let exposure = auto_exposure(&preview.radiance).clamp(0.05, 50.0);

    let scene_json = dir.join("scene.json");
    if !scene_json.exists() {
        let mut extra = BTreeMap::new();
        extra.insert("exposure".into(), serde_json::json!(exposure));
        extra.insert("baseline".into(), serde_json::json!(config.baseline));
        extra.insert("triangles".into(), serde_json::json!(scene.bvh.len()));
        let info = SceneInfo {
            seed,
            room_type: room.name().into(),
            polygon: layout.polygon.clone(),
            height: layout.height as f64,
            objects: layout.objects.clone(),
            lights: layout.lights.clone(),
            view_overlaps: views.overlaps.clone(),
            extra,
        };
        let gt = sample_surfaces(&layout.geometry, &scene, config.gt_spacing);
        write_ply(
            &dir.join("gt_points.ply"),
            &gt,
            PlyFormat::BinaryLittleEndian,
        )?;
        if config.export_obj {
            crate::obj::write_obj(&dir.join("scene.obj"), &layout.geometry)?;
        }
        write_json_atomic(&scene_json, &info)?;
    }
    for (v, pose) in views.poses.iter().enumerate() {
        let view_dir = dir.join("views").join(format!("{v:02}"));
        remove_stale_temporaries(&view_dir, None)?;
        if view_dir.join("camera.json").exists() {
            on_view(ViewEvent {
                scene: k,
                view: v,
                samples: 0,
                skipped: true,
            });
            continue;
        }
        let settings = RenderSettings {
            spp: config.spp,
            max_depth: config.max_depth,
            seed: seed ^ ((v as u64 + 1) << 40),
        };
        let r = scene.render(&kmat, pose, &settings);
        let radiance = if config.denoise {
            denoise(&r, &DenoiseSettings::default())
        } else {
            r.radiance.clone()
        };
        let rgb =
            ImageBuf::from_vec(r.width, r.height, tonemap(&radiance, exposure)).expect("sized");
        let depth = ImageBuf::from_vec(r.width, r.height, r.depth.clone()).expect("sized");
        let labels = ImageBuf::from_vec(r.width, r.height, r.label.clone()).expect("sized");
        // Optional extras: instance ids, camera-frame normals, albedo.
        let instance = ImageBuf::from_vec(
            r.width,
            r.height,
            r.instance.iter().map(|&i| i.min(65535) as u16).collect(),
        )
        .expect("sized");
        write_u16_png(&view_dir.join("instance.png"), &instance)?;
        let rot_t = pose.rotation.inverse().to_rotation_matrix();
        let normals: Vec<[u8; 3]> = r
            .normal
            .iter()
            .map(|n| {
                let c = rot_t * nalgebra::Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
                [c.x, c.y, c.z].map(|x| (((x + 1.0) * 0.5).clamp(0.0, 1.0) * 255.0).round() as u8)
            })
            .collect();
        write_rgb_png(
            &view_dir.join("normal.png"),
            &ImageBuf::from_vec(r.width, r.height, normals).expect("sized"),
        )?;
        let albedo: Vec<[u8; 3]> = r
            .albedo
            .iter()
            .map(|a| a.map(|c| (crate::texture::linear_to_srgb(c) * 255.0).round() as u8))
            .collect();
        write_rgb_png(
            &view_dir.join("albedo.png"),
            &ImageBuf::from_vec(r.width, r.height, albedo).expect("sized"),
        )?;
        let _ = write_gray_png;
        iternet_core::dataset::write_view(
            &view_dir,
            &Frame {
                rgb,
                depth,
                labels: Some(labels),
                camera: Camera {
                    intrinsics: kmat,
                    world_from_camera: *pose,
                },
            },
        )?;
        on_view(ViewEvent {
            scene: k,
            view: v,
            samples: r.samples,
            skipped: false,
        });
    }
    Ok(())
}

/// Path of a scene directory.
pub fn scene_dir(out: &Path, k: usize) -> PathBuf {
    out.join("scenes").join(scene_id(k))
}
