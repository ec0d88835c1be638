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
use crate::sim::{
    render, Camera, Pose, Scenario, ScenarioConfig, ScenarioKind, World, WorldParams,
};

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
    /// For the closed-loop benchmark (`vista-sim`): the benchmark's kinds of route (hallway
    /// turns, rooms through doors, loops) in 50 training worlds per dataset, each driven once
    /// at a robot's speed (0.15, 0.3, 0.7 m/s at 8, 8, 4 Hz: 2–8 Hz after resampling, steps of
    /// 0.02–0.35 m, the span of the paper's deployment cells), plus random drives through 25
    /// generated buildings. World seeds are ≥ [`TRAIN_WORLD_SEED_BASE`], never an evaluation
    /// seed.
    Sim,
    /// `sim` plus `sim_rooms`: 100 more worlds of the `rooms` kind only (0.3 m/s at 8 Hz, with
    /// recovery drives), where the route turns at junctions that only the goal image tells.
    SimRooms,
}

/// Scenario worlds of the `sim` preset use seeds from here up; the benchmark's evaluation
/// seeds are below it (`vista-sim --seed`, README).
pub const TRAIN_WORLD_SEED_BASE: u64 = 1_000_000;

/// Where a dataset's trajectories drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Worlds {
    /// `n` generated buildings ([`World::generate`]); trajectory t drives world t mod n on a
    /// random tour.
    Generated(usize),
    /// `n` closed-loop scenario worlds of kinds sharp turn, rooms, loop in turn; trajectory t
    /// drives world t mod n along the scenario's route, from its start to its goal (one lap).
    Routes(usize),
    /// `n` scenario worlds of one kind, each driven as [`Worlds::Routes`] drives its worlds.
    RoutesOf(ScenarioKind, usize),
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
    /// Frames per trajectory (overrides the preset; the most kept of a route).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Worlds per dataset (overrides the preset); trajectory t drives world t mod N.
    #[arg(long)]
    pub worlds: Option<usize>,
    /// Image width and height in pixels (override the preset).
    #[arg(long)]
    pub width: Option<u32>,
    #[arg(long)]
    pub height: Option<u32>,
    /// Horizontal field of view in degrees (overrides the preset's camera).
    #[arg(long)]
    pub hfov_deg: Option<f64>,
    /// Steering disturbance (rad/s) of the route worlds' recovery drives
    /// (`DriveParams::steer_noise`; the routes stay clean); default: the preset's (none).
    #[arg(long)]
    pub steer_noise: Option<f64>,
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
            worlds: None,
            width: None,
            height: None,
            hfov_deg: None,
            steer_noise: None,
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
    pub worlds: Worlds,
    pub drive: DriveParams,
    pub trajectories: usize,
    /// The rate below which the loader should not subsample (`min_rate_hz`).
    pub min_rate_hz: f64,
    /// Seconds (uniform in the range) a route recording stands still before it drives off. A
    /// deployed robot starts from rest, so its first contexts are identical frames with zero
    /// history; without such starts in training, VISTA sees a zero history only at stops.
    pub start_wait_s: (f64, f64),
    /// Route datasets only: trajectories past the first `world_count` are recovery drives
    /// ([`drive::drive_recovery`]) of up to `frames` frames from a start up to `max_offset` m
    /// off the route and `max_turn` rad off its heading.
    pub recovery: Option<Recovery>,
}

/// See [`DatasetSpec::recovery`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recovery {
    pub max_offset: f64,
    pub max_turn: f64,
    pub frames: usize,
}

impl DatasetSpec {
    /// The world seed of this dataset under the run's seed.
    pub fn world_seed(&self, seed: u64) -> u64 {
        SplitMix64::named(seed, &format!("synth/dataset/{}", self.name)).next_u64()
    }

