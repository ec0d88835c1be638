//! DINOv3 ViT encoder (Hugging Face `DINOv3ViTModel`), with 2D RoPE on the patch tokens.
//!
//! The module tree is the Hugging Face key tree (`embeddings`, `layer.N.attention.q_proj`,
//! `layer_scale1.lambda1`, `norm`), so `model.safetensors` maps onto it with no translation
//! table (see [`crate::model::weights`]).

use std::path::{Path, PathBuf};

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::activation::{gelu, scaled_softmax, Rotary};
use super::inference::{attention_merged, linear, linear_with};
use super::weights::{self, HostTensor, WeightsError};

/// Encoder sizes. Defaults are ViT-S/16 (`facebook/dinov3-vits16-pretrain-lvd1689m`); field names
/// are the Hugging Face `config.json` names, so that file deserializes into this struct.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Dinov3Config {
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub patch_size: usize,
    pub num_channels: usize,
    pub num_register_tokens: usize,
    pub rope_theta: f64,
    pub layer_norm_eps: f64,
    pub layerscale_value: f64,
    pub query_bias: bool,
    pub key_bias: bool,
    pub value_bias: bool,
    pub proj_bias: bool,
    pub mlp_bias: bool,
    pub use_gated_mlp: bool,
    pub hidden_act: String,
    /// Train-time RoPE coordinate rescale range: coordinates are scaled by exp(U(±ln r)).
    pub pos_embed_rescale: Option<f64>,
    pub pos_embed_shift: Option<f64>,
    pub pos_embed_jitter: Option<f64>,
}

