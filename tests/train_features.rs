//! Training with a frozen encoder's feature cache (`train.feature_cache_bytes`): the same losses
//! and gradients as encoding every frame every time, frames encoded once, and the settings it
//! cannot honour refused.

use crate::common::assert_same_step;
use burn::tensor::Device;
use vista::data::augment::AugmentConfig;
use vista::data::loader::{Batch, Loader, LoaderConfig};
use vista::data::synth::{run, Preset, SynthArgs};
use vista::data::{DataConfig, SampleConfig, SampleIndex, Split};
use vista::model::vista::VistaConfig;
use vista::train::config::TrainConfig;
use vista::train::trainer::Trainer;

fn config(feature_cache_bytes: usize) -> TrainConfig {
    let mut c = TrainConfig {
        run_name: "t".into(),
        seed: 3,
        model: VistaConfig::tiny(32),
        ..Default::default()
    };
    // The cache encodes at RoPE scale 1, as evaluation does; so must the reference here.
    c.model.encoder.pos_embed_rescale = None;
    // Dropout masks of shards drawn on parallel threads differ run to run (Trainer::micro_step).
    c.model.dropout = 0.0;
    c.data.loader.image_size = [32, 32];
    c.optim.freeze_encoder = true;
    c.train.feature_cache_bytes = feature_cache_bytes;
    c.train.eval = false;
    c
}

fn loader(dir: &std::path::Path) -> Loader {
    let data = DataConfig::from_file(&dir.join("data_config.toml")).unwrap();
    let (index, _) =
        SampleIndex::build(dir, &data, &SampleConfig::default(), Split::Train).unwrap();
    let mut augment = AugmentConfig::none();
    augment.flip.enabled = true;
    let cfg = LoaderConfig {
        image_size: [32, 32],
        max_samples_per_epoch: Some(8),
        augment,
        ..LoaderConfig::default()
    };
    Loader::new(index, &data, cfg, 7, Device::flex().autodiff()).unwrap()
}

fn batches(loader: &Loader) -> Vec<Batch> {
    loader
        .batches(0, 0, 4)
        .collect::<anyhow::Result<Vec<_>>>()
        .unwrap()
}

/// Bytes of `n` stored frames: T·C f32 each (2×2 patches of the tiny encoder's width).
fn stored_bytes(t: &Trainer, n: u64) -> usize {
    let c = t.config.model.encoder.hidden_size;
    n as usize * 4 * c * 4
}

/// The batches of one epoch of a freshly generated tiny dataset.
fn tiny_batches() -> Vec<Batch> {
    let dir = tempfile::tempdir().unwrap();
    run(&SynthArgs::new(dir.path(), Preset::Tiny)).unwrap();
    batches(&loader(dir.path()))
}

fn values(t: &burn::tensor::Tensor<1>) -> Vec<f32> {
    t.to_data().try_into_vec_as::<f32>().unwrap()
}

/// The cached trainer's loss on a batch whose images were skipped equals the plain one's on
/// the decoded batch.
fn assert_same_loss(cached: &Trainer, b: &Batch, plain: &Trainer, original: &Batch) {
    let (a, _) = cached.micro_step(b, 0).unwrap();
    let (e, _) = plain.micro_step(original, 0).unwrap();
    let (a, e) = (
        values(&a.total.reshape([1]))[0],
        values(&e.total.reshape([1]))[0],
    );
    assert!((a - e).abs() <= 1e-5 * e.abs().max(1.0), "loss {a} vs {e}");
}

