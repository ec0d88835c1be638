//! Memorization diagnostic: trains a small VISTA on one fixed set of samples, over and over,
//! with the trainer's own loss, gradient clipping and AdamW, and reports whether the distance
//! (and the waypoints) can be fitted at all.
//!
//! `RAYON_NUM_THREADS=2 cargo run --release --example overfit -- --samples 64 --steps 200 --constant-lr`
//!
//! With the sim config's model and the default loss this memorizes 64 samples on 2 CPU cores in
//! about 8 min (distance MSE 179 → 0.04 by step 180, action loss 5.1 → 0.006), after a plateau
//! of ~60 steps at "predict the mean" (MSE ≈ label variance, predictions' std ≈ 1–2). Without
//! `--constant-lr` the cosine schedule spans `--steps`: a short run decays before it leaves the
//! plateau.
//!
//! The data are the demo world (generated into `datasets/synth` when missing); the model is
//! the `[model]` of `configs/sim_vista.toml` (or `--model-config`). Besides the losses it
//! prints the spread of the predicted distances against that of the labels, how much the
//! predicted distance moves when only the goal image is swapped, how similar the pooled tokens
//! of different images are, and the distance loss's gradient norm per parameter group.

use std::collections::BTreeMap;
use std::path::PathBuf;

use burn::module::Module;
use burn::tensor::Tensor;
use clap::Parser;
use vista::data::loader::{Batch, Loader};
use vista::data::{DataConfig, SampleIndex, Split};
use vista::model::vista::Vista;
use vista::train::config::TrainConfig;
use vista::train::loss::{vista_loss, Labels};
use vista::train::optim::{accumulate, grads_by_name, scale, GradMap};
use vista::train::trainer::Trainer;