    /// The seed of world `w` (world 0 is [`Self::world_seed`], as with one world per dataset).
    pub fn world_seed_of(&self, seed: u64, w: usize) -> u64 {
        match (self.worlds, w) {
            (Worlds::Generated(_), 0) => self.world_seed(seed),
            (Worlds::Generated(_), w) => {
                SplitMix64::derive(self.world_seed(seed), &[w as u64]).next_u64()
            }
            // Small, readable scenario seeds: base + a per-dataset block + w.
            (Worlds::Routes(_) | Worlds::RoutesOf(..), w) => {
                let block = self.world_seed(seed) % 1000;
                TRAIN_WORLD_SEED_BASE + block * 10_000 + w as u64
            }
        }
    }

    /// The scenario kind of route world `w`.
    pub fn route_kind(&self, w: usize) -> ScenarioKind {
        match self.worlds {
            Worlds::RoutesOf(kind, _) => kind,
            _ => [
                ScenarioKind::SharpTurn,
                ScenarioKind::Rooms,
                ScenarioKind::Loop,
            ][w % 3],
        }
    }

    /// Whether the dataset drives scenario routes (with recovery drives), not generated
    /// buildings.
    fn is_route(&self) -> bool {
        !matches!(self.worlds, Worlds::Generated(_))
    }

    fn world_count(&self) -> usize {
        match self.worlds {
            Worlds::Generated(n) | Worlds::Routes(n) | Worlds::RoutesOf(_, n) => n.max(1),
        }
    }
}

/// Every route world (scenario kind, world seed) a preset's datasets drive under the run's
/// seed: the training worlds of the closed-loop benchmark, e.g. for DAgger drives.
pub fn route_worlds(preset: Preset, seed: u64) -> Vec<(ScenarioKind, u64)> {
    let (specs, _) = preset_specs(preset);
    specs
        .iter()
        .filter(|s| s.is_route())
        .flat_map(|s| {
            (0..s.world_count()).map(move |w| (s.route_kind(w), s.world_seed_of(seed, w)))
        })
        .collect()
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
        Preset::Sim => return sim_specs(0),
        Preset::SimRooms => return sim_specs(100),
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
        steer_noise: 0.0,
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
        steer_noise: 0.0,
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
        steer_noise: 0.0,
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
            worlds: Worlds::Generated(1),
            drive: slow,
            trajectories: traj[0],
            min_rate_hz: 2.0,
            start_wait_s: (0.0, 0.0),
            recovery: None,
        },
        DatasetSpec {
            name: "synth_mid".into(),
            world: big_indoor,
            worlds: Worlds::Generated(1),
            drive: mid,
            trajectories: traj[1],
            min_rate_hz: 2.0,
            start_wait_s: (0.0, 0.0),
            recovery: None,
        },
        DatasetSpec {
            name: "synth_fast".into(),
            world: WorldParams::yard(),
            worlds: Worlds::Generated(1),
            drive: fast,
            trajectories: traj[2],
            min_rate_hz: 2.0,
            start_wait_s: (0.0, 0.0),
            recovery: None,
        },
    ];
    (specs, cam)
}

