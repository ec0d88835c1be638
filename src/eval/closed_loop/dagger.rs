//! DAgger drives: the expert's answer in the states a trained model drives itself into.
//!
//! Behaviour cloning from recordings shows the model only the states the expert visits. In
//! closed loop its small errors take it elsewhere (in the rooms: straight on where the route
//! bends in an open room), and nothing in the data says what to do there. DAgger (Ross et al.,
//! 2011) drives the model, asks the expert in the states it visited, and trains on both.
//!
//! Here, per training route world: one closed-loop trial of the model (Algorithm 1, as
//! `vista-sim` runs it); from a few of the poses it reached, the expert's way back onto the
//! recorded route ([`drive_back`]) at the cell's speed and rate, starting at the speed the
//! model had there. Each drive is written in the GNM
//! layout as one trajectory: the model's last `prefix` poses, then the expert from that pose on,
//! so the first samples with a full context see what the model saw on its way there, and the
//! labels after it are the expert's. The world seeds are the training preset's, never an
//! evaluation seed.

use std::path::Path;

use anyhow::{Context as _, Result};
use burn::tensor::Device;
use rayon::prelude::*;

use super::{build_map, run_trial, Cell, TrialOptions};
use crate::data::synth::write::{self, DatasetConfig};
use crate::eval::load_checkpoint;
use crate::geometry::distance;
use crate::nav::{Navigator, VistaPredictor};
use crate::rng::SplitMix64;
use crate::sim::drive::drive_back;
use crate::sim::{mean_step, render, DriveParams, Pose, Scenario, ScenarioKind, World};

/// How many drives, of what length, from which poses.
#[derive(Debug, Clone)]
pub struct DaggerConfig {
    /// Expert drives per world, from poses spread over the model's trial.
    pub starts_per_world: usize,
    /// Only from the last this many ticks of a trial that failed (collision or incomplete),
    /// and none from a success: the states where the model's own errors took it. None: spread
    /// over every trial.
    pub tail_ticks: Option<usize>,
    /// The model's own poses kept before each expert drive (the first context).
    pub prefix: usize,
    /// At most this many expert frames per drive.
    pub frames: usize,
    /// The expert drives at the cell's v_max and f_ctrl with these other parameters.
    pub drive: DriveParams,
    pub jpeg_quality: u8,
    pub seed: u64,
}

/// What was written.
#[derive(Debug, Clone)]
pub struct DaggerReport {
    pub worlds: usize,
    /// Of the worlds' trials: reached the goal, collided.
    pub successes: usize,
    pub collisions: usize,
    pub trajectories: usize,
    pub frames: usize,
    /// Starts the expert could not drive back from (too close to a wall to turn).
    pub skipped: usize,
}

