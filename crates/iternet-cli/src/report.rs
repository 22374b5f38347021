//! The self-contained HTML report (images inlined as base64 PNG; no network at view time).

use base64::Engine;
use image::ImageEncoder;
use iternet_core::RgbImage;

pub struct ViewImages {
    pub name: String,
    pub rgb: RgbImage,
    pub depth: RgbImage,
    pub labels: RgbImage,
}

pub struct Report {
    pub title: String,
    pub note: String,
    pub views: Vec<ViewImages>,
    pub top_rgb: RgbImage,
    pub top_labels: RgbImage,
    pub summary: serde_json::Value,
}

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

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

pub fn render(r: &Report) -> String {
    let mut h = String::new();
    h.push_str(&format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>{t}</title><style>\
         body{{font-family:system-ui,sans-serif;margin:2em;color:#222}}img{{image-rendering:pixelated;border:1px solid #ccc}}\
         table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}}\
         .row{{display:flex;gap:8px;align-items:flex-start;margin-bottom:8px}}.legend span{{display:inline-block;margin:2px 6px;padding:2px 6px;border-radius:3px}}\
         .note{{background:#fff7e0;padding:8px;border-left:4px solid #e0a000}}</style></head><body><h1>{t}</h1><p class=\"note\">{n}</p>",
        t = esc(&r.title),
        n = esc(&r.note)
    ));
    h.push_str("<h2>Views: photo | depth | labels</h2>");
    for v in &r.views {
        h.push_str(&format!(
            "<div class=\"row\"><b style=\"width:5em\">{}</b><img src=\"{}\"><img src=\"{}\"><img src=\"{}\"></div>",
            esc(&v.name),
            data_uri(&v.rgb),
            data_uri(&v.depth),
            data_uri(&v.labels)
        ));
    }
    h.push_str(
        "<h2>Fused scene, seen from above (colour | semantic classes)</h2><div class=\"row\">",
    );
    h.push_str(&format!(
        "<img src=\"{}\"><img src=\"{}\"></div>",
        data_uri(&r.top_rgb),
        data_uri(&r.top_labels)
    ));
    if let Some(classes) = r.summary["classes"].as_array() {
        h.push_str("<div class=\"legend\">");
        for c in classes {
            let id = c["id"].as_u64().unwrap_or(0) as u8;
            let [cr, cg, cb] = iternet_core::labels::color(id);
            let light = 0.299 * cr as f64 + 0.587 * cg as f64 + 0.114 * cb as f64 > 140.0;
            h.push_str(&format!(
                "<span style=\"background:rgb({cr},{cg},{cb});color:{}\">{} ({})</span>",
                if light { "#000" } else { "#fff" },
                esc(c["name"].as_str().unwrap_or("")),
                c["points"]
            ));
        }
        h.push_str("</div>");
    }
    h.push_str("<h2>Registration (estimated vs true pose of each view)</h2><table><tr><th>view</th><th>rotation error (°)</th><th>translation error (cm)</th><th>fitness</th><th>RMSE (cm)</th><th>labels refined locally</th></tr>");
    if let Some(views) = r.summary["registration"].as_array() {
        for v in views {
            let e = &v["error"];
            h.push_str(&format!(
                "<tr><td>{}</td><td>{:.3}</td><td>{:.2}</td><td>{}</td><td>{}</td><td style=\"text-align:left\">{}</td></tr>",
                esc(v["view"].as_str().unwrap_or("")),
                e["rotation_deg"].as_f64().unwrap_or(f64::NAN),
                100.0 * e["translation_m"].as_f64().unwrap_or(f64::NAN),
                v["global"]["fitness"].as_f64().map_or("—".into(), |f| format!("{f:.3}")),
                v["global"]["inlier_rmse"].as_f64().map_or("—".into(), |f| format!("{:.2}", 100.0 * f)),
                v["local_labels"].as_array().map_or(String::new(), |a| a.iter().filter_map(|x| x.as_str()).collect::<Vec<_>>().join(", "))
            ));
        }
    }
    h.push_str("</table>");
    let m = &r.summary["reconstruction"];
    h.push_str(&format!(
        "<h2>Reconstruction vs ground truth (τ = {:.2} m)</h2><table><tr><th>accuracy (cm)</th><th>completeness %</th><th>precision %</th><th>F-score %</th><th>points</th></tr>\
         <tr><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td><td>{}</td></tr></table>",
        m["threshold"].as_f64().unwrap_or(0.1),
        100.0 * m["accuracy"].as_f64().unwrap_or(f64::NAN),
        m["completeness"].as_f64().unwrap_or(f64::NAN),
        m["precision"].as_f64().unwrap_or(f64::NAN),
        m["fscore"].as_f64().unwrap_or(f64::NAN),
        m["n_pred"]
    ));
    let t = &r.summary["timings_s"];
    h.push_str(&format!(
        "<h2>Timings</h2><table><tr><th>render</th><th>clouds</th><th>registration</th><th>total</th></tr><tr><td>{:.2} s</td><td>{:.2} s</td><td>{:.2} s</td><td>{:.2} s</td></tr></table>",
        t["render"].as_f64().unwrap_or(0.0),
        t["clouds"].as_f64().unwrap_or(0.0),
        t["registration"].as_f64().unwrap_or(0.0),
        t["total"].as_f64().unwrap_or(0.0)
    ));
    h.push_str("<p>Files: <code>scene.ply</code> (x y z, red green blue, NYU-40 label, view; opens in MeshLab, CloudCompare, Open3D), <code>poses.json</code>, <code>summary.json</code>, <code>dataset/</code>.</p></body></html>\n");
    h
}
