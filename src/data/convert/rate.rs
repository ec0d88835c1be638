//! Which images become GNM frames, with which pose: the GNM processing rules on header
//! stamps, as a pure function of the stamps and the odometry so that every rule is testable
//! without a bag.
//!
//! In order: images sorted by stamp (repeated stamps dropped); images before the first
//! odometry dropped; at the native rate every image kept, below it the GNM rule (keep an image
//! once 1/rate has passed since the last kept one); odometry held (zero-order) at each kept
//! image's stamp; trajectories split where kept images are more than `max_gap` apart or the
//! held odometry is older than `max_gap`; optionally cut at backward steps; pieces too short
//! or standing still dropped (they would give `vista-data check` problems).

use serde::Serialize;

use super::msgs::{Pose2, StampNs};
use crate::data::trajectory::forward_runs;

const NS: f64 = 1e9;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOptions {
    /// Output rate (Hz), at most the native one.
    pub rate_hz: f64,
    /// The camera's rate (Hz): at `rate_hz` ≥ 98 % of it every image is kept.
    pub native_hz: f64,
    /// Larger gaps between kept images (or a held pose older than this) split (seconds).
    pub max_gap_s: f64,
    /// Cut at backward steps (the authors' `filter_backwards`; standing still does not cut).
    pub filter_backwards: bool,
    /// Pieces with fewer frames are dropped.
    pub min_frames: usize,
    /// Pieces whose mean step, per 4 Hz frame, is below this (m) are dropped; 0 = off.
    pub min_mean_step: f64,
}

/// One output frame: the source image (index into the caller's list) and its held pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub image: usize,
    pub stamp: StampNs,
    pub pos: [f64; 2],
    pub yaw: f64,
}

/// Frames not written, and why. Counts of frames unless named pieces.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Drops {
    pub repeated_stamp: usize,
    pub before_odometry: usize,
    /// Left out by the rate rule (not a defect: the point of a lower rate).
    pub downsampled: usize,
    pub stale_odometry: usize,
    pub gap_splits: usize,
    pub backward_cuts: usize,
    pub too_short_pieces: usize,
    pub too_short_frames: usize,
    pub stationary_pieces: usize,
    pub stationary_frames: usize,
}