/// Drives `checkpoint` once in each of `worlds` under `cell`, then writes the expert drives
/// from its poses as dataset `name` under `root` (frames, `traj_data.pkl`, splits, and an
/// entry in `root/data_config.toml`). Map folders go to `root/.dagger_maps` and are removed.
#[allow(clippy::too_many_arguments)]
pub fn collect(
    checkpoint: &Path,
    worlds: &[(ScenarioKind, u64)],
    cell: &Cell,
    opts: &TrialOptions,
    cfg: &DaggerConfig,
    root: &Path,
    name: &str,
    device: &Device,
    on_world: &(dyn Fn(&str) + Sync),
) -> Result<DaggerReport> {
    anyhow::ensure!(
        cfg.starts_per_world >= 1,
        "dagger: starts per world must be ≥ 1"
    );
    anyhow::ensure!(
        cfg.prefix >= 1 && cfg.frames >= 8,
        "dagger: prefix must be ≥ 1 and frames ≥ 8"
    );
    let out = root.join(name);
    anyhow::ensure!(
        !out.exists(),
        "dagger: {} exists; remove it or choose another --name",
        out.display()
    );
    let (model, model_cfg, frames) = load_checkpoint(checkpoint, device)?;
    let opts = TrialOptions {
        frames,
        keep_path: true,
        ..opts.clone()
    };
    let drive = DriveParams {
        speed: cell.max_linear_velocity as f64,
        rate_hz: cell.control_rate as f64,
        ..cfg.drive.clone()
    };
    let maps = root.join(".dagger_maps");
    // One world at a time per thread: a trial, then its expert drives.
    let per_world: Vec<WorldDrives> = worlds
        .par_iter()
        .enumerate()
        .map(|(w, &(kind, seed))| -> Result<WorldDrives> {
            let scenario = Scenario::new(kind, seed)?;
            let map = build_map(&scenario, &opts.camera, &maps.join(format!("{w}")), 0.5, 90)?;
            let images = map.topomap()?.load_images(&opts.frames)?;
            let mut predictor =
                VistaPredictor::new(model.clone(), &model_cfg, images, device.clone())?;
            predictor.precompute_map()?;
            let mut nav = Navigator::new(predictor, cell.nav_config(&opts.nav))?;
            let trial = run_trial(&mut nav, &scenario, &map, cell, 0, &opts)?;
            let _ = std::fs::remove_dir_all(maps.join(format!("{w}")));
            let path: Vec<Pose> = trial
                .path
                .iter()
                .map(|p| Pose {
                    x: p[0] as f64,
                    y: p[1] as f64,
                    yaw: p[2] as f64,
                })
                .collect();
            let mut rng = SplitMix64::derive(cfg.seed, &[seed]);
            let mut drives = vec![];
            let mut skipped = 0;
            let failed = trial.metrics.outcome != super::Outcome::Success;
            let first = first_start_tick(path.len(), cfg.prefix, cfg.tail_ticks, failed);
            for i in start_ticks(path.len(), first, cfg.starts_per_world, &mut rng) {
                let start = path[i];
                // The model's speed over its last control period (at rest at tick 0, which
                // only a prefix of 0 offers).
                let speed = i.checked_sub(1).map_or(0.0, |j| {
                    distance([start.x, start.y], [path[j].x, path[j].y]) * drive.rate_hz
                });
                // Rejoin a little ahead of the nearest recorded pose, so that a robot past a
                // bend is sent on along the route, not back to the bend.
                let rejoin = (nearest(&scenario.recording, start) + REJOIN_AHEAD)
                    .min(scenario.recording.len().saturating_sub(2));
                match drive_back(
                    &scenario.world,
                    &drive,
                    &scenario.recording,
                    rejoin,
                    start,
                    speed,
                    cfg.frames,
                    &mut rng,
                ) {
                    Ok(expert) => {
                        let mut poses = path[i.saturating_sub(cfg.prefix)..i].to_vec();
                        poses.extend(expert);
                        drives.push(poses);
                    }
                    Err(_) => skipped += 1,
                }
            }
            on_world(&format!(
                "{kind} {seed}: {:?}, {:.1} m driven, {} expert drives",
                trial.metrics.outcome,
                trial.metrics.path_length_m,
                drives.len()
            ));
            Ok(WorldDrives {
                world: scenario.world,
                success: !failed,
                collision: trial.metrics.outcome == super::Outcome::Collision,
                drives,
                skipped,
            })
        })
        .collect::<Result<_>>()?;
    let _ = std::fs::remove_dir_all(&maps);

    // (name, world, poses): the worlds built for the trials render their drives.
    let jobs: Vec<(String, &World, &Vec<Pose>)> = per_world
        .iter()
        .flat_map(|w| w.drives.iter().map(move |d| (&w.world, d)))
        .enumerate()
        .map(|(t, (world, d))| (format!("traj_{t:04}"), world, d))
        .collect();
    let camera = opts.camera;
    let written: Vec<(f64, usize)> = jobs
        .par_iter()
        .map(|(traj, world, poses)| -> Result<(f64, usize)> {
            write::write_trajectory(&out.join(traj), poses, cfg.jpeg_quality, |p| {
                render(world, p, &camera)
            })?;
            let steps = poses.len() - 1;
            Ok((mean_step(poses) * steps as f64, steps))
        })
        .collect::<Result<_>>()?;
    let names: Vec<String> = jobs.iter().map(|j| j.0.clone()).collect();
    anyhow::ensure!(
        !names.is_empty(),
        "dagger: no expert drive could be written"
    );
    write::write_splits(root, name, &names, cfg.seed)?;
    let length: f64 = written.iter().map(|w| w.0).sum();
    let steps: usize = written.iter().map(|w| w.1).sum();
    write::add_to_data_config(
        root,
        &DatasetConfig {
            name: name.to_owned(),
            processed_rate_hz: drive.rate_hz,
            min_rate_hz: 2.0f64.min(drive.rate_hz),
            metric_waypoint_spacing: length / steps.max(1) as f64,
        },
    )
    .with_context(|| format!("adding {name} to {}", root.display()))?;
    Ok(DaggerReport {
        worlds: worlds.len(),
        successes: per_world.iter().filter(|w| w.success).count(),
        collisions: per_world.iter().filter(|w| w.collision).count(),
        trajectories: names.len(),
        frames: steps + names.len(),
        skipped: per_world.iter().map(|w| w.skipped).sum(),
    })
}

