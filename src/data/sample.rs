//! VISTA's training samples: which frames, which labels, normalized by which step size φ.
//!
//! For current frame t, spacing s (frames between consecutive observations/waypoints) and goal
//! offset g (in steps of s), with context k and horizon ℓ:
//! - observation frames t−(k−1)s … t, oldest first;
//! - waypoints: poses at t+s … t+ℓs in the robot frame at t, `[x/φ, y/φ, cos Δyaw, sin Δyaw]`;
//! - action history (paper §4, H_t = {a_{t−k+1} … a_{t−1}}): the k−1 displacements between
//!   consecutive observation frames, each in the frame of its start, same four numbers; oldest
//!   first, so `history[j]` goes from `obs_frames[j]` to `obs_frames[j+1]`;
//! - goal frame t+g·s; distance label ‖p_t − p_goal‖/φ; action mask when
//!   min_action_goal < g < max_action_goal and the distance is not 0 (the authors' rule).
//!
//! Frames past either end are clamped (end padding repeats the last pose, start padding the
//! first), so any (t, s, g) has defined labels. The index only offers samples that need no
//! padding and never span a backward step: within each forward run [a, b) of a trajectory
//! (the whole trajectory when `cut_backwards` is off), current frames
//! a + (k−1)·s_max ≤ t < b − end_slack − ℓ·s_max (end_slack at the trajectory's own end only),
//! goals < b. With `start_padding` the run that begins the trajectory starts at t = 0 instead:
//! its first samples see the robot's start as a deployed robot does after warm-up. The range
//! is fixed by the dataset's largest spacing s_max, as ViNT does, so that s can be drawn
//! uniformly over all spacings at every t: a per-t range would offer only small spacings near
//! the ends and skew the spacing distribution toward them.

use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::config::{BadTrajectoryPolicy, DataConfig, DatasetConfig, SampleConfig, StepSizeMode};
use super::split::{self, Split};
use super::trajectory::{self, Problem, ProblemKind, Trajectory};
use crate::geometry::{distance, to_local};
use crate::rng::SplitMix64;

/// One training sample: frame indices, image paths and labels. No tensors.
/// Field order is the JSON order of `vista-data sample --json`; keep it stable.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sample {
    pub dataset: String,
    pub traj: String,
    pub time: usize,
    pub spacing: usize,
    /// Effective control rate: processed rate / s.
    pub rate_hz: f64,
    pub goal_offset: usize,
    pub goal_frame: usize,
    pub obs_frames: Vec<usize>,
    /// ℓ × [x/φ, y/φ, cos Δyaw, sin Δyaw] in the robot frame at t.
    pub waypoints: Vec<[f32; 4]>,
    /// (k−1) × [dx/φ, dy/φ, cos Δyaw, sin Δyaw], oldest first.
    pub history: Vec<[f32; 4]>,
    /// Goal position in the robot frame at t, /φ.
    pub goal_position: [f32; 2],
    /// ‖p_t − p_goal‖/φ (the paper's normalized metric distance).
    pub distance: f32,
    pub action_mask: bool,
    /// Step size φ in metres, after the stopped-robot guard.
    pub phi: f64,
    /// True when the raw φ was below `min_step_size` and was raised to it.
    pub phi_guarded: bool,
    /// True when some frame fell outside the trajectory and was clamped to its ends.
    pub padded: bool,
    pub obs_images: Vec<PathBuf>,
    pub goal_image: PathBuf,
}

impl Sample {
    /// The horizontally mirrored sample (for flip augmentation, with mirrored images): y and
    /// every heading change change sign.
    pub fn mirrored(&self) -> Sample {
        let flip = |v: &[f32; 4]| [v[0], -v[1], v[2], -v[3]];
        Sample {
            waypoints: self.waypoints.iter().map(flip).collect(),
            history: self.history.iter().map(flip).collect(),
            goal_position: [self.goal_position[0], -self.goal_position[1]],
            ..self.clone()
        }
    }
}

/// The labels alone, from poses; what [`Sample`] wraps with names and paths.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    pub obs_frames: Vec<usize>,
    pub goal_frame: usize,
    pub waypoints: Vec<[f32; 4]>,
    pub history: Vec<[f32; 4]>,
    pub goal_position: [f32; 2],
    pub distance: f32,
    pub action_mask: bool,
    pub padded: bool,
}

