//! `vista-data sample --png`: one sample as a picture a person can check against its labels.
//! The observation frames (oldest first, each captioned with its offset and frame number),
//! the goal framed in green, and a top-down plot of the normalized history poses and
//! waypoints around the robot at t, with axes in units of the step size φ. Drawn with the
//! shared [`crate::plot`] canvas.

use std::path::Path;

use anyhow::{Context as _, Result};
use image::{imageops, Rgb, RgbImage};

use super::sample::Sample;
use crate::plot::{
    legend, legend_height, text_height, Axes, Axis, Canvas, LegendEntry, Rect, Swatch, BLACK,
};

/// Side of an image tile, pixels.
pub const TILE: u32 = 96;
pub const HISTORY: Rgb<u8> = Rgb([40, 100, 230]);
pub const WAYPOINTS: Rgb<u8> = Rgb([230, 40, 40]);
pub const GOAL_FRAME: Rgb<u8> = Rgb([0, 200, 0]);
const PAD: i64 = 10;
const GAP: i64 = 8;
const PLOT: i64 = 220;

fn head_h() -> i64 {
    text_height(3) + 6 + text_height(2) + 6
}

fn caption_h() -> i64 {
    2 * (text_height(2) + 4)
}

/// Top-left pixel of image tile `i` (0..k the observations oldest first, k the goal).
pub fn tile_origin(i: usize) -> (u32, u32) {
    let x = PAD + i as i64 * (TILE as i64 + GAP) + 2;
    (x as u32, (PAD + head_h() + caption_h()) as u32)
}

/// Offset of observation `i` of `k` from t, as the paper writes it: t−4s … t−s, t.
pub fn offset_label(i: usize, k: usize) -> String {
    match k - 1 - i {
        0 => "t".into(),
        1 => "t-s".into(),
        j => format!("t-{j}s"),
    }
}

/// Observation poses in the robot frame at t (units of φ), composed backwards from the
/// history steps: pose(j) = pose(j+1) ∘ step_j⁻¹, with step_j = (d in frame j, θ_j). Newest
/// first (the pose at t−s first).
pub fn history_poses(history: &[[f32; 4]]) -> Vec<[f32; 2]> {
    let mut out = Vec::with_capacity(history.len());
    let (mut a, mut alpha) = ([0.0f32, 0.0], 0.0f32);
    for h in history.iter().rev() {
        let th = h[3].atan2(h[2]);
        alpha -= th;
        let (sn, cs) = alpha.sin_cos();
        a = [
            a[0] - (cs * h[0] - sn * h[1]),
            a[1] - (sn * h[0] + cs * h[1]),
        ];
        out.push(a);
    }
    out
}

fn entries() -> Vec<LegendEntry> {
    vec![
        LegendEntry::new(Swatch::Marker(HISTORY, 2), "past poses (history)"),
        LegendEntry::new(Swatch::Marker(WAYPOINTS, 2), "waypoints (labels)"),
        LegendEntry::new(Swatch::Marker(BLACK, 3), "robot at t"),
    ]
}

