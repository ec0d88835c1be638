//! `vista-data stats`: per dataset the amount of data, its step sizes at every spacing of the
//! multi-rate set, and mean speed on straight vs curved sections (the paper's supplementary
//! analysis: Savitzky–Golay window 11 order 3, curved = curvature above the 75th percentile).
//! Near-stationary trajectories (mean step below `min_mean_step`) are left out of every figure,
//! as the authors leave them out of their step statistics, and counted.

use std::path::Path;

use rayon::prelude::*;
use serde::Serialize;

use super::config::{DataConfig, DatasetConfig, SampleConfig};
use super::sample::{present_datasets, stationary_problem};
use super::split::{self, Split};
use super::trajectory::{Problem, Trajectory};
use crate::geometry::{curvature, distance, percentile, savgol_path};

pub const SAVGOL_WINDOW: usize = 11;
pub const SAVGOL_ORDER: usize = 3;
pub const CURVED_PERCENTILE: f64 = 75.0;

#[derive(Debug, Clone, Serialize)]
pub struct SpacingStats {
    pub spacing: usize,
    pub rate_hz: f64,
    /// Mean distance between frames `spacing` apart, pooled over all trajectories (metres).
    pub mean_step_m: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct DatasetStats {
    pub dataset: String,
    pub trajectories: usize,
    /// Folders left out because `check` would call them bad.
    pub skipped: usize,
    /// Loadable trajectories left out as (nearly) standing still (`min_mean_step`).
    pub stationary: usize,
    /// Trajectories that move backward somewhere, and their backward steps in all.
    pub backward_trajectories: usize,
    pub backward_steps: usize,
    pub frames: usize,
    /// frames / processed rate.
    pub hours: f64,
    pub processed_rate_hz: f64,
    /// The multi-rate set with its step sizes; spacing 1 is the processed rate.
    pub spacings: Vec<SpacingStats>,
    /// Curvature (1/m) above which a point counts as curved.
    pub curvature_threshold: Option<f64>,
    pub speed_straight_mps: Option<f64>,
    pub speed_curved_mps: Option<f64>,
    /// Points that entered the speed/curvature analysis (trajectories ≥ 11 frames, moving).
    pub analysed_points: usize,
    /// Rate/spacing mismatches ([`spacing_warning`]).
    pub warnings: Vec<String>,
}

/// How far (as a factor either way) the measured mean step at spacing 1 may be from
/// `metric_waypoint_spacing` before `check` and `stats` warn.
pub const SPACING_WARN_FACTOR: f64 = 1.5;

/// A warning when the measured mean step at spacing 1 (`measured_m`, metres per frame) is
/// more than 1.5× away from the configured `metric_waypoint_spacing`: the data is most likely
/// not at `processed_rate_hz` (a 4 Hz copy declared as 12 Hz trains at 0.67–4 Hz, not 2–12).
pub fn spacing_warning(ds: &DatasetConfig, measured_m: Option<f64>) -> Option<String> {
    let m = measured_m.filter(|m| *m > 0.0)?;
    let c = ds.metric_waypoint_spacing;
    let ratio = m / c;
    (!(1.0 / SPACING_WARN_FACTOR..=SPACING_WARN_FACTOR).contains(&ratio)).then(|| {
        format!(
            "measured mean step at spacing 1 is {m:.4} m, {ratio:.2}× metric_waypoint_spacing =              {c} m: the frames look like {:.2} Hz, not processed_rate_hz = {} Hz; check the              rate of this copy (and metric_waypoint_spacing, metres per frame at that rate)",
            ds.processed_rate_hz / ratio,
            ds.processed_rate_hz
        )
    })
}

/// Per-point (|curvature|, speed m/s) of one trajectory after smoothing; points without a
/// direction (stopped) are left out. None when shorter than the smoothing window.
pub fn curvature_speed(t: &Trajectory, rate_hz: f64) -> Option<Vec<(f64, f64)>> {
    let p = savgol_path(&t.positions, SAVGOL_WINDOW, SAVGOL_ORDER)?;
    let k = curvature(&p);
    let n = p.len();
    let speed = |i: usize| {
        let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
        distance(p[a], p[b]) / (b - a) as f64 * rate_hz
    };
    Some(
        (0..n)
            .filter(|&i| k[i].is_finite())
            .map(|i| (k[i].abs(), speed(i)))
            .collect(),
    )
}

pub fn dataset_stats(
    name: &str,
    ds: &DatasetConfig,
    trajs: &[Trajectory],
    skipped: usize,
) -> DatasetStats {
    let frames: usize = trajs.iter().map(Trajectory::len).sum();
    let spacings: Vec<SpacingStats> = ds
        .spacings()
        .into_iter()
        .map(|s| {
            let (sum, count) = trajs.iter().fold((0.0, 0usize), |(sum, c), t| {
                let p = &t.positions;
                let n = p.len().saturating_sub(s);
                (
                    sum + (0..n).map(|i| distance(p[i], p[i + s])).sum::<f64>(),
                    c + n,
                )
            });
            SpacingStats {
                spacing: s,
                rate_hz: ds.rate_hz(s),
                mean_step_m: (count > 0).then(|| sum / count as f64),
            }
        })
        .collect();
    let points: Vec<(f64, f64)> = trajs
        .par_iter()
        .filter_map(|t| curvature_speed(t, ds.processed_rate_hz))
        .flatten()
        .collect();
    let ks: Vec<f64> = points.iter().map(|p| p.0).collect();
    let threshold = percentile(&ks, CURVED_PERCENTILE);
    let mean = |curved: bool| {
        let thr = threshold?;
        let v: Vec<f64> = points
            .iter()
            .filter(|p| (p.0 > thr) == curved)
            .map(|p| p.1)
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let backward: Vec<usize> = trajs.iter().map(|t| t.backward_steps().len()).collect();
    let warnings = spacing_warning(ds, spacings.first().and_then(|s| s.mean_step_m))
        .into_iter()
        .collect();
    DatasetStats {
        dataset: name.to_owned(),
        trajectories: trajs.len(),
        skipped,
        stationary: 0,
        backward_trajectories: backward.iter().filter(|&&b| b > 0).count(),
        backward_steps: backward.iter().sum(),
        frames,
        hours: frames as f64 / ds.processed_rate_hz / 3600.0,
        processed_rate_hz: ds.processed_rate_hz,
        spacings,
        curvature_threshold: threshold,
        speed_straight_mps: mean(false),
        speed_curved_mps: mean(true),
        analysed_points: points.len(),
        warnings,
    }
}

/// Stats of every present dataset of a config over all its trajectory folders (bad and
/// near-stationary ones left out), with a `missing_dataset` note for each absent dataset; none
/// present is an error.
pub fn collect(
    root: &Path,
    data: &DataConfig,
    cfg: &SampleConfig,
) -> anyhow::Result<(Vec<DatasetStats>, Vec<Problem>)> {
    let (present, notes) = present_datasets(root, data)?;
    let mut out = Vec::new();
    for (name, ds) in present {
        let names = split::trajectory_names(root, ds, Split::All)
            .map_err(|e| anyhow::anyhow!("dataset '{name}': {e}"))?;
        let folder = root.join(&ds.data_folder);
        let loaded: Vec<_> = names
            .par_iter()
            .map(|n| Trajectory::load(&folder.join(n)))
            .collect();
        let skipped = loaded.iter().filter(|r| r.is_err()).count();
        let (moving, still): (Vec<Trajectory>, Vec<Trajectory>) = loaded
            .into_iter()
            .filter_map(Result::ok)
            .partition(|t| stationary_problem(t, cfg, ds).is_none());
        let mut s = dataset_stats(name, ds, &moving, skipped);
        s.stationary = still.len();
        out.push(s);
    }
    Ok((out, notes))
}

/// The human-readable table.
pub fn table(stats: &[DatasetStats]) -> String {
    let f = |x: Option<f64>, d: usize| x.map_or("-".to_string(), |v| format!("{v:.d$}"));
    let mut s = format!(
        "{:<14} {:>6} {:>8} {:>8} {:>6}  {:<30} {:>9} {:>9}\n",
        "dataset",
        "trajs",
        "frames",
        "hours",
        "Hz",
        "step size (m) by spacing@Hz",
        "v_str m/s",
        "v_cur m/s"
    );
    for d in stats {
        let steps: Vec<String> = d
            .spacings
            .iter()
            .map(|p| format!("{}@{:.3}:{}", p.spacing, p.rate_hz, f(p.mean_step_m, 3)))
            .collect();
        s.push_str(&format!(
            "{:<14} {:>6} {:>8} {:>8.3} {:>6.2}  {:<30} {:>9} {:>9}\n",
            d.dataset,
            d.trajectories,
            d.frames,
            d.hours,
            d.processed_rate_hz,
            steps.join(" "),
            f(d.speed_straight_mps, 3),
            f(d.speed_curved_mps, 3)
        ));
        for w in &d.warnings {
            s.push_str(&format!("{:<14} (warning: {w})\n", ""));
        }
        if d.skipped > 0 {
            s.push_str(&format!(
                "{:<14} ({} bad folders skipped; see `vista-data check`)\n",
                "", d.skipped
            ));
        }
        if d.stationary > 0 {
            s.push_str(&format!(
                "{:<14} ({} near-stationary trajectories left out: mean step below \
                 min_mean_step; see `vista-data check`)\n",
                "", d.stationary
            ));
        }
        if d.backward_trajectories > 0 {
            s.push_str(&format!(
                "{:<14} ({} trajectories move backward, {} steps in all; with cut_backwards no \
                 sample spans one)\n",
                "", d.backward_trajectories, d.backward_steps
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_line_speed() {
        // 0.1 m per frame at 4 Hz = 0.4 m/s; a cubic fit keeps a line exactly.
        let t = Trajectory {
            name: "l".into(),
            dir: "l".into(),
            positions: (0..15).map(|i| [0.1 * i as f64, 0.0]).collect(),
            yaws: vec![0.0; 15],
            image_ext: "jpg".into(),
        };
        let cs = curvature_speed(&t, 4.0).unwrap();
        assert_eq!(cs.len(), 15);
        for (k, v) in cs {
            assert!(k.abs() < 1e-9 && (v - 0.4).abs() < 1e-9, "{k} {v}");
        }
    }
}
