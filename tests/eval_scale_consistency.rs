//! The scale-consistency evaluation on the synthetic world (Preset::Tiny, longer runs): its own logic with oracle
//! predictors whose answers are known (a consistent one gives zero error and zero loss, a
//! known lateral offset comes out as that offset), the curved-subset rules, and the
//! `vista-eval scale-consistency` binary end to end on a tiny random-weight checkpoint.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Result;
use burn::tensor::Device;
use vista::data::synth::{self, Preset, SynthArgs};
use vista::data::{DataConfig, SampleConfig};
use vista::eval::prepare;
use vista::eval::scale_consistency::{
    abs_curvature, curved_fraction, evaluate_with, table, valid_times, Row, RowPrediction,
    ScaleConfig,
};
use vista::model::vista::VistaConfig;
use vista::model::weights::{write_safetensors, Precision};

/// synth_mid is recorded at 6 Hz with min_rate 2 Hz: spacings 1, 2, 3 allowed, 4 refused.
const DATASET: &str = "synth_mid";

fn world(dir: &Path) -> PathBuf {
    let root = dir.join("data");
    // Tiny's 48-frame runs are too short for many 20-frames-ahead goals: longer runs, more of
    // them, so the test split has turns.
    let mut args = SynthArgs::new(&root, Preset::Tiny);
    args.frames = Some(120);
    args.trajectories = Some(6);
    synth::run(&args).expect("synth");
    root
}

fn prepared(root: &Path, cfg: &ScaleConfig) -> vista::eval::Prepared {
    prepared_with(root, cfg, &SampleConfig::default())
}

fn prepared_with(root: &Path, cfg: &ScaleConfig, sample: &SampleConfig) -> vista::eval::Prepared {
    let data = DataConfig::from_file(&root.join("data_config.toml")).unwrap();
    prepare(root, &data, DATASET, sample, 5, 5, cfg).expect("prepare")
}

/// Answers every row with the metric path `path(spacing)` normalized by the row's own φ, and
/// the labelled distance.
fn oracle(
    path: impl Fn(&Row) -> Vec<[f64; 2]>,
) -> impl FnMut(&[Row]) -> Result<Vec<RowPrediction>> {
    move |rows: &[Row]| {
        Ok(rows
            .iter()
            .map(|r| RowPrediction {
                distance: r.distance,
                waypoints: path(r)
                    .iter()
                    .map(|p| [(p[0] / r.phi) as f32, (p[1] / r.phi) as f32, 1.0, 0.0])
                    .collect(),
            })
            .collect())
    }
}

#[test]
fn selection_follows_the_curved_subset_rules() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let root = world(dir.path());
    let cfg = ScaleConfig::default();
    let p = prepared(&root, &cfg);
    assert_eq!(p.spacings, vec![1, 2, 3]);
    assert_eq!(p.refused.len(), 1);
    assert!(
        p.refused[0].contains("spacing 4") && p.refused[0].contains("min_rate_hz"),
        "{:?}",
        p.refused
    );
    assert!(p.subset.curved > 0 && p.subset.curved < p.subset.candidates);
    assert_eq!(p.subset.points.len(), p.subset.curved);
    for pt in &p.subset.points {
        let tr = &p.index.trajectories()[pt.traj].traj;
        assert!(valid_times(tr.len(), 0, 5, 5, 3, 20).contains(&pt.time));
        let k = abs_curvature(&tr.positions, 11, 3).unwrap();
        // The reference target: ℓ · s_ref = 15 frames after t.
        assert!(curved_fraction(&k, pt.time, 15, p.subset.threshold) >= 0.5);
    }
    // The cap spreads the samples instead of taking the first ones.
    let capped = prepared(
        &root,
        &ScaleConfig {
            max_samples: Some(2),
            ..ScaleConfig::default()
        },
    );
    if p.subset.curved > 2 {
        assert_eq!(capped.subset.points.len(), 2);
        assert_eq!(capped.subset.points[0], p.subset.points[0]);
        assert_eq!(
            capped.subset.points[1],
            p.subset.points[p.subset.curved / 2]
        );
    }
}

