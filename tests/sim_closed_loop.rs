//! The closed loop proves itself with ground-truth predictors through the navigator's own
//! `Predictor` trait: the oracle reaches the goal in every scenario and every paper cell (five
//! laps of the loop; halting at the closed door), and a predictor that misjudges the step size
//! fails on the sharp turn. Images are tiny: the ground truth does not look at them.

use std::path::Path;
use std::time::Instant;

use vista::eval::closed_loop::metrics::{Outcome, StopReason};
use vista::eval::closed_loop::oracle::RoutePredictor;
use vista::eval::closed_loop::{
    build_map, run_trial, Cell, SimMap, SimPredictor, TrialOptions, TrialResult, Truth,
};
use vista::nav::topomap::Topomap;
use vista::nav::{Context, Navigator, Prediction, Predictor};
use vista::sim::{Camera, Scenario, ScenarioKind};

fn opts() -> TrialOptions {
    TrialOptions {
        camera: Camera {
            width: 32,
            height: 24,
            hfov: std::f64::consts::FRAC_PI_2,
        },
        frames: vista::data::frames::FrameSpec {
            size: [8, 8],
            ..TrialOptions::default().frames
        },
        jpeg_quality: None,
        ..TrialOptions::default()
    }
}

fn setup(kind: ScenarioKind, dir: &Path) -> (Scenario, SimMap) {
    let s = Scenario::new(kind, 0).unwrap();
    let map = build_map(&s, &opts().camera, &dir.join(kind.name()), 0.5, 90).unwrap();
    (s, map)
}

fn navigator(s: &Scenario, map: &SimMap, factor: f64) -> Navigator<RoutePredictor> {
    let p = RoutePredictor::misjudged(
        s.reference(),
        s.world.clone(),
        map.node_positions(),
        0.2,
        5,
        5,
        factor,
    )
    .unwrap();
    Navigator::new(p, Cell::paper()[0].nav_config(&opts().nav)).unwrap()
}

fn summary(r: &TrialResult) -> String {
    format!(
        "{:?} ({:?}), goal error {:.2} m, {:.1} m driven of {:.1}, PTN {:.0} %/{:.0} %, {} ticks, {:.0} s simulated, laps {}, door {:?}",
        r.metrics.outcome,
        r.metrics.stop,
        r.metrics.goal_error_m,
        r.metrics.path_length_m,
        r.metrics.reference_length_m,
        r.metrics.ptn[0].percent,
        r.metrics.ptn[1].percent,
        r.ticks,
        r.sim_time_s,
        r.laps_completed,
        r.door
    )
}

#[test]
fn oracle_reaches_the_goal_in_every_scenario_and_cell() {
    let dir = tempfile::tempdir().unwrap();
    let o = opts();
    for kind in ScenarioKind::ALL {
        let (s, map) = setup(kind, dir.path());
        let mut nav = navigator(&s, &map, 1.0);
        for cell in Cell::paper() {
            let t = Instant::now();
            let r = run_trial(&mut nav, &s, &map, &cell, 0, &o).unwrap();
            let what = format!("{kind} cell {}: {}", cell.name, summary(&r));
            eprintln!("{what}; {:.2} s wall", t.elapsed().as_secs_f64());
            assert_eq!(r.metrics.outcome, Outcome::Success, "{what}");
            assert_eq!(r.metrics.stop, StopReason::GoalReported, "{what}");
            assert!(r.metrics.ptn[0].percent >= 99.0, "{what}");
            assert!(r.metrics.ptn[1].percent >= 90.0, "{what}");
            let ratio = r.metrics.path_length_m / r.metrics.reference_length_m;
            assert!((0.85..1.15).contains(&ratio), "{what}");
            assert_eq!(r.laps_completed, s.laps, "{what}");
            if let Some(d) = &r.door {
                assert!(d.halted && d.passed, "{what}");
                assert!(d.reopened_at_s.is_some(), "{what}");
            }
            // One path entry per tick plus the start.
            assert_eq!(r.path.len(), r.ticks, "{what}");
        }
    }
}

