//! Image readers and writers (DESIGN §1): 8-bit sRGB colour, 16-bit depth PNG in millimetres
//! (0 = invalid), 8-bit NYU-40 label PNG, and the depth encodings of real RGB-D datasets.
//! All writers are atomic (see [`crate::atomic`]).

use crate::atomic::write_atomic;
use crate::error::{CoreError, Result};
use crate::image_buf::{DepthMap, ImageBuf, LabelMap, RgbImage, is_valid_depth};
use crate::labels;
use image::{DynamicImage, ImageEncoder};
use std::path::Path;
use std::str::FromStr;

/// How the integers of a depth image map to metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DepthEncoding {
    /// `metres = value / units_per_metre` (1000: mm — NYUv2/ScanNet/Redwood/this project;
    /// 5000: TUM RGB-D; 10000: the HHA reference case). 0 = invalid.
    Scaled { units_per_metre: f64 },
    /// SUN RGB-D: the 16-bit value is rotated right by 3 bits, then millimetres:
    /// `metres = ((v >> 3) | (v << 13)) / 1000`.
    SunRgbd,
    /// NYU Depth v2 raw Kinect PGM: 16-bit values stored little-endian (despite the PNM
    /// standard, hence the toolbox's `swapbytes`), Kinect disparity converted with
    /// `metres = 351.3 / (1092.5 − raw)`; results outside (0, 10] m are invalid.
    NyuRawKinect,
}

impl DepthEncoding {
    /// Millimetres, the on-disk convention of this project.
    pub const MILLIMETRES: DepthEncoding = DepthEncoding::Scaled {
        units_per_metre: 1000.0,
    };
}

impl FromStr for DepthEncoding {
    type Err = String;
    /// Accepts a number (units per metre), `mm`, `tum`, `sun` or `nyu-raw`.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "mm" | "redwood" | "scannet" => Ok(DepthEncoding::MILLIMETRES),
            "tum" => Ok(DepthEncoding::Scaled {
                units_per_metre: 5000.0,
            }),
            "sun" | "sunrgbd" => Ok(DepthEncoding::SunRgbd),
            "nyu-raw" | "nyu" => Ok(DepthEncoding::NyuRawKinect),
            other => match other.parse::<f64>() {
                Ok(v) if v.is_finite() && v > 0.0 => {
                    Ok(DepthEncoding::Scaled { units_per_metre: v })
                }
                _ => Err(format!(
                    "depth scale '{s}': expected units per metre (e.g. 1000) or one of mm, tum, sun, nyu-raw"
                )),
            },
        }
    }
}

fn decode(path: &Path) -> Result<DynamicImage> {
    open_image(path)?.decode().map_err(|e| CoreError::Image {
        path: path.to_path_buf(),
        cause: e,
    })
}

/// The file at `path` as an image reader, its format guessed from its content. A JPEG that
/// ends before its image data does is refused here: the JPEG decoder is lenient, and a file cut
/// short (an interrupted copy or download) would decode without an error, its missing rows
/// filled with grey — a room with a grey band. PNG's decoder reports truncation itself.
fn open_image(path: &Path) -> Result<image::ImageReader<std::io::Cursor<Vec<u8>>>> {
    let bytes = std::fs::read(path).map_err(|e| CoreError::io(path, e))?;
    if jpeg_is_truncated(&bytes) {
        return Err(CoreError::format(
            path,
            format!(
                "truncated JPEG: its {} bytes end before the image data does (no end-of-image marker)",
                bytes.len()
            ),
        ));
    }
    image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| CoreError::io(path, e))
}

