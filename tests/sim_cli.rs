//! `vista-sim` as a user runs it: tables on stdout, results.json, one PNG per scenario, and
//! clear errors for bad input.

use std::process::Command;

fn sim(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vista-sim"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn oracle_run_writes_tables_json_and_figure() {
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
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().to_str().unwrap();
    let cases: [(&[&str], &str); 5] = [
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
