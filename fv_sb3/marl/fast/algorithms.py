"""The fast path: SB3's PPO and sb3-contrib's MaskablePPO rollouts and updates, the same floats, less overhead.

:class:`FastCTDEPPO` and :class:`FastCTDEMaskablePPO` are :class:`fv_sb3.marl.algorithms.CTDEPPO` and
:class:`~fv_sb3.marl.algorithms.CTDEMaskablePPO` with :class:`FastOnPolicyMixin`'s ``collect_rollouts``,
``train`` and ``learn``. Training with ``TrainConfig(fast=False)`` (``--no-fast``) uses the plain
classes, i.e. SB3's own loops, which is where to change a loss.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.maskable.buffers import MaskableRolloutBuffer
from sb3_contrib.common.maskable.utils import get_action_masks
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.utils import explained_variance
from torch.nn import functional as F

from fv_sb3.marl.algorithms import CTDEPPO, CTDEMaskablePPO, CTDERecurrentPPO
from fv_sb3.marl.fast.flat_adam import FlatAdam
from fv_sb3.marl.fast.mlp_grad import ReluMLP, clip_grad_norm_
from fv_sb3.marl.fast.ppo_grad import FINFO_MIN, PPOLossGrad
from fv_sb3.marl.fast.scripted import compiled
from fv_sb3.marl.policies import CTDEActorCriticPolicy, CTDEMaskablePolicy
from fv_sb3.runtime import flush_denormal

_HUGE_NEG = -1e8


def _categorical(raw_logits: th.Tensor, masks: th.Tensor | None = None) -> th.Tensor:
    """Normalised logits exactly as torch's ``Categorical(logits=...)`` (and sb3-contrib's masking) build them."""
    logits = raw_logits - raw_logits.logsumexp(-1, keepdim=True)
    if masks is not None:
        # MaskableCategorical: Categorical(logits) then where(mask, normalised, -1e8), normalised again
        logits = th.where(masks, logits, th.tensor(_HUGE_NEG, dtype=logits.dtype))
        logits = logits - logits.logsumexp(-1, keepdim=True)
    return logits


def _entropy(logits: th.Tensor, probs: th.Tensor, masks: th.Tensor | None) -> th.Tensor:
    if masks is None:  # torch Categorical.entropy
        return -(th.clamp(logits, min=FINFO_MIN) * probs).sum(-1)
    return -th.where(masks, logits * probs, th.tensor(0.0)).sum(-1)  # MaskableCategorical.entropy


@dataclass
class _RolloutTensors:
    """One update's rollout as flat tensors (the actor's and the critic's inputs already sliced)."""

    n: int
    actor: th.Tensor
    critic: th.Tensor
    actions: th.Tensor
    advantages: th.Tensor
    old_log_prob: th.Tensor
    old_values: th.Tensor
    returns: th.Tensor
    masks: th.Tensor | None

    def permuted(self, perm: th.Tensor) -> _RolloutTensors:
        """The rows in the order ``perm`` (``index_select``: the same gather as ``x[perm]``, faster on rows)."""
        cols = (self.actor, self.critic, self.actions, self.advantages, self.old_log_prob, self.old_values, self.returns)
        picked = [th.index_select(x, 0, perm) for x in cols]
        masks = None if self.masks is None else th.index_select(self.masks, 0, perm)
        actor, critic, actions, advantages, old_log_prob, old_values, returns = picked
        return _RolloutTensors(self.n, actor, critic, actions, advantages, old_log_prob, old_values, returns, masks)


@dataclass
class _UpdateStats:
    """The per-minibatch figures SB3's ``train`` logs (tensors, converted once at the end)."""

    policy_loss: list[th.Tensor] = field(default_factory=list)
    value_loss: list[th.Tensor] = field(default_factory=list)
    entropy_loss: list[th.Tensor] = field(default_factory=list)
    clip_fraction: list[th.Tensor] = field(default_factory=list)
    approx_kl: list[th.Tensor] = field(default_factory=list)
    """the last epoch's"""
    loss: th.Tensor | None = None
    """the last minibatch's"""


