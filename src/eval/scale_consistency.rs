//! The paper's offline scale-consistency evaluation (§5.1, Table 1, Figure 2, supplementary
//! "offline scale-consistency").
//!
//! A model is scale-consistent when the trajectories it predicts for the same place and goal
//! under different observation spacings agree once converted back to metres. The evaluation:
//!
//! 1. **Curved subset.** Only curved paths can disagree in shape, so each test trajectory's
//!    odometry is smoothed with Savitzky–Golay (window 11, order 3), |curvature| is taken per
//!    frame, and a frame is *curved* when above the 75th percentile of all finite |κ| of the
//!    dataset's test split (one threshold for the split, so "curved" means the same everywhere).
//!    A current frame t is used when its target trajectory lies in a curved section: at least
//!    `min_curved_fraction` (default ½) of the frames t+1 … t+ℓ·s_ref covered by the reference
//!    spacing's ℓ waypoints are curved. The paper does not spell out the membership rule; this
//!    one tolerates a single straight frame inside a turn and rejects targets that merely touch
//!    a turn.
//! 2. **Same current frame and goal.** The goal is the frame `goal_frames` = 20 *frames* ahead
//!    of t (the paper: "20 steps ahead … to cover the prediction horizon of 5 in the spacing 4
//!    case, 5 × 4 = 20"), whatever the spacing: it is not a goal offset g in steps of s (which
//!    would need 20/3 steps at s = 3). Only the k observation frames t−(k−1)s … t, their action
//!    history and φ change with s. Spacings the dataset's rate does not allow (its effective rate
//!    `processed_rate_hz / s` would fall below `min_rate_hz`) are left out and reported.
//!    Current frames are those where every evaluated spacing needs no padding:
//!    (k−1)·s_max ≤ t and t + max(ℓ·s_max, goal_frames) < T − end_slack.
//! 3. **Metres.** Each spacing's prediction is denormalized by its own step size φ_s (the
//!    sample rules' φ, by default the paper's per-trajectory mean spacing of frames s apart).
//! 4. **Cross-track error** from the shorter to the longer metric trajectory, every spacing
//!    against the reference 3 (1→3, 2→3, 3→4): each of the ℓ waypoints of the shorter
//!    prediction to the polyline origin → waypoints of the longer one (the robot is at the
//!    origin, so the path starts there). Per sample: mean and max over the ℓ waypoints; reported:
//!    the mean over samples of each ("Avg" and "Worst" in Table 1, whose worst values are a few
//!    times the averages, as a per-sample maximum averaged over samples is), and the overall
//!    maximum.
//! 5. **Prediction losses at the reference spacing**, as training computes them: distance MSE
//!    (normalized distance to the 20-frames-ahead goal) and the authors' action loss, mean
//!    squared error over ℓ × 4 divided by (mask mean + 0.01) (every sample here has an action
//!    target unless the goal is beyond `max_action_goal` steps of s_ref; with none, the action
//!    loss is reported as not available rather than as 0).

use std::collections::HashMap;

use anyhow::{bail, Context as _, Result};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;
use serde::Serialize;

use crate::data::config::DatasetConfig;
use crate::data::sample::{mean_step_per_4hz, SampleIndex, SampleKey};
use crate::geometry::{cross_track_error, curvature, percentile, savgol_path, to_local, Point};
use crate::model::vista::{Vista, VistaConfig};
use crate::nav::topomap::load_frame;

/// What to evaluate; defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScaleConfig {
    /// Observation spacings to compare (those the dataset's rate allows are kept).
    pub spacings: Vec<usize>,
    /// The spacing every other one is compared with (3 = 4 Hz on 12 Hz SACSoN).
    pub reference: usize,
    /// The goal is this many frames ahead of the current frame, for every spacing.
    pub goal_frames: usize,
    pub savgol_window: usize,
    pub savgol_order: usize,
    /// Frames with |κ| above this percentile of the split are curved.
    pub curvature_percentile: f64,
    /// A sample is curved when at least this fraction of its reference target's frames are.
    pub min_curved_fraction: f64,
    /// Evaluate at most this many curved samples, evenly spread over the subset.
    pub max_samples: Option<usize>,
    /// Samples per model call (each brings one row per spacing).
    pub batch: usize,
    /// Which evaluated sample to plot (default: the one of median curvature).
    pub plot_index: Option<usize>,
    /// The frames' centre crop, as the checkpoint was trained (`vista-eval` reads it from the
    /// checkpoint; default the loader's).
    pub crop_aspect: Option<f64>,
}

