"""The Custom Scalars layout of a training run, and the band of its held-out reward.

TensorBoard's Custom Scalars dashboard shows :data:`RUN_LAYOUT`, three categories of charts titled by
the KPI first ("completion %", "battery usage %", ...), so that typing a KPI in the dashboard's
filter finds it in every category:

- held-out KPIs (``eval/*``, the episodes of :class:`~fv_sb3.training.callbacks.HeldOutEvalCallback`); the team
  episode reward as a margin chart, mean with mean - std and mean + std over the episodes
  (``eval/episode_reward_mean_minus_std`` / ``_plus_std``, TensorBoard only);
- training KPIs (``kpi/*``, the episodes that ended during the last rollout, and ``rollout/*``);
- PPO's losses and diagnostics (``train/*``, ``time/fps``).

Every scalar of a run's TensorBoard events is indexed by env steps (simulator steps summed over the env
copies), as ``eval.csv`` and the grid's board are; SB3's own timesteps (env steps x drones) stay in
``progress.csv``'s ``time/total_timesteps``. The chart titles say so.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat

X_AXIS = "x: env steps"

EVAL_BAND = ("episode_reward_mean_minus_std", "episode_reward_mean_plus_std")
"""``eval/`` scalars (TensorBoard only) bounding the held-out team episode reward's margin chart."""


def _lines(*tags: str) -> list[Any]:
    return ["Multiline", [f"^{t}$" for t in tags]]


def _kpi_charts(prefix: str, where: str, reward: list[Any], episode_length: str) -> dict[str, list[Any]]:
    return {
        f"completion % ({where})": _lines(f"{prefix}/completion_rate"),
        f"on-time % and deadline violation % ({where})": _lines(f"{prefix}/on_time_rate", f"{prefix}/deadline_violation"),
        f"battery usage % ({where})": _lines(f"{prefix}/battery_usage"),
        f"team episode reward ({where})": reward,
        f"latency, mean steps per chunk ({where})": _lines(f"{prefix}/mean_latency"),
        f"action shares %: local, edge, cloud ({where})": _lines(
            f"{prefix}/action_local", f"{prefix}/action_edge", f"{prefix}/action_cloud"),
        f"episode length, steps ({where})": _lines(f"{prefix}/{episode_length}"),
    }


RUN_LAYOUT: dict[str, dict[str, list[Any]]] = {
    f"held-out KPIs (eval/*; {X_AXIS})": _kpi_charts(
        "eval", "held-out",
        ["Margin", ["eval/episode_reward_mean", *(f"eval/{k}" for k in EVAL_BAND)]],
        "episode_length_mean"),
    f"training KPIs (kpi/*, rollout/*; {X_AXIS})": {
        **_kpi_charts("kpi", "training", _lines("kpi/team_episode_reward"), "episode_length"),
        "episode reward per drone slot (SB3 rollout)": _lines("rollout/ep_rew_mean"),
        "finished episodes per rollout (training)": _lines("kpi/episodes"),
    },
    f"PPO losses and diagnostics (train/*; {X_AXIS})": {
        "losses: total, policy gradient, value, entropy": _lines(
            "train/loss", "train/policy_gradient_loss", "train/value_loss", "train/entropy_loss"),
        "approx KL": _lines("train/approx_kl"),
        "clip fraction": _lines("train/clip_fraction"),
        "explained variance": _lines("train/explained_variance"),
        "learning rate and clip range": _lines("train/learning_rate", "train/clip_range"),
        "throughput, agent-steps/s": _lines("time/fps"),
    },
}
"""Category -> chart title -> ``["Multiline", [tag regexes]]`` or ``["Margin", [mean, lower, upper]]``."""


def tensorboard_writer(logger: Logger) -> Any:
    """The ``SummaryWriter`` of ``logger``'s TensorBoard output, or None when it writes none."""
    for fmt in logger.output_formats:
        if isinstance(fmt, TensorBoardOutputFormat):
            return fmt.writer
    return None


def eval_band(logger: Logger, row: Mapping[str, Any]) -> None:
    """Record the held-out reward's mean -/+ std (``eval/`` :data:`EVAL_BAND`) for TensorBoard only, when
    ``logger`` writes TensorBoard events (``progress.csv`` and stdout leave them out)."""
    if tensorboard_writer(logger) is None or "episode_reward_mean" not in row or "episode_reward_std" not in row:
        return
    mean, std = float(row["episode_reward_mean"]), float(row["episode_reward_std"])
    for key, value in zip(EVAL_BAND, (mean - std, mean + std), strict=True):
        logger.record(f"eval/{key}", value, exclude=("stdout", "log", "json", "csv"))


__all__ = ["EVAL_BAND", "RUN_LAYOUT", "X_AXIS", "eval_band", "tensorboard_writer"]
