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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fv_sb3.inputs import allowed_words, is_allowed, not_allowed, option, read_yaml

HYPERPARAMS_DIR = Path(__file__).parent
"""Folder of the methods' YAMLs (``<method>.yml``)."""
LR_SCHEDULES = ("constant", "linear")
REWARD_MODES = ("team", "own")


@dataclass
class Hyperparams:
    """Hyperparameters of one method (the keys of ``fv_sb3/marl/hyperparams/<method>.yml``), each declared once
    (:func:`fv_sb3.inputs.option`: default, check, help)."""

    n_envs: int = option(8, "env copies; each gives N drone slots to SB3", check="int>=1")
    n_steps: int = option(128, "simulator steps per env copy per rollout", check="int>=1")
    batch_size: int = option(256, "minibatch size in agent-steps (slots)", check="int>=1")
    n_epochs: int = option(4, "passes over each rollout", check="int>=1")
    gamma: float = option(0.99, "discount factor", check="prob")
    gae_lambda: float = option(0.95, "GAE lambda", check="prob")
    clip_range: float = option(0.2, "PPO clip range", check="number>0")
    ent_coef: float = option(0.02, "entropy coefficient", check="number>=0")
    vf_coef: float = option(0.5, "value-loss coefficient", check="number>=0")
    max_grad_norm: float = option(0.5, "gradient clipping norm", check="number>0")
    actor_lr: float = option(3e-4, "actor learning rate (SB3's learning_rate)", check="number>0")
    critic_lr: float = option(5e-4, "critic learning rate (applied as a scale critic_lr / actor_lr on the critic's parameter group)",
                             check="number>0")
    lr_schedule: str = option("constant", "constant or linear (to 0 at the end); both rates follow it", choices=LR_SCHEDULES)
    normalize_advantage: bool = option(True, "normalise advantages per minibatch (SB3 default)", check="bool", allowed="true or false")
    normalize_value: bool = option(False, "the critic learns normalised returns (the MAPPO paper's value normalisation)",
                                  check="bool", allowed="true or false")
    actor_net: list[int] = option([128, 128], 'hidden sizes of the actor MLP (ReLU)', check="ints>0")
    critic_net: list[int] = option([256, 256], 'hidden sizes of the critic MLP (ReLU)', check="ints>0")
    ortho_init: bool = option(True, "SB3's orthogonal initialisation", check="bool", allowed="true or false")
    target_kl: float | None = option(None, "early-stop an update when the approximate KL exceeds 1.5 x this (None: never)",
                                    check="number>0", none="never stop early", allowed="a number > 0 or null (never stop early)")
    lstm_hidden_size: int = option(64, "mappo_lstm only: hidden size of the actor's and the critic's LSTM", check="int>=1")
    env_steps: int = option(200_000, "default training budget in simulator steps (TrainConfig.env_steps overrides)", check="int>=1")
    reward_mode: str = option("team", "team (shared reward, eq. 3) or own (each drone's reward); TrainConfig.reward_mode overrides",
                             choices=REWARD_MODES)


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
    """Check every hyperparameter as declared; the message names it, its value, what is allowed and ``where``."""
    w = f" (in {where} or the hyperparams overrides)"
    for f in dataclasses.fields(hp):
        if not is_allowed(getattr(hp, f.name), f.metadata):
            raise ValueError(not_allowed(f.name, getattr(hp, f.name), allowed_words(f.metadata), w))


__all__ = [
    "HYPERPARAMS_DIR", "HYPERPARAM_KEYS", "LR_SCHEDULES", "REWARD_MODES", "Hyperparams", "load_env_overrides",
    "load_hyperparams",
]
