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
    gelu_backward_in_place, gelu_in_place, softmax_backward_rows_in_place, softmax_rows_in_place,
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