impl Default for Dinov3Config {
    fn default() -> Self {
        Self {
            hidden_size: 384,
            num_hidden_layers: 12,
            num_attention_heads: 6,
            intermediate_size: 1536,
            patch_size: 16,
            num_channels: 3,
            num_register_tokens: 4,
            rope_theta: 100.0,
            layer_norm_eps: 1e-5,
            layerscale_value: 1.0,
            query_bias: true,
            key_bias: false,
            value_bias: true,
            proj_bias: true,
            mlp_bias: true,
            use_gated_mlp: false,
            hidden_act: "gelu".into(),
            pos_embed_rescale: Some(2.0),
            pos_embed_shift: None,
            pos_embed_jitter: None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EncoderError {
    #[error("{path}: {message}")]
    Config { path: PathBuf, message: String },
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error("Hugging Face Hub: {0}")]
    Hub(String),
}

impl Dinov3Config {
    /// Parses a Hugging Face `config.json`, rejecting variants this encoder does not implement
    /// (gated MLP, other activations, RoPE shift/jitter) instead of silently computing
    /// something else.
    pub fn from_hf_json(text: &str, path: &Path) -> Result<Self, EncoderError> {
        let err = |message: String| EncoderError::Config {
            path: path.to_path_buf(),
            message,
        };
        let cfg: Self = serde_json::from_str(text).map_err(|e| err(e.to_string()))?;
        if cfg.use_gated_mlp {
            return Err(err("use_gated_mlp = true is not supported".into()));
        }
        if cfg.hidden_act != "gelu" {
            return Err(err(format!(
                "hidden_act {:?} not supported (only exact \"gelu\")",
                cfg.hidden_act
            )));
        }
        if cfg.pos_embed_shift.is_some() || cfg.pos_embed_jitter.is_some() {
            return Err(err(
                "pos_embed_shift / pos_embed_jitter augmentation not supported".into(),
            ));
        }
        if !cfg.hidden_size.is_multiple_of(cfg.num_attention_heads)
            || !(cfg.hidden_size / cfg.num_attention_heads).is_multiple_of(4)
        {
            return Err(err(format!(
                "hidden_size {} / num_attention_heads {} must give a head dim divisible by 4",
                cfg.hidden_size, cfg.num_attention_heads
            )));
        }
        Ok(cfg)
    }

    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }

    pub fn num_prefix_tokens(&self) -> usize {
        1 + self.num_register_tokens
    }

    pub fn init(&self, device: &Device) -> Dinov3 {
        let d = self.hidden_size;
        let linear =
            |i: usize, o: usize, bias: bool| LinearConfig::new(i, o).with_bias(bias).init(device);
        let norm = || {
            LayerNormConfig::new(d)
                .with_epsilon(self.layer_norm_eps)
                .init(device)
        };
        let scale = |v: f64| LayerScale {
            lambda1: Param::from_tensor(Tensor::full([d], v, device)),
        };
        let layer = (0..self.num_hidden_layers)
            .map(|_| Layer {
                norm1: norm(),
                attention: Attention {
                    q_proj: linear(d, d, self.query_bias),
                    k_proj: linear(d, d, self.key_bias),
                    v_proj: linear(d, d, self.value_bias),
                    o_proj: linear(d, d, self.proj_bias),
                    num_heads: self.num_attention_heads,
                },
                layer_scale1: scale(self.layerscale_value),
                norm2: norm(),
                mlp: Mlp {
                    up_proj: linear(d, self.intermediate_size, self.mlp_bias),
                    down_proj: linear(self.intermediate_size, d, self.mlp_bias),
                },
                layer_scale2: scale(self.layerscale_value),
            })
            .collect();
        let token = |n: usize| {
            Param::from_tensor(Tensor::random(
                [1, n, d],
                burn::tensor::Distribution::Normal(0.0, 0.02),
                device,
            ))
        };
        Dinov3 {
            embeddings: Embeddings {
                cls_token: token(1),
                mask_token: Param::from_tensor(Tensor::zeros([1, 1, d], device)),
                register_tokens: token(self.num_register_tokens),
                patch_embeddings: Conv2dConfig::new(
                    [self.num_channels, d],
                    [self.patch_size, self.patch_size],
                )
                .with_stride([self.patch_size, self.patch_size])
                .init(device),
            },
            layer,
            norm: norm(),
            patch_size: self.patch_size,
            num_heads: self.num_attention_heads,
            rope_theta: self.rope_theta,
        }
    }
}

#[derive(Module, Debug)]
pub struct Embeddings {
    pub cls_token: Param<Tensor<3>>,
    /// Only used by masked-image pretraining; kept so the Hugging Face file maps one to one.
    pub mask_token: Param<Tensor<3>>,
    pub register_tokens: Param<Tensor<3>>,
    pub patch_embeddings: Conv2d,
}

#[derive(Module, Debug)]
pub struct LayerScale {
    pub lambda1: Param<Tensor<1>>,
}

impl LayerScale {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        x * self.lambda1.val().unsqueeze::<3>()
    }
}

#[derive(Module, Debug)]
pub struct Attention {
    pub q_proj: Linear,
    pub k_proj: Linear,
    pub v_proj: Linear,
    pub o_proj: Linear,
    pub num_heads: usize,
}

#[derive(Module, Debug)]
pub struct Mlp {
    pub up_proj: Linear,
    pub down_proj: Linear,
}

#[derive(Module, Debug)]
pub struct Layer {
    pub norm1: LayerNorm,
    pub attention: Attention,
    pub layer_scale1: LayerScale,
    pub norm2: LayerNorm,
    pub mlp: Mlp,
    pub layer_scale2: LayerScale,
}

#[derive(Module, Debug)]
pub struct Dinov3 {
    pub embeddings: Embeddings,
    pub layer: Vec<Layer>,
    pub norm: LayerNorm,
    patch_size: usize,
    num_heads: usize,
    rope_theta: f64,
}

/// Encoder output: every token after the final norm (`[B, 1 + registers + h·w, C]`, CLS first,
/// then registers, then patches row-major) and the patch grid `(h, w)`.
#[derive(Debug, Clone)]
pub struct EncoderOutput {
    pub last_hidden_state: Tensor<3>,
    pub grid: (usize, usize),
    pub num_prefix_tokens: usize,
}

