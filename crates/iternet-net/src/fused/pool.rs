//! 2×2 max pooling with argmax indices and SegNet unpooling, with their gradients.

use burn::backend::Dispatch;
use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::tensor::{DType, Int, Tensor, TensorData};
use rayon::prelude::*;

use super::math::vectorised_kernel;
use super::{FusedOps, on_flex};
use crate::fastconv::{dims4, slice_of, uninit_vec, values};
use std::mem::MaybeUninit;

/// 2×2 max pooling with stride 2 (odd sizes floored) of `x` `[B, C, H, W]`: the pooled map
/// and, per output cell, the flat index within its `H × W` plane of the maximum (the first of
/// equal values in row-major order; a NaN wins, as burn's). The values and indices of burn's
/// `max_pool2d_with_indices`.
pub fn max_pool2x2(x: Tensor<4>) -> (Tensor<4>, Tensor<4, Int>) {
    if !on_flex(&x.device()) || x.dtype() != DType::F32 {
        return burn::tensor::module::max_pool2d_with_indices(
            x,
            burn::tensor::ops::MaxPoolOptions::new([2, 2]),
        );
    }
    let (values, indices) = <Dispatch as FusedOps>::fused_max_pool2x2(x.into_dispatch());
    (
        Tensor::from_dispatch(values),
        Tensor::from_dispatch(indices),
    )
}

/// SegNet unpooling: the values of `x` (`[B, C, h, w]`) written into a zero map of
/// `[B, C, size[0], size[1]]` at the argmax positions `indices` of [`max_pool2x2`]
/// (a scatter-add, as burn's `scatter` with `IndexingUpdateOp::Add` on a zero map).
pub fn unpool(x: Tensor<4>, indices: Tensor<4, Int>, size: [usize; 2]) -> Tensor<4> {
    if !on_flex(&x.device()) || x.dtype() != DType::F32 {
        return crate::blocks::unpool_reference(x, indices, size);
    }
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_unpool(
        x.into_dispatch(),
        indices.into_dispatch(),
        size,
    ))
}

/// 2×2 max pooling of contiguous `[planes, h, w]` data: values and flat argmax indices.
fn pool_forward(x: &[f32], planes: usize, h: usize, w: usize) -> (Vec<f32>, Vec<i64>) {
    let (oh, ow) = (h / 2, w / 2);
    let len = planes * oh * ow;
    if len == 0 {
        return (Vec::new(), Vec::new());
    }
    let mut indices = Vec::with_capacity(len);
    let fill = |values: &mut [MaybeUninit<f32>]| {
        values
            .par_chunks_mut(oh * ow)
            .zip(indices.spare_capacity_mut()[..len].par_chunks_mut(oh * ow))
            .enumerate()
            .for_each(|(p, (vals, idx))| {
                let plane = &x[p * h * w..(p + 1) * h * w];
                pool_plane(plane, w, vals, idx)
            })
    };
    // SAFETY: `pool_plane` writes every value and index of its plane (`oh` rows of `ow`), and
    // the planes of both outputs pair up one to one.
    let values = unsafe { uninit_vec(len, fill) };
    // SAFETY: written by `fill` above, plane for plane with the values.
    unsafe { indices.set_len(len) };
    (values, indices)
}

vectorised_kernel! {
/// One plane's 2×2 maxima and their flat indices (rows of `w` values in, `vals.len() / (w / 2)`
/// rows out), every one written.
fn pool_plane(
    plane: &[f32],
    w: usize,
    vals: &mut [MaybeUninit<f32>],
    idx: &mut [MaybeUninit<i64>],
) {
    let ow = w / 2;
    for (y, (vals, idx)) in vals
        .chunks_exact_mut(ow)
        .zip(idx.chunks_exact_mut(ow))
        .enumerate()
    {
        let (r0, r1) = (2 * y * w, (2 * y + 1) * w);
        let (top, bottom) = (&plane[r0..r0 + 2 * ow], &plane[r1..r1 + 2 * ow]);
        for (xo, (((v, i), t), b)) in vals
            .iter_mut()
            .zip(idx.iter_mut())
            .zip(top.chunks_exact(2))
            .zip(bottom.chunks_exact(2))
            .enumerate()
        {
            // scan order: top-left, top-right, bottom-left, bottom-right
            let (mut best, mut at) = (t[0], r0 + 2 * xo);
            for (cand, pos) in [
                (t[1], r0 + 2 * xo + 1),
                (b[0], r1 + 2 * xo),
                (b[1], r1 + 2 * xo + 1),
            ] {
                if cand > best || cand.is_nan() {
                    best = cand;
                    at = pos;
                }
            }
            v.write(best);
            i.write(at as i64);
        }
    }
}
}

/// Scatter-add of `src` (`[planes, n]`) into zero planes of `plane_len` at `indices`.
fn scatter_planes(src: &[f32], indices: &[i64], planes: usize, plane_len: usize) -> Vec<f32> {
    let mut out = vec![0f32; planes * plane_len];
    if out.is_empty() || src.is_empty() {
        return out;
    }
    let n = src.len() / planes;
    out.par_chunks_mut(plane_len)
        .zip(src.par_chunks(n).zip(indices.par_chunks(n)))
        .for_each(|(dst, (vals, idx))| {
            for (&v, &i) in vals.iter().zip(idx) {
                dst[i as usize] += v;
            }
        });
    out
}

/// Gather of `src` planes (`[planes, plane_len]`) at `indices` (`[planes, n]`).
fn gather_planes(src: &[f32], indices: &[i64], planes: usize, plane_len: usize) -> Vec<f32> {
    let mut out = vec![0f32; indices.len()];
    if out.is_empty() {
        return out;
    }
    let n = indices.len() / planes;
    out.par_chunks_mut(n)
        .zip(indices.par_chunks(n).zip(src.par_chunks(plane_len)))
        .for_each(|(dst, (idx, plane))| {
            for (o, &i) in dst.iter_mut().zip(idx) {
                *o = plane[i as usize];
            }
        });
    out
}

