//! The GPU code path, tested: the wgpu backend's forward and one training step agree with flex
//! on a tiny VISTA. In CI this runs on Debian's software Vulkan (lavapipe); it is skipped, with
//! the reason printed, only where no wgpu adapter exists.

use crate::common::*;
use burn::tensor::Device;
use vista::model::vista::VistaConfig;
use vista::model::weights::{self, HostTensor};
use vista::train::loss::{vista_loss, Labels, LossConfig};
use vista::train::optim::{clip_global_norm, grads_by_name, AdamW, AdamWConfig};

fn config() -> VistaConfig {
    tiny_vista_config(true)
}

/// Forward outputs, loss, and the weights after one clipped AdamW step.
fn run(
    device: &Device,
) -> (
    Vec<f32>,
    Vec<f32>,
    f32,
    std::collections::BTreeMap<String, HostTensor>,
) {
    let io = load_fixture("vista/tiny/io.safetensors");
    let t = load_fixture("vista/tiny/model.safetensors");
    let ad = device.clone().autodiff();
    let model = weights::load(config().init(&ad), &t, true, "tiny").unwrap();
    let out = model.forward(
        io["obs_images"].to_tensor(&ad),
        io["goal_image"].to_tensor(&ad),
        Some(io["history"].to_tensor(&ad)),
        1.0,
    );
    let labels = Labels {
        action: io["action_label"].to_tensor(&ad),
        distance: io["dist_label"].to_tensor(&ad),
        mask: io["action_mask"].to_tensor(&ad),
        goal_position: None,
        goal_shown: None,
    };
    let loss = vista_loss(&out, &labels, &LossConfig::default());
    let (act, dist) = (
        HostTensor::from_tensor(&out.action).data,
        HostTensor::from_tensor(&out.distance).data,
    );
    let total = HostTensor::from_tensor(&loss.total).data[0];
    let g = loss.total.backward();
    let mut grads = grads_by_name(&model, &g);
    clip_global_norm(&mut grads, 1.0);
    let mut opt = AdamW::new(AdamWConfig::default());
    let lr = |n: &str| {
        Some(if n.starts_with("encoder.") {
            3e-5
        } else {
            3e-4
        })
    };
    let model = opt.step(model, &grads, &lr);
    (act, dist, total, weights::collect(&model))
}

#[test]
fn wgpu_forward_and_training_step_agree_with_flex() {
    let _rng = crate::common::burn_rng();
    let Some(gpu) = vista::backend::wgpu_device() else {
        println!("SKIPPED: no wgpu adapter on this machine (install mesa-vulkan-drivers)");
        return;
    };
    println!("wgpu device: {gpu:?}");
    let (a_cpu, d_cpu, l_cpu, w_cpu) = run(&Device::flex());
    let (a_gpu, d_gpu, l_gpu, w_gpu) = run(&gpu);
    assert!(max_abs_diff(&a_cpu, &a_gpu) <= 1e-3, "action");
    assert!(max_abs_diff(&d_cpu, &d_gpu) <= 1e-3, "distance");
    assert!((l_cpu - l_gpu).abs() <= 1e-3, "loss {l_cpu} vs {l_gpu}");
    for (k, v) in &w_cpu {
        let d = max_abs_diff(&v.data, &w_gpu[k].data);
        assert!(d <= 1e-3, "{k} after one step differs by {d}");
    }
}
