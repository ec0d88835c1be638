//! Training augmentations of the public VISTA code, each switchable and seeded: horizontal flip,
//! colour jitter, Gaussian blur, coarse dropout and action-scale fluctuation.
//!
//! Every draw comes from `SplitMix64::derive(seed, &[epoch, position, TAG])` with one tag per
//! augmentation, so a sample's augmentation depends on (seed, epoch, position in the epoch)
//! only: not on the worker that builds it, and not on which *other* augmentations are switched
//! on (turning blur on does not change which samples are flipped).
//!
//! Image operations act on planar `[3, H, W]` frames in [0, 1] before normalization.
//! As in the authors' `vint_dataset.py` (one albumentations call with every observation as an
//! additional target, a second call for the goal): per sample, the observation frames share
//! one draw of jitter, blur and dropout holes (the same holes on every frame), the goal gets
//! its own independent draw, and the flip mirrors all frames together. Default strengths are
//! the authors' `dinonav.yaml` values.

use serde::{Deserialize, Serialize};

use super::sample::Sample;
use crate::rng::{fnv1a64, SplitMix64};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FlipConfig {
    pub enabled: bool,
    /// Probability of mirroring a sample.
    pub p: f64,
}

impl Default for FlipConfig {
    fn default() -> Self {
        FlipConfig {
            enabled: true,
            p: 0.5,
        }
    }
}

/// Albumentations `ColorJitter`-style factors; applied in the fixed order brightness,
/// contrast, saturation, hue (albumentations permutes the order; a fixed one keeps draws
/// simpler). Defaults: the authors' 0.2 / 0.2 / 0.2, hue 0.075, p 1.0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ColorJitterConfig {
    pub enabled: bool,
    /// Probability of jittering a frame group (the observations, or the goal) at all.
    pub p: f64,
    /// Factor uniform in [1 − b, 1 + b] multiplying every pixel.
    pub brightness: f64,
    /// Factor uniform in [1 − c, 1 + c] blending with the image's mean grey.
    pub contrast: f64,
    /// Factor uniform in [1 − s, 1 + s] blending with each pixel's grey.
    pub saturation: f64,
    /// Hue rotation uniform in [−h, h] turns (h ≤ 0.5), done as a rotation of the chroma plane
    /// in YIQ space: linear and cheap, close to an HSV hue shift for moderate angles.
    pub hue: f64,
}

impl Default for ColorJitterConfig {
    fn default() -> Self {
        ColorJitterConfig {
            enabled: false,
            p: 1.0,
            brightness: 0.2,
            contrast: 0.2,
            saturation: 0.2,
            hue: 0.075,
        }
    }
}

/// Albumentations `GaussianBlur`-style. Defaults: the authors' `blur_limit: 3`,
/// `sigma_limit: 0.03`, p 0.5 — a 3×3 kernel with σ ≤ 0.03 px is ≈ [0, 1, 0], so their blur
/// barely changes an image; raise `sigma` for a visible one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BlurConfig {
    pub enabled: bool,
    pub p: f64,
    /// Kernel size (odd; albumentations' `blur_limit`); 0 sizes it from σ as 2⌈3σ⌉ + 1.
    pub kernel_size: usize,
    /// Gaussian σ (output pixels) uniform in [sigma[0], sigma[1]]; σ = 0 takes OpenCV's
    /// σ = 0.3·((size − 1)/2 − 1) + 0.8 for the kernel size.
    pub sigma: [f64; 2],
}

impl Default for BlurConfig {
    fn default() -> Self {
        BlurConfig {
            enabled: false,
            p: 0.5,
            kernel_size: 3,
            sigma: [0.0, 0.03],
        }
    }
}

/// Albumentations `CoarseDropout`-style: rectangles filled with black, sizes in model-input
/// pixels. Defaults: the authors' 1–3 holes of 10–20 × 10–20 px, p 0.5.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoarseDropoutConfig {
    pub enabled: bool,
    /// Probability per frame group (the observations, or the goal).
    pub p: f64,
    /// Number of holes, uniform in [holes[0], holes[1]].
    pub holes: [usize; 2],
    /// Hole height and width (px), each uniform in its range (clipped to the image).
    pub height: [usize; 2],
    pub width: [usize; 2],
}

