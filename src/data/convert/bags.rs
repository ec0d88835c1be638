//! `vista-data convert rosbag`: ROS 1 bags → GNM folders, as visualnav-transformer's
//! `process_bags.py` with its `process_bags_config.yaml`, but on header stamps and at any rate
//! up to the camera's own.
//!
//! Pass 1 reads every bag once, decoding odometry and only the headers of image messages
//! (their stamps, encodings and where they are); [`rate::plan`] then picks the frames; pass 2
//! re-reads just the chunks holding kept images and writes them in parallel. One bag's kept
//! frames become `<parent folder>_<bag name>_<i>`, i counting its pieces (cut at gaps and
//! backward motion), as the GNM script names them.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;

use super::imaging::{self, check_supported, ImageOptions};
use super::msgs::{self, Pose2, StampNs};
use super::output::{self, Staging};
use super::rate::{self, native_rate_hz, PlanOptions};
use super::rosbag::{Bag, BagOpen, MessageRef};
use super::{bar, find_inputs, finish, ConvertError, Converted, Drops, OutputArgs, Summary};
use crate::data::config::SampleConfig;

/// Which clock orders and spaces the messages.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Clock {
    /// The message header stamp (when the sensor measured), as the GNM rules intend.
    #[default]
    Header,
    /// The bag's record (receive) time, for drivers that leave header stamps at zero.
    Record,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RosbagArgs {
    /// Bags, or folders searched recursively for *.bag.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Dataset: scand, sacson, tartan_drive or locobot take their topics, angle offset, crop
    /// and size from visualnav-transformer's process config; any other name needs
    /// --image-topic and --odom-topic. Also the output folder's name.
    #[arg(long)]
    pub dataset: String,
    /// Image topic (sensor_msgs/Image or CompressedImage); repeat for alternatives, the first
    /// with messages is used. Replaces the dataset's list.
    #[arg(long)]
    pub image_topic: Vec<String>,
    /// Odometry topic (nav_msgs/Odometry); repeatable like --image-topic.
    #[arg(long)]
    pub odom_topic: Vec<String>,
    /// Radians added to every yaw (TartanDrive: π/2).
    #[arg(long)]
    pub ang_offset: Option<f64>,
    /// Keep backward motion instead of cutting trajectories there (filter_backwards).
    #[arg(long)]
    pub keep_backwards: bool,
    /// Convert an unindexed or cut bag up to its last complete chunk instead of failing.
    #[arg(long)]
    pub allow_truncated: bool,
    #[arg(long, value_enum, default_value_t = Clock::Header)]
    pub clock: Clock,
    #[command(flatten)]
    pub out: OutputArgs,
}

/// A dataset's topics and image handling.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    pub image_topics: Vec<String>,
    pub odom_topics: Vec<String>,
    pub ang_offset: f64,
    pub crop: Option<(u32, u32)>,
    pub resize: Option<(u32, u32)>,
    /// ViNT's end slack in seconds (`datasets/gnm.toml`).
    pub end_slack_s: f64,
}

/// GNM's processed frame size (`IMAGE_SIZE` of `process_data_utils.py`).
pub const GNM_SIZE: (u32, u32) = (160, 120);

/// The datasets of `process_bags_config.yaml`: topics in the order the script tries them,
/// `ang_offset`, and what its image function does (SCAND: centre crop 4:3 and resize;
/// TartanDrive: resize; SACSoN and LoCoBot: as recorded).
pub fn profile(name: &str) -> Option<Profile> {
    let v = |s: &[&str]| s.iter().map(|t| t.to_string()).collect::<Vec<_>>();
    Some(match name {
        "scand" => Profile {
            image_topics: v(&["/image_raw/compressed", "/camera/rgb/image_raw/compressed"]),
            odom_topics: v(&["/odom", "/jackal_velocity_controller/odom"]),
            ang_offset: 0.0,
            crop: Some((4, 3)),
            resize: Some(GNM_SIZE),
            end_slack_s: 0.0,
        },
        "sacson" => Profile {
            image_topics: v(&["/fisheye_image/compressed"]),
            odom_topics: v(&["/odometry"]),
            ang_offset: 0.0,
            crop: None,
            resize: None,
            end_slack_s: 0.75,
        },
        "tartan_drive" => Profile {
            image_topics: v(&["/multisense/left/image_rect_color"]),
            odom_topics: v(&["/odometry/filtered_odom"]),
            ang_offset: std::f64::consts::FRAC_PI_2,
            crop: None,
            resize: Some(GNM_SIZE),
            end_slack_s: 0.75,
        },
        "locobot" => Profile {
            image_topics: v(&["/usb_cam/image_raw"]),
            odom_topics: v(&["/odom"]),
            ang_offset: 0.0,
            crop: None,
            resize: None,
            end_slack_s: 0.0,
        },
        _ => return None,
    })
}

