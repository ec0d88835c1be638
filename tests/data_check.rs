//! `check`, `stats`, `split` and the `vista-data` command line on the fixture folders.

use std::path::{Path, PathBuf};
use std::process::Command;

use vista::data::check::{check_all, CheckOptions};
use vista::data::config::{BadTrajectoryPolicy, DataConfig, SampleConfig};
use vista::data::sample::SampleIndex;
use vista::data::{split, stats, ProblemKind, Split};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/traj")
}

fn config() -> DataConfig {
    DataConfig::from_file(&root().join("data_config.toml")).unwrap()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dest = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &dest);
        } else {
            std::fs::copy(e.path(), dest).unwrap();
        }
    }
}

#[test]
fn every_bad_folder_gets_its_named_error() {
    let report = check_all(
        &root(),
        &config(),
        &SampleConfig::default(),
        CheckOptions::default(),
    );
    let good = report.iter().find(|d| d.dataset == "good").unwrap();
    assert!(
        good.errors.is_empty() && good.backward.is_empty(),
        "{good:?}"
    );
    assert_eq!(
        (good.trajectories, good.ok, good.frames_ok),
        (4, 3, 24 + 24 + 20)
    );
    // stopped gives no sample on two counts: 12 frames where s_max = 2 needs 19, and standing
    // still (mean step 0 < min_mean_step).
    assert_eq!(good.bad.len(), 1);
    let stopped = &good.bad[0];
    assert_eq!(stopped.name, "stopped");
    let kinds: Vec<ProblemKind> = stopped.problems.iter().map(|p| p.kind).collect();
    assert_eq!(kinds, [ProblemKind::TooShort, ProblemKind::Stationary]);
    assert!(
        stopped.problems[1].detail.contains("min_mean_step = 0.02"),
        "{stopped:?}"
    );

    let bad = report.iter().find(|d| d.dataset == "bad").unwrap();
    let expect = [
        (
            "missing_image",
            ProblemKind::MissingImage,
            "frame(s) 5 of 12",
        ),
        (
            "count_mismatch",
            ProblemKind::ImageCountMismatch,
            "10 images but 12 poses",
        ),
        ("gapped_names", ProblemKind::GappedNames, "11 absent"),
        (
            "non_numeric_name",
            ProblemKind::NonNumericName,
            "frame number",
        ),
        (
            "unreadable_image",
            ProblemKind::UnreadableImage,
            "unreadable",
        ),
        ("nan_pose", ProblemKind::NonFinitePose, "'position' row 4"),
        ("inf_yaw", ProblemKind::NonFinitePose, "'yaw' row 7 is inf"),
        (
            "too_short",
            ProblemKind::TooShort,
            "6 frames, one sample needs 19",
        ),
        ("corrupt_pickle", ProblemKind::CorruptPickle, "truncated"),
        ("missing_pickle", ProblemKind::MissingPickle, "cannot read"),
        (
            "missing_yaw_key",
            ProblemKind::BadPoses,
            "no key 'yaw' (keys present: position)",
        ),
        ("bad_position_shape", ProblemKind::BadPoses, "[12, 3]"),
        (
            "yaw_length_mismatch",
            ProblemKind::BadPoses,
            "'yaw' has shape [11]",
        ),
    ];
    assert_eq!(bad.trajectories, expect.len());
    assert_eq!(bad.ok, 0);
    for (name, kind, text) in expect {
        let t = bad
            .bad
            .iter()
            .find(|t| t.name == name)
            .unwrap_or_else(|| panic!("{name} not reported"));
        let p = t
            .problems
            .iter()
            .find(|p| p.kind == kind)
            .unwrap_or_else(|| panic!("{name}: no {kind:?} in {:?}", t.problems));
        assert!(p.detail.contains(text), "{name}: {:?}", p.detail);
        // Every problem names a path inside the trajectory folder.
        for p in &t.problems {
            assert!(
                p.path.starts_with(root().join("bad").join(name)),
                "{name}: {}",
                p.path.display()
            );
        }
    }
    let unreadable = bad
        .bad
        .iter()
        .find(|t| t.name == "unreadable_image")
        .unwrap();
    assert!(unreadable.problems[0].path.ends_with("3.jpg"));
    assert!(
        bad.errors.is_empty(),
        "no split files is not an error: {:?}",
        bad.errors
    );
}