impl EncoderOutput {
    /// Patch tokens `[B, h·w, C]`.
    pub fn patch_tokens(&self) -> Tensor<3> {
        let [b, n, c] = self.last_hidden_state.dims();
        self.last_hidden_state
            .clone()
            .slice([0..b, self.num_prefix_tokens..n, 0..c])
    }
}

/// RoPE cos/sin tables `[h·w, head_dim]` exactly as DINOv3 builds them (NOTES §1): patch
/// centres in (−1, 1), optionally scaled (train-time augmentation), angles 2π·c·f with the y
/// frequencies then the x frequencies, tiled twice. Computed on the host in f64: the tables are
/// tiny and this keeps them identical on every backend.
pub fn rope_tables(
    grid: (usize, usize),
    head_dim: usize,
    theta: f64,
    coord_scale: f64,
) -> (Vec<f32>, Vec<f32>) {
    let (h, w) = grid;
    let nf = head_dim / 4;
    let inv_freq: Vec<f64> = (0..nf)
        .map(|i| {
            let e = (i as f32 * (4.0 / head_dim as f32)) as f64;
            (1.0 / theta.powf(e) as f32) as f64
        })
        .collect();
    let mut cos = Vec::with_capacity(h * w * head_dim);
    let mut sin = Vec::with_capacity(h * w * head_dim);
    for y in 0..h {
        for x in 0..w {
            let cy = (2.0 * ((y as f64 + 0.5) / h as f64) - 1.0) * coord_scale;
            let cx = (2.0 * ((x as f64 + 0.5) / w as f64) - 1.0) * coord_scale;
            let angles: Vec<f64> = inv_freq
                .iter()
                .map(|f| std::f64::consts::TAU * cy * f)
                .chain(inv_freq.iter().map(|f| std::f64::consts::TAU * cx * f))
                .collect();
            for _ in 0..2 {
                cos.extend(angles.iter().map(|a| a.cos() as f32));
                sin.extend(angles.iter().map(|a| a.sin() as f32));
            }
        }
    }
    (cos, sin)
}

/// Split-halves (NeoX) rotation: `cat(−x[D/2:], x[:D/2])` on the last dim.
pub fn rotate_half<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let d = x.dims()[D - 1];
    let [a, b] = x.split(d / 2, D - 1).try_into().expect("two halves");
    Tensor::cat(vec![b.neg(), a], D - 1)
}

/// Multi-head self-attention core on `[B, H, N, Dh]` tensors (no mask). The scale is folded
/// into [`scaled_softmax`], which on CPU inference is one vectorized pass over the scores.
pub fn attention_core(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>) -> Tensor<4> {
    let dh = q.dims()[3];
    scaled_softmax(q.matmul(k.swap_dims(2, 3)), (dh as f64).powf(-0.5)).matmul(v)
}

/// `[B, N, C]` → `[B, H, N, C/H]`.
pub fn split_heads(x: Tensor<3>, heads: usize) -> Tensor<4> {
    let [b, n, c] = x.dims();
    x.reshape([b, n, heads, c / heads]).swap_dims(1, 2)
}

/// `[B, H, N, Dh]` → `[B, N, H·Dh]`.
pub fn merge_heads(x: Tensor<4>) -> Tensor<3> {
    let [b, h, n, dh] = x.dims();
    x.swap_dims(1, 2).reshape([b, n, h * dh])
}

