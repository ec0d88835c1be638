//! The shipped configs parse, mean what they say, and typos are rejected by name.

use vista::train::config::TrainConfig;

fn load(name: &str) -> TrainConfig {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(name);
    TrainConfig::from_file(&p).unwrap_or_else(|e| panic!("{name}: {e:#}"))
}

#[test]
fn paper_configs_are_the_paper_settings() {
    let v = load("vista.toml");
    let d = TrainConfig::default();
    assert_eq!(
        v.model, d.model,
        "vista.toml spells out the default (paper) model"
    );
    assert_eq!(v.optim, d.optim, "…and the paper's optimizer and schedule");
    assert_eq!(v.loss, d.loss);
    assert_eq!((v.train.batch_size, v.train.epochs), (192, 10));
    assert_eq!(v.train.batch_size % v.train.micro_batch_size, 0);
    let n = load("vista_no_ah.toml");
    assert!(!n.model.use_action_history);
    assert_eq!(
        n.model,
        vista::model::vista::VistaConfig {
            use_action_history: false,
            ..v.model
        }
    );
}

#[test]
fn demo_config_is_small_and_generates_its_data() {
    let c = load("demo.toml");
    assert_eq!(c.data.synth_preset.as_deref(), Some("demo"));
    assert!(c.model.d_model < 512 && c.model.image_size[0] < 192);
}

/// `text` written to a file and loaded as a config.
fn parse(text: &str) -> TrainConfig {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("ok.toml");
    std::fs::write(&p, text).unwrap();
    TrainConfig::from_file(&p).unwrap_or_else(|e| panic!("{text:?}: {e:#}"))
}

/// Loading `text` fails with an error that names `want` and the file.
fn assert_refused(text: &str, want: &str) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    std::fs::write(&p, text).unwrap();
    let err = format!("{:#}", TrainConfig::from_file(&p).unwrap_err());
    assert!(err.contains(want) && err.contains("bad.toml"), "{err}");
}

#[test]
fn unknown_fields_are_rejected_by_name() {
    for (text, field) in [
        ("[train]\nbach_size = 3\n", "bach_size"),
        ("[model]\nd_modle = 3\n", "d_modle"),
        ("[optim.adamw]\nbeta = 0.9\n", "beta"),
        ("seeed = 1\n", "seeed"),
    ] {
        assert_refused(text, field);
    }
}

#[test]
fn a_negative_or_nan_turn_weight_is_rejected_by_name() {
    for text in [
        "[loss]\nturn_weight = -1.0\n",
        "[loss]\nturn_weight = nan\n",
    ] {
        assert_refused(text, "loss.turn_weight");
    }
    assert_eq!(parse("[loss]\nturn_weight = 3.0\n").loss.turn_weight, 3.0);
}

#[test]
fn the_action_norm_is_l2_or_l1_and_anything_else_is_rejected_by_name() {
    use vista::train::loss::ActionNorm;
    // The toml error quotes the line, so the key is named; the message must also name the
    // values it takes.
    assert_refused("[loss]\naction_norm = \"l3\"\n", "`l2` or `l1`");
    assert_eq!(
        parse("[loss]\naction_norm = \"l1\"\n").loss.action_norm,
        ActionNorm::L1
    );
    assert_eq!(TrainConfig::default().loss.action_norm, ActionNorm::L2);
}

#[test]
fn a_goal_weight_needs_the_goal_head_and_is_rejected_by_name_when_bad() {
    for (text, want) in [
        (
            "[model]\ngoal_head = true\n[loss]\ngoal_weight = -1.0\n",
            "loss.goal_weight",
        ),
        (
            "[model]\ngoal_head = true\n[loss]\ngoal_weight = nan\n",
            "loss.goal_weight",
        ),
        ("[loss]\ngoal_weight = 1.0\n", "model.goal_head"),
    ] {
        assert_refused(text, want);
    }
    let c = parse("[model]\ngoal_head = true\n[loss]\ngoal_weight = 2.0\n");
    assert!(c.model.goal_head && c.loss.goal_weight == 2.0);
}

#[test]
fn a_synthetic_steering_disturbance_outside_0_to_2_is_rejected_by_name() {
    for text in [
        "[data]\nsynth_steer_noise = -0.1\n",
        "[data]\nsynth_steer_noise = 3.0\n",
        "[data]\nsynth_steer_noise = nan\n",
    ] {
        assert_refused(text, "data.synth_steer_noise");
    }
    let c = parse("[data]\nsynth_steer_noise = 0.3\n");
    assert_eq!(c.data.synth_steer_noise, Some(0.3));
}

#[test]
fn a_synthetic_field_of_view_outside_5_to_170_degrees_is_rejected_by_name() {
    for text in [
        "[data]\nsynth_hfov_deg = 180.0\n",
        "[data]\nsynth_hfov_deg = 1.0\n",
        "[data]\nsynth_hfov_deg = nan\n",
    ] {
        assert_refused(text, "data.synth_hfov_deg");
    }
    assert_eq!(
        parse("[data]\nsynth_hfov_deg = 120.0\n")
            .data
            .synth_hfov_deg,
        Some(120.0)
    );
}
