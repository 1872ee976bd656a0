"""PPO, MaskablePPO and RecurrentPPO with what the CTDE policies need from the algorithm.

SB3 sets every optimizer parameter group to the schedule's learning rate at each ``train()``, which
silently merges the actor's and the critic's rates (SB3-STACK.md, trap 6). :class:`GroupLRMixin`
re-applies each group's ``lr_scale`` right after, so the actor trains at ``schedule(progress)`` and the
critic at ``schedule(progress) * critic_lr_scale`` through any schedule and after save/load (the scale
is stored in the optimizer's state). It also normalises the value targets when the policy asks for
it (``normalize_value=True``) and logs both rates (``train/learning_rate_actor``,
``train/learning_rate_critic``).

Nothing else of SB3's algorithms is changed: same losses, same minibatching, same schedules.
:class:`FastOnPolicyMixin` runs PPO's and MaskablePPO's rollouts and updates with the same math and
random draws but less Python overhead (``fast = False`` falls back to SB3's methods).
"""

from __future__ import annotations

import warnings

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import MaskablePPO, RecurrentPPO
from stable_baselines3 import PPO
from stable_baselines3.common.utils import explained_variance
from torch.nn import functional as F

from fv_sb3.flat_adam import FlatAdam
from fv_sb3.mlp_grad import ReluMLP, clip_grad_norm_
from fv_sb3.ppo_grad import _FINFO_MIN, PPOLossGrad


class GroupLRMixin:
    """Per-parameter-group learning-rate scales and value-target normalisation for on-policy SB3.

    Speed: ``learn`` turns off torch.distributions' argument validation (a check of every
    probability tensor, ~10% of an update here; nothing learned changes) and, with
    ``flush_denormal``, makes the CPU flush denormal floats (magnitude < 1.2e-38) to zero
    (``torch.set_flush_denormal``). Late in a run ~13% of Adam's moments are denormal (the moments of
    units whose gradient is zero decay geometrically), and every op on them costs 20-50x here: an
    update of 4.4-5.1 ms per minibatch instead of 3.6-3.8 ms. Flushing them changes an update by
    far less than a float32 step of any parameter it touches, so the learned parameters come out the
    same: the default ablation's tables were byte for byte the same with and without it
    (``reports/evidence/ablation_rerun.md``). Both are restored afterwards (flushing to off).
    """

    validate_distribution_args: bool = False
    flush_denormal: bool = True

    def learn(self, *args, **kwargs):  # type: ignore[override]
        import torch as th

        previous = th.distributions.Distribution._validate_args
        th.distributions.Distribution.set_default_validate_args(self.validate_distribution_args)
        flushed = bool(self.flush_denormal) and th.set_flush_denormal(True)  # False where the CPU cannot
        try:
            return super().learn(*args, **kwargs)  # type: ignore[misc]
        finally:
            th.distributions.Distribution.set_default_validate_args(previous)
            if flushed:
                th.set_flush_denormal(False)

    def _update_learning_rate(self, optimizers) -> None:  # type: ignore[override]
        super()._update_learning_rate(optimizers)  # type: ignore[misc]
        if not isinstance(optimizers, list):
            optimizers = [optimizers]
        base = self.lr_schedule(self._current_progress_remaining)  # type: ignore[attr-defined]
        for opt in optimizers:
            for group in opt.param_groups:
                group["lr"] = base * group.get("lr_scale", 1.0)
                if "name" in group:
                    self.logger.record(f"train/learning_rate_{group['name']}", group["lr"])  # type: ignore[attr-defined]

    def train(self) -> None:
        policy = self.policy  # type: ignore[attr-defined]
        if getattr(policy, "normalize_value", False):
            buf = self.rollout_buffer  # type: ignore[attr-defined]
            policy.update_value_norm(buf.returns)
            buf.returns = policy.normalize_returns(buf.returns)
            buf.values = policy.normalize_returns(buf.values)
        super().train()  # type: ignore[misc]


# ---- the fast path: SB3's rollout and update math with fewer Python and tensor ops ----------------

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
        return -(th.clamp(logits, min=_FINFO_MIN) * probs).sum(-1)
    return -th.where(masks, logits * probs, th.tensor(0.0)).sum(-1)  # MaskableCategorical.entropy