/// Whether a JPEG ends before its end-of-image marker (FF D9): the marker segments before
/// the first scan are skipped by their lengths (an EXIF thumbnail in APP1 has an end marker of
/// its own), then the marker is looked for in the rest — entropy-coded data cannot contain it
/// (every FF byte there is followed by 00 or a restart marker). Bytes after the marker (the
/// video some phones append) are allowed; a file whose marker structure is broken otherwise
/// is left to the decoder (`false`).
pub fn jpeg_is_truncated(bytes: &[u8]) -> bool {
    if bytes.len() < 2 || bytes[0] != 0xFF || bytes[1] != 0xD8 {
        return false;
    }
    let mut i = 2;
    // Marker segments up to and including the first start-of-scan header.
    loop {
        match bytes.get(i) {
            None => return true,
            Some(0xFF) => {}
            Some(_) => return false, // not a marker: broken structure, not truncation
        }
        while bytes.get(i) == Some(&0xFF) {
            i += 1; // the marker's FF and any fill bytes
        }
        let Some(&code) = bytes.get(i) else {
            return true;
        };
        i += 1;
        match code {
            0xD9 => return false,
            0x01 | 0xD0..=0xD7 => continue, // markers without a length
            _ => {}
        }
        let Some(len) = bytes
            .get(i..i + 2)
            .map(|b| u16::from_be_bytes([b[0], b[1]]) as usize)
        else {
            return true;
        };
        i += len;
        if code == 0xDA {
            break;
        }
    }
    !bytes
        .get(i..)
        .is_some_and(|rest| rest.windows(2).any(|w| w == [0xFF, 0xD9]))
}

fn check_nonempty(path: &Path, w: u32, h: u32) -> Result<()> {
    if w == 0 || h == 0 {
        return Err(CoreError::invalid(path, "image has zero width or height"));
    }
    Ok(())
}

/// Reads any colour or grayscale image (PNG, JPEG, PPM/PGM; 8 or 16 bit) as 8-bit sRGB.
pub fn read_rgb(path: &Path) -> Result<RgbImage> {
    let img = decode(path)?;
    check_nonempty(path, img.width(), img.height())?;
    let rgb = img.into_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let data = rgb.pixels().map(|p| p.0).collect();
    Ok(ImageBuf {
        width: w,
        height: h,
        data,
    })
}

/// Reads the raw 16-bit values of a single-channel image (PNG or PGM).
pub fn read_u16(path: &Path) -> Result<ImageBuf<u16>> {
    let img = decode(path)?;
    check_nonempty(path, img.width(), img.height())?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    match img {
        DynamicImage::ImageLuma16(buf) => Ok(ImageBuf {
            width: w,
            height: h,
            data: buf.into_raw(),
        }),
        other => Err(CoreError::format(
            path,
            format!(
                "depth image must be 16-bit single-channel, found {:?}",
                other.color()
            ),
        )),
    }
}

/// Reads a depth image and converts it to metres (invalid pixels = 0).
pub fn read_depth(path: &Path, encoding: DepthEncoding) -> Result<DepthMap> {
    let raw = read_u16(path)?;
    let data = match encoding {
        DepthEncoding::Scaled { units_per_metre } => raw
            .data
            .iter()
            .map(|&v| (v as f64 / units_per_metre) as f32)
            .collect(),
        DepthEncoding::SunRgbd => raw
            .data
            .iter()
            .map(|&v| (v.rotate_right(3) as f64 / 1000.0) as f32)
            .collect(),
        DepthEncoding::NyuRawKinect => raw
            .data
            .iter()
            .map(|&v| {
                let disparity = v.swap_bytes() as f64;
                let metres = 351.3 / (1092.5 - disparity);
                if metres > 0.0 && metres <= 10.0 {
                    metres as f32
                } else {
                    0.0
                }
            })
            .collect(),
    };
    Ok(ImageBuf {
        width: raw.width,
        height: raw.height,
        data,
    })
}

/// Reads a depth image and fails when no pixel is valid.
pub fn read_depth_nonempty(path: &Path, encoding: DepthEncoding) -> Result<DepthMap> {
    let depth = read_depth(path, encoding)?;
    if depth.valid_count() == 0 {
        return Err(CoreError::invalid(path, "depth map has no valid pixel"));
    }
    Ok(depth)
}

