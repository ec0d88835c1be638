//! The linear layer x·W (+ b) as one Burn op on flex under autodiff: the forward and both
//! products of the backward are direct gemm calls that write their final buffers.
//!
//! Why: under autodiff a linear layer is Burn's matmul, a broadcast bias add and their
//! backward matmuls and sum. Flex allocates each matmul output zeroed, then copies it once more
//! to realign its buffer. In `perf` of the training step those copies (`matmul_gemm`'s memmove)
//! and the page faults on their fresh destination pages took about 15 %. Inference already
//! avoids them ([`super::inference::linear_with`]); this is the same for training. Other
//! backends keep Burn's ops.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex};
use burn::tensor::{DType, Tensor, TensorData};

use super::inference::{f32_rows, f32_values, gemm_into};

/// The custom ops; `Autodiff<Flex>` records one backward step for each.
#[backend_extension(Flex, Autodiff)]
pub trait LinearOps: Backend {
    /// `x` `[.., k]` · `w` `[k, n]` + `b` `[n]`.
    fn fused_linear(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
    ) -> FloatTensor<Self>;
    /// `x` `[.., k]` · `w` `[k, n]` (a layer without bias, as DINOv3's key projection).
    fn fused_linear_no_bias(x: FloatTensor<Self>, w: FloatTensor<Self>) -> FloatTensor<Self>;
}

/// `w`'s `[k, n]`, first element and (row, column) strides, checked to stay in its storage.
fn weight_view(w: &FlexTensor) -> ([usize; 2], usize, [isize; 2]) {
    let shape = w.layout().shape().to_vec();
    let strides = w.layout().strides().to_vec();
    assert!(
        shape.len() == 2 && w.dtype() == DType::F32,
        "fused linear: weight {shape:?} must be a 2-d f32 matrix"
    );
    let (k, n, start) = (shape[0], shape[1], w.layout().start_offset());
    let reach = |i: usize, s: isize| i.saturating_sub(1) as isize * s;
    let last = start as isize + reach(k, strides[0]) + reach(n, strides[1]);
    assert!(
        strides.iter().all(|&s| s >= 0) && (last as usize) < w.storage::<f32>().len().max(1),
        "fused linear: weight layout {strides:?} from {start} outside its storage"
    );
    ([k, n], start, [strides[0], strides[1]])
}

/// `len` values that `fill` writes completely through the pointer it gets (gemm with
/// `read_dst = false`), so they are never zeroed first.
fn written(len: usize, fill: impl FnOnce(*mut f32)) -> Vec<f32> {
    let mut v = Vec::<f32>::with_capacity(len);
    if len > 0 {
        fill(v.spare_capacity_mut().as_mut_ptr().cast::<f32>());
        // SAFETY: `fill` wrote all `len` values (the callers' gemm calls have a non-empty
        // inner dimension; an empty one is handled before).
        unsafe { v.set_len(len) };
    }
    v
}

/// The forward on flex: the output starts as the bias (or is written whole) and gemm
/// accumulates `x · w` into it.
fn forward(x: FlexTensor, w: &FlexTensor, bias: Option<FlexTensor>) -> FlexTensor {
    let ([k, n], start, [s0, s1]) = weight_view(w);
    let x = f32_rows(x);
    let mut dims = x.layout().shape().to_vec();
    assert_eq!(
        dims.last().copied(),
        Some(k),
        "fused linear: input {dims:?} for a {k} × {n} weight"
    );
    let xs = f32_values(&x);
    let m = xs.len() / k.max(1);
    let ws = w.storage::<f32>()[start..].as_ptr();
    let out = match bias {
        Some(b) => {
            let b = f32_rows(b);
            let b = f32_values(&b);
            assert_eq!(
                b.len(),
                n,
                "fused linear: bias of {} for {n} outputs",
                b.len()
            );
            let mut out = Vec::with_capacity(m * n);
            (0..m).for_each(|_| out.extend_from_slice(b));
            if m * n * k > 0 {
                // SAFETY: x is [m, k] row-major, out [m, n], w's k × n elements checked.
                unsafe {
                    gemm_into(
                        (m, n, k),
                        (out.as_mut_ptr(), n as isize),
                        true,
                        xs.as_ptr(),
                        (1, k as isize),
                        ws,
                        (s1, s0),
                    )
                };
            }
            out
        }
        None if k == 0 => vec![0.0; m * n],
        // SAFETY: as above; gemm writes every output value.
        None => written(m * n, |dst| unsafe {
            gemm_into(
                (m, n, k),
                (dst, n as isize),
                false,
                xs.as_ptr(),
                (1, k as isize),
                ws,
                (s1, s0),
            )
        }),
    };
    *dims.last_mut().expect("checked above") = n;
    FlexTensor::from_data(TensorData::new(out, dims))
}