fn resolve_profile(a: &RosbagArgs) -> Result<Profile, ConvertError> {
    let mut p = match profile(&a.dataset) {
        Some(p) => p,
        None if !a.image_topic.is_empty() && !a.odom_topic.is_empty() => Profile {
            image_topics: Vec::new(),
            odom_topics: Vec::new(),
            ang_offset: 0.0,
            crop: None,
            resize: None,
            end_slack_s: 0.0,
        },
        None => {
            return Err(ConvertError::Invalid(format!(
                "unknown dataset '{}': the known ones are scand, sacson, tartan_drive and \
                 locobot; for another, give --image-topic and --odom-topic",
                a.dataset
            )))
        }
    };
    if !a.image_topic.is_empty() {
        p.image_topics = a.image_topic.clone();
    }
    if !a.odom_topic.is_empty() {
        p.odom_topics = a.odom_topic.clone();
    }
    if let Some(o) = a.ang_offset {
        p.ang_offset = o;
    }
    if let Some(t) = p.image_topics.iter().find(|t| p.odom_topics.contains(t)) {
        return Err(ConvertError::Invalid(format!(
            "{t} is given as both an image and an odometry topic"
        )));
    }
    Ok(p)
}

/// One bag after pass 1.
struct Scan {
    bag: Bag,
    image_topic: String,
    image_type: String,
    /// (stamp, where), in file order.
    images: Vec<(StampNs, MessageRef)>,
    odom: Vec<Pose2>,
    native_hz: f64,
}

#[derive(Default)]
struct TopicData {
    msg_type: String,
    images: Vec<(StampNs, MessageRef)>,
    odom: Vec<Pose2>,
    count: usize,
}

