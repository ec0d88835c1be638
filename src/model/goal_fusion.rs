//! Goal fusion (`model.goal_fusion`, not in the paper): one vector saying how the goal view
//! differs from the current one, added to both readout tokens.
//!
//! Why: with frozen stand-in features the sim VISTA's waypoints never followed the goal image
//! (checkpoints/sim/EXPERIMENTS.md, "Which half fails": with the oracle's distances its own
//! waypoints collide in every rooms trial). Comparing two token grids through attention needs the
//! decoder to learn which cell of one view matches which cell of the other, and two layers did not
//! in the budget. A turn of the camera shifts the view sideways, so here each frame is first read
//! out as a learned 1-D scan of [`COLUMNS`] image columns (one linear map of all its tokens: the
//! encoder was pretrained to make each column's depth a linear read-out), and the two scans are
//! correlated at every sideways shift up to `max_shift` columns, channel by channel, as a cost
//! volume in learned visual odometry does. The products make "the goal lies this many columns to
//! the left" a feature of its own instead of something the decoder must discover.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};

use super::activation::gelu;

/// Columns of each frame's scan (the camera's 90° in about 5.6° steps at 16).
pub const COLUMNS: usize = 16;
/// Channels per scan column.
pub const CHANNELS: usize = 8;

#[derive(Module, Debug)]
pub struct GoalFusion {
    /// All of a frame's tokens `[T·d]` → its scan `[COLUMNS·CHANNELS]`.
    pub scan: Linear,
    /// Both scans and their correlations → d.
    pub fc1: Linear,
    pub fc2: Linear,
    /// Sideways shifts correlated: −max_shift ..= max_shift columns.
    max_shift: usize,
}

/// Scan values per frame.
const SCAN: usize = COLUMNS * CHANNELS;

/// `fc1`'s inputs for a `max_shift`.
pub fn features(max_shift: usize) -> usize {
    2 * SCAN + (2 * max_shift + 1) * CHANNELS
}

/// The `max_shift` that `fc1`'s input width implies (None if none does).
pub fn max_shift_of(features: usize) -> Option<usize> {
    let corr = features.checked_sub(2 * SCAN)?;
    (corr % (2 * CHANNELS) == CHANNELS).then_some(corr / (2 * CHANNELS))
}

impl GoalFusion {
    /// For frames of `tokens` tokens of width `d`; `max_shift` < [`COLUMNS`].
    pub fn new(tokens: usize, d: usize, max_shift: usize, device: &Device) -> Self {
        assert!(
            max_shift < COLUMNS,
            "max_shift {max_shift} ≥ {COLUMNS} columns"
        );
        Self {
            scan: LinearConfig::new(tokens * d, SCAN).init(device),
            fc1: LinearConfig::new(features(max_shift), d).init(device),
            fc2: LinearConfig::new(d, d).init(device),
            max_shift,
        }
    }

    /// The current frame's and the goal's tokens, `[B, T, d]` each → `[B, d]`.
    pub fn forward(&self, current: Tensor<3>, goal: Tensor<3>) -> Tensor<2> {
        let [b, t, d] = current.dims();
        let scan = |x: Tensor<3>| {
            self.scan
                .forward(x.reshape([b, t * d]))
                .reshape([b, COLUMNS, CHANNELS])
        };
        let (a, g) = (scan(current), scan(goal));
        let mut features = vec![a.clone().reshape([b, SCAN]), g.clone().reshape([b, SCAN])];
        features.extend(correlations(a, g, self.max_shift));
        let x = Tensor::cat(features, 1);
        self.fc2.forward(gelu(self.fc1.forward(x)))
    }
}

/// For each shift s in −max_shift..=max_shift, the mean over the overlapping columns c of
/// `a[c] · g[c + s]`, per channel: `2·max_shift + 1` tensors `[B, CHANNELS]`.
fn correlations(a: Tensor<3>, g: Tensor<3>, max_shift: usize) -> Vec<Tensor<2>> {
    let [b, c, m] = a.dims();
    (0..=2 * max_shift)
        .map(|i| {
            let (from_a, from_g) = if i >= max_shift {
                (0, i - max_shift)
            } else {
                (max_shift - i, 0)
            };
            let n = c - from_a.max(from_g);
            let pa = a.clone().slice([0..b, from_a..from_a + n, 0..m]);
            let pg = g.clone().slice([0..b, from_g..from_g + n, 0..m]);
            (pa * pg).sum_dim(1).reshape([b, m]) / n as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    /// A scan and the same scan shifted by two columns correlate most at shift +2, and the
    /// values are the hand-computed means over the overlap.
    #[test]
    fn correlations_peak_at_the_shift_between_the_scans() {
        let device = Device::flex();
        // One channel; a single bright column at 6 in the current scan, at 8 in the goal's.
        let column = |at: usize| {
            let mut v = vec![0.0f32; COLUMNS * CHANNELS];
            for ch in 0..CHANNELS {
                v[at * CHANNELS + ch] = 1.0 + ch as f32;
            }
            Tensor::<3>::from_data(TensorData::new(v, [1, COLUMNS, CHANNELS]), &device)
        };
        let max_shift = 5;
        let corr = correlations(column(6), column(8), max_shift);
        assert_eq!(corr.len(), 2 * max_shift + 1);
        for (i, c) in corr.iter().enumerate() {
            let v = c.to_data().try_to_vec::<f32>().unwrap();
            let shift = i as i64 - max_shift as i64;
            let n = (COLUMNS - shift.unsigned_abs() as usize) as f32;
            for (ch, x) in v.iter().enumerate() {
                let want = if shift == 2 {
                    (1.0 + ch as f32).powi(2) / n
                } else {
                    0.0
                };
                assert!((x - want).abs() < 1e-6, "shift {shift}, channel {ch}: {x}");
            }
        }
    }

    /// The shift range is read back from `fc1`'s width, and no other width passes for one.
    #[test]
    fn the_shift_range_is_read_back_from_the_weights() {
        for s in 0..COLUMNS {
            assert_eq!(max_shift_of(features(s)), Some(s));
            assert_eq!(max_shift_of(features(s) + 1), None);
        }
        assert_eq!(max_shift_of(2 * SCAN - 1), None);
    }
}
