//! The training configuration (`configs/*.toml`): every field has the paper's default and is
//! documented in `configs/README.md`; unknown fields are rejected with their name.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::loss::LossConfig;
use super::optim::AdamWConfig;
use super::schedule::ScheduleConfig;
use crate::backend::Backend;
use crate::data::loader::LoaderConfig;
use crate::data::SampleConfig;
use crate::model::vista::VistaConfig;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Name of the run folder under `train.out_dir`.
    pub run_name: String,
    /// The one seed every random draw derives from (data order, augmentation, RoPE jitter,
    /// dropout, initialization).
    pub seed: u64,
    pub backend: Backend,
    /// Initialize the encoder from a Hugging Face folder or Hub id (else random).
    pub init_encoder: Option<String>,
    /// Also start the projector and goal fusion from that folder's `goal_fusion.safetensors`,
    /// which the view-pair pretext of `vista-sim pretrain-encoder --pair-weight` writes: the
    /// comparison of two views it trained (`train::view_pairs`). Needs `init_encoder` and
    /// `model.goal_fusion`.
    pub init_goal_fusion: bool,
    pub data: DataSection,
    pub model: VistaConfig,
    pub optim: OptimSection,
    pub loss: LossConfig,
    pub train: LoopSection,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DataSection {
    /// Data root holding the dataset folders and `data_splits/`.
    pub root: PathBuf,
    /// Data config; default `<root>/data_config.toml`.
    pub config: Option<PathBuf>,
    /// Generate the synthetic world (this preset) into `root` when it holds no data config.
    pub synth_preset: Option<String>,
    /// The synthetic camera's horizontal field of view in degrees, overriding the preset's
    /// (90°). It is part of the training config saved in every checkpoint, which is how
    /// `vista-sim` renders the camera the model was trained on.
    pub synth_hfov_deg: Option<f64>,
    /// The steering disturbance (rad/s) of the synthetic route worlds' recovery drives
    /// (`sim::drive::DriveParams::steer_noise`, `vista-data synth --steer-noise`); `None` is
    /// the preset's (none). A root records it (`drives.toml`) and a config asking for another
    /// is refused, as with the camera.
    pub synth_steer_noise: Option<f64>,
    pub sample: SampleConfig,
    pub loader: LoaderConfig,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OptimSection {
    /// Base learning rate of the decoder, projector, history MLP and heads.
    pub lr: f64,
    /// The encoder's learning rate as a multiple of `lr` (paper: 0.1).
    pub encoder_lr_mult: f64,
    /// Do not train the encoder at all.
    pub freeze_encoder: bool,
    /// With `freeze_encoder`: train the encoder's last N layers and its final norm after all
    /// (at the encoder's learning rate). The frozen layers below run outside the autodiff
    /// graph, and the feature cache keeps the tokens entering the trained ones, so a frozen
    /// backbone's speed is kept while the features can still adapt to the task.
    pub train_last_encoder_layers: usize,
    /// Do not train the projector and goal fusion. With `init_goal_fusion` the run keeps the
    /// view comparison as its pretext trained it, so behaviour cloning cannot train it over;
    /// the decoder and heads still learn to read it.
    pub freeze_goal_fusion: bool,
    /// Global gradient-norm clipping (`clip_grad_norm_`, the paper's "max gradient norm 1.0");
    /// 0 disables it.
    pub clip_grad_norm: f64,
    /// Element-wise clamping of every gradient into ±value, as the authors' train.py does
    /// (with `clip_grad_norm = 0` this reproduces them); applied before the norm clipping.
    pub clip_grad_value: Option<f64>,
    pub adamw: AdamWConfig,
    pub schedule: ScheduleConfig,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopSection {
    /// Samples per optimizer step (the paper: 192).
    pub batch_size: usize,
    /// Samples per forward/backward; `batch_size` must be a multiple. Gradients of the
    /// micro-batches are accumulated, so a small GPU can reach the paper's batch.
    pub micro_batch_size: usize,
    pub epochs: u64,
    /// Stop after this many optimizer steps (the schedule still spans `epochs`).
    pub max_steps: Option<u64>,
    /// Checkpoint every N steps besides every epoch end.
    pub checkpoint_every_steps: Option<u64>,
    /// Committed checkpoints kept (plus the best).
    pub keep_last: usize,
    /// Evaluate on every dataset's test split at each epoch end.
    pub eval: bool,
    /// Cap on test samples per dataset per evaluation.
    pub eval_max_samples: Option<usize>,
    pub out_dir: PathBuf,
    /// Print a plain progress line every N steps when stdout is not a terminal.
    pub log_every: u64,
    /// With `optim.freeze_encoder`: keep each frame's encoder tokens, up to this many bytes,
    /// so a frame is encoded once per run instead of once per sample (`train::features`).
    /// 0 = off. Needs no photometric augmentation (flip is fine).
    pub feature_cache_bytes: usize,
    /// Threads a micro-batch's rows are split over on a CPU (data parallel within the step;
    /// see `Trainer::micro_step`). 0 = [`crate::backend::compute_threads`] (every core, or
    /// `VISTA_THREADS`); 1 = one thread, which also makes dropout reproducible.
    pub threads: usize,
    /// Row shards per micro-batch, run on `threads` threads; 0 = one per thread. The shards'
    /// sums are exact in real numbers but not in floats, so the trained weights depend on the
    /// shard count: fixing it makes a run give the same weights on any number of cores.
    pub shards: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            run_name: "vista".into(),
            seed: 0,
            backend: Backend::Flex,
            init_encoder: None,
            init_goal_fusion: false,
            data: DataSection::default(),
            model: VistaConfig::default(),
            optim: OptimSection::default(),
            loss: LossConfig::default(),
            train: LoopSection::default(),
        }
    }
}