/// The picture of `s`.
pub fn sample_strip(s: &Sample) -> Result<RgbImage> {
    let load = |p: &Path| -> Result<RgbImage> {
        let img = image::open(p).with_context(|| p.display().to_string())?;
        Ok(imageops::resize(
            &img.to_rgb8(),
            TILE,
            TILE,
            imageops::FilterType::Triangle,
        ))
    };
    let k = s.obs_images.len();
    let hist = history_poses(&s.history);
    let wps: Vec<[f32; 2]> = s.waypoints.iter().map(|w| [w[0], w[1]]).collect();
    let extent = hist
        .iter()
        .chain(&wps)
        .fold(1.0f32, |m, p| m.max(p[0].abs()).max(p[1].abs())) as f64
        * 1.1;
    let x_axis = Axis::linear("y/φ (+ = left)", extent, -extent);
    let y_axis = Axis::linear("x/φ (+ = forward)", -extent, extent);
    let m = Axes::margins(&x_axis, &y_axis, 2);

    let images_w = (k as i64 + 1) * (TILE as i64 + GAP);
    let plot_x = PAD + images_w + GAP;
    let plot_w = m.left + PLOT + m.right;
    let w = plot_x + plot_w + PAD;
    let top = PAD + head_h();
    let axes = Axes {
        rect: Rect::new(
            plot_x + m.left,
            top + m.top,
            plot_x + m.left + PLOT - 1,
            top + m.top + PLOT - 1,
        ),
        x: x_axis,
        y: y_axis,
        text_scale: 2,
    };
    let entries = entries();
    let legend_y = axes.rect.y1 + m.bottom + 6;
    let plot_bottom = legend_y + legend_height(plot_w, &entries, 2);
    let images_bottom = tile_origin(0).1 as i64 + TILE as i64 + 4;
    let h = plot_bottom.max(images_bottom) + PAD;
    let mut c = Canvas::new(w as u32, h as u32);

    let title = format!(
        "{}/{}: sample at t={}, spacing {} ({:.2} Hz)",
        s.dataset, s.traj, s.time, s.spacing, s.rate_hz
    );
    let sub = format!(
        "goal g={} (frame {}), φ={:.3} m{}, distance {:.2} φ, action label {}{}",
        s.goal_offset,
        s.goal_frame,
        s.phi,
        if s.phi_guarded { " (guarded)" } else { "" },
        s.distance,
        if s.action_mask { "used" } else { "masked" },
        if s.padded { ", padded at an end" } else { "" },
    );
    c.heading(PAD, PAD, w - 2 * PAD, &title, &sub);

    let cap = |c: &mut Canvas, i: usize, a: &str, b: &str| {
        let (x, y) = tile_origin(i);
        let (x, y) = (x as i64, y as i64 - caption_h());
        c.text(x, y, a, 2, BLACK);
        c.text(x, y + text_height(2) + 4, b, 2, BLACK);
    };
    for (i, p) in s.obs_images.iter().enumerate() {
        let (x, y) = tile_origin(i);
        c.image(&load(p)?, x as i64, y as i64);
        let frame = s.obs_frames.get(i).map_or("?".into(), |f| f.to_string());
        cap(&mut c, i, &offset_label(i, k), &format!("frame {frame}"));
    }
    let (gx, gy) = tile_origin(k);
    let (gx, gy) = (gx as i64, gy as i64);
    c.frame(
        Rect::new(gx - 2, gy - 2, gx + TILE as i64 + 1, gy + TILE as i64 + 1),
        2,
        GOAL_FRAME,
    );
    c.image(&load(&s.goal_image)?, gx, gy);
    cap(&mut c, k, "goal", &format!("frame {}", s.goal_frame));

    axes.draw(&mut c, true);
    let pts = |v: &[[f32; 2]]| -> Vec<(f64, f64)> {
        v.iter().map(|p| (p[1] as f64, p[0] as f64)).collect()
    };
    axes.markers(&mut c, &pts(&hist), 2, HISTORY);
    axes.markers(&mut c, &pts(&wps), 2, WAYPOINTS);
    axes.markers(&mut c, &[(0.0, 0.0)], 3, BLACK);
    legend(&mut c, plot_x, legend_y, plot_w, &entries, 2);
    Ok(c.img)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::glyph;

    #[test]
    fn offsets_read_like_the_paper() {
        let got: Vec<String> = (0..5).map(|i| offset_label(i, 5)).collect();
        assert_eq!(got, ["t-4s", "t-3s", "t-2s", "t-s", "t"]);
    }

    #[test]
    fn history_of_straight_unit_steps_lies_behind_the_robot() {
        let h = vec![[1.0f32, 0.0, 1.0, 0.0]; 3];
        let p = history_poses(&h);
        for (i, q) in p.iter().enumerate() {
            assert!(
                (q[0] + (i + 1) as f32).abs() < 1e-6 && q[1].abs() < 1e-6,
                "{p:?}"
            );
        }
    }

    #[test]
    fn the_strip_is_titled_captioned_and_plotted() {
        let dir = tempfile::tempdir().unwrap();
        let mut obs = vec![];
        for f in 0..5u8 {
            let p = dir.path().join(format!("{f}.png"));
            RgbImage::from_pixel(32, 24, Rgb([100 + f, 7, 7]))
                .save(&p)
                .unwrap();
            obs.push(p);
        }
        let goal = dir.path().join("g.png");
        RgbImage::from_pixel(32, 24, Rgb([7, 7, 150]))
            .save(&goal)
            .unwrap();
        let s = Sample {
            dataset: "good".into(),
            traj: "turn90".into(),
            time: 7,
            spacing: 1,
            rate_hz: 4.0,
            goal_offset: 5,
            goal_frame: 12,
            obs_frames: vec![3, 4, 5, 6, 7],
            waypoints: (1..=5)
                .map(|i| [i as f32, 0.2 * i as f32, 1.0, 0.0])
                .collect(),
            history: vec![[1.0, 0.0, 1.0, 0.0]; 4],
            goal_position: [5.0, 1.0],
            distance: 5.1,
            action_mask: true,
            phi: 0.25,
            phi_guarded: false,
            padded: false,
            obs_images: obs,
            goal_image: goal,
        };
        let img = sample_strip(&s).unwrap();
        // Each observation sits in its tile, the goal inside the green frame.
        for f in 0..5u8 {
            let (x, y) = tile_origin(f as usize);
            assert_eq!(img.get_pixel(x + TILE / 2, y + TILE / 2).0, [100 + f, 7, 7]);
        }
        let (gx, gy) = tile_origin(5);
        assert_eq!(img.get_pixel(gx + TILE / 2, gy + TILE / 2).0, [7, 7, 150]);
        assert_eq!(*img.get_pixel(gx - 1, gy + 10), GOAL_FRAME);
        let dark = |x0: u32, y0: u32, x1: u32, y1: u32| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|&(x, y)| *img.get_pixel(x, y) == BLACK)
                .count()
        };
        // Title band, and captions above every tile.
        assert!(dark(0, PAD as u32, img.width(), PAD as u32 + 15) > 200);
        for i in 0..=5 {
            let (x, y) = tile_origin(i);
            assert!(
                dark(x, y - caption_h() as u32, x + TILE, y) > 30,
                "tile {i}"
            );
        }
        // The plot shows both series and its legend names them with real glyphs.
        assert!(img.pixels().filter(|p| **p == HISTORY).count() > 4 * 25);
        assert!(img.pixels().filter(|p| **p == WAYPOINTS).count() > 5 * 25);
        for e in entries() {
            assert!(e.label.chars().all(|ch| glyph(ch).is_some()), "{}", e.label);
        }
    }
}
