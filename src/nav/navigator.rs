//! Paper Algorithm 1: closest-node tracking, subgoal selection and waypoint choice over a
//! topological map of images, generic over the model that predicts distances and waypoints.
//!
//! Each control step, with n the closest node and g the goal:
//! 1. window start = max(n − r, 0), end = min(n + r + 1, g), candidates start..=end (up to
//!    2r + 2 nodes, the authors' deployment slice);
//! 2. predict (distance, waypoints) for (observation context, candidate) pairs;
//! 3. i* = argmin distance (first on ties, like `np.argmin`);
//! 4. if dist[i*] > τ the robot has not reached node start + i*: it is the subgoal and
//!    n ← start + i*; otherwise it has, the subgoal is the next candidate
//!    (slot min(i* + 1, last), as the paper's `wps[min(i*+1, |wps|−1)]`) and
//!    n ← min(start + i* + 1, g);
//! 5. publish waypoint w of the subgoal's prediction, denormalized by φ_deploy;
//! 6. the goal is reached when n = g.

use std::collections::VecDeque;
use std::ops::RangeInclusive;
use std::sync::Arc;

use anyhow::{bail, Context as _, Result};

use super::controller::{velocity_command, Velocity};
use super::NavConfig;

/// A robot pose from odometry in a fixed world frame: metres and radians (yaw CCW from +x).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    pub x: f32,
    pub y: f32,
    pub yaw: f32,
}

/// One camera frame: an id unique within a navigator run (what the feature cache keys on) and
/// the preprocessed planar image `[3, H, W]` (see `preprocess::preprocess_image`).
#[derive(Debug, Clone)]
pub struct Frame {
    pub id: u64,
    pub image: Arc<[f32]>,
}

/// What the model sees besides the goal: the last k frames, oldest first, and the k − 1
/// normalized action-history steps between them (`history[j]`: frame j → j + 1).
#[derive(Debug, Clone)]
pub struct Context {
    pub frames: Vec<Frame>,
    pub history: Vec<[f32; 4]>,
}

/// The model's answer for one (context, map node) pair, in normalized units.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Normalized metric distance to the node (metres / φ).
    pub distance: f32,
    /// ℓ waypoints `[x/φ, y/φ, cos ψ, sin ψ]` in the current robot frame.
    pub waypoints: Vec<[f32; 4]>,
}

/// Anything that scores map nodes against the observation context: the real model
/// ([`super::VistaPredictor`]) or a scripted stand-in in tests. It owns the map, so node indices
/// are stable cache keys.
pub trait Predictor {
    /// k: observation frames per context.
    fn context_len(&self) -> usize;
    /// Nodes in the topological map.
    fn num_nodes(&self) -> usize;
    /// One prediction per candidate node index, in the order given.
    fn predict(&mut self, context: &Context, candidates: &[usize]) -> Result<Vec<Prediction>>;
}

/// The action history from odometry, the training convention: entry j is the displacement from
/// pose j to pose j + 1 expressed in the frame of pose j, xy divided by `step_size`, with
/// (cos, sin) of the yaw change; `poses.len() − 1` entries, oldest first.
pub fn action_history(poses: &[Pose2], step_size: f32) -> Vec<[f32; 4]> {
    poses
        .windows(2)
        .map(|p| {
            let (a, b) = (p[0], p[1]);
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let (s, c) = a.yaw.sin_cos();
            // R(−yaw_a) · (dx, dy)
            let lx = c * dx + s * dy;
            let ly = -s * dx + c * dy;
            let dyaw = b.yaw - a.yaw;
            [lx / step_size, ly / step_size, dyaw.cos(), dyaw.sin()]
        })
        .collect()
}

/// The inclusive candidate window `max(n − r, 0) ..= min(n + r + 1, g)`; n is clamped to g.
pub fn candidate_window(closest: usize, radius: usize, goal: usize) -> RangeInclusive<usize> {
    let n = closest.min(goal);
    let start = n.saturating_sub(radius);
    let end = n.saturating_add(radius).saturating_add(1).min(goal);
    start..=end
}

/// Steps 3–4 of Algorithm 1 on the window's distances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Subgoal {
    /// i*: slot of the smallest distance in the window.
    pub argmin: usize,
    pub min_distance: f32,
    /// true when dist[i*] ≤ τ: node start + i* counts as reached and the subgoal moves on.
    pub reached_node: bool,
    /// Slot in the window whose waypoints are published.
    pub slot: usize,
    /// Map index of the subgoal (start + slot).
    pub node: usize,
    /// The new closest node n.
    pub closest_node: usize,
}

