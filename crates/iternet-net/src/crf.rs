//! Continuous-CRF mean-field block (DESIGN §5; Xu et al., CVPR 2017, Eq. 10–12 as used by the
//! IterNet depth sub-network, Yang et al. 2020 §III-A).
//!
//! One block refines a depth map `h` towards an observation `o` with T mean-field iterations
//!
//! ```text
//! h⁽ᵗ⁺¹⁾ᵢ = (oᵢ + 2·w_s·S̄ᵢ(h⁽ᵗ⁾) + 2·w_b·B̄ᵢ(h⁽ᵗ⁾)) / (1 + 2·w_s·S̄ᵢ(1) + 2·w_b·B̄ᵢ(1))
//! ```
//!
//! with `h⁽⁰⁾` the block's initial estimate. `S̄` is a Gaussian spatial filter (θγ pixels, centre
//! excluded, weights summing to one) and `B̄` a bilateral filter on pixel position (θα) and a
//! guidance image (θβ), normalised by the same spatial-kernel sum so that `B̄(1) ∈ [0, 1]` says
//! how many similar neighbours a pixel has. The original uses a permutohedral lattice for `B̄`;
//! here it is a dilated `k×k` window (dilation chosen so the window spans ±1.5 θα), which is
//! exact on its taps and differentiable in `h`; the guidance weights are constants, computed
//! once per image on the CPU. The
//! learnable weights `w_s`, `w_b` (initialised to 3 and 5) are shared across iterations and
//! clamped at zero; with both at zero the block returns the observation unchanged.

use burn::module::{Module, Param};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

use crate::fastconv::{ConvGeometry, conv2d};

/// Pre-computed bilateral weights of one guidance image (no gradient flows through them).
#[derive(Debug, Clone)]
pub struct CrfGuidance {
    /// `[B, (K−1)/2, H·W]`: spatial × range weight of the window taps before the centre,
    /// divided by the spatial sum (the kernel is symmetric; see [`crate::fused::window_sum`]).
    weights: Tensor<3>,
    /// `B̄(1)` as `[B, 1, H, W]`.
    bilateral_norm: Tensor<4>,
    /// `S̄(1)` as `[1, 1, H, W]`.
    spatial_norm: Tensor<4>,
    window: usize,
    dilation: usize,
    theta_gamma: f32,
}

/// How the range term of the bilateral kernel compares two guidance pixels.
#[derive(Debug, Clone, Copy)]
pub enum GuidanceKind {
    /// Colour (0..255 scale): `exp(−|Iᵢ − Iⱼ|² / 2θβ²)`.
    Colour { theta_beta: f32 },
    /// Label ids: one-hot vectors, `exp(−|eᵢ − eⱼ|² / 2)`, i.e. 1 for equal labels, e⁻¹ otherwise.
    Labels,
}

/// Spatial settings of a guidance: window taps per side, dilation, θα and θγ.
#[derive(Debug, Clone, Copy)]
pub struct CrfWindow {
    pub window: usize,
    pub dilation: usize,
    pub theta_alpha: f32,
    pub theta_gamma: f32,
}

impl CrfGuidance {
    /// Builds the bilateral weights of `guidance` (`[B, C, H, W]`; colour in 0..255 or a label-id
    /// map with C = 1). The result is detached from any autodiff graph.
    pub fn new(guidance: Tensor<4>, kind: GuidanceKind, win: CrfWindow) -> Self {
        let device = guidance.device();
        let [b, c, h, w] = guidance.dims();
        let k = win.window | 1;
        let taps = k * k;
        let half = (k / 2) as i64;
        let d = win.dilation as i64;
        let g: Vec<f32> = guidance
            .detach()
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .expect("f32 guidance");

        // Spatial part per tap (centre excluded), normalised to sum 1.
        let offsets: Vec<(i64, i64)> = (-half..=half)
            .flat_map(|dy| (-half..=half).map(move |dx| (dx, dy)))
            .collect();
        let mut spatial: Vec<f32> = offsets
            .iter()
            .map(|&(dx, dy)| {
                if dx == 0 && dy == 0 {
                    0.0
                } else {
                    let r2 = ((dx * dx + dy * dy) * d * d) as f32;
                    (-r2 / (2.0 * win.theta_alpha * win.theta_alpha)).exp()
                }
            })
            .collect();
        let total: f32 = spatial.iter().sum();
        spatial
            .iter_mut()
            .for_each(|s| *s /= total.max(f32::MIN_POSITIVE));

        // weights[b, tap, pixel] = spatial(tap) · range(pixel, pixel + offset) (0 outside), for
        // the taps before the centre only: the kernel is symmetric (`fused::window_sum`).
        let plane = h * w;
        let stored = taps / 2;
        let mut weights = vec![0f32; b * stored * plane];
        // B̄(1): each stored weight counts at its pixel and at the tap's other end.
        let mut norm = vec![0f32; b * plane];
        let off = (-1.0f32).exp();
        weights
            .par_chunks_mut(stored * plane)
            .zip(norm.par_chunks_mut(plane))
            .enumerate()
            .for_each(|(bi, (out, norm))| {
                let img = &g[bi * c * plane..(bi + 1) * c * plane];
                for (t, &(dx, dy)) in offsets.iter().enumerate().take(stored) {
                    let row = &mut out[t * plane..(t + 1) * plane];
                    for y in 0..h as i64 {
                        let sy = y + dy * d;
                        if sy < 0 || sy >= h as i64 {
                            continue;
                        }
                        for x in 0..w as i64 {
                            let sx = x + dx * d;
                            if sx < 0 || sx >= w as i64 {
                                continue;
                            }
                            let (i, j) =
                                ((y * w as i64 + x) as usize, (sy * w as i64 + sx) as usize);
                            let range = match kind {
                                GuidanceKind::Colour { theta_beta } => {
                                    let mut d2 = 0.0;
                                    for ch in 0..c {
                                        let e = img[ch * plane + i] - img[ch * plane + j];
                                        d2 += e * e;
                                    }
                                    (-d2 / (2.0 * theta_beta * theta_beta)).exp()
                                }
                                GuidanceKind::Labels => {
                                    if (img[i] - img[j]).abs() < 0.5 {
                                        1.0
                                    } else {
                                        off
                                    }
                                }
                            };
                            let weight = spatial[t] * range;
                            row[i] = weight;
                            norm[i] += weight;
                            norm[j] += weight;
                        }
                    }
                }
            });
        let weights = Tensor::<3>::from_data(TensorData::new(weights, [b, stored, plane]), &device);
        let bilateral_norm = Tensor::<4>::from_data(TensorData::new(norm, [b, 1, h, w]), &device);
        let spatial_norm = spatial_filter(
            Tensor::<4>::ones([1, 1, h, w], &device),
            win.theta_gamma,
            &device,
        );
        CrfGuidance {
            weights,
            bilateral_norm,
            spatial_norm,
            window: k,
            dilation: win.dilation,
            theta_gamma: win.theta_gamma,
        }
    }

