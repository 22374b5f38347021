//! Convolution and unfolding for training on the CPU: im2col + one GEMM per image for the forward
//! pass and for both gradients, with a hand-written backward pass (a burn backend extension on
//! Flex and `Autodiff<Flex>`).
//!
//! burn 0.22 differentiates `conv2d` generically: the input gradient through a transposed
//! convolution and the weight gradient through a convolution whose *kernel* is the whole
//! output-gradient image (`[C_out, B, H, W]`), which flex lowers to an im2col of B·H·W columns per
//! input channel. Written as what they are, all three products are one GEMM per image on the
//! same im2col matrix:
//!
//! ```text
//! forward       Y_b  [O, N] = W [O, K] · col(X_b) [K, N]          (+ bias)
//! weight grad   dW   [O, K] = Σ_b dY_b [O, N] · col(X_b)ᵀ [N, K]
//! input grad    dX_b        = col2im( Wᵀ [K, O] · dY_b [O, N] )
//! ```
//!
//! with K = C_in·kh·kw and N = H_out·W_out. `unfold4d` (the CRF's bilateral window taps) *is*
//! col(X_b), and its gradient is col2im. Values equal burn's `conv2d` / `unfold4d` within float
//! rounding (tested forward and backward); other backends fall back to burn's own operations.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::ops::{ConvOptions, UnfoldOptions};
use burn::tensor::{DType, Device, Tensor, TensorData};
use std::cell::RefCell;
use std::mem::MaybeUninit;
use std::sync::Arc;

use rayon::prelude::*;

use crate::fused::math::lane_sum;

/// Stride, symmetric zero padding and dilation of a 2-D convolution or unfold window.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeometry {
    pub stride: [usize; 2],
    pub padding: [usize; 2],
    pub dilation: [usize; 2],
}

impl ConvGeometry {
    fn conv_options(self) -> ConvOptions<2> {
        ConvOptions::new(self.stride, self.padding, self.dilation, 1)
    }

    fn unfold_options(self) -> UnfoldOptions {
        UnfoldOptions::new(self.stride, self.padding, self.dilation)
    }

    /// The geometry of a burn `Conv2d` module, if it is one these kernels compute (one group,
    /// symmetric explicit padding).
    pub fn of_module(conv: &Conv2d) -> Option<Self> {
        if conv.groups != 1 {
            return None;
        }
        let padding = match conv.padding {
            PaddingConfig2d::Valid => [0, 0],
            PaddingConfig2d::Explicit(top, left, bottom, right)
                if top == bottom && left == right =>
            {
                [top, left]
            }
            _ => return None,
        };
        Some(ConvGeometry {
            stride: conv.stride,
            padding,
            dilation: conv.dilation,
        })
    }
}

/// The backend operations of this module. Implemented for Flex (forward) and `Autodiff<Flex>`
/// (forward + the backward pass above).
#[backend_extension(Flex, Autodiff)]
pub trait Im2colOps: Backend {
    /// `conv2d` with one group: `x` `[B, C, H, W]`, `weight` `[O, C, kh, kw]`, `bias` `[O]`
    /// (zeros for a convolution without bias: the macro does not route optional tensors).
    fn im2col_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        geometry: ConvGeometry,
    ) -> FloatTensor<Self>;

    /// `unfold4d`: `[B, C, H, W]` → `[B, C·kh·kw, H_out·W_out]`.
    fn im2col_unfold(
        x: FloatTensor<Self>,
        kernel: [usize; 2],
        geometry: ConvGeometry,
    ) -> FloatTensor<Self>;
}

/// Whether `device` computes on Flex (with or without autodiff), where these kernels (and those
/// of [`crate::fused`]) apply.
pub(crate) fn on_flex(device: &Device) -> bool {
    let flex = Device::flex();
    *device == flex || *device == flex.autodiff()
}

/// `conv2d` of a burn `Conv2d` module through these kernels where they apply (Flex, one group,
/// symmetric padding), else through the module's own forward.
pub fn conv_module(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    match ConvGeometry::of_module(conv) {
        Some(geometry) if on_flex(&x.device()) => conv2d(
            x,
            conv.weight.val(),
            conv.bias.as_ref().map(|b| b.val()),
            geometry,
        ),
        _ => conv.forward(x),
    }
}

/// 2-D convolution with one group (the values of `burn::tensor::module::conv2d`).
pub fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    geometry: ConvGeometry,
) -> Tensor<4> {
    if !on_flex(&x.device()) || x.dtype() != DType::F32 {
        return burn::tensor::module::conv2d(x, weight, bias, geometry.conv_options());
    }
    let bias = bias.unwrap_or_else(|| Tensor::zeros([weight.dims()[0]], &x.device()));
    Tensor::from_dispatch(<Dispatch as Im2colOps>::im2col_conv2d(
        x.into_dispatch(),
        weight.into_dispatch(),
        bias.into_dispatch(),
        geometry,
    ))
}

/// Sliding-window taps (the values of `burn::tensor::module::unfold4d`).
pub fn unfold4d(x: Tensor<4>, kernel: [usize; 2], geometry: ConvGeometry) -> Tensor<3> {
    if !on_flex(&x.device()) || x.dtype() != DType::F32 {
        return burn::tensor::module::unfold4d(x, kernel, geometry.unfold_options());
    }
    Tensor::from_dispatch(<Dispatch as Im2colOps>::im2col_unfold(
        x.into_dispatch(),
        kernel,
        geometry,
    ))
}

