//! Figures as PNGs with no plotting or font dependency, shared by every figure the project
//! writes (loss curves, Figure 2, sample strips): an RGB [`Canvas`], a 3×5 pixel bitmap font
//! (text never depends on the system's fonts), [`Axes`] with tick values and axis labels, and
//! legends. A leaf module: it knows nothing of data, models or training.

use image::{imageops, Rgb, RgbImage};

pub const WHITE: Rgb<u8> = Rgb([255, 255, 255]);
pub const BLACK: Rgb<u8> = Rgb([0, 0, 0]);
pub const GRID: Rgb<u8> = Rgb([225, 225, 225]);
/// Zero lines: darker than the grid, lighter than data.
pub const ZERO: Rgb<u8> = Rgb([170, 170, 170]);

/// Colour `i` of matplotlib's tab10 cycle (i = 0 first), for series without a fixed colour.
pub fn palette(i: usize) -> Rgb<u8> {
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
    Rgb(TAB10[i % TAB10.len()])
}

/// Drawn for characters the font lacks: a solid block, so a missing glyph is seen, never
/// silently dropped.
pub const MISSING_GLYPH: [u8; 5] = [7, 7, 7, 7, 7];

/// 3×5 glyph rows, top first (bit 2 = left column): printable ASCII and the few symbols the
/// labels use (², →, ×, φ, κ, μ, ·, °, ±). None for anything else.
pub fn glyph(c: char) -> Option<[u8; 5]> {
    let g = match c {
        ' ' => [0, 0, 0, 0, 0],
        '!' => [2, 2, 2, 0, 2],
        '"' => [5, 5, 0, 0, 0],
        '#' => [5, 7, 5, 7, 5],
        '$' => [3, 6, 2, 3, 6],
        '%' => [5, 1, 2, 4, 5],
        '&' => [2, 5, 2, 5, 3],
        '\'' => [2, 2, 0, 0, 0],
        '(' => [1, 2, 2, 2, 1],
        ')' => [4, 2, 2, 2, 4],
        '*' => [5, 2, 7, 2, 5],
        '+' => [0, 2, 7, 2, 0],
        ',' => [0, 0, 0, 2, 4],
        '-' => [0, 0, 7, 0, 0],
        '.' => [0, 0, 0, 0, 2],
        '/' => [1, 1, 2, 4, 4],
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
        ':' => [0, 2, 0, 2, 0],
        ';' => [0, 2, 0, 2, 4],
        '<' => [1, 2, 4, 2, 1],
        '=' => [0, 7, 0, 7, 0],
        '>' => [4, 2, 1, 2, 4],
        '?' => [6, 1, 2, 0, 2],
        '@' => [7, 5, 5, 4, 7],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 7, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '[' => [6, 4, 4, 4, 6],
        '\\' => [4, 4, 2, 1, 1],
        ']' => [3, 1, 1, 1, 3],
        '^' => [2, 5, 0, 0, 0],
        '_' => [0, 0, 0, 0, 7],
        '`' => [4, 2, 0, 0, 0],
        'a' => [0, 3, 5, 5, 3],
        'b' => [4, 6, 5, 5, 6],
        'c' => [0, 3, 4, 4, 3],
        'd' => [1, 3, 5, 5, 3],
        'e' => [0, 3, 7, 4, 3],
        'f' => [3, 4, 6, 4, 4],
        'g' => [0, 3, 5, 3, 6],
        'h' => [4, 6, 5, 5, 5],
        'i' => [2, 0, 2, 2, 2],
        'j' => [1, 0, 1, 5, 2],
        'k' => [4, 5, 6, 6, 5],
        'l' => [6, 2, 2, 2, 7],
        'm' => [0, 7, 7, 5, 5],
        'n' => [0, 6, 5, 5, 5],
        'o' => [0, 2, 5, 5, 2],
        'p' => [0, 6, 5, 6, 4],
        'q' => [0, 3, 5, 3, 1],
        'r' => [0, 3, 4, 4, 4],
        's' => [0, 3, 4, 1, 6],
        't' => [2, 7, 2, 2, 1],
        'u' => [0, 5, 5, 5, 3],
        'v' => [0, 5, 5, 5, 2],
        'w' => [0, 5, 5, 7, 5],
        'x' => [0, 5, 2, 2, 5],
        'y' => [0, 5, 5, 2, 4],
        'z' => [0, 7, 1, 4, 7],
        '{' => [3, 2, 6, 2, 3],
        '|' => [2, 2, 2, 2, 2],
        '}' => [6, 2, 3, 2, 6],
        '~' => [0, 0, 3, 6, 0],
        '²' => [6, 1, 2, 7, 0],
        '→' => [2, 1, 7, 1, 2],
        '×' => [0, 5, 2, 5, 0],
        'φ' => [2, 7, 5, 7, 2],
        'κ' => [0, 5, 6, 6, 5],
        'μ' => [0, 5, 5, 7, 4],
        '·' => [0, 0, 2, 0, 0],
        '°' => [2, 5, 2, 0, 0],
        '±' => [2, 7, 2, 0, 7],
        _ => return None,
    };
    Some(g)
}

