//! Opt-in int8 inference of linear layers: weights quantized once per output column, activations
//! per row at each call, products summed exactly in i32 and scaled back to f32.
//!
//! Why: the navigation step is fp32 gemm bound, and gemm already runs near this CPU's fp32
//! peak (about 190 GFLOP/s on two cores). AVX-512 VNNI's `vpdpbusd` does 64 u8 × i8
//! multiply-adds per instruction against an FMA's 16 f32 ones. Quantization changes the
//! numbers, so it is opt-in (`vista-navigate --int8`, `vista-sim --int8`), and the navigate bench
//! measures the error against f32. Without VNNI (checked at run time) a scalar loop computes
//! the same integers, slowly.
//!
//! Scheme: column n of the weight gets scale s_n = max|w[:, n]| / 127 and q_w = round(w / s_n);
//! row m of the input gets s_m = max|x[m, :]| / 127 and q_x = round(x / s_m), stored as the
//! unsigned q_x + 128 that `vpdpbusd` wants. Then
//! y[m, n] = s_m · s_n · (Σ_k (q_x + 128) q_w − 128 Σ_k q_w) + b_n, the last sum precomputed.

use burn::nn::Linear;
use burn::tensor::{Tensor, TensorData};
use rayon::prelude::*;

/// Columns per packed panel: four 16-lane i32 accumulators.
const NR: usize = 64;
/// Rows per register tile: 6 × 4 accumulators, 4 weight vectors and a broadcast fit the 32
/// vector registers.
const MR: usize = 6;
/// Rows per parallel chunk (a multiple of [`MR`]).
const MC: usize = 8 * MR;

/// A linear layer's weight, quantized and packed for the kernel.
#[derive(Debug, Clone)]
pub struct Int8Linear {
    k: usize,
    n: usize,
    /// ⌈k / 4⌉: `vpdpbusd` sums four consecutive k per lane.
    groups: usize,
    /// `[panel][group][NR columns][4 k]`, zero past k and n.
    packed: Vec<i8>,
    /// Per column, padded with zeros to whole panels: s_n, 128 Σ_k q_w and the bias.
    scale: Vec<f32>,
    offset: Vec<i32>,
    bias: Vec<f32>,
}

impl Int8Linear {
    /// `weight` row-major `[k, n]` (Burn's `[d_input, d_output]`).
    pub fn new(weight: &[f32], k: usize, n: usize, bias: Option<&[f32]>) -> Self {
        assert_eq!(weight.len(), k * n, "int8 linear: weight is not {k} × {n}");
        let groups = k.div_ceil(4);
        let panels = n.div_ceil(NR);
        let cols = panels * NR;
        let mut scale = vec![0.0f32; cols];
        for row in weight.chunks_exact(n) {
            for (s, &w) in scale.iter_mut().zip(row) {
                *s = s.max(w.abs());
            }
        }
        scale.iter_mut().for_each(|s| *s /= 127.0);
        let mut packed = vec![0i8; panels * groups * NR * 4];
        let mut offset = vec![0i32; cols];
        for (kk, row) in weight.chunks_exact(n).enumerate() {
            for (c, &w) in row.iter().enumerate() {
                let q = if scale[c] > 0.0 {
                    (w / scale[c]).round().clamp(-127.0, 127.0) as i8
                } else {
                    0
                };
                let (p, j) = (c / NR, c % NR);
                packed[((p * groups + kk / 4) * NR + j) * 4 + kk % 4] = q;
                offset[c] += 128 * q as i32;
            }
        }
        let mut b = vec![0.0f32; cols];
        if let Some(bias) = bias {
            assert_eq!(bias.len(), n, "int8 linear: bias is not {n} long");
            b[..n].copy_from_slice(bias);
        }
        Self {
            k,
            n,
            groups,
            packed,
            scale,
            offset,
            bias: b,
        }
    }

    /// Burn's linear layer, quantized.
    pub fn from_linear(linear: &Linear) -> Self {
        let w = linear.weight.val();
        let [k, n] = w.dims();
        let w = values(w.into_data());
        let b = linear.bias.as_ref().map(|b| values(b.val().into_data()));
        Self::new(&w, k, n, b.as_deref())
    }

    pub fn dims(&self) -> [usize; 2] {
        [self.k, self.n]
    }

