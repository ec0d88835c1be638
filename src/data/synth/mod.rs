//! Synthetic datasets in the real GNM on-disk format, so training and the demo run without
//! downloading anything: robots of [`crate::sim`] drive its seeded worlds, the renderer draws
//! what they saw, and this module writes numpy-identical pickles ([`npy_pickle`]) in the GNM
//! folder layout ([`write`]). The world, renderer and drives live in `sim` because the
//! closed-loop evaluation renders the same worlds.
//!
//! Datasets differ in speed and recording rate the way GoStanford (~0.11 m/step),
//! SACSoN (~0.26) and TartanDrive (~0.8) do, which is the step-size variation VISTA targets.

pub mod npy_pickle;
pub mod write;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use rayon::prelude::*;

use crate::sim::drive::{self, mean_step, DriveParams, Planner};
use crate::sim::{render, Camera, World, WorldParams};

use crate::rng::SplitMix64;

/// Sizes of the generated data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// Seconds to generate: 3 datasets × 3 trajectories × 48 frames of 64×48, for tests.
    Tiny,
    /// The demo: 3 datasets, 26 trajectories of 160 frames (4,160 frames of 160×120).
    Demo,
    /// For real training runs: 3 datasets × 60 trajectories × 400 frames (72,000 frames).
    Large,
}

/// `vista-data synth`: generate the synthetic datasets.
#[derive(Debug, Clone, clap::Args)]
pub struct SynthArgs {
    /// Data root to write (`<out>/<dataset>/…`, `<out>/data_splits/…`, `<out>/data_config.toml`).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed for worlds, drives and splits; the same seed gives the same files.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = Preset::Demo)]
    pub preset: Preset,
    /// Trajectories per dataset (overrides the preset).
    #[arg(long)]
    pub trajectories: Option<usize>,
    /// Frames per trajectory (overrides the preset).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Image width and height in pixels (override the preset).
    #[arg(long)]
    pub width: Option<u32>,
    #[arg(long)]
    pub height: Option<u32>,
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
    /// Replace existing synthetic dataset folders, their splits and `data_config.toml`.
    #[arg(long)]
    pub overwrite: bool,
}

impl SynthArgs {
    /// Arguments for `preset` writing to `out`, everything else default.
    pub fn new(out: impl Into<PathBuf>, preset: Preset) -> Self {
        Self {
            out: out.into(),
            seed: 0,
            preset,
            trajectories: None,
            frames: None,
            width: None,
            height: None,
            jpeg_quality: 90,
            overwrite: false,
        }
    }
}

/// Everything that defines one synthetic dataset; public so a simulator can rebuild its world.
#[derive(Debug, Clone)]
pub struct DatasetSpec {
    pub name: String,
    pub world: WorldParams,
    pub drive: DriveParams,
    pub trajectories: usize,
    /// The rate below which the loader should not subsample (`min_rate_hz`).
    pub min_rate_hz: f64,
}

impl DatasetSpec {
    /// The world seed of this dataset under the run's seed.
    pub fn world_seed(&self, seed: u64) -> u64 {
        SplitMix64::named(seed, &format!("synth/dataset/{}", self.name)).next_u64()
    }
}

