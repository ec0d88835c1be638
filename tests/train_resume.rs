//! The loop's guarantees on CPU: resuming reproduces the uninterrupted run's losses exactly,
//! gradient accumulation and checkpoints work, and a non-finite loss stops the run naming the
//! step while the last good checkpoint stays loadable.

use crate::common;

use crate::common::mem_source::MemSource;
use burn::tensor::{Device, Tensor, TensorData};
use vista::model::vista::{Vista, VistaConfig};
use vista::rng::SplitMix64;
use vista::train::config::TrainConfig;
use vista::train::trainer::{BatchSource, Quiet, StepMetrics, TrainError, Trainer};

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
    // Dropout masks are reproducible on one thread only (Trainer::micro_step).
    c.train.threads = 1;
    c
}

/// A fresh trainer of `cfg` (model seeded from the config).
fn fresh(cfg: &TrainConfig, device: &Device) -> Trainer {
    Trainer::new(
        cfg.clone(),
        Trainer::init_model(cfg, device),
        device.clone(),
    )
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
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    // 10 samples, batch 4 → 3 steps per epoch (the last one partial), 6 in all.
    let src = MemSource::new(10, &device);

    let mut a_cfg = config(&dir.path().join("a"));
    a_cfg.run_name = "a".into();
    let mut a = fresh(&a_cfg, &device);
    a.fit(&src, no_eval, &mut Quiet).unwrap();
    let straight = losses(a.run_dir());
    assert_eq!(straight.len(), 6);
    assert!(straight.iter().all(|(_, l)| l.is_finite()));

    let mut b_cfg = a_cfg.clone();
    b_cfg.train.out_dir = dir.path().join("b");
    b_cfg.train.max_steps = Some(4); // stops mid-epoch 2, at cursor 4
    let mut b = fresh(&b_cfg, &device);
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
    let _rng = crate::common::burn_rng();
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
    let mut t = fresh(&cfg, &device);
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
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let cfg = config(dir.path());
    let src = MemSource::new(8, &device);
    let mut t = fresh(&cfg, &device);
    t.fit(&src, no_eval, &mut Quiet).unwrap();
    vista::train::plot::loss_curve(t.run_dir()).unwrap();
    let img = image::open(t.run_dir().join("loss_curve.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(img.dimensions(), (800, 480));
    let blue = img.pixels().filter(|p| p.0 == [30, 80, 220]).count();
    assert!(blue > 50, "the training curve is drawn ({blue} px)");
}

fn eval_by_epoch(
    vals: &'static [f64],
) -> impl FnMut(
    &Vista,
    &vista::train::checkpoint::TrainState,
) -> anyhow::Result<Vec<vista::train::trainer::EvalMetrics>> {
    move |_, s| {
        Ok(vec![vista::train::trainer::EvalMetrics {
            step: s.step,
            epoch: s.epoch,
            dataset: "mem".into(),
            samples: 1,
            loss: vals[(s.epoch - 1) as usize],
            action_loss: None,
            distance_loss: 0.0,
            cos_sim: None,
            action_samples: 0,
            goal_loss: None,
        }])
    }
}

fn best_name(run: &std::path::Path) -> String {
    std::fs::read_to_string(run.join("best"))
        .unwrap()
        .trim()
        .to_string()
}

/// The `best` bookkeeping is in the state it is saved with, so a resumed run compares a worse
/// epoch against the true best (the old order saved first: a resume saw the previous best).
#[test]
fn a_resumed_run_keeps_the_true_best_checkpoint() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let src = MemSource::new(8, &device);
    let mut cfg = config(dir.path());
    cfg.train.epochs = 3;
    cfg.train.eval = true;
    cfg.train.max_steps = Some(4); // 2 steps per epoch: stop after epoch 2
    let vals: &'static [f64] = &[5.0, 3.0, 4.0];
    let mut t = fresh(&cfg, &device);
    t.fit(&src, eval_by_epoch(vals), &mut Quiet).unwrap();
    let run = cfg.run_dir();
    assert_eq!(best_name(&run), "step-000004");
    let saved = vista::train::checkpoint::load(&run.join("step-000004")).unwrap();
    assert_eq!(saved.state.best_val_loss, Some(3.0));
    drop(t);

    cfg.train.max_steps = None;
    let mut t = Trainer::resume(cfg.clone(), &run, device.clone()).unwrap();
    t.fit(&src, eval_by_epoch(vals), &mut Quiet).unwrap();
    assert_eq!(t.state.step, 6);
    assert_eq!(
        best_name(&run),
        "step-000004",
        "epoch 3 (4.0) is worse than epoch 2 (3.0)"
    );
}

/// Resume refuses a changed config, naming every field, unless told to accept it; a changed
/// model is refused even then.
#[test]
fn resume_refuses_a_changed_config_listing_the_fields() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let src = MemSource::new(8, &device);
    let mut cfg = config(dir.path());
    cfg.train.max_steps = Some(1);
    let mut t = fresh(&cfg, &device);
    t.fit(&src, no_eval, &mut Quiet).unwrap();
    let run = cfg.run_dir();
    drop(t);

    // Free fields: where it stops and how it logs.
    let mut same = cfg.clone();
    same.train.max_steps = Some(3);
    same.train.log_every = 9;
    Trainer::resume(same, &run, device.clone()).unwrap();

    let mut changed = cfg.clone();
    changed.train.batch_size = 2;
    changed.seed = 99;
    changed.data.sample.max_goal = 7;
    let err = Trainer::resume(changed.clone(), &run, device.clone())
        .err()
        .expect("a changed config is refused")
        .to_string();
    for f in [
        "train.batch_size",
        "seed",
        "data.sample.max_goal",
        "--allow-config-change",
    ] {
        assert!(err.contains(f), "{f} missing from: {err}");
    }
    assert!(!err.contains("max_steps"), "{err}");
    let (t, notes) = Trainer::resume_with(changed, &run, device.clone(), true).unwrap();
    assert_eq!(t.config.train.batch_size, 2);
    assert_eq!(notes.len(), 3, "{notes:?}");

    let mut model = cfg.clone();
    model.model.num_heads = 4;
    let err = Trainer::resume_with(model, &run, device.clone(), true)
        .err()
        .expect("a changed model is refused")
        .to_string();
    assert!(err.contains("model.num_heads"), "{err}");
}