/// Mean distance between frames `s` apart over the whole trajectory, all start frames
/// (the paper's per-trajectory step size); 0 when the trajectory is shorter than s+1 frames.
pub fn trajectory_step_size(positions: &[[f64; 2]], s: usize) -> f64 {
    if s == 0 || positions.len() <= s {
        return 0.0;
    }
    let n = positions.len() - s;
    (0..n)
        .map(|i| distance(positions[i], positions[i + s]))
        .sum::<f64>()
        / n as f64
}

/// Mean spacing of the sample's own ℓ waypoints, starting from p_t (MetricNet's step size).
pub fn waypoint_step_size(positions: &[[f64; 2]], t: usize, s: usize, horizon: usize) -> f64 {
    let f = |i: usize| clamp_frame(positions.len(), (t + i * s) as isize).0;
    (1..=horizon)
        .map(|i| distance(positions[f(i - 1)], positions[f(i)]))
        .sum::<f64>()
        / horizon as f64
}

/// φ before the guard, by mode. `traj_phi` is [`trajectory_step_size`] for this s.
pub fn raw_step_size(
    mode: StepSizeMode,
    positions: &[[f64; 2]],
    t: usize,
    s: usize,
    horizon: usize,
    traj_phi: f64,
    metric_waypoint_spacing: f64,
) -> f64 {
    match mode {
        StepSizeMode::Trajectory => traj_phi,
        StepSizeMode::Waypoints => waypoint_step_size(positions, t, s, horizon),
        StepSizeMode::DatasetConstant => metric_waypoint_spacing * s as f64,
    }
}

/// The stopped-robot guard: φ = max(raw, min_step_size); the flag says whether it acted.
pub fn guard_step_size(raw: f64, min_step_size: f64) -> (f64, bool) {
    if raw < min_step_size || !raw.is_finite() {
        (min_step_size, true)
    } else {
        (raw, false)
    }
}

fn clamp_frame(len: usize, i: isize) -> (usize, bool) {
    let last = len as isize - 1;
    let c = i.clamp(0, last);
    (c as usize, c != i)
}

/// Labels for (t, s, g) given φ (metres). `positions`/`yaws` must be non-empty and equally long;
/// `t` must be a frame of the trajectory.
pub fn labels(
    positions: &[[f64; 2]],
    yaws: &[f64],
    t: usize,
    s: usize,
    g: usize,
    phi: f64,
    cfg: &SampleConfig,
) -> Labels {
    let n = positions.len();
    let mut padded = false;
    let mut frame = |i: isize| {
        let (f, p) = clamp_frame(n, i);
        padded |= p;
        f
    };
    let (t_i, s_i) = (t as isize, s as isize);
    let k = cfg.context as isize;
    let obs_frames: Vec<usize> = (0..k).map(|j| frame(t_i - (k - 1 - j) * s_i)).collect();
    let way_frames: Vec<usize> = (1..=cfg.horizon as isize)
        .map(|i| frame(t_i + i * s_i))
        .collect();
    let goal_frame = frame(t_i + g as isize * s_i);

    let inv = 1.0 / phi;
    let step = |from: usize, to: usize| -> [f32; 4] {
        let d = to_local(positions[from], yaws[from], positions[to]);
        let dyaw = yaws[to] - yaws[from];
        [
            (d[0] * inv) as f32,
            (d[1] * inv) as f32,
            dyaw.cos() as f32,
            dyaw.sin() as f32,
        ]
    };
    let waypoints = way_frames.iter().map(|&f| step(t, f)).collect();
    let history = obs_frames.windows(2).map(|w| step(w[0], w[1])).collect();
    let (goal_position, goal_distance) = goal_labels(positions, yaws, t, goal_frame, inv);
    Labels {
        obs_frames,
        goal_frame,
        waypoints,
        history,
        goal_position,
        distance: goal_distance,
        action_mask: cfg.action_mask(g, distance(positions[t], positions[goal_frame])),
        padded,
    }
}

