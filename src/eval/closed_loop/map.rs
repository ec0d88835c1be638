//! A scenario's topological map, made the way a user makes one: the recorded drive is written
//! as a GNM run folder (`0.jpg …`, `traj_data.pkl`, as a robot's recorder or `vista-data synth`
//! writes it) and `nav::topomap::build_topomap` — what `vista-navigate --topomap-from RUN
//! --every-meters M` runs — keeps a node every M metres.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result};

use crate::data::synth::write::write_trajectory;
use crate::geometry::Point;
use crate::nav::topomap::{build_topomap, NodeRule, Topomap, TopomapMeta, TOPOMAP_META};
use crate::sim::{render, Camera, Scenario};

/// A map on disk and what `build_topomap` recorded about it.
#[derive(Debug, Clone)]
pub struct SimMap {
    /// The recorded run (GNM layout).
    pub run: PathBuf,
    /// The topological map folder (`0.jpg …`, `topomap.json`).
    pub dir: PathBuf,
    pub meta: TopomapMeta,
}

impl SimMap {
    pub fn len(&self) -> usize {
        self.meta.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.meta.frames.is_empty()
    }

    /// Node positions in the world frame (the recording's odometry is the world frame).
    pub fn node_positions(&self) -> Vec<Point> {
        self.meta.poses.iter().map(|p| [p[0], p[1]]).collect()
    }

    /// Where the goal image was taken: the last node (the paper's goal node −1).
    pub fn goal(&self) -> Point {
        let p = self.meta.poses.last().expect("a map has nodes");
        [p[0], p[1]]
    }

    /// The map folder as the navigator opens it.
    pub fn topomap(&self) -> Result<Topomap> {
        Topomap::open(&self.dir)
    }
}

/// Writes the scenario's recorded drive under `out/run` with `camera` and builds the map in
/// `out/topomap` with a node every `every_m` metres. An existing map there is replaced.
pub fn build_map(
    scenario: &Scenario,
    camera: &Camera,
    out: &Path,
    every_m: f64,
    jpeg_quality: u8,
) -> Result<SimMap> {
    camera.validate()?;
    let run = out.join("run");
    if run.exists() {
        std::fs::remove_dir_all(&run).with_context(|| format!("removing {}", run.display()))?;
    }
    write_trajectory(&run, &scenario.recording, jpeg_quality, |p| {
        render(&scenario.world, p, camera)
    })
    .with_context(|| format!("writing the recorded drive to {}", run.display()))?;
    let dir = out.join("topomap");
    let meta = build_topomap(&run, &dir, NodeRule::EveryMeters(every_m), true)
        .with_context(|| format!("building the topological map in {}", dir.display()))?;
    anyhow::ensure!(
        meta.frames.len() >= 2,
        "{}: the map has {} node(s); the route is shorter than --every-meters {every_m}",
        dir.join(TOPOMAP_META).display(),
        meta.frames.len()
    );
    Ok(SimMap { run, dir, meta })
}
