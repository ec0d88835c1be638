//! Samples → batches of tensors: the dataset mixture, epoch shuffling, images through
//! [`frames`](super::frames) and [`augment`](super::augment), rayon workers and bounded prefetch.
//!
//! Reproducibility is by construction: the epoch's order and every draw of a sample (its s and g,
//! its augmentation) are functions of (seed, epoch, position in the epoch), and a frame is a pure
//! function of its file. Workers only decide *when* a sample is built, never *what* it is, so
//! batches are identical for any worker count, and `batches(epoch, start, ..)` resumes a run
//! exactly where it stopped.
//!
//! Epoch composition:
//! - without `dataset_weights`, an epoch is every anchor of the index once, in the order of
//!   [`SampleIndex::epoch_order`] (so datasets mix in proportion to their size), each drawn
//!   with [`SampleIndex::draw`];
//! - with weights, the epoch keeps the same length (the number of anchors) but dataset d gets
//!   `N·w_d/Σw` of it (largest remainders): whole passes over its anchors plus a seeded subset,
//!   so small datasets are oversampled and large ones subsampled; a repeated anchor draws s, g
//!   and its augmentation anew;
//! - `max_samples_per_epoch` keeps the first positions of that shuffled order.

use std::collections::{BTreeMap, BTreeSet};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::Instant;

use anyhow::{anyhow, bail, Context};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::augment::{AugmentConfig, SampleAug};
use super::config::{DataConfig, DepthScale, ImageKind, SampleConfig};
use super::frames::{load_frame, CacheStats, FrameCache, FrameError, FrameSpec, FrameTimers};
use super::sample::{Sample, SampleIndex, SampleKey};
use super::split::Split;
use crate::preprocess::{normalize, IMAGENET_MEAN, IMAGENET_STD};
use crate::rng::{fnv1a64, SplitMix64};

/// What to do when an image of a sample cannot be read or decoded.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CorruptPolicy {
    /// Drop the sample (the batch is one shorter), warning once per file.
    #[default]
    Skip,
    /// Stop the epoch with an error naming the file.
    Fail,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoaderConfig {
    /// (H, W) of the model input.
    pub image_size: [usize; 2],
    /// Width/height to centre-crop to before resizing (ViNT crops to 4:3); `None` resizes the
    /// whole image, distorting its aspect.
    pub crop_aspect: Option<f64>,
    /// Rayon threads that decode and assemble samples; 0 = one per core.
    pub workers: usize,
    /// Batches built ahead of the consumer (the channel bound; one more may be in the making).
    pub prefetch_batches: usize,
    /// Bound of the decoded-frame cache in bytes (0 disables it).
    pub cache_bytes: usize,
    /// Keep only the first this-many positions of each epoch (quick runs).
    pub max_samples_per_epoch: Option<usize>,
    /// Mixture weights by dataset name; every dataset of the index must be listed (0 leaves
    /// one out). `None`: proportional to size.
    pub dataset_weights: Option<BTreeMap<String, f64>>,
    pub corrupt_image: CorruptPolicy,
    pub augment: AugmentConfig,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        LoaderConfig {
            image_size: [192, 192],
            crop_aspect: Some(4.0 / 3.0),
            workers: 0,
            prefetch_batches: 2,
            cache_bytes: 512 << 20,
            max_samples_per_epoch: None,
            dataset_weights: None,
            corrupt_image: CorruptPolicy::Skip,
            augment: AugmentConfig::default(),
        }
    }
}

impl LoaderConfig {
    pub fn validate(&self) -> Result<(), String> {
        let [h, w] = self.image_size;
        if h == 0 || w == 0 {
            return Err(format!("image_size = [{h}, {w}] must be positive"));
        }
        if let Some(a) = self.crop_aspect {
            if !(a.is_finite() && a > 0.0) {
                return Err(format!("crop_aspect = {a} must be > 0"));
            }
        }
        if let Some(ws) = &self.dataset_weights {
            for (n, &v) in ws {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(format!("dataset_weights.{n} = {v} must be ≥ 0"));
                }
            }
            if ws.values().sum::<f64>() <= 0.0 {
                return Err("dataset_weights must not all be 0".into());
            }
        }
        self.augment.validate()
    }
}

