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
//!
//! Depth alone teaches features that may ignore colour: the colour jitter that makes them
//! robust also makes them blind to it. With `colour_weight > 0` a second linear head also
//! regresses each view's mean colour over a grid of cells ([`COLOUR_GRID`]), of the view as
//! augmented, so the tokens keep what a wall looks like where, as DINOv3's features do. It is
//! off by default: the VISTA trained on such an encoder drove worse in closed loop (README
//! "Closed-loop benchmark").
//!
//! With `pair_weight > 0` each item is a pair of views, and a head on both views' tokens also
//! regresses where the second camera stands and looks ([`super::view_pairs`]).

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
use super::view_pairs::{
    bearing_error_deg, mirror_labels, pair_labels, sample_partner, PairHead, GOAL_FUSION_FILE,
    PAIR_LABELS,
};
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
    /// Weight of the colour-layout loss against the depth loss; 0 = depth alone.
    #[serde(default)]
    pub colour_weight: f64,
    /// Weight of the view-pair loss; 0 = single views. With pairs, `images` counts pairs.
    #[serde(default)]
    pub pair_weight: f64,
    /// The pair head's VISTA width (`model.d_model`) and goal fusion's widest shift
    /// (`model.goal_fusion_max_shift`), so that its projector and goal fusion load into it.
    #[serde(default)]
    pub pair_d_model: usize,
    #[serde(default)]
    pub pair_max_shift: usize,
    pub seed: u64,
}

/// Cells (rows, columns) of the colour layout: one RGB mean per cell.
pub const COLOUR_GRID: (usize, usize) = (3, 12);
const COLOUR_LABELS: usize = 3 * COLOUR_GRID.0 * COLOUR_GRID.1;

/// The encoder and its pretext heads.
#[derive(Module, Debug)]
pub struct DepthProbe {
    pub encoder: Dinov3,
    pub head: Linear,
    pub colour: Option<Linear>,
    pub pair: Option<PairHead>,
}

/// What [`DepthProbe::forward`] predicts for a batch.
struct Predicted {
    depths: Tensor<2>,
    colours: Option<Tensor<2>>,
    /// For a batch of pairs (first views, then second views): `[B/2, PAIR_LABELS]`.
    pairs: Option<Tensor<2>>,
}

impl DepthProbe {
    /// `[B, 3, H, W]` normalized pixels → `[B, columns]` log depths, with a colour head the
    /// `[B, 3·rows·cols]` colour layout, and with a pair head the poses of rows `B/2..` seen
    /// from rows `..B/2`.
    fn forward(&self, pixels: Tensor<4>) -> Predicted {
        let out = self.encoder.forward(pixels);
        let (p, grid) = (out.patch_tokens(), out.grid);
        let [b, n, c] = p.dims();
        let pairs = self.pair.as_ref().map(|h| {
            let half = b / 2;
            h.forward(
                p.clone().narrow(0, 0, half),
                p.clone().narrow(0, half, half),
                grid,
            )
        });
        let flat = p.reshape([b, n * c]);
        let colours = self.colour.as_ref().map(|h| h.forward(flat.clone()));
        Predicted {
            depths: self.head.forward(flat),
            colours,
            pairs,
        }
    }
}

/// The mean of each channel of `img` (`[3, h, w]`, channel-major) over each of
/// [`COLOUR_GRID`]'s cells, channel by channel, cells row by row; cell edges at
/// `floor(i·h/rows)` and `floor(j·w/cols)`.
pub fn colour_layout(img: &[f32], h: usize, w: usize) -> Vec<f32> {
    let (rows, cols) = COLOUR_GRID;
    let mut out = Vec::with_capacity(COLOUR_LABELS);
    for ch in img.chunks(h * w).take(3) {
        for i in 0..rows {
            let (y0, y1) = (
                i * h / rows,
                ((i + 1) * h / rows).max(i * h / rows + 1).min(h),
            );
            for j in 0..cols {
                let (x0, x1) = (
                    j * w / cols,
                    ((j + 1) * w / cols).max(j * w / cols + 1).min(w),
                );
                let sum: f32 = (y0..y1)
                    .flat_map(|y| ch[y * w + x0..y * w + x1].iter())
                    .sum();
                out.push(sum / ((y1 - y0) * (x1 - x0)) as f32);
            }
        }
    }
    out
}

