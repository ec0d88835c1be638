//! The VISTA transformer decoder: pre-norm self-attention over image, history and readout
//! tokens, with a learnable temporal embedding per frame and 2D RoPE on the image tokens.

use burn::module::Module;
use burn::nn::{
    Dropout, DropoutConfig, Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear,
    LinearConfig,
};
use burn::tensor::{Device, Tensor};

use super::activation::{gelu, scaled_softmax, Rotary};
use super::dinov3::{merge_heads, split_heads};
use super::inference::attention_merged;
use super::int8::Int8Linear;

#[derive(Module, Debug)]
pub struct SelfAttention {
    pub q_proj: Linear,
    pub k_proj: Linear,
    pub v_proj: Linear,
    pub o_proj: Linear,
    pub num_heads: usize,
}

#[derive(Module, Debug)]
pub struct FeedForward {
    pub fc1: Linear,
    pub fc2: Linear,
}

#[derive(Module, Debug)]
pub struct DecoderLayer {
    pub norm1: LayerNorm,
    pub attention: SelfAttention,
    pub norm2: LayerNorm,
    pub mlp: FeedForward,
    pub dropout: Dropout,
}

#[derive(Module, Debug)]
pub struct Decoder {
    /// Row i is added to every token of frame i (observations oldest first, goal last) and to
    /// history token i (the displacement leaving frame i).
    pub temporal_embedding: Embedding,
    pub layers: Vec<DecoderLayer>,
    rope_base: f64,
}

/// CroCo-style 2D RoPE tables for the image tokens: `[n, head_dim]` cos and sin, where the
/// first half of each head's dims is rotated by the token's grid row and the second half by
/// its column; within a half of size Dh, inv_freq_i = base^(−2i/Dh) and the (freqs, freqs)
/// tiling pairs dim i with i + Dh/2 (split-halves rotate_half).
pub fn rope2d_tables(
    positions: &[(usize, usize)],
    head_dim: usize,
    base: f64,
) -> (Vec<f32>, Vec<f32>) {
    let dh = head_dim / 2;
    let inv: Vec<f64> = (0..dh / 2)
        .map(|i| 1.0 / base.powf((2 * i) as f64 / dh as f64))
        .collect();
    let mut cos = Vec::with_capacity(positions.len() * head_dim);
    let mut sin = Vec::with_capacity(positions.len() * head_dim);
    for &(r, c) in positions {
        for pos in [r, c] {
            for _ in 0..2 {
                for f in &inv {
                    let a = pos as f64 * f;
                    cos.push(a.cos() as f32);
                    sin.push(a.sin() as f32);
                }
            }
        }
    }
    (cos, sin)
}

/// Rotation applied to the first `n_img` tokens of `[B, H, N, Dh]` queries or keys: rows in
/// the first half of each head's dims, columns in the second.
pub struct ImageRope {
    rotary: Rotary,
    n_img: usize,
}

impl ImageRope {
    /// `positions`: (row, col) of each image token, in sequence order.
    pub fn new(positions: &[(usize, usize)], head_dim: usize, base: f64, device: &Device) -> Self {
        let (cos, sin) = rope2d_tables(positions, head_dim, base);
        Self {
            rotary: Rotary::new(cos, sin, head_dim, 0, head_dim / 2, device),
            n_img: positions.len(),
        }
    }

    pub fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        self.rotary.apply(x)
    }
}

impl SelfAttention {
    /// `dropout` acts on the attention probabilities (as `nn.MultiheadAttention`'s); it is the
    /// identity outside training.
    pub fn forward(&self, x: Tensor<3>, rope: &ImageRope, dropout: &Dropout) -> Tensor<3> {
        self.forward_q(x, rope, dropout, None)
    }

    fn forward_q(
        &self,
        x: Tensor<3>,
        rope: &ImageRope,
        dropout: &Dropout,
        int8: Option<&Int8Layer>,
    ) -> Tensor<3> {
        let h = self.num_heads;
        let q = project(&self.q_proj, int8.map(|l| &l.q), x.clone());
        let q = rope.apply(split_heads(q, h));
        self.attend(q, x, rope, dropout, int8)
    }

