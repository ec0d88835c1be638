//! Output in the GNM layout, so the project's loader reads synthetic and real data alike:
//! `<root>/<dataset>/<traj>/{0.jpg … (T−1).jpg, traj_data.pkl}`,
//! `<root>/data_splits/<dataset>/{train,test}/traj_names.txt` and `<root>/data_config.toml`.

use std::fs;
use std::io::BufWriter;
use std::path::Path;

use anyhow::Context;
use image::codecs::jpeg::JpegEncoder;
use image::RgbImage;

use super::npy_pickle::write_traj_data;
use crate::rng::SplitMix64;
use crate::sim::Pose;

/// One dataset's entry in `data_config.toml`.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetConfig {
    pub name: String,
    pub processed_rate_hz: f64,
    pub min_rate_hz: f64,
    pub metric_waypoint_spacing: f64,
}

/// Writes a trajectory folder: frame `i` is `render(poses[i])` as `i.jpg`, and the poses go to
/// `traj_data.pkl`. Frames are rendered one at a time, so memory stays flat for long drives.
pub fn write_trajectory(
    dir: &Path,
    poses: &[Pose],
    quality: u8,
    render: impl Fn(Pose) -> RgbImage,
) -> anyhow::Result<()> {
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (i, &p) in poses.iter().enumerate() {
        write_jpeg(&dir.join(format!("{i}.jpg")), &render(p), quality)?;
    }
    let position: Vec<[f64; 2]> = poses.iter().map(|p| [p.x, p.y]).collect();
    let yaw: Vec<f64> = poses.iter().map(|p| p.yaw).collect();
    write_traj_data(&dir.join("traj_data.pkl"), &position, &yaw)
}

/// Writes one JPEG.
pub fn write_jpeg(path: &Path, img: &RgbImage, quality: u8) -> anyhow::Result<()> {
    let f = fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    JpegEncoder::new_with_quality(BufWriter::new(f), quality)
        .encode_image(img)
        .with_context(|| format!("encoding {}", path.display()))
}