/// Rendered views as the loader would give them (u8 of the [0, 1] frame) and their labels.
pub struct Pool {
    /// Views in item order; with pairs, each item's first view then its second.
    pixels: Vec<u8>,
    depths: Vec<f32>,
    /// [`PAIR_LABELS`] per item, when items are pairs.
    pairs: Option<Vec<f32>>,
    /// Items (views, or pairs of views).
    len: usize,
    size: [usize; 2],
    columns: usize,
    /// Whether batches carry colour layouts (`colour_weight > 0`).
    colour: bool,
}

/// Nearest and farthest depth labelled (m): closer walls fill the view, farther ones are fog.
const DEPTH_RANGE: (f64, f64) = (0.1, 12.0);
/// Clearance of a sampled pose (m): the robot radius of the benchmark.
const MIN_CLEARANCE: f64 = 0.2;

/// A pose a robot could be at: near the recorded route (off it by up to a few decimetres and
/// turned, as a deployed robot drifts) when the world has one, else anywhere free; with the
/// index of the route pose it was drawn near.
fn sample_pose(
    world: &World,
    route: Option<&[Pose]>,
    rng: &mut SplitMix64,
) -> (Pose, Option<usize>) {
    let (nx, ny) = world.grid_size();
    let (wx, wy) = (nx as f64 * world.cell(), ny as f64 * world.cell());
    for _ in 0..200 {
        let (pose, along) = match route {
            Some(r) if !r.is_empty() && rng.next_f64() < 0.8 => {
                let i = rng.below(r.len() as u64) as usize;
                let p = r[i];
                let off = 0.2 * rng.normal();
                let pose = Pose {
                    yaw: p.yaw + 0.5 * rng.normal(),
                    ..p.beside(off)
                };
                (pose, Some(i))
            }
            _ => {
                let pose = Pose {
                    x: rng.uniform(0.0, wx),
                    y: rng.uniform(0.0, wy),
                    yaw: rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
                };
                (pose, None)
            }
        };
        if world.clearance(pose.x, pose.y, 1.0) >= MIN_CLEARANCE {
            return (pose, along);
        }
    }
    // Every world has free space near its route; this only guards a degenerate world.
    match route.and_then(|r| r.first().copied()) {
        Some(p) => (p, Some(0)),
        None => (
            Pose {
                x: wx / 2.0,
                y: wy / 2.0,
                yaw: 0.0,
            },
            None,
        ),
    }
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
        let pairs = cfg.pair_weight > 0.0;
        let view = |world: &World, pose: Pose| -> anyhow::Result<(Vec<u8>, Vec<f32>)> {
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
        };
        type Item = (Vec<(Vec<u8>, Vec<f32>)>, Option<[f32; PAIR_LABELS]>);
        // Poses drawn per item before a pool of pairs gives up.
        const DRAWS: usize = 50;
        let items: Vec<Item> = (0..cfg.images)
            .into_par_iter()
            .map(|i| {
                let mut rng = SplitMix64::derive(cfg.seed, &[0x9e7, i as u64]);
                for _ in 0..DRAWS {
                    let (world, route) = &worlds[rng.below(worlds.len() as u64) as usize];
                    let (pose, along) = sample_pose(world, route.as_deref(), &mut rng);
                    if !pairs {
                        return Ok((vec![view(world, pose)?], None));
                    }
                    let route = route.as_deref().zip(along);
                    // A pose boxed in by walls has no partner: draw another.
                    if let Some(b) = sample_partner(world, route, pose, MIN_CLEARANCE, &mut rng) {
                        let views = vec![view(world, pose)?, view(world, b)?];
                        return Ok((views, Some(pair_labels(pose, b))));
                    }
                }
                anyhow::bail!(
                    "pretrain: view pair {i}: no pose of {DRAWS} drawn had a partner in sight \
                     (worlds boxed in by walls?)"
                )
            })
            .collect::<anyhow::Result<_>>()?;
        let per_item = if pairs { 2 } else { 1 };
        let mut pool = Pool {
            pixels: Vec::with_capacity(
                items.len() * per_item * 3 * cfg.image_size[0] * cfg.image_size[1],
            ),
            depths: Vec::with_capacity(items.len() * per_item * cfg.columns),
            pairs: pairs.then(|| Vec::with_capacity(items.len() * PAIR_LABELS)),
            len: items.len(),
            size: cfg.image_size,
            columns: cfg.columns,
            colour: cfg.colour_weight > 0.0,
        };
        for (views, labels) in items {
            for (px, d) in views {
                pool.pixels.extend_from_slice(&px);
                pool.depths.extend_from_slice(&d);
            }
            if let (Some(all), Some(l)) = (pool.pairs.as_mut(), labels) {
                all.extend_from_slice(&l);
            }
        }
        Ok(pool)
    }

    /// Views per item.
    fn per_item(&self) -> usize {
        if self.pairs.is_some() {
            2
        } else {
            1
        }
    }

    /// View `i` as a [0, 1] frame `[3, H, W]`.
    fn view(&self, i: usize) -> Vec<f32> {
        let n = 3 * self.size[0] * self.size[1];
        self.pixels[i * n..(i + 1) * n]
            .iter()
            .map(|&v| v as f32 / 255.0)
            .collect()
    }

    /// Items `idx` as a normalized batch (with pairs: every item's first view, then every
    /// item's second view), its depth labels, when the pool has them its colour layouts (of
    /// the augmented views) and pair labels; `aug` (a seed) draws a horizontal flip (which
    /// mirrors the depths and the pair's pose) and a colour jitter per item, as training
    /// augments frames. Both views of a pair share them: one camera took both.
    fn batch(&self, idx: &[usize], aug: Option<u64>, device: &Device) -> Batch {
        let [h, w] = self.size;
        let per = self.per_item();
        let rows = idx.len() * per;
        let mut px = vec![Vec::new(); per];
        let mut labels = vec![Vec::new(); per];
        let mut colours = vec![Vec::new(); per];
        let mut pair_labels = Vec::with_capacity(idx.len() * PAIR_LABELS);
        for (k, &i) in idx.iter().enumerate() {
            let (flip, jitter) = match aug {
                Some(seed) => {
                    let mut r = SplitMix64::derive(seed, &[k as u64]);
                    let flip = r.next_f64() < 0.5;
                    let j = Jitter {
                        brightness: r.uniform(0.6, 1.4) as f32,
                        contrast: r.uniform(0.6, 1.4) as f32,
                        saturation: r.uniform(0.6, 1.4) as f32,
                        hue: (r.uniform(-0.15, 0.15) * std::f64::consts::TAU) as f32,
                    };
                    (flip, Some(j))
                }
                None => (false, None),
            };
            for v in 0..per {
                let at = i * per + v;
                let mut img = self.view(at);
                let mut d = self.depths[at * self.columns..(at + 1) * self.columns].to_vec();
                if flip {
                    flip_horizontal(&mut img, w);
                    d.reverse();
                }
                if let Some(j) = &jitter {
                    color_jitter(&mut img, j);
                }
                if self.colour {
                    colours[v].extend(colour_layout(&img, h, w));
                }
                normalize(&mut img);
                px[v].extend_from_slice(&img);
                labels[v].extend_from_slice(&d);
            }
            if let Some(all) = &self.pairs {
                let mut l = all[i * PAIR_LABELS..(i + 1) * PAIR_LABELS].to_vec();
                if flip {
                    mirror_labels(&mut l);
                }
                pair_labels.extend(l);
            }
        }
        Batch {
            pixels: Tensor::from_data(TensorData::new(px.concat(), [rows, 3, h, w]), device),
            depths: Tensor::from_data(
                TensorData::new(labels.concat(), [rows, self.columns]),
                device,
            ),
            colours: self.colour.then(|| {
                Tensor::from_data(
                    TensorData::new(colours.concat(), [rows, COLOUR_LABELS]),
                    device,
                )
            }),
            pairs: self.pairs.is_some().then(|| {
                Tensor::from_data(
                    TensorData::new(pair_labels, [idx.len(), PAIR_LABELS]),
                    device,
                )
            }),
        }
    }
}

