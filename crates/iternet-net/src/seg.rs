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
use burn::nn::{BiLstm, BiLstmConfig};
use burn::tensor::activation::relu;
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
        let (out, _) = lstm.forward(seq, None);
        let d = out.dims()[2];
        out.reshape([b, w, h, d]).permute([0, 3, 2, 1])
    } else {
        let seq = x.permute([0, 2, 3, 1]).reshape([b * h, w, c]);
        let (out, _) = lstm.forward(seq, None);
        let d = out.dims()[2];
        out.reshape([b, h, w, d]).permute([0, 3, 1, 2])
    }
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
        let [b, _, h, w] = hha.dims();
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
        resize_bilinear(scores, [h, w])
    }
}