/// The `sim` preset: route drives at three robot speeds in scenario worlds, and random drives
/// through generated buildings (so the model also sees the robot off the route); with
/// `rooms_worlds` > 0 also `sim_rooms`, that many rooms routes (`sim-rooms`).
fn sim_specs(rooms_worlds: usize) -> (Vec<DatasetSpec>, Camera) {
    let robot = ScenarioConfig::default().drive;
    let route = |speed: f64, rate_hz: f64| DriveParams {
        speed,
        speed_jitter: 0.25,
        stop_prob: 0.15,
        stop_secs: (0.5, 1.5),
        speed_change_secs: 6.0,
        rate_hz,
        // The longest recording kept (the rest of a long route is dropped).
        frames: 900,
        ..robot.clone()
    };
    let wander = DriveParams {
        speed: 0.35,
        speed_jitter: 0.3,
        accel: 0.8,
        lat_accel: 0.8,
        yaw_rate: 1.0,
        stop_prob: 0.2,
        stop_secs: (0.5, 1.5),
        speed_change_secs: 5.0,
        radius: robot.radius,
        margin: robot.margin,
        rate_hz: 8.0,
        frames: 400,
        steer_noise: 0.0,
    };
    let spec = |name: &str, worlds: Worlds, drive: DriveParams, trajectories: usize| DatasetSpec {
        name: name.into(),
        world: WorldParams {
            cell: 0.25,
            ..WorldParams::indoor()
        },
        worlds,
        drive,
        trajectories,
        min_rate_hz: 2.0,
        // Up to 4 s: at 8 Hz and the largest spacing (4) a context spans 2 s, so some
        // contexts lie wholly in the wait and others straddle the drive-off.
        start_wait_s: (1.0, 4.0),
        recovery: None,
    };
    // Per route world: the recording, then two recovery drives of up to 30 s (8 Hz) or 60 s
    // (4 Hz) from up to 1 m and 0.9 rad off the route (shrunk near walls). Up to 0.35 m and
    // 0.6 rad, VISTA took 33 and 19 of 60 sharp turns for two training seeds; with these,
    // 41 and 38 (checkpoints/sim/EXPERIMENTS.md, "Adopted (2026-12-17, fourth session)").
    let recovering = |s: DatasetSpec, frames: usize| DatasetSpec {
        trajectories: 3 * s.trajectories,
        recovery: Some(Recovery {
            max_offset: 1.0,
            max_turn: 0.9,
            frames,
        }),
        ..s
    };
    let mut specs = vec![
        recovering(
            spec("sim_slow", Worlds::Routes(50), route(0.15, 8.0), 50),
            240,
        ),
        recovering(
            spec("sim_mid", Worlds::Routes(50), route(0.3, 8.0), 50),
            240,
        ),
        recovering(
            spec("sim_fast", Worlds::Routes(50), route(0.7, 4.0), 50),
            240,
        ),
        spec("sim_wander", Worlds::Generated(25), wander, 50),
    ];
    if rooms_worlds > 0 {
        let rooms = Worlds::RoutesOf(ScenarioKind::Rooms, rooms_worlds);
        // 1,200 frames: the whole of a 40 m route at 0.3 m/s with its stops.
        let drive = DriveParams {
            frames: 1200,
            ..route(0.3, 8.0)
        };
        specs.push(recovering(
            spec("sim_rooms", rooms, drive, rooms_worlds),
            240,
        ));
    }
    (specs, Camera::demo())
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

/// A world a dataset's trajectories drive: a generated building, or a scenario and its route.
enum Place {
    Generated(World),
    Route(Box<Scenario>),
}

impl Place {
    fn build(spec: &DatasetSpec, seed: u64, w: usize) -> anyhow::Result<Self> {
        let ws = spec.world_seed_of(seed, w);
        match spec.worlds {
            Worlds::Generated(_) => Ok(Self::Generated(World::generate(&spec.world, ws)?)),
            Worlds::Routes(_) | Worlds::RoutesOf(..) => {
                // The route itself is the clean recording (the map a user drives); only the
                // dataset's recovery drives carry the steering disturbance.
                let cfg = ScenarioConfig {
                    drive: DriveParams {
                        steer_noise: 0.0,
                        ..spec.drive.clone()
                    },
                    loop_laps: 1,
                    ..ScenarioConfig::default()
                };
                let sc = Scenario::with_config(spec.route_kind(w), ws, &cfg)
                    .with_context(|| format!("dataset {} world {w}", spec.name))?;
                Ok(Self::Route(Box::new(sc)))
            }
        }
    }

    fn world(&self) -> &World {
        match self {
            Self::Generated(world) => world,
            Self::Route(sc) => &sc.world,
        }
    }

    fn planner(&self, spec: &DatasetSpec) -> anyhow::Result<Option<Planner<'_>>> {
        match self {
            Self::Generated(world) => Ok(Some(
                Planner::new(world, spec.drive.radius + spec.drive.margin)
                    .with_context(|| format!("dataset {}", spec.name))?,
            )),
            Self::Route(_) => Ok(None),
        }
    }

    /// A random tour, or the scenario's recorded route (at most `drive.frames` poses).
    fn drive(
        &self,
        planner: Option<&Planner>,
        spec: &DatasetSpec,
        recovery: bool,
        rng: &mut SplitMix64,
    ) -> anyhow::Result<Vec<Pose>> {
        match (self, planner) {
            (Self::Route(sc), _) => {
                let (lo, hi) = spec.start_wait_s;
                let wait = if hi > 0.0 { rng.uniform(lo, hi) } else { 0.0 };
                let n = (wait * spec.drive.rate_hz).round() as usize;
                // A route too tight for any recovery at this speed gets its recording again.
                let drive = spec
                    .recovery
                    .filter(|_| recovery)
                    .and_then(|r| {
                        drive::drive_recovery(
                            &sc.world,
                            &spec.drive,
                            &sc.recording,
                            (r.max_offset, r.max_turn),
                            r.frames,
                            rng,
                        )
                        .map_err(|e| {
                            eprintln!(
                                "note: {}: {e:#}; this trajectory repeats the recording",
                                spec.name
                            )
                        })
                        .ok()
                    })
                    .unwrap_or_else(|| sc.recording.clone());
                let mut poses = vec![drive[0]; n];
                poses.extend_from_slice(&drive);
                poses.truncate(spec.drive.frames.max(2));
                Ok(poses)
            }
            (Self::Generated(_), Some(p)) => drive::drive(p, &spec.drive, rng),
            (Self::Generated(_), None) => anyhow::bail!("no planner for a generated world"),
        }
    }
}

