//! The VISTA model and loss against the PyTorch reference (tools/vista_reference.py): outputs,
//! losses and gradients of a tiny configuration; parameter count of the paper's configuration;
//! RoPE relativity of the decoder's attention.

use crate::common::*;
use burn::tensor::{Device, Tensor};
use vista::model::vista::{Vista, VistaConfig};
use vista::model::weights::{self, HostTensor};
use vista::train::loss::{vista_loss, Labels, LossConfig};

fn tiny_config(use_action_history: bool) -> VistaConfig {
    tiny_vista_config(use_action_history)
}

fn tiny_model(device: &Device, ah: bool) -> Vista {
    let mut t = load_fixture("vista/tiny/model.safetensors");
    if !ah {
        t.retain(|k, _| !k.starts_with("action_history."));
    }
    weights::load(tiny_config(ah).init(device), &t, true, "vista tiny").expect("strict load")
}

fn labels(io: &std::collections::BTreeMap<String, HostTensor>, device: &Device) -> Labels {
    Labels {
        action: io["action_label"].to_tensor(device),
        distance: io["dist_label"].to_tensor(device),
        mask: io["action_mask"].to_tensor(device),
        goal_position: None,
        goal_shown: None,
    }
}

fn scalar(t: &Tensor<1>) -> f32 {
    HostTensor::from_tensor(t).data[0]
}

fn ref_scalar(io: &std::collections::BTreeMap<String, HostTensor>, k: &str) -> f32 {
    io[k].data[0]
}

#[test]
fn tiny_forward_and_loss_match_pytorch() {
    let _rng = crate::common::burn_rng();
    let io = load_fixture("vista/tiny/io.safetensors");
    for (name, device) in cpu_devices() {
        for ah in [true, false] {
            let model = tiny_model(&device, ah);
            let out = model.forward(
                io["obs_images"].to_tensor(&device),
                io["goal_image"].to_tensor(&device),
                Some(io["history"].to_tensor(&device)),
                1.0,
            );
            let p = if ah { "" } else { "noah." };
            let tag = format!("{name} ah={ah}");
            assert_close(
                &format!("{tag} action"),
                &HostTensor::from_tensor(&out.action),
                &io[&format!("{p}action_pred")],
                1e-4,
            );
            assert_close(
                &format!("{tag} distance"),
                &HostTensor::from_tensor(&out.distance),
                &io[&format!("{p}dist_pred")],
                1e-4,
            );
            let loss = vista_loss(&out, &labels(&io, &device), &LossConfig::default());
            let want = ref_scalar(&io, &format!("{p}loss_total"));
            assert!(
                (scalar(&loss.total) - want).abs() <= 1e-4 * want.abs().max(1.0),
                "{tag} total"
            );
            if ah {
                for (k, v) in [
                    ("loss_action", &loss.action),
                    ("loss_distance", &loss.distance),
                    ("cos_sim", &loss.cos_sim),
                    ("multi_cos_sim", &loss.multi_cos_sim),
                ] {
                    let w = ref_scalar(&io, k);
                    assert!(
                        (scalar(v) - w).abs() <= 1e-4 * w.abs().max(1.0),
                        "{tag} {k}: {} vs {w}",
                        scalar(v)
                    );
                }
            }
        }
    }
}