/// The goal frame's position in frame t's pose and its distance, both × `inv` = 1/φ.
fn goal_labels(
    positions: &[[f64; 2]],
    yaws: &[f64],
    t: usize,
    goal: usize,
    inv: f64,
) -> ([f32; 2], f32) {
    let gl = to_local(positions[t], yaws[t], positions[goal]);
    (
        [(gl[0] * inv) as f32, (gl[1] * inv) as f32],
        (distance(positions[t], positions[goal]) * inv) as f32,
    )
}

/// A run of frames with no backward step, with its per-spacing step sizes precomputed.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    pub frames: Range<usize>,
    /// `trajectory_step_size` over the run for s = 1 ..= the dataset's largest spacing
    /// (index s−1): the paper's per-trajectory φ, a run being a trajectory as the authors cut it.
    pub step_sizes: Vec<f64>,
}

/// A trajectory in the index with its forward runs (one run, the whole trajectory, when
/// `cut_backwards` is off).
#[derive(Debug, Clone)]
pub struct IndexedTraj {
    pub dataset: usize,
    pub traj: Trajectory,
    pub runs: Vec<Run>,
}

impl IndexedTraj {
    /// The run holding frame `t`.
    pub fn run_of(&self, t: usize) -> Option<&Run> {
        self.runs.iter().find(|r| r.frames.contains(&t))
    }
}

/// A current frame; every spacing 1 ..= max_spacing fits there, goals run to `end`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Anchor {
    pub traj: u32,
    pub time: u32,
    /// The dataset's largest spacing.
    pub max_spacing: u16,
    /// End (exclusive) of the anchor's forward run: goals lie before it.
    pub end: u32,
}

/// A fully specified sample: trajectory (index into the index's list), t, s, g, and for a
/// mined negative the (trajectory, frame) its goal image comes from instead.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct SampleKey {
    pub traj: usize,
    pub time: usize,
    pub spacing: usize,
    pub goal_offset: usize,
    pub negative: Option<(usize, usize)>,
    /// The goal lies `goal_offset` steps behind t ([`SampleConfig::backward_goal_prob`]).
    pub backward: bool,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    #[error("no dataset '{0}' in the index")]
    UnknownDataset(String),
    #[error("no trajectory '{traj}' in dataset '{dataset}'")]
    UnknownTrajectory { dataset: String, traj: String },
    #[error("{what} = {value} is out of range for {dataset}/{traj}: {why}")]
    OutOfRange {
        dataset: String,
        traj: String,
        what: &'static str,
        value: usize,
        why: String,
    },
}

/// Every (trajectory, current frame) that admits at least one spacing, with the draws of s and g
/// that make an epoch. Built once; cheap to share between loader threads.
#[derive(Debug, Clone)]
pub struct SampleIndex {
    cfg: SampleConfig,
    datasets: Vec<(String, DatasetConfig)>,
    trajs: Vec<IndexedTraj>,
    anchors: Vec<Anchor>,
}