/// A NaN or infinite global gradient norm stops the step before the update (NaN passed the
/// old `coef < 1` test unclipped, and the update was applied).
#[test]
fn a_non_finite_gradient_norm_stops_before_the_update() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let src = MemSource::new(4, &device);
    let cfg = config(dir.path());
    let mut t = fresh(&cfg, &device);
    let batch = src.batches(0, 0, 2).next().unwrap().unwrap();
    for bad in [f32::NAN, f32::INFINITY] {
        let (_, mut grads) = t.micro_step(&batch, 0).unwrap();
        let name = "decoder.layers.0.mlp.fc1.weight".to_string();
        let g = grads[&name].clone();
        grads.insert(name, g.clone() + bad);
        let before = vista::model::weights::collect(&t.model);
        let err = t.apply_gradients(grads, 2).unwrap_err();
        assert!(
            matches!(
                err,
                TrainError::NonFinite {
                    what: "gradient norm",
                    step: 0,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("step 0"), "{err}");
        assert_eq!(t.state.step, 0);
        assert_eq!(
            vista::model::weights::collect(&t.model),
            before,
            "no update applied"
        );
    }
}

/// A frozen encoder gets no backward pass and no share of the clipping norm.
#[test]
fn a_frozen_encoder_has_no_gradients_and_stays_put() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let src = MemSource::new(4, &device);
    let mut cfg = config(dir.path());
    cfg.optim.freeze_encoder = true;
    let mut t = fresh(&cfg, &device);
    let batch = src.batches(0, 0, 2).next().unwrap().unwrap();
    let (_, grads) = t.micro_step(&batch, 0).unwrap();
    assert!(!grads.is_empty());
    let enc: Vec<&String> = grads.keys().filter(|k| k.starts_with("encoder.")).collect();
    assert!(enc.is_empty(), "encoder gradients computed: {enc:?}");
    assert!(
        grads.contains_key("projector.conv1.weight")
            || grads.keys().any(|k| k.starts_with("projector."))
    );
    let norm = vista::train::optim::global_norm(&grads);
    let before = vista::model::weights::collect(&t.model.encoder);
    let (reported, _, enc_lr) = t.apply_gradients(grads, 2).unwrap();
    assert!(
        (reported - norm).abs() <= 1e-9 * norm.max(1.0),
        "{reported} vs {norm}"
    );
    assert!(enc_lr > 0.0);
    assert_eq!(vista::model::weights::collect(&t.model.encoder), before);
}

