//! Checkpoints as directories committed atomically, so weights and resume state never disagree
//! and a crash (even `kill -9`) leaves only complete checkpoints behind.
//!
//! Layout under the run folder:
//! ```text
//! checkpoints/<run>/
//!   step-000120/            one committed checkpoint (`step-000120-r1`: the same step committed
//!                           again, e.g. a periodic save and then the epoch-end save)
//!     model.safetensors     weights in PyTorch layout; metadata: model + training config, crop
//!     optimizer.safetensors AdamW moments by parameter name
//!     state.json            step, epoch, data cursor, best metric, …
//!   latest                  the name of the newest committed checkpoint
//!   best                    the name of the best one (lowest validation loss), kept by pruning
//!   .tmp-…                  an interrupted write or removal; ignored, removed on the next commit
//! ```
//! Commit = write everything under `.tmp-<name>`, fsync the files and the folder, rename it to
//! an unused `<name>`, fsync the run folder, atomically replace `latest` (temp file + rename),
//! and only then retire superseded and pruned folders (renamed to `.tmp-retired-…` first).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::model::weights::{
    parse_safetensors, to_safetensors_bytes, write_atomic, Metadata, Precision, TensorMap,
};

pub const MODEL_FILE: &str = "model.safetensors";
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
pub const STATE_FILE: &str = "state.json";

/// Metadata key of the training config in a checkpoint's `model.safetensors` (the model config
/// is under [`crate::model::vista::META_MODEL_CONFIG`]).
pub const META_TRAIN_CONFIG: &str = "vista.train_config";

/// Everything besides tensors that resuming needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimizer steps completed.
    pub step: u64,
    pub epoch: u64,
    /// Samples of the current epoch already consumed (the epoch order is a function of
    /// (seed, epoch), so this cursor is the whole data-order state).
    pub epoch_cursor: u64,
    pub seed: u64,
    pub best_val_loss: Option<f64>,
    pub val_loss: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint I/O at {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("checkpoint {path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn fsync_dir(dir: &Path) -> Result<(), CheckpointError> {
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io(dir))
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    use std::io::Write;
    let mut f = std::fs::File::create(path).map_err(io(path))?;
    f.write_all(bytes).map_err(io(path))?;
    f.sync_all().map_err(io(path))
}

/// What one checkpoint holds.
pub struct Checkpoint {
    pub model: TensorMap,
    pub model_meta: Metadata,
    pub optimizer: TensorMap,
    pub state: TrainState,
}

/// Commits `ckpt` as `<run_dir>/step-<step>` and points `latest` at it. Keeps the newest
/// `keep_last` checkpoints and the one named in `best`.
pub fn commit(
    run_dir: &Path,
    ckpt: &Checkpoint,
    keep_last: usize,
) -> Result<PathBuf, CheckpointError> {
    commit_until(run_dir, ckpt, keep_last, Stage::Done)
}

/// Where a commit stops: `Done` in production; the others simulate a crash (tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Stage {
    /// After the new folder is in place, before `latest` moves.
    Renamed,
    /// After `latest` (and `best`) moved, before the superseded folder is removed.
    Pointed,
    Done,
}

