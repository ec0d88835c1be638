//! `vista-navigate` and its library side: maps built from a recorded run (hand-computed node
//! picks), the map folder rules, the replay loop with a scripted predictor whose decisions are
//! known, and the binary end to end on the synthetic world with a tiny random-weight model.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Result;
use burn::tensor::Device;
use image::{Rgb, RgbImage};
use vista::data::synth::npy_pickle::write_traj_data;
use vista::data::synth::{self, Preset, SynthArgs};
use vista::model::vista::VistaConfig;
use vista::model::weights::{write_safetensors, Precision};
use vista::nav::replay::{load_run, replay, ReplayOptions, StepRecord};
use vista::nav::topomap::Topomap;
use vista::nav::{Context, NavConfig, Navigator, Prediction, Predictor};

const BIN: &str = env!("CARGO_BIN_EXE_vista-navigate");

/// A 10-frame run with a stop (frames 3–4) and a U-turn (frames 6–7), so path length and
/// straight-line distance differ. With a node every 0.5 m of path: 0 (start); 0.3 + 0.3 at
/// frame 2; 0.3 + 0 + 0.3 at frame 5; 0.3 + 0.2 at frame 7 (only 0.1 m from node 5 in a
/// straight line); then 0.1 + 0.1 < 0.5. Nodes: frames 0, 2, 5, 7.
const RUN: [[f64; 2]; 10] = [
    [0.0, 0.0],
    [0.3, 0.0],
    [0.6, 0.0],
    [0.6, 0.3],
    [0.6, 0.3],
    [0.6, 0.6],
    [0.6, 0.9],
    [0.6, 0.7],
    [0.6, 0.6],
    [0.6, 0.5],
];

fn write_run(dir: &Path) -> PathBuf {
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    for i in 0..RUN.len() {
        // A distinct colour per frame, so copied nodes can be told apart.
        let img = RgbImage::from_pixel(8, 6, Rgb([20 * i as u8, 255 - 20 * i as u8, 7]));
        img.save(run.join(format!("{i}.png"))).unwrap();
    }
    let yaws = vec![0.0; RUN.len()];
    write_traj_data(&run.join("traj_data.pkl"), &RUN, &yaws).unwrap();
    run
}

fn node_count(map: &Path) -> usize {
    Topomap::open(map).map(|m| m.len()).unwrap_or(0)
}

#[test]
fn builds_a_map_every_half_metre_of_path_then_every_second() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let run = write_run(dir.path());
    let map = dir.path().join("map");
    let out = Command::new(BIN)
        .arg("--topomap")
        .arg(&map)
        .arg("--topomap-from")
        .arg(&run)
        .args(["--every-meters", "0.5"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m = Topomap::open(&map).unwrap();
    assert_eq!(m.len(), 4);
    for (node, frame) in [0, 2, 5, 7].into_iter().enumerate() {
        assert_eq!(
            std::fs::read(map.join(format!("{node}.png"))).unwrap(),
            std::fs::read(run.join(format!("{frame}.png"))).unwrap(),
            "node {node} should be a copy of frame {frame}"
        );
    }
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(map.join("topomap.json")).unwrap()).unwrap();
    assert_eq!(meta["frames"], serde_json::json!([0, 2, 5, 7]));
    assert_eq!(meta["poses"][2], serde_json::json!([0.6, 0.6, 0.0]));

    // An existing map is not overwritten by accident.
    let again = Command::new(BIN)
        .arg("--topomap")
        .arg(&map)
        .arg("--topomap-from")
        .arg(&run)
        .args(["--every-meters", "0.2"])
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--overwrite"));
    assert_eq!(node_count(&map), 4);

    // Every 1 s at 2 Hz: frames 0, 2, 4, 6, 8; the old nodes are replaced, not mixed in.
    let timed = Command::new(BIN)
        .arg("--topomap")
        .arg(&map)
        .arg("--topomap-from")
        .arg(&run)
        .args(["--every-seconds", "1", "--rate", "2", "--overwrite"])
        .output()
        .unwrap();
    assert!(
        timed.status.success(),
        "{}",
        String::from_utf8_lossy(&timed.stderr)
    );
    assert_eq!(node_count(&map), 5);
    assert_eq!(
        std::fs::read(map.join("3.png")).unwrap(),
        std::fs::read(run.join("6.png")).unwrap()
    );
}

