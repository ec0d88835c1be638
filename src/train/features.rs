//! Encoder features kept per frame for training with a frozen encoder (`optim.freeze_encoder`
//! with `train.feature_cache_bytes > 0`), or with only its last layers trained
//! (`optim.train_last_encoder_layers`: then the tokens entering those layers).
//!
//! A frozen encoder is a fixed function of its input image, and without photometric
//! augmentation a frame's input is a fixed function of its file and of the sample's flip. Each
//! (file, flip) is therefore encoded once and its patch tokens reused by every later sample that
//! shows it: a k = 5 sample holds six frames, and neighbouring samples share most of them. The
//! step is then the projector, decoder and heads alone, which is what a frozen encoder trains
//! anyway, so the numbers are the same as encoding every time (checked by a test).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::{bail, ensure, Context};
use burn::module::Module;
use burn::tensor::{Tensor, TensorData};

use crate::data::loader::Batch;
use crate::model::pixel_scan;
use crate::model::vista::Vista;

/// Frames answered from the store, and frames encoded.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FeatureStats {
    pub hits: u64,
    pub encoded: u64,
    /// Encoded frames not kept because the store was full.
    pub not_kept: u64,
}

/// Patch tokens `[T, C]` per (frame file, flipped); bounded in bytes (frames past the bound are
/// encoded every time, not evicted: an epoch's order is random, so no eviction rule would
/// help much).
pub struct FrameFeatures {
    max_bytes: usize,
    inner: Mutex<Store>,
    hits: AtomicU64,
    encoded: AtomicU64,
    not_kept: AtomicU64,
}

impl Store {
    fn get(&self, path: &Path, flipped: bool) -> Option<&Arc<[f32]>> {
        self.entries.get(path)?[flipped as usize].as_ref()
    }
}

#[derive(Default)]
struct Store {
    /// By file: the tokens of the frame as is, and mirrored.
    entries: HashMap<PathBuf, [Option<Arc<[f32]>>; 2]>,
    bytes: usize,
    /// (encoder grid, T, C, frozen layers) of the stored tokens.
    shape: Option<((usize, usize), usize, usize, usize)>,
}

impl FrameFeatures {
    pub fn new(max_bytes: usize) -> Self {
        FrameFeatures {
            max_bytes,
            inner: Mutex::new(Store::default()),
            hits: AtomicU64::new(0),
            encoded: AtomicU64::new(0),
            not_kept: AtomicU64::new(0),
        }
    }

    pub fn stats(&self) -> FeatureStats {
        FeatureStats {
            hits: self.hits.load(Ordering::Relaxed),
            encoded: self.encoded.load(Ordering::Relaxed),
            not_kept: self.not_kept.load(Ordering::Relaxed),
        }
    }

    /// Whether the tokens of `path` (mirrored when `flipped`) are held: the loader need not
    /// load that image. Frames are never evicted, so a yes stays true.
    pub fn contains(&self, path: &Path, flipped: bool) -> bool {
        self.inner.lock().unwrap().get(path, flipped).is_some()
    }

    /// Bytes of tokens held.
    pub fn bytes(&self) -> usize {
        self.inner.lock().unwrap().bytes
    }

