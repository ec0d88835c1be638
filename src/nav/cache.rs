//! Feature cache for navigation: projected encoder tokens per camera frame and per map node.
//!
//! Why: the authors' deployment re-encodes the k context frames and the goal image for every
//! candidate every step — (k + 1)·(2r + 2) = 36 ViT passes at r = 2 — although in a step only
//! one camera frame is new and the map never changes. The encoder (and projector) is a pure
//! per-image function, so its tokens can be computed once per frame and per node and the
//! decoder batch assembled by stacking them; the result is the same numbers.

use std::collections::{HashMap, HashSet};

use anyhow::{bail, Result};
use burn::tensor::Tensor;

use crate::model::vista::FrameTokens;

/// What a cached token block belongs to. Frame ids and node indices live in separate spaces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Key {
    /// A camera frame by its navigator-assigned id.
    Frame(u64),
    /// A topological-map node by its index.
    Node(usize),
}

/// Encoder work done so far, to verify (and report) what the cache saves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CacheStats {
    /// Calls of the encoder (one batch each).
    pub encoder_calls: usize,
    /// Camera-frame images pushed through the encoder.
    pub frames_encoded: usize,
    /// Map-node images pushed through the encoder.
    pub nodes_encoded: usize,
    /// Lookups answered from the cache.
    pub hits: usize,
}

/// Tokens `[1, T, d]` per key on one token grid. Map nodes stay for the life of the cache
/// (bounded by the map); frames are dropped once they leave the observation context, since
/// navigator frame ids only increase and a dropped frame is never asked for again.
#[derive(Debug, Default)]
pub struct FeatureCache {
    entries: HashMap<Key, Tensor<3>>,
    grid: Option<(usize, usize)>,
    stats: CacheStats,
}

impl FeatureCache {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn stats(&self) -> CacheStats {
        self.stats
    }

    /// The projector grid of the cached tokens (None while empty).
    pub fn grid(&self) -> Option<(usize, usize)> {
        self.grid
    }

    pub fn contains(&self, key: Key) -> bool {
        self.entries.contains_key(&key)
    }

    /// Number of cached (frames, nodes).
    pub fn len(&self) -> (usize, usize) {
        let frames = self
            .entries
            .keys()
            .filter(|k| matches!(k, Key::Frame(_)))
            .count();
        (frames, self.entries.len() - frames)
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Makes every key in `keys` available, encoding all missing ones in a single call of
    /// `encode` (which gets the missing keys, each once, in first-appearance order, and must
    /// return their tokens `[M, T, d]` in that order).
    pub fn ensure<F>(&mut self, keys: &[Key], encode: F) -> Result<()>
    where
        F: FnOnce(&[Key]) -> Result<FrameTokens>,
    {
        let mut seen = HashSet::new();
        let mut missing = Vec::new();
        for &k in keys {
            if !seen.insert(k) {
                continue;
            }
            if self.entries.contains_key(&k) {
                self.stats.hits += 1;
            } else {
                missing.push(k);
            }
        }
        if missing.is_empty() {
            return Ok(());
        }
        let enc = encode(&missing)?;
        let [m, t, d] = enc.tokens.dims();
        if m != missing.len() {
            bail!(
                "encoder returned {m} token blocks for {} images",
                missing.len()
            );
        }
        if let Some(g) = self.grid {
            if g != enc.grid {
                bail!(
                    "encoder grid {:?} differs from the cached grid {g:?}",
                    enc.grid
                );
            }
        }
        self.grid = Some(enc.grid);
        self.stats.encoder_calls += 1;
        for (i, key) in missing.into_iter().enumerate() {
            match key {
                Key::Frame(_) => self.stats.frames_encoded += 1,
                Key::Node(_) => self.stats.nodes_encoded += 1,
            }
            let block = enc.tokens.clone().slice([i..i + 1, 0..t, 0..d]);
            self.entries.insert(key, block);
        }
        Ok(())
    }

    /// The cached tokens of `keys`, stacked `[len, T, d]` in the order given.
    pub fn stack(&self, keys: &[Key]) -> Result<Tensor<3>> {
        if keys.is_empty() {
            bail!("nothing to stack");
        }
        let blocks = keys
            .iter()
            .map(|k| match self.entries.get(k) {
                Some(t) => Ok(t.clone()),
                None => bail!("{k:?} is not in the feature cache"),
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Tensor::cat(blocks, 0))
    }

    /// Drops every cached camera frame whose id is not in `keep` (map nodes are kept).
    pub fn retain_frames(&mut self, keep: &[u64]) {
        self.entries.retain(|k, _| match k {
            Key::Frame(id) => keep.contains(id),
            Key::Node(_) => true,
        });
    }

    /// Forgets everything, including the statistics.
    pub fn clear(&mut self) {
        *self = Self::default();
    }
}
