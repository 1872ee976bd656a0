"""CTDE actor-critic policies for Stable-Baselines3 (MAPPO, Single-Agent PPO, Centralized PPO).

The observation of one VecEnv slot (one drone) is laid out, once and for all, as::

    local (16) | agent one-hot (N) | global state (16 N + 7)

(``16 + K`` and ``(16 + K) N + 7`` with the observation options' ``K`` features per drone, the policies'
``obs_extra``; :mod:`fv_sb3.env.layout`, built by :func:`fv_sb3.marl.vec_env.make_vec_env`). Each configuration
lets the actor and the critic read only the slices they are allowed to:

========  ==============================  ==============================
config    actor reads                     critic reads
========  ==============================  ==============================
mappo     local                           global state + agent one-hot
ippo      local                           local
cppo      global state + agent one-hot    global state + agent one-hot
========  ==============================  ==============================

``ippo`` is the paper's Single-Agent PPO (independent learners with parameter sharing). ``cppo`` is
Centralized PPO: its actor needs the global state at run time, so it is an upper bound, not a
decentralized method; it also reads the one-hot, because with parameter sharing and the global state
alone all drones would get the same action distribution.

One class per SB3 policy family, all sharing :class:`CTDEMixin`:

- :class:`CTDEActorCriticPolicy` for :class:`~stable_baselines3.PPO`,
- :class:`CTDEMaskablePolicy` for sb3-contrib's ``MaskablePPO``,
- :class:`CTDERecurrentPolicy` for sb3-contrib's ``RecurrentPPO``.

The mixin gives the actor and the critic their own Adam parameter group, each with an ``lr_scale``
(critic = ``critic_lr / actor_lr``); :mod:`fv_sb3.marl.algorithms` re-applies the scales after SB3's
learning-rate schedule, and the scales are saved with the optimizer. With ``normalize_value=True``
the value head predicts normalised returns (running mean and variance of the returns, kept in
buffers so they are saved); every method SB3 calls during rollouts returns de-normalised values, and
``evaluate_actions`` (used only by ``train()``) returns normalised ones.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from fv_sb3.env.layout import GLOBAL_EXTRA_DIM as GLOBAL_EXTRA_DIM  # re-exported
from fv_sb3.env.layout import LOCAL_OBS_DIM as LOCAL_OBS_DIM  # re-exported
from fv_sb3.env.layout import n_agents_from_obs_dim, obs_slices

CTDE_MODES = ("mappo", "ippo", "cppo")
"""Which slices the actor and the critic read; see the module docstring."""

ACTOR_NET = (128, 128)
CRITIC_NET = (256, 256)


def reads(mode: str) -> dict[str, tuple[str, ...]]:
    """Which slices (in order) of :func:`fv_sb3.env.layout.obs_slices` the actor and the critic read in ``mode``."""
    if mode not in CTDE_MODES:
        raise ValueError(f"ctde_mode={mode!r} is not allowed; allowed values: {', '.join(CTDE_MODES)}")
    central = ("global", "onehot")
    table: dict[str, dict[str, tuple[str, ...]]] = {
        "mappo": {"actor": ("local",), "critic": central},
        "ippo": {"actor": ("local",), "critic": ("local",)},
        "cppo": {"actor": central, "critic": central},
    }
    return table[mode]


class ObsSlice(nn.Module):
    """Concatenation of some slices of the last axis (no parameters)."""

    def __init__(self, slices: list[slice]) -> None:
        super().__init__()
        self.slices = slices
        self.dim = sum(s.stop - s.start for s in slices)
        # one contiguous slice is the common case (local only): a view, no copy
        self._single = slices[0] if len(slices) == 1 else None

    def forward(self, x: th.Tensor) -> th.Tensor:
        if self._single is not None:
            return x[..., self._single]
        return th.cat([x[..., s] for s in self.slices], dim=-1)


def _mlp(in_dim: int, hidden: tuple[int, ...], activation: type[nn.Module]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), activation()]
        in_dim = h
    return nn.Sequential(*layers)


class CTDEMlpExtractor(nn.Module):
    """SB3 ``mlp_extractor`` whose actor and critic branches each read their own slice.

    :param obs_dim: size of the CTDE observation (17 N + 23 without observation options)
    :param mode: one of :data:`CTDE_MODES`
    :param actor_net: hidden sizes of the actor
    :param critic_net: hidden sizes of the critic
    :param activation_fn: activation class
    :param actor_in: the actor's input size when its input is already sliced (recurrent policy: the LSTMs sit in
        between); then ``forward_actor``/``forward_critic`` take their input as is
    :param critic_in: the critic's input size in that case
    :param obs_extra: the observation options' features per drone (:func:`fv_sb3.env.obs_options.extra_dim`)
    """

    def __init__(
        self,
        obs_dim: int,
        mode: str,
        actor_net: tuple[int, ...] = ACTOR_NET,
        critic_net: tuple[int, ...] = CRITIC_NET,
        activation_fn: type[nn.Module] = nn.ReLU,
        actor_in: int | None = None,
        critic_in: int | None = None,
        obs_extra: int = 0,
    ) -> None:
        super().__init__()
        sl = obs_slices(n_agents_from_obs_dim(obs_dim, obs_extra), obs_extra)
        r = reads(mode)
        self.actor_slice = ObsSlice([sl[k] for k in r["actor"]])
        self.critic_slice = ObsSlice([sl[k] for k in r["critic"]])
        self.sliced_inputs = actor_in is not None
        a_in = actor_in if actor_in is not None else self.actor_slice.dim
        c_in = critic_in if critic_in is not None else self.critic_slice.dim
        self.policy_net = _mlp(a_in, tuple(actor_net), activation_fn)
        self.value_net = _mlp(c_in, tuple(critic_net), activation_fn)
        self.latent_dim_pi = actor_net[-1] if actor_net else a_in
        self.latent_dim_vf = critic_net[-1] if critic_net else c_in

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        return self.policy_net(features if self.sliced_inputs else self.actor_slice(features))

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        return self.value_net(features if self.sliced_inputs else self.critic_slice(features))


class SliceExtractor(BaseFeaturesExtractor):
    """Features extractor returning a fixed slice of the CTDE observation (recurrent policy)."""

    def __init__(self, observation_space: spaces.Box, slices: list[slice]) -> None:
        sl = ObsSlice(slices)
        super().__init__(observation_space, features_dim=sl.dim)
        self.slice = sl

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.slice(observations)


if TYPE_CHECKING:  # the type checker reads the mixins as the SB3 policy they extend
    from stable_baselines3.common.policies import ActorCriticPolicy as _PolicyBase
else:
    _PolicyBase = object


class CTDEMixin(_PolicyBase):
    """What the three policy classes share: options, parameter groups, value normalisation.

    Subclasses place it first in the bases, before the SB3 policy class.
    """

    def _init_ctde(
        self,
        ctde_mode: str,
        critic_lr_scale: float,
        normalize_value: bool,
        actor_net: tuple[int, ...] | list[int],
        critic_net: tuple[int, ...] | list[int],
        obs_extra: int = 0,
    ) -> None:
        reads(ctde_mode)  # validates
        if not (isinstance(obs_extra, int) and obs_extra >= 0):
            raise ValueError(f"obs_extra={obs_extra!r} must be an int >= 0 (the observation options' features per drone)")
        self.obs_extra = obs_extra
        if not critic_lr_scale > 0:
            raise ValueError(f"critic_lr_scale={critic_lr_scale!r} must be > 0 (critic_lr / actor_lr)")
        self.ctde_mode = ctde_mode
        self.critic_lr_scale = float(critic_lr_scale)
        self.normalize_value = bool(normalize_value)
        self.actor_net = tuple(actor_net)
        self.critic_net = tuple(critic_net)

    # ---- value normalisation (running mean / variance of the returns) -----------------------------

    def _register_value_norm(self) -> None:
        self.register_buffer("value_norm_mean", th.zeros(()))
        self.register_buffer("value_norm_var", th.ones(()))
        self.register_buffer("value_norm_count", th.zeros((), dtype=th.float64))

    def update_value_norm(self, returns: np.ndarray) -> None:
        """Fold a rollout's returns into the running mean and variance (parallel Welford)."""
        x = th.as_tensor(np.asarray(returns, dtype=np.float64).ravel())
        n_b, mean_b, var_b = float(x.numel()), x.mean(), x.var(unbiased=False)
        n_a = float(self.value_norm_count)
        mean_a, var_a = self.value_norm_mean.double(), self.value_norm_var.double()
        n = n_a + n_b
        delta = mean_b - mean_a
        mean = mean_a + delta * n_b / n
        var = (var_a * n_a + var_b * n_b + delta**2 * n_a * n_b / n) / n
        self.value_norm_mean.copy_(mean.float())
        self.value_norm_var.copy_(var.clamp_min(1e-8).float())
        self.value_norm_count.fill_(n)

    def normalize_returns(self, x: np.ndarray) -> np.ndarray:
        m, s = float(self.value_norm_mean), float(np.sqrt(float(self.value_norm_var)))
        return ((x - m) / s).astype(np.float32)

    def _denorm(self, v: th.Tensor) -> th.Tensor:
        if not self.normalize_value:
            return v
        return v * self.value_norm_var.sqrt() + self.value_norm_mean

    def forward(self, *args: Any, **kwargs: Any):
        out = super().forward(*args, **kwargs)
        if not self.normalize_value:
            return out
        return (out[0], self._denorm(out[1]), *out[2:])

    def predict_values(self, *args: Any, **kwargs: Any) -> th.Tensor:
        return self._denorm(super().predict_values(*args, **kwargs))

    # ---- actor / critic parameter groups -------------------------------------------------------

    def _critic_modules(self) -> list[nn.Module]:
        mods: list[nn.Module] = [self.mlp_extractor.value_net, self.value_net]
        if getattr(self, "lstm_critic", None) is not None:
            mods.append(self.lstm_critic)
        if getattr(self, "critic", None) is not None:
            mods.append(self.critic)
        return mods

    def _make_grouped_optimizer(self, lr: float) -> None:
        """Replace SB3's single-group optimizer by an actor group and a critic group.

        Each group carries ``lr_scale``; :class:`fv_sb3.marl.algorithms.GroupLRMixin` sets each group's rate
        to ``schedule(progress) * lr_scale`` at every update. Everything not in the critic (actor MLP,
        action head, actor LSTM) is in the actor group.
        """
        kwargs = dict(self.optimizer_kwargs)
        critic_ids = {id(p) for m in self._critic_modules() for p in m.parameters()}
        params = list(self.parameters())
        actor = [p for p in params if id(p) not in critic_ids]
        critic = [p for p in params if id(p) in critic_ids]
        self.optimizer = self.optimizer_class(
            [
                {"params": actor, "lr": lr, "lr_scale": 1.0, "name": "actor"},
                {"params": critic, "lr": lr * self.critic_lr_scale, "lr_scale": self.critic_lr_scale, "name": "critic"},
            ],
            lr=lr,
            **kwargs,
        )

    def _ctde_constructor_parameters(self, data: dict[str, Any]) -> dict[str, Any]:
        data.update(
            ctde_mode=self.ctde_mode,
            critic_lr_scale=self.critic_lr_scale,
            normalize_value=self.normalize_value,
            actor_net=self.actor_net,
            critic_net=self.critic_net,
        )
        if self.obs_extra:
            data["obs_extra"] = self.obs_extra
        data.pop("net_arch", None)
        return data


