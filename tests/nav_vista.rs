//! The model-backed predictor on a tiny random VISTA: the feature cache encodes each camera frame
//! and each map node once, decodes candidates in one batch, and gives the same numbers as the
//! uncached `Vista::forward` on the authors' per-candidate batch.

use std::sync::Arc;

use burn::tensor::{Device, Tensor, TensorData};
use vista::model::vista::{Vista, VistaConfig};
use vista::nav::{
    Context, FeatureMode, Frame, NavConfig, Navigator, Pose2, Prediction, Predictor, StepOutcome,
    VistaPredictor,
};
use vista::rng::SplitMix64;

fn tiny_config() -> VistaConfig {
    // 64 px → 4×4 patches → a 2×2 token grid, so the decoder's 2D RoPE is exercised.
    VistaConfig::tiny(64)
}

const HW: usize = 64;

fn image(seed: u64) -> Arc<[f32]> {
    let mut rng = SplitMix64::new(seed);
    (0..3 * HW * HW)
        .map(|_| rng.normal() as f32)
        .collect::<Vec<_>>()
        .into()
}

fn map(n: usize) -> Vec<Arc<[f32]>> {
    (0..n).map(|i| image(1000 + i as u64)).collect()
}

fn setup() -> (VistaConfig, Vista, Device) {
    let device = Device::flex();
    let cfg = tiny_config();
    let model = cfg.init(&device);
    (cfg, model, device)
}

fn pose(f: usize) -> Pose2 {
    Pose2 {
        x: 0.08 * f as f32,
        y: 0.01 * (f as f32).sin(),
        yaw: 0.05 * f as f32,
    }
}

/// Camera frames `from .. from + k`, each image seeded by its id.
fn frames(from: usize, k: usize) -> Vec<Frame> {
    (from..from + k)
        .map(|i| Frame {
            id: i as u64,
            image: image(i as u64),
        })
        .collect()
}

fn max_diff(a: &[Prediction], b: &[Prediction]) -> f32 {
    assert_eq!(a.len(), b.len());
    let mut m = 0.0f32;
    for (p, q) in a.iter().zip(b) {
        m = m.max((p.distance - q.distance).abs());
        assert_eq!(p.waypoints.len(), q.waypoints.len());
        for (u, v) in p.waypoints.iter().zip(&q.waypoints) {
            for (x, y) in u.iter().zip(v) {
                m = m.max((x - y).abs());
            }
        }
    }
    m
}

/// The encoder sees each frame and each node once, in at most one call per step, and the
/// cached frames are only those of the current context.
#[test]
fn encoder_runs_once_per_frame_and_node() {
    let _rng = crate::common::burn_rng();
    let (cfg, model, device) = setup();
    let nodes = 12;
    let pred = VistaPredictor::new(model, &cfg, map(nodes), device).unwrap();
    let mut nav = Navigator::new(pred, NavConfig::default()).unwrap();
    let k = cfg.context;
    let frames = 14;
    let mut decisions = 0;
    let mut seen_nodes = std::collections::BTreeSet::new();
    for f in 0..frames {
        let before = nav.predictor().stats();
        match nav.step(image(f as u64), pose(f)).unwrap() {
            StepOutcome::Warmup { .. } => assert_eq!(nav.predictor().stats(), before),
            StepOutcome::Navigate(d) => {
                decisions += 1;
                let after = nav.predictor().stats();
                let new_nodes = d.window.clone().filter(|n| seen_nodes.insert(*n)).count();
                let new_frames = if decisions == 1 { k } else { 1 };
                assert_eq!(
                    after.frames_encoded - before.frames_encoded,
                    new_frames,
                    "frame {f}"
                );
                assert_eq!(
                    after.nodes_encoded - before.nodes_encoded,
                    new_nodes,
                    "frame {f}"
                );
                assert_eq!(
                    after.encoder_calls - before.encoder_calls,
                    1,
                    "frame {f}: one batch"
                );
                assert_eq!(
                    nav.predictor().cache().len().0,
                    k,
                    "only the context's frames stay"
                );
                if d.reached_goal {
                    break;
                }
            }
        }
    }
    assert!(decisions >= 2);
    let s = nav.predictor().stats();
    assert_eq!(s.frames_encoded, k - 1 + decisions);
    assert_eq!(s.nodes_encoded, seen_nodes.len());
    assert!(s.hits > 0);

    // precompute_map: all nodes in one call, then a step needs only its new frame.
    let (cfg, model, device) = setup();
    let mut pred = VistaPredictor::new(model, &cfg, map(nodes), device).unwrap();
    pred.precompute_map().unwrap();
    assert_eq!(
        (pred.stats().encoder_calls, pred.stats().nodes_encoded),
        (1, nodes)
    );
    let mut nav = Navigator::new(pred, NavConfig::default()).unwrap();
    for f in 0..k + 2 {
        nav.step(image(f as u64), pose(f)).unwrap();
    }
    let s = nav.predictor().stats();
    assert_eq!(
        (s.nodes_encoded, s.frames_encoded, s.encoder_calls),
        (nodes, k + 2, 4)
    );
}

