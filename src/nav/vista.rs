//! The model-backed [`Predictor`]: VISTA over a topological map of preprocessed images.

use std::sync::Arc;

use anyhow::{bail, Result};
use burn::tensor::{Device, Tensor, TensorData};

use super::cache::{CacheStats, FeatureCache, Key};
use super::navigator::{Context, Prediction, Predictor};
use crate::model::decoder::Int8Decoder;
use crate::model::vista::{Vista, VistaConfig, VistaOutput};

/// How the predictor gets image tokens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FeatureMode {
    /// Encode each camera frame and map node once, decode all candidates as one batch.
    Cached,
    /// The authors' pipeline: the full model on a batch of (k frames, node) per candidate,
    /// re-encoding everything each step. Kept as the reference and the benchmark baseline.
    Naive,
}

/// VISTA as a navigation predictor. Owns the map so node indices are stable cache keys.
pub struct VistaPredictor {
    model: Vista,
    device: Device,
    image_size: [usize; 2],
    map: Vec<Arc<[f32]>>,
    cache: FeatureCache,
    mode: FeatureMode,
    naive_stats: CacheStats,
    /// Threads the candidates' decoder batch is split over ([`Vista::decode_sharded`]).
    threads: usize,
    /// The decoder's linear layers in int8 (cached mode only), when asked for.
    int8: Option<Int8Decoder>,
    /// Classifier-free guidance scale s ([`Self::with_guidance`]); 1 = the plain model.
    guidance: f64,
}

impl VistaPredictor {
    /// `map`: one preprocessed planar `[3, H, W]` image per node, H × W = `config.image_size`.
    /// `config` must be the one `model` was built from (the model does not store image sizes).
    pub fn new(
        model: Vista,
        config: &VistaConfig,
        map: Vec<Arc<[f32]>>,
        device: Device,
    ) -> Result<Self> {
        if config.context != model.context() || config.horizon != model.horizon() {
            bail!(
                "config (context {}, horizon {}) does not match the model (context {}, horizon {})",
                config.context,
                config.horizon,
                model.context(),
                model.horizon()
            );
        }
        if map.is_empty() {
            bail!("the topological map has no nodes");
        }
        let image_size = config.image_size;
        for (i, img) in map.iter().enumerate() {
            check_image(img, image_size).map_err(|e| e.context(format!("map node {i}")))?;
        }
        Ok(Self {
            threads: crate::backend::compute_threads(&device),
            model,
            device,
            image_size,
            map,
            cache: FeatureCache::new(),
            mode: FeatureMode::Cached,
            naive_stats: CacheStats::default(),
            int8: None,
            guidance: 1.0,
        })
    }

    /// Classifier-free guidance of the waypoints: each step also decodes the context with
    /// the goal masked (`model.goal_mask_prob`), the goal-free waypoints u, and publishes
    /// u + s·(w − u) for each candidate's waypoints w: the goal's effect scaled by s, the
    /// rest of the answer (free space, history) kept. Distances are the plain model's. s = 1
    /// is the plain model; cached mode only.
    pub fn with_guidance(mut self, s: f64) -> Result<Self> {
        if !s.is_finite() || s < 0.0 {
            bail!("guidance scale {s} must be finite and ≥ 0");
        }
        if s != 1.0 && self.model.goal_mask.is_none() {
            bail!(
                "guidance {s} needs a model trained with goal masking (model.goal_mask_prob > 0); \
                 this checkpoint has no goal mask token"
            );
        }
        self.guidance = s;
        Ok(self)
    }

    /// Runs the decoder's linear layers in int8 (see [`crate::model::int8`]): on a CPU with
    /// AVX-512 VNNI about 2.5× their f32 speed, at a measured cost in accuracy (the navigate
    /// bench prints it). Only the cached mode's decoder is quantized; the naive mode is the
    /// f32 reference.
    pub fn with_int8(mut self, on: bool) -> Self {
        if on && !crate::model::int8::has_vnni() {
            eprintln!(
                "warning: this CPU has no AVX-512 VNNI: the int8 decoder runs a slow scalar loop"
            );
        }
        self.int8 = on.then(|| Int8Decoder::new(&self.model.decoder));
        self
    }

    pub fn is_int8(&self) -> bool {
        self.int8.is_some()
    }

    pub fn with_mode(mut self, mode: FeatureMode) -> Self {
        self.mode = mode;
        self
    }