/// A re-commit of a step already on disk (a periodic save, then the epoch-end save of the same
/// step) gets a fresh name, `step-<step>-r<n>`: the old folder stays intact until `latest`
/// points at the new one, so a crash at any moment leaves `latest` naming a complete checkpoint.
fn commit_until(
    run_dir: &Path,
    ckpt: &Checkpoint,
    keep_last: usize,
    stop: Stage,
) -> Result<PathBuf, CheckpointError> {
    std::fs::create_dir_all(run_dir).map_err(io(run_dir))?;
    let base = step_name(ckpt.state.step);
    let tmp = run_dir.join(format!(".tmp-{base}-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    let model_bytes = to_safetensors_bytes(&ckpt.model, &ckpt.model_meta, Precision::F32);
    write_synced(&tmp.join(MODEL_FILE), &model_bytes)?;
    let opt_bytes = to_safetensors_bytes(&ckpt.optimizer, &Metadata::new(), Precision::F32);
    write_synced(&tmp.join(OPTIMIZER_FILE), &opt_bytes)?;
    let state = serde_json::to_vec_pretty(&ckpt.state).expect("state serializes");
    write_synced(&tmp.join(STATE_FILE), &state)?;
    fsync_dir(&tmp)?;
    // Earlier commits of this step (any revision), superseded once `latest` moves.
    let superseded: Vec<PathBuf> = list(run_dir)
        .into_iter()
        .filter(|p| file_name(p).is_some_and(|n| step_of(&n) == Some(ckpt.state.step)))
        .collect();
    let name = (0..)
        .map(|r| match r {
            0 => base.clone(),
            r => format!("{base}-r{r}"),
        })
        .find(|n| !run_dir.join(n).exists())
        .expect("a free name");
    let dst = run_dir.join(&name);
    std::fs::rename(&tmp, &dst).map_err(io(&dst))?;
    fsync_dir(run_dir)?;
    if stop == Stage::Renamed {
        return Ok(dst);
    }
    write_atomic(&run_dir.join("latest"), name.as_bytes()).map_err(io(run_dir))?;
    let best = pointer(run_dir, "best");
    if superseded.iter().any(|p| file_name(p) == best) {
        write_atomic(&run_dir.join("best"), name.as_bytes()).map_err(io(run_dir))?;
    }
    if stop == Stage::Pointed {
        return Ok(dst);
    }
    for old in &superseded {
        retire(run_dir, old)?;
    }
    prune(run_dir, keep_last)?;
    Ok(dst)
}

/// Removes a committed folder without ever exposing it half-deleted under its `step-*` name:
/// it is first renamed (atomically) to a `.tmp-` name, which listing ignores and the next
/// commit cleans up if a crash interrupts the removal.
fn retire(run_dir: &Path, dir: &Path) -> Result<(), CheckpointError> {
    let name = file_name(dir).unwrap_or_default();
    let gone = run_dir.join(format!(".tmp-retired-{name}-{}", std::process::id()));
    std::fs::rename(dir, &gone).map_err(io(dir))?;
    std::fs::remove_dir_all(&gone).map_err(io(&gone))
}

fn step_name(step: u64) -> String {
    format!("step-{step:06}")
}

fn file_name(p: &Path) -> Option<String> {
    p.file_name().and_then(|n| n.to_str()).map(str::to_string)
}

/// The step of a checkpoint folder name: `step-000120` or a re-commit `step-000120-r1`.
pub fn step_of(name: &str) -> Option<u64> {
    let rest = name.strip_prefix("step-")?;
    let digits = rest.split_once("-r").map_or(rest, |(d, _)| d);
    digits.parse().ok()
}

/// Marks a committed checkpoint as the best one (kept by pruning).
pub fn mark_best(run_dir: &Path, ckpt_dir: &Path) -> Result<(), CheckpointError> {
    let name = file_name(ckpt_dir).unwrap_or_default();
    write_atomic(&run_dir.join("best"), name.as_bytes()).map_err(io(run_dir))
}

fn pointer(run_dir: &Path, file: &str) -> Option<String> {
    std::fs::read_to_string(run_dir.join(file))
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
}

/// Committed checkpoints, oldest first (temp folders excluded).
pub fn list(run_dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(run_dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| step_of(n).is_some())
        })
        .collect();
    v.sort_by_key(|p| {
        let n = file_name(p).unwrap_or_default();
        let rev = n.split_once("-r").and_then(|(_, r)| r.parse::<u64>().ok());
        (step_of(&n), rev.unwrap_or(0))
    });
    v
}

fn prune(run_dir: &Path, keep_last: usize) -> Result<(), CheckpointError> {
    let best = pointer(run_dir, "best");
    let latest = pointer(run_dir, "latest");
    let all = list(run_dir);
    let n = all.len();
    for (i, dir) in all.iter().enumerate() {
        let name = dir.file_name().and_then(|n| n.to_str()).map(str::to_string);
        let keep = i + keep_last.max(1) >= n || name == best || name == latest;
        if !keep {
            retire(run_dir, dir)?;
        }
    }
    // Interrupted writes of earlier processes.
    for e in std::fs::read_dir(run_dir).map_err(io(run_dir))?.flatten() {
        let p = e.path();
        if p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with(".tmp-"))
            && !p
                .to_string_lossy()
                .ends_with(&format!("-{}", std::process::id()))
        {
            let _ = std::fs::remove_dir_all(&p);
        }
    }
    Ok(())
}

/// The checkpoint `latest` points to, if any.
pub fn latest(run_dir: &Path) -> Option<PathBuf> {
    pointer(run_dir, "latest")
        .map(|n| run_dir.join(n))
        .filter(|p| p.is_dir())
}

