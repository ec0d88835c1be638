//! Samples of the fixture trajectories (written by tools/make_traj_fixtures.py with numpy and
//! pickle) against labels computed by hand. Every expected number below is derived in the
//! comment next to it from the trajectory's definition in the fixture script, not from the code.

use std::f64::consts::FRAC_PI_2;
use std::path::{Path, PathBuf};

use vista::data::config::{DataConfig, DatasetConfig, SampleConfig, StepSizeMode};
use vista::data::sample::{Sample, SampleIndex};
use vista::data::{ProblemKind, Split, Trajectory};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/traj")
}

fn good_only() -> DataConfig {
    let mut c = DataConfig::from_file(&root().join("data_config.toml")).unwrap();
    c.datasets.retain(|n, _| n == "good");
    c
}

fn index(mode: StepSizeMode) -> SampleIndex {
    let cfg = SampleConfig {
        step_size: mode,
        ..SampleConfig::default()
    };
    let (index, skipped) = SampleIndex::build(&root(), &good_only(), &cfg, Split::All).unwrap();
    // stopped (12 frames, standing still) gives no sample: too short for s_max = 2 (19 frames)
    // before it is stationary.
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert!(skipped[0].path.ends_with("good/stopped") && skipped[0].kind == ProblemKind::TooShort);
    index
}

/// The good fixtures loaded by hand: `SampleIndex::new` keeps trajectories without anchors
/// (stopped) listed for `sample_at`.
fn listed(mode: StepSizeMode) -> SampleIndex {
    let data = good_only();
    let trajs = ["straight_slow", "straight_fast", "turn90", "stopped"]
        .iter()
        .map(|n| Trajectory::load(&root().join("good").join(n)).unwrap())
        .collect();
    let cfg = SampleConfig {
        step_size: mode,
        ..SampleConfig::default()
    };
    SampleIndex::new(
        cfg,
        vec![("good".into(), data.datasets["good"].clone(), trajs)],
    )
    .unwrap()
}

const TOL: f32 = 1e-5;

fn assert_rows(got: &[[f32; 4]], want: &[[f64; 4]], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        for c in 0..4 {
            assert!(
                (g[c] - w[c] as f32).abs() <= TOL * (1.0 + w[c].abs() as f32),
                "{what}[{i}][{c}]: got {g:?}, want {w:?}"
            );
        }
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-5 * (1.0 + b.abs())
}

#[test]
fn yaw_column_and_float32_are_read() {
    // straight_fast: float32, yaw stored as [T, 1] = π/2 (as f32: 1.5707963705062866).
    let t = Trajectory::load(&root().join("good/straight_fast")).unwrap();
    assert_eq!(t.len(), 24);
    assert_eq!(t.yaws.len(), 24);
    assert_eq!(t.yaws[5], FRAC_PI_2 as f32 as f64);
    // Row 10 is (10 · 0.3 · cos(π/2), 10 · 0.3 · sin(π/2)) = (≈2e-16, 3) rounded to f32.
    assert!(t.positions[10][0].abs() < 1e-12);
    assert_eq!(t.positions[10][1], (0.3f64 * 10.0) as f32 as f64);
    // stopped: float64 yaw [T, 1] = 0.3, float32 positions (1, 2).
    let s = Trajectory::load(&root().join("good/stopped")).unwrap();
    assert_eq!(s.yaws, vec![0.3; 12]);
    assert_eq!(s.positions, vec![[1.0, 2.0]; 12]);
}