    /// Split each step's candidates over `threads` threads (default
    /// [`crate::backend::compute_threads`]); 1 decodes them as one batch.
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = threads.max(1);
        self
    }

    pub fn mode(&self) -> FeatureMode {
        self.mode
    }

    /// Encoder work so far, in whichever mode ran (naive mode counts every image it encodes).
    pub fn stats(&self) -> CacheStats {
        let c = self.cache.stats();
        let n = self.naive_stats;
        CacheStats {
            encoder_calls: c.encoder_calls + n.encoder_calls,
            frames_encoded: c.frames_encoded + n.frames_encoded,
            nodes_encoded: c.nodes_encoded + n.nodes_encoded,
            hits: c.hits,
        }
    }

    pub fn cache(&self) -> &FeatureCache {
        &self.cache
    }

    pub fn model(&self) -> &Vista {
        &self.model
    }

    /// Encodes every map node now (in one batch), so no step pays for a node the first time
    /// the window reaches it. Optional: nodes are otherwise encoded on first use.
    pub fn precompute_map(&mut self) -> Result<()> {
        let keys: Vec<Key> = (0..self.map.len()).map(Key::Node).collect();
        self.ensure(&keys, &[])
    }

    fn ensure(&mut self, keys: &[Key], frames: &[(u64, &Arc<[f32]>)]) -> Result<()> {
        let (model, map, device, size) = (&self.model, &self.map, &self.device, self.image_size);
        let threads = self.threads;
        self.cache.ensure(keys, |missing| {
            let images: Vec<&[f32]> = missing
                .iter()
                .map(|k| match *k {
                    Key::Node(i) => Ok(&*map[i]),
                    Key::Frame(id) => frames
                        .iter()
                        .find(|(f, _)| *f == id)
                        .map(|(_, img)| &***img)
                        .ok_or_else(|| anyhow::anyhow!("frame {id} has no image")),
                })
                .collect::<Result<_>>()?;
            let batch = image_batch(&images, size, device);
            Ok(model.encode_frames_sharded(batch, threads))
        })
    }

    fn check(&self, context: &Context, candidates: &[usize]) -> Result<()> {
        let k = self.model.context();
        if context.frames.len() != k {
            bail!(
                "the model needs {k} context frames, got {}",
                context.frames.len()
            );
        }
        if context.history.len() + 1 != k {
            bail!(
                "the model needs {} history steps, got {}",
                k - 1,
                context.history.len()
            );
        }
        if candidates.is_empty() {
            bail!("no candidate nodes to predict");
        }
        if let Some(&bad) = candidates.iter().find(|&&c| c >= self.map.len()) {
            bail!(
                "candidate node {bad} is outside the map of {} nodes",
                self.map.len()
            );
        }
        for f in &context.frames {
            check_image(&f.image, self.image_size)
                .map_err(|e| e.context(format!("frame {}", f.id)))?;
        }
        if let Some(h) = context.history.iter().flatten().find(|v| !v.is_finite()) {
            bail!("action history contains a non-finite value ({h})");
        }
        Ok(())
    }

    /// `[B, k − 1, 4]`, the same history for every candidate; None for k = 1 (no steps).
    fn history(&self, context: &Context, b: usize) -> Option<Tensor<3>> {
        let nh = context.history.len();
        if nh == 0 {
            return None;
        }
        let flat: Vec<f32> = context.history.iter().flatten().copied().collect();
        Some(
            Tensor::<3>::from_data(TensorData::new(flat, [1, nh, 4]), &self.device)
                .repeat_dim(0, b),
        )
    }

    fn predict_cached(&mut self, context: &Context, candidates: &[usize]) -> Result<VistaOutput> {
        let frame_keys: Vec<Key> = context.frames.iter().map(|f| Key::Frame(f.id)).collect();
        let node_keys: Vec<Key> = candidates.iter().map(|&c| Key::Node(c)).collect();
        let all: Vec<Key> = frame_keys.iter().chain(&node_keys).copied().collect();
        let frames: Vec<(u64, &Arc<[f32]>)> =
            context.frames.iter().map(|f| (f.id, &f.image)).collect();
        // Only one encoder call per step, even when frames and nodes are both new.
        let ensured = self.ensure(&all, &frames);
        let ids: Vec<u64> = context.frames.iter().map(|f| f.id).collect();
        self.cache.retain_frames(&ids);
        ensured?;

        let b = candidates.len();
        let obs = self.cache.stack(&frame_keys)?; // [k, T, d]
        let goals = self.cache.stack(&node_keys)?; // [B, T, d]
        let [k, t, d] = obs.dims();
        let grid = self
            .cache
            .grid()
            .ok_or_else(|| anyhow::anyhow!("feature cache is empty"))?;
        // With guidance, one more row: the first candidate's goal, masked.
        let rows = b + (self.guidance != 1.0) as usize;
        let obs = obs.unsqueeze_dim::<4>(0).repeat_dim(0, rows); // [rows, k, T, d]
        let mut goals = goals.reshape([b, 1, t, d]);
        if rows > b {
            goals = Tensor::cat(vec![goals.clone(), goals.narrow(0, 0, 1)], 0);
        }
        let mut tokens = Tensor::cat(vec![obs, goals], 1); // [rows, k + 1, T, d]
        debug_assert_eq!(tokens.dims(), [rows, k + 1, t, d]);
        if rows > b {
            let mut masked = vec![0.0f32; rows];
            masked[b] = 1.0;
            let masked = Tensor::from_data(TensorData::new(masked, [rows]), &self.device);
            tokens = self.model.mask_goals(tokens, masked)?;
        }
        let history = self.history(context, rows);
        let out =
            self.model
                .decode_sharded(tokens, grid, history, self.threads, self.int8.as_ref());
        Ok(if rows > b {
            guided(out, b, self.guidance)
        } else {
            out
        })
    }

    fn predict_naive(&mut self, context: &Context, candidates: &[usize]) -> Result<VistaOutput> {
        if self.guidance != 1.0 {
            bail!(
                "guidance runs in the cached feature mode only (the naive mode is the reference)"
            );
        }
        let b = candidates.len();
        let k = context.frames.len();
        let [h, w] = self.image_size;
        let frames: Vec<&[f32]> = context.frames.iter().map(|f| &*f.image).collect();
        let obs = image_batch(&frames, self.image_size, &self.device)
            .reshape([1, k, 3, h, w])
            .repeat_dim(0, b);
        let goals: Vec<&[f32]> = candidates.iter().map(|&c| &*self.map[c]).collect();
        let goal = image_batch(&goals, self.image_size, &self.device);
        self.naive_stats.encoder_calls += 1;
        self.naive_stats.frames_encoded += b * k;
        self.naive_stats.nodes_encoded += b;
        let history = self.history(context, b);
        Ok(self.model.forward_sharded(obs, goal, history, self.threads))
    }
}

