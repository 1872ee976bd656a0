"""Running saved models: decentralized execution per drone, and the evaluation-protocol adapter.

- :class:`~fv_sb3.deploy.actor.DroneActor` (:mod:`fv_sb3.deploy.actor`) is what one drone carries for a
  MAPPO or IPPO policy: the actor MLP's weights as numpy arrays, acting from that drone's 16 local
  features alone (no SB3, no torch, no other drone's data).
- :func:`policy_from_model` turns any saved model (``.zip`` path or loaded model) into a policy object
  with the interface of :mod:`fv_sb3.evaluation.heuristics` (``obs_layout``, ``reset(env, seed=None)``,
  ``act(observations) -> actions``), so that :func:`fv_sb3.evaluation.protocol.evaluate` and
  ``experiments/evaluate.py --policy PATH.zip`` evaluate it like the heuristics. MAPPO and IPPO run
  through one :class:`DroneActor` per drone (``obs_layout="local"``); CPPO, the masked and the
  recurrent variants run the SB3 policy on the CTDE layout (CPPO needs the global state; the others
  read only the local slice in their actor, but need the env's action mask or an LSTM state).

Sampling uses a private numpy generator seeded by ``reset(env, seed)`` (the protocol passes the
episode's seed), so evaluation never touches torch's global random state.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from fv_sb3.deploy.actor import DroneActor, sample_actions
from fv_sb3.env import make_config
from fv_sb3.env.fieldvision import action_mask_bits
from fv_sb3.env.layout import ctde_obs_dim
from fv_sb3.env.obs_options import extra_names
from fv_sb3.marl.saved_models import ModelEnv, evaluation_overrides, load_model, policies_method


class ModelPolicy:
    """A saved model behind the evaluation-protocol interface (see the module docstring)."""

    def __init__(self, model: Any, deterministic: bool = False) -> None:
        self.model = model
        self.policy = model.policy
        self.deterministic = deterministic
        self.method = getattr(model, "fv_method", None) or policies_method(model.policy)
        self.name = self.method
        self.decentralized = self.method in ("mappo", "ippo")
        self.obs_layout = "local" if self.decentralized else "ctde"
        self._actors: list[DroneActor] = []
        self.rng = np.random.default_rng()
        self._env: Any = None
        self._lstm: Any = None
        self._starts: Any = None

    def reset(self, env: Any, seed: int | None = None) -> None:
        self._env = env
        self.rng = np.random.default_rng(seed)
        agents = list(env.possible_agents)
        if self.decentralized:
            seeds = np.random.SeedSequence(seed).spawn(len(agents))
            self._actors = [DroneActor.from_model(self.model, self.deterministic, s) for s in seeds]
        self._lstm = None
        self._starts = np.ones(len(agents), dtype=bool)

    def _masks(self, obs: np.ndarray) -> np.ndarray:
        env_masks = getattr(self._env, "_masks", None)
        if callable(env_masks):
            return np.asarray(env_masks(), dtype=bool)
        return np.stack([mask_from_local(o) for o in obs])

    @th.no_grad()
    def act(self, observations: dict[str, np.ndarray]) -> dict[str, int]:
        agents = list(observations)
        if self.decentralized:
            return {a: actor.act(observations[a]) for a, actor in zip(agents, self._actors, strict=False)}
        obs = np.stack([observations[a] for a in agents]).astype(np.float32)
        x = th.as_tensor(obs)
        if self.method == "mappo_masked":
            dist = self.policy.get_distribution(x, action_masks=self._masks(obs))
        elif self.method == "mappo_lstm":
            if self._lstm is None:
                shape = (self.policy.lstm_hidden_state_shape[0], len(agents), self.policy.lstm_hidden_state_shape[2])
                self._lstm = (th.zeros(shape), th.zeros(shape))
            dist, self._lstm = self.policy.get_distribution(x, self._lstm, th.as_tensor(self._starts, dtype=th.float32))
            self._starts[:] = False
        else:
            dist = self.policy.get_distribution(x)
        probs = dist.distribution.probs.cpu().numpy().astype(np.float64)
        acts = sample_actions(probs, self.rng, self.deterministic)
        return {a: int(u) for a, u in zip(agents, acts, strict=False)}


def mask_from_local(local: np.ndarray, battery_min: float = 0.01) -> np.ndarray:
    """The env's action mask rebuilt from a drone's local features (queue, battery, busy slots, link)."""
    queue, battery, busy, connected = local[0], local[4], local[6], local[12]
    bits = action_mask_bits(queue > 0, busy < 1.0 and battery > battery_min, connected > 0.5)
    return np.array(bits, dtype=bool)


def policy_from_model(path_or_model: str | Path | Any, deterministic: bool = False) -> ModelPolicy:
    """A saved model (``.zip`` path or loaded model) as an evaluation-protocol policy object.

    :param path_or_model: path of a model saved by :func:`fv_sb3.training.session.train`, or the model
    :param deterministic: take the most likely action (default: sample, as the paper)
    """
    if isinstance(path_or_model, (str, Path)):
        path_or_model = load_model(path_or_model)
    return ModelPolicy(path_or_model, deterministic=deterministic)


class ModelEnvMismatch(ValueError):
    """An evaluation env that a saved model cannot act in (its observation would have another size)."""


def evaluation_env(model: ModelEnv, scenario: str | None = None, overrides: Mapping[str, Any] | None = None,
                   name: str = "the model") -> tuple[str, dict[str, Any], str | None]:
    """The env to evaluate a saved model on: the scenario and env options it was trained with (the reward's
    coefficients dropped, :func:`fv_sb3.marl.saved_models.evaluation_overrides`), then ``scenario`` and ``overrides``
    where given (the command line's).

    A decentralized actor (MAPPO, IPPO, or any exported actor) reads each drone's 16 local features, so it
    runs on any fleet size (a note says it generalizes); a policy reading the CTDE observation (CPPO,
    masked, LSTM ``.zip``) needs the fleet size it was trained on.

    :param model: :func:`fv_sb3.marl.saved_models.model_env` of the model
    :param scenario: the scenario asked for (None: the model's)
    :param overrides: env options asked for (they win over the model's)
    :param name: the model's name in the messages (its ``--policy``)
    :return: ``(scenario, env_overrides, note)``; ``note`` is None unless the fleet size changes
    :raises ModelEnvMismatch: the model cannot act in that env (the message says why and what to change)
    """
    scenario = scenario or model.scenario
    env_overrides = {**evaluation_overrides(model.env_overrides), **dict(overrides or {})}
    cfg = make_config(scenario, **env_overrides)
    trained, asked = extra_names(model.env_overrides), extra_names(cfg)
    if trained != asked:
        raise ModelEnvMismatch(
            f"--policy {name}: the {model.method} model was trained with the observation option features "
            f"{', '.join(trained) or 'none'}, this env gives {', '.join(asked) or 'none'}: evaluate it with the "
            "observation options it was trained with (drop the --set obs_* / --env.obs_* overrides)")
    n = cfg.n_drones
    if n == model.n_drones:
        return scenario, env_overrides, None
    if model.obs_layout == "local":
        return scenario, env_overrides, (f"{name}: the {model.method} actor trained on {model.n_drones} drones "
                                         f"generalizes to {n} drones (each drone acts on its own 16 local features)")
    raise ModelEnvMismatch(
        f"--policy {name}: a {model.method} model reads the CTDE observation of {model.n_drones} drones "
        f"({ctde_obs_dim(model.n_drones)} features); this env has {n} drones ({ctde_obs_dim(n)} features): "
        f"evaluate it with n_drones={model.n_drones} (drop the --set n_drones / --env.n_drones override)")