    /// The outputs of the last `keep` tokens only, which must come after the image tokens (so
    /// their queries are not rotated); keys and values are every token's, as in
    /// [`Self::forward`], so these rows are its rows.
    pub fn forward_tail(
        &self,
        x: Tensor<3>,
        keep: usize,
        rope: &ImageRope,
        dropout: &Dropout,
        int8: Option<&Int8Layer>,
    ) -> Tensor<3> {
        let [b, n, d] = x.dims();
        assert!(
            keep <= n && n - keep >= rope.n_img,
            "the kept tokens {}..{n} overlap the {} image tokens",
            n - keep,
            rope.n_img
        );
        let tail = x.clone().slice([0..b, n - keep..n, 0..d]);
        let q = split_heads(
            project(&self.q_proj, int8.map(|l| &l.q), tail),
            self.num_heads,
        );
        self.attend(q, x, rope, dropout, int8)
    }

    /// Attention of the queries `q` `[B, H, M, Dh]` over the keys and values of `x`, through
    /// the output projection.
    fn attend(
        &self,
        q: Tensor<4>,
        x: Tensor<3>,
        rope: &ImageRope,
        dropout: &Dropout,
        int8: Option<&Int8Layer>,
    ) -> Tensor<3> {
        let h = self.num_heads;
        let k = project(&self.k_proj, int8.map(|l| &l.k), x.clone());
        let k = rope.apply(split_heads(k, h));
        let v = split_heads(project(&self.v_proj, int8.map(|l| &l.v), x), h);
        let out = if dropout.prob > 0.0 && v.is_autodiff() {
            let dh = q.dims()[3];
            let p = scaled_softmax(q.matmul(k.swap_dims(2, 3)), (dh as f64).powf(-0.5));
            merge_heads(dropout.forward(p).matmul(v))
        } else {
            attention_merged(q, k, v)
        };
        project(&self.o_proj, int8.map(|l| &l.o), out)
    }

    /// Attention probabilities `[B, H, N, N]` (for tests and inspection).
    pub fn scores(&self, x: Tensor<3>, rope: &ImageRope) -> Tensor<4> {
        let h = self.num_heads;
        let q = rope.apply(split_heads(self.q_proj.forward(x.clone()), h));
        let k = rope.apply(split_heads(self.k_proj.forward(x), h));
        let dh = q.dims()[3];
        q.matmul(k.swap_dims(2, 3)) * (dh as f64).powf(-0.5)
    }
}

impl DecoderLayer {
    /// `nn.TransformerEncoderLayer(norm_first=True)`: dropout on the attention weights, on the
    /// attention output, between the feed-forward's layers, and on its output.
    pub fn forward(&self, x: Tensor<3>, rope: &ImageRope, int8: Option<&Int8Layer>) -> Tensor<3> {
        let d = &self.dropout;
        let a = self
            .attention
            .forward_q(self.norm1.forward(x.clone()), rope, d, int8);
        self.feed_forward(x + d.forward(a), int8)
    }

    /// [`Self::forward`]'s rows for the last `keep` tokens (see [`SelfAttention::forward_tail`]).
    pub fn forward_tail(
        &self,
        x: Tensor<3>,
        keep: usize,
        rope: &ImageRope,
        int8: Option<&Int8Layer>,
    ) -> Tensor<3> {
        let d = &self.dropout;
        let [b, n, c] = x.dims();
        let a = self
            .attention
            .forward_tail(self.norm1.forward(x.clone()), keep, rope, d, int8);
        self.feed_forward(x.slice([0..b, n - keep..n, 0..c]) + d.forward(a), int8)
    }

    fn feed_forward(&self, x: Tensor<3>, int8: Option<&Int8Layer>) -> Tensor<3> {
        let d = &self.dropout;
        let hidden = project(
            &self.mlp.fc1,
            int8.map(|l| &l.fc1),
            self.norm2.forward(x.clone()),
        );
        let hidden = d.forward(gelu(hidden));
        x + d.forward(project(&self.mlp.fc2, int8.map(|l| &l.fc2), hidden))
    }
}

/// One decoder layer's six linear layers, quantized for int8 inference ([`super::int8`]).
#[derive(Debug, Clone)]
pub struct Int8Layer {
    q: Int8Linear,
    k: Int8Linear,
    v: Int8Linear,
    o: Int8Linear,
    fc1: Int8Linear,
    fc2: Int8Linear,
}

/// The decoder's linear layers quantized once, for [`Decoder::forward_tail`]; layer norms,
/// attention scores and the heads stay f32.
#[derive(Debug, Clone)]
pub struct Int8Decoder {
    layers: Vec<Int8Layer>,
}