#[test]
fn tiny_gradients_match_pytorch() {
    let _rng = crate::common::burn_rng();
    let io = load_fixture("vista/tiny/io.safetensors");
    for (name, device) in cpu_devices() {
        let device = device.autodiff();
        let model = tiny_model(&device, true);
        let out = model.forward(
            io["obs_images"].to_tensor(&device),
            io["goal_image"].to_tensor(&device),
            Some(io["history"].to_tensor(&device)),
            1.0,
        );
        let loss = vista_loss(&out, &labels(&io, &device), &LossConfig::default());
        let grads = loss.total.backward();
        let got = weights::collect_grads(&model, &grads);
        let mut checked = 0;
        for (k, want) in io
            .iter()
            .filter_map(|(k, v)| k.strip_prefix("grad.").map(|n| (n, v)))
        {
            let g = got
                .get(k)
                .unwrap_or_else(|| panic!("{name}: no gradient for {k}"));
            assert_eq!(g.shape, want.shape, "{k}");
            let rel = rel_err(&g.data, &want.data);
            println!("{name}: grad {k} rel err {rel:e}");
            assert!(
                rel <= 1e-3,
                "{name}: gradient of {k}: relative error {rel:e}"
            );
            checked += 1;
        }
        assert!(checked >= 10, "only {checked} gradients in the fixture");
    }
}

#[test]
fn paper_configuration_has_about_42m_parameters() {
    let _rng = crate::common::burn_rng();
    let device = Device::flex();
    let cfg = VistaConfig::default();
    let shapes = weights::expected_shapes(&cfg.init(&device));
    let count: usize = shapes.values().map(|s| s.iter().product::<usize>()).sum();
    println!("VISTA (paper configuration): {count} parameters");
    assert!((41_000_000..=43_000_000).contains(&count), "{count}");
    let no_ah = VistaConfig {
        use_action_history: false,
        ..cfg
    };
    let shapes = weights::expected_shapes(&no_ah.init(&device));
    let count_no_ah: usize = shapes.values().map(|s| s.iter().product::<usize>()).sum();
    assert_eq!(
        count - count_no_ah,
        4 * 256 + 256 + 256 * 512 + 512,
        "history MLP size"
    );
}

#[test]
fn decoder_rope_scores_depend_only_on_relative_position() {
    let _rng = crate::common::burn_rng();
    use vista::model::decoder::ImageRope;
    let device = Device::flex();
    let cfg = tiny_config(true);
    let model = cfg.init(&device);
    let attn = &model.decoder.layers[0].attention;
    // Two tokens with fixed content; place them at grid positions (r, c) and (r + dr, c + dc)
    // for several absolute offsets: the score between them must not change.
    let x = Tensor::<3>::random(
        [1, 2, cfg.d_model],
        burn::tensor::Distribution::Normal(0.0, 1.0),
        &device,
    );
    let score = |a: (usize, usize), b: (usize, usize)| {
        let rope = ImageRope::new(
            &[a, b],
            cfg.d_model / cfg.num_heads,
            cfg.decoder_rope_base,
            &device,
        );
        HostTensor::from_tensor(&attn.scores(x.clone(), &rope)).data
    };
    let base = score((0, 0), (1, 2));
    for (r, c) in [(1, 1), (3, 0), (2, 3), (4, 3)] {
        let s = score((r, c), (r + 1, c + 2));
        assert!(max_abs_diff(&s, &base) < 1e-4, "offset ({r},{c})");
    }
    // …and it does depend on the relative offset.
    let other = score((0, 0), (2, 1));
    assert!(max_abs_diff(&other, &base) > 1e-3);
}

#[test]
fn one_safetensors_file_rebuilds_the_model() {
    let _rng = crate::common::burn_rng();
    let device = Device::flex();
    let cfg = tiny_config(false);
    let model = tiny_model(&device, false);
    let (tensors, meta) = model.to_safetensors_parts(&cfg);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    weights::write_safetensors(&path, &tensors, &meta, weights::Precision::F32).unwrap();
    let (again, cfg2) = Vista::from_safetensors(&path, &device).unwrap();
    assert_eq!(cfg2, cfg);
    assert_eq!(weights::collect(&again), tensors);
    // A plain weight file without the config is refused with the reason.
    weights::write_safetensors(
        &path,
        &tensors,
        &Default::default(),
        weights::Precision::F32,
    )
    .unwrap();
    let err = Vista::from_safetensors(&path, &device)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("vista.model_config"), "{err}");
}
