//! `vista-data convert`: raw recordings → GNM folders at any rate up to the camera's own.
//!
//! The public GNM release is sampled at 4 Hz, too coarse for the paper's 2–12 Hz resampling,
//! so the raw releases are converted here, following visualnav-transformer's
//! `process_bags.py` / `process_recon.py` and their per-dataset topic config:
//! - [`rosbag`]: a ROS 1 bag (v2.0) reader; [`msgs`]: the message types read from it;
//! - [`bags`]: `convert rosbag` (SCAND, SACSoN, TartanDrive, LoCoBot or any topics);
//! - [`recon`]: `convert recon` (RECON's HDF5 files, every row at RECON's rate);
//! - [`rate`]: which images become frames, with which held pose (the GNM rules);
//! - [`imaging`]: decoding, crop and resize; [`output`]: the staged, renamed output.

pub mod bags;
pub mod imaging;
pub mod msgs;
pub mod output;
pub mod rate;
pub mod recon;
pub mod rosbag;

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::data::config::SampleConfig;
pub use rate::Drops;

#[derive(Debug, thiserror::Error)]
pub enum ConvertError {
    #[error(transparent)]
    Bag(#[from] rosbag::BagError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Write { path: PathBuf, message: String },
    #[error("{path}: none of the {role} topics {wanted:?} has messages; the bag has: {available}")]
    MissingTopic {
        path: PathBuf,
        role: &'static str,
        wanted: Vec<String>,
        available: String,
    },
    #[error("{path}: topic {topic} has type {found}, not {expected}")]
    WrongType {
        path: PathBuf,
        topic: String,
        found: String,
        expected: String,
    },
    #[error("{path}: topic {topic}, message {index}: {message}")]
    BadMessage {
        path: PathBuf,
        topic: String,
        index: usize,
        message: String,
    },
    #[error("{path}: {field}: {message}")]
    BadField {
        path: PathBuf,
        field: String,
        message: String,
    },
    #[error("{0} exists; pass --force to replace it")]
    Exists(PathBuf),
    #[error("{0}")]
    Invalid(String),
}

impl ConvertError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        ConvertError::Io {
            path: path.to_owned(),
            source,
        }
    }
}

/// A `--resize` value: `WxH`, or `none` to keep the size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SizeArg(pub Option<(u32, u32)>);

impl std::str::FromStr for SizeArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        parse_pair(s, 'x', "WxH, e.g. 160x120").map(SizeArg)
    }
}

/// A `--crop-aspect` value: `W:H`, or `none` for no crop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AspectArg(pub Option<(u32, u32)>);

impl std::str::FromStr for AspectArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        parse_pair(s, ':', "W:H, e.g. 4:3").map(AspectArg)
    }
}

fn parse_pair(s: &str, sep: char, form: &str) -> Result<Option<(u32, u32)>, String> {
    if s == "none" {
        return Ok(None);
    }
    let bad = || format!("'{s}': expected {form}, or none");
    let (a, b) = s.split_once(sep).ok_or_else(bad)?;
    let (a, b): (u32, u32) = (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
    if a == 0 || b == 0 {
        return Err(bad());
    }
    Ok(Some((a, b)))
}

/// Options shared by both converters: where to write, at what rate, and the cleaning rules.
#[derive(Debug, Clone, clap::Args)]
pub struct OutputArgs {
    /// Data root to write: <out>/<dataset>/, <out>/data_splits/<dataset>/ and the dataset's
    /// entry in <out>/data_config.toml (other entries are kept).
    #[arg(long)]
    pub out: PathBuf,
    /// Output rate in Hz (default: the camera's native rate; above it is an error).
    #[arg(long)]
    pub rate: Option<f64>,
    /// min_rate_hz of the data config: training resamples down to it (default 2 Hz, or the
    /// rate if lower; the paper trains 12 → 2 Hz).
    #[arg(long)]
    pub min_rate: Option<f64>,
    /// Split a trajectory where images are more than this many seconds apart (default 3/rate).
    #[arg(long)]
    pub max_gap: Option<f64>,
    /// Drop pieces with fewer frames (default: what one training sample needs at every
    /// spacing, so `vista-data check` passes the output).
    #[arg(long)]
    pub min_frames: Option<usize>,
    /// Seconds at a trajectory's end never used as current frames (default: the dataset's).
    #[arg(long)]
    pub end_slack_s: Option<f64>,
    /// Resize frames to WxH, or `none` (default: the dataset's GNM script).
    #[arg(long)]
    pub resize: Option<SizeArg>,
    /// Centre crop to W:H before resizing, or `none` (default: the dataset's GNM script).
    #[arg(long)]
    pub crop_aspect: Option<AspectArg>,
    /// JPEG quality of re-encoded frames (JPEGs that need no change are copied as they are).
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
    /// Seed of the 80/20 train/test split.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 0.8)]
    pub train_fraction: f64,
    /// Replace an existing <out>/<dataset> (only once the new one is complete).
    #[arg(long)]
    pub force: bool,
    /// Skip inputs that cannot be read (listed in the summary) instead of stopping.
    #[arg(long)]
    pub skip_bad: bool,
}

/// The rate-dependent settings once the rate is known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resolved {
    pub rate_hz: f64,
    pub min_rate_hz: f64,
    pub max_gap_s: f64,
    pub min_frames: usize,
    pub end_slack_s: f64,
}

