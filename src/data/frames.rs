//! Frames at model resolution: decode one image file (RGB, or 8/16-bit depth), centre-crop it
//! to the configured aspect, resize it with the shared [`crate::preprocess`] resize, and keep the
//! result in a byte-bounded cache so that overlapping samples (a frame is an observation of k
//! samples and the goal of up to `max_goal` more) decode it once.
//!
//! A frame here is planar `[3, H, W]` f32 in [0, 1], *before* ImageNet normalization: the
//! augmentations (colour jitter, dropout fill) are defined on [0, 1] pixels, and the cache must
//! hold what every sample can start from.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use image::DynamicImage;

use super::config::{DepthScale, ImageKind};
use crate::preprocess::{resize_planar, rgb_to_planar};

/// How files become model-input frames; fixed for one loader (the cache key is the path alone).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameSpec {
    /// (H, W) of the output.
    pub size: [usize; 2],
    /// Width/height to centre-crop to before resizing; `None` resizes the whole image.
    pub crop_aspect: Option<f64>,
}

/// Why a file gave no frame.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The file cannot be read or does not decode: a bad file, skippable per policy.
    #[error("corrupt image {}: {message}", path.display())]
    Corrupt { path: PathBuf, message: String },
    /// The file decodes but is not what the data config says (e.g. an 8-bit file in a
    /// `depth16` dataset): a configuration error, never skipped.
    #[error("image {} does not match image_kind = \"{kind}\": {message}", path.display())]
    WrongKind {
        path: PathBuf,
        kind: &'static str,
        message: String,
    },
}

impl FrameError {
    pub fn path(&self) -> &Path {
        match self {
            FrameError::Corrupt { path, .. } | FrameError::WrongKind { path, .. } => path,
        }
    }
}

fn kind_name(kind: ImageKind) -> &'static str {
    match kind {
        ImageKind::Rgb => "rgb",
        ImageKind::Depth8 => "depth8",
        ImageKind::Depth16 => "depth16",
    }
}

/// The centred window `(x0, y0, w, h)` of a `w × h` image with aspect `aspect` (width/height):
/// the largest such window, rounded to whole pixels, at least 1×1.
pub fn centre_crop(w: usize, h: usize, aspect: f64) -> (usize, usize, usize, usize) {
    let (wf, hf) = (w as f64, h as f64);
    if wf / hf > aspect {
        let cw = ((hf * aspect).round() as usize).clamp(1, w);
        ((w - cw) / 2, 0, cw, h)
    } else {
        let ch = ((wf / aspect).round() as usize).clamp(1, h);
        (0, (h - ch) / 2, w, ch)
    }
}

/// Copies the `(x0, y0, cw, ch)` window of an interleaved image with `c` channels.
fn crop_interleaved<T: Copy>(
    px: &[T],
    w: usize,
    c: usize,
    (x0, y0, cw, ch): (usize, usize, usize, usize),
) -> Vec<T> {
    let mut out = Vec::with_capacity(cw * ch * c);
    for y in y0..y0 + ch {
        let row = (y * w + x0) * c;
        out.extend_from_slice(&px[row..row + cw * c]);
    }
    out
}

/// Seconds spent, split as the loader bench reports them.
#[derive(Debug, Default)]
pub(crate) struct FrameTimers {
    /// File read + JPEG/PNG decode.
    pub decode_ns: AtomicU64,
    /// Crop, u8 → f32 and resize.
    pub resize_ns: AtomicU64,
}

fn add(t: &AtomicU64, since: Instant) {
    t.fetch_add(since.elapsed().as_nanos() as u64, Ordering::Relaxed);
}

