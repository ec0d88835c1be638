//! A batch of samples as tensors: the one thing the loader hands the trainer.

use burn::tensor::Tensor;

/// Tensors on the device the loader was given.
#[derive(Debug, Clone)]
pub struct Batch {
    /// `[B, k, 3, H, W]` observation frames, oldest first, preprocessed.
    pub obs: Tensor<5>,
    /// `[B, 3, H, W]` goal frames.
    pub goal: Tensor<4>,
    /// `[B, k − 1, 4]` normalized action history, oldest first.
    pub history: Tensor<3>,
    /// `[B, ℓ, 4]` normalized waypoints (x/φ, y/φ, cos, sin).
    pub action: Tensor<3>,
    /// `[B]` normalized metric distance to the goal.
    pub distance: Tensor<1>,
    /// `[B]` 1 where the action label is used (goal close enough), else 0.
    pub action_mask: Tensor<1>,
    /// Dataset of each sample (per-dataset metrics).
    pub datasets: Vec<String>,
}

impl Batch {
    pub fn len(&self) -> usize {
        self.datasets.len()
    }

    pub fn is_empty(&self) -> bool {
        self.datasets.is_empty()
    }
}
