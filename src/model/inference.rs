//! f32 inference kernels on flex: linear layers and multi-head attention as direct gemm calls
//! on the tensors' data.
//!
//! Why: flex allocates every matmul output zeroed and then copies it once more to realign
//! its buffer; a linear layer adds its bias in a further pass, and composed attention runs a
//! softmax pass over each head's scores from memory and a strided copy to merge the heads.
//! In the profile of the navigation step the zeroing, copies and merge took about 13 %.
//! Here a linear layer's output starts as its bias and gemm accumulates into it, and one
//! head's scores live in one reused buffer that stays in cache, the heads written straight
//! into `[B, M, H·Dh]`. Under autodiff the linear layers take the same kernel, with its
//! backward, through [`super::fused_linear`]; attention there, and other backends, keep Burn's
//! ops.

use burn::backend::flex::FlexTensor;
use burn::backend::Flex;
use burn::nn::Linear;
use burn::tensor::{DType, Tensor, TensorData};

use super::activation::{fused_path, softmax_rows_in_place};
use super::dinov3::{attention_core, merge_heads};

/// Attention of `q` `[B, H, M, Dh]` over `k`, `v` `[B, H, N, Dh]` (no mask), heads merged:
/// `[B, M, H·Dh]`.
pub fn attention_merged(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>) -> Tensor<3> {
    if fused_path(&q) && !q.is_autodiff() && !k.is_autodiff() && !v.is_autodiff() {
        fused(q, k, v)
    } else {
        merge_heads(attention_core(q, k, v))
    }
}

/// [`Linear::forward`] (`x` `[.., k]` → `[.., n]`).
pub fn linear<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    linear_with(x, layer.weight.val(), layer.bias.as_ref().map(|b| b.val()))
}

/// `x · w + b` for `w` `[k, n]`, as Burn's `module::linear`; `w` may be a strided view (a
/// column or row slice of a weight).
pub fn linear_with<const D: usize>(x: Tensor<D>, w: Tensor<2>, b: Option<Tensor<1>>) -> Tensor<D> {
    if fused_path(&x) && w.dtype() == x.dtype() {
        // One kernel for inference and training: under autodiff it also records the backward.
        super::fused_linear::linear(x, w, b)
    } else {
        burn::tensor::module::linear(x, w, b)
    }
}

/// A flex f32 tensor's values in row-major order: its own buffer when it is contiguous (it
/// is often shared, as q, k and v read one input, and `into_data` would copy it).
pub(super) struct FlexRows(FlexTensor);

impl FlexRows {
    pub(super) fn values(&self) -> &[f32] {
        f32_values(&self.0)
    }
}

/// `x` (on flex, f32, not autodiff: see [`fused_path`]) as [`FlexRows`].
pub(super) fn flex_rows<const D: usize>(x: Tensor<D>) -> FlexRows {
    FlexRows(f32_rows(
        x.try_into_primitive::<Flex>().expect("a flex tensor"),
    ))
}

/// A flex f32 tensor laid out row-major (a copy only for views).
pub(super) fn f32_rows(t: FlexTensor) -> FlexTensor {
    assert_eq!(t.dtype(), DType::F32, "direct kernels: f32 tensors only");
    if t.is_contiguous() {
        t
    } else {
        t.to_contiguous()
    }
}

/// The values of a contiguous flex f32 tensor ([`f32_rows`]), from its first element.
pub(super) fn f32_values(t: &FlexTensor) -> &[f32] {
    let start = t.layout().start_offset();
    &t.storage::<f32>()[start..start + t.layout().num_elements()]
}

/// `dst = lhs · rhs` (`+ dst` when `read_dst`) for an `r × inner` lhs and an `inner × c` rhs,
/// each given by its first element and its (column, row) strides; dst's rows are `dst_rs`
/// apart, its columns adjacent. One thread: the callers split work themselves.
///
/// # Safety
/// Every element the strides reach must lie in the allocations behind `lhs` and `rhs`, and
/// `dst` must hold the `r` rows of `c` values at that row stride, writable (and initialized
/// when `read_dst`).
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn gemm_into(
    (r, c, inner): (usize, usize, usize),
    (dst, dst_rs): (*mut f32, isize),
    read_dst: bool,
    lhs: *const f32,
    (lhs_cs, lhs_rs): (isize, isize),
    rhs: *const f32,
    (rhs_cs, rhs_rs): (isize, isize),
) {
    gemm::gemm(
        r,
        c,
        inner,
        dst,
        1,
        dst_rs,
        read_dst,
        lhs,
        lhs_cs,
        lhs_rs,
        rhs,
        rhs_cs,
        rhs_rs,
        1.0,
        1.0,
        false,
        false,
        false,
        gemm::Parallelism::None,
    );
}

