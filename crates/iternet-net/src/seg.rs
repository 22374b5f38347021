//! SegNet: the semantic sub-network of IterNet (LSTM-CF of Li et al., ECCV 2016, with IterNet's
//! parallel context layers; Yang et al. 2020 §III-B; DESIGN §5).
//!
//! * RGB branch: a DeepLab-style dilated VGG encoder at output stride 8 (stages 1–3 pool, stages
//!   4–5 use dilation 2 and 4 instead); the stage-2, stage-3 and stage-5 features are brought to
//!   stride 8 and concatenated, then projected by a 1×1 conv.
//! * Depth branch: the HHA image → 3 × (3×3 conv + ReLU + 2×2 pool), also at stride 8.
//! * Context: bidirectional LSTMs scan every row and every column of each modality's map. IterNet
//!   runs the vertical and horizontal scans in parallel (LSTM-CF ran them one after the other)
//!   and fuses them directly with the RGB features: concatenation + 1×1 conv.
//! * ASPP head: four parallel 3×3 atrous convs whose class scores are summed, then bilinear
//!   upsampling to the input size. Channel 0 is void; the loss ignores it.

use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::nn::{BiLstm, BiLstmConfig, Linear, Lstm};
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor};

use crate::blocks::{ConvStage, conv_same, conv1x1, pool, resize_bilinear};
use crate::fastconv::conv_module;
use crate::preset::{NUM_LABELS, NetConfig};

#[derive(Module, Debug)]
pub struct SegNet {
    pub rgb_stages: Vec<ConvStage>,
    pub rgb_project: Conv2d,
    pub hha_convs: Vec<Conv2d>,
    pub rgb_rows: BiLstm,
    pub rgb_cols: BiLstm,
    pub hha_rows: BiLstm,
    pub hha_cols: BiLstm,
    pub fuse: Conv2d,
    pub aspp: Vec<Conv2d>,
}

/// Runs a BiLSTM over every row (`vertical = false`) or column of `x` (`[B, C, H, W]`) and
/// returns the per-pixel hidden states as `[B, 2·hidden, H, W]`.
fn scan(lstm: &BiLstm, x: Tensor<4>, vertical: bool) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    if vertical {
        let seq = x.permute([0, 3, 2, 1]).reshape([b * w, h, c]);
        let out = bilstm(lstm, seq);
        let d = out.dims()[2];
        out.reshape([b, w, h, d]).permute([0, 3, 2, 1])
    } else {
        let seq = x.permute([0, 2, 3, 1]).reshape([b * h, w, c]);
        let out = bilstm(lstm, seq);
        let d = out.dims()[2];
        out.reshape([b, h, w, d]).permute([0, 3, 1, 2])
    }
}

/// `BiLstm::forward` of a batch-first `[N, T, C]` sequence from a zero state: `[N, T, 2H]`
/// (forward direction's hidden states, then the reverse direction's).
///
/// The same LSTM equations with the same weights, arranged for the CPU: the input projections
/// of all four gates and all T steps are one matrix product, each step multiplies the hidden
/// state by the four gates' stacked hidden weights once, and the states are stacked at the end
/// (burn's loop does eight small products per step and writes every step into the output with
/// a full-tensor `slice_assign`). LSTMs configured otherwise than SegNet's (other activations,
/// coupled gates, clipping, sequence-first) run through burn's own forward.
pub fn bilstm(lstm: &BiLstm, seq: Tensor<3>) -> Tensor<3> {
    match (lstm_gates(&lstm.forward), lstm_gates(&lstm.reverse)) {
        (Some(fwd), Some(rev)) if lstm.batch_first => Tensor::cat(
            vec![
                run_lstm(&fwd, seq.clone(), lstm.forward.reverse),
                run_lstm(&rev, seq, true),
            ],
            2,
        ),
        _ => lstm.forward(seq, None).0,
    }
}

/// One direction's weights stacked gate by gate (input, forget, output, cell):
/// input weights `[C, 4H]`, hidden weights `[H, 4H]`, the two biases summed `[4H]`.
struct StackedGates {
    input: Tensor<2>,
    hidden: Tensor<2>,
    bias: Tensor<1>,
    d_hidden: usize,
}

