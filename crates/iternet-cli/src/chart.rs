//! Line charts for reports (the convergence plot of `eval ablation`, Fig. 14 of the paper).

use iternet_core::RgbImage;
use iternet_core::viz::{draw_line, draw_marker, draw_text, text_width};

const INK: [u8; 3] = [40, 40, 40];
const GRID: [u8; 3] = [225, 225, 225];

/// One panel: `values[i]` plotted at x = `first_x + i`, with a title and axis ticks.
fn panel(
    img: &mut RgbImage,
    origin: (i64, i64),
    size: (i64, i64),
    title: &str,
    first_x: usize,
    values: &[f64],
    colour: [u8; 3],
) {
    let (ox, oy) = origin;
    let (w, h) = size;
    let (left, right, top, bottom) = (ox + 70, ox + w - 20, oy + 40, oy + h - 50);
    draw_text(
        img,
        ox + (w - text_width(title, 2) as i64) / 2,
        oy + 10,
        title,
        INK,
        2,
    );
    if values.is_empty() {
        return;
    }
    let (mut lo, mut hi) = values
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let pad = ((hi - lo) * 0.15).max(hi.abs() * 0.01).max(1e-6);
    lo -= pad;
    hi += pad;
    let n = values.len();
    let xs = |i: usize| {
        left as f64
            + (right - left) as f64
                * if n > 1 {
                    i as f64 / (n - 1) as f64
                } else {
                    0.5
                }
    };
    let ys = |v: f64| bottom as f64 - (bottom - top) as f64 * (v - lo) / (hi - lo);
    for t in 0..=4 {
        let v = lo + (hi - lo) * t as f64 / 4.0;
        let y = ys(v);
        draw_line(img, (left as f64, y), (right as f64, y), GRID, 1);
        let label = if hi - lo < 0.05 {
            format!("{v:.4}")
        } else if hi - lo < 5.0 {
            format!("{v:.3}")
        } else {
            format!("{v:.1}")
        };
        draw_text(
            img,
            left - 8 - text_width(&label, 1) as i64,
            y as i64 - 3,
            &label,
            INK,
            1,
        );
    }
    draw_line(
        img,
        (left as f64, top as f64),
        (left as f64, bottom as f64),
        INK,
        1,
    );
    draw_line(
        img,
        (left as f64, bottom as f64),
        (right as f64, bottom as f64),
        INK,
        1,
    );
    for i in 0..n {
        let label = format!("{}", first_x + i);
        draw_text(
            img,
            xs(i) as i64 - text_width(&label, 1) as i64 / 2,
            bottom + 8,
            &label,
            INK,
            1,
        );
    }
    let xlabel = "ITERATION";
    draw_text(
        img,
        (left + right) / 2 - text_width(xlabel, 1) as i64 / 2,
        bottom + 26,
        xlabel,
        INK,
        1,
    );
    for i in 1..n {
        draw_line(
            img,
            (xs(i - 1), ys(values[i - 1])),
            (xs(i), ys(values[i])),
            colour,
            3,
        );
    }
    for (i, &v) in values.iter().enumerate() {
        draw_marker(img, xs(i), ys(v), 4, colour);
    }
}

/// Two panels: depth rel after iterations 0..K, and mIoU (%) after iterations 1..K.
pub fn convergence_png(depth_rel: &[f64], miou: &[f64]) -> RgbImage {
    let (pw, ph) = (420i64, 300i64);
    let mut img = RgbImage::filled((2 * pw) as usize, ph as usize, [255, 255, 255]);
    panel(
        &mut img,
        (0, 0),
        (pw, ph),
        "DEPTH REL (LOWER IS BETTER)",
        0,
        depth_rel,
        [31, 119, 180],
    );
    panel(
        &mut img,
        (pw, 0),
        (pw, ph),
        "MIOU % (HIGHER IS BETTER)",
        1,
        miou,
        [214, 39, 40],
    );
    img
}
