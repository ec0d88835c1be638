//! Encoder pretraining on the simulated world: the stand-in for DINOv3's pretrained weights,
//! which cannot be downloaded on these machines.
//!
//! The paper needs an encoder whose features already tell the geometry of a view apart (its
//! "DINOv3 Tokenization" paragraph); a small encoder trained from scratch inside VISTA's
//! 30-minute budget never got there (the distance head sat at the label variance). So the
//! encoder is first taught what a frame shows: from each rendered view of a *training* world
//! it regresses the log depth of the wall seen by each of `columns` image columns, through one
//! linear layer on its patch tokens. The depth comes from the ray caster, so this is a
//! privileged pretext task the deployed model never needs; only the encoder is kept, written
//! in the Hugging Face layout that `vista-train --init-encoder` (or `model.init_encoder`)
//! loads, exactly as it would load DINOv3.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;
use serde::Serialize;

use super::optim::{clip_to_norm, global_norm, grads_by_name, AdamW, AdamWConfig};
use super::schedule::{lr_at, ScheduleConfig};
use crate::data::augment::{color_jitter, flip_horizontal, Jitter};
use crate::data::config::ImageKind;
use crate::data::frames::{frame_from_image, FrameSpec};
use crate::model::dinov3::{Dinov3, Dinov3Config};
use crate::model::pretrained::save_dinov3;
use crate::preprocess::normalize;
use crate::rng::{mix64, SplitMix64};
use crate::sim::render::column_depths;
use crate::sim::{render, Camera, Pose, World};

/// What to pretrain and how long.
#[derive(Debug, Clone, Serialize)]
pub struct PretrainConfig {
    pub encoder: Dinov3Config,
    /// Model input (H, W), as the VISTA config's `model.image_size`.
    pub image_size: [usize; 2],
    /// Width/height crop before resizing, as the loader's `crop_aspect`.
    pub crop_aspect: Option<f64>,
    /// Rendered views in the pool; the last `val_images` are held out.
    pub images: usize,
    pub val_images: usize,
    pub steps: u64,
    pub batch: usize,
    pub lr: f64,
    pub warmup_steps: u64,
    /// Depth labels per view (evenly spaced image columns).
    pub columns: usize,
    pub seed: u64,
}

/// The encoder and its pretext head.
#[derive(Module, Debug)]
pub struct DepthProbe {
    pub encoder: Dinov3,
    pub head: Linear,
}

impl DepthProbe {
    /// `[B, 3, H, W]` normalized pixels → `[B, columns]` log depths.
    pub fn forward(&self, pixels: Tensor<4>) -> Tensor<2> {
        let p = self.encoder.forward(pixels).patch_tokens();
        let [b, n, c] = p.dims();
        self.head.forward(p.reshape([b, n * c]))
    }
}

/// Rendered views as the loader would give them (u8 of the [0, 1] frame) and their labels.
pub struct Pool {
    pixels: Vec<u8>,
    depths: Vec<f32>,
    len: usize,
    size: [usize; 2],
    columns: usize,
}

/// Nearest and farthest depth labelled (m): closer walls fill the view, farther ones are fog.
const DEPTH_RANGE: (f64, f64) = (0.1, 12.0);
/// Clearance of a sampled pose (m): the robot radius of the benchmark.
const MIN_CLEARANCE: f64 = 0.2;

/// A pose a robot could be at: near the recorded route (off it by up to a few decimetres and
/// turned, as a deployed robot drifts) when the world has one, else anywhere free.
fn sample_pose(world: &World, route: Option<&[Pose]>, rng: &mut SplitMix64) -> Pose {
    let (nx, ny) = world.grid_size();
    let (wx, wy) = (nx as f64 * world.cell(), ny as f64 * world.cell());
    for _ in 0..200 {
        let pose = match route {
            Some(r) if !r.is_empty() && rng.next_f64() < 0.8 => {
                let p = r[rng.below(r.len() as u64) as usize];
                let off = 0.2 * rng.normal();
                Pose {
                    x: p.x - off * p.yaw.sin(),
                    y: p.y + off * p.yaw.cos(),
                    yaw: p.yaw + 0.5 * rng.normal(),
                }
            }
            _ => Pose {
                x: rng.uniform(0.0, wx),
                y: rng.uniform(0.0, wy),
                yaw: rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
            },
        };
        if world.clearance(pose.x, pose.y, 1.0) >= MIN_CLEARANCE {
            return pose;
        }
    }
    // Every world has free space near its route; this only guards a degenerate world.
    route.and_then(|r| r.first().copied()).unwrap_or(Pose {
        x: wx / 2.0,
        y: wy / 2.0,
        yaw: 0.0,
    })
}