/// Reads and decodes `path` (format guessed from its bytes, not its name).
pub fn decode_file(path: &Path) -> Result<DynamicImage, FrameError> {
    let corrupt = |message: String| FrameError::Corrupt {
        path: path.to_owned(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| corrupt(e.to_string()))?;
    image::load_from_memory(&bytes).map_err(|e| corrupt(e.to_string()))
}

/// [`frame_from_image_scaled`] with the default [`DepthScale`] (millimetres, 10 m = 1.0).
pub fn frame_from_image(
    img: &DynamicImage,
    kind: ImageKind,
    spec: &FrameSpec,
    path: &Path,
) -> Result<Vec<f32>, FrameError> {
    frame_from_image_scaled(img, kind, DepthScale::default(), spec, path)
}

/// A decoded image → `[3, H, W]` in [0, 1]: crop, convert, resize. Depth images are scaled
/// (8-bit: /255; 16-bit: metric, `clamp(count · unit_m / max_m, 0, 1)`, since a 16-bit PNG in
/// millimetres divided by its full range 65535 would put 0–10 m in the darkest 15%), resized as
/// one channel and replicated to three, so a depth frame enters the RGB encoder as a grey image.
pub fn frame_from_image_scaled(
    img: &DynamicImage,
    kind: ImageKind,
    depth: DepthScale,
    spec: &FrameSpec,
    path: &Path,
) -> Result<Vec<f32>, FrameError> {
    let [oh, ow] = spec.size;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let window = spec
        .crop_aspect
        .map(|a| centre_crop(w, h, a))
        .unwrap_or((0, 0, w, h));
    let (cw, ch) = (window.2, window.3);
    let whole = window == (0, 0, w, h);
    let wrong = |message: String| FrameError::WrongKind {
        path: path.to_owned(),
        kind: kind_name(kind),
        message,
    };
    let grey = |plane: Vec<f32>| {
        let one = resize_planar(&plane, 1, ch, cw, oh, ow);
        let mut out = Vec::with_capacity(3 * oh * ow);
        for _ in 0..3 {
            out.extend_from_slice(&one);
        }
        out
    };
    match kind {
        ImageKind::Rgb => {
            let rgb = img.to_rgb8();
            let px = if whole {
                rgb.into_raw()
            } else {
                crop_interleaved(rgb.as_raw(), w, 3, window)
            };
            let planar = rgb_to_planar(&px, cw, ch);
            Ok(resize_planar(&planar, 3, ch, cw, oh, ow))
        }
        ImageKind::Depth8 => {
            let DynamicImage::ImageLuma8(g) = img else {
                return Err(wrong(format!(
                    "expected an 8-bit single-channel image, found {:?}",
                    img.color()
                )));
            };
            let px = if whole {
                g.as_raw().clone()
            } else {
                crop_interleaved(g.as_raw(), w, 1, window)
            };
            Ok(grey(px.iter().map(|&v| v as f32 / 255.0).collect()))
        }
        ImageKind::Depth16 => {
            let DynamicImage::ImageLuma16(g) = img else {
                return Err(wrong(format!(
                    "expected a 16-bit single-channel image, found {:?}",
                    img.color()
                )));
            };
            let px = if whole {
                g.as_raw().clone()
            } else {
                crop_interleaved(g.as_raw(), w, 1, window)
            };
            let per_count = (depth.unit_m / depth.max_m) as f32;
            Ok(grey(
                px.iter()
                    .map(|&v| (v as f32 * per_count).clamp(0.0, 1.0))
                    .collect(),
            ))
        }
    }
}

/// [`decode_file`] then [`frame_from_image_scaled`], timing each part.
pub(crate) fn load_frame(
    path: &Path,
    kind: ImageKind,
    depth: DepthScale,
    spec: &FrameSpec,
    timers: &FrameTimers,
) -> Result<Vec<f32>, FrameError> {
    let t0 = Instant::now();
    let img = decode_file(path)?;
    add(&timers.decode_ns, t0);
    let t1 = Instant::now();
    let frame = frame_from_image_scaled(&img, kind, depth, spec, path)?;
    add(&timers.resize_ns, t1);
    Ok(frame)
}

/// Counters of a [`FrameCache`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheStats {
    pub hits: u64,
    pub misses: u64,
    pub evictions: u64,
    /// Bytes held now (frame data plus a per-entry overhead).
    pub bytes: usize,
    pub entries: usize,
}

struct CacheInner {
    map: HashMap<PathBuf, (Arc<[f32]>, u64)>,
    /// Last-use tick → path: the first entry is the least recently used.
    lru: BTreeMap<u64, PathBuf>,
    tick: u64,
    bytes: usize,
}

