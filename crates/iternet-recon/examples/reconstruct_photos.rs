//! Library use of the pipeline: photos in, labelled 3D room out, plus a contact sheet
//! (photo | predicted depth | predicted labels per row).
//!
//! ```sh
//! cargo run --release -p iternet-recon --example reconstruct_photos -- OUT_DIR photo1.jpg photo2.jpg ...
//! ```

use std::path::PathBuf;

use iternet_core::RgbImage;
use iternet_core::io::{colorize_depth, colorize_labels, write_rgb_png};
use iternet_recon::report::depth_range;
use iternet_recon::{ReconstructConfig, Reconstructor, ViewInput};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(
        args.next()
            .ok_or("usage: reconstruct_photos OUT_DIR PHOTO...")?,
    );
    let photos: Vec<PathBuf> = args.map(PathBuf::from).collect();
    if photos.is_empty() {
        return Err("usage: reconstruct_photos OUT_DIR PHOTO...".into());
    }

    // 1. Photos with intrinsics (EXIF focal length or the default 60° field of view).
    let views = photos
        .iter()
        .map(|p| ViewInput::from_photo(p, None))
        .collect::<Result<Vec<_>, _>>()?;
    // 2. The pipeline with the bundled model and the paper's registration method.
    let reconstructor = Reconstructor::new(ReconstructConfig::default())?;
    let reconstruction = reconstructor.run(&views, &mut |event| eprintln!("{event:?}"))?;
    // 3. scene.ply, poses.json, views/, summary.json, report.html (atomically).
    let summary = reconstruction.write(&out, true)?;
    println!(
        "{} points; {:.1} s in total, {:.1} s per view",
        summary.points, summary.timings_s.total, summary.timings_s.per_view_end_to_end
    );

    // A contact sheet of what the networks saw and predicted.
    let w = 213;
    let rows: Vec<[RgbImage; 3]> = reconstruction
        .views
        .iter()
        .map(|v| {
            let last = v.iterations.last().expect("iterations");
            let h = v.input.rgb.height * w / v.input.rgb.width;
            let depth = colorize_depth(&last.depth, Some(depth_range(&last.depth)));
            let labels =
                colorize_labels(&last.labels.as_ref().expect("labels").resize_nearest(w, h));
            [v.input.rgb.resized(w, h), depth.resized(w, h), labels]
        })
        .collect();
    let sheet = contact_sheet(&rows, w);
    let path = out.join("contact_sheet.png");
    write_rgb_png(&path, &sheet)?;
    println!("contact sheet: {}", path.display());
    Ok(())
}

/// Rows of three images side by side with 4-pixel white gaps.
fn contact_sheet(rows: &[[RgbImage; 3]], w: usize) -> RgbImage {
    let gap = 4;
    let height: usize = rows.iter().map(|r| r[0].height + gap).sum::<usize>() + gap;
    let width = 3 * w + 4 * gap;
    let mut sheet = RgbImage::filled(width, height, [255, 255, 255]);
    let mut y0 = gap;
    for row in rows {
        for (c, img) in row.iter().enumerate() {
            let x0 = gap + c * (w + gap);
            for y in 0..img.height {
                for x in 0..img.width.min(w) {
                    *sheet.get_mut(x0 + x, y0 + y) = *img.get(x, y);
                }
            }
        }
        y0 += row[0].height + gap;
    }
    sheet
}
