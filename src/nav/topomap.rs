//! Topological maps on disk, and building one from a recorded run.
//!
//! Format (the authors' deployment convention, ViNT's `create_topomap.py`): a folder of node
//! images named by their index, `0.jpg`, `1.jpg`, … (`png`/`jpeg` too), numbered 0..N−1 without
//! gaps; node i is the i-th place along the route and the last node is the default goal. A
//! `topomap.json` beside them is optional metadata written by [`build_topomap`] (source run,
//! rule, which source frame each node is, its odometry pose); navigation only needs the images.
//!
//! Names must be canonical integers (`7.jpg`, not `07.jpg`) and the numbering gap-free: a typo
//! or a missing file would otherwise silently shift every later node and the goal.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context as _, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::data::frames::FrameSpec;
use crate::data::trajectory::{list_images, Trajectory};
use crate::geometry::distance;
use crate::model::vista::META_CROP_ASPECT;
use crate::model::weights::Metadata;

/// Metadata file [`build_topomap`] writes next to the node images.
pub const TOPOMAP_META: &str = "topomap.json";

/// Decodes an image file and prepares it for the encoder exactly as the training loader does
/// (centre crop to the checkpoint's aspect, antialiased resize, ImageNet normalization), so map
/// nodes, replayed frames and evaluation samples look like training frames.
pub fn load_frame(path: &Path, spec: &FrameSpec) -> Result<Vec<f32>> {
    let img = crate::data::frames::decode_file(path)?;
    prepare_frame(&img, spec, path)
}

/// The frames a checkpoint was trained on, from its metadata ([`META_CROP_ASPECT`], else the
/// training config's `data.loader.crop_aspect`). A file with neither (written before either
/// was recorded) gets the loader's default crop and a warning to print.
pub fn checkpoint_frames(meta: &Metadata, size: [usize; 2]) -> (FrameSpec, Option<String>) {
    let spec = |crop_aspect| FrameSpec { size, crop_aspect };
    if let Some(v) = meta.get(META_CROP_ASPECT) {
        if let Ok(crop) = serde_json::from_str::<Option<f64>>(v) {
            return (spec(crop), None);
        }
    }
    let train = meta
        .get("vista.train_config")
        .and_then(|t| t.parse::<toml::Table>().ok());
    if let Some(t) = train {
        // An absent key is the `None` a TOML writer leaves out: no crop.
        let crop = t
            .get("data")
            .and_then(|d| d.get("loader"))
            .and_then(|l| l.get("crop_aspect"))
            .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)));
        return (spec(crop), None);
    }
    let default = crate::data::loader::LoaderConfig::default().crop_aspect;
    (
        spec(default),
        Some(format!(
            "warning: the checkpoint records no crop aspect; using the loader's default ({})",
            default.map_or("none".to_string(), |a| format!("{a:.4}"))
        )),
    )
}

/// [`load_frame`]'s preparation of an image already in memory (a simulated camera frame);
/// `origin` names it in errors.
pub fn prepare_frame(
    img: &image::DynamicImage,
    spec: &FrameSpec,
    origin: &Path,
) -> Result<Vec<f32>> {
    use crate::data::frames::frame_from_image;
    let mut frame = frame_from_image(img, crate::data::config::ImageKind::Rgb, spec, origin)?;
    crate::preprocess::normalize(&mut frame);
    Ok(frame)
}

/// A topological map folder: node image paths in node order.
#[derive(Debug, Clone, PartialEq)]
pub struct Topomap {
    pub dir: PathBuf,
    pub nodes: Vec<PathBuf>,
}

impl Topomap {
    /// Lists the node images of `dir`, refusing gaps, duplicates (`3.jpg` and `3.png`) and
    /// non-canonical numeric names, each named in the error.
    pub fn open(dir: &Path) -> Result<Self> {
        let listing = list_images(dir)
            .with_context(|| format!("reading topological map {}", dir.display()))?;
        if let Some(d) = listing.duplicates.first() {
            bail!("{}: node {d} has more than one image file", dir.display());
        }
        if listing.frames.is_empty() {
            bail!(
                "{}: no node images (expected 0.jpg, 1.jpg, … or .png)",
                dir.display()
            );
        }
        if !listing.non_numeric.is_empty() {
            bail!(
                "{}: image files that are not node numbers: {} (nodes are named 0.jpg, 1.jpg, …)",
                dir.display(),
                listing.non_numeric.join(", ")
            );
        }
        let mut nodes = Vec::with_capacity(listing.frames.len());
        for (expected, (&n, name)) in listing.frames.iter().enumerate() {
            if n != expected {
                bail!(
                    "{}: node {expected} is missing (the next image is {name}); nodes must be numbered 0..N−1 without gaps",
                    dir.display()
                );
            }
            nodes.push(dir.join(name));
        }
        Ok(Self {
            dir: dir.to_owned(),
            nodes,
        })
    }

    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// Every node image through [`load_frame`] (in parallel), in node order.
    pub fn load_images(&self, spec: &FrameSpec) -> Result<Vec<Arc<[f32]>>> {
        self.nodes
            .par_iter()
            .map(|p| load_frame(p, spec).map(Arc::from))
            .collect()
    }
}

