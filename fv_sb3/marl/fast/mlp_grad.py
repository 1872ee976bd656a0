"""Forward and backward of a ReLU MLP without autograd: torch's own ops, as autograd runs them.

On a CPU, a small network's PPO update spends about as long in autograd's bookkeeping (graph nodes,
transposes, gradient accumulation, zeroing) as in the matrix products themselves. The CTDE policy's
branches are plain ``Linear``/``ReLU`` stacks with a ``Linear`` head, whose backward is short:
for each layer ``h = addmm(b, x, W.t())`` autograd computes ``grad_W = grad.t().mm(x)``,
``grad_b = grad.sum(0)`` and ``grad_x = grad.mm(W)``, then ReLU's ``threshold_backward``.
:class:`ReluMLP` calls exactly those ops (the same kernels on the same memory layouts as
``AddmmBackward0`` and ``ReluBackward0`` in torch's ``FunctionsManual.cpp``) and writes each
gradient straight into the parameter's ``.grad``. The gradients are the same floats as
``loss.backward()`` gives: ``tests/test_fast.py`` checks a training run against the autograd path
with ``torch.equal``.

:func:`clip_grad_norm_` is ``torch.nn.utils.clip_grad_norm_``'s computation (per-tensor norms, the
norm of their stack, the clamped coefficient) with the scaling done on flat gradient buffers where
there are some (:class:`fv_sb3.marl.fast.flat_adam.FlatAdam`).

The ops themselves are the typed functions :func:`mlp_forward`, :func:`mlp_backward` and
:func:`clip_grad_norm_flat`, which :mod:`fv_sb3.marl.fast.scripted` also compiles with TorchScript.
"""

from __future__ import annotations

import torch as th
from torch import nn


class ReluMLP:
    """A ``Sequential`` of ``Linear``/``ReLU`` pairs followed by a ``Linear`` head, run without autograd.

    It keeps views of the parameters and their gradients, which follow in-place updates (Adam's,
    ``load_state_dict``'s) but not a replaced tensor: build it again after anything replaced a
    ``.data`` or a ``.grad`` (:meth:`fv_sb3.marl.fast.flat_adam.FlatAdam.ensure` does;
    :class:`fv_sb3.marl.algorithms.FastOnPolicyMixin` builds one per rollout and per update). Building it
    gives every parameter without a ``.grad`` a zero one, which :meth:`backward` then overwrites.

    :param body: hidden layers, ``Linear, ReLU, Linear, ReLU, ...`` (may be empty)
    :param head: the output layer
    """

    def __init__(self, body: nn.Sequential, head: nn.Linear) -> None:
        linears = [m for m in body if isinstance(m, nn.Linear)] + [head]
        self.layers = [(lin.weight, lin.bias) for lin in linears]
        for w, b in self.layers:
            for p in (w, b):
                if p.grad is None:
                    p.grad = th.zeros_like(p)
        self.weights = [w for w, _ in self.layers]
        self.biases = [b for _, b in self.layers]
        # the views each call would otherwise make again: W.t() (F.linear's), the bias gradient as a row
        self.weights_t = [w.t() for w in self.weights]
        self.w_grads = [w.grad for w in self.weights]
        self.b_grad_rows = [b.grad.view(1, -1) for b in self.biases]

    @staticmethod
    def supported(body: nn.Module, head: nn.Module) -> bool:
        """Whether ``body`` + ``head`` is a ReLU MLP this class runs exactly as autograd would."""
        if not isinstance(body, nn.Sequential) or type(head) is not nn.Linear or head.bias is None:
            return False
        mods = list(body)
        if len(mods) % 2:
            return False
        for lin, act in zip(mods[::2], mods[1::2]):
            if type(lin) is not nn.Linear or lin.bias is None or type(act) is not nn.ReLU:
                return False
        params = [p for m in (*mods, head) for p in m.parameters()]
        return all(p.dtype == th.float32 and p.device.type == "cpu" and p.requires_grad for p in params)

    def parameters(self) -> list[th.Tensor]:
        return [p for wb in self.layers for p in wb]

    def forward(self, x: th.Tensor) -> tuple[th.Tensor, list[th.Tensor]]:
        """Output of the MLP and the inputs of its layers (kept for :meth:`backward`); call under ``no_grad``."""
        out = mlp_forward(x, self.biases, self.weights_t)
        return out[0], out[1:]

    @th.no_grad()
    def backward(self, grad_out: th.Tensor, inputs: list[th.Tensor]) -> None:
        """Write d loss / d parameter into each ``.grad`` from d loss / d output (overwrites, no accumulation)."""
        mlp_backward(grad_out, inputs, self.weights, self.w_grads, self.b_grad_rows)