impl Default for ScaleConfig {
    fn default() -> Self {
        Self {
            spacings: vec![1, 2, 3, 4],
            reference: 3,
            goal_frames: 20,
            savgol_window: 11,
            savgol_order: 3,
            crop_aspect: crate::data::loader::LoaderConfig::default().crop_aspect,
            curvature_percentile: 75.0,
            min_curved_fraction: 0.5,
            max_samples: None,
            batch: 4,
            plot_index: None,
        }
    }
}

impl ScaleConfig {
    /// The spacings the dataset allows, sorted, and the refused ones with the reason. Errors when
    /// the reference is refused or not among the spacings.
    pub fn usable_spacings(&self, ds: &DatasetConfig) -> Result<(Vec<usize>, Vec<String>)> {
        if self.batch == 0 {
            bail!("--batch must be ≥ 1");
        }
        if !(0.0..=1.0).contains(&self.min_curved_fraction) {
            bail!(
                "min_curved_fraction must be in [0, 1], got {}",
                self.min_curved_fraction
            );
        }
        let allowed = ds.spacings();
        let mut wanted = self.spacings.clone();
        wanted.sort_unstable();
        wanted.dedup();
        if wanted.contains(&0) {
            bail!("spacing 0 is not a spacing (frames between observations, ≥ 1)");
        }
        if !wanted.contains(&self.reference) {
            bail!(
                "the reference spacing {} is not among the spacings {:?}",
                self.reference,
                wanted
            );
        }
        let (keep, drop): (Vec<usize>, Vec<usize>) =
            wanted.into_iter().partition(|s| allowed.contains(s));
        let refused: Vec<String> = drop
            .iter()
            .map(|&s| {
                format!(
                    "spacing {s}: {:.2} Hz is below the dataset's min_rate_hz {} (processed at {} Hz)",
                    ds.rate_hz(s),
                    ds.min_rate_hz,
                    ds.processed_rate_hz
                )
            })
            .collect();
        if !keep.contains(&self.reference) {
            bail!(
                "the reference spacing {} is not allowed by the dataset ({})",
                self.reference,
                refused.join("; ")
            );
        }
        if keep.len() < 2 {
            bail!(
                "only spacing {} is usable on this dataset: nothing to compare ({})",
                self.reference,
                refused.join("; ")
            );
        }
        Ok((keep, refused))
    }
}

/// |κ| (1/m) per frame of the Savitzky–Golay-smoothed path; NaN where undefined (a stopped
/// robot). None when the path is shorter than the window.
pub fn abs_curvature(positions: &[Point], window: usize, order: usize) -> Option<Vec<f64>> {
    let smooth = savgol_path(positions, window, order)?;
    Some(curvature(&smooth).into_iter().map(f64::abs).collect())
}

/// Current frames where all spacings up to `max_spacing` and the goal need no padding (see the
/// module doc, step 2).
pub fn valid_times(
    len: usize,
    end_slack: usize,
    context: usize,
    horizon: usize,
    max_spacing: usize,
    goal_frames: usize,
) -> std::ops::Range<usize> {
    let lo = context.saturating_sub(1) * max_spacing;
    let reach = (horizon * max_spacing).max(goal_frames);
    let hi = len.saturating_sub(end_slack + reach);
    lo..hi.max(lo)
}

/// Fraction of frames t+1 ..= t+span with |κ| above `threshold` (NaN counts as straight).
pub fn curved_fraction(abs_k: &[f64], t: usize, span: usize, threshold: f64) -> f64 {
    if span == 0 {
        return 0.0;
    }
    let curved = (t + 1..=t + span)
        .filter(|&i| abs_k.get(i).is_some_and(|&k| k > threshold))
        .count();
    curved as f64 / span as f64
}

/// One current frame of the curved subset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalPoint {
    /// Index into the sample index's trajectories.
    #[serde(skip)]
    pub traj: usize,
    pub traj_name: String,
    pub time: usize,
    /// Mean finite |κ| (1/m) over the reference target's frames.
    pub curvature: f64,
}

/// The curved subset of a split.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Subset {
    /// |κ| threshold (1/m): the split's `curvature_percentile`.
    pub threshold: f64,
    pub trajectories: usize,
    /// Current frames where every spacing fits.
    pub candidates: usize,
    /// Of those, curved.
    pub curved: usize,
    /// The evaluated points (all curved ones, or `max_samples` of them).
    #[serde(skip)]
    pub points: Vec<EvalPoint>,
}