/// One batch of [`Pool::batch`].
struct Batch {
    pixels: Tensor<4>,
    depths: Tensor<2>,
    colours: Option<Tensor<2>>,
    pairs: Option<Tensor<2>>,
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
    /// The same three for the colour layout, when it is pretrained.
    pub val_colour_mse_start: Option<f64>,
    pub val_colour_mse_end: Option<f64>,
    pub val_colour_label_variance: Option<f64>,
    /// The same three for the pair labels, and the held-out bearing error (degrees) first
    /// and last, when pairs are pretrained.
    #[serde(default)]
    pub val_pair_mse_start: Option<f64>,
    #[serde(default)]
    pub val_pair_mse_end: Option<f64>,
    #[serde(default)]
    pub val_pair_label_variance: Option<f64>,
    #[serde(default)]
    pub val_bearing_error_deg_start: Option<f64>,
    #[serde(default)]
    pub val_bearing_error_deg_end: Option<f64>,
    /// The bearing error of always answering "straight ahead", for reference.
    #[serde(default)]
    pub val_bearing_error_deg_ahead: Option<f64>,
    pub seconds: f64,
    pub render_seconds: f64,
}

fn mse(pred: Tensor<2>, y: Tensor<2>) -> Tensor<1> {
    (pred - y).square().mean()
}

