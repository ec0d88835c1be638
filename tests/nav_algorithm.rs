//! Algorithm 1, the velocity controller and the odometry action history, against hand-computed
//! answers, with a scripted predictor whose distances are known.
//!
//! The scripted world is a line: node i sits at `node_dm[i]` decimetres, the robot (frame id f)
//! at `robot_dm[f]`; with φ = 0.1 m the normalized distance is exactly |node − robot| in dm.

use std::f32::consts::PI;
use std::sync::Arc;

use anyhow::Result;
use vista::nav::{
    action_history, candidate_window, select_subgoal, velocity_command, Context, NavConfig,
    Navigator, Pose2, Prediction, Predictor, StepOutcome,
};

struct Scripted {
    node_dm: Vec<f32>,
    robot_dm: Vec<f32>,
    k: usize,
    /// Every call: (candidates, context).
    calls: Vec<(Vec<usize>, Context)>,
    /// Waypoints per prediction (ℓ).
    horizon: usize,
}

impl Scripted {
    fn new(node_dm: Vec<f32>, robot_dm: Vec<f32>, k: usize) -> Self {
        Self {
            node_dm,
            robot_dm,
            k,
            calls: vec![],
            horizon: 5,
        }
    }
}

impl Predictor for Scripted {
    fn context_len(&self) -> usize {
        self.k
    }
    fn num_nodes(&self) -> usize {
        self.node_dm.len()
    }
    /// Waypoint j of node c is `[j, c, 1, 0]`, so the published one names its node and index.
    fn predict(&mut self, context: &Context, candidates: &[usize]) -> Result<Vec<Prediction>> {
        let newest = context.frames.last().unwrap().id as usize;
        let pos = self.robot_dm[newest];
        self.calls.push((candidates.to_vec(), context.clone()));
        Ok(candidates
            .iter()
            .map(|&c| Prediction {
                distance: (self.node_dm[c] - pos).abs(),
                waypoints: (0..self.horizon)
                    .map(|j| [j as f32, c as f32, 1.0, 0.0])
                    .collect(),
            })
            .collect())
    }
}

fn img() -> Arc<[f32]> {
    Arc::from(vec![0.0f32; 3])
}

fn pose_at_dm(dm: f32) -> Pose2 {
    Pose2 {
        x: dm * 0.1,
        y: 0.0,
        yaw: 0.0,
    }
}

fn decide(nav: &mut Navigator<Scripted>, pose: Pose2) -> vista::nav::Decision {
    match nav.step(img(), pose).expect("step") {
        StepOutcome::Navigate(d) => d,
        other => panic!("expected a decision, got {other:?}"),
    }
}