/// When a recorded run gets a new node.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeRule {
    /// A node each time the robot has travelled this many metres (odometry path length, so
    /// turning on the spot or standing still adds none) since the previous node.
    EveryMeters(f64),
    /// A node every `seconds`, the frames being `rate_hz` apart in time (a trajectory folder does
    /// not record its rate): node j is the first frame at or after time j·seconds.
    EverySeconds { seconds: f64, rate_hz: f64 },
}

impl NodeRule {
    fn validate(&self) -> Result<()> {
        let pos = |name: &str, v: f64| -> Result<()> {
            if !(v.is_finite() && v > 0.0) {
                bail!("{name} must be a finite positive number, got {v}");
            }
            Ok(())
        };
        match *self {
            NodeRule::EveryMeters(m) => pos("--every-meters", m),
            NodeRule::EverySeconds { seconds, rate_hz } => {
                pos("--every-seconds", seconds)?;
                pos("--rate", rate_hz)
            }
        }
    }
}

/// The source frames that become nodes, in order; frame 0 is always node 0.
///
/// Distances are accumulated segment by segment and compared with a 1e-9 m slack, so a node
/// exactly M metres on (as in hand-made tests) is taken at that frame, not one later.
pub fn pick_nodes(positions: &[[f64; 2]], rule: NodeRule) -> Result<Vec<usize>> {
    rule.validate()?;
    if positions.is_empty() {
        bail!("the run has no frames");
    }
    let mut nodes = vec![0];
    match rule {
        NodeRule::EveryMeters(m) => {
            let mut travelled = 0.0;
            for i in 1..positions.len() {
                travelled += distance(positions[i - 1], positions[i]);
                if travelled >= m - 1e-9 {
                    nodes.push(i);
                    travelled = 0.0;
                }
            }
        }
        NodeRule::EverySeconds { seconds, rate_hz } => {
            let frames_per_node = seconds * rate_hz;
            for j in 1.. {
                let f = (j as f64 * frames_per_node - 1e-9).ceil() as usize;
                if f >= positions.len() {
                    break;
                }
                if f > *nodes.last().unwrap() {
                    nodes.push(f);
                }
            }
        }
    }
    Ok(nodes)
}

/// What [`build_topomap`] wrote, also stored as `topomap.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TopomapMeta {
    /// The recorded run the nodes come from.
    pub source: PathBuf,
    pub rule: NodeRule,
    /// Source frame of each node.
    pub frames: Vec<usize>,
    /// Odometry `[x, y, yaw]` of each node in the run's frame (for plots and checks only).
    pub poses: Vec<[f64; 3]>,
}

/// Builds a map in `out` from the run folder `run` (GNM layout: numbered frames and
/// `traj_data.pkl`): the frames [`pick_nodes`] chooses are copied byte for byte as
/// `0.<ext>`, `1.<ext>`, … plus `topomap.json`. An `out` that already holds node images is refused
/// unless `overwrite`, which then removes only numbered images and `topomap.json`.
pub fn build_topomap(
    run: &Path,
    out: &Path,
    rule: NodeRule,
    overwrite: bool,
) -> Result<TopomapMeta> {
    let traj = Trajectory::load(run)
        .map_err(|e| anyhow::anyhow!("recorded run {}: {e}", run.display()))?;
    let frames = pick_nodes(&traj.positions, rule)?;
    prepare_map_dir(out, overwrite)?;
    for (node, &f) in frames.iter().enumerate() {
        let src = traj.image_path(f);
        let dst = out.join(format!("{node}.{}", traj.image_ext));
        std::fs::copy(&src, &dst)
            .with_context(|| format!("copying {} to {}", src.display(), dst.display()))?;
    }
    let meta = TopomapMeta {
        source: run.to_owned(),
        rule,
        poses: frames
            .iter()
            .map(|&f| [traj.positions[f][0], traj.positions[f][1], traj.yaws[f]])
            .collect(),
        frames,
    };
    write_meta(out, &meta)?;
    Ok(meta)
}