/// Pixels one character advances at `scale` (3 columns and a 1-column gap).
pub fn advance(scale: i64) -> i64 {
    4 * scale
}

/// Width in pixels of `s` drawn at `scale` (no trailing gap).
pub fn text_width(s: &str, scale: i64) -> i64 {
    let n = s.chars().count() as i64;
    (n * advance(scale) - scale).max(0)
}

/// Height in pixels of a line of text at `scale`.
pub fn text_height(scale: i64) -> i64 {
    5 * scale
}

/// `s` cut to at most `max_width` pixels at `scale`, ending in ".." when cut (long run names
/// must not run off the image).
pub fn fit_text(s: &str, max_width: i64, scale: i64) -> String {
    if text_width(s, scale) <= max_width {
        return s.to_owned();
    }
    let keep = ((max_width + scale) / advance(scale) - 2).max(0) as usize;
    let mut out: String = s.chars().take(keep).collect();
    out.push_str("..");
    out
}

/// A pixel rectangle, both corners inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    pub x0: i64,
    pub y0: i64,
    pub x1: i64,
    pub y1: i64,
}

impl Rect {
    pub fn new(x0: i64, y0: i64, x1: i64, y1: i64) -> Self {
        Self { x0, y0, x1, y1 }
    }

    pub fn contains(&self, x: i64, y: i64) -> bool {
        (self.x0..=self.x1).contains(&x) && (self.y0..=self.y1).contains(&y)
    }
}

/// An RGB image with drawing primitives, clipped to the image and to an optional rectangle.
pub struct Canvas {
    pub img: RgbImage,
    clip: Option<Rect>,
}

impl Canvas {
    pub fn new(w: u32, h: u32) -> Self {
        Self::filled(w, h, WHITE)
    }

    pub fn filled(w: u32, h: u32, c: Rgb<u8>) -> Self {
        Self {
            img: RgbImage::from_pixel(w, h, c),
            clip: None,
        }
    }

    pub fn width(&self) -> i64 {
        self.img.width() as i64
    }

    pub fn height(&self) -> i64 {
        self.img.height() as i64
    }

    /// Restricts drawing to `r` (None: the whole image).
    pub fn set_clip(&mut self, r: Option<Rect>) {
        self.clip = r;
    }

    pub fn put(&mut self, x: i64, y: i64, c: Rgb<u8>) {
        if self.clip.is_some_and(|r| !r.contains(x, y)) {
            return;
        }
        if x >= 0 && y >= 0 && x < self.width() && y < self.height() {
            self.img.put_pixel(x as u32, y as u32, c);
        }
    }

    pub fn fill(&mut self, r: Rect, c: Rgb<u8>) {
        for y in r.y0..=r.y1 {
            for x in r.x0..=r.x1 {
                self.put(x, y, c);
            }
        }
    }

    /// The outline of `r`, `t` pixels thick, inside it.
    pub fn frame(&mut self, r: Rect, t: i64, c: Rgb<u8>) {
        for i in 0..t {
            let (x0, y0, x1, y1) = (r.x0 + i, r.y0 + i, r.x1 - i, r.y1 - i);
            self.fill(Rect::new(x0, y0, x1, y0), c);
            self.fill(Rect::new(x0, y1, x1, y1), c);
            self.fill(Rect::new(x0, y0, x0, y1), c);
            self.fill(Rect::new(x1, y0, x1, y1), c);
        }
    }

