//! Encoder pretraining on views of the simulated world (`vista-sim pretrain-encoder`): it
//! learns the column depths far below the label variance, with a colour weight also the
//! views' colour layout, with a pair weight where a second view's camera stands, and what it
//! writes loads back as a Hugging Face encoder folder, bit for bit.

use crate::common;

use burn::tensor::{Device, Tensor, TensorData};
use vista::model::pretrained::{load_dinov3, WeightSource};
use vista::model::vista::VistaConfig;
use vista::model::weights::{collect, read_safetensors};
use vista::sim::{Camera, Scenario, ScenarioKind, World, WorldParams};
use vista::train::config::TrainConfig;
use vista::train::pretrain::{pretrain, save, PretrainConfig};
use vista::train::trainer::{EncoderConfigPolicy, Trainer};
use vista::train::view_pairs::GOAL_FUSION_FILE;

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
    tiny_pairs_config(colour_weight, 0.0)
}

fn tiny_pairs_config(colour_weight: f64, pair_weight: f64) -> PretrainConfig {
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
        pair_weight,
        pair_d_model: 32,
        pair_max_shift: 3,
        seed: 3,
    }
}

#[test]
fn pretraining_learns_depth_and_writes_a_loadable_encoder() {
    let _rng = crate::common::burn_rng();
    let (worlds, cam, cfg) = (worlds(), camera(), tiny_config(0.0));
    let device = Device::flex();
    let mut lines = Vec::new();
    let (encoder, _, report) = pretrain(&cfg, &worlds, &cam, &device, &mut |l| {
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
    save(&encoder, None, &report, dir.path()).unwrap();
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
    let (_, _, report) = pretrain(&cfg, &worlds, &cam, &Device::flex(), &mut |_| {}).unwrap();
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

/// A VISTA config that the tiny pair head's projector and goal fusion load into.
fn vista_for(cfg: &PretrainConfig, dir: &std::path::Path) -> TrainConfig {
    let mut c = TrainConfig {
        model: VistaConfig {
            encoder: cfg.encoder.clone(),
            image_size: cfg.image_size,
            d_model: cfg.pair_d_model,
            goal_fusion: true,
            goal_fusion_max_shift: cfg.pair_max_shift,
            ..VistaConfig::tiny(cfg.image_size[0])
        },
        init_encoder: Some(dir.display().to_string()),
        init_goal_fusion: true,
        ..Default::default()
    };
    c.data.loader.image_size = cfg.image_size;
    c
}

#[test]
fn pair_pretraining_learns_where_the_second_camera_stands_and_a_vista_starts_from_it() {
    let _rng = crate::common::burn_rng();
    // 4 × 4 patches per view, 2 × 2 tokens after the projector.
    let cfg = PretrainConfig {
        image_size: [64, 64],
        steps: 300,
        ..tiny_pairs_config(0.0, 1.0)
    };
    let (worlds, cam) = (worlds(), camera());
    let device = Device::flex();
    let (encoder, pair, report) = pretrain(&cfg, &worlds, &cam, &device, &mut |_| {}).unwrap();
    let (start, end, var) = (
        report.val_pair_mse_start.unwrap(),
        report.val_pair_mse_end.unwrap(),
        report.val_pair_label_variance.unwrap(),
    );
    let (b0, b1, ahead) = (
        report.val_bearing_error_deg_start.unwrap(),
        report.val_bearing_error_deg_end.unwrap(),
        report.val_bearing_error_deg_ahead.unwrap(),
    );
    eprintln!(
        "pair MSE {start} → {end} (variance {var}); bearing error {b0}° → {b1}° (ahead {ahead}°)"
    );
    assert!(
        end < 0.9 * var,
        "held-out pair MSE {start} → {end}, label variance {var}"
    );
    // Better than the answer "straight ahead", which needs no comparison of the views.
    assert!(
        b1 < 0.8 * ahead,
        "bearing error {b0}° → {b1}°, straight ahead {ahead}°"
    );
    // Both views of each pair also learn their depths.
    assert!(report.val_mse_end < 0.6 * report.val_label_variance);
    assert_eq!(report.val_colour_mse_end, None);

    // The folder holds the projector and goal fusion under the VISTA's names, and a VISTA
    // with `init_goal_fusion` starts from them, tensor for tensor.
    let dir = tempfile::tempdir().unwrap();
    let head = pair.unwrap();
    save(&encoder, Some(&head), &report, dir.path()).unwrap();
    let (file, _) = read_safetensors(&dir.path().join(GOAL_FUSION_FILE)).unwrap();
    assert!(file
        .keys()
        .all(|k| k.starts_with("projector.") || k.starts_with("goal_fusion.")));
    assert!(
        file.contains_key("goal_fusion.scan.weight"),
        "{:?}",
        file.keys()
    );
    let mut tc = vista_for(&cfg, dir.path());
    let src = tc.init_encoder.clone().unwrap();
    let (model, _) =
        Trainer::init_model_from_encoder(&mut tc, &src, EncoderConfigPolicy::Refuse, &device)
            .unwrap();
    let got = collect(&model);
    for (k, t) in &file {
        assert_eq!(got.get(k), Some(t), "tensor {k}");
    }
    // Without the option the same model starts elsewhere.
    let mut plain = vista_for(&cfg, dir.path());
    plain.init_goal_fusion = false;
    let (fresh, _) =
        Trainer::init_model_from_encoder(&mut plain, &src, EncoderConfigPolicy::Refuse, &device)
            .unwrap();
    assert_ne!(
        collect(&fresh).get("goal_fusion.scan.weight"),
        file.get("goal_fusion.scan.weight")
    );

    // A goal fusion of another shape is refused naming the file.
    let mut wider = vista_for(&cfg, dir.path());
    wider.model.goal_fusion_max_shift += 1;
    let Err(err) =
        Trainer::init_model_from_encoder(&mut wider, &src, EncoderConfigPolicy::Refuse, &device)
    else {
        panic!("another shift must not load");
    };
    let msg = format!("{err:#}");
    assert!(
        msg.contains(GOAL_FUSION_FILE) && msg.contains("fc1"),
        "{msg}"
    );
    // So is a folder without the file.
    std::fs::remove_file(dir.path().join(GOAL_FUSION_FILE)).unwrap();
    let mut missing = vista_for(&cfg, dir.path());
    let Err(err) =
        Trainer::init_model_from_encoder(&mut missing, &src, EncoderConfigPolicy::Refuse, &device)
    else {
        panic!("a missing file must fail");
    };
    assert!(format!("{err:#}").contains(GOAL_FUSION_FILE), "{err:#}");
}

#[test]
fn init_goal_fusion_needs_an_encoder_folder_and_goal_fusion() {
    let cfg = tiny_pairs_config(0.0, 1.0);
    let dir = std::path::Path::new("unused");
    let mut c = vista_for(&cfg, dir);
    c.init_encoder = None;
    assert!(c.validate().unwrap_err().contains("init_goal_fusion"));
    let mut c = vista_for(&cfg, dir);
    c.model.goal_fusion = false;
    assert!(c.validate().unwrap_err().contains("init_goal_fusion"));
    assert!(vista_for(&cfg, dir).validate().is_ok());
}

#[test]
fn a_negative_pair_weight_is_rejected_by_name() {
    let _rng = crate::common::burn_rng();
    let cfg = tiny_pairs_config(0.0, -0.5);
    let Err(err) = pretrain(&cfg, &worlds(), &camera(), &Device::flex(), &mut |_| {}) else {
        panic!("a negative weight must fail");
    };
    assert!(err.to_string().contains("pair_weight"), "{err}");
}

#[test]
fn a_world_without_room_for_a_pair_is_a_named_error() {
    // One free cell of 0.5 m: a pose fits, no second camera 0.3 m or more away does.
    let cell = World::from_ascii(
        &["###", "#.#", "###"],
        &WorldParams {
            cell: 0.5,
            ..WorldParams::indoor()
        },
        1,
    )
    .unwrap();
    let Err(err) = pretrain(
        &tiny_pairs_config(0.0, 1.0),
        &[(cell, None)],
        &camera(),
        &Device::flex(),
        &mut |_| {},
    ) else {
        panic!("no pair can be drawn");
    };
    assert!(err.to_string().contains("partner"), "{err}");
}
