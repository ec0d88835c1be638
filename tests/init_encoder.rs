//! `--init-encoder` (issue 16): the encoder config a run trains is the one every checkpoint
//! records, so each checkpoint reloads into the exact function that was trained, and every
//! mismatch is caught at start-up naming the fields. Fixtures: tiny Hugging Face folders
//! written by transformers (`tools/init_encoder_fixtures.py`).

use crate::common;

use crate::common::mem_source::MemSource;
use burn::module::Module;
use burn::tensor::Device;
use vista::model::vista::{Vista, VistaConfig};
use vista::model::weights::{read_safetensors, write_safetensors, Precision};
use vista::train::checkpoint;
use vista::train::config::TrainConfig;
use vista::train::trainer::{BatchSource, EncoderConfigPolicy, Quiet, Trainer};

fn folder(variant: &str) -> String {
    common::fixture(&format!("dinov3/init/{variant}"))
        .display()
        .to_string()
}

fn config(out: &std::path::Path) -> TrainConfig {
    let mut c = TrainConfig {
        run_name: "init".into(),
        seed: 3,
        model: VistaConfig::tiny(32),
        ..Default::default()
    };
    c.data.loader.image_size = [32, 32];
    c.train.batch_size = 2;
    c.train.micro_batch_size = 2;
    c.train.epochs = 1;
    c.train.max_steps = Some(1);
    c.train.eval = false;
    c.train.out_dir = out.to_path_buf();
    c
}

fn no_eval(
    _: &Vista,
    _: &checkpoint::TrainState,
) -> anyhow::Result<Vec<vista::train::trainer::EvalMetrics>> {
    Ok(vec![])
}

/// Trains one step from `variant` (adopting its config), exports the checkpoint as a
/// deployment file, reloads it and compares its outputs with the in-memory model's.
fn train_export_reload(variant: &str) -> (Vec<String>, VistaConfig) {
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let mut cfg = config(dir.path());
    cfg.init_encoder = Some(folder(variant));
    let (model, changed) = Trainer::init_model_from_encoder(
        &mut cfg,
        &folder(variant),
        EncoderConfigPolicy::Adopt,
        &device,
    )
    .unwrap();
    // The encoder is the folder's, tensor for tensor.
    let (want, _) = read_safetensors(&common::fixture(&format!(
        "dinov3/init/{variant}/model.safetensors"
    )))
    .unwrap();
    let got = model.encoder.to_tensors();
    for (k, t) in &want {
        assert_eq!(got.get(k), Some(t), "{variant}: encoder tensor {k}");
    }
    let mut t = Trainer::new(cfg.clone(), model, device.clone());
    let src = MemSource::new(2, &device);
    t.fit(&src, no_eval, &mut Quiet).unwrap();
    assert_eq!(t.state.step, 1);

    let ckpt = checkpoint::latest(&cfg.run_dir()).unwrap();
    let export = dir.path().join("deploy.safetensors");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_vista-export"))
        .arg("--checkpoint")
        .arg(&ckpt)
        .arg("--out")
        .arg(&export)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (reloaded, rcfg, meta) = Vista::from_safetensors_with_meta(&export, &device).unwrap();
    // The export records the frames' crop, so deployment prepares frames as training did.
    let (frames, warning) = vista::nav::topomap::checkpoint_frames(&meta, rcfg.image_size);
    assert_eq!(
        (frames.crop_aspect, warning),
        (cfg.data.loader.crop_aspect, None)
    );
    assert_eq!(
        rcfg, cfg.model,
        "{variant}: the recorded config is the trained one"
    );

    let b = src.batches(0, 0, 2).next().unwrap().unwrap();
    let plain = |x: burn::tensor::Tensor<5>| x.inner();
    let trained = t.model.valid();
    let run = |m: &Vista| {
        m.forward(
            plain(b.obs.clone()),
            b.goal.clone().inner(),
            Some(b.history.clone().inner()),
            1.0,
        )
        .to_rows()
        .unwrap()
    };
    let (a, r) = (run(&trained), run(&reloaded));
    let mut worst = 0f32;
    for ((da, wa), (dr, wr)) in a.iter().zip(&r) {
        worst = worst.max((da - dr).abs());
        for (x, y) in wa.iter().flatten().zip(wr.iter().flatten()) {
            worst = worst.max((x - y).abs());
        }
    }
    assert!(
        worst <= 1e-5,
        "{variant}: reloaded outputs differ by {worst:e}"
    );
    (changed.iter().map(|d| d.field.clone()).collect(), rcfg)
}