/// The route's shape at 3 × the deploy step (what a model that overestimates the step
/// predicts): its waypoints aim 3× too far along the route, so at 1 Hz (φ 0.4 m, aiming 2.4 m
/// ahead) it cuts the corner into the inner wall, while at 4 Hz it still makes the turn. At ⅓ ×
/// it aims closer and tracks the route tightly; in this kinematic simulator that never fails
/// (printed for the record, not asserted).
#[test]
fn misjudged_step_fails_on_the_sharp_turn() {
    let dir = tempfile::tempdir().unwrap();
    let o = opts();
    let (s, map) = setup(ScenarioKind::SharpTurn, dir.path());
    for factor in [3.0, 1.0 / 3.0] {
        let mut nav = navigator(&s, &map, factor);
        let mut outcomes = vec![];
        for cell in Cell::paper() {
            let r = run_trial(&mut nav, &s, &map, &cell, 0, &o).unwrap();
            eprintln!("×{factor:.3} cell {}: {}", cell.name, summary(&r));
            outcomes.push((cell.name.clone(), r.metrics.outcome));
        }
        if factor == 3.0 {
            assert_eq!(
                outcomes[0],
                ("A".to_string(), Outcome::Success),
                "{outcomes:?}"
            );
            assert_eq!(
                outcomes[2],
                ("C".to_string(), Outcome::Collision),
                "{outcomes:?}"
            );
        }
    }
}

/// The oracle's waypoints scaled uniformly by 3: the commanded direction (atan2) is unchanged
/// and the speed is clipped at v_max, so it drives like the oracle. This is why the misjudged
/// predictor above changes the shape (where along the route it aims), not the scale.
struct Scaled(RoutePredictor, f32);

impl Predictor for Scaled {
    fn context_len(&self) -> usize {
        self.0.context_len()
    }
    fn num_nodes(&self) -> usize {
        self.0.num_nodes()
    }
    fn predict(&mut self, c: &Context, candidates: &[usize]) -> anyhow::Result<Vec<Prediction>> {
        let mut p = self.0.predict(c, candidates)?;
        for w in p.iter_mut().flat_map(|p| p.waypoints.iter_mut()) {
            w[0] *= self.1;
            w[1] *= self.1;
        }
        Ok(p)
    }
}

impl SimPredictor for Scaled {
    fn start_trial(&mut self) {
        self.0.start_trial();
    }
    fn observe(&mut self, truth: &Truth<'_>) {
        self.0.observe(truth);
    }
}

#[test]
fn uniformly_scaled_waypoints_do_not_fail() {
    let dir = tempfile::tempdir().unwrap();
    let o = opts();
    let (s, map) = setup(ScenarioKind::SharpTurn, dir.path());
    let oracle = navigator(&s, &map, 1.0).into_predictor();
    let mut nav = Navigator::new(Scaled(oracle, 3.0), Cell::paper()[0].nav_config(&o.nav)).unwrap();
    for cell in Cell::paper() {
        let r = run_trial(&mut nav, &s, &map, &cell, 0, &o).unwrap();
        assert_eq!(
            r.metrics.outcome,
            Outcome::Success,
            "cell {}: {}",
            cell.name,
            summary(&r)
        );
    }
}

