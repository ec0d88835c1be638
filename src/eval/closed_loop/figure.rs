//! The trajectory figure of one scenario, in the style of the paper's: the world from above, the
//! reference path, every trial's path (one colour per predictor), collisions as red stars and
//! successful ends as green dots, one panel per cell, with metre ticks, axis labels, a legend
//! and a title.
//!
//! All drawing is here, on [`crate::plot::Canvas`] (its lines, squares and bitmap font),
//! so a better plotting module can replace this one file.

use std::path::Path;

use anyhow::{Context as _, Result};
use image::Rgb;

use super::metrics::Outcome;
use super::{Cell, TrialResult};
use crate::eval::plot::spacing_color;
use crate::geometry::Point;
use crate::plot::{nice_step, text_width, Canvas};
use crate::sim::{Route, Scenario, World};

const BLACK: Rgb<u8> = Rgb([0, 0, 0]);
const WALL: Rgb<u8> = Rgb([90, 90, 95]);
const FLOOR: Rgb<u8> = Rgb([246, 246, 242]);
const DOOR: Rgb<u8> = Rgb([150, 95, 45]);
const REFERENCE: Rgb<u8> = Rgb([30, 30, 30]);
const TICK: Rgb<u8> = Rgb([110, 110, 110]);
const GREEN: Rgb<u8> = Rgb([20, 170, 60]);
const RED: Rgb<u8> = Rgb([220, 20, 30]);
const GREY: Rgb<u8> = Rgb([120, 120, 120]);

/// One predictor's trials, drawn in one colour.
pub struct Series<'a> {
    pub name: &'a str,
    pub trials: &'a [TrialResult],
}

/// World metres → pixels of one panel: x right, y up, equal scale.
struct Frame {
    x0: f64,
    y1: f64,
    scale: f64,
    ox: f64,
    oy: f64,
}

impl Frame {
    fn px(&self, p: Point) -> (f64, f64) {
        (
            self.ox + (p[0] - self.x0) * self.scale,
            self.oy + (self.y1 - p[1]) * self.scale,
        )
    }
}

fn fill_rect(c: &mut Canvas, x0: f64, y0: f64, x1: f64, y1: f64, col: Rgb<u8>) {
    let (w, h) = (c.img.width() as i64, c.img.height() as i64);
    let (a, b) = (x0.min(x1).round() as i64, x0.max(x1).round() as i64);
    let (d, e) = (y0.min(y1).round() as i64, y0.max(y1).round() as i64);
    for y in d.max(0)..e.min(h) {
        for x in a.max(0)..b.min(w) {
            c.img.put_pixel(x as u32, y as u32, col);
        }
    }
}

/// A filled five-pointed star of outer radius `r` pixels.
fn star(c: &mut Canvas, x: f64, y: f64, r: f64, col: Rgb<u8>) {
    let pts: Vec<(f64, f64)> = (0..10)
        .map(|k| {
            let a = -std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::PI / 5.0;
            let rr = if k % 2 == 0 { r } else { r * 0.45 };
            (x + rr * a.cos(), y + rr * a.sin())
        })
        .collect();
    let inside = |px: f64, py: f64| {
        let mut odd = false;
        for i in 0..pts.len() {
            let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
            if (a.1 > py) != (b.1 > py) && px < a.0 + (py - a.1) / (b.1 - a.1) * (b.0 - a.0) {
                odd = !odd;
            }
        }
        odd
    };
    let ri = r.ceil() as i64;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            let (px, py) = (x.round() + dx as f64, y.round() + dy as f64);
            if inside(px, py) {
                c.square(px, py, 0, col);
            }
        }
    }
}

fn disc(c: &mut Canvas, x: f64, y: f64, r: f64, col: Rgb<u8>) {
    let ri = r.ceil() as i64;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            if ((dx * dx + dy * dy) as f64) <= r * r {
                c.square(x.round() + dx as f64, y.round() + dy as f64, 0, col);
            }
        }
    }
}

fn cross(c: &mut Canvas, x: f64, y: f64, r: f64, col: Rgb<u8>) {
    c.line((x - r, y - r), (x + r, y + r), 2, col);
    c.line((x - r, y + r), (x + r, y - r), 2, col);
}

