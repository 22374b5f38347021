//! Sequential multi-view registration, the local per-label stage and fusion (paper §III-C).

use crate::RegisterError;
use crate::filter::{FilterConfig, filter_view};
use crate::global::{GlobalConfig, global_register, view_gravity};
use crate::icp::{
    IcpConfig, Method, RegistrationResult, Target, register_leashed, register_prepared,
};
use iternet_core::{PointCloud, Pose};
use iternet_geometry::rigid::pose_error;
use iternet_geometry::spatial::LabelIndex;
use rayon::prelude::*;

/// Settings of the multi-view pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct PipelineConfig {
    pub icp: IcpConfig,
    pub method: Method,
    /// Run the local per-label stage after the global alignment.
    pub local: bool,
    /// A label subset is refined only with at least this many points in source and target.
    pub local_min_points: usize,
    /// A label's local transform is rejected if it moves more than this from the global
    /// one (degrees, metres) — the guard against degenerate subsets (a single plane slides).
    pub local_max_deviation: (f64, f64),
    /// A label's ICP stops once it is this many times beyond `local_max_deviation` (it would
    /// be rejected there, and a sliding subset does not come back).
    pub local_leash: f64,
    /// Same-label points closer than this are averaged when fusing (m).
    pub fusion_radius: f32,
    /// With `Some`, each view is also initialised by the FPFH + RANSAC global registration
    /// (label-aware, gravity-constrained); the ICP result with the higher fitness of the two
    /// starts (previous view's pose, global estimate) is kept.
    pub global_init: Option<GlobalConfig>,
    /// Plane-constraint filtering and outlier removal of each view before registration.
    pub filter: Option<FilterConfig>,
    /// Use the global initialiser's pose as it is, without ICP (the "FPFH + RANSAC alone"
    /// baseline, in the role of the paper's 4PCS); needs `global_init`.
    pub ransac_only: bool,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            icp: IcpConfig::default(),
            method: Method::SevenD,
            local: true,
            local_min_points: 200,
            local_max_deviation: (5.0, 0.15),
            local_leash: 4.0,
            fusion_radius: 0.015,
            global_init: None,
            filter: None,
            ransac_only: false,
        }
    }
}

/// How one view was registered.
#[derive(Debug, Clone)]
pub struct ViewResult {
    /// Estimated `T_first_from_view` (identity for the first view); `None` if unregistered.
    pub pose: Option<Pose>,
    /// The registration found for the view (kept also when a guard rejected it: `pose` is
    /// then `None`).
    pub global: Option<RegistrationResult>,
    /// Labels refined by the local stage, with their accepted transforms.
    pub local_labels: Vec<(u8, Pose)>,
    /// Why the view could not be registered, if it could not.
    pub failure: Option<String>,
}

/// The fused scene and the per-view results.
#[derive(Debug, Clone)]
pub struct PipelineResult {
    pub fused: PointCloud,
    pub views: Vec<ViewResult>,
}

/// The local stage: refines each label's subset of `source` from `global`; returns the
/// accepted per-label transforms.
pub fn local_refine(
    source: &PointCloud,
    target: &PointCloud,
    global: &Pose,
    cfg: &PipelineConfig,
) -> Vec<(u8, Pose)> {
    // Starting from the global pose, only the final (exact, 5 cm) stage is needed.
    let icp = IcpConfig {
        coarse_gates: Vec::new(),
        ..cfg.icp.clone()
    };
    let hs = source.label_histogram();
    let ht = target.label_histogram();
    let labels: Vec<u8> = (0..=40u8)
        .filter(|&l| {
            hs[l as usize] >= cfg.local_min_points && ht[l as usize] >= cfg.local_min_points
        })
        .collect();
    // Each label's registration is independent of the others': in parallel, in label order.
    labels
        .into_par_iter()
        .filter_map(|label| {
            let pick = |c: &PointCloud| {
                c.select(
                    &(0..c.len())
                        .filter(|&i| c.labels[i] == label)
                        .collect::<Vec<_>>(),
                )
            };
            let (s, t) = (pick(source), pick(target));
            let prepared = Target::for_config(&t, cfg.method, &icp);
            let (max_rot, max_tr) = cfg.local_max_deviation;
            let leash = |p: &Pose| {
                let (rot, tr) = pose_error(p, global);
                rot <= cfg.local_leash * max_rot && tr <= cfg.local_leash * max_tr
            };
            let r = register_leashed(&s, &prepared, global, &icp, cfg.method, &leash).ok()?;
            let (rot, tr) = pose_error(&r.transformation, global);
            let kept = rot <= max_rot && tr <= max_tr && r.fitness >= 0.3;
            tracing::debug!(
                "local stage, label {label}: moves {rot:.2}° / {:.1} cm, fitness {:.2}, {} \
                 iterations{}: {}",
                tr * 100.0,
                r.fitness,
                r.iterations,
                if r.left_leash {
                    " (left the leash)"
                } else {
                    ""
                },
                if kept { "kept" } else { "refused" }
            );
            kept.then_some((label, r.transformation))
        })
        .collect()
}