_CTDE_DOC = """
    :param ctde_mode: ``mappo``, ``ippo`` or ``cppo`` (which slices the actor and the critic read)
    :param critic_lr_scale: critic learning rate / actor learning rate (5e-4 / 3e-4 by default); the
        algorithm's ``learning_rate`` is the actor's
    :param normalize_value: the critic learns normalised returns (running mean / variance)
    :param actor_net: hidden sizes of the actor MLP (ReLU)
    :param critic_net: hidden sizes of the critic MLP (ReLU)
    :param obs_extra: the features the observation options append to each drone's local part (0: none;
        :func:`fv_sb3.env.obs_options.extra_dim` of the env's config)
    Other keyword arguments go to the SB3 policy class (``ortho_init``, ``optimizer_kwargs``...).
"""


class _CTDEFeedForward(CTDEMixin):
    """The feed-forward CTDE policies (PPO and MaskablePPO): the same constructor and build steps on
    top of SB3's ``ActorCriticPolicy`` or sb3-contrib's ``MaskableActorCriticPolicy``."""

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Discrete,
        lr_schedule,
        ctde_mode: str = "mappo",
        critic_lr_scale: float = 5e-4 / 3e-4,
        normalize_value: bool = False,
        actor_net: tuple[int, ...] | list[int] = ACTOR_NET,
        critic_net: tuple[int, ...] | list[int] = CRITIC_NET,
        activation_fn: type[nn.Module] = nn.ReLU,
        obs_extra: int = 0,
        **kwargs: Any,
    ) -> None:
        self._init_ctde(ctde_mode, critic_lr_scale, normalize_value, actor_net, critic_net, obs_extra)
        kwargs.pop("net_arch", None)
        super().__init__(observation_space, action_space, lr_schedule, activation_fn=activation_fn, **kwargs)
        self._register_value_norm()

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = CTDEMlpExtractor(
            self.features_dim, self.ctde_mode, self.actor_net, self.critic_net, self.activation_fn, obs_extra=self.obs_extra
        )

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        self._make_grouped_optimizer(lr_schedule(1))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return self._ctde_constructor_parameters(super()._get_constructor_parameters())


