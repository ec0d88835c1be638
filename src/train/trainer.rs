//! The training loop: micro-batches → loss → accumulated gradients → global clipping → AdamW
//! with per-group learning rates → atomic checkpoints, with exact resume.
//!
//! Every random draw is a function of (seed, step, micro-batch) — the encoder's RoPE jitter
//! here, Burn's dropout through a per-step device seed, the data order and augmentation in the
//! loader through (seed, epoch, position) — so a resumed run reproduces the uninterrupted one.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::checkpoint::{self, Checkpoint, TrainState, META_TRAIN_CONFIG};
use super::config::{diff_fields, FieldDiff, TrainConfig, RESUME_FREE_FIELDS};
use super::features::{FeatureStats, FrameFeatures};
use super::loss::{vista_loss, ActionNorm, Labels, LossConfig, LossOutput};
use super::optim::{
    accumulate, clip_to_norm, clip_value, global_norm, grads_by_name, scale, AdamW, GradMap,
};
use super::schedule::lr_at;
use crate::data::loader::{Batch, Loader};
use crate::model::dinov3::Dinov3;
use crate::model::pixel_scan;
use crate::model::pretrained::{load_weights, read_config, WeightSource};
use crate::model::vista::Vista;
use crate::model::weights;
use crate::rng::{mix64, SplitMix64};
use crate::train::view_pairs::{is_goal_fusion_tensor, GOAL_FUSION_FILE};

/// Where batches come from: the data loader, or anything that yields the same batches for the
/// same (epoch, start) — the determinism contract resume relies on.
pub trait BatchSource {
    /// Samples per epoch.
    fn epoch_len(&self) -> usize;
    /// Batches of `batch_size` of `epoch`, starting at sample `start` of its order.
    fn batches<'a>(
        &'a self,
        epoch: u64,
        start: usize,
        batch_size: usize,
    ) -> Box<dyn Iterator<Item = anyhow::Result<Batch>> + 'a>;
}

impl BatchSource for Loader {
    fn epoch_len(&self) -> usize {
        Loader::epoch_len(self)
    }
    fn batches<'a>(
        &'a self,
        epoch: u64,
        start: usize,
        batch_size: usize,
    ) -> Box<dyn Iterator<Item = anyhow::Result<Batch>> + 'a> {
        Box::new(Loader::batches(self, epoch, start, batch_size))
    }
}

/// One optimizer step's log line (`metrics.jsonl`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepMetrics {
    pub step: u64,
    pub epoch: u64,
    pub loss: f64,
    /// The optimized (authors' masked) action loss; `None` when no sample of the step had an
    /// action label (the loss is then 0, which must not read as a perfect prediction).
    pub action_loss: Option<f64>,
    pub distance_loss: f64,
    pub cos_sim: Option<f64>,
    pub multi_cos_sim: Option<f64>,
    /// Samples of the step whose action label counts (mask = 1).
    pub action_samples: usize,
    /// The goal-bearing loss, with `model.goal_head`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_loss: Option<f64>,
    pub lr: f64,
    pub encoder_lr: f64,
    pub grad_norm: f64,
    pub samples_per_s: f64,
}

/// Per-dataset evaluation at an epoch end (`metrics.jsonl`, `"eval"` lines).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalMetrics {
    pub step: u64,
    pub epoch: u64,
    pub dataset: String,
    pub samples: usize,
    pub loss: f64,
    /// Mean squared action error over the samples with an action label (`action_samples` of
    /// them); `None` when there are none.
    pub action_loss: Option<f64>,
    pub distance_loss: f64,
    pub cos_sim: Option<f64>,
    pub action_samples: usize,
    /// The goal-bearing loss, with `model.goal_head`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_loss: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(
        "non-finite {what} ({value}) at step {step} (epoch {epoch}); stopped without saving — \
         the last good checkpoint is kept"
    )]
    NonFinite {
        /// "loss" or "gradient norm".
        what: &'static str,
        step: u64,
        epoch: u64,
        value: f64,
    },
    #[error(transparent)]
    Other(#[from] anyhow::Error),
}

/// Progress reporting (a terminal bar or plain lines), kept out of the loop's logic.
pub trait Progress {
    fn start(&mut self, total_steps: u64, done: u64);
    fn step(&mut self, m: &StepMetrics);
    fn eval(&mut self, m: &EvalMetrics);
    fn message(&mut self, text: &str);
    fn finish(&mut self);
}

/// Discards everything (tests).
pub struct Quiet;

impl Progress for Quiet {
    fn start(&mut self, _: u64, _: u64) {}
    fn step(&mut self, _: &StepMetrics) {}
    fn eval(&mut self, _: &EvalMetrics) {}
    fn message(&mut self, _: &str) {}
    fn finish(&mut self) {}
}

