//! The loader's image side: a corrupt file mid-epoch (skipped or fatal per config, named in
//! the report) and depth datasets (8- and 16-bit single channel, scaled and replicated).

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor};
use image::{ImageBuffer, Luma};
use vista::data::augment::AugmentConfig;
use vista::data::config::ImageKind;
use vista::data::loader::{Batch, CorruptPolicy, Loader, LoaderConfig};
use vista::data::synth::{run, Preset, SynthArgs};
use vista::data::{DataConfig, SampleConfig, SampleIndex, Split};
use vista::preprocess::{resize_planar, IMAGENET_MEAN, IMAGENET_STD};

fn world() -> (tempfile::TempDir, DataConfig) {
    let dir = tempfile::tempdir().unwrap();
    run(&SynthArgs::new(dir.path(), Preset::Tiny)).unwrap();
    let data = DataConfig::from_file(&dir.path().join("data_config.toml")).unwrap();
    (dir, data)
}

fn index(root: &Path, data: &DataConfig) -> SampleIndex {
    SampleIndex::build(root, data, &SampleConfig::default(), Split::Train)
        .unwrap()
        .0
}

fn cfg(policy: CorruptPolicy) -> LoaderConfig {
    LoaderConfig {
        image_size: [24, 32],
        corrupt_image: policy,
        augment: AugmentConfig::all(),
        workers: 2,
        ..LoaderConfig::default()
    }
}

fn v<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.to_data().try_into_vec_as::<f32>().unwrap()
}

/// A frame used by the sample at the middle of epoch 0, overwritten with garbage; returns its
/// path and every epoch position whose sample reads it.
fn corrupt_mid_epoch(loader: &Loader) -> (PathBuf, Vec<usize>) {
    let keys = loader.epoch_keys(0);
    let mid = loader.index().get(&keys[keys.len() / 2]).unwrap();
    let path = mid.obs_images[2].clone();
    std::fs::write(&path, b"\xff\xd8\xff\xe0 definitely not a whole jpeg").unwrap();
    let users = keys
        .iter()
        .enumerate()
        .filter(|(_, k)| {
            let s = loader.index().get(k).unwrap();
            s.obs_images.contains(&path) || s.goal_image == path
        })
        .map(|(i, _)| i)
        .collect();
    (path, users)
}

#[test]
fn corrupt_image_is_skipped_with_its_samples() {
    let (dir, data) = world();
    let loader = Loader::new(
        index(dir.path(), &data),
        &data,
        cfg(CorruptPolicy::Skip),
        2,
        Device::flex(),
    )
    .unwrap();
    let (path, users) = corrupt_mid_epoch(&loader);
    assert!(!users.is_empty());
    let batches: Vec<Batch> = loader
        .batches(0, 0, 8)
        .collect::<anyhow::Result<_>>()
        .unwrap();
    let got: Vec<usize> = batches.iter().flat_map(|b| b.positions.clone()).collect();
    let want: Vec<usize> = (0..loader.epoch_len())
        .filter(|i| !users.contains(i))
        .collect();
    assert_eq!(
        got, want,
        "exactly the samples reading the corrupt file are dropped"
    );
    // Spans still tile the epoch, so a resume point is always known.
    let spans: Vec<_> = batches.iter().map(|b| b.span.clone()).collect();
    assert_eq!(spans.first().unwrap().start, 0);
    assert_eq!(spans.last().unwrap().end, loader.epoch_len());
    for b in &batches {
        assert_eq!(b.obs.dims()[0], b.len());
        assert_eq!(v(&b.distance).len(), b.len());
    }
    assert_eq!(loader.corrupt_files(), vec![path]);
    assert_eq!(loader.stats().dropped, users.len() as u64);
}

#[test]
fn corrupt_image_is_fatal_when_configured_and_named() {
    let (dir, data) = world();
    let loader = Loader::new(
        index(dir.path(), &data),
        &data,
        cfg(CorruptPolicy::Fail),
        2,
        Device::flex(),
    )
    .unwrap();
    let (path, users) = corrupt_mid_epoch(&loader);
    let mut ok = 0;
    let mut err = None;
    for b in loader.batches(0, 0, 8) {
        match b {
            Ok(b) => {
                assert!(b.positions.iter().all(|p| !users.contains(p)));
                ok += 1;
            }
            Err(e) => {
                err = Some(format!("{e:#}"));
                break;
            }
        }
    }
    let e = err.expect("the epoch must fail");
    assert!(e.contains(&path.display().to_string()), "{e}");
    assert!(e.contains("corrupt_image"), "{e}");
    assert_eq!(
        ok,
        users[0] / 8,
        "batches before the first bad sample arrive"
    );
    // The iterator ends after the error.
    let mut it = loader.batches(0, 0, 8);
    assert!(it.by_ref().any(|b| b.is_err()));
    assert!(it.next().is_none());
}