/// Cached decode = the plain `Vista::forward` on the per-candidate batch, within 1e-5, both
/// through the predictor's naive mode and through a forward call built here by hand.
#[test]
fn cached_equals_uncached_forward() {
    let _rng = crate::common::burn_rng();
    let (cfg, model, device) = setup();
    let nodes = map(8);
    let k = cfg.context;
    let mut cached =
        VistaPredictor::new(model.clone(), &cfg, nodes.clone(), device.clone()).unwrap();
    let mut naive = VistaPredictor::new(model.clone(), &cfg, nodes.clone(), device.clone())
        .unwrap()
        .with_mode(FeatureMode::Naive);

    // A sliding context: one new frame per step.
    let frames_at = |step: usize| frames(step, k);
    let history_at = |step: usize| {
        vista::nav::action_history(&(step..step + k).map(pose).collect::<Vec<_>>(), 0.1)
    };
    for step in 0..4 {
        let ctx = Context {
            frames: frames_at(step),
            history: history_at(step),
        };
        let candidates: Vec<usize> = (step..(step + 6).min(8)).collect();
        let a = cached.predict(&ctx, &candidates).unwrap();
        let b = naive.predict(&ctx, &candidates).unwrap();
        assert_eq!(a.len(), candidates.len());
        assert_eq!(a[0].waypoints.len(), cfg.horizon);
        let diff = max_diff(&a, &b);
        assert!(
            diff <= 1e-5,
            "step {step}: cached vs naive max diff {diff:e}"
        );
    }
    // The naive mode really re-encodes: (k + 1) images per candidate per step.
    assert_eq!(naive.stats().frames_encoded, k * (6 + 6 + 6 + 5));
    assert!(cached.stats().frames_encoded < naive.stats().frames_encoded);

    // By hand: the last step's context against nodes 3..=7 through Vista::forward.
    let candidates: Vec<usize> = (3..8).collect();
    let (frames, history) = (frames_at(3), history_at(3));
    let ctx = Context {
        frames: frames.clone(),
        history: history.clone(),
    };
    let got = cached.predict(&ctx, &candidates).unwrap();
    let b = candidates.len();
    let obs: Vec<f32> = (0..b)
        .flat_map(|_| frames.iter().flat_map(|f| f.image.iter().copied()))
        .collect();
    let goal: Vec<f32> = candidates
        .iter()
        .flat_map(|&c| nodes[c].iter().copied())
        .collect();
    let hist: Vec<f32> = (0..b)
        .flat_map(|_| history.iter().flatten().copied())
        .collect();
    let out = model.forward(
        Tensor::from_data(TensorData::new(obs, [b, k, 3, HW, HW]), &device),
        Tensor::from_data(TensorData::new(goal, [b, 3, HW, HW]), &device),
        Some(Tensor::from_data(
            TensorData::new(hist, [b, k - 1, 4]),
            &device,
        )),
        1.0,
    );
    let dist = out.distance.to_data().try_into_vec_as::<f32>().unwrap();
    let act = out.action.to_data().try_into_vec_as::<f32>().unwrap();
    let l = cfg.horizon;
    let want: Vec<Prediction> = (0..b)
        .map(|i| Prediction {
            distance: dist[i],
            waypoints: (0..l)
                .map(|j| {
                    let v = &act[(i * l + j) * 4..(i * l + j + 1) * 4];
                    [v[0], v[1], v[2], v[3]]
                })
                .collect(),
        })
        .collect();
    let diff = max_diff(&got, &want);
    assert!(diff <= 1e-5, "cached vs Vista::forward max diff {diff:e}");
    // Different candidates really give different predictions (the test can fail).
    assert!(
        (got[0].distance - got[1].distance).abs() > 0.0 || got[0].waypoints != got[1].waypoints
    );
}