/// The datasets of a preset (before command-line overrides) and its camera.
pub fn preset_specs(preset: Preset) -> (Vec<DatasetSpec>, Camera) {
    let (traj, frames, cam) = match preset {
        Preset::Tiny => (
            [3, 3, 3],
            48,
            Camera {
                width: 64,
                height: 48,
                hfov: std::f64::consts::FRAC_PI_2,
            },
        ),
        Preset::Demo => ([10, 8, 8], 160, Camera::demo()),
        Preset::Large => ([60, 60, 60], 400, Camera::demo()),
    };
    let slow = DriveParams {
        speed: 0.5,
        speed_jitter: 0.3,
        accel: 0.8,
        lat_accel: 0.8,
        yaw_rate: 1.0,
        stop_prob: 0.3,
        stop_secs: (0.5, 2.0),
        speed_change_secs: 5.0,
        radius: 0.2,
        margin: 0.15,
        rate_hz: 4.0,
        frames,
    };
    let mid = DriveParams {
        speed: 1.85,
        speed_jitter: 0.25,
        accel: 1.5,
        lat_accel: 1.5,
        yaw_rate: 1.5,
        stop_prob: 0.2,
        stop_secs: (0.5, 1.5),
        speed_change_secs: 5.0,
        radius: 0.25,
        margin: 0.2,
        rate_hz: 6.0,
        frames,
    };
    let fast = DriveParams {
        speed: 4.4,
        speed_jitter: 0.2,
        accel: 2.5,
        lat_accel: 2.5,
        yaw_rate: 1.2,
        stop_prob: 0.1,
        stop_secs: (0.5, 1.0),
        speed_change_secs: 6.0,
        radius: 0.5,
        margin: 0.6,
        rate_hz: 4.0,
        frames,
    };
    let big_indoor = WorldParams {
        nx: 60,
        ny: 60,
        min_room: 10,
        door: 4,
        ..WorldParams::indoor()
    };
    let specs = vec![
        DatasetSpec {
            name: "synth_slow".into(),
            world: WorldParams::indoor(),
            drive: slow,
            trajectories: traj[0],
            min_rate_hz: 2.0,
        },
        DatasetSpec {
            name: "synth_mid".into(),
            world: big_indoor,
            drive: mid,
            trajectories: traj[1],
            min_rate_hz: 2.0,
        },
        DatasetSpec {
            name: "synth_fast".into(),
            world: WorldParams::yard(),
            drive: fast,
            trajectories: traj[2],
            min_rate_hz: 2.0,
        },
    ];
    (specs, cam)
}

/// What one dataset came out as.
#[derive(Debug, Clone)]
pub struct DatasetReport {
    pub name: String,
    pub trajectories: usize,
    pub train: usize,
    pub test: usize,
    pub frames: usize,
    pub rate_hz: f64,
    /// Measured mean metres per frame (written as `metric_waypoint_spacing`).
    pub mean_step_m: f64,
}

/// What [`run`] wrote.
#[derive(Debug, Clone)]
pub struct SynthReport {
    pub root: PathBuf,
    pub datasets: Vec<DatasetReport>,
    pub frames: usize,
    pub seconds: f64,
}

impl std::fmt::Display for SynthReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "wrote {} frames to {} in {:.1} s",
            self.frames,
            self.root.display(),
            self.seconds
        )?;
        for d in &self.datasets {
            writeln!(
                f,
                "  {:<12} {:>3} trajectories ({} train / {} test), {:>6} frames at {} Hz, {:.3} m/frame",
                d.name, d.trajectories, d.train, d.test, d.frames, d.rate_hz, d.mean_step_m
            )?;
        }
        Ok(())
    }
}

fn resolve_args(args: &SynthArgs) -> anyhow::Result<(Vec<DatasetSpec>, Camera)> {
    let (mut specs, mut cam) = preset_specs(args.preset);
    if let Some(n) = args.trajectories {
        anyhow::ensure!(
            (1..=100_000).contains(&n),
            "--trajectories must be in 1..=100000"
        );
        specs.iter_mut().for_each(|s| s.trajectories = n);
    }
    if let Some(n) = args.frames {
        anyhow::ensure!(
            (2..=1_000_000).contains(&n),
            "--frames must be in 2..=1000000"
        );
        specs.iter_mut().for_each(|s| s.drive.frames = n);
    }
    cam.width = args.width.unwrap_or(cam.width);
    cam.height = args.height.unwrap_or(cam.height);
    cam.validate()?;
    anyhow::ensure!(
        (1..=100).contains(&args.jpeg_quality),
        "--jpeg-quality must be in 1..=100"
    );
    for s in &specs {
        s.drive.validate()?;
    }
    Ok((specs, cam))
}