#[test]
fn map_folders_must_be_numbered_without_gaps() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let img = RgbImage::from_pixel(4, 4, Rgb([1, 2, 3]));
    img.save(dir.path().join("0.png")).unwrap();
    img.save(dir.path().join("2.png")).unwrap();
    let e = Topomap::open(dir.path()).unwrap_err().to_string();
    assert!(e.contains("node 1 is missing"), "{e}");
    img.save(dir.path().join("1.png")).unwrap();
    img.save(dir.path().join("03.png")).unwrap();
    let e = Topomap::open(dir.path()).unwrap_err().to_string();
    assert!(e.contains("03.png"), "{e}");
    std::fs::remove_file(dir.path().join("03.png")).unwrap();
    assert_eq!(Topomap::open(dir.path()).unwrap().len(), 3);
    let empty = tempfile::tempdir().unwrap();
    assert!(Topomap::open(empty.path()).is_err());
}

/// Node c "is" 3c frames into the run: its predicted distance at navigator frame f is |3c − f|.
struct Scripted;

impl Predictor for Scripted {
    fn context_len(&self) -> usize {
        2
    }
    fn num_nodes(&self) -> usize {
        4
    }
    fn predict(&mut self, context: &Context, candidates: &[usize]) -> Result<Vec<Prediction>> {
        let f = context.frames.last().unwrap().id as f32;
        Ok(candidates
            .iter()
            .map(|&c| Prediction {
                distance: (3.0 * c as f32 - f).abs(),
                waypoints: vec![[0.5, 0.0, 1.0, 0.0]; 5],
            })
            .collect())
    }
}

fn scripted_replay(stop_at_goal: bool) -> Vec<StepRecord> {
    let dir = tempfile::tempdir().unwrap();
    let run = load_run(&write_run(dir.path())).unwrap();
    let cfg = NavConfig {
        close_threshold: 0.5,
        ..NavConfig::default()
    };
    let mut nav = Navigator::new(Scripted, cfg).unwrap();
    let mut records = vec![];
    let opts = ReplayOptions {
        stop_at_goal,
        ..ReplayOptions::default()
    };
    let spec = vista::data::frames::FrameSpec {
        size: [8, 8],
        crop_aspect: vista::data::loader::LoaderConfig::default().crop_aspect,
    };
    let summary = replay(&mut nav, &run, spec, opts, |r| {
        records.push(r.clone());
        Ok(())
    })
    .unwrap();
    assert_eq!(summary.frames, records.len());
    assert_eq!(summary.reached_goal_at_step, Some(6));
    assert_eq!(summary.final_closest_node, 3);
    records
}

