//! The VISTA objective (paper eq.): total = λ·L_action + μ(1−λ)·L_distance, with the authors'
//! masked action loss, and the waypoint cosine-similarity metrics.

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::model::vista::VistaOutput;

/// How each waypoint value's error counts in L_action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionNorm {
    /// The authors' squared error: the model learns the conditional mean of the waypoints.
    #[default]
    L2,
    /// Absolute error: the conditional median. Where the images leave two ways open (turn
    /// through the door or go on), the mean is a weak turn between them that takes neither;
    /// the median is the likelier way, at full size. Tried on the closed-loop benchmark and not
    /// adopted: the turns were no stronger, and on the unit (cos, sin) it has a local minimum
    /// at the reversed heading (`configs/README.md`).
    L1,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossConfig {
    /// λ: weight of the action loss.
    pub lambda: f64,
    /// μ: scale of the distance loss (its values are ~100× larger than the action loss's).
    pub mu: f64,
    /// α ≥ 0: in training, each labelled sample's action loss weighs 1 + α·|ψ_ℓ|/(π/2), ψ_ℓ
    /// the heading change at the last waypoint (so a 90° turn weighs 1 + α). Turns are few in
    /// driving data, and at a junction only the goal image tells which way, so the paper's
    /// uniform weights let a model that drives straight score well. 0 (the default) is the
    /// paper's loss; evaluation metrics are always unweighted.
    pub turn_weight: f64,
    /// β ≥ 0: weight of the goal-bearing loss, the mean squared error between the goal head's
    /// output and the unit vector towards the goal, over samples whose goal lies more than one
    /// step away (a nearer goal's bearing is odometry noise). Needs `model.goal_head`; 0 (the
    /// default) is the paper's loss.
    pub goal_weight: f64,
    /// The error of L_action in training; evaluation metrics are always the squared error.
    pub action_norm: ActionNorm,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            lambda: 0.5,
            mu: 0.01,
            turn_weight: 0.0,
            goal_weight: 0.0,
            action_norm: ActionNorm::L2,
        }
    }
}

/// Labels of a batch: `action` `[B, ℓ, A]`, `distance` `[B]`, `mask` `[B]` (1 = use the action).
#[derive(Debug, Clone)]
pub struct Labels {
    pub action: Tensor<3>,
    pub distance: Tensor<1>,
    pub mask: Tensor<1>,
    /// `[B, 2]`: the goal's position in the current frame, /φ (for [`LossConfig::goal_weight`]).
    pub goal_position: Option<Tensor<2>>,
    /// `[B]`: 0 where the model saw the goal mask instead of the goal
    /// (`model.goal_mask_prob`): those rows' distance and bearing are not asked for. None: 1.
    pub goal_shown: Option<Tensor<1>>,
}

/// Scalars are `[1]` tensors so the total can be back-propagated.
#[derive(Debug, Clone)]
pub struct LossOutput {
    pub total: Tensor<1>,
    pub action: Tensor<1>,
    pub distance: Tensor<1>,
    /// Mean per-waypoint cosine similarity of the xy predictions (masked like the loss).
    pub cos_sim: Tensor<1>,
    /// Cosine similarity of the whole flattened xy trajectory (masked like the loss).
    pub multi_cos_sim: Tensor<1>,
    /// The goal-bearing MSE (0 without a goal head or goal labels).
    pub goal: Tensor<1>,
}

/// λ·w_a·L_action + μ(1−λ)·w_d·L_distance + β·w_d·L_goal (the goal term, like the distance,
/// counts every sample).
fn combine(
    (action, distance, goal): (&Tensor<1>, &Tensor<1>, &Tensor<1>),
    cfg: &LossConfig,
    (action_w, distance_w): (f64, f64),
) -> Tensor<1> {
    action.clone() * (cfg.lambda * action_w)
        + distance.clone() * (cfg.mu * (1.0 - cfg.lambda) * distance_w)
        + goal.clone() * (cfg.goal_weight * distance_w)
}

