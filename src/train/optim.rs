//! AdamW with PyTorch's semantics, per-group learning rates, and global-norm gradient clipping
//! like `torch.nn.utils.clip_grad_norm_` (Burn's built-in clipping is per parameter).
//!
//! The moments are keyed by parameter *name* (the PyTorch key), not by Burn's `ParamId`, so
//! the optimizer state can be written to safetensors beside the weights and resumed in a new
//! process.

use std::collections::BTreeMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Gradients, Tensor};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::model::weights::HostTensor;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamWConfig {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    /// PyTorch's `torch.optim.AdamW` defaults (Burn's differ: eps 1e-5, weight decay 1e-4).
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.01,
        }
    }
}

/// Parameter names → learning rate for this step; `None` = not updated (frozen).
pub trait LrFor {
    fn lr_for(&self, name: &str) -> Option<f64>;
}

impl<F: Fn(&str) -> Option<f64>> LrFor for F {
    fn lr_for(&self, name: &str) -> Option<f64> {
        self(name)
    }
}

/// Moments of one parameter, flattened.
#[derive(Debug, Clone)]
struct Moments {
    m: Tensor<1>,
    v: Tensor<1>,
}

#[derive(Debug, Clone)]
pub struct AdamW {
    pub config: AdamWConfig,
    /// Completed optimizer steps (PyTorch's per-parameter `step`, shared here).
    pub step: u64,
    state: BTreeMap<String, Moments>,
}

/// Dotted module path of the parameter being visited (no layout translation: the optimizer
/// state is in Burn's layout, keyed by the same dotted names as the weights).
#[derive(Default)]
struct Path(Vec<String>);

impl Path {
    fn name(&self) -> String {
        self.0.join(".")
    }
}

/// Gradients of all trainable parameters by name, on the inner (non-autodiff) backend.
pub type GradMap = BTreeMap<String, Tensor<1>>;

/// Extracts the gradients of `module`'s parameters (flattened), by dotted name.
pub fn grads_by_name<M: Module>(module: &M, grads: &Gradients) -> GradMap {
    struct V<'a> {
        path: Path,
        grads: &'a Gradients,
        out: GradMap,
    }
    impl ModuleVisitor for V<'_> {
        fn enter_module(&mut self, name: &str, _c: &str) {
            self.path.0.push(name.into());
        }
        fn exit_module(&mut self, _n: &str, _c: &str) {
            self.path.0.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = param.val().grad(self.grads) {
                let n = g.shape().num_elements();
                self.out.insert(self.path.name(), g.reshape([n]));
            }
        }
    }
    let mut v = V {
        path: Path::default(),
        grads,
        out: GradMap::new(),
    };
    module.visit(&mut v);
    v.out
}

/// Adds `more` into `acc` (gradient accumulation over micro-batches).
pub fn accumulate(acc: &mut GradMap, more: GradMap) {
    // On all cores: one element-wise pass per parameter, each op on one thread in Burn's CPU
    // backends (as the AdamW update).
    let pairs: Vec<_> = more
        .into_iter()
        .map(|(k, g)| {
            let a = acc.remove(&k);
            (k, g, a)
        })
        .collect();
    let sums: Vec<(String, Tensor<1>)> = pairs
        .into_par_iter()
        .map(|(k, g, a)| match a {
            Some(a) => (k, a + g),
            None => (k, g),
        })
        .collect();
    acc.extend(sums);
}

/// Scales every gradient (e.g. 1/micro-batches after accumulation).
pub fn scale(grads: &mut GradMap, factor: f64) {
    grads
        .par_iter_mut()
        .for_each(|(_, g)| *g = g.clone() * factor);
}

/// Global L2 norm over all gradients (one host sync).
pub fn global_norm(grads: &GradMap) -> f64 {
    let parts: Vec<Tensor<1>> = grads
        .par_iter()
        .map(|(_, g)| g.clone().square().sum())
        .collect();
    if parts.is_empty() {
        return 0.0;
    }
    let total = Tensor::cat(parts, 0).sum();
    let v: f32 = total.into_scalar::<f32>();
    (v as f64).sqrt()
}

/// `clip_grad_norm_`: if the global norm exceeds `max_norm`, scale all gradients by
/// `max_norm / (norm + 1e-6)`. Returns the norm before clipping.
pub fn clip_global_norm(grads: &mut GradMap, max_norm: f64) -> f64 {
    let norm = global_norm(grads);
    clip_to_norm(grads, norm, max_norm);
    norm
}