/// Rewrites every frame of `dataset` as a single-channel PNG (16-bit when `deep`), keeping the
/// grey levels: v16 = v8·257.
fn to_depth(root: &Path, data: &DataConfig, dataset: &str, deep: bool) {
    let folder = root.join(&data.datasets[dataset].data_folder);
    for traj in std::fs::read_dir(folder).unwrap() {
        let traj = traj.unwrap().path();
        for f in std::fs::read_dir(&traj).unwrap() {
            let f = f.unwrap().path();
            if f.extension().is_some_and(|e| e == "jpg") {
                let g = image::open(&f).unwrap().to_luma8();
                let png = f.with_extension("png");
                if deep {
                    let g16: ImageBuffer<Luma<u16>, Vec<u16>> =
                        ImageBuffer::from_fn(g.width(), g.height(), |x, y| {
                            Luma([g.get_pixel(x, y)[0] as u16 * 257])
                        });
                    g16.save(&png).unwrap();
                } else {
                    g.save(&png).unwrap();
                }
                std::fs::remove_file(&f).unwrap();
            }
        }
    }
}

#[test]
fn depth_frames_are_scaled_and_replicated() {
    let (dir, mut data) = world();
    let names: Vec<String> = data.datasets.keys().cloned().collect();
    to_depth(dir.path(), &data, &names[0], false);
    to_depth(dir.path(), &data, &names[1], true);
    data.datasets.get_mut(&names[0]).unwrap().image_kind = ImageKind::Depth8;
    data.datasets.get_mut(&names[1]).unwrap().image_kind = ImageKind::Depth16;
    // Counts in mm with 65.535 m as white: count / 65535, the same grey as the 8-bit frames.
    data.datasets.get_mut(&names[1]).unwrap().depth_max_m = 65.535;
    data.datasets.remove(&names[2]);
    let (h, w) = (24, 32);
    let config = LoaderConfig {
        image_size: [h, w],
        augment: AugmentConfig::none(),
        max_samples_per_epoch: Some(12),
        ..LoaderConfig::default()
    };
    let loader = Loader::new(
        index(dir.path(), &data),
        &data,
        config.clone(),
        0,
        Device::flex(),
    )
    .unwrap();
    let b = loader.batches(0, 0, 12).next().unwrap().unwrap();
    assert!(b.datasets.contains(&names[0]) && b.datasets.contains(&names[1]));
    let goal = v(&b.goal);
    let n = h * w;
    for (i, key) in b.keys.iter().enumerate() {
        let s = loader.index().get(key).unwrap();
        // Hand-computed: the grey plane in [0, 1] (8-bit /255, 16-bit · 0.001 m / 65.535 m =
        // /65535: equal here as v16 = 257·v8), resized as one channel.
        let img = image::open(&s.goal_image).unwrap();
        let deep = b.datasets[i] == names[1];
        let plane: Vec<f32> = if deep {
            img.as_luma16()
                .unwrap()
                .as_raw()
                .iter()
                .map(|&x| x as f32 / 65535.0)
                .collect()
        } else {
            img.as_luma8()
                .unwrap()
                .as_raw()
                .iter()
                .map(|&x| x as f32 / 255.0)
                .collect()
        };
        let want = resize_planar(&plane, 1, img.height() as usize, img.width() as usize, h, w);
        for c in 0..3 {
            let got = &goal[(i * 3 + c) * n..(i * 3 + c + 1) * n];
            for (g, x) in got.iter().zip(&want) {
                let x = (x - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
                assert!((g - x).abs() < 1e-5, "channel {c}: {g} vs {x}");
            }
        }
    }

    // A 16-bit file in a dataset configured as 8-bit depth is a config error, never skipped.
    data.datasets.get_mut(&names[1]).unwrap().image_kind = ImageKind::Depth8;
    let only16 = DataConfig {
        datasets: data
            .datasets
            .clone()
            .into_iter()
            .filter(|(n, _)| n == &names[1])
            .collect(),
    };
    let loader = Loader::new(
        index(dir.path(), &only16),
        &only16,
        config,
        0,
        Device::flex(),
    )
    .unwrap();
    let e = loader.batches(0, 0, 4).next().unwrap().err().unwrap();
    let e = format!("{e:#}");
    assert!(e.contains("depth8") && e.contains(".png"), "{e}");
}