/// One batch, tensors on the loader's device. Sample i of every field is the same sample.
#[derive(Debug, Clone)]
pub struct Batch {
    /// `[B, k, 3, H, W]`, oldest observation first, ImageNet-normalized.
    pub obs: Tensor<5>,
    /// `[B, 3, H, W]`.
    pub goal: Tensor<4>,
    /// `[B, k−1, 4]`: `[dx/φ, dy/φ, cos, sin]`, oldest first.
    pub history: Tensor<3>,
    /// `[B, ℓ, 4]`: waypoints `[x/φ, y/φ, cos, sin]`.
    pub action: Tensor<3>,
    /// `[B]`: ‖p_t − p_goal‖/φ.
    pub distance: Tensor<1>,
    /// `[B]`: 1.0 where the action loss counts.
    pub action_mask: Tensor<1>,
    /// `[B, 2]`: the goal's position in the current frame, /φ.
    pub goal_position: Tensor<2>,
    pub datasets: Vec<String>,
    /// The sample keys (index trajectory, t, s, g) and their positions in the epoch.
    pub keys: Vec<SampleKey>,
    pub positions: Vec<usize>,
    /// Whether each sample was flipped.
    pub flipped: Vec<bool>,
    /// The image file of every frame, row by row: the k observations, then the goal (what a
    /// frozen encoder's feature cache keys on, with `flipped`).
    pub frames: Vec<PathBuf>,
    /// The epoch positions this batch covers, dropped samples included: resume at `span.end`.
    pub span: Range<usize>,
}

impl Batch {
    pub fn len(&self) -> usize {
        self.datasets.len()
    }

    /// Rows `r` of the batch as a batch of their own (a training shard). `span` is kept: it
    /// is where the whole batch resumes.
    pub fn rows(&self, r: Range<usize>) -> Batch {
        fn rows_of<const D: usize>(t: &Tensor<D>, r: &Range<usize>) -> Tensor<D> {
            let dims = t.dims();
            let mut ranges: [Range<usize>; D] = std::array::from_fn(|i| 0..dims[i]);
            ranges[0] = r.clone();
            t.clone().slice(ranges)
        }
        let per_row = self.frames.len().checked_div(self.len()).unwrap_or(0);
        Batch {
            obs: rows_of(&self.obs, &r),
            goal: rows_of(&self.goal, &r),
            history: rows_of(&self.history, &r),
            action: rows_of(&self.action, &r),
            distance: rows_of(&self.distance, &r),
            action_mask: rows_of(&self.action_mask, &r),
            goal_position: rows_of(&self.goal_position, &r),
            datasets: self.datasets[r.clone()].to_vec(),
            keys: self
                .keys
                .get(r.clone())
                .map_or_else(Vec::new, |k| k.to_vec()),
            positions: self.positions[r.clone()].to_vec(),
            flipped: self.flipped[r.clone()].to_vec(),
            frames: self
                .frames
                .get(r.start * per_row..r.end * per_row)
                .map_or_else(Vec::new, |f| f.to_vec()),
            span: self.span.clone(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.datasets.is_empty()
    }
}

/// Counters since the loader was made; times are summed over worker threads (CPU seconds).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LoaderStats {
    pub samples: u64,
    /// Samples dropped for a corrupt image.
    pub dropped: u64,
    pub cache: CacheStats,
    /// File read + decode.
    pub decode_s: f64,
    /// Crop + u8→f32 + resize.
    pub resize_s: f64,
    /// Copy into the batch, augmentation, normalization.
    pub augment_s: f64,
    /// Host buffers → tensors on the device.
    pub tensor_s: f64,
}

#[derive(Default)]
struct Timers {
    frames: FrameTimers,
    augment_ns: AtomicU64,
    tensor_ns: AtomicU64,
    samples: AtomicU64,
    dropped: AtomicU64,
}

/// One position of an epoch: anchor, and which repetition of that anchor in the epoch it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Entry {
    anchor: u32,
    rep: u32,
}