/// Reads an 8-bit label PNG of NYU-40 ids; any id above 40 is an error naming the pixel.
pub fn read_labels(path: &Path) -> Result<LabelMap> {
    let img = decode(path)?;
    check_nonempty(path, img.width(), img.height())?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data = match img {
        DynamicImage::ImageLuma8(buf) => buf.into_raw(),
        other => {
            return Err(CoreError::format(
                path,
                format!(
                    "label image must be 8-bit single-channel (ids), found {:?}",
                    other.color()
                ),
            ));
        }
    };
    if let Some(i) = data.iter().position(|&l| l as usize > labels::NUM_CLASSES) {
        return Err(CoreError::format(
            path,
            format!(
                "label id {} at pixel (u={}, v={}) is above 40 (NYU-40 ids are 0..=40)",
                data[i],
                i % w,
                i / w
            ),
        ));
    }
    Ok(ImageBuf {
        width: w,
        height: h,
        data,
    })
}

fn write_png(
    path: &Path,
    bytes: &[u8],
    width: usize,
    height: usize,
    color: image::ExtendedColorType,
) -> Result<()> {
    write_atomic(path, |w| {
        image::codecs::png::PngEncoder::new(w)
            .write_image(bytes, width as u32, height as u32, color)
            .map_err(|e| CoreError::Image {
                path: path.to_path_buf(),
                cause: e,
            })
    })
}

/// Writes an 8-bit sRGB PNG.
pub fn write_rgb_png(path: &Path, img: &RgbImage) -> Result<()> {
    let bytes: Vec<u8> = img.data.iter().flatten().copied().collect();
    write_png(
        path,
        &bytes,
        img.width,
        img.height,
        image::ExtendedColorType::Rgb8,
    )
}

/// Writes an 8-bit grayscale PNG.
pub fn write_gray_png(path: &Path, img: &ImageBuf<u8>) -> Result<()> {
    write_png(
        path,
        &img.data,
        img.width,
        img.height,
        image::ExtendedColorType::L8,
    )
}

/// Writes a 16-bit grayscale PNG of raw values.
pub fn write_u16_png(path: &Path, img: &ImageBuf<u16>) -> Result<()> {
    let bytes: Vec<u8> = img.data.iter().flat_map(|v| v.to_ne_bytes()).collect();
    write_png(
        path,
        &bytes,
        img.width,
        img.height,
        image::ExtendedColorType::L16,
    )
}

/// Converts metres to the on-disk 16-bit millimetres: invalid → 0, rounded, saturated at
/// 65.535 m.
pub fn depth_to_millimetres(depth: &DepthMap) -> ImageBuf<u16> {
    depth.map(|&d| {
        if is_valid_depth(d) {
            (d as f64 * 1000.0).round().clamp(0.0, 65535.0) as u16
        } else {
            0
        }
    })
}

/// Writes a depth map as a 16-bit PNG in millimetres (DESIGN §1).
pub fn write_depth_png(path: &Path, depth: &DepthMap) -> Result<()> {
    write_u16_png(path, &depth_to_millimetres(depth))
}

/// Writes a label map as an 8-bit PNG of ids.
pub fn write_labels_png(path: &Path, labels: &LabelMap) -> Result<()> {
    write_gray_png(path, labels)
}

/// Colour visualisation of a label map with the NYU-40 palette.
pub fn colorize_labels(labels: &LabelMap) -> RgbImage {
    labels.map(|&l| labels::color(l))
}

/// Colour visualisation of a depth map (turbo-like ramp from near = blue to far = red; invalid
/// = black). `range` is `(near, far)` in metres; `None` uses the 2nd–98th percentile.
pub fn colorize_depth(depth: &DepthMap, range: Option<(f32, f32)>) -> RgbImage {
    let (near, far) = range.unwrap_or_else(|| {
        let mut v: Vec<f32> = depth
            .data
            .iter()
            .copied()
            .filter(|&d| is_valid_depth(d))
            .collect();
        if v.is_empty() {
            return (0.0, 1.0);
        }
        let ranks = [v.len() * 2 / 100, (v.len() * 98 / 100).min(v.len() - 1)];
        let [near, far] = crate::ranks(&mut v, ranks);
        (near, far)
    });
    let span = (far - near).max(1e-6);
    depth.map(|&d| {
        if !is_valid_depth(d) {
            return [0, 0, 0];
        }
        let t = ((d - near) / span).clamp(0.0, 1.0);
        ramp(t)
    })
}