/// An optional head's MSE against its labels and the value of it, when both are there.
fn term(pred: Option<Tensor<2>>, y: Option<Tensor<2>>) -> Option<(Tensor<1>, f64)> {
    let loss = mse(pred?, y?);
    let value = loss.clone().into_scalar::<f32>() as f64;
    Some((loss, value))
}

/// Held-out scores: the MSE of each label kind the model predicts, and the pairs' bearing
/// error in degrees.
#[derive(Debug, Clone, Copy)]
struct Scores {
    depth: f64,
    colour: Option<f64>,
    pair: Option<f64>,
    bearing_deg: Option<f64>,
}

fn val_scores(
    model: &DepthProbe,
    pool: &Pool,
    val: &[usize],
    batch: usize,
    dev: &Device,
) -> anyhow::Result<Scores> {
    let inner = model.valid();
    let (mut depth, mut colour, mut pair, mut bearing) = (0.0, 0.0, 0.0, 0.0);
    for chunk in val.chunks(batch) {
        let b = pool.batch(chunk, None, dev);
        let p = inner.forward(b.pixels);
        let n = chunk.len() as f64;
        depth += mse(p.depths, b.depths).into_scalar::<f32>() as f64 * n;
        if let (Some(c), Some(y)) = (p.colours, b.colours) {
            colour += mse(c, y).into_scalar::<f32>() as f64 * n;
        }
        if let (Some(q), Some(y)) = (p.pairs, b.pairs) {
            let values = |t: &Tensor<2>| {
                t.to_data()
                    .try_to_vec::<f32>()
                    .map_err(|e| anyhow::anyhow!("pretrain: reading the pair head's output: {e:?}"))
            };
            bearing += bearing_error_deg(&values(&q)?, &values(&y)?) * n;
            pair += mse(q, y).into_scalar::<f32>() as f64 * n;
        }
    }
    let n = val.len().max(1) as f64;
    let pairs = inner.pair.is_some();
    Ok(Scores {
        depth: depth / n,
        colour: inner.colour.is_some().then_some(colour / n),
        pair: pairs.then_some(pair / n),
        bearing_deg: pairs.then_some(bearing / n),
    })
}

