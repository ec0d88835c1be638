//! Figure 2 of the paper as a PNG: one sample's predicted metric trajectories per observation
//! spacing, over the recorded path, with the current and goal images above. Drawn with the
//! `image` crate alone (polylines, squares and a 3×5 pixel font) so the evaluation needs no
//! plotting dependency.
//!
//! The view is top-down from behind the robot: forward (robot x) points up, left (robot y)
//! points left, equal scale on both axes, grid lines at a round spacing named in the caption.

use std::path::Path;

use anyhow::{Context as _, Result};
use image::{imageops, Rgb, RgbImage};

use super::scale_consistency::Example;
use crate::geometry::Point;

const WHITE: Rgb<u8> = Rgb([255, 255, 255]);
const BLACK: Rgb<u8> = Rgb([0, 0, 0]);
const GRID: Rgb<u8> = Rgb([225, 225, 225]);
const ODOMETRY: Rgb<u8> = Rgb([150, 150, 150]);

/// Colour of spacing s (matplotlib's tab10 order, s = 1 first).
pub fn spacing_color(s: usize) -> Rgb<u8> {
    const TAB10: [[u8; 3]; 8] = [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [23, 190, 207],
    ];
    Rgb(TAB10[(s.max(1) - 1) % TAB10.len()])
}

/// 3×5 glyph rows (bit 2 = left column); None for characters without one (drawn as a space).
fn glyph(c: char) -> Option<[u8; 5]> {
    let g = match c.to_ascii_lowercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        '_' => [0, 0, 0, 0, 7],
        '=' => [0, 7, 0, 7, 0],
        ':' => [0, 2, 0, 2, 0],
        '>' => [4, 2, 1, 2, 4],
        '(' => [2, 4, 4, 4, 2],
        ')' => [2, 1, 1, 1, 2],
        '/' => [1, 1, 2, 4, 4],
        'a' => [0, 3, 5, 5, 3],
        'b' => [4, 6, 5, 5, 6],
        'c' => [0, 3, 4, 4, 3],
        'd' => [1, 3, 5, 5, 3],
        'e' => [2, 5, 7, 4, 3],
        'f' => [3, 4, 6, 4, 4],
        'g' => [3, 5, 3, 1, 6],
        'h' => [4, 4, 7, 5, 5],
        'i' => [2, 0, 2, 2, 2],
        'j' => [1, 0, 1, 5, 2],
        'k' => [4, 5, 6, 6, 5],
        'l' => [6, 2, 2, 2, 7],
        'm' => [0, 7, 7, 5, 5],
        'n' => [0, 6, 5, 5, 5],
        'o' => [0, 2, 5, 5, 2],
        'p' => [0, 6, 5, 6, 4],
        'q' => [0, 3, 5, 3, 1],
        'r' => [0, 5, 6, 4, 4],
        's' => [0, 3, 6, 3, 6],
        't' => [2, 7, 2, 2, 3],
        'u' => [0, 5, 5, 5, 3],
        'v' => [0, 5, 5, 5, 2],
        'w' => [0, 5, 5, 7, 7],
        'x' => [0, 5, 2, 2, 5],
        'y' => [5, 5, 3, 1, 6],
        'z' => [0, 7, 1, 4, 7],
        _ => return None,
    };
    Some(g)
}

/// An RGB canvas with the few primitives the figure needs (clipped at the borders).
pub struct Canvas {
    pub img: RgbImage,
}

impl Canvas {
    pub fn new(w: u32, h: u32) -> Self {
        Self {
            img: RgbImage::from_pixel(w, h, WHITE),
        }
    }

    fn put(&mut self, x: i64, y: i64, c: Rgb<u8>) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, c);
        }
    }

    /// A filled square of side `2r + 1` centred on (x, y).
    pub fn square(&mut self, x: f64, y: f64, r: i64, c: Rgb<u8>) {
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        for dy in -r..=r {
            for dx in -r..=r {
                self.put(cx + dx, cy + dy, c);
            }
        }
    }

    /// A line of the given thickness (stamped squares every half pixel along it).
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), thickness: i64, c: Rgb<u8>) {
        let len = (b.0 - a.0).hypot(b.1 - a.1);
        let n = (len * 2.0).ceil().max(1.0) as usize;
        let r = (thickness - 1) / 2;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            self.square(a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1), r, c);
        }
    }

    pub fn polyline(&mut self, pts: &[(f64, f64)], thickness: i64, c: Rgb<u8>) {
        for w in pts.windows(2) {
            self.line(w[0], w[1], thickness, c);
        }
    }

    /// Text in the 3×5 font at `scale` pixels per font pixel; returns the width drawn.
    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: i64, c: Rgb<u8>) -> i64 {
        let mut cx = x;
        for ch in s.chars() {
            if let Some(g) = glyph(ch) {
                for (row, bits) in g.iter().enumerate() {
                    for col in 0..3 {
                        if bits & (4 >> col) != 0 {
                            for dy in 0..scale {
                                for dx in 0..scale {
                                    self.put(
                                        cx + col as i64 * scale + dx,
                                        y + row as i64 * scale + dy,
                                        c,
                                    );
                                }
                            }
                        }
                    }
                }
            }
            cx += 4 * scale;
        }
        cx - x
    }
}

