//! Writing a converted dataset so that nothing half-written ever looks complete: everything
//! goes to `<out>/.<dataset>.converting/` first (trajectory folders, then splits), and only a
//! finished conversion is renamed into place — the dataset folder, its splits, then the data
//! config (itself written to a temporary file and renamed). A conversion that fails or is
//! interrupted leaves only the `.converting` folder, which is removed on error and replaced by
//! the next run.

use std::path::{Path, PathBuf};

use super::rate::Frame;
use super::ConvertError;
use crate::data::config::{DataConfig, DatasetConfig, ImageKind};
use crate::data::synth::npy_pickle::write_traj_data;
use crate::data::{split, DEFAULT_CONFIG_NAME};

/// The rate-aware `[datasets.<name>]` entry a conversion writes.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    pub processed_rate_hz: f64,
    pub min_rate_hz: f64,
    /// Measured: mean metres between consecutive written frames.
    pub metric_waypoint_spacing: f64,
    pub end_slack_s: f64,
}

impl Entry {
    /// The loader's view of the entry (paths relative to the data root).
    pub fn dataset_config(&self, name: &str) -> DatasetConfig {
        DatasetConfig {
            data_folder: name.into(),
            split_folder: Path::new("data_splits").join(name),
            processed_rate_hz: self.processed_rate_hz,
            min_rate_hz: self.min_rate_hz,
            metric_waypoint_spacing: self.metric_waypoint_spacing,
            end_slack: 0,
            end_slack_s: Some(self.end_slack_s),
            image_kind: ImageKind::Rgb,
            depth_unit_m: 0.001,
            depth_max_m: 10.0,
        }
    }

    fn table(&self, name: &str) -> toml::Table {
        let mut t = toml::Table::new();
        let mut put = |k: &str, v: toml::Value| {
            t.insert(k.into(), v);
        };
        put("data_folder", name.into());
        put("split_folder", format!("data_splits/{name}").into());
        put(
            "processed_rate_hz",
            round(self.processed_rate_hz, 1e6).into(),
        );
        put("min_rate_hz", round(self.min_rate_hz, 1e6).into());
        put(
            "metric_waypoint_spacing",
            round(self.metric_waypoint_spacing, 1e6).into(),
        );
        put("end_slack_s", round(self.end_slack_s, 1e6).into());
        put("image_kind", "rgb".into());
        t
    }
}

fn round(x: f64, scale: f64) -> f64 {
    (x * scale).round() / scale
}

/// An existing `<out>/<name>` is an error unless `force` (checked before any work is done).
pub fn refuse_existing(out: &Path, name: &str, force: bool) -> Result<(), ConvertError> {
    let target = out.join(name);
    if target.exists() && !force {
        return Err(ConvertError::Exists(target));
    }
    Ok(())
}

/// A conversion being written.
pub struct Staging {
    out: PathBuf,
    name: String,
    tmp: PathBuf,
    done: bool,
}