/// Finds the curved subset of every trajectory in `index` (built from one dataset's split).
pub fn curved_subset(
    index: &SampleIndex,
    ds: &DatasetConfig,
    spacings: &[usize],
    cfg: &ScaleConfig,
) -> Result<Subset> {
    let sc = index.config();
    let max_s = *spacings.iter().max().context("no spacings")?;
    let span = sc.horizon * cfg.reference;
    let mut profiles = Vec::new();
    let mut all = Vec::new();
    for (i, it) in index.trajectories().iter().enumerate() {
        if let Some(k) = abs_curvature(&it.traj.positions, cfg.savgol_window, cfg.savgol_order) {
            all.extend(k.iter().copied().filter(|v| v.is_finite()));
            profiles.push((i, k));
        }
    }
    let threshold = percentile(&all, cfg.curvature_percentile).with_context(|| {
        format!(
            "no trajectory of the split has the {} frames Savitzky–Golay smoothing needs",
            cfg.savgol_window
        )
    })?;
    let mut candidates = 0;
    let mut points = Vec::new();
    for (i, k) in &profiles {
        let it = &index.trajectories()[*i];
        let tr = &it.traj;
        // Within the forward runs the training index uses (cut at backward motion, standing
        // runs left out), with the end slack only at the trajectory's real end.
        let times = it.runs.iter().flat_map(|run| {
            let moving = mean_step_per_4hz(run.step_sizes[0], ds) >= sc.min_mean_step;
            let slack = if run.frames.end == tr.len() {
                ds.end_slack_frames()
            } else {
                0
            };
            let r = valid_times(
                run.frames.len(),
                slack,
                sc.context,
                sc.horizon,
                max_s,
                cfg.goal_frames,
            );
            let r = if moving { r } else { 0..0 };
            (r.start + run.frames.start)..(r.end + run.frames.start)
        });
        for t in times {
            candidates += 1;
            if curved_fraction(k, t, span, threshold) >= cfg.min_curved_fraction {
                let ks: Vec<f64> = k[t + 1..=t + span]
                    .iter()
                    .copied()
                    .filter(|v| v.is_finite())
                    .collect();
                points.push(EvalPoint {
                    traj: *i,
                    traj_name: tr.name.clone(),
                    time: t,
                    curvature: ks.iter().sum::<f64>() / ks.len().max(1) as f64,
                });
            }
        }
    }
    let curved = points.len();
    if let Some(n) = cfg.max_samples {
        points = spread(points, n);
    }
    Ok(Subset {
        threshold,
        trajectories: profiles.len(),
        candidates,
        curved,
        points,
    })
}

/// At most `n` items evenly spread over `v` (item ⌊i·len/n⌋), so a cap does not take them all
/// from the first trajectory.
pub fn spread<T: Clone>(v: Vec<T>, n: usize) -> Vec<T> {
    if v.len() <= n {
        return v;
    }
    (0..n).map(|i| v[i * v.len() / n].clone()).collect()
}

/// Normalized waypoints → metres: xy × φ.
pub fn to_metric(waypoints: &[[f32; 4]], phi: f64) -> Vec<Point> {
    waypoints
        .iter()
        .map(|w| [w[0] as f64 * phi, w[1] as f64 * phi])
        .collect()
}

/// Cross-track error (mean, max) of the shorter trajectory's waypoints against the longer
/// trajectory's path, which starts at the robot (the origin).
pub fn pair_error(shorter: &[Point], longer: &[Point]) -> Option<(f64, f64)> {
    let mut line = Vec::with_capacity(longer.len() + 1);
    line.push([0.0, 0.0]);
    line.extend_from_slice(longer);
    cross_track_error(shorter, &line)
}

/// A comparison of one spacing with the reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Pair {
    /// The non-reference spacing (Table 1's column).
    pub spacing: usize,
    /// Spacing of the shorter trajectory (its waypoints are measured)…
    pub from: usize,
    /// …against the longer one's path.
    pub to: usize,
}

/// Every non-reference spacing paired with the reference, shorter → longer (1→3, 2→3, 3→4).
pub fn pairs(spacings: &[usize], reference: usize) -> Vec<Pair> {
    spacings
        .iter()
        .filter(|&&s| s != reference)
        .map(|&s| Pair {
            spacing: s,
            from: s.min(reference),
            to: s.max(reference),
        })
        .collect()
}

