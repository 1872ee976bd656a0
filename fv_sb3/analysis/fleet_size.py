"""The fleet-size study's report: KPIs against the number of drones N, built from the saved results only.

A fleet-size study (``experiments/ablation.py --fleet-sizes 4,8,16,32 --out runs/fleet``) is one
ablation per N, under ``<src>/n<N>/<scenario>/``, every job trained and evaluated with the env option
``n_drones=N``. :func:`build_fleet_report` reads their ``result.json`` files (nothing is trained or
evaluated again) and writes into ``<out>/``:

- ``fleet_size.csv``: one row per method and N: the number of training seeds and of episodes, and for
  each KPI of :data:`KPIS` its mean with the 95% bootstrap CI (``<kpi>``, ``<kpi>_low``, ``<kpi>_high``);
  for learned methods also the training wall-clock per job (mean over seeds and its CI) and the
  training budget;
- ``fleet_size.md``: the same numbers as one table per KPI (methods x N), the learned methods'
  held-out learning curves (reward per drone and completion at each evaluation during training, mean
  over seeds, from each run's ``train/eval.csv``: has the budget converged at every N?), and the
  study's wall-clock per N as its ``ablation_log.jsonl`` records it;
- ``fleet_size.png``: one panel per KPI against N (log2 axis), a line per method, the CIs as bands.

Confidence intervals (:mod:`fv_sb3.analysis.stats`): a learned method's episodes are grouped by training seed
and resampled by the two-stage stratified bootstrap (seeds, then episodes within each seed), a
heuristic's 30 episodes by the ordinary bootstrap over episodes; the statistic is the mean. The
training wall-clock is resampled over seeds. Every resampling is seeded, so the same results give the
same files byte for byte.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fv_sb3.analysis.figures import learning_curves
from fv_sb3.analysis.names import DISPLAY
from fv_sb3.analysis.reports import TABLE3_ORDER, write_csv
from fv_sb3.analysis.stats import bootstrap_ci, stratified_bootstrap_ci
from fv_sb3.io import atomic_write_png, atomic_write_text
from fv_sb3.study.jobs import AblationSettings
from fv_sb3.study.results import load_results

__all__ = ["KPIS", "FleetReportError", "build_fleet_report", "fleet_curves", "fleet_figure", "fleet_rows", "fleet_studies",
           "fleet_table"]

KPIS: dict[str, str] = {
    "completion_rate": "Completion %",
    "on_time_rate": "On-time %",
    "battery_usage": "Battery usage %",
    "reward_per_drone": "Reward per drone",
}
"""The per-episode KPIs of the report and their titles; ``reward_per_drone`` is the team episode reward / N."""
WALL = "train_wall_s"
"""The training wall-clock per job (s), learned methods only."""
PALETTE = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:gray",
           "tab:olive", "tab:cyan", "black", "gold", "navy", "lime")
"""Line colours, in method order (learned first)."""
STUDY_DIR = re.compile(r"^n(\d+)$")


class FleetReportError(ValueError):
    """The source folder holds no usable fleet-size study; the message names the folder and what it lacks."""


def fleet_studies(src: str | Path, scenario: str) -> dict[int, Path]:
    """N -> the study root ``<src>/n<N>`` of every fleet size with results of ``scenario``, by increasing N."""
    src = Path(src)
    found = {}
    for p in src.iterdir() if src.is_dir() else ():
        m = STUDY_DIR.match(p.name)
        if m and any((p / scenario / "runs").glob("*/result.json")):
            found[int(m.group(1))] = p
    return dict(sorted(found.items()))


def _order(methods: Sequence[str]) -> list[str]:
    rank = {m: i for i, m in enumerate(dict.fromkeys(("mappo", "ippo", "cppo", *TABLE3_ORDER)))}
    return sorted(dict.fromkeys(methods), key=lambda m: (rank.get(m, len(rank)), m))


def _check_fleet(data: Mapping[str, Any], n: int, where: Path) -> None:
    recorded = (data.get("kpis") or {}).get("env_overrides", {}).get("n_drones")
    got = (data.get("settings") or {}).get("env_overrides", {}).get("n_drones", recorded)
    if got != n:
        raise FleetReportError(f"{where}: a result of n_drones={got!r} in the study of N={n}; "
                               "rebuild that study with experiments/ablation.py --fleet-sizes")


def _episode_values(data: Mapping[str, Any], kpi: str, n: int) -> np.ndarray:
    if kpi == "reward_per_drone":
        return np.array([e["episode_reward"] / n for e in data["per_episode"]], dtype=float)
    return np.array([e[kpi] for e in data["per_episode"]], dtype=float)


def fleet_rows(src: str | Path, scenario: str = "network_aware", reps: int = 2000) -> list[dict[str, Any]]:
    """One row per (method, N) of the studies under ``src``: means and 95% bootstrap CIs (see the module docstring).

    :raises FleetReportError: no study under ``src``, or a result of another fleet size in a study
    """
    studies = fleet_studies(src, scenario)
    if not studies:
        raise FleetReportError(f"{src}: no fleet-size study of {scenario} (folders n<N>/{scenario}/runs/*/result.json); "
                               "run experiments/ablation.py --fleet-sizes 4,8,16,32 --out <folder> first")
    rows: list[dict[str, Any]] = []
    for n, root in studies.items():
        res = load_results(root, scenario)
        groups: dict[str, list[Mapping[str, Any]]] = {m: [d] for m, d in res["heuristic"].items()}
        groups.update({m: [by_seed[s] for s in sorted(by_seed)] for m, by_seed in res["train"].items()})
        for m in _order(list(groups)):
            results = groups[m]
            for d in results:
                _check_fleet(d, n, root / scenario)
            learned = m in res["train"]
            row: dict[str, Any] = {"n_drones": n, "method": m, "kind": "learned" if learned else "heuristic",
                                   "seeds": len(results) if learned else 0,
                                   "episodes": sum(len(d["per_episode"]) for d in results)}
            for kpi in KPIS:
                strata = [_episode_values(d, kpi, n) for d in results]
                lo, hi = stratified_bootstrap_ci(strata, statistic=np.mean, reps=reps, seed=0)
                row.update({kpi: float(np.concatenate(strata).mean()), f"{kpi}_low": lo, f"{kpi}_high": hi})
            if learned:
                walls = [float(d["train"]["wall_s"]) for d in results]
                lo, hi = bootstrap_ci(walls, np.mean, reps=reps, seed=0)
                row.update({WALL: float(np.mean(walls)), f"{WALL}_low": lo, f"{WALL}_high": hi,
                            "env_steps": results[0]["settings"].get("env_steps")})
            else:
                row.update({WALL: None, f"{WALL}_low": None, f"{WALL}_high": None, "env_steps": None})
            rows.append(row)
    return rows


def _study_wall(root: Path, scenario: str) -> float | None:
    """Seconds the study's runs took, summed over the runs its ``ablation_log.jsonl`` records; None without a log."""
    path = root / scenario / "ablation_log.jsonl"
    try:
        lines = [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]
    except (OSError, ValueError):
        return None
    runs = [ln for ln in lines if ln.get("ran")]
    return float(sum(ln.get("wall_clock_s") or 0.0 for ln in runs)) if runs else None