impl SampleIndex {
    /// Index already-loaded trajectories, grouped by dataset. Trajectories too short for one
    /// sample, or (nearly) standing still, stay listed (for `sample_at`) but contribute no
    /// anchors.
    pub fn new(
        cfg: SampleConfig,
        datasets: Vec<(String, DatasetConfig, Vec<Trajectory>)>,
    ) -> Result<SampleIndex, String> {
        cfg.validate()?;
        let mut index = SampleIndex {
            cfg,
            datasets: Vec::new(),
            trajs: Vec::new(),
            anchors: Vec::new(),
        };
        for (name, ds, trajs) in datasets {
            ds.validate()
                .map_err(|m| format!("dataset '{name}': {m}"))?;
            let d = index.datasets.len();
            let max_s = ds.max_spacing();
            let end_slack = ds.end_slack_frames();
            for traj in trajs {
                if traj.positions.len() != traj.yaws.len() || traj.is_empty() {
                    return Err(format!(
                        "{}: {} positions but {} yaws",
                        traj.dir.display(),
                        traj.positions.len(),
                        traj.yaws.len()
                    ));
                }
                let n = traj.len();
                let frames: Vec<Range<usize>> = if index.cfg.cut_backwards {
                    traj.forward_runs()
                } else {
                    std::iter::once(0..n).collect()
                };
                let runs: Vec<Run> = frames
                    .into_iter()
                    .map(|frames| Run {
                        step_sizes: (1..=max_s)
                            .map(|s| trajectory_step_size(&traj.positions[frames.clone()], s))
                            .collect(),
                        frames,
                    })
                    .collect();
                let ti = index.trajs.len() as u32;
                let (k, l) = (index.cfg.context, index.cfg.horizon);
                for run in &runs {
                    // A (nearly) standing run's φ is odometry noise.
                    if mean_step_per_4hz(run.step_sizes[0], &ds) < index.cfg.min_mean_step {
                        continue;
                    }
                    let slack = if run.frames.end == n { end_slack } else { 0 };
                    let lo = if index.cfg.start_padding && run.frames.start == 0 {
                        0
                    } else {
                        run.frames.start + (k - 1) * max_s
                    };
                    // t + ℓ·s_max < b − slack
                    let hi = run.frames.end.saturating_sub(slack + l * max_s);
                    for t in lo..hi {
                        index.anchors.push(Anchor {
                            traj: ti,
                            time: t as u32,
                            max_spacing: max_s as u16,
                            end: run.frames.end as u32,
                        });
                    }
                }
                index.trajs.push(IndexedTraj {
                    dataset: d,
                    traj,
                    runs,
                });
            }
            index.datasets.push((name, ds));
        }
        Ok(index)
    }

    /// Load the datasets of a data config (`split` picks the trajectory names) and index them.
    /// Bad trajectories are skipped and returned, or refused, as `cfg.bad_trajectory` says;
    /// a trajectory too short for one sample or standing still is always just skipped (and
    /// returned). A dataset whose data folder is absent is left out with a `missing_dataset`
    /// note in the returned list (a user may hold only some of the configured datasets); none
    /// present at all is an error.
    pub fn build(
        root: &Path,
        data: &DataConfig,
        cfg: &SampleConfig,
        split: Split,
    ) -> anyhow::Result<(SampleIndex, Vec<Problem>)> {
        use rayon::prelude::*;
        cfg.validate().map_err(anyhow::Error::msg)?;
        let (present, mut skipped) = present_datasets(root, data)?;
        let mut groups = Vec::new();
        for (name, ds) in present {
            let names = split::trajectory_names(root, ds, split)
                .map_err(|e| anyhow::anyhow!("dataset '{name}': {e}"))?;
            let folder = root.join(&ds.data_folder);
            let loaded: Vec<_> = names
                .par_iter()
                .map(|n| trajectory::inspect(&folder.join(n)))
                .collect();
            let mut good = Vec::new();
            for (traj, problems) in loaded {
                match traj {
                    Some(t) if problems.is_empty() => {
                        if let Some(p) = unusable_problem(&t, cfg, ds) {
                            skipped.push(p);
                        } else {
                            good.push(t);
                        }
                    }
                    _ => skipped.extend(problems),
                }
            }
            groups.push((name.to_owned(), ds.clone(), good));
        }
        let fatal: Vec<&Problem> = skipped.iter().filter(|p| is_fatal(p.kind)).collect();
        if cfg.bad_trajectory == BadTrajectoryPolicy::Fail && !fatal.is_empty() {
            let lines: Vec<String> = fatal.iter().map(|p| p.to_string()).collect();
            anyhow::bail!(
                "{} bad trajectories (bad_trajectory = \"fail\"):\n{}",
                fatal.len(),
                lines.join("\n")
            );
        }
        let index = SampleIndex::new(cfg.clone(), groups).map_err(anyhow::Error::msg)?;
        Ok((index, skipped))
    }

    pub fn config(&self) -> &SampleConfig {
        &self.cfg
    }

    /// Number of anchors: one epoch visits each once.
    pub fn len(&self) -> usize {
        self.anchors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.anchors.is_empty()
    }

    pub fn anchor(&self, i: usize) -> Anchor {
        self.anchors[i]
    }

    pub fn trajectories(&self) -> &[IndexedTraj] {
        &self.trajs
    }

    pub fn dataset(&self, d: usize) -> (&str, &DatasetConfig) {
        let (n, c) = &self.datasets[d];
        (n, c)
    }