struct Inner {
    index: SampleIndex,
    /// Image kind and depth scaling by dataset number of the index.
    kinds: Vec<(ImageKind, DepthScale)>,
    config: LoaderConfig,
    spec: FrameSpec,
    seed: u64,
    device: Device,
    cache: FrameCache,
    pool: Arc<rayon::ThreadPool>,
    /// Per dataset of the index: positions in the epoch (None = proportional).
    quota: Option<Vec<usize>>,
    epoch_len: usize,
    /// Files found corrupt so far (each warned about once).
    corrupt: Mutex<BTreeSet<PathBuf>>,
    timers: Timers,
    /// Frames (file, flipped) the consumer already holds in another form: not loaded.
    known: OnceLock<KnownFrames>,
}

/// Answers whether the consumer already holds a frame (its file, mirrored or not), so the
/// loader leaves that image out (zeros); e.g. a frozen encoder's feature cache.
pub type KnownFrames = Arc<dyn Fn(&Path, bool) -> bool + Send + Sync>;

/// The training (or test) data of one run: see the module doc.
pub struct Loader {
    inner: Arc<Inner>,
}

fn pool(workers: usize) -> anyhow::Result<Arc<rayon::ThreadPool>> {
    Ok(Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(workers)
            .thread_name(|i| format!("vista-loader-{i}"))
            .build()
            .context("starting the loader's worker threads")?,
    ))
}

/// Splits `n` by weights with largest remainders (ties to the lower index), summing to `n`.
fn apportion(n: usize, weights: &[f64]) -> Vec<usize> {
    let total: f64 = weights.iter().sum();
    let exact: Vec<f64> = weights.iter().map(|w| n as f64 * w / total).collect();
    let mut out: Vec<usize> = exact.iter().map(|e| e.floor() as usize).collect();
    let mut left = n - out.iter().sum::<usize>();
    let mut order: Vec<usize> = (0..weights.len()).collect();
    order.sort_by(|&a, &b| {
        let (ra, rb) = (exact[a] - exact[a].floor(), exact[b] - exact[b].floor());
        rb.partial_cmp(&ra).unwrap().then(a.cmp(&b))
    });
    for &d in order.iter().cycle() {
        if left == 0 {
            break;
        }
        if weights[d] > 0.0 {
            out[d] += 1;
            left -= 1;
        }
    }
    out
}

impl Loader {
    pub fn new(
        index: SampleIndex,
        dataset_configs: &DataConfig,
        config: LoaderConfig,
        seed: u64,
        device: Device,
    ) -> anyhow::Result<Self> {
        let workers = pool(config.workers)?;
        Self::with_pool(index, dataset_configs, config, seed, device, workers)
    }

