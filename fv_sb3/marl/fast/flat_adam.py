"""Adam's update on one flat tensor per parameter group: torch's own update, bit for bit, in fewer ops.

On a CPU, ``torch.optim.Adam`` (for-loop or foreach) spends most of a small network's step in
per-tensor dispatch: about ten elementwise ops for each of the policy's dozen parameter tensors.
:class:`FlatAdam` makes each parameter group's parameters, gradients and Adam moments views into
one contiguous buffer per group and calls torch's own foreach Adam (``torch.optim.adam.adam``) on
those buffers (both groups together through :func:`adam_foreach`, the same ops with one learning
rate per buffer). Elementwise ops give the same result per element however the tensor is cut, so the
parameters after each step equal ``torch.optim.Adam``'s exactly (``tests/test_fast.py`` checks it
after a training run), in a fraction of the per-tensor dispatch.

The optimizer itself is untouched: its ``state_dict`` still holds one ``step`` / ``exp_avg`` /
``exp_avg_sq`` per parameter (views into the buffers), so saving, loading and resuming work as
before. :meth:`FlatAdam.ensure` rebuilds the views when something replaced a tensor (a
``load_state_dict``, a ``zero_grad(set_to_none=True)``, SB3's own update), and the per-parameter
``step`` counters are written back by :meth:`FlatAdam.sync_steps`.

It applies only where it is exactly torch's update: ``torch.optim.Adam`` without amsgrad, weight
decay, maximize, fused, capturable or differentiable; dense float32 CPU parameters; every parameter
of a group at the same step count; and every parameter receiving a gradient each step (a parameter
outside the loss would get a zero-gradient update where torch skips it: true of the CTDE policies).
"""

from __future__ import annotations

import torch as th
from torch.optim.adam import adam as _torch_adam


class FlatAdam:
    """Flat-buffer driver of a ``torch.optim.Adam`` (see the module docstring).

    :param optimizer: the optimizer whose update to run
    """

    def __init__(self, optimizer: th.optim.Optimizer) -> None:
        self.optimizer = optimizer
        self._groups: list[dict[str, th.Tensor]] = []

    @staticmethod
    def applicable(optimizer: th.optim.Optimizer) -> bool:
        """Whether the flat update equals ``optimizer.step()`` exactly."""
        if type(optimizer) is not th.optim.Adam:
            return False
        for g in optimizer.param_groups:
            if g.get("amsgrad") or g.get("weight_decay", 0) != 0 or g.get("maximize") or g.get("fused"):
                return False
            if g.get("capturable") or g.get("differentiable") or g.get("decoupled_weight_decay"):
                return False
            if any(isinstance(g[k], th.Tensor) for k in ("lr", "eps")) or any(isinstance(b, th.Tensor) for b in g["betas"]):
                return False
            for p in g["params"]:
                if p.dtype != th.float32 or p.device.type != "cpu" or p.is_sparse or not p.requires_grad:
                    return False
            steps = {float(optimizer.state[p]["step"]) for p in g["params"] if "step" in optimizer.state.get(p, {})}
            started = sum("step" in optimizer.state.get(p, {}) for p in g["params"])
            if len(steps) > 1 or started not in (0, len(g["params"])):
                return False
        return True

    # ---- the buffers ------------------------------------------------------------------------------

    def _intact(self) -> bool:
        if len(self._groups) != len(self.optimizer.param_groups):
            return False
        for g, fg in zip(self.optimizer.param_groups, self._groups):
            off = 0
            for p in g["params"]:
                st = self.optimizer.state.get(p, {})
                k = p.numel()
                for name, t in (("param", p), ("grad", p.grad), ("exp_avg", st.get("exp_avg")), ("exp_avg_sq", st.get("exp_avg_sq"))):
                    if t is None or t.data_ptr() != fg[name].data_ptr() + 4 * off or not t.is_contiguous():
                        return False
                off += k
            if off != fg["param"].numel():
                return False
        return True

    def ensure(self) -> None:
        """Make every parameter, gradient and moment of the optimizer a view into its group's buffers."""
        if self._intact():
            for g, fg in zip(self.optimizer.param_groups, self._groups):  # SB3's own update may have stepped
                fg["step"].copy_(self.optimizer.state[g["params"][0]]["step"])
            return
        opt = self.optimizer
        self._groups = []
        for g in opt.param_groups:
            params = g["params"]
            n = sum(p.numel() for p in params)
            fg = {name: th.zeros(n, dtype=th.float32) for name in ("param", "grad", "exp_avg", "exp_avg_sq")}
            step = None
            off = 0
            for p in params:
                k = p.numel()
                st = opt.state[p]
                views = {name: fg[name][off : off + k].view_as(p) for name in fg}
                views["param"].copy_(p.detach())
                if p.grad is not None:
                    views["grad"].copy_(p.grad)
                for name in ("exp_avg", "exp_avg_sq"):
                    if name in st:
                        views[name].copy_(st[name])
                    st[name] = views[name]
                if "step" not in st:
                    st["step"] = th.tensor(0.0, dtype=th.float32)
                step = st["step"]
                p.data = views["param"]
                p.grad = views["grad"]
                off += k
            fg["step"] = step.clone() if step is not None else th.tensor(0.0, dtype=th.float32)
            self._groups.append(fg)

    def flat_grads(self) -> list[th.Tensor]:
        """The gradient buffer of each group (every parameter's ``.grad`` is a view into one of them)."""
        return [fg["grad"] for fg in self._groups]

    def zero_grad(self) -> None:
        """``optimizer.zero_grad()`` without freeing the gradient views."""
        for fg in self._groups:
            fg["grad"].zero_()

    def step(self) -> None:
        """``optimizer.step()``: torch's foreach Adam on the groups' flat buffers.

        Groups that share ``betas`` and ``eps`` (the actor's and the critic's) go through one sequence
        of foreach ops, the ops of ``torch.optim.adam._multi_tensor_adam`` with each group's own
        learning rate and bias correction in the scalar lists; otherwise each group calls torch's
        ``adam`` on its own. Each op is elementwise, so both give every element the same floats.
        """
        groups = self.optimizer.param_groups
        if self.together():
            return self._step_together(groups)
        for g, fg in zip(groups, self._groups):
            beta1, beta2 = g["betas"]
            _torch_adam(
                [fg["param"]], [fg["grad"]], [fg["exp_avg"]], [fg["exp_avg_sq"]], [], [fg["step"]],
                foreach=True, capturable=False, differentiable=False, fused=None, grad_scale=None, found_inf=None,
                has_complex=False, amsgrad=False, beta1=beta1, beta2=beta2, lr=g["lr"], weight_decay=0.0,
                eps=g["eps"], maximize=False,
            )

    def _step_together(self, groups: list[dict]) -> None:
        adam_foreach(*self.foreach_args())

    def foreach_args(self) -> tuple:
        """The arguments of :func:`adam_foreach` for both groups' buffers (with :meth:`together`)."""
        fgs, groups = self._groups, self.optimizer.param_groups
        return (
            [fg["param"] for fg in fgs], [fg["grad"] for fg in fgs], [fg["exp_avg"] for fg in fgs],
            [fg["exp_avg_sq"] for fg in fgs], [fg["step"] for fg in fgs], [float(g["lr"]) for g in groups],
            *(float(b) for b in groups[0]["betas"]), float(groups[0]["eps"]),
        )

    def together(self) -> bool:
        """Whether :meth:`step` runs :func:`adam_foreach` (the groups share betas and eps)."""
        return len({(tuple(g["betas"]), g["eps"]) for g in self.optimizer.param_groups}) == 1

    def sync_steps(self) -> None:
        """Write each group's step count back to every parameter's ``state["step"]`` (for saving, SB3's update)."""
        for g, fg in zip(self.optimizer.param_groups, self._groups):
            for p in g["params"]:
                self.optimizer.state[p]["step"].copy_(fg["step"])