    /// Index of a trajectory by dataset and folder name.
    pub fn find(&self, dataset: &str, traj: &str) -> Result<usize, SampleError> {
        let d = self
            .datasets
            .iter()
            .position(|(n, _)| n == dataset)
            .ok_or_else(|| SampleError::UnknownDataset(dataset.to_owned()))?;
        self.trajs
            .iter()
            .position(|t| t.dataset == d && t.traj.name == traj)
            .ok_or_else(|| SampleError::UnknownTrajectory {
                dataset: dataset.to_owned(),
                traj: traj.to_owned(),
            })
    }

    /// Largest goal offset inside the trajectory for (t, s), capped by `max_goal`.
    pub fn max_goal_offset(&self, traj: usize, time: usize, spacing: usize) -> usize {
        self.goal_limit(self.trajs[traj].traj.len(), time, spacing)
    }

    /// Largest goal offset before frame `end` for (t, s), capped by `max_goal`.
    fn goal_limit(&self, end: usize, time: usize, spacing: usize) -> usize {
        self.cfg
            .max_goal
            .min(end.saturating_sub(1 + time) / spacing.max(1))
    }

    /// The seeded draw for sample `i` of `epoch`: s uniform over all the dataset's spacings
    /// (every anchor admits them all), then g uniform over [min_goal, max_goal] within the
    /// anchor's run. The stream is `SplitMix64::derive(seed, &[epoch, i])`: first
    /// `below(max_spacing)`, then `below(#goals)`, so any worker computes any sample alone.
    pub fn draw(&self, seed: u64, epoch: u64, i: usize) -> SampleKey {
        let a = self.anchors[i];
        let mut rng = SplitMix64::derive(seed, &[epoch, i as u64]);
        let spacing = 1 + rng.below(a.max_spacing as u64) as usize;
        let (traj, time) = (a.traj as usize, a.time as usize);
        let hi = self.goal_limit(a.end as usize, time, spacing);
        let lo = self.cfg.min_goal.min(hi);
        let goal_offset = lo + rng.below((hi - lo + 1) as u64) as usize;
        // Drawn after s and g, so a config without negatives draws exactly as before.
        let negative = (self.cfg.negative_prob > 0.0 && rng.next_f64() < self.cfg.negative_prob)
            .then(|| self.draw_negative(traj, &mut rng))
            .flatten();
        // Drawn last, for the same reason; only where a goal behind t fits in t's run.
        let mut key = SampleKey {
            traj,
            time,
            spacing,
            goal_offset,
            negative,
            backward: false,
        };
        if self.cfg.backward_goal_prob > 0.0
            && negative.is_none()
            && rng.next_f64() < self.cfg.backward_goal_prob
        {
            let back = self.back_goal_limit(traj, time, spacing);
            if back >= self.cfg.min_goal {
                let lo = self.cfg.min_goal;
                key.goal_offset = lo + rng.below((back - lo + 1) as u64) as usize;
                key.backward = true;
            }
        }
        key
    }

    /// Largest goal offset behind t for spacing s inside t's forward run, capped by `max_goal`.
    fn back_goal_limit(&self, traj: usize, time: usize, spacing: usize) -> usize {
        let start = self.trajs[traj].run_of(time).map_or(0, |r| r.frames.start);
        self.cfg
            .max_goal
            .min(time.saturating_sub(start) / spacing.max(1))
    }

    /// A random frame of another trajectory of `traj`'s dataset (None if it has no other).
    fn draw_negative(&self, traj: usize, rng: &mut SplitMix64) -> Option<(usize, usize)> {
        let d = self.trajs[traj].dataset;
        let others: Vec<usize> = (0..self.trajs.len())
            .filter(|&i| i != traj && self.trajs[i].dataset == d && !self.trajs[i].traj.is_empty())
            .collect();
        let &other = others.get(rng.below(others.len().max(1) as u64) as usize)?;
        let frame = rng.below(self.trajs[other].traj.len() as u64) as usize;
        Some((other, frame))
    }

