//! Outputs of a reconstruction: files on disk and the self-contained HTML report.
//!
//! The report inlines every picture as a base64 PNG and the 3D viewer — three.js r147 and its
//! OrbitControls, vendored under `assets/` and embedded at build time — with the fused cloud as
//! base64 arrays, so it opens offline from a single file. The viewer orbits and zooms, switches
//! between photo colours and semantic colours, hides classes, and reports its state in
//! `#viewer-status` (used by the headless-browser test).

use std::path::{Path, PathBuf};

use base64::Engine;
use image::ImageEncoder;
use iternet_core::camera::pose_to_rows;
use iternet_core::io;
use iternet_core::labels;
use iternet_core::outdir;
use iternet_core::ply::{PlyFormat, write_ply};
use iternet_core::{DepthMap, LabelMap, PointCloud, RgbImage};
use iternet_net::Iteration;
use iternet_register::fusion::ViewResult;
use iternet_views::scene::PlacedBy;
use iternet_views::twoview::PairReport;
use serde_json::json;

use crate::summary::{
    ClassCount, IntrinsicsSummary, IterationChange, Summary, TimingSummary, ViewSeconds,
    ViewSummary,
};
use crate::{ReconError, Reconstruction, ViewOutput, WriteOptions};

const THREE_JS: &str = include_str!("../assets/three-0.147.0.min.js");
const ORBIT_CONTROLS_JS: &str = include_str!("../assets/OrbitControls-0.147.0.js");
/// At most this many points go into the report's viewer (the PLY keeps all).
const VIEWER_MAX_POINTS: usize = 200_000;

/// PNG bytes of an image as a `data:` URI.
pub fn data_uri(img: &RgbImage) -> String {
    let bytes: Vec<u8> = img.data.iter().flatten().copied().collect();
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(
            &bytes,
            img.width as u32,
            img.height as u32,
            image::ExtendedColorType::Rgb8,
        )
        .expect("in-memory PNG encoding");
    format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(png)
    )
}

/// HTML-escapes text.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// 2nd and 98th percentile of the valid depths (the colour-map range).
pub fn depth_range(depth: &DepthMap) -> (f32, f32) {
    let mut v: Vec<f32> = depth
        .data
        .iter()
        .copied()
        .filter(|d| iternet_core::is_valid_depth(*d))
        .collect();
    if v.is_empty() {
        return (0.5, 5.0);
    }
    let last = (v.len() - 1) as f64;
    let [near, far] = iternet_core::ranks(&mut v, [0.02, 0.98].map(|q| (last * q) as usize));
    (near, far.max(near + 1e-3))
}

/// Writes depth (16-bit mm + colour map) and labels (ids + colour) of every iteration as
/// `{stem}_depth_k{k}.png`, `{stem}_depth_k{k}_color.png`, `{stem}_labels_k{k}.png` and
/// `{stem}_labels_k{k}_color.png`; one colour range (that of the last iteration) for all.
pub fn write_iterations(
    dir: &Path,
    stem: &str,
    iterations: &[Iteration],
) -> Result<Vec<PathBuf>, ReconError> {
    let range = iterations.last().map(|it| depth_range(&it.depth));
    write_iterations_in(dir, stem, iterations, range)
}