/// Whether the parameter `name` trains: every non-encoder parameter, and with the encoder's
/// embeddings and first `f` of its `depth` layers frozen (`frozen = Some(f)`), those of layers
/// `f..` and the final norm while any layer trains.
fn encoder_param_trained(name: &str, frozen: Option<usize>, depth: usize) -> bool {
    let (Some(rest), Some(f)) = (name.strip_prefix("encoder."), frozen) else {
        return true;
    };
    if let Some(layer) = rest.strip_prefix("layer.") {
        let index = layer
            .split('.')
            .next()
            .and_then(|i| i.parse::<usize>().ok());
        return index.is_some_and(|i| i >= f);
    }
    rest.starts_with("norm.") && f < depth
}

fn scalar(t: &Tensor<1>) -> f64 {
    t.clone().into_scalar::<f32>() as f64
}

/// The trainer's state between steps.
pub struct Trainer {
    pub config: TrainConfig,
    pub model: Vista,
    pub optimizer: AdamW,
    pub state: TrainState,
    device: Device,
    run_dir: PathBuf,
    /// The frozen encoder's tokens per frame (`train.feature_cache_bytes`).
    features: Option<std::sync::Arc<FrameFeatures>>,
    /// Row shards per micro-batch (`train.shards`, resolved).
    shards: usize,
    /// Runs the shards on `train.threads` threads, at most one per shard (None: one thread,
    /// the caller's).
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
}

impl Trainer {
    /// A fresh run: model initialized from the seed (and the pretrained encoder if configured
    /// by the caller through `model`), empty optimizer.
    pub fn new(config: TrainConfig, model: Vista, device: Device) -> Self {
        let run_dir = config.run_dir();
        let threads = match config.train.threads {
            0 => crate::backend::compute_threads(&device),
            n => n,
        };
        let shards = match config.train.shards {
            0 => threads,
            n => n,
        };
        // More threads than shards would only idle.
        let parallel = threads.min(shards);
        // Shards copy the model (`micro_step`): its lazy parameters must exist before.
        weights::initialize(&model);
        Self {
            optimizer: AdamW::new(config.optim.adamw),
            state: TrainState {
                step: 0,
                epoch: 0,
                epoch_cursor: 0,
                seed: config.seed,
                best_val_loss: None,
                val_loss: None,
            },
            shards,
            pool: (parallel > 1).then(|| {
                std::sync::Arc::new(
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(parallel)
                        .build()
                        .expect("a thread pool for the training shards"),
                )
            }),
            features: (config.train.feature_cache_bytes > 0)
                .then(|| std::sync::Arc::new(FrameFeatures::new(config.train.feature_cache_bytes))),
            config,
            model,
            device,
            run_dir,
        }
    }

    /// The model built from `config` on the autodiff device, seeded from `config.seed`.
    /// Burn's RNG is process-global: the init is reproducible as long as nothing else in the
    /// process draws from it at the same time (one training per process, as `vista-train`).
    pub fn init_model(config: &TrainConfig, device: &Device) -> Vista {
        device.seed(mix64(config.seed ^ 0x1417));
        config.model.init(&device.clone().autodiff())
    }