/// Seeded 80/20 split of trajectory names (at least one test trajectory when there are two
/// or more), written to `data_splits/<dataset>/{train,test}/traj_names.txt`.
pub fn write_splits(
    root: &Path,
    dataset: &str,
    names: &[String],
    seed: u64,
) -> anyhow::Result<(Vec<String>, Vec<String>)> {
    let (train, test) = split(names, seed, dataset);
    for (part, list) in [("train", &train), ("test", &test)] {
        let dir = root.join("data_splits").join(dataset).join(part);
        fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut text = list.join("\n");
        if !text.is_empty() {
            text.push('\n');
        }
        let path = dir.join("traj_names.txt");
        fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok((train, test))
}

fn split(names: &[String], seed: u64, dataset: &str) -> (Vec<String>, Vec<String>) {
    let mut order: Vec<String> = names.to_vec();
    SplitMix64::named(seed, &format!("synth/split/{dataset}")).shuffle(&mut order);
    let n_test = if names.len() >= 2 {
        ((names.len() as f64 * 0.2).round() as usize).max(1)
    } else {
        0
    };
    let mut test = order.split_off(order.len() - n_test);
    order.sort();
    test.sort();
    (order, test)
}

/// Writes `data_config.toml` with exactly the keys the loader accepts.
pub fn write_data_config(root: &Path, datasets: &[DatasetConfig]) -> anyhow::Result<()> {
    let mut s = String::from(
        "# Written by `vista-data synth`: synthetic datasets in the GNM layout.\n\
         # metric_waypoint_spacing is the measured mean metres per frame at processed_rate_hz.\n",
    );
    for d in datasets {
        s.push_str(&section(d));
    }
    let path = root.join("data_config.toml");
    fs::write(&path, s).with_context(|| format!("writing {}", path.display()))
}

/// Adds one dataset to `root`'s `data_config.toml` (created if missing), so data written
/// later (DAgger drives) trains beside the datasets already there. Refuses a name the file
/// already has.
pub fn add_to_data_config(root: &Path, d: &DatasetConfig) -> anyhow::Result<()> {
    let path = root.join("data_config.toml");
    let mut text = match fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let table: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let taken = table
        .get("datasets")
        .and_then(|v| v.as_table())
        .is_some_and(|t| t.contains_key(&d.name));
    anyhow::ensure!(
        !taken,
        "{}: dataset {:?} is already listed",
        path.display(),
        d.name
    );
    text.push_str(&section(d));
    fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}

fn section(d: &DatasetConfig) -> String {
    format!(
        "\n[datasets.{n}]\n\
         data_folder = \"{n}\"\n\
         split_folder = \"data_splits/{n}\"\n\
         processed_rate_hz = {rate:?}\n\
         min_rate_hz = {min:?}\n\
         metric_waypoint_spacing = {sp:?}\n\
         end_slack = 0\n\
         image_kind = \"rgb\"\n",
        n = d.name,
        rate = d.processed_rate_hz,
        min = d.min_rate_hz,
        sp = (d.metric_waypoint_spacing * 1000.0).round() / 1000.0,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_is_seeded_and_disjoint() {
        let names: Vec<String> = (0..10).map(|i| format!("t{i}")).collect();
        let (tr, te) = split(&names, 1, "a");
        assert_eq!((tr.len(), te.len()), (8, 2));
        assert!(te.iter().all(|t| !tr.contains(t)));
        assert_eq!(split(&names, 1, "a"), (tr, te.clone()));
        assert_eq!(split(&names[..1], 1, "a").1.len(), 0);
        assert_eq!(split(&names[..2], 1, "a").1.len(), 1);
    }

    #[test]
    fn config_parses_as_toml() {
        let dir = tempfile::tempdir().unwrap();
        let d = DatasetConfig {
            name: "synth_slow".into(),
            processed_rate_hz: 4.0,
            min_rate_hz: 2.0,
            metric_waypoint_spacing: 0.11234,
        };
        write_data_config(dir.path(), &[d]).unwrap();
        let text = fs::read_to_string(dir.path().join("data_config.toml")).unwrap();
        let v: toml::Value = toml::from_str(&text).unwrap();
        let t = &v["datasets"]["synth_slow"];
        assert_eq!(t["split_folder"].as_str(), Some("data_splits/synth_slow"));
        assert_eq!(t["processed_rate_hz"].as_float(), Some(4.0));
        assert_eq!(t["metric_waypoint_spacing"].as_float(), Some(0.112));
        assert_eq!(t["end_slack"].as_integer(), Some(0));
        assert_eq!(t.as_table().unwrap().len(), 7);
    }

    #[test]
    fn a_dataset_is_added_once() {
        let dir = tempfile::tempdir().unwrap();
        let d = |name: &str| DatasetConfig {
            name: name.into(),
            processed_rate_hz: 4.0,
            min_rate_hz: 2.0,
            metric_waypoint_spacing: 0.1,
        };
        // Into a missing file, then beside what `write_data_config` wrote.
        add_to_data_config(dir.path(), &d("a")).unwrap();
        let other = tempfile::tempdir().unwrap();
        write_data_config(other.path(), &[d("a")]).unwrap();
        add_to_data_config(other.path(), &d("b")).unwrap();
        let text = fs::read_to_string(other.path().join("data_config.toml")).unwrap();
        let v: toml::Value = toml::from_str(&text).unwrap();
        assert_eq!(v["datasets"].as_table().unwrap().len(), 2);
        assert_eq!(v["datasets"]["b"]["data_folder"].as_str(), Some("b"));
        let err = add_to_data_config(other.path(), &d("b"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("\"b\" is already listed"), "{err}");
        assert_eq!(
            fs::read_to_string(other.path().join("data_config.toml")).unwrap(),
            text
        );
    }
}
