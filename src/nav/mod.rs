//! Topological navigation (paper Algorithm 1 and its deployment-parameters table).
//!
//! - [`navigator`]: the closest-node / subgoal / waypoint loop, generic over a [`Predictor`] so its
//!   logic is testable with scripted distances and runs unchanged with the real model;
//! - [`controller`]: the waypoint-to-velocity law the ViNT family deploys with;
//! - [`cache`] and [`vista`]: the model-backed predictor, which encodes every camera frame and
//!   every map node once instead of once per candidate per step as the authors' pipeline does;
//! - [`ensemble`]: several predictors answering as one, their answers averaged.
//!
//! `nav` needs the model and a map, never the trainer or the data loaders.

pub mod args;
pub mod cache;
pub mod controller;
pub mod ensemble;
pub mod navigator;
pub mod replay;
pub mod topomap;
pub mod vista;

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

pub use args::NavArgs;
pub use cache::{CacheStats, FeatureCache};
pub use controller::{velocity_command, Velocity};
pub use ensemble::{Averaged, Ensemble};
pub use navigator::{
    action_history, candidate_window, select_subgoal, Context, Decision, Frame, Navigator, Pose2,
    Prediction, Predictor, StepOutcome, Subgoal,
};
pub use vista::{FeatureMode, VistaPredictor};

/// Deployment parameters. Defaults are the paper's VISTA column of the deployment-parameters
/// table plus its shared constraints (4 Hz, 0.4 m/s, 1.2 rad/s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NavConfig {
    /// r: the window evaluated each step is `max(n − r, 0) ..= min(n + r + 1, goal)`.
    pub radius: usize,
    /// τ: a predicted (normalized) distance at or below this means the node is reached.
    pub close_threshold: f32,
    /// w: 0-based index into the ℓ predicted waypoints of the subgoal ("a value of 2 means the
    /// robot is commanded toward the 3rd predicted waypoint").
    pub waypoint_index: usize,
    /// g: index of the goal node; −1 is the last node of the map (the paper's default).
    pub goal_node: i64,
    /// v_max, m/s.
    pub max_linear_velocity: f32,
    /// ω_max, rad/s.
    pub max_angular_velocity: f32,
    /// f_ctrl, Hz: one Algorithm-1 step (and one context frame) per control period.
    pub control_rate: f32,
    /// Command one step's displacement: the controller gets the published waypoint w divided by
    /// (w + 1), as the authors' VISTA deployment does (`chosen_traj[w] / (w + 1)`), so a robot
    /// whose model predicts steps of φ_deploy moves one step per period instead of saturating at
    /// v_max. false: ViNT's `navigate.py`, which commands the waypoint itself.
    pub one_step_waypoint: bool,
}

impl Default for NavConfig {
    fn default() -> Self {
        Self {
            radius: 2,
            close_threshold: 10.0,
            waypoint_index: 1,
            goal_node: -1,
            max_linear_velocity: 0.4,
            max_angular_velocity: 1.2,
            control_rate: 4.0,
            one_step_waypoint: true,
        }
    }
}

impl NavConfig {
    /// φ_deploy = v_max / f_ctrl, metres: the distance covered in one control period at full
    /// speed. The model's normalized waypoints and history are in units of this step size,
    /// which is what makes it scale-aware at deployment.
    pub fn step_size(&self) -> f32 {
        self.max_linear_velocity / self.control_rate
    }

    /// Δt = 1 / f_ctrl, seconds.
    pub fn control_period(&self) -> f32 {
        1.0 / self.control_rate
    }

    /// Rejects values that would make the loop meaningless (non-positive rates or speeds, NaN).
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &str, v: f32| -> Result<()> {
            if !(v.is_finite() && v > 0.0) {
                bail!("nav config: {name} must be a finite positive number, got {v}");
            }
            Ok(())
        };
        positive("max_linear_velocity", self.max_linear_velocity)?;
        positive("max_angular_velocity", self.max_angular_velocity)?;
        positive("control_rate", self.control_rate)?;
        if !(0.01..=1000.0).contains(&self.control_rate) {
            bail!(
                "nav config: control_rate must be in 0.01..=1000 Hz, got {}",
                self.control_rate
            );
        }
        if !self.close_threshold.is_finite() {
            bail!(
                "nav config: close_threshold must be finite, got {}",
                self.close_threshold
            );
        }
        if self.goal_node < -1 {
            bail!(
                "nav config: goal_node must be a node index or −1 (the last node), got {}",
                self.goal_node
            );
        }
        Ok(())
    }

    /// Resolves `goal_node` against a map of `num_nodes` nodes (−1 → the last one).
    pub fn resolve_goal(&self, num_nodes: usize) -> Result<usize> {
        if num_nodes == 0 {
            bail!("the topological map has no nodes");
        }
        match self.goal_node {
            -1 => Ok(num_nodes - 1),
            g if g >= 0 && (g as u64) < num_nodes as u64 => Ok(g as usize),
            g => bail!(
                "goal_node {g} is outside the map of {num_nodes} nodes (valid: 0..={} or −1)",
                num_nodes - 1
            ),
        }
    }
}
