//! The loop's guarantees on CPU: resuming reproduces the uninterrupted run's losses exactly,
//! gradient accumulation and checkpoints work, and a non-finite loss stops the run naming the
//! step while the last good checkpoint stays loadable.

use burn::tensor::{Device, Tensor, TensorData};
use vista::data::loader::Batch;
use vista::model::vista::{Vista, VistaConfig};
use vista::rng::SplitMix64;
use vista::train::config::TrainConfig;
use vista::train::trainer::{BatchSource, Quiet, StepMetrics, TrainError, Trainer};

/// Burn's RNG (parameter init) is process-global: tests of one binary run on parallel threads,
/// so those that initialize models take turns.
static BURN_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn config(out: &std::path::Path) -> TrainConfig {
    let mut c = TrainConfig {
        run_name: "t".into(),
        seed: 5,
        model: VistaConfig::tiny(32),
        ..Default::default()
    };
    c.data.loader.image_size = [32, 32];
    c.train.batch_size = 4;
    c.train.micro_batch_size = 2;
    c.train.epochs = 2;
    c.train.eval = false;
    c.train.out_dir = out.to_path_buf();
    c.optim.schedule.warmup_epochs = 1.0;
    c
}

/// Batches that are a pure function of (epoch, position): the loader's contract.
struct MemSource {
    len: usize,
    device: Device,
    nan_at_sample: Option<usize>,
}

impl MemSource {
    fn sample(&self, epoch: u64, pos: usize) -> [Vec<f32>; 5] {
        // A per-epoch permutation, then per-sample values.
        let mut order: Vec<usize> = (0..self.len).collect();
        SplitMix64::derive(9, &[epoch]).shuffle(&mut order);
        let i = order[pos];
        let mut g = SplitMix64::derive(9, &[1000 + i as u64]);
        let mut v = |n: usize| (0..n).map(|_| g.normal() as f32).collect::<Vec<f32>>();
        let mut dist = vec![(i % 7) as f32];
        if self.nan_at_sample == Some(i) {
            dist[0] = f32::NAN;
        }
        [v(5 * 3 * 32 * 32), v(3 * 32 * 32), v(16), v(20), dist]
    }
}

impl BatchSource for MemSource {
    fn epoch_len(&self) -> usize {
        self.len
    }
    fn batches<'a>(
        &'a self,
        epoch: u64,
        start: usize,
        bs: usize,
    ) -> Box<dyn Iterator<Item = anyhow::Result<Batch>> + 'a> {
        Box::new((start..self.len).step_by(bs).map(move |s| {
            let idx: Vec<usize> = (s..(s + bs).min(self.len)).collect();
            let b = idx.len();
            let mut cols: [Vec<f32>; 5] = Default::default();
            for &p in &idx {
                for (c, v) in cols.iter_mut().zip(self.sample(epoch, p)) {
                    c.extend(v);
                }
            }
            let d = &self.device;
            let t = |v: &Vec<f32>, shape: Vec<usize>| TensorData::new(v.clone(), shape);
            Ok(Batch {
                obs: Tensor::from_data(t(&cols[0], vec![b, 5, 3, 32, 32]), d),
                goal: Tensor::from_data(t(&cols[1], vec![b, 3, 32, 32]), d),
                history: Tensor::from_data(t(&cols[2], vec![b, 4, 4]), d),
                action: Tensor::from_data(t(&cols[3], vec![b, 5, 4]), d),
                distance: Tensor::from_data(t(&cols[4], vec![b]), d),
                action_mask: Tensor::from_data(
                    TensorData::new(idx.iter().map(|p| (p % 2) as f32).collect::<Vec<_>>(), [b]),
                    d,
                ),
                datasets: vec!["mem".into(); b],
                keys: vec![],
                positions: idx.clone(),
                flipped: vec![false; b],
                span: s..s + b,
            })
        }))
    }
}

fn losses(run: &std::path::Path) -> Vec<(u64, f64)> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<StepMetrics>(l).ok())
        .map(|m| (m.step, m.loss))
        .collect()
}

fn no_eval(
    _: &Vista,
    _: &vista::train::checkpoint::TrainState,
) -> anyhow::Result<Vec<vista::train::trainer::EvalMetrics>> {
    Ok(vec![])
}