fn lstm_gates(lstm: &Lstm) -> Option<StackedGates> {
    use burn::nn::activation::Activation;
    let standard = matches!(lstm.gate_activation, Activation::Sigmoid(_))
        && matches!(lstm.cell_activation, Activation::Tanh(_))
        && matches!(lstm.hidden_activation, Activation::Tanh(_))
        && !lstm.input_forget
        && lstm.clip.is_none()
        && lstm.batch_first;
    if !standard {
        return None;
    }
    let gates = [
        &lstm.input_gate,
        lstm.forget_gate.as_ref()?,
        &lstm.output_gate,
        &lstm.cell_gate,
    ];
    let bias_of = |l: &Linear| {
        l.bias
            .as_ref()
            .map(|b| b.val())
            .unwrap_or_else(|| Tensor::zeros([l.weight.dims()[1]], &l.weight.device()))
    };
    Some(StackedGates {
        input: Tensor::cat(
            gates
                .iter()
                .map(|g| g.input_transform.weight.val())
                .collect(),
            1,
        ),
        hidden: Tensor::cat(
            gates
                .iter()
                .map(|g| g.hidden_transform.weight.val())
                .collect(),
            1,
        ),
        bias: Tensor::cat(
            gates
                .iter()
                .map(|g| bias_of(&g.input_transform) + bias_of(&g.hidden_transform))
                .collect(),
            0,
        ),
        d_hidden: lstm.d_hidden,
    })
}

/// The LSTM recurrence over `[N, T, C]` (backwards in time if `reverse`): `[N, T, H]`. On
/// Flex the steps run as one fused operation ([`crate::fused::lstm_recurrence`]), else as
/// tensor operations.
fn run_lstm(g: &StackedGates, seq: Tensor<3>, reverse: bool) -> Tensor<3> {
    let [n, t, c] = seq.dims();
    let hd = g.d_hidden;
    let device = seq.device();
    let projected = (seq.reshape([n * t, c]).matmul(g.input.clone())
        + g.bias.clone().unsqueeze_dim(0))
    .reshape([n, t, 4 * hd]);
    if let Some(states) =
        crate::fused::lstm_recurrence(projected.clone(), g.hidden.clone(), reverse)
    {
        return states;
    }
    let mut hidden = Tensor::<2>::zeros([n, hd], &device);
    let mut cell = Tensor::<2>::zeros([n, hd], &device);
    let mut states: Vec<Option<Tensor<2>>> = vec![None; t];
    let steps: Vec<usize> = if reverse {
        (0..t).rev().collect()
    } else {
        (0..t).collect()
    };
    for step in steps {
        let z = projected
            .clone()
            .slice([0..n, step..step + 1, 0..4 * hd])
            .reshape([n, 4 * hd])
            + hidden.matmul(g.hidden.clone());
        let gate = |k: usize| z.clone().slice([0..n, k * hd..(k + 1) * hd]);
        let input = sigmoid(gate(0));
        let forget = sigmoid(gate(1));
        let output = sigmoid(gate(2));
        let candidate = gate(3).tanh();
        cell = forget * cell + input * candidate;
        hidden = output * cell.clone().tanh();
        states[step] = Some(hidden.clone());
    }
    Tensor::stack(
        states
            .into_iter()
            .map(|s| s.expect("every step ran"))
            .collect(),
        1,
    )
}

impl SegNet {
    pub fn new(config: &NetConfig, device: &Device) -> Self {
        let w = config.seg_widths;
        let dilations = [1, 1, 1, 2, 4];
        let mut rgb_stages = Vec::new();
        let mut c_in = 3;
        for s in 0..5 {
            rgb_stages.push(ConvStage::new(
                c_in,
                w[s],
                config.seg_convs[s],
                dilations[s],
                device,
            ));
            c_in = w[s];
        }
        let f = config.fused_width;
        let hw = config.hha_widths;
        let hidden = config.lstm_hidden;
        let lstm = |d_in: usize| BiLstmConfig::new(d_in, hidden, true).init(device);
        SegNet {
            rgb_stages,
            rgb_project: conv1x1(w[1] + w[2] + w[4], f, device),
            hha_convs: vec![
                conv_same(3, hw[0], 3, 1, device),
                conv_same(hw[0], hw[1], 3, 1, device),
                conv_same(hw[1], hw[2], 3, 1, device),
            ],
            rgb_rows: lstm(f),
            rgb_cols: lstm(f),
            hha_rows: lstm(hw[2]),
            hha_cols: lstm(hw[2]),
            fuse: conv1x1(f + hw[2] + 8 * hidden, f, device),
            aspp: config
                .aspp_rates
                .iter()
                .map(|&r| conv_same(f, NUM_LABELS, 3, r, device))
                .collect(),
        }
    }

    /// RGB features at stride 8: `[B, fused_width, H/8, W/8]`.
    fn rgb_features(&self, rgb: Tensor<4>) -> Tensor<4> {
        let s = &self.rgb_stages;
        let f1 = pool(s[0].forward(rgb));
        let f2 = pool(s[1].forward(f1)); // stride 4
        let f3 = pool(s[2].forward(f2.clone())); // stride 8
        let f5 = s[4].forward(s[3].forward(f3.clone()));
        let multi = Tensor::cat(vec![pool(f2), f3, f5], 1);
        relu(conv_module(&self.rgb_project, multi))
    }

