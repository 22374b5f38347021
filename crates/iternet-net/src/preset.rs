//! Network presets (DESIGN §5 "Presets"): the input resolution and every width come from here.

use serde::{Deserialize, Serialize};

use crate::NetError;

/// Number of label channels the networks use: void (0) plus the 40 NYU classes.
pub const NUM_LABELS: usize = 41;

/// A named architecture size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Unit tests: trains in seconds.
    Tiny,
    /// The CPU preset of the bundled model (≤ 2 h of training on 2 cores).
    Small,
    /// `small` with a DepthNet twice as wide (every encoder and decoder stage), SegNet as in
    /// `small`: measured on `small`, DepthNet underfits (depth rel on its own training rooms
    /// as on held-out ones); a `small` model initialises it by function-preserving widening
    /// ([`crate::widen`]).
    Medium,
    /// `small` with DepthNet at twice the resolution (192×256, issue #11's "train and infer at
    /// ≥ 192×256"; the CRFs' pixel scales θα, θγ doubled with it), SegNet as in `small`
    /// (96×128). The same weights as `small`, so a `small` model starts a run of it
    /// ([`crate::IterNet::adapted_to`]).
    #[serde(rename = "small-hr")]
    SmallHr,
    /// Full VGG-16 widths at the paper's resolutions, for a GPU.
    Paper,
}

impl Preset {
    pub const ALL: [Preset; 5] = [
        Preset::Tiny,
        Preset::Small,
        Preset::Medium,
        Preset::SmallHr,
        Preset::Paper,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Small => "small",
            Preset::Medium => "medium",
            Preset::SmallHr => "small-hr",
            Preset::Paper => "paper",
        }
    }

    pub fn parse(text: &str) -> Result<Self, NetError> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == text)
            .ok_or_else(|| {
                let known: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
                NetError::Config(format!("unknown preset `{text}` ({})", known.join(", ")))
            })
    }

    /// The full configuration of this preset.
    pub fn config(self) -> NetConfig {
        match self {
            Preset::Tiny => NetConfig {
                preset: self,
                depth_size: [32, 32],
                seg_size: [32, 32],
                depth_widths: [4, 8, 8, 12, 12],
                depth_convs: [1, 1, 1, 1, 1],
                semantic_width: 8,
                seg_widths: [4, 8, 8, 12, 12],
                seg_convs: [1, 1, 1, 1, 1],
                hha_widths: [4, 8, 8],
                lstm_hidden: 4,
                fused_width: 12,
                aspp_rates: [1, 2, 3, 4],
                crf_iterations: 3,
                crf_window: 3,
                crf_theta_alpha: 4.0,
                crf_theta_beta: 10.0,
                crf_theta_gamma: 1.0,
            },
            Preset::Small => NetConfig {
                preset: self,
                depth_size: [96, 128],
                seg_size: [96, 128],
                depth_widths: [16, 32, 48, 64, 64],
                depth_convs: [1, 1, 2, 2, 2],
                semantic_width: 32,
                seg_widths: [16, 32, 48, 64, 64],
                seg_convs: [1, 1, 2, 2, 1],
                hha_widths: [16, 24, 32],
                lstm_hidden: 16,
                fused_width: 64,
                aspp_rates: [1, 2, 3, 4],
                crf_iterations: 4,
                crf_window: 5,
                crf_theta_alpha: 8.0,
                crf_theta_beta: 10.0,
                crf_theta_gamma: 1.0,
            },
            Preset::Medium => NetConfig {
                preset: self,
                depth_widths: [32, 64, 96, 128, 128],
                ..Preset::Small.config()
            },
            Preset::SmallHr => NetConfig {
                preset: self,
                depth_size: [192, 256],
                crf_theta_alpha: 16.0,
                crf_theta_gamma: 2.0,
                ..Preset::Small.config()
            },
            Preset::Paper => NetConfig {
                preset: self,
                depth_size: [256, 320],
                seg_size: [424, 424],
                depth_widths: [64, 128, 256, 512, 512],
                depth_convs: [2, 2, 3, 3, 3],
                semantic_width: 64,
                seg_widths: [64, 128, 256, 512, 512],
                seg_convs: [2, 2, 3, 3, 3],
                hha_widths: [64, 128, 256],
                lstm_hidden: 128,
                fused_width: 512,
                aspp_rates: [6, 12, 18, 24],
                crf_iterations: 6,
                crf_window: 7,
                crf_theta_alpha: 22.0,
                crf_theta_beta: 1.0,
                crf_theta_gamma: 1.0,
            },
        }
    }
}

/// Every size and constant of the two sub-networks.
///
/// The CRF constants follow DESIGN §5 for `paper` (θα = 22, θβ = 1, θγ = 1). The smaller presets
/// work at a lower resolution, so θα shrinks with it, and use θβ = 10: on 16-spp rendered photos
/// the pixel noise is several grey levels, and θβ = 1 would reject almost every neighbour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NetConfig {
    pub preset: Preset,
    /// `[height, width]` of the depth network's input (padded to a multiple of 32 inside).
    pub depth_size: [usize; 2],
    /// `[height, width]` of the segmentation network's input (padded to a multiple of 8).
    pub seg_size: [usize; 2],
    /// Channels of the five VGG-like encoder stages of DepthNet.
    pub depth_widths: [usize; 5],
    /// 3×3 conv layers per encoder stage of DepthNet.
    pub depth_convs: [usize; 5],
    /// Width of the semantic branch's 7×7 conv (64 in the paper).
    pub semantic_width: usize,
    /// Channels of the five stages of SegNet's dilated RGB encoder.
    pub seg_widths: [usize; 5],
    pub seg_convs: [usize; 5],
    /// Channels of the three conv + pool stages of the HHA branch.
    pub hha_widths: [usize; 3],
    /// Hidden size of each direction of the context BiLSTMs.
    pub lstm_hidden: usize,
    /// Channels after the context fusion (the ASPP input).
    pub fused_width: usize,
    /// Dilation rates of the four ASPP branches at output stride 8.
    pub aspp_rates: [usize; 4],
    /// Mean-field iterations T of every CRF block.
    pub crf_iterations: usize,
    /// Taps per side of the windowed bilateral filter (odd); its dilation is chosen so the window
    /// spans ±1.5 θα.
    pub crf_window: usize,
    pub crf_theta_alpha: f32,
    pub crf_theta_beta: f32,
    pub crf_theta_gamma: f32,
}

impl NetConfig {
    /// Dilation of the bilateral window so that its half-width covers 1.5 θα pixels.
    pub fn crf_dilation(&self) -> usize {
        let half = (self.crf_window / 2).max(1) as f32;
        ((1.5 * self.crf_theta_alpha / half).round() as usize).max(1)
    }
}
