//! Exact GELU, x·Φ(x), attention's scaled softmax and the rotary embedding: the kernels, and
//! the entry points that pick them.
//!
//! flex computes GELU with a scalar libm `erf` per element (about 10 % of a cached navigation
//! step in `perf`), its softmax with a scalar `exp`, and under autodiff the softmax and RoPE
//! as chains of tracked ops. The kernels here are one pass each, with an erf and an exp whose
//! every operation vectorizes (AVX-512 or AVX2 when the CPU has them, picked at run time), and
//! each has its backward. On flex, with or without autodiff, they run as custom Burn ops
//! ([`super::fused`]); on wgpu, ndarray, or for non-f32 data, Burn's own ops run.

use burn::tensor::activation;
use burn::tensor::{DType, Tensor};

/// Whether `x` takes the fused ops of [`super::fused`]: f32 on flex, with or without autodiff.
pub(super) fn fused_path<const D: usize>(x: &Tensor<D>) -> bool {
    x.dtype() == DType::F32 && x.device().inner() == burn::tensor::Device::flex()
}

/// GELU with the exact (erf) form that PyTorch's `nn.GELU()` and DINOv3 use.
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if fused_path(&x) {
        super::fused::gelu(x)
    } else {
        activation::gelu(x)
    }
}

/// softmax(scale · x) over the last dimension, scale > 0: attention's scaled softmax. Burn's
/// is five passes with a scalar libm `exp` (about 10 % of a cached navigation step with the
/// scaling), and under autodiff five tracked ops; on flex this is one pass per row with the
/// vectorized exp below, and one for the backward. Elsewhere it is Burn's
/// `softmax(x · scale)`.
pub fn scaled_softmax<const D: usize>(x: Tensor<D>, scale: f64) -> Tensor<D> {
    if fused_path(&x) && x.dims()[D - 1] > 0 {
        super::fused::scaled_softmax(x, scale as f32)
    } else {
        activation::softmax(x * scale, D - 1)
    }
}

/// The rotary embedding of the encoder and the decoder: tokens `start..start + rows` of
/// `[B, H, N, Dh]` queries or keys rotated within each block of `block` dims, split in halves
/// (`x·cos + rotate_half(x)·sin` per block), the other tokens as they are. The encoder rotates
/// its patch tokens after the prefix with one block per head; the decoder its image tokens
/// first, with two blocks (rows, then columns).
pub struct Rotary {
    cos: Tensor<4>,
    sin: Tensor<4>,
    start: usize,
    block: usize,
}

impl Rotary {
    /// `cos` and `sin`: `rows × head_dim` values, one row per rotated token.
    pub fn new(
        cos: Vec<f32>,
        sin: Vec<f32>,
        head_dim: usize,
        start: usize,
        block: usize,
        device: &burn::tensor::Device,
    ) -> Self {
        let rows = cos.len() / head_dim;
        let table = |v: Vec<f32>| {
            Tensor::<4>::from_data(
                burn::tensor::TensorData::new(v, [1, 1, rows, head_dim]),
                device,
            )
        };
        Self {
            cos: table(cos),
            sin: table(sin),
            start,
            block,
        }
    }

    /// Tokens rotated.
    pub fn rows(&self) -> usize {
        self.cos.dims()[2]
    }

    pub fn apply(&self, x: Tensor<4>) -> Tensor<4> {
        if fused_path(&x) {
            super::fused::rope(x, &self.cos, &self.sin, self.start, self.block)
        } else {
            self.composed(x)
        }
    }

    /// [`Self::apply`] in Burn's own ops (wgpu, ndarray, non-f32).
    pub(super) fn composed(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, h, n, d] = x.dims();
        let (start, end) = (self.start, self.start + self.rows());
        let rot = x.clone().slice([0..b, 0..h, start..end, 0..d]);
        let blocks = rot
            .clone()
            .reshape([b, h, end - start, d / self.block, self.block]);
        let half = super::dinov3::rotate_half(blocks).reshape([b, h, end - start, d]);
        let rot = rot * self.cos.clone() + half * self.sin.clone();
        let mut parts = Vec::with_capacity(3);
        if start > 0 {
            parts.push(x.clone().slice([0..b, 0..h, 0..start, 0..d]));
        }
        parts.push(rot);
        if end < n {
            parts.push(x.slice([0..b, 0..h, end..n, 0..d]));
        }
        Tensor::cat(parts, 2)
    }
}