/// What the backward needs: the input and the weight, as the forward saw them.
type State = (FlexTensor, FlexTensor);

#[derive(Debug)]
struct LinearBackward;

fn backward_step<const N: usize>(ops: Ops<State, N>, grads: &mut Gradients) {
    let (x, w) = ops.state;
    let g = f32_rows(grads.consume::<Flex>(&ops.node));
    let gs = f32_values(&g);
    let ([k, n], start, [s0, s1]) = weight_view(&w);
    let x = f32_rows(x);
    let xs = f32_values(&x);
    let m = xs.len() / k.max(1);
    assert_eq!(
        gs.len(),
        m * n,
        "fused linear: gradient of {} values",
        gs.len()
    );
    let ws = w.storage::<f32>()[start..].as_ptr();
    let parents = ops.parents;
    if let Some(node) = &parents[0] {
        // dx [m, k] = g [m, n] · wᵀ.
        let dx = if n == 0 {
            vec![0.0; m * k]
        } else {
            // SAFETY: g is [m, n] row-major; wᵀ's element (j, i) is w's (i, j), checked.
            written(m * k, |dst| unsafe {
                gemm_into(
                    (m, k, n),
                    (dst, k as isize),
                    false,
                    gs.as_ptr(),
                    (1, n as isize),
                    ws,
                    (s0, s1),
                )
            })
        };
        let dims = x.layout().shape().to_vec();
        grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dx, dims)));
    }
    if let Some(node) = &parents[1] {
        // dw [k, n] = xᵀ [k, m] · g [m, n].
        let dw = if m == 0 {
            vec![0.0; k * n]
        } else {
            // SAFETY: xᵀ's element (i, r) is x's (r, i) of the [m, k] rows; g is [m, n].
            written(k * n, |dst| unsafe {
                gemm_into(
                    (k, n, m),
                    (dst, n as isize),
                    false,
                    xs.as_ptr(),
                    (k as isize, 1),
                    gs.as_ptr(),
                    (1, n as isize),
                )
            })
        };
        grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(dw, [k, n])));
    }
    if let Some(Some(node)) = parents.get(2) {
        let mut db = vec![0.0f32; n];
        for row in gs.chunks_exact(n.max(1)) {
            db.iter_mut().zip(row).for_each(|(d, g)| *d += g);
        }
        grads.register::<Flex>(node.id, FlexTensor::from_data(TensorData::new(db, [n])));
    }
}

impl Backward<Flex, 3> for LinearBackward {
    type State = State;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        backward_step(ops, grads);
    }
}

impl Backward<Flex, 2> for LinearBackward {
    type State = State;

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        backward_step(ops, grads);
    }
}

impl LinearOps for Flex {
    fn fused_linear(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        forward(x, &w, Some(b))
    }

    fn fused_linear_no_bias(x: FloatTensor<Self>, w: FloatTensor<Self>) -> FloatTensor<Self> {
        forward(x, &w, None)
    }
}

impl<C: CheckpointStrategy> LinearOps for Autodiff<Flex, C> {
    fn fused_linear(
        x: FloatTensor<Self>,
        w: FloatTensor<Self>,
        b: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let (x, gx) = x.into_parts();
        let (w, gw) = w.into_parts();
        let (b, gb) = b.into_parts();
        // The input and weight are kept for the backward rather than recomputed.
        match <LinearBackward as Backward<Flex, 3>>::prepare::<C>(LinearBackward, [gx, gw, gb])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                // Row-major once, for the forward and the saved copy alike.
                let x = f32_rows(x);
                let y = forward(x.clone(), &w, Some(b));
                prep.finish((x, w), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(x, &w, Some(b))),
        }
    }

    fn fused_linear_no_bias(x: FloatTensor<Self>, w: FloatTensor<Self>) -> FloatTensor<Self> {
        let (x, gx) = x.into_parts();
        let (w, gw) = w.into_parts();
        match <LinearBackward as Backward<Flex, 2>>::prepare::<C>(LinearBackward, [gx, gw])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let x = f32_rows(x);
                let y = forward(x.clone(), &w, None);
                prep.finish((x, w), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(forward(x, &w, None)),
        }
    }
}

