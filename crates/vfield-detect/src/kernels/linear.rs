//! The autodiff plumbing of the kernels' linear operations of an input and a weight (the convolutions, the
//! upsampling) on burn-flex: which tensor each backward pass keeps, and which parent gets which gradient.

use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Flex};

/// The state of a linear operation's backward pass: the input when the weight needs a gradient, the weight when the
/// input does, and the operation's sizes.
pub(crate) type LinearState<G> = (Option<FlexTensor>, Option<FlexTensor>, G);

/// `forward(x, weight)` on autodiff over burn-flex as an operation whose backward pass is `backward`: when it is
/// tracked, the input is made contiguous once (so neither pass copies a strided view again) and kept only for a
/// tracked weight, the weight only for a tracked input.
pub(crate) fn linear_forward<C, BO, G>(
    backward: BO,
    x: FloatTensor<Autodiff<Flex, C>>,
    weight: FloatTensor<Autodiff<Flex, C>>,
    sizes: G,
    forward: impl Fn(&FlexTensor, &FlexTensor) -> FlexTensor,
) -> FloatTensor<Autodiff<Flex, C>>
where
    C: CheckpointStrategy,
    BO: Backward<Flex, 2, State = LinearState<G>>,
    G: Clone + Send + std::fmt::Debug + 'static,
{
    let (x_tracked, w_tracked) = (x.is_tracked(), weight.is_tracked());
    match backward.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let x = x.primitive().to_contiguous();
            let w = weight.into_primitive();
            let out = forward(&x, &w);
            prep.finish((w_tracked.then_some(x), x_tracked.then_some(w), sizes), out)
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(x.primitive(), weight.primitive())),
    }
}

/// The backward pass of a [`linear_forward`] operation: `prepare` turns the output's gradient into what both
/// gradients read (once), then the weight gets `weight_grad(&prepared, &x)` and the input
/// `input_grad(&prepared, &w)`, each only where it is tracked.
pub(crate) fn linear_backward<G, T>(
    ops: Ops<LinearState<G>, 2>,
    grads: &mut Gradients,
    prepare: impl FnOnce(FlexTensor) -> T,
    weight_grad: impl FnOnce(&T, &FlexTensor) -> FlexTensor,
    input_grad: impl FnOnce(&T, &FlexTensor) -> FlexTensor,
) {
    let [node_x, node_w] = ops.parents;
    let prepared = prepare(grads.consume::<Flex>(&ops.node));
    let (x, w, _) = ops.state;
    if let (Some(node), Some(x)) = (node_w, x) {
        grads.register::<Flex>(node.id, weight_grad(&prepared, &x));
    }
    if let (Some(node), Some(w)) = (node_x, w) {
        grads.register::<Flex>(node.id, input_grad(&prepared, &w));
    }
}
