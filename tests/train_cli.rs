//! `vista-train` end to end on generated data: a short run, kill -9 at an arbitrary moment
//! leaves only loadable checkpoints and resumes, and config errors name the field.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_vista-train");

/// A tiny model on the tiny synthetic world, written into `dir`.
fn write_config(dir: &Path, extra: &str) -> std::path::PathBuf {
    let cfg = format!(
        r#"
run_name = "cli"
seed = 3
[data]
root = "{root}"
synth_preset = "tiny"
[data.loader]
image_size = [32, 32]
max_samples_per_epoch = 24
[model]
image_size = [32, 32]
d_model = 32
num_heads = 2
num_layers = 1
action_hidden = 16
head_hidden = 16
[model.encoder]
hidden_size = 32
num_hidden_layers = 1
num_attention_heads = 2
intermediate_size = 64
[train]
batch_size = 4
micro_batch_size = 2
epochs = 3
eval_max_samples = 8
out_dir = "{out}"
{extra}
"#,
        root = dir.join("data").display(),
        out = dir.join("runs").display(),
    );
    let p = dir.join("train.toml");
    std::fs::write(&p, cfg).unwrap();
    p
}

#[test]
fn short_run_trains_evaluates_and_writes_a_deployable_checkpoint() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), "");
    let out = Command::new(BIN)
        .args(["--config"])
        .arg(&cfg)
        .args(["--max-steps", "7"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("generating the synthetic world"),
        "{stdout}"
    );
    assert!(stdout.contains("step 7/7"), "{stdout}");
    assert!(stdout.contains("eval epoch 1"), "{stdout}");
    let run = dir.path().join("runs/cli");
    let latest = vista::train::checkpoint::latest(&run).unwrap();
    assert!(latest.ends_with("step-000007"));
    let device = burn::tensor::Device::flex();
    vista::model::vista::Vista::from_safetensors(&latest.join("model.safetensors"), &device)
        .unwrap();
    assert!(run.join("loss_curve.png").is_file());
    let lines = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    assert!(lines.lines().count() >= 7);
}

#[test]
fn kill_9_never_leaves_a_corrupt_checkpoint_and_the_run_resumes() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), "checkpoint_every_steps = 1\nkeep_last = 2");
    // Generate the data first so the kill lands during training.
    let gen = Command::new(BIN)
        .arg("--config")
        .arg(&cfg)
        .args(["--max-steps", "1", "--out"])
        .arg(dir.path().join("warm"))
        .output()
        .unwrap();
    assert!(
        gen.status.success(),
        "{}",
        String::from_utf8_lossy(&gen.stderr)
    );
    let run = dir.path().join("runs/cli");
    for round in 0..3 {
        let mut child = Command::new(BIN)
            .arg("--config")
            .arg(&cfg)
            .args(if round == 0 {
                vec![]
            } else {
                vec!["--resume".to_string(), run.display().to_string()]
            })
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Kill at a moment that varies with the round, after at least one commit.
        let t0 = Instant::now();
        let before = vista::train::checkpoint::latest(&run);
        while vista::train::checkpoint::latest(&run) == before
            && t0.elapsed() < Duration::from_secs(60)
        {
            std::thread::sleep(Duration::from_millis(5));
        }
        std::thread::sleep(Duration::from_millis(37 * round as u64));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        let latest = vista::train::checkpoint::latest(&run).expect("a committed checkpoint");
        let ck = vista::train::checkpoint::load(&latest).expect("latest checkpoint is complete");
        assert!(ck.state.step >= 1);
        for d in vista::train::checkpoint::list(&run) {
            vista::train::checkpoint::load(&d).expect("every committed checkpoint is complete");
        }
    }
    let out = Command::new(BIN)
        .arg("--config")
        .arg(&cfg)
        .arg("--resume")
        .arg(&run)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ck = vista::train::checkpoint::load(&run).unwrap();
    assert_eq!(ck.state.epoch, 3, "the resumed run finishes all epochs");
}

#[test]
fn config_errors_name_the_field() {
    let _rng = crate::common::burn_rng();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), "bach_size = 8");
    let out = Command::new(BIN)
        .arg("--config")
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bach_size") && err.contains("train.toml"),
        "{err}"
    );
    // A second run into the same folder without --resume is refused, not overwritten.
}