/// Steps 3–4 of Algorithm 1 for a window starting at `start` (see the module doc).
pub fn select_subgoal(start: usize, distances: &[f32], tau: f32, goal: usize) -> Result<Subgoal> {
    if distances.is_empty() {
        bail!("no candidate distances to select a subgoal from");
    }
    let mut argmin = 0;
    for (i, &d) in distances.iter().enumerate() {
        if !d.is_finite() {
            bail!(
                "predicted distance for node {} is not finite ({d})",
                start + i
            );
        }
        if d < distances[argmin] {
            argmin = i;
        }
    }
    let min_distance = distances[argmin];
    let reached_node = min_distance <= tau;
    let (slot, closest_node) = if reached_node {
        (
            (argmin + 1).min(distances.len() - 1),
            (start + argmin + 1).min(goal),
        )
    } else {
        (argmin, start + argmin)
    };
    Ok(Subgoal {
        argmin,
        min_distance,
        reached_node,
        slot,
        node: start + slot,
        closest_node,
    })
}

/// Everything one navigation step decided, for logging and for the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// n before this step.
    pub previous_closest: usize,
    /// The candidate nodes evaluated, `start..=end`.
    pub window: RangeInclusive<usize>,
    /// Predicted normalized distance per candidate, in window order.
    pub distances: Vec<f32>,
    /// Waypoint w of every candidate's prediction (normalized), in window order: what the
    /// robot would have been told with each node as the subgoal, which shows whether the
    /// waypoints follow the goal image at all.
    pub candidate_waypoints: Vec<[f32; 4]>,
    pub subgoal: Subgoal,
    /// Waypoint w of the subgoal's prediction as predicted (normalized).
    pub waypoint_normalized: [f32; 4],
    /// The same in metres (xy × φ_deploy), robot frame.
    pub waypoint: [f32; 4],
    /// The controller's command for it: of `waypoint / (w + 1)` under
    /// [`NavConfig::one_step_waypoint`], else of `waypoint`.
    pub velocity: Velocity,
    /// n = g after this step.
    pub reached_goal: bool,
}

/// The result of feeding one camera frame.
#[derive(Debug, Clone, PartialEq)]
pub enum StepOutcome {
    /// Fewer than k frames seen so far: nothing is predicted, as in the deployment code, which
    /// waits for a full context queue. The robot should stay still.
    Warmup {
        frames: usize,
        needed: usize,
    },
    Navigate(Decision),
}

/// Algorithm 1 as a state machine fed one (frame, odometry pose) per control period.
pub struct Navigator<P: Predictor> {
    predictor: P,
    config: NavConfig,
    goal: usize,
    closest: usize,
    context: VecDeque<(Frame, Pose2)>,
    next_frame_id: u64,
    reached: bool,
}

impl<P: Predictor> Navigator<P> {
    /// Starts at node 0 (the paper's initialisation) with the goal resolved against the
    /// predictor's map.
    pub fn new(predictor: P, config: NavConfig) -> Result<Self> {
        config.validate()?;
        let goal = config.resolve_goal(predictor.num_nodes())?;
        if predictor.context_len() == 0 {
            bail!("the predictor needs a context of at least one frame");
        }
        Ok(Self {
            predictor,
            config,
            goal,
            closest: 0,
            context: VecDeque::new(),
            next_frame_id: 0,
            reached: false,
        })
    }

    pub fn config(&self) -> &NavConfig {
        &self.config
    }

    pub fn goal_node(&self) -> usize {
        self.goal
    }

    /// n, the current closest-node belief.
    pub fn closest_node(&self) -> usize {
        self.closest
    }

    pub fn reached_goal(&self) -> bool {
        self.reached
    }

    pub fn predictor(&self) -> &P {
        &self.predictor
    }

    pub fn predictor_mut(&mut self) -> &mut P {
        &mut self.predictor
    }

    pub fn into_predictor(self) -> P {
        self.predictor
    }

    /// Back to node 0 with an empty context, for a new run on the same map (frame ids keep
    /// increasing, so cached frame features can never be confused with new ones).
    pub fn reset(&mut self) {
        self.closest = 0;
        self.context.clear();
        self.reached = false;
    }

