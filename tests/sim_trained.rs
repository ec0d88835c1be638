//! The committed sim checkpoints (`checkpoints/sim/`, trained by `configs/sim_*.toml`) drive a
//! closed-loop trial in the test suite. They pin what training reached (README, "Closed-loop
//! benchmark"): VISTA w/o AH follows the hallway of evaluation world 0 through its turn to the
//! goal (PTN 100 % in trial 1); an untrained model of the same size does not get past its first
//! metres; and VISTA (step-length history) takes the sharp turn of evaluation world 1 to the
//! goal, also with its decoder in int8.

use burn::tensor::Device;
use vista::eval::closed_loop::metrics::Outcome;
use vista::eval::closed_loop::{build_map, run_trial, Cell, TrialOptions, TrialResult};
use vista::eval::load_checkpoint;
use vista::model::vista::Vista;
use vista::nav::{Navigator, VistaPredictor};
use vista::sim::{Scenario, ScenarioKind};

fn checkpoint(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(format!("checkpoints/sim/{name}.safetensors"))
}

/// Trial 1 of cell A on the evaluation world `sharp_turn` of `seed`, as `vista-sim` runs it.
fn trial_on(
    seed: u64,
    model: Vista,
    cfg: &vista::model::vista::VistaConfig,
    opts: &TrialOptions,
) -> TrialResult {
    let dir = tempfile::tempdir().unwrap();
    let scenario = Scenario::new(ScenarioKind::SharpTurn, seed).unwrap();
    let map = build_map(&scenario, &opts.camera, dir.path(), 0.5, 90).unwrap();
    let images = map.topomap().unwrap().load_images(&opts.frames).unwrap();
    let mut p = VistaPredictor::new(model, cfg, images, Device::flex())
        .unwrap()
        .with_int8(opts.int8);
    p.precompute_map().unwrap();
    let cell = Cell::new("A", 0.4, 4.0);
    let mut nav = Navigator::new(p, cell.nav_config(&opts.nav)).unwrap();
    run_trial(&mut nav, &scenario, &map, &cell, 1, opts).unwrap()
}

#[test]
fn the_trained_model_takes_the_hallway_to_the_goal_and_an_untrained_one_does_not() {
    let _rng = crate::common::burn_rng();
    let device = Device::flex();
    let (model, cfg, frames) = load_checkpoint(&checkpoint("sim_no_ah"), &device).unwrap();
    let opts = TrialOptions {
        frames,
        ..TrialOptions::default()
    };
    let r = trial_on(0, model, &cfg, &opts);
    let ptn = r.metrics.ptn[0].percent;
    eprintln!(
        "trained: {:?}, {:.1} m driven, {:.1} m along the route, PTN {ptn:.2}",
        r.metrics.outcome, r.metrics.path_length_m, r.metrics.progress_m
    );
    assert_eq!(
        r.metrics.outcome,
        Outcome::Success,
        "trained, PTN {ptn:.0} %"
    );
    assert!(ptn >= 55.0, "trained PTN (2 m) {ptn:.0} %");
    assert!(
        r.metrics.progress_m > 4.0,
        "progress {:.1} m",
        r.metrics.progress_m
    );

    let untrained = cfg.init(&device);
    let r = trial_on(0, untrained, &cfg, &opts);
    let ptn = r.metrics.ptn[0].percent;
    eprintln!(
        "untrained: {:?}, {:.1} m driven, {:.1} m along the route, PTN {ptn:.2}",
        r.metrics.outcome, r.metrics.path_length_m, r.metrics.progress_m
    );
    assert!(ptn < 50.0, "untrained PTN (2 m) {ptn:.0} %");
    assert!(
        r.metrics.progress_m < 2.5,
        "untrained progress {:.1} m",
        r.metrics.progress_m
    );
}

/// The committed sim VISTA's trial on sharp_turn seed 1 (README: 20 of 20 in cell A) ends in
/// success, with the f32 or the int8 decoder.
fn sim_vista_takes_the_sharp_turn(int8: bool) {
    let device = Device::flex();
    let (model, cfg, frames) = load_checkpoint(&checkpoint("sim_vista"), &device).unwrap();
    assert!(cfg.use_action_history);
    let opts = TrialOptions {
        frames,
        int8,
        ..TrialOptions::default()
    };
    let r = trial_on(1, model, &cfg, &opts);
    assert_eq!(
        r.metrics.outcome,
        Outcome::Success,
        "int8 {int8}: {:.1} m driven, {:.1} m along the route, goal error {:?}",
        r.metrics.path_length_m,
        r.metrics.progress_m,
        r.metrics.goal_error_m
    );
}

#[test]
fn the_trained_vista_takes_the_sharp_turn_to_the_goal() {
    let _rng = crate::common::burn_rng();
    sim_vista_takes_the_sharp_turn(false);
}

#[test]
fn the_trained_vista_takes_the_sharp_turn_with_an_int8_decoder() {
    let _rng = crate::common::burn_rng();
    sim_vista_takes_the_sharp_turn(true);
}

/// The two sim configs differ only in the history, and each committed checkpoint was trained
/// by its config: the TOML recorded in the file differs from it only in the run's name and its
/// thread count (which `train.shards` keeps from changing the weights).
#[test]
fn the_committed_checkpoints_were_trained_by_the_sim_configs() {
    use vista::train::config::{diff_fields, TrainConfig};
    let config = |name: &str| {
        let p =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("configs/{name}.toml"));
        TrainConfig::from_file(&p).unwrap()
    };
    let fields = |a: &TrainConfig, b: &TrainConfig| -> Vec<String> {
        diff_fields(a, b, "").into_iter().map(|d| d.field).collect()
    };
    let (vista, no_ah) = (config("sim_vista"), config("sim_no_ah"));
    assert_eq!(
        fields(&vista, &no_ah),
        ["model.use_action_history", "run_name"]
    );
    assert!(vista.model.pixel_scan && vista.model.dropout > 0.0);
    assert_eq!(vista.data.synth_steer_noise, Some(1.0));

    for (name, cfg) in [("sim_vista", &vista), ("sim_no_ah", &no_ah)] {
        let (_, model_cfg, meta) =
            Vista::from_safetensors_with_meta(&checkpoint(name), &Device::flex()).unwrap();
        assert_eq!(model_cfg, cfg.model, "{name}: the model config");
        let recorded: TrainConfig =
            toml::from_str(&meta[vista::train::checkpoint::META_TRAIN_CONFIG]).unwrap();
        let diff = fields(cfg, &recorded);
        assert!(
            diff.iter()
                .all(|f| ["run_name", "train.threads"].contains(&f.as_str())),
            "{name}: {diff:?}"
        );
        assert!(diff.contains(&"run_name".to_string()));
    }
}