    /// A permutation of 0..len() for `epoch` (Fisher–Yates on its own stream).
    pub fn epoch_order(&self, seed: u64, epoch: u64) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.len()).collect();
        SplitMix64::derive(seed, &[epoch, u64::MAX]).shuffle(&mut order);
        order
    }

    /// The key for anchor `i` with an explicit spacing and goal offset, checked against the
    /// anchor's ranges.
    pub fn key(
        &self,
        i: usize,
        spacing: usize,
        goal_offset: usize,
    ) -> Result<SampleKey, SampleError> {
        let a = self.anchors[i];
        let (traj, time) = (a.traj as usize, a.time as usize);
        if spacing < 1 || spacing > a.max_spacing as usize {
            return Err(self.range_err(
                traj,
                "spacing",
                spacing,
                format!("anchor {i} allows 1..={}", a.max_spacing),
            ));
        }
        let hi = self.goal_limit(a.end as usize, time, spacing);
        if goal_offset < self.cfg.min_goal.min(hi) || goal_offset > hi {
            return Err(self.range_err(
                traj,
                "goal",
                goal_offset,
                format!("goals {}..={hi} fit", self.cfg.min_goal),
            ));
        }
        Ok(SampleKey {
            traj,
            time,
            spacing,
            goal_offset,
            negative: None,
            backward: false,
        })
    }

    fn range_err(&self, traj: usize, what: &'static str, value: usize, why: String) -> SampleError {
        let t = &self.trajs[traj];
        SampleError::OutOfRange {
            dataset: self.datasets[t.dataset].0.clone(),
            traj: t.traj.name.clone(),
            what,
            value,
            why,
        }
    }

    /// Build the sample of a key. Any t inside the trajectory, s ≥ 1 and g ≥ 1 is accepted;
    /// frames past the ends are clamped and `padded` is set.
    pub fn get(&self, key: &SampleKey) -> Result<Sample, SampleError> {
        let it = self
            .trajs
            .get(key.traj)
            .ok_or_else(|| SampleError::UnknownTrajectory {
                dataset: "?".into(),
                traj: format!("#{}", key.traj),
            })?;
        let tr = &it.traj;
        if key.time >= tr.len() {
            return Err(self.range_err(
                key.traj,
                "time",
                key.time,
                format!("the trajectory has {} frames", tr.len()),
            ));
        }
        if key.spacing == 0 {
            return Err(self.range_err(key.traj, "spacing", 0, "must be ≥ 1".into()));
        }
        if key.goal_offset == 0 {
            return Err(self.range_err(
                key.traj,
                "goal",
                0,
                "must be ≥ 1 (no negative goals)".into(),
            ));
        }
        let (name, ds) = &self.datasets[it.dataset];
        // φ of the run holding t; a run too short for this spacing (a frame between backward
        // steps, asked for by `sample_at`) falls back to the whole trajectory.
        let traj_phi = match it.run_of(key.time) {
            Some(r) if r.frames.len() > key.spacing => match r.step_sizes.get(key.spacing - 1) {
                Some(&p) => p,
                None => trajectory_step_size(&tr.positions[r.frames.clone()], key.spacing),
            },
            _ => trajectory_step_size(&tr.positions, key.spacing),
        };
        let raw = raw_step_size(
            self.cfg.step_size,
            &tr.positions,
            key.time,
            key.spacing,
            self.cfg.horizon,
            traj_phi,
            ds.metric_waypoint_spacing,
        );
        let (phi, phi_guarded) = guard_step_size(raw, self.cfg.min_step_size);
        let mut l = labels(
            &tr.positions,
            &tr.yaws,
            key.time,
            key.spacing,
            key.goal_offset,
            phi,
            &self.cfg,
        );
        if key.backward {
            // The goal g steps back: its true position and distance, and no action (the
            // waypoints lead away from it).
            let (goal, clamped) = clamp_frame(
                tr.len(),
                key.time as isize - (key.goal_offset * key.spacing) as isize,
            );
            l.goal_frame = goal;
            (l.goal_position, l.distance) =
                goal_labels(&tr.positions, &tr.yaws, key.time, goal, 1.0 / phi);
            l.action_mask = false;
            l.padded |= clamped;
        }
        // A mined negative: the goal image of another trajectory, at the largest distance and
        // with no action to learn (GNM/ViNT's negative mining).
        let (goal_image, distance, action_mask) = match key.negative {
            Some((nt, nf)) => {
                let other = self.trajs.get(nt).map(|t| &t.traj).filter(|t| nf < t.len());
                let other = other.ok_or_else(|| {
                    self.range_err(
                        key.traj,
                        "negative goal",
                        nt,
                        format!("no frame {nf} in trajectory #{nt}"),
                    )
                })?;
                (other.image_path(nf), self.cfg.max_goal as f32, false)
            }
            None => (tr.image_path(l.goal_frame), l.distance, l.action_mask),
        };
        Ok(Sample {
            dataset: name.clone(),
            traj: tr.name.clone(),
            time: key.time,
            spacing: key.spacing,
            rate_hz: ds.rate_hz(key.spacing),
            goal_offset: key.goal_offset,
            goal_frame: l.goal_frame,
            obs_images: l.obs_frames.iter().map(|&f| tr.image_path(f)).collect(),
            goal_image,
            obs_frames: l.obs_frames,
            waypoints: l.waypoints,
            history: l.history,
            goal_position: l.goal_position,
            distance,
            action_mask,
            phi,
            phi_guarded,
            padded: l.padded,
        })
    }

    /// The sample of a named trajectory at (t, s, g).
    pub fn sample_at(
        &self,
        dataset: &str,
        traj: &str,
        time: usize,
        spacing: usize,
        goal_offset: usize,
    ) -> Result<Sample, SampleError> {
        let traj = self.find(dataset, traj)?;
        self.get(&SampleKey {
            traj,
            time,
            spacing,
            goal_offset,
            negative: None,
            backward: false,
        })
    }
}