/// Colour of series `i` (tab10, skipping its green and red, which mark outcomes).
fn series_colour(i: usize) -> Rgb<u8> {
    const ORDER: [usize; 6] = [1, 2, 5, 6, 7, 8];
    spacing_color(ORDER[i % ORDER.len()])
}

fn draw_world(c: &mut Canvas, f: &Frame, world: &World, closed: &[(usize, usize)]) {
    let (nx, ny) = world.grid_size();
    let cell = world.cell();
    for j in 0..ny {
        for i in 0..nx {
            let col = if closed.contains(&(i, j)) {
                DOOR
            } else if world.is_wall(i as i64, j as i64) {
                WALL
            } else {
                FLOOR
            };
            let (a, b) = f.px([i as f64 * cell, (j + 1) as f64 * cell]);
            let (d, e) = f.px([(i + 1) as f64 * cell, j as f64 * cell]);
            fill_rect(c, a, b, d, e, col);
        }
    }
}

/// Tick marks and labels (metres) under and left of the panel, and the axis names.
fn axes(c: &mut Canvas, f: &Frame, w_m: f64, h_m: f64) {
    let step = nice_step(w_m.max(h_m) / 6.0);
    let (left, top) = f.px([f.x0, f.y1]);
    let (right, bottom) = f.px([f.x0 + w_m, f.y1 - h_m]);
    c.line((left, bottom), (right, bottom), 1, BLACK);
    c.line((left, top), (left, bottom), 1, BLACK);
    let label = |v: f64| {
        if step >= 1.0 {
            format!("{v:.0}")
        } else {
            format!("{v:.1}")
        }
    };
    let mut v = (f.x0 / step).ceil() * step;
    while v <= f.x0 + w_m + 1e-9 {
        let (x, _) = f.px([v, 0.0]);
        c.line((x, bottom), (x, bottom + 5.0), 1, TICK);
        let s = label(v);
        c.text(
            x as i64 - (s.len() as i64 * 4) + 1,
            bottom as i64 + 8,
            &s,
            2,
            BLACK,
        );
        v += step;
    }
    let mut v = ((f.y1 - h_m) / step).ceil() * step;
    while v <= f.y1 + 1e-9 {
        let (_, y) = f.px([0.0, v]);
        c.line((left - 5.0, y), (left, y), 1, TICK);
        let s = label(v);
        c.text(
            left as i64 - 8 - s.len() as i64 * 8,
            y as i64 - 5,
            &s,
            2,
            BLACK,
        );
        v += step;
    }
    let xl = "x (m)";
    c.text(
        ((left + right) / 2.0) as i64 - 20,
        bottom as i64 + 24,
        xl,
        2,
        BLACK,
    );
    c.text(left as i64 - 44, top as i64 - 22, "y (m)", 2, BLACK);
}

/// The legend's lines besides one per series.
const LEGEND_FIXED: [&str; 3] = [
    "reference (recorded drive); black square: start",
    "success (green)  collision (red star)  incomplete (x)",
    "door: open in the map, closed at deployment until it reopens",
];