/// A perceptually ordered blue→cyan→yellow→red ramp, `t` in [0, 1].
pub fn ramp(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] = [
        [48.0, 18.0, 59.0],
        [40.0, 160.0, 230.0],
        [120.0, 250.0, 100.0],
        [250.0, 190.0, 40.0],
        [180.0, 20.0, 10.0],
    ];
    let x = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f32;
    let mut out = [0u8; 3];
    for c in 0..3 {
        out[c] = (STOPS[i][c] * (1.0 - f) + STOPS[i + 1][c] * f).round() as u8;
    }
    out
}

/// Fails unless `found` has the size of `expected` (e.g. depth vs. colour image).
pub fn check_same_size<A, B>(
    path: &Path,
    found: &ImageBuf<A>,
    what: &str,
    expected: &ImageBuf<B>,
) -> Result<()> {
    if found.size() != expected.size() {
        return Err(CoreError::SizeMismatch {
            path: path.to_path_buf(),
            what: what.to_string(),
            expected: expected.size(),
            found: found.size(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A textured 64×48 JPEG with an APP1 segment that holds an end-of-image marker of its
    /// own (as an EXIF thumbnail does) right after the start-of-image marker.
    fn jpeg_with_thumbnail_marker() -> Vec<u8> {
        let img = image::RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 5) as u8, ((x * y) % 251) as u8])
        });
        let mut plain = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut plain, 90)
            .encode_image(&img)
            .unwrap();
        let payload = [b"Exif\0\0".as_slice(), &[0xFF, 0xD8, 0x00, 0xFF, 0xD9]].concat();
        let len = (payload.len() + 2) as u16;
        let mut out = vec![0xFF, 0xD8, 0xFF, 0xE1];
        out.extend(len.to_be_bytes());
        out.extend(payload);
        out.extend(&plain[2..]);
        out
    }

    /// A JPEG cut short anywhere — in its headers or in its image data, past the thumbnail's
    /// end marker — is refused with the file named; the whole file, and the whole file with
    /// bytes appended after its end (a phone's motion-photo video), read as before.
    #[test]
    fn a_truncated_jpeg_is_refused_and_a_complete_one_reads() {
        let bytes = jpeg_with_thumbnail_marker();
        let dir = tempfile::tempdir().unwrap();
        let whole = dir.path().join("whole.jpg");
        std::fs::write(&whole, &bytes).unwrap();
        let expected = read_rgb(&whole).unwrap();
        assert_eq!(expected.size(), (64, 48));
        assert_eq!(read_photo(&whole).unwrap().rgb.data, expected.data);
        let trailer = dir.path().join("trailer.jpg");
        std::fs::write(&trailer, [bytes.as_slice(), b"\0\0\0\x18ftypmp42"].concat()).unwrap();
        assert_eq!(read_rgb(&trailer).unwrap().data, expected.data);
        assert!(!jpeg_is_truncated(&bytes));
        let cut = dir.path().join("cut.jpg");
        for at in (4..bytes.len() - 1).step_by(37) {
            assert!(
                jpeg_is_truncated(&bytes[..at]),
                "cut at {at} of {}",
                bytes.len()
            );
            std::fs::write(&cut, &bytes[..at]).unwrap();
            let e = read_photo(&cut).expect_err("a truncated JPEG").to_string();
            assert!(e.contains("cut.jpg"), "{e}");
            assert!(read_rgb(&cut).is_err(), "cut at {at}");
        }
        let e = read_photo(&cut).unwrap_err().to_string();
        assert!(e.contains("truncated JPEG"), "{e}");
        // Not a JPEG, or a broken marker structure: left to the decoder.
        assert!(!jpeg_is_truncated(b"\x89PNG"));
        assert!(!jpeg_is_truncated(&[0xFF, 0xD8, 0x12, 0x34]));
    }

    #[test]
    fn depth_round_trip_in_millimetres() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        let depth =
            ImageBuf::from_vec(3, 2, vec![0.0, 1.2345, f32::NAN, 65.6, 0.001, 2.0]).unwrap();
        write_depth_png(&p, &depth).unwrap();
        let back = read_depth(&p, DepthEncoding::MILLIMETRES).unwrap();
        assert_eq!(back.data, vec![0.0, 1.235, 0.0, 65.535, 0.001, 2.0]);
    }

    #[test]
    fn label_above_40_is_rejected_with_position() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("l.png");
        let labels = ImageBuf::from_vec(2, 2, vec![1, 40, 0, 41]).unwrap();
        write_labels_png(&p, &labels).unwrap();
        let err = read_labels(&p).unwrap_err().to_string();
        assert!(
            err.contains("41") && err.contains("u=1, v=1") && err.contains("l.png"),
            "{err}"
        );
    }

    #[test]
    fn truncated_and_missing_files_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgb.png");
        write_rgb_png(&p, &ImageBuf::filled(8, 8, [1, 2, 3])).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        let err = read_rgb(&p).unwrap_err().to_string();
        assert!(err.contains("rgb.png"), "{err}");
        let err = read_rgb(&dir.path().join("none.png"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("none.png"), "{err}");
    }

    #[test]
    fn eight_bit_depth_is_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d8.png");
        write_gray_png(&p, &ImageBuf::filled(4, 4, 7)).unwrap();
        assert!(read_depth(&p, DepthEncoding::MILLIMETRES).is_err());
        let err = read_depth_nonempty(&p, DepthEncoding::MILLIMETRES)
            .unwrap_err()
            .to_string();
        assert!(err.contains("16-bit"), "{err}");
    }

    #[test]
    fn encodings_parse() {
        assert_eq!(
            "1000".parse::<DepthEncoding>().unwrap(),
            DepthEncoding::MILLIMETRES
        );
        assert_eq!(
            "sun".parse::<DepthEncoding>().unwrap(),
            DepthEncoding::SunRgbd
        );
        assert!("-3".parse::<DepthEncoding>().is_err());
        assert!("abc".parse::<DepthEncoding>().is_err());
    }
}

