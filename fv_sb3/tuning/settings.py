"""What one tuning trial does (:class:`TuneSettings`), the objectives, and the default study name."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from fv_sb3.env.layout import TUNING_SEED_BASE
from fv_sb3.inputs import option

__all__ = [
    "MULTI_OBJECTIVE", "OBJECTIVES", "STUDY_VERSION", "TRIAL_SEED_BASE", "TuneSettings", "default_study_name",
]

TRIAL_SEED_BASE = 1_000
"""Run seed of a trial's k-th training run: ``TRIAL_SEED_BASE + k`` (the final comparison retrains with seeds 0..4)."""

OBJECTIVES: dict[str, tuple[str, str]] = {
    "reward": ("episode_reward_mean", "maximize"),
    "completion": ("completion_rate", "maximize"),
    "on_time": ("on_time_rate", "maximize"),
    "battery": ("battery_usage", "minimize"),
}
"""``--objective`` name -> (KPI key of :func:`fv_sb3.evaluation.protocol.evaluate`, direction)."""
MULTI_OBJECTIVE: tuple[tuple[str, str], ...] = (("completion_rate", "maximize"), ("battery_usage", "minimize"))
"""``--multi-objective``: completion (max) against battery usage (min)."""

STUDY_VERSION = "v3"
"""Suffix of the default study names. The studies of record in ``reports/hpo/`` are
``mappo_network_aware_reward`` and ``mappo_network_aware_reward_v2``; a run without ``--study-name``
starts (or continues) a ``_v3`` study of its own instead of adding trials to one of them."""


def default_study_name(method: str, scenario: str, objective: str, multi_objective: bool = False,
                       quick: bool = False) -> str:
    """``<method>_<scenario>_<objective>_v3`` (``mo`` for ``--multi-objective``; ``_quick`` appended for ``--quick``)."""
    tag = "mo" if multi_objective else objective
    return f"{method}_{scenario}_{tag}_{STUDY_VERSION}" + ("_quick" if quick else "")


@dataclass
class TuneSettings:
    """What one trial does (the objective's part of ``hpo/tune_reward.py``'s arguments). The fields with a check
    are declared with :func:`fv_sb3.inputs.option`; the script checks them from their declarations."""

    method: str = "mappo"
    """training method: mappo | ippo | cppo | mappo_masked | mappo_lstm"""
    scenario: str = "network_aware"
    """env preset (fv_sb3.env.list_presets()), or a scenario file NAME.yml (docs/extend.md); its default reward scores the trials"""
    env_overrides: dict[str, Any] = field(default_factory=dict)
    """env options of every trial on top of the preset (a scenario file's, --env-config's, --set's); recorded in the study,
    whose default name then carries the scenario's name (a study of other overrides is refused)"""
    env_steps: int = option(30_000, "simulator steps per training run (the full budget is 200000)", check="int>=1")
    seeds_per_trial: int = option(2, f"training runs per trial (run seeds {TRIAL_SEED_BASE} + k); the trial's value is "
                                  "their mean (at least 2 recommended)", check="int>=1")
    n_evaluations: int = option(4, "evaluations per training run (the last is its final value); the earlier ones are "
                                "reported to the pruner", check="int>=1")
    eval_episodes: int = option(10, f"episodes per evaluation (env seeds {TUNING_SEED_BASE} + i, sampled actions, default "
                                "reward)", check="int>=1")
    objective: str = option("reward", "reward (team episode reward) | completion | on_time | battery (usage, minimised); "
                            "see OBJECTIVES", choices=tuple(OBJECTIVES))
    multi_objective: bool = False
    """optimise completion (max) against battery usage (min) and report the Pareto front (no pruning)"""
    out: str = "runs/hpo/study"
    """output folder; trial runs go to out/trials/trial_<n>/seed_<k>"""
    n_envs: int | None = option(None, "env copies per run (None: the method's YAML, 8)", check="int>=1",
                                none="the method's YAML")
    tune_reward: bool = True
    """sample the reward weights (else: the default reward is also the training reward)"""
    tune_ppo: bool = True
    """sample PPO's hyperparameters (else: the method's YAML)"""
    tensorboard: bool = True
    """write each trial run's TensorBoard events"""

    @property
    def directions(self) -> list[str]:
        """Optuna directions of the study, one per objective value."""
        if self.multi_objective:
            return [d for _, d in MULTI_OBJECTIVE]
        return [OBJECTIVES[self.objective][1]]

    @property
    def metric_keys(self) -> list[str]:
        """KPI keys of :func:`fv_sb3.evaluation.protocol.evaluate` that make the trial's value(s)."""
        if self.multi_objective:
            return [k for k, _ in MULTI_OBJECTIVE]
        return [OBJECTIVES[self.objective][0]]
