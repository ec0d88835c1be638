//! GELU, attention's scaled softmax and the rotary embedding as single Burn ops on flex, forward
//! and backward.
//!
//! Why: under autodiff Burn runs flex's GELU forward and backward with a scalar libm `erff`
//! per element, and composes the softmax from five tracked ops (max, sub, exp, sum, div) plus
//! the scale, each with its own backward pass, and the rotary embedding from slices, `neg`
//! and `cat`. In `perf` of the training step GELU and softmax took `erff` 6.9 % and `expf`
//! 4.1 % besides the element-wise passes. Here each is one custom op (Burn's backend-extension
//! route) whose forward and backward are one vectorized pass with the kernels of
//! [`super::activation`]; the backward is the exact derivative of the forward formula, or the
//! transposed rotation. Other backends keep Burn's ops (see [`super::activation::gelu`]).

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

/// The custom ops. Flex runs the kernels; `Autodiff<Flex>` records one backward step for each,
/// whose kernels are the flex functions below (only flex is routed here).
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// Exact GELU, x·Φ(x).
    fn fused_gelu(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// softmax(scale · x) over the last dimension.
    fn fused_scaled_softmax(x: FloatTensor<Self>, scale: f32) -> FloatTensor<Self>;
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

/// grad · (Φ(x) + x·φ(x)): [`FusedOps::fused_gelu`]'s backward.
fn gelu_backward(x: FlexTensor, grad: FlexTensor) -> FlexTensor {
    if x.dtype() != DType::F32 || grad.dtype() != DType::F32 {
        return Flex::gelu_backward(x, grad);
    }
    zip_f32(x, grad, gelu_backward_in_place)
}

/// scale · p ⊙ (grad − Σ grad ⊙ p) per row, from the forward's output p:
/// [`FusedOps::fused_scaled_softmax`]'s backward (which saw only f32).
fn scaled_softmax_backward(p: FlexTensor, grad: FlexTensor, scale: f32) -> FlexTensor {
    let n = last_dim(&p);
    zip_f32(p, grad, |p, g| {
        softmax_backward_rows_in_place(p, g, n, scale)
    })
}

impl FusedOps for Flex {
    fn fused_gelu(x: FloatTensor<Self>) -> FloatTensor<Self> {
        if x.dtype() != DType::F32 {
            return Flex::gelu(x);
        }
        map_f32(x, gelu_in_place).expect("f32 checked above")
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

impl Backward<Flex, 1> for GeluBackward {
    /// The input x.
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let x = ops.state;
        unary::<Flex, _>(ops.parents, ops.node, grads, |grad| gelu_backward(x, grad));
    }
}

#[derive(Debug)]
struct SoftmaxBackward;

impl Backward<Flex, 1> for SoftmaxBackward {
    /// The output p and the scale.
    type State = (FlexTensor, f32);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (p, scale) = ops.state;
        unary::<Flex, _>(ops.parents, ops.node, grads, |grad| {
            scaled_softmax_backward(p, grad, scale)
        });
    }
}

impl<C: CheckpointStrategy> FusedOps for Autodiff<Flex, C> {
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
                let y = Flex::fused_gelu(x.clone());
                prep.finish(x, y)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::fused_gelu(x)),
        }
    }

    fn fused_scaled_softmax(x: FloatTensor<Self>, scale: f32) -> FloatTensor<Self> {
        let (x, guard) = x.into_parts();
        match SoftmaxBackward
            .prepare::<C>([guard])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let p = Flex::fused_scaled_softmax(x, scale);
                prep.finish((p.clone(), scale), p)
            }
            OpsKind::UnTracked(prep) => prep.finish(Flex::fused_scaled_softmax(x, scale)),
        }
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
                let y = Flex::fused_rope(x, cos.clone(), sin.clone(), start, block, transpose);
                prep.finish((cos, sin, start, block, transpose), y)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(Flex::fused_rope(x, cos, sin, start, block, transpose))
            }
        }
    }
}

#[derive(Debug)]
struct RopeBackward;

impl Backward<Flex, 1> for RopeBackward {
    /// The tables, the first rotated token, the block size and the direction.
    type State = (FlexTensor, FlexTensor, usize, usize, bool);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (cos, sin, start, block, transpose) = ops.state;
        unary::<Flex, _>(ops.parents, ops.node, grads, |grad| {
            Flex::fused_rope(grad, cos, sin, start, block, !transpose)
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