/// Creates `out` for a new map. One that already holds node images is refused unless
/// `overwrite`, which then removes only numbered images and `topomap.json`.
pub fn prepare_map_dir(out: &Path, overwrite: bool) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let existing = list_images(out).with_context(|| format!("reading {}", out.display()))?;
    if !existing.frames.is_empty() {
        if !overwrite {
            bail!(
                "{} already holds a map ({} node images); pass --overwrite to replace it",
                out.display(),
                existing.frames.len()
            );
        }
        for name in existing.frames.values() {
            let p = out.join(name);
            std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
        }
        let meta = out.join(TOPOMAP_META);
        if meta.exists() {
            std::fs::remove_file(&meta).with_context(|| format!("removing {}", meta.display()))?;
        }
    }
    Ok(())
}

/// Writes `topomap.json` through a temporary file, so a crash mid-write never leaves a torn one.
pub fn write_meta(out: &Path, meta: &TopomapMeta) -> Result<()> {
    let path = out.join(TOPOMAP_META);
    let tmp = out.join(format!(".{TOPOMAP_META}.tmp"));
    let json = serde_json::to_string_pretty(meta)?;
    std::fs::write(&tmp, json).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {

    #[test]
    fn checkpoint_frames_follow_the_recorded_crop() {
        let meta = |pairs: &[(&str, &str)]| -> Metadata {
            pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        };
        let size = [96, 96];
        let (s, w) = checkpoint_frames(&meta(&[(META_CROP_ASPECT, "1.5")]), size);
        assert_eq!((s.size, s.crop_aspect, w), (size, Some(1.5), None));
        let (s, w) = checkpoint_frames(&meta(&[(META_CROP_ASPECT, "null")]), size);
        assert_eq!((s.crop_aspect, w), (None, None));
        // Older checkpoints: the training config, where an absent key means no crop.
        let train = "[data.loader]\ncrop_aspect = 2.0\n";
        let (s, _) = checkpoint_frames(&meta(&[("vista.train_config", train)]), size);
        assert_eq!(s.crop_aspect, Some(2.0));
        let (s, w) = checkpoint_frames(&meta(&[("vista.train_config", "[data.loader]\n")]), size);
        assert_eq!((s.crop_aspect, w), (None, None));
        // Nothing recorded: the loader's default, with a warning.
        let (s, w) = checkpoint_frames(&Metadata::new(), size);
        assert_eq!(
            s.crop_aspect,
            crate::data::loader::LoaderConfig::default().crop_aspect
        );
        assert!(w.unwrap().contains("no crop aspect"));
    }

    use super::*;

    #[test]
    fn nodes_every_half_metre_on_uneven_steps() {
        // Steps 0.2, 0.2, 0.2 (0.6 ≥ 0.5 at frame 3), 0.5 (frame 4), 0.1, 0.1, 0.3 (frame 7),
        // then a stop (0 m) and 0.4: 0.4 < 0.5, no node.
        let xs = [0.0, 0.2, 0.4, 0.6, 1.1, 1.2, 1.3, 1.6, 1.6, 2.0];
        let p: Vec<[f64; 2]> = xs.iter().map(|&x| [x, 0.0]).collect();
        assert_eq!(
            pick_nodes(&p, NodeRule::EveryMeters(0.5)).unwrap(),
            vec![0, 3, 4, 7]
        );
    }

    #[test]
    fn nodes_every_seconds() {
        let p = vec![[0.0, 0.0]; 10];
        // 4 Hz, every 0.5 s → every 2 frames.
        let r = NodeRule::EverySeconds {
            seconds: 0.5,
            rate_hz: 4.0,
        };
        assert_eq!(pick_nodes(&p, r).unwrap(), vec![0, 2, 4, 6, 8]);
        // 6 Hz, every 0.75 s → 4.5 frames: times 0.75, 1.5 → frames ceil(4.5) = 5, 9.
        let r = NodeRule::EverySeconds {
            seconds: 0.75,
            rate_hz: 6.0,
        };
        assert_eq!(pick_nodes(&p, r).unwrap(), vec![0, 5, 9]);
        // Faster than the frames: every frame once.
        let r = NodeRule::EverySeconds {
            seconds: 0.1,
            rate_hz: 4.0,
        };
        assert_eq!(pick_nodes(&p[..4], r).unwrap(), vec![0, 1, 2, 3]);
        assert!(pick_nodes(&p, NodeRule::EveryMeters(0.0)).is_err());
    }
}