#[derive(Parser)]
#[command(about = "Overfit VISTA on a fixed set of samples (a memorization test)")]
struct Args {
    /// Data and loader settings (its data root is generated when missing).
    #[arg(long, default_value = "configs/demo.toml")]
    config: PathBuf,
    /// The `[model]` (and dropout) of this config replaces the data config's.
    #[arg(long, default_value = "configs/sim_vista.toml")]
    model_config: PathBuf,
    /// Fixed samples, drawn once (batches of `--batch`).
    #[arg(long, default_value_t = 64)]
    samples: usize,
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Optimizer steps (each over all the fixed samples).
    #[arg(long, default_value_t = 300)]
    steps: u64,
    #[arg(long)]
    lr: Option<f64>,
    /// Loss weights (default: the config's).
    #[arg(long)]
    lambda: Option<f64>,
    #[arg(long)]
    mu: Option<f64>,
    /// Global gradient-norm clip (default: the config's; 0 disables it).
    #[arg(long)]
    clip: Option<f64>,
    /// Warmup steps (linear from the schedule's warmup_lr_init).
    #[arg(long, default_value_t = 10)]
    warmup: u64,
    #[arg(long)]
    freeze_encoder: bool,
    /// Keep the learning rate at `lr` after the warmup (no cosine decay).
    #[arg(long)]
    constant_lr: bool,
    #[arg(long, default_value_t = 20)]
    log_every: u64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

fn plain<const D: usize>(t: Tensor<D>) -> Tensor<D> {
    if t.is_autodiff() {
        t.inner()
    } else {
        t
    }
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    plain(t).to_data().try_into_vec_as::<f32>().unwrap()
}

fn mean_std(v: &[f32]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = v.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

/// Mean off-diagonal cosine similarity of the rows of `[N, d]`.
fn mean_cosine(x: Tensor<2>) -> f64 {
    let [n, _] = x.dims();
    let norm = x.clone().square().sum_dim(1).sqrt().clamp_min(1e-12);
    let u = x / norm;
    let g = host(u.clone().matmul(u.transpose()));
    let mut s = 0.0;
    for i in 0..n {
        for j in 0..n {
            if i != j {
                s += g[i * n + j] as f64;
            }
        }
    }
    s / (n * (n - 1)).max(1) as f64
}

/// Eval-mode predictions on a batch, optionally with the goals rolled by one within the batch.
fn predict(model: &Vista, cfg: &TrainConfig, b: &Batch, roll_goals: bool) -> Vec<f32> {
    let m = model.valid();
    let goal = plain(b.goal.clone());
    let goal = if roll_goals {
        let n = goal.dims()[0];
        let idx: Vec<i64> = (0..n as i64).map(|i| (i + 1) % n as i64).collect();
        let idx = Tensor::<1, burn::tensor::Int>::from_data(idx.as_slice(), &goal.device());
        goal.select(0, idx)
    } else {
        goal
    };
    let history = cfg
        .model
        .use_action_history
        .then(|| plain(b.history.clone()));
    host(m.forward(plain(b.obs.clone()), goal, history, 1.0).distance)
}

fn diagnostics(label: &str, trainer: &Trainer, batches: &[Batch]) {
    let cfg = &trainer.config;
    let m = trainer.model.valid();
    let b = &batches[0];
    // Pooled features of the goal images: encoder patch tokens and projector tokens.
    let goal = plain(b.goal.clone());
    let enc = m.encoder.forward_with(goal.clone(), 1.0, None);
    let patches = enc.patch_tokens();
    let [n, _, c] = patches.dims();
    let enc_cos = mean_cosine(patches.clone().mean_dim(1).reshape([n, c]));
    let enc_cos_centered = {
        let pooled = patches.mean_dim(1).reshape([n, c]);
        let mu = pooled.clone().mean_dim(0);
        mean_cosine(pooled - mu)
    };
    let frames = m.encode_frames(goal, 1.0);
    let [_, _, d] = frames.tokens.dims();
    let proj_cos = mean_cosine(frames.tokens.mean_dim(1).reshape([n, d]));
    let pixel_cos = {
        let g = plain(b.goal.clone());
        let [n, ch, h, w] = g.dims();
        mean_cosine(g.reshape([n, ch * h * w]))
    };
    // The predicted distance with only the goal image changed.
    let p = predict(&trainer.model, cfg, b, false);
    let q = predict(&trainer.model, cfg, b, true);
    let swap = p
        .iter()
        .zip(&q)
        .map(|(a, b)| (a - b).abs() as f64)
        .sum::<f64>()
        / p.len() as f64;
    let (_, pstd) = mean_std(&p);
    println!(
        "[{label}] cos(pooled): pixels {pixel_cos:.4}, encoder {enc_cos:.4} (centered {enc_cos_centered:.4}), projector {proj_cos:.4}; \
         mean |Δdist| when only the goal is swapped {swap:.4} (pred std {pstd:.4})"
    );
    // Gradient norms of the distance term and of the action term, per parameter group.
    let history = cfg.model.use_action_history.then(|| b.history.clone());
    let norms = |which: &str| -> BTreeMap<String, f64> {
        let out = trainer
            .model
            .forward(b.obs.clone(), b.goal.clone(), history.clone(), 1.0);
        let labels = Labels {
            action: b.action.clone(),
            distance: b.distance.clone(),
            mask: b.action_mask.clone(),
            goal_position: None,
            goal_shown: None,
        };
        let l = vista_loss(&out, &labels, &cfg.loss);
        let w = cfg.loss.mu * (1.0 - cfg.loss.lambda);
        let t = if which == "distance" {
            l.distance * w
        } else {
            l.action * cfg.loss.lambda
        };
        let g = grads_by_name(&trainer.model, &t.backward());
        let mut by: BTreeMap<String, f64> = BTreeMap::new();
        for (k, v) in g {
            let group = k.split('.').next().unwrap_or("").to_string();
            *by.entry(group).or_default() += host(v.square().sum())[0] as f64;
        }
        by.into_iter().map(|(k, v)| (k, v.sqrt())).collect()
    };
    for which in ["distance", "action"] {
        let s: Vec<String> = norms(which)
            .iter()
            .map(|(k, v)| format!("{k} {v:.2e}"))
            .collect();
        println!(
            "[{label}] ‖∇ weighted {which} loss‖ by group: {}",
            s.join(", ")
        );
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let mut cfg = TrainConfig::from_file(&args.config)?;
    let model_cfg = TrainConfig::from_file(&args.model_config)?;
    cfg.model = model_cfg.model;
    cfg.data.loader.image_size = cfg.model.image_size;
    cfg.seed = args.seed;
    if let Some(lr) = args.lr {
        cfg.optim.lr = lr;
    }
    if let Some(l) = args.lambda {
        cfg.loss.lambda = l;
    }
    if let Some(m) = args.mu {
        cfg.loss.mu = m;
    }
    if let Some(c) = args.clip {
        cfg.optim.clip_grad_norm = c;
    }
    cfg.optim.freeze_encoder = args.freeze_encoder;
    if args.constant_lr {
        cfg.optim.schedule.min_lr = cfg.optim.lr;
    }
    // One "epoch" per step: the schedule spans `steps`, warmup `warmup` steps.
    cfg.train.epochs = args.steps;
    cfg.optim.schedule.warmup_epochs = args.warmup as f64;
    cfg.train.batch_size = args.samples;
    cfg.train.micro_batch_size = args.batch;
    cfg.validate().map_err(anyhow::Error::msg)?;

    let root = cfg.data.root.clone();
    let data_path = cfg.data_config_path();
    if !data_path.exists() {
        let preset = cfg
            .data
            .synth_preset
            .clone()
            .unwrap_or_else(|| "demo".into());
        println!(
            "generating the synthetic world ({preset}) into {}",
            root.display()
        );
        let preset = <vista::data::synth::Preset as clap::ValueEnum>::from_str(&preset, true)
            .map_err(|e| anyhow::anyhow!("synth preset: {e}"))?;
        vista::data::synth::run(&vista::data::synth::SynthArgs::new(&root, preset))?;
    }
    let device = cfg.backend.device().map_err(anyhow::Error::msg)?;
    let data = DataConfig::from_file(&data_path)?;
    let (index, _) = SampleIndex::build(&root, &data, &cfg.data.sample, Split::Train)?;
    let loader = Loader::new(
        index,
        &data,
        cfg.data.loader.clone(),
        cfg.seed,
        device.clone().autodiff(),
    )?;
    let batches: Vec<Batch> = loader
        .batches(0, 0, args.batch)
        .take(args.samples.div_ceil(args.batch))
        .collect::<anyhow::Result<_>>()?;
    let n: usize = batches.iter().map(Batch::len).sum();
    let labels: Vec<f32> = batches
        .iter()
        .flat_map(|b| host(b.distance.clone()))
        .collect();
    let (lm, ls) = mean_std(&labels);
    let masked: f32 = batches
        .iter()
        .flat_map(|b| host(b.action_mask.clone()))
        .sum();
    println!(
        "{n} fixed samples in {} batches; distance labels mean {lm:.3} std {ls:.3} (min {:.2}, max {:.2}); {masked} with an action label",
        batches.len(),
        labels.iter().cloned().fold(f32::INFINITY, f32::min),
        labels.iter().cloned().fold(f32::NEG_INFINITY, f32::max),
    );
    println!(
        "lr {}, encoder x{}, λ {}, μ {}, clip {}, freeze encoder {}",
        cfg.optim.lr,
        cfg.optim.encoder_lr_mult,
        cfg.loss.lambda,
        cfg.loss.mu,
        cfg.optim.clip_grad_norm,
        cfg.optim.freeze_encoder
    );

    let model = Trainer::init_model(&cfg, &device);
    let mut trainer = Trainer::new(cfg, model, device);
    diagnostics("init", &trainer, &batches);
    let started = std::time::Instant::now();
    for step in 0..args.steps {
        let mut grads = GradMap::new();
        let (mut dist, mut act) = (0.0f64, 0.0f64);
        let mut preds = Vec::new();
        for (i, b) in batches.iter().enumerate() {
            let (loss, g) = trainer.micro_step(b, i)?;
            let w = b.len() as f64 / n as f64;
            let mut g = g;
            scale(&mut g, w);
            accumulate(&mut grads, g);
            dist += w * host(loss.distance)[0] as f64;
            act += w * host(loss.action)[0] as f64;
            if step % args.log_every == 0 || step + 1 == args.steps {
                preds.extend(predict(&trainer.model, &trainer.config, b, false));
            }
        }
        let (norm, lr, _) = trainer.apply_gradients(grads, 1)?;
        if !preds.is_empty() {
            let (pm, ps) = mean_std(&preds);
            println!(
                "step {step:4}: distance MSE {dist:8.4}  action loss {act:.4}  pred mean {pm:6.3} std {ps:6.3} (labels {lm:.3} ± {ls:.3})  grad norm {norm:.3}  lr {lr:.2e}  {:.0}s",
                started.elapsed().as_secs_f64()
            );
        }
    }
    diagnostics("end", &trainer, &batches);
    Ok(())
}