#[test]
fn paper_defaults() {
    let c = NavConfig::default();
    assert_eq!(
        (c.radius, c.close_threshold, c.waypoint_index, c.goal_node),
        (2, 10.0, 1, -1)
    );
    assert_eq!(
        (
            c.max_linear_velocity,
            c.max_angular_velocity,
            c.control_rate
        ),
        (0.4, 1.2, 4.0)
    );
    assert!((c.step_size() - 0.1).abs() < 1e-7);
    assert!((c.control_period() - 0.25).abs() < 1e-7);
    // serde: an empty object is the defaults; unknown fields are refused.
    let parsed: NavConfig = serde_json::from_str("{}").unwrap();
    assert_eq!(parsed, c);
    let parsed: NavConfig = serde_json::from_str(r#"{"radius": 4, "waypoint_index": 2}"#).unwrap();
    assert_eq!(
        (parsed.radius, parsed.waypoint_index, parsed.close_threshold),
        (4, 2, 10.0)
    );
    assert!(serde_json::from_str::<NavConfig>(r#"{"radious": 4}"#).is_err());
}

#[test]
fn window_is_up_to_2r_plus_2_and_clamped() {
    // goal 20, r 2: start = max(n − 2, 0), end = min(n + 3, 20), inclusive.
    assert_eq!(candidate_window(0, 2, 20), 0..=3); // 4 nodes, clamped at 0
    assert_eq!(candidate_window(1, 2, 20), 0..=4); // 5
    assert_eq!(candidate_window(2, 2, 20), 0..=5); // 6 = 2r + 2
    assert_eq!(candidate_window(10, 2, 20), 8..=13); // middle: 6
    assert_eq!(candidate_window(17, 2, 20), 15..=20); // 6, end exactly at the goal
    assert_eq!(candidate_window(18, 2, 20), 16..=20); // 5, clamped at the goal
    assert_eq!(candidate_window(20, 2, 20), 18..=20); // 3
    assert_eq!(candidate_window(0, 2, 0), 0..=0);
    assert_eq!(candidate_window(0, 4, 20), 0..=5); // ViNT's r = 4, clamped at 0
    assert_eq!(candidate_window(9, 4, 20).count(), 10); // 2r + 2 with the ViNT radius
    for n in 0..=20 {
        assert!(candidate_window(n, 2, 20).count() <= 6);
    }
}

#[test]
fn threshold_branches() {
    // Far from everything: the argmin node is the subgoal and becomes the closest node.
    let s = select_subgoal(3, &[30.0, 12.0, 20.0], 10.0, 9).unwrap();
    assert_eq!(
        (s.argmin, s.reached_node, s.slot, s.node, s.closest_node),
        (1, false, 1, 4, 4)
    );
    assert_eq!(s.min_distance, 12.0);
    // Within τ: the next node is the subgoal, closest = argmin + 1.
    let s = select_subgoal(3, &[30.0, 5.0, 20.0], 10.0, 9).unwrap();
    assert_eq!(
        (s.argmin, s.reached_node, s.slot, s.node, s.closest_node),
        (1, true, 2, 5, 5)
    );
    // dist = τ counts as reached (the paper tests dist > τ for "not reached").
    let s = select_subgoal(3, &[30.0, 10.0, 20.0], 10.0, 9).unwrap();
    assert!(s.reached_node);
    // Reached the last candidate of a window that ends before the goal: waypoints of the last
    // candidate (`min(i* + 1, |wps| − 1)`), but n moves one further.
    let s = select_subgoal(3, &[30.0, 20.0, 5.0], 10.0, 9).unwrap();
    assert_eq!((s.slot, s.node, s.closest_node), (2, 5, 6));
    // At the goal: n clamps to it.
    let s = select_subgoal(8, &[20.0, 30.0, 3.0], 10.0, 10).unwrap();
    assert_eq!((s.slot, s.node, s.closest_node), (2, 10, 10));
    // Ties: the first minimum, like np.argmin.
    let s = select_subgoal(0, &[7.0, 7.0, 9.0], 5.0, 9).unwrap();
    assert_eq!(s.argmin, 0);
    // Bad input is an error, not a panic.
    assert!(select_subgoal(0, &[], 10.0, 9).is_err());
    assert!(select_subgoal(0, &[1.0, f32::NAN], 10.0, 9).is_err());
}

/// A hand-traced run over nodes at 0, 3, 6, 9, 12 m (goal = last, r 2, τ 10, k 1), including the
/// belief moving back when no node is within τ.
#[test]
fn hand_traced_run() {
    let robot = vec![0.0, 12.0, 16.0, 21.0, 55.0, 80.0, 80.0];
    let mut nav = Navigator::new(
        Scripted::new(vec![0.0, 30.0, 60.0, 90.0, 120.0], robot.clone(), 1),
        NavConfig::default(),
    )
    .unwrap();
    assert_eq!(nav.goal_node(), 4);
    // (window, distances, subgoal node, new n)
    let expected: [(std::ops::RangeInclusive<usize>, Vec<f32>, usize, usize); 6] = [
        (0..=3, vec![0.0, 30.0, 60.0, 90.0], 1, 1),
        (0..=4, vec![12.0, 18.0, 48.0, 78.0, 108.0], 0, 0),
        (0..=3, vec![16.0, 14.0, 44.0, 74.0], 1, 1),
        (0..=4, vec![21.0, 9.0, 39.0, 69.0, 99.0], 2, 2),
        (0..=4, vec![55.0, 25.0, 5.0, 35.0, 65.0], 3, 3),
        (1..=4, vec![50.0, 20.0, 10.0, 40.0], 4, 4),
    ];
    for (i, (window, dists, sub, n)) in expected.into_iter().enumerate() {
        let d = decide(&mut nav, pose_at_dm(robot[i]));
        assert_eq!(d.window, window, "step {i}");
        assert_eq!(d.distances, dists, "step {i}");
        assert_eq!(d.subgoal.node, sub, "step {i}");
        assert_eq!(d.subgoal.closest_node, n, "step {i}");
        assert_eq!(nav.closest_node(), n, "step {i}");
        // waypoint w = 1 of the subgoal's prediction, denormalized by φ = 0.1 m.
        assert_eq!(
            d.waypoint_normalized,
            [1.0, sub as f32, 1.0, 0.0],
            "step {i}"
        );
        assert!(
            (d.waypoint[0] - 0.1).abs() < 1e-6 && (d.waypoint[1] - 0.1 * sub as f32).abs() < 1e-6
        );
        assert_eq!(d.reached_goal, i == 5, "step {i}");
    }
    assert!(nav.reached_goal());
    // Stopped: stepping on is refused until reset.
    let err = nav.step(img(), pose_at_dm(80.0)).unwrap_err();
    assert!(err.to_string().contains("already reached"), "{err}");
    assert_eq!(nav.predictor().calls.len(), 6);
    nav.reset();
    assert_eq!(nav.closest_node(), 0);
    assert!(!nav.reached_goal());
}

/// Driving along a 10-node map at 0.1 m per step: n never decreases, every window is the
/// formula's and at most 2r + 2 nodes, and the run stops at the goal.
#[test]
fn advances_along_the_map_and_stops_at_goal() {
    let nodes: Vec<f32> = (0..10).map(|i| 10.0 * i as f32).collect(); // 1 m apart
    let robot: Vec<f32> = (0..200).map(|f| f as f32).collect(); // 0.1 m per frame
    let k = 3;
    let mut nav =
        Navigator::new(Scripted::new(nodes, robot.clone(), k), NavConfig::default()).unwrap();
    assert_eq!(nav.goal_node(), 9); // −1 → last node
    let mut lens = vec![];
    let mut steps = 0;
    for (f, &dm) in robot.iter().enumerate() {
        let before = nav.closest_node();
        match nav.step(img(), pose_at_dm(dm)).unwrap() {
            StepOutcome::Warmup { frames, needed } => {
                assert!(f < k - 1);
                assert_eq!((frames, needed), (f + 1, k));
            }
            StepOutcome::Navigate(d) => {
                assert!(f >= k - 1);
                assert_eq!(d.previous_closest, before);
                assert_eq!(d.window, candidate_window(before, 2, 9));
                assert!(nav.closest_node() >= before, "frame {f}: n went back");
                lens.push((before, d.window.clone().count()));
                steps += 1;
                if d.reached_goal {
                    break;
                }
            }
        }
    }
    assert!(nav.reached_goal());
    assert_eq!(nav.closest_node(), 9);
    // The belief runs one node ahead (the nearest node within τ counts as reached): node 8 is
    // the argmin from x > 7.5 m and within τ, so n = 9 = goal at frame 76 (7.6 m); traced by
    // hand/script: frames k − 1 ..= 76 navigate.
    assert_eq!(steps, 76 - (k - 1) + 1);
    let window_len = |n: usize| lens.iter().find(|(b, _)| *b == n).map(|(_, l)| *l);
    assert_eq!(window_len(1), Some(5));
    assert_eq!(window_len(3), Some(6)); // middle: 2r + 2
    assert_eq!(window_len(7), Some(5)); // 5..=9, clamped at the goal
    assert_eq!(window_len(8), Some(4)); // 6..=9
}

#[test]
fn goal_index_resolution() {
    let mk = |goal: i64| {
        let cfg = NavConfig {
            goal_node: goal,
            ..Default::default()
        };
        Navigator::new(Scripted::new(vec![0.0; 6], vec![0.0; 10], 1), cfg)
    };
    assert_eq!(mk(-1).unwrap().goal_node(), 5);
    assert_eq!(mk(3).unwrap().goal_node(), 3);
    assert!(mk(6).is_err());
    assert!(mk(-2).is_err());
    // An empty map is an error.
    assert!(Navigator::new(Scripted::new(vec![], vec![0.0], 1), NavConfig::default()).is_err());
}

/// A goal before the end of the map: windows never pass it and the run stops there.
#[test]
fn intermediate_goal_clamps_window() {
    let nodes: Vec<f32> = (0..10).map(|i| 10.0 * i as f32).collect();
    let robot: Vec<f32> = (0..100).map(|f| f as f32).collect();
    let cfg = NavConfig {
        goal_node: 3,
        ..Default::default()
    };
    let mut nav = Navigator::new(Scripted::new(nodes, robot.clone(), 1), cfg).unwrap();
    let mut last = None;
    for &dm in &robot {
        let d = decide(&mut nav, pose_at_dm(dm));
        assert!(*d.window.end() <= 3);
        if d.reached_goal {
            last = Some(d);
            break;
        }
    }
    let last = last.expect("goal reached");
    assert_eq!(last.subgoal.closest_node, 3);
    assert_eq!(nav.closest_node(), 3);
}

#[test]
fn goal_zero_is_reached_on_the_first_step() {
    let cfg = NavConfig {
        goal_node: 0,
        ..Default::default()
    };
    let mut nav = Navigator::new(Scripted::new(vec![0.0, 10.0], vec![50.0], 1), cfg).unwrap();
    let d = decide(&mut nav, pose_at_dm(50.0));
    assert_eq!(d.window, 0..=0);
    assert!(d.reached_goal);
}

#[test]
fn bad_input_is_an_error() {
    // waypoint index beyond the ℓ = 5 predicted waypoints
    let cfg = NavConfig {
        waypoint_index: 5,
        ..Default::default()
    };
    let mut nav = Navigator::new(Scripted::new(vec![0.0, 10.0], vec![0.0], 1), cfg).unwrap();
    let err = nav.step(img(), Pose2::default()).unwrap_err();
    assert!(format!("{err:#}").contains("waypoint_index 5"), "{err:#}");
    // non-finite odometry
    let mut nav = Navigator::new(
        Scripted::new(vec![0.0, 10.0], vec![0.0], 1),
        NavConfig::default(),
    )
    .unwrap();
    assert!(nav
        .step(
            img(),
            Pose2 {
                x: f32::NAN,
                y: 0.0,
                yaw: 0.0
            }
        )
        .is_err());
    // invalid configs
    for cfg in [
        NavConfig {
            control_rate: 0.0,
            ..Default::default()
        },
        NavConfig {
            max_linear_velocity: -1.0,
            ..Default::default()
        },
        NavConfig {
            close_threshold: f32::NAN,
            ..Default::default()
        },
    ] {
        assert!(Navigator::new(Scripted::new(vec![0.0], vec![0.0], 1), cfg).is_err());
    }
    // a predictor that answers with the wrong number of predictions
    struct Short;
    impl Predictor for Short {
        fn context_len(&self) -> usize {
            1
        }
        fn num_nodes(&self) -> usize {
            5
        }
        fn predict(&mut self, _: &Context, _: &[usize]) -> Result<Vec<Prediction>> {
            Ok(vec![Prediction {
                distance: 1.0,
                waypoints: vec![[0.0; 4]; 5],
            }])
        }
    }
    let mut nav = Navigator::new(Short, NavConfig::default()).unwrap();
    assert!(nav.step(img(), Pose2::default()).is_err());
}

fn close(a: [f32; 4], b: [f32; 4]) -> bool {
    a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-5)
}

#[test]
fn history_from_odometry_by_hand() {
    let phi = 0.1;
    // Straight ahead 0.1 m: one step size forward.
    let h = action_history(
        &[
            Pose2 {
                x: 0.0,
                y: 0.0,
                yaw: 0.0,
            },
            Pose2 {
                x: 0.1,
                y: 0.0,
                yaw: 0.0,
            },
        ],
        phi,
    );
    assert_eq!(h.len(), 1);
    assert!(close(h[0], [1.0, 0.0, 1.0, 0.0]), "{:?}", h[0]);
    // Facing +y (yaw π/2), moving +0.2 m in world y = 2 step sizes forward, turning 0.3 rad.
    let h = action_history(
        &[
            Pose2 {
                x: 1.0,
                y: 1.0,
                yaw: PI / 2.0,
            },
            Pose2 {
                x: 1.0,
                y: 1.2,
                yaw: PI / 2.0 + 0.3,
            },
        ],
        phi,
    );
    assert!(
        close(h[0], [2.0, 0.0, 0.3f32.cos(), 0.3f32.sin()]),
        "{:?}",
        h[0]
    );
    // Facing +y, moving −x in the world = moving left (+y) in the robot frame.
    let h = action_history(
        &[
            Pose2 {
                x: 0.0,
                y: 0.0,
                yaw: PI / 2.0,
            },
            Pose2 {
                x: -0.1,
                y: 0.0,
                yaw: PI / 2.0,
            },
        ],
        phi,
    );
    assert!(close(h[0], [0.0, 1.0, 1.0, 0.0]), "{:?}", h[0]);
    // Three poses → two entries, oldest first, each in the frame of its earlier pose: facing −x
    // (yaw π), −0.05 m in world x is 0.5 step forward; then +0.1 m in world y is to the robot's
    // right (−y) while turning to yaw π/2 (Δyaw = −π/2).
    let poses = [
        Pose2 {
            x: 0.0,
            y: 0.0,
            yaw: PI,
        },
        Pose2 {
            x: -0.05,
            y: 0.0,
            yaw: PI,
        },
        Pose2 {
            x: -0.05,
            y: 0.1,
            yaw: PI / 2.0,
        },
    ];
    let h = action_history(&poses, phi);
    assert_eq!(h.len(), 2);
    assert!(close(h[0], [0.5, 0.0, 1.0, 0.0]), "{:?}", h[0]);
    assert!(close(h[1], [0.0, -1.0, 0.0, -1.0]), "{:?}", h[1]);
    // Another step size (v_max 0.8, 4 Hz → φ = 0.2) halves the normalized numbers.
    let h = action_history(
        &[
            Pose2::default(),
            Pose2 {
                x: 0.1,
                y: 0.0,
                yaw: 0.0,
            },
        ],
        0.2,
    );
    assert!(close(h[0], [0.5, 0.0, 1.0, 0.0]));
}

/// The navigator hands the predictor the last k frames (oldest first) and the history from
/// their poses, normalized by φ_deploy.
#[test]
fn navigator_builds_context_from_odometry() {
    let k = 3;
    // Every node is farther than τ, so the run never stops and each frame is a prediction.
    let mut nav = Navigator::new(
        Scripted::new(vec![1000.0, 2000.0, 3000.0], vec![0.0; 10], k),
        NavConfig::default(),
    )
    .unwrap();
    let poses = [
        Pose2 {
            x: 5.0,
            y: 5.0,
            yaw: 0.0,
        },
        Pose2 {
            x: 5.0,
            y: 5.0,
            yaw: 0.0,
        },
        Pose2 {
            x: 5.1,
            y: 5.0,
            yaw: 0.0,
        }, // 1 forward
        Pose2 {
            x: 5.1,
            y: 5.05,
            yaw: PI / 4.0,
        }, // 0.5 left, turn π/4
    ];
    for p in poses {
        nav.step(img(), p).unwrap();
    }
    let calls = &nav.predictor().calls;
    assert_eq!(calls.len(), 2);
    let ids: Vec<u64> = calls[1].1.frames.iter().map(|f| f.id).collect();
    assert_eq!(ids, vec![1, 2, 3]);
    let h = &calls[1].1.history;
    assert_eq!(h.len(), k - 1);
    assert!(close(h[0], [1.0, 0.0, 1.0, 0.0]), "{:?}", h[0]);
    let (s, c) = (PI / 4.0).sin_cos();
    assert!(close(h[1], [0.0, 0.5, c, s]), "{:?}", h[1]);
    let h0 = &calls[0].1.history;
    assert!(close(h0[0], [0.0, 0.0, 1.0, 0.0]) && close(h0[1], [1.0, 0.0, 1.0, 0.0]));
}

#[test]
fn controller_by_hand() {
    let cfg = NavConfig::default(); // Δt = 0.25 s, v_max 0.4, ω_max 1.2
    let v = |wp: [f32; 4]| velocity_command(wp, &cfg);
    let near = |a: f32, b: f32| (a - b).abs() < 1e-5;
    // Straight ahead: v = dx/Δt.
    let c = v([0.05, 0.0, 1.0, 0.0]);
    assert!(near(c.v, 0.2) && near(c.omega, 0.0), "{c:?}");
    // Slightly left (y > 0) turns CCW: ω = atan2(0.01, 0.08)/0.25.
    let c = v([0.08, 0.01, 1.0, 0.0]);
    assert!(
        near(c.v, 0.32) && near(c.omega, 0.124_354_99 / 0.25),
        "{c:?}"
    );
    // Right turns CW.
    let c = v([0.08, -0.01, 1.0, 0.0]);
    assert!(near(c.omega, -0.124_354_99 / 0.25), "{c:?}");
    // Clipping: v to v_max, ω to ±ω_max.
    let c = v([0.2, 0.0, 1.0, 0.0]);
    assert!(near(c.v, 0.4), "{c:?}");
    let c = v([0.05, 0.05, 1.0, 0.0]); // atan2 = π/4 → π rad/s
    assert!(near(c.v, 0.2) && near(c.omega, 1.2), "{c:?}");
    // Behind the robot: no reversing, turn towards it at full rate.
    let c = v([-0.1, 0.01, 1.0, 0.0]);
    assert!(near(c.v, 0.0) && near(c.omega, 1.2), "{c:?}");
    let c = v([-0.1, -0.01, 1.0, 0.0]);
    assert!(near(c.v, 0.0) && near(c.omega, -1.2), "{c:?}");
    // Pure sideways: ω = ±(π/2)/Δt, clipped.
    let c = v([0.0, 0.02, 1.0, 0.0]);
    assert!(near(c.v, 0.0) && near(c.omega, 1.2), "{c:?}");
    // At the robot's position: turn in place to the waypoint heading, 0.1 rad → 0.4 rad/s.
    let c = v([0.0, 0.0, 0.1f32.cos(), 0.1f32.sin()]);
    assert!(near(c.v, 0.0) && near(c.omega, 0.4), "{c:?}");
    // Non-finite: stop.
    let c = v([f32::NAN, 0.0, 1.0, 0.0]);
    assert_eq!((c.v, c.omega), (0.0, 0.0));
    // Another control rate: f 2 Hz → Δt 0.5 s.
    let slow = NavConfig {
        control_rate: 2.0,
        ..Default::default()
    };
    let c = velocity_command([0.1, 0.01, 1.0, 0.0], &slow);
    assert!(
        near(c.v, 0.2) && near(c.omega, 0.01f32.atan2(0.1) / 0.5),
        "{c:?}"
    );
}

/// The navigator's command is the controller applied to one step of the metric waypoint.
#[test]
fn decision_velocity_uses_metric_waypoint() {
    struct Fixed;
    impl Predictor for Fixed {
        fn context_len(&self) -> usize {
            1
        }
        fn num_nodes(&self) -> usize {
            3
        }
        fn predict(&mut self, _: &Context, c: &[usize]) -> Result<Vec<Prediction>> {
            Ok(c.iter()
                .map(|&i| Prediction {
                    distance: 50.0 - i as f32, // the last candidate is nearest, beyond τ
                    waypoints: vec![
                        [9.0, 9.0, 1.0, 0.0],
                        [0.8, 0.1, 1.0, 0.0],
                        [9.0, 9.0, 1.0, 0.0],
                    ],
                })
                .collect())
        }
    }
    let mut nav = Navigator::new(Fixed, NavConfig::default()).unwrap();
    let StepOutcome::Navigate(d) = nav.step(img(), Pose2::default()).unwrap() else {
        panic!("k = 1 navigates on the first frame");
    };
    assert_eq!((d.subgoal.node, d.subgoal.reached_node), (2, false));
    assert!(
        close(d.waypoint, [0.08, 0.01, 1.0, 0.0]),
        "{:?}",
        d.waypoint
    );
    // The command is one step of it, waypoint 1 / 2 (same angle, half the distance).
    assert!((d.velocity.v - 0.16).abs() < 1e-5);
    assert!((d.velocity.omega - 0.124_354_99 / 0.25).abs() < 1e-5);
    let mut whole = Navigator::new(
        Fixed,
        NavConfig {
            one_step_waypoint: false,
            ..NavConfig::default()
        },
    )
    .unwrap();
    let StepOutcome::Navigate(d) = whole.step(img(), Pose2::default()).unwrap() else {
        panic!("k = 1 navigates on the first frame");
    };
    assert!((d.velocity.v - 0.32).abs() < 1e-5);
    // n ← 2, the last node of the 3-node map: the goal.
    assert!(d.reached_goal);
}

/// A looped route: at the last node the navigator goes back to node 0 and keeps its context
/// (no new warm-up); the goal is reported again one lap later.
#[test]
fn wrap_to_start_keeps_the_context() {
    // Nodes at 0, 10, 20, 30 dm (goal 3); the robot drives 0 → 20 dm twice (frame ids go on).
    let lap: Vec<f32> = vec![0.0, 5.0, 10.0, 15.0, 20.0];
    let robot: Vec<f32> = lap.iter().chain(&lap).copied().collect();
    let cfg = NavConfig {
        close_threshold: 0.5,
        ..NavConfig::default()
    };
    let nodes = vec![0.0, 10.0, 20.0, 30.0];
    let mut nav = Navigator::new(Scripted::new(nodes, robot.clone(), 2), cfg).unwrap();
    let mut goals = vec![];
    let mut closest = vec![];
    for (f, &dm) in robot.iter().enumerate() {
        match nav.step(img(), pose_at_dm(dm)).unwrap() {
            StepOutcome::Warmup { .. } => assert_eq!(f, 0, "only the first frame warms up"),
            StepOutcome::Navigate(d) => {
                closest.push(nav.closest_node());
                if d.reached_goal {
                    goals.push(f);
                    nav.wrap_to_start();
                    assert_eq!(nav.closest_node(), 0);
                    assert!(!nav.reached_goal());
                }
            }
        }
    }
    // By hand (window 0..=3 throughout): 5 dm → n 0; 10 dm reaches node 1 → 2; 15 dm → 1;
    // 20 dm reaches node 2 → 3 = goal, wrap to 0; 0 dm reaches node 0 → 1; then as lap one.
    assert_eq!(closest, vec![0, 2, 1, 3, 1, 0, 2, 1, 3]);
    assert_eq!(goals, vec![4, 9]);
    // Every step after the first saw a full context of 2 frames.
    assert!(nav
        .predictor()
        .calls
        .iter()
        .all(|(_, c)| c.frames.len() == 2));

    // set_config: a new speed and rate for the next run resets to node 0 with a new φ.
    nav.set_config(NavConfig {
        max_linear_velocity: 0.2,
        control_rate: 2.0,
        ..NavConfig::default()
    })
    .unwrap();
    assert_eq!(nav.closest_node(), 0);
    assert!((nav.config().step_size() - 0.1).abs() < 1e-7);
    assert!(nav
        .set_config(NavConfig {
            goal_node: 7,
            ..NavConfig::default()
        })
        .is_err());
}
