//! Latency of one Algorithm-1 prediction step at r = 2 with the paper-size VISTA: the middle-of-
//! map window of 2r + 2 = 6 candidates, the naive per-candidate batch (the authors' pipeline:
//! 6 × (k + 1) = 36 images through the encoder) against the feature cache (one new camera frame
//! encoded, plus one new map node in the second cached variant). Rates are compared with the
//! paper's 4 Hz control rate. `VISTA_BENCH_ITERS` sets the timed runs (default 5);
//! `VISTA_BENCH_NAIVE=0` leaves the naive case out (to profile the cached step alone), and
//! `VISTA_BENCH_F32=0` the f32 cached cases (to profile the int8 one).

mod common;

use std::sync::Arc;

use vista::model::vista::VistaConfig;
use vista::nav::{action_history, Context, FeatureMode, Frame, Pose2, Predictor, VistaPredictor};
use vista::rng::SplitMix64;

fn image(seed: u64, n: usize) -> Arc<[f32]> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| rng.normal() as f32)
        .collect::<Vec<_>>()
        .into()
}

fn main() {
    let cfg = VistaConfig::default();
    let iters: usize = std::env::var("VISTA_BENCH_ITERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let [h, w] = cfg.image_size;
    let px = 3 * h * w;
    let k = cfg.context;
    let nodes = 64;
    let map: Vec<Arc<[f32]>> = (0..nodes).map(|i| image(10_000 + i as u64, px)).collect();
    let frames: Vec<Arc<[f32]>> = (0..k + iters + 2).map(|i| image(i as u64, px)).collect();
    let poses: Vec<Pose2> = (0..frames.len())
        .map(|i| Pose2 {
            x: 0.1 * i as f32,
            y: 0.0,
            yaw: 0.0,
        })
        .collect();
    let context = |t: usize| Context {
        frames: (t..t + k)
            .map(|i| Frame {
                id: i as u64,
                image: frames[i].clone(),
            })
            .collect(),
        history: action_history(&poses[t..t + k], 0.1),
    };
    let window = |first: usize| (first..first + 6).collect::<Vec<usize>>();

    for (name, device) in common::backends() {
        let model = cfg.init(&device);
        let naive_s = if std::env::var("VISTA_BENCH_NAIVE").is_ok_and(|v| v == "0") {
            f64::NAN
        } else {
            let mut naive = VistaPredictor::new(model.clone(), &cfg, map.clone(), device.clone())
                .expect("predictor")
                .with_mode(FeatureMode::Naive);
            let mut t = 0;
            common::time(
                &format!("naive step, 6 candidates [{name}]"),
                1,
                iters,
                || {
                    naive
                        .predict(&context(t % (iters + 2)), &window(0))
                        .expect("predict");
                    t += 1;
                },
            )
            .0
        };

        // Cached, steady state: nodes already encoded, one new camera frame per step; then a
        // new node entering the window as well (the window slides one node); then the first
        // case with the decoder's linear layers in int8.
        let cached_step = |label: &str, int8: bool, slide: bool| {
            let mut p = VistaPredictor::new(model.clone(), &cfg, map.clone(), device.clone())
                .expect("predictor")
                .with_int8(int8);
            p.predict(&context(0), &window(0)).expect("warm");
            let mut t = 1;
            common::time(&format!("{label} [{name}]"), 1, iters, || {
                p.predict(&context(t), &window(if slide { t } else { 0 }))
                    .expect("predict");
                t += 1;
            })
            .0
        };
        let f32_cases = !std::env::var("VISTA_BENCH_F32").is_ok_and(|v| v == "0");
        let (cached_s, slide_s) = if f32_cases {
            (
                cached_step("cached step, 1 new frame", false, false),
                cached_step("cached step, 1 new frame + 1 new node", false, true),
            )
        } else {
            (f64::NAN, f64::NAN)
        };
        let int8_s = cached_step("cached step, 1 new frame, int8 decoder", true, false);

        // The int8 error against f32 on the same contexts (distances and waypoint positions,
        // both normalized by φ).
        let f32_pred = VistaPredictor::new(model.clone(), &cfg, map.clone(), device.clone())
            .expect("predictor");
        let mut int8 = VistaPredictor::new(model.clone(), &cfg, map.clone(), device.clone())
            .expect("predictor")
            .with_int8(true);
        // The error that matters for Algorithm 1: against the spread of one step's distances
        // (what localization compares), whether the closest candidate stays the closest, and
        // the waypoints against their size.
        let (mut f32_pred, steps) = (f32_pred, iters.min(3));
        let (mut err_d, mut spread_d, mut same_closest) = (0.0f32, f32::INFINITY, 0);
        let (mut err_w, mut scale_w) = (0.0f32, 0.0f32);
        let closest = |p: &[vista::nav::Prediction]| {
            (0..p.len())
                .min_by(|&a, &b| p[a].distance.total_cmp(&p[b].distance))
                .expect("candidates")
        };
        for t in 0..steps {
            let want = f32_pred.predict(&context(t), &window(0)).expect("predict");
            let got = int8.predict(&context(t), &window(0)).expect("predict");
            let (lo, hi) = want
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), p| {
                    (l.min(p.distance), h.max(p.distance))
                });
            spread_d = spread_d.min(hi - lo);
            same_closest += usize::from(closest(&want) == closest(&got));
            for (w, g) in want.iter().zip(&got) {
                err_d = err_d.max((w.distance - g.distance).abs());
                for (pw, pg) in w.waypoints.iter().zip(&g.waypoints) {
                    err_w = err_w.max((pw[0] - pg[0]).hypot(pw[1] - pg[1]));
                    scale_w = scale_w.max(pw[0].hypot(pw[1]));
                }
            }
        }
        let or_na = |v: f64, digits: usize| {
            if v.is_finite() {
                format!("{v:.digits$}")
            } else {
                "n/a".to_string()
            }
        };
        println!(
            "[{name}] int8 decoder: {}× the f32 cached step; max |Δ distance| {err_d:.4} (smallest spread of a step's distances {spread_d:.4}), the same closest candidate in {same_closest} of {steps} steps, max |Δ waypoint| {err_w:.4} (largest |waypoint| {scale_w:.3}); {}",
            or_na(int8_s / cached_s, 2),
            if vista::model::int8::has_vnni() { "AVX-512 VNNI kernel" } else { "no VNNI: scalar kernel" }
        );
        println!(
            "[{name}] naive {} Hz, cached {} Hz ({}× faster), cached+new node {} Hz ({}×), int8 {:.2} Hz; paper control rate 4 Hz",
            or_na(1.0 / naive_s, 2),
            or_na(1.0 / cached_s, 2),
            or_na(naive_s / cached_s, 1),
            or_na(1.0 / slide_s, 2),
            or_na(naive_s / slide_s, 1),
            1.0 / int8_s
        );
    }
}
