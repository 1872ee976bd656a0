"""The search space: pure Optuna sampler functions of a trial (rl-baselines3-zoo's ``sample_ppo_params`` style).

:func:`sample_reward_params` returns env-option overrides of the reward and :func:`sample_ppo_params`
:class:`~fv_sb3.training.session.Hyperparams` overrides; transformed values (``w_energy = 1 - w_latency``, layer
lists, the batch size after its constraint) are recorded with ``trial.set_user_attr``.
"""

from __future__ import annotations

from typing import Any

import optuna

__all__ = [
    "ACTOR_WIDTHS", "BATCH_CHOICES", "CLIP_CHOICES", "CRITIC_WIDTHS", "DEFAULT_PARAMS", "GAE_CHOICES",
    "N_STEPS_CHOICES", "REWARD_SPACE", "default_trial_params", "sample_ppo_params", "sample_reward_params",
]

REWARD_SPACE: dict[str, tuple[float, float, bool]] = {
    # env option: (low, high, log scale); defaults (Table II) are inside every range
    "reward_local": (4.0, 20.0, False),
    "penalty_slow_drone": (0.0, 5.0, False),
    "delay_coef": (0.1, 1.5, False),
    "delay_cap": (1.0, 10.0, False),
    "reward_offload": (2.0, 16.0, False),
    "priority_coef": (0.5, 5.0, False),
    "wait_coef": (0.0, 0.3, False),
    "cloud_cost": (1.0, 10.0, False),
    "penalty_transfer_failed": (5.0, 30.0, False),
    "penalty_invalid": (0.1, 5.0, True),
    "queue_coef": (0.02, 0.5, True),
    "battery_coef": (0.1, 2.0, True),
    "penalty_battery_empty": (2.0, 20.0, False),
    "reward_task_complete": (10.0, 80.0, False),
    "penalty_deadline_miss": (10.0, 60.0, False),
    "w_latency": (0.2, 0.8, False),
}
"""The Table II coefficients and the eq. 3 weight w_L (w_E = 1 - w_L) that the reward sampler draws."""

N_STEPS_CHOICES = (64, 128, 256, 512)
BATCH_CHOICES = (64, 128, 256, 512, 1024)
ACTOR_WIDTHS = (64, 128, 256)
CRITIC_WIDTHS = (64, 128, 256, 512)
GAE_CHOICES = (0.9, 0.92, 0.95, 0.98, 0.99, 1.0)
CLIP_CHOICES = (0.1, 0.2, 0.3, 0.4)

DEFAULT_PARAMS: dict[str, Any] = {
    "reward_local": 10.0, "penalty_slow_drone": 2.0, "delay_coef": 0.5, "delay_cap": 5.0, "reward_offload": 8.0,
    "priority_coef": 2.0, "wait_coef": 0.1, "cloud_cost": 5.0, "penalty_transfer_failed": 15.0,
    "penalty_invalid": 1.0, "queue_coef": 0.1, "battery_coef": 0.5, "penalty_battery_empty": 10.0,
    "reward_task_complete": 40.0, "penalty_deadline_miss": 30.0, "w_latency": 0.5,
    "actor_lr": 3e-4, "critic_lr": 5e-4, "n_epochs": 4, "batch_size": 256, "n_steps": 128, "ent_coef": 0.02,
    "gae_lambda": 0.95, "clip_range": 0.2, "actor_width": 128, "critic_width": 256,
}
"""The paper's defaults (Table II, Section V-D) as raw trial parameters: enqueued as trial 0 of a new study."""


def default_trial_params(tune_reward: bool = True, tune_ppo: bool = True) -> dict[str, Any]:
    """The part of :data:`DEFAULT_PARAMS` that the trials sample (the reward weights, PPO's, or both)."""
    return {k: v for k, v in DEFAULT_PARAMS.items() if (tune_reward if k in REWARD_SPACE else tune_ppo)}


def sample_reward_params(trial: optuna.Trial) -> dict[str, float]:
    """Env-option overrides of the reward: Table II coefficients and the eq. 3 weights.

    ``w_latency`` is sampled, ``w_energy = 1 - w_latency`` is derived (and recorded as a user attr).
    """
    out: dict[str, float] = {}
    for name, (low, high, log) in REWARD_SPACE.items():
        out[name] = float(trial.suggest_float(name, low, high, log=log))
    out["w_energy"] = 1.0 - out["w_latency"]
    trial.set_user_attr("w_energy", out["w_energy"])
    return out


def sample_ppo_params(trial: optuna.Trial, n_envs: int = 8, n_agents: int = 4) -> dict[str, Any]:
    """:class:`~fv_sb3.training.session.Hyperparams` overrides of PPO (zoo-style ``sample_ppo_params``).

    Log-scale learning rates and entropy coefficient; rollout length, batch size, GAE lambda, clip
    range and layer widths from categoricals (two hidden layers each). The minibatch is at most one
    rollout: ``batch_size <= n_envs * n_steps * n_agents`` (agent-steps); the value used is recorded
    as the user attr ``batch_size``, the layer lists as ``actor_net`` / ``critic_net``.
    """
    n_steps = trial.suggest_categorical("n_steps", N_STEPS_CHOICES)
    batch = trial.suggest_categorical("batch_size", BATCH_CHOICES)
    batch_used = min(int(batch), int(n_envs * n_steps * n_agents))
    actor_w = trial.suggest_categorical("actor_width", ACTOR_WIDTHS)
    critic_w = trial.suggest_categorical("critic_width", CRITIC_WIDTHS)
    out: dict[str, Any] = {
        "actor_lr": float(trial.suggest_float("actor_lr", 1e-5, 3e-3, log=True)),
        "critic_lr": float(trial.suggest_float("critic_lr", 1e-5, 3e-3, log=True)),
        "n_epochs": int(trial.suggest_int("n_epochs", 2, 10)),
        "batch_size": batch_used,
        "n_steps": int(n_steps),
        "ent_coef": float(trial.suggest_float("ent_coef", 1e-4, 0.1, log=True)),
        "gae_lambda": float(trial.suggest_categorical("gae_lambda", GAE_CHOICES)),
        "clip_range": float(trial.suggest_categorical("clip_range", CLIP_CHOICES)),
        "actor_net": [int(actor_w)] * 2,
        "critic_net": [int(critic_w)] * 2,
    }
    trial.set_user_attr("batch_size", batch_used)
    trial.set_user_attr("actor_net", out["actor_net"])
    trial.set_user_attr("critic_net", out["critic_net"])
    return out
