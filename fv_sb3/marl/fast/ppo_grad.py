"""PPO's clipped loss for a categorical policy and its gradient by hand: autograd's ops, in autograd's order.

SB3's PPO loss (``PPO.train``) on a minibatch is::

    logits = raw - raw.logsumexp(-1, keepdim=True)            # Categorical(logits=raw)
    log_prob, entropy = logits[action], -(clamp(logits, min) * softmax(logits)).sum(-1)
    ratio = exp(log_prob - old_log_prob)
    policy_loss = -min(adv * ratio, adv * clamp(ratio, 1 - clip, 1 + clip)).mean()
    loss = policy_loss + ent_coef * -entropy.mean() + vf_coef * mse_loss(returns, values)

:func:`ppo_loss_grad` computes it without recording an autograd graph and returns d loss / d raw logits
and d loss / d values, computed with the backward formulas of torch's ``derivatives.yaml`` and
``FunctionsManual.cpp`` (``minimum``, ``clamp``, ``exp``, ``gather``, ``softmax``, ``logsumexp``,
``mse_loss``, ``mean``), and summing the three gradients that reach the normalised logits in the
order the autograd engine sums them. The gradients are the same floats as
``torch.autograd.grad(loss, (raw, values))``: ``tests/test_fast.py`` checks it on many minibatches,
and a whole training run against stock SB3. It saves autograd's graph bookkeeping, about a third of
the loss's cost on small minibatches (``python benchmarks/train_ab.py manual_loss``). :class:`PPOLossGrad` is its Python front end;
:mod:`fv_sb3.marl.fast.scripted` runs the
same function in TorchScript.
"""

from __future__ import annotations

import torch as th
from torch.nn import functional as F

FINFO_MIN = th.finfo(th.float32).min


class PPOLossGrad:
    """The loss and its gradients for fixed coefficients; constants of the backward are cached per batch size.

    :param clip_range: PPO's ratio clipping
    :param ent_coef: entropy coefficient
    :param vf_coef: value-loss coefficient
    """

    def __init__(self, clip_range: float, ent_coef: float, vf_coef: float) -> None:
        self.clip_range, self.ent_coef, self.vf_coef = clip_range, ent_coef, vf_coef
        self._const: dict[int, tuple[th.Tensor, ...]] = {}
        self._zero = th.scalar_tensor(0.0)

    def _constants(self, n: int) -> tuple[th.Tensor, ...]:
        """The gradients that reach the per-sample terms: they depend on the batch size only."""
        if n not in self._const:
            self._const[n] = tuple(loss_constants(n, self.ent_coef, self.vf_coef))
        return self._const[n]

    def __call__(
        self,
        raw_logits: th.Tensor,
        values: th.Tensor,
        actions: th.Tensor,
        advantages: th.Tensor,
        old_log_prob: th.Tensor,
        returns: th.Tensor,
    ) -> dict[str, th.Tensor]:
        """Loss terms, ``ratio``, ``log_prob`` and ``grad_logits`` / ``grad_values`` (shapes of the inputs).

        :param raw_logits: the action head's output, ``(n, n_actions)``
        :param values: the value head's output, ``(n, 1)``
        :param actions: the actions taken, ``(n,)`` int64
        :param advantages: the (already normalised) advantages, ``(n,)``
        :param old_log_prob: log-probabilities at collection, ``(n,)``
        :param returns: the value targets, ``(n,)``
        """
        with th.no_grad():
            return self._run(raw_logits, values, actions, advantages, old_log_prob, returns)

    def _run(self, raw, values2d, actions, advantages, old_log_prob, returns) -> dict[str, th.Tensor]:
        g_min, g_half, g_terms, g_value_loss = self._constants(raw.shape[0])
        out = ppo_loss_grad(raw, values2d, actions, advantages, old_log_prob, returns, self.clip_range, self.ent_coef,
                            self.vf_coef, g_min, g_half, g_terms, g_value_loss, self._zero)
        return dict(zip(OUTPUTS, out))


def loss_constants(n: int, ent_coef: float, vf_coef: float) -> list[th.Tensor]:
    """``[g_min, g_min / 2, g_terms, g_value_loss]``: what autograd's backward passes to the per-sample terms."""
    one = th.ones(())  # autograd.grad's default grad_outputs, ones_like(loss)
    # loss = (policy_loss + ent_coef * entropy_loss) + vf_coef * value_loss: AddBackward0 passes grad on
    g_min = (-one).expand(n) / n  # NegBackward0, MeanBackward0 of -min(...).mean()
    g_entropy = -((-(one * ent_coef)).expand(n) / n)  # MulBackward0, NegBackward0, MeanBackward0, NegBackward0
    g_terms = g_entropy.unsqueeze(-1)  # SumBackward1 of (...).sum(-1): unsqueeze, then expand per call
    g_value_loss = one * vf_coef  # MulBackward0
    return [g_min, g_min / 2, g_terms, g_value_loss]