/// Kinds that `bad_trajectory = "fail"` refuses: defects, not trajectories that merely give
/// no samples or datasets the user does not have.
fn is_fatal(kind: ProblemKind) -> bool {
    !matches!(
        kind,
        ProblemKind::TooShort | ProblemKind::Stationary | ProblemKind::MissingDataset
    )
}

/// Mean step (m) at the processed rate, as metres per 4 Hz frame (the unit of
/// `min_mean_step`).
pub fn mean_step_per_4hz(step_m: f64, ds: &DatasetConfig) -> f64 {
    step_m * ds.processed_rate_hz / 4.0
}

/// Datasets by name.
pub type Named<'a> = Vec<(&'a str, &'a DatasetConfig)>;

/// The datasets of `data` whose data folder exists under `root`, and a `missing_dataset` note
/// for each that does not; an error naming the options that select datasets when none exists.
pub fn present_datasets<'a>(
    root: &Path,
    data: &'a DataConfig,
) -> anyhow::Result<(Named<'a>, Vec<Problem>)> {
    let mut present = Vec::new();
    let mut notes = Vec::new();
    for (name, ds) in &data.datasets {
        let folder = root.join(&ds.data_folder);
        if folder.exists() {
            present.push((name.as_str(), ds));
        } else {
            notes.push(missing_dataset(name, &folder));
        }
    }
    if present.is_empty() {
        let looked: Vec<String> = notes.iter().map(|p| p.path.display().to_string()).collect();
        anyhow::bail!(
            "none of the {} datasets of the data config is present under {}: no {}. The data \
             config's [datasets.<name>] tables select the datasets (`--config` of vista-data, \
             `data.config` of training) and paths are relative to the data root (the <root> \
             argument, `data.root`)",
            data.datasets.len(),
            root.display(),
            looked.join(", ")
        );
    }
    Ok((present, notes))
}

/// The note for a dataset whose data folder is absent.
pub fn missing_dataset(name: &str, folder: &Path) -> Problem {
    Problem::new(
        ProblemKind::MissingDataset,
        folder,
        format!("dataset '{name}' has no data folder; left out"),
    )
}

fn too_short(t: &Trajectory, cfg: &SampleConfig, ds: &DatasetConfig) -> Problem {
    let (s, slack) = (ds.max_spacing(), ds.end_slack_frames());
    Problem::new(
        ProblemKind::TooShort,
        &t.dir,
        format!(
            "{} frames, one sample needs {} ((context {} + horizon {}) × largest spacing {} + \
             end_slack {slack} + 1)",
            t.len(),
            cfg.min_frames(slack, s),
            cfg.context - 1,
            cfg.horizon,
            s,
        ),
    )
}