/// Least-recently-used cache of frames, bounded by bytes. Frames are shared (`Arc`) so a hit
/// costs a reference count, not a copy, and an evicted frame still in use stays valid.
///
/// Values never depend on what is cached (a frame is a pure function of its file), so the
/// cache cannot make batches differ between worker counts or runs.
pub struct FrameCache {
    capacity: usize,
    inner: Mutex<CacheInner>,
    hits: AtomicU64,
    misses: AtomicU64,
    evictions: AtomicU64,
}

impl FrameCache {
    /// Bytes charged per entry beyond the frame data (map/LRU nodes and the path), so that a
    /// bound on bytes also bounds the entry count for tiny frames.
    pub const ENTRY_OVERHEAD: usize = 128;

    pub fn new(capacity_bytes: usize) -> Self {
        FrameCache {
            capacity: capacity_bytes,
            inner: Mutex::new(CacheInner {
                map: HashMap::new(),
                lru: BTreeMap::new(),
                tick: 0,
                bytes: 0,
            }),
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
            evictions: AtomicU64::new(0),
        }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    fn cost(path: &Path, frame: &[f32]) -> usize {
        std::mem::size_of_val(frame) + path.as_os_str().len() + Self::ENTRY_OVERHEAD
    }

    /// The cached frame of `path`, marking it most recently used.
    pub fn get(&self, path: &Path) -> Option<Arc<[f32]>> {
        let mut g = self.inner.lock().unwrap();
        let inner = &mut *g;
        inner.tick += 1;
        let tick = inner.tick;
        match inner.map.get_mut(path) {
            Some((frame, last)) => {
                inner.lru.remove(last);
                *last = tick;
                inner.lru.insert(tick, path.to_owned());
                self.hits.fetch_add(1, Ordering::Relaxed);
                Some(frame.clone())
            }
            None => {
                self.misses.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }

    /// Stores a frame, evicting least recently used ones until the bound holds. A frame larger
    /// than the whole bound is not stored.
    pub fn insert(&self, path: &Path, frame: Arc<[f32]>) {
        let cost = Self::cost(path, &frame);
        if cost > self.capacity {
            return;
        }
        let mut g = self.inner.lock().unwrap();
        let inner = &mut *g;
        inner.tick += 1;
        let tick = inner.tick;
        if let Some((old, last)) = inner.map.insert(path.to_owned(), (frame, tick)) {
            // Two workers decoded the same frame at once: keep one copy.
            inner.lru.remove(&last);
            inner.bytes -= Self::cost(path, &old);
        }
        inner.lru.insert(tick, path.to_owned());
        inner.bytes += cost;
        while inner.bytes > self.capacity {
            let Some((_, victim)) = inner.lru.pop_first() else {
                break;
            };
            if let Some((f, _)) = inner.map.remove(&victim) {
                inner.bytes -= Self::cost(&victim, &f);
                self.evictions.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// The cached frame, or `load()`'s result (stored). Errors are not cached.
    pub fn get_or_load<E>(
        &self,
        path: &Path,
        load: impl FnOnce() -> Result<Vec<f32>, E>,
    ) -> Result<Arc<[f32]>, E> {
        if let Some(f) = self.get(path) {
            return Ok(f);
        }
        let frame: Arc<[f32]> = load()?.into();
        self.insert(path, frame.clone());
        Ok(frame)
    }

    pub fn stats(&self) -> CacheStats {
        let g = self.inner.lock().unwrap();
        CacheStats {
            hits: self.hits.load(Ordering::Relaxed),
            misses: self.misses.load(Ordering::Relaxed),
            evictions: self.evictions.load(Ordering::Relaxed),
            bytes: g.bytes,
            entries: g.map.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(v: f32, n: usize) -> Arc<[f32]> {
        vec![v; n].into()
    }

    #[test]
    fn crop_windows() {
        // 4:3 already: whole image.
        assert_eq!(centre_crop(160, 120, 4.0 / 3.0), (0, 0, 160, 120));
        // 16:9 1280×720 → 960×720 centred.
        assert_eq!(centre_crop(1280, 720, 4.0 / 3.0), (160, 0, 960, 720));
        // Portrait 90×160 to square → 90×90 centred vertically.
        assert_eq!(centre_crop(90, 160, 1.0), (0, 35, 90, 90));
    }

    #[test]
    fn cache_stays_within_its_bound_and_evicts_lru() {
        let n = 1000; // 4000 bytes of data per frame
        let one = FrameCache::cost(Path::new("a"), &frame(0.0, n));
        let cache = FrameCache::new(3 * one);
        for (i, p) in ["a", "b", "c"].iter().enumerate() {
            cache.insert(Path::new(p), frame(i as f32, n));
        }
        assert_eq!(cache.stats().entries, 3);
        // Touch "a" so "b" is the least recently used; "d" must evict "b".
        assert!(cache.get(Path::new("a")).is_some());
        cache.insert(Path::new("d"), frame(3.0, n));
        let s = cache.stats();
        assert!(s.bytes <= cache.capacity(), "{s:?}");
        assert_eq!((s.entries, s.evictions), (3, 1));
        assert!(cache.get(Path::new("b")).is_none());
        assert_eq!(cache.get(Path::new("a")).unwrap()[0], 0.0);
        assert_eq!(cache.get(Path::new("d")).unwrap()[0], 3.0);
        // Re-inserting a present key does not double-count it.
        cache.insert(Path::new("d"), frame(3.0, n));
        assert_eq!(cache.stats().bytes, 3 * one);
        // A frame larger than the bound is refused, the rest untouched.
        cache.insert(Path::new("big"), frame(0.0, 4 * n));
        assert_eq!(cache.stats().entries, 3);
        assert!(FrameCache::new(0)
            .get_or_load::<()>(Path::new("x"), || Ok(vec![1.0]))
            .is_ok());
    }

    #[test]
    fn depth16_in_millimetres_is_scaled_by_the_metric_range() {
        // A hand-made 4×1 16-bit PNG: 0, 1 m, 5 m and 20 m in millimetres. With 10 m = 1.0 they
        // are 0, 0.1, 0.5 and 1 (clamped); /65535 would give 0, 0.015, 0.076, 0.305.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("0.png");
        let mm = [0u16, 1000, 5000, 20000];
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(4, 1, |x, _| {
            image::Luma([mm[x as usize]])
        })
        .save(&path)
        .unwrap();
        let img = decode_file(&path).unwrap();
        let spec = FrameSpec {
            size: [1, 4],
            crop_aspect: None,
        };
        let scale = DepthScale {
            unit_m: 0.001,
            max_m: 10.0,
        };
        let f = frame_from_image_scaled(&img, ImageKind::Depth16, scale, &spec, &path).unwrap();
        let want = resize_planar(&[0.0, 0.1, 0.5, 1.0], 1, 1, 4, 1, 4);
        assert_eq!(f.len(), 3 * 4);
        for c in 0..3 {
            for (g, w) in f[c * 4..(c + 1) * 4].iter().zip(&want) {
                assert!((g - w).abs() < 1e-6, "channel {c}: {f:?} vs {want:?}");
            }
        }
        assert!((want[1] - 0.1).abs() < 1e-6 && (want[2] - 0.5).abs() < 1e-6);
        // The default scale is the same (millimetres, 10 m); a 5 m range doubles the values.
        assert_eq!(
            frame_from_image(&img, ImageKind::Depth16, &spec, &path).unwrap(),
            f
        );
        let near = DepthScale {
            max_m: 5.0,
            ..scale
        };
        let g = frame_from_image_scaled(&img, ImageKind::Depth16, near, &spec, &path).unwrap();
        assert!(
            (g[1] - 0.2).abs() < 1e-6 && (g[2] - 1.0).abs() < 1e-6,
            "{g:?}"
        );
    }

    #[test]
    fn get_or_load_loads_once() {
        let cache = FrameCache::new(1 << 20);
        let mut calls = 0;
        for _ in 0..3 {
            let f = cache
                .get_or_load::<()>(Path::new("x"), || {
                    calls += 1;
                    Ok(vec![7.0; 10])
                })
                .unwrap();
            assert_eq!(f[9], 7.0);
        }
        assert_eq!(calls, 1);
        let s = cache.stats();
        assert_eq!((s.hits, s.misses), (2, 1));
        let err = cache.get_or_load(Path::new("y"), || Err("bad"));
        assert!(err.is_err() && cache.get(Path::new("y")).is_none());
    }
}