    fn with_pool(
        index: SampleIndex,
        dataset_configs: &DataConfig,
        config: LoaderConfig,
        seed: u64,
        device: Device,
        pool: Arc<rayon::ThreadPool>,
    ) -> anyhow::Result<Self> {
        config
            .validate()
            .map_err(|m| anyhow!("loader config: {m}"))?;
        if index.is_empty() {
            bail!("the sample index is empty: no trajectory is long enough for one sample");
        }
        // Datasets after the last one with a trajectory have no samples and need no kind.
        let n_datasets = index
            .trajectories()
            .iter()
            .map(|t| t.dataset + 1)
            .max()
            .unwrap_or(0);
        let names: Vec<String> = (0..n_datasets)
            .map(|d| index.dataset(d).0.to_owned())
            .collect();
        let mut kinds = Vec::new();
        for (d, name) in names.iter().enumerate() {
            let ds = dataset_configs.datasets.get(name).ok_or_else(|| {
                anyhow!("dataset '{name}' of the sample index is not in the data config")
            })?;
            let indexed = index.dataset(d).1.image_kind;
            if ds.image_kind != indexed {
                bail!(
                    "dataset '{name}': image_kind {:?} in the data config but {:?} in the index",
                    ds.image_kind,
                    indexed
                );
            }
            kinds.push((ds.image_kind, ds.depth_scale()));
        }
        let mut sizes = vec![0usize; n_datasets];
        for i in 0..index.len() {
            sizes[dataset_of(&index, i)] += 1;
        }
        let quota = match &config.dataset_weights {
            None => None,
            Some(ws) => {
                for (n, &v) in ws {
                    if !names.contains(n) {
                        if dataset_configs.datasets.contains_key(n) && v == 0.0 {
                            continue;
                        }
                        bail!(
                            "dataset_weights names '{n}' (weight {v}), which has no samples in \
                             the index (datasets with samples: {})",
                            names.join(", ")
                        );
                    }
                }
                let mut w = Vec::new();
                for (d, n) in names.iter().enumerate() {
                    let v = *ws.get(n).ok_or_else(|| {
                        anyhow!("dataset_weights has no weight for '{n}' (give 0 to leave it out)")
                    })?;
                    if v > 0.0 && sizes[d] == 0 {
                        bail!("dataset '{n}' has weight {v} but no samples");
                    }
                    w.push(v);
                }
                Some(apportion(index.len(), &w))
            }
        };
        let full = index.len();
        let epoch_len = config.max_samples_per_epoch.map_or(full, |m| m.min(full));
        let spec = FrameSpec {
            size: config.image_size,
            crop_aspect: config.crop_aspect,
        };
        Ok(Loader {
            inner: Arc::new(Inner {
                cache: FrameCache::new(config.cache_bytes),
                index,
                kinds,
                spec,
                seed,
                device,
                pool,
                quota,
                epoch_len,
                corrupt: Mutex::new(BTreeSet::new()),
                timers: Timers::default(),
                known: OnceLock::new(),
                config,
            }),
        })
    }

    /// Samples in one epoch (after mixture weighting and max_samples_per_epoch).
    pub fn epoch_len(&self) -> usize {
        self.inner.epoch_len
    }

    pub fn config(&self) -> &LoaderConfig {
        &self.inner.config
    }

    pub fn index(&self) -> &SampleIndex {
        &self.inner.index
    }

    /// The sample keys of epoch `epoch` in order (what `batches` will build, before any
    /// corrupt-image drops).
    pub fn epoch_keys(&self, epoch: u64) -> Vec<SampleKey> {
        let inner = &self.inner;
        inner
            .order(epoch)
            .iter()
            .map(|e| inner.key(epoch, *e))
            .collect()
    }

    /// The sample at `position` of `epoch` with its augmentation applied to the labels (images
    /// are not loaded): what the batch row for that position holds.
    pub fn sample(&self, epoch: u64, position: usize) -> anyhow::Result<(Sample, SampleAug)> {
        let inner = &self.inner;
        let order = inner.order(epoch);
        let entry = *order.get(position).ok_or_else(|| {
            anyhow!(
                "position {position} is past the epoch ({} samples)",
                order.len()
            )
        })?;
        let sample = inner.index.get(&inner.key(epoch, entry))?;
        let aug = inner.aug(epoch, position);
        Ok((aug.apply_labels(sample), aug))
    }

    /// From now on, leave out (as zeros) every image that `known` says the consumer holds
    /// already. Once per loader; a second call is refused.
    pub fn skip_known_frames(&self, known: KnownFrames) -> anyhow::Result<()> {
        self.inner
            .known
            .set(known)
            .map_err(|_| anyhow!("the loader already has a known-frames rule"))
    }

    /// Files found corrupt so far.
    pub fn corrupt_files(&self) -> Vec<PathBuf> {
        self.inner.corrupt.lock().unwrap().iter().cloned().collect()
    }

    pub fn stats(&self) -> LoaderStats {
        let t = &self.inner.timers;
        let s = |a: &AtomicU64| a.load(Ordering::Relaxed) as f64 * 1e-9;
        LoaderStats {
            samples: t.samples.load(Ordering::Relaxed),
            dropped: t.dropped.load(Ordering::Relaxed),
            cache: self.inner.cache.stats(),
            decode_s: s(&t.frames.decode_ns),
            resize_s: s(&t.frames.resize_ns),
            augment_s: s(&t.augment_ns),
            tensor_s: s(&t.tensor_ns),
        }
    }