if TYPE_CHECKING:  # the type checker reads the mixin as the SB3 algorithm it extends
    from stable_baselines3 import PPO as _AlgoBase
else:
    _AlgoBase = object


class FastOnPolicyMixin(_AlgoBase):
    """``collect_rollouts`` and ``train`` of SB3's PPO (and sb3-contrib's MaskablePPO), same math, lighter.

    What is learned does not change: the same losses in the same order, the same minibatches (one
    ``np.random.permutation`` per epoch, as ``RolloutBuffer.get``), the same action sampling (one
    ``torch.multinomial`` on the same probabilities per step, as ``Categorical.sample``), the same
    timeout bootstrapping, callbacks called at every step with the same locals (but ``values``,
    None at each step where ``defer_values`` computes them after the rollout's last step). What is saved:
    building torch distributions (two normalisations per Categorical, validation), per-minibatch
    index copies in numpy and numpy->torch conversions (the rollout is converted once per update),
    the critic's input concatenation per minibatch (done once per update), per-minibatch ``.item()``
    logging (accumulated and converted once), autograd graphs for logging-only values. With
    ``manual_mlp`` (default) the actor's and critic's ReLU MLPs run without ``nn.Module`` calls or
    autograd (:mod:`fv_sb3.marl.fast.mlp_grad`), and with ``manual_loss`` (default) so does the gradient of PPO's
    loss where it is the plain one (no action masks, no value clipping: :mod:`fv_sb3.marl.fast.ppo_grad`); both
    call the ops autograd would, so the gradients are the same floats. With those two and the flat
    Adam, ``scripted_update`` (default) runs each epoch's minibatches in TorchScript
    (:mod:`fv_sb3.marl.fast.scripted`): the same functions, without the Python interpreter between the ops.

    ``learn`` also flushes denormal floats to zero while it runs (``flush_denormal``), restoring the
    previous mode after: late in a run many of Adam's second moments decay into denormals, on which
    every op costs 20-50x. That is the one piece not exact by construction: it changes an update by far
    less than one float32 step of any parameter it touches, and the default ablation's tables and
    learning curves come out byte for byte the same.

    The attribute ``fast = False`` makes an instance run its base class's own methods. The fast path is
    used only where it is exactly SB3's math: a CTDE policy with the flatten features extractor, a
    Discrete action space, SB3's rollout buffer class, no gSDE; anything else falls back.
    """

    fast: bool = True
    flat_adam: bool = True
    """run Adam on one flat buffer per parameter group (:class:`fv_sb3.marl.fast.flat_adam.FlatAdam`, same result)"""
    manual_mlp: bool = True
    """run the actor's and critic's ReLU MLPs without nn.Module calls or autograd (:class:`fv_sb3.marl.fast.mlp_grad.ReluMLP`,
    the same outputs and gradients)"""
    defer_values: bool = True
    """with ``manual_mlp``, compute the rollout's values after its last step (the same calls, the same floats)"""
    manual_loss: bool = True
    """with ``manual_mlp``, also PPO's loss gradient by hand (:class:`fv_sb3.marl.fast.ppo_grad.PPOLossGrad`, the same floats)"""
    scripted_update: bool = True
    """with ``manual_loss`` and ``flat_adam``, run each epoch's minibatches in TorchScript (:mod:`fv_sb3.marl.fast.scripted`,
    the same ops, the same floats)"""
    flush_denormal: bool = True
    """flush denormal floats to zero during ``learn`` (:func:`fv_sb3.runtime.flush_denormal`; restored after)"""

    _last_obs: Any  # SB3's, declared for the type checker
    _last_episode_starts: Any

    def learn(self, *args, **kwargs):
        with flush_denormal(self.fast and self.flush_denormal):
            return super().learn(*args, **kwargs)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_flat_adam_driver", "_rollout_mlps"]

    def _flat_adam(self, optimizer) -> FlatAdam | None:
        """The flat-buffer Adam driver of ``optimizer``, or None where it would not be torch's update exactly."""
        if not self.flat_adam or not FlatAdam.applicable(optimizer):
            return None
        driver = self.__dict__.get("_flat_adam_driver")
        if driver is None or driver.optimizer is not optimizer:
            driver = self._flat_adam_driver = FlatAdam(optimizer)
        driver.ensure()
        return driver

    def _manual_mlps(self, params: list[th.Tensor]) -> tuple[ReluMLP, ReluMLP] | None:
        """The actor's and the critic's :class:`ReluMLP`, or None where autograd must run them."""
        p = self.policy
        mlp = p.mlp_extractor
        branches = ((mlp.policy_net, p.action_net), (mlp.value_net, p.value_net))
        if not self.manual_mlp or not all(ReluMLP.supported(body, head) for body, head in branches):
            return None
        actor, critic = (ReluMLP(body, head) for body, head in branches)
        covered = {id(t) for t in actor.parameters() + critic.parameters()}
        if covered != {id(t) for t in params} or len(covered) != len(params):
            return None  # a parameter outside the two MLPs: autograd's backward reaches it, ours would not
        return actor, critic

    # ---- when the fast path applies --------------------------------------------------------------

    def _fast_applicable(self) -> bool:
        p = getattr(self, "policy", None)
        if not getattr(self, "fast", False) or not isinstance(p, (CTDEActorCriticPolicy, CTDEMaskablePolicy)):
            return False
        buf_ok = type(self.rollout_buffer) is (self._fast_buffer_class() or RolloutBuffer)
        return (
            buf_ok
            and isinstance(self.action_space, spaces.Discrete)
            and not getattr(self, "use_sde", False)
            and p.share_features_extractor
            and type(p.features_extractor) is FlattenExtractor
            and not p.mlp_extractor.sliced_inputs
            and len(self.observation_space.shape) == 1
        )

    def _fast_buffer_class(self):
        return None

    # ---- policy pieces ---------------------------------------------------------------------------

    def _branches(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Actor and critic inputs of a batch of CTDE observations (the MlpExtractor's own slicing)."""
        mlp = self.policy.mlp_extractor
        return mlp.actor_slice(obs), mlp.critic_slice(obs)

    def _values(self, critic_in: th.Tensor) -> th.Tensor:
        p = self.policy
        return p.value_net(p.mlp_extractor.value_net(critic_in))

    def _act(self, obs: th.Tensor, masks: th.Tensor | None, values: bool = True) -> tuple[th.Tensor, th.Tensor | None, th.Tensor]:
        """What ``policy.forward(obs)`` returns (actions, de-normalised values, log-probs), same sampling.

        :param values: compute the values (else None: the rollout computes them after the last step)
        """
        p = self.policy
        mlps = self.__dict__.get("_rollout_mlps")
        if mlps is None:
            a_in, c_in = self._branches(obs)
            v = p._denorm(p.value_net(p.mlp_extractor.value_net(c_in)))
            raw_logits = p.action_net(p.mlp_extractor.policy_net(a_in))
        else:  # the same addmm and relu calls as the modules make, without their Python layers
            raw_logits = mlps[0].forward(p.mlp_extractor.actor_slice.forward(obs))[0]  # no module call
            v = self._rollout_values(obs) if values else None
        logits = _categorical(raw_logits, masks)
        probs = th.softmax(logits, -1)
        if probs.dim() == 2:  # one sample per row, as Categorical.sample: the same draws, fewer view ops
            picked = th.multinomial(probs, 1, True)
            return picked.view(-1), v, logits.gather(-1, picked).view(-1)
        actions = th.multinomial(probs.reshape(-1, probs.shape[-1]), 1, True).T.reshape(probs.shape[:-1])
        log_prob = logits.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        return actions, v, log_prob

    def _rollout_values(self, obs: th.Tensor) -> th.Tensor:
        """De-normalised values of one step's observations through the manual critic MLP."""
        p = self.policy
        mlps = self._rollout_mlps
        assert mlps is not None, "the manual critic runs only where _manual_mlps built it"
        return p._denorm(mlps[1].forward(p.mlp_extractor.critic_slice.forward(obs))[0])

    # ---- rollouts ----------------------------------------------------------------------------------

    def _rollout_masks(self, env) -> np.ndarray | None:
        return None

    def _fast_rollout_args_ok(self, args: tuple, kwargs: dict) -> bool:
        return not args and not kwargs

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps: int, *args, **kwargs) -> bool:
        if not self._fast_rollout_args_ok(args, kwargs) or not self._fast_applicable():
            return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps, *args, **kwargs)
        assert self._last_obs is not None, "No previous observation was provided"
        policy = self.policy
        policy.set_training_mode(False)
        self._rollout_mlps = self._manual_mlps(list(policy.parameters()))
        # with the manual MLPs, the values of a step are computed after the rollout, step by step with
        # the same calls (nothing changes the critic meanwhile): a run of critic passes is cheaper
        # than one pass between two simulator steps (instruction and data caches stay warm)
        defer_values = self._rollout_mlps is not None and self.defer_values
        n_steps = 0
        rollout_buffer.reset()
        callback.on_rollout_start()
        buf = rollout_buffer
        n_envs = env.num_envs
        gamma = self.gamma
        while n_steps < n_rollout_steps:
            action_masks = self._rollout_masks(env)
            with th.no_grad():
                obs_tensor = th.as_tensor(self._last_obs)
                m = None if action_masks is None else th.as_tensor(action_masks, dtype=th.bool).reshape(n_envs, -1)
                actions_t, values, log_probs = self._act(obs_tensor, m, values=not defer_values)
            actions = actions_t.numpy()
            clipped_actions = actions
            new_obs, rewards, dones, infos = env.step(clipped_actions)
            self.num_timesteps += n_envs
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
            n_steps += 1
            actions = actions.reshape(-1, 1)
            if dones.any():
                # timeout bootstrapping, as SB3's collect_rollouts; one critic pass per slot as SB3 (a batched pass
                # rounds differently, and this runs only at the time limit)
                for i in np.flatnonzero(dones):
                    info = infos[i]
                    if info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False):
                        term = th.as_tensor(np.asarray(info["terminal_observation"], dtype=np.float32)).reshape(1, -1)
                        with th.no_grad():
                            terminal_value = policy._denorm(self._values(self._branches(term)[1]))[0]
                        rewards[i] += gamma * terminal_value
            pos = buf.pos
            buf.observations[pos] = self._last_obs
            buf.actions[pos] = actions
            buf.rewards[pos] = rewards
            buf.episode_starts[pos] = self._last_episode_starts
            if values is not None:  # else computed after the rollout's last step
                buf.values[pos] = values.numpy().reshape(-1)
            buf.log_probs[pos] = log_probs.numpy()
            if action_masks is not None:
                buf.action_masks[pos] = action_masks.reshape((n_envs, buf.mask_dims))
            buf.pos += 1
            if buf.pos == buf.buffer_size:
                buf.full = True
            self._last_obs = new_obs
            self._last_episode_starts = dones
        with th.no_grad():
            if defer_values:
                observations = th.as_tensor(buf.observations)
                for pos in range(n_steps):
                    buf.values[pos] = self._rollout_values(observations[pos]).numpy().reshape(-1)
            values = policy._denorm(self._values(self._branches(th.as_tensor(new_obs))[1]))
        rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    # ---- update ------------------------------------------------------------------------------------

    def _normalize_single_minibatch(self) -> bool:
        return True  # PPO skips advantage normalisation for minibatches of one; MaskablePPO does not

    def _autograd_loss(self, raw_logits, raw_values, masks, actions, advantages, old_log_prob, old_values, returns,
                       clip_range: float, clip_range_vf: float | None) -> dict[str, th.Tensor]:
        """SB3's PPO loss (and MaskablePPO's) with autograd, from the action and value heads' outputs."""
        logits = _categorical(raw_logits, masks)
        log_prob = logits.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        values = raw_values.flatten()
        entropy = _entropy(logits, th.softmax(logits, -1), masks)
        ratio = th.exp(log_prob - old_log_prob)
        policy_loss_1 = advantages * ratio
        policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
        policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()
        if clip_range_vf is None:
            values_pred = values
        else:
            values_pred = old_values + th.clamp(values - old_values, -clip_range_vf, clip_range_vf)
        value_loss = F.mse_loss(returns, values_pred)
        entropy_loss = -th.mean(entropy)
        loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
        return dict(loss=loss, policy_loss=policy_loss, value_loss=value_loss, entropy_loss=entropy_loss, ratio=ratio,
                    log_prob=log_prob)

    def train(self) -> None:
        if not self._fast_applicable():
            return super().train()
        self._normalize_value_targets()
        policy = self.policy
        policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)
        progress = self._current_progress_remaining
        clip_range = self.clip_range(progress)
        clip_range_vf = self.clip_range_vf(progress) if self.clip_range_vf is not None else None
        data = self._rollout_tensors()
        params = list(policy.parameters())
        flat = self._flat_adam(policy.optimizer)
        manual = self._manual_mlps(params)
        head = None  # the loss's gradient by hand where it is PPO's plain loss: no action masks, no value clipping
        if manual is not None and data.masks is None and clip_range_vf is None and self.manual_loss:
            head = PPOLossGrad(clip_range, self.ent_coef, self.vf_coef)
        epoch_fn = self._scripted_epoch() if head is not None and flat is not None and flat.together() else None
        if epoch_fn is not None:
            assert manual is not None and head is not None and flat is not None
            stats = self._scripted_epochs(epoch_fn, data, manual, head, flat, clip_range)
        else:
            stats = self._python_epochs(data, params, flat, manual, head, clip_range, clip_range_vf)
        if flat is not None:
            flat.sync_steps()
        self._log_update(stats, clip_range, clip_range_vf)

    # the update's pieces ------------------------------------------------------------------------------

    def _rollout_tensors(self) -> _RolloutTensors:
        """The rollout as flat tensors, converted once per update (what ``RolloutBuffer.get`` does once per
        rollout; the buffer is left in the same state)."""
        buf = self.rollout_buffer
        names = ["observations", "actions", "values", "log_probs", "advantages", "returns"]
        if hasattr(buf, "action_masks"):
            names.append("action_masks")
        if not buf.generator_ready:
            for name in names:
                buf.__dict__[name] = buf.swap_and_flatten(buf.__dict__[name])
            buf.generator_ready = True
        n = buf.buffer_size * buf.n_envs
        actor, critic = (t.contiguous() for t in self._branches(th.as_tensor(buf.observations)))
        masks = th.as_tensor(buf.action_masks.reshape(n, -1), dtype=th.bool) if "action_masks" in names else None
        return _RolloutTensors(
            n=n, actor=actor, critic=critic, actions=th.as_tensor(buf.actions).long().flatten(),
            advantages=th.as_tensor(buf.advantages).flatten(), old_log_prob=th.as_tensor(buf.log_probs).flatten(),
            old_values=th.as_tensor(buf.values).flatten(), returns=th.as_tensor(buf.returns).flatten(), masks=masks,
        )

    def _scripted_epoch(self):
        """:func:`fv_sb3.marl.fast.scripted.ppo_epoch` compiled, or None (``scripted_update`` off, or no TorchScript)."""
        if not self.scripted_update:
            return None
        try:
            fn = compiled("ppo_epoch")
            th.jit.optimized_execution  # noqa: B018 - a torch without it cannot run the epoch as tested
        except (RuntimeError, AttributeError) as exc:  # a torch without TorchScript: the same loop in Python
            warnings.warn(f"scripted_update off: TorchScript failed ({exc})", RuntimeWarning, stacklevel=3)
            self.scripted_update = False
            return None
        return fn

    def _scripted_epochs(self, epoch_fn, data: _RolloutTensors, manual: tuple[ReluMLP, ReluMLP], head: PPOLossGrad,
                         flat: FlatAdam, clip_range: float) -> _UpdateStats:
        """Every epoch's minibatches in TorchScript: the loop of :meth:`_python_epochs` with every piece manual."""
        grads = [p.grad for p in self.policy.parameters()]
        mlp_lists = [[m.biases, m.weights_t, m.weights, m.w_grads, m.b_grad_rows] for m in manual]
        kl_limit = float("inf") if self.target_kl is None else 1.5 * self.target_kl
        adam_args = flat.foreach_args()
        rows: list[th.Tensor] = []
        approx_kl: list[th.Tensor] = []
        for epoch in range(self.n_epochs):
            ep = data.permuted(th.as_tensor(np.random.permutation(data.n)))  # the same draw as RolloutBuffer.get
            with th.no_grad(), th.jit.optimized_execution(False):
                epoch_rows, continue_training = epoch_fn(
                    ep.actor, ep.critic, ep.actions, ep.advantages, ep.old_log_prob, ep.returns,
                    self.batch_size, bool(self.normalize_advantage), not self._normalize_single_minibatch(),
                    mlp_lists[0], mlp_lists[1], float(clip_range), float(self.ent_coef), float(self.vf_coef),
                    head._zero, grads, float(self.max_grad_norm), kl_limit, *adam_args,
                )
            rows.extend(epoch_rows)
            approx_kl = [x[4] for x in epoch_rows]
            self._n_updates += 1
            if not continue_training:
                if self.verbose >= 1:
                    print(f"Early stopping at step {epoch} due to reaching max kl: {epoch_rows[-1][4].item():.2f}")
                break
        table = th.stack(rows)
        pg, value, entropy, clip_fraction = (list(table[:, i]) for i in range(4))
        return _UpdateStats(pg, value, entropy, clip_fraction, approx_kl, table[-1, 5])

    def _python_epochs(self, data: _RolloutTensors, params: list[th.Tensor], flat: FlatAdam | None,
                       manual: tuple[ReluMLP, ReluMLP] | None, head: PPOLossGrad | None, clip_range: float,
                       clip_range_vf: float | None) -> _UpdateStats:
        """SB3's epochs and minibatches, each piece manual where it applies, else autograd's."""
        policy = self.policy
        mlp = policy.mlp_extractor
        stepper = policy.optimizer if flat is None else flat  # the same zero_grad() and step()
        grads = [p.grad for p in params]
        flat_grads = None if flat is None else flat.flat_grads()
        normalize = self.normalize_advantage
        bs = self.batch_size
        target_kl = self.target_kl
        stats = _UpdateStats()
        continue_training = True
        for epoch in range(self.n_epochs):
            stats.approx_kl = []
            # the epoch's minibatches are consecutive slices of the permuted rollout: one gather per
            # tensor per epoch instead of one per minibatch (the same rows, the same values)
            ep = data.permuted(th.as_tensor(np.random.permutation(data.n)))  # the same draw as RolloutBuffer.get
            for start in range(0, data.n, bs):
                mb = slice(start, start + bs)
                advantages = ep.advantages[mb]
                if normalize and (len(advantages) > 1 or not self._normalize_single_minibatch()):
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                old_log_prob = ep.old_log_prob[mb]
                if manual is None:
                    raw_logits = policy.action_net(mlp.policy_net(ep.actor[mb]))
                    raw_values = policy.value_net(mlp.value_net(ep.critic[mb]))
                else:  # the MLPs outside autograd
                    with th.no_grad():
                        raw_logits, actor_inputs = manual[0].forward(ep.actor[mb])
                        raw_values, critic_inputs = manual[1].forward(ep.critic[mb])
                if head is not None:  # the loss and its gradients by hand too
                    out = head(raw_logits, raw_values, ep.actions[mb], advantages, old_log_prob, ep.returns[mb])
                else:  # autograd's, from the MLPs' outputs on
                    if manual is not None:
                        raw_logits.requires_grad_()
                        raw_values.requires_grad_()
                    m = None if ep.masks is None else ep.masks[mb]
                    out = self._autograd_loss(raw_logits, raw_values, m, ep.actions[mb], advantages, old_log_prob,
                                              ep.old_values[mb], ep.returns[mb], clip_range, clip_range_vf)
                loss, ratio = out["loss"], out["ratio"]
                with th.no_grad():
                    stats.policy_loss.append(out["policy_loss"].detach())
                    stats.value_loss.append(out["value_loss"].detach())
                    stats.entropy_loss.append(out["entropy_loss"].detach())
                    stats.clip_fraction.append(th.mean((th.abs(ratio - 1) > clip_range).float()))
                    log_ratio = out["log_prob"] - old_log_prob
                    approx_kl_div = th.mean((th.exp(log_ratio) - 1) - log_ratio)
                    stats.approx_kl.append(approx_kl_div)
                stats.loss = loss
                if target_kl is not None and approx_kl_div.item() > 1.5 * target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div.item():.2f}")
                    break
                if manual is None:
                    stepper.zero_grad()
                    loss.backward()
                    th.nn.utils.clip_grad_norm_(params, self.max_grad_norm)
                else:
                    if head is not None:
                        grad_logits, grad_values = out["grad_logits"], out["grad_values"]
                    else:
                        grad_logits, grad_values = th.autograd.grad(loss, (raw_logits, raw_values))
                    manual[0].backward(grad_logits, actor_inputs)  # overwrites every .grad: no zero_grad
                    manual[1].backward(grad_values, critic_inputs)
                    clip_grad_norm_(grads, self.max_grad_norm, flat_grads)
                stepper.step()
            self._n_updates += 1
            if not continue_training:
                break
        return stats

    def _log_update(self, stats: _UpdateStats, clip_range: float, clip_range_vf: float | None) -> None:
        """SB3's ``train/*`` records, from the per-minibatch tensors (converted once, not per minibatch)."""
        buf = self.rollout_buffer

        def mean(xs: list[th.Tensor]) -> float:  # = np.mean of the per-minibatch .item() floats
            return float(np.mean(th.stack(xs).numpy().astype(np.float64))) if xs else float("nan")

        log = self.logger
        log.record("train/entropy_loss", mean(stats.entropy_loss))
        log.record("train/policy_gradient_loss", mean(stats.policy_loss))
        log.record("train/value_loss", mean(stats.value_loss))
        log.record("train/approx_kl", mean(stats.approx_kl))
        log.record("train/clip_fraction", mean(stats.clip_fraction))
        if stats.loss is not None:
            log.record("train/loss", stats.loss.item())
        log.record("train/explained_variance", explained_variance(buf.values.flatten(), buf.returns.flatten()))
        log.record("train/n_updates", self._n_updates, exclude="tensorboard")
        log.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            log.record("train/clip_range_vf", clip_range_vf)


