//! The data config (which datasets, where, at what rate) and the sample rules.
//!
//! The TOML layout of [`DataConfig`] is shared with the synthetic-world generator, so its field
//! names are fixed; unknown fields are rejected (a typo must not silently fall back to a default).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// `[datasets.<name>]` tables, keyed by dataset name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    pub datasets: BTreeMap<String, DatasetConfig>,
}

/// One processed GNM dataset. Paths are relative to the data root given on the command line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetConfig {
    /// Trajectory folders live in `<root>/<data_folder>/<traj_name>/`.
    pub data_folder: PathBuf,
    /// `<root>/<split_folder>/{train,test}/traj_names.txt`.
    pub split_folder: PathBuf,
    /// Frame rate of the processed folders (Hz).
    pub processed_rate_hz: f64,
    /// Lowest effective rate to resample to (Hz); bounds the spacing set.
    pub min_rate_hz: f64,
    /// Metres per frame at the processed rate (ViNT's constant, for `dataset_constant` φ).
    pub metric_waypoint_spacing: f64,
    /// Frames at the processed rate dropped at the end as current frames (trajectories that
    /// end in collisions). Resolved from `end_slack_s` when that is given.
    #[serde(default)]
    pub end_slack: usize,
    /// The same in seconds, so one value fits every rate: ViNT's 3 frames at 4 Hz are 0.75 s,
    /// which is 9 frames of a 12 Hz copy. Rounded up to whole frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_slack_s: Option<f64>,
    /// How the loader decodes images.
    #[serde(default)]
    pub image_kind: ImageKind,
    /// `depth16` only: metres per count of the PNG (0.001: millimetres, the ROS `16UC1` and
    /// RealSense convention).
    #[serde(default = "default_depth_unit_m")]
    pub depth_unit_m: f64,
    /// `depth16` only: the depth (m) that maps to 1.0; nearer is darker, farther clamps to 1.
    #[serde(default = "default_depth_max_m")]
    pub depth_max_m: f64,
}

fn default_depth_unit_m() -> f64 {
    0.001
}

fn default_depth_max_m() -> f64 {
    10.0
}

/// How the frames of `depth8` / `depth16` datasets are scaled:
/// - `depth8`: value / 255 (already a normalized 8-bit rendering);
/// - `depth16`: metric depth, `clamp(count · unit_m / max_m, 0, 1)`; a count of 0 (no reading
///   on most sensors) comes out as 0, like the nearest depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthScale {
    /// Metres per count.
    pub unit_m: f64,
    /// Metres that map to 1.0.
    pub max_m: f64,
}

