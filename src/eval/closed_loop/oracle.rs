//! Predictors that read the simulator's ground truth, behind the same [`Predictor`] trait as the
//! model, to check the harness rather than a model.
//!
//! [`RoutePredictor::oracle`] answers what a perfect model would: for each candidate node the
//! Euclidean distance to it (the training label ‖p − p_goal‖) over φ_deploy, and as waypoints the
//! reference route ahead of the robot sampled every φ_deploy (the next steps of a robot at
//! v_max), in the robot frame over φ_deploy. Every candidate gets the same waypoints: all nodes
//! the window can hold lie on the route, and the robot's future is the route. Where something
//! not in the map blocks the route (the closed door), the waypoints stop short of it, so the
//! robot halts there and goes on once it opens.
//!
//! [`RoutePredictor::misjudged`] is the failure the paper describes for ViNT: it predicts the
//! route's shape as if the step were `factor` × φ_deploy — points every factor·φ ahead, expressed
//! in units of factor·φ, and distances in those units. Denormalized by the true φ, its waypoints
//! point at the route factor× too far (or too near) ahead, so it cuts (or lags) corners. A
//! uniform scaling of correct waypoints would not show anything: atan2 ignores the scale and the
//! v_max clip hides it.

use anyhow::{bail, Result};

use super::{SimPredictor, Truth};
use crate::geometry::{distance, to_local, Point};
use crate::nav::{Context, Prediction, Predictor};
use crate::sim::{Pose, Route, World};

/// What was observed at the last tick, with the route-relative quantities derived from it.
#[derive(Debug, Clone, Copy)]
struct State {
    pose: Pose,
    /// φ_deploy × factor: the step the predictor believes in.
    step: f64,
    /// Arc of the robot's projection on the route (unwrapped on a loop).
    s: f64,
    /// The furthest arc the robot may be sent to (the route's end, or short of a blockage).
    stop: f64,
}

/// The ground-truth predictor (see the module doc).
pub struct RoutePredictor {
    route: Route,
    /// The map's world (doors open): only obstacles that are not in it block the route.
    map_world: World,
    nodes: Vec<Point>,
    context: usize,
    horizon: usize,
    factor: f64,
    /// Clearance the robot's centre needs from a new obstacle (radius + margin).
    need: f64,
    state: Option<State>,
}

impl RoutePredictor {
    /// A perfect predictor over the map whose nodes lie at `nodes` along `route`, recorded in
    /// `map_world`, for a robot of `robot_radius`, with a context of `context` frames and
    /// `horizon` waypoints (the model's k and ℓ).
    pub fn oracle(
        route: Route,
        map_world: World,
        nodes: Vec<Point>,
        robot_radius: f64,
        context: usize,
        horizon: usize,
    ) -> Result<Self> {
        Self::misjudged(route, map_world, nodes, robot_radius, context, horizon, 1.0)
    }

    /// Like [`RoutePredictor::oracle`], but believing the step is `factor` × φ_deploy.
    pub fn misjudged(
        route: Route,
        map_world: World,
        nodes: Vec<Point>,
        robot_radius: f64,
        context: usize,
        horizon: usize,
        factor: f64,
    ) -> Result<Self> {
        if nodes.is_empty() {
            bail!("oracle: the map has no nodes");
        }
        if context == 0 || horizon == 0 {
            bail!("oracle: context and horizon must be ≥ 1");
        }
        if !(factor.is_finite() && factor > 0.0) {
            bail!("oracle: step factor must be positive, got {factor}");
        }
        Ok(Self {
            route,
            map_world,
            nodes,
            context,
            horizon,
            factor,
            need: robot_radius + 0.1,
            state: None,
        })
    }

    /// The first arc in `(s, s + span]` where the current world has an obstacle the map did not
    /// have within `need` of the route, stepped every 5 cm.
    fn blocked(&self, world: &World, s: f64, span: f64) -> Option<f64> {
        let n = (span / 0.05).ceil() as usize;
        (1..=n).map(|k| s + k as f64 * 0.05).find(|&a| {
            let (p, _) = self.route.at(a);
            let now = world.clearance(p[0], p[1], self.need);
            now < self.need && now < self.map_world.clearance(p[0], p[1], self.need) - 1e-9
        })
    }
}