    /// Batches of `batch_size` of epoch `epoch`, starting at sample `start` of that epoch's order
    /// (so a resumed run continues exactly where it stopped). The order and every augmentation
    /// draw are functions of (seed, epoch, position) only: identical for any worker count. The
    /// last partial batch is yielded. A background thread builds up to `prefetch_batches` ahead;
    /// dropping the iterator stops it. After an error the iterator ends.
    pub fn batches(
        &self,
        epoch: u64,
        start: usize,
        batch_size: usize,
    ) -> impl Iterator<Item = anyhow::Result<Batch>> + '_ {
        let inner = self.inner.clone();
        let (tx, rx) = sync_channel(inner.config.prefetch_batches);
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let handle = std::thread::Builder::new()
            .name("vista-loader-prefetch".into())
            .spawn(move || {
                if batch_size == 0 {
                    let _ = tx.send(Err(anyhow!("batch_size must be ≥ 1")));
                    return;
                }
                let order = inner.order(epoch);
                let mut b0 = start.min(order.len());
                while b0 < order.len() && !stop2.load(Ordering::Relaxed) {
                    let b1 = (b0 + batch_size).min(order.len());
                    let result = inner.build_batch(epoch, b0..b1, &order[b0..b1]);
                    let failed = result.is_err();
                    let empty = matches!(&result, Ok(None));
                    if !empty {
                        let item = result.map(|b| b.expect("non-empty"));
                        if tx.send(item).is_err() || failed {
                            return;
                        }
                    }
                    b0 = b1;
                }
            })
            .expect("spawning the loader's prefetch thread");
        Batches {
            rx: Some(rx),
            handle: Some(handle),
            stop,
            _loader: std::marker::PhantomData,
        }
    }
}

/// The iterator of [`Loader::batches`]; stops and joins its producer thread when dropped.
struct Batches<'a> {
    rx: Option<Receiver<anyhow::Result<Batch>>>,
    handle: Option<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    _loader: std::marker::PhantomData<&'a Loader>,
}

impl Iterator for Batches<'_> {
    type Item = anyhow::Result<Batch>;
    fn next(&mut self) -> Option<Self::Item> {
        self.rx.as_ref()?.recv().ok()
    }
}

impl Drop for Batches<'_> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Dropping the receiver fails the producer's pending send, so the join is bounded by
        // one batch in the making.
        self.rx = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// `dst = normalize(src)`, mirrored when `flip`, in one pass: the common case (flip only) then
/// reads and writes each pixel once. Same arithmetic as [`normalize`], so bit-identical.
fn copy_normalized(src: &[f32], dst: &mut [f32], w: usize, flip: bool) {
    let n = src.len() / 3;
    for c in 0..3 {
        let (m, s) = (IMAGENET_MEAN[c], IMAGENET_STD[c]);
        let rows = src[c * n..(c + 1) * n]
            .chunks_exact(w)
            .zip(dst[c * n..(c + 1) * n].chunks_exact_mut(w));
        for (si, di) in rows {
            if flip {
                for (d, &v) in di.iter_mut().zip(si.iter().rev()) {
                    *d = (v - m) / s;
                }
            } else {
                for (d, &v) in di.iter_mut().zip(si) {
                    *d = (v - m) / s;
                }
            }
        }
    }
}

fn dataset_of(index: &SampleIndex, anchor: usize) -> usize {
    index.trajectories()[index.anchor(anchor).traj as usize].dataset
}

const TAG_MIX: &str = "loader/mix";
const TAG_SUBSET: &str = "loader/subset";
const TAG_REP: &str = "loader/rep";

/// Output of one sample build: its (augmented) labels, or None when dropped.
struct Row {
    sample: Sample,
    key: SampleKey,
    flip: bool,
}

