//! The view-pair pretext of encoder pretraining (`pair_weight > 0`): from two views of one
//! world, regress where the second camera stands and looks relative to the first.
//!
//! Why: in closed loop the sim VISTA's waypoints follow the goal image 2.5–7× more weakly than the
//! oracle's (checkpoints/sim/EXPERIMENTS.md, "Where a junction is lost"), and no change to its
//! data, losses or decoder moved that. Behaviour cloning only asks for the goal comparison at the
//! few frames where the goal decides the way; every view pair here asks for it. The second view is
//! drawn as a map node is met in deployment: mostly a later pose of the recorded route (turns
//! included), seen from a pose that drifted off it, within line of sight. The head is the VISTA's
//! own projector and goal fusion (its scan correlation at sideways shifts), with one linear
//! read-out, so the features learn to be matched the way the VISTA compares its goal, and the VISTA
//! can start from the trained comparison (`init_goal_fusion`).

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

use crate::geometry::to_local;
use crate::model::goal_fusion::GoalFusion;
use crate::model::projector::Projector;
use crate::rng::SplitMix64;
use crate::sim::{Pose, World};

/// Labels per pair: cos and sin of the second camera's bearing, cos and sin of its heading
/// relative to the first, and the log of its distance.
pub const PAIR_LABELS: usize = 5;
/// Distances (m) a partner view is drawn at: the candidate nodes Algorithm 1 compares.
pub const PAIR_DISTANCE: (f64, f64) = (0.3, 2.5);
/// The file in a pretrained encoder folder that holds the pair head's `projector.*` and
/// `goal_fusion.*` tensors, named as in the VISTA.
pub const GOAL_FUSION_FILE: &str = "goal_fusion.safetensors";

/// Whether a VISTA tensor (or parameter) is one [`GOAL_FUSION_FILE`] holds.
pub fn is_goal_fusion_tensor(name: &str) -> bool {
    name.starts_with("projector.") || name.starts_with("goal_fusion.")
}

/// `b`'s pose in `a`'s frame as [`PAIR_LABELS`] values.
pub fn pair_labels(a: Pose, b: Pose) -> [f32; PAIR_LABELS] {
    let [fx, fy] = to_local([a.x, a.y], a.yaw, [b.x, b.y]);
    let d = fx.hypot(fy);
    let bearing = fy.atan2(fx);
    let turn = b.yaw - a.yaw;
    [
        bearing.cos() as f32,
        bearing.sin() as f32,
        turn.cos() as f32,
        turn.sin() as f32,
        d.max(0.1).ln() as f32,
    ]
}

/// The labels of the same pair with both views mirrored left to right.
pub fn mirror_labels(l: &mut [f32]) {
    l[1] = -l[1];
    l[3] = -l[3];
}

/// Whether the straight segment between two points keeps `margin` metres off every wall.
fn in_sight(world: &World, a: Pose, b: Pose, margin: f64) -> bool {
    let n = ((b.x - a.x).hypot(b.y - a.y) / 0.05).ceil().max(1.0) as usize;
    (0..=n).all(|k| {
        let t = k as f64 / n as f64;
        world.clearance(a.x + t * (b.x - a.x), a.y + t * (b.y - a.y), margin) >= margin
    })
}

/// A partner pose for `a`, `PAIR_DISTANCE` away, in line of sight and clear of walls by
/// `clearance`. With a route, 3 of 4 partners are a later recorded pose (`along` is the
/// route index `a` was drawn near), drifted by a few centimetres; the rest lie anywhere within
/// ±90° of `a`'s heading and look up to twice that bearing further round, as a node after a
/// turn does. None when 100 draws find nothing (a pose boxed in by walls).
pub fn sample_partner(
    world: &World,
    route: Option<(&[Pose], usize)>,
    a: Pose,
    clearance: f64,
    rng: &mut SplitMix64,
) -> Option<Pose> {
    use std::f64::consts::FRAC_PI_2;
    for _ in 0..100 {
        let b = match route {
            Some((r, i)) if i + 1 < r.len() && rng.next_f64() < 0.75 => {
                let want = rng.uniform(PAIR_DISTANCE.0, PAIR_DISTANCE.1);
                let mut j = i;
                let mut s = 0.0;
                while j + 1 < r.len() && s < want {
                    s += (r[j + 1].x - r[j].x).hypot(r[j + 1].y - r[j].y);
                    j += 1;
                }
                let p = r[j];
                let off = 0.1 * rng.normal();
                Pose {
                    yaw: p.yaw + 0.15 * rng.normal(),
                    ..p.beside(off)
                }
            }
            _ => {
                let d = rng.uniform(PAIR_DISTANCE.0, PAIR_DISTANCE.1);
                let bearing = rng.uniform(-FRAC_PI_2, FRAC_PI_2);
                let dir = a.yaw + bearing;
                Pose {
                    x: a.x + d * dir.cos(),
                    y: a.y + d * dir.sin(),
                    yaw: a.yaw + bearing * rng.uniform(0.0, 2.0) + 0.2 * rng.normal(),
                }
            }
        };
        let d = (b.x - a.x).hypot(b.y - a.y);
        if (PAIR_DISTANCE.0..=PAIR_DISTANCE.1 + 0.5).contains(&d)
            && world.clearance(b.x, b.y, 1.0) >= clearance
            && in_sight(world, a, b, 0.05)
        {
            return Some(b);
        }
    }
    None
}