/// The mean over components of each component's variance in `rows` (`dims` values each).
fn label_variance(rows: &[f32], dims: usize) -> f64 {
    let n = (rows.len() / dims).max(1) as f64;
    (0..dims)
        .map(|c| {
            let col = rows.iter().skip(c).step_by(dims).map(|&x| x as f64);
            let mean = col.clone().sum::<f64>() / n;
            col.map(|x| (x - mean).powi(2)).sum::<f64>() / n
        })
        .sum::<f64>()
        / dims as f64
}

/// Pretrains a fresh encoder of `cfg.encoder` on `worlds`, calling `log` with
/// (step, train MSE, lr) every `log_every` steps and (step, held-out MSE) at the end.
pub fn pretrain(
    cfg: &PretrainConfig,
    worlds: &[(World, Option<Vec<Pose>>)],
    cam: &Camera,
    device: &Device,
    log: &mut dyn FnMut(&str),
) -> anyhow::Result<(Dinov3, Option<PairHead>, PretrainReport)> {
    anyhow::ensure!(
        cfg.val_images > 0 && cfg.val_images < cfg.images && cfg.batch > 0 && cfg.columns > 0,
        "pretrain: need 0 < val_images < images, a batch and at least one column"
    );
    anyhow::ensure!(
        cfg.colour_weight.is_finite() && cfg.colour_weight >= 0.0,
        "pretrain: colour_weight = {} must be finite and ≥ 0",
        cfg.colour_weight
    );
    anyhow::ensure!(
        cfg.pair_weight.is_finite() && cfg.pair_weight >= 0.0,
        "pretrain: pair_weight = {} must be finite and ≥ 0",
        cfg.pair_weight
    );
    let patches = (
        cfg.image_size[0] / cfg.encoder.patch_size,
        cfg.image_size[1] / cfg.encoder.patch_size,
    );
    anyhow::ensure!(
        cfg.pair_weight == 0.0
            || (cfg.pair_d_model > 0
                && cfg.pair_max_shift < crate::model::goal_fusion::COLUMNS
                && patches.0.is_multiple_of(2)
                && patches.1.is_multiple_of(2)),
        "pretrain: with pair_weight, pair_d_model ({}) must be > 0, pair_max_shift ({}) below {} \
         and the patch grid {}×{} even",
        cfg.pair_d_model,
        cfg.pair_max_shift,
        crate::model::goal_fusion::COLUMNS,
        patches.0,
        patches.1
    );
    let start = Instant::now();
    let pool = Pool::render(worlds, cam, 90, cfg)?;
    let render_seconds = start.elapsed().as_secs_f64();
    log(&format!(
        "rendered {} views{} of {} training worlds in {render_seconds:.1} s",
        pool.len * pool.per_item(),
        if pool.pairs.is_some() {
            format!(" ({} pairs)", pool.len)
        } else {
            String::new()
        },
        worlds.len()
    ));
    let n_train = cfg.images - cfg.val_images;
    let val: Vec<usize> = (n_train..cfg.images).collect();
    // One variance over all columns' log depths (the depths are alike across columns).
    let per = pool.per_item();
    let variance = label_variance(&pool.depths[n_train * per * cfg.columns..], 1);
    let with_colour = pool.colour;
    let colour_variance = with_colour.then(|| {
        let [h, w] = cfg.image_size;
        let layouts: Vec<f32> = (n_train * per..cfg.images * per)
            .flat_map(|i| colour_layout(&pool.view(i), h, w))
            .collect();
        label_variance(&layouts, COLOUR_LABELS)
    });
    let pair_variance = pool
        .pairs
        .as_ref()
        .map(|l| label_variance(&l[n_train * PAIR_LABELS..], PAIR_LABELS));
    let ahead = pool.pairs.as_ref().map(|l| {
        let held_out = &l[n_train * PAIR_LABELS..];
        let straight: Vec<f32> = held_out
            .chunks(PAIR_LABELS)
            .flat_map(|_| [1.0, 0.0, 1.0, 0.0, 0.0])
            .collect();
        bearing_error_deg(&straight, held_out)
    });
    device.seed(mix64(cfg.seed ^ 0x5e7));
    let ad = device.clone().autodiff();
    let [h, w] = cfg.image_size;
    let p = cfg.encoder.patch_size;
    let flat = (h / p) * (w / p) * cfg.encoder.hidden_size;
    let mut model = DepthProbe {
        encoder: cfg.encoder.init(&ad),
        head: LinearConfig::new(flat, cfg.columns).init(&ad),
        colour: with_colour.then(|| LinearConfig::new(flat, COLOUR_LABELS).init(&ad)),
        pair: pool.pairs.is_some().then(|| {
            PairHead::new(
                cfg.encoder.hidden_size,
                (h / p, w / p),
                cfg.pair_d_model,
                cfg.pair_max_shift,
                &ad,
            )
        }),
    };
    let describe = |sc: Scores| {
        let mut s = format!(
            "held-out log-depth MSE {:.4} (label variance {variance:.4})",
            sc.depth
        );
        if let (Some(c), Some(v)) = (sc.colour, colour_variance) {
            s += &format!(", colour-layout MSE {c:.5} (label variance {v:.5})");
        }
        if let (Some(m), Some(v), Some(deg)) = (sc.pair, pair_variance, sc.bearing_deg) {
            s += &format!(", pair MSE {m:.4} (label variance {v:.4}), bearing error {deg:.1}°");
        }
        s
    };
    let start_mse = val_scores(&model, &pool, &val, cfg.batch, device)?;
    log(&describe(start_mse));
    let mut opt = AdamW::new(AdamWConfig::default());
    let sched = ScheduleConfig {
        warmup_epochs: 0.0,
        warmup_lr_init: cfg.lr * 0.01,
        min_lr: cfg.lr * 0.01,
    };
    let mut rng = SplitMix64::derive(cfg.seed, &[0xba7c]);
    let mut running = None::<(f64, f64, f64)>;
    let log_every = (cfg.steps / 20).max(1);
    for step in 0..cfg.steps {
        let idx: Vec<usize> = (0..cfg.batch)
            .map(|_| rng.below(n_train as u64) as usize)
            .collect();
        let b = pool.batch(&idx, Some(rng.next_u64()), &ad);
        let pred = model.forward(b.pixels);
        let depth_loss = mse(pred.depths, b.depths);
        let l = depth_loss.clone().into_scalar::<f32>() as f64;
        let mut loss = depth_loss;
        let (mut lc, mut lp) = (0.0, 0.0);
        if let Some((c, v)) = term(pred.colours, b.colours) {
            loss = loss + c.mul_scalar(cfg.colour_weight);
            lc = v;
        }
        if let Some((q, v)) = term(pred.pairs, b.pairs) {
            loss = loss + q.mul_scalar(cfg.pair_weight);
            lp = v;
        }
        anyhow::ensure!(
            l.is_finite() && lc.is_finite() && lp.is_finite(),
            "pretrain: loss became {l} (colour {lc}, pair {lp}) at step {step}"
        );
        let mut grads = grads_by_name(&model, &loss.backward());
        let norm = global_norm(&grads);
        clip_to_norm(&mut grads, norm, 1.0);
        let lr = lr_at(&sched, cfg.lr, step, cfg.warmup_steps, cfg.steps);
        model = opt.step(model, &grads, &move |_: &str| Some(lr));
        let r = running.map_or((l, lc, lp), |(a, b, c)| {
            (0.9 * a + 0.1 * l, 0.9 * b + 0.1 * lc, 0.9 * c + 0.1 * lp)
        });
        running = Some(r);
        if (step + 1) % log_every == 0 || step + 1 == cfg.steps {
            let mut colour = if with_colour {
                format!(" colour MSE {:.5}", r.1)
            } else {
                String::new()
            };
            if pair_variance.is_some() {
                colour += &format!(" pair MSE {:.4}", r.2);
            }
            log(&format!(
                "step {}/{} log-depth MSE {:.4}{colour} lr {lr:.2e} {:.0} views/s",
                step + 1,
                cfg.steps,
                r.0,
                ((step + 1) as usize * cfg.batch * per) as f64
                    / (start.elapsed().as_secs_f64() - render_seconds)
            ));
        }
    }
    let end_mse = val_scores(&model, &pool, &val, cfg.batch, device)?;
    log(&describe(end_mse));
    let report = PretrainReport {
        config: cfg.clone(),
        val_mse_start: start_mse.depth,
        val_mse_end: end_mse.depth,
        val_label_variance: variance,
        val_colour_mse_start: start_mse.colour,
        val_colour_mse_end: end_mse.colour,
        val_colour_label_variance: colour_variance,
        val_pair_mse_start: start_mse.pair,
        val_pair_mse_end: end_mse.pair,
        val_pair_label_variance: pair_variance,
        val_bearing_error_deg_start: start_mse.bearing_deg,
        val_bearing_error_deg_end: end_mse.bearing_deg,
        val_bearing_error_deg_ahead: ahead,
        seconds: start.elapsed().as_secs_f64(),
        render_seconds,
    };
    let model = model.valid();
    Ok((model.encoder, model.pair, report))
}