#[test]
fn every_variant_reloads_into_the_trained_function() {
    let _rng = crate::common::burn_rng();
    let (changed, _) = train_export_reload("same");
    assert!(changed.is_empty(), "{changed:?}");
    let (changed, cfg) = train_export_reload("heads");
    assert_eq!(
        changed,
        [
            "model.encoder.intermediate_size",
            "model.encoder.num_attention_heads"
        ]
    );
    assert_eq!(
        (
            cfg.encoder.num_attention_heads,
            cfg.encoder.intermediate_size
        ),
        (4, 128)
    );
    let (changed, cfg) = train_export_reload("rope");
    assert_eq!(changed, ["model.encoder.rope_theta"]);
    assert_eq!(cfg.encoder.rope_theta, 50.0);
}

#[test]
fn refusing_a_mismatch_lists_every_field_before_training() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let refuse = |variant: &str| {
        let mut cfg = config(dir.path());
        let before = cfg.clone();
        let err = Trainer::init_model_from_encoder(
            &mut cfg,
            &folder(variant),
            EncoderConfigPolicy::Refuse,
            &device,
        )
        .err()
        .map(|e| e.to_string());
        assert_eq!(cfg, before, "a refusal leaves the config alone");
        err
    };
    assert!(refuse("same").is_none(), "an equal config is accepted");
    let err = refuse("heads").unwrap();
    assert!(
        err.contains("model.encoder.num_attention_heads: run 2, folder 4"),
        "{err}"
    );
    assert!(
        err.contains("model.encoder.intermediate_size: run 64, folder 128"),
        "{err}"
    );
    let err = refuse("rope").unwrap();
    assert!(
        err.contains("model.encoder.rope_theta: run 100.0, folder 50.0"),
        "{err}"
    );
    assert!(!err.contains("intermediate_size"), "{err}");
}

#[test]
fn an_image_size_the_folders_patches_cannot_tile_is_caught_at_start_up() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let src = tempfile::tempdir().unwrap();
    // The same folder declaring 24 px patches: 32×32 frames are no multiple of 2 × 24.
    let from = common::fixture("dinov3/init/same");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(from.join("config.json")).unwrap()).unwrap();
    json["patch_size"] = 24.into();
    std::fs::write(src.path().join("config.json"), json.to_string()).unwrap();
    std::fs::copy(
        from.join("model.safetensors"),
        src.path().join("model.safetensors"),
    )
    .unwrap();
    let mut cfg = config(dir.path());
    let err = Trainer::init_model_from_encoder(
        &mut cfg,
        &src.path().display().to_string(),
        EncoderConfigPolicy::Adopt,
        &Device::flex(),
    )
    .expect_err("refused")
    .to_string();
    assert!(err.contains("image_size"), "{err}");
}

#[test]
fn a_checkpoint_whose_metadata_contradicts_its_tensors_is_rejected_naming_the_fields() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let cfg = VistaConfig::tiny(32);
    let model = cfg.init(&device);
    let (tensors, mut meta) = model.to_safetensors_parts(&cfg);
    let mut lie = cfg.clone();
    lie.encoder.intermediate_size = 128;
    lie.num_layers = 2;
    meta.insert(
        vista::model::vista::META_MODEL_CONFIG.into(),
        serde_json::to_string(&lie).unwrap(),
    );
    let path = dir.path().join("lie.safetensors");
    write_safetensors(&path, &tensors, &meta, Precision::F32).unwrap();
    let err = Vista::from_safetensors(&path, &device)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("encoder.intermediate_size: config 128, tensors 64"),
        "{err}"
    );
    assert!(err.contains("num_layers: config 2, tensors 1"), "{err}");
    // The honest file loads.
    let (_, good) = model.to_safetensors_parts(&cfg);
    write_safetensors(&path, &tensors, &good, Precision::F32).unwrap();
    let (_, c) = Vista::from_safetensors(&path, &device).unwrap();
    assert_eq!(c, cfg);
}

/// Resuming a run that adopted a folder's encoder works from the user's unchanged config.
#[test]
fn a_run_that_adopted_the_folders_encoder_resumes_from_the_same_config_file() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let mut user = config(dir.path());
    user.init_encoder = Some(folder("heads"));
    let mut cfg = user.clone();
    let (model, _) = Trainer::init_model_from_encoder(
        &mut cfg,
        &folder("heads"),
        EncoderConfigPolicy::Adopt,
        &device,
    )
    .unwrap();
    let mut t = Trainer::new(cfg.clone(), model, device.clone());
    let src = MemSource::new(4, &device);
    t.fit(&src, no_eval, &mut Quiet).unwrap();
    user.train.max_steps = Some(2);
    let (r, notes) = Trainer::resume_with(user, &cfg.run_dir(), device, false).unwrap();
    assert_eq!(r.config.model.encoder.num_attention_heads, 4);
    assert!(
        notes.iter().any(|n| n.contains("num_attention_heads")),
        "{notes:?}"
    );
}
