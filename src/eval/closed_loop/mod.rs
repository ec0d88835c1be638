//! Closed-loop navigation in the simulated world: the paper's deployment experiments.
//!
//! Each control tick (1 / f_ctrl) the camera is rendered at the robot's true pose, the frame and
//! the odometry pose go into [`Navigator`] (Algorithm 1, the code `vista-navigate` runs, with the
//! action history normalized by φ_deploy = v_max / f_ctrl), and the commanded (v, ω) drives the
//! simulated robot for one period at 100 Hz. A trial stops when the navigator reports the goal,
//! on a collision, or at the timeout (3 × reference length / v_max, plus the door's wait).
//!
//! - [`map`]: the topological map, built as a user builds one (one recorded drive, a node every
//!   0.5 m, written by `nav::topomap::build_topomap` like `vista-navigate --topomap-from`);
//! - [`oracle`]: predictors that read the simulator's ground truth, to check the harness;
//! - [`ablation`]: a model with its distances or its waypoints from the ground truth;
//! - [`dagger`]: the expert's drives from the states a model drove into, as training data;
//! - [`metrics`]: outcomes, path length and PTN, and the text tables;
//! - [`ticks`]: the per-step log of a trial, and how far its waypoints follow the goal;
//! - [`figure`]: the trajectory figure;
//! - [`bench`]: contenders × cells × trials, as `vista-sim` runs them.
//!
//! `eval` joins `sim` (which knows no model) and `nav` (which knows no simulator).

pub mod ablation;
pub mod bench;
pub mod dagger;
pub mod figure;
pub mod map;
pub mod metrics;
pub mod oracle;
pub mod ticks;

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context as _, Result};
use serde::Serialize;

use crate::data::frames::FrameSpec;
use crate::geometry::{distance, Point};
use crate::nav::{NavConfig, Navigator, Pose2, Predictor, StepOutcome, VistaPredictor};
use crate::sim::{render, Camera, Pose, Robot, RobotParams, Scenario, World};
use metrics::{classify, Outcome, StopReason};

pub use map::{build_map, SimMap};
pub use metrics::{CellSummary, TrialMetrics};
pub use ticks::TickRecord;

/// One deployment setting of the step-size experiment: v_max and f_ctrl, hence φ_deploy.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cell {
    pub name: String,
    pub max_linear_velocity: f32,
    pub control_rate: f32,
}

impl Cell {
    pub fn new(name: &str, max_linear_velocity: f32, control_rate: f32) -> Self {
        Self {
            name: name.to_owned(),
            max_linear_velocity,
            control_rate,
        }
    }

    /// φ_deploy = v_max / f_ctrl, metres.
    pub fn step_size(&self) -> f32 {
        self.max_linear_velocity / self.control_rate
    }

    /// The paper's cells A–E: (0.4 m/s, 4 Hz), (0.4, 2), (0.4, 1), (0.2, 4), (0.1, 4).
    pub fn paper() -> Vec<Cell> {
        vec![
            Cell::new("A", 0.4, 4.0),
            Cell::new("B", 0.4, 2.0),
            Cell::new("C", 0.4, 1.0),
            Cell::new("D", 0.2, 4.0),
            Cell::new("E", 0.1, 4.0),
        ]
    }

    /// The full grid of rates {4, 2, 1} Hz × speeds {0.4, 0.2, 0.1} m/s; the paper's cells keep
    /// their letters, the other four are named `v<speed>f<rate>`.
    pub fn grid() -> Vec<Cell> {
        let paper = Cell::paper();
        let mut out = vec![];
        for v in [0.4f32, 0.2, 0.1] {
            for f in [4.0f32, 2.0, 1.0] {
                out.push(
                    paper
                        .iter()
                        .find(|c| c.max_linear_velocity == v && c.control_rate == f)
                        .cloned()
                        .unwrap_or_else(|| Cell::new(&format!("v{v}f{f}"), v, f)),
                );
            }
        }
        out
    }

    /// `base` (radius, τ, w, ω_max, goal) with this cell's v_max and f_ctrl.
    pub fn nav_config(&self, base: &NavConfig) -> NavConfig {
        NavConfig {
            max_linear_velocity: self.max_linear_velocity,
            control_rate: self.control_rate,
            ..base.clone()
        }
    }
}