OUTPUTS = ("loss", "policy_loss", "value_loss", "entropy_loss", "ratio", "log_prob", "grad_logits", "grad_values")
"""What :func:`ppo_loss_grad` returns, in order."""


def ppo_loss_grad(raw: th.Tensor, values2d: th.Tensor, actions: th.Tensor, advantages: th.Tensor,
                  old_log_prob: th.Tensor, returns: th.Tensor, clip: float, ent_coef: float, vf_coef: float,
                  g_min: th.Tensor, g_half: th.Tensor, g_terms: th.Tensor, g_value_loss: th.Tensor,
                  zero: th.Tensor) -> list[th.Tensor]:
    """The loss terms and gradients of :class:`PPOLossGrad` (:data:`OUTPUTS`); typed for TorchScript.

    ``g_min`` ... ``g_value_loss`` are :meth:`PPOLossGrad._constants` of the batch size, ``zero`` a 0-d zero.
    """
    finfo_min = -3.4028234663852886e38  # = FINFO_MIN (TorchScript takes no float globals)
    mse_mean = 1  # torch's Reduction::Mean
    # ---- forward: the ops of FastOnPolicyMixin.train (= SB3's), without a graph ----------------
    lse = raw.logsumexp(-1, keepdim=True)
    logits = raw - lse
    index = actions.unsqueeze(-1)
    log_prob = logits.gather(-1, index).squeeze(-1)
    values = values2d.flatten()
    probs = th.softmax(logits, -1)
    clamped = th.clamp(logits, min=finfo_min)
    entropy = -(clamped * probs).sum(-1)
    ratio = th.exp(log_prob - old_log_prob)
    policy_loss_1 = advantages * ratio
    policy_loss_2 = advantages * th.clamp(ratio, 1 - clip, 1 + clip)
    policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()
    value_loss = F.mse_loss(returns, values)
    entropy_loss = -th.mean(entropy)
    loss = policy_loss + ent_coef * entropy_loss + vf_coef * value_loss

    # ---- backward ------------------------------------------------------------------------------
    # MinimumBackward0
    tie = policy_loss_1 == policy_loss_2
    g_pl1 = th.where(tie, g_half, g_min).masked_fill_(policy_loss_1 > policy_loss_2, 0)
    g_pl2 = th.where(tie, g_half, g_min).masked_fill_(policy_loss_1 < policy_loss_2, 0)
    # MulBackward0 (advantages * ...), ClampBackward1 of clamp(ratio, lo, hi); ratio's two grads summed
    g_ratio_1 = g_pl1 * advantages
    inside = (ratio >= 1 - clip).logical_and_(ratio <= 1 + clip)
    g_ratio_2 = th.where(inside, g_pl2 * advantages, zero)
    g_log_prob = (g_ratio_1 + g_ratio_2) * ratio  # ExpBackward0 (grad * result), SubBackward0
    # SqueezeBackward1, GatherBackward0
    g_gather = g_log_prob.new_zeros(logits.shape).scatter_add_(-1, index, g_log_prob.unsqueeze(-1))
    # entropy: SumBackward1 (expand), MulBackward0, ClampBackward1 (min only), SoftmaxBackward0
    g_sum = g_terms.expand(logits.shape)
    g_clamp = th.where(logits >= finfo_min, g_sum * probs, zero)
    g_softmax = th._softmax_backward_data(g_sum * clamped, probs, -1, th.float32)
    g_logits = (g_clamp + g_softmax) + g_gather  # the engine's order of the three contributions
    # SubBackward0 (raw - lse): grad to raw, -grad summed to lse's shape; LogsumexpBackward0
    g_lse = (-g_logits).sum(-1, keepdim=True)
    grad_logits = g_logits + g_lse * (raw - lse).exp()
    # MulBackward0, MseLossBackward0 (w.r.t. its target: the values), ViewBackward0
    grad_values = th.ops.aten.mse_loss_backward(g_value_loss, values, returns, mse_mean).view_as(values2d)
    return [loss, policy_loss, value_loss, entropy_loss, ratio, log_prob, grad_logits, grad_values]


__all__ = ["OUTPUTS", "PPOLossGrad", "loss_constants", "ppo_loss_grad"]