    /// A filled square of side `2r + 1` centred on (x, y).
    pub fn square(&mut self, x: f64, y: f64, r: i64, c: Rgb<u8>) {
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        self.fill(Rect::new(cx - r, cy - r, cx + r, cy + r), c);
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

    /// `img` with its top-left corner at (x, y).
    pub fn image(&mut self, img: &RgbImage, x: i64, y: i64) {
        imageops::overlay(&mut self.img, img, x, y);
    }

    fn glyph_at(&mut self, g: [u8; 5], x: i64, y: i64, scale: i64, up: bool, c: Rgb<u8>) {
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3i64 {
                if bits & (4 >> col) == 0 {
                    continue;
                }
                let (row, col) = (row as i64, col);
                for dy in 0..scale {
                    for dx in 0..scale {
                        if up {
                            // Turned a quarter left: glyph rows run left to right, columns
                            // bottom to top.
                            self.put(x + row * scale + dy, y - col * scale - dx, c);
                        } else {
                            self.put(x + col * scale + dx, y + row * scale + dy, c);
                        }
                    }
                }
            }
        }
    }

    /// Text in the 3×5 font at `scale` pixels per font pixel, top-left at (x, y); returns the
    /// width drawn ([`text_width`]).
    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: i64, c: Rgb<u8>) -> i64 {
        for (i, ch) in s.chars().enumerate() {
            let g = glyph(ch).unwrap_or(MISSING_GLYPH);
            self.glyph_at(g, x + i as i64 * advance(scale), y, scale, false, c);
        }
        text_width(s, scale)
    }

    /// Text centred horizontally on `cx`.
    pub fn text_centered(&mut self, cx: i64, y: i64, s: &str, scale: i64, c: Rgb<u8>) {
        self.text(cx - text_width(s, scale) / 2, y, s, scale, c);
    }

    /// Text ending at `right`.
    pub fn text_right(&mut self, right: i64, y: i64, s: &str, scale: i64, c: Rgb<u8>) {
        self.text(right - text_width(s, scale) + 1, y, s, scale, c);
    }

    /// Text read bottom to top (a vertical axis label), centred on `cy`, its glyphs' tops at
    /// column `x`.
    pub fn text_up(&mut self, x: i64, cy: i64, s: &str, scale: i64, c: Rgb<u8>) {
        let bottom = cy + text_width(s, scale) / 2;
        for (i, ch) in s.chars().enumerate() {
            let g = glyph(ch).unwrap_or(MISSING_GLYPH);
            self.glyph_at(g, x, bottom - i as i64 * advance(scale), scale, true, c);
        }
    }

    /// A title line at `scale` 3 and an optional subtitle at 2, left-aligned at (x, y), cut to
    /// `max_width`; returns the y below them.
    pub fn heading(&mut self, x: i64, y: i64, max_width: i64, title: &str, sub: &str) -> i64 {
        self.text(x, y, &fit_text(title, max_width, 3), 3, BLACK);
        let mut y = y + text_height(3) + 6;
        if !sub.is_empty() {
            self.text(x, y, &fit_text(sub, max_width, 2), 2, BLACK);
            y += text_height(2) + 6;
        }
        y
    }
}

/// The smallest of 1, 2, 5 × 10ⁿ that is at least `raw`.
pub fn nice_step(raw: f64) -> f64 {
    let raw = raw.max(1e-12);
    let mag = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * mag >= raw * (1.0 - 1e-9) {
            return m * mag;
        }
    }
    10.0 * mag
}

/// A tick: where it is, and the text under it.
#[derive(Debug, Clone, PartialEq)]
pub struct Tick {
    pub value: f64,
    pub label: String,
}

/// `v` with as many decimals as a tick `step` needs ("0.25" for 0.05 steps; "-0" is "0").
pub fn format_tick(v: f64, step: f64) -> String {
    let decimals = (-step.log10().floor()).clamp(0.0, 9.0) as usize;
    let s = format!("{v:.decimals$}");
    if s.trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        "0".into()
    } else {
        s
    }
}