impl LossOutput {
    /// This (part of a batch's) loss weighted as its share of the whole batch's: action terms
    /// by `action_w`, the distance term by `distance_w`, the total rebuilt from both.
    pub fn weighted(self, cfg: &LossConfig, (action_w, distance_w): (f64, f64)) -> LossOutput {
        LossOutput {
            total: combine(
                (&self.action, &self.distance, &self.goal),
                cfg,
                (action_w, distance_w),
            ),
            action: self.action * action_w,
            distance: self.distance * distance_w,
            cos_sim: self.cos_sim * action_w,
            multi_cos_sim: self.multi_cos_sim * action_w,
            goal: self.goal * distance_w,
        }
    }

    /// Field-wise sum (the shards of one batch).
    pub fn sum(self, other: LossOutput) -> LossOutput {
        LossOutput {
            total: self.total + other.total,
            action: self.action + other.action,
            distance: self.distance + other.distance,
            cos_sim: self.cos_sim + other.cos_sim,
            multi_cos_sim: self.multi_cos_sim + other.multi_cos_sim,
            goal: self.goal + other.goal,
        }
    }
}

/// Per-sample action weights for [`LossConfig::turn_weight`]: `mask[i]·(1 + α·|ψ_ℓ|/(π/2))`
/// from row-major labels `[B, ℓ, 4]` (x/φ, y/φ, cos ψ, sin ψ), ψ_ℓ in [−π, π]. Linear in |ψ|
/// rather than 1 − cos ψ, because a slow drive's horizon spans a few decimetres, where even a
/// corner turns the heading by only 0.2–0.5 rad. A non-finite heading counts as straight, so a
/// bad label never gets a large weight.
pub fn turn_weights(mask: &[f32], action: &[f32], horizon: usize, alpha: f64) -> Vec<f32> {
    let per = horizon * 4;
    mask.iter()
        .enumerate()
        .map(|(i, &m)| {
            let last = &action[i * per + per - 4..i * per + per];
            let psi = (last[3] as f64).atan2(last[2] as f64).abs();
            let turn = if psi.is_finite() { psi } else { 0.0 };
            (m as f64 * (1.0 + alpha * turn / std::f64::consts::FRAC_PI_2)) as f32
        })
        .collect()
}

/// The authors' reduction: mean over the batch of masked per-sample values, divided by
/// (mask mean + 0.01) so a batch with few valid actions is not under-weighted.
fn action_reduce(per_sample: Tensor<1>, mask: &Tensor<1>) -> Tensor<1> {
    (per_sample * mask.clone()).mean() / (mask.clone().mean() + 0.01)
}

/// PyTorch's `cosine_similarity` along the last dim (each norm clamped at 1e-8).
fn cosine<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> Tensor<D> {
    let na = a.clone().square().sum_dim(D - 1).sqrt().clamp_min(1e-8);
    let nb = b.clone().square().sum_dim(D - 1).sqrt().clamp_min(1e-8);
    ((a / na) * (b / nb)).sum_dim(D - 1)
}

/// L_action is the authors' form: per sample the mean over all ℓ × A values (x/φ, y/φ, cos,
/// sin), not the paper's mean over waypoints of ‖Δw‖²; the position term weighs ¼ of the
/// paper's and a heading term of equal weight is added (decision documented in
/// `configs/README.md`, `[loss]`); that comparison holds for squared errors, the default
/// [`LossConfig::action_norm`].
pub fn vista_loss(out: &VistaOutput, labels: &Labels, cfg: &LossConfig) -> LossOutput {
    let [b, l, a] = out.action.dims();
    let diff = out.action.clone() - labels.action.clone();
    let err = match cfg.action_norm {
        ActionNorm::L2 => diff.square(),
        ActionNorm::L1 => diff.abs(),
    };
    let per_sample = err.reshape([b, l * a]).mean_dim(1).reshape([b]);
    let action = action_reduce(per_sample, &labels.mask);
    let shown = |per_row: Tensor<1>| match &labels.goal_shown {
        Some(w) => per_row * w.clone(),
        None => per_row,
    };
    // Means over every row, masked ones counting 0, so a shard's share stays its row count.
    let distance = shown((out.distance.clone() - labels.distance.clone()).square()).mean();
    let goal = match (&out.goal, &labels.goal_position) {
        (Some(pred), Some(pos)) => shown(goal_bearing_loss(pred.clone(), pos.clone())).mean(),
        _ => distance.zeros_like(),
    };
    let total = combine((&action, &distance, &goal), cfg, (1.0, 1.0));

    let pxy = out.action.clone().detach().slice([0..b, 0..l, 0..2]);
    let lxy = labels.action.clone().slice([0..b, 0..l, 0..2]);
    let per_wp = cosine(pxy.clone(), lxy.clone())
        .reshape([b, l])
        .mean_dim(1)
        .reshape([b]);
    let cos_sim = action_reduce(per_wp, &labels.mask);
    let flat = cosine(pxy.reshape([b, l * 2]), lxy.reshape([b, l * 2])).reshape([b]);
    let multi_cos_sim = action_reduce(flat, &labels.mask);
    LossOutput {
        total,
        action,
        distance,
        cos_sim,
        multi_cos_sim,
        goal,
    }
}