impl OutputArgs {
    /// Settle the defaults at `rate_hz` for a dataset whose end slack is `end_slack_s`.
    pub fn resolve(&self, rate_hz: f64, end_slack_s: f64) -> Result<Resolved, ConvertError> {
        let end_slack_s = self.end_slack_s.unwrap_or(end_slack_s);
        let min_rate_hz = self.min_rate.unwrap_or(2.0f64.min(rate_hz));
        let entry = output::Entry {
            processed_rate_hz: rate_hz,
            min_rate_hz,
            metric_waypoint_spacing: 1.0,
            end_slack_s,
        };
        let ds = entry.dataset_config("x");
        ds.validate().map_err(|m| {
            ConvertError::Invalid(format!(
                "--rate {rate_hz} / --min-rate / --end-slack-s: {m}"
            ))
        })?;
        let min_frames = self.min_frames.unwrap_or_else(|| {
            SampleConfig::default().min_frames(ds.end_slack_frames(), ds.max_spacing())
        });
        let max_gap_s = self.max_gap.unwrap_or(3.0 / rate_hz);
        if !(max_gap_s.is_finite() && max_gap_s > 0.0) {
            return Err(ConvertError::Invalid(format!(
                "--max-gap {max_gap_s} must be > 0"
            )));
        }
        Ok(Resolved {
            rate_hz,
            min_rate_hz,
            max_gap_s,
            min_frames,
            end_slack_s,
        })
    }

    pub fn image_options(
        &self,
        crop: Option<(u32, u32)>,
        resize: Option<(u32, u32)>,
    ) -> imaging::ImageOptions {
        imaging::ImageOptions {
            crop_aspect: self.crop_aspect.map_or(crop, |a| a.0),
            resize: self.resize.map_or(resize, |s| s.0),
            quality: self.jpeg_quality.clamp(1, 100),
        }
    }
}

/// What a converter gathered before writing its dataset's entry.
pub struct Converted {
    pub inputs: usize,
    pub skipped: Vec<(PathBuf, String)>,
    pub truncated: Vec<(PathBuf, String)>,
    pub native_rate_hz: f64,
    pub pieces: Vec<Vec<rate::Frame>>,
    pub drops: Drops,
}

