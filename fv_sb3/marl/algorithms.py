"""PPO, MaskablePPO and RecurrentPPO with what the CTDE policies need from the algorithm, and nothing else.

SB3 sets every optimizer parameter group to the schedule's learning rate at each ``train()``, which
silently merges the actor's and the critic's rates. :class:`GroupLRMixin` re-applies each group's
``lr_scale`` right after, so the actor trains at ``schedule(progress)`` and the critic at
``schedule(progress) * critic_lr_scale`` through any schedule and after save/load (the scale is stored
in the optimizer's state). It also normalises the value targets when the policy asks for it
(``normalize_value=True``) and logs both rates (``train/learning_rate_actor``,
``train/learning_rate_critic``).

Everything else is SB3's: the same losses, minibatching, schedules, rollouts and process settings.
The speed-ups are a separate layer, :mod:`fv_sb3.marl.fast`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from sb3_contrib import MaskablePPO, RecurrentPPO
from stable_baselines3 import PPO

if TYPE_CHECKING:  # the type checker reads the mixin as the SB3 algorithm it extends
    from stable_baselines3 import PPO as _AlgoBase
else:
    _AlgoBase = object


class GroupLRMixin(_AlgoBase):
    """Per-parameter-group learning-rate scales and value-target normalisation for on-policy SB3."""

    def _update_learning_rate(self, optimizers) -> None:
        super()._update_learning_rate(optimizers)
        if not isinstance(optimizers, list):
            optimizers = [optimizers]
        base = self.lr_schedule(self._current_progress_remaining)
        for opt in optimizers:
            for group in opt.param_groups:
                group["lr"] = base * group.get("lr_scale", 1.0)
                if "name" in group:
                    self.logger.record(f"train/learning_rate_{group['name']}", group["lr"])

    def _normalize_value_targets(self) -> None:
        """With the policy's ``normalize_value``: update the running statistics of the returns, and put the
        rollout's returns and values in normalised units (what the value head predicts)."""
        policy = self.policy
        if getattr(policy, "normalize_value", False):
            buf = self.rollout_buffer
            policy.update_value_norm(buf.returns)
            buf.returns = policy.normalize_returns(buf.returns)
            buf.values = policy.normalize_returns(buf.values)

    def train(self) -> None:
        self._normalize_value_targets()
        super().train()


class CTDEPPO(GroupLRMixin, PPO):
    """SB3 PPO with per-group learning rates (use with :class:`fv_sb3.marl.policies.CTDEActorCriticPolicy`)."""


class CTDEMaskablePPO(GroupLRMixin, MaskablePPO):
    """sb3-contrib MaskablePPO with per-group learning rates (:class:`fv_sb3.marl.policies.CTDEMaskablePolicy`)."""


class CTDERecurrentPPO(GroupLRMixin, RecurrentPPO):
    """sb3-contrib RecurrentPPO with per-group learning rates (:class:`fv_sb3.marl.policies.CTDERecurrentPolicy`)."""


def current_learning_rates(model) -> dict[str, float]:
    """Learning rate of each named parameter group of ``model``'s optimizer (``actor``, ``critic``)."""
    return {g.get("name", str(i)): float(g["lr"]) for i, g in enumerate(model.policy.optimizer.param_groups)}


__all__ = ["CTDEMaskablePPO", "CTDEPPO", "CTDERecurrentPPO", "GroupLRMixin", "current_learning_rates"]