/// Pass 1 over one bag.
fn scan(
    path: &Path,
    p: &Profile,
    a: &RosbagArgs,
    progress: &indicatif::ProgressBar,
) -> Result<(Scan, Option<String>), ConvertError> {
    let mut bag = Bag::open(
        path,
        BagOpen {
            allow_truncated: a.allow_truncated,
        },
    )?;
    let mut topics: HashMap<String, TopicData> = HashMap::new();
    let mut counts: BTreeMap<String, (String, usize)> = BTreeMap::new();
    let base = progress.position();
    let info = bag.walk(
        |conns, m| -> Result<(), ConvertError> {
            let Some(c) = conns.get(&m.conn) else {
                return Err(super::rosbag::BagError::Corrupt {
                    path: path.to_owned(),
                    offset: m.at.chunk.unwrap_or(0),
                    message: format!("message on connection {} before its record", m.conn),
                }
                .into());
            };
            let e = counts
                .entry(c.topic.clone())
                .or_insert_with(|| (c.msg_type.clone(), 0));
            e.1 += 1;
            let is_image = p.image_topics.contains(&c.topic);
            if !is_image && !p.odom_topics.contains(&c.topic) {
                return Ok(());
            }
            let t = topics.entry(c.topic.clone()).or_default();
            t.msg_type = c.msg_type.clone();
            let index = t.count;
            t.count += 1;
            let bad = |message: String| ConvertError::BadMessage {
                path: path.to_owned(),
                topic: c.topic.clone(),
                index,
                message,
            };
            if is_image {
                if c.msg_type != msgs::IMAGE && c.msg_type != msgs::COMPRESSED_IMAGE {
                    return Err(wrong_type(
                        path,
                        c,
                        "sensor_msgs/Image or sensor_msgs/CompressedImage",
                    ));
                }
                let (stamp, img) = msgs::image(&c.msg_type, m.data).map_err(bad)?;
                check_supported(&img).map_err(bad)?;
                t.images
                    .push((pick(a.clock, stamp, m.record_time_ns), m.at));
            } else if c.msg_type != msgs::ODOMETRY {
                return Err(wrong_type(path, c, msgs::ODOMETRY));
            } else {
                let mut pose = msgs::odometry(m.data).map_err(bad)?;
                pose.stamp = pick(a.clock, pose.stamp, m.record_time_ns);
                pose.yaw += p.ang_offset;
                t.odom.push(pose);
            }
            Ok(())
        },
        |at| progress.set_position(base + at),
    )?;
    let available = || {
        counts
            .iter()
            .map(|(t, (ty, n))| format!("{t} ({ty}, {n})"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let choose = |list: &[String], role: &'static str| {
        list.iter()
            .find(|t| topics.get(*t).is_some_and(|d| d.count > 0))
            .cloned()
            .ok_or_else(|| ConvertError::MissingTopic {
                path: path.to_owned(),
                role,
                wanted: list.to_vec(),
                available: if counts.is_empty() {
                    "no messages".into()
                } else {
                    available()
                },
            })
    };
    let image_topic = choose(&p.image_topics, "image")?;
    let odom_topic = choose(&p.odom_topics, "odometry")?;
    let im = topics.remove(&image_topic).unwrap_or_default();
    let od = topics.remove(&odom_topic).unwrap_or_default();
    let stamps: Vec<StampNs> = im.images.iter().map(|i| i.0).collect();
    for (topic, zero) in [
        (&image_topic, stamps.iter().all(|&s| s == 0)),
        (&odom_topic, od.odom.iter().all(|o| o.stamp == 0)),
    ] {
        if zero {
            return Err(ConvertError::BadField {
                path: path.to_owned(),
                field: format!("{topic} header.stamp"),
                message: "every stamp is zero; pass --clock record to use the bag's record times"
                    .into(),
            });
        }
    }
    let native_hz = native_rate_hz(&stamps).ok_or_else(|| ConvertError::BadField {
        path: path.to_owned(),
        field: image_topic.clone(),
        message: format!("{} images: too few to tell the camera's rate", stamps.len()),
    })?;
    Ok((
        Scan {
            bag,
            image_topic,
            image_type: im.msg_type,
            images: im.images,
            odom: od.odom,
            native_hz,
        },
        info.truncated,
    ))
}

fn pick(clock: Clock, header: StampNs, record: StampNs) -> StampNs {
    match clock {
        Clock::Header => header,
        Clock::Record => record,
    }
}

fn wrong_type(path: &Path, c: &super::rosbag::Connection, expected: &str) -> ConvertError {
    ConvertError::WrongType {
        path: path.to_owned(),
        topic: c.topic.clone(),
        found: c.msg_type.clone(),
        expected: expected.into(),
    }
}

/// `<parent folder>_<bag name without .bag>`, the GNM script's trajectory name.
fn bag_name(path: &Path) -> String {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    match path.parent().and_then(|p| p.file_name()) {
        Some(parent) => format!("{}_{stem}", parent.to_string_lossy()),
        None => stem,
    }
}

/// The rate to convert at: `--rate` (checked against every bag's native rate) or the bags'
/// common native rate.
pub fn choose_rate(
    requested: Option<f64>,
    natives: &[(PathBuf, String, f64)],
) -> Result<(f64, f64), ConvertError> {
    let mut sorted: Vec<f64> = natives.iter().map(|n| n.2).collect();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let rate = match requested {
        Some(r) if !(r.is_finite() && r > 0.0) => {
            return Err(ConvertError::Invalid(format!("--rate {r} must be > 0")))
        }
        Some(r) => r,
        None => {
            let rate = (median * 10.0).round() / 10.0;
            if let Some((p, t, n)) = natives.iter().find(|n| (n.2 / rate - 1.0).abs() > 0.05) {
                return Err(ConvertError::Invalid(format!(
                    "{}: {t} runs at {n:.2} Hz, the other bags at about {rate} Hz; pass --rate",
                    p.display()
                )));
            }
            rate
        }
    };
    for (p, topic, n) in natives {
        if rate > n * 1.02 {
            return Err(ConvertError::Invalid(format!(
                "{}: --rate {rate} Hz is above the native rate of {topic}, {n:.2} Hz \
                 (1 / its mean image interval); convert at {n:.1} Hz or less",
                p.display()
            )));
        }
        rate::check_reachable(*n, rate)
            .map_err(|m| ConvertError::Invalid(format!("{}: {topic}: {m}", p.display())))?;
    }
    Ok((rate, median))
}

/// One image to write in pass 2.
struct Job {
    scan: usize,
    /// The message's index on its topic, for errors.
    index: usize,
    at: MessageRef,
    path: PathBuf,
}

pub fn convert(a: &RosbagArgs) -> Result<Summary, ConvertError> {
    let start = Instant::now();
    let p = resolve_profile(a)?;
    output::refuse_existing(&a.out.out, &a.dataset, a.out.force)?;
    let inputs = find_inputs(&a.inputs, &["bag"])?;
    let total: u64 = inputs
        .iter()
        .map(|i| std::fs::metadata(i).map(|m| m.len()).unwrap_or(0))
        .sum();
    let progress = bar(total, "reading bags", true);
    let (mut scans, mut skipped, mut truncated) = (Vec::new(), Vec::new(), Vec::new());
    for path in &inputs {
        let before = progress.position();
        match scan(path, &p, a, &progress) {
            Ok((s, cut)) => {
                if let Some(why) = cut {
                    truncated.push((path.clone(), why));
                }
                scans.push(s);
            }
            Err(e) if a.out.skip_bad => skipped.push((path.clone(), e.to_string())),
            Err(e) => return Err(e),
        }
        let len = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        progress.set_position(before + len);
    }
    progress.finish_and_clear();
    if scans.is_empty() {
        return Err(ConvertError::Invalid(format!(
            "no bag could be read ({} skipped)",
            skipped.len()
        )));
    }
    let natives: Vec<(PathBuf, String, f64)> = scans
        .iter()
        .map(|s| (s.bag.path().to_owned(), s.image_topic.clone(), s.native_hz))
        .collect();
    let (rate_hz, native_hz) = choose_rate(a.out.rate, &natives)?;
    let r = a.out.resolve(rate_hz, p.end_slack_s)?;
    let plan_opts = PlanOptions {
        rate_hz,
        native_hz,
        max_gap_s: r.max_gap_s,
        filter_backwards: !a.keep_backwards,
        min_frames: r.min_frames,
        min_mean_step: SampleConfig::default().min_mean_step,
    };
    let staging = Staging::new(&a.out.out, &a.dataset, a.out.force)?;
    let (mut drops, mut jobs, mut pieces_all) = (Drops::default(), Vec::new(), Vec::new());
    let mut names = BTreeMap::new();
    for (si, s) in scans.iter().enumerate() {
        let images: Vec<(StampNs, usize)> = s
            .images
            .iter()
            .enumerate()
            .map(|(i, im)| (im.0, i))
            .collect();
        let native = PlanOptions {
            native_hz: s.native_hz,
            ..plan_opts
        };
        let plan = rate::plan(&images, &s.odom, &native);
        drops.add(&plan.drops);
        for (k, piece) in plan.pieces.into_iter().enumerate() {
            let name = format!("{}_{k}", bag_name(s.bag.path()));
            if let Some(other) = names.insert(name.clone(), s.bag.path().to_owned()) {
                return Err(ConvertError::Invalid(format!(
                    "{} and {} both give trajectory '{name}': rename one",
                    other.display(),
                    s.bag.path().display()
                )));
            }
            staging.write_poses(&name, &piece)?;
            let dir = staging.traj_dir(&name)?;
            for (i, f) in piece.iter().enumerate() {
                jobs.push(Job {
                    scan: si,
                    index: f.image,
                    at: s.images[f.image].1,
                    path: dir.join(format!("{i}.jpg")),
                });
            }
            pieces_all.push(piece);
        }
    }
    if pieces_all.is_empty() {
        return Err(ConvertError::Invalid(format!(
            "nothing left to write: {drops:?} (min_frames {}, max_gap {} s)",
            r.min_frames, r.max_gap_s
        )));
    }
    write_frames(&scans, &jobs, &a.out.image_options(p.crop, p.resize))?;
    finish(
        staging,
        &a.out,
        &a.dataset,
        &r,
        Converted {
            inputs: inputs.len(),
            skipped,
            truncated,
            native_rate_hz: native_hz,
            pieces: pieces_all,
            drops,
        },
        start,
    )
}

/// Pass 2: decode and write every kept image, one chunk per task.
fn write_frames(scans: &[Scan], jobs: &[Job], o: &ImageOptions) -> Result<(), ConvertError> {
    let mut groups: BTreeMap<(usize, Option<u64>), Vec<&Job>> = BTreeMap::new();
    for j in jobs {
        groups.entry((j.scan, j.at.chunk)).or_default().push(j);
    }
    let progress = bar(jobs.len() as u64, "writing frames", false);
    let groups: Vec<_> = groups.into_iter().collect();
    groups
        .par_iter()
        .try_for_each(|((si, chunk), group)| -> Result<(), ConvertError> {
            let s = &scans[*si];
            let data = match chunk {
                Some(offset) => Some(s.bag.read_chunk(*offset)?),
                None => None,
            };
            for j in group {
                let owned;
                let bad = |message: String| ConvertError::BadMessage {
                    path: s.bag.path().to_owned(),
                    topic: s.image_topic.clone(),
                    index: j.index,
                    message,
                };
                let bytes = match &data {
                    Some(d) => d
                        .get(j.at.start..j.at.start + j.at.len)
                        .ok_or_else(|| bad("the bag changed since it was first read".into()))?,
                    None => {
                        owned = s.bag.read_unchunked(j.at)?;
                        &owned[..]
                    }
                };
                let (_, img) = msgs::image(&s.image_type, bytes).map_err(bad)?;
                imaging::write_frame(&j.path, &img, o).map_err(|message| ConvertError::Write {
                    path: j.path.clone(),
                    message: format!("{} on {}: {message}", s.bag.path().display(), s.image_topic),
                })?;
                progress.inc(1);
            }
            Ok(())
        })?;
    progress.finish_and_clear();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_follow_the_process_config() {
        let s = profile("scand").unwrap();
        assert_eq!(s.image_topics[1], "/camera/rgb/image_raw/compressed");
        assert_eq!((s.crop, s.resize), (Some((4, 3)), Some((160, 120))));
        // process_bags_config.yaml: ang_offset 1.5707963267948966 (π/2).
        let tartan = profile("tartan_drive").unwrap();
        assert_eq!(tartan.ang_offset, std::f64::consts::FRAC_PI_2);
        assert!(profile("go_stanford").is_none());
    }

    #[test]
    fn rate_above_native_is_refused_and_default_is_native() {
        let n = vec![
            (PathBuf::from("a.bag"), "/cam".to_string(), 11.98),
            (PathBuf::from("b.bag"), "/cam".to_string(), 12.03),
        ];
        assert_eq!(choose_rate(None, &n).unwrap().0, 12.0);
        assert_eq!(choose_rate(Some(4.0), &n).unwrap().0, 4.0);
        let e = choose_rate(Some(15.0), &n).unwrap_err().to_string();
        assert!(
            e.contains("a.bag") && e.contains("above the native rate"),
            "{e}"
        );
        let e = choose_rate(Some(5.0), &n).unwrap_err().to_string();
        assert!(
            e.contains("a.bag") && e.contains("would give 3.99 Hz"),
            "{e}"
        );
        let mixed = vec![n[0].clone(), (PathBuf::from("c.bag"), "/cam".into(), 30.0)];
        assert!(choose_rate(None, &mixed)
            .unwrap_err()
            .to_string()
            .contains("--rate"));
    }
}
