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
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::checkpoint::{self, Checkpoint, TrainState, META_TRAIN_CONFIG};
use super::config::TrainConfig;
use super::loss::{vista_loss, Labels, LossOutput};
use super::optim::{accumulate, clip_global_norm, grads_by_name, scale, AdamW, GradMap};
use super::schedule::lr_at;
use crate::data::loader::{Batch, Loader};
use crate::model::dinov3::Dinov3;
use crate::model::vista::Vista;
use crate::model::weights;
use crate::rng::{mix64, SplitMix64};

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
    pub action_loss: f64,
    pub distance_loss: f64,
    pub cos_sim: f64,
    pub multi_cos_sim: f64,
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
    pub action_loss: f64,
    pub distance_loss: f64,
    pub cos_sim: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(
        "non-finite loss ({loss}) at step {step} (epoch {epoch}); stopped without saving — \
         the last good checkpoint is kept"
    )]
    NonFinite { step: u64, epoch: u64, loss: f64 },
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
}

impl Trainer {
    /// A fresh run: model initialized from the seed (and the pretrained encoder if configured
    /// by the caller through `model`), empty optimizer.
    pub fn new(config: TrainConfig, model: Vista, device: Device) -> Self {
        let run_dir = config.run_dir();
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

    /// Continues from a checkpoint (a `step-*` folder or a run folder's `latest`).
    pub fn resume(config: TrainConfig, from: &Path, device: Device) -> anyhow::Result<Self> {
        let ckpt = checkpoint::load(from)?;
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
        Ok(t)
    }

    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    fn lr_pair(&self, step: u64, steps_per_epoch: u64) -> (f64, f64) {
        let o = &self.config.optim;
        let total = self.config.train.epochs * steps_per_epoch;
        let warmup = (o.schedule.warmup_epochs * steps_per_epoch as f64).round() as u64;
        let lr = lr_at(&o.schedule, o.lr, step, warmup, total);
        let enc = lr_at(&o.schedule, o.lr * o.encoder_lr_mult, step, warmup, total);
        (lr, enc)
    }

    /// One micro-batch's forward and backward; returns its losses and gradients.
    fn micro_step(&self, batch: &Batch, micro: usize) -> (LossOutput, GradMap) {
        let step = self.state.step;
        let seed = self.config.seed;
        // Dropout draws from Burn's device RNG: seed it per (step, micro-batch).
        self.device.seed(mix64(
            seed ^ mix64(step.wrapping_mul(0x9E37) ^ micro as u64),
        ));
        let mut rng = SplitMix64::derive(seed, &[0x0_2095, step, micro as u64]);
        let scale = Dinov3::draw_rope_scale(self.config.model.encoder.pos_embed_rescale, &mut rng);
        let history = self
            .config
            .model
            .use_action_history
            .then(|| batch.history.clone());
        let out = self
            .model
            .forward(batch.obs.clone(), batch.goal.clone(), history, scale);
        let labels = Labels {
            action: batch.action.clone(),
            distance: batch.distance.clone(),
            mask: batch.action_mask.clone(),
        };
        let loss = vista_loss(&out, &labels, &self.config.loss);
        let g = loss.total.backward();
        (loss, grads_by_name(&self.model, &g))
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
                let mut sums = [0.0f64; 5];
                for (i, b) in micro.iter().enumerate() {
                    let (loss, g) = self.micro_step(b, i);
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
                    ]) {
                        *s += w * scalar(t);
                    }
                }
                if !sums[0].is_finite() {
                    return Err(TrainError::NonFinite {
                        step: self.state.step,
                        epoch,
                        loss: sums[0],
                    });
                }
                let grad_norm = if self.config.optim.clip_grad_norm > 0.0 {
                    clip_global_norm(&mut grads, self.config.optim.clip_grad_norm)
                } else {
                    super::optim::global_norm(&grads)
                };
                let (lr, enc_lr) = self.lr_pair(self.state.step, steps_per_epoch);
                let freeze = self.config.optim.freeze_encoder;
                let lr_for = move |name: &str| {
                    if name.starts_with("encoder.") {
                        (!freeze).then_some(enc_lr)
                    } else {
                        Some(lr)
                    }
                };
                self.model = self.optimizer.step(self.model.clone(), &grads, &lr_for);
                self.state.step += 1;
                // Resume at the end of the last batch's span: it also covers samples the loader
                // dropped (corrupt images), which a count of yielded samples would not.
                self.state.epoch_cursor = micro.last().map_or(0, |b| b.span.end) as u64;
                let m = StepMetrics {
                    step: self.state.step,
                    epoch,
                    loss: sums[0],
                    action_loss: sums[1],
                    distance_loss: sums[2],
                    cos_sim: sums[3],
                    multi_cos_sim: sums[4],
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
                let dir = self.save()?;
                if let Some(v) = self.state.val_loss {
                    if self.state.best_val_loss.is_none_or(|b| v < b) {
                        self.state.best_val_loss = Some(v);
                        checkpoint::mark_best(&self.run_dir, &dir).map_err(anyhow::Error::from)?;
                    }
                }
            }
        }
        // A final checkpoint when the run stopped mid-epoch (max_steps).
        if checkpoint::latest(&self.run_dir)
            .is_none_or(|p| !p.ends_with(format!("step-{:06}", self.state.step)))
        {
            self.save()?;
        }
        progress.finish();
        Ok(())
    }

    /// Commits the current weights, optimizer moments and state as one checkpoint.
    pub fn save(&self) -> anyhow::Result<PathBuf> {
        let (model, mut meta) = self.model.valid().to_safetensors_parts(&self.config.model);
        meta.insert(META_TRAIN_CONFIG.into(), toml::to_string(&self.config)?);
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
    let mut sums = [0.0f64; 4];
    let mut n = 0usize;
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
        };
        let l = vista_loss(&out, &labels, &config.loss);
        let w = b.len() as f64;
        for (s, t) in sums
            .iter_mut()
            .zip([&l.total, &l.action, &l.distance, &l.cos_sim])
        {
            *s += w * scalar(t);
        }
        n += b.len();
    }
    let d = n.max(1) as f64;
    Ok(EvalMetrics {
        step,
        epoch,
        dataset: dataset.to_string(),
        samples: n,
        loss: sums[0] / d,
        action_loss: sums[1] / d,
        distance_loss: sums[2] / d,
        cos_sim: sums[3] / d,
    })
}
