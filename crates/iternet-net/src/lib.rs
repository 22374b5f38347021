//! IterNet networks on burn (DESIGN §5; Yang et al., IEEE TIP 2020, §III-A/B).
//!
//! This crate owns the two sub-networks and everything that touches their weights:
//! [`depth::DepthNet`] (VGG-like encoder, SegNet decoder with pooling indices, five side outputs,
//! a cascade of continuous-CRF mean-field blocks and the semantic branch), [`seg::SegNet`]
//! (dilated RGB branch, HHA branch, parallel bidirectional-LSTM context, ASPP), the alternating
//! inference of [`model::IterNet::infer`], the presets, the model file format, training stages
//! with checkpoints ([`train`]), the canonical camera that makes depth metric for any focal
//! length ([`camera`]) and the ablation evaluation ([`ablation`]).
//!
//! The code is generic over the burn device: it runs on `Device::flex()` (CPU) here and on any
//! other burn backend that is switched on.

pub mod ablation;
pub mod bench;
pub mod blocks;
pub mod camera;
pub mod crf;
pub mod data;
pub mod depth;
pub mod fastconv;
pub mod fused;
pub mod interpolate;
pub mod loss;
pub mod model;
pub mod photo;
pub mod preset;
pub mod seg;
pub mod tensors;
pub mod train;
pub mod widen;

use std::path::PathBuf;

pub use depth::{SemanticCorrection, SemanticRefinement};
pub use model::{
    CentreCrop, InferenceOptions, IterNet, Iteration, ZOOM_AVERAGE_RANGE, with_generator,
};
pub use preset::{NetConfig, Preset};

/// Errors of the networks crate. Each names the file it concerns where there is one.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("{path}: {cause}")]
    Io { path: PathBuf, cause: String },
    #[error("model {path}: {cause}")]
    Model { path: PathBuf, cause: String },
    #[error("dataset {path}: {cause}")]
    Data { path: PathBuf, cause: String },
    #[error("configuration: {0}")]
    Config(String),
    #[error("input: {0}")]
    Input(String),
    #[error("training was interrupted; resume with --resume")]
    Interrupted,
}

/// The CPU device the project trains and infers on.
pub fn cpu_device() -> burn::tensor::Device {
    burn::tensor::Device::flex()
}
