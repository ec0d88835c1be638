//! The pixel scan (`model.pixel_scan`, not in the paper): each frame's colour profile across
//! its columns, and a comparison of the current frame's profile with the goal's at every
//! sideways shift and zoom, read by a small MLP into one vector added to the goal comparison.
//!
//! Why: the sim VISTAs' waypoints turned towards a map node three to four times too weakly
//! (checkpoints/sim/EXPERIMENTS.md), even when only the learned goal comparison could reach
//! them. That comparison tells a node's bearing to about 21° on held-out view pairs, less than
//! the bearings a route's next node has, so the regression shrinks its answer. Matching the raw
//! column profiles of two route frames 0.3–2 m apart (the goal zoomed by its distance, shifted
//! by its turn) found the heading change to a median of 2.4° for turns of 5–15° and 4.5° for
//! 15–30° (93–97 % of the signs right), in any world, since nothing in it is learned. The
//! profile rides with the frame's tokens as extra tokens, so the feature caches keep it.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};

use super::activation::gelu;

/// Columns of each frame's profile (90° of view in about 2.8° steps).
pub const COLUMNS: usize = 32;
/// Mean R, G, B of the top half of each column, then of the bottom half.
pub const CHANNELS: usize = 6;
/// Profile values per frame.
pub const VALUES: usize = COLUMNS * CHANNELS;
/// Sideways shifts compared: −SHIFTS ..= SHIFTS columns (about ±34°).
pub const SHIFTS: usize = 12;
/// Zooms compared: the goal ahead (>1) or behind (<1) the current camera.
pub const ZOOMS: [f32; 5] = [0.8, 1.0, 1.2, 1.45, 1.75];
/// Comparisons per pair of frames.
pub const FEATURES: usize = ZOOMS.len() * (2 * SHIFTS + 1);

/// Extra tokens of width `d` that carry one frame's profile (zero padded).
pub fn tokens_for(d: usize) -> usize {
    VALUES.div_ceil(d)
}

/// `[N, 3, H, W]` images → `[N, VALUES]` (column-major: each column's [`CHANNELS`]): per
/// column and half, the channel means, each channel then standardized over the columns (so a
/// brighter or tinted copy of a view gives the same profile). W must be a multiple of
/// [`COLUMNS`] and H even.
pub fn profile(images: Tensor<4>) -> Tensor<2> {
    let [n, c, h, w] = images.dims();
    assert!(
        c == 3 && h.is_multiple_of(2) && w.is_multiple_of(COLUMNS),
        "pixel scan needs [N, 3, even H, W a multiple of {COLUMNS}], got {:?}",
        [n, c, h, w]
    );
    let half = |rows: std::ops::Range<usize>| {
        images
            .clone()
            .slice([0..n, 0..c, rows, 0..w])
            .mean_dim(2)
            .reshape([n, c, COLUMNS, w / COLUMNS])
            .mean_dim(3)
            .reshape([n, c, COLUMNS])
    };
    let p = Tensor::cat(vec![half(0..h / 2), half(h / 2..h)], 1); // [N, 6, COLUMNS]
    let mean = p.clone().mean_dim(2);
    let centred = p - mean;
    let std = (centred.clone().powi_scalar(2).mean_dim(2) + 1e-6).sqrt();
    (centred / std).swap_dims(1, 2).reshape([n, VALUES])
}

/// Profiles `[N, VALUES]` as `[N, tokens_for(d), d]` tokens, zero padded.
pub fn to_tokens(profile: Tensor<2>, d: usize) -> Tensor<3> {
    let [n, _] = profile.dims();
    let p = tokens_for(d);
    let padded = if p * d > VALUES {
        let zeros = Tensor::zeros([n, p * d - VALUES], &profile.device());
        Tensor::cat(vec![profile, zeros], 1)
    } else {
        profile
    };
    padded.reshape([n, p, d])
}

/// `[N, 3, H, W]` images → their profiles as `[N, tokens_for(d), d]` tokens.
pub fn profile_tokens(images: Tensor<4>, d: usize) -> Tensor<3> {
    to_tokens(profile(images), d)
}

/// The profiles `[B, VALUES]` back from their tokens `[B, tokens_for(d), d]`.
pub fn profile_of(tokens: Tensor<3>) -> Tensor<2> {
    let [b, p, d] = tokens.dims();
    tokens.reshape([b, p * d]).slice([0..b, 0..VALUES])
}

