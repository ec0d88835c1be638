//! Encoder pretraining on views of the simulated world (`vista-sim pretrain-encoder`): it
//! learns the column depths far below the label variance, with a colour weight also the
//! views' colour layout, and what it writes loads back as a Hugging Face encoder folder, bit
//! for bit.

use crate::common;

use burn::tensor::{Device, Tensor, TensorData};
use vista::model::pretrained::{load_dinov3, WeightSource};
use vista::sim::{Camera, Scenario, ScenarioKind, World, WorldParams};
use vista::train::pretrain::{pretrain, save, PretrainConfig};

/// A route world and a building without a route.
fn worlds() -> Vec<(World, Option<Vec<vista::sim::Pose>>)> {
    let sc = Scenario::new(ScenarioKind::SharpTurn, 1_000_003).unwrap();
    let building = World::generate(
        &WorldParams {
            cell: 0.25,
            ..WorldParams::indoor()
        },
        1_000_004,
    )
    .unwrap();
    vec![
        (sc.world.clone(), Some(sc.recording.clone())),
        (building, None),
    ]
}

fn camera() -> Camera {
    Camera {
        width: 64,
        height: 48,
        hfov: std::f64::consts::FRAC_PI_2,
    }
}

fn tiny_config(colour_weight: f64) -> PretrainConfig {
    PretrainConfig {
        encoder: common::tiny_encoder_config(),
        image_size: [32, 32],
        crop_aspect: Some(4.0 / 3.0),
        images: 768,
        val_images: 128,
        steps: 150,
        batch: 16,
        lr: 2e-3,
        warmup_steps: 10,
        columns: 8,
        colour_weight,
        seed: 3,
    }
}

#[test]
fn pretraining_learns_depth_and_writes_a_loadable_encoder() {
    let _rng = crate::common::burn_rng();
    let (worlds, cam, cfg) = (worlds(), camera(), tiny_config(0.0));
    let device = Device::flex();
    let mut lines = Vec::new();
    let (encoder, report) = pretrain(&cfg, &worlds, &cam, &device, &mut |l| {
        lines.push(l.to_string())
    })
    .unwrap();
    assert!(
        lines.iter().any(|l| l.starts_with("step 150/150")),
        "{lines:?}"
    );
    assert!(
        report.val_mse_end < 0.6 * report.val_label_variance,
        "held-out MSE {} against label variance {}",
        report.val_mse_end,
        report.val_label_variance
    );
    assert!(report.val_mse_end < report.val_mse_start);
    assert_eq!(report.val_colour_mse_end, None);

    let dir = tempfile::tempdir().unwrap();
    save(&encoder, &report, dir.path()).unwrap();
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("pretrain.json")).unwrap()).unwrap();
    assert_eq!(json["config"]["steps"], 150);
    let loaded = load_dinov3(&WeightSource::parse(dir.path().to_str().unwrap()), &device).unwrap();
    let x = Tensor::<4>::from_data(
        TensorData::new(
            (0..2 * 3 * 32 * 32)
                .map(|i| ((i % 97) as f32 / 48.0) - 1.0)
                .collect(),
            [2, 3, 32, 32],
        ),
        &device,
    );
    let a = encoder.forward(x.clone()).last_hidden_state.into_data();
    let b = loaded.forward(x).last_hidden_state.into_data();
    assert_eq!(
        a.try_to_vec::<f32>().unwrap(),
        b.try_to_vec::<f32>().unwrap()
    );
}

#[test]
fn colour_pretraining_also_learns_the_colour_layout() {
    let _rng = crate::common::burn_rng();
    let (worlds, cam, cfg) = (worlds(), camera(), tiny_config(10.0));
    let (_, report) = pretrain(&cfg, &worlds, &cam, &Device::flex(), &mut |_| {}).unwrap();
    let (start, end, var) = (
        report.val_colour_mse_start.unwrap(),
        report.val_colour_mse_end.unwrap(),
        report.val_colour_label_variance.unwrap(),
    );
    assert!(
        end < 0.3 * var,
        "held-out colour MSE {start} → {end}, label variance {var}"
    );
    assert!(report.val_mse_end < 0.6 * report.val_label_variance);
}

#[test]
fn a_negative_colour_weight_is_rejected_by_name() {
    let _rng = crate::common::burn_rng();
    let cfg = tiny_config(-1.0);
    let Err(err) = pretrain(&cfg, &worlds(), &camera(), &Device::flex(), &mut |_| {}) else {
        panic!("a negative weight must fail");
    };
    assert!(err.to_string().contains("colour_weight"), "{err}");
}
