//! Figure 2 of the paper as a PNG: one sample's predicted metric trajectories per observation
//! spacing, over the recorded path, with the current and goal images above. Drawn with the
//! shared [`crate::plot`] canvas (no plotting dependency, no system fonts).
//!
//! The view is top-down from behind the robot: forward (robot x) points up, left (robot y)
//! points left, equal scale on both axes; both axes carry their values in metres.

use std::path::Path;

use anyhow::{Context as _, Result};
use image::{imageops, Rgb};

use super::scale_consistency::Example;
use crate::geometry::Point;
use crate::plot::{
    legend, legend_height, palette, text_height, Axes, Axis, Canvas, LegendEntry, Rect, Swatch,
    BLACK,
};

const ODOMETRY: Rgb<u8> = Rgb([150, 150, 150]);

/// Colour of spacing s (matplotlib's tab10 order, s = 1 first).
pub fn spacing_color(s: usize) -> Rgb<u8> {
    palette(s.max(1) - 1)
}

/// Horizontal axis label: robot y runs leftwards.
pub const Y_LABEL: &str = "y (m, + = left of the robot)";
/// Vertical axis label.
pub const X_LABEL: &str = "x (m, + = forward)";

/// Axes for a top-down view of `points` (and the origin, the robot) with equal metres per
/// pixel on both: the horizontal axis is robot y with left on the left (so it runs from +y to
/// −y), the vertical is robot x with forward up; 8 % margins, at least 0.2 m across so a
/// near-zero prediction is not blown up. The returned axes are a square of side `side` at
/// (x0, y0).
pub fn metric_axes(points: &[Point], x0: i64, y0: i64, side: i64) -> Axes {
    let (mut lo, mut hi) = ([0.0f64, 0.0], [0.0f64, 0.0]);
    for p in points
        .iter()
        .filter(|p| p[0].is_finite() && p[1].is_finite())
    {
        lo = [lo[0].min(p[0]), lo[1].min(p[1])];
        hi = [hi[0].max(p[0]), hi[1].max(p[1])];
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(0.2) * 1.16;
    let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
    Axes {
        rect: Rect::new(x0, y0, x0 + side - 1, y0 + side - 1),
        x: Axis::linear(Y_LABEL, cy + span / 2.0, cy - span / 2.0),
        y: Axis::linear(X_LABEL, cx - span / 2.0, cx + span / 2.0),
        text_scale: 2,
    }
}

/// Robot-frame point p (x forward, y left) as (horizontal, vertical) data of [`metric_axes`].
fn yx(p: &Point) -> (f64, f64) {
    (p[1], p[0])
}

const W: u32 = 760;
const PAD: i64 = 14;
const THUMB_H: i64 = 180;

fn entries(ex: &Example) -> Vec<LegendEntry> {
    let mut e = vec![LegendEntry::new(
        Swatch::Line(ODOMETRY, 5),
        "recorded path (odometry)",
    )];
    for s in &ex.spacings {
        e.push(LegendEntry::new(
            Swatch::LineMarker(spacing_color(s.spacing), 2, 3),
            format!("predicted, s={} (φ={:.3} m)", s.spacing, s.phi),
        ));
    }
    e.push(LegendEntry::new(Swatch::Marker(BLACK, 5), "robot at t"));
    e
}

/// Draws the figure for one example under `title` (which run, which dataset).
pub fn figure(ex: &Example, title: &str) -> Result<image::RgbImage> {
    let inner = W as i64 - 2 * PAD;
    let mut all: Vec<Point> = ex.odometry.clone();
    for s in &ex.spacings {
        all.extend(&s.predicted);
    }
    // Layout first (the canvas size depends on it): heading, thumbnails, panel, legend.
    let head_h = text_height(3) + 6 + text_height(2) + 6;
    let thumbs_y = PAD + head_h + 6;
    let caption_h = text_height(2) + 6;
    let probe = metric_axes(&all, 0, 0, 100);
    let m = Axes::margins(&probe.x, &probe.y, 2);
    let side = inner - m.left - m.right;
    let panel_y = thumbs_y + caption_h + THUMB_H + 12 + m.top;
    let axes = metric_axes(&all, PAD + m.left, panel_y, side);
    let legend_y = axes.rect.y1 + m.bottom + 8;
    let entries = entries(ex);
    let note_y = legend_y + legend_height(inner, &entries, 2) + 4;
    let h = note_y + text_height(2) + PAD;
    let mut c = Canvas::new(W, h as u32);

    let sub = format!(
        "{} t={}: goal frame {} ({} frames ahead), mean curvature {:.2} 1/m",
        ex.traj,
        ex.time,
        ex.goal_frame,
        ex.goal_frame.saturating_sub(ex.time),
        ex.curvature
    );
    c.heading(PAD, PAD, inner, title, &sub);

    let thumb_w = (inner - PAD) / 2;
    for (i, (path, label, frame)) in [
        (&ex.current_image, "current image", ex.time),
        (&ex.goal_image, "goal image", ex.goal_frame),
    ]
    .into_iter()
    .enumerate()
    {
        let img = image::open(path)
            .with_context(|| format!("decoding image {}", path.display()))?
            .to_rgb8();
        let s = (thumb_w as f64 / img.width() as f64).min(THUMB_H as f64 / img.height() as f64);
        let (tw, th) = (
            ((img.width() as f64 * s).round() as u32).max(1),
            ((img.height() as f64 * s).round() as u32).max(1),
        );
        let small = imageops::resize(&img, tw, th, imageops::FilterType::Triangle);
        let x = PAD + i as i64 * (thumb_w + PAD);
        c.text(x, thumbs_y, &format!("{label}: frame {frame}"), 2, BLACK);
        c.image(&small, x, thumbs_y + caption_h);
    }

    axes.draw(&mut c, true);
    let odo: Vec<(f64, f64)> = ex.odometry.iter().map(yx).collect();
    axes.polyline(&mut c, &odo, 5, ODOMETRY);
    for s in &ex.spacings {
        let col = spacing_color(s.spacing);
        let mut pts = vec![(0.0, 0.0)];
        pts.extend(s.predicted.iter().map(yx));
        axes.polyline(&mut c, &pts, 2, col);
        axes.markers(&mut c, &pts[1..], 3, col);
    }
    axes.markers(&mut c, &[(0.0, 0.0)], 5, BLACK);

    legend(&mut c, PAD, legend_y, inner, &entries, 2);
    c.text(
        PAD,
        note_y,
        "top-down view, equal scale; the robot at t faces up",
        2,
        BLACK,
    );
    Ok(c.img)
}

/// [`figure`] written as a PNG.
pub fn write_figure(ex: &Example, title: &str, path: &Path) -> Result<()> {
    let img = figure(ex, title)?;
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::scale_consistency::SpacingTrajectory;
    use crate::plot::{glyph, WHITE};

    #[test]
    fn axes_put_forward_up_and_left_left_at_equal_scale() {
        let a = metric_axes(&[[1.0, 0.0], [0.0, 1.0]], 0, 0, 100);
        let at = |p: Point| {
            let (h, v) = yx(&p);
            a.px(h, v).unwrap()
        };
        let (o, fwd, left) = (at([0.0, 0.0]), at([1.0, 0.0]), at([0.0, 1.0]));
        assert!(fwd.1 < o.1 && (fwd.0 - o.0).abs() < 1e-9);
        assert!(left.0 < o.0 && (left.1 - o.1).abs() < 1e-9);
        // Equal scale: 1 m forward and 1 m left are the same number of pixels, and both axes
        // have the same tick step.
        assert!(((o.1 - fwd.1) - (o.0 - left.0)).abs() < 1e-9);
        let step = |ax: &Axis| (ax.ticks[1].value - ax.ticks[0].value).abs();
        assert!((step(&a.x) - step(&a.y)).abs() < 1e-12);
        // Tick values run leftwards along the horizontal axis (left is +y).
        assert!(a.x.frac(a.x.ticks[0].value) > a.x.frac(a.x.ticks[1].value));
    }

    fn example(dir: &Path) -> Example {
        let (cur, goal) = (dir.join("a.png"), dir.join("b.png"));
        image::RgbImage::from_pixel(64, 48, Rgb([200, 10, 200]))
            .save(&cur)
            .unwrap();
        image::RgbImage::from_pixel(64, 48, Rgb([10, 200, 200]))
            .save(&goal)
            .unwrap();
        let path = |k: f64| -> Vec<Point> {
            (1..=5)
                .map(|i| [0.2 * i as f64, k * (i * i) as f64])
                .collect()
        };
        Example {
            traj: "traj_7".into(),
            time: 12,
            goal_frame: 32,
            curvature: 0.8,
            odometry: (0..=20)
                .map(|i| [0.05 * i as f64, 0.002 * (i * i) as f64])
                .collect(),
            spacings: (1..=3)
                .map(|s| SpacingTrajectory {
                    spacing: s,
                    phi: 0.1 * s as f64,
                    predicted: path(0.01 * s as f64),
                    label: path(0.02),
                    obs_frames: vec![],
                })
                .collect(),
            current_image: cur,
            goal_image: goal,
        }
    }

    #[test]
    fn the_figure_has_a_title_tick_values_and_a_legend() {
        let dir = tempfile::tempdir().unwrap();
        let ex = example(dir.path());
        let img = figure(&ex, "VISTA on synth_mid (test split)").unwrap();
        let dark_in = |x0: u32, y0: u32, x1: u32, y1: u32| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|&(x, y)| *img.get_pixel(x, y) == BLACK)
                .count()
        };
        // Title band: the first text line.
        assert!(dark_in(0, PAD as u32, W, (PAD + 15) as u32) > 100);
        // The thumbnails are shown.
        assert!(img.pixels().any(|p| p.0 == [200, 10, 200]));
        assert!(img.pixels().any(|p| p.0 == [10, 200, 200]));
        // Tick values left of the panel and below it.
        let probe = {
            let mut all = ex.odometry.clone();
            for s in &ex.spacings {
                all.extend(&s.predicted);
            }
            metric_axes(&all, 0, 0, 100)
        };
        let m = Axes::margins(&probe.x, &probe.y, 2);
        let left = (PAD + m.left) as u32;
        assert!(dark_in(PAD as u32, 300, left - 6, img.height() - 150) > 100);
        // Legend: a swatch of every spacing's colour below the panel, and every label drawn
        // with real glyphs.
        for s in &ex.spacings {
            let col = spacing_color(s.spacing);
            assert!(img.pixels().any(|p| *p == col), "spacing {}", s.spacing);
        }
        for e in entries(&ex) {
            for ch in e.label.chars() {
                assert!(glyph(ch).is_some(), "{ch:?} in {:?}", e.label);
            }
        }
        for ch in Y_LABEL.chars().chain(X_LABEL.chars()) {
            assert!(glyph(ch).is_some(), "{ch:?}");
        }
        assert_ne!(*img.get_pixel(0, 0), BLACK);
        assert_eq!(*img.get_pixel(W - 1, img.height() - 1), WHITE);
    }
}
