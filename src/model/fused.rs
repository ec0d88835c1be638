//! GELU and attention's scaled softmax as single Burn ops on flex, forward and backward.
//!
//! Why: under autodiff Burn runs flex's GELU forward and backward with a scalar libm `erff`
//! per element, and composes the softmax from five tracked ops (max, sub, exp, sum, div) plus
//! the scale, each with its own backward pass. In `perf` of the training step these took
//! `erff` 6.9 % and `expf` 4.1 % besides the element-wise passes. Here each is one custom op
//! (Burn's backend-extension route) whose forward and backward are one vectorized pass with
//! the kernels of [`super::activation`]; the backward is the exact derivative of the forward
//! formula. Other backends keep Burn's ops (see [`super::activation::gelu`]).

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{unary, Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::ActivationOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::{DType, Tensor, TensorData};

use super::activation::{
    gelu_backward_in_place, gelu_in_place, rope_in_place, softmax_backward_rows_in_place,
    softmax_rows_in_place,
};

/// The custom ops. Flex runs the kernels; `Autodiff` records one backward step for each.
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// Exact GELU, x·Φ(x).
    fn fused_gelu(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// grad · (Φ(x) + x·φ(x)).
    fn fused_gelu_backward(x: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self>;
    /// softmax(scale · x) over the last dimension.
    fn fused_scaled_softmax(x: FloatTensor<Self>, scale: f32) -> FloatTensor<Self>;
    /// scale · p ⊙ (grad − Σ grad ⊙ p) per row, from the forward's output p.
    fn fused_scaled_softmax_backward(
        p: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        scale: f32,
    ) -> FloatTensor<Self>;
    /// Rotary embedding of `x` `[.., N, Dh]`: tokens `start..start + n` (n = the tables' rows,
    /// `cos` and `sin` `[n, Dh]`) rotated within each block of `block` dims, split in halves
    /// (`[a, b]` → `[a·cos − b·sin, b·cos + a·sin]`), the other tokens as they are. `transpose`
    /// applies the transposed map, which is the backward.
    fn fused_rope(
        x: FloatTensor<Self>,
        cos: FloatTensor<Self>,
        sin: FloatTensor<Self>,
        start: usize,
        block: usize,
        transpose: bool,
    ) -> FloatTensor<Self>;
}

/// Contiguous f32 data of `t`, moved out without a copy when `t` owns its buffer.
fn f32_data(t: FlexTensor) -> Option<TensorData> {
    if t.dtype() != DType::F32 {
        return None;
    }
    let t = if t.is_contiguous() && t.layout().start_offset() == 0 {
        t
    } else {
        t.to_contiguous()
    };
    Some(t.into_data())
}

/// `f` over the values of `t` in place (a copy first if `t` shares its buffer).
fn map_f32(t: FlexTensor, f: impl FnOnce(&mut [f32])) -> Option<FlexTensor> {
    let mut data = f32_data(t)?;
    f(data.as_mut_slice::<f32>().ok()?);
    Some(FlexTensor::from_data(data))
}

/// `f(a, b)` written over `b`'s values; `a` and `b` have one shape.
fn zip_f32(a: FlexTensor, b: FlexTensor, f: impl FnOnce(&[f32], &mut [f32])) -> FlexTensor {
    assert_eq!(
        a.layout().shape(),
        b.layout().shape(),
        "fused op: gradient and saved tensor shapes differ"
    );
    let a = f32_data(a).expect("fused op: f32 saved tensor");
    let mut b = f32_data(b).expect("fused op: f32 gradient");
    f(
        a.as_slice::<f32>().expect("f32"),
        b.as_mut_slice::<f32>().expect("f32"),
    );
    FlexTensor::from_data(b)
}

fn last_dim(t: &FlexTensor) -> usize {
    t.layout().shape().last().copied().unwrap_or(1)
}

impl FusedOps for Flex {
    fn fused_gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        if x.dtype() != DType::F32 {
            return Flex::gelu(x);
        }
        map_f32(x, gelu_in_place).expect("f32 checked above")
    }

    fn fused_gelu_backward(x: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        if x.dtype() != DType::F32 || grad.dtype() != DType::F32 {
            return Flex::gelu_backward(x, grad);
        }
        zip_f32(x, grad, gelu_backward_in_place)
    }

    fn fused_scaled_softmax(x: FloatTensor<Self>, scale: f32) -> FloatTensor<Self> {
        let n = last_dim(&x);
        if x.dtype() != DType::F32 || n == 0 {
            let scaled = <Flex as burn::backend::ops::FloatTensorOps<Flex>>::float_mul_scalar(
                x,
                scale.into(),
            );
            let rank = scaled.layout().shape().len();
            return Flex::softmax(scaled, rank - 1);
        }
        map_f32(x, |v| softmax_rows_in_place(v, n, scale)).expect("f32 checked above")
    }

    fn fused_scaled_softmax_backward(
        p: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        scale: f32,
    ) -> FloatTensor<Self> {
        let n = last_dim(&p);
        zip_f32(p, grad, |p, g| {
            softmax_backward_rows_in_place(p, g, n, scale)
        })
    }

    fn fused_rope(
        x: FloatTensor<Self>,
        cos: FloatTensor<Self>,
        sin: FloatTensor<Self>,
        start: usize,
        block: usize,
        transpose: bool,
    ) -> FloatTensor<Self> {
        let shape = x.layout().shape().clone();
        let dh = last_dim(&x);
        let tokens = shape.get(shape.len().wrapping_sub(2)).copied().unwrap_or(1);
        let (cos, sin) = (
            f32_data(cos).expect("fused rope: f32 cos table"),
            f32_data(sin).expect("fused rope: f32 sin table"),
        );
        let (cos, sin) = (
            cos.as_slice::<f32>().expect("f32"),
            sin.as_slice::<f32>().expect("f32"),
        );
        assert!(
            cos.len() == sin.len() && cos.len().is_multiple_of(dh.max(1)),
            "fused rope: tables of {} and {} values for head dim {dh}",
            cos.len(),
            sin.len()
        );
        let n = cos.len() / dh.max(1);
        assert!(
            start + n <= tokens && block > 0 && block.is_multiple_of(2) && dh.is_multiple_of(block),
            "fused rope: tokens {start}..{} of {tokens}, blocks of {block} in head dim {dh}",
            start + n
        );
        map_f32(x, |v| {
            if tokens * dh == 0 {
                return;
            }
            for seq in v.chunks_exact_mut(tokens * dh) {
                let rows = &mut seq[start * dh..(start + n) * dh];
                rope_in_place(rows, cos, sin, block, transpose);
            }
        })
        .expect("fused rope: f32 input")
    }
}

#[derive(Debug)]
struct GeluBackward;

impl<B: FusedOps> Backward<B, 1> for GeluBackward {
    /// The input x.
    type State = FloatTensor<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let x = ops.state;
        unary::<B, _>(ops.parents, ops.node, grads, |grad| {
            B::fused_gelu_backward(x, grad)
        });
    }
}