/// The authors' element-wise clamp: every gradient value ends up within ±v before the step.
#[test]
fn value_clipping_clamps_every_element() {
    let _rng = crate::common::burn_rng();
    let device = Device::flex();
    let mut g = vista::train::optim::GradMap::new();
    g.insert(
        "a".into(),
        Tensor::from_data(
            TensorData::new(vec![-3.0f32, 0.5, 2.0, -0.25], [4]),
            &device,
        ),
    );
    vista::train::optim::clip_value(&mut g, 1.0);
    let v = g["a"].to_data().try_into_vec_as::<f32>().unwrap();
    assert_eq!(v, vec![-1.0, 0.5, 1.0, -0.25]);
}

/// The evaluation's action loss is a plain mean over labelled samples — the same at any batch
/// size — and `None` (printed "n/a (all masked)") when no sample has a label, never a 0.
#[test]
fn eval_action_loss_is_over_labelled_samples_and_absent_when_all_are_masked() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let src = MemSource {
        len: 8,
        device: device.clone(),
        nan_at_sample: None,
    };
    let cfg = config(dir.path());
    let model = Trainer::init_model(&cfg, &device);
    let eval = |bs: usize, masked: bool| {
        let batches = src.batches(0, 0, bs).map(move |b| {
            b.map(|mut b| {
                if masked {
                    b.action_mask = b.action_mask.zeros_like();
                }
                b
            })
        });
        vista::train::trainer::evaluate(&model, &cfg, "mem", batches, 0, 0).unwrap()
    };
    let (one, four) = (eval(1, false), eval(4, false));
    assert_eq!(
        (one.action_samples, four.action_samples),
        (4, 4),
        "odd positions are labelled"
    );
    let (a, b) = (one.action_loss.unwrap(), four.action_loss.unwrap());
    assert!(
        a > 0.0 && (a - b).abs() <= 1e-5 * a,
        "batch 1: {a}, batch 4: {b}"
    );
    let none = eval(4, true);
    assert_eq!(
        (none.action_loss, none.cos_sim, none.action_samples),
        (None, None, 0)
    );
    assert!(none.loss.is_finite() && none.distance_loss > 0.0);
}

/// A 5-row batch of the in-memory source and a dropout-free config for one-step checks; the
/// directory must outlive the config.
fn one_step_setup(dir: &std::path::Path) -> (Device, vista::data::loader::Batch, TrainConfig) {
    let device = Device::flex();
    let src = MemSource::new(6, &device);
    let batch = src.batches(0, 0, 5).next().unwrap().unwrap();
    let mut cfg = config(dir);
    cfg.model.dropout = 0.0;
    (device, batch, cfg)
}

/// Rows split over threads (data parallel within the step) give the one-thread losses and
/// gradients, up to float summation order.
#[test]
fn a_step_split_over_threads_matches_the_one_thread_step() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let (device, batch, cfg) = one_step_setup(dir.path());
    let run = |threads| {
        let mut c = cfg.clone();
        c.train.threads = threads;
        fresh(&c, &device).micro_step(&batch, 0).unwrap()
    };
    let one = run(1);
    for threads in [2, 3] {
        common::assert_same_step(&format!("{threads} threads"), &run(threads), &one);
    }
}