    /// The model of a fresh run whose encoder starts from `init_encoder` (a Hugging Face folder
    /// or Hub id). The folder's `config.json` decides the encoder's shape and function, so the
    /// run's `model.encoder` must describe it: with [`EncoderConfigPolicy::Adopt`] it is
    /// replaced by the folder's (the changed fields are returned), with `Refuse` any difference
    /// is an error listing every field. Checked here, before any training: the image size
    /// against the folder's patch size, a strict load of its weights, and one forward pass.
    pub fn init_model_from_encoder(
        config: &mut TrainConfig,
        source: &str,
        policy: EncoderConfigPolicy,
        device: &Device,
    ) -> anyhow::Result<(Vista, Vec<FieldDiff>)> {
        let src = WeightSource::parse(source);
        let (folder, st_path) = read_config(&src)?;
        let diffs = diff_fields(&config.model.encoder, &folder, "model.encoder");
        if !diffs.is_empty() && policy == EncoderConfigPolicy::Refuse {
            anyhow::bail!(
                "the run's model.encoder differs from {source}'s config.json (drop \
                 --refuse-encoder-mismatch to adopt the folder's):\n{}",
                diffs
                    .iter()
                    .map(|d| format!("  {}: run {}, folder {}", d.field, d.left, d.right))
                    .collect::<Vec<_>>()
                    .join("\n")
            );
        }
        config.model.encoder = folder;
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("with the encoder of {source}: {e}"))?;
        let mut model = Self::init_model(config, device);
        model.encoder = load_weights(model.encoder, &st_path)?;
        if config.init_goal_fusion {
            model = load_goal_fusion(model, &st_path.with_file_name(GOAL_FUSION_FILE))?;
        }
        smoke_forward(&model, config)
            .map_err(|e| anyhow::anyhow!("with the encoder of {source}: {e}"))?;
        Ok((model, diffs))
    }

    /// Continues from a checkpoint (a `step-*` folder or a run folder's `latest`), refusing a
    /// config that differs from the checkpoint's in anything but [`RESUME_FREE_FIELDS`].
    pub fn resume(config: TrainConfig, from: &Path, device: Device) -> anyhow::Result<Self> {
        Ok(Self::resume_with(config, from, device, false)?.0)
    }

    /// [`Self::resume`]; `allow_changes` accepts changed training fields (batch size, epochs,
    /// seed, data, …), returned as notes. The model is always rebuilt from the checkpoint's own
    /// config, and a config whose model differs is refused either way: only the checkpoint's
    /// config rebuilds the module that produced its weights. The one exception is an encoder
    /// adopted from `init_encoder` (the same source in both configs), which the checkpoint holds.
    pub fn resume_with(
        mut config: TrainConfig,
        from: &Path,
        device: Device,
        allow_changes: bool,
    ) -> anyhow::Result<(Self, Vec<String>)> {
        let ckpt = checkpoint::load(from)?;
        let stored_text = ckpt.model_meta.get(META_TRAIN_CONFIG).ok_or_else(|| {
            anyhow::anyhow!(
                "{}: no `{META_TRAIN_CONFIG}` metadata (not a training checkpoint)",
                from.display()
            )
        })?;
        let stored: TrainConfig = toml::from_str(stored_text)
            .map_err(|e| anyhow::anyhow!("{}: {META_TRAIN_CONFIG}: {e}", from.display()))?;
        let mut notes = vec![];
        let adopted = stored.init_encoder.is_some() && stored.init_encoder == config.init_encoder;
        if adopted {
            let enc = diff_fields(
                &stored.model.encoder,
                &config.model.encoder,
                "model.encoder",
            );
            if !enc.is_empty() {
                notes.push(format!(
                    "model.encoder as adopted from {} at the start of the run: {}",
                    stored.init_encoder.as_deref().unwrap_or_default(),
                    enc.iter()
                        .map(|d| format!("{} = {}", d.field, d.left))
                        .collect::<Vec<_>>()
                        .join(", ")
                ));
                config.model.encoder = stored.model.encoder.clone();
            }
        }
        let diffs: Vec<_> = diff_fields(&stored, &config, "")
            .into_iter()
            .filter(|d| !RESUME_FREE_FIELDS.contains(&d.field.as_str()))
            .collect();
        let (model, other): (Vec<_>, Vec<_>) = diffs
            .into_iter()
            .partition(|d| d.field.starts_with("model."));
        let list = |v: &[FieldDiff]| {
            v.iter()
                .map(|d| format!("  {}: checkpoint {}, now {}", d.field, d.left, d.right))
                .collect::<Vec<_>>()
                .join("\n")
        };
        if !model.is_empty() {
            anyhow::bail!(
                "{}: the config's model differs from the checkpoint's, which alone rebuilds its \
                 weights:\n{}",
                from.display(),
                list(&model)
            );
        }
        if !other.is_empty() {
            if !allow_changes {
                anyhow::bail!(
                    "{}: the config differs from the checkpoint's (pass --allow-config-change to \
                     resume anyway):\n{}",
                    from.display(),
                    list(&other)
                );
            }
            notes.extend(other.iter().map(|d| format!("changed on resume: {d}")));
        }
        let model = weights::load(
            config.model.init(&device.clone().autodiff()),
            &ckpt.model,
            true,
            &from.display().to_string(),
        )?;
        let mut t = Self::new(config, model, device.clone());
        t.optimizer
            .load_state(ckpt.state.step, &ckpt.optimizer, &device.clone().autodiff())
            .map_err(anyhow::Error::msg)?;
        t.state = ckpt.state;
        Ok((t, notes))
    }

    /// The feature cache's counters (None without `train.feature_cache_bytes`).
    pub fn feature_stats(&self) -> Option<(FeatureStats, usize)> {
        self.features.as_ref().map(|f| (f.stats(), f.bytes()))
    }

    /// With the feature cache: the rule telling the loader which images it need not load
    /// ([`Loader::skip_known_frames`]).
    pub fn known_frames(&self) -> Option<crate::data::loader::KnownFrames> {
        let f = self.features.clone()?;
        Some(std::sync::Arc::new(move |p: &Path, flip| {
            f.contains(p, flip)
        }))
    }

    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    /// With `model.goal_mask_prob`: 1 for the rows whose goal is masked this step, 0 for the
    /// rest, drawn per (seed, step, the sample's position in its epoch), so the same rows are
    /// masked whatever the shards, threads or a resume.
    fn goal_masked_rows(&self, batch: &Batch) -> Option<Vec<f32>> {
        let p = self.config.model.goal_mask_prob;
        (p > 0.0).then(|| {
            let (seed, step) = (self.config.seed, self.state.step);
            batch
                .positions
                .iter()
                .map(|&pos| {
                    let mut rng = SplitMix64::derive(seed, &[0x6_0A15, step, pos as u64]);
                    (rng.uniform(0.0, 1.0) < p) as u8 as f32
                })
                .collect()
        })
    }

    /// The encoder layers (from the bottom) that do not train, with its embeddings: None
    /// unless `optim.freeze_encoder`, then all but `optim.train_last_encoder_layers`. The
    /// encoder's depth means the whole encoder, its final norm included.
    pub fn frozen_encoder_layers(&self) -> Option<usize> {
        let o = &self.config.optim;
        let depth = self.model.encoder.layer.len();
        o.freeze_encoder
            .then(|| depth.saturating_sub(o.train_last_encoder_layers))
    }

    fn lr_pair(&self, step: u64, steps_per_epoch: u64) -> (f64, f64) {
        let o = &self.config.optim;
        let total = self.config.train.epochs * steps_per_epoch;
        let warmup = (o.schedule.warmup_epochs * steps_per_epoch as f64).round() as u64;
        let lr = lr_at(&o.schedule, o.lr, step, warmup, total);
        let enc = lr_at(&o.schedule, o.lr * o.encoder_lr_mult, step, warmup, total);
        (lr, enc)
    }

    /// Clips the accumulated gradients (element-wise if configured, then by global norm over
    /// the trained parameters only) and applies one AdamW step. A NaN or infinite norm stops the
    /// run before the update: `coef < 1` is false for NaN, so it would otherwise be applied.
    /// Returns (norm before clipping, lr, encoder lr).
    pub fn apply_gradients(
        &mut self,
        mut grads: GradMap,
        steps_per_epoch: u64,
    ) -> Result<(f64, f64, f64), TrainError> {
        let o = &self.config.optim;
        let (frozen, depth) = (self.frozen_encoder_layers(), self.model.encoder.layer.len());
        // `optim.freeze_goal_fusion` keeps what `init_goal_fusion` loads.
        let fusion_frozen = o.freeze_goal_fusion;
        let trained = move |name: &str| {
            encoder_param_trained(name, frozen, depth)
                && !(fusion_frozen && is_goal_fusion_tensor(name))
        };
        grads.retain(|name, _| trained(name));
        if let Some(v) = o.clip_grad_value {
            clip_value(&mut grads, v);
        }
        let grad_norm = global_norm(&grads);
        if !grad_norm.is_finite() {
            return Err(TrainError::NonFinite {
                what: "gradient norm",
                step: self.state.step,
                epoch: self.state.epoch,
                value: grad_norm,
            });
        }
        if o.clip_grad_norm > 0.0 {
            clip_to_norm(&mut grads, grad_norm, o.clip_grad_norm);
        }
        let (lr, enc_lr) = self.lr_pair(self.state.step, steps_per_epoch);
        let lr_for = move |name: &str| {
            if name.starts_with("encoder.") {
                trained(name).then_some(enc_lr)
            } else {
                Some(lr)
            }
        };
        self.model = self.optimizer.step(self.model.clone(), &grads, &lr_for);
        self.state.step += 1;
        Ok((grad_norm, lr, enc_lr))
    }

    /// One micro-batch's forward and backward; returns its losses and gradients. A frozen
    /// encoder runs outside the autodiff graph, so no backward pass goes through it.
    ///
    /// On a CPU the rows are split into `train.shards` shards run on `train.threads` threads
    /// (data parallel: each shard's forward and backward on a thread of its own, losses and
    /// gradients summed in row order), because Burn's
    /// CPU ops each run on one thread ([`crate::model::vista::sharded`]). Rows are independent
    /// and the sum's order is fixed, so the result does not depend on timing, except for
    /// dropout: its masks come from Burn's one device RNG, which the shards then draw from in
    /// whatever order they run.
    pub fn micro_step(&self, batch: &Batch, micro: usize) -> anyhow::Result<(LossOutput, GradMap)> {
        let step = self.state.step;
        let seed = self.config.seed;
        // Dropout draws from Burn's device RNG: seed it per (step, micro-batch).
        self.device.seed(mix64(
            seed ^ mix64(step.wrapping_mul(0x9E37) ^ micro as u64),
        ));
        let mut rng = SplitMix64::derive(seed, &[0x0_2095, step, micro as u64]);
        let scale = Dinov3::draw_rope_scale(self.config.model.encoder.pos_embed_rescale, &mut rng);
        let weighted;
        let batch = match self.config.loss.turn_weight {
            a if a > 0.0 => {
                weighted = turn_weighted(batch, a)?;
                &weighted
            }
            _ => batch,
        };
        let n = batch.len();
        let ranges = crate::model::vista::row_shards(n, self.shards);
        if ranges.len() == 1 {
            return self.shard_step(&self.model, batch, scale, (1.0, 1.0));
        }
        // Each shard's share of the batch's loss: the distance term is a mean over rows, the
        // action term a masked sum over the whole batch's (mask count + 0.01 n) (`vista_loss`),
        // so the shards' weighted losses and gradients add up to the whole batch's.
        let mask = host_values(batch.action_mask.clone(), "action mask")?;
        let denom = |r: &std::ops::Range<usize>| {
            mask[r.clone()].iter().map(|&m| m as f64).sum::<f64>() + 0.01 * r.len() as f64
        };
        let whole = denom(&(0..n));
        let run = |r: std::ops::Range<usize>| {
            let w = (denom(&r) / whole, r.len() as f64 / n as f64);
            let part = batch.rows(r);
            // A model of its own: fresh autodiff leaves over the same weights, so the
            // shards' graphs never meet.
            let model = self.model.valid().train();
            self.shard_step(&model, &part, scale, w)
        };
        // Collected in row order whichever thread ran a shard, so the sums below are too.
        let parts: Vec<anyhow::Result<(LossOutput, GradMap)>> = match &self.pool {
            Some(pool) => {
                use rayon::prelude::*;
                pool.install(|| ranges.into_par_iter().map(run).collect())
            }
            None => ranges.into_iter().map(run).collect(),
        };
        let mut grads = GradMap::new();
        let mut loss: Option<LossOutput> = None;
        for part in parts {
            let (l, g) = part?;
            accumulate(&mut grads, g);
            loss = Some(match loss {
                None => l,
                Some(a) => a.sum(l),
            });
        }
        Ok((loss.expect("at least one shard"), grads))
    }

    /// Forward and backward of `model` (the trainer's, or a shard's copy) on `batch`.
    fn shard_step(
        &self,
        model: &Vista,
        batch: &Batch,
        scale: f64,
        weights: (f64, f64),
    ) -> anyhow::Result<(LossOutput, GradMap)> {
        let history = self
            .config
            .model
            .use_action_history
            .then(|| batch.history.clone());
        let frozen = self.frozen_encoder_layers();
        let b = batch.len();
        let (mut tokens, grid) = match &self.features {
            Some(features) => {
                // The cache exists only with a frozen encoder (`TrainConfig::validate`).
                let f = anyhow::Context::context(
                    frozen,
                    "the feature cache needs optim.freeze_encoder",
                )?;
                let (mut cached, enc_grid) = features.tokens(model, batch, f)?;
                // With the pixel scan the stored frames end in their profiles' tokens.
                let profile = model.pixel_fusion.is_some().then(|| {
                    let [m, t, c] = cached.dims();
                    let p = pixel_scan::tokens_for(c);
                    let profile =
                        pixel_scan::profile_of(cached.clone().slice([0..m, t - p..t, 0..c]));
                    cached = cached.clone().slice([0..m, 0..t - p, 0..c]);
                    profile
                });
                let patches = if f < model.encoder.layer.len() {
                    model
                        .encoder
                        .forward_from(cached, enc_grid, 1.0, f)
                        .patch_tokens()
                } else {
                    cached
                };
                let mut frames = model.project(patches, enc_grid);
                if let Some(profile) = profile {
                    let d = frames.tokens.dims()[2];
                    frames.tokens =
                        Tensor::cat(vec![frames.tokens, pixel_scan::to_tokens(profile, d)], 1);
                }
                let k = batch.obs.dims()[1];
                let [_, t, d] = frames.tokens.dims();
                (frames.tokens.reshape([b, k + 1, t, d]), frames.grid)
            }
            None => model.encode_samples(batch.obs.clone(), batch.goal.clone(), scale, frozen),
        };
        let goal_shown = match self.goal_masked_rows(batch) {
            Some(masked) => {
                let masked = Tensor::<1>::from_data(
                    burn::tensor::TensorData::new(masked, [b]),
                    &batch.goal.device(),
                );
                tokens = model.mask_goals(tokens, masked.clone())?;
                Some(masked.ones_like() - masked)
            }
            None => None,
        };
        let out = model.decode(tokens, grid, history);
        let labels = Labels {
            action: batch.action.clone(),
            distance: batch.distance.clone(),
            mask: batch.action_mask.clone(),
            goal_position: Some(batch.goal_position.clone()),
            goal_shown,
        };
        let mut loss = vista_loss(&out, &labels, &self.config.loss);
        if weights != (1.0, 1.0) {
            loss = loss.weighted(&self.config.loss, weights);
        }
        let g = loss.total.backward();
        Ok((loss, grads_by_name(model, &g)))
    }

    /// Trains until `train.epochs` (or `max_steps`), checkpointing at epoch ends and every
    /// `checkpoint_every_steps`. `eval` is called at epoch ends with the model in eval mode.
    pub fn fit(
        &mut self,
        source: &dyn BatchSource,
        mut eval: impl FnMut(&Vista, &TrainState) -> anyhow::Result<Vec<EvalMetrics>>,
        progress: &mut dyn Progress,
    ) -> Result<(), TrainError> {
        let tcfg = self.config.train.clone();
        let epoch_len = source.epoch_len();
        if epoch_len == 0 {
            return Err(anyhow::anyhow!("the training set is empty").into());
        }
        let steps_per_epoch = epoch_len.div_ceil(tcfg.batch_size) as u64;
        let total = tcfg
            .max_steps
            .unwrap_or(u64::MAX)
            .min(tcfg.epochs * steps_per_epoch);
        std::fs::create_dir_all(&self.run_dir).map_err(anyhow::Error::from)?;
        self.truncate_metrics()?;
        progress.start(total, self.state.step);
        let accum = tcfg.batch_size / tcfg.micro_batch_size;
        while self.state.epoch < tcfg.epochs && self.state.step < total {
            let epoch = self.state.epoch;
            let mut iter = source.batches(
                epoch,
                self.state.epoch_cursor as usize,
                tcfg.micro_batch_size,
            );
            let mut exhausted = false;
            while !exhausted && self.state.step < total {
                let started = Instant::now();
                let mut micro = Vec::new();
                for _ in 0..accum {
                    match iter.next() {
                        Some(b) => micro.push(b?),
                        None => {
                            exhausted = true;
                            break;
                        }
                    }
                }
                if micro.is_empty() {
                    break;
                }
                let n: usize = micro.iter().map(Batch::len).sum();
                let mut grads = GradMap::new();
                let mut sums = [0.0f64; 6];
                let mut labelled = 0usize;
                for (i, b) in micro.iter().enumerate() {
                    labelled += mask_count(&b.action_mask);
                    let (loss, g) = self.micro_step(b, i)?;
                    let w = b.len() as f64 / n as f64;
                    let mut g = g;
                    scale(&mut g, w);
                    accumulate(&mut grads, g);
                    for (s, t) in sums.iter_mut().zip([
                        &loss.total,
                        &loss.action,
                        &loss.distance,
                        &loss.cos_sim,
                        &loss.multi_cos_sim,
                        &loss.goal,
                    ]) {
                        *s += w * scalar(t);
                    }
                }
                if !sums[0].is_finite() {
                    return Err(TrainError::NonFinite {
                        what: "loss",
                        step: self.state.step,
                        epoch,
                        value: sums[0],
                    });
                }
                let (grad_norm, lr, enc_lr) = self.apply_gradients(grads, steps_per_epoch)?;
                let freeze = self
                    .frozen_encoder_layers()
                    .is_some_and(|f| f >= self.model.encoder.layer.len());
                // Resume at the end of the last batch's span: it also covers samples the loader
                // dropped (corrupt images), which a count of yielded samples would not.
                self.state.epoch_cursor = micro.last().map_or(0, |b| b.span.end) as u64;
                let m = StepMetrics {
                    step: self.state.step,
                    epoch,
                    loss: sums[0],
                    action_loss: (labelled > 0).then_some(sums[1]),
                    distance_loss: sums[2],
                    cos_sim: (labelled > 0).then_some(sums[3]),
                    multi_cos_sim: (labelled > 0).then_some(sums[4]),
                    action_samples: labelled,
                    goal_loss: self.config.model.goal_head.then_some(sums[5]),
                    lr,
                    encoder_lr: if freeze { 0.0 } else { enc_lr },
                    grad_norm,
                    samples_per_s: n as f64 / started.elapsed().as_secs_f64(),
                };
                self.append_metrics(&serde_json::to_value(&m).map_err(anyhow::Error::from)?)?;
                progress.step(&m);
                if tcfg
                    .checkpoint_every_steps
                    .is_some_and(|k| k > 0 && self.state.step.is_multiple_of(k))
                {
                    self.save()?;
                }
            }
            if exhausted || self.state.epoch_cursor as usize >= epoch_len {
                self.state.epoch += 1;
                self.state.epoch_cursor = 0;
                let results = if tcfg.eval {
                    eval(&self.model, &self.state)?
                } else {
                    vec![]
                };
                if !results.is_empty() {
                    let n: usize = results.iter().map(|r| r.samples).sum();
                    let val = results
                        .iter()
                        .map(|r| r.loss * r.samples as f64)
                        .sum::<f64>()
                        / n.max(1) as f64;
                    self.state.val_loss = Some(val);
                    for r in &results {
                        let mut v = serde_json::to_value(r).map_err(anyhow::Error::from)?;
                        v["kind"] = "eval".into();
                        self.append_metrics(&v)?;
                        progress.eval(r);
                    }
                }
                // The best value goes into the state before it is saved, so a resumed run
                // compares against it rather than against the one before.
                let improved = self
                    .state
                    .val_loss
                    .is_some_and(|v| self.state.best_val_loss.is_none_or(|b| v < b));
                if improved {
                    self.state.best_val_loss = self.state.val_loss;
                }
                let dir = self.save()?;
                if improved {
                    checkpoint::mark_best(&self.run_dir, &dir).map_err(anyhow::Error::from)?;
                }
            }
        }
        // A final checkpoint when the run stopped mid-epoch (max_steps).
        let latest_step = checkpoint::latest(&self.run_dir).and_then(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .and_then(checkpoint::step_of)
        });
        if latest_step != Some(self.state.step) {
            self.save()?;
        }
        progress.finish();
        Ok(())
    }

    /// Commits the current weights, optimizer moments and state as one checkpoint.
    pub fn save(&self) -> anyhow::Result<PathBuf> {
        let (model, mut meta) = self.model.valid().to_safetensors_parts(&self.config.model);
        meta.insert(META_TRAIN_CONFIG.into(), toml::to_string(&self.config)?);
        meta.insert(
            crate::model::vista::META_CROP_ASPECT.into(),
            serde_json::to_string(&self.config.data.loader.crop_aspect)?,
        );
        let ckpt = Checkpoint {
            model,
            model_meta: meta,
            optimizer: self.optimizer.state_tensors(),
            state: self.state.clone(),
        };
        Ok(checkpoint::commit(
            &self.run_dir,
            &ckpt,
            self.config.train.keep_last,
        )?)
    }

    fn metrics_path(&self) -> PathBuf {
        self.run_dir.join("metrics.jsonl")
    }

    fn append_metrics(&self, v: &serde_json::Value) -> anyhow::Result<()> {
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.metrics_path())?;
        writeln!(f, "{v}")?;
        Ok(())
    }

    /// On resume, drops the lines a killed run wrote after its last checkpoint, so
    /// `metrics.jsonl` reads as one uninterrupted run.
    fn truncate_metrics(&self) -> anyhow::Result<()> {
        let p = self.metrics_path();
        let Ok(text) = std::fs::read_to_string(&p) else {
            return Ok(());
        };
        let keep: Vec<&str> = text
            .lines()
            .filter(|l| {
                serde_json::from_str::<serde_json::Value>(l)
                    .ok()
                    .and_then(|v| v["step"].as_u64())
                    .is_some_and(|s| s <= self.state.step)
            })
            .collect();
        let mut out = keep.join("\n");
        if !out.is_empty() {
            out.push('\n');
        }
        weights::write_atomic(&p, out.as_bytes())?;
        Ok(())
    }
}