/// `x · w + b` on flex (f32), with or without autodiff; `w` `[k, n]` may be a strided view.
pub fn linear<const D: usize>(x: Tensor<D>, w: Tensor<2>, b: Option<Tensor<1>>) -> Tensor<D> {
    let (x, w) = (x.into_dispatch(), w.into_dispatch());
    Tensor::from_dispatch(match b {
        Some(b) => <Dispatch as LinearOps>::fused_linear(x, w, b.into_dispatch()),
        None => <Dispatch as LinearOps>::fused_linear_no_bias(x, w),
    })
}

#[cfg(test)]
mod tests {
    use super::linear;
    use burn::tensor::{Device, Tensor, TensorData};

    fn random<const D: usize>(dims: [usize; D], seed: u64, device: &Device) -> Tensor<D> {
        let mut rng = crate::rng::SplitMix64::new(seed);
        let v: Vec<f32> = (0..dims.iter().product())
            .map(|_| rng.normal() as f32)
            .collect();
        Tensor::from_data(TensorData::new(v, dims), device)
    }

    fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    fn close(what: &str, a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                "{what}[{i}]: {x} vs {y}"
            );
        }
    }

    /// Values and the gradients of x, w and b for `sum(r ⊙ linear(x, w, b))` against Burn's
    /// `module::linear` on flex autodiff: with and without a bias, a column slice of the
    /// weight (as the encoder's head groups take it), a strided input and an untracked weight
    /// (a frozen layer).
    #[test]
    fn fused_linear_values_and_gradients_match_burns() {
        let device = Device::flex().autodiff();
        type Case = (bool, Option<std::ops::Range<usize>>, bool, bool);
        // (bias, weight columns, strided x, weight tracked)
        let cases: [Case; 5] = [
            (true, None, false, true),
            (false, None, false, true),
            (true, Some(2..7), false, true),
            (true, None, true, true),
            (true, None, false, false),
        ];
        for (i, (bias, cols, strided, track_w)) in cases.into_iter().enumerate() {
            let run = |fused: bool| {
                let x0 = random([2, 5, 6], 1, &device).require_grad();
                let x = if strided {
                    x0.clone().swap_dims(0, 1)
                } else {
                    x0.clone()
                };
                let w0 = random([6, 9], 2, &device);
                let w0 = if track_w { w0.require_grad() } else { w0 };
                let b0 = random([9], 3, &device).require_grad();
                let (w, b) = match &cols {
                    Some(c) => (
                        w0.clone().slice([0..6, c.clone()]),
                        b0.clone().narrow(0, c.start, c.len()),
                    ),
                    None => (w0.clone(), b0.clone()),
                };
                let b = bias.then_some(b);
                let y = if fused {
                    linear(x, w, b)
                } else {
                    burn::tensor::module::linear(x, w, b)
                };
                let r = random(y.dims(), 4, &device);
                let g = (y.clone() * r).sum().backward();
                let grad = |t: Option<Tensor<3>>| t.map(host).unwrap_or_default();
                (
                    host(y.inner()),
                    grad(x0.grad(&g)),
                    w0.grad(&g).map(host).unwrap_or_default(),
                    b0.grad(&g).map(host).unwrap_or_default(),
                )
            };
            let (got, want) = (run(true), run(false));
            close(&format!("case {i}: y"), &got.0, &want.0);
            close(&format!("case {i}: dx"), &got.1, &want.1);
            close(&format!("case {i}: dw"), &got.2, &want.2);
            close(&format!("case {i}: db"), &got.3, &want.3);
            assert_eq!(got.2.is_empty(), !track_w, "case {i}: dw only when tracked");
        }
    }
}