#[test]
fn a_consistent_predictor_has_zero_error_and_zero_loss() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let root = world(dir.path());
    let cfg = ScaleConfig {
        batch: 3,
        ..ScaleConfig::default()
    };
    let p = prepared(&root, &cfg);
    let index = &p.index;
    // Every spacing predicts the reference spacing's labelled metric path (real, curved
    // odometry); the reference row itself therefore predicts exactly its labels.
    let predict = oracle(|r: &Row| {
        let sample = index
            .get(&vista::data::SampleKey {
                traj: r.traj,
                time: r.time,
                spacing: 3,
                goal_offset: 1,
                negative: None,
                backward: false,
            })
            .unwrap();
        sample
            .waypoints
            .iter()
            .map(|w| [w[0] as f64 * sample.phi, w[1] as f64 * sample.phi])
            .collect()
    });
    let n = p.subset.points.len();
    let report = evaluate_with(
        index,
        DATASET,
        &p.spacings,
        p.refused.clone(),
        p.subset.clone(),
        &cfg,
        2,
        predict,
        |_, _| {},
    )
    .unwrap();
    assert_eq!(report.samples, n);
    let got: Vec<(usize, usize, usize)> = report
        .cross_track
        .iter()
        .map(|c| (c.pair.spacing, c.pair.from, c.pair.to))
        .collect();
    assert_eq!(got, vec![(1, 1, 3), (2, 2, 3)]);
    for c in &report.cross_track {
        assert!(c.mean_m < 1e-6 && c.max_m < 1e-6, "{c:?}");
    }
    assert!(report.losses.distance < 1e-10, "{:?}", report.losses);
    assert!(report.losses.action.unwrap() < 1e-10, "{:?}", report.losses);
    assert_eq!(report.losses.action_samples, n);
    let ex = report.example.expect("example");
    assert_eq!(ex.spacings.len(), 3);
    assert_eq!(ex.goal_frame, ex.time + 20);
}

#[test]
fn a_known_offset_is_reported_as_that_offset() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let root = world(dir.path());
    let cfg = ScaleConfig::default();
    let p = prepared(&root, &cfg);
    // The reference (s = 3) drives 1 m straight; s = 2 the first 0.75 m of that line; s = 1
    // runs parallel to it 4 cm to the left.
    let predict = oracle(|r: &Row| {
        (1..=5)
            .map(|i| {
                let i = i as f64;
                match r.spacing {
                    1 => [0.1 * i, 0.04],
                    2 => [0.15 * i, 0.0],
                    _ => [0.2 * i, 0.0],
                }
            })
            .collect()
    });
    let report = evaluate_with(
        &p.index,
        DATASET,
        &p.spacings,
        p.refused.clone(),
        p.subset.clone(),
        &cfg,
        4,
        predict,
        |_, _| {},
    )
    .unwrap();
    let c1 = &report.cross_track[0];
    assert_eq!(c1.pair.spacing, 1);
    assert!((c1.mean_m - 0.04).abs() < 1e-6 && (c1.worst_m - 0.04).abs() < 1e-6);
    assert!((c1.max_m - 0.04).abs() < 1e-6);
    let c2 = &report.cross_track[1];
    assert!(c2.mean_m < 1e-6 && c2.worst_m < 1e-6, "{c2:?}");
}