/// A whole navigation run gives the same decisions with and without the cache.
#[test]
fn navigation_cached_matches_naive() {
    let _rng = crate::common::burn_rng();
    let (cfg, model, device) = setup();
    let nodes = map(7);
    let mk = |mode| {
        let p = VistaPredictor::new(model.clone(), &cfg, nodes.clone(), device.clone())
            .unwrap()
            .with_mode(mode);
        Navigator::new(p, NavConfig::default()).unwrap()
    };
    let (mut a, mut b) = (mk(FeatureMode::Cached), mk(FeatureMode::Naive));
    for f in 0..cfg.context + 4 {
        let (ra, rb) = (
            a.step(image(f as u64), pose(f)),
            b.step(image(f as u64), pose(f)),
        );
        match (ra.unwrap(), rb.unwrap()) {
            (StepOutcome::Warmup { .. }, StepOutcome::Warmup { .. }) => {}
            (StepOutcome::Navigate(x), StepOutcome::Navigate(y)) => {
                assert_eq!(x.window, y.window, "frame {f}");
                assert_eq!(x.subgoal.node, y.subgoal.node, "frame {f}");
                for (p, q) in x.distances.iter().zip(&y.distances) {
                    assert!((p - q).abs() <= 1e-5, "frame {f}: {p} vs {q}");
                }
                for (p, q) in x.waypoint.iter().zip(&y.waypoint) {
                    assert!((p - q).abs() <= 1e-5, "frame {f}");
                }
                if x.reached_goal {
                    break;
                }
            }
            (x, y) => panic!("frame {f}: outcomes differ: {x:?} vs {y:?}"),
        }
    }
}

/// Candidates split over threads (and the encoder's images too) predict what one thread does,
/// in both modes: rows are independent.
#[test]
fn threads_give_the_one_thread_predictions() {
    let _rng = crate::common::burn_rng();
    let (cfg, model, device) = setup();
    let nodes = map(7);
    let ctx = Context {
        frames: frames(0, cfg.context),
        history: vista::nav::action_history(&(0..cfg.context).map(pose).collect::<Vec<_>>(), 0.1),
    };
    for mode in [FeatureMode::Cached, FeatureMode::Naive] {
        let run = |threads| {
            VistaPredictor::new(model.clone(), &cfg, nodes.clone(), device.clone())
                .unwrap()
                .with_mode(mode)
                .with_threads(threads)
                .predict(&ctx, &[1, 2, 3, 4, 5])
                .unwrap()
        };
        let one = run(1);
        for threads in [2, 3, 8] {
            for (p, q) in run(threads).iter().zip(&one) {
                assert!(
                    (p.distance - q.distance).abs() <= 1e-5,
                    "{mode:?} {threads}"
                );
                for (a, b) in p.waypoints.iter().zip(&q.waypoints) {
                    for (x, y) in a.iter().zip(b) {
                        assert!((x - y).abs() <= 1e-5, "{mode:?} {threads}");
                    }
                }
            }
        }
    }
}