#[derive(Module, Debug)]
pub struct PixelFusion {
    /// The [`FEATURES`] comparisons → d.
    pub fc1: Linear,
    pub fc2: Linear,
}

impl PixelFusion {
    pub fn new(d: usize, device: &Device) -> Self {
        Self {
            fc1: LinearConfig::new(FEATURES, d).init(device),
            fc2: LinearConfig::new(d, d).init(device),
        }
    }

    /// The current frame's and the goal's profiles, `[B, VALUES]` each → `[B, d]`.
    pub fn forward(&self, current: Tensor<2>, goal: Tensor<2>) -> Tensor<2> {
        let x = comparisons(current, goal);
        self.fc2.forward(gelu(self.fc1.forward(x)))
    }
}

/// `[B, FEATURES]`: for each zoom z and shift s, the normalized cross-correlation over the
/// columns u that stay in view of `goal[u]` with `current(c + (u − c)/z − s)` (the current
/// profile read between columns by linear interpolation, c the image centre), averaged over
/// the channels. A goal view turned by s columns and zoomed by z scores 1 there. Normalized on
/// the overlap, so a wide shift with few columns left does not win by their size.
pub fn comparisons(current: Tensor<2>, goal: Tensor<2>) -> Tensor<2> {
    let [b, _] = current.dims();
    let device = current.device();
    let (resample, weight) = resampling();
    let k = FEATURES * COLUMNS;
    let r = Tensor::<2>::from_data(TensorData::new(resample, [k, COLUMNS]), &device);
    let m = Tensor::<1>::from_data(TensorData::new(weight, [k]), &device)
        .reshape([1, 1, FEATURES, COLUMNS]);
    // [B, C, COLUMNS] per channel, then every (zoom, shift, u) row read from the current one.
    let channels = |x: Tensor<2>| x.reshape([b, COLUMNS, CHANNELS]).swap_dims(1, 2);
    let a = channels(current).reshape([b * CHANNELS, COLUMNS]);
    let a = a
        .matmul(r.transpose())
        .reshape([b, CHANNELS, FEATURES, COLUMNS]);
    let g = channels(goal)
        .reshape([b, CHANNELS, 1, COLUMNS])
        .repeat_dim(2, FEATURES);
    // Weighted means over the columns in view: [B, C, FEATURES, 1].
    let mean = |x: Tensor<4>| (x * m.clone()).sum_dim(3);
    let (ea, eg) = (mean(a.clone()), mean(g.clone()));
    let cov = mean(a.clone() * g.clone()) - ea.clone() * eg.clone();
    let va = mean(a.powi_scalar(2)) - ea.powi_scalar(2);
    let vg = mean(g.powi_scalar(2)) - eg.powi_scalar(2);
    let ncc = cov / (va.clamp_min(0.0) * vg.clamp_min(0.0) + 1e-6).sqrt();
    ncc.mean_dim(1).reshape([b, FEATURES])
}