// ---------------------------------------------------------------------------------------------
// Shapes and the im2col / col2im kernels on plain slices.

/// Every size of one convolution.
#[derive(Clone, Copy, Debug)]
struct ConvDims {
    batch: usize,
    c_in: usize,
    h: usize,
    w: usize,
    c_out: usize,
    kh: usize,
    kw: usize,
    oh: usize,
    ow: usize,
    geometry: ConvGeometry,
}

impl ConvDims {
    fn new(x: [usize; 4], c_out: usize, kernel: [usize; 2], geometry: ConvGeometry) -> Self {
        let out = |size: usize, k: usize, axis: usize| {
            let span = geometry.dilation[axis] * (k - 1) + 1;
            let padded = size + 2 * geometry.padding[axis];
            assert!(
                padded >= span,
                "convolution window {span} larger than the padded input {padded}"
            );
            (padded - span) / geometry.stride[axis] + 1
        };
        ConvDims {
            batch: x[0],
            c_in: x[1],
            h: x[2],
            w: x[3],
            c_out,
            kh: kernel[0],
            kw: kernel[1],
            oh: out(x[2], kernel[0], 0),
            ow: out(x[3], kernel[1], 1),
            geometry,
        }
    }

    /// Rows of the im2col matrix (C_in·kh·kw).
    fn k(&self) -> usize {
        self.c_in * self.kh * self.kw
    }

    /// Columns of the im2col matrix (output pixels per image).
    fn n(&self) -> usize {
        self.oh * self.ow
    }

    fn image_len(&self) -> usize {
        self.c_in * self.h * self.w
    }

    /// A 1×1 convolution without stride or padding, whose im2col matrix is the image itself.
    fn pointwise(&self) -> bool {
        self.kh == 1
            && self.kw == 1
            && self.geometry.stride == [1, 1]
            && self.geometry.padding == [0, 0]
    }

    /// For kernel tap (ky, kx) and output row `oy`: the input row, and the output columns
    /// `[lo, hi)` (never empty) whose input column `ox·s + offset` lies inside the image;
    /// `None` where the tap's input row or every input column of it is outside.
    fn tap_row(&self, ky: usize, kx: usize, oy: usize) -> Option<(usize, usize, usize, isize)> {
        let g = &self.geometry;
        let iy = (oy * g.stride[0] + ky * g.dilation[0]) as isize - g.padding[0] as isize;
        if iy < 0 || iy >= self.h as isize {
            return None;
        }
        let offset = (kx * g.dilation[1]) as isize - g.padding[1] as isize;
        let s = g.stride[1] as isize;
        // ox·s + offset ∈ [0, w)  ⇔  ox ∈ [ceil(-offset / s), ceil((w - offset) / s))
        let ceil_div = |a: isize| if a <= 0 { 0 } else { (a + s - 1) / s };
        let lo = (ceil_div(-offset) as usize).min(self.ow);
        let hi = (ceil_div(self.w as isize - offset) as usize).min(self.ow);
        // No column inside the image (a map narrower than the dilated window): the row falls
        // off it as a row above or below would.
        (hi > lo).then_some((iy as usize, lo, hi, offset))
    }
}

/// col `[K, N]` of one image `[C, H, W]`, every element written.
fn im2col(image: &[f32], d: &ConvDims, col: &mut [MaybeUninit<f32>]) {
    let (n, plane) = (d.n(), d.h * d.w);
    let same_width = d.geometry.stride == [1, 1] && d.ow == d.w;
    for c in 0..d.c_in {
        let channel = &image[c * plane..(c + 1) * plane];
        for ky in 0..d.kh {
            for kx in 0..d.kw {
                let row = (c * d.kh + ky) * d.kw + kx;
                let dst = &mut col[row * n..(row + 1) * n];
                if same_width {
                    im2col_row_shifted(channel, d, ky, kx, dst);
                } else {
                    im2col_row(channel, d, ky, kx, dst);
                }
            }
        }
    }
}

/// `dst = src` (of equal lengths) into memory that may not be initialised yet.
fn copy_into(dst: &mut [MaybeUninit<f32>], src: &[f32]) {
    assert_eq!(dst.len(), src.len(), "copy of unequal lengths");
    // SAFETY: both slices are valid for `src.len()` elements, do not overlap (`dst` is borrowed
    // mutably) and `MaybeUninit<f32>` has the layout of `f32`.
    unsafe {
        std::ptr::copy_nonoverlapping(src.as_ptr(), dst.as_mut_ptr().cast::<f32>(), src.len());
    }
}

fn write_zeros(out: &mut [MaybeUninit<f32>]) {
    for v in out {
        v.write(0.0);
    }
}

/// One row of the im2col matrix (the tap `(ky, kx)` of one channel), output row by output row.
fn im2col_row(channel: &[f32], d: &ConvDims, ky: usize, kx: usize, dst: &mut [MaybeUninit<f32>]) {
    let (ow, stride) = (d.ow, d.geometry.stride[1]);
    for oy in 0..d.oh {
        let out = &mut dst[oy * ow..(oy + 1) * ow];
        let Some((iy, lo, hi, offset)) = d.tap_row(ky, kx, oy) else {
            write_zeros(out);
            continue;
        };
        let src = &channel[iy * d.w..(iy + 1) * d.w];
        write_zeros(&mut out[..lo]);
        write_zeros(&mut out[hi..]);
        if stride == 1 {
            let start = (lo as isize + offset) as usize;
            copy_into(&mut out[lo..hi], &src[start..start + (hi - lo)]);
        } else {
            for (ox, v) in out[lo..hi].iter_mut().enumerate() {
                v.write(src[(((ox + lo) * stride) as isize + offset) as usize]);
            }
        }
    }
}

