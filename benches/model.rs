//! The paper-size VISTA model (≈42M parameters): one training step of the trainer (forward,
//! backward, global clipping, AdamW update; rows split over the cores as `vista-train` does)
//! at batch 2, and inference at batch 5 (rows split likewise). With `VISTA_TORCH_PY` naming a
//! Python with torch and transformers, the PyTorch reference runs the same shapes
//! (`tools/vista_reference.py bench`) and the ratio is printed. `VISTA_THREADS=1` measures one
//! thread; `VISTA_BENCH_ONLY=infer|train` runs one case.

mod common;

use burn::tensor::{Distribution, Tensor};
use vista::data::loader::Batch;
use vista::model::vista::VistaConfig;
use vista::train::config::TrainConfig;
use vista::train::trainer::Trainer;

fn main() {
    let cfg = VistaConfig::default();
    let only = std::env::var("VISTA_BENCH_ONLY").unwrap_or_default();
    let torch = common::torch_reference();
    let reference = |key: &str| torch.as_ref().and_then(|v| v[key].as_f64());
    if let Some(v) = &torch {
        println!("PyTorch reference: {v}");
    }
    for (name, device) in common::backends() {
        let threads = vista::backend::compute_threads(&device);
        let [h, w] = cfg.image_size;
        let (k, l) = (cfg.context, cfg.horizon);
        let inputs = |b: usize, device: &burn::tensor::Device| {
            (
                Tensor::<5>::random([b, k, 3, h, w], Distribution::Normal(0.0, 1.0), device),
                Tensor::<4>::random([b, 3, h, w], Distribution::Normal(0.0, 1.0), device),
                Tensor::<3>::random([b, k - 1, 4], Distribution::Normal(0.0, 1.0), device),
            )
        };
        if only.is_empty() || only == "infer" {
            let model = cfg.init(&device);
            let (obs, goal, hist) = inputs(5, &device);
            let label = format!("VISTA inference batch 5 [{name}, {threads} threads]");
            let (med, _) = common::time(&label, 1, 5, || {
                let out =
                    model.forward_sharded(obs.clone(), goal.clone(), Some(hist.clone()), threads);
                let _ = out.action.into_data();
            });
            let r = reference("infer_b5_s");
            println!(
                "inference batch 5 [{name}]: {med:.3} s, PyTorch {}, ratio {}",
                r.map_or("n/a".into(), |r| format!("{r:.3} s")),
                common::ratio(med, r)
            );
        }
        if only.is_empty() || only == "train" {
            let mut tc = TrainConfig {
                model: cfg.clone(),
                ..TrainConfig::default()
            };
            tc.train.batch_size = 2;
            tc.train.micro_batch_size = 2;
            let ad = device.clone().autodiff();
            let mut trainer = Trainer::new(tc.clone(), Trainer::init_model(&tc, &ad), ad.clone());
            let (obs, goal, history) = inputs(2, &ad);
            let batch = Batch {
                obs,
                goal,
                history,
                action: Tensor::random([2, l, 4], Distribution::Normal(0.0, 1.0), &ad),
                distance: Tensor::random([2], Distribution::Uniform(0.0, 10.0), &ad),
                action_mask: Tensor::ones([2], &ad),
                goal_position: Tensor::random([2, 2], Distribution::Normal(0.0, 5.0), &ad),
                datasets: vec!["bench".into(); 2],
                keys: vec![],
                positions: vec![0, 1],
                flipped: vec![false; 2],
                frames: vec![],
                span: 0..2,
            };
            let label = format!("VISTA train step batch 2 [{name}, {threads} threads]");
            let mut update_s = Vec::new();
            let (med, _) = common::time(&label, 1, 5, || {
                let (_, grads) = trainer.micro_step(&batch, 0).expect("step");
                let t = std::time::Instant::now();
                trainer.apply_gradients(grads, 1000).expect("update");
                update_s.push(t.elapsed().as_secs_f64());
            });
            update_s.sort_by(f64::total_cmp);
            println!(
                "  of which clipping + AdamW update: median {:.3} s",
                update_s[update_s.len() / 2]
            );
            let r = reference("train_b2_s");
            println!(
                "training step batch 2 [{name}]: {med:.3} s, PyTorch {}, ratio {}",
                r.map_or("n/a".into(), |r| format!("{r:.3} s")),
                common::ratio(med, r)
            );
            if let Some(mb) = common::peak_rss_mb() {
                println!("peak RSS after training steps [{name}]: {mb:.0} MB");
            }
        }
    }
}