impl Attention {
    /// With `shards` > 1, the heads are split into up to that many groups, each on its own
    /// thread from its columns of the q, k, v projections to its rows of the output projection
    /// (the tensor-parallel split of attention); the groups' partial outputs add up to the
    /// one-thread output, up to float summation order.
    fn forward(&self, x: Tensor<3>, rope: &Rotary, shards: usize) -> Tensor<3> {
        let groups = super::vista::row_shards(self.num_heads, shards);
        if groups.len() < 2 {
            return self.forward_all(x, rope);
        }
        use rayon::prelude::*;
        let [_, _, c] = x.dims();
        let dh = c / self.num_heads;
        let columns = |l: &Linear, cols: std::ops::Range<usize>| {
            let w = l.weight.val().slice([0..c, cols.clone()]);
            linear_with(x.clone(), w, l.bias.as_ref().map(|b| b.val().slice([cols])))
        };
        let parts: Vec<Tensor<3>> = groups
            .into_par_iter()
            .map(|heads| {
                let (n, cols) = (heads.len(), heads.start * dh..heads.end * dh);
                let q = split_heads(columns(&self.q_proj, cols.clone()), n);
                let k = split_heads(columns(&self.k_proj, cols.clone()), n);
                let v = split_heads(columns(&self.v_proj, cols.clone()), n);
                let o = attention_merged(rope.apply(q), rope.apply(k), v);
                linear_with(o, self.o_proj.weight.val().slice([cols, 0..c]), None)
            })
            .collect();
        let out = parts
            .into_iter()
            .reduce(|a, b| a + b)
            .expect("at least two head groups");
        match &self.o_proj.bias {
            Some(b) => out + b.val().unsqueeze::<3>(),
            None => out,
        }
    }

    fn forward_all(&self, x: Tensor<3>, rope: &Rotary) -> Tensor<3> {
        let h = self.num_heads;
        let q = split_heads(linear(&self.q_proj, x.clone()), h);
        let k = split_heads(linear(&self.k_proj, x.clone()), h);
        let v = split_heads(linear(&self.v_proj, x), h);
        let (q, k) = (rope.apply(q), rope.apply(k));
        linear(&self.o_proj, attention_merged(q, k, v))
    }
}

impl Layer {
    /// With `shards` > 1 the attention runs on up to that many threads over groups of heads
    /// ([`Attention::forward`]) and the MLP (two thirds of the layer's work, and per token)
    /// over contiguous token ranges: the navigation step encodes one new frame, where
    /// splitting images leaves every core but one idle.
    fn forward(&self, x: Tensor<3>, rope: &Rotary, shards: usize) -> Tensor<3> {
        let a = self
            .attention
            .forward(self.norm1.forward(x.clone()), rope, shards);
        let x = x + self.layer_scale1.forward(a);
        let mlp = |x: Tensor<3>| {
            let up = linear(&self.mlp.up_proj, self.norm2.forward(x.clone()));
            let m = linear(&self.mlp.down_proj, gelu(up));
            x + self.layer_scale2.forward(m)
        };
        let [b, n, c] = x.dims();
        let ranges = super::vista::row_shards(n, shards);
        if ranges.len() < 2 {
            return mlp(x);
        }
        use rayon::prelude::*;
        let parts: Vec<Tensor<3>> = ranges
            .into_par_iter()
            .map(|r| mlp(x.clone().slice([0..b, r, 0..c])))
            .collect();
        Tensor::cat(parts, 1)
    }
}

impl Dinov3 {
    /// Eval-mode forward of `[B, 3, H, W]` normalized pixels (H, W multiples of the patch size).
    pub fn forward(&self, pixels: Tensor<4>) -> EncoderOutput {
        self.forward_with(pixels, 1.0, None)
    }

    /// Forward with the train-time RoPE coordinate scale (draw it with
    /// [`Dinov3::draw_rope_scale`]); `hidden` collects the embeddings output and every layer's
    /// output when given (Hugging Face's `hidden_states`).
    pub fn forward_with(
        &self,
        pixels: Tensor<4>,
        coord_scale: f64,
        hidden: Option<&mut Vec<Tensor<3>>>,
    ) -> EncoderOutput {
        self.run(pixels, coord_scale, hidden, 1)
    }