/// [`im2col_row`] for a stride-1 convolution as wide as its input: the tap's values are the
/// channel shifted by `dy·W + dx`, so the rows it reaches are one block copy (a copy per
/// output row of 16–128 values cost more in calls than in bytes); the columns that fall off
/// the image's left or right edge, which the block copy filled from the neighbouring row, are
/// then zeroed, as are the rows above or below the image.
fn im2col_row_shifted(
    channel: &[f32],
    d: &ConvDims,
    ky: usize,
    kx: usize,
    dst: &mut [MaybeUninit<f32>],
) {
    let (w, ow) = (d.w as isize, d.ow);
    let g = &d.geometry;
    let dy = (ky * g.dilation[0]) as isize - g.padding[0] as isize;
    let dx = (kx * g.dilation[1]) as isize - g.padding[1] as isize;
    // Output rows whose input row lies inside the image.
    let oy0 = (-dy).clamp(0, d.oh as isize) as usize;
    let oy1 = (d.h as isize - dy).clamp(oy0 as isize, d.oh as isize) as usize;
    write_zeros(&mut dst[..oy0 * ow]);
    write_zeros(&mut dst[oy1 * ow..]);
    if oy0 == oy1 {
        return;
    }
    // dst[p] = channel[p + shift] for p in rows oy0..oy1, clipped to the channel (what the clip
    // leaves out lies in the edge columns, zeroed below).
    let shift = dy * w + dx;
    let (rows_start, rows_end) = ((oy0 * ow) as isize, (oy1 * ow) as isize);
    let p0 = (-shift).clamp(rows_start, rows_end);
    let p1 = (channel.len() as isize - shift).clamp(p0, rows_end);
    if p1 > p0 {
        let (p0, p1, s0) = (p0 as usize, p1 as usize, (p0 + shift) as usize);
        copy_into(&mut dst[p0..p1], &channel[s0..s0 + (p1 - p0)]);
    }
    // Columns whose input column is off the image: ox + dx < 0 or ≥ W.
    let lo = (-dx).clamp(0, ow as isize) as usize;
    let hi = (w - dx).clamp(lo as isize, ow as isize) as usize;
    let rows = &mut dst[oy0 * ow..oy1 * ow];
    for ox in (0..lo).chain(hi..ow) {
        for v in rows[ox..].iter_mut().step_by(ow) {
            v.write(0.0);
        }
    }
}

/// [`im2col`] into an initialised buffer (a scratch buffer or a fresh matrix).
fn im2col_into(image: &[f32], d: &ConvDims, col: &mut [f32]) {
    // SAFETY: `im2col` only ever writes initialised values, so viewing initialised floats as
    // `MaybeUninit` for it cannot leave any of them uninitialised.
    let col = unsafe { &mut *(col as *mut [f32] as *mut [MaybeUninit<f32>]) };
    im2col(image, d, col);
}

/// Adds col `[K, N]` back onto the image `[C, H, W]` it was taken from (the adjoint of im2col).
fn col2im_add(col: &[f32], d: &ConvDims, image: &mut [f32]) {
    let (n, ow, plane) = (d.n(), d.ow, d.h * d.w);
    let stride = d.geometry.stride[1];
    for c in 0..d.c_in {
        let channel = &mut image[c * plane..(c + 1) * plane];
        for ky in 0..d.kh {
            for kx in 0..d.kw {
                let row = (c * d.kh + ky) * d.kw + kx;
                let src_row = &col[row * n..(row + 1) * n];
                for oy in 0..d.oh {
                    let Some((iy, lo, hi, offset)) = d.tap_row(ky, kx, oy) else {
                        continue;
                    };
                    let src = &src_row[oy * ow + lo..oy * ow + hi];
                    let dst = &mut channel[iy * d.w..(iy + 1) * d.w];
                    if stride == 1 {
                        let start = (lo as isize + offset) as usize;
                        for (o, v) in dst[start..start + (hi - lo)].iter_mut().zip(src) {
                            *o += v;
                        }
                    } else {
                        for (ox, v) in src.iter().enumerate() {
                            dst[(((ox + lo) * stride) as isize + offset) as usize] += v;
                        }
                    }
                }
            }
        }
    }
}

/// A row-major or transposed view of a matrix in a slice, for [`gemm`].
#[derive(Clone, Copy)]
struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: isize,
    col_stride: isize,
}

impl<'a> Mat<'a> {
    /// `rows × cols` stored row by row.
    fn rows(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert!(data.len() >= rows * cols, "matrix view out of bounds");
        Mat {
            data,
            rows,
            cols,
            row_stride: cols as isize,
            col_stride: 1,
        }
    }

    /// The transpose of `self`, without moving data.
    fn t(self) -> Self {
        Mat {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
        }
    }
}

/// `dst [m, n] (row-major) = (accumulate ? dst : 0) + lhs · rhs`.
fn gemm(dst: &mut [f32], accumulate: bool, lhs: Mat, rhs: Mat, threads: gemm::Parallelism) {
    // SAFETY: `dst` is `dst.len()` initialised floats (read only when accumulating).
    unsafe { gemm_raw(dst.as_mut_ptr(), dst.len(), accumulate, lhs, rhs, threads) }
}