/// `pub fn $name(args)` calling the `#[inline(always)]` generic `$body(args)`, compiled for
/// AVX-512 and for AVX2 + FMA and picked at run time, so one branch-free body vectorizes at
/// the widest width the CPU has.
macro_rules! multiversion {
    ($(#[$m:meta])* fn $name:ident($($a:ident: $t:ty),*) => $body:ident) => {
        $(#[$m])*
        pub fn $name($($a: $t),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                unsafe fn avx512($($a: $t),*) {
                    $body($($a),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($a: $t),*) {
                    $body($($a),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F (checked just above).
                    return unsafe { avx512($($a),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU has AVX2 and FMA (checked just above).
                    return unsafe { avx2($($a),*) };
                }
            }
            $body($($a),*)
        }
    };
}

multiversion!(
    /// [`scaled_softmax`] of each row of `n` contiguous values, in place.
    fn softmax_rows_in_place(v: &mut [f32], n: usize, scale: f32) => softmax_rows
);
multiversion!(
    /// GELU of every element, in place.
    fn gelu_in_place(v: &mut [f32]) => gelu_slice
);
multiversion!(
    /// g ← g · GELU'(x), element by element.
    fn gelu_backward_in_place(x: &[f32], g: &mut [f32]) => gelu_backward_slice
);
multiversion!(
    /// The backward of [`softmax_rows_in_place`] from its output `p`: per row of `n`,
    /// g ← scale · p ⊙ (g − Σ g ⊙ p).
    fn softmax_backward_rows_in_place(p: &[f32], g: &mut [f32], n: usize, scale: f32)
        => softmax_backward_rows
);

/// Lanes of the max and sum accumulators: float reductions only vectorize when written lane by
/// lane, since the compiler may not reorder a sequential fold.
const LANES: usize = 16;

#[inline(always)]
fn softmax_rows(v: &mut [f32], n: usize, scale: f32) {
    for row in v.chunks_exact_mut(n) {
        let mut max = [f32::NEG_INFINITY; LANES];
        let mut nan = [false; LANES];
        let mut chunks = row.chunks_exact(LANES);
        for c in &mut chunks {
            for l in 0..LANES {
                max[l] = if c[l] > max[l] { c[l] } else { max[l] };
                nan[l] |= c[l].is_nan();
            }
        }
        let mut m = f32::NEG_INFINITY;
        for &x in chunks.remainder().iter().chain(&max) {
            m = if x > m { x } else { m };
        }
        if nan.iter().any(|&b| b) || chunks.remainder().iter().any(|x| x.is_nan()) || !m.is_finite()
        {
            // NaN or ±∞ in the row: the plain formula, so they propagate as in Burn's softmax.
            let e: Vec<f32> = row.iter().map(|&x| (scale * (x - m)).exp()).collect();
            let sum: f32 = e.iter().sum();
            for (x, e) in row.iter_mut().zip(e) {
                *x = e / sum;
            }
            continue;
        }
        let mut sum = [0.0f32; LANES];
        let mut chunks = row.chunks_exact_mut(LANES);
        for c in &mut chunks {
            for l in 0..LANES {
                c[l] = exp(scale * (c[l] - m));
                sum[l] += c[l];
            }
        }
        let mut s: f32 = sum.iter().sum();
        for x in chunks.into_remainder() {
            *x = exp(scale * (*x - m));
            s += *x;
        }
        let inv = 1.0 / s;
        for x in row.iter_mut() {
            *x *= inv;
        }
    }
}

/// Branch-free, so the compiler vectorizes it at whatever width the caller enables.
#[inline(always)]
fn gelu_slice(v: &mut [f32]) {
    for x in v.iter_mut() {
        *x = gelu_one(*x);
    }
}

#[inline(always)]
fn gelu_backward_slice(x: &[f32], g: &mut [f32]) {
    for (&x, g) in x.iter().zip(g.iter_mut()) {
        *g *= gelu_derivative(x);
    }
}

/// GELU'(x) = Φ(x) + x·φ(x); exactly 0 below −10 and 1 above 10 (the true value is within
/// 1e−21 of those there), so ±∞ give 0 and 1, not NaN; NaN stays NaN.
#[inline(always)]
fn gelu_derivative(x: f32) -> f32 {
    const INV_SQRT_2PI: f32 = 0.398_942_3;
    let cdf = 0.5 * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2));
    let d = cdf + x * (INV_SQRT_2PI * exp(-0.5 * x * x));
    let d = if x < -10.0 { 0.0 } else { d };
    if x > 10.0 {
        1.0
    } else {
        d
    }
}

#[inline(always)]
fn softmax_backward_rows(p: &[f32], g: &mut [f32], n: usize, scale: f32) {
    for (p, g) in p.chunks_exact(n).zip(g.chunks_exact_mut(n)) {
        let mut acc = [0.0f32; LANES];
        let (mut pc, mut gc) = (p.chunks_exact(LANES), g.chunks_exact(LANES));
        for (p, g) in (&mut pc).zip(&mut gc) {
            for l in 0..LANES {
                acc[l] += p[l] * g[l];
            }
        }
        let mut dot: f32 = acc.iter().sum();
        for (p, g) in pc.remainder().iter().zip(gc.remainder()) {
            dot += p * g;
        }
        for (p, g) in p.iter().zip(g.iter_mut()) {
            *g = scale * (p * (*g - dot));
        }
    }
}

multiversion!(
    /// Rotary embedding of tokens `v` (row-aligned with `cos` and `sin`): within each block,
    /// `[a, b]` → `[a·cos − b·sin, b·cos + a·sin]`, the arithmetic of
    /// `x·cos + rotate_half(x)·sin`; `transpose` maps a gradient back through it.
    fn rope_in_place(v: &mut [f32], cos: &[f32], sin: &[f32], block: usize, transpose: bool)
        => rope_tokens
);

#[inline(always)]
fn rope_tokens(v: &mut [f32], cos: &[f32], sin: &[f32], block: usize, transpose: bool) {
    let h = block / 2;
    for ((v, c), s) in v
        .chunks_exact_mut(block)
        .zip(cos.chunks_exact(block))
        .zip(sin.chunks_exact(block))
    {
        let (a, b) = v.split_at_mut(h);
        let (ca, cb) = c.split_at(h);
        let (sa, sb) = s.split_at(h);
        if transpose {
            for i in 0..h {
                let (x, y) = (a[i], b[i]);
                a[i] = x * ca[i] + y * sb[i];
                b[i] = y * cb[i] - x * sa[i];
            }
        } else {
            for i in 0..h {
                let (x, y) = (a[i], b[i]);
                a[i] = x * ca[i] - y * sa[i];
                b[i] = y * cb[i] + x * sb[i];
            }
        }
    }
}

/// x·Φ(x) = x/2 · (1 + erf(x/√2)); exactly 0 below −10 (true value < 1e−22), so −∞ gives 0, not
/// NaN; NaN stays NaN.
#[inline(always)]
fn gelu_one(x: f32) -> f32 {
    let g = 0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2));
    if x < -10.0 {
        0.0
    } else {
        g
    }
}

/// erf from erfc(|x|) = t·exp(−x² + P(t)), t = 1/(1 + |x|/2): the Chebyshev fit of Numerical
/// Recipes (`erfcc`, fractional error of erfc below 1.2e−7 everywhere), so |error| ≤ 1.2e−7.
#[inline(always)]
fn erf(x: f32) -> f32 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let p = -1.2655122
        + t * (1.0000237
            + t * (0.37409196
                + t * (0.09678418
                    + t * (-0.18628806
                        + t * (0.27886807
                            + t * (-1.135204
                                + t * (1.4885159 + t * (-0.82215223 + t * 0.17087277))))))));
    let erfc = t * exp(-z * z + p);
    let r = 1.0 - erfc;
    if x < 0.0 {
        -r
    } else {
        r
    }
}