/// A photo as taken: pixels with the EXIF orientation applied, and the EXIF focal lengths.
#[derive(Debug, Clone)]
pub struct Photo {
    pub rgb: RgbImage,
    /// EXIF `FocalLengthIn35mmFilm` (mm), when present and positive.
    pub focal_35mm: Option<f64>,
    /// The EXIF orientation tag that was applied (1 = none).
    pub orientation: u8,
}

/// Reads a photo (JPEG, PNG, PPM; colour, grayscale or 16-bit) as 8-bit sRGB, rotating or
/// mirroring it as its EXIF orientation says, and reads its 35 mm-equivalent focal length.
pub fn read_photo(path: &Path) -> Result<Photo> {
    use image::ImageDecoder;
    let image_err = |e| CoreError::Image {
        path: path.to_path_buf(),
        cause: e,
    };
    let reader = open_image(path)?;
    if reader.format().is_none() {
        return Err(CoreError::invalid(
            path,
            "not an image file (JPEG, PNG or PPM/PGM expected)",
        ));
    }
    let mut decoder = reader.into_decoder().map_err(image_err)?;
    let orientation = decoder
        .orientation()
        .unwrap_or(image::metadata::Orientation::NoTransforms);
    let exif = decoder.exif_metadata().ok().flatten();
    let mut img = DynamicImage::from_decoder(decoder).map_err(image_err)?;
    check_nonempty(path, img.width(), img.height())?;
    img.apply_orientation(orientation);
    let focal_35mm = exif.as_deref().and_then(exif_focal_35mm);
    let rgb = img.into_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    Ok(Photo {
        rgb: ImageBuf {
            width: w,
            height: h,
            data: rgb.pixels().map(|p| p.0).collect(),
        },
        focal_35mm,
        orientation: orientation.to_exif(),
    })
}

/// `FocalLengthIn35mmFilm` from raw EXIF (TIFF) bytes.
fn exif_focal_35mm(raw: &[u8]) -> Option<f64> {
    let exif = exif::Reader::new().read_raw(raw.to_vec()).ok()?;
    let field = exif.get_field(exif::Tag::FocalLengthIn35mmFilm, exif::In::PRIMARY)?;
    let f = field.value.get_uint(0)? as f64;
    (f > 0.0).then_some(f)
}