    /// The frozen part's tokens `[B·(k + 1), T, C]` for the batch's frames (each row's k
    /// observations, then its goal), on the batch's device and outside the autodiff graph,
    /// with the encoder grid: with `frozen` at the encoder's depth, its patch tokens; below
    /// it, every token entering layer `frozen` ([`crate::model::dinov3::Dinov3::hidden_before`]),
    /// for the trained layers to continue from; with the model's pixel scan, each frame's
    /// profile follows as [`pixel_scan::tokens_for`] more tokens. Frames not yet stored are
    /// encoded in one call, from the batch's own images. One store serves one `frozen`.
    pub fn tokens(
        &self,
        model: &Vista,
        batch: &Batch,
        frozen: usize,
    ) -> anyhow::Result<(Tensor<3>, (usize, usize))> {
        let [b, k, c, h, w] = batch.obs.dims();
        let f = k + 1;
        ensure!(
            batch.frames.len() == b * f,
            "the batch names {} frame files for {b} samples of {f} frames: the loader must \
             record them for the feature cache",
            batch.frames.len()
        );
        let keys: Vec<(PathBuf, bool)> = batch
            .frames
            .iter()
            .enumerate()
            .map(|(i, p)| (p.clone(), batch.flipped[i / f]))
            .collect();
        // The lock is not held while encoding: the loader's workers ask `contains` meanwhile.
        // Frame positions to encode: the first of each (file, flip) not stored (neighbouring
        // samples of one batch often share frames).
        let missing: Vec<usize> = {
            let store = self.inner.lock().unwrap();
            let mut seen = std::collections::HashSet::new();
            (0..keys.len())
                .filter(|&i| store.get(&keys[i].0, keys[i].1).is_none() && seen.insert(&keys[i]))
                .collect()
        };
        let mut fresh: HashMap<&(PathBuf, bool), Arc<[f32]>> = HashMap::new();
        if !missing.is_empty() {
            let plane = c * h * w;
            let read = |t: Tensor<4>| -> anyhow::Result<Vec<f32>> {
                t.inner()
                    .to_data()
                    .try_into_vec_as::<f32>()
                    .map_err(|e| anyhow::anyhow!("reading the batch images: {e:?}"))
            };
            let obs = read(batch.obs.clone().reshape([b * k, c, h, w]))?;
            let goal = read(batch.goal.clone())?;
            let mut images = Vec::with_capacity(missing.len() * plane);
            for &i in &missing {
                let (row, j) = (i / f, i % f);
                let src = if j < k {
                    &obs[(row * k + j) * plane..(row * k + j + 1) * plane]
                } else {
                    &goal[row * plane..(row + 1) * plane]
                };
                images.extend_from_slice(src);
            }
            let inner_device = batch.goal.clone().inner().device();
            let pixels = Tensor::<4>::from_data(
                TensorData::new(images, [missing.len(), c, h, w]),
                &inner_device,
            );
            let encoder = model.encoder.valid();
            let profile = model.pixel_fusion.is_some().then(|| pixels.clone());
            let (tokens, grid) = if frozen >= encoder.layer.len() {
                let enc = encoder.forward_with(pixels, 1.0, None);
                (enc.patch_tokens(), enc.grid)
            } else {
                encoder.hidden_before(pixels, 1.0, frozen)
            };
            // The loader skips the images of stored frames, so the pixel scan is stored too.
            let tokens = match profile {
                Some(images) => {
                    let d = tokens.dims()[2];
                    Tensor::cat(vec![tokens, pixel_scan::profile_tokens(images, d)], 1)
                }
                None => tokens,
            };
            let [m, t, d] = tokens.dims();
            let data = tokens
                .to_data()
                .try_into_vec_as::<f32>()
                .map_err(|e| anyhow::anyhow!("reading the encoder's tokens: {e:?}"))?;
            let mut store = self.inner.lock().unwrap();
            match store.shape {
                Some(s) if s != (grid, t, d, frozen) => bail!(
                    "the encoder gave {t} tokens of {d} on a {grid:?} grid after {frozen} \
                     frozen layers, the stored frames {} of {} on {:?} after {}",
                    s.1,
                    s.2,
                    s.0,
                    s.3
                ),
                _ => store.shape = Some((grid, t, d, frozen)),
            }
            self.encoded.fetch_add(m as u64, Ordering::Relaxed);
            for (n, &i) in missing.iter().enumerate() {
                let block: Arc<[f32]> = data[n * t * d..(n + 1) * t * d].into();
                let size = block.len() * 4;
                let (path, flip) = &keys[i];
                if store.get(path, *flip).is_some() {
                    // Stored meanwhile (another trainer step sharing this store).
                } else if store.bytes + size <= self.max_bytes {
                    store.bytes += size;
                    store.entries.entry(path.clone()).or_default()[*flip as usize] =
                        Some(block.clone());
                } else {
                    self.not_kept.fetch_add(1, Ordering::Relaxed);
                }
                fresh.insert(&keys[i], block);
            }
        }
        let store = self.inner.lock().unwrap();
        let (grid, t, d, _) = store.shape.context("the feature store holds no frame")?;
        let mut all = Vec::with_capacity(keys.len() * t * d);
        for key in &keys {
            match fresh.get(key) {
                Some(block) => all.extend_from_slice(block),
                None => all.extend_from_slice(
                    store
                        .get(&key.0, key.1)
                        .context("a stored frame went missing")?,
                ),
            }
        }
        self.hits
            .fetch_add((keys.len() - missing.len()) as u64, Ordering::Relaxed);
        drop(store);
        let device = batch.goal.device();
        let tokens = Tensor::<3>::from_data(TensorData::new(all, [b * f, t, d]), &device);
        Ok((tokens, grid))
    }
}