/// What the simulator knows at a control tick, for predictors that use ground truth.
pub struct Truth<'a> {
    /// The true pose the frame was rendered from.
    pub pose: Pose,
    /// The world as it is now (a closed door is a wall).
    pub world: &'a World,
    /// φ_deploy of the running cell, metres.
    pub step_size: f64,
    /// Seconds since the trial started.
    pub time: f64,
}

/// A navigation predictor the simulator can run: the model, or a ground-truth stand-in that is
/// told the truth before each navigator step through [`SimPredictor::observe`].
pub trait SimPredictor: Predictor {
    /// Called when a trial starts, before its first observation.
    fn start_trial(&mut self) {}
    /// Called just before each navigator step; the model ignores it.
    fn observe(&mut self, _truth: &Truth<'_>) {}
}

impl SimPredictor for VistaPredictor {}

impl<P: SimPredictor> SimPredictor for crate::nav::Ensemble<P> {
    fn start_trial(&mut self) {
        self.members_mut().iter_mut().for_each(|m| m.start_trial());
    }
    fn observe(&mut self, truth: &Truth<'_>) {
        self.members_mut().iter_mut().for_each(|m| m.observe(truth));
    }
}

/// Everything about a trial that is not the scenario, the cell or the predictor.
#[derive(Debug, Clone)]
pub struct TrialOptions {
    /// Radius, τ, waypoint index, ω_max (v_max and f_ctrl come from the cell).
    pub nav: NavConfig,
    pub robot: RobotParams,
    pub camera: Camera,
    /// The model's input frames (size, crop), as its checkpoint records them; camera frames
    /// are prepared like map nodes.
    pub frames: FrameSpec,
    /// Camera frames go through JPEG at this quality, like the recorded map and the training
    /// data; None feeds the rendered pixels.
    pub jpeg_quality: Option<u8>,
    /// Success: terminal position within this many metres of the goal (the paper's 2 m).
    pub success_radius_m: f64,
    /// Timeout = this × reference length / v_max (+ the door's wait).
    pub timeout_factor: f64,
    /// PTN checkpoint spacing along the reference, and the radii within which a checkpoint
    /// counts as passed (the paper's 2 m, and 0.5 m for these small rooms).
    pub ptn_spacing_m: f64,
    pub ptn_radii_m: Vec<f64>,
    /// Keep the poses of every tick in the result (for figures and JSON).
    pub keep_path: bool,
    /// Keep every navigator step's decision in the result ([`TickRecord`]).
    pub keep_ticks: bool,
    /// Checkpoints run their decoder's linear layers in int8 ([`crate::model::int8`]).
    pub int8: bool,
    /// Classifier-free guidance scale of the checkpoints' waypoints
    /// ([`crate::nav::vista::VistaPredictor::with_guidance`]); 1 = none.
    pub guidance: f64,
}

impl Default for TrialOptions {
    fn default() -> Self {
        Self {
            nav: NavConfig::default(),
            robot: RobotParams::default(),
            camera: Camera::demo(),
            frames: FrameSpec {
                size: [96, 96],
                crop_aspect: crate::data::loader::LoaderConfig::default().crop_aspect,
            },
            jpeg_quality: Some(90),
            success_radius_m: 2.0,
            timeout_factor: 3.0,
            ptn_spacing_m: 0.5,
            ptn_radii_m: vec![2.0, 0.5],
            keep_path: true,
            keep_ticks: false,
            int8: false,
            guidance: 1.0,
        }
    }
}

impl TrialOptions {
    pub fn validate(&self) -> Result<()> {
        self.nav.validate()?;
        self.robot.validate()?;
        self.camera.validate()?;
        anyhow::ensure!(
            self.frames.size[0] >= 1 && self.frames.size[1] >= 1,
            "trial options: image_size must be positive"
        );
        if let Some(q) = self.jpeg_quality {
            anyhow::ensure!(
                (1..=100).contains(&q),
                "trial options: jpeg_quality must be in 1..=100"
            );
        }
        let pos = |v: f64| v.is_finite() && v > 0.0;
        anyhow::ensure!(
            pos(self.success_radius_m) && pos(self.timeout_factor) && pos(self.ptn_spacing_m),
            "trial options: success_radius_m, timeout_factor and ptn_spacing_m must be positive"
        );
        anyhow::ensure!(
            !self.ptn_radii_m.is_empty() && self.ptn_radii_m.iter().all(|&r| pos(r)),
            "trial options: ptn_radii_m must be positive radii"
        );
        Ok(())
    }
}

/// The door of `door_closed` during a trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DoorReport {
    /// When the robot first came within the trigger distance (the door's timer started).
    pub triggered_at_s: Option<f64>,
    pub reopened_at_s: Option<f64>,
    /// The robot stood still (moved under 2 cm in a control period) near the closed door.
    pub halted: bool,
    /// Halted at the closed door, no collision, and reached the goal: the paper's pass.
    pub passed: bool,
}