#[test]
fn turn_90_degrees_before_the_corner() {
    // turn90: p_i = (0.2 i, 0), yaw 0 for i ≤ 9; p_i = (1.8, 0.2 (i − 9)), yaw π/2 for i ≥ 10.
    // Every consecutive step is 0.2 m (9→10 included), so φ(s=1) = 0.2.
    let s = index(StepSizeMode::Trajectory)
        .sample_at("good", "turn90", 7, 1, 5)
        .unwrap();
    assert!(close(s.phi, 0.2));
    assert_eq!(s.obs_frames, vec![3, 4, 5, 6, 7]);
    // History 3→4 … 6→7: (0.2, 0)/0.2 = (1, 0), no turn.
    assert_rows(&s.history, &[[1.0, 0.0, 1.0, 0.0]; 4], "history");
    // Waypoints 8…12 relative to p7 = (1.4, 0), robot facing +x (no rotation):
    // (0.2,0) (0.4,0) (0.4,0.2) (0.4,0.4) (0.4,0.6), /0.2 → (1,0) (2,0) (2,1) (2,2) (2,3);
    // Δyaw 0, 0, then π/2 → (cos, sin) = (0, 1).
    assert_rows(
        &s.waypoints,
        &[
            [1.0, 0.0, 1.0, 0.0],
            [2.0, 0.0, 1.0, 0.0],
            [2.0, 1.0, 0.0, 1.0],
            [2.0, 2.0, 0.0, 1.0],
            [2.0, 3.0, 0.0, 1.0],
        ],
        "waypoints",
    );
    // Goal g=5 → frame 12 = (1.8, 0.6): ‖(0.4, 0.6)‖ = √0.52, /0.2.
    assert_eq!(s.goal_frame, 12);
    assert!(close(s.distance as f64, 0.52f64.sqrt() / 0.2));
    assert!(close(s.goal_position[0] as f64, 2.0) && close(s.goal_position[1] as f64, 3.0));
    assert!(s.action_mask && !s.padded && !s.phi_guarded);
}

#[test]
fn turn_90_degrees_history_across_the_corner() {
    // t = 12 (yaw π/2 at (1.8, 0.6)), s = 1, g = 3: obs 8…12.
    let s = index(StepSizeMode::Trajectory)
        .sample_at("good", "turn90", 12, 1, 3)
        .unwrap();
    assert_eq!(s.obs_frames, vec![8, 9, 10, 11, 12]);
    // 8→9: east in an east-facing frame: (1, 0), no turn.
    // 9→10: (0, 0.2) north in the east-facing frame of 9: (0, 1), Δyaw π/2 → (0, 1).
    // 10→11, 11→12: north in a north-facing frame: R(−π/2)(0, 0.2) = (0.2, 0) → (1, 0).
    assert_rows(
        &s.history,
        &[
            [1.0, 0.0, 1.0, 0.0],
            [0.0, 1.0, 0.0, 1.0],
            [1.0, 0.0, 1.0, 0.0],
            [1.0, 0.0, 1.0, 0.0],
        ],
        "history",
    );
    // Waypoints 13…17: world (0, 0.2 j) from p12, robot facing north → (0.2 j, 0) → (j, 0).
    let want: Vec<[f64; 4]> = (1..=5).map(|j| [j as f64, 0.0, 1.0, 0.0]).collect();
    assert_rows(&s.waypoints, &want, "waypoints");
    // Goal frame 15: 0.6 m ahead → 3.
    assert_eq!(s.goal_frame, 15);
    assert!(close(s.distance as f64, 3.0));
}

#[test]
fn turn_90_degrees_at_spacing_2() {
    // φ(s=2) over the whole trajectory: pairs (i, i+2) for i = 0…17 (18 pairs); all are 0.4 m
    // except i = 8: (1.6, 0) → (1.8, 0.2), √0.08. So φ = (17 · 0.4 + √0.08) / 18.
    let phi = (17.0 * 0.4 + 0.08f64.sqrt()) / 18.0;
    let s = index(StepSizeMode::Trajectory)
        .sample_at("good", "turn90", 8, 2, 1)
        .unwrap();
    assert!(close(s.phi, phi), "{} vs {phi}", s.phi);
    assert_eq!(s.obs_frames, vec![0, 2, 4, 6, 8]);
    assert_eq!(s.rate_hz, 2.0); // 4 Hz / 2
    let h = 0.4 / phi;
    assert_rows(&s.history, &[[h, 0.0, 1.0, 0.0]; 4], "history");
    // Frames 10, 12, …, 18 relative to p8 = (1.6, 0): (0.2, 0.2 + 0.4 m) for m = 0…4.
    let want: Vec<[f64; 4]> = (0..5)
        .map(|m| [0.2 / phi, (0.2 + 0.4 * m as f64) / phi, 0.0, 1.0])
        .collect();
    assert_rows(&s.waypoints, &want, "waypoints");
    // g = 1 → frame 10, √0.08 away.
    assert!(close(s.distance as f64, 0.08f64.sqrt() / phi));
}