impl Predictor for VistaPredictor {
    fn context_len(&self) -> usize {
        self.model.context()
    }

    fn num_nodes(&self) -> usize {
        self.map.len()
    }

    fn predict(&mut self, context: &Context, candidates: &[usize]) -> Result<Vec<Prediction>> {
        self.check(context, candidates)?;
        let out = match self.mode {
            FeatureMode::Cached => self.predict_cached(context, candidates)?,
            FeatureMode::Naive => self.predict_naive(context, candidates)?,
        };
        to_predictions(&out)
    }
}

/// The first `b` rows of `out` with their waypoints' positions guided away from row `b`'s
/// (the goal-free answer u): u + s·(w − u). Headings, distances and bearings stay the goal's.
fn guided(out: VistaOutput, b: usize, s: f64) -> VistaOutput {
    let [_, l, a] = out.action.dims();
    let w = out.action.clone().slice([0..b, 0..l, 0..a]);
    let u = out.action.slice([b..b + 1, 0..l, 0..2]);
    let xy = w.clone().slice([0..b, 0..l, 0..2]);
    let xy = u.clone() + (xy - u) * s;
    let action = if a > 2 {
        Tensor::cat(vec![xy, w.slice([0..b, 0..l, 2..a])], 2)
    } else {
        xy
    };
    VistaOutput {
        distance: out.distance.narrow(0, 0, b),
        action,
        goal: out.goal.map(|g| g.narrow(0, 0, b)),
    }
}

/// Host-side predictions from the model output (see [`VistaOutput::to_rows`]).
fn to_predictions(out: &VistaOutput) -> Result<Vec<Prediction>> {
    Ok(out
        .to_rows()
        .map_err(anyhow::Error::msg)?
        .into_iter()
        .map(|(distance, waypoints)| Prediction {
            distance,
            waypoints,
        })
        .collect())
}

fn check_image(img: &[f32], [h, w]: [usize; 2]) -> Result<()> {
    if img.len() != 3 * h * w {
        bail!(
            "image has {} values, expected a preprocessed planar [3, {h}, {w}] image ({})",
            img.len(),
            3 * h * w
        );
    }
    Ok(())
}

/// `[N, 3, H, W]` from N planar images (lengths already checked).
fn image_batch(images: &[&[f32]], [h, w]: [usize; 2], device: &Device) -> Tensor<4> {
    let mut flat = Vec::with_capacity(images.len() * 3 * h * w);
    for img in images {
        flat.extend_from_slice(img);
    }
    Tensor::from_data(TensorData::new(flat, [images.len(), 3, h, w]), device)
}