def _cell(row: Mapping[str, Any] | None, key: str, fmt: str, seeds: int = 0) -> str:
    """``mean [low, high]``; a learned cell with fewer seeds than the study's others says how many."""
    if row is None or row.get(key) is None:
        return "–"
    text = f"{fmt.format(row[key])} [{fmt.format(row[f'{key}_low'])}, {fmt.format(row[f'{key}_high'])}]"
    return text + (f" ({row['seeds']} seeds)" if row["kind"] == "learned" and row["seeds"] < seeds else "")


def fleet_curves(
    src: str | Path, scenario: str, methods: Sequence[str]
) -> dict[tuple[str, int], tuple[list[int], list[float], list[float]]]:
    """(method, N) -> (env steps, reward per drone, completion %) of the held-out learning curve, mean over the
    seeds whose job finished (an interrupted run's partial curve is left out, as its KPIs are)."""
    out = {}
    for n, root in fleet_studies(src, scenario).items():
        finished = load_results(root, scenario)["train"]
        for m in methods:
            seeds = sorted(finished.get(m, {}))
            lc = learning_curves(root, scenario, m, seeds) if seeds else None
            if lc is not None:
                steps, data = lc  # seeds x evaluations x (team reward, completion)
                out[(m, n)] = ([int(x) for x in steps], [float(v) / n for v in data[:, :, 0].mean(axis=0)],
                               [float(v) for v in data[:, :, 1].mean(axis=0)])
    return out