/// Draws the figure: one panel per cell, all series on each.
pub fn figure(
    scenario: &Scenario,
    cells: &[Cell],
    series: &[Series<'_>],
) -> Result<image::RgbImage> {
    let world = &scenario.world;
    let (nx, ny) = world.grid_size();
    let (w_m, h_m) = (nx as f64 * world.cell(), ny as f64 * world.cell());
    const PANEL: f64 = 340.0;
    let scale = PANEL / w_m.max(h_m);
    let (pw, ph) = (w_m * scale, h_m * scale);
    let (ml, mr, mt, mb) = (64.0, 26.0, 40.0, 44.0);
    let cols = cells.len().clamp(1, 3);
    let rows = cells.len().div_ceil(3).max(1);
    let legend_h = 22.0 * (series.len() as f64 + 3.0) + 10.0;
    let title_h = 34.0;
    let n_trials: usize = series.iter().map(|s| s.trials.len()).max().unwrap_or(0);
    let title = format!(
        "{} (seed {}): reference {:.1} m; trials per cell: {}",
        scenario.kind,
        scenario.seed,
        scenario.reference_length(),
        n_trials / cells.len().max(1)
    );
    // Wide enough for the title and every legend line, whatever the number of panels.
    let text_w = std::iter::once(text_width(&title, 2) + 20)
        .chain(LEGEND_FIXED.iter().map(|l| text_width(l, 2) + 68))
        .chain(series.iter().map(|s| text_width(s.name, 2) + 68))
        .max()
        .unwrap_or(0) as f64;
    let width = (cols as f64 * (ml + pw + mr)).max(420.0).max(text_w);
    let height = title_h + rows as f64 * (mt + ph + mb) + legend_h;
    let mut c = Canvas::new(width.ceil() as u32, height.ceil() as u32);
    c.text(10, 10, &title, 2, BLACK);
    let reference: Route = scenario.reference();
    let closed: Vec<(usize, usize)> = scenario
        .door
        .as_ref()
        .map(|d| d.cells.clone())
        .unwrap_or_default();
    for (k, cell) in cells.iter().enumerate() {
        let (col, row) = (k % 3, k / 3);
        let f = Frame {
            x0: 0.0,
            y1: h_m,
            scale,
            ox: col as f64 * (ml + pw + mr) + ml,
            oy: title_h + row as f64 * (mt + ph + mb) + mt,
        };
        draw_world(&mut c, &f, world, &closed);
        axes(&mut c, &f, w_m, h_m);
        c.text(
            f.ox as i64 + 4,
            f.oy as i64 - 36,
            &format!(
                "{}: {} m/s {} hz (step {:.3} m)",
                cell.name,
                cell.max_linear_velocity,
                cell.control_rate,
                cell.step_size()
            ),
            2,
            BLACK,
        );
        let mut ref_px: Vec<(f64, f64)> = reference.points().iter().map(|&p| f.px(p)).collect();
        if reference.is_closed() {
            ref_px.push(ref_px[0]);
        }
        c.polyline(&ref_px, 3, REFERENCE);
        for (si, s) in series.iter().enumerate() {
            let colour = series_colour(si);
            for t in s.trials.iter().filter(|t| t.cell == cell.name) {
                let pts: Vec<(f64, f64)> = t
                    .path
                    .iter()
                    .map(|p| f.px([p[0] as f64, p[1] as f64]))
                    .collect();
                c.polyline(&pts, 1, colour);
            }
        }
        // End markers on top of every path.
        for s in series {
            for t in s.trials.iter().filter(|t| t.cell == cell.name) {
                let Some(end) = t.path.last() else { continue };
                let (x, y) = f.px([end[0] as f64, end[1] as f64]);
                match t.metrics.outcome {
                    Outcome::Collision => star(&mut c, x, y, 7.0, RED),
                    Outcome::Success => disc(&mut c, x, y, 4.0, GREEN),
                    Outcome::Incomplete => cross(&mut c, x, y, 4.0, GREY),
                }
            }
        }
        let (sx, sy) = f.px([scenario.start.x, scenario.start.y]);
        c.square(sx, sy, 3, BLACK);
    }
    // Legend.
    let mut y = title_h + rows as f64 * (mt + ph + mb) + 6.0;
    let x = 16.0;
    let entry = |c: &mut Canvas, y: f64, label: &str| {
        c.text(x as i64 + 36, y as i64 - 5, label, 2, BLACK);
    };
    c.line((x, y), (x + 26.0, y), 3, REFERENCE);
    entry(&mut c, y, LEGEND_FIXED[0]);
    for (si, s) in series.iter().enumerate() {
        y += 22.0;
        c.line((x, y), (x + 26.0, y), 2, series_colour(si));
        entry(&mut c, y, s.name);
    }
    y += 22.0;
    disc(&mut c, x + 4.0, y, 4.0, GREEN);
    star(&mut c, x + 16.0, y, 7.0, RED);
    cross(&mut c, x + 28.0, y, 4.0, GREY);
    entry(&mut c, y, LEGEND_FIXED[1]);
    if scenario.door.is_some() {
        y += 22.0;
        fill_rect(&mut c, x, y - 4.0, x + 26.0, y + 4.0, DOOR);
        entry(&mut c, y, LEGEND_FIXED[2]);
    }
    Ok(c.img)
}

/// [`figure`] written as a PNG.
pub fn write_figure(
    path: &Path,
    scenario: &Scenario,
    cells: &[Cell],
    series: &[Series<'_>],
) -> Result<()> {
    let img = figure(scenario, cells, series)?;
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))
}