impl Int8Decoder {
    pub fn new(decoder: &Decoder) -> Self {
        let layers = decoder
            .layers
            .iter()
            .map(|l| {
                let (a, m) = (&l.attention, &l.mlp);
                Int8Layer {
                    q: Int8Linear::from_linear(&a.q_proj),
                    k: Int8Linear::from_linear(&a.k_proj),
                    v: Int8Linear::from_linear(&a.v_proj),
                    o: Int8Linear::from_linear(&a.o_proj),
                    fc1: Int8Linear::from_linear(&m.fc1),
                    fc2: Int8Linear::from_linear(&m.fc2),
                }
            })
            .collect();
        Self { layers }
    }
}

/// The f32 layer, or its int8 copy when there is one.
fn project(linear: &Linear, int8: Option<&Int8Linear>, x: Tensor<3>) -> Tensor<3> {
    match int8 {
        Some(q) => q.forward(x),
        None => super::inference::linear(linear, x),
    }
}

/// Decoder sizes (set from [`crate::model::vista::VistaConfig`]).
#[derive(Debug, Clone, Copy)]
pub struct DecoderConfig {
    /// Frames with a temporal embedding: k observations + the goal.
    pub frames: usize,
    pub d_model: usize,
    pub num_heads: usize,
    pub num_layers: usize,
    pub ff_mult: usize,
    pub dropout: f64,
    pub rope_base: f64,
}

impl DecoderConfig {
    pub fn init(&self, device: &Device) -> Decoder {
        let (d, heads, ff_mult) = (self.d_model, self.num_heads, self.ff_mult);
        let layers = (0..self.num_layers)
            .map(|_| DecoderLayer {
                norm1: LayerNormConfig::new(d).init(device),
                attention: SelfAttention {
                    q_proj: LinearConfig::new(d, d).init(device),
                    k_proj: LinearConfig::new(d, d).init(device),
                    v_proj: LinearConfig::new(d, d).init(device),
                    o_proj: LinearConfig::new(d, d).init(device),
                    num_heads: heads,
                },
                norm2: LayerNormConfig::new(d).init(device),
                mlp: FeedForward {
                    fc1: LinearConfig::new(d, ff_mult * d).init(device),
                    fc2: LinearConfig::new(ff_mult * d, d).init(device),
                },
                dropout: DropoutConfig::new(self.dropout).init(),
            })
            .collect();
        Decoder {
            // Zeros at init, as the authors' `nn.Parameter(torch.zeros(...))`; Burn's Embedding
            // draws N(0, 1), a norm of ~22.6 per frame at d = 512 that swamps the image tokens.
            temporal_embedding: EmbeddingConfig::new(self.frames, d)
                .with_initializer(burn::nn::Initializer::Zeros)
                .init(device),
            layers,
            rope_base: self.rope_base,
        }
    }
}

impl Decoder {
    pub fn num_heads(&self) -> usize {
        self.layers
            .first()
            .map(|l| l.attention.num_heads)
            .unwrap_or(1)
    }

    /// The image tokens' RoPE for `frames` images of a `grid` of tokens each.
    pub fn image_rope(
        &self,
        frames: usize,
        grid: (usize, usize),
        d: usize,
        device: &Device,
    ) -> ImageRope {
        let positions: Vec<(usize, usize)> = (0..frames)
            .flat_map(|_| (0..grid.0).flat_map(move |r| (0..grid.1).map(move |c| (r, c))))
            .collect();
        ImageRope::new(&positions, d / self.num_heads(), self.rope_base, device)
    }

    /// Runs all layers over `tokens` `[B, N, d]` whose first tokens are the image tokens the
    /// `rope` was built for. No final norm (as the paper's decoder).
    pub fn forward(&self, tokens: Tensor<3>, rope: &ImageRope) -> Tensor<3> {
        self.layers
            .iter()
            .fold(tokens, |x, l| l.forward(x, rope, None))
    }