class FastOnPolicyMixin:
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
    autograd (:mod:`fv_sb3.mlp_grad`), and with ``manual_loss`` (default) so does the gradient of PPO's
    loss where it is the plain one (no action masks, no value clipping: :mod:`fv_sb3.ppo_grad`); both
    call the ops autograd would, so the gradients are the same floats. With those two and the flat
    Adam, ``scripted_update`` (default) runs each epoch's minibatches in TorchScript
    (:mod:`fv_sb3.scripted`): the same functions, without the Python interpreter between the ops.

    ``fast = False`` (attribute, or ``TrainConfig.fast``) runs SB3's own methods. The fast path
    is used only where it is exactly SB3's math: a CTDE policy with the flatten features extractor,
    a Discrete action space, SB3's rollout buffer class, no gSDE; anything else falls back.
    """

    fast: bool = True
    flat_adam: bool = True
    """run Adam on one flat buffer per parameter group (:class:`fv_sb3.flat_adam.FlatAdam`, same result)"""
    manual_mlp: bool = True
    """run the actor's and critic's ReLU MLPs without nn.Module calls or autograd (:class:`fv_sb3.mlp_grad.ReluMLP`,
    the same outputs and gradients)"""
    defer_values: bool = True
    """with ``manual_mlp``, compute the rollout's values after its last step (the same calls, the same floats)"""
    batched_values: bool = True
    """with ``defer_values``, in one critic pass over the whole rollout, where that gives the per-step passes'
    floats (checked once per process and shape: :meth:`_batched_values`)"""
    manual_loss: bool = True
    """with ``manual_mlp``, also PPO's loss gradient by hand (:class:`fv_sb3.ppo_grad.PPOLossGrad`, the same floats)"""
    scripted_update: bool = True
    """with ``manual_loss`` and ``flat_adam``, run each epoch's minibatches in TorchScript (:mod:`fv_sb3.scripted`,
    the same ops, the same floats)"""
    fused_adam: bool = True
    """with ``scripted_update``, scale the gradients and step Adam in one pass of a C kernel (:mod:`fv_sb3.fused_adam`),
    where it is checked to give torch's floats on this machine; else torch's ops"""

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_flat_adam_driver", "_rollout_mlps"]  # type: ignore[misc]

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
        p = self.policy  # type: ignore[attr-defined]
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
        from stable_baselines3.common.torch_layers import FlattenExtractor

        from fv_sb3.policies import CTDEActorCriticPolicy, CTDEMaskablePolicy

        p = getattr(self, "policy", None)
        if not getattr(self, "fast", False) or not isinstance(p, (CTDEActorCriticPolicy, CTDEMaskablePolicy)):
            return False
        from stable_baselines3.common.buffers import RolloutBuffer

        buf_ok = type(self.rollout_buffer) is (self._fast_buffer_class() or RolloutBuffer)  # type: ignore[attr-defined]
        return (
            buf_ok
            and isinstance(self.action_space, spaces.Discrete)  # type: ignore[attr-defined]
            and not getattr(self, "use_sde", False)
            and p.share_features_extractor
            and type(p.features_extractor) is FlattenExtractor
            and not p.mlp_extractor.sliced_inputs
            and len(self.observation_space.shape) == 1  # type: ignore[attr-defined]
        )

    def _fast_buffer_class(self):
        return None

    # ---- policy pieces ---------------------------------------------------------------------------

    def _branches(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Actor and critic inputs of a batch of CTDE observations (the MlpExtractor's own slicing)."""
        mlp = self.policy.mlp_extractor  # type: ignore[attr-defined]
        return mlp.actor_slice(obs), mlp.critic_slice(obs)

    def _values(self, critic_in: th.Tensor) -> th.Tensor:
        p = self.policy  # type: ignore[attr-defined]
        return p.value_net(p.mlp_extractor.value_net(critic_in))

    def _act(self, obs: th.Tensor, masks: th.Tensor | None, values: bool = True) -> tuple[th.Tensor, th.Tensor | None, th.Tensor]:
        """What ``policy.forward(obs)`` returns (actions, de-normalised values, log-probs), same sampling.

        :param values: compute the values (else None: the rollout computes them after the last step)
        """
        p = self.policy  # type: ignore[attr-defined]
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
        p = self.policy  # type: ignore[attr-defined]
        return p._denorm(self._rollout_mlps[1].forward(p.mlp_extractor.critic_slice.forward(obs))[0])

    _batched_exact: dict[tuple[int, ...], bool] = {}
    """(steps, slots, critic layer sizes) -> whether one pass over all steps gave the per-step floats"""

    def _batched_values(self, observations: th.Tensor) -> th.Tensor | None:
        """The critic's values of ``observations`` (steps x slots x features) in one pass, or None where that
        would not give the per-step passes' floats. A matrix product's rounding may depend on its number of
        rows (BLAS kernels for small and large products can sum in other orders); on the first rollout of
        each shape both are computed and compared."""
        critic = self._rollout_mlps[1]
        key = (*observations.shape[:2], *(w.shape[1] for w in critic.weights))
        if not self._batched_exact.get(key, True):
            return None
        batched = self._rollout_values(observations.reshape(-1, observations.shape[-1]))
        if key not in self._batched_exact:
            per_step = th.cat([self._rollout_values(obs) for obs in observations])
            FastOnPolicyMixin._batched_exact[key] = bool(th.equal(per_step, batched))
        return batched if self._batched_exact[key] else None

    # ---- rollouts ----------------------------------------------------------------------------------

    def _rollout_masks(self, env) -> np.ndarray | None:
        return None

    def _fast_rollout_args_ok(self, args: tuple, kwargs: dict) -> bool:
        return not args and not kwargs

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps: int, *args, **kwargs) -> bool:  # type: ignore[override]
        if not self._fast_rollout_args_ok(args, kwargs) or not self._fast_applicable():
            return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps, *args, **kwargs)  # type: ignore[misc]
        assert self._last_obs is not None, "No previous observation was provided"  # type: ignore[attr-defined]
        policy = self.policy  # type: ignore[attr-defined]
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
        gamma = self.gamma  # type: ignore[attr-defined]
        while n_steps < n_rollout_steps:
            action_masks = self._rollout_masks(env)
            with th.no_grad():
                obs_tensor = th.as_tensor(self._last_obs)  # type: ignore[attr-defined]
                m = None if action_masks is None else th.as_tensor(action_masks, dtype=th.bool).reshape(n_envs, -1)
                actions_t, values, log_probs = self._act(obs_tensor, m, values=not defer_values)
            actions = actions_t.numpy()
            clipped_actions = actions
            new_obs, rewards, dones, infos = env.step(clipped_actions)
            self.num_timesteps += n_envs  # type: ignore[attr-defined]
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)  # type: ignore[attr-defined]
            n_steps += 1
            actions = actions.reshape(-1, 1)
            if dones.any():
                # timeout bootstrapping (SB3 issue #633); one critic pass per slot as SB3 (a batched pass
                # rounds differently, and this runs only at the time limit)
                for i in np.flatnonzero(dones):
                    info = infos[i]
                    if info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False):
                        term = th.as_tensor(np.asarray(info["terminal_observation"], dtype=np.float32)).reshape(1, -1)
                        with th.no_grad():
                            terminal_value = policy._denorm(self._values(self._branches(term)[1]))[0]
                        rewards[i] += gamma * terminal_value
            pos = buf.pos
            buf.observations[pos] = self._last_obs  # type: ignore[attr-defined]
            buf.actions[pos] = actions
            buf.rewards[pos] = rewards
            buf.episode_starts[pos] = self._last_episode_starts  # type: ignore[attr-defined]
            if not defer_values:
                buf.values[pos] = values.numpy().reshape(-1)
            buf.log_probs[pos] = log_probs.numpy()
            if action_masks is not None:
                buf.action_masks[pos] = action_masks.reshape((n_envs, buf.mask_dims))
            buf.pos += 1
            if buf.pos == buf.buffer_size:
                buf.full = True
            self._last_obs = new_obs  # type: ignore[attr-defined]
            self._last_episode_starts = dones  # type: ignore[attr-defined]
        with th.no_grad():
            if defer_values:
                observations = th.as_tensor(buf.observations)
                batched = self._batched_values(observations[:n_steps]) if self.batched_values else None
                if batched is not None:
                    buf.values[:n_steps] = batched.numpy().reshape(n_steps, n_envs)
                else:
                    for pos in range(n_steps):
                        buf.values[pos] = self._rollout_values(observations[pos]).numpy().reshape(-1)
            values = policy._denorm(self._values(self._branches(th.as_tensor(new_obs))[1]))
        rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    # ---- update ------------------------------------------------------------------------------------

    def _train_masks(self, buf) -> th.Tensor | None:
        return None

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
        loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss  # type: ignore[attr-defined]
        return dict(loss=loss, policy_loss=policy_loss, value_loss=value_loss, entropy_loss=entropy_loss, ratio=ratio,
                    log_prob=log_prob)

    def train(self) -> None:
        if not self._fast_applicable():
            return super().train()  # type: ignore[misc]
        policy = self.policy  # type: ignore[attr-defined]
        policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)  # type: ignore[attr-defined]
        progress = self._current_progress_remaining  # type: ignore[attr-defined]
        clip_range = self.clip_range(progress)  # type: ignore[attr-defined]
        clip_range_vf = self.clip_range_vf(progress) if self.clip_range_vf is not None else None  # type: ignore[attr-defined]
        buf = self.rollout_buffer  # type: ignore[attr-defined]
        # what RolloutBuffer.get does once per rollout (the buffer is left in the same state)
        names = ["observations", "actions", "values", "log_probs", "advantages", "returns"]
        masks = None
        if hasattr(buf, "action_masks"):
            names.append("action_masks")
        if not buf.generator_ready:
            for name in names:
                buf.__dict__[name] = buf.swap_and_flatten(buf.__dict__[name])
            buf.generator_ready = True
        n = buf.buffer_size * buf.n_envs
        obs = th.as_tensor(buf.observations)
        actor_all, critic_all = (t.contiguous() for t in self._branches(obs))
        actions_all = th.as_tensor(buf.actions).long().flatten()
        old_values_all = th.as_tensor(buf.values).flatten()
        old_log_prob_all = th.as_tensor(buf.log_probs).flatten()
        adv_all = th.as_tensor(buf.advantages).flatten()
        returns_all = th.as_tensor(buf.returns).flatten()
        if "action_masks" in names:
            masks = th.as_tensor(buf.action_masks.reshape(n, -1), dtype=th.bool)
        mlp = policy.mlp_extractor
        params = list(policy.parameters())
        optimizer = policy.optimizer
        flat = self._flat_adam(optimizer)
        stepper = optimizer if flat is None else flat  # the same zero_grad() and step()
        manual = self._manual_mlps(params)
        head = None  # the loss's gradient by hand where it is PPO's plain loss: no action masks, no value clipping
        if manual is not None and masks is None and clip_range_vf is None and self.manual_loss:
            head = PPOLossGrad(clip_range, self.ent_coef, self.vf_coef)  # type: ignore[attr-defined]
        grads = [p.grad for p in params]
        flat_grads = None if flat is None else flat.flat_grads()
        epoch_fn = None  # a whole epoch in TorchScript where every piece above is the manual one
        scripted_stats: list[th.Tensor] = []
        if self.scripted_update and head is not None and flat is not None and flat.together():
            from fv_sb3.scripted import compiled

            try:
                epoch_fn = compiled("ppo_epoch")
                unoptimized = th.jit.optimized_execution
            except (RuntimeError, AttributeError) as exc:  # a torch without TorchScript: the same loop in Python
                warnings.warn(f"scripted_update off: TorchScript failed ({exc})", RuntimeWarning, stacklevel=2)
                self.scripted_update = False
        if epoch_fn is not None:
            mlp_lists = [[m.biases, m.weights_t, m.weights, m.w_grads, m.b_grad_rows] for m in manual]
            kl_limit = float("inf") if self.target_kl is None else 1.5 * self.target_kl  # type: ignore[attr-defined]
            adam_args = flat.foreach_args()
            fused = False
            if self.fused_adam:
                from fv_sb3.fused_adam import kernel

                fused = kernel(*adam_args[-3:]) is not None
        normalize = self.normalize_advantage  # type: ignore[attr-defined]
        bs = self.batch_size  # type: ignore[attr-defined]
        target_kl = self.target_kl  # type: ignore[attr-defined]
        entropy_losses: list[th.Tensor] = []
        pg_losses: list[th.Tensor] = []
        value_losses: list[th.Tensor] = []
        clip_fractions: list[th.Tensor] = []
        approx_kl_divs: list[th.Tensor] = []
        continue_training = True
        loss = None
        for epoch in range(self.n_epochs):  # type: ignore[attr-defined]
            approx_kl_divs = []
            perm = th.as_tensor(np.random.permutation(n))  # the same draw as RolloutBuffer.get
            # the epoch's minibatches are consecutive slices of the permuted rollout: one gather per
            # tensor per epoch instead of one per minibatch (the same rows, the same values)
            # (index_select: the same gather as x[perm], ~2.5x faster on rows)
            columns = (actor_all, critic_all, actions_all, adv_all, old_log_prob_all, old_values_all, returns_all)
            actor_ep, critic_ep, actions_ep, adv_ep, old_lp_ep, old_v_ep, returns_ep = (th.index_select(x, 0, perm) for x in columns)
            masks_ep = None if masks is None else th.index_select(masks, 0, perm)
            if epoch_fn is not None:  # the loop below in TorchScript: the same ops
                with th.no_grad(), unoptimized(False):
                    stats, continue_training = epoch_fn(
                        actor_ep, critic_ep, actions_ep, adv_ep, old_lp_ep, returns_ep, bs, bool(normalize),
                        not self._normalize_single_minibatch(), mlp_lists[0], mlp_lists[1], float(clip_range),
                        float(self.ent_coef), float(self.vf_coef), head._zero, grads,  # type: ignore[attr-defined]
                        float(self.max_grad_norm), kl_limit, *adam_args, fused,  # type: ignore[attr-defined]
                    )
                scripted_stats.extend(stats)
                approx_kl_divs = [x[4] for x in stats]
                if not continue_training and self.verbose >= 1:  # type: ignore[attr-defined]
                    print(f"Early stopping at step {epoch} due to reaching max kl: {stats[-1][4].item():.2f}")
                self._n_updates += 1  # type: ignore[attr-defined]
                if not continue_training:
                    break
                continue
            for start in range(0, n, bs):
                mb = slice(start, start + bs)
                advantages = adv_ep[mb]
                if normalize and (len(advantages) > 1 or not self._normalize_single_minibatch()):
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                old_log_prob = old_lp_ep[mb]
                if manual is None:
                    raw_logits = policy.action_net(mlp.policy_net(actor_ep[mb]))
                    raw_values = policy.value_net(mlp.value_net(critic_ep[mb]))
                else:  # the MLPs outside autograd
                    with th.no_grad():
                        raw_logits, actor_inputs = manual[0].forward(actor_ep[mb])
                        raw_values, critic_inputs = manual[1].forward(critic_ep[mb])
                if head is not None:  # the loss and its gradients by hand too
                    out = head(raw_logits, raw_values, actions_ep[mb], advantages, old_log_prob, returns_ep[mb])
                else:  # autograd's, from the MLPs' outputs on
                    if manual is not None:
                        raw_logits.requires_grad_()
                        raw_values.requires_grad_()
                    m = None if masks_ep is None else masks_ep[mb]
                    out = self._autograd_loss(raw_logits, raw_values, m, actions_ep[mb], advantages, old_log_prob,
                                              old_v_ep[mb], returns_ep[mb], clip_range, clip_range_vf)
                loss, ratio = out["loss"], out["ratio"]
                with th.no_grad():
                    pg_losses.append(out["policy_loss"].detach())
                    value_losses.append(out["value_loss"].detach())
                    entropy_losses.append(out["entropy_loss"].detach())
                    clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()))
                    log_ratio = out["log_prob"] - old_log_prob
                    approx_kl_div = th.mean((th.exp(log_ratio) - 1) - log_ratio)
                    approx_kl_divs.append(approx_kl_div)
                if target_kl is not None and approx_kl_div.item() > 1.5 * target_kl:
                    continue_training = False
                    if self.verbose >= 1:  # type: ignore[attr-defined]
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div.item():.2f}")
                    break
                if manual is None:
                    stepper.zero_grad()
                    loss.backward()
                    th.nn.utils.clip_grad_norm_(params, self.max_grad_norm)  # type: ignore[attr-defined]
                else:
                    if head is not None:
                        grad_logits, grad_values = out["grad_logits"], out["grad_values"]
                    else:
                        grad_logits, grad_values = th.autograd.grad(loss, (raw_logits, raw_values))
                    manual[0].backward(grad_logits, actor_inputs)  # overwrites every .grad: no zero_grad
                    manual[1].backward(grad_values, critic_inputs)
                    clip_grad_norm_(grads, self.max_grad_norm, flat_grads)  # type: ignore[attr-defined]
                stepper.step()
            self._n_updates += 1  # type: ignore[attr-defined]
            if not continue_training:
                break
        if flat is not None:
            flat.sync_steps()
        if scripted_stats:  # the same figures as the lists the Python loop fills
            table = th.stack(scripted_stats)
            pg_losses, value_losses, entropy_losses, clip_fractions = (list(table[:, i]) for i in range(4))
            loss = table[-1, 5]
        explained_var = explained_variance(buf.values.flatten(), buf.returns.flatten())

        def mean(xs: list[th.Tensor]) -> float:  # = np.mean of the per-minibatch .item() floats
            return float(np.mean(th.stack(xs).numpy().astype(np.float64))) if xs else float("nan")

        log = self.logger  # type: ignore[attr-defined]
        log.record("train/entropy_loss", mean(entropy_losses))
        log.record("train/policy_gradient_loss", mean(pg_losses))
        log.record("train/value_loss", mean(value_losses))
        log.record("train/approx_kl", mean(approx_kl_divs))
        log.record("train/clip_fraction", mean(clip_fractions))
        if loss is not None:
            log.record("train/loss", loss.item())
        log.record("train/explained_variance", explained_var)
        log.record("train/n_updates", self._n_updates, exclude="tensorboard")  # type: ignore[attr-defined]
        log.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            log.record("train/clip_range_vf", clip_range_vf)


