//! The paper-size VISTA model (≈42M parameters): one training step (forward, backward, global
//! clipping, AdamW update) at batch 2, and inference at batch 5.

mod common;

use burn::tensor::{Distribution, Tensor};
use vista::model::vista::VistaConfig;
use vista::train::loss::{vista_loss, Labels, LossConfig};
use vista::train::optim::{clip_global_norm, grads_by_name, AdamW, AdamWConfig};

fn main() {
    let cfg = VistaConfig::default();
    let only = std::env::var("VISTA_BENCH_ONLY").unwrap_or_default();
    for (name, device) in common::backends() {
        let [h, w] = cfg.image_size;
        let (k, l) = (cfg.context, cfg.horizon);
        let inputs = |b: usize, device: &burn::tensor::Device| {
            (
                Tensor::<5>::random([b, k, 3, h, w], Distribution::Normal(0.0, 1.0), device),
                Tensor::<4>::random([b, 3, h, w], Distribution::Normal(0.0, 1.0), device),
                Tensor::<3>::random([b, k - 1, 4], Distribution::Normal(0.0, 1.0), device),
            )
        };
        if only.is_empty() || only == "infer" {
            let model = cfg.init(&device);
            let (obs, goal, hist) = inputs(5, &device);
            common::time(&format!("VISTA inference batch 5 [{name}]"), 1, 5, || {
                let out = model.forward(obs.clone(), goal.clone(), Some(hist.clone()), 1.0);
                let _ = out.action.into_data();
            });
        }
        if only.is_empty() || only == "train" {
            let ad = device.clone().autodiff();
            let mut model = cfg.init(&ad);
            let mut opt = AdamW::new(AdamWConfig::default());
            let (obs, goal, hist) = inputs(2, &ad);
            let labels = Labels {
                action: Tensor::random([2, l, 4], Distribution::Normal(0.0, 1.0), &ad),
                distance: Tensor::random([2], Distribution::Uniform(0.0, 10.0), &ad),
                mask: Tensor::ones([2], &ad),
            };
            common::time(&format!("VISTA train step batch 2 [{name}]"), 1, 5, || {
                let out = model.forward(obs.clone(), goal.clone(), Some(hist.clone()), 1.0);
                let loss = vista_loss(&out, &labels, &LossConfig::default());
                let g = loss.total.backward();
                let mut grads = grads_by_name(&model, &g);
                clip_global_norm(&mut grads, 1.0);
                let lr = |n: &str| {
                    Some(if n.starts_with("encoder.") {
                        3e-5
                    } else {
                        3e-4
                    })
                };
                model = opt.step(model.clone(), &grads, &lr);
            });
            if let Some(mb) = common::peak_rss_mb() {
                println!("peak RSS after training steps [{name}]: {mb:.0} MB");
            }
        }
    }
}
