"""The TensorBoard board of a tuning study: one HParams session per Optuna trial.

:func:`write_study_board` rebuilds ``<out>/tensorboard/`` from the study's storage, so it holds every
trial however it ran (one process, worker processes, ``--launcher ray``, several resumed runs):

- ``tensorboard/study/``: the HParams experiment (the sampled parameters, ``state`` and the metrics) and
  the study's ``summary.md`` as text;
- ``tensorboard/trial_<n>/``: the session of trial ``n``: its sampled parameters and ``state``
  (COMPLETE, PRUNED, FAIL or RUNNING) as hyperparameters, ``objective/<kpi>`` (its value or values),
  ``objective/intermediate`` at each step reported to the pruner, ``trial/<kpi>`` (means over its seeds
  of the held-out KPIs, and ``trial/completion_per_battery``, completion % per battery usage %).
  The session status is success for a complete trial, failure for a failed one, unknown for a pruned
  one (its ``state`` says PRUNED) and running for one still running.

Wall times are the trial's own (its start and end as Optuna recorded them), so a rebuild of an unchanged
study writes the same files. ``tensorboard --logdir <out>`` shows the board next to the trial runs'
own scalars (``<out>/trials/``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState
from torch.utils.tensorboard.summary import scalar, text

from fv_sb3.dashboards.events import EventLog, replace_board
from fv_sb3.dashboards.hparams import (
    experiment_summary,
    hparam_value,
    session_end_summary,
    session_start_summary,
)

STUDY_BOARD = "tensorboard"
"""Folder of the board in a study's output folder."""
TRIAL_KPIS = ("completion_rate", "battery_usage", "on_time_rate", "episode_reward_mean")
"""Held-out KPIs of a trial's ``per_seed`` user attr, averaged into ``trial/<kpi>``."""
_STATUS = {TrialState.COMPLETE: "success", TrialState.FAIL: "failure", TrialState.PRUNED: "unknown",
           TrialState.RUNNING: "running"}


def _time(t: Any, default: float) -> float:
    return t.timestamp() if t is not None else default


def trial_hparams(trial: FrozenTrial) -> dict[str, bool | float | str]:
    """A trial's HParams: ``trial`` (its number), ``state`` and every sampled parameter."""
    out: dict[str, Any] = {"trial": trial.number, "state": trial.state.name}
    out.update(sorted(trial.params.items()))
    return {k: hparam_value(v) for k, v in out.items()}


def trial_metrics(trial: FrozenTrial, metric_keys: list[str]) -> dict[str, float]:
    """The final metrics of a trial: its objective value(s) and the means over its seeds (``per_seed``)."""
    out: dict[str, float] = {}
    if trial.values is not None:
        for k, v in zip(metric_keys, trial.values, strict=False):
            out[f"objective/{k}"] = float(v)
    seeds = [s for s in trial.user_attrs.get("per_seed", []) if isinstance(s, Mapping)]
    for k in TRIAL_KPIS:
        vals = [float(s[k]) for s in seeds if isinstance(s.get(k), (int, float))]
        if vals:
            out[f"trial/{k}"] = sum(vals) / len(vals)
    if out.get("trial/battery_usage", 0.0) > 0 and "trial/completion_rate" in out:
        out["trial/completion_per_battery"] = out["trial/completion_rate"] / out["trial/battery_usage"]
    return {k: v for k, v in out.items() if math.isfinite(v)}


def study_metrics(metric_keys: list[str]) -> list[tuple[str, str]]:
    """The metrics of the study's HParams table."""
    return ([(f"objective/{k}", f"the trial's objective value: mean {k} over its seeds") for k in metric_keys]
            + [("objective/intermediate", "the last value reported to the pruner")]
            + [(f"trial/{k}", f"mean held-out {k} over the trial's seeds") for k in TRIAL_KPIS]
            + [("trial/completion_per_battery", "trial/completion_rate / trial/battery_usage")])


def trial_events(trial: FrozenTrial, metric_keys: list[str]) -> EventLog:
    """The session of one trial (see the module docstring)."""
    start = _time(trial.datetime_start, 0.0)
    end = _time(trial.datetime_complete, start)
    log = EventLog(start)
    log.add(session_start_summary(trial_hparams(trial), start, group=f"trial_{trial.number:04d}"), 0, start)
    steps = sorted(trial.intermediate_values)
    last = steps[-1] if steps else 0
    for s in steps:
        v = float(trial.intermediate_values[s])
        if math.isfinite(v):
            wall = start + (end - start) * (s + 1) / (last + 2)
            log.add(scalar("objective/intermediate", v), s, wall)
    final_step = last + 1 if steps else 0
    for tag, v in trial_metrics(trial, metric_keys).items():
        log.add(scalar(tag, v), final_step, end)
    status = _STATUS.get(trial.state)
    if status is not None and trial.state != TrialState.RUNNING:
        log.add(session_end_summary(status, end), final_step, end)
    return log


def write_study_board(study: optuna.Study, out: str | Path, metric_keys: list[str], summary_md: str = "") -> Path:
    """Rebuild ``<out>/tensorboard/`` from ``study``'s trials (WAITING ones left out); return the folder."""
    trials = [t for t in study.get_trials(deepcopy=False) if t.state != TrialState.WAITING]
    runs: dict[str, EventLog] = {}
    created = min((_time(t.datetime_start, 0.0) for t in trials), default=0.0)
    head = EventLog(created)
    names: dict[str, bool | float | str] = {}
    for t in trials:
        names.update({k: v for k, v in trial_hparams(t).items() if k not in names})
    head.add(experiment_summary(names, study_metrics(metric_keys), created), 0, created)
    if summary_md:
        head.add(text("study summary", summary_md), 0, created)
    runs["study"] = head
    for t in trials:
        runs[f"trial_{t.number:04d}"] = trial_events(t, metric_keys)
    return replace_board(Path(out) / STUDY_BOARD, runs)


__all__ = ["STUDY_BOARD", "TRIAL_KPIS", "study_metrics", "trial_events", "trial_hparams", "trial_metrics", "write_study_board"]