#[test]
fn straight_line_at_two_speeds() {
    // straight_slow: 0.1 m/frame east (yaw 0); straight_fast: 0.3 m/frame north (yaw π/2).
    // t = 10, s = 2, g = 4 (goal frame 18).
    let idx = index(StepSizeMode::Trajectory);
    let slow = idx.sample_at("good", "straight_slow", 10, 2, 4).unwrap();
    let fast = idx.sample_at("good", "straight_fast", 10, 2, 4).unwrap();
    // Per-trajectory φ(2) = 0.2 and 0.6 m: the normalized labels are identical —
    // history (1, 0), waypoints (j, 0), distance 8 frames · step / φ = 4.
    assert!(close(slow.phi, 0.2) && close(fast.phi, 0.6));
    for s in [&slow, &fast] {
        assert_eq!(s.obs_frames, vec![2, 4, 6, 8, 10]);
        assert_rows(&s.history, &[[1.0, 0.0, 1.0, 0.0]; 4], "history");
        let want: Vec<[f64; 4]> = (1..=5).map(|j| [j as f64, 0.0, 1.0, 0.0]).collect();
        assert_rows(&s.waypoints, &want, "waypoints");
        assert!(close(s.distance as f64, 4.0));
        assert_eq!(s.goal_frame, 18);
    }
    // Images follow numeric names: frame 10 is 10.jpg, the goal 18.jpg.
    assert!(slow.obs_images[4].ends_with("straight_slow/10.jpg"));
    assert!(slow.goal_image.ends_with("straight_slow/18.jpg"));

    // ViNT's dataset constant: φ = 0.25 · 2 = 0.5 for both, so the labels now carry the speed:
    // waypoints 0.2 j / 0.5 = 0.4 j (slow) and 0.6 j / 0.5 = 1.2 j (fast);
    // distances 0.8 / 0.5 = 1.6 and 2.4 / 0.5 = 4.8; history 0.4 and 1.2.
    let idx = index(StepSizeMode::DatasetConstant);
    for (name, step, dist) in [("straight_slow", 0.4, 1.6), ("straight_fast", 1.2, 4.8)] {
        let s = idx.sample_at("good", name, 10, 2, 4).unwrap();
        assert!(close(s.phi, 0.5));
        let want: Vec<[f64; 4]> = (1..=5).map(|j| [step * j as f64, 0.0, 1.0, 0.0]).collect();
        assert_rows(&s.waypoints, &want, name);
        assert_rows(&s.history, &[[step, 0.0, 1.0, 0.0]; 4], name);
        assert!(close(s.distance as f64, dist), "{name}: {}", s.distance);
    }
}

#[test]
fn trajectory_ending_inside_the_horizon_is_padded() {
    // straight_slow has 24 frames (last 23). t = 21, s = 1: waypoint frames 22, 23, 23, 23, 23
    // (the last pose repeated); g = 5 → frame 26 clamps to 23.
    let s = index(StepSizeMode::Trajectory)
        .sample_at("good", "straight_slow", 21, 1, 5)
        .unwrap();
    assert!(s.padded);
    assert_eq!(s.goal_frame, 23);
    // φ per trajectory = 0.1: x = 0.1/0.1, 0.2/0.1, then 2 repeated; distance 0.2/0.1 = 2.
    let want = [
        [1.0, 0.0, 1.0, 0.0],
        [2.0, 0.0, 1.0, 0.0],
        [2.0, 0.0, 1.0, 0.0],
        [2.0, 0.0, 1.0, 0.0],
        [2.0, 0.0, 1.0, 0.0],
    ];
    assert_rows(&s.waypoints, &want, "padded waypoints");
    assert!(close(s.distance as f64, 2.0));
    // MetricNet's φ (mean spacing of these waypoints): (0.1 + 0.1 + 0 + 0 + 0) / 5 = 0.04, so
    // x = 2.5, 5, 5, 5, 5 and distance 0.2 / 0.04 = 5.
    let s = index(StepSizeMode::Waypoints)
        .sample_at("good", "straight_slow", 21, 1, 5)
        .unwrap();
    assert!(close(s.phi, 0.04), "{}", s.phi);
    let want: Vec<[f64; 4]> = [2.5, 5.0, 5.0, 5.0, 5.0]
        .iter()
        .map(|&x| [x, 0.0, 1.0, 0.0])
        .collect();
    assert_rows(&s.waypoints, &want, "waypoint-mode φ");
    assert!(close(s.distance as f64, 5.0));
    // Start padding: t = 2, s = 1 → obs frames −2, −1 clamp to 0; the history has zero steps.
    let s = index(StepSizeMode::Trajectory)
        .sample_at("good", "straight_slow", 2, 1, 1)
        .unwrap();
    assert_eq!(s.obs_frames, vec![0, 0, 0, 1, 2]);
    assert_rows(
        &s.history,
        &[
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [1.0, 0.0, 1.0, 0.0],
            [1.0, 0.0, 1.0, 0.0],
        ],
        "start-padded history",
    );
}