impl Default for CoarseDropoutConfig {
    fn default() -> Self {
        CoarseDropoutConfig {
            enabled: false,
            p: 0.5,
            holes: [1, 3],
            height: [10, 20],
            width: [10, 20],
        }
    }
}

/// Scale fluctuation: one factor f uniform in [1 − max, 1 + max] per sample multiplies the xy
/// of waypoints AND history (cos/sin untouched). That is the sample as it would be labelled with
/// step size φ/f, so by default the other φ-normalized labels (goal position and distance) scale
/// with it too: all labels stay consistent with one φ, and the model must read the scale from the
/// history, which is VISTA's point. `scale_distance = false` leaves goal position and distance
/// as labelled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActionScaleConfig {
    pub enabled: bool,
    pub max: f64,
    pub scale_distance: bool,
}

impl Default for ActionScaleConfig {
    fn default() -> Self {
        ActionScaleConfig {
            enabled: false,
            max: 0.2,
            scale_distance: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    pub flip: FlipConfig,
    pub color_jitter: ColorJitterConfig,
    pub blur: BlurConfig,
    pub coarse_dropout: CoarseDropoutConfig,
    pub action_scale: ActionScaleConfig,
}

impl AugmentConfig {
    /// Everything off (evaluation).
    pub fn none() -> Self {
        let mut c = AugmentConfig::default();
        c.flip.enabled = false;
        c
    }

    /// Everything on at the default strengths.
    pub fn all() -> Self {
        let mut c = AugmentConfig::default();
        c.color_jitter.enabled = true;
        c.blur.enabled = true;
        c.coarse_dropout.enabled = true;
        c.action_scale.enabled = true;
        c
    }

    pub fn validate(&self) -> Result<(), String> {
        let prob = |name: &str, p: f64| {
            if (0.0..=1.0).contains(&p) {
                Ok(())
            } else {
                Err(format!("augment.{name}.p = {p} must be in [0, 1]"))
            }
        };
        prob("flip", self.flip.p)?;
        prob("color_jitter", self.color_jitter.p)?;
        prob("blur", self.blur.p)?;
        prob("coarse_dropout", self.coarse_dropout.p)?;
        let j = &self.color_jitter;
        for (n, v, hi) in [
            ("brightness", j.brightness, 1.0),
            ("contrast", j.contrast, 1.0),
            ("saturation", j.saturation, 1.0),
            ("hue", j.hue, 0.5),
        ] {
            if !(0.0..=hi).contains(&v) {
                return Err(format!(
                    "augment.color_jitter.{n} = {v} must be in [0, {hi}]"
                ));
            }
        }
        let [lo, hi] = self.blur.sigma;
        if !(lo >= 0.0 && lo <= hi && hi <= 20.0) {
            return Err(format!(
                "augment.blur.sigma = [{lo}, {hi}] must satisfy 0 ≤ lo ≤ hi ≤ 20"
            ));
        }
        let k = self.blur.kernel_size;
        if k != 0 && (k.is_multiple_of(2) || k > 81) {
            return Err(format!(
                "augment.blur.kernel_size = {k} must be 0 or odd (at most 81)"
            ));
        }
        if k == 0 && hi == 0.0 {
            return Err("augment.blur: kernel_size = 0 needs sigma > 0 to size the kernel".into());
        }
        let d = &self.coarse_dropout;
        for (n, [a, b]) in [("holes", d.holes), ("height", d.height), ("width", d.width)] {
            if a == 0 || a > b {
                return Err(format!(
                    "augment.coarse_dropout.{n} = [{a}, {b}] must satisfy 1 ≤ lo ≤ hi"
                ));
            }
        }
        let a = self.action_scale.max;
        if !(0.0..1.0).contains(&a) {
            return Err(format!("augment.action_scale.max = {a} must be in [0, 1)"));
        }
        Ok(())
    }
}

/// Drawn colour-jitter factors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jitter {
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    /// Radians.
    pub hue: f32,
}

/// Photometric augmentation of one frame group: the observations, or the goal.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameAug {
    pub jitter: Option<Jitter>,
    pub blur_sigma: Option<f32>,
    /// Rectangles `(x0, y0, w, h)` filled with black.
    pub holes: Vec<(usize, usize, usize, usize)>,
}

