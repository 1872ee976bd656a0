"""The planning front of a study: the planning references evaluated over a sweep of the objective's weight.

Each point is one planning reference (``planner`` or ``oracle``, :mod:`fv_sb3.evaluation.planner`) with the
``kpi`` objective at one ``weight`` (battery points one completion point is worth), evaluated under the
heuristics' protocol (episode ``i`` on env seed ``seed + i``). A point's result is written atomically to
``<out>/<study>/planning_front/<method>_w<weight>/result.json`` with its settings, the machine and its cost
per decision; a rerun skips the points whose result exists with the same settings, so an interrupted
sweep resumes where it stopped. :func:`load_front` reads them back for the trade-off report
(:mod:`fv_sb3.analysis.tradeoff`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fv_sb3.evaluation.planner import PLANNERS, PlannerSettings, make_planner
from fv_sb3.evaluation.protocol import evaluate
from fv_sb3.io import atomic_write_json
from fv_sb3.machine import machine_info
from fv_sb3.study.jobs import RESULT, study_dir

__all__ = ["FRONT_DIR", "DEFAULT_WEIGHTS", "front_point_dir", "load_front", "run_front"]

FRONT_DIR = "planning_front"
"""The folder of a study holding its planning front's points."""
DEFAULT_WEIGHTS: tuple[float, ...] = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0)
"""The weights of the sweep by default."""


def front_point_dir(out: str | Path, scenario: str, method: str, weight: float) -> Path:
    """The folder of one point of the front."""
    return study_dir(out, scenario) / FRONT_DIR / f"{method}_w{weight:g}"


def _point_settings(method: str, scenario: str, settings: PlannerSettings, episodes: int, seed: int,
                    env_overrides: Mapping[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps({"method": method, "scenario": scenario, "episodes": episodes, "seed": seed,
                                  "env_overrides": dict(env_overrides), "planner": dataclasses.asdict(settings)},
                                 default=str))


def _recorded(folder: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((folder / RESULT).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("status") == "finished" else None


def run_front(out: str | Path, scenario: str, methods: Sequence[str] = PLANNERS,
              weights: Sequence[float] = DEFAULT_WEIGHTS, episodes: int = 30, seed: int = 42,
              horizon: int = PlannerSettings.horizon, env_overrides: Mapping[str, Any] | None = None,
              log: Any = print) -> list[Path]:
    """Evaluate every (method, weight) point not yet recorded with these settings; return the points' folders.

    :param log: called with one line per point (``print`` by default; None for silence)
    :raises ValueError: an unknown method or invalid settings
    """
    overrides = dict(env_overrides or {})
    folders = []
    for method in methods:
        if method not in PLANNERS:
            raise ValueError(f"unknown planning reference {method!r}; choose one of: {', '.join(PLANNERS)}")
        for w in weights:
            st = PlannerSettings(horizon=horizon, objective="kpi", weight=float(w))
            problem = st.problem()
            if problem:
                raise ValueError(f"planning front: {problem}")
            folder = front_point_dir(out, scenario, method, float(w))
            folders.append(folder)
            wanted = _point_settings(method, scenario, st, episodes, seed, overrides)
            old = _recorded(folder)
            if old is not None and old.get("settings") == wanted:
                if log:
                    log(f"{method} w={w:g}: recorded, skipped")
                continue
            t0 = time.perf_counter()
            policy = make_planner(method, st)
            kpis = dict(evaluate(policy, scenario=scenario, episodes=episodes, seed=seed, env_overrides=overrides))
            per_episode = kpis.pop("per_episode")
            wall = time.perf_counter() - t0
            folder.mkdir(parents=True, exist_ok=True)
            atomic_write_json(folder / RESULT, {"settings": wanted, "machine": machine_info(), "kpis": kpis,
                                                "per_episode": per_episode, "planning": policy.record(),
                                                "wall_s": wall, "status": "finished"})
            if log:
                log(f"{method} w={w:g}: completion {kpis['completion_rate']:.1f}%, battery {kpis['battery_usage']:.1f}%, "
                    f"{policy.record()['ms_per_decision']:.1f} ms per decision, {wall:.0f} s")
    return folders


def load_front(out: str | Path, scenario: str) -> dict[str, list[dict[str, Any]]]:
    """Method -> the recorded points of the study's front, by weight: each ``{"weight", "per_episode",
    "kpis", "planning"}``; empty without a front."""
    root = study_dir(out, scenario) / FRONT_DIR
    found: dict[str, list[dict[str, Any]]] = {}
    for folder in sorted(root.iterdir()) if root.is_dir() else ():
        data = _recorded(folder)
        if data is None or data.get("settings", {}).get("scenario") != scenario:
            continue
        st = data["settings"]
        found.setdefault(st["method"], []).append({"weight": float(st["planner"]["weight"]), "kpis": data["kpis"],
                                                   "per_episode": data["per_episode"], "planning": data["planning"]})
    return {m: sorted(found[m], key=lambda p: p["weight"]) for m in PLANNERS if m in found}