/// Recorded poses past the nearest one where the expert rejoins (the recording runs at 4 Hz
/// and 0.4 m/s by default: about 0.4 m).
const REJOIN_AHEAD: usize = 4;

struct WorldDrives {
    world: World,
    success: bool,
    collision: bool,
    drives: Vec<Vec<Pose>>,
    skipped: usize,
}

/// The first tick a drive may start from in a trial of `len` ticks: after the prefix, and with
/// `tail` ticks only in the last `tail` before [`start_ticks`]' end of a failed trial (`len`,
/// i.e. none, for a success).
pub fn first_start_tick(len: usize, prefix: usize, tail: Option<usize>, failed: bool) -> usize {
    match tail {
        None => prefix,
        Some(_) if !failed => len,
        Some(t) => prefix.max(len.saturating_sub(t + 2)),
    }
}

/// Up to `n` distinct ticks in `first..len`, one drawn in each of `n` equal stretches, the
/// last stretch ending 2 ticks before the end (the pose a collision ends at is against the
/// wall; a second before it the expert can still turn away).
pub fn start_ticks(len: usize, first: usize, n: usize, rng: &mut SplitMix64) -> Vec<usize> {
    let end = len.saturating_sub(2);
    if end <= first {
        return vec![];
    }
    let span = end - first;
    let mut out: Vec<usize> = (0..n)
        .map(|j| {
            let lo = first + span * j / n;
            let hi = (first + span * (j + 1) / n).max(lo + 1);
            lo + rng.below((hi - lo) as u64) as usize
        })
        .collect();
    out.dedup();
    out
}

/// The index of the recorded pose nearest to `p` (where the expert rejoins the route).
fn nearest(route: &[Pose], p: Pose) -> usize {
    let d = |q: &Pose| distance([q.x, q.y], [p.x, p.y]);
    (0..route.len())
        .min_by(|&a, &b| d(&route[a]).total_cmp(&d(&route[b])))
        .unwrap_or(0)
        .min(route.len().saturating_sub(2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn start_ticks_spread_over_the_trial() {
        let mut rng = SplitMix64::new(1);
        let t = start_ticks(100, 8, 4, &mut rng);
        assert_eq!(t.len(), 4);
        for (j, &i) in t.iter().enumerate() {
            let lo = 8 + 90 * j / 4;
            assert!((lo..lo + 23).contains(&i), "{t:?}");
            assert!(i < 98);
        }
        assert!(start_ticks(9, 8, 4, &mut rng).is_empty());
        assert_eq!(start_ticks(11, 8, 4, &mut rng), vec![8]);
        // Only the last 20 ticks before the end of a failed trial; nothing from a success.
        assert_eq!(first_start_tick(100, 8, None, true), 8);
        assert_eq!(first_start_tick(100, 8, Some(20), true), 78);
        assert_eq!(first_start_tick(20, 8, Some(20), true), 8);
        assert!(
            start_ticks(100, first_start_tick(100, 8, Some(20), false), 4, &mut rng).is_empty()
        );
        let t = start_ticks(100, first_start_tick(100, 8, Some(20), true), 6, &mut rng);
        assert!(
            t.len() >= 4 && t.iter().all(|&i| (78..98).contains(&i)),
            "{t:?}"
        );
    }
}