impl FrameAug {
    fn is_identity(&self) -> bool {
        self.jitter.is_none() && self.blur_sigma.is_none() && self.holes.is_empty()
    }
}

/// The augmentation of one sample, drawn once and applied to all its frames and labels.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleAug {
    pub flip: bool,
    /// Applied alike to every observation frame.
    pub obs: FrameAug,
    /// Drawn independently for the goal.
    pub goal: FrameAug,
    /// Frames before the goal (frame indices `0..obs_frames` are observations).
    pub obs_frames: usize,
    /// Factor on φ-normalized xy (1.0 when off).
    pub action_scale: f32,
    pub scale_distance: bool,
    /// Blur kernel radius (from `kernel_size`; 0: from σ).
    pub blur_radius: usize,
}

fn tag(name: &str) -> u64 {
    fnv1a64(name.as_bytes())
}

/// Group 0: the observations; group 1: the goal.
fn draw_group(
    cfg: &AugmentConfig,
    seed: u64,
    epoch: u64,
    position: u64,
    group: u64,
    [h, w]: [usize; 2],
) -> FrameAug {
    let stream = |name: &str| SplitMix64::derive(seed, &[epoch, position, tag(name), group]);
    let j = &cfg.color_jitter;
    let jitter = j
        .enabled
        .then(|| stream("augment/color_jitter"))
        .and_then(|mut r| {
            (r.next_f64() < j.p).then(|| Jitter {
                brightness: r.uniform(1.0 - j.brightness, 1.0 + j.brightness) as f32,
                contrast: r.uniform(1.0 - j.contrast, 1.0 + j.contrast) as f32,
                saturation: r.uniform(1.0 - j.saturation, 1.0 + j.saturation) as f32,
                hue: (r.uniform(-j.hue, j.hue) * std::f64::consts::TAU) as f32,
            })
        });
    let b = &cfg.blur;
    let blur_sigma = b
        .enabled
        .then(|| stream("augment/blur"))
        .and_then(|mut r| (r.next_f64() < b.p).then(|| r.uniform(b.sigma[0], b.sigma[1]) as f32));
    let d = &cfg.coarse_dropout;
    let holes = d
        .enabled
        .then(|| stream("augment/coarse_dropout"))
        .and_then(|mut r| {
            (r.next_f64() < d.p).then(|| {
                let pick = |r: &mut SplitMix64, [lo, hi]: [usize; 2]| {
                    lo + r.below((hi - lo + 1) as u64) as usize
                };
                let n = pick(&mut r, d.holes);
                (0..n)
                    .map(|_| {
                        let hh = pick(&mut r, d.height).min(h);
                        let hw = pick(&mut r, d.width).min(w);
                        let y0 = r.below((h - hh + 1) as u64) as usize;
                        let x0 = r.below((w - hw + 1) as u64) as usize;
                        (x0, y0, hw, hh)
                    })
                    .collect()
            })
        })
        .unwrap_or_default();
    FrameAug {
        jitter,
        blur_sigma,
        holes,
    }
}

impl SampleAug {
    /// The draw for the sample at `position` of `epoch`, with `frames` images of `[h, w]` (the
    /// observations, then the goal last).
    pub fn draw(
        cfg: &AugmentConfig,
        seed: u64,
        epoch: u64,
        position: u64,
        frames: usize,
        size: [usize; 2],
    ) -> SampleAug {
        let stream = |name: &str| SplitMix64::derive(seed, &[epoch, position, tag(name)]);
        let flip = cfg.flip.enabled && stream("augment/flip").next_f64() < cfg.flip.p;
        let a = &cfg.action_scale;
        let action_scale = if a.enabled {
            stream("augment/action_scale").uniform(1.0 - a.max, 1.0 + a.max) as f32
        } else {
            1.0
        };
        SampleAug {
            flip,
            obs: draw_group(cfg, seed, epoch, position, 0, size),
            goal: draw_group(cfg, seed, epoch, position, 1, size),
            obs_frames: frames.saturating_sub(1),
            action_scale,
            scale_distance: a.scale_distance,
            blur_radius: cfg.blur.kernel_size / 2,
        }
    }