#[test]
fn replay_logs_every_frame_with_the_navigators_decisions() {
    let _rng = crate::common::burn_rng();
    // By hand (r = 2, τ = 0.5, goal 3, window 0..=3 throughout): frame 1 distances 1,2,5,8 →
    // stay at 0; frame 2: 2,1,4,7 → 1; frame 3: 3,0,3,6 → node 1 reached → 2; frame 4:
    // 4,1,2,5 → 1; frame 5: 5,2,1,4 → 2; frame 6: 6,3,0,3 → node 2 reached → 3 = goal.
    let recs = scripted_replay(false);
    assert_eq!(recs.len(), RUN.len());
    let status: Vec<&str> = recs.iter().map(|r| r.status).collect();
    assert_eq!(
        status,
        [
            "warmup", "navigate", "navigate", "navigate", "navigate", "navigate", "navigate",
            "arrived", "arrived", "arrived"
        ]
    );
    let closest: Vec<usize> = recs[1..7].iter().map(|r| r.closest_node).collect();
    assert_eq!(closest, [0, 1, 2, 1, 2, 3]);
    assert_eq!(recs[3].distances, [3.0, 0.0, 3.0, 6.0]);
    assert_eq!(recs[3].reached_node, Some(true));
    assert_eq!(recs[3].subgoal_node, Some(2));
    assert_eq!(recs[3].window, Some([0, 3]));
    assert_eq!(recs[3].pose, [0.6, 0.3, 0.0]);
    // Waypoint 1 of [0.5, 0]: 0.05 m ahead at φ = 0.1; one step of it, 0.025 m, in 0.25 s
    // → v = 0.1 m/s.
    let wp = recs[3].waypoint.unwrap();
    assert!((wp[0] - 0.05).abs() < 1e-6 && wp[1] == 0.0);
    assert!((recs[3].v - 0.1).abs() < 1e-6 && recs[3].omega == 0.0);
    assert!(recs[6].reached_goal && !recs[5].reached_goal);
    for r in &recs[7..] {
        assert!(r.reached_goal && r.v == 0.0 && r.waypoint.is_none() && r.closest_node == 3);
    }
    assert_eq!(recs[0].v, 0.0);

    let stopped = scripted_replay(true);
    assert_eq!(stopped.len(), 7);
    let key = |r: &StepRecord| {
        (
            r.status,
            r.closest_node,
            r.distances.clone(),
            r.reached_goal,
        )
    };
    let a: Vec<_> = stopped.iter().map(key).collect();
    let b: Vec<_> = recs[..7].iter().map(key).collect();
    assert_eq!(a, b);
}

fn write_tiny_checkpoint(path: &Path) {
    let cfg = VistaConfig::tiny(64);
    let model = cfg.init(&Device::flex());
    let (tensors, meta) = model.to_safetensors_parts(&cfg);
    write_safetensors(path, &tensors, &meta, Precision::F32).unwrap();
}

#[test]
fn cli_replays_a_synthetic_run_one_line_per_frame() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    synth::run(&SynthArgs::new(&root, Preset::Tiny)).unwrap();
    let run = root.join("synth_slow/traj_0000");
    let frames = load_run(&run).unwrap().len();
    let ckpt = dir.path().join("model.safetensors");
    write_tiny_checkpoint(&ckpt);
    let map = dir.path().join("map");
    let steps = dir.path().join("steps.jsonl");
    let out = Command::new(BIN)
        .arg("--checkpoint")
        .arg(&ckpt)
        .arg("--topomap")
        .arg(&map)
        .arg("--topomap-from")
        .arg(&run)
        .args(["--every-meters", "1.0"])
        .arg("--replay")
        .arg(&run)
        .arg("--out")
        .arg(&steps)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!("replayed {frames} frames")),
        "{stderr}"
    );
    let nodes = node_count(&map);
    assert!(nodes >= 2, "{nodes} nodes");

    let text = std::fs::read_to_string(&steps).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), frames);
    for (i, l) in lines.iter().enumerate() {
        assert_eq!(l["step"], i);
        assert_eq!(l["frame"], i);
        let status = l["status"].as_str().unwrap();
        if i < 4 {
            assert_eq!(status, "warmup", "{l}");
            continue;
        }
        assert!(status == "navigate" || status == "arrived", "{l}");
        let n = l["closest_node"].as_u64().unwrap() as usize;
        assert!(n < nodes);
        let (v, w) = (l["v"].as_f64().unwrap(), l["omega"].as_f64().unwrap());
        assert!(
            (0.0..=0.4 + 1e-6).contains(&v) && w.abs() <= 1.2 + 1e-6,
            "{l}"
        );
        if status == "navigate" {
            let wp = l["waypoint"].as_array().unwrap();
            assert!(wp.iter().all(|x| x.as_f64().unwrap().is_finite()), "{l}");
            assert!(l["latency_ms"].as_f64().unwrap() > 0.0);
            let d = l["distances"].as_array().unwrap();
            let [s, e] = [
                l["window"][0].as_u64().unwrap(),
                l["window"][1].as_u64().unwrap(),
            ];
            assert_eq!(d.len() as u64, e - s + 1);
        }
    }
    // Without a checkpoint a replay is refused with the flag named.
    let out = Command::new(BIN)
        .arg("--topomap")
        .arg(&map)
        .arg("--replay")
        .arg(&run)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--checkpoint"));
}