/// One pair's result over the evaluated samples, metres.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairResult {
    #[serde(flatten)]
    pub pair: Pair,
    /// Mean over samples of the per-sample mean waypoint-to-path distance (Table 1 "Avg").
    pub mean_m: f64,
    /// Mean over samples of the per-sample maximum (Table 1 "Worst").
    pub worst_m: f64,
    /// Largest single waypoint-to-path distance of any sample.
    pub max_m: f64,
}

/// Prediction losses at the reference spacing.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Losses {
    pub spacing: usize,
    pub distance: f64,
    /// None (JSON null) when every sample's action label is masked: the authors' reduction
    /// would give 0, which reads as a perfect prediction.
    pub action: Option<f64>,
    /// Samples whose action label entered `action` (goal within `max_action_goal` steps).
    pub action_samples: usize,
}

impl Losses {
    /// The action loss as a table cell: "n/a (all masked)" when no sample had an action label.
    pub fn action_cell(&self) -> String {
        match self.action {
            Some(a) => format!("{a:.3}"),
            None => "n/a (all masked)".into(),
        }
    }
}

/// One spacing's metric trajectory of the plotted sample.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpacingTrajectory {
    pub spacing: usize,
    /// φ_s, metres.
    pub phi: f64,
    /// Predicted waypoints, metres, robot frame at t (x forward, y left).
    pub predicted: Vec<Point>,
    /// The labelled waypoints (odometry), metres.
    pub label: Vec<Point>,
    pub obs_frames: Vec<usize>,
}

/// Figure 2's material: one sample's metric trajectories per spacing.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Example {
    pub traj: String,
    pub time: usize,
    pub goal_frame: usize,
    pub curvature: f64,
    /// The recorded path t ..= t + reach in the robot frame at t, metres.
    pub odometry: Vec<Point>,
    pub spacings: Vec<SpacingTrajectory>,
    #[serde(skip)]
    pub current_image: std::path::PathBuf,
    #[serde(skip)]
    pub goal_image: std::path::PathBuf,
}

/// Per-sample errors, in the order of [`Report::cross_track`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampleResult {
    pub traj: String,
    pub time: usize,
    pub curvature: f64,
    /// (mean, max) metres per pair.
    pub cross_track: Vec<(f64, f64)>,
}

/// Everything `vista-eval scale-consistency` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub dataset: String,
    pub split: String,
    pub config: ScaleConfig,
    pub spacings: Vec<usize>,
    /// Requested spacings left out, with why.
    pub refused_spacings: Vec<String>,
    pub subset: Subset,
    pub samples: usize,
    pub losses: Losses,
    pub cross_track: Vec<PairResult>,
    pub example: Option<Example>,
    pub per_sample: Vec<SampleResult>,
}

/// One model input: a (sample, spacing) pair with its labels, what a row predictor answers.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Index into the sample index's trajectories.
    pub traj: usize,
    pub time: usize,
    pub spacing: usize,
    /// The k observation frames t−(k−1)s … t, then the goal frame.
    pub frames: Vec<usize>,
    /// k − 1 normalized action-history steps (by φ of this spacing).
    pub history: Vec<[f32; 4]>,
    /// Labelled waypoints, normalized by `phi`.
    pub waypoints: Vec<[f32; 4]>,
    /// Labelled normalized distance to the goal.
    pub distance: f32,
    /// φ_s, metres.
    pub phi: f64,
    pub action_mask: bool,
}

/// A predictor's answer for one row, normalized like the labels.
#[derive(Debug, Clone, PartialEq)]
pub struct RowPrediction {
    pub distance: f32,
    /// ℓ × `[x/φ, y/φ, cos, sin]`.
    pub waypoints: Vec<[f32; 4]>,
}