/// e^y for y ≤ 0 (what `erf` and the softmax need), branch-free: y = k·ln 2 + r with |r| ≤ ln 2 / 2, e^r by its
/// degree-7 Taylor polynomial (relative error below 2e−9 there), 2^k from the exponent bits.
/// Below −87 (where 2^k would leave the normal range) the result flushes to 0.
#[inline(always)]
fn exp(y: f32) -> f32 {
    let y = y.max(-87.0);
    // Round y/ln 2 to the nearest integer with the 1.5·2^23 trick (no `round`, which SSE2 lacks).
    const MAGIC: f32 = 12_582_912.0;
    let shifted = y * std::f32::consts::LOG2_E + MAGIC;
    let k = shifted - MAGIC;
    // The same k as an integer, from the low mantissa bits: integer ops that vectorize, where
    // `k as i32` (a saturating conversion) compiles to scalar code lane by lane.
    let ki = shifted.to_bits() as i32 - MAGIC.to_bits() as i32;
    // Cody–Waite: ln 2 in two parts, so r keeps its low bits.
    let r = y - k * 0.693_145_75 - k * 1.428_606_8e-6;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r / 5040.0))))));
    let scale = f32::from_bits(((ki + 127) as u32) << 23);
    p * scale
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    /// Against Burn's GELU on flex (libm `erff`) over a dense grid of [−12, 12], the tails, and
    /// the special values.
    #[test]
    fn matches_burns_exact_gelu() {
        let n = 240_001;
        let mut xs: Vec<f32> = (0..n)
            .map(|i| -12.0 + 24.0 * i as f32 / (n - 1) as f32)
            .collect();
        xs.extend([-1e30, -87.5, -20.0, -10.0, 1e-30, -1e-30, 0.0, 50.0, 1e30]);
        let device = Device::flex();
        let reference: Vec<f32> =
            activation::gelu(Tensor::<1>::from_floats(xs.as_slice(), &device))
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
        let mut ours = xs.clone();
        gelu_in_place(&mut ours);
        let mut generic = xs.clone();
        gelu_slice(&mut generic);
        for ((&x, &r), (&a, &b)) in xs.iter().zip(&reference).zip(ours.iter().zip(&generic)) {
            let tol = 2e-7 * (1.0 + x.abs());
            assert!((a - r).abs() <= tol, "gelu({x}) = {a}, Burn's {r}");
            assert!((b - r).abs() <= tol, "scalar gelu({x}) = {b}, Burn's {r}");
        }
        let mut special = [f32::NEG_INFINITY, f32::INFINITY, f32::NAN];
        gelu_in_place(&mut special);
        assert_eq!(special[0], 0.0);
        assert_eq!(special[1], f32::INFINITY);
        assert!(special[2].is_nan());
    }

    /// Against Burn's softmax of the scaled tensor: rows shorter and longer than the lanes, wide
    /// and narrow value ranges; and NaN or ∞ in a row propagate as in Burn's.
    #[test]
    fn scaled_softmax_matches_burns() {
        let device = Device::flex();
        let mut rng = crate::rng::SplitMix64::new(3);
        for (rows, n, range, scale) in [(7, 1, 1.0, 1.0), (5, 13, 30.0, 0.125), (9, 222, 8.0, 0.3)]
        {
            let x: Vec<f32> = (0..rows * n)
                .map(|_| rng.uniform(-range, range) as f32)
                .collect();
            let t = Tensor::<2>::from_data(burn::tensor::TensorData::new(x, [rows, n]), &device);
            let reference: Vec<f32> = activation::softmax(t.clone() * scale, 1)
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            let ours: Vec<f32> = scaled_softmax(t.clone(), scale)
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            let ad: Vec<f32> = scaled_softmax(t.autodiff(), scale)
                .inner()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            for ((a, r), b) in ours.iter().zip(&reference).zip(&ad) {
                assert!((a - r).abs() <= 1e-6 + 2e-6 * r, "n {n}: {a} vs Burn's {r}");
                assert!(
                    (b - r).abs() <= 1e-6 + 2e-6 * r,
                    "n {n}, autodiff: {b} vs Burn's {r}"
                );
            }
            for row in ours.chunks(n) {
                let sum: f32 = row.iter().sum();
                assert!((sum - 1.0).abs() < 1e-5, "row sum {sum}");
            }
        }
        let mut v = [0.0, f32::NAN, 1.0, 2.0, f32::INFINITY, 0.0];
        softmax_rows_in_place(&mut v, 3, 1.0);
        assert!(v[..3].iter().all(|x| x.is_nan()), "{v:?}");
        assert!(v[3..].iter().all(|x| x.is_nan()), "{v:?}");
    }

    /// Gradients of `sum(w ⊙ f(x))` through the fused op and through Burn's own ops, on flex
    /// with autodiff.
    fn grads_both(
        x: Vec<f32>,
        shape: [usize; 3],
        fused: impl Fn(Tensor<3>) -> Tensor<3>,
        burns: impl Fn(Tensor<3>) -> Tensor<3>,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        let device = Device::flex().autodiff();
        let mut rng = crate::rng::SplitMix64::new(11);
        let n: usize = shape.iter().product();
        let w: Vec<f32> = (0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let w = Tensor::<3>::from_data(burn::tensor::TensorData::new(w, shape), &device);
        let run = |f: &dyn Fn(Tensor<3>) -> Tensor<3>| {
            let x =
                Tensor::<3>::from_data(burn::tensor::TensorData::new(x.clone(), shape), &device)
                    .require_grad();
            let y = f(x.clone());
            let g = (y.clone() * w.clone()).sum().backward();
            let grad = x.grad(&g).expect("x has a gradient");
            (
                y.inner().into_data().try_to_vec::<f32>().unwrap(),
                grad.into_data().try_to_vec::<f32>().unwrap(),
            )
        };
        let (ya, ga) = run(&fused);
        let (yb, gb) = run(&burns);
        (ya, ga, yb, gb)
    }

    /// The fused GELU under autodiff against Burn's GELU (libm `erff`) on flex: values and
    /// gradients over [−12, 12], both tails included.
    #[test]
    fn fused_gelu_gradients_match_burns() {
        let shape = [3, 7, 41];
        let n: usize = shape.iter().product();
        let x: Vec<f32> = (0..n)
            .map(|i| -12.0 + 24.0 * i as f32 / (n - 1) as f32)
            .collect();
        let (ya, ga, yb, gb) = grads_both(x.clone(), shape, gelu, activation::gelu);
        for (i, &x) in x.iter().enumerate() {
            let tol = 2e-7 * (1.0 + x.abs());
            assert!(
                (ya[i] - yb[i]).abs() <= tol,
                "gelu({x}): {} vs {}",
                ya[i],
                yb[i]
            );
            assert!(
                (ga[i] - gb[i]).abs() <= 1e-6,
                "gelu'({x}) · w: {} vs Burn's {}",
                ga[i],
                gb[i]
            );
        }
        let mut g = [1.0f32; 5];
        gelu_backward_in_place(
            &[f32::NEG_INFINITY, f32::INFINITY, f32::NAN, 0.0, 1.0],
            &mut g,
        );
        assert_eq!(&g[..2], &[0.0, 1.0]);
        assert!(g[2].is_nan());
        assert_eq!(g[3], 0.5);
        assert!((g[4] - 1.083_315_5).abs() < 1e-6, "gelu'(1) = {}", g[4]);
    }

    /// The fused scaled softmax under autodiff against Burn's `softmax(x · scale)` (five tracked
    /// ops): values and gradients, rows shorter and longer than the lanes.
    #[test]
    fn fused_softmax_gradients_match_burns() {
        for (shape, scale) in [([2, 3, 5], 1.0), ([2, 4, 37], 0.125), ([1, 2, 222], 0.3)] {
            let n: usize = shape.iter().product();
            let mut rng = crate::rng::SplitMix64::new(5);
            let x: Vec<f32> = (0..n).map(|_| rng.uniform(-8.0, 8.0) as f32).collect();
            let (ya, ga, yb, gb) = grads_both(
                x,
                shape,
                |t| scaled_softmax(t, scale),
                |t| activation::softmax(t * scale, 2),
            );
            for i in 0..n {
                assert!(
                    (ya[i] - yb[i]).abs() <= 1e-6 + 2e-6 * yb[i],
                    "{} vs {}",
                    ya[i],
                    yb[i]
                );
                assert!(
                    (ga[i] - gb[i]).abs() <= 1e-6 + 1e-5 * gb[i].abs(),
                    "{shape:?}: gradient {} vs Burn's {}",
                    ga[i],
                    gb[i]
                );
            }
        }
    }

    /// The fused rotary embedding against [`Rotary::composed`] (Burn's own ops), on flex with
    /// autodiff: values, and gradients of sum(w ⊙ y), for the encoder's layout (prefix tokens,
    /// one block per head) and the decoder's (image tokens first, two blocks per head), on the
    /// strided `[B, H, N, Dh]` view of `[B, N, H, Dh]` that `split_heads` hands over.
    #[test]
    fn fused_rope_matches_the_composed_ops() {
        let device = Device::flex().autodiff();
        let mut rng = crate::rng::SplitMix64::new(9);
        let mut rand =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.uniform(-2.0, 2.0) as f32).collect() };
        for (start, m, extra, block) in [(5, 12, 0, 16), (0, 9, 6, 8)] {
            let (b, h, d) = (2, 3, 16);
            let n = start + m + extra;
            let rot = Rotary::new(rand(m * d), rand(m * d), d, start, block, &device);
            let tensor = |v: Vec<f32>, shape: [usize; 4]| {
                Tensor::<4>::from_data(burn::tensor::TensorData::new(v, shape), &device)
            };
            let w = tensor(rand(b * h * n * d), [b, h, n, d]);
            let x = tensor(rand(b * n * h * d), [b, n, h, d]);
            let run = |f: &dyn Fn(Tensor<4>) -> Tensor<4>| {
                let x = x.clone().require_grad();
                let y = f(x.clone().swap_dims(1, 2));
                let g = (y.clone() * w.clone()).sum().backward();
                (
                    y.inner().into_data().try_to_vec::<f32>().unwrap(),
                    x.grad(&g).unwrap().into_data().try_to_vec::<f32>().unwrap(),
                )
            };
            let (ya, ga) = run(&|x| rot.apply(x));
            let (yb, gb) = run(&|x| rot.composed(x));
            assert_eq!(ya.len(), b * h * n * d);
            for (a, e) in ya.iter().zip(&yb).chain(ga.iter().zip(&gb)) {
                assert!((a - e).abs() <= 1e-6, "block {block}: {a} vs {e}");
            }
        }
    }

    /// The tensor entry point gives the same values with and without autodiff, with the same
    /// shape, and keeps the autodiff flag.
    #[test]
    fn tensor_gelu_agrees_with_and_without_autodiff() {
        let device = Device::flex();
        let x = Tensor::<2>::from_floats([[-3.0, -0.5, 0.0], [0.25, 1.0, 4.0]], &device);
        let fast = gelu(x.clone());
        let ad = gelu(x.clone().autodiff());
        assert!(ad.is_autodiff());
        assert_eq!(fast.dims(), [2, 3]);
        let (a, b): (Vec<f32>, Vec<f32>) = (
            fast.into_data().try_to_vec::<f32>().unwrap(),
            ad.inner().into_data().try_to_vec::<f32>().unwrap(),
        );
        for (a, b) in a.iter().zip(&b) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
    }
}