    /// The labels of the augmented sample: mirrored (`Sample::mirrored`) when flipped, then
    /// scaled.
    pub fn apply_labels(&self, sample: Sample) -> Sample {
        let mut s = if self.flip { sample.mirrored() } else { sample };
        let f = self.action_scale;
        if f != 1.0 {
            for v in s.waypoints.iter_mut().chain(s.history.iter_mut()) {
                v[0] *= f;
                v[1] *= f;
            }
            if self.scale_distance {
                s.goal_position = [s.goal_position[0] * f, s.goal_position[1] * f];
                s.distance *= f;
            }
        }
        s
    }

    /// Whether the images need more than a flip (the loader fuses flip and normalization
    /// otherwise).
    pub fn flip_only(&self) -> bool {
        self.obs.is_identity() && self.goal.is_identity()
    }

    /// The photometric draw of frame `index` (observations first, the goal last).
    pub fn frame(&self, index: usize) -> &FrameAug {
        if index < self.obs_frames {
            &self.obs
        } else {
            &self.goal
        }
    }

    /// Augments frame `index` of the sample in place (`[3, h, w]`, [0, 1]).
    pub fn apply_image(&self, img: &mut [f32], index: usize, [h, w]: [usize; 2]) {
        if self.flip {
            flip_horizontal(img, w);
        }
        let f = self.frame(index);
        if let Some(j) = &f.jitter {
            color_jitter(img, j);
        }
        if let Some(s) = f.blur_sigma {
            gaussian_blur_kernel(img, 3, h, w, s, self.blur_radius);
        }
        for &hole in &f.holes {
            fill_rect(img, 3, h, w, hole, 0.0);
        }
    }
}

/// Mirrors every row of a planar image.
pub fn flip_horizontal(img: &mut [f32], w: usize) {
    for row in img.chunks_exact_mut(w) {
        row.reverse();
    }
}

const LUMA: [f32; 3] = [0.299, 0.587, 0.114];

/// Brightness, contrast, saturation, hue (in that order), clamping to [0, 1] after each step
/// as torchvision does.
pub fn color_jitter(img: &mut [f32], j: &Jitter) {
    let n = img.len() / 3;
    let (r, rest) = img.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    let clamp = |v: f32| v.clamp(0.0, 1.0);
    let grey = |r: f32, g: f32, b: f32| LUMA[0] * r + LUMA[1] * g + LUMA[2] * b;
    for i in 0..n {
        r[i] = clamp(r[i] * j.brightness);
        g[i] = clamp(g[i] * j.brightness);
        b[i] = clamp(b[i] * j.brightness);
    }
    let mean = (0..n).map(|i| grey(r[i], g[i], b[i]) as f64).sum::<f64>() as f32 / n as f32;
    let (c, s) = (j.contrast, j.saturation);
    // YIQ hue rotation: rotate (I, Q) by θ, keep Y.
    let (cos, sin) = (j.hue.cos(), j.hue.sin());
    for i in 0..n {
        let (mut pr, mut pg, mut pb) = (r[i], g[i], b[i]);
        pr = clamp(c * pr + (1.0 - c) * mean);
        pg = clamp(c * pg + (1.0 - c) * mean);
        pb = clamp(c * pb + (1.0 - c) * mean);
        let y = grey(pr, pg, pb);
        pr = clamp(s * pr + (1.0 - s) * y);
        pg = clamp(s * pg + (1.0 - s) * y);
        pb = clamp(s * pb + (1.0 - s) * y);
        if j.hue != 0.0 {
            let y = grey(pr, pg, pb);
            let ci = 0.596 * pr - 0.274 * pg - 0.322 * pb;
            let cq = 0.211 * pr - 0.523 * pg + 0.312 * pb;
            let (ri, rq) = (cos * ci - sin * cq, sin * ci + cos * cq);
            pr = clamp(y + 0.956 * ri + 0.621 * rq);
            pg = clamp(y - 0.272 * ri - 0.647 * rq);
            pb = clamp(y - 1.106 * ri + 1.703 * rq);
        }
        r[i] = pr;
        g[i] = pg;
        b[i] = pb;
    }
}

