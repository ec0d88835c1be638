//! DINOv3 encoder parity with Hugging Face transformers (fixtures from tools/dinov3_fixtures.py).

use crate::common::*;
use vista::model::dinov3::{rope_tables, seeded_hf_weights, Dinov3, Dinov3Config};
use vista::model::weights::HostTensor;

fn tiny_config() -> Dinov3Config {
    tiny_encoder_config()
}

fn tiny_model(device: &burn::tensor::Device) -> Dinov3 {
    let tensors = load_fixture("dinov3/tiny/model.safetensors");
    tiny_config()
        .init(device)
        .load_tensors(&tensors, true, "tiny")
        .expect("tiny weights load strictly")
}

#[test]
fn tiny_model_matches_transformers_layer_by_layer() {
    let _rng = crate::common::burn_rng();
    let io = load_fixture("dinov3/tiny/io.safetensors");
    for (name, device) in cpu_devices() {
        let model = tiny_model(&device);
        let mut hidden = Vec::new();
        let out = model.forward_with(
            io["pixel_values"].to_tensor(&device),
            1.0,
            Some(&mut hidden),
        );
        assert_eq!(out.grid, (2, 3), "non-square grid");
        for (i, h) in hidden.iter().enumerate() {
            let want = &io[&format!("hidden_states.{i}")];
            assert_close(
                &format!("{name} hidden_states.{i}"),
                &HostTensor::from_tensor(h),
                want,
                1e-4,
            );
        }
        assert_eq!(hidden.len(), tiny_config().num_hidden_layers + 1);
        let got = HostTensor::from_tensor(&out.last_hidden_state);
        assert_close(
            &format!("{name} last_hidden_state"),
            &got,
            &io["last_hidden_state"],
            1e-4,
        );

        let sq = model.forward(io["pixel_values_sq"].to_tensor(&device));
        let got = HostTensor::from_tensor(&sq.last_hidden_state);
        assert_close(
            &format!("{name} square"),
            &got,
            &io["last_hidden_state_sq"],
            1e-4,
        );
    }
}

#[test]
fn rope_tables_equal_reference() {
    let _rng = crate::common::burn_rng();
    let io = load_fixture("dinov3/tiny/io.safetensors");
    let cfg = tiny_config();
    let (cos, sin) = rope_tables((2, 3), cfg.head_dim(), cfg.rope_theta, 1.0);
    assert!(max_abs_diff(&cos, &io["rope_cos"].data) < 1e-6);
    assert!(max_abs_diff(&sin, &io["rope_sin"].data) < 1e-6);
}

#[test]
fn full_vits16_shape_matches_transformers_with_seeded_weights() {
    let _rng = crate::common::burn_rng();
    let io = load_fixture("dinov3/full/io.safetensors");
    let probe: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture("dinov3/full/weight_probe.json")).unwrap(),
    )
    .unwrap();
    let cfg = Dinov3Config::default();
    for (name, device) in cpu_devices() {
        let weights = seeded_hf_weights(&cfg, 20261213, &device);
        assert_eq!(weights.len(), 211, "ViT-S/16 has 211 tensors");
        let count: usize = weights.values().map(|t| t.data.len()).sum();
        assert_eq!(count, 21_596_544, "ViT-S/16 parameter count");
        assert_eq!(probe["seed"], 20261213);
        for (tensor, values) in probe["tensors"].as_object().unwrap() {
            let want: Vec<f32> = values
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            if tensor == "pixel_values" {
                continue;
            }
            assert_eq!(
                &weights[tensor].data[..want.len()],
                &want[..],
                "generator stream of {tensor}"
            );
        }
        // The input image comes from the same generator: (2u − 1)·√3 on the stream "pixel_values".
        let mut g = vista::rng::SplitMix64::named(20261213, "pixel_values");
        let pixels: Vec<f32> = (0..3 * 192 * 192)
            .map(|_| ((2.0 * g.next_f64() - 1.0) * 3f64.sqrt()) as f32)
            .collect();
        assert_eq!(pixels, io["pixel_values"].data, "input stream");
        let model = cfg
            .init(&device)
            .load_tensors(&weights, true, "seeded")
            .unwrap();
        let out = model.forward(io["pixel_values"].to_tensor(&device));
        let got = HostTensor::from_tensor(&out.last_hidden_state);
        let want = &io["last_hidden_state"];
        assert_eq!(got.shape, vec![1, 149, 384]);
        let rel = rel_err(&got.data, &want.data);
        let abs = max_abs_diff(&got.data, &want.data);
        println!("{name}: full ViT-S/16 rel err {rel:e}, max abs {abs:e}");
        assert!(rel <= 1e-5, "{name}: relative error {rel:e}");
        assert!(abs <= 1e-3, "{name}: max abs error {abs:e}");
    }
}