/// The too-short check as a problem (None when long enough), for `check`.
pub fn too_short_problem(
    t: &Trajectory,
    cfg: &SampleConfig,
    ds: &DatasetConfig,
) -> Option<Problem> {
    (t.len() < cfg.min_frames(ds.end_slack_frames(), ds.max_spacing()))
        .then(|| too_short(t, cfg, ds))
}

/// The near-stationary check (None when moving enough): mean step below `min_mean_step`.
pub fn stationary_problem(
    t: &Trajectory,
    cfg: &SampleConfig,
    ds: &DatasetConfig,
) -> Option<Problem> {
    let step = trajectory_step_size(&t.positions, 1);
    let per4 = mean_step_per_4hz(step, ds);
    (per4 < cfg.min_mean_step).then(|| {
        Problem::new(
            ProblemKind::Stationary,
            &t.dir,
            format!(
                "mean step {step:.4} m at {} Hz ({per4:.4} m per 4 Hz frame) is below \
                 min_mean_step = {} m: (nearly) standing still",
                ds.processed_rate_hz, cfg.min_mean_step
            ),
        )
    })
}

/// Why a loadable trajectory gives no samples (too short first), if it does not.
pub fn unusable_problem(t: &Trajectory, cfg: &SampleConfig, ds: &DatasetConfig) -> Option<Problem> {
    too_short_problem(t, cfg, ds).or_else(|| stationary_problem(t, cfg, ds))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn clamping() {
        assert_eq!(clamp_frame(5, -2), (0, true));
        assert_eq!(clamp_frame(5, 4), (4, false));
        assert_eq!(clamp_frame(5, 9), (4, true));
    }

    #[test]
    fn right_turn_from_a_north_heading() {
        // North from (0, 0) to (0, 1) (yaw π/2), then east to (1, 1), (2, 1) (yaw 0). At t = 1
        // the robot is at (0, 1) facing north: (1, 1) is 1 m to its right → (0, −1), (2, 1) is
        // (0, −2); Δyaw = −π/2 → (cos, sin) = (0, −1). History 0→1: 1 m ahead → (1, 0).
        let p = [[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, 1.0]];
        let y = [FRAC_PI_2, FRAC_PI_2, 0.0, 0.0];
        let cfg = SampleConfig {
            context: 2,
            horizon: 2,
            ..SampleConfig::default()
        };
        let l = labels(&p, &y, 1, 1, 2, 0.5, &cfg);
        let near = |a: [f32; 4], b: [f32; 4]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        // φ = 0.5 doubles every length.
        assert!(
            near(l.waypoints[0], [0.0, -2.0, 0.0, -1.0]),
            "{:?}",
            l.waypoints
        );
        assert!(
            near(l.waypoints[1], [0.0, -4.0, 0.0, -1.0]),
            "{:?}",
            l.waypoints
        );
        assert!(near(l.history[0], [2.0, 0.0, 1.0, 0.0]), "{:?}", l.history);
        assert_eq!(l.obs_frames, vec![0, 1]);
        assert!((l.distance - 4.0).abs() < 1e-6 && (l.goal_position[1] + 4.0).abs() < 1e-6);
    }

    #[test]
    fn step_sizes_by_hand() {
        // Points 0, 1, 3, 6 on the x axis: s=1 gaps 1, 2, 3 → mean 2; s=2 gaps 3, 5 → mean 4.
        let p = [[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [6.0, 0.0]];
        assert_eq!(trajectory_step_size(&p, 1), 2.0);
        assert_eq!(trajectory_step_size(&p, 2), 4.0);
        assert_eq!(trajectory_step_size(&p, 4), 0.0);
        // Waypoints of t=0, s=1, ℓ=2: 1 and 2 → 1.5; ℓ=5 pads with the last pose: (1+2+3+0+0)/5.
        assert_eq!(waypoint_step_size(&p, 0, 1, 2), 1.5);
        assert_eq!(waypoint_step_size(&p, 0, 1, 5), 1.2);
        assert_eq!(guard_step_size(0.0, 0.01), (0.01, true));
        assert_eq!(guard_step_size(0.5, 0.01), (0.5, false));
    }
}