/// `dst [m, n] (row-major) = lhs · rhs` into memory not yet written: every element of `dst`
/// is written (gemm does not read a destination it is told not to accumulate into).
fn gemm_into(dst: &mut [MaybeUninit<f32>], lhs: Mat, rhs: Mat, threads: gemm::Parallelism) {
    // SAFETY: `dst` is valid for `dst.len()` writes, and without `accumulate` it is not read.
    unsafe { gemm_raw(dst.as_mut_ptr().cast(), dst.len(), false, lhs, rhs, threads) }
}

/// The matrix product of [`gemm`] and [`gemm_into`] on a destination of `len` floats.
///
/// # Safety
/// `dst` must be valid for `len` writes, and for `len` reads of initialised floats when
/// `accumulate`.
unsafe fn gemm_raw(
    dst: *mut f32,
    len: usize,
    accumulate: bool,
    lhs: Mat,
    rhs: Mat,
    threads: gemm::Parallelism,
) {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    assert_eq!(rhs.rows, k, "gemm: inner dimensions differ");
    assert!(len >= m * n, "gemm: destination too small");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            // SAFETY: `m·n ≤ len` floats are writable (the caller's contract).
            unsafe { std::ptr::write_bytes(dst, 0, m * n) };
        }
        return;
    }
    // SAFETY: the asserts above and in `Mat::rows` keep every index of the three matrices inside
    // their slices (transposition only swaps the two strides of an in-bounds view); gemm reads
    // the destination only when `accumulate` (its `read_dst`).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            n as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.col_stride,
            lhs.row_stride,
            rhs.data.as_ptr(),
            rhs.col_stride,
            rhs.row_stride,
            1.0,
            1.0,
            false,
            false,
            false,
            threads,
        );
    }
}

/// Split the batch across rayon's threads when there are enough images, else the GEMM.
fn gemm_threads(batch: usize) -> gemm::Parallelism {
    if batch >= rayon::current_num_threads() {
        gemm::Parallelism::None
    } else {
        gemm::Parallelism::Rayon(0)
    }
}

/// The im2col matrices of a convolution's forward pass are kept for its weight gradient (saving
/// the backward pass an im2col) when the batch's take at most this many floats (32 MB).
const KEEP_COLUMNS_MAX: usize = 8 << 20;

/// The convolution's forward pass on contiguous f32 data; with `keep_columns` (and a matrix
/// within [`KEEP_COLUMNS_MAX`], not a pointwise convolution) also the batch's im2col matrices
/// `[B, K, N]`.
fn conv_forward(
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    d: &ConvDims,
    keep_columns: bool,
) -> (Vec<f32>, Option<Vec<f32>>) {
    let (k, n, o) = (d.k(), d.n(), d.c_out);
    let len = d.batch * o * n;
    if len == 0 {
        return (Vec::new(), None);
    }
    let threads = gemm_threads(d.batch);
    let weight = Mat::rows(w, o, k);
    let keep = keep_columns && !d.pointwise() && k > 0 && d.batch * k * n <= KEEP_COLUMNS_MAX;
    let mut columns = keep.then(|| Vec::<f32>::with_capacity(d.batch * k * n));
    // One image: its im2col matrix (into `kept`, the kept matrices' block, or this thread's
    // scratch), the GEMM, then the bias while the output block is in cache.
    let image_forward =
        |b: usize, y: &mut [MaybeUninit<f32>], kept: Option<&mut [MaybeUninit<f32>]>| {
            let image = &x[b * d.image_len()..(b + 1) * d.image_len()];
            match kept {
                Some(col) => {
                    im2col(image, d, col);
                    // SAFETY: `im2col` has just written every element of `col`.
                    let col = unsafe { &*(col as *const [MaybeUninit<f32>] as *const [f32]) };
                    gemm_into(y, weight, Mat::rows(col, k, n), threads);
                }
                None if d.pointwise() => gemm_into(y, weight, Mat::rows(image, k, n), threads),
                None => with_scratch(&COL, k * n, |col| {
                    im2col_into(image, d, col);
                    gemm_into(y, weight, Mat::rows(col, k, n), threads);
                }),
            }
            // SAFETY: `gemm_into` has just written every element of `y`.
            let y = unsafe { &mut *(y as *mut [MaybeUninit<f32>] as *mut [f32]) };
            for (row, &b) in y.chunks_mut(n).zip(bias) {
                if b != 0.0 {
                    row.iter_mut().for_each(|v| *v += b);
                }
            }
        };
    let fill = |out: &mut [MaybeUninit<f32>]| match columns.as_mut() {
        Some(c) => out
            .par_chunks_mut(o * n)
            .zip(c.spare_capacity_mut()[..d.batch * k * n].par_chunks_mut(k * n))
            .enumerate()
            .for_each(|(b, (y, col))| image_forward(b, y, Some(col))),
        None => out
            .par_chunks_mut(o * n)
            .enumerate()
            .for_each(|(b, y)| image_forward(b, y, None)),
    };
    // SAFETY: `image_forward` writes every element of each image's `[O, N]` block.
    let out = unsafe { uninit_vec(len, fill) };
    if let Some(c) = columns.as_mut() {
        // SAFETY: `fill` ran `im2col` on every image's `[K, N]` block of the kept matrices.
        unsafe { c.set_len(d.batch * k * n) };
    }
    (out, columns)
}

