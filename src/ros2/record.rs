//! Recording a topological map from a live robot, like the authors' `create_topomap`: while the
//! robot is driven along the route (by hand or by anything else), a camera frame becomes node
//! j each time the odometry path has grown by `every_m` since node j − 1. The folder is the one
//! `vista-navigate --topomap-from` writes (`0.jpg`, `1.jpg`, … and `topomap.json` with each
//! node's odometry pose), so a live map and a map from a recorded run are used the same way.
//!
//! JPEG camera messages are saved byte for byte; raw images are saved as PNG (lossless).
//! `topomap.json` is rewritten after every node, so a run cut short leaves a usable map.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};

use super::msgs::{CompressedImage, Image, Message, Odometry};
use super::node::{CameraKind, Link, SUB_CAMERA, SUB_ODOM};
use super::robot::{image_rgb, odometry_pose};
use crate::nav::topomap::{prepare_map_dir, write_meta, NodeRule, TopomapMeta};
use crate::nav::Pose2;

/// Odometry moves below this (m) are jitter, not path.
const NOISE_FLOOR_M: f64 = 0.02;
/// A larger step between two odometry messages is a reset, not motion.
const MAX_ODOM_JUMP_M: f64 = 1.0;

#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub out: PathBuf,
    pub camera_kind: CameraKind,
    /// Odometry path length between nodes, metres.
    pub every_m: f64,
    pub overwrite: bool,
    /// Stop after this long (None: until shutdown).
    pub duration: Option<Duration>,
    /// A camera frame is paired with odometry no older than this.
    pub odom_timeout: Duration,
}

/// A camera message as a file: its bytes and extension.
fn node_file(kind: CameraKind, cdr: &[u8]) -> Result<(Vec<u8>, &'static str)> {
    match kind {
        CameraKind::Compressed => {
            let m = CompressedImage::decode(cdr).map_err(|e| anyhow::anyhow!("{e}"))?;
            let f = m.format.to_ascii_lowercase();
            if f.contains("jpeg") || f.contains("jpg") {
                Ok((m.data, "jpg"))
            } else if f.contains("png") {
                Ok((m.data, "png"))
            } else {
                anyhow::bail!("`format` {:?}: neither JPEG nor PNG", m.format)
            }
        }
        CameraKind::Raw => {
            let m = Image::decode(cdr).map_err(|e| anyhow::anyhow!("{e}"))?;
            let rgb = image_rgb(&m).map_err(anyhow::Error::msg)?;
            let mut png = Vec::new();
            rgb.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                .context("encoding PNG")?;
            Ok((png, "png"))
        }
    }
}

/// Records until shutdown or the duration; returns the map's metadata.
pub fn record_topomap<L: Link>(
    link: &mut L,
    opts: &RecordOptions,
    shutdown: &AtomicBool,
    mut on_node: impl FnMut(usize, Pose2),
) -> Result<TopomapMeta> {
    anyhow::ensure!(
        opts.every_m.is_finite() && opts.every_m > 0.0,
        "--every-meters must be a finite positive number, got {}",
        opts.every_m
    );
    prepare_map_dir(&opts.out, opts.overwrite)?;
    let mut meta = TopomapMeta {
        source: PathBuf::from("live"),
        rule: NodeRule::EveryMeters(opts.every_m),
        frames: vec![],
        poses: vec![],
    };
    let start = Instant::now();
    let mut odom: Option<(Pose2, Instant)> = None;
    let mut travelled = 0.0f64;
    let mut last_pose: Option<Pose2> = None;
    let mut frame_index = 0usize;
    while !shutdown.load(Ordering::SeqCst) && opts.duration.is_none_or(|d| start.elapsed() < d) {
        let deadline = Instant::now() + Duration::from_millis(100);
        let Some(r) = link.recv_until(deadline)? else {
            continue;
        };
        match r.subscriber {
            SUB_ODOM => match Odometry::decode(&r.payload)
                .map_err(|e| anyhow::anyhow!("{e}"))
                .and_then(|m| odometry_pose(&m).map_err(anyhow::Error::msg))
            {
                Ok(p) => {
                    // Path length in steps of at least NOISE_FLOOR_M from an anchor, so the
                    // jitter of a standing robot's fused odometry adds no nodes.
                    match last_pose {
                        None => last_pose = Some(p),
                        Some(q) => {
                            let d = ((p.x - q.x) as f64).hypot((p.y - q.y) as f64);
                            anyhow::ensure!(
                                d <= MAX_ODOM_JUMP_M,
                                "odometry jumped {d:.2} m between two messages (a reset?): the map's node poses would not be one path; record again"
                            );
                            if d >= NOISE_FLOOR_M {
                                travelled += d;
                                last_pose = Some(p);
                            }
                        }
                    }
                    odom = Some((p, r.at));
                }
                Err(e) => eprintln!("odometry message dropped: {e:#}"),
            },
            SUB_CAMERA => {
                let index = frame_index;
                frame_index += 1;
                let Some((pose, at)) = odom else { continue };
                if r.at.saturating_duration_since(at) > opts.odom_timeout {
                    continue;
                }
                let due = meta.frames.is_empty() || travelled + 1e-9 >= opts.every_m;
                if !due {
                    continue;
                }
                let (bytes, ext) = match node_file(opts.camera_kind, &r.payload) {
                    Ok(f) => f,
                    Err(e) => {
                        eprintln!("camera message dropped: {e:#}");
                        continue;
                    }
                };
                let node = meta.frames.len();
                let path: PathBuf = opts.out.join(format!("{node}.{ext}"));
                write_node(&path, &bytes)?;
                meta.frames.push(index);
                meta.poses
                    .push([pose.x as f64, pose.y as f64, pose.yaw as f64]);
                write_meta(&opts.out, &meta)?;
                travelled = 0.0;
                on_node(node, pose);
            }
            _ => {}
        }
    }
    anyhow::ensure!(
        !meta.frames.is_empty(),
        "no map node was recorded: no camera frame arrived with fresh odometry"
    );
    Ok(meta)
}