    fn hha_features(&self, hha: Tensor<4>) -> Tensor<4> {
        let mut x = hha;
        for conv in &self.hha_convs {
            x = pool(relu(conv_module(conv, x)));
        }
        x
    }

    /// Class scores `[B, 41, H, W]` (channel 0 = void) for normalised `rgb` and `hha`
    /// (`[B, 3, H, W]` each; an all-zero HHA is the "no depth" input of the F-D ablation).
    pub fn forward(&self, rgb: Tensor<4>, hha: Tensor<4>) -> Tensor<4> {
        self.forward_branches(Some(rgb), hha)
    }

    /// As [`SegNet::forward`]; with `rgb = None` the RGB branch is switched off (its features
    /// are zeros), which is how the depth branch is trained on its own (stage seg-hha, as
    /// LSTM-CF trains each modality's branch before the fusion).
    pub fn forward_branches(&self, rgb: Option<Tensor<4>>, hha: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = hha.dims();
        resize_bilinear(self.coarse_scores(rgb, hha), [h, w])
    }

    /// As [`SegNet::forward_branches`] before the final bilinear upsampling: class scores at
    /// stride 8, `[B, 41, H/8, W/8]`. Training takes its loss from these with
    /// [`crate::fused::upsampled_cross_entropy`], which upsamples inside the loss.
    pub fn coarse_scores(&self, rgb: Option<Tensor<4>>, hha: Tensor<4>) -> Tensor<4> {
        let [b, _, _, _] = hha.dims();
        let hha_f = self.hha_features(hha);
        let rgb_f = match rgb {
            Some(rgb) => self.rgb_features(rgb),
            None => {
                let [_, _, fh, fw] = hha_f.dims();
                let f = self.rgb_project.weight.dims()[0];
                Tensor::zeros([b, f, fh, fw], &hha_f.device())
            }
        };
        let context = vec![
            rgb_f.clone(),
            hha_f.clone(),
            scan(&self.rgb_rows, rgb_f.clone(), false),
            scan(&self.rgb_cols, rgb_f, true),
            scan(&self.hha_rows, hha_f.clone(), false),
            scan(&self.hha_cols, hha_f, true),
        ];
        let fused = relu(conv_module(&self.fuse, Tensor::cat(context, 1)));
        let mut scores = conv_module(&self.aspp[0], fused.clone());
        for head in &self.aspp[1..] {
            scores = scores + conv_module(head, fused.clone());
        }
        scores
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    /// The fused-step BiLSTM gives burn's `BiLstm::forward` values and parameter / input
    /// gradients (a loss weighting every output differently).
    #[test]
    fn bilstm_matches_burn_forward_and_backward() {
        let device = Device::flex().autodiff();
        let lstm = BiLstmConfig::new(5, 4, true).init(&device);
        let [n, t, c] = [3, 7, 5];
        let values = |count: usize, seed: u32| -> Vec<f32> {
            (0..count)
                .map(|i| {
                    (((i as u32).wrapping_mul(2_654_435_761) ^ seed) % 1000) as f32 / 500.0 - 1.0
                })
                .collect()
        };
        let x = Tensor::<3>::from_data(TensorData::new(values(n * t * c, 7), [n, t, c]), &device)
            .require_grad();
        let ours = bilstm(&lstm, x.clone());
        let theirs = lstm.forward(x.clone(), None).0;
        assert_eq!(ours.dims(), [n, t, 8]);
        let diff: f32 = (ours.clone() - theirs.clone()).abs().max().into_scalar();
        assert!(diff < 1e-5, "forward differs by {diff}");
        let weights =
            Tensor::<3>::from_data(TensorData::new(values(n * t * 8, 3), [n, t, 8]), &device);
        let g_ours = (ours * weights.clone()).sum().backward();
        let g_theirs = (theirs * weights).sum().backward();
        let close = |a: Tensor<2>, b: Tensor<2>, what: &str| {
            let d: f32 = (a - b).abs().max().into_scalar();
            assert!(d < 1e-4, "{what} gradient differs by {d}");
        };
        let dx: f32 = (x.grad(&g_ours).unwrap() - x.grad(&g_theirs).unwrap())
            .abs()
            .max()
            .into_scalar();
        assert!(dx < 1e-4, "input gradient differs by {dx}");
        for (name, dir) in [("forward", &lstm.forward), ("reverse", &lstm.reverse)] {
            for (gate, g) in [
                ("input", &dir.input_gate),
                ("forget", dir.forget_gate.as_ref().unwrap()),
                ("output", &dir.output_gate),
                ("cell", &dir.cell_gate),
            ] {
                for (part, l) in [("x", &g.input_transform), ("h", &g.hidden_transform)] {
                    let w = l.weight.val();
                    close(
                        w.grad(&g_ours).unwrap(),
                        w.grad(&g_theirs).unwrap(),
                        &format!("{name} {gate} {part} weight"),
                    );
                }
            }
        }
    }
}
