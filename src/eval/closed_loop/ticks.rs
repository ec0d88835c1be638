//! The per-step log of a trial (`vista-sim --tick-log`), and what it says about steering: do
//! the waypoints turn towards the node they were asked about?
//!
//! Why: success counts flip whole worlds with a training seed, so they say little about a
//! recipe; the tick log shows where a trial went wrong, and [`GoalFollowing`] sums over every
//! candidate node of every step how strongly the waypoints follow the goal's true bearing: one
//! continuous measure over thousands of answers instead of a few pass/fail junctions.

use serde::Serialize;

use crate::geometry::{distance, to_local, Point};
use crate::nav::Decision;
use crate::sim::Pose;

/// One navigator step of a trial, to read why the robot went where it went: the model's belief
/// next to the ground truth, and what each candidate node would have commanded.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TickRecord {
    pub tick: usize,
    pub time_s: f64,
    /// True pose `[x, y, yaw]` when the frame was taken.
    pub pose: [f32; 3],
    /// The map node nearest to the true position: the ground truth for the belief n.
    pub nearest_node: usize,
    /// n before and after the step.
    pub closest_before: usize,
    pub closest_after: usize,
    /// The candidate nodes, first and last.
    pub window: [usize; 2],
    /// Per candidate: the predicted normalized distance and waypoint w (normalized, robot
    /// frame: x forward, y left).
    pub distances: Vec<f32>,
    pub waypoints: Vec<[f32; 4]>,
    /// Per candidate: where its node truly lies in the robot frame, metres (x forward, y left).
    pub node_offsets_m: Vec<[f32; 2]>,
    pub subgoal: usize,
    /// The command: v (m/s) and ω (rad/s).
    pub command: [f32; 2],
}

pub(super) fn record(
    d: &Decision,
    tick: usize,
    time_s: f64,
    pose: Pose,
    nodes: &[Point],
) -> TickRecord {
    let here = [pose.x, pose.y];
    let nearest_node = (0..nodes.len())
        .min_by(|&a, &b| distance(here, nodes[a]).total_cmp(&distance(here, nodes[b])))
        .unwrap_or(0);
    TickRecord {
        tick,
        time_s,
        pose: [pose.x as f32, pose.y as f32, pose.yaw as f32],
        nearest_node,
        closest_before: d.previous_closest,
        closest_after: d.subgoal.closest_node,
        window: [*d.window.start(), *d.window.end()],
        distances: d.distances.clone(),
        waypoints: d.candidate_waypoints.clone(),
        node_offsets_m: d
            .window
            .clone()
            .map(|i| to_local(here, pose.yaw, nodes[i]).map(|v| v as f32))
            .collect(),
        subgoal: d.subgoal.node,
        command: [d.velocity.v, d.velocity.omega],
    }
}

/// Candidates counted by [`GoalFollowing`]: nodes ahead (x above this, metres) and within
/// [`MAX_RANGE_M`]; the side test also needs |y| above [`MIN_SIDE_M`].
pub const MIN_AHEAD_M: f32 = 0.2;
pub const MAX_RANGE_M: f32 = 2.0;
pub const MIN_SIDE_M: f32 = 0.3;

/// How far the waypoints follow where each candidate node truly lies. The oracle, whose
/// waypoints are the route ahead, scores a slope of about 0.14 and 96 % on the validation
/// rooms (checkpoints/sim/EXPERIMENTS.md, "Where a junction is lost"); waypoints that ignore
/// the goal score 0 and 50 %.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GoalFollowing {
    /// Candidates well to one side whose waypoint turns to that side, of all such candidates.
    pub same_side: usize,
    pub sided: usize,
    /// Least-squares slope of the waypoint's angle on the node's bearing (radians per radian),
    /// their correlation, over `pairs` candidates ahead; None for fewer than 2 or no spread.
    pub slope: Option<f64>,
    pub correlation: Option<f64>,
    pub pairs: usize,
}