impl Inner {
    fn order(&self, epoch: u64) -> Vec<Entry> {
        let mut order: Vec<Entry> = match &self.quota {
            None => self
                .index
                .epoch_order(self.seed, epoch)
                .into_iter()
                .map(|a| Entry {
                    anchor: a as u32,
                    rep: 0,
                })
                .collect(),
            Some(quota) => {
                let mut by_ds: Vec<Vec<u32>> = vec![Vec::new(); quota.len()];
                for i in 0..self.index.len() {
                    by_ds[dataset_of(&self.index, i)].push(i as u32);
                }
                let mut all = Vec::with_capacity(self.index.len());
                for (d, anchors) in by_ds.iter().enumerate() {
                    let n = quota[d];
                    if n == 0 {
                        continue;
                    }
                    let reps = n / anchors.len();
                    for r in 0..reps {
                        all.extend(anchors.iter().map(|&a| Entry {
                            anchor: a,
                            rep: r as u32,
                        }));
                    }
                    let mut rest = anchors.clone();
                    SplitMix64::derive(
                        self.seed,
                        &[epoch, fnv1a64(TAG_SUBSET.as_bytes()), d as u64],
                    )
                    .shuffle(&mut rest);
                    all.extend(rest[..n % anchors.len()].iter().map(|&a| Entry {
                        anchor: a,
                        rep: reps as u32,
                    }));
                }
                SplitMix64::derive(self.seed, &[epoch, fnv1a64(TAG_MIX.as_bytes())])
                    .shuffle(&mut all);
                all
            }
        };
        order.truncate(self.epoch_len);
        order
    }

    /// The s and g draw of an entry: [`SampleIndex::draw`] itself for an anchor's first
    /// occurrence, under a derived seed for repeats.
    fn key(&self, epoch: u64, e: Entry) -> SampleKey {
        let seed = if e.rep == 0 {
            self.seed
        } else {
            SplitMix64::derive(self.seed, &[fnv1a64(TAG_REP.as_bytes()), e.rep as u64]).next_u64()
        };
        self.index.draw(seed, epoch, e.anchor as usize)
    }

    fn aug(&self, epoch: u64, position: usize) -> SampleAug {
        SampleAug::draw(
            &self.config.augment,
            self.seed,
            epoch,
            position as u64,
            self.index.config().context + 1,
            self.config.image_size,
        )
    }

    fn frame(
        &self,
        path: &Path,
        (kind, depth): (ImageKind, DepthScale),
    ) -> Result<Arc<[f32]>, FrameError> {
        self.cache.get_or_load(path, || {
            load_frame(path, kind, depth, &self.spec, &self.timers.frames)
        })
    }

    /// Builds the sample at `position` into its rows of the batch buffers; Ok(None) when a
    /// corrupt image drops it.
    fn build_sample(
        &self,
        epoch: u64,
        position: usize,
        entry: Entry,
        obs: &mut [f32],
        goal: &mut [f32],
    ) -> anyhow::Result<Option<Row>> {
        let key = self.key(epoch, entry);
        let sample = self.index.get(&key)?;
        let kind = self.kinds[self.index.trajectories()[key.traj].dataset];
        let aug = self.aug(epoch, position);
        let plane = goal.len();
        let paths = sample
            .obs_images
            .iter()
            .chain(std::iter::once(&sample.goal_image));
        let slots = obs.chunks_exact_mut(plane).chain(std::iter::once(goal));
        let known = self.known.get();
        for (j, (path, slot)) in paths.zip(slots).enumerate() {
            if known.is_some_and(|k| k(path, aug.flip)) {
                continue;
            }
            if self.config.corrupt_image == CorruptPolicy::Skip
                && self.corrupt.lock().unwrap().contains(path)
            {
                self.timers.dropped.fetch_add(1, Ordering::Relaxed);
                return Ok(None);
            }
            let frame = match self.frame(path, kind) {
                Ok(f) => f,
                Err(e @ FrameError::Corrupt { .. }) => {
                    let context = format!(
                        "sample {}/{} t={} s={} g={} (epoch {epoch}, position {position})",
                        sample.dataset, sample.traj, key.time, key.spacing, key.goal_offset
                    );
                    match self.config.corrupt_image {
                        CorruptPolicy::Fail => {
                            return Err(anyhow!(e).context(format!(
                                "{context}; corrupt_image = \"fail\" (\"skip\" drops such samples)"
                            )))
                        }
                        CorruptPolicy::Skip => {
                            if self.corrupt.lock().unwrap().insert(path.clone()) {
                                eprintln!("warning: {e}; dropping {context} and every later sample using this file");
                            }
                            self.timers.dropped.fetch_add(1, Ordering::Relaxed);
                            return Ok(None);
                        }
                    }
                }
                Err(e) => return Err(anyhow!(e)),
            };
            let t = Instant::now();
            if aug.flip_only() {
                copy_normalized(&frame, slot, self.config.image_size[1], aug.flip);
            } else {
                slot.copy_from_slice(&frame);
                aug.apply_image(slot, j, self.config.image_size);
                normalize(slot);
            }
            self.timers
                .augment_ns
                .fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
        }
        self.timers.samples.fetch_add(1, Ordering::Relaxed);
        Ok(Some(Row {
            sample: aug.apply_labels(sample),
            key,
            flip: aug.flip,
        }))
    }

