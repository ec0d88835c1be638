//! `vista-sim` as a user runs it: tables on stdout, results.json, one PNG per scenario, and
//! clear errors for bad input.

use std::process::Command;
use vista::data::frames::FrameSpec;

use burn::tensor::Device;
use vista::eval::closed_loop::{build_map, run_trial, Cell, TrialOptions};
use vista::model::vista::{Vista, VistaConfig};
use vista::model::weights::{write_safetensors, Precision};
use vista::nav::{Navigator, VistaPredictor};
use vista::sim::{Camera, Scenario, ScenarioKind};

fn sim(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vista-sim"))
        .args(args)
        .output()
        .unwrap()
}

/// An untrained tiny model (32 × 32 input) written as a checkpoint in `dir`.
fn tiny_checkpoint(dir: &std::path::Path) -> (std::path::PathBuf, Vista, VistaConfig) {
    let ckpt = dir.join("tiny.safetensors");
    let cfg = VistaConfig::tiny(32);
    let model = cfg.init(&Device::flex());
    let (tensors, meta) = model.to_safetensors_parts(&cfg);
    write_safetensors(&ckpt, &tensors, &meta, Precision::F32).unwrap();
    (ckpt, model, cfg)
}

/// One trial of `cell` on sharp_turn seed 0 with a 32 × 24 camera for `contenders`; the
/// results.json it wrote.
fn drive_tiny(contenders: &[&str], cell: &str, out_dir: &std::path::Path) -> serde_json::Value {
    drive_tiny_out(contenders, cell, out_dir).0
}

/// [`drive_tiny`], with what it printed.
fn drive_tiny_out(
    contenders: &[&str],
    cell: &str,
    out_dir: &std::path::Path,
) -> (serde_json::Value, String) {
    let mut args = contenders.to_vec();
    let out = out_dir.to_str().unwrap();
    args.extend([
        "--scenario",
        "sharp_turn",
        "--cells",
        cell,
        "--trials",
        "1",
        "--width",
        "32",
        "--height",
        "24",
        "--out",
        out,
    ]);
    let o = sim(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("results.json")).unwrap())
            .unwrap();
    (json, String::from_utf8_lossy(&o.stdout).into_owned())
}