#[test]
fn waypoint_mode_in_the_middle_matches_the_step() {
    // Away from the ends, MetricNet's φ on a uniform line is the step itself: 0.3 · 2 = 0.6.
    let s = index(StepSizeMode::Waypoints)
        .sample_at("good", "straight_fast", 10, 2, 4)
        .unwrap();
    assert!(close(s.phi, 0.6), "{}", s.phi);
    assert!(close(s.waypoints[4][0] as f64, 5.0));
}

#[test]
fn stopped_robot_is_guarded() {
    // stopped: p ≡ (1, 2): every φ mode but the dataset constant gives 0 → raised to 0.01 m;
    // all displacements are 0, so labels are 0 with heading (cos, sin) = (1, 0).
    // A goal where the robot already stands has no action to learn: the mask is off.
    for mode in [StepSizeMode::Trajectory, StepSizeMode::Waypoints] {
        let s = listed(mode).sample_at("good", "stopped", 4, 1, 3).unwrap();
        assert!(s.phi_guarded, "{mode:?}");
        assert_eq!(s.phi, 0.01);
        assert_rows(&s.waypoints, &[[0.0, 0.0, 1.0, 0.0]; 5], "waypoints");
        assert_rows(&s.history, &[[0.0, 0.0, 1.0, 0.0]; 4], "history");
        assert_eq!(s.distance, 0.0);
        assert!(!s.action_mask, "zero-distance goal");
        assert!(s.waypoints.iter().flatten().all(|v| v.is_finite()));
    }
    let s = listed(StepSizeMode::DatasetConstant)
        .sample_at("good", "stopped", 4, 1, 3)
        .unwrap();
    assert!(!s.phi_guarded && s.phi == 0.25);
}

#[test]
fn action_mask_bounds_are_strict() {
    // The authors' rule: min_action_goal (0) < g < max_action_goal (10). turn90 t = 4, s = 1
    // has room to g = 15: 9 is in, 10 and 11 out, 1 in.
    let idx = index(StepSizeMode::Trajectory);
    let mask = |idx: &SampleIndex, g| {
        idx.sample_at("good", "turn90", 4, 1, g)
            .unwrap()
            .action_mask
    };
    assert!(mask(&idx, 9) && mask(&idx, 1));
    assert!(!mask(&idx, 10) && !mask(&idx, 11));
    // A raised lower bound is strict too: with min_action_goal = 2, g = 2 is out, 3 in.
    let cfg = SampleConfig {
        min_action_goal: 2,
        ..SampleConfig::default()
    };
    let (idx, _) = SampleIndex::build(&root(), &good_only(), &cfg, Split::All).unwrap();
    assert!(!mask(&idx, 2) && mask(&idx, 3));
}

#[test]
fn mirrored_sample_flips_left_and_right() {
    let s = index(StepSizeMode::Trajectory)
        .sample_at("good", "turn90", 7, 1, 5)
        .unwrap();
    let m: Sample = s.mirrored();
    // The left turn becomes a right turn: (2, 3, 0, 1) → (2, −3, 0, −1).
    assert_rows(&m.waypoints[4..], &[[2.0, -3.0, 0.0, -1.0]], "mirrored");
    assert_eq!(m.distance, s.distance);
}

