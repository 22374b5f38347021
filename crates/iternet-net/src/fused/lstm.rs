//! The LSTM recurrence over whole sequences and its backpropagation through time.

use burn::backend::Dispatch;
use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops};
use burn::backend::flex::FlexTensor;
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

use super::math::{sigmoid, tanh, vectorised_kernel};
use super::{FusedOps, on_flex};
use crate::fastconv::{flex_tensor, slice_of, values};

/// The recurrence of a standard LSTM from a zero state over `projected` (`[N, T, 4H]`: each
/// step's input projection plus both biases, gates stacked input, forget, output, cell) with
/// the hidden weights `hidden_weights` (`[H, 4H]`, the same stacking), backwards in time if
/// `reverse`: the hidden states `[N, T, H]`, with
///
/// ```text
/// z = projected[t] + h·W_h,  i, f, o = σ(z_i, z_f, z_o),  g = tanh(z_g)
/// c = f ⊙ c + i ⊙ g,  h = o ⊙ tanh(c)
/// ```
///
/// `None` where this kernel does not apply (another backend or dtype): the caller runs the
/// steps as tensor operations.
pub fn lstm_recurrence(
    projected: Tensor<3>,
    hidden_weights: Tensor<2>,
    reverse: bool,
) -> Option<Tensor<3>> {
    if !on_flex(&projected.device()) || projected.dtype() != DType::F32 {
        return None;
    }
    Some(Tensor::from_dispatch(
        <Dispatch as FusedOps>::fused_lstm_recurrence(
            projected.into_dispatch(),
            hidden_weights.into_dispatch(),
            reverse,
        ),
    ))
}

/// Sizes of an LSTM recurrence: sequences, steps, hidden width.
#[derive(Clone, Copy, Debug)]
pub(super) struct LstmDims {
    pub(super) n: usize,
    pub(super) t: usize,
    pub(super) h: usize,
}

impl LstmDims {
    /// The time steps in the order the recurrence visits them.
    fn order(&self, reverse: bool) -> Vec<usize> {
        if reverse {
            (0..self.t).rev().collect()
        } else {
            (0..self.t).collect()
        }
    }
}

/// What the forward recurrence keeps: hidden states `[N, T, H]`, the gate activations
/// `[N, T, 4H]` (i, f, o, g) and the cell states `[N, T, H]`.
pub(super) struct LstmForward {
    pub(super) hidden: Vec<f32>,
    pub(super) gates: Vec<f32>,
    pub(super) cells: Vec<f32>,
}

fn lstm_forward(projected: &[f32], wh: &[f32], d: LstmDims, reverse: bool) -> LstmForward {
    let (t, h) = (d.t, d.h);
    let g4 = 4 * h;
    let mut out = LstmForward {
        hidden: vec![0f32; d.n * t * h],
        gates: vec![0f32; d.n * t * g4],
        cells: vec![0f32; d.n * t * h],
    };
    if out.hidden.is_empty() {
        return out;
    }
    let order = d.order(reverse);
    out.hidden
        .par_chunks_mut(t * h)
        .zip(out.gates.par_chunks_mut(t * g4))
        .zip(out.cells.par_chunks_mut(t * h))
        .zip(projected.par_chunks(t * g4))
        .for_each(|(((hs, gs), cs), proj)| sequence_forward(proj, wh, &order, h, hs, gs, cs));
    out
}