/// What `--init-encoder` does when the folder's `config.json` differs from `model.encoder`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncoderConfigPolicy {
    /// Take the folder's config (the default: the weights define the encoder).
    Adopt,
    /// Stop with the list of differing fields.
    Refuse,
}

/// One eval-mode forward pass on a zero batch of the configured shape, so a model that cannot
/// run fails at start-up rather than at the first batch.
pub fn smoke_forward(model: &Vista, config: &TrainConfig) -> anyhow::Result<()> {
    let m = model.valid();
    let device = m.decoder.temporal_embedding.weight.val().device();
    let c = &config.model;
    let [h, w] = c.image_size;
    let obs = Tensor::<5>::zeros([1, c.context, 3, h, w], &device);
    let goal = Tensor::<4>::zeros([1, 3, h, w], &device);
    let history = c
        .use_action_history
        .then(|| Tensor::<3>::zeros([1, c.context - 1, 4], &device));
    let out = m.forward(obs, goal, history, 1.0);
    let rows = out.to_rows().map_err(anyhow::Error::msg)?;
    let finite = rows
        .iter()
        .all(|(d, w)| d.is_finite() && w.iter().flatten().all(|v| v.is_finite()));
    anyhow::ensure!(
        finite,
        "a forward pass on a zero batch gives non-finite outputs"
    );
    Ok(())
}