/// The smallest of 1, 2, 5 × 10ⁿ metres that is at least `raw`.
pub fn nice_step(raw: f64) -> f64 {
    let raw = raw.max(1e-6);
    let mag = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * mag >= raw - 1e-12 {
            return m * mag;
        }
    }
    10.0 * mag
}

/// Maps robot-frame metres to pixels of a square panel: forward up, left left, equal scale.
pub struct View {
    /// Centre of the data in (u = −y, v = x) metres.
    cu: f64,
    cv: f64,
    /// Pixels per metre.
    scale: f64,
    ox: f64,
    oy: f64,
    size: f64,
}

impl View {
    /// Fits `points` (and the origin) into a `size`-pixel square at (ox, oy) with 8 % margins;
    /// at least 0.2 m across so a near-zero prediction is not blown up.
    pub fn fit(points: &[Point], ox: f64, oy: f64, size: f64) -> Self {
        let mut lo = [0.0f64, 0.0];
        let mut hi = [0.0f64, 0.0];
        for p in points
            .iter()
            .filter(|p| p[0].is_finite() && p[1].is_finite())
        {
            let (u, v) = (-p[1], p[0]);
            lo = [lo[0].min(u), lo[1].min(v)];
            hi = [hi[0].max(u), hi[1].max(v)];
        }
        let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(0.2) * 1.16;
        Self {
            cu: (lo[0] + hi[0]) / 2.0,
            cv: (lo[1] + hi[1]) / 2.0,
            scale: size / span,
            ox,
            oy,
            size,
        }
    }

    pub fn px(&self, p: Point) -> (f64, f64) {
        let (u, v) = (-p[1], p[0]);
        (
            self.ox + self.size / 2.0 + (u - self.cu) * self.scale,
            self.oy + self.size / 2.0 - (v - self.cv) * self.scale,
        )
    }

    /// Metres across the panel.
    pub fn span(&self) -> f64 {
        self.size / self.scale
    }
}