def _curve_lines(curves: Mapping[tuple[str, int], tuple[list[int], list[float], list[float]]]) -> list[str]:
    if not curves:
        return []
    steps = sorted({s for st, _, _ in curves.values() for s in st})
    lines = ["", "## Held-out learning curves", "",
             "Reward per drone / completion % at each evaluation during training "
             f"({AblationSettings.eval_episodes_during_training} held-out episodes, mean over seeds; each run's "
             "`train/eval.csv`), by env steps:", "",
             "| Method | N | " + " | ".join(f"{s:,}".replace(",", " ") for s in steps) + " |",
             "|---|---:|" + "---:|" * len(steps)]
    rank = {m: i for i, m in enumerate(_order([m for m, _ in curves]))}
    for (m, n), (st, rew, comp) in sorted(curves.items(), key=lambda kv: (rank[kv[0][0]], kv[0][1])):
        cells = {s: f"{r:.1f} / {c:.0f}" for s, r, c in zip(st, rew, comp)}
        lines.append(f"| {DISPLAY.get(m, m)} `{m}` | {n} | " + " | ".join(cells.get(s, "–") for s in steps) + " |")
    return lines


def fleet_table(rows: Sequence[Mapping[str, Any]], scenario: str, walls: Mapping[int, float | None] | None = None,
                curves: Mapping[tuple[str, int], tuple[list[int], list[float], list[float]]] | None = None) -> str:
    """The markdown report: one table per KPI (and the training wall-clock), methods x N, ``mean [95% CI]``."""
    ns = sorted({int(r["n_drones"]) for r in rows})
    methods = _order([r["method"] for r in rows])
    by = {(r["method"], int(r["n_drones"])): r for r in rows}
    steps = sorted({int(r["env_steps"]) for r in rows if r.get("env_steps") is not None})
    learned = [m for m in methods if any(by.get((m, n), {}).get("kind") == "learned" for n in ns)]
    seeds = sorted({int(r["seeds"]) for r in rows if r["kind"] == "learned"})
    h_eps = sorted({int(r["episodes"]) for r in rows if r["kind"] == "heuristic"})
    lines = [
        f"# Fleet size: `{scenario}` with N = {', '.join(map(str, ns))} drones",
        "",
        "Each cell: mean [95% bootstrap CI]; –: not in the saved results. Learned methods: "
        + (f"{max(seeds)} training seeds (fewer where a cell says so), each evaluated on its held-out episodes (two-stage "
           "stratified bootstrap over seeds and episodes)" if seeds else "none")
        + (f", trained for {'/'.join(map(str, steps))} env steps at every N" if steps else "")
        + "; heuristics: " + (f"{'/'.join(map(str, h_eps))} episodes (bootstrap over episodes)" if h_eps else "none")
        + ". Reward per drone: the team episode reward / N.",
    ]
    tables = [(k, t, "{:.2f}" if k == "reward_per_drone" else "{:.1f}", methods) for k, t in KPIS.items()]
    tables.append((WALL, "Training wall-clock per job, s", "{:.0f}", learned))
    for key, title, fmt, ms in tables:
        if not ms:
            continue
        lines += ["", f"## {title}", "", "| Method | " + " | ".join(f"N = {n}" for n in ns) + " |",
                  "|---|" + "---:|" * len(ns)]
        lines += [f"| {DISPLAY.get(m, m)} `{m}` | " + " | ".join(_cell(by.get((m, n)), key, fmt, max(seeds, default=0))
                                                           for n in ns) + " |"
                  for m in ms]
    lines += _curve_lines(curves or {})
    if walls and any(v is not None for v in walls.values()):
        lines += ["", "## Study wall-clock", "",
                  "Per N, as the study's `ablation_log.jsonl` records it (summed over its runs that ran jobs):", "",
                  "| N | wall-clock, s |", "|---|---:|"]
        lines += [f"| {n} | {walls[n]:.0f} |" if walls.get(n) is not None else f"| {n} | – |" for n in ns]
        total = sum(v for v in walls.values() if v is not None)
        lines += [f"| all | {total:.0f} |"]
    return "\n".join(lines) + "\n"