#[test]
fn bad_images_are_errors() {
    let _rng = crate::common::burn_rng();
    let (cfg, model, device) = setup();
    // a map node of the wrong size
    let mut m = map(3);
    m[1] = vec![0.0f32; 10].into();
    let err = VistaPredictor::new(model.clone(), &cfg, m, device.clone())
        .err()
        .expect("refused");
    assert!(format!("{err:#}").contains("map node 1"), "{err:#}");
    assert!(VistaPredictor::new(model.clone(), &cfg, vec![], device.clone()).is_err());
    // a config that does not match the model
    let other = VistaConfig {
        context: 3,
        ..tiny_config()
    };
    assert!(VistaPredictor::new(model.clone(), &other, map(3), device.clone()).is_err());
    // a camera frame of the wrong size: an error from step, not a panic
    let pred = VistaPredictor::new(model, &cfg, map(3), device).unwrap();
    let mut nav = Navigator::new(pred, NavConfig::default()).unwrap();
    for f in 0..cfg.context - 1 {
        nav.step(image(f as u64), pose(f)).unwrap();
    }
    let err = nav.step(vec![0.0f32; 7].into(), pose(9)).unwrap_err();
    assert!(
        format!("{err:#}").contains("expected a preprocessed planar"),
        "{err:#}"
    );
    // out-of-map candidates
    let (cfg, model, device) = setup();
    let mut pred = VistaPredictor::new(model, &cfg, map(3), device).unwrap();
    let ctx = Context {
        frames: frames(0, cfg.context),
        history: vec![[0.0, 0.0, 1.0, 0.0]; cfg.context - 1],
    };
    assert!(pred.predict(&ctx, &[0, 3]).is_err());
    assert!(pred.predict(&ctx, &[]).is_err());
}

/// Classifier-free guidance (`VistaPredictor::with_guidance`, a model trained with goal
/// masking): s = 1 is the plain model; s = 0 publishes the goal-free waypoints for every
/// candidate (so all agree); s = 2 is 2w − u; headings and distances stay the plain ones. A
/// model without a mask token, a negative scale and the naive mode are refused.
#[test]
fn guidance_scales_the_goals_effect_on_the_waypoints() {
    let _rng = crate::common::burn_rng();
    let device = Device::flex();
    let mut cfg = tiny_config();
    cfg.goal_mask_prob = 0.3;
    let model = cfg.init(&device);
    let nodes = map(6);
    let predictor = |s: f64| {
        VistaPredictor::new(model.clone(), &cfg, nodes.clone(), device.clone())
            .unwrap()
            .with_guidance(s)
            .unwrap()
    };
    let k = cfg.context;
    let ctx = Context {
        frames: frames(0, k),
        history: vista::nav::action_history(&(0..k).map(pose).collect::<Vec<_>>(), 0.1),
    };
    let candidates: Vec<usize> = (0..6).collect();
    let plain = predictor(1.0).predict(&ctx, &candidates).unwrap();
    let free = predictor(0.0).predict(&ctx, &candidates).unwrap();
    let double = predictor(2.0).predict(&ctx, &candidates).unwrap();
    let mut spread = 0.0f32;
    for i in 0..candidates.len() {
        let (p, f, d) = (&plain[i], &free[i], &double[i]);
        assert_eq!(f.distance, p.distance);
        assert_eq!(d.distance, p.distance);
        for j in 0..cfg.horizon {
            // The goal-free answer is the same for every candidate.
            for c in 0..2 {
                assert!((f.waypoints[j][c] - free[0].waypoints[j][c]).abs() < 1e-6);
                let want = 2.0 * p.waypoints[j][c] - f.waypoints[j][c];
                assert!(
                    (d.waypoints[j][c] - want).abs() <= 1e-5,
                    "candidate {i}, waypoint {j}: {} vs {want}",
                    d.waypoints[j][c]
                );
                spread = spread.max((p.waypoints[j][c] - f.waypoints[j][c]).abs());
            }
            assert_eq!(d.waypoints[j][2..], p.waypoints[j][2..]);
        }
    }
    assert!(
        spread > 1e-4,
        "the goal changes nothing: the test could not tell"
    );

    let e = VistaPredictor::new(cfg.init(&device), &cfg, nodes.clone(), device.clone())
        .unwrap()
        .with_guidance(-1.0)
        .err()
        .unwrap();
    assert!(e.to_string().contains("≥ 0"), "{e}");
    let (plain_cfg, plain_model, _) = setup();
    let e = VistaPredictor::new(plain_model, &plain_cfg, nodes.clone(), device.clone())
        .unwrap()
        .with_guidance(2.0)
        .err()
        .unwrap();
    assert!(e.to_string().contains("goal_mask_prob"), "{e}");
    let mut naive = predictor(2.0).with_mode(FeatureMode::Naive);
    let e = naive.predict(&ctx, &candidates).unwrap_err();
    assert!(e.to_string().contains("cached"), "{e}");
}