/// Builds the rows of one evaluation point, one per spacing in `spacings` order.
pub fn rows_for(
    index: &SampleIndex,
    point: &EvalPoint,
    spacings: &[usize],
    goal_frames: usize,
) -> Result<Vec<Row>> {
    let sc = index.config();
    let tr = &index.trajectories()[point.traj].traj;
    let goal = point.time + goal_frames;
    if goal >= tr.len() {
        bail!(
            "{} t={}: goal frame {goal} is past the trajectory's {} frames",
            tr.dir.display(),
            point.time,
            tr.len()
        );
    }
    spacings
        .iter()
        .map(|&s| {
            let sample = index
                .get(&SampleKey {
                    traj: point.traj,
                    time: point.time,
                    spacing: s,
                    goal_offset: 1,
                    negative: None,
                    backward: false,
                })
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            if sample.padded {
                bail!(
                    "{} t={} s={s}: the sample would need padding",
                    tr.dir.display(),
                    point.time
                );
            }
            let d = crate::geometry::distance(tr.positions[point.time], tr.positions[goal]);
            let mut frames = sample.obs_frames;
            frames.push(goal);
            Ok(Row {
                traj: point.traj,
                time: point.time,
                spacing: s,
                frames,
                history: sample.history,
                waypoints: sample.waypoints,
                distance: (d / sample.phi) as f32,
                phi: sample.phi,
                // The training rule (strict bounds on the goal offset g = goal_frames / s, and
                // a goal away from the robot), in frames so a fractional g is handled.
                action_mask: sc.min_action_goal * s < goal_frames
                    && goal_frames < sc.max_action_goal * s
                    && d > 0.0,
            })
        })
        .collect()
}

/// The model as a row predictor: per call, every distinct frame of the rows is loaded and
/// encoded once (spacings share most frames), then all rows are decoded as one batch.
pub fn model_predictor<'a>(
    model: &'a Vista,
    model_cfg: &'a VistaConfig,
    index: &'a SampleIndex,
    crop_aspect: Option<f64>,
    device: &'a Device,
) -> impl FnMut(&[Row]) -> Result<Vec<RowPrediction>> + 'a {
    move |rows: &[Row]| {
        let k = model.context();
        let [h, w] = model_cfg.image_size;
        let spec = crate::data::frames::FrameSpec {
            size: [h, w],
            crop_aspect,
        };
        let mut ids: HashMap<(usize, usize), usize> = HashMap::new();
        let mut list: Vec<(usize, usize)> = Vec::new();
        for r in rows {
            if r.frames.len() != k + 1 {
                bail!(
                    "row has {} frames, the model needs {k} observations and a goal",
                    r.frames.len()
                );
            }
            for &f in &r.frames {
                ids.entry((r.traj, f)).or_insert_with(|| {
                    list.push((r.traj, f));
                    list.len() - 1
                });
            }
        }
        let images: Vec<Vec<f32>> = list
            .par_iter()
            .map(|&(t, f)| load_frame(&index.trajectories()[t].traj.image_path(f), &spec))
            .collect::<Result<_>>()?;
        let m = images.len();
        let flat: Vec<f32> = images.into_iter().flatten().collect();
        let batch = Tensor::<4>::from_data(TensorData::new(flat, [m, 3, h, w]), device);
        let enc = model.encode_frames(batch, 1.0);
        let [_, nt, d] = enc.tokens.dims();
        let blocks: Vec<Tensor<3>> = (0..m)
            .map(|i| enc.tokens.clone().slice([i..i + 1, 0..nt, 0..d]))
            .collect();
        let b = rows.len();
        let parts: Vec<Tensor<3>> = rows
            .iter()
            .flat_map(|r| r.frames.iter().map(|&f| blocks[ids[&(r.traj, f)]].clone()))
            .collect();
        let tokens = Tensor::cat(parts, 0).reshape([b, k + 1, nt, d]);
        let history = (k > 1).then(|| {
            let flat: Vec<f32> = rows
                .iter()
                .flat_map(|r| r.history.iter().flatten().copied())
                .collect();
            Tensor::<3>::from_data(TensorData::new(flat, [b, k - 1, 4]), device)
        });
        let out = model.decode(tokens, enc.grid, history);
        // Models without angles get (cos, sin) = (1, 0), never compared (the action loss then
        // covers xy only).
        Ok(out
            .to_rows()
            .map_err(anyhow::Error::msg)?
            .into_iter()
            .map(|(distance, waypoints)| RowPrediction {
                distance,
                waypoints,
            })
            .collect())
    }
}

/// Runs the model on every point of `subset` under each spacing and aggregates the report.
/// `progress(done, total)` is called after each batch.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    model: &Vista,
    model_cfg: &VistaConfig,
    index: &SampleIndex,
    dataset: &str,
    spacings: &[usize],
    refused: Vec<String>,
    subset: Subset,
    cfg: &ScaleConfig,
    device: &Device,
    progress: impl FnMut(usize, usize),
) -> Result<Report> {
    let sc = index.config();
    if sc.context != model_cfg.context || sc.horizon != model_cfg.horizon {
        bail!(
            "sample rules (context {}, horizon {}) do not match the checkpoint (context {}, horizon {})",
            sc.context,
            sc.horizon,
            model_cfg.context,
            model_cfg.horizon
        );
    }
    let predict = model_predictor(model, model_cfg, index, cfg.crop_aspect, device);
    evaluate_with(
        index,
        dataset,
        spacings,
        refused,
        subset,
        cfg,
        model_cfg.action_dim(),
        predict,
        progress,
    )
}