/// Refuses to mix new data into old unless `--overwrite`, and then removes only what this
/// command writes.
fn prepare_root(root: &Path, specs: &[DatasetSpec], overwrite: bool) -> anyhow::Result<()> {
    let config = root.join("data_config.toml");
    let mut ours: Vec<PathBuf> = vec![];
    for s in specs {
        ours.push(root.join(&s.name));
        ours.push(root.join("data_splits").join(&s.name));
    }
    let existing: Vec<&PathBuf> = ours.iter().filter(|p| p.exists()).collect();
    if !overwrite {
        anyhow::ensure!(
            existing.is_empty() && !config.exists(),
            "{} already holds synthetic data ({}); pass --overwrite to replace it",
            root.display(),
            existing
                .first()
                .map(|p| p.display().to_string())
                .unwrap_or_else(|| config.display().to_string())
        );
    }
    for p in existing {
        std::fs::remove_dir_all(p).with_context(|| format!("removing {}", p.display()))?;
    }
    std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
    Ok(())
}

/// Generates all datasets of `args` (trajectories in parallel) and writes them in the GNM
/// layout with splits and `data_config.toml`.
pub fn run(args: &SynthArgs) -> anyhow::Result<SynthReport> {
    let start = Instant::now();
    let (specs, cam) = resolve_args(args)?;
    prepare_root(&args.out, &specs, args.overwrite)?;
    let worlds: Vec<World> = specs
        .iter()
        .map(|s| World::generate(&s.world, s.world_seed(args.seed)))
        .collect::<anyhow::Result<_>>()?;
    let planners: Vec<Planner> = specs
        .iter()
        .zip(&worlds)
        .map(|(s, w)| {
            Planner::new(w, s.drive.radius + s.drive.margin)
                .with_context(|| format!("dataset {}", s.name))
        })
        .collect::<anyhow::Result<_>>()?;
    let jobs: Vec<(usize, usize)> = specs
        .iter()
        .enumerate()
        .flat_map(|(d, s)| (0..s.trajectories).map(move |t| (d, t)))
        .collect();
    // (dataset, name, path length, steps)
    let done: Vec<(usize, String, f64, usize)> = jobs
        .par_iter()
        .map(|&(d, t)| {
            let spec = &specs[d];
            let name = format!("traj_{t:04}");
            let mut rng = SplitMix64::derive(spec.world_seed(args.seed), &[t as u64]);
            let poses = drive::drive(&planners[d], &spec.drive, &mut rng)
                .with_context(|| format!("{}/{name}", spec.name))?;
            let dir = args.out.join(&spec.name).join(&name);
            write::write_trajectory(&dir, &poses, args.jpeg_quality, |p| {
                render(&worlds[d], p, &cam)
            })?;
            let steps = poses.len() - 1;
            Ok((d, name, mean_step(&poses) * steps as f64, steps))
        })
        .collect::<anyhow::Result<_>>()?;
    let mut datasets = Vec::new();
    let mut configs = Vec::new();
    for (d, spec) in specs.iter().enumerate() {
        let mine: Vec<&(usize, String, f64, usize)> = done.iter().filter(|r| r.0 == d).collect();
        let names: Vec<String> = mine.iter().map(|r| r.1.clone()).collect();
        let length: f64 = mine.iter().map(|r| r.2).sum();
        let steps: usize = mine.iter().map(|r| r.3).sum();
        let (train, test) = write::write_splits(&args.out, &spec.name, &names, args.seed)?;
        let mean = length / steps.max(1) as f64;
        configs.push(write::DatasetConfig {
            name: spec.name.clone(),
            processed_rate_hz: spec.drive.rate_hz,
            min_rate_hz: spec.min_rate_hz,
            metric_waypoint_spacing: mean,
        });
        datasets.push(DatasetReport {
            name: spec.name.clone(),
            trajectories: names.len(),
            train: train.len(),
            test: test.len(),
            frames: steps + names.len(),
            rate_hz: spec.drive.rate_hz,
            mean_step_m: mean,
        });
    }
    write::write_data_config(&args.out, &configs)?;
    Ok(SynthReport {
        root: args.out.clone(),
        frames: datasets.iter().map(|d| d.frames).sum(),
        datasets,
        seconds: start.elapsed().as_secs_f64(),
    })
}