    /// [`Self::forward`] with each layer split over up to `shards` threads: heads for the
    /// attention, tokens for the MLP (the same numbers up to float summation order).
    pub fn forward_sharded(&self, pixels: Tensor<4>, shards: usize) -> EncoderOutput {
        self.run(pixels, 1.0, None, shards)
    }

    fn run(
        &self,
        pixels: Tensor<4>,
        coord_scale: f64,
        mut hidden: Option<&mut Vec<Tensor<3>>>,
        shards: usize,
    ) -> EncoderOutput {
        let (x, grid) = self.embed(pixels);
        if let Some(h) = hidden.as_deref_mut() {
            h.push(x.clone());
        }
        let x = self.layers(x, grid, coord_scale, 0..self.layer.len(), hidden, shards);
        self.finish(x, grid)
    }

    /// The tokens entering layer `layer` (`[B, 1 + registers + h·w, C]`, before any norm) and
    /// the patch grid: what [`Self::forward_from`] continues from. Training that keeps the
    /// layers below `layer` frozen caches these per frame (`optim.train_last_encoder_layers`).
    pub fn hidden_before(
        &self,
        pixels: Tensor<4>,
        coord_scale: f64,
        layer: usize,
    ) -> (Tensor<3>, (usize, usize)) {
        let (x, grid) = self.embed(pixels);
        let end = layer.min(self.layer.len());
        (self.layers(x, grid, coord_scale, 0..end, None, 1), grid)
    }

    /// Layers `layer..` and the final norm over tokens from [`Self::hidden_before`] at the
    /// same `layer` and RoPE scale: together exactly [`Self::forward_with`].
    pub fn forward_from(
        &self,
        x: Tensor<3>,
        grid: (usize, usize),
        coord_scale: f64,
        layer: usize,
    ) -> EncoderOutput {
        let start = layer.min(self.layer.len());
        let x = self.layers(x, grid, coord_scale, start..self.layer.len(), None, 1);
        self.finish(x, grid)
    }

    /// Patch embedding with the CLS and register tokens in front, and the patch grid.
    fn embed(&self, pixels: Tensor<4>) -> (Tensor<3>, (usize, usize)) {
        let [b, _c, hh, ww] = pixels.dims();
        let p = self.patch_size;
        assert!(
            hh % p == 0 && ww % p == 0,
            "image {hh}×{ww} is not a multiple of the patch size {p}"
        );
        let grid = (hh / p, ww / p);
        let x = self.embeddings.patch_embeddings.forward(pixels); // [B, C, h, w]
        let [_, c, _, _] = x.dims();
        let patches = x.flatten::<3>(2, 3).swap_dims(1, 2); // [B, hw, C]
        let cls = self.embeddings.cls_token.val().expand([b, 1, c]);
        let regs = self.embeddings.register_tokens.val();
        let nreg = regs.dims()[1];
        let regs = regs.expand([b, nreg, c]);
        (Tensor::cat(vec![cls, regs, patches], 1), grid)
    }

    fn num_prefix(&self) -> usize {
        1 + self.embeddings.register_tokens.val().dims()[1]
    }

    /// Layers `range` over `x`, each output pushed to `hidden` when given.
    fn layers(
        &self,
        mut x: Tensor<3>,
        grid: (usize, usize),
        coord_scale: f64,
        range: std::ops::Range<usize>,
        mut hidden: Option<&mut Vec<Tensor<3>>>,
        shards: usize,
    ) -> Tensor<3> {
        if range.is_empty() {
            return x;
        }
        let c = x.dims()[2];
        let head_dim = c / self.num_heads;
        let (cos, sin) = rope_tables(grid, head_dim, self.rope_theta, coord_scale);
        // The patch tokens only, after the prefix (CLS, registers); one block per head.
        let rope = Rotary::new(cos, sin, head_dim, self.num_prefix(), head_dim, &x.device());
        for layer in &self.layer[range] {
            x = layer.forward(x, &rope, shards);
            if let Some(h) = hidden.as_deref_mut() {
                h.push(x.clone());
            }
        }
        x
    }