#[derive(Debug)]
struct SoftmaxBackward;

impl<B: FusedOps> Backward<B, 1> for SoftmaxBackward {
    /// The output p and the scale.
    type State = (FloatTensor<B>, f32);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (p, scale) = ops.state;
        unary::<B, _>(ops.parents, ops.node, grads, |grad| {
            B::fused_scaled_softmax_backward(p, grad, scale)
        });
    }
}

impl<B: FusedOps, C: CheckpointStrategy> FusedOps for Autodiff<B, C> {
    fn fused_gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let (x, guard) = x.into_parts();
        // Compute-bound: the input is kept for the backward rather than recomputed, so any
        // checkpointing strategy works.
        match GeluBackward
            .prepare::<C>([guard])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let y = B::fused_gelu(x.clone());
                prep.finish(x, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::fused_gelu(x)),
        }
    }

    fn fused_gelu_backward(_x: FloatTensor<Self>, _grad: FloatTensor<Self>) -> FloatTensor<Self> {
        unreachable!("backward kernels run on the inner backend")
    }

    fn fused_scaled_softmax(x: FloatTensor<Self>, scale: f32) -> FloatTensor<Self> {
        let (x, guard) = x.into_parts();
        match SoftmaxBackward
            .prepare::<C>([guard])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let p = B::fused_scaled_softmax(x, scale);
                prep.finish((p.clone(), scale), p)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::fused_scaled_softmax(x, scale)),
        }
    }

    fn fused_scaled_softmax_backward(
        _p: FloatTensor<Self>,
        _grad: FloatTensor<Self>,
        _scale: f32,
    ) -> FloatTensor<Self> {
        unreachable!("backward kernels run on the inner backend")
    }

    /// The tables are constants: only `x` gets a gradient.
    fn fused_rope(
        x: FloatTensor<Self>,
        cos: FloatTensor<Self>,
        sin: FloatTensor<Self>,
        start: usize,
        block: usize,
        transpose: bool,
    ) -> FloatTensor<Self> {
        let (cos, sin) = (cos.into_primitive(), sin.into_primitive());
        let (x, guard) = x.into_parts();
        match RopeBackward
            .prepare::<C>([guard])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let y = B::fused_rope(x, cos.clone(), sin.clone(), start, block, transpose);
                prep.finish((cos, sin, start, block, transpose), y)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::fused_rope(x, cos, sin, start, block, transpose))
            }
        }
    }
}