/// The tensor without its autodiff wrapper (batches may come on the training device).
fn plain<const D: usize>(t: Tensor<D>) -> Tensor<D> {
    if t.is_autodiff() {
        t.inner()
    } else {
        t
    }
}

/// Evaluates `model` (eval mode, no autodiff graph) on batches; losses averaged per sample.
pub fn evaluate(
    model: &Vista,
    config: &TrainConfig,
    dataset: &str,
    batches: impl Iterator<Item = anyhow::Result<Batch>>,
    step: u64,
    epoch: u64,
) -> anyhow::Result<EvalMetrics> {
    let model = model.valid();
    // Squared errors whatever `loss.action_norm` trains with, so runs compare on one figure.
    let eval_loss = LossConfig {
        action_norm: ActionNorm::L2,
        ..config.loss
    };
    // [total, distance] per sample; [action, cos] summed over labelled samples only.
    let (mut total, mut distance, mut action, mut cos, mut goal) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut n, mut labelled) = (0usize, 0usize);
    for b in batches {
        let b = b?;
        let history = config
            .model
            .use_action_history
            .then(|| plain(b.history.clone()));
        let out = model.forward(plain(b.obs.clone()), plain(b.goal.clone()), history, 1.0);
        let labels = Labels {
            action: plain(b.action.clone()),
            distance: plain(b.distance.clone()),
            mask: plain(b.action_mask.clone()),
            goal_position: Some(plain(b.goal_position.clone())),
            goal_shown: None,
        };
        let l = vista_loss(&out, &labels, &eval_loss);
        let w = b.len() as f64;
        let m = mask_count(&b.action_mask) as f64;
        total += w * scalar(&l.total);
        distance += w * scalar(&l.distance);
        goal += w * scalar(&l.goal);
        // The batch value is Σ_masked / B / (m / B + 0.01): undo the authors' batch scaling,
        // so the dataset figure is a plain mean over labelled samples.
        action += scalar(&l.action) * (m + 0.01 * w);
        cos += scalar(&l.cos_sim) * (m + 0.01 * w);
        n += b.len();
        labelled += m as usize;
    }
    let d = n.max(1) as f64;
    let per_label = |v: f64| (labelled > 0).then(|| v / labelled as f64);
    Ok(EvalMetrics {
        step,
        epoch,
        dataset: dataset.to_string(),
        samples: n,
        loss: total / d,
        action_loss: per_label(action),
        distance_loss: distance / d,
        cos_sim: per_label(cos),
        action_samples: labelled,
        goal_loss: config.model.goal_head.then_some(goal / d),
    })
}