    /// The batch of epoch positions `span`; Ok(None) when every sample was dropped.
    fn build_batch(
        &self,
        epoch: u64,
        span: Range<usize>,
        entries: &[Entry],
    ) -> anyhow::Result<Option<Batch>> {
        let cfg = self.index.config();
        let (k, l) = (cfg.context, cfg.horizon);
        let [h, w] = self.config.image_size;
        let plane = 3 * h * w;
        let n = entries.len();
        let mut obs = vec![0f32; n * k * plane];
        let mut goal = vec![0f32; n * plane];
        let rows: Vec<anyhow::Result<Option<Row>>> = self.pool.install(|| {
            obs.par_chunks_mut(k * plane)
                .zip(goal.par_chunks_mut(plane))
                .enumerate()
                .map(|(i, (o, g))| self.build_sample(epoch, span.start + i, entries[i], o, g))
                .collect()
        });
        let t = Instant::now();
        // Keep the built rows, moving their images down over dropped ones.
        let mut kept: Vec<(usize, Row)> = Vec::with_capacity(n);
        for (i, r) in rows.into_iter().enumerate() {
            if let Some(row) = r? {
                let dst = kept.len();
                if dst != i {
                    obs.copy_within(i * k * plane..(i + 1) * k * plane, dst * k * plane);
                    goal.copy_within(i * plane..(i + 1) * plane, dst * plane);
                }
                kept.push((span.start + i, row));
            }
        }
        let b = kept.len();
        if b == 0 {
            return Ok(None);
        }
        obs.truncate(b * k * plane);
        goal.truncate(b * plane);
        let mut history: Vec<f32> = Vec::with_capacity(b * (k - 1) * 4);
        let mut action: Vec<f32> = Vec::with_capacity(b * l * 4);
        let mut distance = Vec::with_capacity(b);
        let mut mask = Vec::with_capacity(b);
        let mut goal_position = Vec::with_capacity(b * 2);
        for (_, r) in &kept {
            goal_position.extend(r.sample.goal_position);
            history.extend(r.sample.history.iter().flatten());
            action.extend(r.sample.waypoints.iter().flatten());
            distance.push(r.sample.distance);
            mask.push(if r.sample.action_mask { 1.0f32 } else { 0.0 });
        }
        let dev = &self.device;
        let batch = Batch {
            obs: Tensor::from_data(TensorData::new(obs, [b, k, 3, h, w]), dev),
            goal: Tensor::from_data(TensorData::new(goal, [b, 3, h, w]), dev),
            history: Tensor::from_data(TensorData::new(history, [b, k - 1, 4]), dev),
            action: Tensor::from_data(TensorData::new(action, [b, l, 4]), dev),
            distance: Tensor::from_data(TensorData::new(distance, [b]), dev),
            action_mask: Tensor::from_data(TensorData::new(mask, [b]), dev),
            goal_position: Tensor::from_data(TensorData::new(goal_position, [b, 2]), dev),
            datasets: kept.iter().map(|(_, r)| r.sample.dataset.clone()).collect(),
            keys: kept.iter().map(|(_, r)| r.key).collect(),
            positions: kept.iter().map(|(p, _)| *p).collect(),
            flipped: kept.iter().map(|(_, r)| r.flip).collect(),
            frames: kept
                .iter()
                .flat_map(|(_, r)| {
                    let s = &r.sample;
                    s.obs_images.iter().chain(std::iter::once(&s.goal_image))
                })
                .cloned()
                .collect(),
            span,
        };
        self.timers
            .tensor_ns
            .fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
        Ok(Some(batch))
    }
}