    fn finish(&self, x: Tensor<3>, grid: (usize, usize)) -> EncoderOutput {
        EncoderOutput {
            last_hidden_state: self.norm.forward(x),
            grid,
            num_prefix_tokens: self.num_prefix(),
        }
    }

    /// The train-time RoPE coordinate scale exp(U(−ln r, ln r)) from a caller-owned generator,
    /// so training can reproduce it from (seed, step).
    pub fn draw_rope_scale(rescale: Option<f64>, rng: &mut crate::rng::SplitMix64) -> f64 {
        match rescale {
            Some(r) if r > 1.0 => rng.uniform(-r.ln(), r.ln()).exp(),
            _ => 1.0,
        }
    }

    /// Loads weights in the Hugging Face layout. Keys may carry a `model.` prefix (as the
    /// in-memory `DINOv3ViTModel` state dict of some transformers versions does).
    pub fn load_tensors(
        self,
        tensors: &std::collections::BTreeMap<String, HostTensor>,
        strict: bool,
        source: &str,
    ) -> Result<Self, WeightsError> {
        let stripped: std::collections::BTreeMap<String, HostTensor> = tensors
            .iter()
            .map(|(k, v)| (k.strip_prefix("model.").unwrap_or(k).to_string(), v.clone()))
            .collect();
        weights::load(self, &stripped, strict, source)
    }

    /// The weights in the Hugging Face layout, ready to write as `model.safetensors`.
    pub fn to_tensors(&self) -> std::collections::BTreeMap<String, HostTensor> {
        weights::collect(self)
    }
}