/// Both views' patch tokens → [`PAIR_LABELS`] values, through the VISTA's projector, goal
/// fusion's scans and their correlations at sideways shifts, and a linear read-out.
#[derive(Module, Debug)]
pub struct PairHead {
    pub projector: Projector,
    pub goal_fusion: GoalFusion,
    pub out: Linear,
}

impl PairHead {
    /// For encoder tokens of width `enc_dim` on a patch `grid`, a VISTA of width `d` and goal
    /// fusion over `max_shift` columns.
    pub fn new(
        enc_dim: usize,
        grid: (usize, usize),
        d: usize,
        max_shift: usize,
        device: &Device,
    ) -> Self {
        Self {
            projector: Projector::new(enc_dim, d, device),
            goal_fusion: GoalFusion::new((grid.0 / 2) * (grid.1 / 2), d, max_shift, device),
            out: LinearConfig::new(d, PAIR_LABELS).init(device),
        }
    }

    /// `[B, h·w, C]` patch tokens of the first and second views on `grid` → `[B, PAIR_LABELS]`.
    pub fn forward(&self, first: Tensor<3>, second: Tensor<3>, grid: (usize, usize)) -> Tensor<2> {
        let (a, b) = (
            self.projector.forward(first, grid),
            self.projector.forward(second, grid),
        );
        self.out.forward(self.goal_fusion.forward(a, b))
    }

    /// The tensors a VISTA starts from: `projector.*` and `goal_fusion.*` (the read-out is the
    /// pretext's own).
    pub fn vista_tensors(
        &self,
    ) -> std::collections::BTreeMap<String, crate::model::weights::HostTensor> {
        crate::model::weights::collect(self)
            .into_iter()
            .filter(|(name, _)| is_goal_fusion_tensor(name))
            .collect()
    }
}

/// The mean absolute angle (degrees) between the predicted and the labelled bearings of
/// `[B, PAIR_LABELS]` rows.
pub fn bearing_error_deg(pred: &[f32], labels: &[f32]) -> f64 {
    let rows = pred.len() / PAIR_LABELS;
    let sum: f64 = pred
        .chunks(PAIR_LABELS)
        .zip(labels.chunks(PAIR_LABELS))
        .map(|(p, l)| {
            let d = (p[1] as f64).atan2(p[0] as f64) - (l[1] as f64).atan2(l[0] as f64);
            d.sin().atan2(d.cos()).abs().to_degrees()
        })
        .sum();
    sum / rows.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::WorldParams;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

    /// By hand: from (1, 1) facing +y, a camera at (0, 2) facing −x lies 45° to the left at
    /// √2 m and looks 90° further left.
    #[test]
    fn labels_are_the_second_pose_in_the_first_ones_frame() {
        let a = Pose {
            x: 1.0,
            y: 1.0,
            yaw: FRAC_PI_2,
        };
        let b = Pose {
            x: 0.0,
            y: 2.0,
            yaw: std::f64::consts::PI,
        };
        let l = pair_labels(a, b);
        let want = [FRAC_PI_4.cos(), FRAC_PI_4.sin(), 0.0, 1.0, 2f64.sqrt().ln()];
        for (g, w) in l.iter().zip(want) {
            assert!((*g as f64 - w).abs() < 1e-6, "{l:?}");
        }
        // Mirrored, the same camera lies 45° to the right and looks 90° to the right.
        let mut m = l;
        mirror_labels(&mut m);
        let mirrored = pair_labels(
            Pose {
                x: 1.0,
                y: 1.0,
                yaw: -FRAC_PI_2,
            },
            Pose {
                x: 0.0,
                y: 0.0,
                yaw: std::f64::consts::PI,
            },
        );
        for (g, w) in m.iter().zip(mirrored) {
            assert!((g - w).abs() < 1e-6, "{m:?} against {mirrored:?}");
        }
    }

    /// In two rooms split by a wall, partners are clear, in range and never behind the wall.
    #[test]
    fn partners_are_clear_and_in_sight() {
        let rows = [
            "##########",
            "#........#",
            "#........#",
            "##########",
            "#........#",
            "#........#",
            "##########",
        ];
        let p = WorldParams {
            cell: 0.5,
            ..WorldParams::indoor()
        };
        let w = World::from_ascii(&rows, &p, 1).unwrap();
        // The text's first row is the top: rows 1–2 are y in [2.0, 3.0), the wall below them.
        let a = Pose {
            x: 1.25,
            y: 2.25,
            yaw: 0.0,
        };
        let mut rng = SplitMix64::new(5);
        let mut found = 0;
        for _ in 0..200 {
            if let Some(b) = sample_partner(&w, None, a, 0.2, &mut rng) {
                found += 1;
                let d = (b.x - a.x).hypot(b.y - a.y);
                assert!((PAIR_DISTANCE.0..=PAIR_DISTANCE.1).contains(&d), "{b:?}");
                assert!(w.clearance(b.x, b.y, 1.0) >= 0.2, "{b:?}");
                assert!(b.y > 2.0, "behind the wall: {b:?}");
            }
        }
        assert!(found > 150, "{found} of 200");
    }

    #[test]
    fn bearing_error_is_the_wrapped_angle() {
        let (c, s) = (170f64.to_radians().cos(), 170f64.to_radians().sin());
        let pred = [c as f32, s as f32, 1.0, 0.0, 0.0];
        let (c, s) = ((-170f64).to_radians().cos(), (-170f64).to_radians().sin());
        let labels = [c as f32, s as f32, 1.0, 0.0, 0.0];
        assert!((bearing_error_deg(&pred, &labels) - 20.0).abs() < 1e-4);
    }
}