/// Ticks at multiples of a 1-2-5 step (at least `min_step`) inside [min(a, b), max(a, b)],
/// about `target` of them.
pub fn linear_ticks(a: f64, b: f64, target: usize, min_step: f64) -> Vec<Tick> {
    let (lo, hi) = (a.min(b), a.max(b));
    if !(lo.is_finite() && hi.is_finite()) {
        return vec![];
    }
    let step = nice_step(((hi - lo) / target.max(1) as f64).max(min_step));
    let eps = step * 1e-9;
    let (k0, k1) = (
        ((lo - eps) / step).ceil() as i64,
        ((hi + eps) / step).floor() as i64,
    );
    (k0..=k1)
        .map(|k| {
            let value = k as f64 * step;
            Tick {
                value,
                label: format_tick(value, step),
            }
        })
        .collect()
}

/// `m`·10^`e` written plainly between 0.0001 and 99999, else as "me-5".
fn format_power(m: i64, e: i32) -> String {
    if (-4..=4).contains(&e) {
        let v = m as f64 * 10f64.powi(e);
        format_tick(v, 10f64.powi(e.min(0)))
    } else {
        format!("{m}e{e}")
    }
}

/// Ticks for a log axis over [lo, hi] (positive values): every decade when the range spans
/// two or more, 1-2-5 in each decade when it spans one or more, all of 1…9 when under one;
/// a linear 1-2-5 set when still fewer than two fall inside.
pub fn log_ticks(lo: f64, hi: f64) -> Vec<Tick> {
    let (lo, hi) = (lo.min(hi), lo.max(hi));
    if !(lo > 0.0 && hi.is_finite()) {
        return vec![];
    }
    let decades = hi.log10() - lo.log10();
    let mantissas: &[i64] = if decades >= 2.0 {
        &[1]
    } else if decades >= 1.0 {
        &[1, 2, 5]
    } else {
        &[1, 2, 3, 4, 5, 6, 7, 8, 9]
    };
    let mut ticks = vec![];
    for e in (lo.log10().floor() as i32)..=(hi.log10().ceil() as i32) {
        for &m in mantissas {
            let value = m as f64 * 10f64.powi(e);
            if value >= lo * (1.0 - 1e-9) && value <= hi * (1.0 + 1e-9) {
                ticks.push(Tick {
                    value,
                    label: format_power(m, e),
                });
            }
        }
    }
    if ticks.len() < 2 {
        return linear_ticks(lo, hi, 4, 0.0);
    }
    ticks
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    Linear,
    Log10,
}

/// One axis: its label (with units), the values at its two ends (`lo` at the left or bottom;
/// `lo > hi` runs the axis backwards) and its ticks.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    pub label: String,
    pub lo: f64,
    pub hi: f64,
    pub scale: Scale,
    pub ticks: Vec<Tick>,
}

impl Axis {
    /// A linear axis with about six ticks.
    pub fn linear(label: &str, lo: f64, hi: f64) -> Self {
        Self::linear_min_step(label, lo, hi, 0.0)
    }

    /// A linear axis whose ticks are at least `min_step` apart (1 for counts).
    pub fn linear_min_step(label: &str, lo: f64, hi: f64, min_step: f64) -> Self {
        Self {
            label: label.into(),
            lo,
            hi,
            scale: Scale::Linear,
            ticks: linear_ticks(lo, hi, 6, min_step),
        }
    }

    /// A log₁₀ axis over positive `lo`..`hi`.
    pub fn log10(label: &str, lo: f64, hi: f64) -> Self {
        Self {
            label: label.into(),
            lo,
            hi,
            scale: Scale::Log10,
            ticks: log_ticks(lo, hi),
        }
    }

    /// Position of `v` along the axis: 0 at `lo`, 1 at `hi`; None when it cannot be shown
    /// (not finite, or ≤ 0 on a log axis).
    pub fn frac(&self, v: f64) -> Option<f64> {
        let f = match self.scale {
            Scale::Linear => (v - self.lo) / (self.hi - self.lo),
            Scale::Log10 if v > 0.0 => {
                (v.log10() - self.lo.log10()) / (self.hi.log10() - self.lo.log10())
            }
            Scale::Log10 => return None,
        };
        f.is_finite().then_some(f)
    }

    fn widest_tick(&self, scale: i64) -> i64 {
        self.ticks
            .iter()
            .map(|t| text_width(&t.label, scale))
            .max()
            .unwrap_or(0)
    }
}

const TICK_LEN: i64 = 4;
const GAP: i64 = 5;