    /// [`Self::forward`]'s outputs of the last `keep` tokens `[B, keep, d]` (the readout
    /// tokens, all the heads read). The last layer computes only those rows: its queries,
    /// output projection and feed-forward for the other tokens feed nothing, and skipping them
    /// saves about a seventh of the decoder's work at the paper's six layers.
    /// `int8`: this decoder's quantized linear layers, for inference ([`Int8Decoder::new`]).
    pub fn forward_tail(
        &self,
        tokens: Tensor<3>,
        keep: usize,
        rope: &ImageRope,
        int8: Option<&Int8Decoder>,
    ) -> Tensor<3> {
        if let Some(q) = int8 {
            assert_eq!(
                q.layers.len(),
                self.layers.len(),
                "int8 decoder: layer count"
            );
        }
        let q = |i: usize| int8.map(|q| &q.layers[i]);
        match self.layers.split_last() {
            None => {
                let [b, n, d] = tokens.dims();
                tokens.slice([0..b, n - keep..n, 0..d])
            }
            Some((last, rest)) => {
                let x = rest
                    .iter()
                    .enumerate()
                    .fold(tokens, |x, (i, l)| l.forward(x, rope, q(i)));
                last.forward_tail(x, keep, rope, q(rest.len()))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    /// A 2-layer, 4-head decoder over 3 frames, without dropout.
    fn small(d_model: usize) -> DecoderConfig {
        DecoderConfig {
            frames: 3,
            d_model,
            num_heads: 4,
            num_layers: 2,
            ff_mult: 4,
            dropout: 0.0,
            rope_base: 100.0,
        }
    }

    /// The int8 decoder stays within a few percent of f32 (and really runs: the outputs are
    /// not f32's bits); another decoder's quantized weights are far off.
    #[test]
    fn the_int8_decoder_is_close_to_f32() {
        let device = Device::flex();
        let cfg = small(64);
        let dec = cfg.init(&device);
        let (b, n) = (3, 3 * 6 + 4);
        let mut rng = crate::rng::SplitMix64::new(8);
        let v: Vec<f32> = (0..b * n * 64).map(|_| rng.normal() as f32).collect();
        let x = Tensor::<3>::from_data(TensorData::new(v, [b, n, 64]), &device);
        let rope = dec.image_rope(3, (2, 3), 64, &device);
        let run = |q: Option<&Int8Decoder>| {
            dec.forward_tail(x.clone(), 2, &rope, q)
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()
        };
        let want = run(None);
        let rms = (want.iter().map(|v| v * v).sum::<f32>() / want.len() as f32).sqrt();
        let err = |got: &[f32]| {
            want.iter()
                .zip(got)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max)
                / rms
        };
        let own = err(&run(Some(&Int8Decoder::new(&dec))));
        assert!(
            own > 0.0 && own < 0.03,
            "int8 error {own} of the output rms"
        );
        let other = err(&run(Some(&Int8Decoder::new(&cfg.init(&device)))));
        eprintln!("int8 error / rms: own weights {own:.4}, other weights {other:.3}");
        assert!(other > 0.3, "another decoder's weights give error {other}");
    }

    /// The readout-only last layer gives the full decoder's last rows, with and without
    /// autodiff, and the same gradient into the tokens.
    #[test]
    fn the_tail_is_the_full_decoders_last_rows() {
        for device in [Device::flex(), Device::flex().autodiff()] {
            let cfg = small(32);
            let dec = cfg.init(&device);
            let grid = (2, 3);
            let (b, n) = (2, 3 * 6 + 4);
            let mut rng = crate::rng::SplitMix64::new(4);
            let v: Vec<f32> = (0..b * n * 32)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect();
            let x = Tensor::<3>::from_data(TensorData::new(v, [b, n, 32]), &device);
            let rope = dec.image_rope(3, grid, 32, &device);
            let run = |tail: bool| {
                let x = if device.is_autodiff() {
                    x.clone().require_grad()
                } else {
                    x.clone()
                };
                let y = if tail {
                    dec.forward_tail(x.clone(), 2, &rope, None)
                } else {
                    dec.forward(x.clone(), &rope).slice([0..b, n - 2..n, 0..32])
                };
                let grad = if device.is_autodiff() {
                    let g = y.clone().sum().backward();
                    x.grad(&g).unwrap().into_data().try_to_vec::<f32>().unwrap()
                } else {
                    vec![]
                };
                (y.into_data().try_to_vec::<f32>().unwrap(), grad)
            };
            let ((ya, ga), (yb, gb)) = (run(true), run(false));
            assert_eq!(ya.len(), b * 2 * 32);
            for (a, e) in ya.iter().zip(&yb).chain(ga.iter().zip(&gb)) {
                assert!((a - e).abs() <= 1e-5, "{a} vs {e}");
            }
        }
    }
}