    /// `x` `[.., k]` → `[.., n]`, as [`Linear::forward`] on f32 inputs.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let mut dims = x.dims();
        assert_eq!(dims[D - 1], self.k, "int8 linear: input width");
        let device = x.device();
        let y = if super::activation::fused_path(&x) && !x.is_autodiff() {
            self.forward_rows(super::inference::flex_rows(x).values())
        } else {
            self.forward_rows(&values(x.into_data()))
        };
        dims[D - 1] = self.n;
        Tensor::from_data(TensorData::new(y, dims), &device)
    }

    /// Row-major `[m, k]` → `[m, n]`; row chunks run in parallel.
    pub fn forward_rows(&self, x: &[f32]) -> Vec<f32> {
        assert!(
            self.k > 0 && x.len().is_multiple_of(self.k),
            "int8 linear: {} values are not rows of {}",
            x.len(),
            self.k
        );
        let m = x.len() / self.k;
        let (k, n, width) = (self.k, self.n, self.groups * 4);
        let mut out = vec![0.0f32; m * n];
        let vnni = has_vnni();
        out.par_chunks_mut(MC * n)
            .zip(x.par_chunks(MC * k))
            .for_each(|(out, x)| {
                let rows = x.len() / k;
                let mut q = vec![128u8; rows * width];
                let mut s = vec![0.0f32; rows];
                for ((xr, qr), sr) in x.chunks_exact(k).zip(q.chunks_exact_mut(width)).zip(&mut s) {
                    *sr = quantize_row(xr, &mut qr[..xr.len()]);
                }
                self.chunk(&q, &s, out, vnni);
            });
        out
    }

    /// One chunk of quantized rows `q` (`[rows][groups · 4]`) with scales `s` into `out`.
    fn chunk(&self, q: &[u8], s: &[f32], out: &mut [f32], vnni: bool) {
        let width = self.groups * 4;
        let panel_len = self.groups * NR * 4;
        for (p, panel) in self.packed.chunks_exact(panel_len).enumerate() {
            let c0 = p * NR;
            let cols = NR.min(self.n - c0);
            let mut r = 0;
            while r < s.len() {
                let rows = MR.min(s.len() - r);
                let tile = Tile {
                    a: &q[r * width..(r + rows) * width],
                    width,
                    a_scale: &s[r..r + rows],
                    panel,
                    groups: self.groups,
                    w_scale: &self.scale[c0..c0 + NR],
                    offset: &self.offset[c0..c0 + NR],
                    bias: &self.bias[c0..c0 + NR],
                    cols,
                };
                let out = &mut out[r * self.n + c0..];
                if vnni {
                    tile.run_vnni(out, self.n);
                } else {
                    tile.run_scalar(out, self.n);
                }
                r += rows;
            }
        }
    }

    /// As [`Self::forward_rows`] with the portable loop, for checking the vector kernel.
    #[cfg(test)]
    fn forward_rows_scalar(&self, x: &[f32]) -> Vec<f32> {
        let width = self.groups * 4;
        let m = x.len() / self.k;
        let mut q = vec![128u8; m * width];
        let mut s = vec![0.0f32; m];
        for ((xr, qr), sr) in x
            .chunks_exact(self.k)
            .zip(q.chunks_exact_mut(width))
            .zip(&mut s)
        {
            *sr = quantize_row(xr, &mut qr[..xr.len()]);
        }
        let mut out = vec![0.0f32; m * self.n];
        self.chunk(&q, &s, &mut out, false);
        out
    }
}

/// Whether this CPU runs the VNNI kernel.
pub fn has_vnni() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vnni")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

fn values(data: TensorData) -> Vec<f32> {
    data.convert::<f32>()
        .try_into_vec::<f32>()
        .expect("int8 linear: f32 values")
}

/// q = round(x / s) + 128 (ties to even) with s = max|x| / 127 (1 for an all-zero row);
/// returns s. A scalar loop here cost as much as the products (libm's `roundf`).
fn quantize_row(x: &[f32], q: &mut [u8]) -> f32 {
    assert_eq!(x.len(), q.len(), "int8 quantize: row lengths");
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512F (checked); the slices have one length (asserted).
        return unsafe { quantize_row_avx512(x, q) };
    }
    let max = x.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let inv = 1.0 / row_scale(max);
    quantize_tail(x, q, inv);
    row_scale(max)
}

fn row_scale(max: f32) -> f32 {
    if max > 0.0 {
        max / 127.0
    } else {
        1.0
    }
}

