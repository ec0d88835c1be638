//! Train/test splits in the GNM convention: `<root>/<split_folder>/{train,test}/traj_names.txt`,
//! one trajectory folder name per line.

use std::path::{Path, PathBuf};

use super::config::DatasetConfig;
use super::trajectory::TRAJ_DATA;
use crate::rng::SplitMix64;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    Train,
    Test,
    /// Every trajectory folder, ignoring split files.
    All,
}

impl Split {
    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
            Split::All => "all",
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "train" => Ok(Split::Train),
            "test" => Ok(Split::Test),
            "all" => Ok(Split::All),
            other => Err(format!("unknown split '{other}' (train, test or all)")),
        }
    }
}

/// `<root>/<split_folder>/<split>/traj_names.txt` (None for `Split::All`).
pub fn split_file(root: &Path, ds: &DatasetConfig, split: Split) -> Option<PathBuf> {
    match split {
        Split::All => None,
        s => Some(
            root.join(&ds.split_folder)
                .join(s.as_str())
                .join("traj_names.txt"),
        ),
    }
}

/// Sub-folders of `<root>/<data_folder>` that hold a `traj_data.pkl`, sorted by name (the rule
/// of the GNM split script; folders without poses are `check`'s business).
pub fn trajectory_folders(root: &Path, ds: &DatasetConfig) -> std::io::Result<Vec<String>> {
    let dir = root.join(&ds.data_folder);
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&dir).map_err(|e| annotate(&dir, e))? {
        let entry = entry.map_err(|e| annotate(&dir, e))?;
        if entry.path().join(TRAJ_DATA).is_file() {
            names.push(entry.file_name().to_string_lossy().into_owned());
        }
    }
    names.sort();
    Ok(names)
}

fn annotate(path: &Path, e: std::io::Error) -> std::io::Error {
    std::io::Error::new(e.kind(), format!("{}: {e}", path.display()))
}

/// Names listed in a split file: one per line, surrounding blanks and empty lines ignored.
pub fn read_names(path: &Path) -> std::io::Result<Vec<String>> {
    let text = std::fs::read_to_string(path).map_err(|e| annotate(path, e))?;
    Ok(text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(str::to_owned)
        .collect())
}

/// The trajectory names of a split; a missing split file is an error that says how to make one.
pub fn trajectory_names(
    root: &Path,
    ds: &DatasetConfig,
    split: Split,
) -> std::io::Result<Vec<String>> {
    match split_file(root, ds, split) {
        None => trajectory_folders(root, ds),
        Some(path) if !path.is_file() => Err(std::io::Error::new(
            std::io::ErrorKind::NotFound,
            format!(
                "{}: no split file (create splits with `vista-data split <root> --dataset NAME`)",
                path.display()
            ),
        )),
        Some(path) => read_names(&path),
    }
}

/// Shuffle `names` with the dataset's own seeded stream and cut: the first
/// ⌊train_fraction · n⌋ are train (as the GNM split script does), the rest test.
pub fn make_split(
    names: &[String],
    seed: u64,
    dataset: &str,
    train_fraction: f64,
) -> (Vec<String>, Vec<String>) {
    let mut v = names.to_vec();
    v.sort();
    SplitMix64::named(seed, dataset).shuffle(&mut v);
    let cut = ((train_fraction.clamp(0.0, 1.0) * v.len() as f64) + 1e-9).floor() as usize;
    let test = v.split_off(cut.min(v.len()));
    (v, test)
}

/// Write `train` and `test` split files for a dataset. Refuses to replace existing ones unless
/// `force`, since a changed split leaks test trajectories into training.
pub fn write_split(
    root: &Path,
    name: &str,
    ds: &DatasetConfig,
    seed: u64,
    train_fraction: f64,
    force: bool,
) -> anyhow::Result<(Vec<String>, Vec<String>)> {
    let names = trajectory_folders(root, ds)?;
    if names.is_empty() {
        anyhow::bail!(
            "dataset '{name}': no trajectory folders with {TRAJ_DATA} under {}",
            root.join(&ds.data_folder).display()
        );
    }
    let (train, test) = make_split(&names, seed, name, train_fraction);
    for (split, list) in [(Split::Train, &train), (Split::Test, &test)] {
        let path = split_file(root, ds, split).expect("train/test have files");
        if path.exists() && !force {
            anyhow::bail!("{} exists; pass --force to replace it", path.display());
        }
        std::fs::create_dir_all(path.parent().expect("has a parent"))?;
        let mut text = list.join("\n");
        text.push('\n');
        std::fs::write(&path, text).map_err(|e| annotate(&path, e))?;
    }
    Ok((train, test))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_is_seeded_disjoint_and_80_20() {
        let names: Vec<String> = (0..11).map(|i| format!("t{i}")).collect();
        let (a, b) = make_split(&names, 7, "recon", 0.8);
        assert_eq!((a.len(), b.len()), (8, 3)); // ⌊0.8 · 11⌋ = 8
        let mut all: Vec<String> = a.iter().chain(&b).cloned().collect();
        all.sort();
        let mut sorted = names.clone();
        sorted.sort();
        assert_eq!(all, sorted);
        // Same seed, same split whatever the input order; another seed differs.
        let mut rev = names.clone();
        rev.reverse();
        assert_eq!(make_split(&rev, 7, "recon", 0.8), (a.clone(), b.clone()));
        assert_ne!(make_split(&names, 8, "recon", 0.8).0, a);
    }
}