/// Loads a committed checkpoint folder (or, given a run folder, its `latest`).
pub fn load(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let dir = if path.join(STATE_FILE).is_file() {
        path.to_path_buf()
    } else {
        latest(path).ok_or_else(|| CheckpointError::Invalid {
            path: path.to_path_buf(),
            message: "neither a checkpoint (no state.json) nor a run folder with `latest`".into(),
        })?
    };
    let invalid = |p: &Path, message: String| CheckpointError::Invalid {
        path: p.to_path_buf(),
        message,
    };
    let read = |f: &str| {
        let p = dir.join(f);
        std::fs::read(&p).map_err(io(&p)).map(|b| (p, b))
    };
    let (p, b) = read(MODEL_FILE)?;
    let (model, model_meta) = parse_safetensors(&b, &p).map_err(|e| invalid(&p, e.to_string()))?;
    let (p, b) = read(OPTIMIZER_FILE)?;
    let (optimizer, _) = parse_safetensors(&b, &p).map_err(|e| invalid(&p, e.to_string()))?;
    let (p, b) = read(STATE_FILE)?;
    let state = serde_json::from_slice(&b).map_err(|e| invalid(&p, e.to_string()))?;
    Ok(Checkpoint {
        model,
        model_meta,
        optimizer,
        state,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights::HostTensor;

    fn ckpt(step: u64) -> Checkpoint {
        let mut model = TensorMap::new();
        model.insert("w".into(), HostTensor::new(vec![2], vec![step as f32, 1.0]));
        Checkpoint {
            model,
            model_meta: Metadata::from([("k".to_string(), "v".to_string())]),
            optimizer: TensorMap::new(),
            state: TrainState {
                step,
                epoch: 0,
                epoch_cursor: step * 4,
                seed: 7,
                best_val_loss: None,
                val_loss: None,
            },
        }
    }

    #[test]
    fn commit_keeps_last_n_and_best_and_ignores_torn_writes() {
        let run = tempfile::tempdir().unwrap();
        let r = run.path();
        let first = commit(r, &ckpt(1), 2).unwrap();
        mark_best(r, &first).unwrap();
        for s in 2..=5 {
            commit(r, &ckpt(s), 2).unwrap();
        }
        let names: Vec<String> = list(r)
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["step-000001", "step-000004", "step-000005"]);
        // A torn write (a crash mid-commit) is never what `latest` or `load` sees.
        let torn = r.join(".tmp-step-000006-999999");
        std::fs::create_dir_all(&torn).unwrap();
        std::fs::write(torn.join(MODEL_FILE), b"half").unwrap();
        let c = load(r).unwrap();
        assert_eq!(c.state.step, 5);
        assert_eq!(c.model["w"].data, vec![5.0, 1.0]);
        assert_eq!(c.model_meta["k"], "v");
        // …and the next commit cleans it up.
        commit(r, &ckpt(6), 2).unwrap();
        assert!(!torn.exists());
    }

    /// A crash at any point of re-committing a step leaves `latest` on a complete checkpoint
    /// (the old code removed the folder, then renamed: `latest` dangled in between).
    #[test]
    fn recommitting_a_step_is_atomic_at_every_crash_point() {
        for stop in [Stage::Renamed, Stage::Pointed, Stage::Done] {
            let run = tempfile::tempdir().unwrap();
            let r = run.path();
            let first = commit(r, &ckpt(4), 3).unwrap();
            mark_best(r, &first).unwrap();
            let mut again = ckpt(4);
            again.state.epoch = 1;
            commit_until(r, &again, 3, stop).unwrap();
            let c = load(r).unwrap_or_else(|e| panic!("after a crash at {stop:?}: {e}"));
            assert_eq!(c.state.step, 4);
            let want_epoch = if stop == Stage::Renamed { 0 } else { 1 };
            assert_eq!(c.state.epoch, want_epoch, "{stop:?}");
            let best = pointer(r, "best").unwrap();
            assert!(
                r.join(&best).join(STATE_FILE).is_file(),
                "{stop:?}: best {best}"
            );
            if stop == Stage::Done {
                assert_eq!(list(r).len(), 1, "the superseded folder is removed");
                assert_eq!(step_of(&best), Some(4));
                // A later commit still sorts after the revision.
                commit(r, &ckpt(5), 3).unwrap();
                assert_eq!(latest(r).unwrap(), r.join("step-000005"));
            }
        }
    }

    #[test]
    fn step_names_parse() {
        assert_eq!(step_of("step-000120"), Some(120));
        assert_eq!(step_of("step-000120-r2"), Some(120));
        assert_eq!(step_of("latest"), None);
        assert_eq!(step_of("step-x"), None);
    }

    #[test]
    fn corrupt_checkpoint_is_a_named_error() {
        let run = tempfile::tempdir().unwrap();
        let dir = commit(run.path(), &ckpt(3), 1).unwrap();
        std::fs::write(dir.join(MODEL_FILE), b"garbage").unwrap();
        let err = load(&dir).err().unwrap().to_string();
        assert!(err.contains("model.safetensors"), "{err}");
        let err = load(&run.path().join("nothing-here"))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("nothing-here"), "{err}");
    }
}
