//! Replaying a recorded run (a GNM trajectory folder: numbered frames + `traj_data.pkl`) through
//! the navigator, one camera frame and odometry pose per control step, as the robot would have
//! fed them live. What it is for: checking a map and a checkpoint offline — which node the model
//! believes it is at, what it would have commanded, and how long each step took — before
//! driving.
//!
//! The recorded frames stand in for the control loop, so they must be one control period apart:
//! the action history is built from consecutive poses normalized by φ_deploy = v_max / f_ctrl.
//! Record (or subsample with `frame_step`) at the control rate.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context as _, Result};
use serde::Serialize;

use super::navigator::{Navigator, Pose2, Predictor, StepOutcome};
use super::topomap::load_frame;
use crate::data::Trajectory;

/// How to walk the recorded run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReplayOptions {
    /// Use every n-th recorded frame (1 = all), to bring the recording to the control rate.
    pub frame_step: usize,
    /// Stop at the step that reaches the goal; otherwise later frames are still written, as
    /// `arrived` records with a zero command, so the log has one line per replayed frame.
    pub stop_at_goal: bool,
    /// Replay at most this many frames (after `frame_step`).
    pub max_frames: Option<usize>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self {
            frame_step: 1,
            stop_at_goal: false,
            max_frames: None,
        }
    }
}

/// What happened at one replayed frame: one JSONL line of `vista-navigate`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepRecord {
    /// 0-based replay step.
    pub step: usize,
    /// Source frame of the recorded run.
    pub frame: usize,
    /// `warmup` (fewer than k frames yet, no prediction), `navigate`, or `arrived` (the goal
    /// was reached at an earlier step; nothing is predicted).
    pub status: &'static str,
    /// Odometry `[x, y, yaw]` fed with the frame.
    pub pose: [f32; 3],
    /// The closest-node belief n before this step.
    pub previous_closest_node: usize,
    /// n after this step.
    pub closest_node: usize,
    /// The candidate window `[start, end]` (inclusive) evaluated.
    pub window: Option<[usize; 2]>,
    /// Predicted normalized distance per candidate, window order.
    pub distances: Vec<f32>,
    /// The node whose waypoints were published.
    pub subgoal_node: Option<usize>,
    /// dist[i*] ≤ τ: the closest candidate counted as reached and the subgoal moved on.
    pub reached_node: Option<bool>,
    /// Waypoint w in metres, robot frame `[x, y, cos ψ, sin ψ]` (x forward, y left).
    pub waypoint: Option<[f32; 4]>,
    /// The same as predicted, in units of φ_deploy.
    pub waypoint_normalized: Option<[f32; 4]>,
    /// Commanded linear (m/s) and angular (rad/s) velocity; zero while warming up or arrived.
    pub v: f32,
    pub omega: f32,
    /// Wall time of the navigator step (encoder + decoder + selection), milliseconds.
    pub latency_ms: f64,
    /// Wall time of decoding and preprocessing the frame, milliseconds.
    pub load_ms: f64,
    pub reached_goal: bool,
}

/// Totals of a replay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplaySummary {
    pub frames: usize,
    /// Steps that ran the model.
    pub navigate_steps: usize,
    pub goal_node: usize,
    pub final_closest_node: usize,
    /// Replay step at which the goal was reached.
    pub reached_goal_at_step: Option<usize>,
    /// Over navigate steps, milliseconds.
    pub latency_mean_ms: f64,
    pub latency_median_ms: f64,
    pub latency_max_ms: f64,
}

/// Replays `run` through `nav`, calling `sink` once per replayed frame. Frames are loaded at
/// `frames` (the model's size and crop) with [`load_frame`].
pub fn replay<P: Predictor>(
    nav: &mut Navigator<P>,
    run: &Trajectory,
    spec: crate::data::frames::FrameSpec,
    options: ReplayOptions,
    mut sink: impl FnMut(&StepRecord) -> Result<()>,
) -> Result<ReplaySummary> {
    if options.frame_step == 0 {
        bail!("frame_step must be ≥ 1");
    }
    let frames: Vec<usize> = (0..run.len())
        .step_by(options.frame_step)
        .take(options.max_frames.unwrap_or(usize::MAX))
        .collect();
    let mut latencies = Vec::new();
    let mut reached_at = None;
    let mut replayed = 0;
    for (step, &f) in frames.iter().enumerate() {
        let [x, y] = run.positions[f];
        let pose = Pose2 {
            x: x as f32,
            y: y as f32,
            yaw: run.yaws[f] as f32,
        };
        let mut rec = StepRecord {
            step,
            frame: f,
            status: "arrived",
            pose: [pose.x, pose.y, pose.yaw],
            previous_closest_node: nav.closest_node(),
            closest_node: nav.closest_node(),
            window: None,
            distances: vec![],
            subgoal_node: None,
            reached_node: None,
            waypoint: None,
            waypoint_normalized: None,
            v: 0.0,
            omega: 0.0,
            latency_ms: 0.0,
            load_ms: 0.0,
            reached_goal: nav.reached_goal(),
        };
        if !nav.reached_goal() {
            let t0 = Instant::now();
            let path = run.image_path(f);
            let image: Arc<[f32]> = load_frame(&path, &spec)?.into();
            rec.load_ms = t0.elapsed().as_secs_f64() * 1e3;
            let t1 = Instant::now();
            let outcome = nav
                .step(image, pose)
                .with_context(|| format!("replay step {step} ({})", path.display()))?;
            rec.latency_ms = t1.elapsed().as_secs_f64() * 1e3;
            match outcome {
                StepOutcome::Warmup { .. } => rec.status = "warmup",
                StepOutcome::Navigate(d) => {
                    rec.status = "navigate";
                    rec.closest_node = d.subgoal.closest_node;
                    rec.window = Some([*d.window.start(), *d.window.end()]);
                    rec.distances = d.distances;
                    rec.subgoal_node = Some(d.subgoal.node);
                    rec.reached_node = Some(d.subgoal.reached_node);
                    rec.waypoint = Some(d.waypoint);
                    rec.waypoint_normalized = Some(d.waypoint_normalized);
                    rec.v = d.velocity.v;
                    rec.omega = d.velocity.omega;
                    rec.reached_goal = d.reached_goal;
                    latencies.push(rec.latency_ms);
                    if d.reached_goal {
                        reached_at = Some(step);
                    }
                }
            }
        }
        sink(&rec)?;
        replayed += 1;
        if options.stop_at_goal && nav.reached_goal() {
            break;
        }
    }
    let mut sorted = latencies.clone();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    Ok(ReplaySummary {
        frames: replayed,
        navigate_steps: n,
        goal_node: nav.goal_node(),
        final_closest_node: nav.closest_node(),
        reached_goal_at_step: reached_at,
        latency_mean_ms: if n > 0 {
            sorted.iter().sum::<f64>() / n as f64
        } else {
            0.0
        },
        latency_median_ms: if n > 0 { sorted[n / 2] } else { 0.0 },
        latency_max_ms: sorted.last().copied().unwrap_or(0.0),
    })
}

/// Loads a recorded run folder, naming it in the error.
pub fn load_run(dir: &Path) -> Result<Trajectory> {
    Trajectory::load(dir).map_err(|e| anyhow::anyhow!("recorded run {}: {e}", dir.display()))
}