/// Draws the figure for one example.
pub fn figure(ex: &Example) -> Result<RgbImage> {
    const PANEL: u32 = 560;
    const THUMB_H: u32 = 180;
    const PAD: u32 = 10;
    let w = PANEL + 2 * PAD;
    let thumbs_h = THUMB_H + 30;
    let h = thumbs_h + PANEL + 2 * PAD + 24;
    let mut c = Canvas::new(w, h);

    // Current and goal images.
    let thumb_w = (PANEL - PAD) / 2;
    for (i, (path, label)) in [(&ex.current_image, "now"), (&ex.goal_image, "goal")]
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
        let x = PAD + i as u32 * (thumb_w + PAD);
        imageops::overlay(&mut c.img, &small, x as i64, (PAD + 20) as i64);
        let frame = if i == 0 { ex.time } else { ex.goal_frame };
        c.text(
            x as i64,
            PAD as i64,
            &format!("{label}: frame {frame}"),
            3,
            BLACK,
        );
    }

    // Trajectory panel.
    let oy = (thumbs_h + PAD) as f64;
    let mut all: Vec<Point> = ex.odometry.clone();
    for s in &ex.spacings {
        all.extend(&s.predicted);
    }
    let view = View::fit(&all, PAD as f64, oy, PANEL as f64);
    let step = nice_step(view.span() / 8.0);
    let (x0, y0) = (PAD as i64, oy as i64);
    let (x1, y1) = (x0 + PANEL as i64, y0 + PANEL as i64);
    // Grid: lines at multiples of `step` in robot x and y.
    let corner_a = [view.cv + view.span(), -(view.cu - view.span())];
    let corner_b = [view.cv - view.span(), -(view.cu + view.span())];
    let (xmin, xmax) = (corner_b[0].min(corner_a[0]), corner_b[0].max(corner_a[0]));
    let (ymin, ymax) = (corner_b[1].min(corner_a[1]), corner_b[1].max(corner_a[1]));
    let mut g = (xmin / step).floor() * step;
    while g <= xmax {
        let (_, py) = view.px([g, 0.0]);
        if py >= y0 as f64 && py <= y1 as f64 {
            let col = if g.abs() < step / 2.0 { ODOMETRY } else { GRID };
            c.line((x0 as f64, py), (x1 as f64, py), 1, col);
        }
        g += step;
    }
    let mut g = (ymin / step).floor() * step;
    while g <= ymax {
        let (px, _) = view.px([0.0, g]);
        if px >= x0 as f64 && px <= x1 as f64 {
            let col = if g.abs() < step / 2.0 { ODOMETRY } else { GRID };
            c.line((px, y0 as f64), (px, y1 as f64), 1, col);
        }
        g += step;
    }
    for (a, b) in [
        ((x0, y0), (x1, y0)),
        ((x1, y0), (x1, y1)),
        ((x1, y1), (x0, y1)),
        ((x0, y1), (x0, y0)),
    ] {
        c.line((a.0 as f64, a.1 as f64), (b.0 as f64, b.1 as f64), 1, BLACK);
    }

    let odo: Vec<(f64, f64)> = ex.odometry.iter().map(|&p| view.px(p)).collect();
    c.polyline(&odo, 5, ODOMETRY);
    for s in &ex.spacings {
        let col = spacing_color(s.spacing);
        let mut pts = vec![view.px([0.0, 0.0])];
        pts.extend(s.predicted.iter().map(|&p| view.px(p)));
        c.polyline(&pts, 2, col);
        for &p in &pts[1..] {
            c.square(p.0, p.1, 3, col);
        }
    }
    let (rx, ry) = view.px([0.0, 0.0]);
    c.square(rx, ry, 5, BLACK);

    // Legend and caption.
    let mut ly = y0 + 8;
    let lx = x0 + 8;
    c.line(
        (lx as f64, (ly + 7) as f64),
        ((lx + 24) as f64, (ly + 7) as f64),
        5,
        ODOMETRY,
    );
    c.text(lx + 32, ly, "odometry", 3, BLACK);
    for s in &ex.spacings {
        ly += 22;
        let col = spacing_color(s.spacing);
        c.line(
            (lx as f64, (ly + 7) as f64),
            ((lx + 24) as f64, (ly + 7) as f64),
            2,
            col,
        );
        c.square((lx + 12) as f64, (ly + 7) as f64, 3, col);
        c.text(
            lx + 32,
            ly,
            &format!("s={}  phi={:.3} m", s.spacing, s.phi),
            3,
            BLACK,
        );
    }
    c.text(
        x0,
        y1 + 6,
        &format!("{} t={}  grid {} m", ex.traj, ex.time, fmt_step(step)),
        3,
        BLACK,
    );
    Ok(c.img)
}

fn fmt_step(step: f64) -> String {
    let s = format!("{step:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// [`figure`] written as a PNG.
pub fn write_figure(ex: &Example, path: &Path) -> Result<()> {
    let img = figure(ex)?;
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_steps() {
        assert_eq!(nice_step(0.07), 0.1);
        assert_eq!(nice_step(0.1), 0.1);
        assert_eq!(nice_step(0.11), 0.2);
        assert_eq!(nice_step(3.0), 5.0);
    }

    #[test]
    fn view_puts_forward_up_and_left_left() {
        let v = View::fit(&[[1.0, 0.0], [0.0, 1.0]], 0.0, 0.0, 100.0);
        let o = v.px([0.0, 0.0]);
        let fwd = v.px([1.0, 0.0]);
        let left = v.px([0.0, 1.0]);
        assert!(fwd.1 < o.1 && (fwd.0 - o.0).abs() < 1e-9);
        assert!(left.0 < o.0 && (left.1 - o.1).abs() < 1e-9);
        // Equal scale: 1 m forward and 1 m left are the same number of pixels.
        assert!(((o.1 - fwd.1) - (o.0 - left.0)).abs() < 1e-9);
    }

    #[test]
    fn lines_and_text_touch_pixels() {
        let mut c = Canvas::new(40, 20);
        c.line((0.0, 10.0), (39.0, 10.0), 1, BLACK);
        assert!((0..40).all(|x| *c.img.get_pixel(x, 10) == BLACK));
        let w = c.text(0, 0, "s=1", 1, BLACK);
        assert_eq!(w, 12);
        // '1' has its stem in the middle column of its cell (x = 8 + 1).
        assert_eq!(*c.img.get_pixel(9, 2), BLACK);
        assert_eq!(*c.img.get_pixel(8, 2), WHITE);
    }
}