#[test]
fn build_skips_or_refuses_bad_trajectories() {
    let cfg = SampleConfig::default();
    let (index, skipped) = SampleIndex::build(&root(), &config(), &cfg, Split::All).unwrap();
    // The good anchors (see data_samples.rs: 14). Building opens no image — a corrupt JPEG is
    // found by `check` or when the loader reads it — but unreadable_image's 12 frames are too
    // short for s_max = 2, like good/stopped. The other 11 bad folders that have a traj_data.pkl
    // are skipped too (missing_pickle is not a trajectory folder under the GNM split rule).
    assert_eq!(index.len(), 14);
    assert!(skipped
        .iter()
        .any(|p| p.path.ends_with("good/stopped") && p.kind == ProblemKind::TooShort));
    let names: std::collections::BTreeSet<String> = skipped
        .iter()
        .filter(|p| p.path.starts_with(root().join("bad")))
        .map(|p| {
            let rel = p.path.strip_prefix(root().join("bad")).unwrap();
            rel.components()
                .next()
                .unwrap()
                .as_os_str()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    assert_eq!(names.len(), 12, "{names:?}");
    assert!(names.contains("too_short") && !names.contains("missing_pickle"));
    assert!(names.contains("unreadable_image"));

    let strict = SampleConfig {
        bad_trajectory: BadTrajectoryPolicy::Fail,
        ..cfg
    };
    let e = SampleIndex::build(&root(), &config(), &strict, Split::All)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("nan_pose") && e.contains("corrupt_pickle"),
        "{e}"
    );
    // Too short alone never makes the build fail.
    assert!(!e.contains("too_short/"), "{e}");
    // A split that does not exist says how to create it.
    let e =
        SampleIndex::build(&root(), &config(), &SampleConfig::default(), Split::Train).unwrap_err();
    assert!(format!("{e:#}").contains("vista-data split"), "{e:#}");
}

#[test]
fn stats_by_hand() {
    let mut cfg = config();
    cfg.datasets.retain(|n, _| n == "good");
    let (s, notes) = stats::collect(&root(), &cfg, &SampleConfig::default()).unwrap();
    assert!(notes.is_empty(), "{notes:?}");
    let g = &s[0];
    // stopped stands still: left out of every figure (the authors' step statistics skip
    // trajectories under 0.02 m per frame) and counted.
    assert_eq!(
        (g.trajectories, g.frames, g.skipped, g.stationary),
        (3, 68, 0, 1)
    );
    assert_eq!((g.backward_trajectories, g.backward_steps), (0, 0));
    assert!((g.hours - 68.0 / 4.0 / 3600.0).abs() < 1e-12);
    // Spacing 1, pooled: slow 23 × 0.1 + fast 23 × 0.3 + turn 19 × 0.2 = 13.0 over 65 pairs.
    // Spacing 2: 22 × 0.2 + 22 × 0.6 + (17 × 0.4 + √0.08) over 62.
    let s1 = 13.0 / 65.0;
    let s2 = (4.4 + 13.2 + 6.8 + 0.08f64.sqrt()) / 62.0;
    assert_eq!(g.spacings.len(), 2);
    assert!((g.spacings[0].mean_step_m.unwrap() - s1).abs() < 1e-6);
    assert!((g.spacings[1].mean_step_m.unwrap() - s2).abs() < 1e-6);
    assert_eq!(g.spacings[1].rate_hz, 2.0);
    // The stopped robot has no direction anywhere: 24 + 24 + 20 points analysed.
    assert_eq!(g.analysed_points, 68);
    let table = stats::table(&s);
    assert!(
        table.contains("good") && table.contains("2@2.000"),
        "{table}"
    );
    assert!(
        table.contains("1 near-stationary trajectories left out"),
        "{table}"
    );
}

#[test]
fn split_writes_seeded_80_20_files_and_refuses_to_overwrite() {
    let tmp = tempfile::tempdir().unwrap();
    copy_dir(&root(), tmp.path());
    let cfg = config();
    let ds = &cfg.datasets["good"];
    let first = split::write_split(tmp.path(), "good", ds, 3, 0.8, true).unwrap();
    // ⌊0.8 · 4⌋ = 3 train, 1 test.
    assert_eq!((first.0.len(), first.1.len()), (3, 1));
    assert!(split::write_split(tmp.path(), "good", ds, 3, 0.8, false).is_err());
    let again = split::write_split(tmp.path(), "good", ds, 3, 0.8, true).unwrap();
    assert_eq!(first, again);
    let train = split::trajectory_names(tmp.path(), ds, Split::Train).unwrap();
    assert_eq!(train, first.0);
}

fn cli(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vista-data"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn command_line() {
    let r = root();
    let r = r.to_str().unwrap();
    // check: one BAD line per problem, exit status 1.
    let out = cli(&["check", r]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("BAD bad/nan_pose: non_finite_pose"), "{text}");
    assert!(
        text.contains("good: 4 trajectories, 3 ok (68 frames), 1 bad"),
        "{text}"
    );
    assert!(text.contains("BAD good/stopped: stationary"), "{text}");

    // sample --json: stable, parseable, the hand-computed turn.
    let tmp = tempfile::tempdir().unwrap();
    let png = tmp.path().join("s.png");
    let args = [
        "sample",
        r,
        "--dataset",
        "good",
        "--traj",
        "turn90",
        "--time",
        "7",
        "--spacing",
        "1",
    ];
    let out = cli(&[
        &args[..],
        &["--goal", "5", "--json", "--png", png.to_str().unwrap()],
    ]
    .concat());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["goal_frame"], 12);
    assert_eq!(v["waypoints"][4][1].as_f64().unwrap().round(), 3.0);
    let keys: Vec<&String> = v.as_object().unwrap().keys().collect();
    assert_eq!(keys.len(), 18);
    // The strip: 5 observations + goal + plot; the newest observation, frame 7 (7 mod 3 = 1),
    // is green.
    let img = image::open(&png).unwrap().to_rgb8();
    let (x, y) = vista::data::strip::tile_origin(4);
    let half = vista::data::strip::TILE / 2;
    let px = img.get_pixel(x + half, y + half);
    assert!(px[1] > 200 && px[0] < 60 && px[2] < 60, "{px:?}");
    // Text output and the out-of-range note.
    let out = cli(&[
        "sample",
        r,
        "--dataset",
        "good",
        "--traj",
        "straight_slow",
        "--time",
        "21",
        "--spacing",
        "1",
    ]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("outside the training range"));
    assert!(String::from_utf8_lossy(&out.stdout).contains("padded"));
    // Errors are messages with exit status 2, not panics.
    let out = cli(&[
        "sample",
        r,
        "--dataset",
        "good",
        "--traj",
        "nope",
        "--time",
        "1",
        "--spacing",
        "1",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope"));
    let out = cli(&["stats", r, "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 2);
    let out = cli(&["check", "/nonexistent-root"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("data_config.toml"));
}

#[test]
fn the_shipped_gnm_config_parses() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/gnm.toml");
    let c = DataConfig::from_file(&path).unwrap();
    let names: Vec<&str> = c.datasets.keys().map(String::as_str).collect();
    assert_eq!(
        names,
        ["go_stanford", "recon", "sacson", "scand", "tartan_drive"]
    );
    assert_eq!(c.datasets["go_stanford"].spacings(), vec![1, 2]);
    assert_eq!(c.datasets["sacson"].spacings(), vec![1, 2, 3, 4, 5, 6]);
    assert_eq!(c.datasets["tartan_drive"].metric_waypoint_spacing, 0.72);
    // end_slack is 0.75 s (ViNT's 3 frames at 4 Hz) where trajectories end in collisions —
    // tartan_drive included, as in ViNT's config — in frames of each processed rate.
    let slack: Vec<usize> = c.datasets.values().map(|d| d.end_slack).collect();
    assert_eq!(slack, [0, 3, 9, 0, 3]);
    assert_eq!(c.datasets["sacson"].end_slack_frames(), 9);
}

/// The fixture root with a data config of `good` plus two datasets whose folders are absent.
fn config_with_absent(tmp: &Path, absent: &[&str], keep_good: bool) -> PathBuf {
    let mut text = String::new();
    let mut names: Vec<&str> = absent.to_vec();
    if keep_good {
        names.push("good");
    }
    for n in names {
        text += &format!(
            "[datasets.{n}]\ndata_folder = \"{n}\"\nsplit_folder = \"data_splits/{n}\"\n\
             processed_rate_hz = 4.0\nmin_rate_hz = 2.0\nmetric_waypoint_spacing = 0.25\n"
        );
    }
    let path = tmp.join("cfg.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn absent_dataset_folders_are_noted_and_the_rest_proceeds() {
    let tmp = tempfile::tempdir().unwrap();
    let path = config_with_absent(tmp.path(), &["recon", "scand"], true);
    let data = DataConfig::from_file(&path).unwrap();
    let cfg = SampleConfig::default();
    // The index: good's 14 anchors, one missing_dataset note per absent dataset.
    let (index, notes) = SampleIndex::build(&root(), &data, &cfg, Split::All).unwrap();
    assert_eq!(index.len(), 14);
    let missing: Vec<&vista::data::Problem> = notes
        .iter()
        .filter(|p| p.kind == ProblemKind::MissingDataset)
        .collect();
    assert_eq!(missing.len(), 2, "{notes:?}");
    assert!(missing[0].path.ends_with("recon") && missing[0].detail.contains("'recon'"));
    assert!(missing[1].to_string().contains("missing_dataset"));
    // Even bad_trajectory = "fail" proceeds: an absent dataset is not a bad trajectory.
    let strict = SampleConfig {
        bad_trajectory: BadTrajectoryPolicy::Fail,
        ..cfg.clone()
    };
    assert!(SampleIndex::build(&root(), &data, &strict, Split::All).is_ok());
    let (s, notes) = stats::collect(&root(), &data, &cfg).unwrap();
    assert_eq!((s.len(), notes.len()), (1, 2));
    assert_eq!(s[0].dataset, "good");

    // The command line: one note per absent dataset on stderr, the table for the rest.
    let p = path.to_str().unwrap();
    let out = cli(&["--config", p, "stats", root().to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("note: ").count(), 2, "{err}");
    assert!(err.contains("dataset 'scand' has no data folder"), "{err}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("good"));

    // None present: an error naming the options that select datasets.
    let none = config_with_absent(tmp.path(), &["recon", "scand"], false);
    let data = DataConfig::from_file(&none).unwrap();
    let e = format!(
        "{:#}",
        SampleIndex::build(&root(), &data, &cfg, Split::All).unwrap_err()
    );
    assert!(
        e.contains("none of the 2 datasets") && e.contains("--config") && e.contains("data.config"),
        "{e}"
    );
    assert!(stats::collect(&root(), &data, &cfg).is_err());
    let out = cli(&[
        "--config",
        none.to_str().unwrap(),
        "stats",
        root().to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("[datasets.<name>]"));
}