/// Separable Gaussian blur (radius ⌈3σ⌉, edge pixels repeated) of a planar `[c, h, w]` image.
pub fn gaussian_blur(img: &mut [f32], c: usize, h: usize, w: usize, sigma: f32) {
    gaussian_blur_kernel(img, c, h, w, sigma, 0);
}

/// [`gaussian_blur`] with a kernel of `2·radius + 1` taps (0: ⌈3σ⌉); σ = 0 takes OpenCV's
/// σ for that size. Both passes run along rows (padded copies, then whole-row
/// multiply-adds) so they vectorize.
pub fn gaussian_blur_kernel(
    img: &mut [f32],
    c: usize,
    h: usize,
    w: usize,
    sigma: f32,
    radius: usize,
) {
    let radius = if radius > 0 {
        radius
    } else {
        (3.0 * sigma).ceil() as usize
    };
    let sigma = if sigma > 0.0 {
        sigma
    } else {
        0.3 * (radius as f32 - 1.0) + 0.8
    };
    let mut k: Vec<f32> = (0..=2 * radius)
        .map(|i| {
            let x = i as f32 - radius as f32;
            (-(x * x) / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    let total: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= total);
    let mut pad = vec![0f32; w + 2 * radius];
    let mut tmp = vec![0f32; h * w];
    for ch in 0..c {
        let plane = &mut img[ch * h * w..(ch + 1) * h * w];
        // Horizontal: plane → tmp.
        for (row, out) in plane.chunks_exact(w).zip(tmp.chunks_exact_mut(w)) {
            pad[..radius].fill(row[0]);
            pad[radius..radius + w].copy_from_slice(row);
            pad[radius + w..].fill(row[w - 1]);
            out.fill(0.0);
            for (i, &kv) in k.iter().enumerate() {
                for (o, &p) in out.iter_mut().zip(&pad[i..i + w]) {
                    *o += kv * p;
                }
            }
        }
        // Vertical: tmp → plane, one output row at a time.
        for (y, out) in plane.chunks_exact_mut(w).enumerate() {
            out.fill(0.0);
            for (i, &kv) in k.iter().enumerate() {
                let yi = (y + i).saturating_sub(radius).min(h - 1);
                for (o, &p) in out.iter_mut().zip(&tmp[yi * w..(yi + 1) * w]) {
                    *o += kv * p;
                }
            }
        }
    }
}

/// Fills the rectangle `(x0, y0, rw, rh)` of every channel with `value`.
pub fn fill_rect(
    img: &mut [f32],
    c: usize,
    h: usize,
    w: usize,
    (x0, y0, rw, rh): (usize, usize, usize, usize),
    value: f32,
) {
    for ch in 0..c {
        for y in y0..(y0 + rh).min(h) {
            let row = (ch * h + y) * w;
            img[row + x0..row + (x0 + rw).min(w)].fill(value);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flip_mirrors_rows() {
        let mut img: Vec<f32> = (0..2 * 3).map(|v| v as f32).collect();
        flip_horizontal(&mut img, 3);
        assert_eq!(img, vec![2.0, 1.0, 0.0, 5.0, 4.0, 3.0]);
    }

    #[test]
    fn neutral_jitter_is_identity_and_grey_stays_grey() {
        let mut img: Vec<f32> = (0..3 * 4).map(|v| v as f32 / 12.0).collect();
        let orig = img.clone();
        let id = Jitter {
            brightness: 1.0,
            contrast: 1.0,
            saturation: 1.0,
            hue: 0.0,
        };
        color_jitter(&mut img, &id);
        assert!(img.iter().zip(&orig).all(|(a, b)| (a - b).abs() < 1e-6));
        // A grey image has no chroma: saturation and hue leave it unchanged.
        let mut grey = vec![0.4f32; 3 * 4];
        let j = Jitter {
            brightness: 1.0,
            contrast: 1.0,
            saturation: 0.3,
            hue: 1.0,
        };
        color_jitter(&mut grey, &j);
        assert!(grey.iter().all(|v| (v - 0.4).abs() < 1e-4), "{grey:?}");
    }

    #[test]
    fn blur_keeps_constants_and_mass() {
        let mut c = vec![0.5f32; 2 * 5 * 7];
        gaussian_blur(&mut c, 2, 5, 7, 1.3);
        assert!(c.iter().all(|v| (v - 0.5).abs() < 1e-5));
        // An impulse far from the edges spreads but keeps its sum.
        let (h, w) = (21, 21);
        let mut d = vec![0f32; h * w];
        d[10 * w + 10] = 1.0;
        gaussian_blur(&mut d, 1, h, w, 1.0);
        let sum: f32 = d.iter().sum();
        assert!((sum - 1.0).abs() < 1e-4 && d[10 * w + 10] < 0.2 && d[10 * w + 11] > 0.05);
    }

    #[test]
    fn draws_are_independent_per_augmentation() {
        let shape = [16, 16];
        let flips = |cfg: &AugmentConfig| -> Vec<bool> {
            (0..64)
                .map(|i| SampleAug::draw(cfg, 7, 0, i, 6, shape).flip)
                .collect()
        };
        let base = flips(&AugmentConfig::default());
        assert_eq!(base, flips(&AugmentConfig::all()));
        let n = base.iter().filter(|&&f| f).count();
        assert!((16..=48).contains(&n), "{n} of 64 flipped at p = 0.5");
        let a = SampleAug::draw(&AugmentConfig::all(), 7, 0, 3, 6, shape);
        assert!((0.8..=1.2).contains(&a.action_scale));
        assert_eq!(a.obs_frames, 5);
        // 10–20 px holes are clipped to a 16-pixel image.
        for &(x, y, w, h) in a.obs.holes.iter().chain(&a.goal.holes) {
            assert!(x + w <= 16 && y + h <= 16 && w >= 10 && h >= 10);
        }
        assert_ne!(
            SampleAug::draw(&AugmentConfig::all(), 7, 1, 3, 6, shape),
            a,
            "another epoch draws again"
        );
    }

    #[test]
    fn defaults_are_the_authors_dinonav_values() {
        let c = AugmentConfig::default();
        let j = &c.color_jitter;
        assert_eq!(
            (j.brightness, j.contrast, j.saturation, j.hue, j.p),
            (0.2, 0.2, 0.2, 0.075, 1.0)
        );
        assert_eq!(
            (c.blur.kernel_size, c.blur.sigma, c.blur.p),
            (3, [0.0, 0.03], 0.5)
        );
        let d = &c.coarse_dropout;
        assert_eq!(
            (d.holes, d.height, d.width, d.p),
            ([1, 3], [10, 20], [10, 20], 0.5)
        );
        // Off unless switched on; `all()` keeps the strengths.
        assert!(!j.enabled && !c.blur.enabled && !d.enabled);
        assert_eq!(AugmentConfig::all().coarse_dropout.holes, [1, 3]);
        assert!(c.validate().is_ok());
    }

    #[test]
    fn default_draws_follow_the_authors_ranges_and_rates() {
        let (n, shape) = (2000u64, [192, 192]);
        let cfg = AugmentConfig::all();
        let (mut blurred, mut dropped) = (0usize, 0usize);
        let mut hole_counts = [0usize; 4];
        for i in 0..n {
            let a = SampleAug::draw(&cfg, 3, 0, i, 6, shape);
            for g in [&a.obs, &a.goal] {
                // p = 1.0: always jittered, within ±0.2 and ±0.075 turns.
                let j = g.jitter.expect("colour jitter at p = 1");
                for f in [j.brightness, j.contrast, j.saturation] {
                    assert!((0.8..=1.2).contains(&f), "{j:?}");
                }
                assert!(j.hue.abs() <= (0.075 * std::f64::consts::TAU) as f32 + 1e-6);
                if let Some(s) = g.blur_sigma {
                    assert!((0.0..=0.03).contains(&s), "{s}");
                    blurred += 1;
                }
                if !g.holes.is_empty() {
                    dropped += 1;
                }
                hole_counts[g.holes.len()] += 1;
                for &(x, y, w, h) in &g.holes {
                    assert!((10..=20).contains(&w) && (10..=20).contains(&h));
                    assert!(x + w <= 192 && y + h <= 192);
                }
            }
            assert_eq!(a.blur_radius, 1, "a 3-tap kernel");
        }
        // p = 0.5 over 2n groups: sd = √(4000 · 0.25) ≈ 32.
        for (what, k) in [("blur", blurred), ("dropout", dropped)] {
            assert!(k.abs_diff(2000) < 160, "{what}: {k} of 4000 at p = 0.5");
        }
        // 1, 2 or 3 holes when dropped, about equally often (≈ 667 each, sd ≈ 21).
        for (holes, &k) in hole_counts.iter().enumerate().skip(1) {
            assert!(k.abs_diff(dropped / 3) < 110, "{holes} holes: {k}");
        }
    }

    #[test]
    fn goal_is_augmented_apart_and_observations_share_their_holes() {
        let (h, w) = (32, 48);
        let cfg = AugmentConfig::all();
        let mut goal_holes_differ = 0;
        for i in 0..64 {
            let a = SampleAug::draw(&cfg, 11, 2, i, 6, [h, w]);
            assert_ne!(
                a.obs.jitter, a.goal.jitter,
                "the goal's jitter is its own draw"
            );
            // The five observation frames come out identical (same jitter, blur, holes), the
            // goal differently.
            let out: Vec<Vec<f32>> = (0..6)
                .map(|f| {
                    let mut img: Vec<f32> =
                        (0..3 * h * w).map(|v| (v % 97) as f32 / 97.0).collect();
                    a.apply_image(&mut img, f, [h, w]);
                    img
                })
                .collect();
            for f in 1..5 {
                assert_eq!(out[f], out[0], "observation {f} of sample {i}");
            }
            assert_ne!(out[5], out[0], "goal of sample {i}");
            for &(x, y, hw, hh) in &a.obs.holes {
                for f in &out[..5] {
                    for c in 0..3 {
                        for yy in y..y + hh {
                            let row = (c * h + yy) * w;
                            assert!(f[row + x..row + x + hw].iter().all(|&v| v == 0.0));
                        }
                    }
                }
            }
            goal_holes_differ += (a.obs.holes != a.goal.holes) as usize;
        }
        assert!(goal_holes_differ > 32, "{goal_holes_differ} of 64");
    }

    #[test]
    fn tiny_sigma_blur_is_nearly_identity_and_zero_sigma_is_opencvs() {
        let (h, w) = (9, 9);
        let mut d = vec![0f32; h * w];
        d[4 * w + 4] = 1.0;
        let mut tiny = d.clone();
        gaussian_blur_kernel(&mut tiny, 1, h, w, 0.03, 1);
        assert!(
            (tiny[4 * w + 4] - 1.0).abs() < 1e-6,
            "σ = 0.03 keeps the impulse"
        );
        // σ = 0 with 3 taps is OpenCV's σ = 0.8: weights ∝ [e^{−1/1.28}, 1, e^{−1/1.28}].
        let mut z = d.clone();
        gaussian_blur_kernel(&mut z, 1, h, w, 0.0, 1);
        let e = (-1.0f32 / 1.28).exp();
        let c = 1.0 / (1.0 + 2.0 * e);
        assert!((z[4 * w + 4] - c * c).abs() < 1e-5 && (z[4 * w + 5] - c * c * e).abs() < 1e-5);
    }

    #[test]
    fn validation_names_the_field() {
        let mut c = AugmentConfig::default();
        c.flip.p = 1.5;
        assert!(c.validate().unwrap_err().contains("flip.p"));
        let mut c = AugmentConfig::default();
        c.action_scale.max = 1.0;
        assert!(c.validate().unwrap_err().contains("action_scale.max"));
        let mut c = AugmentConfig::default();
        c.coarse_dropout.height = [20, 10];
        assert!(c.validate().unwrap_err().contains("coarse_dropout.height"));
        let mut c = AugmentConfig::default();
        c.blur.kernel_size = 4;
        assert!(c.validate().unwrap_err().contains("kernel_size"));
        assert!(AugmentConfig::all().validate().is_ok());
    }
}