#[test]
fn oracle_run_writes_tables_json_and_figure() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("out");
    let out = sim(&[
        "--oracle",
        "--misjudged",
        "3",
        "--scenario",
        "sharp_turn",
        "--cells",
        "A,C",
        "--trials",
        "2",
        "--width",
        "32",
        "--height",
        "24",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    for want in [
        "sharp_turn: success / collision per cell",
        "oracle",
        "misjudged_x3",
        "2/2 ok, 0 coll",
        "path length mean",
        "PTN, % of 0.5 m checkpoints passed within 2 m",
        "within 0.5 m",
    ] {
        assert!(stdout.contains(want), "missing {want:?} in\n{stdout}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("results.json")).unwrap())
            .unwrap();
    let sc = &json["scenarios"][0];
    assert_eq!(sc["scenario"], "sharp_turn");
    assert_eq!(sc["summaries"].as_array().unwrap().len(), 4);
    let runs = sc["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["predictor"], "oracle");
    let trial = &runs[0]["results"][0];
    for key in [
        "outcome",
        "path_length_m",
        "ptn",
        "goal_error_m",
        "path",
        "wall_s",
    ] {
        assert!(!trial[key].is_null(), "trial has no {key}: {trial}");
    }
    assert_eq!(trial["outcome"], "success");
    let png = image::open(out_dir.join("sharp_turn.png"))
        .unwrap()
        .to_rgb8();
    assert!(png.width() >= 420 && png.height() > 300);
    // Some trial path pixels in the first series colour, and a green success dot.
    assert!(png.pixels().any(|p| p.0 == [20, 170, 60]));
    // The map the run made is where it says.
    assert!(out_dir.join("sharp_turn_seed0/topomap/0.jpg").exists());
    assert!(out_dir.join("sharp_turn_seed0/run/traj_data.pkl").exists());
}

#[test]
fn bad_input_is_named() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().to_str().unwrap();
    let cases: [(&[&str], &str); 7] = [
        (
            &["--scenario", "sharp_turn", "--out", o],
            "nothing to drive",
        ),
        (
            &["--oracle", "--scenario", "hallway", "--out", o],
            "unknown scenario \"hallway\"",
        ),
        (
            &["--oracle", "--scenario", "loop", "--cells", "Z", "--out", o],
            "unknown cell \"Z\"",
        ),
        (
            &[
                "--checkpoint",
                "nope.safetensors",
                "--scenario",
                "loop",
                "--out",
                o,
            ],
            "nope.safetensors: no such file",
        ),
        (
            &["--ensemble", "pair", "--scenario", "loop", "--out", o],
            "expected NAME=PATH,PATH",
        ),
        (
            &[
                "--ensemble",
                "pair=nope.safetensors",
                "--scenario",
                "loop",
                "--out",
                o,
            ],
            "--ensemble pair: nope.safetensors: no such file",
        ),
        (
            &[
                "--oracle",
                "--scenario",
                "loop",
                "--robot-radius=-1",
                "--out",
                o,
            ],
            "radius",
        ),
    ];
    for (args, want) in cases {
        let out = sim(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains(want), "{args:?}: {err}");
    }
}

/// A checkpoint drives through the same loop: map nodes at the model's input size, one model
/// call per tick after the warm-up. Untrained weights, so only the plumbing is checked.
#[test]
fn a_checkpoint_drives_one_trial() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let (ckpt, model, cfg) = tiny_checkpoint(dir.path());
    let json = drive_tiny(
        &["--checkpoint", &format!("untrained={}", ckpt.display())],
        "C",
        &dir.path().join("out"),
    );
    let run = &json["scenarios"][0]["runs"][0];
    assert_eq!(run["predictor"], "untrained");
    let t = &run["results"][0];
    // Past the k = 5 warm-up, and every navigator step ran the model.
    assert!(t["ticks"].as_u64().unwrap() > 5, "{t}");
    assert!(t["step_ms_mean"].as_f64().unwrap() > 0.0, "{t}");
    let outcome = t["outcome"].as_str().unwrap();
    assert!(
        ["success", "incomplete", "collision"].contains(&outcome),
        "{t}"
    );

    // The same through the library: the map is encoded once, and each navigator step encodes
    // only the new camera frame (the whole context on the first step after the warm-up).
    let scenario = Scenario::new(ScenarioKind::SharpTurn, 0).unwrap();
    let opts = TrialOptions {
        camera: Camera {
            width: 32,
            height: 24,
            hfov: std::f64::consts::FRAC_PI_2,
        },
        frames: FrameSpec {
            size: cfg.image_size,
            ..TrialOptions::default().frames
        },
        ..TrialOptions::default()
    };
    let map = build_map(&scenario, &opts.camera, &dir.path().join("lib"), 0.5, 90).unwrap();
    let images = map.topomap().unwrap().load_images(&opts.frames).unwrap();
    let mut p = VistaPredictor::new(model, &cfg, images, Device::flex()).unwrap();
    p.precompute_map().unwrap();
    let cell = Cell::new("C", 0.4, 1.0);
    let mut nav = Navigator::new(p, cell.nav_config(&opts.nav)).unwrap();
    let r = run_trial(&mut nav, &scenario, &map, &cell, 0, &opts).unwrap();
    let stats = nav.predictor().stats();
    eprintln!("{} ticks, {stats:?}", r.ticks);
    assert_eq!(stats.nodes_encoded, map.len());
    assert_eq!(stats.frames_encoded, r.ticks, "{stats:?}");
    assert!(r.ticks > cfg.context);
}

/// An ensemble of one model twice, averaging everything or only the distances, drives exactly
/// as the model alone (the mean of equal answers is the answer), in one CLI run on one map.
#[test]
fn an_ensemble_of_one_model_twice_drives_as_the_model() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let (ckpt, _, _) = tiny_checkpoint(dir.path());
    let c = ckpt.display();
    let json = drive_tiny(
        &[
            "--checkpoint",
            &format!("solo={c}"),
            "--ensemble",
            &format!("pair={c},{c}"),
            "--ensemble-distance",
            &format!("localizers={c},{c}"),
        ],
        "A",
        &dir.path().join("out"),
    );
    let runs = &json["scenarios"][0]["runs"];
    assert_eq!(runs[0]["predictor"], "solo");
    assert_eq!(runs[1]["predictor"], "pair");
    assert_eq!(runs[2]["predictor"], "localizers");
    let a = &runs[0]["results"][0];
    for b in [&runs[1]["results"][0], &runs[2]["results"][0]] {
        for key in ["outcome", "ticks", "final_closest_node"] {
            assert_eq!(a[key], b[key], "{key}");
        }
        let (pa, pb) = (a["path"].as_array().unwrap(), b["path"].as_array().unwrap());
        assert!(pa.len() > 5, "{a}");
        assert_eq!(pa.len(), pb.len());
        for (p, q) in pa.iter().zip(pb) {
            for i in 0..3 {
                let (x, y) = (p[i].as_f64().unwrap(), q[i].as_f64().unwrap());
                assert!((x - y).abs() < 1e-4, "{p} vs {q}");
            }
        }
    }
}

/// `--tick-log` keeps every navigator step: one record per step after the warm-up, each with
/// its candidates' answers, the true pose of the path at that tick, and (for the oracle, whose
/// distances are the true ones) a belief that stays with the node nearest to the robot.
#[test]
fn the_tick_log_records_every_step_against_the_truth() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let (json, stdout) = drive_tiny_out(&["--oracle", "--tick-log"], "A", &dir.path().join("out"));
    // The oracle's waypoints are the route ahead, the same for every candidate: they follow
    // the route, not each node, and the summary says so with numbers, not n/a.
    assert!(
        stdout.contains("sharp_turn: goal following, from the tick logs"),
        "{stdout}"
    );
    let line = stdout
        .lines()
        .find(|l| l.contains("oracle: waypoint towards"))
        .unwrap();
    assert!(!line.contains("n/a"), "{line}");
    let trial = &json["scenarios"][0]["runs"][0]["results"][0];
    assert_eq!(trial["outcome"], "success");
    let log = trial["tick_log"].as_array().unwrap();
    let ticks = trial["ticks"].as_u64().unwrap() as usize;
    let first = log[0]["tick"].as_u64().unwrap() as usize;
    assert!(first > 0, "the warm-up steps are not logged");
    assert_eq!(
        log.len(),
        ticks - first,
        "one record per step after the warm-up"
    );
    let path = trial["path"].as_array().unwrap();
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    for (i, r) in log.iter().enumerate() {
        let tick = r["tick"].as_u64().unwrap() as usize;
        assert_eq!(tick, first + i);
        let [a, b] = [0, 1].map(|j| r["window"][j].as_u64().unwrap() as usize);
        let sub = r["subgoal"].as_u64().unwrap() as usize;
        assert!((a..=b).contains(&sub), "{r}");
        assert_eq!(r["distances"].as_array().unwrap().len(), b - a + 1);
        assert_eq!(r["waypoints"].as_array().unwrap().len(), b - a + 1);
        // The oracle's distance is the true one: ‖offset‖ / φ (φ = 0.1 m in cell A).
        let offsets = r["node_offsets_m"].as_array().unwrap();
        assert_eq!(offsets.len(), b - a + 1);
        for (o, d) in offsets.iter().zip(r["distances"].as_array().unwrap()) {
            let norm = f(&o[0]).hypot(f(&o[1]));
            assert!((norm / 0.1 - f(d)).abs() < 1e-2 * f(d).max(1.0), "{o} {d}");
        }
        for j in 0..3 {
            assert!((f(&r["pose"][j]) - f(&path[tick][j])).abs() < 1e-6, "{r}");
        }
        let (n, truth) = (
            r["closest_after"].as_i64().unwrap(),
            r["nearest_node"].as_i64().unwrap(),
        );
        assert!(
            (n - truth).abs() <= 2,
            "belief {n}, nearest node {truth}: {r}"
        );
        assert!((0.0..=0.4 + 1e-6).contains(&f(&r["command"][0])), "{r}");
    }
    // Without the flag nothing is logged.
    let plain = drive_tiny(&["--oracle"], "A", &dir.path().join("plain"));
    assert!(plain["scenarios"][0]["runs"][0]["results"][0]["tick_log"].is_null());
}
