//! The action-history encoder: each normalized past displacement `[dx/φ, dy/φ, cos, sin]`
//! becomes one decoder token (paper §4: H_t = {a_{t−k+1} … a_{t−1}}).

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

#[derive(Module, Debug)]
pub struct ActionHistory {
    pub fc1: Linear,
    pub fc2: Linear,
}

impl ActionHistory {
    pub fn new(input: usize, hidden: usize, d: usize, device: &Device) -> Self {
        Self {
            fc1: LinearConfig::new(input, hidden).init(device),
            fc2: LinearConfig::new(hidden, d).init(device),
        }
    }

    /// `[B, k−1, 4]` → `[B, k−1, d]` (ReLU after each layer, as the authors' MLP).
    pub fn forward(&self, history: Tensor<3>) -> Tensor<3> {
        relu(self.fc2.forward(relu(self.fc1.forward(history))))
    }
}