#[test]
fn index_candidates_by_hand() {
    // k = 5, ℓ = 5, spacings {1, 2}, end_slack 0: every spacing must fit, so t ≥ 4·2 and
    // t + 5·2 ≤ T − 1. T = 24: t ∈ [8, 13] (6 anchors, twice); T = 20 (turn90): t ∈ [8, 9] (2);
    // stopped (T = 12) is skipped. All: 6 + 6 + 2 = 14, each with both spacings.
    let idx = index(StepSizeMode::Trajectory);
    assert_eq!(idx.len(), 14);
    let slow = idx.find("good", "straight_slow").unwrap();
    let anchors: Vec<_> = (0..idx.len())
        .map(|i| idx.anchor(i))
        .filter(|a| a.traj as usize == slow)
        .collect();
    let times: Vec<u32> = anchors.iter().map(|a| a.time).collect();
    assert_eq!(times, (8..=13).collect::<Vec<u32>>());
    assert!(anchors.iter().all(|a| a.max_spacing == 2 && a.end == 24));
    // The train split (straight_slow, turn90, stopped) has 6 + 2.
    let (train, _) = SampleIndex::build(
        &root(),
        &good_only(),
        &SampleConfig::default(),
        Split::Train,
    )
    .unwrap();
    assert_eq!(train.len(), 8);
}

#[test]
fn seeded_draws_are_reproducible_and_in_range() {
    let idx = index(StepSizeMode::Trajectory);
    let mut seen_s2 = 0usize;
    let mut total_s_choice = 0usize;
    let mut goals = std::collections::BTreeSet::new();
    for epoch in 0..50u64 {
        for i in 0..idx.len() {
            let k = idx.draw(7, epoch, i);
            assert_eq!(k, idx.draw(7, epoch, i));
            let a = idx.anchor(i);
            let n = idx.trajectories()[k.traj].traj.len();
            assert!(k.spacing >= 1 && k.spacing <= a.max_spacing as usize);
            // Goal inside the trajectory, within [1, 20], never negative.
            assert!(k.goal_offset >= 1 && k.goal_offset <= 20);
            assert!(k.time + k.goal_offset * k.spacing < n, "{k:?}");
            let s = idx.get(&k).unwrap();
            assert!(!s.padded, "index samples never need padding: {k:?}");
            assert_eq!(s.obs_frames[0], k.time - 4 * k.spacing);
            if a.max_spacing == 2 {
                total_s_choice += 1;
                seen_s2 += (k.spacing == 2) as usize;
            }
            goals.insert(k.goal_offset);
        }
    }
    // s is uniform over {1, 2}: about half (binomial: 14 anchors × 50 epochs = 700 draws,
    // sd ≈ 0.019).
    let frac = seen_s2 as f64 / total_s_choice as f64;
    assert!((0.44..0.56).contains(&frac), "{frac}");
    // Goals reach both ends of the range (t = 8, s = 1 on a 24-frame trajectory allows g ≤ 15).
    assert!(goals.contains(&1) && goals.contains(&15), "{goals:?}");
    // Another seed draws differently; the epoch order is a permutation.
    assert!((0..idx.len()).any(|i| idx.draw(8, 0, i) != idx.draw(7, 0, i)));
    let mut order = idx.epoch_order(7, 3);
    order.sort();
    assert_eq!(order, (0..idx.len()).collect::<Vec<_>>());
}

#[test]
fn bad_requests_are_errors_not_panics() {
    let idx = index(StepSizeMode::Trajectory);
    let e = idx
        .sample_at("good", "turn90", 20, 1, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("turn90") && e.contains("time"), "{e}");
    assert!(idx.sample_at("good", "turn90", 5, 0, 1).is_err());
    assert!(idx.sample_at("good", "turn90", 5, 1, 0).is_err());
    assert!(idx
        .sample_at("good", "nope", 5, 1, 1)
        .unwrap_err()
        .to_string()
        .contains("nope"));
    assert!(idx.sample_at("other", "turn90", 5, 1, 1).is_err());
    // key() holds explicit choices to the anchor's ranges.
    assert!(idx.key(0, 3, 1).is_err());
    assert!(idx.key(0, 1, 1).is_ok());
}

/// A one-dataset config at `rate_hz` (down to 2 Hz) with `end_slack` frames.
fn dataset(rate_hz: f64, end_slack: usize) -> DatasetConfig {
    let text = format!(
        "[datasets.d]\ndata_folder = \"d\"\nsplit_folder = \"s\"\nprocessed_rate_hz = {rate_hz:?}\n\
         min_rate_hz = 2.0\nmetric_waypoint_spacing = 0.1\nend_slack = {end_slack}\n"
    );
    DataConfig::from_str(&text).unwrap().datasets["d"].clone()
}