/// The end both converters share once every trajectory is staged: the data-config entry with
/// the measured spacing, the split and the rename into place, and the summary.
pub fn finish(
    staging: output::Staging,
    out: &OutputArgs,
    dataset: &str,
    r: &Resolved,
    c: Converted,
    start: std::time::Instant,
) -> Result<Summary, ConvertError> {
    let entry = output::Entry {
        processed_rate_hz: r.rate_hz,
        min_rate_hz: r.min_rate_hz,
        metric_waypoint_spacing: measured_spacing(&c.pieces),
        end_slack_s: r.end_slack_s,
    };
    let spacings = entry.dataset_config(dataset).spacings();
    let data_config = staging.finish(&entry, out.seed, out.train_fraction)?;
    let frames: usize = c.pieces.iter().map(Vec::len).sum();
    Ok(Summary {
        dataset: dataset.to_owned(),
        out: out.out.clone(),
        inputs: c.inputs,
        skipped: c.skipped,
        truncated: c.truncated,
        native_rate_hz: c.native_rate_hz,
        rate_hz: r.rate_hz,
        trajectories: c.pieces.len(),
        frames,
        hours: frames as f64 / r.rate_hz / 3600.0,
        metric_waypoint_spacing: entry.metric_waypoint_spacing,
        spacings,
        drops: c.drops,
        data_config,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// What a conversion did.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub dataset: String,
    pub out: PathBuf,
    pub inputs: usize,
    /// Inputs left out with `--skip-bad`: (file, reason).
    pub skipped: Vec<(PathBuf, String)>,
    /// Inputs read only up to a cut (`--allow-truncated`): (file, what was wrong).
    pub truncated: Vec<(PathBuf, String)>,
    pub native_rate_hz: f64,
    pub rate_hz: f64,
    pub trajectories: usize,
    pub frames: usize,
    pub hours: f64,
    pub metric_waypoint_spacing: f64,
    pub spacings: Vec<usize>,
    pub drops: Drops,
    pub data_config: PathBuf,
    pub seconds: f64,
}

impl Summary {
    pub fn frames_per_second(&self) -> f64 {
        self.frames as f64 / self.seconds.max(1e-9)
    }
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let d = &self.drops;
        writeln!(
            f,
            "{}: {} inputs → {} at {:.3} Hz (native {:.3} Hz; spacings {:?})",
            self.dataset,
            self.inputs,
            self.out.join(&self.dataset).display(),
            self.rate_hz,
            self.native_rate_hz,
            self.spacings
        )?;
        writeln!(
            f,
            "  {} trajectories, {} frames, {:.3} hours; measured metric_waypoint_spacing {:.4} m",
            self.trajectories, self.frames, self.hours, self.metric_waypoint_spacing
        )?;
        writeln!(
            f,
            "  dropped pieces: {} too short ({} frames), {} standing still ({} frames)",
            d.too_short_pieces, d.too_short_frames, d.stationary_pieces, d.stationary_frames
        )?;
        writeln!(
            f,
            "  dropped frames: {} before the first odometry, {} with stale odometry, {} repeated \
             stamps; {} left out by the rate",
            d.before_odometry, d.stale_odometry, d.repeated_stamp, d.downsampled
        )?;
        writeln!(
            f,
            "  cuts: {} at time gaps, {} at backward motion",
            d.gap_splits, d.backward_cuts
        )?;
        for (p, why) in &self.truncated {
            writeln!(
                f,
                "  truncated input read up to its cut: {}: {why}",
                p.display()
            )?;
        }
        for (p, why) in &self.skipped {
            writeln!(f, "  skipped {}: {why}", p.display())?;
        }
        writeln!(f, "  data config: {}", self.data_config.display())?;
        write!(
            f,
            "  {:.1} s, {:.0} frames/s",
            self.seconds,
            self.frames_per_second()
        )
    }
}

/// Files under `inputs` (files as given, folders searched recursively) whose extension is
/// one of `exts`, sorted.
pub fn find_inputs(inputs: &[PathBuf], exts: &[&str]) -> Result<Vec<PathBuf>, ConvertError> {
    fn walk(dir: &Path, exts: &[&str], out: &mut Vec<PathBuf>) -> Result<(), ConvertError> {
        for e in std::fs::read_dir(dir).map_err(|e| ConvertError::io(dir, e))? {
            let p = e.map_err(|e| ConvertError::io(dir, e))?.path();
            if p.is_dir() {
                walk(&p, exts, out)?;
            } else if p
                .extension()
                .is_some_and(|x| exts.iter().any(|e| x.eq_ignore_ascii_case(e)))
            {
                out.push(p);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    for i in inputs {
        if i.is_dir() {
            walk(i, exts, &mut out)?;
        } else if i.exists() {
            out.push(i.clone());
        } else {
            return Err(ConvertError::io(
                i,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
            ));
        }
    }
    out.sort();
    out.dedup();
    if out.is_empty() {
        return Err(ConvertError::Invalid(format!(
            "no .{} files in {:?}",
            exts.join("/."),
            inputs
        )));
    }
    Ok(out)
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn bar(len: u64, what: &str, bytes: bool) -> ProgressBar {
    let b = ProgressBar::new(len);
    let counts = if bytes {
        "{bytes}/{total_bytes}"
    } else {
        "{pos}/{len}"
    };
    b.set_style(
        ProgressStyle::with_template(&format!(
            "{{spinner}} {what} [{{bar:30}}] {counts}  {{msg}}  ETA {{eta}}"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    );
    b.enable_steady_tick(Duration::from_millis(200));
    b
}

/// Frame `(pos, yaw)` pooled step statistics over pieces: the measured spacing (m / frame).
pub fn measured_spacing(pieces: &[Vec<rate::Frame>]) -> f64 {
    let (sum, n) = pieces
        .iter()
        .map(|p| rate::step_sum(p))
        .fold((0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_and_aspect_arguments() {
        assert_eq!("160x120".parse::<SizeArg>().unwrap().0, Some((160, 120)));
        assert_eq!("none".parse::<SizeArg>().unwrap().0, None);
        assert!("160:120".parse::<SizeArg>().unwrap_err().contains("WxH"));
        assert_eq!("4:3".parse::<AspectArg>().unwrap().0, Some((4, 3)));
        assert!("0:3".parse::<AspectArg>().is_err());
    }
}