impl SimPredictor for RoutePredictor {
    fn start_trial(&mut self) {
        self.state = None;
    }

    fn observe(&mut self, truth: &Truth<'_>) {
        let p = truth.pose;
        let pt = [p.x, p.y];
        let (lo, hi) = match self.state {
            None => (-0.5, 3.0),
            Some(st) => (st.s - 0.5, st.s + 3.0),
        };
        let (lo, hi) = if self.route.is_closed() {
            (lo, hi)
        } else {
            (lo.max(0.0), hi.min(self.route.length()))
        };
        let (s, _) = self.route.project_between(pt, lo, hi);
        let step = truth.step_size * self.factor;
        let span = (self.horizon + 1) as f64 * step + 0.5;
        let end = if self.route.is_closed() {
            f64::INFINITY
        } else {
            self.route.length()
        };
        let stop = match self.blocked(truth.world, s, span) {
            Some(b) => (b - 0.05).min(end),
            None => end,
        };
        self.state = Some(State {
            pose: p,
            step,
            s,
            stop,
        });
    }
}

impl Predictor for RoutePredictor {
    fn context_len(&self) -> usize {
        self.context
    }

    fn num_nodes(&self) -> usize {
        self.nodes.len()
    }

    fn predict(&mut self, _context: &Context, candidates: &[usize]) -> Result<Vec<Prediction>> {
        let Some(st) = self.state else {
            bail!("oracle: no ground truth observed before the step");
        };
        along_route(
            &self.route,
            &self.nodes,
            st.pose,
            OnRoute {
                s: st.s,
                stop: st.stop,
            },
            st.step,
            self.horizon,
            candidates,
            "oracle",
        )
    }
}

/// Where a robot is on a route: the arc of its projection, and the furthest arc it may be
/// sent to.
#[derive(Debug, Clone, Copy)]
pub struct OnRoute {
    pub s: f64,
    pub stop: f64,
}

/// What a perfect model answers for a robot at `pose` projected at `at` on `route`: for each
/// candidate, the distance to its node over `step`, and as waypoints the route ahead every
/// `step` (never beyond `at.stop`; where nothing is left, stay facing along the route) in the
/// robot frame over `step`. Every candidate gets the same waypoints. `who` names the predictor
/// in errors.
#[allow(clippy::too_many_arguments)]
pub fn along_route(
    route: &Route,
    nodes: &[Point],
    pose: Pose,
    at: OnRoute,
    step: f64,
    horizon: usize,
    candidates: &[usize],
    who: &str,
) -> Result<Vec<Prediction>> {
    let pt = [pose.x, pose.y];
    let rel = |heading: f64| {
        let d = heading - pose.yaw;
        (d.cos() as f32, d.sin() as f32)
    };
    let waypoints: Vec<[f32; 4]> = (0..horizon)
        .map(|j| {
            let a = (at.s + (j + 1) as f64 * step).min(at.stop);
            if a - at.s <= 1e-3 {
                // Nowhere to go: stay, facing along the route.
                let (c, s) = rel(route.at(at.s).1);
                return [0.0, 0.0, c, s];
            }
            let (q, h) = route.at(a);
            let l = to_local(pt, pose.yaw, q);
            let (c, s) = rel(h);
            [(l[0] / step) as f32, (l[1] / step) as f32, c, s]
        })
        .collect();
    candidates
        .iter()
        .map(|&c| {
            let Some(&node) = nodes.get(c) else {
                bail!(
                    "{who}: candidate {c} is outside the map of {} nodes",
                    nodes.len()
                );
            };
            Ok(Prediction {
                distance: (distance(pt, node) / step) as f32,
                waypoints: waypoints.clone(),
            })
        })
        .collect()
}
