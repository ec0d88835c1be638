//! `vista-data convert` end to end on recordings from outside writers (`rosbags`, `h5py`:
//! `tools/make_convert_fixtures.py`): the converted trajectories must be the ones the GNM rules
//! give (`expected.json`, computed by the generator), the output must pass `vista-data check`
//! and report its rate in `stats`, and bad input must fail with the file and topic named.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;
use vista::data::check::{check_all, CheckOptions};
use vista::data::config::{DataConfig, SampleConfig};
use vista::data::stats;
use vista::data::Trajectory;

const BIN: &str = env!("CARGO_BIN_EXE_vista-data");

fn fixture(rel: &str) -> PathBuf {
    common::fixture(&format!("convert/{rel}"))
}

fn expected(case: &str) -> Value {
    let text = std::fs::read_to_string(fixture("expected.json")).unwrap();
    let all: Value = serde_json::from_str(&text).unwrap();
    all[case].clone()
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().unwrap()
}

/// Run a conversion that must succeed; its stdout (the summary).
fn convert(args: &[&str]) -> String {
    let out = run(args);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{args:?}\n{stdout}\n{stderr}");
    stdout.into_owned()
}

/// Run a conversion that must fail; its error message.
fn fails(args: &[&str]) -> String {
    let out = run(args);
    assert_eq!(out.status.code(), Some(2), "{args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The source index a frame shows: the generator paints message k in
/// (40 + 8·(k mod 24), 40 + 20·⌊k / 24⌋, 90).
fn source_index(path: &Path) -> usize {
    let img = image::open(path).unwrap().to_rgb8();
    let n = (img.width() * img.height()) as f64;
    let mean = |c: usize| img.pixels().map(|p| p.0[c] as f64).sum::<f64>() / n;
    let (r, g) = (mean(0), mean(1));
    ((r - 40.0) / 8.0).round() as usize + 24 * ((g - 40.0) / 20.0).round() as usize
}

/// The converted dataset matches the generator's trajectories: names, source images, poses.
fn assert_matches(root: &Path, dataset: &str, case: &Value) {
    let dir = root.join(dataset);
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let trajs = case["trajectories"].as_array().unwrap();
    let mut want: Vec<String> = trajs
        .iter()
        .map(|t| t["name"].as_str().unwrap().to_owned())
        .collect();
    want.sort();
    assert_eq!(names, want);
    for t in trajs {
        let name = t["name"].as_str().unwrap();
        let got = Trajectory::load(&dir.join(name)).unwrap();
        let images = t["images"].as_array().unwrap();
        assert_eq!(got.len(), images.len(), "{name}");
        for (i, (p, y)) in got.positions.iter().zip(&got.yaws).enumerate() {
            let wp = &t["position"][i];
            let (wx, wy, wyaw) = (
                wp[0].as_f64().unwrap(),
                wp[1].as_f64().unwrap(),
                t["yaw"][i].as_f64().unwrap(),
            );
            assert!(
                (p[0] - wx).abs() < 1e-9 && (p[1] - wy).abs() < 1e-9 && (y - wyaw).abs() < 1e-9,
                "{name} frame {i}: {p:?} {y} vs [{wx}, {wy}] {wyaw}"
            );
        }
        // The first, a middle and the last frame show the right source image.
        for i in [0, images.len() / 2, images.len() - 1] {
            let want = images[i].as_u64().unwrap() as usize;
            assert_eq!(source_index(&got.image_path(i)), want, "{name} frame {i}");
        }
    }
}

/// The output passes `check`, `stats` reports `rate` with the measured spacing, and the data
/// config carries the rate, min rate and measured spacing.
fn assert_rate_aware(root: &Path, dataset: &str, rate: f64, spacing: f64, spacings: &[usize]) {
    let data = DataConfig::from_file(&root.join("data_config.toml")).unwrap();
    let ds = &data.datasets[dataset];
    assert_eq!(ds.processed_rate_hz, rate);
    assert_eq!(ds.min_rate_hz, 2.0);
    assert_eq!(ds.spacings(), spacings);
    assert!(
        (ds.metric_waypoint_spacing - spacing).abs() < 1e-5,
        "{ds:?}"
    );
    let cfg = SampleConfig::default();
    for d in check_all(
        root,
        &data,
        &cfg,
        CheckOptions {
            decode_images: true,
        },
    ) {
        assert!(d.is_clean(), "{d:?}");
        assert!(d.warnings.is_empty(), "{:?}", d.warnings);
    }
    let (s, _) = stats::collect(root, &data, &cfg).unwrap();
    let s = s.iter().find(|s| s.dataset == dataset).unwrap();
    assert_eq!(s.processed_rate_hz, rate);
    assert!((s.spacings[0].mean_step_m.unwrap() - spacing).abs() < 1e-9);
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    // And the binary agrees.
    let out = run(&["check", root.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}

#[test]
fn scand_at_its_native_12_hz_follows_the_gnm_rules() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let bags = fixture("bags/scand");
    let summary = convert(&[
        "convert",
        "rosbag",
        bags.to_str().unwrap(),
        "--dataset",
        "scand",
        "--out",
        out,
    ]);
    let case = expected("scand_12hz");
    assert_matches(dir.path(), "scand", &case);
    let spacing = case["spacing"].as_f64().unwrap();
    assert_rate_aware(dir.path(), "scand", 12.0, spacing, &[1, 2, 3, 4, 5, 6]);
    // SCAND's GNM image function: centre crop to 4:3, resize to 160×120.
    let frame = dir.path().join("scand/scand_forward_lz4_0/0.jpg");
    assert_eq!(image::image_dimensions(&frame).unwrap(), (160, 120));
    let before = case["images_before_odometry"].as_u64().unwrap();
    assert!(
        summary.contains(&format!("{before} before the first odometry")),
        "{summary}"
    );
    assert!(
        summary.contains("at 12.000 Hz") && summary.contains("2 too short"),
        "{summary}"
    );
    // The split lists name every trajectory once.
    let mut listed: Vec<String> = ["train", "test"]
        .iter()
        .flat_map(|s| {
            let p = dir
                .path()
                .join(format!("data_splits/scand/{s}/traj_names.txt"));
            std::fs::read_to_string(p)
                .unwrap()
                .lines()
                .map(String::from)
                .collect::<Vec<_>>()
        })
        .collect();
    listed.sort();
    assert_eq!(listed, ["scand_forward_lz4_0", "scand_gap_bz2_0"]);
}

#[test]
fn the_record_clock_and_skipping_bad_bags() {
    let dir = tempfile::tempdir().unwrap();
    let fwd = fixture("bags/scand/forward_lz4.bag");
    let depth = fixture("bags/broken/depth.bag");
    let summary = convert(&[
        "convert",
        "rosbag",
        fwd.to_str().unwrap(),
        depth.to_str().unwrap(),
        "--dataset",
        "scand",
        "--clock",
        "record",
        "--skip-bad",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    // Poses held at the receive times, not the header stamps.
    assert_matches(dir.path(), "scand", &expected("scand_12hz_record_clock"));
    assert!(
        summary.contains("skipped")
            && summary.contains("depth.bag: ")
            && summary.contains("none of the image topics"),
        "{summary}"
    );
}

#[test]
fn scand_at_4_hz_keeps_every_third_image_and_gives_spacings_1_and_2() {
    let dir = tempfile::tempdir().unwrap();
    let bags = fixture("bags/scand");
    convert(&[
        "convert",
        "rosbag",
        bags.to_str().unwrap(),
        "--dataset",
        "scand",
        "--rate",
        "4",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    let case = expected("scand_4hz");
    assert_matches(dir.path(), "scand", &case);
    assert_rate_aware(
        dir.path(),
        "scand",
        4.0,
        case["spacing"].as_f64().unwrap(),
        &[1, 2],
    );
}

#[test]
fn a_reversing_robot_is_cut_at_backward_motion_unless_kept() {
    let bag = fixture("bags/sacson/reverse_lz4.bag");
    for (case, extra) in [
        ("sacson_12hz", vec![]),
        ("sacson_4hz", vec!["--rate", "4"]),
        ("sacson_12hz_keep_backwards", vec!["--keep-backwards"]),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let mut args = vec![
            "convert",
            "rosbag",
            bag.to_str().unwrap(),
            "--dataset",
            "sacson",
            "--out",
            dir.path().to_str().unwrap(),
        ];
        args.extend(extra);
        let summary = convert(&args);
        let want = expected(case);
        assert_matches(dir.path(), "sacson", &want);
        let cut = !case.ends_with("keep_backwards");
        assert_eq!(
            want["trajectories"].as_array().unwrap().len(),
            if cut { 2 } else { 1 }
        );
        assert_eq!(summary.contains("0 at backward motion"), !cut, "{summary}");
        let t = Trajectory::load(&dir.path().join("sacson/sacson_reverse_lz4_0")).unwrap();
        assert_eq!(t.backward_steps().is_empty(), cut);
        if cut {
            let rate = want["rate"].as_f64().unwrap();
            let spacings: Vec<usize> = (1..=(rate / 2.0) as usize).collect();
            assert_rate_aware(
                dir.path(),
                "sacson",
                rate,
                want["spacing"].as_f64().unwrap(),
                &spacings,
            );
        }
    }
}

#[test]
fn raw_bgr_images_and_the_tartan_drive_angle_offset() {
    let dir = tempfile::tempdir().unwrap();
    convert(&[
        "convert",
        "rosbag",
        fixture("bags/tartan_drive").to_str().unwrap(),
        "--dataset",
        "tartan_drive",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    let case = expected("tartan_drive_10hz");
    // Positions, yaws + π/2 and colours (bgr8 read as BGR, so R and G decode to the index).
    assert_matches(dir.path(), "tartan_drive", &case);
    let frame = dir.path().join("tartan_drive/tartan_drive_raw_bz2_0/5.jpg");
    assert_eq!(image::image_dimensions(&frame).unwrap(), (160, 120));
    assert_rate_aware(
        dir.path(),
        "tartan_drive",
        10.0,
        case["spacing"].as_f64().unwrap(),
        &[1, 2, 3, 4, 5],
    );
}

#[test]
fn recon_rows_are_copied_at_its_rate_and_resampled_or_cut_when_asked() {
    let release = fixture("recon/recon_release");
    for (case, extra) in [
        ("recon_4hz", vec![]),
        ("recon_2hz", vec!["--rate", "2"]),
        ("recon_4hz_filter_backwards", vec!["--filter-backwards"]),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let mut args = vec![
            "convert",
            "recon",
            release.to_str().unwrap(),
            "--out",
            dir.path().to_str().unwrap(),
        ];
        args.extend(extra);
        convert(&args);
        let want = expected(case);
        assert_matches(dir.path(), "recon", &want);
        let data = DataConfig::from_file(&dir.path().join("data_config.toml")).unwrap();
        let ds = &data.datasets["recon"];
        assert_eq!(ds.processed_rate_hz, want["rate"].as_f64().unwrap());
        assert_eq!(ds.end_slack, if case == "recon_2hz" { 2 } else { 3 });
        let cfg = SampleConfig::default();
        assert!(check_all(
            dir.path(),
            &data,
            &cfg,
            CheckOptions {
                decode_images: true
            }
        )
        .iter()
        .all(|d| d.is_clean()));
    }
    // At RECON's rate with no resize, each row's JPEG is copied byte for byte: the frames
    // keep the recorded 32×24.
    let dir = tempfile::tempdir().unwrap();
    convert(&[
        "convert",
        "recon",
        release.to_str().unwrap(),
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    let f = dir
        .path()
        .join("recon/jackal_2019-08-02-16-23-30_0_r00/39.jpg");
    assert_eq!(image::image_dimensions(&f).unwrap(), (32, 24));
    // Opaque elements and variable-length uint8 read like fixed-length strings; decoded uint8
    // [T, H, W, 3] frames are encoded as JPEG (the last two files have 8 rows, fewer than one
    // sample needs).
    for (file, traj, rows) in [
        ("opaque/opaque_0.hdf5", "opaque_0", 24),
        ("vlen/vlen_0.hdf5", "vlen_0", 8),
        ("decoded/decoded_0.hdf5", "decoded_0", 8),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let input = fixture(&format!("recon/{file}"));
        let out = dir.path().to_str().unwrap();
        convert(&[
            "convert",
            "recon",
            input.to_str().unwrap(),
            "--min-frames",
            "1",
            "--out",
            out,
        ]);
        let t = Trajectory::load(&dir.path().join(format!("recon/{traj}"))).unwrap();
        assert_eq!(t.len(), rows);
        assert!((t.positions[rows - 1][1] - 0.3 * (rows - 1) as f64).abs() < 1e-12);
        assert!((t.yaws[0] - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        for i in [0, rows / 2, rows - 1] {
            assert_eq!(source_index(&t.image_path(i)), i, "{file} row {i}");
        }
    }
}

#[test]
fn a_truncated_or_unindexed_bag_is_an_error_unless_allowed() {
    let custom = [
        "--dataset",
        "locobot",
        "--image-topic",
        "/usb_cam/image_raw/compressed",
    ];
    for (file, case, reason) in [
        ("truncated.bag", "truncated_allowed", "the file ends first"),
        (
            "unindexed.bag",
            "unindexed_allowed",
            "the recording was not closed",
        ),
    ] {
        let bag = fixture(&format!("bags/broken/{file}"));
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out");
        let mut args = vec![
            "convert",
            "rosbag",
            bag.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(custom);
        let e = fails(&args);
        assert!(
            e.contains(file) && e.contains(reason) && e.contains("--allow-truncated"),
            "{e}"
        );
        assert!(!out.join("locobot").exists());
        args.extend(["--allow-truncated", "--min-frames", "1"]);
        let summary = convert(&args);
        assert!(
            summary.contains("truncated input read up to its cut"),
            "{summary}"
        );
        let t = Trajectory::load(
            &out.join("locobot/broken_".to_string() + &file.replace(".bag", "_0")),
        )
        .unwrap();
        assert_eq!(t.len() as u64, expected(case)["frames"].as_u64().unwrap());
    }
    // The cut bag lost messages: fewer frames than the whole recording had images.
    let cut = expected("truncated_allowed");
    assert!(cut["frames"].as_u64() < cut["full_images"].as_u64());
}

#[test]
fn missing_topics_unsupported_encodings_and_rates_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = out.to_str().unwrap();
    let scand = fixture("bags/scand/forward_lz4.bag");
    let s = scand.to_str().unwrap();
    let e = fails(&["convert", "rosbag", s, "--dataset", "sacson", "--out", o]);
    assert!(
        e.contains("forward_lz4.bag")
            && e.contains("/fisheye_image/compressed")
            && e.contains("/camera/rgb/image_raw/compressed (sensor_msgs/CompressedImage, 108)"),
        "{e}"
    );
    let depth = fixture("bags/broken/depth.bag");
    let e = fails(&[
        "convert",
        "rosbag",
        depth.to_str().unwrap(),
        "--dataset",
        "tartan_drive",
        "--out",
        o,
    ]);
    assert!(
        e.contains("depth.bag")
            && e.contains("/multisense/left/image_rect_color")
            && e.contains("16UC1"),
        "{e}"
    );
    let e = fails(&[
        "convert",
        "rosbag",
        s,
        "--dataset",
        "scand",
        "--rate",
        "13",
        "--out",
        o,
    ]);
    assert!(
        e.contains("above the native rate") && e.contains("12.00 Hz"),
        "{e}"
    );
    let e = fails(&[
        "convert",
        "rosbag",
        s,
        "--dataset",
        "scand",
        "--rate",
        "5",
        "--out",
        o,
    ]);
    assert!(
        e.contains("would give 4.00 Hz") && e.contains("whole number"),
        "{e}"
    );
    let recon = fixture("recon/recon_release");
    let e = fails(&[
        "convert",
        "recon",
        recon.to_str().unwrap(),
        "--rate",
        "3",
        "--out",
        o,
    ]);
    assert!(e.contains("would give 2.00 Hz"), "{e}");
    let e = fails(&["convert", "rosbag", s, "--dataset", "mystery", "--out", o]);
    assert!(e.contains("--image-topic"), "{e}");
    let e = fails(&[
        "convert",
        "rosbag",
        s,
        "--dataset",
        "scand",
        "--image-topic",
        "/jackal_velocity_controller/odom",
        "--odom-topic",
        "/odom",
        "--out",
        o,
    ]);
    assert!(
        e.contains(
            "has type nav_msgs/Odometry, not sensor_msgs/Image or sensor_msgs/CompressedImage"
        ),
        "{e}"
    );
    let e = fails(&["convert", "recon", s, "--out", o]);
    assert!(
        e.contains("forward_lz4.bag") && e.contains("not a readable HDF5 file"),
        "{e}"
    );
    // Nothing half-written is left behind by the failures.
    let left: Vec<_> = std::fs::read_dir(&out)
        .map(|r| r.count())
        .into_iter()
        .collect();
    assert!(left.iter().all(|&n| n == 0), "{left:?}");
}

#[test]
fn outputs_are_replaced_only_with_force_and_configs_merge() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().to_str().unwrap();
    let scand = fixture("bags/scand");
    let sacson = fixture("bags/sacson");
    let args = [
        "convert",
        "rosbag",
        scand.to_str().unwrap(),
        "--dataset",
        "scand",
        "--rate",
        "4",
        "--out",
        o,
    ];
    convert(&args);
    let e = fails(&args);
    assert!(e.contains("exists; pass --force"), "{e}");
    convert(&[&args[..], &["--force"]].concat());
    convert(&[
        "convert",
        "rosbag",
        sacson.to_str().unwrap(),
        "--dataset",
        "sacson",
        "--out",
        o,
    ]);
    let data = DataConfig::from_file(&dir.path().join("data_config.toml")).unwrap();
    assert_eq!(
        data.datasets.keys().collect::<Vec<_>>(),
        ["sacson", "scand"]
    );
    assert_eq!(
        (
            data.datasets["scand"].processed_rate_hz,
            data.datasets["sacson"].processed_rate_hz
        ),
        (4.0, 12.0)
    );
    let report = check_all(
        dir.path(),
        &data,
        &SampleConfig::default(),
        CheckOptions::default(),
    );
    assert!(report.iter().all(|d| d.is_clean()), "{report:?}");
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains("converting")), "{names:?}");
}

#[test]
fn check_and_stats_warn_when_a_copy_is_declared_at_the_wrong_rate() {
    let dir = tempfile::tempdir().unwrap();
    let scand = fixture("bags/scand");
    convert(&[
        "convert",
        "rosbag",
        scand.to_str().unwrap(),
        "--dataset",
        "scand",
        "--rate",
        "4",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    // Declare the 4 Hz copy as 12 Hz with the 12 Hz spacing: its steps are 3× too long.
    let path = dir.path().join("data_config.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let spacing = DataConfig::from_str(&text).unwrap().datasets["scand"].metric_waypoint_spacing;
    let wrong = text
        .replace("processed_rate_hz = 4.0", "processed_rate_hz = 12.0")
        .replace("min_rate_hz = 2.0", "min_rate_hz = 6.0") // spacings 1, 2: long enough
        .replace(
            &format!("metric_waypoint_spacing = {spacing}"),
            &format!("metric_waypoint_spacing = {}", spacing / 3.0),
        );
    std::fs::write(&path, wrong).unwrap();
    let out = run(&["check", dir.path().to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "a warning is not a defect: {stdout}");
    assert!(
        stdout.contains("WARN scand")
            && stdout.contains("3.00×")
            && stdout.contains("look like 4.00 Hz"),
        "{stdout}"
    );
    let out = run(&["stats", dir.path().to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("warning: scand") && stderr.contains("processed_rate_hz = 12 Hz"),
        "{stderr}"
    );
    // Within 1.5× there is no warning (the public 4 Hz release against ViNT's constants).
    let ds = DataConfig::from_str(&std::fs::read_to_string(&path).unwrap())
        .unwrap()
        .datasets["scand"]
        .clone();
    let fine = vista::data::DatasetConfig {
        metric_waypoint_spacing: spacing * 3.0 / 1.4,
        ..ds.clone()
    };
    assert!(stats::spacing_warning(&fine, Some(spacing * 3.0)).is_none());
    let off = vista::data::DatasetConfig {
        metric_waypoint_spacing: spacing * 3.0 / 1.6,
        ..ds
    };
    assert!(stats::spacing_warning(&off, Some(spacing * 3.0)).is_some());
}
