//! Row-major image containers shared by every stage.

/// A row-major `width × height` grid of pixels; pixel `(u, v)` (column, row, 0-based) is at
/// `data[v * width + u]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageBuf<T> {
    pub width: usize,
    pub height: usize,
    pub data: Vec<T>,
}

/// 8-bit sRGB colour image.
pub type RgbImage = ImageBuf<[u8; 3]>;

/// Rec. 601 luma of an sRGB pixel, 0..255.
pub fn luma(p: &[u8; 3]) -> f32 {
    0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32
}
/// Planar z-depth in metres; `0` or NaN mark invalid pixels (DESIGN §1).
pub type DepthMap = ImageBuf<f32>;
/// NYU-40 label ids, `0` = void.
pub type LabelMap = ImageBuf<u8>;

impl<T: Clone> ImageBuf<T> {
    /// An image with every pixel set to `value`.
    pub fn filled(width: usize, height: usize, value: T) -> Self {
        ImageBuf {
            width,
            height,
            data: vec![value; width * height],
        }
    }
}

impl<T> ImageBuf<T> {
    /// Wraps `data`; returns `None` when its length is not `width * height`.
    pub fn from_vec(width: usize, height: usize, data: Vec<T>) -> Option<Self> {
        (data.len() == width * height).then_some(ImageBuf {
            width,
            height,
            data,
        })
    }

    /// `(width, height)`.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// True for a 0×0 (or 0×n) image.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Pixel at column `u`, row `v`.
    #[inline]
    pub fn get(&self, u: usize, v: usize) -> &T {
        &self.data[v * self.width + u]
    }

    /// Mutable pixel at column `u`, row `v`.
    #[inline]
    pub fn get_mut(&mut self, u: usize, v: usize) -> &mut T {
        &mut self.data[v * self.width + u]
    }

    /// Applies `f` to every pixel.
    pub fn map<U>(&self, f: impl Fn(&T) -> U) -> ImageBuf<U> {
        ImageBuf {
            width: self.width,
            height: self.height,
            data: self.data.iter().map(f).collect(),
        }
    }
}

/// True where a depth value is usable: finite and strictly positive.
#[inline]
pub fn is_valid_depth(d: f32) -> bool {
    d.is_finite() && d > 0.0
}

impl DepthMap {
    /// Number of valid pixels (finite, > 0).
    pub fn valid_count(&self) -> usize {
        self.data.iter().filter(|&&d| is_valid_depth(d)).count()
    }
}

impl<T: Clone> ImageBuf<T> {
    /// Nearest-neighbour resampling of the window `[x0, x0 + cw) × [y0, y0 + ch)` (source pixels,
    /// may be fractional) to `out_w × out_h`. Keeps values exact (depth, labels).
    pub fn crop_resize_nearest(&self, window: [f32; 4], out_w: usize, out_h: usize) -> ImageBuf<T> {
        let [x0, y0, cw, ch] = window;
        let mut data = Vec::with_capacity(out_w * out_h);
        for v in 0..out_h {
            let sy = y0 + (v as f32 + 0.5) * ch / out_h as f32;
            let y = (sy.floor().max(0.0) as usize).min(self.height - 1);
            for u in 0..out_w {
                let sx = x0 + (u as f32 + 0.5) * cw / out_w as f32;
                let x = (sx.floor().max(0.0) as usize).min(self.width - 1);
                data.push(self.data[y * self.width + x].clone());
            }
        }
        ImageBuf {
            width: out_w,
            height: out_h,
            data,
        }
    }

    /// Nearest-neighbour resize of the whole image.
    pub fn resize_nearest(&self, out_w: usize, out_h: usize) -> ImageBuf<T> {
        self.crop_resize_nearest(
            [0.0, 0.0, self.width as f32, self.height as f32],
            out_w,
            out_h,
        )
    }

    /// Mirror image (left ↔ right).
    pub fn flipped_horizontal(&self) -> ImageBuf<T> {
        let mut data = Vec::with_capacity(self.data.len());
        for row in self.data.chunks(self.width.max(1)) {
            data.extend(row.iter().rev().cloned());
        }
        ImageBuf {
            width: self.width,
            height: self.height,
            data,
        }
    }
}