/// Deterministic weights at realistic scales for every tensor of `config`, from the SplitMix64
/// stream named after each tensor (`seed ^ fnv1a64(name)`, values in row-major order).
/// `tools/dinov3_fixtures.py` implements the same rule, so a full-size parity fixture needs
/// only the seed and the outputs committed, not 86 MB of weights.
pub fn seeded_hf_weights(
    config: &Dinov3Config,
    seed: u64,
    device: &Device,
) -> std::collections::BTreeMap<String, HostTensor> {
    let shapes = weights::expected_shapes(&config.init(device));
    shapes
        .into_iter()
        .map(|(name, shape)| {
            let n: usize = shape.iter().product();
            let mut rng = crate::rng::SplitMix64::named(seed, &name);
            let scale =
                name.ends_with("layer_scale1.lambda1") || name.ends_with("layer_scale2.lambda1");
            let norm = name.ends_with("norm1.weight")
                || name.ends_with("norm2.weight")
                || name == "norm.weight";
            let data = (0..n)
                .map(|_| {
                    let u = rng.next_f64();
                    let v = if scale {
                        0.1 + 0.9 * u
                    } else if norm {
                        0.9 + 0.2 * u
                    } else {
                        (2.0 * u - 1.0) * 0.02 * 3f64.sqrt()
                    };
                    v as f32
                })
                .collect();
            (name, HostTensor::new(shape, data))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    /// Splitting each layer over head groups and token ranges gives the one-thread encoder's
    /// tokens.
    #[test]
    fn sharded_encoder_matches_the_plain_one() {
        let device = Device::flex();
        let cfg = Dinov3Config {
            hidden_size: 32,
            num_hidden_layers: 2,
            num_attention_heads: 2,
            intermediate_size: 64,
            ..Default::default()
        };
        let model = cfg.init(&device);
        let mut rng = crate::rng::SplitMix64::new(3);
        let px: Vec<f32> = (0..3 * 48 * 32)
            .map(|_| rng.uniform(-1.0, 1.0) as f32)
            .collect();
        let pixels = Tensor::<4>::from_data(TensorData::new(px, [1, 3, 48, 32]), &device);
        let host = |o: EncoderOutput| o.last_hidden_state.into_data().try_to_vec::<f32>().unwrap();
        let plain = host(model.forward(pixels.clone()));
        for shards in [2, 3] {
            let split = host(model.forward_sharded(pixels.clone(), shards));
            assert_eq!(split.len(), plain.len());
            for (a, b) in split.iter().zip(&plain) {
                assert!((a - b).abs() <= 1e-5, "{shards} shards: {a} vs {b}");
            }
        }
    }

    /// Stopping before any layer and continuing from there is the whole encoder, at a RoPE
    /// scale other than 1 too; the tokens handed over keep the prefix (CLS, registers).
    #[test]
    fn an_encoder_split_at_any_layer_is_the_whole_encoder() {
        let device = Device::flex();
        let cfg = Dinov3Config {
            hidden_size: 32,
            num_hidden_layers: 3,
            num_attention_heads: 2,
            intermediate_size: 64,
            num_register_tokens: 2,
            ..Default::default()
        };
        let model = cfg.init(&device);
        let mut rng = crate::rng::SplitMix64::new(5);
        let px: Vec<f32> = (0..2 * 3 * 32 * 48)
            .map(|_| rng.uniform(-1.0, 1.0) as f32)
            .collect();
        let pixels = Tensor::<4>::from_data(TensorData::new(px, [2, 3, 32, 48]), &device);
        let host = |t: Tensor<3>| t.into_data().try_to_vec::<f32>().unwrap();
        for scale in [1.0, 1.7] {
            let whole = model.forward_with(pixels.clone(), scale, None);
            let want = host(whole.last_hidden_state.clone());
            let mut before_last = Vec::new();
            for layer in 0..=3 {
                let (x, grid) = model.hidden_before(pixels.clone(), scale, layer);
                assert_eq!(grid, (2, 3));
                assert_eq!(x.dims(), [2, 1 + 2 + 6, 32], "layer {layer}");
                before_last.push(host(x.clone()));
                let out = model.forward_from(x, grid, scale, layer);
                assert_eq!(out.num_prefix_tokens, 3);
                assert_eq!(host(out.last_hidden_state), want, "split at layer {layer}");
            }
            // Each split hands over a different stage (none is the identity).
            for l in 1..=3 {
                assert_ne!(before_last[l], before_last[l - 1], "layer {l}");
            }
        }
    }

    /// The inference path (the vectorized softmax) and the autodiff path (Burn's ops) agree, on
    /// the strided `[B, H, N, Dh]` views that `split_heads` hands them.
    #[test]
    fn attention_inference_matches_the_autodiff_path() {
        let device = Device::flex();
        let (b, n, h, dh) = (2, 37, 3, 16);
        let mut rng = crate::rng::SplitMix64::new(7);
        let mut x = || {
            let v: Vec<f32> = (0..b * n * h * dh)
                .map(|_| rng.uniform(-2.0, 2.0) as f32)
                .collect();
            split_heads(
                Tensor::<3>::from_data(TensorData::new(v, [b, n, h * dh]), &device),
                h,
            )
        };
        let (q, k, v) = (x(), x(), x());
        let fused = attention_core(q.clone(), k.clone(), v.clone());
        let plain = attention_core(q.autodiff(), k.autodiff(), v.autodiff()).inner();
        assert_eq!(fused.dims(), [b, h, n, dh]);
        let (a, r) = (
            fused.into_data().try_to_vec::<f32>().unwrap(),
            plain.into_data().try_to_vec::<f32>().unwrap(),
        );
        let worst = a
            .iter()
            .zip(&r)
            .map(|(a, r)| (a - r).abs())
            .fold(0.0, f32::max);
        assert!(worst < 1e-5, "inference vs autodiff attention: {worst}");
    }
}