/// [`write_iterations`] with the depth colour range given. The iterations are encoded in
/// parallel (PNG compression is most of the time `reconstruct` spends writing); the files are
/// listed in order.
fn write_iterations_in(
    dir: &Path,
    stem: &str,
    iterations: &[Iteration],
    range: Option<(f32, f32)>,
) -> Result<Vec<PathBuf>, ReconError> {
    use rayon::prelude::*;
    let per_iteration = iterations
        .par_iter()
        .enumerate()
        .map(|(k, it)| -> Result<Vec<PathBuf>, ReconError> {
            let mut written = Vec::new();
            let p = dir.join(format!("{stem}_depth_k{k}.png"));
            io::write_depth_png(&p, &it.depth)?;
            written.push(p);
            let p = dir.join(format!("{stem}_depth_k{k}_color.png"));
            io::write_rgb_png(&p, &io::colorize_depth(&it.depth, range))?;
            written.push(p);
            if let Some(l) = &it.labels {
                let p = dir.join(format!("{stem}_labels_k{k}.png"));
                io::write_labels_png(&p, l)?;
                written.push(p);
                let p = dir.join(format!("{stem}_labels_k{k}_color.png"));
                io::write_rgb_png(&p, &io::colorize_labels(l))?;
                written.push(p);
            }
            Ok(written)
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(per_iteration.concat())
}

/// One view's pictures under `views/` (photo, every iteration, the fused depth), its entry of
/// `poses.json` and its summary.
fn write_view(
    r: &Reconstruction,
    out: &Path,
    i: usize,
    v: &ViewOutput,
    reg: &ViewResult,
) -> Result<(serde_json::Value, ViewSummary), ReconError> {
    let stem = format!("{i:02}_{}", v.input.name);
    io::write_rgb_png(
        &out.join("views").join(format!("{stem}_rgb.png")),
        &v.input.rgb,
    )?;
    let range = v.iterations.last().map(|it| depth_range(&it.depth));
    write_iterations_in(&out.join("views"), &stem, &v.iterations, range)?;
    if let Some(d) = &v.fused_depth {
        io::write_depth_png(
            &out.join("views").join(format!("{stem}_depth_fused.png")),
            d,
        )?;
        io::write_rgb_png(
            &out.join("views")
                .join(format!("{stem}_depth_fused_color.png")),
            &io::colorize_depth(d, range),
        )?;
    }
    let k = &v.input.intrinsics;
    let pose =
        json!({ "view": v.input.name, "T_first_from_view": reg.pose.as_ref().map(pose_to_rows) });
    let view = ViewSummary {
        name: v.input.name.clone(),
        width: v.input.rgb.width,
        height: v.input.rgb.height,
        intrinsics: IntrinsicsSummary {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            source: v.input.intrinsics_source.clone(),
        },
        cloud_points: v.cloud.len(),
        registered: reg.pose.is_some(),
        failure: reg.failure.clone(),
        fitness: reg.global.as_ref().map(|g| g.fitness),
        inlier_rmse_m: reg.global.as_ref().map(|g| g.inlier_rmse),
        local_labels: reg
            .local_labels
            .iter()
            .map(|(l, _)| labels::name(*l).to_string())
            .collect(),
        convergence: iteration_changes(&v.iterations),
        seconds: ViewSeconds {
            predict: r.timings.predict_per_view.get(i).copied(),
            cloud: r.timings.cloud_per_view.get(i).copied(),
        },
    };
    Ok((pose, view))
}

/// Change between consecutive iterations (a convergence measure that needs no ground truth):
/// mean |Δdepth| in metres and the fraction of pixels whose label changed.
pub fn iteration_changes(iterations: &[Iteration]) -> Vec<IterationChange> {
    let mut out = Vec::new();
    for k in 1..iterations.len() {
        let (a, b) = (&iterations[k - 1], &iterations[k]);
        let n = a.depth.len().max(1) as f64;
        let dd: f64 = a
            .depth
            .data
            .iter()
            .zip(&b.depth.data)
            .map(|(x, y)| (x - y).abs() as f64)
            .sum::<f64>()
            / n;
        let changed = match (&a.labels, &b.labels) {
            (Some(la), Some(lb)) => {
                Some(la.data.iter().zip(&lb.data).filter(|(x, y)| x != y).count() as f64 / n)
            }
            _ => None,
        };
        out.push(IterationChange {
            iteration: k,
            mean_abs_depth_change_m: dd,
            labels_changed_fraction: changed,
        });
    }
    out
}

fn class_histogram(cloud: &PointCloud) -> Vec<ClassCount> {
    let hist = cloud.label_histogram();
    (0..=40u8)
        .filter(|&l| hist[l as usize] > 0)
        .map(|l| ClassCount {
            id: l,
            name: labels::name(l).into(),
            points: hist[l as usize],
        })
        .collect()
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> ReconError + '_ {
    move |e| ReconError::Output {
        path: path.to_path_buf(),
        cause: e.to_string(),
    }
}

/// Writes all outputs of `r` into `dir` via a temporary sibling directory (see
/// [`Reconstruction::write`]). Returns the summary.
pub fn write_outputs(
    r: &Reconstruction,
    dir: &Path,
    force: bool,
    opts: &WriteOptions,
) -> Result<Summary, ReconError> {
    outdir::check_replaceable(dir, force)?;
    for stale in outdir::remove_stale(dir)? {
        tracing::info!("removed {} left by a killed run", stale.display());
    }
    let tmp = outdir::create_temp(dir, opts.command.as_deref().unwrap_or("reconstruct"))?;
    let result = std::fs::create_dir_all(tmp.join("views"))
        .map_err(io_err(&tmp))
        .and_then(|()| write_into(r, &tmp, opts));
    let summary = match result {
        Ok(s) => s,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    outdir::commit(&tmp, dir, force)?;
    Ok(summary)
}

fn write_into(r: &Reconstruction, out: &Path, opts: &WriteOptions) -> Result<Summary, ReconError> {
    let fused = r.fused();
    write_ply(&out.join("scene.ply"), fused, PlyFormat::BinaryLittleEndian)?;
    if opts.split_classes {
        std::fs::create_dir_all(out.join("classes")).map_err(io_err(out))?;
        for l in 0..=40u8 {
            let keep: Vec<usize> = (0..fused.len()).filter(|&i| fused.labels[i] == l).collect();
            if !keep.is_empty() {
                let part = fused.select(&keep);
                write_ply(
                    &out.join("classes").join(format!(
                        "{:02}_{}.ply",
                        l,
                        labels::name(l).replace(' ', "_")
                    )),
                    &part,
                    PlyFormat::BinaryLittleEndian,
                )?;
            }
        }
    }
    // The views' pictures are independent files: written in parallel.
    use rayon::prelude::*;
    let per_view: Vec<(serde_json::Value, ViewSummary)> = r
        .views
        .par_iter()
        .zip(&r.registration.views)
        .enumerate()
        .map(|(i, (v, reg))| write_view(r, out, i, v, reg))
        .collect::<Result<_, _>>()?;
    let (poses, views): (Vec<_>, Vec<_>) = per_view.into_iter().unzip();
    crate::write_json(&out.join("poses.json"), &json!(poses))?;
    let n_views = r.views.len().max(1) as f64;
    let summary = Summary {
        model: r.model.clone(),
        views,
        points: fused.len(),
        classes: class_histogram(fused),
        notices: r.notices.clone(),
        placement: r.placement.clone(),
        timings_s: TimingSummary {
            model_load: r.timings.model_load,
            predict_per_view: r.timings.predict_per_view.clone(),
            cloud_per_view: r.timings.cloud_per_view.clone(),
            features: r.timings.features,
            view_geometry: r.timings.view_geometry,
            stereo: r.timings.stereo,
            registration: r.timings.registration,
            total: r.timings.total,
            per_view_end_to_end: r.timings.total / n_views,
        },
        scene: opts.scene.clone(),
        evaluation: opts.evaluation.clone(),
        render_seconds: opts.render_seconds,
    };
    crate::write_json(&out.join("summary.json"), &summary)?;
    let html = render_html(r, &summary, opts);
    iternet_core::atomic::write_bytes_atomic(&out.join("report.html"), html.as_bytes())?;
    Ok(summary)
}

/// How view `view` was placed, in words (the report's "placed by" column); a feature-placed
/// view whose spanning-tree pair took the essential matrix's rotation, or came from guided
/// matching, says so.
fn placed_by_text(placed_by: &PlacedBy, view: usize, pairs: &[PairReport]) -> String {
    match placed_by {
        PlacedBy::Reference => "reference view".to_string(),
        PlacedBy::Features {
            parent,
            inliers,
            observations,
        } => {
            let pair = pairs
                .iter()
                .find(|p| (p.i, p.j) == (view.min(*parent), view.max(*parent)));
            match pair {
                Some(p) if p.from_guided => format!(
                    "features: {inliers} guided matches to view {parent} (matched near where a \
                     pose hypothesis put them; the best other pose explained {}), \
                     {observations} observations",
                    p.guided_runner_up.unwrap_or(0)
                ),
                Some(p) if p.from_essential => format!(
                    "features: {inliers} PnP inliers to view {parent} (that pair's rotation \
                     from the essential matrix: PnP's disagreed by {:.1}°), {observations} \
                     observations",
                    p.rotation_disagreement_deg.unwrap_or(0.0)
                ),
                _ => format!(
                    "features: {inliers} PnP inliers to view {parent}, {observations} \
                     observations"
                ),
            }
        }
        PlacedBy::Structure {
            parent,
            inliers,
            observations,
        } => {
            let refined = if *observations > 0 {
                format!("; translation refined from {observations} observations")
            } else {
                String::new()
            };
            format!(
                "room structure: rotation from vanishing points, {inliers} matches to view \
                 {parent}{refined}"
            )
        }
        PlacedBy::DepthRegistration {
            fitness,
            matches_agreeing,
            matches,
        } => format!(
            "depth-only registration (fitness {fitness:.2}; {matches_agreeing} of {matches} \
             descriptor matches agree)"
        ),
        PlacedBy::Unplaced { reason } => format!("unplaced: {reason}"),
    }
}

/// A label map in colour with the final depth's colour map, scaled for the report.
fn thumb(img: &RgbImage, width: usize) -> RgbImage {
    if img.width <= width {
        return img.clone();
    }
    let h = (img.height * width / img.width).max(1);
    img.resized(width, h)
}

fn label_thumb(l: &LabelMap, width: usize) -> RgbImage {
    let small = if l.width > width {
        l.resize_nearest(width, (l.height * width / l.width).max(1))
    } else {
        l.clone()
    };
    io::colorize_labels(&small)
}

fn legend(classes: &[ClassCount]) -> String {
    let mut h = String::from("<div class=\"legend\">");
    for c in classes {
        let id = c.id;
        let [cr, cg, cb] = labels::color(id);
        let light = 0.299 * cr as f64 + 0.587 * cg as f64 + 0.114 * cb as f64 > 140.0;
        h.push_str(&format!(
            "<span style=\"background:rgb({cr},{cg},{cb});color:{}\">{} ({})</span>",
            if light { "#000" } else { "#fff" },
            esc(&c.name),
            c.points
        ));
    }
    h.push_str("</div>");
    h
}

/// The viewer's data: positions in a y-up frame (x, −y, −z of the first camera), photo
/// colours, label ids and the label colour table.
fn viewer_data(cloud: &PointCloud) -> serde_json::Value {
    let n = cloud.len();
    let step = n.div_ceil(VIEWER_MAX_POINTS).max(1);
    let mut pos = Vec::with_capacity(n / step * 12);
    let mut rgb = Vec::with_capacity(n / step * 3);
    let mut lab = Vec::with_capacity(n / step);
    for i in (0..n).step_by(step) {
        let p = cloud.points[i];
        for c in [p.x, -p.y, -p.z] {
            pos.extend_from_slice(&c.to_le_bytes());
        }
        rgb.extend_from_slice(&cloud.colors[i]);
        lab.push(cloud.labels[i]);
    }
    let b64 = |v: &[u8]| base64::engine::general_purpose::STANDARD.encode(v);
    let names: Vec<&str> = (0..=40u8).map(labels::name).collect();
    let lut: Vec<[u8; 3]> = (0..=40u8).map(labels::color).collect();
    json!({ "pos": b64(&pos), "rgb": b64(&rgb), "lab": b64(&lab), "lut": lut, "names": names })
}

const VIEWER_JS: &str = r#"
(function () {
  var status = document.getElementById('viewer-status');
  var errors = [];
  function report(msg) { errors.push(String(msg)); status.textContent = 'error: ' + errors.join('; '); }
  window.addEventListener('error', function (e) { report(e.message); });
  try {
    var D = JSON.parse(document.getElementById('cloud-data').textContent);
    function bytes(s) { var b = atob(s), a = new Uint8Array(b.length); for (var i = 0; i < b.length; i++) a[i] = b.charCodeAt(i); return a; }
    var pos = new Float32Array(bytes(D.pos).buffer), rgb = bytes(D.rgb), lab = bytes(D.lab), n = lab.length;
    var sem = new Uint8Array(n * 3);
    for (var i = 0; i < n; i++) { var c = D.lut[lab[i]]; sem[3 * i] = c[0]; sem[3 * i + 1] = c[1]; sem[3 * i + 2] = c[2]; }
    var geom = new THREE.BufferGeometry();
    geom.setAttribute('position', new THREE.BufferAttribute(pos, 3));
    var colPhoto = new THREE.BufferAttribute(rgb, 3, true), colSem = new THREE.BufferAttribute(sem, 3, true);
    geom.setAttribute('color', colPhoto);
    geom.computeBoundingSphere();
    var bs = geom.boundingSphere, r = Math.max(bs.radius, 0.5);
    var box = document.getElementById('viewer');
    var W = box.clientWidth || 800, H = box.clientHeight || 540;
    var renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    renderer.setPixelRatio(window.devicePixelRatio || 1);
    renderer.setSize(W, H);
    renderer.setClearColor(0x20232a);
    box.appendChild(renderer.domElement);
    var scene = new THREE.Scene();
    var mat = new THREE.PointsMaterial({ size: Math.max(0.012, r / 250), vertexColors: true });
    scene.add(new THREE.Points(geom, mat));
    var camera = new THREE.PerspectiveCamera(60, W / H, r / 500, r * 50);
    // Start just behind the first photo's camera (the origin, looking down −z), a little above.
    camera.position.set(0, 0.25 * r, 0.6 * r);
    var controls = new THREE.OrbitControls(camera, renderer.domElement);
    controls.target.copy(bs.center);
    controls.update();
    function render() { renderer.render(scene, camera); }
    controls.addEventListener('change', render);
    window.addEventListener('resize', function () { W = box.clientWidth; camera.aspect = W / H; camera.updateProjectionMatrix(); renderer.setSize(W, H); render(); });
    var hidden = {};
    function rebuildIndex() {
      var idx = [];
      for (var i = 0; i < n; i++) if (!hidden[lab[i]]) idx.push(i);
      geom.setIndex(idx.length === n ? null : idx);
      render();
    }
    var btn = document.getElementById('toggle-colour');
    btn.addEventListener('click', function () {
      var toSem = geom.getAttribute('color') === colPhoto;
      geom.setAttribute('color', toSem ? colSem : colPhoto);
      btn.textContent = toSem ? 'Show photo colours' : 'Show semantic colours';
      render();
    });
    document.querySelectorAll('#class-toggles input').forEach(function (cb) {
      cb.addEventListener('change', function () { hidden[+cb.dataset.label] = !cb.checked; rebuildIndex(); });
    });
    render();
    var gl = renderer.getContext(), px = new Uint8Array(4 * W * H);
    gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, px);
    var lit = 0;
    for (var j = 0; j < px.length; j += 4) if (Math.abs(px[j] - 0x20) + Math.abs(px[j + 1] - 0x23) + Math.abs(px[j + 2] - 0x2a) > 30) lit++;
    // The status stays in the DOM for the headless-browser test; a person sees it only when
    // something went wrong.
    if (errors.length === 0) {
      status.textContent = 'ok points=' + n + ' lit_pixels=' + lit + ' of ' + (W * H);
      status.parentNode.style.display = 'none';
    }
  } catch (e) { report(e && e.stack ? e.stack : e); }
})();
"#;

fn render_html(r: &Reconstruction, summary: &Summary, opts: &WriteOptions) -> String {
    let title = opts
        .title
        .clone()
        .unwrap_or_else(|| format!("IterNet reconstruction ({} photos)", r.views.len()));
    let mut h = String::new();
    h.push_str(&format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>{t}</title><style>\
         body{{font-family:system-ui,sans-serif;margin:2em;color:#222;max-width:1400px}}img{{border:1px solid #ccc}}\
         table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}}\
         .row{{display:flex;gap:8px;align-items:flex-start;margin-bottom:8px;flex-wrap:wrap}}.row figure{{margin:0}}\
         .views{{display:grid;grid-template-columns:repeat(4,minmax(0,1fr));gap:8px;margin-bottom:12px}}.views figure{{margin:0}}.views img{{width:100%;height:auto}}figcaption{{font-size:80%;color:#555}}\
         .legend span{{display:inline-block;margin:2px 6px;padding:2px 6px;border-radius:3px}}\
         .note{{background:#fff7e0;padding:8px;border-left:4px solid #e0a000}}#viewer{{width:100%;height:540px;background:#20232a}}\
         #class-toggles label{{display:inline-block;margin:2px 8px 2px 0;font-size:90%}}#viewer-status{{font-size:80%;color:#555}}</style></head><body><h1>{t}</h1>",
        t = esc(&title)
    ));
    h.push_str(&format!(
        "<p>Model: {}. Points in the fused scene: {}.</p>",
        esc(&r.model),
        r.fused().len()
    ));
    if let Some(n) = &opts.note {
        h.push_str(&format!("<p class=\"note\">{}</p>", esc(n)));
    }
    for n in &r.notices {
        h.push_str(&format!("<p class=\"note\">{}</p>", esc(n)));
    }

    // 3D viewer first: it is what people come for.
    let classes = &summary.classes;
    h.push_str("<h2>3D scene</h2><p>Drag to orbit, scroll to zoom, right-drag to pan. <button id=\"toggle-colour\">Show semantic colours</button></p><div id=\"class-toggles\">Classes: ");
    for c in classes {
        let id = c.id;
        let [cr, cg, cb] = labels::color(id);
        h.push_str(&format!(
            "<label><input type=\"checkbox\" checked data-label=\"{id}\"><span style=\"background:rgb({cr},{cg},{cb});padding:0 6px;margin:0 3px\">&nbsp;</span>{}</label>",
            esc(&c.name)
        ));
    }
    h.push_str("</div><div id=\"viewer\"></div><div><pre id=\"viewer-status\">viewer not started (JavaScript disabled?)</pre></div>");
    h.push_str(&format!(
        "<script type=\"application/json\" id=\"cloud-data\">{}</script>",
        viewer_data(r.fused())
    ));
    h.push_str("<script>");
    h.push_str(THREE_JS);
    h.push_str("</script><script>");
    h.push_str(ORBIT_CONTROLS_JS);
    h.push_str("</script><script>");
    h.push_str(VIEWER_JS);
    h.push_str("</script>");

    h.push_str("<h2>Photos, predicted depth and labels</h2>");
    for v in &r.views {
        let last = v.iterations.last().expect("at least one iteration");
        let range = depth_range(&last.depth);
        h.push_str(&format!(
            "<div class=\"views\"><figure><img src=\"{}\"><figcaption>{} ({}×{}; intrinsics: {})</figcaption></figure>\
             <figure><img src=\"{}\"><figcaption>depth {:.2}–{:.2} m</figcaption></figure>",
            data_uri(&thumb(&v.input.rgb, 320)),
            esc(&v.input.name),
            v.input.rgb.width,
            v.input.rgb.height,
            esc(&v.input.intrinsics_source),
            data_uri(&thumb(&io::colorize_depth(&last.depth, Some(range)), 320)),
            range.0,
            range.1
        ));
        if let Some(d) = &v.fused_depth {
            h.push_str(&format!(
                "<figure><img src=\"{}\"><figcaption>depth fused into the scene (corrected; \
                 multi-view stereo where the photos are sure), same colours</figcaption></figure>",
                data_uri(&thumb(&io::colorize_depth(d, Some(range)), 320))
            ));
        }
        if let Some(l) = &last.labels {
            h.push_str(&format!(
                "<figure><img src=\"{}\"><figcaption>labels</figcaption></figure>",
                data_uri(&label_thumb(l, 320))
            ));
        }
        h.push_str("</div>");
    }
    h.push_str("<p>Classes (points in the fused scene):</p>");
    h.push_str(&legend(classes));

    h.push_str("<h2>Convergence of the alternating inference</h2><p>Each row is one photo; columns are iterations k = 0..K (k = 0: depth from RGB alone). The table gives the change from the previous iteration.</p>");
    for v in &r.views {
        let range = depth_range(&v.iterations.last().expect("iterations").depth);
        h.push_str(&format!(
            "<div class=\"row\"><b style=\"width:8em\">{}</b>",
            esc(&v.input.name)
        ));
        for (k, it) in v.iterations.iter().enumerate() {
            h.push_str(&format!(
                "<figure><img src=\"{}\">{}<figcaption>k = {k}</figcaption></figure>",
                data_uri(&thumb(&io::colorize_depth(&it.depth, Some(range)), 160)),
                it.labels.as_ref().map_or(String::new(), |l| format!(
                    "<br><img src=\"{}\">",
                    data_uri(&label_thumb(l, 160))
                ))
            ));
        }
        h.push_str("</div>");
    }
    h.push_str("<table><tr><th>view</th><th>iteration</th><th>mean |Δdepth| (cm)</th><th>labels changed %</th></tr>");
    for v in &summary.views {
        for c in &v.convergence {
            h.push_str(&format!(
                "<tr><td>{}</td><td>{}</td><td>{:.2}</td><td>{}</td></tr>",
                esc(&v.name),
                c.iteration,
                100.0 * c.mean_abs_depth_change_m,
                c.labels_changed_fraction
                    .map_or("—".into(), |f| format!("{:.2}", 100.0 * f))
            ));
        }
    }
    h.push_str("</table>");
    let evaluation = summary.evaluation.as_ref();
    if let Some(rows) = evaluation.map(|e| &e.per_iteration) {
        h.push_str("<p>Against the known ground truth (demo):</p><table><tr><th>iteration</th><th>depth rel</th><th>depth rms (m)</th><th>pixel acc %</th><th>mIoU %</th></tr>");
        for row in rows {
            h.push_str(&format!(
                "<tr><td>{}</td><td>{:.4}</td><td>{:.4}</td><td>{}</td><td>{}</td></tr>",
                row.iteration,
                row.depth.rel,
                row.depth.rms,
                row.seg
                    .as_ref()
                    .map_or("—".into(), |s| format!("{:.2}", s.pixel_acc)),
                row.seg
                    .as_ref()
                    .map_or("—".into(), |s| format!("{:.2}", s.miou))
            ));
        }
        h.push_str("</table>");
    }

    h.push_str("<h2>Registration</h2><table><tr><th>view</th><th>registered</th><th>fitness</th><th>inlier RMSE (cm)</th><th>points</th><th>labels refined locally</th>");
    let truth = evaluation.map(|e| &e.pose_errors);
    if truth.is_some() {
        h.push_str("<th>rotation error (°)</th><th>translation error (cm)</th>");
    }
    h.push_str("</tr>");
    for (i, v) in summary.views.iter().enumerate() {
        h.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td style=\"text-align:left\">{}</td>",
            esc(&v.name),
            if v.registered { if i == 0 { "reference" } else { "yes" } } else { "no" },
            v.fitness.map_or("—".into(), |f| format!("{f:.3}")),
            v.inlier_rmse_m.map_or("—".into(), |f| format!("{:.2}", 100.0 * f)),
            v.cloud_points,
            esc(&v.local_labels.join(", "))
        ));
        if let Some(t) = truth {
            let e = t.get(i).copied().flatten();
            h.push_str(&format!(
                "<td>{}</td><td>{}</td>",
                e.map_or("—".into(), |e| format!("{:.2}", e.rotation_deg)),
                e.map_or("—".into(), |e| format!("{:.2}", 100.0 * e.translation_m))
            ));
        }
        h.push_str("</tr>");
    }
    h.push_str("</table>");
    if let Some(p) = &summary.placement {
        h.push_str(
            "<h2>How each view was placed</h2><p>Image features place the views; each view's \
             predicted depth is corrected by the fitted scale and shift; the 7D ICP may only \
             polish within the guard; then the placed photos are matched densely (multi-view \
             stereo with the corrected depth as the prior) and the pixels where the match is \
             sure take the stereo depth before fusion.</p><table><tr><th>view</th><th>placed by</th>\
             <th>confidence</th><th>keypoints</th><th>median reprojection (px)</th>\
             <th>depth correction</th><th>stereo depth</th><th>room frame (vanishing points)</th><th>ICP polish</th></tr>",
        );
        for (index, (v, pv)) in summary.views.iter().zip(&p.views).enumerate() {
            let mut by = placed_by_text(&pv.placed_by, index, &p.pairs);
            // An unplaced view's reason says it already; a depth-only one tells it here.
            if let (Some(why), PlacedBy::DepthRegistration { .. }) =
                (&pv.feature_pose_refused, &pv.placed_by)
            {
                by += &format!("; {why}");
            }
            h.push_str(&format!(
                "<tr><td>{}</td><td style=\"text-align:left\">{}</td><td>{}</td><td>{}</td><td>{}</td>\
                 <td>d′ = {:.3}·d {:+.3} m</td><td>{}</td><td style=\"text-align:left\">{}</td>\
                 <td style=\"text-align:left\">{}</td></tr>",
                esc(&v.name),
                esc(&by),
                pv.confidence,
                pv.keypoints,
                pv.median_reprojection_px
                    .map_or("—".into(), |e| format!("{e:.2}")),
                pv.correction.scale,
                pv.correction.shift,
                pv.stereo.map_or("—".to_string(), |st| format!(
                    "{:.0} % of pixels (median change {:.1} %; {} other views)",
                    100.0 * st.accepted_fraction,
                    100.0 * st.median_change,
                    st.sources
                )),
                esc(&pv.room_frame.map_or("none found".to_string(), |f| {
                    format!(
                        "{} wall segments, {:.0} % of segments explained{}",
                        f.wall_segments,
                        100.0 * f.explained,
                        f.rotation_prior_deg
                            .map_or(String::new(), |s| format!("; rotation held to it (σ {s}°)"))
                    )
                })),
                esc(pv.polish.as_ref().map_or("—", |p| p.reason.as_str()))
            ));
        }
        h.push_str("</table>");
    }
    if let Some(m) = evaluation.map(|e| &e.reconstruction) {
        h.push_str(&format!(
            "<h2>Reconstruction vs ground truth (τ = {:.2} m)</h2><table><tr><th>accuracy (cm)</th><th>completeness %</th><th>precision %</th><th>recall %</th><th>F-score %</th></tr>\
             <tr><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td></tr></table>",
            m.threshold,
            100.0 * m.accuracy,
            m.completeness,
            m.precision,
            m.recall,
            m.fscore
        ));
    }
    let t = &summary.timings_s;
    h.push_str("<h2>Timings</h2><table><tr><th>stage</th><th>seconds</th></tr>");
    for (name, v) in [
        ("model load", t.model_load),
        (
            "IterNet (all views)",
            t.predict_per_view.iter().sum::<f64>(),
        ),
        ("clouds (all views)", t.cloud_per_view.iter().sum::<f64>()),
        ("registration + fusion", t.registration),
        ("total", t.total),
        ("per view, end to end", t.per_view_end_to_end),
    ] {
        h.push_str(&format!(
            "<tr><td style=\"text-align:left\">{name}</td><td>{v:.2}</td></tr>"
        ));
    }
    h.push_str("</table><p>Files: <code>scene.ply</code> (x y z, red green blue, NYU-40 label, view; first camera's frame: x right, y down, z forward; opens in MeshLab, CloudCompare, Open3D), <code>poses.json</code>, <code>summary.json</code>, <code>views/</code> (per-view depth in millimetres and label ids for every iteration).</p></body></html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(i: usize, j: usize, from_essential: bool, from_guided: bool) -> PairReport {
        PairReport {
            pnp_inliers: 30,
            essential_inliers: Some(35),
            homography_inliers: Some(10),
            rotation_disagreement_deg: Some(7.3),
            accepted: true,
            from_essential,
            from_guided,
            guided_runner_up: from_guided.then_some(9),
            ..PairReport::new(i, j, 60)
        }
    }

    #[test]
    fn a_view_placed_over_an_essential_matrix_or_guided_pair_says_so() {
        let by = PlacedBy::Features {
            parent: 0,
            inliers: 30,
            observations: 120,
        };
        let pairs = [
            pair(0, 1, false, false),
            pair(0, 2, true, false),
            pair(0, 3, false, true),
        ];
        let two = placed_by_text(&by, 2, &pairs);
        assert!(
            two.contains("essential matrix") && two.contains("7.3°"),
            "{two}"
        );
        let one = placed_by_text(&by, 1, &pairs);
        assert!(!one.contains("essential"), "{one}");
        assert!(
            one.starts_with("features: 30 PnP inliers to view 0"),
            "{one}"
        );
        let three = placed_by_text(&by, 3, &pairs);
        assert!(
            three.starts_with("features: 30 guided matches to view 0")
                && three.contains("explained 9"),
            "{three}"
        );
    }
}