impl Default for DataSection {
    fn default() -> Self {
        Self {
            root: PathBuf::from("datasets/gnm"),
            config: None,
            synth_preset: None,
            synth_hfov_deg: None,
            synth_steer_noise: None,
            sample: SampleConfig::default(),
            loader: LoaderConfig::default(),
        }
    }
}

impl Default for OptimSection {
    fn default() -> Self {
        Self {
            lr: 3e-4,
            encoder_lr_mult: 0.1,
            freeze_encoder: false,
            train_last_encoder_layers: 0,
            freeze_goal_fusion: false,
            clip_grad_norm: 1.0,
            clip_grad_value: None,
            adamw: AdamWConfig::default(),
            schedule: ScheduleConfig::default(),
        }
    }
}

impl Default for LoopSection {
    fn default() -> Self {
        Self {
            batch_size: 192,
            micro_batch_size: 192,
            epochs: 10,
            max_steps: None,
            checkpoint_every_steps: None,
            keep_last: 3,
            eval: true,
            eval_max_samples: None,
            out_dir: PathBuf::from("checkpoints"),
            log_every: 1,
            feature_cache_bytes: 0,
            threads: 0,
            shards: 0,
        }
    }
}

impl TrainConfig {
    /// Parses a TOML file; errors name the file and the offending field.
    pub fn from_file(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        let cfg: Self =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        cfg.validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), String> {
        self.model.validate()?;
        if self.init_goal_fusion && (self.init_encoder.is_none() || !self.model.goal_fusion) {
            return Err(
                "init_goal_fusion needs init_encoder (the folder holding goal_fusion.safetensors) \
                 and model.goal_fusion = true"
                    .into(),
            );
        }
        if self.optim.freeze_goal_fusion && !self.model.goal_fusion {
            return Err("optim.freeze_goal_fusion needs model.goal_fusion = true".into());
        }
        if let Some(h) = self.data.synth_hfov_deg {
            if !(h.is_finite() && (5.0..170.0).contains(&h)) {
                return Err(format!(
                    "data.synth_hfov_deg must be in [5, 170) degrees, got {h}"
                ));
            }
        }
        if let Some(n) = self.data.synth_steer_noise {
            if !(n.is_finite() && (0.0..=2.0).contains(&n)) {
                return Err(format!(
                    "data.synth_steer_noise must be in [0, 2] rad/s, got {n}"
                ));
            }
        }
        let t = &self.train;
        if t.micro_batch_size == 0 || t.batch_size == 0 {
            return Err("train.batch_size and train.micro_batch_size must be ≥ 1".into());
        }
        if !t.batch_size.is_multiple_of(t.micro_batch_size) {
            return Err(format!(
                "train.batch_size {} must be a multiple of train.micro_batch_size {}",
                t.batch_size, t.micro_batch_size
            ));
        }
        if self
            .optim
            .clip_grad_value
            .is_some_and(|v| !v.is_finite() || v <= 0.0)
        {
            return Err("optim.clip_grad_value must be > 0 (or absent)".into());
        }
        let tw = self.loss.turn_weight;
        if !(tw.is_finite() && tw >= 0.0) {
            return Err(format!(
                "loss.turn_weight must be a finite number ≥ 0, got {tw}"
            ));
        }
        let gw = self.loss.goal_weight;
        if !(gw.is_finite() && gw >= 0.0) {
            return Err(format!(
                "loss.goal_weight must be a finite number ≥ 0, got {gw}"
            ));
        }
        if gw > 0.0 && !self.model.goal_head {
            return Err(format!(
                "loss.goal_weight = {gw} needs model.goal_head = true (the head it trains)"
            ));
        }
        if self.model.context != self.data.sample.context
            || self.model.horizon != self.data.sample.horizon
        {
            return Err(format!(
                "model.context/horizon ({}, {}) must equal data.sample.context/horizon ({}, {})",
                self.model.context,
                self.model.horizon,
                self.data.sample.context,
                self.data.sample.horizon
            ));
        }
        let last = self.optim.train_last_encoder_layers;
        if last > 0 {
            if !self.optim.freeze_encoder {
                return Err(
                    "optim.train_last_encoder_layers needs optim.freeze_encoder = true: \
                     without it every encoder layer trains"
                        .into(),
                );
            }
            let depth = self.model.encoder.num_hidden_layers;
            if last > depth {
                return Err(format!(
                    "optim.train_last_encoder_layers = {last} exceeds the encoder's \
                     {depth} layers (model.encoder.num_hidden_layers)"
                ));
            }
        }
        if t.feature_cache_bytes > 0 {
            let a = &self.data.loader.augment;
            if !self.optim.freeze_encoder {
                return Err(
                    "train.feature_cache_bytes needs optim.freeze_encoder = true: a \
                            trained encoder's features change every step"
                        .into(),
                );
            }
            for (on, name) in [
                (a.color_jitter.enabled, "color_jitter"),
                (a.blur.enabled, "blur"),
                (a.coarse_dropout.enabled, "coarse_dropout"),
            ] {
                if on {
                    return Err(format!(
                        "train.feature_cache_bytes needs data.loader.augment.{name}.enabled = \
                         false: it changes a frame's pixels per sample"
                    ));
                }
            }
        }
        if self.data.loader.image_size != self.model.image_size {
            return Err(format!(
                "data.loader.image_size {:?} must equal model.image_size {:?}",
                self.data.loader.image_size, self.model.image_size
            ));
        }
        Ok(())
    }