/// One trial: where it started, how it ended, and the metrics.
#[derive(Debug, Clone, Serialize)]
pub struct TrialResult {
    pub trial: usize,
    pub cell: String,
    /// Start pose `[x, y, yaw]` after the seeded jitter.
    pub start: [f64; 3],
    #[serde(flatten)]
    pub metrics: TrialMetrics,
    /// Control ticks (navigator steps, warm-up included).
    pub ticks: usize,
    pub sim_time_s: f64,
    /// Laps finished (the navigator reached the last node on each); 1 for a finished open route.
    pub laps_completed: usize,
    /// The closest-node belief n at the end.
    pub final_closest_node: usize,
    pub door: Option<DoorReport>,
    /// Wall time of the trial, and the mean of its navigator steps (rendering excluded).
    pub wall_s: f64,
    pub step_ms_mean: f64,
    /// True pose `[x, y, yaw]` at every tick, the collision pose last (empty unless kept).
    pub path: Vec<[f32; 3]>,
    /// Every navigator step after the warm-up ([`TrialOptions::keep_ticks`]).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub tick_log: Vec<TickRecord>,
}

/// Renders the view from `pose` and prepares it as the model's input (crop, resize, normalize),
/// optionally through JPEG first.
fn camera_frame(world: &World, pose: Pose, opts: &TrialOptions) -> Result<Arc<[f32]>> {
    let img = render(world, pose, &opts.camera);
    let img = match opts.jpeg_quality {
        Some(q) => {
            let mut bytes = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, q)
                .encode_image(&img)
                .context("encoding a camera frame")?;
            image::load_from_memory(&bytes).context("decoding a camera frame")?
        }
        None => image::DynamicImage::ImageRgb8(img),
    };
    let frame = crate::nav::topomap::prepare_frame(&img, &opts.frames, Path::new("<camera>"))?;
    Ok(frame.into())
}

