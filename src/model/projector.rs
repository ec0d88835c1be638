//! The pixel-unshuffle projector: encoder patch grid (12×12×384 at 192 px) → 6×6 tokens of d.
//!
//! 1×1 convolutions are applied as matmuls over channel-last tokens (the same arithmetic,
//! without NCHW transposes); the parameters keep the PyTorch `Conv2d` shapes `[out, in, 1, 1]`
//! so a reference state dict maps one to one.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::{Device, Tensor};

use super::activation::gelu;

#[derive(Module, Debug)]
pub struct Projector {
    pub conv_in: Conv2d,
    pub conv_mid: Conv2d,
    pub conv_out: Conv2d,
}

pub fn conv1x1(i: usize, o: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([i, o], [1, 1]).init(device)
}

/// A 1×1 convolution on `[N, T, in]` channel-last tokens.
fn pointwise(conv: &Conv2d, x: Tensor<3>) -> Tensor<3> {
    let w = conv.weight.val();
    let [o, i, _, _] = w.dims();
    let y = x.matmul(w.reshape([1, o, i]).swap_dims(1, 2));
    match &conv.bias {
        Some(b) => y + b.val().reshape([1, 1, o]),
        None => y,
    }
}

/// PyTorch's `pixel_unshuffle(x, 2)` on a channel-last grid: `[N, h, w, C]` → `[N, (h/2)(w/2), 4C]`
/// with output channel `c·4 + i·2 + j` for the input at `(2y + i, 2x + j)`, channel `c`.
pub fn pixel_unshuffle2(x: Tensor<4>) -> Tensor<3> {
    let [n, h, w, c] = x.dims();
    assert!(
        h % 2 == 0 && w % 2 == 0,
        "patch grid {h}×{w} must be even for pixel unshuffle"
    );
    x.reshape([n, h / 2, 2, w / 2, 2, c])
        .permute([0, 1, 3, 5, 2, 4])
        .reshape([n, (h / 2) * (w / 2), 4 * c])
}

impl Projector {
    pub fn new(enc_dim: usize, d: usize, device: &Device) -> Self {
        Self {
            conv_in: conv1x1(enc_dim, d, device),
            conv_mid: conv1x1(d, d, device),
            conv_out: conv1x1(4 * d, d, device),
        }
    }

    /// `[N, h·w, enc_dim]` patch tokens on a `grid` → `[N, (h/2)(w/2), d]` tokens, row-major.
    pub fn forward(&self, patches: Tensor<3>, grid: (usize, usize)) -> Tensor<3> {
        let x = gelu(pointwise(&self.conv_in, patches));
        let x = pointwise(&self.conv_mid, x);
        let [n, _, d] = x.dims();
        let x = pixel_unshuffle2(x.reshape([n, grid.0, grid.1, d]));
        pointwise(&self.conv_out, x)
    }
}
