"""SB3 callbacks of FieldVision training: mission KPIs per rollout, held-out evaluation, the progress bar.

Scalars (TensorBoard and ``progress.csv`` of the run folder), namespaced so TensorBoard groups them:

- ``kpi/*``: means over the training episodes that ended during the last rollout (one per env copy
  and episode, not per drone): ``completion_rate``, ``on_time_rate``, ``deadline_violation``,
  ``battery_usage``, ``mean_latency``, ``episode_length``, ``team_episode_reward``,
  ``action_local`` / ``action_edge`` / ``action_cloud`` (shares over all drone-steps, percent),
  ``episodes``.
- ``eval/*``: the same KPIs on held-out seeds ``eval_seed_base + i`` (disjoint from training seeds,
  see :mod:`fv_sb3.env.layout`), ``eval/episode_reward_mean`` / ``_std`` being the team episode reward
  (TensorBoard also gets ``eval/episode_reward_mean_minus_std`` / ``_plus_std``, the band of its
  margin chart, :mod:`fv_sb3.dashboards.layout`).

The KPI and evaluation callbacks have ``get_state()`` / ``set_state()`` (their counters, the best
score, the evaluations so far), which a checkpoint saves so that a resumed run evaluates at the same
steps and keeps the same best model.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from fv_sb3.dashboards.layout import eval_band
from fv_sb3.io import atomic_path, atomic_write_json
from fv_sb3.training.run_folder import EVAL_CSV, append_csv_row

with warnings.catch_warnings():  # tqdm's rich bar, as SB3's progress bar (its experimental warning is noise)
    warnings.simplefilter("ignore")
    from tqdm import TqdmExperimentalWarning
    from tqdm.rich import tqdm

BEST_MODEL = "best_model.zip"
BEST_MODEL_JSON = "best_model.json"

KPI_KEYS = (
    "completion_rate",
    "on_time_rate",
    "deadline_violation",
    "battery_usage",
    "mean_latency",
    "episode_length",
)


def summarize_kpis(kpis: list[dict[str, Any]]) -> dict[str, float]:
    """Mean of the env's episode KPI dicts (``team_episode_reward`` from ``episode_reward``)."""
    out: dict[str, float] = {"episodes": float(len(kpis))}
    if not kpis:
        return out
    for k in KPI_KEYS:
        vals = [float(d[k]) for d in kpis if k in d]
        if vals:
            out[k] = float(np.mean(vals))
    rewards = [float(d["episode_reward"]) for d in kpis if "episode_reward" in d]
    if rewards:
        out["team_episode_reward"] = float(np.mean(rewards))
    for a in ("local", "edge", "cloud"):
        vals = [float(d["actions"][a]) for d in kpis if isinstance(d.get("actions"), dict) and a in d["actions"]]
        if vals:
            out[f"action_{a}"] = float(np.mean(vals))
    return out


EVAL_KEYS = (
    "completion_rate",
    "on_time_rate",
    "deadline_violation",
    "battery_usage",
    "mean_latency",
    "episode_length_mean",
    "episode_reward_mean",
    "episode_reward_std",
)
"""Keys of :func:`fv_sb3.evaluation.protocol.evaluate`'s result logged as ``eval/<key>`` (plus ``eval/action_*``)."""


class KPICallback(BaseCallback):
    """Logs ``kpi/*`` once per rollout from the ``kpi`` info of finished episodes."""

    def __init__(self) -> None:
        super().__init__()
        self._episodes: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        dones = self.locals.get("dones")
        if dones is None or not np.any(dones):
            return True
        for i in np.flatnonzero(dones):
            info = self.locals["infos"][i]
            if info.get("agent_index", 0) == 0 and "kpi" in info:  # one record per env copy
                self._episodes.append(info["kpi"])
        return True

    def _on_rollout_end(self) -> None:
        if not self._episodes:
            return
        for k, v in summarize_kpis(self._episodes).items():
            self.logger.record(f"kpi/{k}", v)
        self._episodes = []

    def get_state(self) -> dict[str, Any]:
        return {"n_calls": self.n_calls, "episodes": copy.deepcopy(self._episodes)}

    def set_state(self, state: Mapping[str, Any]) -> None:
        self.n_calls = int(state["n_calls"])
        self._episodes = copy.deepcopy(list(state["episodes"]))