/// A trajectory along +x (facing +x) through the given positions.
fn along_x(name: &str, xs: Vec<f64>) -> Trajectory {
    let n = xs.len();
    Trajectory {
        name: name.into(),
        dir: PathBuf::from(name),
        positions: xs.into_iter().map(|x| [x, 0.0]).collect(),
        yaws: vec![0.0; n],
        image_ext: "jpg".into(),
    }
}

fn steps(n: usize, step: f64) -> Vec<f64> {
    (0..n).map(|i| step * i as f64).collect()
}

#[test]
fn spacing_draws_are_uniform_over_the_dataset_spacings() {
    // 12 Hz down to 2 Hz: spacings 1 … 6. Three 120-frame trajectories: current frames
    // 4·6 ≤ t < 120 − 5·6, 66 each. A per-t spacing range would let t near the ends draw only
    // small spacings (t = 8 only s ≤ 2), skewing the histogram toward s = 1.
    let trajs = (0..3)
        .map(|i| along_x(&format!("t{i}"), steps(120, 0.05)))
        .collect();
    let idx = SampleIndex::new(
        SampleConfig::default(),
        vec![("d".into(), dataset(12.0, 0), trajs)],
    )
    .unwrap();
    assert_eq!(idx.len(), 3 * 66);
    let mut hist = [0usize; 7];
    let epochs = 200;
    for epoch in 0..epochs {
        for i in 0..idx.len() {
            let k = idx.draw(5, epoch, i);
            hist[k.spacing] += 1;
            assert!(!idx.get(&k).unwrap().padded, "{k:?}");
        }
    }
    // 39,600 draws, 6,600 expected per spacing, sd = √(39600 · 1/6 · 5/6) ≈ 74: allow 5 sd.
    let total = (epochs as usize) * idx.len();
    assert_eq!(hist[0], 0);
    for (s, &count) in hist.iter().enumerate().skip(1) {
        assert!(
            count.abs_diff(total / 6) < 370,
            "spacing {s}: {count} of {total} draws ({hist:?})"
        );
    }
}

#[test]
fn samples_never_span_a_backward_step() {
    // 4 Hz, spacings {1, 2}, end_slack 2. Frames 0…39 forward 0.1 m; frame 40 steps back
    // 0.5 m; frames 41…79 forward 0.2 m. Runs [0, 40) and [40, 80): current frames
    // 8 ≤ t < 40 − 10 (22; no slack at a cut) and 48 ≤ t < 80 − 2 − 10 (20).
    let mut xs = steps(40, 0.1);
    let back = xs[39] - 0.5;
    xs.extend((0..40).map(|i| back + 0.2 * i as f64));
    let traj = along_x("rev", xs);
    assert_eq!(traj.forward_runs(), vec![0..40, 40..80]);
    let make = |cut| {
        let cfg = SampleConfig {
            cut_backwards: cut,
            ..SampleConfig::default()
        };
        SampleIndex::new(cfg, vec![("d".into(), dataset(4.0, 2), vec![traj.clone()])]).unwrap()
    };
    let idx = make(true);
    assert_eq!(idx.len(), 22 + 20);
    let times: Vec<u32> = (0..idx.len()).map(|i| idx.anchor(i).time).collect();
    assert_eq!(times, (8..30).chain(48..68).collect::<Vec<u32>>());
    for epoch in 0..30 {
        for i in 0..idx.len() {
            let k = idx.draw(1, epoch, i);
            let s = idx.get(&k).unwrap();
            let end = if k.time < 40 { 40 } else { 80 };
            let start = end - 40;
            assert!(s.obs_frames[0] >= start && s.goal_frame < end, "{k:?}");
            assert!(k.time + 5 * k.spacing < end, "{k:?}");
            // φ is the run's own: 0.1 m or 0.2 m per frame.
            let want = if end == 40 { 0.1 } else { 0.2 } * k.spacing as f64;
            assert!(close(s.phi, want), "{k:?}: φ = {}", s.phi);
        }
    }
    // Off: one run, current frames 8 ≤ t < 80 − 2 − 10.
    assert_eq!(make(false).len(), 60);
}