impl Drops {
    pub fn add(&mut self, o: &Drops) {
        self.repeated_stamp += o.repeated_stamp;
        self.before_odometry += o.before_odometry;
        self.downsampled += o.downsampled;
        self.stale_odometry += o.stale_odometry;
        self.gap_splits += o.gap_splits;
        self.backward_cuts += o.backward_cuts;
        self.too_short_pieces += o.too_short_pieces;
        self.too_short_frames += o.too_short_frames;
        self.stationary_pieces += o.stationary_pieces;
        self.stationary_frames += o.stationary_frames;
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Plan {
    pub pieces: Vec<Vec<Frame>>,
    pub drops: Drops,
}

/// The camera's rate: 1 / the mean interval between consecutive stamps, over the intervals
/// within ±50 % of the median one (so gaps and dropped frames do not count, and stamp jitter
/// averages out instead of biasing a median).
pub fn native_rate_hz(stamps: &[StampNs]) -> Option<f64> {
    let mut s = stamps.to_vec();
    s.sort_unstable();
    let mut d: Vec<StampNs> = s
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|&d| d > 0)
        .collect();
    if d.is_empty() {
        return None;
    }
    let mid = d.len() / 2;
    let median = *d.select_nth_unstable(mid).1 as f64;
    let normal: Vec<f64> = d
        .iter()
        .map(|&x| x as f64)
        .filter(|&x| (x / median - 1.0).abs() <= 0.5)
        .collect();
    Some(NS * normal.len() as f64 / normal.iter().sum::<f64>())
}

/// The rate the GNM rule really gives from a steady camera at `native_hz` when asked for
/// `rate_hz`: it keeps every ⌈native/rate − ¼⌉-th image, so 12 Hz → 5 Hz gives 4 Hz.
pub fn effective_rate_hz(native_hz: f64, rate_hz: f64) -> f64 {
    if rate_hz >= native_hz * 0.98 {
        native_hz
    } else {
        native_hz / (native_hz / rate_hz - 0.25).ceil().max(1.0)
    }
}

/// An error unless the GNM rule gives `rate_hz` (within 2 %) from `native_hz`, listing the
/// rates it can give.
pub fn check_reachable(native_hz: f64, rate_hz: f64) -> Result<(), String> {
    let got = effective_rate_hz(native_hz, rate_hz);
    if (got / rate_hz - 1.0).abs() <= 0.02 {
        return Ok(());
    }
    let options: Vec<String> = (1..=6)
        .map(|k| {
            format!("{:.2}", native_hz / k as f64)
                .trim_end_matches('0')
                .trim_end_matches('.')
                .to_string()
        })
        .collect();
    Err(format!(
        "--rate {rate_hz} Hz from a {native_hz:.2} Hz camera would give {got:.2} Hz (the GNM \
         rule keeps whole frames); use the native rate divided by a whole number: {} Hz, …",
        options.join(", ")
    ))
}

/// Plan the frames of one recording: `images` are (header stamp, caller's index), `odom` the
/// odometry poses, both in any order.
pub fn plan(images: &[(StampNs, usize)], odom: &[Pose2], o: &PlanOptions) -> Plan {
    let mut drops = Drops::default();
    let mut imgs = images.to_vec();
    imgs.sort_by_key(|&(t, i)| (t, i));
    let before = imgs.len();
    imgs.dedup_by_key(|x| x.0);
    drops.repeated_stamp = before - imgs.len();
    let mut odom = odom.to_vec();
    odom.sort_by_key(|p| p.stamp);

    let native = o.rate_hz >= o.native_hz * 0.98;
    let period = (NS / o.rate_hz) as StampNs;
    // Stamp jitter must not turn 12 Hz → 4 Hz into 3 Hz: an image up to a quarter of a
    // native frame early still counts as 1/rate later.
    let slack = (0.25 * NS / o.native_hz) as StampNs;
    let max_gap = (o.max_gap_s * NS) as StampNs;

    let mut pieces: Vec<Vec<Frame>> = Vec::new();
    let mut cur: Vec<Frame> = Vec::new();
    let mut last_kept: Option<StampNs> = None;
    let mut held = 0usize; // odometry messages with stamp ≤ the current image
    for &(t, image) in &imgs {
        while held < odom.len() && odom[held].stamp <= t {
            held += 1;
        }
        if held == 0 {
            drops.before_odometry += 1;
            continue;
        }
        if let (false, Some(last)) = (native, last_kept) {
            if t - last < period - slack {
                drops.downsampled += 1;
                continue;
            }
        }
        last_kept = Some(t);
        let p = odom[held - 1];
        if t - p.stamp > max_gap {
            drops.stale_odometry += 1;
            if !cur.is_empty() {
                pieces.push(std::mem::take(&mut cur));
                drops.gap_splits += 1;
            }
            continue;
        }
        if let Some(prev) = cur.last() {
            if t - prev.stamp > max_gap {
                pieces.push(std::mem::take(&mut cur));
                drops.gap_splits += 1;
            }
        }
        cur.push(Frame {
            image,
            stamp: t,
            pos: [p.x, p.y],
            yaw: p.yaw,
        });
    }
    if !cur.is_empty() {
        pieces.push(cur);
    }
    if o.filter_backwards {
        pieces = pieces
            .into_iter()
            .flat_map(|p| {
                let pos: Vec<[f64; 2]> = p.iter().map(|f| f.pos).collect();
                let yaw: Vec<f64> = p.iter().map(|f| f.yaw).collect();
                let runs = forward_runs(&pos, &yaw);
                drops.backward_cuts += runs.len().saturating_sub(1);
                runs.into_iter()
                    .map(move |r| p[r].to_vec())
                    .collect::<Vec<_>>()
            })
            .collect();
    }
    let mut kept = Vec::new();
    for p in pieces {
        if p.len() < o.min_frames.max(1) {
            drops.too_short_pieces += 1;
            drops.too_short_frames += p.len();
        } else if mean_step(&p) * o.rate_hz / 4.0 < o.min_mean_step {
            drops.stationary_pieces += 1;
            drops.stationary_frames += p.len();
        } else {
            kept.push(p);
        }
    }
    Plan {
        pieces: kept,
        drops,
    }
}

/// Mean distance between consecutive frames (0 for fewer than 2).
pub fn mean_step(p: &[Frame]) -> f64 {
    let (sum, n) = step_sum(p);
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}

/// Sum and count of the distances between consecutive frames (for pooled means).
pub fn step_sum(p: &[Frame]) -> (f64, usize) {
    let sum = p
        .windows(2)
        .map(|w| (w[1].pos[0] - w[0].pos[0]).hypot(w[1].pos[1] - w[0].pos[1]))
        .sum();
    (sum, p.len().saturating_sub(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: StampNs = 1_000_000;

    fn opts(rate: f64) -> PlanOptions {
        PlanOptions {
            rate_hz: rate,
            native_hz: 12.0,
            max_gap_s: 3.0 / rate,
            filter_backwards: true,
            min_frames: 1,
            min_mean_step: 0.0,
        }
    }

    /// Images at 12 Hz with ±2 ms jitter; odometry at 50 Hz moving 1 m/s along x.
    fn drive(seconds: f64) -> (Vec<(StampNs, usize)>, Vec<Pose2>) {
        let n = (seconds * 12.0) as usize;
        let imgs = (0..n)
            .map(|k| {
                (
                    (k as f64 * 1000.0 / 12.0) as StampNs * MS + [0, 2, -2][k % 3] * MS,
                    k,
                )
            })
            .collect();
        let odom = (0..(seconds * 50.0) as usize)
            .map(|k| Pose2 {
                stamp: k as StampNs * 20 * MS - MS,
                x: k as f64 * 0.02,
                y: 0.0,
                yaw: 0.0,
            })
            .collect();
        (imgs, odom)
    }

    #[test]
    fn native_rate_keeps_every_image_and_holds_odometry() {
        let (imgs, odom) = drive(5.0);
        let p = plan(&imgs, &odom, &opts(12.0));
        assert_eq!(p.pieces.len(), 1);
        assert_eq!(p.pieces[0].len(), 60);
        // Image 7 at 583 ms (+2 ms jitter: 585 ms) holds the odometry of 579 ms (k = 29).
        let f = p.pieces[0][7];
        assert_eq!(f.image, 7);
        assert!((f.pos[0] - 29.0 * 0.02).abs() < 1e-12, "{f:?}");
        assert!(
            (native_rate_hz(&imgs.iter().map(|i| i.0).collect::<Vec<_>>()).unwrap() - 12.0).abs()
                < 0.3
        );
    }

    #[test]
    fn lower_rates_keep_every_third_or_sixth_image_despite_jitter() {
        let (imgs, odom) = drive(5.0);
        let at4 = plan(&imgs, &odom, &opts(4.0));
        let idx: Vec<usize> = at4.pieces[0].iter().map(|f| f.image).collect();
        assert_eq!(idx, (0..60).step_by(3).collect::<Vec<_>>());
        assert_eq!(at4.drops.downsampled, 40);
        let at2 = plan(&imgs, &odom, &opts(2.0));
        assert_eq!(at2.pieces[0].len(), 10);
    }

    #[test]
    fn only_whole_frame_rates_are_reachable() {
        assert_eq!(effective_rate_hz(12.0, 4.0), 4.0);
        assert_eq!(effective_rate_hz(12.0, 5.0), 4.0);
        assert_eq!(effective_rate_hz(12.0, 12.1), 12.0);
        assert!(check_reachable(12.0, 2.4).is_ok() && check_reachable(11.98, 4.0).is_ok());
        let e = check_reachable(12.0, 5.0).unwrap_err();
        assert!(
            e.contains("4.00 Hz") && e.contains("12, 6, 4, 3, 2.4, 2"),
            "{e}"
        );
        // The plan agrees: 12 Hz asked for 5 Hz keeps every third image.
        let (imgs, odom) = drive(5.0);
        assert_eq!(plan(&imgs, &odom, &opts(5.0)).pieces[0].len(), 20);
    }

    #[test]
    fn gaps_split_and_early_images_are_dropped() {
        let (mut imgs, odom) = drive(6.0);
        imgs.retain(|&(t, _)| !(2000 * MS..3000 * MS).contains(&t)); // 1 s without images
        let p = plan(&imgs, &odom, &opts(12.0));
        assert_eq!(p.pieces.len(), 2);
        assert_eq!(p.drops.gap_splits, 1);
        // Image 0 (t = 0) holds odometry stamped -1 ms; nothing is before the odometry.
        assert_eq!(p.drops.before_odometry, 0);
        let late: Vec<Pose2> = odom
            .iter()
            .filter(|o| o.stamp > 100 * MS)
            .copied()
            .collect();
        assert_eq!(plan(&imgs, &late, &opts(12.0)).drops.before_odometry, 2);
    }

    #[test]
    fn stale_odometry_splits() {
        let (imgs, mut odom) = drive(6.0);
        odom.retain(|o| !(2000 * MS..3000 * MS).contains(&o.stamp));
        let p = plan(&imgs, &odom, &opts(12.0));
        assert_eq!(p.pieces.len(), 2);
        assert!(p.drops.stale_odometry > 0);
        for piece in &p.pieces {
            for f in piece {
                assert!(!(2250 * MS..3000 * MS).contains(&f.stamp), "{f:?}");
            }
        }
    }

    #[test]
    fn backward_motion_cuts_and_short_or_still_pieces_go() {
        let (imgs, mut odom) = drive(6.0);
        for o in &mut odom {
            let t = o.stamp as f64 / NS;
            // forward to 2 s, back until 3 s, forward again
            o.x = if t < 2.0 {
                t
            } else if t < 3.0 {
                4.0 - t
            } else {
                t - 2.0
            };
        }
        let mut o = opts(12.0);
        let p = plan(&imgs, &odom, &o);
        assert!(p.drops.backward_cuts >= 12, "{:?}", p.drops);
        o.min_frames = 5;
        let p = plan(&imgs, &odom, &o);
        assert_eq!(p.pieces.len(), 2);
        assert!(p.drops.too_short_pieces >= 11);
        o.filter_backwards = false;
        assert_eq!(plan(&imgs, &odom, &o).pieces.len(), 1);
        o.min_mean_step = 10.0;
        let p = plan(&imgs, &odom, &o);
        assert_eq!((p.pieces.len(), p.drops.stationary_pieces), (0, 1));
    }
}