/// `train.shards` fixes the split: the step's losses and gradients are then bit-identical on
/// any number of threads, where one shard per thread sums in another order (so a run's weights
/// would depend on the machine's core count).
#[test]
fn a_fixed_shard_count_gives_the_same_bits_on_any_thread_count() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let (device, batch, cfg) = one_step_setup(dir.path());
    let run = |threads, shards| {
        let mut c = cfg.clone();
        c.train.threads = threads;
        c.train.shards = shards;
        fresh(&c, &device).micro_step(&batch, 0).unwrap()
    };
    let bits = |(loss, grads): &(vista::train::loss::LossOutput, vista::train::optim::GradMap)| {
        let host = |t: &Tensor<1>| t.to_data().try_into_vec_as::<f32>().unwrap();
        let mut v: Vec<u32> = host(&loss.total).iter().map(|x| x.to_bits()).collect();
        for g in grads.values() {
            v.extend(host(g).iter().map(|x| x.to_bits()));
        }
        v
    };
    let want = bits(&run(1, 3));
    for threads in [2, 3] {
        assert!(
            bits(&run(threads, 3)) == want,
            "{threads} threads, 3 shards"
        );
    }
    // The test can tell: another split rounds differently somewhere.
    assert!(bits(&run(1, 1)) != want, "1 shard gave the 3-shard bits");
}

/// `loss.turn_weight`: the step is the paper's step on the turn-weighted mask, it changes the
/// action loss, and split over threads it still gives the one-thread step (the shards' shares
/// come from the weighted mask).
#[test]
fn a_turn_weighted_step_weighs_the_mask_and_splits_over_threads() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let (device, batch, cfg) = one_step_setup(dir.path());
    let run = |threads, alpha, batch: &vista::data::loader::Batch| {
        let mut c = cfg.clone();
        c.train.threads = threads;
        c.loss.turn_weight = alpha;
        fresh(&c, &device).micro_step(batch, 0).unwrap()
    };
    let host = |t: Tensor<1>| t.to_data().try_into_vec_as::<f32>().unwrap();
    let mask = host(batch.action_mask.clone());
    let action = host(batch.action.clone().reshape([5 * 5 * 4]));
    let w = vista::train::loss::turn_weights(&mask, &action, 5, 3.0);
    assert!(
        w.iter().zip(&mask).any(|(w, m)| *m > 0.0 && *w > 1.5),
        "{w:?}"
    );
    let mut by_hand = batch.clone();
    by_hand.action_mask = Tensor::from_data(TensorData::new(w, [5]), &batch.action_mask.device());
    let weighted = run(1, 3.0, &batch);
    common::assert_same_step("weighted = mask by hand", &weighted, &run(1, 0.0, &by_hand));
    let (a, p) = (
        host(weighted.0.action.clone())[0],
        host(run(1, 0.0, &batch).0.action.clone())[0],
    );
    assert!((a - p).abs() > 1e-3 * p.abs(), "weighted {a}, plain {p}");
    common::assert_same_step("2 threads, weighted", &run(2, 3.0, &batch), &weighted);
}

/// `loss.action_norm = "l1"`: the same model's training step reports another action loss (the
/// absolute errors; by hand in `train::loss`), while evaluation reports the squared error,
/// identical under either norm, so runs compare on one figure.
#[test]
fn an_l1_step_trains_on_absolute_errors_and_evaluation_stays_squared() {
    use vista::train::loss::ActionNorm;
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let (device, batch, cfg) = one_step_setup(dir.path());
    let mut l1 = cfg.clone();
    l1.loss.action_norm = ActionNorm::L1;
    let host = |t: Tensor<1>| t.to_data().try_into_vec_as::<f32>().unwrap()[0];
    let (a2, a1) = (
        host(fresh(&cfg, &device).micro_step(&batch, 0).unwrap().0.action),
        host(fresh(&l1, &device).micro_step(&batch, 0).unwrap().0.action),
    );
    assert!(
        a1 > 0.0 && a2 > 0.0 && (a1 - a2).abs() > 1e-3 * a2,
        "L1 {a1}, L2 {a2}"
    );
    let model = Trainer::init_model(&cfg, &device);
    let src = MemSource::new(6, &device);
    let eval = |c: &TrainConfig| {
        vista::train::trainer::evaluate(&model, c, "mem", src.batches(0, 0, 3), 0, 0).unwrap()
    };
    let (e2, e1) = (eval(&cfg), eval(&l1));
    assert!(e2.action_loss.is_some_and(|a| a > 0.0), "{e2:?}");
    assert_eq!(e2, e1);
}