/// Per row, ‖pred − g/‖g‖‖² / 2 for goals g more than one step away; nearer goals count 0 (the
/// caller's batch mean keeps the term's scale independent of how many there are).
fn goal_bearing_loss(pred: Tensor<2>, position: Tensor<2>) -> Tensor<1> {
    let [b, _] = pred.dims();
    let norm = position.clone().square().sum_dim(1).sqrt();
    let far = norm.clone().greater_elem(1.0).float();
    let unit = position / norm.clamp_min(1.0);
    ((pred - unit).square().mean_dim(1) * far).reshape([b])
}

#[cfg(test)]
mod tests {
    use super::{goal_bearing_loss, turn_weights};
    use burn::tensor::{Device, Tensor, TensorData};

    /// By hand: a goal at (3, 4) has bearing (0.6, 0.8), so predicting (1, 0) costs
    /// (0.4² + 0.8²)/2 = 0.4; a goal half a step away counts 0; a goal at (0, −2) against a
    /// prediction of (0.6, 0.8) costs (0.6² + 1.8²)/2 = 1.8. The mean over the 3 rows is 2.2/3.
    #[test]
    fn the_goal_bearing_loss_compares_with_the_unit_vector_to_far_goals_only() {
        let device = Device::flex();
        let t = |v: [f32; 6]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [3, 2]), &device);
        let loss = goal_bearing_loss(
            t([1.0, 0.0, 0.0, 0.0, 0.6, 0.8]),
            t([3.0, 4.0, 0.5, 0.0, 0.0, -2.0]),
        )
        .mean();
        let got = loss.to_data().try_into_vec_as::<f32>().unwrap()[0];
        assert!((got - 2.2 / 3.0).abs() < 1e-5, "{got}");
    }

    /// Rows whose goal was masked (`Labels::goal_shown` 0) count 0 in the distance and bearing
    /// means and keep their action loss: by hand, distances off by 2 and 4 with the second row
    /// masked give (4 + 0)/2 = 2; the action loss is the unmasked one.
    #[test]
    fn masked_goals_drop_out_of_the_distance_and_bearing_terms() {
        use super::{vista_loss, Labels, LossConfig};
        use crate::model::vista::VistaOutput;
        let device = Device::flex();
        let out = VistaOutput {
            distance: Tensor::<1>::from_floats([3.0, 9.0], &device),
            action: Tensor::<3>::zeros([2, 1, 4], &device),
            goal: Some(Tensor::<2>::from_floats([[0.0, 1.0], [0.0, 1.0]], &device)),
        };
        let labels = |shown: Option<[f32; 2]>| Labels {
            action: Tensor::<3>::ones([2, 1, 4], &device),
            distance: Tensor::<1>::from_floats([1.0, 5.0], &device),
            mask: Tensor::<1>::from_floats([1.0, 1.0], &device),
            goal_position: Some(Tensor::<2>::from_floats([[3.0, 0.0], [3.0, 0.0]], &device)),
            goal_shown: shown.map(|s| Tensor::<1>::from_floats(s, &device)),
        };
        let v = |t: Tensor<1>| t.into_scalar::<f32>();
        let cfg = LossConfig::default();
        let all = vista_loss(&out, &labels(None), &cfg);
        let half = vista_loss(&out, &labels(Some([1.0, 0.0])), &cfg);
        assert!((v(all.distance.clone()) - 10.0).abs() < 1e-5);
        assert!((v(half.distance) - 2.0).abs() < 1e-5);
        // Bearing (0, 1) against (1, 0): (1 + 1)/2 = 1 per row.
        assert!((v(all.goal) - 1.0).abs() < 1e-5);
        assert!((v(half.goal) - 0.5).abs() < 1e-5);
        assert_eq!(v(half.action), v(all.action));
    }

    /// By hand, one labelled waypoint (2, −1, 0, 0) against a prediction of 0: squared errors
    /// (4 + 1)/4 = 1.25, absolute errors (2 + 1)/4 = 0.75, each over (mask mean 1 + 0.01).
    #[test]
    fn the_action_norm_picks_squared_or_absolute_errors() {
        use super::{vista_loss, ActionNorm, Labels, LossConfig};
        use crate::model::vista::VistaOutput;
        let device = Device::flex();
        let out = VistaOutput {
            distance: Tensor::<1>::from_floats([0.0], &device),
            action: Tensor::<3>::zeros([1, 1, 4], &device),
            goal: None,
        };
        let labels = Labels {
            action: Tensor::<3>::from_floats([[[2.0, -1.0, 0.0, 0.0]]], &device),
            distance: Tensor::<1>::from_floats([0.0], &device),
            mask: Tensor::<1>::from_floats([1.0], &device),
            goal_position: None,
            goal_shown: None,
        };
        let action = |action_norm| {
            let cfg = LossConfig {
                action_norm,
                ..LossConfig::default()
            };
            vista_loss(&out, &labels, &cfg).action.into_scalar::<f32>()
        };
        assert!((action(ActionNorm::L2) - 1.25 / 1.01).abs() < 1e-5);
        assert!((action(ActionNorm::L1) - 0.75 / 1.01).abs() < 1e-5);
    }

    /// One sample of ℓ = 2 waypoints whose last heading is `psi`.
    fn labels(psi: f32) -> Vec<f32> {
        vec![1.0, 0.0, 1.0, 0.0, 2.0, 0.5, psi.cos(), psi.sin()]
    }

    #[test]
    fn turn_weights_grow_with_the_last_heading_change() {
        let mut action = labels(0.0);
        action.extend(labels(std::f32::consts::FRAC_PI_2));
        action.extend(labels(-std::f32::consts::PI));
        action.extend(labels(std::f32::consts::FRAC_PI_2));
        let w = turn_weights(&[1.0, 1.0, 1.0, 0.0], &action, 2, 3.0);
        // straight 1, a 90° turn (either side) 1 + α, a U-turn 1 + 2α, and unlabelled stays 0.
        let want = [1.0, 4.0, 7.0, 0.0];
        for (a, b) in w.iter().zip(want) {
            assert!((a - b).abs() < 1e-5, "{w:?}");
        }
        // Half a right angle weighs half as much more; scaled (cos, sin) give the same weight,
        // and a zero or NaN heading counts as straight.
        let mut odd = labels(std::f32::consts::FRAC_PI_4);
        odd[6] *= 5.0;
        odd[7] *= 5.0;
        odd.extend([0.0; 4].iter().chain(&[0.0; 4]));
        odd.extend([0.0, 0.0, 1.0, 0.0, 1.0, 0.0, f32::NAN, 0.5]);
        let w = turn_weights(&[1.0, 1.0, 1.0], &odd, 2, 3.0);
        assert!(
            (w[0] - 2.5).abs() < 1e-5 && w[1] == 1.0 && w[2] == 1.0,
            "{w:?}"
        );
        // α = 0 is the paper's loss: the weights are the mask.
        assert_eq!(
            turn_weights(&[1.0, 0.0], &labels(1.0).repeat(2), 2, 0.0),
            [1.0, 0.0]
        );
    }
}