/// Room the tick labels and axis labels need around a plot frame, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Margins {
    pub left: i64,
    pub right: i64,
    pub top: i64,
    pub bottom: i64,
}

/// A plot frame with its two axes: maps data to pixels and draws grid, ticks and labels.
#[derive(Debug, Clone, PartialEq)]
pub struct Axes {
    pub rect: Rect,
    pub x: Axis,
    pub y: Axis,
    /// Font scale of tick and axis labels.
    pub text_scale: i64,
}

impl Axes {
    /// What [`Axes::draw`] puts outside the frame for these axes.
    pub fn margins(x: &Axis, y: &Axis, text_scale: i64) -> Margins {
        let th = text_height(text_scale);
        let half_last_x = x
            .ticks
            .iter()
            .map(|t| text_width(&t.label, text_scale) / 2)
            .max()
            .unwrap_or(0);
        Margins {
            left: TICK_LEN + GAP + y.widest_tick(text_scale) + GAP + th + 2,
            right: half_last_x + 2,
            top: th / 2 + 2,
            bottom: TICK_LEN + GAP + th + GAP + th + 2,
        }
    }

    /// The axes filling `outer`, their labels inside it.
    pub fn within(outer: Rect, x: Axis, y: Axis, text_scale: i64) -> Self {
        let m = Self::margins(&x, &y, text_scale);
        Self {
            rect: Rect::new(
                outer.x0 + m.left,
                outer.y0 + m.top,
                outer.x1 - m.right,
                outer.y1 - m.bottom,
            ),
            x,
            y,
            text_scale,
        }
    }

    /// Pixel of data point (x, y); None when either coordinate cannot be shown.
    pub fn px(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let (fx, fy) = (self.x.frac(x)?, self.y.frac(y)?);
        let r = self.rect;
        Some((
            r.x0 as f64 + fx * (r.x1 - r.x0) as f64,
            r.y1 as f64 - fy * (r.y1 - r.y0) as f64,
        ))
    }

    /// Grid lines at the ticks, `zero` lines through 0 (when inside), the frame, tick marks,
    /// tick values and both axis labels.
    pub fn draw(&self, c: &mut Canvas, zero: bool) {
        let r = self.rect;
        let (s, th) = (self.text_scale, text_height(self.text_scale));
        let xs: Vec<(i64, &Tick)> = self
            .x
            .ticks
            .iter()
            .filter_map(|t| Some((self.x.frac(t.value)?, t)))
            .filter(|(f, _)| (-1e-9..=1.0 + 1e-9).contains(f))
            .map(|(f, t)| ((r.x0 as f64 + f * (r.x1 - r.x0) as f64).round() as i64, t))
            .collect();
        let ys: Vec<(i64, &Tick)> = self
            .y
            .ticks
            .iter()
            .filter_map(|t| Some((self.y.frac(t.value)?, t)))
            .filter(|(f, _)| (-1e-9..=1.0 + 1e-9).contains(f))
            .map(|(f, t)| ((r.y1 as f64 - f * (r.y1 - r.y0) as f64).round() as i64, t))
            .collect();
        for &(x, t) in &xs {
            let col = if zero && t.value == 0.0 { ZERO } else { GRID };
            c.fill(Rect::new(x, r.y0, x, r.y1), col);
        }
        for &(y, t) in &ys {
            let col = if zero && t.value == 0.0 { ZERO } else { GRID };
            c.fill(Rect::new(r.x0, y, r.x1, y), col);
        }
        c.frame(r, 1, BLACK);
        for &(x, t) in &xs {
            c.fill(Rect::new(x, r.y1, x, r.y1 + TICK_LEN), BLACK);
            c.text_centered(x, r.y1 + TICK_LEN + GAP, &t.label, s, BLACK);
        }
        for &(y, t) in &ys {
            c.fill(Rect::new(r.x0 - TICK_LEN, y, r.x0, y), BLACK);
            c.text_right(r.x0 - TICK_LEN - GAP, y - th / 2, &t.label, s, BLACK);
        }
        c.text_centered(
            (r.x0 + r.x1) / 2,
            r.y1 + TICK_LEN + GAP + th + GAP,
            &self.x.label,
            s,
            BLACK,
        );
        let left = r.x0 - TICK_LEN - GAP - self.y.widest_tick(s) - GAP - th;
        c.text_up(left, (r.y0 + r.y1) / 2, &self.y.label, s, BLACK);
    }