impl Pool {
    /// Renders `cfg.images` views of `worlds` (each with its route, if any) with `cam`,
    /// through the same JPEG round trip (quality `jpeg_quality`) and crop/resize the datasets' frames take.
    pub fn render(
        worlds: &[(World, Option<Vec<Pose>>)],
        cam: &Camera,
        jpeg_quality: u8,
        cfg: &PretrainConfig,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(!worlds.is_empty(), "pretrain: no worlds to render");
        let spec = FrameSpec {
            size: cfg.image_size,
            crop_aspect: cfg.crop_aspect,
        };
        let views: Vec<(Vec<u8>, Vec<f32>)> = (0..cfg.images)
            .into_par_iter()
            .map(|i| {
                let mut rng = SplitMix64::derive(cfg.seed, &[0x9e7, i as u64]);
                let (world, route) = &worlds[rng.below(worlds.len() as u64) as usize];
                let pose = sample_pose(world, route.as_deref(), &mut rng);
                let img = render(world, pose, cam);
                let mut jpeg = Vec::new();
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, jpeg_quality)
                    .encode_image(&img)
                    .context("pretrain: JPEG encoding")?;
                let decoded = image::load_from_memory(&jpeg).context("pretrain: JPEG decoding")?;
                let frame = frame_from_image(
                    &decoded,
                    ImageKind::Rgb,
                    &spec,
                    Path::new("<pretrain view>"),
                )?;
                let px = frame
                    .iter()
                    .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                    .collect();
                let d = column_depths(world, pose, cam, cfg.columns)
                    .into_iter()
                    .map(|d| d.clamp(DEPTH_RANGE.0, DEPTH_RANGE.1).ln() as f32)
                    .collect();
                Ok((px, d))
            })
            .collect::<anyhow::Result<_>>()?;
        let mut pool = Pool {
            pixels: Vec::with_capacity(views.len() * 3 * cfg.image_size[0] * cfg.image_size[1]),
            depths: Vec::with_capacity(views.len() * cfg.columns),
            len: views.len(),
            size: cfg.image_size,
            columns: cfg.columns,
        };
        for (px, d) in views {
            pool.pixels.extend_from_slice(&px);
            pool.depths.extend_from_slice(&d);
        }
        Ok(pool)
    }

    /// Views `idx` as a normalized batch and its labels; `aug` (a seed) draws a horizontal flip
    /// (which mirrors the labels) and a colour jitter per view, as training augments frames.
    fn batch(&self, idx: &[usize], aug: Option<u64>, device: &Device) -> (Tensor<4>, Tensor<2>) {
        let [h, w] = self.size;
        let n = 3 * h * w;
        let mut px = Vec::with_capacity(idx.len() * n);
        let mut labels = Vec::with_capacity(idx.len() * self.columns);
        for (k, &i) in idx.iter().enumerate() {
            let mut img: Vec<f32> = self.pixels[i * n..(i + 1) * n]
                .iter()
                .map(|&v| v as f32 / 255.0)
                .collect();
            let mut d = self.depths[i * self.columns..(i + 1) * self.columns].to_vec();
            if let Some(seed) = aug {
                let mut r = SplitMix64::derive(seed, &[k as u64]);
                if r.next_f64() < 0.5 {
                    flip_horizontal(&mut img, w);
                    d.reverse();
                }
                let j = Jitter {
                    brightness: r.uniform(0.6, 1.4) as f32,
                    contrast: r.uniform(0.6, 1.4) as f32,
                    saturation: r.uniform(0.6, 1.4) as f32,
                    hue: (r.uniform(-0.15, 0.15) * std::f64::consts::TAU) as f32,
                };
                color_jitter(&mut img, &j);
            }
            normalize(&mut img);
            px.extend_from_slice(&img);
            labels.extend_from_slice(&d);
        }
        let b = idx.len();
        (
            Tensor::from_data(TensorData::new(px, [b, 3, h, w]), device),
            Tensor::from_data(TensorData::new(labels, [b, self.columns]), device),
        )
    }
}

/// How pretraining went, written next to the weights as `pretrain.json`.
#[derive(Debug, Clone, Serialize)]
pub struct PretrainReport {
    pub config: PretrainConfig,
    /// Held-out mean squared error of the log depths, first and last.
    pub val_mse_start: f64,
    pub val_mse_end: f64,
    /// The held-out labels' variance: the error of always predicting their mean.
    pub val_label_variance: f64,
    pub seconds: f64,
    pub render_seconds: f64,
}

fn mse(pred: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
    (pred - y).square().mean()
}

fn val_mse(model: &DepthProbe, pool: &Pool, val: &[usize], batch: usize, dev: &Device) -> f64 {
    let inner = model.valid();
    let mut sum = 0.0;
    for chunk in val.chunks(batch) {
        let (x, y) = pool.batch(chunk, None, dev);
        let l = mse(inner.forward(x), y).into_scalar::<f32>() as f64;
        sum += l * chunk.len() as f64;
    }
    sum / val.len().max(1) as f64
}