/// Runs trial `trial` of `scenario` in `cell` with the navigator `nav` over the scenario's map
/// (`map`). The navigator is reconfigured for the cell and reset, so one navigator (and its
/// cached map features) serves every trial.
pub fn run_trial<P: SimPredictor>(
    nav: &mut Navigator<P>,
    scenario: &Scenario,
    map: &SimMap,
    cell: &Cell,
    trial: usize,
    opts: &TrialOptions,
) -> Result<TrialResult> {
    let wall = Instant::now();
    opts.validate()?;
    let cfg = cell.nav_config(&opts.nav);
    nav.set_config(cfg.clone())
        .with_context(|| format!("cell {}", cell.name))?;
    nav.predictor_mut().start_trial();
    anyhow::ensure!(
        nav.predictor().num_nodes() == map.len(),
        "the predictor has {} map nodes, the scenario's map {}",
        nav.predictor().num_nodes(),
        map.len()
    );
    let period = cfg.control_period() as f64;
    let phi = cfg.step_size() as f64;
    let reference = scenario.reference();
    let laps = scenario.laps;
    let door = scenario.door.as_ref();
    let timeout = opts.timeout_factor * scenario.reference_length()
        / cfg.max_linear_velocity as f64
        + door.map_or(0.0, |d| d.reopen_after_s);
    let mut world = scenario.deployed_world()?;
    let start = scenario.start_for_trial(trial, opts.robot.radius);
    let mut robot = Robot::new(
        opts.robot,
        &world,
        start,
        crate::rng::mix64(scenario.seed ^ ((trial as u64) << 32)),
    )?;
    let mut path: Vec<Point> = vec![[start.x, start.y]];
    let mut poses: Vec<[f32; 3]> = vec![];
    let keep = |poses: &mut Vec<[f32; 3]>, p: Pose| {
        if opts.keep_path {
            poses.push([p.x as f32, p.y as f32, p.yaw as f32]);
        }
    };
    keep(&mut poses, start);
    let mut door_report = door.map(|_| DoorReport {
        triggered_at_s: None,
        reopened_at_s: None,
        halted: false,
        passed: false,
    });
    let mut door_closed = door.is_some();
    let (mut wraps, mut ticks, mut step_s) = (0usize, 0usize, 0.0f64);
    let nodes = map.node_positions();
    let mut tick_log = vec![];
    let stop = loop {
        let t = robot.time();
        let pose = robot.pose();
        if let (Some(d), Some(rep)) = (door, door_report.as_mut()) {
            if door_closed {
                if rep.triggered_at_s.is_none()
                    && distance([pose.x, pose.y], d.centre) <= d.trigger_m
                {
                    rep.triggered_at_s = Some(t);
                }
                if rep
                    .triggered_at_s
                    .is_some_and(|t0| t >= t0 + d.reopen_after_s - 1e-9)
                {
                    d.apply(&mut world, false)?;
                    door_closed = false;
                    rep.reopened_at_s = Some(t);
                }
            }
        }
        let image = camera_frame(&world, pose, opts)?;
        nav.predictor_mut().observe(&Truth {
            pose,
            world: &world,
            step_size: phi,
            time: t,
        });
        let odom = robot.odometry();
        let t_step = Instant::now();
        let outcome = nav
            .step(
                image,
                Pose2 {
                    x: odom.x as f32,
                    y: odom.y as f32,
                    yaw: odom.yaw as f32,
                },
            )
            .with_context(|| {
                format!(
                    "navigator step {ticks} of trial {trial} (cell {})",
                    cell.name
                )
            })?;
        step_s += t_step.elapsed().as_secs_f64();
        ticks += 1;
        let (v, omega, goal) = match outcome {
            StepOutcome::Warmup { .. } => (0.0, 0.0, false),
            StepOutcome::Navigate(d) => {
                if opts.keep_ticks {
                    tick_log.push(ticks::record(&d, ticks - 1, t, pose, &nodes));
                }
                (d.velocity.v as f64, d.velocity.omega as f64, d.reached_goal)
            }
        };
        if goal {
            if wraps + 1 < laps {
                nav.wrap_to_start();
                wraps += 1;
            } else {
                break StopReason::GoalReported;
            }
        }
        if t >= timeout - 1e-9 {
            break StopReason::Timeout;
        }
        let before = robot.pose();
        if let Some(c) = robot.drive(&world, v, omega, period) {
            path.push([c.pose.x, c.pose.y]);
            keep(&mut poses, c.pose);
            break StopReason::Collision;
        }
        let after = robot.pose();
        path.push([after.x, after.y]);
        keep(&mut poses, after);
        if let (Some(d), Some(rep)) = (door, door_report.as_mut()) {
            let near = distance([after.x, after.y], d.centre) <= d.trigger_m;
            let moved = distance([before.x, before.y], [after.x, after.y]);
            if door_closed && near && moved < 0.02 {
                rep.halted = true;
            }
        }
    };
    let goal = map.goal();
    let metrics = classify(
        &reference,
        laps,
        goal,
        &path,
        stop,
        robot.path_length(),
        opts,
    );
    let laps_completed = wraps + usize::from(stop == StopReason::GoalReported);
    if let Some(rep) = door_report.as_mut() {
        rep.passed = rep.halted && metrics.outcome == Outcome::Success;
    }
    Ok(TrialResult {
        trial,
        cell: cell.name.clone(),
        start: [start.x, start.y, start.yaw],
        metrics,
        ticks,
        sim_time_s: robot.time(),
        laps_completed,
        final_closest_node: nav.closest_node(),
        door: door_report,
        wall_s: wall.elapsed().as_secs_f64(),
        step_ms_mean: step_s * 1e3 / ticks.max(1) as f64,
        path: poses,
        tick_log,
    })
}

/// Every trial of `scenario` in each of `cells` with one navigator, `on_trial` after each.
pub fn run_cells<P: SimPredictor>(
    nav: &mut Navigator<P>,
    scenario: &Scenario,
    map: &SimMap,
    cells: &[Cell],
    trials: usize,
    opts: &TrialOptions,
    mut on_trial: impl FnMut(&TrialResult),
) -> Result<Vec<TrialResult>> {
    let mut out = vec![];
    for cell in cells {
        for trial in 0..trials {
            let r = run_trial(nav, scenario, map, cell, trial, opts)?;
            on_trial(&r);
            out.push(r);
        }
    }
    Ok(out)
}