/// The scaling step of [`clip_global_norm`] for an already computed `norm`.
pub fn clip_to_norm(grads: &mut GradMap, norm: f64, max_norm: f64) {
    let coef = max_norm / (norm + 1e-6);
    if coef < 1.0 {
        scale(grads, coef);
    }
}

/// The authors' clipping (`torch.clamp` in a gradient hook): every element into ±`max`.
pub fn clip_value(grads: &mut GradMap, max: f64) {
    for g in grads.values_mut() {
        *g = g.clone().clamp(-max, max);
    }
}

impl AdamW {
    pub fn new(config: AdamWConfig) -> Self {
        Self {
            config,
            step: 0,
            state: BTreeMap::new(),
        }
    }

    /// One update of every parameter that has a gradient and a learning rate.
    pub fn step<M: Module>(&mut self, module: M, grads: &GradMap, lr: &dyn LrFor) -> M {
        self.step += 1;
        let t = self.step as i32;
        let c = self.config;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2 = 1.0 - c.beta2.powi(t);
        // 1. The parameters to update, flattened, with their learning rates.
        struct Collect<'a> {
            path: Path,
            grads: &'a GradMap,
            lr: &'a dyn LrFor,
            out: Vec<(String, Tensor<1>, f64)>,
        }
        impl ModuleVisitor for Collect<'_> {
            fn enter_module(&mut self, name: &str, _c: &str) {
                self.path.0.push(name.into());
            }
            fn exit_module(&mut self, _n: &str, _c: &str) {
                self.path.0.pop();
            }
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let name = self.path.name();
                if let (true, Some(lr)) = (self.grads.contains_key(&name), self.lr.lr_for(&name)) {
                    let p = param.val().inner();
                    let n = p.shape().num_elements();
                    self.out.push((name, p.reshape([n]), lr));
                }
            }
        }
        let mut collect = Collect {
            path: Path::default(),
            grads,
            lr,
            out: Vec::new(),
        };
        module.visit(&mut collect);
        // 2. The updates, spread over the cores: a dozen element-wise passes over every
        // parameter, each op on one thread in Burn's CPU backends (10 % of a paper-size
        // training step on one thread).
        let jobs: Vec<_> = collect
            .out
            .into_iter()
            .map(|(name, p, lr)| {
                let mo = self.state.remove(&name);
                (name, p, lr, mo)
            })
            .collect();
        let updated: BTreeMap<String, Tensor<1>> = jobs
            .into_par_iter()
            .map(|(name, p, lr, mo)| {
                let g = grads[&name].clone();
                let mo = mo.unwrap_or_else(|| Moments {
                    m: g.zeros_like(),
                    v: g.zeros_like(),
                });
                let m = mo.m * c.beta1 + g.clone() * (1.0 - c.beta1);
                let v = mo.v * c.beta2 + g.square() * (1.0 - c.beta2);
                let denom = (v.clone().sqrt() / bc2.sqrt()) + c.eps;
                let update = (m.clone() / denom) * (lr / bc1);
                let new = p * (1.0 - lr * c.weight_decay) - update;
                (name, new, Moments { m, v })
            })
            .collect::<Vec<_>>()
            .into_iter()
            .map(|(name, new, mo)| {
                self.state.insert(name.clone(), mo);
                (name, new)
            })
            .collect();
        // 3. The new values into the module.
        struct Map<'a> {
            path: Path,
            updated: &'a BTreeMap<String, Tensor<1>>,
        }
        impl ModuleMapper for Map<'_> {
            fn enter_module(&mut self, name: &str, _c: &str) {
                self.path.0.push(name.into());
            }
            fn exit_module(&mut self, _n: &str, _c: &str) {
                self.path.0.pop();
            }
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                let Some(new) = self.updated.get(&self.path.name()) else {
                    return param;
                };
                param.map(|p| {
                    let shape = p.shape();
                    let grad = p.is_require_grad();
                    Tensor::from_inner(new.clone().reshape(shape)).set_require_grad(grad)
                })
            }
        }
        module.map(&mut Map {
            path: Path::default(),
            updated: &updated,
        })
    }

    /// The moments as host tensors (`<name>.exp_avg`, `<name>.exp_avg_sq`), for the resume state.
    pub fn state_tensors(&self) -> BTreeMap<String, HostTensor> {
        let mut out = BTreeMap::new();
        for (k, mo) in &self.state {
            out.insert(format!("{k}.exp_avg"), HostTensor::from_tensor(&mo.m));
            out.insert(format!("{k}.exp_avg_sq"), HostTensor::from_tensor(&mo.v));
        }
        out
    }

    /// Restores the moments written by [`AdamW::state_tensors`].
    pub fn load_state(
        &mut self,
        step: u64,
        tensors: &BTreeMap<String, HostTensor>,
        device: &burn::tensor::Device,
    ) -> Result<(), String> {
        self.step = step;
        self.state.clear();
        for (k, m) in tensors {
            let Some(name) = k.strip_suffix(".exp_avg") else {
                continue;
            };
            let v = tensors
                .get(&format!("{name}.exp_avg_sq"))
                .ok_or_else(|| format!("optimizer state: {name}.exp_avg_sq missing"))?;
            self.state.insert(
                name.to_string(),
                Moments {
                    m: m.to_tensor(device),
                    v: v.to_tensor(device),
                },
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn linear(device: &Device) -> burn::nn::Linear {
        let w = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, -2.0], [2, 1]), device);
        let b = Tensor::<1>::from_data(TensorData::new(vec![0.5f32], [1]), device);
        burn::nn::Linear {
            weight: Param::from_tensor(w),
            bias: Some(Param::from_tensor(b)),
        }
    }

    /// Two AdamW steps on a 2→1 linear layer, checked against PyTorch's update rule by hand.
    #[test]
    fn matches_pytorch_adamw_and_global_clipping() {
        let device = Device::flex().autodiff();
        let mut model = linear(&device);
        let mut opt = AdamW::new(AdamWConfig::default());
        let x = Tensor::<2>::from_data(TensorData::new(vec![3.0f32, 4.0], [1, 2]), &device);
        // y = w·x + b = 3 − 8 + 0.5 = −4.5; loss = y → dL/dw = x = (3, 4), dL/db = 1.
        let loss = model.forward(x.clone()).sum();
        let g = loss.backward();
        let mut grads = grads_by_name(&model, &g);
        // Global norm √(9 + 16 + 1) = √26 ≈ 5.0990; clipped to 1 → scale 1/(√26 + 1e-6).
        let norm = clip_global_norm(&mut grads, 1.0);
        assert!((norm - 26f64.sqrt()).abs() < 1e-5);
        let lr = |_: &str| Some(0.1);
        model = opt.step(model, &grads, &lr);
        // Step 1: m̂ = g, v̂ = g², update = lr·g/(|g| + 1e-8) ≈ lr·sign(g) = 0.1;
        // decay first: w ← w·(1 − 0.1·0.01) = w·0.999.
        let w = HostTensor::from_tensor(&model.weight.val()).data;
        let b = HostTensor::from_tensor(&model.bias.as_ref().unwrap().val()).data;
        assert!((w[0] - (1.0 * 0.999 - 0.1)).abs() < 1e-6, "{w:?}");
        assert!((w[1] - (-2.0 * 0.999 - 0.1)).abs() < 1e-6, "{w:?}");
        assert!((b[0] - (0.5 * 0.999 - 0.1)).abs() < 1e-6, "{b:?}");
        // Step 2 with a gradient of 2× the first (unclipped): for each element g2 = 2·g1 where
        // g1 = the clipped first gradient c = g/√26; m = 0.9·0.1c + 0.1·2c = 0.29c,
        // v = 0.999·0.001c² + 0.001·4c² = 0.004999c²; m̂ = 0.29c/0.19, v̂ = 0.004999c²/0.001999.
        // update = 0.1·(0.29/0.19)/√(0.004999/0.001999) = 0.1·1.526316/1.581386 = 0.0965182.
        let mut grads2 = grads.clone();
        scale(&mut grads2, 2.0);
        let w_before = w.clone();
        model = opt.step(model, &grads2, &lr);
        let w = HostTensor::from_tensor(&model.weight.val()).data;
        assert!(
            (w[0] - (w_before[0] * 0.999 - 0.0965182)).abs() < 2e-6,
            "{w:?}"
        );
        // Frozen parameters (no learning rate) are untouched.
        let frozen = |n: &str| if n == "bias" { None } else { Some(0.1) };
        let b_before = HostTensor::from_tensor(&model.bias.as_ref().unwrap().val()).data;
        model = opt.step(model, &grads2, &frozen);
        let b_after = HostTensor::from_tensor(&model.bias.as_ref().unwrap().val()).data;
        assert_eq!(b_before, b_after);
        // The state round-trips through host tensors.
        let mut again = AdamW::new(AdamWConfig::default());
        again
            .load_state(opt.step, &opt.state_tensors(), &device)
            .unwrap();
        assert_eq!(again.state_tensors(), opt.state_tensors());
    }
}