    /// A line through the data points, clipped to the frame; points that cannot be shown (NaN,
    /// ≤ 0 on a log axis) break it.
    pub fn polyline(&self, c: &mut Canvas, pts: &[(f64, f64)], thickness: i64, col: Rgb<u8>) {
        c.set_clip(Some(self.rect));
        let mut prev: Option<(f64, f64)> = None;
        for &(x, y) in pts {
            let p = self.px(x, y);
            if let (Some(a), Some(b)) = (prev, p) {
                c.line(a, b, thickness, col);
            }
            prev = p;
        }
        c.set_clip(None);
    }

    /// Square markers (side 2r + 1) at the data points, clipped to the frame.
    pub fn markers(&self, c: &mut Canvas, pts: &[(f64, f64)], r: i64, col: Rgb<u8>) {
        c.set_clip(Some(self.rect));
        for p in pts.iter().filter_map(|&(x, y)| self.px(x, y)) {
            c.square(p.0, p.1, r, col);
        }
        c.set_clip(None);
    }
}

/// How a legend entry shows its series.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Swatch {
    /// A line of this thickness.
    Line(Rgb<u8>, i64),
    /// A square marker of side 2r + 1.
    Marker(Rgb<u8>, i64),
    /// A line (thickness) with a marker (r) on it.
    LineMarker(Rgb<u8>, i64, i64),
}

#[derive(Debug, Clone, PartialEq)]
pub struct LegendEntry {
    pub swatch: Swatch,
    pub label: String,
}

impl LegendEntry {
    pub fn new(swatch: Swatch, label: impl Into<String>) -> Self {
        Self {
            swatch,
            label: label.into(),
        }
    }
}

const SWATCH_W: i64 = 26;

/// Top-left corners of the entries laid out left to right from (x, y), wrapping at `width`,
/// and the total height.
fn legend_layout(
    x: i64,
    y: i64,
    width: i64,
    entries: &[LegendEntry],
    scale: i64,
) -> (Vec<(i64, i64)>, i64) {
    let row_h = text_height(scale).max(11) + 6;
    let (mut cx, mut cy) = (x, y);
    let mut pos = Vec::with_capacity(entries.len());
    for e in entries {
        let w = SWATCH_W + 6 + text_width(&e.label, scale);
        if cx > x && cx + w > x + width {
            cx = x;
            cy += row_h;
        }
        pos.push((cx, cy));
        cx += w + 4 * scale + 8;
    }
    let h = if entries.is_empty() {
        0
    } else {
        cy - y + row_h
    };
    (pos, h)
}

/// Height [`legend`] will take.
pub fn legend_height(width: i64, entries: &[LegendEntry], scale: i64) -> i64 {
    legend_layout(0, 0, width, entries, scale).1
}