#[test]
fn near_stationary_trajectories_give_no_samples() {
    // 40 frames at 4 Hz: 0.1 m/frame moves; 0.004 m/frame (1.6 cm/s) is below min_mean_step
    // = 0.02 m per 4 Hz frame. At 12 Hz, 0.01 m/frame is 0.03 m per 4 Hz frame: it moves.
    let idx = |rate: f64, cfg: SampleConfig, step: f64| {
        let t = along_x("t", steps(if rate > 4.0 { 120 } else { 40 }, step));
        SampleIndex::new(cfg, vec![("d".into(), dataset(rate, 0), vec![t])]).unwrap()
    };
    let d = SampleConfig::default();
    assert_eq!(idx(4.0, d.clone(), 0.1).len(), 40 - 18);
    assert_eq!(idx(4.0, d.clone(), 0.004).len(), 0);
    assert_eq!(idx(12.0, d.clone(), 0.01).len(), 120 - 54);
    let off = SampleConfig {
        min_mean_step: 0.0,
        ..d.clone()
    };
    assert_eq!(idx(4.0, off, 0.004).len(), 40 - 18);
    // The trajectory stays listed for `sample_at`; the check names the rule.
    assert!(idx(4.0, d.clone(), 0.004)
        .sample_at("d", "t", 20, 1, 1)
        .is_ok());
    let p = vista::data::sample::stationary_problem(
        &along_x("t", steps(40, 0.004)),
        &d,
        &dataset(4.0, 0),
    )
    .unwrap();
    assert_eq!(p.kind, ProblemKind::Stationary);
    assert!(p.detail.contains("min_mean_step"), "{}", p.detail);
}

#[test]
fn mined_negatives_take_another_trajectorys_goal_at_the_largest_distance() {
    let trajs = (0..3)
        .map(|i| along_x(&format!("t{i}"), steps(120, 0.05)))
        .collect::<Vec<_>>();
    let plain = SampleIndex::new(
        SampleConfig::default(),
        vec![("d".into(), dataset(4.0, 0), trajs.clone())],
    )
    .unwrap();
    let cfg = SampleConfig {
        negative_prob: 0.25,
        ..SampleConfig::default()
    };
    let idx = SampleIndex::new(cfg, vec![("d".into(), dataset(4.0, 0), trajs)]).unwrap();
    let (mut negatives, mut total) = (0usize, 0usize);
    for epoch in 0..20 {
        for i in 0..idx.len() {
            let k = idx.draw(7, epoch, i);
            let p = plain.draw(7, epoch, i);
            // Negatives are drawn after s and g: those are the draws of a config without them.
            assert_eq!(
                (k.traj, k.time, k.spacing, k.goal_offset),
                (p.traj, p.time, p.spacing, p.goal_offset)
            );
            total += 1;
            let s = idx.get(&k).unwrap();
            match k.negative {
                Some((nt, nf)) => {
                    negatives += 1;
                    assert_ne!(nt, k.traj);
                    assert_eq!(s.goal_image, PathBuf::from(format!("t{nt}/{nf}.jpg")));
                    assert_eq!(s.distance, 20.0);
                    assert!(!s.action_mask);
                    // Everything but the goal is the positive sample's.
                    let own = plain.get(&p).unwrap();
                    assert_eq!(s.waypoints, own.waypoints);
                    assert_eq!(s.history, own.history);
                    assert_eq!(s.obs_images, own.obs_images);
                }
                None => assert_eq!(s, plain.get(&p).unwrap()),
            }
        }
    }
    // 0.25 of the draws, within 5 sd.
    let expect = total as f64 * 0.25;
    let sd = (total as f64 * 0.25 * 0.75).sqrt();
    assert!(
        (negatives as f64 - expect).abs() < 5.0 * sd,
        "{negatives} negatives in {total} draws"
    );
    // A bad negative key is an error naming it, not a panic.
    let mut bad = idx.draw(7, 0, 0);
    bad.negative = Some((1, 10_000));
    let e = idx.get(&bad).unwrap_err().to_string();
    assert!(e.contains("negative goal"), "{e}");
    let bad_cfg = SampleConfig {
        negative_prob: 1.0,
        ..SampleConfig::default()
    };
    assert!(bad_cfg.validate().unwrap_err().contains("negative_prob"));
}