def fleet_figure(rows: Sequence[Mapping[str, Any]], scenario: str, path: str | Path) -> None:
    """``path`` (PNG): one panel per KPI and the training wall-clock against N, a line per method, CIs as bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = sorted({int(r["n_drones"]) for r in rows})
    methods = _order([r["method"] for r in rows])
    panels = [*KPIS.items(), (WALL, "Training wall-clock per job, s")]
    fig, grid = plt.subplots(2, 3, figsize=(14, 8.5))
    axes = list(grid.ravel())
    for i, m in enumerate(methods):
        mine = sorted((r for r in rows if r["method"] == m), key=lambda r: r["n_drones"])
        learned = mine[0]["kind"] == "learned"
        style = {"lw": 2.4, "marker": "o", "ms": 5} if learned else {"lw": 1.2, "marker": ".", "ms": 6, "ls": "--"}
        for ax, (key, _) in zip(axes, panels):
            pts = [r for r in mine if r.get(key) is not None]
            if not pts:
                continue
            x = [r["n_drones"] for r in pts]
            (line,) = ax.plot(x, [r[key] for r in pts], color=PALETTE[i % len(PALETTE)], label=DISPLAY.get(m, m), **style)
            ax.fill_between(x, [r[f"{key}_low"] for r in pts], [r[f"{key}_high"] for r in pts],
                            color=line.get_color(), alpha=0.2 if learned else 0.1, lw=0)
    for ax, (key, title) in zip(axes, panels):
        ax.set_xscale("log", base=2)
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.minorticks_off()
        ax.set_xlabel("drones N")
        ax.set_title(title + (" (symlog axis)" if key == "reward_per_drone" else ""))
        ax.grid(alpha=0.3)
    axes[list(KPIS).index("reward_per_drone")].set_yscale("symlog", linthresh=10)
    handles, labels = axes[0].get_legend_handles_labels()
    legend_ax = axes[len(panels)]
    legend_ax.axis("off")
    legend_ax.legend(handles, labels, loc="center", fontsize=9, frameon=False, title="learned: solid, heuristics: dashed")
    fig.suptitle(f"Fleet size on {scenario}: mean and 95% bootstrap CI (bands) per method")
    fig.tight_layout()
    atomic_write_png(path, fig)
    plt.close(fig)


def build_fleet_report(src: str | Path, out: str | Path, scenario: str = "network_aware", reps: int = 2000,
                       figure: bool = True) -> dict[str, Path]:
    """Write ``fleet_size.csv``, ``fleet_size.md`` and (``figure``) ``fleet_size.png`` into ``out``; return name -> path.

    :raises FleetReportError: ``src`` holds no fleet-size study of ``scenario``
    """
    rows = fleet_rows(src, scenario, reps)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    walls = {n: _study_wall(root, scenario) for n, root in fleet_studies(src, scenario).items()}
    written = {"csv": out / "fleet_size.csv", "md": out / "fleet_size.md"}
    write_csv(written["csv"], rows)
    learned = [m for m in _order([r["method"] for r in rows]) if any(r["method"] == m and r["kind"] == "learned" for r in rows)]
    atomic_write_text(written["md"], fleet_table(rows, scenario, walls, fleet_curves(src, scenario, learned)))
    if figure:
        written["png"] = out / "fleet_size.png"
        fleet_figure(rows, scenario, written["png"])
    return written
