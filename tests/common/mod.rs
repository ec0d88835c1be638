//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod mem_source;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use vista::model::weights::{read_safetensors, HostTensor};

/// Burn's device RNG is one per process, and every test of this binary shares it: a test that
/// builds a model (seeded or not, or only to load weights into) holds this, so no other test
/// draws between its seed and its draws and two trainers of one seed get one model.
static BURN_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub fn burn_rng() -> std::sync::MutexGuard<'static, ()> {
    BURN_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

pub fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(rel)
}

pub fn load_fixture(rel: &str) -> BTreeMap<String, HostTensor> {
    read_safetensors(&fixture(rel))
        .unwrap_or_else(|e| panic!("fixture {rel}: {e}"))
        .0
}

/// The CPU backends every numeric test runs on.
pub fn cpu_devices() -> Vec<(&'static str, Device)> {
    use vista::backend::Backend;
    vec![
        ("flex", Backend::Flex.device().unwrap()),
        ("ndarray", Backend::Ndarray.device().unwrap()),
    ]
}

pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// ‖a − b‖ / ‖b‖.
pub fn rel_err(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num / den).sqrt()
}

/// Two trainer steps (loss, gradients by name) agree: the total loss within 1e-5 (relative,
/// at least absolute), the same parameters, and every gradient within 1e-4 of the largest
/// |value| of the expected one, or of 1e-3 of the step's largest gradient if that is more: a
/// gradient that is zero in exact arithmetic (an attention key bias's, since the softmax
/// ignores a constant per row) is summation noise of its terms. `what` names the case.
pub fn assert_same_step(
    what: &str,
    (loss, grads): &(vista::train::loss::LossOutput, vista::train::optim::GradMap),
    (want_loss, want): &(vista::train::loss::LossOutput, vista::train::optim::GradMap),
) {
    let host = |t: &burn::tensor::Tensor<1>| t.to_data().try_into_vec_as::<f32>().unwrap();
    let (a, e) = (host(&loss.total)[0], host(&want_loss.total)[0]);
    assert!(
        (a - e).abs() <= 1e-5 * e.abs().max(1.0),
        "{what}: loss {a} vs {e}"
    );
    assert_eq!(
        grads.keys().collect::<Vec<_>>(),
        want.keys().collect::<Vec<_>>(),
        "{what}"
    );
    let largest = want
        .values()
        .map(|w| host(w).iter().fold(0.0f32, |m, v| m.max(v.abs())))
        .fold(0.0f32, f32::max);
    for (name, g) in grads {
        let (g, w) = (host(g), host(&want[name]));
        let scale = w
            .iter()
            .fold((1e-3 * largest).max(1e-9), |m, v| m.max(v.abs()));
        let worst = max_abs_diff(&g, &w);
        assert!(
            worst <= 1e-4 * scale,
            "{what}: {name} differs by {worst} (max |g| {scale})"
        );
    }
}

pub fn assert_close(name: &str, got: &HostTensor, want: &HostTensor, atol: f32) {
    assert_eq!(got.shape, want.shape, "{name}: shape");
    let d = max_abs_diff(&got.data, &want.data);
    assert!(d <= atol, "{name}: max abs diff {d:e} > {atol:e}");
}

/// The encoder config of the tiny transformers fixture (`tests/fixtures/dinov3/tiny`).
pub fn tiny_encoder_config() -> vista::model::dinov3::Dinov3Config {
    let path = fixture("dinov3/tiny/config.json");
    let text = std::fs::read_to_string(&path).unwrap();
    vista::model::dinov3::Dinov3Config::from_hf_json(&text, &path).unwrap()
}

/// The VISTA config of the tiny PyTorch-reference fixture (`tests/fixtures/vista/tiny`).
pub fn tiny_vista_config(use_action_history: bool) -> vista::model::vista::VistaConfig {
    vista::model::vista::VistaConfig {
        encoder: tiny_encoder_config(),
        image_size: [64, 64],
        d_model: 64,
        num_heads: 4,
        num_layers: 2,
        ff_mult: 4,
        dropout: 0.0,
        action_hidden: 32,
        head_hidden: 32,
        context: 5,
        horizon: 5,
        use_action_history,
        history_input: vista::model::vista::HistoryInput::Displacement,
        learn_angle: true,
        decoder_rope_base: 100.0,
        context_images: true,
        goal_head: false,
        goal_difference: false,
        goal_fusion: false,
        goal_fusion_max_shift: 5,
        goal_mask_prob: 0.0,
        action_readout: vista::model::vista::ActionReadout::Decoder,
        pixel_scan: false,
    }
}
