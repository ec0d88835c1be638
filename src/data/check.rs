//! `vista-data check`: every bad trajectory folder with its reasons (near-stationary and
//! too-short ones included: they give no samples), split files that name folders that do not
//! exist or put one trajectory in both train and test, and the trajectories that move
//! backward (not a defect: sampling cuts them there when `cut_backwards` is on), and a
//! warning when the measured step does not fit the configured rate.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use super::config::{DataConfig, DatasetConfig, SampleConfig};
use super::sample::{stationary_problem, too_short_problem};
use super::split::{self, Split};
use super::stats::spacing_warning;
use super::trajectory::{self, Problem};
use crate::geometry::distance;

#[derive(Debug, Clone, Copy, Default)]
pub struct CheckOptions {
    /// Decode every image fully instead of reading its header (slower, finds truncated files).
    pub decode_images: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrajCheck {
    pub name: String,
    /// Pose count when the poses could be read.
    pub frames: Option<usize>,
    /// Backward steps (frames whose step from the previous one goes backward).
    pub backward_steps: usize,
    /// Sum of the distances between consecutive frames (m) and their count, for the dataset's
    /// mean step at spacing 1.
    pub step_sum_m: f64,
    pub steps: usize,
    pub problems: Vec<Problem>,
}

#[derive(Debug, Clone, Serialize)]
pub struct DatasetCheck {
    pub dataset: String,
    pub folder: PathBuf,
    /// Trajectory folders found (sub-folders of the data folder).
    pub trajectories: usize,
    pub ok: usize,
    pub frames_ok: usize,
    pub bad: Vec<TrajCheck>,
    /// Usable trajectories that move backward somewhere: (name, backward steps).
    pub backward: Vec<(String, usize)>,
    /// Folder-level and split-file problems, one line each.
    pub errors: Vec<String>,
    /// Not defects, but likely mistakes: the measured step does not fit the configured rate
    /// ([`super::stats::spacing_warning`]).
    pub warnings: Vec<String>,
}

impl DatasetCheck {
    pub fn is_clean(&self) -> bool {
        self.bad.is_empty() && self.errors.is_empty()
    }
}

/// Check one trajectory folder completely (poses, names, counts, images, length).
pub fn check_trajectory(
    dir: &Path,
    ds: &DatasetConfig,
    cfg: &SampleConfig,
    opts: CheckOptions,
) -> TrajCheck {
    let (traj, mut problems) = trajectory::inspect(dir);
    if let Some(t) = &traj {
        problems.extend(trajectory::check_images(t, opts.decode_images));
        problems.extend(too_short_problem(t, cfg, ds));
        problems.extend(stationary_problem(t, cfg, ds));
    }
    TrajCheck {
        name: dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        backward_steps: traj.as_ref().map_or(0, |t| t.backward_steps().len()),
        step_sum_m: traj.as_ref().map_or(0.0, |t| {
            t.positions.windows(2).map(|w| distance(w[0], w[1])).sum()
        }),
        steps: traj.as_ref().map_or(0, |t| t.len().saturating_sub(1)),
        frames: traj.map(|t| t.len()),
        problems,
    }
}

pub fn check_dataset(
    root: &Path,
    name: &str,
    ds: &DatasetConfig,
    cfg: &SampleConfig,
    opts: CheckOptions,
) -> DatasetCheck {
    let folder = root.join(&ds.data_folder);
    let mut out = DatasetCheck {
        dataset: name.to_owned(),
        folder: folder.clone(),
        trajectories: 0,
        ok: 0,
        frames_ok: 0,
        bad: Vec::new(),
        backward: Vec::new(),
        errors: Vec::new(),
        warnings: Vec::new(),
    };
    let mut dirs: Vec<PathBuf> = match std::fs::read_dir(&folder) {
        Ok(rd) => rd
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect(),
        Err(e) => {
            out.errors.push(format!(
                "{}: cannot list data folder: {e}",
                folder.display()
            ));
            return out;
        }
    };
    dirs.sort();
    out.trajectories = dirs.len();
    let results: Vec<TrajCheck> = dirs
        .par_iter()
        .map(|d| check_trajectory(d, ds, cfg, opts))
        .collect();
    // Over every trajectory whose poses load: a copy at the wrong rate makes many of them
    // too short, and the warning says why.
    let sum: f64 = results.iter().map(|r| r.step_sum_m).sum();
    let steps: usize = results.iter().map(|r| r.steps).sum();
    for r in results {
        if r.problems.is_empty() {
            out.ok += 1;
            out.frames_ok += r.frames.unwrap_or(0);
            if r.backward_steps > 0 {
                out.backward.push((r.name.clone(), r.backward_steps));
            }
        } else {
            out.bad.push(r);
        }
    }
    out.warnings
        .extend(spacing_warning(ds, (steps > 0).then(|| sum / steps as f64)));
    let existing: BTreeSet<String> = dirs
        .iter()
        .filter_map(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    let mut seen: Vec<(Split, BTreeSet<String>)> = Vec::new();
    for s in [Split::Train, Split::Test] {
        let path = split::split_file(root, ds, s).expect("train/test have files");
        if !path.exists() {
            continue; // no splits yet is not an error; `split` makes them
        }
        match split::read_names(&path) {
            Ok(names) => {
                let missing: Vec<&String> =
                    names.iter().filter(|n| !existing.contains(*n)).collect();
                if !missing.is_empty() {
                    let shown: Vec<&str> = missing.iter().take(5).map(|s| s.as_str()).collect();
                    out.errors.push(format!(
                        "{}: {} listed trajectories have no folder: {}{}",
                        path.display(),
                        missing.len(),
                        shown.join(", "),
                        if missing.len() > 5 { ", …" } else { "" }
                    ));
                }
                seen.push((s, names.into_iter().collect()));
            }
            Err(e) => out.errors.push(e.to_string()),
        }
    }
    if let [(_, train), (_, test)] = seen.as_slice() {
        let both: Vec<&String> = train.intersection(test).collect();
        if !both.is_empty() {
            out.errors.push(format!(
                "{}: {} trajectories are in both train and test (first: {})",
                root.join(&ds.split_folder).display(),
                both.len(),
                both[0]
            ));
        }
    }
    out
}

pub fn check_all(
    root: &Path,
    data: &DataConfig,
    cfg: &SampleConfig,
    opts: CheckOptions,
) -> Vec<DatasetCheck> {
    data.datasets
        .iter()
        .map(|(name, ds)| check_dataset(root, name, ds, cfg, opts))
        .collect()
}