/// `batch` with its action mask replaced by [`crate::train::loss::turn_weights`]: the shards'
/// shares and the loss's (mask mean + 0.01) denominator then both use the weighted mask.
fn turn_weighted(batch: &Batch, alpha: f64) -> anyhow::Result<Batch> {
    let mask = host_values(batch.action_mask.clone(), "action mask")?;
    let [b, l, _] = batch.action.dims();
    let action = host_values(batch.action.clone().reshape([b * l * 4]), "action labels")?;
    let w = crate::train::loss::turn_weights(&mask, &action, l, alpha);
    let mut out = batch.clone();
    out.action_mask = Tensor::from_data(TensorData::new(w, [b]), &batch.action_mask.device());
    Ok(out)
}

/// A batch tensor's values on the host, as f32.
fn host_values(t: Tensor<1>, what: &str) -> anyhow::Result<Vec<f32>> {
    t.to_data()
        .try_into_vec_as::<f32>()
        .map_err(|e| anyhow::anyhow!("reading the {what}: {e:?}"))
}

/// Samples whose action label counts (mask values are 0 or 1).
fn mask_count(mask: &Tensor<1>) -> usize {
    let v = plain(mask.clone()).sum().into_scalar::<f32>();
    v.round().max(0.0) as usize
}

/// `model` with its projector and goal fusion loaded (strictly) from `path`, a pair head's
/// [`GOAL_FUSION_FILE`].
fn load_goal_fusion(mut model: Vista, path: &Path) -> anyhow::Result<Vista> {
    use anyhow::Context;
    let (tensors, _) = weights::read_safetensors(path)
        .with_context(|| format!("init_goal_fusion: reading {}", path.display()))?;
    let part = |prefix: &str| -> std::collections::BTreeMap<String, weights::HostTensor> {
        tensors
            .iter()
            .filter_map(|(k, v)| k.strip_prefix(prefix).map(|r| (r.to_string(), v.clone())))
            .collect()
    };
    let source = path.display().to_string();
    model.projector = weights::load(model.projector, &part("projector."), true, &source)
        .with_context(|| format!("init_goal_fusion: projector from {source}"))?;
    let fusion = model
        .goal_fusion
        .take()
        .context("init_goal_fusion needs model.goal_fusion = true")?;
    model.goal_fusion = Some(
        weights::load(fusion, &part("goal_fusion."), true, &source)
            .with_context(|| format!("init_goal_fusion: goal_fusion from {source}"))?,
    );
    Ok(model)
}