    /// New deployment parameters (another speed or control rate) for the next run on the same
    /// map: validated, goal resolved again, then [`Navigator::reset`].
    pub fn set_config(&mut self, config: NavConfig) -> Result<()> {
        config.validate()?;
        self.goal = config.resolve_goal(self.predictor.num_nodes())?;
        self.config = config;
        self.reset();
        Ok(())
    }

    /// Drops the observation context but keeps the closest-node belief: after a sensor gap the
    /// frames before it are not one control period apart, so the next decision waits for a
    /// fresh warm-up instead of reading a history step that never happened.
    pub fn clear_context(&mut self) {
        self.context.clear();
    }

    /// Frames in the observation context (k once warmed up).
    pub fn context_frames(&self) -> usize {
        self.context.len()
    }

    /// Continues a looped route: the closest-node belief goes back to node 0 and the goal flag is
    /// cleared, keeping the observation context (no new warm-up), so a map recorded over one
    /// lap of a loop can be driven again from where the last lap ended.
    pub fn wrap_to_start(&mut self) {
        self.closest = 0;
        self.reached = false;
    }

    /// One control step: append the newest frame and its odometry pose to the context and, once
    /// k frames are there, run Algorithm 1 once.
    pub fn step(&mut self, image: Arc<[f32]>, pose: Pose2) -> Result<StepOutcome> {
        if self.reached {
            bail!(
                "goal node {} was already reached; call reset() to navigate again",
                self.goal
            );
        }
        if !(pose.x.is_finite() && pose.y.is_finite() && pose.yaw.is_finite()) {
            bail!("odometry pose is not finite: {pose:?}");
        }
        let k = self.predictor.context_len();
        let id = self.next_frame_id;
        self.next_frame_id += 1;
        self.context.push_back((Frame { id, image }, pose));
        while self.context.len() > k {
            self.context.pop_front();
        }
        if self.context.len() < k {
            return Ok(StepOutcome::Warmup {
                frames: self.context.len(),
                needed: k,
            });
        }

        let phi = self.config.step_size();
        let poses: Vec<Pose2> = self.context.iter().map(|(_, p)| *p).collect();
        let context = Context {
            frames: self.context.iter().map(|(f, _)| f.clone()).collect(),
            history: action_history(&poses, phi),
        };
        let window = candidate_window(self.closest, self.config.radius, self.goal);
        let candidates: Vec<usize> = window.clone().collect();
        let preds = self
            .predictor
            .predict(&context, &candidates)
            .with_context(|| format!("predicting nodes {window:?}"))?;
        if preds.len() != candidates.len() {
            bail!(
                "predictor returned {} predictions for {} candidates",
                preds.len(),
                candidates.len()
            );
        }
        let distances: Vec<f32> = preds.iter().map(|p| p.distance).collect();
        let subgoal = select_subgoal(
            *window.start(),
            &distances,
            self.config.close_threshold,
            self.goal,
        )?;
        let w = self.config.waypoint_index;
        let candidate_waypoints = preds
            .iter()
            .map(|p| p.waypoints.get(w).copied())
            .collect::<Option<Vec<_>>>();
        let Some(candidate_waypoints) = candidate_waypoints else {
            bail!(
                "waypoint_index {w} is out of range: the model predicts {} waypoints (0-based index)",
                preds.iter().map(|p| p.waypoints.len()).min().unwrap_or(0)
            );
        };
        let wn = candidate_waypoints[subgoal.slot];
        let waypoint = [wn[0] * phi, wn[1] * phi, wn[2], wn[3]];
        let command = if self.config.one_step_waypoint {
            let steps = (w + 1) as f32;
            [
                waypoint[0] / steps,
                waypoint[1] / steps,
                waypoint[2],
                waypoint[3],
            ]
        } else {
            waypoint
        };
        let velocity = velocity_command(command, &self.config);

        let previous_closest = self.closest;
        self.closest = subgoal.closest_node;
        self.reached = self.closest == self.goal;
        Ok(StepOutcome::Navigate(Decision {
            previous_closest,
            window,
            distances,
            candidate_waypoints,
            subgoal,
            waypoint_normalized: wn,
            waypoint,
            velocity,
            reached_goal: self.reached,
        }))
    }
}