class HeldOutEvalCallback(BaseCallback):
    """Evaluates the current policy every ``eval_freq`` simulator steps on held-out seeds.

    Results go to ``eval/*`` scalars, a line of ``eval.csv`` in the run folder, and
    ``model.last_eval`` (a dict with ``env_steps`` and the KPIs) so that a later callback, e.g. an
    Optuna pruning callback, can read them. The best policy by team episode reward is saved as
    ``best_model.zip`` (its evaluation in ``best_model.json``).

    :param eval_fn: ``eval_fn(model) -> dict`` of KPIs (see :func:`fv_sb3.training.session.evaluate_model`)
    :param eval_freq: simulator steps between evaluations (summed over env copies)
    :param n_copies: env copies (one callback step = ``n_copies`` simulator steps)
    :param n_agents: drones per copy (agent-steps = simulator steps * N)
    :param run_dir: where ``eval.csv`` and ``best_model.zip`` go (None: nowhere)
    """

    def __init__(
        self,
        eval_fn: Callable[[Any], dict[str, Any]],
        eval_freq: int,
        n_copies: int,
        n_agents: int,
        run_dir: str | Path | None = None,
    ) -> None:
        super().__init__()
        self.eval_fn = eval_fn
        self.every_calls = max(1, eval_freq // n_copies)
        self.n_agents = n_agents
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.best = -math.inf
        self.history: list[dict[str, Any]] = []

    def _on_step(self) -> bool:
        if self.n_calls % self.every_calls != 0:
            return True
        self.evaluate_now()
        return True

    def evaluate_now(self) -> dict[str, Any]:
        res = self.eval_fn(self.model)
        env_steps = self.num_timesteps // self.n_agents
        row = {"env_steps": env_steps, "timesteps": self.num_timesteps}
        for k in EVAL_KEYS:
            if k in res:
                row[k] = float(res[k])
        for a in ("local", "edge", "cloud"):
            if a in res.get("actions", {}):
                row[f"action_{a}"] = float(res["actions"][a])
        for k, v in row.items():
            if k not in ("env_steps", "timesteps"):
                self.logger.record(f"eval/{k}", v)
        eval_band(self.logger, row)
        self.history.append(row)
        self.model.last_eval = row  # type: ignore[attr-defined]
        if self.run_dir is not None:
            append_csv_row(self.run_dir / EVAL_CSV, row)
            reward = row.get("episode_reward_mean", -math.inf)
            if reward > self.best:
                self.best = reward
                with atomic_path(self.run_dir / BEST_MODEL) as tmp:
                    self.model.save(tmp)
                atomic_write_json(self.run_dir / BEST_MODEL_JSON, row)
        self.logger.dump(self.num_timesteps)
        return row

    def get_state(self) -> dict[str, Any]:
        """The step counter (the next evaluation is at the next multiple of ``every_calls``), the best
        reward, the evaluations so far (``eval.csv``'s rows)."""
        return {"n_calls": self.n_calls, "best": self.best, "history": copy.deepcopy(self.history)}

    def set_state(self, state: Mapping[str, Any]) -> None:
        self.n_calls = int(state["n_calls"])
        self.best = float(state["best"])
        self.history = copy.deepcopy(list(state["history"]))


class EnvStepsProgressBar(BaseCallback):
    """SB3's progress bar in simulator steps, from the steps done to the steps this run will have done.

    SB3's own bar counts to the ``total_timesteps`` asked for, while ``learn`` stops at the first whole
    rollout at or past it; this bar's total is that rollout's end, so a finished run ends at 100%.

    :param done: simulator steps done before this invocation (a resumed run)
    :param total: simulator steps done at the end (whole rollouts)
    :param n_copies: env copies (one callback step = ``n_copies`` simulator steps)
    """

    def __init__(self, done: int, total: int, n_copies: int) -> None:
        super().__init__()
        self.done, self.total, self.n_copies = int(done), int(total), int(n_copies)
        self.pbar: Any = None

    def _on_training_start(self) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", TqdmExperimentalWarning)
            self.pbar = tqdm(total=self.total, initial=self.done, unit="env steps")

    def _on_step(self) -> bool:
        self.pbar.update(self.n_copies)
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        if self.pbar is not None:
            self.pbar.refresh()
            self.pbar.close()
            self.pbar = None


__all__ = [
    "BEST_MODEL", "BEST_MODEL_JSON", "EVAL_KEYS", "KPI_KEYS", "EnvStepsProgressBar", "HeldOutEvalCallback",
    "KPICallback", "summarize_kpis",
]