thread_local! {
    /// Per-thread im2col buffers, kept between calls: allocating (and zeroing) a fresh
    /// several-MB matrix per image and layer cost more than filling it.
    static COL: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
    static DCOL: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
    /// The cross-entropy's full-resolution scores of one image ([`crate::fused`]).
    pub(crate) static LOSS_SCORES: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// A vector of `len` values that `fill` writes, without zeroing the memory first (zeroing the
/// outputs of the convolutions, batch norm and pooling was ~5 % of a SegNet training step).
///
/// # Safety
/// `fill` must write every element of the slice it is given (with [`MaybeUninit::write`]).
pub(crate) unsafe fn uninit_vec<T>(len: usize, fill: impl FnOnce(&mut [MaybeUninit<T>])) -> Vec<T> {
    let mut v = Vec::with_capacity(len);
    fill(&mut v.spare_capacity_mut()[..len]);
    // SAFETY: the caller's `fill` initialised all `len` elements.
    unsafe { v.set_len(len) };
    v
}

/// Runs `f` on `len` floats of this thread's `buffer` (contents unspecified: `f` must write
/// before it reads). A buffer already in use on this thread (rayon may run another task here
/// while a GEMM waits) gives way to a fresh one.
pub(crate) fn with_scratch<R>(
    buffer: &'static std::thread::LocalKey<RefCell<Vec<f32>>>,
    len: usize,
    f: impl FnOnce(&mut [f32]) -> R,
) -> R {
    buffer.with(|cell| match cell.try_borrow_mut() {
        Ok(mut v) => {
            if v.len() < len {
                v.resize(len, 0.0);
            }
            f(&mut v[..len])
        }
        Err(_) => f(&mut vec![0f32; len]),
    })
}

/// Which gradients the backward pass must produce.
#[derive(Clone, Copy)]
struct Wanted {
    x: bool,
    weight: bool,
    bias: bool,
}

/// What [`conv_backward`] reads of the forward pass.
struct ConvInputs<'a> {
    x: &'a [f32],
    w: &'a [f32],
    /// The batch's im2col matrices `[B, K, N]`, where the forward pass kept them.
    columns: Option<&'a [f32]>,
}

/// The convolution's backward pass: (dX, dW, db) for the gradient `dy` of its output.
fn conv_backward(
    inputs: ConvInputs,
    dy: &[f32],
    d: &ConvDims,
    wanted: Wanted,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let ConvInputs { x, w, columns } = inputs;
    let (k, n, o) = (d.k(), d.n(), d.c_out);
    let threads = gemm_threads(d.batch);
    let weight = Mat::rows(w, o, k);
    let mut dx = vec![0f32; if wanted.x { x.len() } else { 0 }];
    let image_grads: Vec<Option<&mut [f32]>> = if wanted.x && d.image_len() > 0 {
        dx.chunks_mut(d.image_len()).map(Some).collect()
    } else {
        (0..d.batch).map(|_| None).collect()
    };
    // Per-thread partial sums of dW and db.
    struct Partial {
        dw: Vec<f32>,
        db: Vec<f32>,
    }
    let (dw, db) = image_grads
        .into_par_iter()
        .enumerate()
        .fold(
            || Partial {
                dw: vec![0f32; if wanted.weight { o * k } else { 0 }],
                db: vec![0f32; if wanted.bias { o } else { 0 }],
            },
            |mut p, (b, dx_image)| {
                let image = &x[b * d.image_len()..(b + 1) * d.image_len()];
                let grad = Mat::rows(&dy[b * o * n..(b + 1) * o * n], o, n);
                if wanted.weight {
                    // dWᵀ [K, O] += col · dYᵀ: stored this way round, gemm's microkernel runs
                    // along the O output channels (multiples of its 16 lanes) rather than
                    // along K (27 for an RGB input).
                    if let Some(columns) = columns {
                        let col = &columns[b * k * n..(b + 1) * k * n];
                        gemm(&mut p.dw, true, Mat::rows(col, k, n), grad.t(), threads);
                    } else if d.pointwise() {
                        gemm(&mut p.dw, true, Mat::rows(image, k, n), grad.t(), threads);
                    } else {
                        with_scratch(&COL, k * n, |col| {
                            im2col_into(image, d, col);
                            gemm(&mut p.dw, true, Mat::rows(col, k, n), grad.t(), threads);
                        });
                    }
                }
                if wanted.bias {
                    for (sum, row) in p.db.iter_mut().zip(grad.data.chunks(n)) {
                        *sum += lane_sum(row, |v| v) as f32;
                    }
                }
                if let Some(dx_image) = dx_image {
                    if d.pointwise() {
                        gemm(dx_image, false, weight.t(), grad, threads);
                    } else {
                        with_scratch(&DCOL, k * n, |dcol| {
                            gemm(dcol, false, weight.t(), grad, threads);
                            col2im_add(dcol, d, dx_image);
                        });
                    }
                }
                p
            },
        )
        .map(|p| (p.dw, p.db))
        .reduce(
            || {
                (
                    vec![0f32; if wanted.weight { o * k } else { 0 }],
                    vec![0f32; if wanted.bias { o } else { 0 }],
                )
            },
            |(mut dw, mut db), (dw2, db2)| {
                dw.iter_mut().zip(dw2).for_each(|(a, b)| *a += b);
                db.iter_mut().zip(db2).for_each(|(a, b)| *a += b);
                (dw, db)
            },
        );
    // dW [O, K] from the accumulated dWᵀ.
    let dw = if wanted.weight {
        let mut out = vec![0f32; o * k];
        for (ki, row) in dw.chunks(o).enumerate() {
            for (oi, &v) in row.iter().enumerate() {
                out[oi * k + ki] = v;
            }
        }
        out
    } else {
        dw
    };
    (dx, dw, db)
}