/// The map is exactly what `vista-navigate --topomap-from RUN --every-meters 0.5` makes of the
/// recorded run.
#[test]
fn map_is_the_layout_vista_navigate_writes() {
    let dir = tempfile::tempdir().unwrap();
    let (s, map) = setup(ScenarioKind::SharpTurn, dir.path());
    let theirs = dir.path().join("theirs");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_vista-navigate"))
        .args(["--topomap-from"])
        .arg(&map.run)
        .arg("--topomap")
        .arg(&theirs)
        .args(["--every-meters", "0.5"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ours = Topomap::open(&map.dir).unwrap();
    let other = Topomap::open(&theirs).unwrap();
    assert_eq!(ours.len(), other.len());
    for (a, b) in ours.nodes.iter().zip(&other.nodes) {
        assert_eq!(a.file_name(), b.file_name());
        assert_eq!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
    }
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(theirs.join("topomap.json")).unwrap())
            .unwrap();
    let frames: Vec<usize> = meta["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(frames, map.meta.frames);
    // A node about every 0.5 m of the recorded drive.
    let per_m = map.len() as f64 / s.reference_length();
    assert!((1.6..=2.1).contains(&per_m), "{per_m} nodes per metre");
}

#[test]
fn noisy_odometry_and_late_actuation_still_run() {
    let dir = tempfile::tempdir().unwrap();
    let (s, map) = setup(ScenarioKind::SharpTurn, dir.path());
    let mut o = opts();
    o.robot.latency_s = 0.1;
    o.robot.odometry_noise.linear = 0.05;
    o.robot.odometry_noise.angular = 0.05;
    o.robot.actuation_noise.linear = 0.05;
    o.robot.actuation_noise.angular = 0.05;
    let mut nav = navigator(&s, &map, 1.0);
    let cell = &Cell::paper()[0];
    let a = run_trial(&mut nav, &s, &map, cell, 1, &o).unwrap();
    let b = run_trial(&mut nav, &s, &map, cell, 1, &o).unwrap();
    // Seeded: the same trial repeats exactly; the oracle still makes it.
    assert_eq!(a.path, b.path);
    assert_eq!(a.metrics.outcome, Outcome::Success, "{}", summary(&a));
    let c = run_trial(&mut nav, &s, &map, cell, 2, &o).unwrap();
    assert_ne!(a.start, c.start);
}

/// A model that has learned nothing: every node 5 m away, waypoints straight ahead.
struct Blind(usize);

impl Predictor for Blind {
    fn context_len(&self) -> usize {
        5
    }
    fn num_nodes(&self) -> usize {
        self.0
    }
    fn predict(&mut self, _: &Context, candidates: &[usize]) -> anyhow::Result<Vec<Prediction>> {
        let waypoints: Vec<[f32; 4]> = (1..=5).map(|j| [j as f32, 0.0, 1.0, 0.0]).collect();
        Ok(candidates
            .iter()
            .map(|_| Prediction {
                distance: 50.0,
                waypoints: waypoints.clone(),
            })
            .collect())
    }
}

impl SimPredictor for Blind {}

/// `vista-sim --ablate`: with the oracle's distances the blind model still drives straight
/// into the sharp turn's wall (its steering is what fails); with the oracle's waypoints it
/// drives the whole route but never reports the goal (its localization is what fails), and
/// each answer carries the other half unchanged.
#[test]
fn ablation_swaps_one_half_of_the_answer() {
    use vista::eval::closed_loop::ablation::{Ablated, Ablation};
    let dir = tempfile::tempdir().unwrap();
    let o = opts();
    let (s, map) = setup(ScenarioKind::SharpTurn, dir.path());
    let cell = &Cell::paper()[0];
    let mut outcomes = vec![];
    for part in [Ablation::OracleDistance, Ablation::OracleWaypoints] {
        let oracle = navigator(&s, &map, 1.0).into_predictor();
        let ablated = Ablated::new(Blind(map.len()), oracle, part).unwrap();
        let mut nav = Navigator::new(ablated, cell.nav_config(&o.nav)).unwrap();
        let r = run_trial(&mut nav, &s, &map, cell, 0, &o).unwrap();
        eprintln!("{}: {}", part.name(), summary(&r));
        outcomes.push((r.metrics.stop, r.metrics.path_length_m));
    }
    assert_eq!(outcomes[0].0, StopReason::Collision, "{outcomes:?}");
    assert!(outcomes[0].1 < 0.6 * s.reference_length(), "{outcomes:?}");
    assert_ne!(outcomes[1].0, StopReason::GoalReported, "{outcomes:?}");
    assert_ne!(outcomes[1].0, StopReason::Collision, "{outcomes:?}");
    assert!(outcomes[1].1 > 0.9 * s.reference_length(), "{outcomes:?}");

    // The halves themselves, at the start pose.
    let mut oracle = navigator(&s, &map, 1.0).into_predictor();
    oracle.start_trial();
    let truth = Truth {
        pose: s.start,
        world: &s.world,
        step_size: 0.1,
        time: 0.0,
    };
    oracle.observe(&truth);
    let context = Context {
        frames: vec![],
        history: vec![],
    };
    let expect = oracle.predict(&context, &[0, 1]).unwrap();
    for part in [Ablation::OracleDistance, Ablation::OracleWaypoints] {
        let mut oracle = navigator(&s, &map, 1.0).into_predictor();
        oracle.start_trial();
        let mut a = Ablated::new(Blind(map.len()), oracle, part).unwrap();
        a.observe(&truth);
        let got = a.predict(&context, &[0, 1]).unwrap();
        let blind = Blind(map.len()).predict(&context, &[0, 1]).unwrap();
        for ((g, e), b) in got.iter().zip(&expect).zip(&blind) {
            match part {
                Ablation::OracleDistance => {
                    assert_eq!((g.distance, &g.waypoints), (e.distance, &b.waypoints))
                }
                Ablation::OracleWaypoints => {
                    assert_eq!((g.distance, &g.waypoints), (b.distance, &e.waypoints))
                }
            }
        }
    }
    assert!(Ablated::new(
        Blind(map.len() + 1),
        navigator(&s, &map, 1.0).into_predictor(),
        Ablation::OracleDistance
    )
    .is_err());
    assert!("oracle-steer".parse::<Ablation>().is_err());
    assert_eq!(
        "oracle-waypoints".parse::<Ablation>(),
        Ok(Ablation::OracleWaypoints)
    );
}