impl Default for DepthScale {
    fn default() -> Self {
        DepthScale {
            unit_m: default_depth_unit_m(),
            max_m: default_depth_max_m(),
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImageKind {
    #[default]
    Rgb,
    Depth8,
    Depth16,
}

/// Where φ (the step size that normalizes every label) comes from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepSizeMode {
    /// The paper (§4.1): the mean distance between frames `s` apart over the sample's whole
    /// trajectory.
    #[default]
    Trajectory,
    /// MetricNet: the mean spacing of the sample's own ℓ waypoints.
    Waypoints,
    /// ViNT: `metric_waypoint_spacing · s`.
    DatasetConstant,
}

/// What to do with a trajectory that `check` would call bad.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BadTrajectoryPolicy {
    /// Leave it out with one warning line.
    #[default]
    Skip,
    /// Refuse to build the index.
    Fail,
}

/// VISTA's sample rules; defaults are the paper's. Embeddable in the training config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SampleConfig {
    /// k: observation frames t−(k−1)s … t (also gives k−1 history steps).
    pub context: usize,
    /// ℓ: waypoints t+s … t+ℓs.
    pub horizon: usize,
    /// Goal offsets g (in steps of s) are drawn uniformly from [min_goal, max_goal].
    pub min_goal: usize,
    pub max_goal: usize,
    /// The action loss counts (mask = true) only when min_action_goal < g < max_action_goal,
    /// both strict, and the goal is not where the robot stands (distance > 0): the authors'
    /// `(distance < max_action_distance) & (distance > min_action_distance)` with their
    /// config's bounds 0 and 10.
    pub min_action_goal: usize,
    pub max_action_goal: usize,
    pub step_size: StepSizeMode,
    /// Stopped-robot guard (metres): φ is raised to at least this, so a robot standing still
    /// gets labels ≈ 0 instead of odometry noise divided by ≈ 0. 1 cm is ~10× below the
    /// smallest per-frame step in the five datasets.
    pub min_step_size: f64,
    /// Near-stationary guard (metres per 4 Hz frame, i.e. per 0.25 s): a trajectory, or a run
    /// between backward steps, whose mean step is below this gives no samples. The authors
    /// leave trajectories under 0.02 m per (4 Hz) frame out of their step statistics; their φ
    /// would be noise. Rescaled by the processed rate, so it is 0.08 m/s at any rate. 0 = off.
    pub min_mean_step: f64,
    /// Never sample across a backward step (the authors' `filter_backwards`, done here at
    /// index time): each sample's frames and goal lie in one run of forward motion.
    pub cut_backwards: bool,
    pub bad_trajectory: BadTrajectoryPolicy,
    /// Negative mining (GNM/ViNT's `negative_mining`): the chance that a sample's goal is a
    /// random frame of another trajectory of the same dataset, labelled with distance
    /// `max_goal` and no action. 0 (the default) keeps every goal on the sample's own path.
    pub negative_prob: f64,
    /// The chance that a sample's goal lies g steps *behind* the current frame (t − g·s, in
    /// the same forward run), labelled with its true distance and position and no action.
    /// Deployment asks the distance head about map nodes behind the robot too (the window
    /// `closest ± radius`), which forward goals never show it; and whether a goal image is
    /// ahead or behind cannot be read off the current image, so the goal must be compared with
    /// it. 0 (the default) keeps the authors' forward goals.
    pub backward_goal_prob: f64,
    /// Also offer current frames in a trajectory's first (k−1)·s_max frames, their context
    /// padded with the first frame and pose: zero history steps and repeated images, which is
    /// what a robot starting from rest sees in deployment (the navigator holds it still for k
    /// frames of warm-up). Off keeps the authors' index, which never pads.
    pub start_padding: bool,
}