/// `unfold4d`: per image, the im2col matrix.
fn unfold_forward(x: &[f32], d: &ConvDims) -> Vec<f32> {
    let (k, n) = (d.k(), d.n());
    let mut out = vec![0f32; d.batch * k * n];
    if out.is_empty() {
        return out;
    }
    out.par_chunks_mut(k * n)
        .zip(x.par_chunks(d.image_len()))
        .for_each(|(col, image)| im2col_into(image, d, col));
    out
}

/// The gradient of `unfold4d`: col2im of each image's gradient.
fn unfold_backward(dcol: &[f32], d: &ConvDims) -> Vec<f32> {
    let (k, n) = (d.k(), d.n());
    let mut dx = vec![0f32; d.batch * d.image_len()];
    if dx.is_empty() {
        return dx;
    }
    dx.par_chunks_mut(d.image_len())
        .zip(dcol.par_chunks(k * n))
        .for_each(|(image, col)| col2im_add(col, d, image));
    dx
}

// ---------------------------------------------------------------------------------------------
// Flex tensors in and out.

/// The contiguous f32 values of a Flex tensor and its shape.
pub(crate) fn values(t: &FlexTensor) -> (FlexTensor, Vec<usize>) {
    let t = t.to_contiguous();
    let shape = t.layout().shape().to_vec();
    (t, shape)
}

/// The f32 values of a contiguous Flex tensor (see [`values`]), without copying.
pub(crate) fn slice_of(t: &FlexTensor) -> &[f32] {
    let start = t.layout().start_offset();
    let len = t.layout().num_elements();
    &t.storage::<f32>()[start..start + len]
}

pub(crate) fn flex_tensor(data: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(data, shape))
}

pub(crate) fn dims4(shape: &[usize]) -> [usize; 4] {
    shape
        .try_into()
        .unwrap_or_else(|_| panic!("expected a 4-D tensor, got shape {shape:?}"))
}

fn conv_dims(x: &[usize], w: &[usize], geometry: ConvGeometry) -> ConvDims {
    let (x, w) = (dims4(x), dims4(w));
    assert_eq!(
        x[1], w[1],
        "conv2d: input has {} channels, weight expects {}",
        x[1], w[1]
    );
    ConvDims::new(x, w[0], [w[2], w[3]], geometry)
}

fn flex_conv(
    x: &FlexTensor,
    weight: &FlexTensor,
    bias: &FlexTensor,
    geometry: ConvGeometry,
    keep_columns: bool,
) -> (FlexTensor, Option<Arc<Vec<f32>>>) {
    let (x, x_shape) = values(x);
    let (w, w_shape) = values(weight);
    let (bias, _) = values(bias);
    let d = conv_dims(&x_shape, &w_shape, geometry);
    let (out, columns) = conv_forward(
        slice_of(&x),
        slice_of(&w),
        slice_of(&bias),
        &d,
        keep_columns,
    );
    (
        flex_tensor(out, vec![d.batch, d.c_out, d.oh, d.ow]),
        columns.map(Arc::new),
    )
}

fn unfold_dims(x: &[usize], kernel: [usize; 2], geometry: ConvGeometry) -> ConvDims {
    let x = dims4(x);
    ConvDims::new(x, x[1] * kernel[0] * kernel[1], kernel, geometry)
}

impl Im2colOps for Flex {
    fn im2col_conv2d(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        geometry: ConvGeometry,
    ) -> FlexTensor {
        flex_conv(&x, &weight, &bias, geometry, false).0
    }

    fn im2col_unfold(x: FlexTensor, kernel: [usize; 2], geometry: ConvGeometry) -> FlexTensor {
        let (x, shape) = values(&x);
        let d = unfold_dims(&shape, kernel, geometry);
        let out = unfold_forward(slice_of(&x), &d);
        flex_tensor(out, vec![d.batch, d.k(), d.n()])
    }
}

/// What the convolution's backward pass keeps: its input, its weight, the geometry and, where
/// the forward pass kept them, the batch's im2col matrices.
type ConvState = (FlexTensor, FlexTensor, ConvGeometry, Option<Arc<Vec<f32>>>);

fn conv_grads(state: ConvState, grad: FlexTensor, wanted: Wanted) -> [Option<FlexTensor>; 3] {
    let (x, weight, geometry, columns) = state;
    let (x, x_shape) = values(&x);
    let (w, w_shape) = values(&weight);
    let (grad, _) = values(&grad);
    let d = conv_dims(&x_shape, &w_shape, geometry);
    let inputs = ConvInputs {
        x: slice_of(&x),
        w: slice_of(&w),
        columns: columns.as_deref().map(Vec::as_slice),
    };
    let (dx, dw, db) = conv_backward(inputs, slice_of(&grad), &d, wanted);
    [
        wanted.x.then(|| flex_tensor(dx, x_shape)),
        wanted.weight.then(|| flex_tensor(dw, w_shape)),
        wanted.bias.then(|| flex_tensor(db, vec![d.c_out])),
    ]
}

#[derive(Debug)]
struct ConvBackward;

impl Backward<Flex, 3> for ConvBackward {
    type State = ConvState;

    fn backward(self, ops: Ops<ConvState, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let wanted = Wanted {
            x: ops.parents[0].is_some(),
            weight: ops.parents[1].is_some(),
            bias: ops.parents[2].is_some(),
        };
        let out = conv_grads(ops.state, grad, wanted);
        for (parent, g) in ops.parents.into_iter().zip(out) {
            if let (Some(node), Some(g)) = (parent, g) {
                grads.register::<Flex>(node.id, g);
            }
        }
    }
}

