//! The pickle writer against pickles written by numpy itself (`tools/make_golden_pickle.py`).

use vista::data::synth::npy_pickle::traj_data_pickle;

/// The arrays of `tools/make_golden_pickle.py`, computed with the same IEEE operations.
fn arrays(t: usize) -> (Vec<[f64; 2]>, Vec<f64>) {
    let pos = (0..t)
        .map(|i| {
            let f = i as f64;
            [f / 7.0, f * f / 1000.0 - 3.5]
        })
        .collect();
    let yaw = (0..t).map(|i| (i % 13) as f64 / 13.0 * 3.0 - 1.5).collect();
    (pos, yaw)
}

fn check(name: &str, t: usize) {
    let path = format!(
        "{}/tests/fixtures/synth/{name}.pkl",
        env!("CARGO_MANIFEST_DIR")
    );
    let want = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let (pos, yaw) = arrays(t);
    let got = traj_data_pickle(&pos, &yaw).unwrap();
    assert_eq!(got.len(), want.len(), "{name}: length");
    if let Some(i) = got.iter().zip(&want).position(|(a, b)| a != b) {
        panic!("{name}: first difference at byte {i}");
    }
}

#[test]
fn golden_small_short_binbytes() {
    check("golden_small", 3);
}

#[test]
fn golden_one_frame() {
    check("golden", 200);
}

#[test]
fn golden_large_out_of_frame_payload() {
    check("golden_large", 4500);
}

/// The project's own reader decodes the golden pickles (numpy's bytes) to the known arrays.
#[test]
fn project_reader_decodes_numpy_golden_pickles() {
    for (name, t) in [("golden_small", 3), ("golden", 200), ("golden_large", 4500)] {
        let path = std::path::PathBuf::from(format!(
            "{}/tests/fixtures/synth/{name}.pkl",
            env!("CARGO_MANIFEST_DIR")
        ));
        let (pos, yaw) = vista::data::trajectory::read_traj_data(&path)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!((pos, yaw), arrays(t), "{name}");
    }
}

/// A generated world loads through the data config, the trajectory reader and the sample
/// index exactly as a real GNM folder does.
#[test]
fn generated_world_loads_through_the_data_pipeline() {
    use vista::data::{DataConfig, SampleConfig, SampleIndex, Split};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("synth");
    let mut args = vista::data::synth::SynthArgs::new(&root, vista::data::synth::Preset::Tiny);
    args.seed = 11;
    vista::data::synth::run(&args).unwrap();
    let data = DataConfig::from_file(&root.join(vista::data::DEFAULT_CONFIG_NAME)).unwrap();
    assert_eq!(data.datasets.len(), 3);
    let (index, problems) =
        SampleIndex::build(&root, &data, &SampleConfig::default(), Split::All).unwrap();
    assert!(problems.is_empty(), "{problems:?}");
    assert!(!index.is_empty());
    for i in [0, index.len() / 2, index.len() - 1] {
        let key = index.draw(3, 0, i);
        let s = index.get(&key).unwrap();
        assert!(s
            .obs_images
            .iter()
            .chain([&s.goal_image])
            .all(|p| p.is_file()));
        assert!(s.phi > 0.0 && s.distance.is_finite());
    }
}

/// A synthetic root records its camera, and a config asking for another field of view is
/// refused by name instead of training on frames it does not describe.
#[test]
fn a_root_records_its_camera_and_refuses_another_field_of_view() {
    use vista::data::synth::{check_camera, run, Preset, SynthArgs, CAMERA_FILE};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("wide");
    let mut args = SynthArgs::new(&root, Preset::Tiny);
    args.hfov_deg = Some(100.0);
    run(&args).unwrap();
    let text = std::fs::read_to_string(root.join(CAMERA_FILE)).unwrap();
    assert!(text.contains("hfov_deg = 100"), "{text}");
    check_camera(&root, Some(100.0)).unwrap();
    let e = format!("{:#}", check_camera(&root, None).unwrap_err());
    assert!(
        e.contains(CAMERA_FILE) && e.contains("data.synth_hfov_deg") && e.contains("100"),
        "{e}"
    );
    // The preset's own camera passes with no setting; a root without the file is not checked.
    let plain = dir.path().join("plain");
    run(&SynthArgs::new(&plain, Preset::Tiny)).unwrap();
    check_camera(&plain, None).unwrap();
    assert!(check_camera(&plain, Some(120.0)).is_err());
    check_camera(dir.path(), Some(120.0)).unwrap();
}

/// A root records its drives' steering disturbance; a config asking for another is refused
/// by name, and an undisturbed root (or one written before the record) passes with none.
#[test]
fn a_root_records_its_steering_disturbance_and_refuses_another() {
    use vista::data::synth::{check_drives, run, Preset, SynthArgs, DRIVES_FILE};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("noisy");
    let mut args = SynthArgs::new(&root, Preset::Sim);
    args.worlds = Some(1);
    args.trajectories = Some(2);
    args.frames = Some(40);
    args.steer_noise = Some(0.3);
    run(&args).unwrap();
    let text = std::fs::read_to_string(root.join(DRIVES_FILE)).unwrap();
    assert!(text.contains("steer_noise = 0.3"), "{text}");
    check_drives(&root, Some(0.3)).unwrap();
    let e = format!("{:#}", check_drives(&root, None).unwrap_err());
    assert!(
        e.contains(DRIVES_FILE) && e.contains("data.synth_steer_noise") && e.contains("0.3"),
        "{e}"
    );
    let plain = dir.path().join("plain");
    run(&SynthArgs::new(&plain, Preset::Tiny)).unwrap();
    check_drives(&plain, None).unwrap();
    check_drives(&plain, Some(0.0)).unwrap();
    assert!(check_drives(&plain, Some(0.3)).is_err());
    check_drives(dir.path(), None).unwrap();
    let e = format!("{:#}", check_drives(dir.path(), Some(0.3)).unwrap_err());
    assert!(e.contains("data.synth_steer_noise"), "{e}");
}
