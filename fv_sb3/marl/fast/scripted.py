"""The fast path's loops in TorchScript: the same ops, without Python between them.

With ``manual_mlp``, ``manual_loss`` and the flat Adam, an update of the CTDE policy is a fixed
sequence of ~100 torch ops per minibatch (:func:`~fv_sb3.marl.fast.mlp_grad.mlp_forward`,
:func:`~fv_sb3.marl.fast.ppo_grad.ppo_loss_grad`, :func:`~fv_sb3.marl.fast.mlp_grad.mlp_backward`,
:func:`~fv_sb3.marl.fast.mlp_grad.clip_grad_norm_flat`, :func:`~fv_sb3.marl.fast.flat_adam.adam_foreach`), most of
them on a few hundred floats, so that the Python interpreter and torch's Python bindings take
longer than the arithmetic. :func:`ppo_epoch` runs one epoch's minibatches through those same
functions compiled by TorchScript, whose interpreter calls the same aten kernels with the same
arguments for less. Graph optimisations are turned off (``torch.jit.optimized_execution(False)``):
nothing is fused or rewritten, so every op gives the same floats as in Python, and
``tests/test_fast.py`` checks a training run against stock SB3 with ``torch.equal``.

The rollout stays in Python: its per-step torch calls are few and large, so TorchScript's interpreter
saves nothing there.
"""

from __future__ import annotations

import warnings

import torch as th

from fv_sb3.marl.fast.flat_adam import adam_foreach
from fv_sb3.marl.fast.mlp_grad import clip_grad_norm_flat, mlp_backward, mlp_forward
from fv_sb3.marl.fast.ppo_grad import loss_constants, ppo_loss_grad

STATS = ("policy_loss", "value_loss", "entropy_loss", "clip_fraction", "approx_kl", "loss")
"""The figures :func:`ppo_epoch` returns per minibatch, in order."""


def ppo_epoch(actor_ep: th.Tensor, critic_ep: th.Tensor, actions_ep: th.Tensor, adv_ep: th.Tensor,
              old_lp_ep: th.Tensor, returns_ep: th.Tensor, batch_size: int, normalize: bool, normalize_single: bool,
              actor: list[list[th.Tensor]], critic: list[list[th.Tensor]], clip: float, ent_coef: float,
              vf_coef: float, zero: th.Tensor, grads: list[th.Tensor], max_grad_norm: float, kl_limit: float,
              params: list[th.Tensor], flat_grads: list[th.Tensor], exp_avgs: list[th.Tensor],
              exp_avg_sqs: list[th.Tensor], steps: list[th.Tensor], lrs: list[float], beta1: float, beta2: float,
              eps: float) -> tuple[list[th.Tensor], bool]:
    """PPO's minibatch updates over one epoch of (permuted) rollout data; FastOnPolicyMixin.train's loop body.

    :param actor: the actor MLP as ``[biases, weights.t(), weights, weight grads, bias grads as (1, n) rows]``
    :param critic: the critic MLP, the same way
    :param normalize: normalise each minibatch's advantages
    :param normalize_single: also a minibatch of one sample (MaskablePPO does, PPO does not)
    :param grads: every parameter's gradient (views into ``flat_grads``), for the clipping's norms
    :param kl_limit: stop before the update of the first minibatch whose approx. KL exceeds it (``1.5 * target_kl``)
    :param params: ``params`` ... ``eps`` are :func:`~fv_sb3.marl.fast.flat_adam.adam_foreach`'s arguments
        (:meth:`~fv_sb3.marl.fast.flat_adam.FlatAdam.foreach_args`)
    :return: the :data:`STATS` of each minibatch (a tensor each), and False if the KL limit stopped the epoch
    """
    n = actor_ep.shape[0]
    stats: list[th.Tensor] = []
    constants = loss_constants(batch_size, ent_coef, vf_coef)
    for start in range(0, n, batch_size):
        end = min(start + batch_size, n)
        advantages = adv_ep[start:end]
        old_log_prob = old_lp_ep[start:end]
        size = end - start
        if size != batch_size:
            constants = loss_constants(size, ent_coef, vf_coef)
        if normalize and (size > 1 or normalize_single):
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        a_out = mlp_forward(actor_ep[start:end], actor[0], actor[1])
        c_out = mlp_forward(critic_ep[start:end], critic[0], critic[1])
        out = ppo_loss_grad(a_out[0], c_out[0], actions_ep[start:end], advantages, old_log_prob, returns_ep[start:end],
                            clip, ent_coef, vf_coef, constants[0], constants[1], constants[2], constants[3], zero)
        ratio, log_prob = out[4], out[5]
        clip_fraction = th.mean((th.abs(ratio - 1) > clip).float())
        log_ratio = log_prob - old_log_prob
        approx_kl = th.mean((th.exp(log_ratio) - 1) - log_ratio)
        stats.append(th.stack([out[1], out[2], out[3], clip_fraction, approx_kl, out[0]]))
        if approx_kl.item() > kl_limit:
            return stats, False
        mlp_backward(out[6], a_out[1:], actor[2], actor[3], actor[4])  # overwrites every .grad: no zero_grad
        mlp_backward(out[7], c_out[1:], critic[2], critic[3], critic[4])
        clip_grad_norm_flat(grads, max_grad_norm, flat_grads)
        adam_foreach(params, flat_grads, exp_avgs, exp_avg_sqs, steps, lrs, beta1, beta2, eps)
    return stats, True


_compiled: dict[str, object] = {}


def compiled(name: str):
    """The function ``name`` of this module (:func:`ppo_epoch`) compiled by TorchScript, once per
    process; call it under ``no_grad`` and ``optimized_execution(False)``.

    torch 2.10+ marks ``torch.jit.script`` deprecated in favour of ``torch.compile``, which would fuse
    the ops (other floats, a C++ compiler, seconds of compilation per process); the warning is
    silenced here. Where scripting fails, :class:`fv_sb3.marl.fast.FastOnPolicyMixin` runs the
    same functions in Python (as ``scripted_update = False`` does).
    """
    if name not in _compiled:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*torch.jit.script.*is deprecated", category=DeprecationWarning)
            _compiled[name] = th.jit.script(globals()[name])
    return _compiled[name]


__all__ = ["STATS", "compiled", "ppo_epoch"]