#[test]
fn cached_features_train_exactly_as_the_frozen_encoder_does() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    run(&SynthArgs::new(dir.path(), Preset::Tiny)).unwrap();
    let originals = batches(&loader(dir.path()));
    let batches = &originals;
    assert_eq!(batches.len(), 2);
    assert!(
        batches.iter().any(|b| b.flipped.iter().any(|&f| f)),
        "no flipped sample to key on"
    );
    let device = Device::flex();
    // One model for all three (initialization draws from Burn's one device RNG, which tests
    // running beside this one also seed).
    let model = Trainer::init_model(&config(0), &device);
    let trainer = |bytes| Trainer::new(config(bytes), model.clone(), device.clone());
    // Encoding every time; caching everything; a store too small to keep any frame.
    let plain = trainer(0);
    let cached = trainer(64 << 20);
    let full = trainer(1);
    let frames: usize = batches.iter().map(|b| b.frames.len()).sum();
    assert_eq!(frames, 8 * 6, "k = 5 observations and a goal per sample");
    for pass in 0..2 {
        for b in batches {
            let want = plain.micro_step(b, 0).unwrap();
            for t in [&cached, &full] {
                let got = t.micro_step(b, 0).unwrap();
                assert_same_step(&format!("pass {pass}"), &got, &want);
            }
        }
        let (s, bytes) = cached.feature_stats().unwrap();
        let keys = |b: &Batch| -> std::collections::BTreeSet<_> {
            b.frames
                .iter()
                .enumerate()
                .map(|(i, p)| (p.clone(), b.flipped[i / 6]))
                .collect()
        };
        let distinct = batches
            .iter()
            .fold(std::collections::BTreeSet::new(), |mut a, b| {
                a.extend(keys(b));
                a
            });
        // Every (file, flip) is encoded once, on the first pass; the rest are hits.
        assert_eq!(s.encoded as usize, distinct.len(), "pass {pass}: {s:?}");
        assert_eq!(s.hits as usize, (pass + 1) * frames - distinct.len());
        assert_eq!(bytes, stored_bytes(&cached, s.encoded));
        // Too small a store encodes each batch's distinct frames every time and keeps none.
        let (f, none) = full.feature_stats().unwrap();
        let per_pass: usize = batches.iter().map(|b| keys(b).len()).sum();
        assert_eq!(none, 0, "a 1-byte store keeps nothing");
        assert_eq!(f.encoded as usize, (pass + 1) * per_pass, "{f:?}");
        assert_eq!(f.not_kept, f.encoded);
    }
    // A loader told what the cache holds loads none of these images, and the step is the same.
    let skipping = loader(dir.path());
    skipping
        .skip_known_frames(cached.known_frames().unwrap())
        .unwrap();
    let decoded = skipping.stats().cache.misses;
    for (b, original) in self::batches(&skipping).iter().zip(batches) {
        assert!(values(&b.obs.clone().flatten::<1>(0, 4))
            .iter()
            .all(|&v| v == 0.0));
        assert_same_loss(&cached, b, &plain, original);
    }
    assert_eq!(
        skipping.stats().cache.misses,
        decoded,
        "no image was decoded"
    );
}

#[test]
fn the_feature_cache_is_refused_where_features_change_per_sample() {
    let _rng = crate::common::burn_rng();
    let mut c = config(1 << 20);
    assert!(c.validate().is_ok());
    c.optim.freeze_encoder = false;
    let e = c.validate().unwrap_err();
    assert!(e.contains("optim.freeze_encoder"), "{e}");
    let mut c = config(1 << 20);
    c.data.loader.augment.color_jitter.enabled = true;
    let e = c.validate().unwrap_err();
    assert!(e.contains("augment.color_jitter"), "{e}");
}

/// `optim.train_last_encoder_layers`: the cache keeps the tokens entering the trained layer,
/// the step equals the uncached one (the frozen layer outside the graph, the last one in it),
/// and the optimizer moves the last layer and the final norm, never the frozen layer or the
/// embeddings.
#[test]
fn the_last_encoder_layer_trains_over_cached_tokens() {
    let _rng = crate::common::burn_rng();
    let batches = tiny_batches();
    let device = Device::flex();
    let cfg_for = |bytes, last| {
        let mut cfg = config(bytes);
        cfg.model.encoder.num_hidden_layers = 2;
        cfg.optim.train_last_encoder_layers = last;
        cfg.validate().unwrap();
        cfg
    };
    // One model for all three (initialization draws from Burn's one device RNG, which tests
    // running beside this one also seed).
    let model = Trainer::init_model(&cfg_for(0, 1), &device);
    let trainer = |bytes, last| Trainer::new(cfg_for(bytes, last), model.clone(), device.clone());
    let plain = trainer(0, 1);
    let mut cached = trainer(64 << 20, 1);
    let frozen = trainer(0, 0);
    assert_eq!(plain.frozen_encoder_layers(), Some(1));
    assert_eq!(frozen.frozen_encoder_layers(), Some(2));
    let encoder_keys = |g: &vista::train::optim::GradMap| -> Vec<String> {
        g.keys()
            .filter(|k| k.starts_with("encoder."))
            .cloned()
            .collect()
    };
    for b in &batches {
        let want = plain.micro_step(b, 0).unwrap();
        assert_same_step("cached", &cached.micro_step(b, 0).unwrap(), &want);
        let keys = encoder_keys(&want.1);
        assert!(!keys.is_empty(), "no encoder gradient");
        assert!(
            keys.iter()
                .all(|k| k.starts_with("encoder.layer.1.") || k.starts_with("encoder.norm.")),
            "{keys:?}"
        );
        assert!(
            keys.iter().any(|k| k.starts_with("encoder.norm.")),
            "{keys:?}"
        );
        // Fully frozen, the same weights: the same loss, and no encoder gradient at all.
        let (loss, grads) = frozen.micro_step(b, 0).unwrap();
        assert!(encoder_keys(&grads).is_empty());
        let (a, e) = (
            loss.total.clone().into_scalar::<f32>(),
            want.0.total.clone().into_scalar::<f32>(),
        );
        assert!((a - e).abs() <= 1e-5 * e.abs().max(1.0), "loss {a} vs {e}");
    }
    // Every token entering the last layer is stored: 1 CLS, 4 registers, 2×2 patches.
    let (s, bytes) = cached.feature_stats().unwrap();
    let c = cached.config.model.encoder.hidden_size;
    assert_eq!(bytes, s.encoded as usize * (1 + 4 + 4) * c * 4);
    // One optimizer step moves layer 1 and the norm only.
    let before = cached.model.encoder.to_tensors();
    let (_, grads) = cached.micro_step(&batches[0], 0).unwrap();
    cached.apply_gradients(grads, 1).unwrap();
    let after = cached.model.encoder.to_tensors();
    for (name, t) in &before {
        let moved = t.data != after[name].data;
        let trains = name.starts_with("layer.1.") || name.starts_with("norm.");
        assert_eq!(moved, trains, "{name}");
    }
}