/// Pretrains a fresh encoder of `cfg.encoder` on `worlds`, calling `log` with
/// (step, train MSE, lr) every `log_every` steps and (step, held-out MSE) at the end.
pub fn pretrain(
    cfg: &PretrainConfig,
    worlds: &[(World, Option<Vec<Pose>>)],
    cam: &Camera,
    device: &Device,
    log: &mut dyn FnMut(&str),
) -> anyhow::Result<(Dinov3, PretrainReport)> {
    anyhow::ensure!(
        cfg.val_images > 0 && cfg.val_images < cfg.images && cfg.batch > 0 && cfg.columns > 0,
        "pretrain: need 0 < val_images < images, a batch and at least one column"
    );
    let start = Instant::now();
    let pool = Pool::render(worlds, cam, 90, cfg)?;
    let render_seconds = start.elapsed().as_secs_f64();
    log(&format!(
        "rendered {} views of {} training worlds in {render_seconds:.1} s",
        pool.len,
        worlds.len()
    ));
    let n_train = cfg.images - cfg.val_images;
    let val: Vec<usize> = (n_train..cfg.images).collect();
    let mean = {
        let c = cfg.columns;
        let v = &pool.depths[n_train * c..];
        v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64
    };
    let variance = {
        let v = &pool.depths[n_train * cfg.columns..];
        v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / v.len() as f64
    };
    device.seed(mix64(cfg.seed ^ 0x5e7));
    let ad = device.clone().autodiff();
    let [h, w] = cfg.image_size;
    let p = cfg.encoder.patch_size;
    let tokens = (h / p) * (w / p);
    let mut model = DepthProbe {
        encoder: cfg.encoder.init(&ad),
        head: LinearConfig::new(tokens * cfg.encoder.hidden_size, cfg.columns).init(&ad),
    };
    let val_mse_start = val_mse(&model, &pool, &val, cfg.batch, device);
    log(&format!(
        "held-out log-depth MSE {val_mse_start:.4} (label variance {variance:.4})"
    ));
    let mut opt = AdamW::new(AdamWConfig::default());
    let sched = ScheduleConfig {
        warmup_epochs: 0.0,
        warmup_lr_init: cfg.lr * 0.01,
        min_lr: cfg.lr * 0.01,
    };
    let mut rng = SplitMix64::derive(cfg.seed, &[0xba7c]);
    let mut running = None::<f64>;
    let log_every = (cfg.steps / 20).max(1);
    for step in 0..cfg.steps {
        let idx: Vec<usize> = (0..cfg.batch)
            .map(|_| rng.below(n_train as u64) as usize)
            .collect();
        let (x, y) = pool.batch(&idx, Some(rng.next_u64()), &ad);
        let loss = mse(model.forward(x), y);
        let l = loss.clone().into_scalar::<f32>() as f64;
        anyhow::ensure!(l.is_finite(), "pretrain: loss became {l} at step {step}");
        let mut grads = grads_by_name(&model, &loss.backward());
        let norm = global_norm(&grads);
        clip_to_norm(&mut grads, norm, 1.0);
        let lr = lr_at(&sched, cfg.lr, step, cfg.warmup_steps, cfg.steps);
        model = opt.step(model, &grads, &move |_: &str| Some(lr));
        running = Some(running.map_or(l, |r| 0.9 * r + 0.1 * l));
        if (step + 1) % log_every == 0 || step + 1 == cfg.steps {
            log(&format!(
                "step {}/{} log-depth MSE {:.4} lr {lr:.2e} {:.0} views/s",
                step + 1,
                cfg.steps,
                running.unwrap_or(l),
                ((step + 1) as usize * cfg.batch) as f64
                    / (start.elapsed().as_secs_f64() - render_seconds)
            ));
        }
    }
    let val_mse_end = val_mse(&model, &pool, &val, cfg.batch, device);
    log(&format!(
        "held-out log-depth MSE {val_mse_end:.4} (label variance {variance:.4})"
    ));
    let report = PretrainReport {
        config: cfg.clone(),
        val_mse_start,
        val_mse_end,
        val_label_variance: variance,
        seconds: start.elapsed().as_secs_f64(),
        render_seconds,
    };
    Ok((model.valid().encoder, report))
}

/// Writes the encoder as a Hugging Face folder (`config.json`, `model.safetensors`) and the
/// report as `pretrain.json`.
pub fn save(encoder: &Dinov3, report: &PretrainReport, dir: &Path) -> anyhow::Result<()> {
    save_dinov3(encoder, &report.config.encoder, dir)
        .with_context(|| format!("writing the encoder to {}", dir.display()))?;
    crate::model::weights::write_atomic(
        &dir.join("pretrain.json"),
        serde_json::to_string_pretty(report)?.as_bytes(),
    )
    .with_context(|| format!("writing {}", dir.join("pretrain.json").display()))?;
    Ok(())
}
