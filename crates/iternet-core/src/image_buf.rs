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