#[test]
fn resume_reproduces_the_uninterrupted_run_exactly() {
    let _rng = BURN_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    // 10 samples, batch 4 → 3 steps per epoch (the last one partial), 6 in all.
    let src = MemSource {
        len: 10,
        device: device.clone().autodiff(),
        nan_at_sample: None,
    };

    let mut a_cfg = config(&dir.path().join("a"));
    a_cfg.run_name = "a".into();
    let mut a = Trainer::new(
        a_cfg.clone(),
        Trainer::init_model(&a_cfg, &device),
        device.clone(),
    );
    a.fit(&src, no_eval, &mut Quiet).unwrap();
    let straight = losses(a.run_dir());
    assert_eq!(straight.len(), 6);
    assert!(straight.iter().all(|(_, l)| l.is_finite()));

    let mut b_cfg = a_cfg.clone();
    b_cfg.train.out_dir = dir.path().join("b");
    b_cfg.train.max_steps = Some(4); // stops mid-epoch 2, at cursor 4
    let mut b = Trainer::new(
        b_cfg.clone(),
        Trainer::init_model(&b_cfg, &device),
        device.clone(),
    );
    b.fit(&src, no_eval, &mut Quiet).unwrap();
    let run_b = b.run_dir().to_path_buf();
    drop(b);
    let mut c_cfg = b_cfg.clone();
    c_cfg.train.max_steps = None;
    let mut c = Trainer::resume(c_cfg, &run_b, device.clone()).unwrap();
    assert_eq!(
        (c.state.step, c.state.epoch, c.state.epoch_cursor),
        (4, 1, 4)
    );
    c.fit(&src, no_eval, &mut Quiet).unwrap();
    let resumed = losses(&run_b);
    assert_eq!(
        resumed, straight,
        "N/2 + resume + N/2 must equal N straight"
    );

    // The final checkpoint is a deployment file that rebuilds the model alone.
    let latest = vista::train::checkpoint::latest(&run_b).unwrap();
    let (_, cfg) = Vista::from_safetensors(&latest.join("model.safetensors"), &device).unwrap();
    assert_eq!(cfg, a_cfg.model);
}

#[test]
fn non_finite_loss_stops_naming_the_step_and_keeps_the_last_good_checkpoint() {
    let _rng = BURN_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let mut cfg = config(dir.path());
    cfg.train.checkpoint_every_steps = Some(1);
    // Find the position of sample 7 in epoch 0's order: its step is the one that fails.
    let src = MemSource {
        len: 12,
        device: device.clone().autodiff(),
        nan_at_sample: Some(7),
    };
    let mut order: Vec<usize> = (0..12).collect();
    SplitMix64::derive(9, &[0]).shuffle(&mut order);
    let bad_step = order.iter().position(|&i| i == 7).unwrap() as u64 / 4;
    let mut t = Trainer::new(
        cfg.clone(),
        Trainer::init_model(&cfg, &device),
        device.clone(),
    );
    let err = t.fit(&src, no_eval, &mut Quiet).unwrap_err();
    match &err {
        TrainError::NonFinite { step, epoch, .. } => assert_eq!((*step, *epoch), (bad_step, 0)),
        other => panic!("{other}"),
    }
    assert!(
        err.to_string().contains(&format!("step {bad_step}")),
        "{err}"
    );
    let run = cfg.run_dir();
    match vista::train::checkpoint::latest(&run) {
        Some(p) => {
            let c = vista::train::checkpoint::load(&p).unwrap();
            assert_eq!(
                c.state.step, bad_step,
                "last good checkpoint is the step before"
            );
        }
        None => assert_eq!(bad_step, 0, "no checkpoint only if the first step failed"),
    }
}

#[test]
fn loss_curve_png_is_drawn_from_metrics() {
    let _rng = BURN_RNG.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let cfg = config(dir.path());
    let src = MemSource {
        len: 8,
        device: device.clone().autodiff(),
        nan_at_sample: None,
    };
    let mut t = Trainer::new(
        cfg.clone(),
        Trainer::init_model(&cfg, &device),
        device.clone(),
    );
    t.fit(&src, no_eval, &mut Quiet).unwrap();
    vista::train::plot::loss_curve(t.run_dir()).unwrap();
    let img = image::open(t.run_dir().join("loss_curve.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(img.dimensions(), (800, 480));
    let blue = img.pixels().filter(|p| p.0 == [30, 80, 220]).count();
    assert!(blue > 50, "the training curve is drawn ({blue} px)");
}
