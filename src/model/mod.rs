//! The VISTA model: DINOv3 encoder, pixel-unshuffle projector, action-history MLP, transformer
//! decoder and heads, with their weight I/O. Knows tensors, not files of datasets or training.

pub mod action_history;
pub mod activation;
pub mod decoder;
pub mod dinov3;
pub mod fused;
pub mod fused_linear;
pub mod goal_fusion;
pub mod inference;
pub mod int8;
pub mod pixel_scan;
pub mod pretrained;
pub mod projector;
pub mod vista;
pub mod weights;