vectorised_kernel! {
/// One sequence's recurrence (`proj` `[T, 4H]` → hidden states `hs` and cells `cs` `[T, H]`,
/// gate activations `gs` `[T, 4H]`), steps in `order`.
fn sequence_forward(
    proj: &[f32],
    wh: &[f32],
    order: &[usize],
    h: usize,
    hs: &mut [f32],
    gs: &mut [f32],
    cs: &mut [f32],
) {
    let g4 = 4 * h;
    let mut hidden = vec![0f32; h];
    let mut cell = vec![0f32; h];
    let mut z = vec![0f32; g4];
    for &step in order {
        z.copy_from_slice(&proj[step * g4..(step + 1) * g4]);
        for (&hk, row) in hidden.iter().zip(wh.chunks_exact(g4)) {
            for (zj, &w) in z.iter_mut().zip(row) {
                *zj += hk * w;
            }
        }
        let gate = &mut gs[step * g4..(step + 1) * g4];
        let (sig, cand) = gate.split_at_mut(3 * h);
        for (a, &v) in sig.iter_mut().zip(&z[..3 * h]) {
            *a = sigmoid(v);
        }
        for (a, &v) in cand.iter_mut().zip(&z[3 * h..]) {
            *a = tanh(v);
        }
        let (i, rest) = gate.split_at(h);
        let (f, rest) = rest.split_at(h);
        let (o, g) = rest.split_at(h);
        for k in 0..h {
            cell[k] = f[k] * cell[k] + i[k] * g[k];
            hidden[k] = o[k] * tanh(cell[k]);
        }
        cs[step * h..(step + 1) * h].copy_from_slice(&cell);
        hs[step * h..(step + 1) * h].copy_from_slice(&hidden);
    }
}
}

/// Backpropagation through time: the gradients of `projected` (`[N, T, 4H]`) and of the
/// hidden weights (`[H, 4H]`) for the gradient `d_hidden` of the hidden states.
fn lstm_backward(
    fwd: &LstmForward,
    wh: &[f32],
    d_hidden: &[f32],
    d: LstmDims,
    reverse: bool,
) -> (Vec<f32>, Vec<f32>) {
    let (t, h) = (d.t, d.h);
    let g4 = 4 * h;
    let mut d_proj = vec![0f32; d.n * t * g4];
    if d_proj.is_empty() {
        return (d_proj, vec![0f32; h * g4]);
    }
    let order = d.order(reverse);
    // W_hᵀ [4H, H], for dh_prev = dz·W_hᵀ along k.
    let mut wt = vec![0f32; g4 * h];
    for (k, row) in wh.chunks_exact(g4).enumerate() {
        for (j, &w) in row.iter().enumerate() {
            wt[j * h + k] = w;
        }
    }
    let d_wh = d_proj
        .par_chunks_mut(t * g4)
        .enumerate()
        .fold(
            || vec![0f32; h * g4],
            |mut d_wh, (s, dp)| {
                let (hs, cs) = (
                    &fwd.hidden[s * t * h..][..t * h],
                    &fwd.cells[s * t * h..][..t * h],
                );
                let gs = &fwd.gates[s * t * g4..][..t * g4];
                let dh_out = &d_hidden[s * t * h..][..t * h];
                sequence_backward(hs, cs, gs, dh_out, &wt, &order, h, dp, &mut d_wh);
                d_wh
            },
        )
        .reduce(
            || vec![0f32; h * g4],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
                a
            },
        );
    (d_proj, d_wh)
}

