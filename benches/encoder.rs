//! Forward of DINOv3 ViT-S/16 on 6 images at 192×192 (the frames of one VISTA sample).

mod common;

use burn::tensor::{Distribution, Tensor};
use vista::model::dinov3::{seeded_hf_weights, Dinov3Config};

fn main() {
    let cfg = Dinov3Config::default();
    for (name, device) in common::backends() {
        let w = seeded_hf_weights(&cfg, 1, &device);
        let model = cfg.init(&device).load_tensors(&w, true, "seeded").unwrap();
        let x = Tensor::<4>::random([6, 3, 192, 192], Distribution::Normal(0.0, 1.0), &device);
        common::time(
            &format!("encoder ViT-S/16 6×192² forward [{name}]"),
            2,
            10,
            || {
                let out = model.forward(x.clone());
                let _ = out.last_hidden_state.into_data();
            },
        );
    }
}