/// The default index and one under `cfg` of a single 120-frame trajectory along +x, 0.05 m per
/// frame at 4 Hz.
fn straight_track_indexes(cfg: SampleConfig) -> (SampleIndex, SampleIndex) {
    let traj = || vec![along_x("t0", steps(120, 0.05))];
    let index = |c| SampleIndex::new(c, vec![("d".into(), dataset(4.0, 0), traj())]).unwrap();
    (index(SampleConfig::default()), index(cfg))
}

#[test]
fn start_padding_offers_the_trajectory_start_with_zero_history() {
    // One 120-frame trajectory along +x, 0.05 m per frame at 4 Hz: spacings 1 … 2 (down to
    // 2 Hz). The authors' index: 4·2 ≤ t < 120 − 5·2, 102 anchors. With start padding the first
    // run starts at t = 0: 110.
    let (plain, idx) = straight_track_indexes(SampleConfig {
        start_padding: true,
        ..SampleConfig::default()
    });
    assert_eq!((plain.len(), idx.len()), (102, 110));
    assert_eq!(idx.anchor(0).time, 0);
    assert_eq!(idx.anchor(109).time, 109);
    // t = 2, s = 1: observations t−4 … t clamp to frames 0, 0, 0, 1, 2. φ = 0.05 m (the mean
    // step), so each real step is (1, 0) and the padded ones are (0, 0), all with Δyaw = 0.
    let s = idx.sample_at("d", "t0", 2, 1, 3).unwrap();
    assert_eq!(s.obs_frames, vec![0, 0, 0, 1, 2]);
    assert!(s.padded);
    assert_rows(
        &s.history,
        &[
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [1.0, 0.0, 1.0, 0.0],
            [1.0, 0.0, 1.0, 0.0],
        ],
        "history",
    );
    // Waypoints t+1 … t+5 are 1 … 5 steps ahead; the goal (g = 3) is 3 steps ahead.
    assert_rows(
        &s.waypoints,
        &[1.0, 2.0, 3.0, 4.0, 5.0].map(|x| [x, 0.0, 1.0, 0.0]),
        "waypoints",
    );
    assert!((s.distance - 3.0).abs() < TOL);
}

#[test]
fn backward_goals_lie_behind_with_their_true_distance_and_no_action() {
    // One 120-frame trajectory along +x, 0.05 m per frame at 4 Hz (spacings 1 … 2): φ = 0.05·s
    // m, so a goal g steps behind sits at (−g, 0) in units of φ, at distance g.
    let (plain, idx) = straight_track_indexes(SampleConfig {
        backward_goal_prob: 0.5,
        ..SampleConfig::default()
    });
    let (mut backward, mut total) = (0usize, 0usize);
    for epoch in 0..10 {
        for i in 0..idx.len() {
            let (k, p) = (idx.draw(7, epoch, i), plain.draw(7, epoch, i));
            // Drawn last: t and s are those of a config without backward goals.
            assert_eq!((k.traj, k.time, k.spacing), (p.traj, p.time, p.spacing));
            total += 1;
            let s = idx.get(&k).unwrap();
            if !k.backward {
                assert_eq!(s, plain.get(&p).unwrap());
                continue;
            }
            backward += 1;
            let g = k.goal_offset;
            assert!((1..=20).contains(&g) && g * k.spacing <= k.time, "{k:?}");
            assert_eq!(s.goal_frame, k.time - g * k.spacing);
            assert_eq!(
                s.goal_image,
                PathBuf::from(format!("t0/{}.jpg", s.goal_frame))
            );
            assert!(
                (s.goal_position[0] + g as f32).abs() < 1e-4,
                "{:?}",
                s.goal_position
            );
            assert!(s.goal_position[1].abs() < 1e-4 && (s.distance - g as f32).abs() < 1e-4);
            assert!(!s.action_mask);
            let own = plain.get(&p).unwrap();
            assert_eq!(
                (&s.waypoints, &s.history, &s.obs_images),
                (&own.waypoints, &own.history, &own.obs_images)
            );
        }
    }
    let (expect, sd) = (total as f64 * 0.5, (total as f64 * 0.25).sqrt());
    assert!(
        (backward as f64 - expect).abs() < 5.0 * sd,
        "{backward} backward goals in {total} draws"
    );
    let bad = SampleConfig {
        backward_goal_prob: 1.5,
        ..SampleConfig::default()
    };
    assert!(bad.validate().unwrap_err().contains("backward_goal_prob"));
}