fn fused(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>) -> Tensor<3> {
    let [b, h, m, dh] = q.dims();
    let n = k.dims()[2];
    assert!(
        k.dims() == [b, h, n, dh] && v.dims() == [b, h, n, dh],
        "attention: q {:?}, k {:?}, v {:?}",
        q.dims(),
        k.dims(),
        v.dims()
    );
    let device = q.device();
    // Contiguous `[B, H, rows, Dh]` (a copy only for views, as v's split heads).
    let data = |t: Tensor<4>| {
        t.into_data()
            .try_into_vec::<f32>()
            .expect("attention: f32 data")
    };
    let (q, k, v) = (data(q), data(k), data(v));
    let mut out = vec![0.0f32; b * m * h * dh];
    let mut scores = vec![0.0f32; m * n];
    let scale = (dh as f32).powf(-0.5);
    if m * n * dh > 0 {
        for bi in 0..b {
            for hi in 0..h {
                let head = bi * h + hi;
                let (qh, kh, vh) = (
                    &q[head * m * dh..(head + 1) * m * dh],
                    &k[head * n * dh..(head + 1) * n * dh],
                    &v[head * n * dh..(head + 1) * n * dh],
                );
                // SAFETY: every matrix lies in its slice with the strides given: q [m, dh]
                // and v [n, dh] row-major, kᵀ as k [n, dh] read column-major, the scores
                // [m, n], and the output head at column hi·dh of rows of h·dh in batch bi.
                unsafe {
                    gemm_into(
                        (m, n, dh),
                        (scores.as_mut_ptr(), n as isize),
                        false,
                        qh.as_ptr(),
                        (1, dh as isize),
                        kh.as_ptr(),
                        (dh as isize, 1),
                    );
                }
                softmax_rows_in_place(&mut scores, n, scale);
                let dst = &mut out[bi * m * h * dh + hi * dh..];
                assert!(
                    dst.len() >= (m - 1) * h * dh + dh,
                    "attention output bounds"
                );
                // SAFETY: as above; the rows of this head's output lie in `dst` (asserted).
                unsafe {
                    gemm_into(
                        (m, dh, n),
                        (dst.as_mut_ptr(), (h * dh) as isize),
                        false,
                        scores.as_ptr(),
                        (1, n as isize),
                        vh.as_ptr(),
                        (1, dh as isize),
                    );
                }
            }
        }
    }
    Tensor::from_data(TensorData::new(out, [b, m, h * dh]), &device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn random(dims: [usize; 4], seed: u64, device: &Device) -> Tensor<4> {
        let mut rng = crate::rng::SplitMix64::new(seed);
        let v: Vec<f32> = (0..dims.iter().product())
            .map(|_| rng.normal() as f32)
            .collect();
        Tensor::from_data(TensorData::new(v, dims), device)
    }

    /// The direct linear layer against Burn's `module::linear` (called directly), with
    /// and without a bias, on strided and offset inputs and on slices of the weight.
    #[test]
    fn linear_matches_burns() {
        let device = Device::flex();
        let x = random([1, 2, 5, 6], 4, &device).reshape([2, 5, 6]);
        let w = random([1, 1, 6, 9], 5, &device).reshape([6, 9]);
        let b = random([1, 1, 1, 9], 6, &device).reshape([9]);
        let cases = [
            (w.clone(), Some(b.clone())),
            (w.clone(), None),
            (
                w.clone().slice([0..6, 2..7]),
                Some(b.clone().narrow(0, 2, 5)),
            ),
            (w.clone().slice([1..6, 0..9]), None),
        ];
        for (i, (w, b)) in cases.into_iter().enumerate() {
            let k = w.dims()[0];
            // A strided view for k < 6; rows 1..4 of batch 1 start past the buffer's start.
            let x = if i % 2 == 0 {
                x.clone().slice([0..2, 0..5, 0..k])
            } else {
                x.clone().slice([1..2, 1..4, 0..k])
            };
            let got = linear_with(x.clone(), w.clone(), b.clone());
            let want =
                burn::tensor::module::linear(x.autodiff(), w.autodiff(), b.map(|b| b.autodiff()))
                    .inner();
            assert_eq!(got.dims(), want.dims(), "case {i}");
            let (a, e) = (
                got.into_data().try_to_vec::<f32>().unwrap(),
                want.into_data().try_to_vec::<f32>().unwrap(),
            );
            for (x, y) in a.iter().zip(&e) {
                assert!((x - y).abs() <= 1e-5, "case {i}: {x} vs {y}");
            }
        }
    }

    /// The fused path against Burn's composed ops on flex autodiff (which does not take it):
    /// fewer queries than keys (the decoder's readout tail), several batches and heads, and v
    /// a strided view as the split heads give it.
    #[test]
    fn fused_attention_matches_the_composed_ops() {
        let device = Device::flex();
        let (b, h, m, n, dh) = (2, 3, 5, 7, 8);
        let q = random([b, h, m, dh], 1, &device);
        let k = random([b, h, n, dh], 2, &device);
        let v = random([b, n, h, dh], 3, &device).swap_dims(1, 2);
        let fused = attention_merged(q.clone(), k.clone(), v.clone());
        let plain = attention_merged(q.autodiff(), k.autodiff(), v.autodiff()).inner();
        assert_eq!(fused.dims(), [b, m, h * dh]);
        let (a, e) = (
            fused.into_data().try_to_vec::<f32>().unwrap(),
            plain.into_data().try_to_vec::<f32>().unwrap(),
        );
        for (x, y) in a.iter().zip(&e) {
            assert!((x - y).abs() <= 1e-5, "{x} vs {y}");
        }
    }
}
