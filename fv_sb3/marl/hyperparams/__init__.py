"""The hyperparameter schema of FieldVision training: one :class:`Hyperparams` field per key of the YAMLs.

``fv_sb3/marl/hyperparams/<method>.yml`` holds a ``default:`` block and optional per-scenario blocks
(rl-baselines3-zoo style), and optionally an ``env_overrides:`` block of env options applied to
training (e.g. the tuned reward weights of ``hpo/tune_reward.py``'s ``best.yaml``).
:func:`load_hyperparams` merges the default block, the scenario's block and explicit overrides, and
validates the result; every error names the file, the key, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fv_sb3.inputs import not_allowed, read_yaml

HYPERPARAMS_DIR = Path(__file__).parent
"""Folder of the methods' YAMLs (``<method>.yml``)."""
LR_SCHEDULES = ("constant", "linear")
REWARD_MODES = ("team", "own")


@dataclass
class Hyperparams:
    """Hyperparameters of one method (the keys of ``fv_sb3/marl/hyperparams/<method>.yml``)."""

    n_envs: int = 8
    """env copies; each gives N drone slots to SB3"""
    n_steps: int = 128
    """simulator steps per env copy per rollout"""
    batch_size: int = 256
    """minibatch size in agent-steps (slots)"""
    n_epochs: int = 4
    """passes over each rollout"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip_range: float = 0.2
    """PPO clip range"""
    ent_coef: float = 0.02
    """entropy coefficient"""
    vf_coef: float = 0.5
    """value-loss coefficient"""
    max_grad_norm: float = 0.5
    """gradient clipping norm"""
    actor_lr: float = 3e-4
    """actor learning rate (SB3's learning_rate)"""
    critic_lr: float = 5e-4
    """critic learning rate (applied as a scale critic_lr / actor_lr on the critic's parameter group)"""
    lr_schedule: str = "constant"
    """constant or linear (to 0 at the end); both rates follow it"""
    normalize_advantage: bool = True
    """normalise advantages per minibatch (SB3 default)"""
    normalize_value: bool = False
    """the critic learns normalised returns (the MAPPO paper's value normalisation)"""
    actor_net: list[int] = field(default_factory=lambda: [128, 128])
    """hidden sizes of the actor MLP (ReLU)"""
    critic_net: list[int] = field(default_factory=lambda: [256, 256])
    """hidden sizes of the critic MLP (ReLU)"""
    ortho_init: bool = True
    """SB3's orthogonal initialisation"""
    target_kl: float | None = None
    """early-stop an update when the approximate KL exceeds 1.5 x this (None: never)"""
    lstm_hidden_size: int = 64
    """mappo_lstm only: hidden size of the actor's and the critic's LSTM"""
    env_steps: int = 200_000
    """default training budget in simulator steps (TrainConfig.env_steps overrides)"""
    reward_mode: str = "team"
    """team (shared reward, eq. 3) or own (each drone's reward); TrainConfig.reward_mode overrides"""


HYPERPARAM_KEYS = tuple(f.name for f in dataclasses.fields(Hyperparams))


def load_hyperparams(
    method: str, scenario: str = "network_aware", file: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> Hyperparams:
    """Hyperparameters of ``method``: the YAML's ``default`` block, then its ``scenario`` block, then ``overrides``.

    :param file: a YAML replacing ``fv_sb3/marl/hyperparams/<method>.yml`` (same format)
    """
    path = Path(file) if file is not None else HYPERPARAMS_DIR / f"{method}.yml"
    data = read_yaml(path, "hyperparameter file") or {}
    if not isinstance(data, dict) or "default" not in data:
        raise ValueError(f"hyperparameter file {path}: expected a mapping with a 'default:' block (and optional per-scenario blocks)")
    merged: dict[str, Any] = {}
    for name, block in (("default", data.get("default")), (scenario, data.get(scenario)), (None, overrides)):
        block = block or {}
        if not isinstance(block, Mapping):
            raise ValueError(f"hyperparameter file {path}: the '{name}:' block must be a mapping of key: value")
        for k, v in block.items():
            if k not in HYPERPARAM_KEYS:
                close = difflib.get_close_matches(str(k), HYPERPARAM_KEYS, n=1)
                hint = f" Did you mean {close[0]!r}?" if close else ""
                raise ValueError(f"unknown hyperparameter {k!r} (in {path} or overrides); allowed: {', '.join(HYPERPARAM_KEYS)}.{hint}")
            merged[k] = v
    hp = Hyperparams(**merged)
    validate_hyperparams(hp, str(path))
    return hp


def load_env_overrides(file: str | Path | None) -> dict[str, Any]:
    """The ``env_overrides:`` block of a hyperparameter YAML (e.g. the tuned reward weights of
    ``hpo/tune_reward.py``'s ``best.yaml``): env options applied to training, ``{}`` if absent."""
    if file is None:
        return {}
    data = read_yaml(file, "hyperparameter file") or {}
    block = (data.get("env_overrides") if isinstance(data, Mapping) else None) or {}
    if not isinstance(block, Mapping):
        raise ValueError(f"hyperparameter file {file}: 'env_overrides:' must be a mapping of env option -> value")
    return dict(block)


def validate_hyperparams(hp: Hyperparams, where: str) -> None:
    w = f" (in {where} or the hyperparams overrides)"
    for k in ("n_envs", "n_steps", "batch_size", "n_epochs", "env_steps", "lstm_hidden_size"):
        v = getattr(hp, k)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(not_allowed(k, v, "an integer >= 1", w))
    for k in ("actor_lr", "critic_lr", "clip_range", "max_grad_norm"):
        v = getattr(hp, k)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not v > 0:
            raise ValueError(not_allowed(k, v, "a number > 0", w))
    for k in ("gamma", "gae_lambda"):
        v = getattr(hp, k)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0 <= v <= 1:
            raise ValueError(not_allowed(k, v, "a number in [0, 1]", w))
    for k in ("ent_coef", "vf_coef"):
        v = getattr(hp, k)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or v < 0:
            raise ValueError(not_allowed(k, v, "a number >= 0", w))
    if hp.lr_schedule not in LR_SCHEDULES:
        raise ValueError(not_allowed("lr_schedule", hp.lr_schedule, ", ".join(LR_SCHEDULES), w))
    if hp.reward_mode not in REWARD_MODES:
        raise ValueError(not_allowed("reward_mode", hp.reward_mode, ", ".join(REWARD_MODES), w))
    for k in ("normalize_advantage", "normalize_value", "ortho_init"):
        if not isinstance(getattr(hp, k), bool):
            raise ValueError(not_allowed(k, getattr(hp, k), "true or false", w))
    if hp.target_kl is not None and (not isinstance(hp.target_kl, (int, float)) or isinstance(hp.target_kl, bool)
                                     or not hp.target_kl > 0):
        raise ValueError(not_allowed("target_kl", hp.target_kl, "a number > 0 or null (never stop early)", w))
    for k in ("actor_net", "critic_net"):
        v = getattr(hp, k)
        if not isinstance(v, (list, tuple)) or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v):
            raise ValueError(not_allowed(k, v, "a list of positive integers", w))


__all__ = [
    "HYPERPARAMS_DIR", "HYPERPARAM_KEYS", "LR_SCHEDULES", "REWARD_MODES", "Hyperparams", "load_env_overrides",
    "load_hyperparams",
]
