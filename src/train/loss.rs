//! The VISTA objective (paper eq.): total = λ·L_action + μ(1−λ)·L_distance, with the authors'
//! masked action loss, and the waypoint cosine-similarity metrics.

use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::model::vista::VistaOutput;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossConfig {
    /// λ: weight of the action loss.
    pub lambda: f64,
    /// μ: scale of the distance loss (its values are ~100× larger than the action loss's).
    pub mu: f64,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            lambda: 0.5,
            mu: 0.01,
        }
    }
}

/// Labels of a batch: `action` `[B, ℓ, A]`, `distance` `[B]`, `mask` `[B]` (1 = use the action).
#[derive(Debug, Clone)]
pub struct Labels {
    pub action: Tensor<3>,
    pub distance: Tensor<1>,
    pub mask: Tensor<1>,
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
}

/// λ·w_a·L_action + μ(1−λ)·w_d·L_distance.
fn combine(
    action: &Tensor<1>,
    distance: &Tensor<1>,
    cfg: &LossConfig,
    (action_w, distance_w): (f64, f64),
) -> Tensor<1> {
    action.clone() * (cfg.lambda * action_w)
        + distance.clone() * (cfg.mu * (1.0 - cfg.lambda) * distance_w)
}

impl LossOutput {
    /// This (part of a batch's) loss weighted as its share of the whole batch's: action terms
    /// by `action_w`, the distance term by `distance_w`, the total rebuilt from both.
    pub fn weighted(self, cfg: &LossConfig, (action_w, distance_w): (f64, f64)) -> LossOutput {
        LossOutput {
            total: combine(&self.action, &self.distance, cfg, (action_w, distance_w)),
            action: self.action * action_w,
            distance: self.distance * distance_w,
            cos_sim: self.cos_sim * action_w,
            multi_cos_sim: self.multi_cos_sim * action_w,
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
        }
    }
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
/// `configs/README.md`, `[loss]`).
pub fn vista_loss(out: &VistaOutput, labels: &Labels, cfg: &LossConfig) -> LossOutput {
    let [b, l, a] = out.action.dims();
    let sq = (out.action.clone() - labels.action.clone()).square();
    let per_sample = sq.reshape([b, l * a]).mean_dim(1).reshape([b]);
    let action = action_reduce(per_sample, &labels.mask);
    let distance = (out.distance.clone() - labels.distance.clone())
        .square()
        .mean();
    let total = combine(&action, &distance, cfg, (1.0, 1.0));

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
    }
}
