//! Learning-rate schedule per iteration, in timm's `CosineLRScheduler` semantics (what the
//! authors step per iteration): linear warmup from `warmup_lr_init` to each group's base rate,
//! then cosine from the base rate to `min_lr` over the whole run, the cosine measured from
//! step 0 (timm's `warmup_prefix = False`).

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    pub warmup_epochs: f64,
    pub warmup_lr_init: f64,
    pub min_lr: f64,
}

impl Default for ScheduleConfig {
    /// The paper's "Training hyperparameters" table.
    fn default() -> Self {
        Self {
            warmup_epochs: 3.0,
            warmup_lr_init: 1e-5,
            min_lr: 1e-6,
        }
    }
}

/// The rate of a group with base rate `base` at iteration `step` of `total` (warmup lasting
/// `warmup` iterations).
pub fn lr_at(cfg: &ScheduleConfig, base: f64, step: u64, warmup: u64, total: u64) -> f64 {
    if step < warmup {
        return cfg.warmup_lr_init + (base - cfg.warmup_lr_init) * step as f64 / warmup as f64;
    }
    let t = (step as f64 / total.max(1) as f64).min(1.0);
    cfg.min_lr + 0.5 * (base - cfg.min_lr) * (1.0 + (std::f64::consts::PI * t).cos())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warmup_then_cosine_per_group() {
        let c = ScheduleConfig::default();
        // 10 epochs of 100 iterations, warmup 3 epochs = 300 iterations.
        let (w, n) = (300, 1000);
        assert_eq!(lr_at(&c, 3e-4, 0, w, n), 1e-5);
        // Halfway through warmup: 1e-5 + (3e-4 − 1e-5)/2 = 1.55e-4.
        assert!((lr_at(&c, 3e-4, 150, w, n) - 1.55e-4).abs() < 1e-12);
        // The encoder group warms up from the same 1e-5 to its own 3e-5: 2e-5 halfway.
        assert!((lr_at(&c, 3e-5, 150, w, n) - 2e-5).abs() < 1e-12);
        // At the end of warmup timm's cosine is already at t = 0.3:
        // 1e-6 + 0.5·(3e-4 − 1e-6)·(1 + cos(0.3π)) = 1e-6 + 0.5·2.99e-4·1.587785 = 2.383739e-4.
        assert!((lr_at(&c, 3e-4, 300, w, n) - 2.383739e-4).abs() < 1e-9);
        // The last step reaches min_lr (t = 1).
        assert!((lr_at(&c, 3e-4, 1000, w, n) - 1e-6).abs() < 1e-15);
    }
}
