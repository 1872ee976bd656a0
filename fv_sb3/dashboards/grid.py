"""The TensorBoard board of an ablation grid: ``<out>/<scenario>/tensorboard/``, rebuilt with the reports.

One TensorBoard run per row of the grid, read from the saved results (so ``--report-only`` rebuilds it):

- a learned method (``mappo``, ``ippo``, a configuration row ``<method>+NAME``, ...): for each held-out
  KPI of :data:`GRID_KPIS`, ``held-out/<kpi>`` the mean over its seeds of ``train/eval.csv`` against env
  steps, with ``held-out/<kpi>/low`` and ``/high`` the 95% Student-t interval over seeds (the bands
  of ``fig4_learning_curves.png``, :func:`fv_sb3.analysis.stats.t_interval`), at the steps every seed reached;
- a heuristic ``heuristic_<name>``: its held-out KPIs as flat lines (interval = the value) over the same
  env steps;
- ``table3``: Table III (``table3.md``) as text, and the Custom Scalars layout: one margin chart per KPI
  with every row of the grid in it.

Every event has wall time 0 and the file names are fixed (:mod:`fv_sb3.dashboards.events`): a rebuild
from the same results writes the same bytes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from torch.utils.tensorboard.summary import custom_scalars, scalar, text

from fv_sb3.analysis.stats import t_interval
from fv_sb3.dashboards.events import EventLog, replace_board
from fv_sb3.study.jobs import study_dir

GRID_BOARD = "tensorboard"
"""Folder of the board in a study's folder ``<out>/<scenario>/``."""
GRID_KPIS = {
    "completion_rate": "completion %",
    "on_time_rate": "on-time %",
    "battery_usage": "battery usage %",
    "episode_reward_mean": "team episode reward",
    "mean_latency": "latency, mean steps per chunk",
    "deadline_violation": "deadline violation %",
    "action_local": "action share local %",
    "action_edge": "action share edge %",
    "action_cloud": "action share cloud %",
}
"""``eval.csv`` column -> chart title."""


def grid_layout(scenario: str) -> dict[str, dict[str, list[Any]]]:
    """One margin chart per KPI, each holding every run of the board."""
    category = (f"grid {scenario}: held-out KPIs vs env steps (mean and 95% t-interval over seeds; heuristics flat)")
    return {category: {f"{title} (grid)": ["Margin", [f"held-out/{k}", f"held-out/{k}/low", f"held-out/{k}/high"]]
                       for k, title in GRID_KPIS.items()}}


def _heuristic_kpis(kpis: Mapping[str, Any]) -> dict[str, float]:
    out = {k: float(kpis[k]) for k in GRID_KPIS if isinstance(kpis.get(k), (int, float))}
    for a in ("local", "edge", "cloud"):
        share = (kpis.get("actions") or {}).get(a)
        if isinstance(share, (int, float)):
            out[f"action_{a}"] = float(share)
    return out


def _curves(learning_curves: Callable[..., Any], out: Path, scenario: str, method: str, seeds: list[int]):
    """(env steps, seeds x steps x KPIs, the KPIs read) of a learned row, or None without ``eval.csv`` files."""
    for columns in (tuple(GRID_KPIS), ("completion_rate", "episode_reward_mean")):
        try:
            lc = learning_curves(out, scenario, method, seeds, columns=columns)
        except KeyError:  # an eval.csv without some column
            continue
        return None if lc is None else (*lc, columns)
    return None


def write_grid_board(out: str | Path, scenario: str, res: Mapping[str, Any], learning_curves: Callable[..., Any],
                     table3_md: str = "") -> Path | None:
    """Rebuild ``<out>/<scenario>/tensorboard/`` from the loaded results ``res`` (:func:`fv_sb3.study.grid.load_results`)
    and the Table III text; None (nothing written) when the grid has no learning curve and no heuristic.

    :param learning_curves: :func:`fv_sb3.analysis.reports.learning_curves` (the reader of ``eval.csv`` files the reports use)"""
    out = Path(out)
    runs: dict[str, EventLog] = {}
    lo, hi = None, None
    for method in sorted(res["train"]):
        lc = _curves(learning_curves, out, scenario, method, sorted(res["train"][method]))
        if lc is None:
            continue
        steps, data, columns = lc
        log = EventLog()
        for j, kpi in enumerate(columns):
            mean, low, high = t_interval(data[:, :, j])
            for i, s in enumerate(steps):
                for tag, v in ((f"held-out/{kpi}", mean[i]), (f"held-out/{kpi}/low", low[i]),
                               (f"held-out/{kpi}/high", high[i])):
                    log.add(scalar(tag, float(v)), int(s))
        runs[method] = log
        lo = int(steps[0]) if lo is None else min(lo, int(steps[0]))
        hi = int(steps[-1]) if hi is None else max(hi, int(steps[-1]))
    for name in sorted(res["heuristic"]):
        log = EventLog()
        for kpi, v in _heuristic_kpis(res["heuristic"][name].get("kpis", {})).items():
            for s in sorted({lo if lo is not None else 0, hi if hi is not None else 1}):
                for tag in (f"held-out/{kpi}", f"held-out/{kpi}/low", f"held-out/{kpi}/high"):
                    log.add(scalar(tag, v), s)
        runs[f"heuristic_{name}"] = log
    if not runs:
        return None
    head = EventLog()
    head.add(custom_scalars(grid_layout(scenario)))
    if table3_md:
        head.add(text("Table III", table3_md))
    runs["table3"] = head
    return replace_board(study_dir(out, scenario) / GRID_BOARD, runs)


__all__ = ["GRID_BOARD", "GRID_KPIS", "grid_layout", "write_grid_board"]