/// Writes the encoder as a Hugging Face folder (`config.json`, `model.safetensors`), the pair
/// head's projector and goal fusion as [`GOAL_FUSION_FILE`], and the report as `pretrain.json`.
pub fn save(
    encoder: &Dinov3,
    pair: Option<&PairHead>,
    report: &PretrainReport,
    dir: &Path,
) -> anyhow::Result<()> {
    save_dinov3(encoder, &report.config.encoder, dir)
        .with_context(|| format!("writing the encoder to {}", dir.display()))?;
    if let Some(head) = pair {
        let path = dir.join(GOAL_FUSION_FILE);
        crate::model::weights::write_safetensors(
            &path,
            &head.vista_tensors(),
            &Default::default(),
            crate::model::weights::Precision::F32,
        )
        .with_context(|| format!("writing {}", path.display()))?;
    }
    crate::model::weights::write_atomic(
        &dir.join("pretrain.json"),
        serde_json::to_string_pretty(report)?.as_bytes(),
    )
    .with_context(|| format!("writing {}", dir.join("pretrain.json").display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_colour_layout_is_each_channels_mean_over_each_cell() {
        // 6 × 24 pixels: each of the 3 × 12 cells is 2 × 2 pixels.
        let (h, w) = (6, 24);
        let img: Vec<f32> = (0..3 * h * w).map(|i| i as f32).collect();
        let layout = colour_layout(&img, h, w);
        assert_eq!(layout.len(), COLOUR_LABELS);
        // Channel 0, cell (0, 0): pixels (0, 0), (0, 1), (1, 0), (1, 1) = 0, 1, 24, 25.
        assert_eq!(layout[0], 12.5);
        // Channel 0, cell (2, 11): rows 4–5, columns 22–23: 118, 119, 142, 143.
        assert_eq!(layout[35], 130.5);
        // Channel 2, cell (1, 3): offset 288, rows 2–3, columns 6–7: 342, 343, 366, 367.
        assert_eq!(layout[72 + 12 + 3], 354.5);
    }

    #[test]
    fn a_view_smaller_than_the_grid_still_has_one_pixel_per_cell() {
        let img = vec![0.5; 3 * 2 * 5];
        assert_eq!(colour_layout(&img, 2, 5), vec![0.5; COLOUR_LABELS]);
    }
}