/// Applies per-label transforms (global for the others) to `source`.
pub fn apply_local(source: &PointCloud, global: &Pose, local: &[(u8, Pose)]) -> PointCloud {
    let mut out = source.clone();
    let mut table = [*global; 256];
    for (l, p) in local {
        table[*l as usize] = *p;
    }
    for i in 0..out.len() {
        out.points[i] =
            (table[out.labels[i] as usize] * source.points[i].cast::<f64>()).cast::<f32>();
    }
    if let Some(normals) = &mut out.normals {
        for (i, n) in normals.iter_mut().enumerate() {
            *n = (table[source.labels[i] as usize].rotation * n.cast::<f64>()).cast::<f32>();
        }
    }
    out
}

/// Fuses `source` (already in the target frame) into `target`: each source point with a
/// same-label target point within `radius` is averaged into it (running mean), the rest is
/// appended. `weights` holds the number of observations averaged into each target point.
pub fn fuse(target: &mut PointCloud, weights: &mut Vec<u32>, source: &PointCloud, radius: f32) {
    let index = LabelIndex::new(&target.points, &target.labels);
    let n0 = target.len();
    let mut matched = vec![false; n0];
    let mut appended = Vec::new();
    for i in 0..source.len() {
        let p = source.points[i];
        let best = index
            .within(source.labels[i], &p, radius)
            .into_iter()
            .filter(|(j, _)| !matched[*j])
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((j, _)) => {
                matched[j] = true;
                let w = weights[j] as f32;
                target.points[j] =
                    nalgebra::Point3::from((target.points[j].coords * w + p.coords) / (w + 1.0));
                weights[j] += 1;
            }
            None => appended.push(i),
        }
    }
    let extra = source.select(&appended);
    target.append(&extra);
    weights.extend(std::iter::repeat_n(1, extra.len()));
}

/// Registers `views` (each in its own camera frame) in order against the fused cloud of the
/// views before, starting each from the previous view's estimate, and fuses them in the first
/// view's frame. A view that cannot be registered is reported and left out.
pub fn register_views(
    views: &[PointCloud],
    cfg: &PipelineConfig,
) -> Result<PipelineResult, RegisterError> {
    let filtered: Vec<PointCloud>;
    let views = match &cfg.filter {
        Some(fc) => {
            filtered = views.iter().map(|v| filter_view(v, fc).0).collect();
            filtered.as_slice()
        }
        None => views,
    };
    let Some(first) = views.first() else {
        return Err(RegisterError::Degenerate("no view to register".into()));
    };
    let mut fused = first.clone();
    fused.set_view(0);
    let mut weights = vec![1u32; fused.len()];
    let mut results = vec![ViewResult {
        pose: Some(Pose::identity()),
        global: None,
        local_labels: vec![],
        failure: None,
    }];
    let mut last_pose = Pose::identity();
    let gravity0 = cfg.global_init.as_ref().map(|_| view_gravity(first));
    for (vi, view) in views.iter().enumerate().skip(1) {
        // The global initialiser runs once per view: as the RANSAC baseline's answer, or as a
        // second ICP start.
        let global = match (&cfg.global_init, gravity0) {
            (Some(gc), Some(g0)) => Some(global_register(
                view,
                &fused,
                Some((view_gravity(view), g0)),
                gc,
            )),
            _ => None,
        };
        if cfg.ransac_only {
            match global {
                Some(Ok((pose, _))) => {
                    let mut registered = view.transformed(&pose);
                    registered.set_view(vi as u8);
                    fuse(&mut fused, &mut weights, &registered, cfg.fusion_radius);
                    last_pose = pose;
                    results.push(ViewResult {
                        pose: Some(pose),
                        global: None,
                        local_labels: vec![],
                        failure: None,
                    });
                }
                Some(Err(e)) => results.push(ViewResult {
                    pose: None,
                    global: None,
                    local_labels: vec![],
                    failure: Some(e.to_string()),
                }),
                None => results.push(ViewResult {
                    pose: None,
                    global: None,
                    local_labels: vec![],
                    failure: Some("the RANSAC baseline needs a global initialiser".into()),
                }),
            }
            continue;
        }
        let target = Target::for_config(&fused, cfg.method, &cfg.icp);
        let mut starts = vec![last_pose];
        match global {
            Some(Ok((pose, _))) => starts.push(pose),
            Some(Err(e)) => tracing::debug!("view {vi}: global initialiser failed: {e}"),
            None => {}
        }
        let mut best: Option<RegistrationResult> = None;
        let mut last_error = None;
        for start in &starts {
            match register_prepared(view, &target, start, &cfg.icp, cfg.method) {
                Ok(r) => {
                    if best.as_ref().is_none_or(|b| r.fitness > b.fitness) {
                        best = Some(r);
                    }
                }
                Err(e) => last_error = Some(e.to_string()),
            }
        }
        drop(target);
        match best {
            Some(global) => {
                let pose = global.transformation;
                let local = if cfg.local {
                    local_refine(view, &fused, &pose, cfg)
                } else {
                    Vec::new()
                };
                let mut registered = apply_local(view, &pose, &local);
                registered.set_view(vi as u8);
                fuse(&mut fused, &mut weights, &registered, cfg.fusion_radius);
                last_pose = pose;
                results.push(ViewResult {
                    pose: Some(pose),
                    global: Some(global),
                    local_labels: local,
                    failure: None,
                });
            }
            None => results.push(ViewResult {
                pose: None,
                global: None,
                local_labels: vec![],
                failure: last_error,
            }),
        }
    }
    Ok(PipelineResult {
        fused,
        views: results,
    })
}