class FastCTDEPPO(FastOnPolicyMixin, CTDEPPO):
    """:class:`fv_sb3.marl.algorithms.CTDEPPO` with the fast path (the same parameters, less overhead)."""


class FastCTDEMaskablePPO(FastOnPolicyMixin, CTDEMaskablePPO):
    """:class:`fv_sb3.marl.algorithms.CTDEMaskablePPO` with the fast path."""

    def _fast_buffer_class(self):
        return MaskableRolloutBuffer

    def _fast_rollout_args_ok(self, args: tuple, kwargs: dict) -> bool:
        use_masking = args[0] if args else kwargs.get("use_masking", True)
        return len(args) + len(kwargs) <= 1 and bool(use_masking)

    def _rollout_masks(self, env) -> np.ndarray | None:
        return get_action_masks(env)

    def _normalize_single_minibatch(self) -> bool:
        return False


class FastCTDERecurrentPPO(CTDERecurrentPPO):
    """:class:`fv_sb3.marl.algorithms.CTDERecurrentPPO` with the fast path's process setting only (denormal
    flushing during ``learn``): its rollouts and updates are sb3-contrib's own."""

    flush_denormal: bool = True

    def learn(self, *args, **kwargs):
        with flush_denormal(self.flush_denormal):
            return super().learn(*args, **kwargs)


__all__ = ["FastCTDEMaskablePPO", "FastCTDEPPO", "FastCTDERecurrentPPO", "FastOnPolicyMixin"]