/// Every world a preset's datasets drive (dataset by dataset), with the recorded route of
/// the scenario worlds: what the encoder pretraining (`train::pretrain`) renders from, so it
/// sees exactly the training worlds and never an evaluation seed.
pub fn preset_worlds(preset: Preset, seed: u64) -> anyhow::Result<Vec<(World, Option<Vec<Pose>>)>> {
    let (specs, _) = preset_specs(preset);
    let mut out = Vec::new();
    for s in &specs {
        let places = (0..s.world_count())
            .into_par_iter()
            .map(|w| Place::build(s, seed, w))
            .collect::<anyhow::Result<Vec<_>>>()?;
        out.extend(places.into_iter().map(|p| match p {
            Place::Generated(world) => (world, None),
            Place::Route(sc) => {
                let sc = *sc;
                (sc.world, Some(sc.recording))
            }
        }));
    }
    Ok(out)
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
    if let Some(n) = args.worlds {
        anyhow::ensure!((1..=100_000).contains(&n), "--worlds must be in 1..=100000");
        for s in &mut specs {
            s.worlds = match s.worlds {
                Worlds::Generated(_) => Worlds::Generated(n),
                Worlds::Routes(_) => Worlds::Routes(n),
                Worlds::RoutesOf(kind, _) => Worlds::RoutesOf(kind, n),
            };
        }
    }
    if let Some(n) = args.steer_noise {
        for s in specs.iter_mut().filter(|s| s.is_route()) {
            s.drive.steer_noise = n;
        }
    }
    cam.width = args.width.unwrap_or(cam.width);
    cam.height = args.height.unwrap_or(cam.height);
    if let Some(deg) = args.hfov_deg {
        cam.hfov = deg.to_radians();
    }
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

/// The file in a synthetic data root that records the camera of its frames.
pub const CAMERA_FILE: &str = "camera.toml";

fn write_camera(root: &Path, cam: &Camera) -> anyhow::Result<()> {
    let path = root.join(CAMERA_FILE);
    let text = format!(
        "# Written by `vista-data synth`: the camera of every frame under this root.\n\
         width = {}\nheight = {}\nhfov_deg = {:?}\n",
        cam.width,
        cam.height,
        cam.hfov.to_degrees()
    );
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}

/// The file in a synthetic data root that records how its route worlds were driven.
pub const DRIVES_FILE: &str = "drives.toml";

/// The steering disturbance of the route worlds' drives (one value: the CLI sets them all).
fn root_steer_noise(specs: &[DatasetSpec]) -> f64 {
    specs
        .iter()
        .filter(|s| s.is_route())
        .map(|s| s.drive.steer_noise)
        .fold(0.0, f64::max)
}

fn write_drives(root: &Path, specs: &[DatasetSpec]) -> anyhow::Result<()> {
    let path = root.join(DRIVES_FILE);
    let text = format!(
        "# Written by `vista-data synth`: how the route worlds' recovery drives were driven.\n\
         steer_noise = {:?}\n",
        root_steer_noise(specs)
    );
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}

/// Refuses a data root whose recovery drives carry another steering disturbance than
/// `steer_noise` (a config's `data.synth_steer_noise`; `None` is the presets' 0), so a config
/// never trains on drives it does not describe. A root without [`DRIVES_FILE`] (written before
/// it existed, or not synthetic) counts as undisturbed.
pub fn check_drives(root: &Path, steer_noise: Option<f64>) -> anyhow::Result<()> {
    let path = root.join(DRIVES_FILE);
    let (recorded, source) = match recorded_number(&path, "steer_noise")? {
        Some(v) => (v, path.as_path()),
        None => (0.0, root),
    };
    let wanted = steer_noise.unwrap_or(0.0);
    anyhow::ensure!(
        (recorded - wanted).abs() < 1e-9,
        "{} holds drives with steer_noise {recorded} rad/s, but data.synth_steer_noise asks for \
         {wanted}: generate the data into another data.root",
        source.display()
    );
    Ok(())
}

/// The number `key` of a root's TOML record at `path` (an integer counts), or `None` when the
/// root has no such file.
fn recorded_number(path: &Path, key: &str) -> anyhow::Result<Option<f64>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    table
        .get(key)
        .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        .with_context(|| format!("{}: no number {key}", path.display()))
        .map(Some)
}