    /// `B̄(x)` for `x` of `[B, 1, H, W]` ([`crate::fused::window_sum`]).
    fn bilateral(&self, x: Tensor<4>) -> Tensor<4> {
        crate::fused::window_sum(x, self.weights.clone(), self.window, self.dilation)
    }
}

/// The Gaussian spatial filter `S̄` (σ = θγ pixels, 5×5 support, centre excluded, sum 1) with
/// zero padding, so that `S̄(1)` is below one at the border.
fn spatial_filter(x: Tensor<4>, theta_gamma: f32, device: &Device) -> Tensor<4> {
    let mut kernel = Vec::with_capacity(25);
    for dy in -2i32..=2 {
        for dx in -2i32..=2 {
            let g = if dx == 0 && dy == 0 {
                0.0
            } else {
                (-((dx * dx + dy * dy) as f32) / (2.0 * theta_gamma * theta_gamma)).exp()
            };
            kernel.push(g);
        }
    }
    let total: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|g| *g /= total);
    let weight = Tensor::<4>::from_data(TensorData::new(kernel, [1, 1, 5, 5]), device);
    let geometry = ConvGeometry {
        stride: [1, 1],
        padding: [2, 2],
        dilation: [1, 1],
    };
    conv2d(x, weight, None, geometry)
}

/// One mean-field CRF block with learnable `w_s`, `w_b`.
#[derive(Module, Debug)]
pub struct CrfBlock {
    pub w_spatial: Param<Tensor<1>>,
    pub w_bilateral: Param<Tensor<1>>,
    pub iterations: usize,
}

impl CrfBlock {
    /// A block with DESIGN §5's initial weights (w_s = 3, w_b = 5).
    pub fn new(iterations: usize, device: &Device) -> Self {
        Self::with_weights(iterations, 3.0, 5.0, device)
    }

    pub fn with_weights(iterations: usize, w_s: f32, w_b: f32, device: &Device) -> Self {
        CrfBlock {
            w_spatial: Param::from_tensor(Tensor::from_floats([w_s], device)),
            w_bilateral: Param::from_tensor(Tensor::from_floats([w_b], device)),
            iterations,
        }
    }

    /// Runs T mean-field iterations from `init` towards `observation` (both `[B, 1, H, W]`).
    pub fn forward(
        &self,
        init: Tensor<4>,
        observation: Tensor<4>,
        guidance: &CrfGuidance,
    ) -> Tensor<4> {
        let device = init.device();
        let ws = relu(self.w_spatial.val())
            .mul_scalar(2.0)
            .reshape([1, 1, 1, 1]);
        let wb = relu(self.w_bilateral.val())
            .mul_scalar(2.0)
            .reshape([1, 1, 1, 1]);
        let denominator = ((guidance.spatial_norm.clone() * ws.clone())
            + (guidance.bilateral_norm.clone() * wb.clone()))
        .add_scalar(1.0);
        let mut h = init;
        for _ in 0..self.iterations {
            let s = spatial_filter(h.clone(), guidance.theta_gamma, &device);
            let b = guidance.bilateral(h);
            h = (observation.clone() + s * ws.clone() + b * wb.clone()) / denominator.clone();
        }
        h
    }
}