impl GoalFollowing {
    pub fn new<'a>(log: impl IntoIterator<Item = &'a TickRecord>) -> Self {
        let (mut same_side, mut sided) = (0, 0);
        let mut pairs: Vec<(f64, f64)> = vec![];
        for r in log {
            for (wp, &[x, y]) in r.waypoints.iter().zip(&r.node_offsets_m) {
                if x <= MIN_AHEAD_M || x.hypot(y) >= MAX_RANGE_M {
                    continue;
                }
                if y.abs() > MIN_SIDE_M {
                    sided += 1;
                    same_side += usize::from((wp[1] > 0.0) == (y > 0.0));
                }
                pairs.push((y.atan2(x) as f64, wp[1].atan2(wp[0]) as f64));
            }
        }
        let n = pairs.len() as f64;
        let sum = |f: &dyn Fn(&(f64, f64)) -> f64| pairs.iter().map(f).sum::<f64>();
        let (ma, mb) = (sum(&|p| p.0) / n, sum(&|p| p.1) / n);
        let va = sum(&|p| (p.0 - ma).powi(2));
        let vb = sum(&|p| (p.1 - mb).powi(2));
        let cov = sum(&|p| (p.0 - ma) * (p.1 - mb));
        let ok = pairs.len() >= 2 && va > 0.0;
        GoalFollowing {
            same_side,
            sided,
            slope: ok.then(|| cov / va),
            correlation: (ok && vb > 0.0).then(|| cov / (va * vb).sqrt()),
            pairs: pairs.len(),
        }
    }

    /// One line for the text tables; n/a where nothing was measured.
    pub fn line(&self, predictor: &str) -> String {
        let na = |v: Option<f64>, p: usize| v.map_or("n/a".into(), |v| format!("{v:.p$}"));
        let side = match self.sided {
            0 => "n/a".to_owned(),
            n => format!(
                "{} of {n} ({:.0} %)",
                self.same_side,
                100.0 * self.same_side as f64 / n as f64
            ),
        };
        format!(
            "{predictor}: waypoint towards the node's side {side}; slope of waypoint angle on node bearing {}, correlation {} ({} candidates)",
            na(self.slope, 3),
            na(self.correlation, 2),
            self.pairs
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(offsets: &[[f32; 2]], waypoints: &[[f32; 2]]) -> TickRecord {
        TickRecord {
            tick: 0,
            time_s: 0.0,
            pose: [0.0; 3],
            nearest_node: 0,
            closest_before: 0,
            closest_after: 0,
            window: [0, offsets.len() - 1],
            distances: vec![1.0; offsets.len()],
            waypoints: waypoints.iter().map(|&[x, y]| [x, y, 1.0, 0.0]).collect(),
            node_offsets_m: offsets.to_vec(),
            subgoal: 0,
            command: [0.0; 2],
        }
    }

    #[test]
    fn waypoints_at_a_fifth_of_the_bearing_give_slope_one_fifth() {
        // Bearings −0.6, 0, 0.6 rad at 1 m; waypoints at 0.2 × each bearing, one behind the
        // robot and one too far (both left out).
        let at = |b: f32, r: f32| [r * b.cos(), r * b.sin()];
        let log = [tick(
            &[
                at(-0.6, 1.0),
                at(0.0, 1.0),
                at(0.6, 1.0),
                [-1.0, 0.5],
                [2.5, 0.0],
            ],
            &[
                at(-0.12, 2.0),
                at(0.0, 2.0),
                at(0.12, 2.0),
                [2.0, -1.0],
                [2.0, 1.0],
            ],
        )];
        let g = GoalFollowing::new(&log);
        assert_eq!(g.pairs, 3);
        assert_eq!((g.same_side, g.sided), (2, 2));
        assert!((g.slope.unwrap() - 0.2).abs() < 1e-5, "{g:?}");
        assert!((g.correlation.unwrap() - 1.0).abs() < 1e-5, "{g:?}");
    }

    #[test]
    fn waypoints_that_ignore_the_node_score_zero_and_wrong_sides_count() {
        let log = [tick(
            &[[1.0, -0.5], [1.0, 0.5], [1.0, 0.1]],
            &[[2.0, 0.2], [2.0, 0.2], [2.0, 0.2]],
        )];
        let g = GoalFollowing::new(&log);
        assert_eq!((g.same_side, g.sided), (1, 2));
        assert!(g.slope.unwrap().abs() < 1e-9, "{g:?}");
        assert_eq!(g.correlation, None, "no spread in the waypoints");
        assert!(g.line("m").contains("1 of 2 (50 %)"), "{}", g.line("m"));
        let none = GoalFollowing::new(&[]);
        assert_eq!(none.line("m"), "m: waypoint towards the node's side n/a; slope of waypoint angle on node bearing n/a, correlation n/a (0 candidates)");
    }
}
