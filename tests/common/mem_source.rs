//! An in-memory [`BatchSource`] for trainer tests: 32×32 frames, k = 5, ℓ = 5.

use burn::tensor::{Device, Tensor, TensorData};
use vista::data::loader::Batch;
use vista::rng::SplitMix64;
use vista::train::trainer::BatchSource;

/// Batches that are a pure function of (epoch, position): the loader's contract.
pub struct MemSource {
    pub len: usize,
    pub device: Device,
    pub nan_at_sample: Option<usize>,
}

impl MemSource {
    /// `len` samples on the autodiff side of `device`, none of them NaN.
    pub fn new(len: usize, device: &Device) -> Self {
        Self {
            len,
            device: device.clone().autodiff(),
            nan_at_sample: None,
        }
    }

    pub fn sample(&self, epoch: u64, pos: usize) -> [Vec<f32>; 5] {
        // A per-epoch permutation, then per-sample values.
        let mut order: Vec<usize> = (0..self.len).collect();
        SplitMix64::derive(9, &[epoch]).shuffle(&mut order);
        let i = order[pos];
        let mut g = SplitMix64::derive(9, &[1000 + i as u64]);
        let mut v = |n: usize| (0..n).map(|_| g.normal() as f32).collect::<Vec<f32>>();
        let mut dist = vec![(i % 7) as f32];
        if self.nan_at_sample == Some(i) {
            dist[0] = f32::NAN;
        }
        [v(5 * 3 * 32 * 32), v(3 * 32 * 32), v(16), v(20), dist]
    }
}

impl BatchSource for MemSource {
    fn epoch_len(&self) -> usize {
        self.len
    }
    fn batches<'a>(
        &'a self,
        epoch: u64,
        start: usize,
        bs: usize,
    ) -> Box<dyn Iterator<Item = anyhow::Result<Batch>> + 'a> {
        Box::new((start..self.len).step_by(bs).map(move |s| {
            let idx: Vec<usize> = (s..(s + bs).min(self.len)).collect();
            let b = idx.len();
            let mut cols: [Vec<f32>; 5] = Default::default();
            for &p in &idx {
                for (c, v) in cols.iter_mut().zip(self.sample(epoch, p)) {
                    c.extend(v);
                }
            }
            let d = &self.device;
            let t = |v: &Vec<f32>, shape: Vec<usize>| TensorData::new(v.clone(), shape);
            Ok(Batch {
                obs: Tensor::from_data(t(&cols[0], vec![b, 5, 3, 32, 32]), d),
                goal: Tensor::from_data(t(&cols[1], vec![b, 3, 32, 32]), d),
                history: Tensor::from_data(t(&cols[2], vec![b, 4, 4]), d),
                action: Tensor::from_data(t(&cols[3], vec![b, 5, 4]), d),
                distance: Tensor::from_data(t(&cols[4], vec![b]), d),
                action_mask: Tensor::from_data(
                    TensorData::new(idx.iter().map(|p| (p % 2) as f32).collect::<Vec<_>>(), [b]),
                    d,
                ),
                // The goal `i % 7` steps ahead (its distance label), half as far to one side
                // or the other, or straight ahead.
                goal_position: Tensor::from_data(
                    TensorData::new(
                        idx.iter()
                            .zip(&cols[4])
                            .flat_map(|(&p, &d)| {
                                let side = (p % 3) as f32 - 1.0;
                                [d, 0.5 * side * d]
                            })
                            .collect::<Vec<_>>(),
                        [b, 2],
                    ),
                    d,
                ),
                datasets: vec!["mem".into(); b],
                keys: vec![],
                positions: idx.clone(),
                flipped: vec![false; b],
                frames: vec![],
                span: s..s + b,
            })
        }))
    }
}