/// Refuses a synthetic data root whose frames were rendered with another field of view than
/// `hfov_deg` (a config's `data.synth_hfov_deg`; `None` is the presets' 90°), so a config
/// that changes the camera never trains on an older root's frames. A root without
/// [`CAMERA_FILE`] (written before it existed, or not synthetic) is not checked.
pub fn check_camera(root: &Path, hfov_deg: Option<f64>) -> anyhow::Result<()> {
    let path = root.join(CAMERA_FILE);
    let Some(recorded) = recorded_number(&path, "hfov_deg")? else {
        return Ok(());
    };
    let wanted = hfov_deg.unwrap_or(crate::sim::DEFAULT_HFOV_DEG);
    anyhow::ensure!(
        (recorded - wanted).abs() < 1e-6,
        "{} records a {recorded}° camera, but data.synth_hfov_deg asks for {wanted}°: \
         generate the data into another data.root",
        path.display()
    );
    Ok(())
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
    // One entry per (dataset, world): a generated world with its planner, or a scenario.
    let worlds: Vec<Vec<Place>> = specs
        .iter()
        .map(|s| {
            (0..s.world_count())
                .into_par_iter()
                .map(|w| Place::build(s, args.seed, w))
                .collect::<anyhow::Result<Vec<_>>>()
        })
        .collect::<anyhow::Result<_>>()?;
    let planners: Vec<Vec<Option<Planner>>> = specs
        .iter()
        .zip(&worlds)
        .map(|(s, ws)| {
            ws.iter()
                .map(|w| w.planner(s))
                .collect::<anyhow::Result<Vec<_>>>()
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
            let w = t % spec.world_count();
            let place = &worlds[d][w];
            let mut rng = SplitMix64::derive(spec.world_seed(args.seed), &[t as u64]);
            let recovery = t >= spec.world_count();
            let poses = place
                .drive(planners[d][w].as_ref(), spec, recovery, &mut rng)
                .with_context(|| format!("{}/{name}", spec.name))?;
            let dir = args.out.join(&spec.name).join(&name);
            write::write_trajectory(&dir, &poses, args.jpeg_quality, |p| {
                render(place.world(), p, &cam)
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
    write_camera(&args.out, &cam)?;
    write_drives(&args.out, &specs)?;
    Ok(SynthReport {
        root: args.out.clone(),
        frames: datasets.iter().map(|d| d.frames).sum(),
        datasets,
        seconds: start.elapsed().as_secs_f64(),
    })
}