class CTDEActorCriticPolicy(_CTDEFeedForward, ActorCriticPolicy):
    __doc__ = "CTDE policy for SB3's PPO; see the module docstring." + _CTDE_DOC


class CTDEMaskablePolicy(_CTDEFeedForward, MaskableActorCriticPolicy):
    __doc__ = "CTDE policy for sb3-contrib's MaskablePPO; see the module docstring." + _CTDE_DOC


class CTDERecurrentPolicy(CTDEMixin, RecurrentActorCriticPolicy):
    __doc__ = (
        "CTDE policy for sb3-contrib's RecurrentPPO: separate features extractors slice the observation "
        "before the actor's and the critic's LSTMs; the MLPs sit after them. See the module docstring."
        + _CTDE_DOC
        + "    :param lstm_hidden_size: hidden size of each LSTM\n"
    )

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Discrete,
        lr_schedule,
        ctde_mode: str = "mappo",
        critic_lr_scale: float = 5e-4 / 3e-4,
        normalize_value: bool = False,
        actor_net: tuple[int, ...] | list[int] = ACTOR_NET,
        critic_net: tuple[int, ...] | list[int] = CRITIC_NET,
        activation_fn: type[nn.Module] = nn.ReLU,
        lstm_hidden_size: int = 64,
        obs_extra: int = 0,
        **kwargs: Any,
    ) -> None:
        self._init_ctde(ctde_mode, critic_lr_scale, normalize_value, actor_net, critic_net, obs_extra)
        kwargs.pop("net_arch", None)
        for k in ("share_features_extractor", "shared_lstm", "enable_critic_lstm", "features_extractor_class"):
            kwargs.pop(k, None)
        self._obs_dim = int(np.prod(observation_space.shape))
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            activation_fn=activation_fn,
            lstm_hidden_size=lstm_hidden_size,
            share_features_extractor=False,
            shared_lstm=False,
            enable_critic_lstm=True,
            **kwargs,
        )
        # SB3 built both LSTMs on the full observation; rebuild them on the slices.
        sl = obs_slices(n_agents_from_obs_dim(self._obs_dim, obs_extra), obs_extra)
        r = reads(ctde_mode)
        self.pi_features_extractor = SliceExtractor(observation_space, [sl[k] for k in r["actor"]])
        self.vf_features_extractor = SliceExtractor(observation_space, [sl[k] for k in r["critic"]])
        self.features_extractor = self.pi_features_extractor
        n_layers = self.lstm_hidden_state_shape[0]
        self.lstm_actor = nn.LSTM(self.pi_features_extractor.features_dim, lstm_hidden_size, num_layers=n_layers, **self.lstm_kwargs)
        self.lstm_critic = nn.LSTM(self.vf_features_extractor.features_dim, lstm_hidden_size, num_layers=n_layers, **self.lstm_kwargs)
        self._register_value_norm()
        self._make_grouped_optimizer(lr_schedule(1))

    def _build_mlp_extractor(self) -> None:
        h = self.lstm_output_dim
        self.mlp_extractor = CTDEMlpExtractor(
            self._obs_dim, self.ctde_mode, self.actor_net, self.critic_net, self.activation_fn, actor_in=h, critic_in=h,
            obs_extra=self.obs_extra,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = self._ctde_constructor_parameters(super()._get_constructor_parameters())
        for k in ("share_features_extractor", "shared_lstm", "enable_critic_lstm", "features_extractor_class",
                  "features_extractor_kwargs"):
            data.pop(k, None)
        return data