/// The evaluation with any row predictor (the model, or an oracle in tests): `action_dim`
/// components of each waypoint enter the action loss (2 for models without angles, else 4).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_with(
    index: &SampleIndex,
    dataset: &str,
    spacings: &[usize],
    refused: Vec<String>,
    subset: Subset,
    cfg: &ScaleConfig,
    action_dim: usize,
    mut predict: impl FnMut(&[Row]) -> Result<Vec<RowPrediction>>,
    mut progress: impl FnMut(usize, usize),
) -> Result<Report> {
    let sc = index.config();
    if subset.points.is_empty() && subset.candidates > 0 {
        bail!(
            "dataset '{dataset}': none of the {} candidate frames of {} test trajectories is \
             curved (target mostly above |κ| = {:.3} 1/m)",
            subset.candidates,
            subset.trajectories,
            subset.threshold
        );
    }
    if subset.points.is_empty() {
        bail!(
            "dataset '{dataset}': no curved samples to evaluate ({} candidate frames in {} test \
             trajectories; a trajectory needs more than (k−1)·s_max + max(ℓ·s_max, {}) + \
             end_slack frames to offer one)",
            subset.candidates,
            subset.trajectories,
            cfg.goal_frames
        );
    }
    let pair_list = pairs(spacings, cfg.reference);
    let pos = |s: usize| spacings.iter().position(|&x| x == s);
    let ref_pos = pos(cfg.reference).context("the reference spacing is not evaluated")?;
    let ns = spacings.len();
    let total = subset.points.len();
    let ad = action_dim.clamp(1, 4);

    // Default: the sample of median curvature, a typical turn. The most curved ones are
    // often turns on the spot, where the path is a point and there is little to see.
    let plot_index = cfg.plot_index.unwrap_or_else(|| {
        let mut order: Vec<usize> = (0..total).collect();
        order.sort_by(|&a, &b| {
            subset.points[a]
                .curvature
                .total_cmp(&subset.points[b].curvature)
        });
        order[total / 2]
    });
    if plot_index >= total {
        bail!("--plot-index {plot_index} is outside the {total} evaluated samples");
    }

    let mut per_sample = Vec::with_capacity(total);
    let (mut dist_sq, mut act_sq, mut unmasked) = (0.0, 0.0, 0usize);
    let mut example = None;
    for (chunk_no, chunk) in subset.points.chunks(cfg.batch).enumerate() {
        let mut rows = Vec::with_capacity(chunk.len() * ns);
        for p in chunk {
            rows.extend(rows_for(index, p, spacings, cfg.goal_frames)?);
        }
        let preds = predict(&rows)?;
        if preds.len() != rows.len() {
            bail!(
                "the predictor answered {} rows of {}",
                preds.len(),
                rows.len()
            );
        }
        for (pi, p) in chunk.iter().enumerate() {
            let r0 = pi * ns;
            let metric: Vec<Vec<Point>> = (0..ns)
                .map(|si| to_metric(&preds[r0 + si].waypoints, rows[r0 + si].phi))
                .collect();
            let errs: Vec<(f64, f64)> = pair_list
                .iter()
                .map(|pr| {
                    let (from, to) = (pos(pr.from).unwrap(), pos(pr.to).unwrap());
                    pair_error(&metric[from], &metric[to]).context("empty prediction")
                })
                .collect::<Result<_>>()?;

            let (row, pred) = (&rows[r0 + ref_pos], &preds[r0 + ref_pos]);
            dist_sq += ((pred.distance - row.distance) as f64).powi(2);
            if row.action_mask {
                let mut sq = 0.0;
                for (pw, lw) in pred.waypoints.iter().zip(&row.waypoints) {
                    for c in 0..ad {
                        sq += ((pw[c] - lw[c]) as f64).powi(2);
                    }
                }
                act_sq += sq / (row.waypoints.len() * ad) as f64;
                unmasked += 1;
            }

            if chunk_no * cfg.batch + pi == plot_index {
                let tr = &index.trajectories()[p.traj].traj;
                let max_s = *spacings.iter().max().unwrap();
                let reach = (sc.horizon * max_s).max(cfg.goal_frames);
                let origin = (tr.positions[p.time], tr.yaws[p.time]);
                example = Some(Example {
                    traj: tr.name.clone(),
                    time: p.time,
                    goal_frame: p.time + cfg.goal_frames,
                    curvature: p.curvature,
                    odometry: (p.time..=p.time + reach)
                        .map(|f| to_local(origin.0, origin.1, tr.positions[f]))
                        .collect(),
                    spacings: (0..ns)
                        .map(|si| {
                            let r = &rows[r0 + si];
                            SpacingTrajectory {
                                spacing: r.spacing,
                                phi: r.phi,
                                predicted: metric[si].clone(),
                                label: to_metric(&r.waypoints, r.phi),
                                obs_frames: r.frames[..r.frames.len() - 1].to_vec(),
                            }
                        })
                        .collect(),
                    current_image: tr.image_path(p.time),
                    goal_image: tr.image_path(p.time + cfg.goal_frames),
                });
            }
            per_sample.push(SampleResult {
                traj: p.traj_name.clone(),
                time: p.time,
                curvature: p.curvature,
                cross_track: errs,
            });
        }
        progress(per_sample.len(), total);
    }

    let n = per_sample.len() as f64;
    let cross_track = pair_list
        .iter()
        .enumerate()
        .map(|(i, &pair)| PairResult {
            pair,
            mean_m: per_sample.iter().map(|s| s.cross_track[i].0).sum::<f64>() / n,
            worst_m: per_sample.iter().map(|s| s.cross_track[i].1).sum::<f64>() / n,
            max_m: per_sample
                .iter()
                .map(|s| s.cross_track[i].1)
                .fold(0.0, f64::max),
        })
        .collect();
    // The authors' action reduction: mean(per-sample · mask) / (mean(mask) + 0.01); undefined
    // (not 0) without a single unmasked sample.
    let action = (unmasked > 0).then(|| (act_sq / n) / (unmasked as f64 / n + 0.01));
    Ok(Report {
        dataset: dataset.to_owned(),
        split: "test".into(),
        config: cfg.clone(),
        spacings: spacings.to_vec(),
        refused_spacings: refused,
        samples: per_sample.len(),
        subset,
        losses: Losses {
            spacing: cfg.reference,
            distance: dist_sq / n,
            action,
            action_samples: unmasked,
        },
        cross_track,
        example,
        per_sample,
    })
}