/// One loader per dataset of `data` over its `Split::Test` trajectories, augmentation off and
/// no mixture weights (the rest of `config` kept), sharing one worker pool. Datasets whose data
/// folder is absent, or whose test split yields no sample, are left out with a warning;
/// trajectories the index skips are warned about (or refused, per `samples.bad_trajectory`).
pub fn test_loaders(
    root: &Path,
    data: &DataConfig,
    samples: &SampleConfig,
    config: LoaderConfig,
    seed: u64,
    device: Device,
) -> anyhow::Result<Vec<(String, Loader)>> {
    let config = LoaderConfig {
        augment: AugmentConfig::none(),
        dataset_weights: None,
        ..config
    };
    let workers = pool(config.workers)?;
    let mut out = Vec::new();
    for (name, ds) in &data.datasets {
        let folder = root.join(&ds.data_folder);
        if !folder.exists() {
            eprintln!(
                "warning: {}; no test loader for it",
                super::sample::missing_dataset(name, &folder)
            );
            continue;
        }
        let one = DataConfig {
            datasets: BTreeMap::from([(name.clone(), ds.clone())]),
        };
        let (index, skipped) = SampleIndex::build(root, &one, samples, Split::Test)
            .with_context(|| format!("test split of dataset '{name}'"))?;
        for p in &skipped {
            eprintln!("warning: test split of '{name}': {p}");
        }
        if index.is_empty() {
            eprintln!("warning: dataset '{name}' has no test samples; no test loader for it");
            continue;
        }
        let loader = Loader::with_pool(
            index,
            &one,
            config.clone(),
            seed,
            device.clone(),
            workers.clone(),
        )
        .with_context(|| format!("test loader of dataset '{name}'"))?;
        out.push((name.clone(), loader));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fused_flip_normalize_is_bit_identical() {
        let src: Vec<f32> = (0..3 * 4 * 5).map(|v| v as f32 / 60.0).collect();
        for flip in [false, true] {
            let mut want = src.clone();
            if flip {
                crate::data::augment::flip_horizontal(&mut want, 5);
            }
            normalize(&mut want);
            let mut got = vec![0f32; src.len()];
            copy_normalized(&src, &mut got, 5, flip);
            assert_eq!(got, want);
        }
    }

    #[test]
    fn apportion_by_largest_remainder() {
        assert_eq!(apportion(10, &[1.0, 1.0, 1.0]), vec![4, 3, 3]);
        assert_eq!(apportion(10, &[0.0, 1.0, 3.0]), vec![0, 3, 7]);
        assert_eq!(apportion(7, &[2.0, 0.0, 0.0]), vec![7, 0, 0]);
        assert_eq!(apportion(5, &[1.0, 1.0]).iter().sum::<usize>(), 5);
    }

    #[test]
    fn config_defaults_and_toml() {
        let c: LoaderConfig = toml::from_str(
            "workers = 2\n[augment.blur]\nenabled = true\n[dataset_weights]\na = 1.0\n",
        )
        .unwrap();
        assert_eq!(c.workers, 2);
        assert!(c.augment.blur.enabled && c.augment.flip.enabled);
        assert_eq!(c.image_size, [192, 192]);
        assert_eq!(c.crop_aspect, Some(4.0 / 3.0));
        assert!(toml::from_str::<LoaderConfig>("workrs = 2").is_err());
        assert!(toml::from_str::<LoaderConfig>("corrupt_image = \"fail\"").is_ok());
        let bad = LoaderConfig {
            image_size: [0, 3],
            ..LoaderConfig::default()
        };
        assert!(bad.validate().unwrap_err().contains("image_size"));
    }
}