/// Indices as a contiguous i64 Flex tensor (those of `fused_max_pool2x2` already are).
pub(super) fn indices_i64(t: &FlexTensor) -> FlexTensor {
    let t = t.to_contiguous();
    if t.dtype() == DType::I64 {
        t
    } else {
        FlexTensor::from_data(t.into_data().convert::<i64>())
    }
}

fn slice_i64(t: &FlexTensor) -> &[i64] {
    let start = t.layout().start_offset();
    let len = t.layout().num_elements();
    &t.storage::<i64>()[start..start + len]
}

pub(super) fn flex_pool(x: &FlexTensor) -> (FlexTensor, FlexTensor, Vec<usize>) {
    let (x, shape) = values(x);
    let [b, c, h, w] = dims4(&shape);
    assert!(h >= 2 && w >= 2, "2×2 max pooling of a {h}×{w} map");
    let (pooled, indices) = pool_forward(slice_of(&x), b * c, h, w);
    let out_shape = vec![b, c, h / 2, w / 2];
    (
        FlexTensor::from_data(TensorData::new(pooled, out_shape.clone())),
        FlexTensor::from_data(TensorData::new(indices, out_shape)),
        shape,
    )
}

pub(super) fn flex_unpool(x: &FlexTensor, indices: &FlexTensor, size: [usize; 2]) -> FlexTensor {
    let (x, shape) = values(x);
    let [b, c, _, _] = dims4(&shape);
    let indices = indices_i64(indices);
    let (values, idx) = (slice_of(&x), slice_i64(&indices));
    assert_eq!(
        idx.len(),
        values.len(),
        "unpool: {} indices for {} values",
        idx.len(),
        values.len()
    );
    let plane = size[0] * size[1];
    assert!(
        idx.iter().all(|&i| (0..plane as i64).contains(&i)),
        "unpool: an index outside the {}×{} plane",
        size[0],
        size[1]
    );
    let out = scatter_planes(values, idx, b * c, plane);
    FlexTensor::from_data(TensorData::new(out, [b, c, size[0], size[1]]))
}

#[derive(Debug)]
pub(super) struct PoolBackward;

impl Backward<Flex, 1> for PoolBackward {
    /// The argmax indices (contiguous i64) and the input's shape.
    type State = (FlexTensor, Vec<usize>);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let [Some(node)] = ops.parents else {
            return;
        };
        let (indices, shape) = ops.state;
        let [b, c, h, w] = dims4(&shape);
        let (grad, _) = values(&grad);
        let dx = scatter_planes(slice_of(&grad), slice_i64(&indices), b * c, h * w);
        grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dx, shape)));
    }
}

#[derive(Debug)]
pub(super) struct UnpoolBackward;

impl Backward<Flex, 1> for UnpoolBackward {
    /// The indices (contiguous i64), the input's shape and the output plane's length.
    type State = (FlexTensor, Vec<usize>, usize);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let [Some(node)] = ops.parents else {
            return;
        };
        let (indices, shape, plane) = ops.state;
        let [b, c, _, _] = dims4(&shape);
        let (grad, _) = values(&grad);
        let dx = gather_planes(slice_of(&grad), slice_i64(&indices), b * c, plane);
        grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dx, shape)));
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs_diff;
    use super::*;
    use burn::tensor::{Device, Distribution};

    /// Pooling and unpooling equal burn's max_pool2d_with_indices and scatter, values, indices
    /// and gradients, on an odd size and with ties (ReLU zeros).
    #[test]
    fn pooling_matches_burn() {
        let device = Device::flex().autodiff();
        for shape in [[2, 3, 8, 6], [1, 2, 7, 5]] {
            let x = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let x = burn::tensor::activation::relu(x); // ties at zero
            let a = x.clone().require_grad();
            let b = x.require_grad();
            let (pa, ia) = max_pool2x2(a.clone());
            let (pb, ib) = burn::tensor::module::max_pool2d_with_indices(
                b.clone(),
                burn::tensor::ops::MaxPoolOptions::new([2, 2]),
            );
            assert_eq!(pa.dims(), pb.dims());
            assert_eq!(max_abs_diff(pa.clone(), pb.clone()), 0.0);
            let (ia_v, ib_v) = (
                ia.clone()
                    .into_data()
                    .convert::<i64>()
                    .try_into_vec::<i64>()
                    .unwrap(),
                ib.clone()
                    .into_data()
                    .convert::<i64>()
                    .try_into_vec::<i64>()
                    .unwrap(),
            );
            assert_eq!(ia_v, ib_v, "argmax indices");
            let size = [shape[2], shape[3]];
            let ua = unpool(pa.clone() * 1.5, ia, size);
            let ub = crate::blocks::unpool_reference(pb.clone() * 1.5, ib, size);
            assert_eq!(max_abs_diff(ua.clone(), ub.clone()), 0.0);
            // a loss that weighs every output differently
            let weights = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            let pw = Tensor::<4>::random(pa.dims(), Distribution::Normal(0.0, 1.0), &device);
            let la = (ua * weights.clone()).sum() + (pa * pw.clone()).sum();
            let lb = (ub * weights).sum() + (pb * pw).sum();
            let ga = a.grad(&la.backward()).expect("grad");
            let gb = b.grad(&lb.backward()).expect("grad");
            assert!(gb.clone().abs().max().into_scalar::<f32>() > 0.1);
            assert!(max_abs_diff(ga, gb) < 1e-6, "pooling gradients differ");
        }
    }
}