/// The report as the row of Table 1: prediction losses at the reference spacing, then avg and
/// worst cross-track error (metres) per compared spacing.
pub fn table(report: &Report, label: &str) -> String {
    let act = report.losses.action_cell();
    let aw = act.len().max(7);
    let mut head1 = format!("{:<14} {:>9} {:>aw$}", "", "Dist.", "Act.");
    let mut head2 = format!("{:<14} {:>9} {:>aw$}", "Method", "", "");
    let mut row = format!("{:<14} {:>9.3} {act:>aw$}", label, report.losses.distance);
    for p in &report.cross_track {
        let name = format!("s {} ({}→{})", p.pair.spacing, p.pair.from, p.pair.to);
        head1.push_str(&format!("   {name:^15}"));
        head2.push_str(&format!("   {:>7} {:>7}", "Avg", "Worst"));
        row.push_str(&format!("   {:>7.3} {:>7.3}", p.mean_m, p.worst_m));
    }
    let s = &report.subset;
    format!(
        "scale consistency on {} ({} split): {} samples of {} curved ({} candidate frames, {} \
         trajectories; |κ| > {:.3} 1/m), goal {} frames ahead, reference spacing {}\n\
         losses at spacing {} (action loss over the {} of {} samples with an action label); \
         cross-track error in metres, shorter → longer trajectory\n{}\n{}\n{}\n",
        report.dataset,
        report.split,
        report.samples,
        s.curved,
        s.candidates,
        s.trajectories,
        s.threshold,
        report.config.goal_frames,
        report.config.reference,
        report.losses.spacing,
        report.losses.action_samples,
        report.samples,
        head1,
        head2,
        row
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_follow_the_paper() {
        let p = pairs(&[1, 2, 3, 4], 3);
        let got: Vec<(usize, usize, usize)> = p.iter().map(|p| (p.spacing, p.from, p.to)).collect();
        assert_eq!(got, vec![(1, 1, 3), (2, 2, 3), (4, 3, 4)]);
    }

    #[test]
    fn identical_trajectories_have_zero_error() {
        let t = vec![[0.1, 0.0], [0.2, 0.05], [0.3, 0.12], [0.4, 0.2], [0.5, 0.3]];
        assert_eq!(pair_error(&t, &t), Some((0.0, 0.0)));
    }

    #[test]
    fn a_lateral_offset_is_measured_as_that_offset() {
        // Longer path along +x to 1 m; shorter one 5 cm to the left, x from 0.1 to 0.5.
        let longer: Vec<Point> = (1..=5).map(|i| [0.2 * i as f64, 0.0]).collect();
        let shorter: Vec<Point> = (1..=5).map(|i| [0.1 * i as f64, 0.05]).collect();
        let (mean, max) = pair_error(&shorter, &longer).unwrap();
        assert!((mean - 0.05).abs() < 1e-12 && (max - 0.05).abs() < 1e-12);
        // The path starts at the robot: a first waypoint at (0.05, 0) lies on it.
        let (m, _) = pair_error(&[[0.05, 0.0]], &[[0.2, 0.0]]).unwrap();
        assert!(m.abs() < 1e-12);
    }

    #[test]
    fn denormalization_makes_different_spacings_agree() {
        // The same 0.3 m-per-waypoint metric path predicted at s = 1 (φ = 0.1: 3 units per
        // waypoint) and s = 3 (φ = 0.3: 1 unit): after ×φ both are the same points.
        let a: Vec<[f32; 4]> = (1..=5).map(|i| [3.0 * i as f32, 0.0, 1.0, 0.0]).collect();
        let b: Vec<[f32; 4]> = (1..=5).map(|i| [i as f32, 0.0, 1.0, 0.0]).collect();
        let (ma, mb) = (to_metric(&a, 0.1), to_metric(&b, 0.3));
        let (mean, max) = pair_error(&ma, &mb).unwrap();
        assert!(mean < 1e-6 && max < 1e-6, "{mean} {max}");
        // Without the per-spacing φ (both ×0.3) the s = 1 path overshoots: its last three
        // waypoints (3.6, 4.5 m) lie past the 1.5 m path's end.
        let (mean, _) = pair_error(&to_metric(&a, 0.3), &mb).unwrap();
        assert!(mean > 0.5, "{mean}");
    }

    #[test]
    fn valid_time_range() {
        // k = 5, s_max = 4: t ≥ 16; reach max(5·4, 20) = 20: t + 20 < 60 − 3 → t < 37.
        assert_eq!(valid_times(60, 3, 5, 5, 4, 20), 16..37);
        // Too short: empty.
        assert!(valid_times(30, 0, 5, 5, 4, 20).is_empty());
    }

    #[test]
    fn curved_fraction_counts_the_target_frames() {
        let k = [0.0, 1.0, 1.0, f64::NAN, 0.1, 2.0];
        // Frames 1..=4: 1, 1, NaN, 0.1 → 2 of 4 above 0.5.
        assert_eq!(curved_fraction(&k, 0, 4, 0.5), 0.5);
        assert_eq!(curved_fraction(&k, 1, 4, 0.5), 0.5);
        assert_eq!(curved_fraction(&k, 1, 0, 0.5), 0.0);
    }

    #[test]
    fn circle_arcs_are_curved_and_lines_are_not() {
        // 30 frames straight, then 30 on a 1 m-radius left arc: the arc's interior |κ| ≈ 1 and
        // the straight part ≈ 0, so a 75th-percentile threshold separates them.
        let mut p: Vec<Point> = (0..30).map(|i| [0.1 * i as f64 - 3.0, -1.0]).collect();
        p.extend((0..30).map(|i| {
            let a = -std::f64::consts::FRAC_PI_2 + 0.1 * i as f64;
            [a.cos(), a.sin()]
        }));
        let k = abs_curvature(&p, 11, 3).unwrap();
        assert!(k[10] < 1e-6, "{}", k[10]);
        assert!((k[45] - 1.0).abs() < 1e-2, "{}", k[45]);
        assert!(curved_fraction(&k, 40, 10, 0.5) == 1.0);
        assert!(curved_fraction(&k, 5, 10, 0.5) == 0.0);
    }

    #[test]
    fn spread_takes_evenly() {
        let v: Vec<usize> = (0..10).collect();
        assert_eq!(spread(v.clone(), 3), vec![0, 3, 6]);
        assert_eq!(spread(v, 20).len(), 10);
    }
}