#[test]
fn an_all_masked_action_loss_is_not_available_rather_than_zero() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let root = world(dir.path());
    let cfg = ScaleConfig::default();
    // Goals 20 frames ahead are more than max_action_goal = 1 step of any spacing away: every
    // action label is masked, as training would mask them.
    let sample = SampleConfig {
        max_action_goal: 1,
        ..SampleConfig::default()
    };
    let p = prepared_with(&root, &cfg, &sample);
    // Waypoints far off the labels: an unmasked action loss would be large.
    let predict = oracle(|_: &Row| (1..=5).map(|i| [0.0, 0.5 * i as f64]).collect());
    let report = evaluate_with(
        &p.index,
        DATASET,
        &p.spacings,
        p.refused.clone(),
        p.subset.clone(),
        &cfg,
        2,
        predict,
        |_, _| {},
    )
    .unwrap();
    assert_eq!(report.losses.action, None, "{:?}", report.losses);
    assert_eq!(report.losses.action_samples, 0);
    let text = table(&report, "VISTA");
    let row = text.lines().find(|l| l.starts_with("VISTA")).expect(&text);
    let cells: Vec<&str> = row.split_whitespace().collect();
    // Method, Dist., then the action cell.
    assert_eq!(cells[2..5], ["n/a", "(all", "masked)"], "{text}");
    assert!(
        text.contains(&format!("over the 0 of {} samples", report.samples)),
        "{text}"
    );
    // JSON (what --json writes): null and the count, never 0.
    let v = serde_json::to_value(&report).unwrap();
    assert!(v["losses"]["action"].is_null(), "{}", v["losses"]);
    assert_eq!(v["losses"]["action_samples"], 0);

    // With the default rules the same predictions are unmasked and do cost something.
    let p = prepared(&root, &cfg);
    let predict = oracle(|_: &Row| (1..=5).map(|i| [0.0, 0.5 * i as f64]).collect());
    let report = evaluate_with(
        &p.index,
        DATASET,
        &p.spacings,
        p.refused.clone(),
        p.subset.clone(),
        &cfg,
        2,
        predict,
        |_, _| {},
    )
    .unwrap();
    assert!(report.losses.action.unwrap() > 0.1, "{:?}", report.losses);
    assert_eq!(report.losses.action_samples, report.samples);
    let text = table(&report, "VISTA");
    assert!(!text.contains("n/a"), "{text}");
}

fn tiny_model_config() -> VistaConfig {
    VistaConfig::tiny(64)
}

fn write_tiny_checkpoint(path: &Path) {
    let cfg = tiny_model_config();
    let model = cfg.init(&Device::flex());
    let (tensors, meta) = model.to_safetensors_parts(&cfg);
    write_safetensors(path, &tensors, &meta, Precision::F32).unwrap();
}

#[test]
fn cli_prints_the_table_and_writes_json_and_png() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let root = world(dir.path());
    let ckpt = dir.path().join("model.safetensors");
    write_tiny_checkpoint(&ckpt);
    let json = dir.path().join("sc.json");
    let png = dir.path().join("sc.png");
    let out = Command::new(env!("CARGO_BIN_EXE_vista-eval"))
        .args(["scale-consistency", "--checkpoint"])
        .arg(&ckpt)
        .arg("--data")
        .arg(&root)
        .args(["--dataset", DATASET, "--max-samples", "3", "--json"])
        .arg(&json)
        .arg("--png")
        .arg(&png)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(
        stdout.contains("Dist.") && stdout.contains("Worst"),
        "{stdout}"
    );
    assert!(
        stdout.contains("s 1 (1→3)") && stdout.contains("s 2 (2→3)"),
        "{stdout}"
    );
    assert!(stderr.contains("left out spacing 4"), "{stderr}");

    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["samples"], 3);
    assert_eq!(v["spacings"], serde_json::json!([1, 2, 3]));
    assert_eq!(v["per_sample"].as_array().unwrap().len(), 3);
    for c in v["cross_track"].as_array().unwrap() {
        let (m, w, x) = (
            c["mean_m"].as_f64().unwrap(),
            c["worst_m"].as_f64().unwrap(),
            c["max_m"].as_f64().unwrap(),
        );
        assert!(m.is_finite() && 0.0 <= m && m <= w && w <= x, "{c}");
    }
    assert!(v["losses"]["distance"].as_f64().unwrap().is_finite());
    assert_eq!(
        v["example"]["spacings"].as_array().unwrap().len(),
        3,
        "{}",
        v["example"]
    );
    let img = image::open(&png).unwrap();
    assert!(img.width() > 500 && img.height() > 700);

    // A dataset whose rate cannot give the reference spacing is refused by name.
    let out = Command::new(env!("CARGO_BIN_EXE_vista-eval"))
        .args(["scale-consistency", "--checkpoint"])
        .arg(&ckpt)
        .arg("--data")
        .arg(&root)
        .args(["--dataset", "synth_slow"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("synth_slow") && stderr.contains("reference spacing 3"),
        "{stderr}"
    );
}