/// Draws the entries (swatch, then label) in rows from (x, y) within `width`; returns the
/// height used.
pub fn legend(
    c: &mut Canvas,
    x: i64,
    y: i64,
    width: i64,
    entries: &[LegendEntry],
    scale: i64,
) -> i64 {
    let (pos, h) = legend_layout(x, y, width, entries, scale);
    let th = text_height(scale);
    for (e, &(ex, ey)) in entries.iter().zip(&pos) {
        let mid = (ey + th / 2) as f64;
        let (a, b) = (ex as f64, (ex + SWATCH_W) as f64);
        match e.swatch {
            Swatch::Line(col, t) => c.line((a, mid), (b, mid), t, col),
            Swatch::Marker(col, r) => c.square((a + b) / 2.0, mid, r, col),
            Swatch::LineMarker(col, t, r) => {
                c.line((a, mid), (b, mid), t, col);
                c.square((a + b) / 2.0, mid, r, col);
            }
        }
        c.text(ex + SWATCH_W + 6, ey, &e.label, scale, BLACK);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn labels(t: &[Tick]) -> Vec<&str> {
        t.iter().map(|t| t.label.as_str()).collect()
    }

    #[test]
    fn nice_steps() {
        assert_eq!(nice_step(0.07), 0.1);
        assert_eq!(nice_step(0.1), 0.1);
        assert_eq!(nice_step(0.11), 0.2);
        assert_eq!(nice_step(3.0), 5.0);
        assert_eq!(nice_step(7.0), 10.0);
    }

    #[test]
    fn linear_ticks_are_round_values_inside_the_range() {
        assert_eq!(
            labels(&linear_ticks(0.0, 100.0, 6, 0.0)),
            ["0", "20", "40", "60", "80", "100"]
        );
        assert_eq!(
            labels(&linear_ticks(-0.33, 0.41, 6, 0.0)),
            ["-0.2", "0", "0.2", "0.4"]
        );
        // A reversed axis has the same ticks; counts keep whole steps.
        assert_eq!(
            linear_ticks(0.41, -0.33, 6, 0.0),
            linear_ticks(-0.33, 0.41, 6, 0.0)
        );
        assert_eq!(labels(&linear_ticks(0.0, 2.0, 6, 1.0)), ["0", "1", "2"]);
        assert_eq!(
            labels(&linear_ticks(0.0, 0.25, 5, 0.0)),
            ["0", "0.05", "0.10", "0.15", "0.20", "0.25"]
        );
    }

    #[test]
    fn log_ticks_are_decades_or_1_2_5() {
        assert_eq!(labels(&log_ticks(0.003, 40.0)), ["0.01", "0.1", "1", "10"]);
        assert_eq!(labels(&log_ticks(0.15, 3.0)), ["0.2", "0.5", "1", "2"]);
        assert_eq!(labels(&log_ticks(1.1, 7.0)), ["2", "3", "4", "5", "6", "7"]);
        assert_eq!(labels(&log_ticks(2e-7, 5e-5)), ["1e-6", "1e-5"]);
        // Under two ticks in a fifth of a decade: linear ones instead.
        assert_eq!(labels(&log_ticks(3.1, 4.9)), ["3.5", "4.0", "4.5"]);
    }

    #[test]
    fn every_printable_ascii_character_has_its_own_glyph() {
        let mut seen: HashMap<[u8; 5], char> = HashMap::new();
        let extra = "²→×φκμ·°±";
        for ch in (' '..='~').chain(extra.chars()) {
            let g = glyph(ch).unwrap_or_else(|| panic!("no glyph for {ch:?}"));
            assert_ne!(g, MISSING_GLYPH, "{ch:?} looks like a missing glyph");
            if let Some(other) = seen.insert(g, ch) {
                panic!("{ch:?} and {other:?} are drawn alike");
            }
        }
    }

    #[test]
    fn unknown_characters_are_drawn_as_a_block() {
        let mut c = Canvas::new(20, 10);
        let w = c.text(0, 0, "ж", 1, BLACK);
        assert_eq!(w, 3);
        let dark = c.img.pixels().filter(|p| **p == BLACK).count();
        assert_eq!(dark, 15);
    }

    #[test]
    fn lines_and_text_touch_pixels() {
        let mut c = Canvas::new(40, 20);
        c.line((0.0, 10.0), (39.0, 10.0), 1, BLACK);
        assert!((0..40).all(|x| *c.img.get_pixel(x, 10) == BLACK));
        let w = c.text(0, 0, "s=1", 1, BLACK);
        assert_eq!(w, 11);
        // '1' has its stem in the middle column of its cell (x = 8 + 1).
        assert_eq!(*c.img.get_pixel(9, 2), BLACK);
        assert_eq!(*c.img.get_pixel(8, 2), WHITE);
    }

    #[test]
    fn vertical_text_reads_bottom_to_top() {
        // "L" turned a quarter left: its stem (left column) becomes the bottom row, its foot
        // (bottom row) the right column.
        let mut c = Canvas::new(10, 10);
        c.text_up(2, 5, "L", 1, BLACK);
        let dark: Vec<(u32, u32)> = c
            .img
            .enumerate_pixels()
            .filter(|(_, _, p)| **p == BLACK)
            .map(|(x, y, _)| (x, y))
            .collect();
        // text_width("L") = 3, bottom = 5 + 1 = 6: stem at y = 6, x = 2..=6; foot at x = 6.
        for x in 2..=6 {
            assert!(dark.contains(&(x, 6)), "{dark:?}");
        }
        assert!(dark.contains(&(6, 5)) && dark.contains(&(6, 4)), "{dark:?}");
        assert_eq!(dark.len(), 7);
    }

    #[test]
    fn axes_map_data_into_the_frame_and_label_it() {
        let x = Axis::linear("step", 0.0, 10.0);
        let y = Axis::log10("loss (log scale)", 0.01, 1.0);
        let a = Axes::within(Rect::new(0, 0, 299, 199), x, y, 2);
        let r = a.rect;
        assert_eq!(a.px(0.0, 0.01), Some((r.x0 as f64, r.y1 as f64)));
        assert_eq!(a.px(10.0, 1.0), Some((r.x1 as f64, r.y0 as f64)));
        let (_, mid) = a.px(5.0, 0.1).unwrap();
        assert!((mid - (r.y0 + r.y1) as f64 / 2.0).abs() < 1e-9);
        assert_eq!(a.px(1.0, 0.0), None);
        let mut c = Canvas::new(300, 200);
        a.draw(&mut c, false);
        // Text left of the frame (y ticks and label) and below it (x ticks and label).
        let dark = |x0: i64, y0: i64, x1: i64, y1: i64| {
            (y0..=y1)
                .flat_map(|y| (x0..=x1).map(move |x| (x, y)))
                .filter(|&(x, y)| *c.img.get_pixel(x as u32, y as u32) == BLACK)
                .count()
        };
        assert!(dark(0, r.y0, r.x0 - TICK_LEN - 1, r.y1) > 40);
        assert!(dark(r.x0, r.y1 + TICK_LEN + 1, r.x1, 199) > 40);
        // A reversed axis: lo on the left.
        let rev = Axis::linear("y (m)", 1.0, -1.0);
        assert_eq!(rev.frac(1.0), Some(0.0));
        assert_eq!(rev.frac(-1.0), Some(1.0));
    }

    #[test]
    fn polylines_stay_inside_the_frame_and_break_at_gaps() {
        let a = Axes {
            rect: Rect::new(10, 10, 29, 29),
            x: Axis::linear("x", 0.0, 1.0),
            y: Axis::log10("y", 0.1, 1.0),
            text_scale: 1,
        };
        let col = Rgb([1, 2, 3]);
        let drawn = |pts: &[(f64, f64)]| {
            let mut c = Canvas::new(40, 40);
            a.polyline(&mut c, pts, 1, col);
            let on: Vec<(i64, i64)> = c
                .img
                .enumerate_pixels()
                .filter(|(_, _, p)| **p == col)
                .map(|(x, y, _)| (x as i64, y as i64))
                .collect();
            assert!(on.iter().all(|&(x, y)| a.rect.contains(x, y)), "{on:?}");
            on.len()
        };
        // Corner to corner, and on past the top (clipped at the frame).
        assert!(drawn(&[(0.0, 0.1), (1.0, 1.0)]) >= 20);
        assert_eq!(
            drawn(&[(0.0, 0.1), (1.0, 1.0), (2.0, 10.0)]),
            drawn(&[(0.0, 0.1), (1.0, 1.0)])
        );
        // A zero on the log axis breaks the line: nothing joins its neighbours.
        assert_eq!(drawn(&[(0.0, 0.1), (0.5, 0.0), (1.0, 1.0)]), 0);
    }

    #[test]
    fn legend_wraps_and_draws_each_swatch() {
        let entries = vec![
            LegendEntry::new(Swatch::Line(Rgb([1, 0, 0]), 2), "first series"),
            LegendEntry::new(Swatch::Marker(Rgb([2, 0, 0]), 3), "second"),
            LegendEntry::new(Swatch::LineMarker(Rgb([3, 0, 0]), 2, 3), "third"),
        ];
        let mut c = Canvas::new(200, 100);
        let h = legend(&mut c, 0, 0, 200, &entries, 2);
        assert_eq!(h, legend_height(200, &entries, 2));
        assert!(h > legend_height(10_000, &entries, 2), "wraps at 200 px");
        for v in 1..=3u8 {
            assert!(c.img.pixels().any(|p| p.0 == [v, 0, 0]), "swatch {v}");
        }
    }

    #[test]
    fn long_text_is_cut_to_fit() {
        let s = fit_text("a-very-long-run-name", 40, 1);
        assert!(text_width(&s, 1) <= 40 && s.ends_with(".."), "{s}");
        assert_eq!(fit_text("short", 40, 1), "short");
    }
}