impl Default for SampleConfig {
    fn default() -> Self {
        SampleConfig {
            context: 5,
            horizon: 5,
            min_goal: 1,
            max_goal: 20,
            min_action_goal: 0,
            max_action_goal: 10,
            step_size: StepSizeMode::Trajectory,
            min_step_size: 0.01,
            min_mean_step: 0.02,
            cut_backwards: true,
            bad_trajectory: BadTrajectoryPolicy::Skip,
            negative_prob: 0.0,
            backward_goal_prob: 0.0,
            start_padding: false,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{origin}: {message}")]
    Invalid { origin: String, message: String },
}

impl DataConfig {
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    #[allow(clippy::should_implement_trait)] // returns our error type, mirrors `from_file`
    pub fn from_str(text: &str) -> Result<Self, ConfigError> {
        Self::parse(text, "data config")
    }

    fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let mut cfg: DataConfig = toml::from_str(text).map_err(|e| ConfigError::Invalid {
            origin: origin.to_owned(),
            message: e.to_string(),
        })?;
        cfg.validate().map_err(|message| ConfigError::Invalid {
            origin: origin.to_owned(),
            message,
        })?;
        // Every reader of `end_slack` (the index, `check`, the evaluation) sees frames.
        for d in cfg.datasets.values_mut() {
            d.end_slack = d.end_slack_frames();
        }
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.datasets.is_empty() {
            return Err("no [datasets.<name>] table".into());
        }
        for (name, d) in &self.datasets {
            d.validate().map_err(|m| format!("dataset '{name}': {m}"))?;
        }
        Ok(())
    }

    /// The named dataset, or an error listing the known ones.
    pub fn dataset(&self, name: &str) -> Result<&DatasetConfig, String> {
        self.datasets.get(name).ok_or_else(|| {
            let known: Vec<&str> = self.datasets.keys().map(String::as_str).collect();
            format!(
                "no dataset '{name}' in the data config (known: {})",
                known.join(", ")
            )
        })
    }
}

impl DatasetConfig {
    pub fn validate(&self) -> Result<(), String> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if self.data_folder.as_os_str().is_empty() {
            return Err("data_folder is empty".into());
        }
        if !pos(self.processed_rate_hz) {
            return Err(format!(
                "processed_rate_hz = {} must be > 0",
                self.processed_rate_hz
            ));
        }
        if !pos(self.min_rate_hz) || self.min_rate_hz > self.processed_rate_hz {
            return Err(format!(
                "min_rate_hz = {} must be in (0, processed_rate_hz = {}]",
                self.min_rate_hz, self.processed_rate_hz
            ));
        }
        if !pos(self.metric_waypoint_spacing) {
            return Err(format!(
                "metric_waypoint_spacing = {} must be > 0",
                self.metric_waypoint_spacing
            ));
        }
        if let Some(s) = self.end_slack_s {
            if !(s.is_finite() && s >= 0.0) {
                return Err(format!("end_slack_s = {s} must be ≥ 0"));
            }
            let frames = self.end_slack_frames();
            if self.end_slack != 0 && self.end_slack != frames {
                return Err(format!(
                    "end_slack = {} and end_slack_s = {s} ({frames} frames at {} Hz) disagree: \
                     give one of them",
                    self.end_slack, self.processed_rate_hz
                ));
            }
        }
        for (name, v) in [
            ("depth_unit_m", self.depth_unit_m),
            ("depth_max_m", self.depth_max_m),
        ] {
            if !pos(v) {
                return Err(format!("{name} = {v} must be > 0"));
            }
        }
        Ok(())
    }

    /// `end_slack` in frames at the processed rate: `⌈end_slack_s · rate⌉` when seconds are
    /// given, else `end_slack`.
    pub fn end_slack_frames(&self) -> usize {
        match self.end_slack_s {
            Some(s) if s.is_finite() && s > 0.0 => {
                (s * self.processed_rate_hz - 1e-9).ceil().max(0.0) as usize
            }
            Some(_) => 0,
            None => self.end_slack,
        }
    }

    /// How `depth16` counts become [0, 1].
    pub fn depth_scale(&self) -> DepthScale {
        DepthScale {
            unit_m: self.depth_unit_m,
            max_m: self.depth_max_m,
        }
    }

    /// The spacings s whose effective rate `processed_rate_hz / s` lies in
    /// [min_rate_hz, processed_rate_hz]: always 1, 2, …, ⌊processed/min⌋.
    pub fn spacings(&self) -> Vec<usize> {
        let max = (self.processed_rate_hz / self.min_rate_hz * (1.0 + 1e-9)).floor() as usize;
        (1..=max.max(1)).collect()
    }

    /// Largest spacing of the set.
    pub fn max_spacing(&self) -> usize {
        self.spacings().last().copied().unwrap_or(1)
    }

    pub fn rate_hz(&self, spacing: usize) -> f64 {
        self.processed_rate_hz / spacing as f64
    }
}

