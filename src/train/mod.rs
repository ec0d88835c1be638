//! Training: the loss, PyTorch-exact AdamW with global clipping, the timm-style schedule,
//! atomic checkpoints, the configuration and the loop.

pub mod checkpoint;
pub mod config;
pub mod features;
pub mod loss;
pub mod optim;
pub mod plot;
pub mod pretrain;
pub mod progress;
pub mod schedule;
pub mod trainer;
pub mod view_pairs;