#[derive(Debug)]
struct UnfoldBackward;

impl Backward<Flex, 1> for UnfoldBackward {
    /// The input's shape, the kernel and the geometry.
    type State = (Vec<usize>, [usize; 2], ConvGeometry);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let [Some(node)] = ops.parents else {
            return;
        };
        let (shape, kernel, geometry) = ops.state;
        let d = unfold_dims(&shape, kernel, geometry);
        let (grad, _) = values(&grad);
        let dx = unfold_backward(slice_of(&grad), &d);
        grads.register::<Flex>(node.id, flex_tensor(dx, shape));
    }
}

impl<C: CheckpointStrategy> Im2colOps for Autodiff<Flex, C> {
    fn im2col_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        geometry: ConvGeometry,
    ) -> FloatTensor<Self> {
        // A weight that will get a gradient: keep the im2col matrices for it.
        let (out, columns) = flex_conv(
            x.primitive(),
            weight.primitive(),
            bias.primitive(),
            geometry,
            weight.is_tracked(),
        );
        match ConvBackward
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish(
                (
                    x.primitive().clone(),
                    weight.primitive().clone(),
                    geometry,
                    columns,
                ),
                out,
            ),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn im2col_unfold(
        x: FloatTensor<Self>,
        kernel: [usize; 2],
        geometry: ConvGeometry,
    ) -> FloatTensor<Self> {
        let shape = x.primitive().layout().shape().to_vec();
        let out = Flex::im2col_unfold(x.primitive().clone(), kernel, geometry);
        match UnfoldBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish((shape, kernel, geometry), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic values in [-1, 1) (a 64-bit LCG).
    fn values_from(seed: u64, n: usize) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    fn random(shape: [usize; 4], seed: u64, device: &Device) -> Tensor<4> {
        let n = shape.iter().product();
        Tensor::from_data(TensorData::new(values_from(seed, n), shape), device)
    }

    fn max_abs_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
        (a - b).abs().max().into_scalar()
    }

    /// Forward values and all three gradients against burn's own conv2d, on geometries the
    /// networks use (3×3, dilated, 7×7, 1×1) and a strided one.
    #[test]
    fn conv2d_matches_burn_forward_and_backward() {
        let device = Device::flex().autodiff();
        assert!(
            on_flex(&device),
            "the autodiff Flex device takes the im2col path"
        );
        let cases = [
            // (x shape, c_out, kernel, stride, padding, dilation, bias)
            ([3, 4, 9, 11], 5, 3, 1, 1, 1, true),
            ([2, 3, 10, 8], 4, 3, 1, 2, 2, false),
            ([2, 2, 12, 12], 3, 7, 1, 3, 1, true),
            ([3, 6, 5, 7], 2, 1, 1, 0, 1, true),
            ([1, 3, 9, 10], 4, 3, 2, 1, 1, true),
            ([2, 2, 6, 6], 3, 3, 1, 0, 1, false),
            // An image narrower and lower than the dilated window: whole tap rows fall off
            // it (a 3-wide, 2-high map under SegNet's dilation 4).
            ([2, 3, 2, 3], 4, 3, 1, 4, 4, true),
            // A strided convolution the same: the row-by-row im2col.
            ([1, 2, 3, 3], 2, 3, 2, 4, 4, false),
        ];
        for (i, (xs, c_out, k, s, p, dil, with_bias)) in cases.into_iter().enumerate() {
            let geometry = ConvGeometry {
                stride: [s, s],
                padding: [p, p],
                dilation: [dil, dil],
            };
            let x = random(xs, 10 + i as u64, &device).require_grad();
            let w = random([c_out, xs[1], k, k], 20 + i as u64, &device).require_grad();
            let b = with_bias.then(|| {
                Tensor::<1>::from_data(
                    TensorData::new(values_from(60 + i as u64, c_out), [c_out]),
                    &device,
                )
                .require_grad()
            });
            let ours = conv2d(x.clone(), w.clone(), b.clone(), geometry);
            let theirs = burn::tensor::module::conv2d(
                x.clone(),
                w.clone(),
                b.clone(),
                geometry.conv_options(),
            );
            assert_eq!(ours.dims(), theirs.dims(), "case {i}: output shape");
            let diff = max_abs_diff(ours.clone(), theirs.clone());
            assert!(diff < 1e-4, "case {i}: forward differs by {diff}");
            // A loss that weighs every output differently, so every gradient entry is checked.
            let weights = random(ours.dims(), 30 + i as u64, &device);
            let g_ours = (ours * weights.clone()).sum().backward();
            let g_theirs = (theirs * weights).sum().backward();
            let grad = |t: &Tensor<4>, g| t.grad(g).expect("gradient");
            let dx = max_abs_diff(grad(&x, &g_ours), grad(&x, &g_theirs));
            let dw = max_abs_diff(grad(&w, &g_ours), grad(&w, &g_theirs));
            assert!(dx < 1e-4, "case {i}: input gradient differs by {dx}");
            assert!(dw < 1e-3, "case {i}: weight gradient differs by {dw}");
            if let Some(b) = &b {
                let db = max_abs_diff(
                    b.grad(&g_ours).expect("bias gradient"),
                    b.grad(&g_theirs).expect("bias gradient"),
                );
                assert!(db < 1e-3, "case {i}: bias gradient differs by {db}");
            }
        }
    }

    #[test]
    fn unfold_matches_burn_forward_and_backward() {
        let device = Device::flex().autodiff();
        for (i, (xs, k, dil)) in [([2, 1, 9, 12], 5, 2), ([1, 3, 7, 6], 3, 1)]
            .into_iter()
            .enumerate()
        {
            let half = k / 2;
            let geometry = ConvGeometry {
                stride: [1, 1],
                padding: [half * dil; 2],
                dilation: [dil, dil],
            };
            let x = random(xs, 40 + i as u64, &device).require_grad();
            let ours = unfold4d(x.clone(), [k, k], geometry);
            let theirs =
                burn::tensor::module::unfold4d(x.clone(), [k, k], geometry.unfold_options());
            assert_eq!(ours.dims(), theirs.dims());
            let diff = max_abs_diff(ours.clone(), theirs.clone());
            assert!(diff < 1e-6, "case {i}: unfold differs by {diff}");
            let [a, b, c] = ours.dims();
            let weights = random([1, a, b, c], 50 + i as u64, &device).reshape([a, b, c]);
            let g_ours = (ours * weights.clone()).sum().backward();
            let g_theirs = (theirs * weights).sum().backward();
            let dx = max_abs_diff(
                x.grad(&g_ours).expect("gradient"),
                x.grad(&g_theirs).expect("gradient"),
            );
            assert!(dx < 1e-4, "case {i}: unfold gradient differs by {dx}");
        }
    }

    /// Without autodiff (inference) the same values come out, batch 1 (GEMM-parallel path) too.
    #[test]
    fn conv2d_without_autodiff_matches_burn() {
        let device = Device::flex();
        let geometry = ConvGeometry {
            stride: [1, 1],
            padding: [1, 1],
            dilation: [1, 1],
        };
        let x = random([1, 8, 20, 24], 7, &device);
        let w = random([16, 8, 3, 3], 8, &device);
        let ours = conv2d(x.clone(), w.clone(), None, geometry);
        let theirs = burn::tensor::module::conv2d(x, w, None, geometry.conv_options());
        assert!(max_abs_diff(ours, theirs) < 1e-4);
    }

    /// The weight gradient from the im2col matrices the forward pass kept is the one from
    /// recomputing them (the path of matrices over `KEEP_COLUMNS_MAX` and of frozen weights),
    /// bit for bit, for a strided dilated geometry with padding.
    #[test]
    fn kept_columns_give_the_recomputed_gradients() {
        let geometry = ConvGeometry {
            stride: [2, 1],
            padding: [2, 1],
            dilation: [2, 1],
        };
        let (xs, ws) = ([3, 5, 11, 13], [6, 5, 3, 3]);
        let (x, w, bias) = (
            values_from(1, xs.iter().product()),
            values_from(2, ws.iter().product()),
            values_from(3, 6),
        );
        let d = ConvDims::new(xs, ws[0], [ws[2], ws[3]], geometry);
        let (out, columns) = conv_forward(&x, &w, &bias, &d, true);
        let (plain, none) = conv_forward(&x, &w, &bias, &d, false);
        assert!(none.is_none());
        assert_eq!(out, plain);
        let columns = columns.expect("kept");
        assert_eq!(columns.len(), d.batch * d.k() * d.n());
        let dy = values_from(4, out.len());
        let wanted = Wanted {
            x: true,
            weight: true,
            bias: true,
        };
        let with_kept = |columns| {
            conv_backward(
                ConvInputs {
                    x: &x,
                    w: &w,
                    columns,
                },
                &dy,
                &d,
                wanted,
            )
        };
        assert_eq!(with_kept(Some(&columns)), with_kept(None));
    }

    /// The block-copy im2col of same-width convolutions gives the row-by-row one's matrix, for
    /// kernels 1–7, dilations 1–4 and images smaller than the window (taps wholly outside).
    #[test]
    fn shifted_im2col_rows_equal_the_row_by_row_ones() {
        for (h, w) in [(9, 13), (2, 3), (1, 1), (16, 5)] {
            for k in [1, 3, 5, 7] {
                for dilation in [1, 2, 4] {
                    let pad = dilation * (k - 1) / 2;
                    let geometry = ConvGeometry {
                        stride: [1, 1],
                        padding: [pad, pad],
                        dilation: [dilation, dilation],
                    };
                    let d = ConvDims::new([1, 2, h, w], 1, [k, k], geometry);
                    assert_eq!((d.oh, d.ow), (h, w));
                    let image = values_from((h * w + k + dilation) as u64, 2 * h * w);
                    let channel = &image[h * w..];
                    for ky in 0..k {
                        for kx in 0..k {
                            let mut a = vec![MaybeUninit::new(f32::NAN); h * w];
                            let mut b = vec![MaybeUninit::new(f32::NAN); h * w];
                            im2col_row(channel, &d, ky, kx, &mut a);
                            im2col_row_shifted(channel, &d, ky, kx, &mut b);
                            // SAFETY: initialised (NaN) before, so reading is defined either way.
                            let (a, b): (Vec<f32>, Vec<f32>) = unsafe {
                                (
                                    a.iter().map(|v| v.assume_init()).collect(),
                                    b.iter().map(|v| v.assume_init()).collect(),
                                )
                            };
                            assert!(
                                a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
                                "{h}x{w}, k {k}, dilation {dilation}, tap ({ky}, {kx}): {a:?} vs {b:?}"
                            );
                            assert!(b.iter().all(|v| !v.is_nan()), "an element was not written");
                        }
                    }
                }
            }
        }
    }
}
