//! A predictor that needs no model: it reads the map's recorded node poses (`topomap.json`) and
//! the odometry the node receives, and answers what a perfect model would on that path. It
//! checks the transport, the loop and the safety behaviour of a node on a real robot or the
//! simulator without the cost (or the failure modes) of a trained model; it is not a navigator
//! for deployment, since it follows odometry blindly.
//!
//! Distance to a node is the Euclidean distance from the robot over φ (the training label's
//! units). Waypoints are the recorded path ahead of the robot's projection on it, every φ, in
//! the robot frame over φ, with the path's heading; every candidate gets the same ones.

use anyhow::{bail, Result};

use super::node::NodePredictor;
use crate::eval::closed_loop::oracle::{along_route, OnRoute};
use crate::geometry::Point;
use crate::nav::{Context, Pose2, Prediction, Predictor};
use crate::sim::{Pose, Route};

pub struct PathPredictor {
    nodes: Vec<Point>,
    route: Route,
    context: usize,
    horizon: usize,
    step: f64,
    pose: Option<Pose2>,
    /// Arc of the last projection, so a path that passes near itself is followed in order.
    arc: f64,
}

impl PathPredictor {
    /// Over the recorded node positions, for a navigator with φ = `step_size` and a model of
    /// `context` frames and `horizon` waypoints.
    pub fn new(nodes: Vec<Point>, step_size: f64, context: usize, horizon: usize) -> Result<Self> {
        if context == 0 || horizon == 0 {
            bail!("scripted predictor: context and horizon must be ≥ 1");
        }
        if !(step_size.is_finite() && step_size > 0.0) {
            bail!("scripted predictor: step size must be positive, got {step_size}");
        }
        let route = Route::new(&nodes, false)
            .map_err(|e| e.context("scripted predictor: the map's node poses"))?;
        Ok(Self {
            nodes,
            route,
            context,
            horizon,
            step: step_size,
            pose: None,
            arc: 0.0,
        })
    }
}

impl Predictor for PathPredictor {
    fn context_len(&self) -> usize {
        self.context
    }

    fn num_nodes(&self) -> usize {
        self.nodes.len()
    }

    fn predict(&mut self, _context: &Context, candidates: &[usize]) -> Result<Vec<Prediction>> {
        let Some(pose) = self.pose else {
            bail!("scripted predictor: no odometry observed yet");
        };
        let pose = Pose {
            x: pose.x as f64,
            y: pose.y as f64,
            yaw: pose.yaw as f64,
        };
        let (s, _) = self
            .route
            .project_between([pose.x, pose.y], self.arc - 0.5, self.arc + 2.0);
        self.arc = s;
        // No stop short of the end: `Route::at` holds the last point beyond it.
        let at = OnRoute {
            s,
            stop: f64::INFINITY,
        };
        along_route(
            &self.route,
            &self.nodes,
            pose,
            at,
            self.step,
            self.horizon,
            candidates,
            "scripted predictor",
        )
    }
}

impl NodePredictor for PathPredictor {
    fn observe_odometry(&mut self, pose: Pose2) {
        self.pose = Some(pose);
    }
}