fn quantize_tail(x: &[f32], q: &mut [u8], inv: f32) {
    for (q, &v) in q.iter_mut().zip(x) {
        *q = ((v * inv).round_ties_even().clamp(-127.0, 127.0) as i32 + 128) as u8;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn quantize_row_avx512(x: &[f32], q: &mut [u8]) -> f32 {
    use std::arch::x86_64::*;
    let n = x.len() / 16 * 16;
    let xp = x.as_ptr();
    let mut vmax = _mm512_setzero_ps();
    for i in (0..n).step_by(16) {
        // SAFETY: i + 16 ≤ x.len().
        vmax = _mm512_max_ps(vmax, _mm512_abs_ps(unsafe { _mm512_loadu_ps(xp.add(i)) }));
    }
    let max = x[n..]
        .iter()
        .fold(_mm512_reduce_max_ps(vmax), |m, v| m.max(v.abs()));
    let s = row_scale(max);
    let inv = 1.0 / s;
    let (vinv, lo, hi, mid) = (
        _mm512_set1_ps(inv),
        _mm512_set1_epi32(-127),
        _mm512_set1_epi32(127),
        _mm512_set1_epi32(128),
    );
    for i in (0..n).step_by(16) {
        // SAFETY: i + 16 ≤ x.len() = q.len(). The conversion rounds to nearest even, as
        // `round_ties_even` in the tail.
        unsafe {
            let r = _mm512_cvtps_epi32(_mm512_mul_ps(_mm512_loadu_ps(xp.add(i)), vinv));
            let r = _mm512_add_epi32(_mm512_min_epi32(_mm512_max_epi32(r, lo), hi), mid);
            _mm_storeu_si128(
                q.as_mut_ptr().add(i) as *mut __m128i,
                _mm512_cvtepi32_epi8(r),
            );
        }
    }
    quantize_tail(&x[n..], &mut q[n..], inv);
    s
}

/// Up to [`MR`] quantized rows against one packed panel of [`NR`] columns.
struct Tile<'a> {
    a: &'a [u8],
    width: usize,
    a_scale: &'a [f32],
    panel: &'a [i8],
    groups: usize,
    w_scale: &'a [f32],
    offset: &'a [i32],
    bias: &'a [f32],
    /// Columns of the panel that exist (≤ NR).
    cols: usize,
}

impl Tile<'_> {
    /// The result rows into `out` (row r at `r · ldo`); the epilogue's operations and their
    /// order are the vector kernel's, so both give the same bits.
    fn run_scalar(&self, out: &mut [f32], ldo: usize) {
        for (r, &sa) in self.a_scale.iter().enumerate() {
            let a = &self.a[r * self.width..(r + 1) * self.width];
            for j in 0..self.cols {
                let mut acc = 0i32;
                for g in 0..self.groups {
                    for t in 0..4 {
                        let w = self.panel[(g * NR + j) * 4 + t] as i32;
                        acc += a[g * 4 + t] as i32 * w;
                    }
                }
                let v = (acc - self.offset[j]) as f32;
                out[r * ldo + j] = v * (sa * self.w_scale[j]) + self.bias[j];
            }
        }
    }

    fn run_vnni(&self, out: &mut [f32], ldo: usize) {
        let rows = self.a_scale.len();
        let need = (rows - 1) * ldo + self.cols;
        assert!(
            out.len() >= need && self.panel.len() >= self.groups * NR * 4,
            "int8 tile bounds"
        );
        assert!(has_vnni(), "int8 tile: the VNNI kernel needs AVX-512 VNNI");
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AVX-512 F/BW/VNNI (asserted), and every pointer the kernel reads or
        // writes lies inside the slices checked above.
        unsafe {
            match rows {
                1 => self.vnni::<1>(out.as_mut_ptr(), ldo),
                2 => self.vnni::<2>(out.as_mut_ptr(), ldo),
                3 => self.vnni::<3>(out.as_mut_ptr(), ldo),
                4 => self.vnni::<4>(out.as_mut_ptr(), ldo),
                5 => self.vnni::<5>(out.as_mut_ptr(), ldo),
                _ => self.vnni::<MR>(out.as_mut_ptr(), ldo),
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    unsafe fn vnni<const R: usize>(&self, out: *mut f32, ldo: usize) {
        use std::arch::x86_64::*;
        let a = self.a.as_ptr();
        let panel = self.panel.as_ptr() as *const __m512i;
        let mut acc = [[_mm512_setzero_si512(); 4]; R];
        for g in 0..self.groups {
            // SAFETY (whole fn): group g's 256 packed bytes and each row's 4 bytes at 4g lie in
            // the slices; the caller checked the CPU and the output bounds.
            let p = unsafe { panel.add(g * 4) };
            let b = unsafe {
                [
                    _mm512_loadu_si512(p),
                    _mm512_loadu_si512(p.add(1)),
                    _mm512_loadu_si512(p.add(2)),
                    _mm512_loadu_si512(p.add(3)),
                ]
            };
            for (r, acc) in acc.iter_mut().enumerate() {
                let four =
                    unsafe { (a.add(r * self.width + 4 * g) as *const i32).read_unaligned() };
                let x = _mm512_set1_epi32(four);
                for (acc, b) in acc.iter_mut().zip(&b) {
                    *acc = _mm512_dpbusd_epi32(*acc, x, *b);
                }
            }
        }
        for (j, c0) in (0..self.cols).step_by(16).enumerate() {
            let left = self.cols - c0;
            let mask: __mmask16 = if left >= 16 {
                0xffff
            } else {
                (1u16 << left) - 1
            };
            let off = unsafe { _mm512_loadu_si512(self.offset.as_ptr().add(c0) as *const __m512i) };
            let ws = unsafe { _mm512_loadu_ps(self.w_scale.as_ptr().add(c0)) };
            let bs = unsafe { _mm512_loadu_ps(self.bias.as_ptr().add(c0)) };
            for (r, acc) in acc.iter().enumerate() {
                let v = _mm512_cvtepi32_ps(_mm512_sub_epi32(acc[j], off));
                let s = _mm512_mul_ps(_mm512_set1_ps(self.a_scale[r]), ws);
                let y = _mm512_add_ps(_mm512_mul_ps(v, s), bs);
                unsafe { _mm512_mask_storeu_ps(out.add(r * ldo + c0), mask, y) };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn random(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = SplitMix64::new(seed);
        (0..n).map(|_| rng.normal() as f32).collect()
    }

    /// f32 reference y = x W + b.
    fn reference(x: &[f32], w: &[f32], b: &[f32], k: usize, n: usize) -> Vec<f32> {
        x.chunks_exact(k)
            .flat_map(|xr| {
                (0..n).map(move |c| {
                    b[c] + xr
                        .iter()
                        .enumerate()
                        .map(|(i, v)| v * w[i * n + c])
                        .sum::<f32>()
                })
            })
            .collect()
    }

    /// Odd sizes exercise every tail: rows past the register tile and the chunk, k not a
    /// multiple of 4, columns not a multiple of the panel or of 16. The vector kernel must give
    /// the scalar loop's bits, and both stay within the quantization error of f32.
    #[test]
    fn int8_linear_matches_f32_within_the_quantization_error() {
        for &(m, k, n) in &[(1, 8, 16), (7, 13, 70), (53, 130, 129), (2, 512, 64)] {
            let x = random(m * k, 1 + m as u64);
            let w: Vec<f32> = random(k * n, 2 + k as u64)
                .into_iter()
                .map(|v| v * 0.1)
                .collect();
            let b = random(n, 3);
            let lin = Int8Linear::new(&w, k, n, Some(&b));
            let fast = lin.forward_rows(&x);
            let slow = lin.forward_rows_scalar(&x);
            assert_eq!(fast.len(), m * n);
            if has_vnni() {
                assert_eq!(fast, slow, "vector kernel != scalar loop at {m}×{k}×{n}");
            }
            let want = reference(&x, &w, &b, k, n);
            // Rounding errors of ±s/2 per factor: |Δy| ≤ Σ_k (|x| s_w + |w| s_x) / 2 + …; a
            // quarter of the typical output spread is far looser than that and far tighter
            // than a wrong index (which gives errors of the output's size).
            let spread = (want.iter().map(|v| v * v).sum::<f32>() / want.len() as f32).sqrt();
            let err = want
                .iter()
                .zip(&slow)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                err < 0.05 * spread + 0.02,
                "{m}×{k}×{n}: error {err} vs spread {spread}"
            );
        }
    }

    #[test]
    fn zero_rows_and_columns_are_exact() {
        let (k, n) = (5, 3);
        let mut w = random(k * n, 9);
        for row in w.chunks_exact_mut(n) {
            row[1] = 0.0;
        }
        let lin = Int8Linear::new(&w, k, n, Some(&[1.0, 2.0, 3.0]));
        let y = lin.forward_rows(&[0.0; 5]);
        assert_eq!(y, vec![1.0, 2.0, 3.0]);
        let y = lin.forward_rows(&random(k, 4));
        assert_eq!(y[1], 2.0);
    }
}