#[test]
fn training_the_last_encoder_layers_needs_a_frozen_encoder_that_deep() {
    let _rng = crate::common::burn_rng();
    let mut c = config(0);
    c.model.encoder.num_hidden_layers = 2;
    c.optim.train_last_encoder_layers = 2;
    assert!(c.validate().is_ok());
    c.optim.train_last_encoder_layers = 3;
    let e = c.validate().unwrap_err();
    assert!(
        e.contains("optim.train_last_encoder_layers = 3") && e.contains("2 layers"),
        "{e}"
    );
    c.optim.train_last_encoder_layers = 1;
    c.optim.freeze_encoder = false;
    let e = c.validate().unwrap_err();
    assert!(e.contains("optim.freeze_encoder"), "{e}");
}

/// `optim.freeze_goal_fusion`: a step moves the decoder and heads, never the projector or
/// the goal fusion (the comparison `init_goal_fusion` loads), and the option needs a goal
/// fusion to freeze.
#[test]
fn a_frozen_goal_fusion_stays_as_it_started() {
    let _rng = crate::common::burn_rng();
    let batches = tiny_batches();
    let mut cfg = config(0);
    cfg.model.goal_fusion = true;
    cfg.optim.freeze_goal_fusion = true;
    cfg.validate().unwrap();
    let device = Device::flex();
    let mut trainer = Trainer::new(cfg.clone(), Trainer::init_model(&cfg, &device), device);
    let before = vista::model::weights::collect(&trainer.model);
    assert!(before.keys().any(|k| k.starts_with("goal_fusion.")));
    let (_, grads) = trainer.micro_step(&batches[0], 0).unwrap();
    trainer.apply_gradients(grads, 1).unwrap();
    let after = vista::model::weights::collect(&trainer.model);
    let mut moved = 0;
    for (name, t) in &before {
        let frozen = name.starts_with("projector.")
            || name.starts_with("goal_fusion.")
            || name.starts_with("encoder.");
        if frozen {
            assert_eq!(t, &after[name], "{name} moved");
        } else {
            moved += (t != &after[name]) as usize;
        }
    }
    assert!(moved > 10, "only {moved} trained tensors moved");

    cfg.model.goal_fusion = false;
    let e = cfg.validate().unwrap_err();
    assert!(e.contains("optim.freeze_goal_fusion"), "{e}");
}

/// With the pixel scan the store keeps each frame's profile beside its tokens: the cached step
/// is the encoding step, also when the loader skipped the stored frames' images (zeros), whose
/// profiles would otherwise be lost.
#[test]
fn the_pixel_scan_is_stored_with_the_frames() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    run(&SynthArgs::new(dir.path(), Preset::Tiny)).unwrap();
    let originals = batches(&loader(dir.path()));
    let device = Device::flex();
    let cfg = |bytes| {
        let mut c = config(bytes);
        c.model.pixel_scan = true;
        c.validate().unwrap();
        c
    };
    let model = Trainer::init_model(&cfg(0), &device);
    assert!(model.pixel_fusion.is_some());
    let plain = Trainer::new(cfg(0), model.clone(), device.clone());
    let cached = Trainer::new(cfg(64 << 20), model, device);
    for b in &originals {
        let want = plain.micro_step(b, 0).unwrap();
        assert_same_step("cached", &cached.micro_step(b, 0).unwrap(), &want);
        assert!(
            want.1.keys().any(|k| k.starts_with("pixel_fusion.")),
            "the pixel fusion trains"
        );
    }
    // 4 patch tokens of the tiny encoder's width, then the profile's 192 values in its tokens.
    let (s, bytes) = cached.feature_stats().unwrap();
    let c = cached.config.model.encoder.hidden_size;
    assert_eq!(
        bytes,
        s.encoded as usize * (4 + 192usize.div_ceil(c)) * c * 4
    );
    let skipping = loader(dir.path());
    skipping
        .skip_known_frames(cached.known_frames().unwrap())
        .unwrap();
    for (b, original) in batches(&skipping).iter().zip(&originals) {
        assert_same_loss(&cached, b, &plain, original);
    }
}