/// The interpolation rows `[FEATURES · COLUMNS, COLUMNS]` (zoom-major, then shift, then goal
/// column u) and each row's weight: 1 / (columns in view), 0 for a column out of view.
fn resampling() -> (Vec<f32>, Vec<f32>) {
    let k = FEATURES * COLUMNS;
    let mut r = vec![0.0f32; k * COLUMNS];
    let mut w = vec![0.0f32; k];
    let centre = COLUMNS as f32 / 2.0;
    let last = (COLUMNS - 1) as f32;
    for (zi, &z) in ZOOMS.iter().enumerate() {
        for si in 0..=2 * SHIFTS {
            let s = si as f32 - SHIFTS as f32;
            let row0 = (zi * (2 * SHIFTS + 1) + si) * COLUMNS;
            let mut inside = vec![];
            for u in 0..COLUMNS {
                // Column centres at u + 0.5; the source position in column-index units.
                let src = centre + (u as f32 + 0.5 - centre) / z - s - 0.5;
                if (0.0..=last).contains(&src) {
                    let lo = src.floor() as usize;
                    let frac = src - lo as f32;
                    let row = row0 + u;
                    r[row * COLUMNS + lo] += 1.0 - frac;
                    if frac > 0.0 {
                        r[row * COLUMNS + lo + 1] += frac;
                    }
                    inside.push(row);
                }
            }
            for row in &inside {
                w[*row] = 1.0 / inside.len() as f32;
            }
        }
    }
    (r, w)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn device() -> Device {
        Device::flex()
    }

    /// Images whose columns carry a pattern `f(column)`: `[1, 3, 4, W]`, the same in every row
    /// and a different phase per channel.
    fn striped(w: usize, f: impl Fn(f32) -> f32) -> Tensor<4> {
        let mut v = vec![0.0f32; 3 * 4 * w];
        for ch in 0..3 {
            for row in 0..4 {
                for x in 0..w {
                    v[(ch * 4 + row) * w + x] = f(x as f32 + 7.0 * ch as f32);
                }
            }
        }
        Tensor::from_data(TensorData::new(v, [1, 3, 4, w]), &device())
    }

    fn values(t: Tensor<2>) -> Vec<f32> {
        t.to_data().try_into_vec::<f32>().unwrap()
    }

    /// A profile is the column means per half and channel, standardized over the columns: a
    /// brighter copy gives the same values, and the tokens pad with zeros.
    #[test]
    fn the_profile_is_standardized_column_means() {
        let w = 2 * COLUMNS;
        let img = striped(w, |x| (x * 0.37).sin());
        let tokens = profile_tokens(img.clone(), 128);
        assert_eq!(tokens.dims(), [1, 2, 128]);
        let all = tokens.clone().reshape([1, 256]);
        let v = values(all);
        assert!(v[VALUES..].iter().all(|&x| x == 0.0), "padding is zero");
        let p = values(profile_of(tokens));
        // Column 3 of channel 0 (top half): the mean of pixels 6 and 7, standardized by hand.
        let col = |c: usize| {
            ((2 * c) as f32 * 0.37).sin() / 2.0 + ((2 * c + 1) as f32 * 0.37).sin() / 2.0
        };
        let cols: Vec<f32> = (0..COLUMNS).map(col).collect();
        let mean = cols.iter().sum::<f32>() / COLUMNS as f32;
        let var = cols.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / COLUMNS as f32;
        let want = (cols[3] - mean) / (var + 1e-6).sqrt();
        assert!(
            (p[3 * CHANNELS] - want).abs() < 1e-4,
            "{} vs {want}",
            p[3 * CHANNELS]
        );
        let brighter = profile_of(profile_tokens(img * 2.0 + 0.5, 128));
        for (a, b) in p.iter().zip(values(brighter)) {
            assert!((a - b).abs() < 1e-4);
        }
    }

    /// The goal's profile, the current one shifted by 3 columns, compares best at shift +3 and
    /// zoom 1 (correlation 1); an unshifted copy best at shift 0.
    #[test]
    fn comparisons_peak_at_the_shift_and_zoom_between_the_views() {
        let w = COLUMNS;
        let wave = |x: f32| (x * 0.45).sin() + 0.5 * (x * 1.3).cos();
        let current = profile_of(profile_tokens(striped(w, wave), 32));
        let shifted = profile_of(profile_tokens(striped(w, |x| wave(x - 3.0)), 32));
        let best = |goal: Tensor<2>| {
            let f = values(comparisons(current.clone(), goal));
            let (i, _) = f
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.partial_cmp(b.1).unwrap())
                .unwrap();
            (ZOOMS[i / (2 * SHIFTS + 1)], i % (2 * SHIFTS + 1))
        };
        assert_eq!(best(current.clone()), (1.0, SHIFTS));
        let f = values(comparisons(current.clone(), shifted.clone()));
        let at3 = f[(2 * SHIFTS + 1) + SHIFTS + 3]; // zoom 1.0 is the second zoom
        assert!((at3 - 1.0).abs() < 1e-3, "{at3}");
        assert_eq!(best(shifted), (1.0, SHIFTS + 3));
    }

    /// Every interpolation row in view sums to 1, and each comparison's weights to 1.
    #[test]
    fn resampling_rows_interpolate() {
        let (r, w) = resampling();
        for (row, &wt) in w.iter().enumerate() {
            let s: f32 = r[row * COLUMNS..(row + 1) * COLUMNS].iter().sum();
            if wt > 0.0 {
                assert!((s - 1.0).abs() < 1e-5, "row {row}: {s}");
            } else {
                assert_eq!(s, 0.0);
            }
        }
        for f in 0..FEATURES {
            let total: f32 = w[f * COLUMNS..(f + 1) * COLUMNS].iter().sum();
            assert!((total - 1.0).abs() < 1e-5, "feature {f}: {total}");
        }
    }
}