    pub fn run_dir(&self) -> PathBuf {
        self.train.out_dir.join(&self.run_name)
    }

    pub fn data_config_path(&self) -> PathBuf {
        self.data
            .config
            .clone()
            .unwrap_or_else(|| self.data.root.join(crate::data::DEFAULT_CONFIG_NAME))
    }
}

/// One field that differs between two configs: its dotted name and both values (TOML-ish text).
#[derive(Debug, Clone, PartialEq)]
pub struct FieldDiff {
    pub field: String,
    pub left: String,
    pub right: String,
}

impl std::fmt::Display for FieldDiff {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {} → {}", self.field, self.left, self.right)
    }
}

/// Every leaf field whose value differs between `a` and `b` (both serialized through serde),
/// by dotted name, in field order. `prefix` names the root (e.g. "model.encoder").
pub fn diff_fields<T: Serialize>(a: &T, b: &T, prefix: &str) -> Vec<FieldDiff> {
    fn walk(a: &serde_json::Value, b: &serde_json::Value, name: &str, out: &mut Vec<FieldDiff>) {
        use serde_json::Value;
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                // Both sides' keys once each, in sorted order (serde_json's map order).
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                for k in keys {
                    let sub = if name.is_empty() {
                        k.clone()
                    } else {
                        format!("{name}.{k}")
                    };
                    let null = Value::Null;
                    walk(
                        x.get(k).unwrap_or(&null),
                        y.get(k).unwrap_or(&null),
                        &sub,
                        out,
                    );
                }
            }
            _ if a != b => out.push(FieldDiff {
                field: name.to_string(),
                left: show(a),
                right: show(b),
            }),
            _ => {}
        }
    }
    fn show(v: &serde_json::Value) -> String {
        match v {
            serde_json::Value::Null => "(unset)".into(),
            other => other.to_string(),
        }
    }
    let (Ok(a), Ok(b)) = (serde_json::to_value(a), serde_json::to_value(b)) else {
        return vec![];
    };
    let mut out = vec![];
    walk(&a, &b, prefix, &mut out);
    out
}

/// Fields a resumed run may change freely: where it runs, how much it logs and keeps, and when
/// it stops. Everything else shapes the optimization and must match the checkpoint.
pub const RESUME_FREE_FIELDS: &[&str] = &[
    "backend",
    "train.max_steps",
    "train.log_every",
    "train.out_dir",
    "train.keep_last",
    "train.checkpoint_every_steps",
    "train.eval",
    "train.eval_max_samples",
    "data.loader.workers",
    "data.loader.prefetch_batches",
    "data.loader.cache_bytes",
    "train.feature_cache_bytes",
    "train.threads",
    "train.shards",
];
