//! The loader over a synthetic world: determinism across worker counts, resuming, epoch
//! limits, the dataset mixture, the frame cache, and the flip against the hand-mirrored sample.

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Tensor};
use vista::data::augment::AugmentConfig;
use vista::data::loader::{test_loaders, Batch, Loader, LoaderConfig};
use vista::data::synth::{run, Preset, SynthArgs};
use vista::data::{DataConfig, SampleConfig, SampleIndex, Split};
use vista::preprocess::preprocess_image;

fn world() -> (tempfile::TempDir, DataConfig, SampleIndex) {
    let dir = tempfile::tempdir().unwrap();
    run(&SynthArgs::new(dir.path(), Preset::Tiny)).unwrap();
    let data = DataConfig::from_file(&dir.path().join("data_config.toml")).unwrap();
    let (index, skipped) =
        SampleIndex::build(dir.path(), &data, &SampleConfig::default(), Split::Train).unwrap();
    assert!(skipped.is_empty(), "{skipped:?}");
    (dir, data, index)
}

fn small(augment: AugmentConfig) -> LoaderConfig {
    LoaderConfig {
        image_size: [32, 40],
        augment,
        ..LoaderConfig::default()
    }
}

fn v<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.to_data().try_into_vec_as::<f32>().unwrap()
}

/// Every tensor and label of a batch, flattened, for exact comparison.
fn flat(b: &Batch) -> (Vec<Vec<f32>>, Vec<String>, Vec<usize>) {
    (
        vec![
            v(&b.obs),
            v(&b.goal),
            v(&b.history),
            v(&b.action),
            v(&b.distance),
            v(&b.action_mask),
        ],
        b.datasets.clone(),
        b.positions.clone(),
    )
}

fn all(loader: &Loader, epoch: u64, start: usize, bs: usize) -> Vec<Batch> {
    loader
        .batches(epoch, start, bs)
        .collect::<anyhow::Result<Vec<_>>>()
        .unwrap()
}

fn device() -> Device {
    Device::flex()
}

#[test]
fn same_batches_for_one_and_two_workers() {
    let (_dir, data, index) = world();
    let make = |workers, cache_bytes| {
        let cfg = LoaderConfig {
            workers,
            cache_bytes,
            max_samples_per_epoch: Some(23),
            ..small(AugmentConfig::all())
        };
        Loader::new(index.clone(), &data, cfg, 11, device()).unwrap()
    };
    let one: Vec<_> = all(&make(1, 0), 2, 0, 5).iter().map(flat).collect();
    let two: Vec<_> = all(&make(2, 1 << 20), 2, 0, 5).iter().map(flat).collect();
    assert_eq!(
        one.len(),
        5,
        "23 samples in batches of 5: 4 full and 1 partial"
    );
    assert_eq!(one, two);
    // Another seed or epoch changes the batches.
    let other = Loader::new(
        index.clone(),
        &data,
        small(AugmentConfig::all()),
        12,
        device(),
    )
    .unwrap();
    assert_ne!(flat(&all(&other, 2, 0, 5)[0]), one[0]);
}

#[test]
fn resume_limits_and_shapes() {
    let (_dir, data, index) = world();
    let k = index.config().context;
    let cfg = LoaderConfig {
        max_samples_per_epoch: Some(13),
        ..small(AugmentConfig::all())
    };
    let loader = Loader::new(index.clone(), &data, cfg, 3, device()).unwrap();
    assert_eq!(loader.epoch_len(), 13);
    let full = all(&loader, 1, 0, 4);
    let sizes: Vec<usize> = full.iter().map(Batch::len).collect();
    assert_eq!(sizes, vec![4, 4, 4, 1]);
    assert_eq!(full.last().unwrap().span, 12..13);
    let b = &full[0];
    assert_eq!(b.obs.dims(), [4, k, 3, 32, 40]);
    assert_eq!(b.goal.dims(), [4, 3, 32, 40]);
    assert_eq!(b.history.dims(), [4, k - 1, 4]);
    assert_eq!(b.action.dims(), [4, 5, 4]);
    assert_eq!(b.distance.dims(), [4]);
    // Resuming at position 8 gives the third batch onward, bit for bit.
    let resumed = all(&loader, 1, 8, 4);
    assert_eq!(resumed.len(), 2);
    assert_eq!(flat(&resumed[0]), flat(&full[2]));
    assert_eq!(flat(&resumed[1]), flat(&full[3]));
    // Starting past a batch boundary just shifts the windows.
    assert_eq!(all(&loader, 1, 13, 4).len(), 0);
    assert_eq!(all(&loader, 1, 11, 4)[0].positions, vec![11, 12]);
    // Epochs are shuffled differently; without weights the keys are the index's own draws.
    let e0 = loader.epoch_keys(0);
    let e1 = loader.epoch_keys(1);
    assert_ne!(e0, e1);
    let order = index.epoch_order(3, 1);
    for (i, key) in e1.iter().enumerate() {
        assert_eq!(*key, index.draw(3, 1, order[i]));
    }
    assert_eq!(
        full.iter().flat_map(|b| b.keys.clone()).collect::<Vec<_>>(),
        e1
    );
    assert!(loader.batches(0, 0, 0).next().unwrap().is_err());
}