def adam_foreach(params: list[th.Tensor], grads: list[th.Tensor], exp_avgs: list[th.Tensor],
                 exp_avg_sqs: list[th.Tensor], steps: list[th.Tensor], lrs: list[float], beta1: float, beta2: float,
                 eps: float) -> None:
    """``torch.optim.adam._multi_tensor_adam`` (capturable=False, on CPU) line by line, one learning rate per tensor.

    Typed for TorchScript (:mod:`fv_sb3.marl.fast.scripted`); Python floats and TorchScript's are both doubles
    with the C library's ``pow``, so the scalars come out the same.
    """
    th._foreach_add_(steps, th.tensor(1.0, device="cpu"), alpha=1.0)
    th._foreach_lerp_(exp_avgs, grads, 1 - beta1)
    th._foreach_mul_(exp_avg_sqs, beta2)
    th._foreach_addcmul_(exp_avg_sqs, grads, grads, 1 - beta2)
    bias_correction1 = [1 - beta1 ** step.item() for step in steps]
    bias_correction2 = [1 - beta2 ** step.item() for step in steps]
    step_size = [(lr / bc) * -1 for lr, bc in zip(lrs, bias_correction1)]
    bias_correction2_sqrt = [bc**0.5 for bc in bias_correction2]
    exp_avg_sq_sqrt = th._foreach_sqrt(exp_avg_sqs)
    # the scalar-list foreach ops, per tensor: on a CPU they are these loops (TorchScript has no Scalar[] of floats)
    for i in range(len(exp_avg_sq_sqrt)):
        exp_avg_sq_sqrt[i].div_(bias_correction2_sqrt[i])
    th._foreach_add_(exp_avg_sq_sqrt, eps)
    for i in range(len(params)):
        params[i].addcdiv_(exp_avgs[i], exp_avg_sq_sqrt[i], value=step_size[i])


__all__ = ["FlatAdam", "adam_foreach"]