fn write_node(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use super::*;
    use crate::ros2::bridge::Received;
    use crate::ros2::msgs::{Quaternion, Vector3};

    /// Replays scripted samples, then reports nothing.
    struct Script(VecDeque<Received>);

    impl Link for Script {
        fn publish(&mut self, _: usize, _: &[u8]) -> Result<()> {
            anyhow::bail!("the recorder must not publish")
        }
        fn recv_until(&mut self, _: Instant) -> Result<Option<Received>> {
            Ok(self.0.pop_front())
        }
        fn flush(&mut self) -> Result<()> {
            Ok(())
        }
    }

    fn odom(x: f64, y: f64) -> Vec<u8> {
        Odometry {
            position: Vector3 { x, y, z: 0.0 },
            orientation: Quaternion::default(),
            ..Odometry::default()
        }
        .encode()
        .unwrap()
    }

    fn camera() -> Vec<u8> {
        let mut jpeg = Vec::new();
        image::RgbImage::new(8, 6)
            .write_to(
                &mut std::io::Cursor::new(&mut jpeg),
                image::ImageFormat::Jpeg,
            )
            .unwrap();
        CompressedImage {
            format: "jpeg".into(),
            data: jpeg,
            ..CompressedImage::default()
        }
        .encode()
        .unwrap()
    }

    fn run(samples: Vec<(usize, Vec<u8>)>) -> Result<TopomapMeta> {
        let now = Instant::now();
        let link = samples
            .into_iter()
            .map(|(subscriber, payload)| Received {
                subscriber,
                payload,
                at: now,
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let opts = RecordOptions {
            out: dir.path().join("map"),
            camera_kind: CameraKind::Compressed,
            every_m: 0.5,
            overwrite: false,
            duration: Some(Duration::from_millis(200)),
            odom_timeout: Duration::from_secs(1),
        };
        record_topomap(&mut Script(link), &opts, &AtomicBool::new(false), |_, _| {})
    }

    #[test]
    fn standing_jitter_adds_no_nodes_and_driving_does() {
        // 200 odometry messages jittering ±5 mm around the origin (1.4 cm apart), a frame after each.
        let mut s = vec![];
        for i in 0..200 {
            let j = if i % 2 == 0 { 0.005 } else { -0.005 };
            s.push((SUB_ODOM, odom(j, -j)));
            s.push((SUB_CAMERA, camera()));
        }
        assert_eq!(run(s.clone()).unwrap().frames.len(), 1, "jitter made nodes");
        // Then 1.2 m forward in 5 cm steps: nodes at 0.5 and 1.0 m.
        for i in 1..=24 {
            s.push((SUB_ODOM, odom(0.05 * i as f64, 0.0)));
            s.push((SUB_CAMERA, camera()));
        }
        let meta = run(s).unwrap();
        assert_eq!(meta.frames.len(), 3, "{:?}", meta.poses);
        assert!((meta.poses[1][0] - 0.5).abs() < 0.06, "{:?}", meta.poses);
    }

    #[test]
    fn an_odometry_reset_is_an_error() {
        let s = vec![
            (SUB_ODOM, odom(0.0, 0.0)),
            (SUB_CAMERA, camera()),
            (SUB_ODOM, odom(7.0, 0.0)),
        ];
        let e = run(s).unwrap_err().to_string();
        assert!(e.contains("odometry jumped 7.00 m"), "{e}");
    }
}