# ---- the ops, as functions TorchScript compiles too (fv_sb3.marl.fast.scripted); typed for it ----------------


def mlp_forward(x: th.Tensor, biases: list[th.Tensor], weights_t: list[th.Tensor]) -> list[th.Tensor]:
    """``[output, input of layer 0, input of layer 1, ...]`` of a ReLU MLP: ``addmm(b, x, W.t())`` (F.linear), ``relu_``."""
    inputs = [x]
    last = len(biases) - 1
    for i in range(len(biases)):
        x = th.addmm(biases[i], x, weights_t[i])
        if i < last:
            x = x.relu_()
            inputs.append(x)
    return [x] + inputs


def mlp_backward(grad_out: th.Tensor, inputs: list[th.Tensor], weights: list[th.Tensor], w_grads: list[th.Tensor],
                 b_grad_rows: list[th.Tensor]) -> None:
    """Each layer's weight and bias gradient into ``w_grads`` / ``b_grad_rows`` (bias gradients as ``(1, n)`` views)."""
    g = grad_out
    for i in range(len(weights) - 1, -1, -1):
        x = inputs[i]
        th.mm(g.t(), x, out=w_grads[i])  # mm_mat2_backward of addmm's column-major mat2 = W.t()
        th.sum(g, [0], keepdim=True, out=b_grad_rows[i])  # the engine's sum_to(grad, bias shape)
        if i > 0:
            g = th.ops.aten.threshold_backward(th.mm(g, weights[i]), x, 0.0)  # mm_mat1_backward, then ReluBackward0


@th.no_grad()
def clip_grad_norm_(grads: list[th.Tensor], max_norm: float, flat_grads: list[th.Tensor] | None = None) -> th.Tensor:
    """``torch.nn.utils.clip_grad_norm_`` of CPU float32 gradients, the same floats.

    :param grads: the gradients, in the order of the parameters
    :param max_norm: the maximal total 2-norm
    :param flat_grads: buffers that ``grads`` are views of and that hold nothing else; scaled in
        one op each instead of one per gradient (elementwise: the same result)
    :return: the total norm before clipping
    """
    return clip_grad_norm_flat(grads, float(max_norm), flat_grads)


def clip_grad_norm_flat(grads: list[th.Tensor], max_norm: float, flat_grads: list[th.Tensor] | None) -> th.Tensor:
    """:func:`clip_grad_norm_`'s ops (typed for TorchScript)."""
    total_norm, clip_coef_clamped = clip_coefficient(grads, max_norm)
    if flat_grads is None:
        th._foreach_mul_(grads, clip_coef_clamped)
    else:
        for g in flat_grads:
            g.mul_(clip_coef_clamped)
    return total_norm


def clip_coefficient(grads: list[th.Tensor], max_norm: float) -> tuple[th.Tensor, th.Tensor]:
    """The total norm of ``grads`` and the clamped coefficient ``clip_grad_norm_`` scales them by (typed for TorchScript)."""
    norms = th._foreach_norm(grads, 2.0)
    total_norm = th.linalg.vector_norm(th.stack(norms), 2.0)
    clip_coef = (total_norm + 1e-6).reciprocal() * max_norm  # max_norm / tensor: Tensor.__rtruediv__'s ops
    return total_norm, th.clamp(clip_coef, max=1.0)


__all__ = ["ReluMLP", "clip_coefficient", "clip_grad_norm_", "clip_grad_norm_flat", "mlp_backward", "mlp_forward"]