#[test]
fn mixture_weights_set_dataset_shares() {
    let (_dir, data, index) = world();
    let names: Vec<String> = data.datasets.keys().cloned().collect();
    let weights = BTreeMap::from([
        (names[0].clone(), 1.0),
        (names[1].clone(), 0.0),
        (names[2].clone(), 3.0),
    ]);
    let cfg = LoaderConfig {
        dataset_weights: Some(weights.clone()),
        ..small(AugmentConfig::none())
    };
    let loader = Loader::new(index.clone(), &data, cfg.clone(), 5, device()).unwrap();
    let n = index.len();
    assert_eq!(loader.epoch_len(), n);
    let keys = loader.epoch_keys(0);
    let mut count = BTreeMap::<String, usize>::new();
    for k in &keys {
        let d = index.trajectories()[k.traj].dataset;
        *count.entry(index.dataset(d).0.to_owned()).or_default() += 1;
    }
    let share0 = count.get(&names[0]).copied().unwrap_or(0);
    let share2 = count.get(&names[2]).copied().unwrap_or(0);
    assert_eq!(
        count.get(&names[1]),
        None,
        "weight 0 leaves the dataset out"
    );
    assert_eq!(share0 + share2, n);
    assert!(share0.abs_diff(n / 4) <= 1, "{share0} of {n} at weight 1/4");
    // Oversampled anchors draw s and g again, so keys are not all exact repeats.
    let distinct: std::collections::BTreeSet<_> = keys
        .iter()
        .map(|k| (k.traj, k.time, k.spacing, k.goal_offset))
        .collect();
    assert!(distinct.len() > keys.len() / 2);
    // The batches yield exactly those keys.
    let got: Vec<_> = all(&loader, 0, 0, 64)
        .iter()
        .flat_map(|b| b.keys.clone())
        .collect();
    assert_eq!(got, keys);

    let mut missing = weights.clone();
    missing.remove(&names[1]);
    let e = Loader::new(
        index.clone(),
        &data,
        LoaderConfig {
            dataset_weights: Some(missing),
            ..cfg.clone()
        },
        5,
        device(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains(&names[1]), "{e}");
    let mut unknown = weights;
    unknown.insert("nope".into(), 1.0);
    let e = Loader::new(
        index,
        &data,
        LoaderConfig {
            dataset_weights: Some(unknown),
            ..cfg
        },
        5,
        device(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("nope"), "{e}");
}

/// The planar `[3, H, W]` frame i of sample row b of `[B, k, 3, H, W]` data.
fn frame(data: &[f32], b: usize, k: usize, i: usize, plane: usize) -> &[f32] {
    let at = (b * k + i) * plane;
    &data[at..at + plane]
}

fn assert_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let worst = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(worst <= tol, "{what}: max |Δ| = {worst}");
}

#[test]
fn flipped_batch_equals_the_mirrored_hand_computed_sample() {
    let (_dir, data, index) = world();
    let (h, w) = (32, 40);
    let k = index.config().context;
    let plane = 3 * h * w;
    let mut flip = AugmentConfig::none();
    flip.flip.enabled = true;
    flip.flip.p = 1.0;
    let cfg = |augment| LoaderConfig {
        max_samples_per_epoch: Some(6),
        ..small(augment)
    };
    let flipped = Loader::new(index.clone(), &data, cfg(flip), 9, device()).unwrap();
    let plain = Loader::new(
        index.clone(),
        &data,
        cfg(AugmentConfig::none()),
        9,
        device(),
    )
    .unwrap();
    let fb = &all(&flipped, 0, 0, 6)[0];
    let pb = &all(&plain, 0, 0, 6)[0];
    assert!(fb.flipped.iter().all(|&f| f) && pb.flipped.iter().all(|&f| !f));
    assert_eq!(
        fb.keys, pb.keys,
        "the flip does not change which samples are drawn"
    );
    let (fobs, fgoal) = (v(&fb.obs), v(&fb.goal));
    let (pobs, pgoal) = (v(&pb.obs), v(&pb.goal));
    let (fact, fhist, pact) = (v(&fb.action), v(&fb.history), v(&pb.action));
    for (b, key) in fb.keys.iter().enumerate() {
        let sample = index.get(key).unwrap();
        let mirrored = sample.mirrored();
        // Labels: the mirrored sample's, and y / sin of the unflipped batch negated.
        let want: Vec<f32> = mirrored.waypoints.iter().flatten().copied().collect();
        assert_close(&fact[b * 20..(b + 1) * 20], &want, 0.0, "flipped action");
        let want: Vec<f32> = mirrored.history.iter().flatten().copied().collect();
        let hl = (k - 1) * 4;
        assert_close(&fhist[b * hl..(b + 1) * hl], &want, 0.0, "flipped history");
        for j in 0..5 {
            let (f, p) = (&fact[b * 20 + j * 4..], &pact[b * 20 + j * 4..]);
            assert_eq!([f[0], f[1], f[2], f[3]], [p[0], -p[1], p[2], -p[3]]);
        }
        // Images: each file mirrored by the image crate, then the shared preprocessing.
        let hand = |p: &Path, mirror: bool| {
            let img = image::open(p).unwrap();
            let img = if mirror { img.fliph() } else { img };
            preprocess_image(&img, h, w)
        };
        for (i, p) in sample.obs_images.iter().enumerate() {
            assert_close(
                frame(&fobs, b, k, i, plane),
                &hand(p, true),
                1e-5,
                "flipped obs",
            );
            assert_close(frame(&pobs, b, k, i, plane), &hand(p, false), 1e-5, "obs");
        }
        assert_close(
            frame(&fgoal, b, 1, 0, plane),
            &hand(&sample.goal_image, true),
            1e-5,
            "goal",
        );
        assert_close(
            frame(&pgoal, b, 1, 0, plane),
            &hand(&sample.goal_image, false),
            1e-5,
            "goal",
        );
        let d = v(&fb.distance)[b];
        assert_eq!(d, sample.distance);
        assert_eq!(
            v(&fb.action_mask)[b],
            if sample.action_mask { 1.0 } else { 0.0 }
        );
    }
}

#[test]
fn action_scale_scales_xy_of_actions_and_history_together() {
    let (_dir, data, index) = world();
    let mut aug = AugmentConfig::none();
    aug.action_scale.enabled = true;
    let cfg = LoaderConfig {
        max_samples_per_epoch: Some(4),
        ..small(aug)
    };
    let loader = Loader::new(index.clone(), &data, cfg, 4, device()).unwrap();
    let b = &all(&loader, 0, 0, 4)[0];
    let act = v(&b.action);
    let hist = v(&b.history);
    for (i, key) in b.keys.iter().enumerate() {
        let s = index.get(key).unwrap();
        let (aug_s, aug) = loader.sample(0, b.positions[i]).unwrap();
        let f = aug.action_scale;
        assert!((0.8..=1.2).contains(&f) && f != 1.0);
        assert_eq!(act[i * 20], s.waypoints[0][0] * f);
        assert_eq!(act[i * 20 + 1], s.waypoints[0][1] * f);
        assert_eq!(act[i * 20 + 2], s.waypoints[0][2], "cos untouched");
        assert_eq!(hist[i * 16 + 4], s.history[1][0] * f);
        assert_eq!(v(&b.distance)[i], s.distance * f);
        assert_eq!(aug_s.distance, s.distance * f);
    }
}

#[test]
fn cache_serves_overlapping_samples_and_respects_its_bound() {
    let (_dir, data, index) = world();
    let frame_bytes = 3 * 32 * 40 * 4;
    let cfg = |cache_bytes| LoaderConfig {
        workers: 1,
        cache_bytes,
        ..small(AugmentConfig::none())
    };
    let big = Loader::new(index.clone(), &data, cfg(64 << 20), 1, device()).unwrap();
    let batches = all(&big, 0, 0, 16);
    let n: usize = batches.iter().map(Batch::len).sum();
    assert_eq!(n, index.len());
    let mut distinct = std::collections::BTreeSet::new();
    for key in big.epoch_keys(0) {
        let s = index.get(&key).unwrap();
        distinct.extend(s.obs_images.iter().cloned());
        distinct.insert(s.goal_image.clone());
    }
    let s = big.stats();
    assert_eq!(s.cache.hits + s.cache.misses, 6 * n as u64);
    assert_eq!(
        s.cache.misses,
        distinct.len() as u64,
        "each frame decoded once"
    );
    assert_eq!(s.cache.entries, distinct.len());
    assert!(s.cache.hits > s.cache.misses, "{s:?}");
    assert_eq!(s.cache.evictions, 0);

    // Room for ten frames: bounded, evicting, and the same batches.
    let tiny = Loader::new(
        index.clone(),
        &data,
        cfg(10 * (frame_bytes + 256)),
        1,
        device(),
    )
    .unwrap();
    let again = all(&tiny, 0, 0, 16);
    let s = tiny.stats();
    assert!(s.cache.bytes <= 10 * (frame_bytes + 256), "{s:?}");
    assert!(s.cache.entries <= 10 && s.cache.evictions > 0, "{s:?}");
    assert!(s.cache.misses > distinct.len() as u64);
    for (a, b) in batches.iter().zip(&again) {
        assert_eq!(flat(a), flat(b));
    }
}

#[test]
fn test_loaders_cover_each_dataset_without_augmentation() {
    let (dir, data, _index) = world();
    let loaders = test_loaders(
        dir.path(),
        &data,
        &SampleConfig::default(),
        small(AugmentConfig::all()),
        0,
        device(),
    )
    .unwrap();
    let names: Vec<&str> = loaders.iter().map(|(n, _)| n.as_str()).collect();
    let want: Vec<&str> = data.datasets.keys().map(String::as_str).collect();
    assert_eq!(names, want);
    for (name, l) in &loaders {
        assert_eq!(l.config().augment, AugmentConfig::none());
        let b = l.batches(0, 0, 8).next().unwrap().unwrap();
        assert!(b.datasets.iter().all(|d| d == name));
        assert!(b.flipped.iter().all(|&f| !f));
        // Test trajectories only.
        let test = std::fs::read_to_string(
            dir.path()
                .join(&data.datasets[name].split_folder)
                .join("test/traj_names.txt"),
        )
        .unwrap();
        for key in &b.keys {
            let t = &l.index().trajectories()[key.traj].traj.name;
            assert!(
                test.lines().any(|n| n.trim() == t),
                "{t} not in the test split"
            );
        }
    }
}

#[test]
fn test_loaders_leave_out_absent_datasets() {
    let (dir, mut data, _index) = world();
    let mut absent = data.datasets.values().next().unwrap().clone();
    absent.data_folder = "not_downloaded".into();
    data.datasets.insert("absent".into(), absent);
    let loaders = test_loaders(
        dir.path(),
        &data,
        &SampleConfig::default(),
        small(AugmentConfig::none()),
        0,
        device(),
    )
    .unwrap();
    let names: Vec<&str> = loaders.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names.len(), data.datasets.len() - 1);
    assert!(!names.contains(&"absent"));
    // Training's index of the same config: the absent dataset is a note, the loader builds.
    let (index, notes) =
        SampleIndex::build(dir.path(), &data, &SampleConfig::default(), Split::Train).unwrap();
    assert_eq!(notes.len(), 1, "{notes:?}");
    assert!(notes[0].to_string().contains("dataset 'absent'"));
    assert!(Loader::new(index, &data, small(AugmentConfig::none()), 0, device()).is_ok());
}