/// `loss.goal_weight`: the total gains β × the goal-bearing loss, only then does the goal head
/// get a gradient, and split over threads the step is still the one-thread step.
#[test]
fn a_goal_weighted_step_adds_the_bearing_loss_and_trains_the_goal_head() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let (device, batch, mut cfg) = one_step_setup(dir.path());
    cfg.model.goal_head = true;
    let run = |threads, beta| {
        let mut c = cfg.clone();
        c.train.threads = threads;
        c.loss.goal_weight = beta;
        fresh(&c, &device).micro_step(&batch, 0).unwrap()
    };
    let host = |t: &Tensor<1>| t.to_data().try_into_vec_as::<f32>().unwrap()[0];
    let (plain, weighted) = (run(1, 0.0), run(1, 2.0));
    let goal = host(&weighted.0.goal);
    assert!(goal > 1e-3, "goal-bearing loss {goal}");
    assert_eq!(
        host(&plain.0.goal),
        goal,
        "the same model predicts the same bearings"
    );
    let (t, p) = (host(&weighted.0.total), host(&plain.0.total));
    assert!(
        (t - (p + 2.0 * goal)).abs() < 1e-5 * t.abs(),
        "{t} vs {p} + 2·{goal}"
    );
    let largest = |g: &vista::train::optim::GradMap, prefix: &str| {
        g.iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .flat_map(|(_, v)| v.to_data().try_into_vec_as::<f32>().unwrap())
            .fold(0.0f32, |m, v| m.max(v.abs()))
    };
    assert!(largest(&weighted.1, "goal_head.") > 0.0);
    assert_eq!(largest(&plain.1, "goal_head."), 0.0);
    common::assert_same_step("2 threads, goal-weighted", &run(2, 2.0), &weighted);
}

/// `model.goal_mask_prob`: the masked rows' goals reach nothing (with every row masked the
/// distance loss is 0 and another goal image gives the same step), the mask token gets a
/// gradient, and split over threads the step is the one-thread step (rows are drawn by their
/// epoch position, not by shard).
#[test]
fn masked_goals_train_the_mask_token_and_split_over_threads() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let (device, batch, mut cfg) = one_step_setup(dir.path());
    // One model throughout: initialization draws from Burn's one device RNG, which tests in
    // other files (not behind this file's lock) also seed.
    cfg.model.goal_mask_prob = 0.5;
    let model = Trainer::init_model(&cfg, &device);
    let run = |cfg: &TrainConfig, threads, p, batch: &vista::data::loader::Batch| {
        let mut c = cfg.clone();
        c.train.threads = threads;
        c.model.goal_mask_prob = p;
        Trainer::new(c, model.clone(), device.clone())
            .micro_step(batch, 0)
            .unwrap()
    };
    let host = |t: &Tensor<1>| t.to_data().try_into_vec_as::<f32>().unwrap();
    let half = run(&cfg, 1, 0.5, &batch);
    let token = host(&half.1["goal_mask.weight"]);
    assert!(
        token.iter().any(|v| v.abs() > 1e-9),
        "no gradient for the mask token"
    );
    for threads in [2, 3] {
        common::assert_same_step(
            &format!("{threads} threads"),
            &run(&cfg, threads, 0.5, &batch),
            &half,
        );
    }
    // Every row masked (p close to 1 draws all 5 here): no distance term, goal-blind.
    let all = run(&cfg, 1, 0.999, &batch);
    assert_eq!(host(&all.0.distance)[0], 0.0);
    let mut other = batch.clone();
    other.goal = batch.goal.clone() * 0.5 - 0.7;
    common::assert_same_step("another goal image", &run(&cfg, 1, 0.999, &other), &all);
    // Half masked: the goal image matters again, and the distance term is there.
    assert!(host(&half.0.distance)[0] > 0.0);
    let moved = run(&cfg, 1, 0.5, &other);
    assert_ne!(host(&moved.0.total), host(&half.0.total));
    cfg.model.goal_mask_prob = 0.0;
    assert!(!fresh(&cfg, &device)
        .micro_step(&batch, 0)
        .unwrap()
        .1
        .contains_key("goal_mask.weight"));
}