#[derive(Debug)]
struct RopeBackward;

impl<B: FusedOps> Backward<B, 1> for RopeBackward {
    /// The tables, the first rotated token, the block size and the direction.
    type State = (FloatTensor<B>, FloatTensor<B>, usize, usize, bool);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (cos, sin, start, block, transpose) = ops.state;
        unary::<B, _>(ops.parents, ops.node, grads, |grad| {
            B::fused_rope(grad, cos, sin, start, block, !transpose)
        });
    }
}

/// [`FusedOps::fused_gelu`] on a flex tensor, with or without autodiff.
pub fn gelu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_gelu(x.into_dispatch()))
}

/// [`FusedOps::fused_scaled_softmax`] on a flex tensor, with or without autodiff.
pub fn scaled_softmax<const D: usize>(x: Tensor<D>, scale: f32) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_scaled_softmax(
        x.into_dispatch(),
        scale,
    ))
}

/// [`FusedOps::fused_rope`] (forward) on a flex tensor, with or without autodiff.
pub fn rope<const D: usize>(
    x: Tensor<D>,
    cos: &Tensor<D>,
    sin: &Tensor<D>,
    start: usize,
    block: usize,
) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_rope(
        x.into_dispatch(),
        cos.clone().into_dispatch(),
        sin.clone().into_dispatch(),
        start,
        block,
        false,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    /// `x·cos + rotate_half(x)·sin` per block on tokens `start..start + m`, in Burn's own ops.
    fn composed(
        x: Tensor<4>,
        cos: &Tensor<4>,
        sin: &Tensor<4>,
        start: usize,
        block: usize,
    ) -> Tensor<4> {
        let [b, h, n, d] = x.dims();
        let m = cos.dims()[2];
        let pre = x.clone().slice([0..b, 0..h, 0..start, 0..d]);
        let rot = x.clone().slice([0..b, 0..h, start..start + m, 0..d]);
        let post = x.slice([0..b, 0..h, start + m..n, 0..d]);
        let half =
            crate::model::dinov3::rotate_half(rot.clone().reshape([b, h, m, d / block, block]))
                .reshape([b, h, m, d]);
        let y = rot * cos.clone() + half * sin.clone();
        Tensor::cat(vec![pre, y, post], 2)
    }

    /// The fused rotary embedding against Burn's composed ops, on flex with autodiff: values,
    /// and gradients of sum(w ⊙ y), for the encoder's layout (prefix tokens, one block per
    /// head) and the decoder's (image tokens first, two blocks per head).
    #[test]
    fn fused_rope_matches_the_composed_ops() {
        let device = Device::flex().autodiff();
        let mut rng = crate::rng::SplitMix64::new(9);
        let mut rand = |shape: [usize; 4]| {
            let n: usize = shape.iter().product();
            let v: Vec<f32> = (0..n).map(|_| rng.uniform(-2.0, 2.0) as f32).collect();
            Tensor::<4>::from_data(TensorData::new(v, shape), &device)
        };
        for (start, m, extra, block) in [(5, 12, 0, 16), (0, 9, 6, 8)] {
            let (b, h, d) = (2, 3, 16);
            let n = start + m + extra;
            let cos = rand([1, 1, m, d]);
            let sin = rand([1, 1, m, d]);
            let w = rand([b, h, n, d]);
            let x = rand([b, h, n, d]);
            let run = |f: &dyn Fn(Tensor<4>) -> Tensor<4>| {
                let x = x.clone().require_grad();
                let y = f(x.clone());
                let g = (y.clone() * w.clone()).sum().backward();
                (
                    y.inner().into_data().try_to_vec::<f32>().unwrap(),
                    x.grad(&g).unwrap().into_data().try_to_vec::<f32>().unwrap(),
                )
            };
            // A strided view, as `split_heads` hands it over.
            let view = |x: Tensor<4>| x.swap_dims(1, 2).swap_dims(1, 2);
            let (ya, ga) = run(&|x| rope(view(x), &cos, &sin, start, block));
            let (yb, gb) = run(&|x| composed(x, &cos, &sin, start, block));
            for (a, e) in ya.iter().zip(&yb).chain(ga.iter().zip(&gb)) {
                assert!((a - e).abs() <= 1e-6, "block {block}: {a} vs {e}");
            }
        }
    }
}