class CTDEPPO(GroupLRMixin, FastOnPolicyMixin, PPO):
    """SB3 PPO with per-group learning rates (use with :class:`fv_sb3.policies.CTDEActorCriticPolicy`)."""


class CTDEMaskablePPO(GroupLRMixin, FastOnPolicyMixin, MaskablePPO):
    """sb3-contrib MaskablePPO with per-group learning rates (:class:`fv_sb3.policies.CTDEMaskablePolicy`)."""

    def _fast_buffer_class(self):
        from sb3_contrib.common.maskable.buffers import MaskableRolloutBuffer

        return MaskableRolloutBuffer

    def _fast_rollout_args_ok(self, args: tuple, kwargs: dict) -> bool:
        use_masking = args[0] if args else kwargs.get("use_masking", True)
        return len(args) + len(kwargs) <= 1 and bool(use_masking)

    def _rollout_masks(self, env) -> np.ndarray | None:
        from sb3_contrib.common.maskable.utils import get_action_masks

        return get_action_masks(env)

    def _normalize_single_minibatch(self) -> bool:
        return False


class CTDERecurrentPPO(GroupLRMixin, RecurrentPPO):
    """sb3-contrib RecurrentPPO with per-group learning rates (:class:`fv_sb3.policies.CTDERecurrentPolicy`)."""


def current_learning_rates(model) -> dict[str, float]:
    """Learning rate of each named parameter group of ``model``'s optimizer (``actor``, ``critic``)."""
    return {g.get("name", str(i)): float(g["lr"]) for i, g in enumerate(model.policy.optimizer.param_groups)}


__all__ = ["CTDEPPO", "CTDEMaskablePPO", "CTDERecurrentPPO", "FastOnPolicyMixin", "GroupLRMixin", "current_learning_rates"]