impl SampleConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.context < 1 {
            return Err("context must be ≥ 1".into());
        }
        if self.horizon < 1 {
            return Err("horizon must be ≥ 1".into());
        }
        if self.min_goal < 1 || self.min_goal > self.max_goal {
            return Err(format!(
                "goal range [{}, {}] must satisfy 1 ≤ min_goal ≤ max_goal (no negative goals)",
                self.min_goal, self.max_goal
            ));
        }
        if !(self.min_step_size.is_finite() && self.min_step_size > 0.0) {
            return Err(format!(
                "min_step_size = {} must be > 0",
                self.min_step_size
            ));
        }
        if !(0.0..1.0).contains(&self.negative_prob) {
            return Err(format!(
                "negative_prob = {} must be in [0, 1)",
                self.negative_prob
            ));
        }
        if !(0.0..1.0).contains(&self.backward_goal_prob) {
            return Err(format!(
                "backward_goal_prob = {} must be in [0, 1)",
                self.backward_goal_prob
            ));
        }
        if !(self.min_mean_step.is_finite() && self.min_mean_step >= 0.0) {
            return Err(format!(
                "min_mean_step = {} must be ≥ 0",
                self.min_mean_step
            ));
        }
        if self.min_action_goal >= self.max_action_goal {
            return Err(format!(
                "action goal bounds {} < g < {} admit no goal",
                self.min_action_goal, self.max_action_goal
            ));
        }
        Ok(())
    }

    /// Fewest frames a trajectory needs for one sample at every spacing up to `max_spacing`
    /// (the index only offers current frames where all of them fit):
    /// t ≥ (k−1)·s_max and t + ℓ·s_max < T − end_slack.
    pub fn min_frames(&self, end_slack: usize, max_spacing: usize) -> usize {
        (self.context - 1 + self.horizon) * max_spacing.max(1) + end_slack + 1
    }

    /// Whether the action loss counts for goal offset `g` at normalized distance `distance`.
    pub fn action_mask(&self, g: usize, distance: f64) -> bool {
        self.min_action_goal < g && g < self.max_action_goal && distance > 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RECON: &str = r#"
[datasets.recon]
data_folder = "recon"
split_folder = "data_splits/recon"
processed_rate_hz = 4.0
min_rate_hz = 2.0
metric_waypoint_spacing = 0.25
end_slack = 3
image_kind = "rgb"
"#;

    #[test]
    fn parses_the_shared_format() {
        let c = DataConfig::from_str(RECON).unwrap();
        let r = &c.datasets["recon"];
        assert_eq!(r.end_slack, 3);
        assert_eq!(r.image_kind, ImageKind::Rgb);
        assert_eq!(r.spacings(), vec![1, 2]);
    }

    #[test]
    fn unknown_field_is_named() {
        let bad = RECON.replace("end_slack = 3", "end_slak = 3");
        let e = DataConfig::from_str(&bad).unwrap_err().to_string();
        assert!(e.contains("end_slak"), "{e}");
    }

    #[test]
    fn invalid_rates_name_dataset_and_field() {
        let bad = RECON.replace("min_rate_hz = 2.0", "min_rate_hz = 5.0");
        let e = DataConfig::from_str(&bad).unwrap_err().to_string();
        assert!(e.contains("recon") && e.contains("min_rate_hz"), "{e}");
        let bad = RECON.replace("image_kind = \"rgb\"", "image_kind = \"ir\"");
        assert!(DataConfig::from_str(&bad).is_err());
    }

    #[test]
    fn spacing_sets_of_the_papers_rates() {
        let ds = |p: f64, m: f64| DatasetConfig {
            data_folder: "x".into(),
            split_folder: "y".into(),
            processed_rate_hz: p,
            min_rate_hz: m,
            metric_waypoint_spacing: 0.1,
            end_slack: 0,
            end_slack_s: None,
            image_kind: ImageKind::Rgb,
            depth_unit_m: 0.001,
            depth_max_m: 10.0,
        };
        // 12 Hz down to 2 Hz: 12/6 = 2 is in, 12/7 ≈ 1.71 is out.
        assert_eq!(ds(12.0, 2.0).spacings(), vec![1, 2, 3, 4, 5, 6]);
        // GoStanford 3 Hz down to 1.5 Hz.
        assert_eq!(ds(3.0, 1.5).spacings(), vec![1, 2]);
        assert_eq!(ds(4.0, 4.0).spacings(), vec![1]);
        // 10 Hz to 3.3 Hz: 10/3 = 3.33 ≥ 3.3 in, 10/4 out.
        assert_eq!(ds(10.0, 3.3).spacings(), vec![1, 2, 3]);
    }

    #[test]
    fn end_slack_in_seconds_scales_with_the_rate() {
        // ViNT's 3 frames at 4 Hz = 0.75 s: 3 frames at 4 Hz, 9 at 12 Hz, ⌈2.25⌉ = 3 at 3 Hz.
        let at = |rate: f64| {
            let text = RECON
                .replace("end_slack = 3", "end_slack_s = 0.75")
                .replace(
                    "processed_rate_hz = 4.0",
                    &format!("processed_rate_hz = {rate:?}"),
                );
            DataConfig::from_str(&text).unwrap().datasets["recon"].end_slack
        };
        assert_eq!((at(4.0), at(12.0), at(3.0)), (3, 9, 3));
        // Both given and agreeing is fine; disagreeing names both fields.
        let both = RECON.replace("end_slack = 3", "end_slack = 3\nend_slack_s = 0.75");
        assert_eq!(
            DataConfig::from_str(&both).unwrap().datasets["recon"].end_slack,
            3
        );
        let bad = RECON.replace("end_slack = 3", "end_slack = 3\nend_slack_s = 2.0");
        let e = DataConfig::from_str(&bad).unwrap_err().to_string();
        assert!(e.contains("end_slack_s") && e.contains("disagree"), "{e}");
    }

    #[test]
    fn depth_scale_defaults_and_validation() {
        let c = DataConfig::from_str(RECON).unwrap();
        let d = c.datasets["recon"].depth_scale();
        assert_eq!((d.unit_m, d.max_m), (0.001, 10.0));
        let bad = RECON.replace(
            "image_kind = \"rgb\"",
            "image_kind = \"depth16\"\ndepth_max_m = 0",
        );
        let e = DataConfig::from_str(&bad).unwrap_err().to_string();
        assert!(e.contains("depth_max_m"), "{e}");
    }

    #[test]
    fn action_mask_bounds_are_strict() {
        let c = SampleConfig::default();
        // 0 < g < 10, and never for a goal at the robot's own position.
        assert!(!c.action_mask(10, 3.0) && c.action_mask(9, 3.0) && c.action_mask(1, 0.1));
        assert!(!c.action_mask(1, 0.0));
        let c = SampleConfig {
            min_action_goal: 2,
            ..SampleConfig::default()
        };
        assert!(!c.action_mask(2, 1.0) && c.action_mask(3, 1.0));
        let none = SampleConfig {
            min_action_goal: 10,
            ..SampleConfig::default()
        };
        assert!(none.validate().is_err());
    }

    #[test]
    fn sample_config_defaults_and_partial_toml() {
        let c: SampleConfig = toml::from_str("step_size = \"dataset_constant\"").unwrap();
        assert_eq!(c.step_size, StepSizeMode::DatasetConstant);
        assert_eq!(
            (c.context, c.horizon, c.max_goal, c.max_action_goal),
            (5, 5, 20, 10)
        );
        assert_eq!(c.min_frames(3, 1), 13);
        // Every spacing up to 2 must fit: 4·2 before t, 5·2 after it, 3 slack frames.
        assert_eq!(c.min_frames(3, 2), 22);
        assert_eq!((c.min_mean_step, c.min_action_goal), (0.02, 0));
        assert!(c.cut_backwards);
        assert!(toml::from_str::<SampleConfig>("horizn = 3").is_err());
        let bad = SampleConfig {
            min_goal: 0,
            ..SampleConfig::default()
        };
        assert!(bad.validate().is_err());
    }
}