vectorised_kernel! {
/// One sequence's backpropagation through time: `dp` (`[T, 4H]`) gets the gradient of its
/// projected inputs, `d_wh` (`[H, 4H]`) accumulates the hidden weights' gradient.
#[allow(clippy::too_many_arguments)]
fn sequence_backward(
    hs: &[f32],
    cs: &[f32],
    gs: &[f32],
    dh_out: &[f32],
    wt: &[f32],
    order: &[usize],
    h: usize,
    dp: &mut [f32],
    d_wh: &mut [f32],
) {
    let g4 = 4 * h;
    let zeros = vec![0f32; h];
    let mut dh_next = vec![0f32; h];
    let mut dc_next = vec![0f32; h];
    for (pos, &step) in order.iter().enumerate().rev() {
        let prev = pos.checked_sub(1).map(|p| order[p]);
        let gate = &gs[step * g4..(step + 1) * g4];
        let (i, f, o, g) = (
            &gate[..h],
            &gate[h..2 * h],
            &gate[2 * h..3 * h],
            &gate[3 * h..4 * h],
        );
        let dh_step = &dh_out[step * h..][..h];
        let c_step = &cs[step * h..][..h];
        let c_prev = prev.map_or(&zeros[..], |p| &cs[p * h..][..h]);
        let dz = &mut dp[step * g4..(step + 1) * g4];
        let (dz_i, rest) = dz.split_at_mut(h);
        let (dz_f, rest) = rest.split_at_mut(h);
        let (dz_o, dz_g) = rest.split_at_mut(h);
        let (dz_g, dc_next, dh_next_ro) = (&mut dz_g[..h], &mut dc_next[..h], &dh_next[..h]);
        for k in 0..h {
            let dh = dh_step[k] + dh_next_ro[k];
            let tc = tanh(c_step[k]);
            let dc = dc_next[k] + dh * o[k] * (1.0 - tc * tc);
            dz_i[k] = dc * g[k] * i[k] * (1.0 - i[k]);
            dz_f[k] = dc * c_prev[k] * f[k] * (1.0 - f[k]);
            dz_o[k] = dh * tc * o[k] * (1.0 - o[k]);
            dz_g[k] = dc * i[k] * (1.0 - g[k] * g[k]);
            dc_next[k] = dc * f[k];
        }
        let dz = &dp[step * g4..(step + 1) * g4];
        // dW_h += h_prevᵀ·dz ; dh_prev = dz·W_hᵀ, summed over the gate inputs j in order (as
        // a dot product per k would), one row of W_hᵀ at a time so the loop runs along k.
        if let Some(p) = prev {
            let h_prev = &hs[p * h..][..h];
            for (&hk, row) in h_prev.iter().zip(d_wh.chunks_exact_mut(g4)) {
                for (dw, &z) in row.iter_mut().zip(dz) {
                    *dw += hk * z;
                }
            }
            dh_next.fill(0.0);
            for (&z, w_col) in dz.iter().zip(wt.chunks_exact(h)) {
                for (acc, &w) in dh_next.iter_mut().zip(w_col) {
                    *acc += w * z;
                }
            }
        } else {
            dh_next.fill(0.0);
        }
    }
}
}

fn lstm_dims(projected: &[usize], hidden_weights: &[usize]) -> LstmDims {
    let [n, t, g4]: [usize; 3] = projected.try_into().unwrap_or_else(|_| {
        panic!("LSTM: projected inputs of shape {projected:?}, not [N, T, 4H]")
    });
    assert!(
        g4 % 4 == 0 && hidden_weights == [g4 / 4, g4],
        "LSTM: hidden weights {hidden_weights:?} for {g4} gate inputs"
    );
    LstmDims { n, t, h: g4 / 4 }
}

pub(super) fn flex_lstm(
    projected: &FlexTensor,
    wh: &FlexTensor,
    reverse: bool,
) -> (LstmForward, LstmDims, FlexTensor) {
    let (p, p_shape) = values(projected);
    let (w, w_shape) = values(wh);
    let d = lstm_dims(&p_shape, &w_shape);
    let fwd = lstm_forward(slice_of(&p), slice_of(&w), d, reverse);
    (fwd, d, w)
}

#[derive(Debug)]
pub(super) struct LstmBackward;

impl Backward<Flex, 2> for LstmBackward {
    /// The forward recurrence's states, the hidden weights (contiguous), the sizes, the direction.
    type State = (std::sync::Arc<LstmForward>, FlexTensor, LstmDims, bool);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let (fwd, wh, d, reverse) = ops.state;
        let (grad, _) = values(&grad);
        let (d_proj, d_wh) = lstm_backward(&fwd, slice_of(&wh), slice_of(&grad), d, reverse);
        let [pp, pw] = ops.parents;
        if let Some(node) = pp {
            grads.register::<Flex>(node.id, flex_tensor(d_proj, vec![d.n, d.t, 4 * d.h]));
        }
        if let Some(node) = pw {
            grads.register::<Flex>(node.id, flex_tensor(d_wh, vec![d.h, 4 * d.h]));
        }
    }
}

impl std::fmt::Debug for LstmForward {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "LstmForward({} states)", self.hidden.len())
    }
}