impl Staging {
    /// Start writing dataset `name` under `out`; an existing `<out>/<name>` is an error unless
    /// `force` (then it is replaced when the conversion finishes, not before).
    pub fn new(out: &Path, name: &str, force: bool) -> Result<Staging, ConvertError> {
        refuse_existing(out, name, force)?;
        let tmp = out.join(format!(".{name}.converting"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(|e| ConvertError::io(&tmp, e))?;
        }
        std::fs::create_dir_all(tmp.join(name)).map_err(|e| ConvertError::io(&tmp, e))?;
        Ok(Staging {
            out: out.to_owned(),
            name: name.to_owned(),
            tmp,
            done: false,
        })
    }

    /// The (created) staging folder of trajectory `traj`.
    pub fn traj_dir(&self, traj: &str) -> Result<PathBuf, ConvertError> {
        let d = self.tmp.join(&self.name).join(traj);
        std::fs::create_dir_all(&d).map_err(|e| ConvertError::io(&d, e))?;
        Ok(d)
    }

    /// `traj_data.pkl` of a trajectory, from its planned frames.
    pub fn write_poses(&self, traj: &str, frames: &[Frame]) -> Result<(), ConvertError> {
        let path = self.traj_dir(traj)?.join("traj_data.pkl");
        let pos: Vec<[f64; 2]> = frames.iter().map(|f| f.pos).collect();
        let yaw: Vec<f64> = frames.iter().map(|f| f.yaw).collect();
        write_traj_data(&path, &pos, &yaw).map_err(|e| ConvertError::Write {
            path,
            message: format!("{e:#}"),
        })
    }

    /// Write the splits, move everything into place and update `<out>/data_config.toml`.
    /// Returns the data config's path.
    pub fn finish(
        mut self,
        entry: &Entry,
        seed: u64,
        train_fraction: f64,
    ) -> Result<PathBuf, ConvertError> {
        let ds = entry.dataset_config(&self.name);
        ds.validate()
            .map_err(|m| ConvertError::Invalid(format!("data config entry: {m}")))?;
        split::write_split(&self.tmp, &self.name, &ds, seed, train_fraction, true).map_err(
            |e| ConvertError::Write {
                path: self.tmp.join(&ds.split_folder),
                message: format!("{e:#}"),
            },
        )?;
        let config_path = self.out.join(DEFAULT_CONFIG_NAME);
        let existing = match std::fs::read_to_string(&config_path) {
            Ok(s) => Some(s),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(ConvertError::io(&config_path, e)),
        };
        let text = merged_config(existing.as_deref(), &self.name, entry)
            .map_err(|m| ConvertError::Invalid(format!("{}: {m}", config_path.display())))?;
        // Into place: data, then splits, then the config that makes them visible.
        self.replace(
            &self.tmp.join(&self.name),
            &self.out.join(&self.name),
            "data",
        )?;
        let splits = Path::new("data_splits").join(&self.name);
        self.replace(&self.tmp.join(&splits), &self.out.join(&splits), "splits")?;
        let tmp_config = self.tmp.join(DEFAULT_CONFIG_NAME);
        std::fs::write(&tmp_config, text).map_err(|e| ConvertError::io(&tmp_config, e))?;
        std::fs::rename(&tmp_config, &config_path)
            .map_err(|e| ConvertError::io(&config_path, e))?;
        self.done = true;
        std::fs::remove_dir_all(&self.tmp).map_err(|e| ConvertError::io(&self.tmp, e))?;
        Ok(config_path)
    }

    /// Rename `from` to `to`, moving an existing `to` aside into the staging folder first.
    fn replace(&self, from: &Path, to: &Path, what: &str) -> Result<(), ConvertError> {
        if to.exists() {
            let aside = self.tmp.join(format!("replaced-{what}"));
            std::fs::rename(to, &aside).map_err(|e| ConvertError::io(to, e))?;
        }
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent).map_err(|e| ConvertError::io(parent, e))?;
        }
        std::fs::rename(from, to).map_err(|e| ConvertError::io(to, e))
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

/// `existing` (a data config or None) with `[datasets.<name>]` set to `entry`; other datasets
/// are kept (comments of an existing file are not).
pub fn merged_config(existing: Option<&str>, name: &str, entry: &Entry) -> Result<String, String> {
    let (mut root, header) = match existing {
        Some(text) => (
            toml::from_str::<toml::Table>(text).map_err(|e| e.to_string())?,
            String::new(),
        ),
        None => (
            toml::Table::new(),
            "# Written by `vista-data convert`: datasets converted from raw recordings.\n\
             # metric_waypoint_spacing is the measured mean metres per frame at \
             processed_rate_hz.\n\n"
                .to_string(),
        ),
    };
    let datasets = root
        .entry("datasets")
        .or_insert_with(|| toml::Table::new().into());
    let Some(datasets) = datasets.as_table_mut() else {
        return Err("'datasets' is not a table".into());
    };
    datasets.insert(name.into(), entry.table(name).into());
    let text = header + &toml::to_string(&root).map_err(|e| e.to_string())?;
    DataConfig::from_str(&text).map_err(|e| e.to_string())?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merging_keeps_other_datasets_and_replaces_this_one() {
        let e = Entry {
            processed_rate_hz: 12.0,
            min_rate_hz: 2.0,
            metric_waypoint_spacing: 0.0834,
            end_slack_s: 0.0,
        };
        let fresh = merged_config(None, "scand", &e).unwrap();
        let c = DataConfig::from_str(&fresh).unwrap();
        assert_eq!(c.datasets["scand"].spacings(), vec![1, 2, 3, 4, 5, 6]);
        let other = fresh.replace("scand", "sacson");
        let e4 = Entry {
            processed_rate_hz: 4.0,
            ..e.clone()
        };
        let both = merged_config(Some(&other), "scand", &e4).unwrap();
        let c = DataConfig::from_str(&both).unwrap();
        assert_eq!(c.datasets.len(), 2);
        assert_eq!(c.datasets["scand"].spacings(), vec![1, 2]);
        assert!(merged_config(Some("datasets = 3"), "x", &e).is_err());
    }
}