impl RgbImage {
    /// Resamples the window `[x0, x0 + cw) × [y0, y0 + ch)` to `out_w × out_h`: bilinear where
    /// the output is at least as dense as the source, the mean over each output pixel's
    /// footprint where it is sparser (no aliasing when a photo is shrunk by a large factor).
    pub fn crop_resize(&self, window: [f32; 4], out_w: usize, out_h: usize) -> RgbImage {
        let [x0, y0, cw, ch] = window;
        let (sx, sy) = (cw / out_w as f32, ch / out_h as f32);
        let (w, h) = (self.width as i64, self.height as i64);
        let px = |x: i64, y: i64| self.data[(y.clamp(0, h - 1) * w + x.clamp(0, w - 1)) as usize];
        let mut data = Vec::with_capacity(out_w * out_h);
        for v in 0..out_h {
            for u in 0..out_w {
                let fx = x0 + (u as f32 + 0.5) * sx;
                let fy = y0 + (v as f32 + 0.5) * sy;
                let mut acc = [0f32; 3];
                if sx <= 1.0 && sy <= 1.0 {
                    let (gx, gy) = (fx - 0.5, fy - 0.5);
                    let (ix, iy) = (gx.floor() as i64, gy.floor() as i64);
                    let (tx, ty) = (gx - ix as f32, gy - iy as f32);
                    for (dx, dy, wgt) in [
                        (0, 0, (1.0 - tx) * (1.0 - ty)),
                        (1, 0, tx * (1.0 - ty)),
                        (0, 1, (1.0 - tx) * ty),
                        (1, 1, tx * ty),
                    ] {
                        let p = px(ix + dx, iy + dy);
                        (0..3).for_each(|c| acc[c] += wgt * p[c] as f32);
                    }
                } else {
                    let xa = (fx - 0.5 * sx).floor() as i64;
                    let xb = ((fx + 0.5 * sx).ceil() as i64).max(xa + 1);
                    let ya = (fy - 0.5 * sy).floor() as i64;
                    let yb = ((fy + 0.5 * sy).ceil() as i64).max(ya + 1);
                    let n = ((xb - xa) * (yb - ya)) as f32;
                    for y in ya..yb {
                        for x in xa..xb {
                            let p = px(x, y);
                            (0..3).for_each(|c| acc[c] += p[c] as f32);
                        }
                    }
                    acc.iter_mut().for_each(|a| *a /= n);
                }
                data.push(acc.map(|a| a.round().clamp(0.0, 255.0) as u8));
            }
        }
        ImageBuf {
            width: out_w,
            height: out_h,
            data,
        }
    }

    /// The image shrunk to `max_width` (aspect ratio kept, area mean; see
    /// [`RgbImage::crop_resize`]) and the map from its pixel coordinates back to this image's
    /// (pixel centres at integer coordinates); `None` when the image is not wider.
    pub fn shrunk_to_width(
        &self,
        max_width: usize,
    ) -> Option<(RgbImage, impl Fn([f64; 2]) -> [f64; 2] + use<>)> {
        if max_width == 0 || self.width <= max_width {
            return None;
        }
        let h = ((self.height * max_width) as f64 / self.width as f64)
            .round()
            .max(1.0) as usize;
        let (sx, sy) = (
            self.width as f64 / max_width as f64,
            self.height as f64 / h as f64,
        );
        let back = move |p: [f64; 2]| [(p[0] + 0.5) * sx - 0.5, (p[1] + 0.5) * sy - 0.5];
        Some((self.resized(max_width, h), back))
    }

    /// Resize of the whole image (see [`RgbImage::crop_resize`]).
    pub fn resized(&self, out_w: usize, out_h: usize) -> RgbImage {
        self.crop_resize(
            [0.0, 0.0, self.width as f32, self.height as f32],
            out_w,
            out_h,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shrunk_image_maps_its_pixels_back() {
        // 8×6 shrunk to 4 wide: 4×3, every small pixel covering 2×2 big ones.
        let mut img = RgbImage::filled(8, 6, [0, 0, 0]);
        *img.get_mut(6, 4) = [200, 200, 200];
        *img.get_mut(7, 5) = [200, 200, 200];
        let (small, back) = img.shrunk_to_width(4).expect("wider");
        assert_eq!(small.size(), (4, 3));
        assert_eq!(*small.get(3, 2), [100, 100, 100]);
        // The small pixel (3, 2) is the centre of the big block 6–7 × 4–5.
        assert_eq!(back([3.0, 2.0]), [6.5, 4.5]);
        assert_eq!(back([-0.5, -0.5]), [-0.5, -0.5]);
        assert!(img.shrunk_to_width(8).is_none() && img.shrunk_to_width(0).is_none());
    }
}
