"""The completion-vs-battery trade-off of one study: every heuristic against every learned row, built from the
saved results only.

A learned row **dominates** a heuristic when it completes at least as many chunks, on time at least as
often, on no more battery. :func:`build_tradeoff_report` reads an ablation study's ``result.json`` files
(``<src>/<scenario>/runs/*``; nothing is trained or evaluated again) and writes into ``<out>/``:

- ``tradeoff.csv``: one row per method: kind, seeds, episodes, and for each KPI of :data:`KPIS` its
  mean with the 95% bootstrap CI (``<kpi>``, ``<kpi>_low``, ``<kpi>_high``), and whether the row is on
  the learned Pareto front (completion against battery);
- ``tradeoff.md``: for each heuristic the learned rows that dominate it, at two strengths:
  **separated** (every interval clears the heuristic's: completion and on-time low ends above its high
  ends, battery high end below its low end) and **by the means** only; a heuristic no learned row
  dominates gets its nearest learned row and the shortfall, the largest gap in points over the three
  KPIs; then the learned Pareto front;
- ``tradeoff.png``: completion against battery usage, every row with its two intervals as error bars,
  the learned Pareto front as a line;
- with planning results (the ``planner`` / ``oracle`` rows of the grid, and the points of the study's planning
  front, :mod:`fv_sb3.study.front`): their rows (kind ``planning`` and ``front``; a front point's row is named
  ``<method>_w<weight>``) in the CSV and the tables, the fronts as lines in the figure, and per heuristic the
  gap between it, the best learned row and each planning front: the most completion each reaches on at most
  the heuristic's battery (:func:`reach_at`) and the nearest point's shortfall;
- ``tradeoff_curves.png``: each learned row's held-out completion and battery usage during training
  (``train/eval.csv`` of each seed, mean over seeds) against env steps, so that a budget past the
  paper's shows whether the row still moves.

Intervals as in :mod:`fv_sb3.analysis.fleet_size`: a learned row's episodes are resampled by the two-stage
stratified bootstrap (training seeds, then episodes within a seed), a heuristic's episodes by the
ordinary bootstrap; the statistic is the mean; every resampling is seeded, so the same results give the
same files byte for byte.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fv_sb3.analysis.figures import learning_curves
from fv_sb3.analysis.names import display_name
from fv_sb3.analysis.reports import method_scores, write_csv
from fv_sb3.analysis.stats import stratified_bootstrap_ci
from fv_sb3.env.layout import EVAL_SEED_BASE
from fv_sb3.evaluation.planner import PlannerSettings
from fv_sb3.io import atomic_write_png, atomic_write_text
from fv_sb3.study.front import load_front
from fv_sb3.study.jobs import AblationSettings, study_dir
from fv_sb3.study.results import load_results

__all__ = ["KPIS", "TradeoffError", "build_tradeoff_report", "curves_figure", "dominance", "learned_front",
           "planning_gaps", "reach_at", "training_curves", "tradeoff_figure", "tradeoff_rows", "tradeoff_table"]

KPIS: dict[str, str] = {"completion_rate": "Completion %", "on_time_rate": "On-time %", "battery_usage": "Battery usage %"}
"""The KPIs of the trade-off (0-100 scale) and their titles."""
LOWER_IS_BETTER = ("battery_usage",)


class TradeoffError(ValueError):
    """A study folder without the results a trade-off report needs; the message names it."""


def tradeoff_rows(src: str | Path, scenario: str, reps: int = 2000) -> list[dict[str, Any]]:
    """One row per method of the study ``<src>/<scenario>/``, in table order, with means and 95% CIs.

    :raises TradeoffError: the study holds no heuristic or no learned result
    """
    res = load_results(src, scenario)
    if not res["heuristic"] or not res["train"]:
        raise TradeoffError(f"{study_dir(src, scenario)}: a trade-off needs heuristic and learned results "
                            f"(found {len(res['heuristic'])} heuristic, {len(res['train'])} learned rows); "
                            f"run experiments/ablation.py --scenario {scenario} --out {src} first")
    scores = {kpi: method_scores(res, kpi, planning=True) for kpi in KPIS}  # method -> one array of episodes per seed
    for m, points in load_front(src, scenario).items():
        for p in points:
            for kpi in KPIS:
                scores[kpi][f"{m}_w{p['weight']:g}"] = [np.array([float(e[kpi]) for e in p["per_episode"]])]
    rows: list[dict[str, Any]] = []
    for m, strata in scores["completion_rate"].items():
        learned = m in res["train"]
        kind = "learned" if learned else "planning" if m in res["planning"] else "heuristic" if m in res["heuristic"] \
            else "front"
        row: dict[str, Any] = {"method": m, "kind": kind,
                               "seeds": len(strata) if learned else 0, "episodes": sum(s.size for s in strata)}
        for kpi in KPIS:
            lo, hi = stratified_bootstrap_ci(scores[kpi][m], statistic=np.mean, reps=reps, seed=0)
            row.update({kpi: float(np.concatenate(scores[kpi][m]).mean()), f"{kpi}_low": lo, f"{kpi}_high": hi})
        rows.append(row)
    front = set(learned_front(rows))
    for r in rows:
        r["pareto"] = r["method"] in front
    return rows


def _better(a: Mapping[str, Any], b: Mapping[str, Any], kpi: str) -> bool:
    """``a``'s mean is at least as good as ``b``'s on ``kpi``."""
    return a[kpi] <= b[kpi] if kpi in LOWER_IS_BETTER else a[kpi] >= b[kpi]


def _separated(a: Mapping[str, Any], b: Mapping[str, Any], kpi: str) -> bool:
    """``a``'s interval lies wholly on the better side of ``b``'s."""
    return a[f"{kpi}_high"] < b[f"{kpi}_low"] if kpi in LOWER_IS_BETTER else a[f"{kpi}_low"] > b[f"{kpi}_high"]


def shortfall(a: Mapping[str, Any], b: Mapping[str, Any]) -> float:
    """The largest gap, in points, by which ``a``'s means fall short of ``b``'s over :data:`KPIS` (<= 0: ``a``
    dominates ``b`` by the means)."""
    return max((a[k] - b[k]) if k in LOWER_IS_BETTER else (b[k] - a[k]) for k in KPIS)


def learned_front(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The learned rows no other learned row dominates on completion (max) and battery (min), by battery."""
    learned = [r for r in rows if r["kind"] == "learned"]
    front = [r for r in learned if not any(
        o is not r and o["completion_rate"] >= r["completion_rate"] and o["battery_usage"] <= r["battery_usage"]
        and (o["completion_rate"], o["battery_usage"]) != (r["completion_rate"], r["battery_usage"]) for o in learned)]
    return [r["method"] for r in sorted(front, key=lambda r: r["battery_usage"])]


def dominance(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """For each heuristic: the learned rows dominating it with separated intervals, those dominating it by the
    means only, and the nearest learned row with its :func:`shortfall`."""
    learned = [r for r in rows if r["kind"] == "learned"]
    out = []
    for h in (r for r in rows if r["kind"] == "heuristic"):
        by_means = [r for r in learned if all(_better(r, h, k) for k in KPIS)]
        separated = [r["method"] for r in by_means if all(_separated(r, h, k) for k in KPIS)]
        nearest = min(learned, key=lambda r: shortfall(r, h))
        out.append({"heuristic": h["method"], "separated": separated,
                    "by_means": [r["method"] for r in by_means if r["method"] not in separated],
                    "nearest": nearest["method"], "shortfall": shortfall(nearest, h)})
    return out


def front_rows(rows: Sequence[Mapping[str, Any]], method: str) -> list[Mapping[str, Any]]:
    """The points of ``method``'s planning front (rows ``<method>_w<weight>``, and its Table III row ``<method>``,
    the point of the default weight), by battery."""
    pts = [r for r in rows if (r["kind"] == "front" and r["method"].rsplit("_w", 1)[0] == method)
           or (r["kind"] == "planning" and r["method"] == method)]
    return sorted(pts, key=lambda r: r["battery_usage"])


def reach_at(points: Sequence[Mapping[str, Any]], battery: float) -> Mapping[str, Any] | None:
    """The point of ``points`` with the most completion on at most ``battery`` (battery usage %); None if none."""
    ok = [r for r in points if r["battery_usage"] <= battery]
    return max(ok, key=lambda r: r["completion_rate"]) if ok else None


def planning_gaps(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """For each heuristic: the most completion the learned rows and each planning front reach on at most its
    battery (the row reaching it, None when no point uses so little), and each front's nearest point with its
    :func:`shortfall` (<= 0: that point dominates the heuristic by the means)."""
    learned = [r for r in rows if r["kind"] == "learned"]
    fronts = {m: front_rows(rows, m) for m in dict.fromkeys(r["method"].rsplit("_w", 1)[0] for r in rows
                                                             if r["kind"] in ("front", "planning"))}
    out = []
    for h in (r for r in rows if r["kind"] == "heuristic"):
        gap: dict[str, Any] = {"heuristic": h, "learned": reach_at(learned, h["battery_usage"])}
        for m, pts in fronts.items():
            gap[m] = reach_at(pts, h["battery_usage"])
            gap[f"{m}_nearest"] = min(pts, key=lambda r: shortfall(r, h)) if pts else None
        out.append(gap)
    return out


def _gap_lines(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    gaps = planning_gaps(rows)
    fronts = [k for k in (gaps[0] if gaps else {}) if k not in ("heuristic", "learned") and not k.endswith("_nearest")]
    planning = [r for r in rows if r["kind"] in ("planning", "front")]
    if not planning:
        return []
    lines = ["", "## What planning reaches", "",
             "Planning rows plan on copies of the simulator (docs/results.md#planning-references): `planner` draws the "
             "future afresh, `oracle` knows the episode's future links and edge refusals; `<method>_w<W>` is a point "
             "of its front, the objective completion points minus W x battery points (the row `<method>` is its point at "
             f"the default weight {PlannerSettings.weight:g}). For each heuristic: the most "
             "completion % reached on at most its battery by the learned rows and by each front (the row in "
             "brackets; — when none uses so little battery), and each front's nearest point with its shortfall "
             "(points; <= 0: it dominates the heuristic by the means).", ""]
    pts = [r for r in rows if r["kind"] == "front"]
    if pts:
        lines += ["| Front point | Completion % | On-time % | Battery usage % | n |", "|---|---:|---:|---:|---:|"]
        lines += [f"| `{r['method']}` | " + " | ".join(_ci(r, k) for k in KPIS) + f" | {r['episodes']} |" for r in pts]
        lines.append("")
    if not gaps:
        return lines
    head = ["Heuristic", "completion / battery %", "learned rows", *[f"{m} front" for m in fronts],
            *[f"{m} nearest, shortfall" for m in fronts]]
    lines += ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]

    def at(r: Mapping[str, Any] | None) -> str:
        return f"{r['completion_rate']:.1f} (`{r['method']}`)" if r else "—"

    for g in gaps:
        h = g["heuristic"]
        near = [f"`{g[m + '_nearest']['method']}`, {shortfall(g[m + '_nearest'], h):.1f}" if g[m + "_nearest"] else "—"
                for m in fronts]
        lines.append(f"| {display_name(h['method'])} `{h['method']}` | {h['completion_rate']:.1f} / {h['battery_usage']:.1f} | "
                     + " | ".join([at(g["learned"]), *(at(g[m]) for m in fronts), *near]) + " |")
    return lines


def _ci(r: Mapping[str, Any], kpi: str) -> str:
    return f"{r[kpi]:.1f} [{r[f'{kpi}_low']:.1f}, {r[f'{kpi}_high']:.1f}]"


CURVE_STEPS = (200_000, 500_000, 1_000_000, 2_000_000)
"""Env steps at which ``tradeoff.md`` reads the held-out curves (those a row reached)."""


def training_curves(src: str | Path, scenario: str, methods: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Method -> ``{"steps", "completion_rate", "battery_usage", "seeds"}``: the held-out evaluations during
    training, mean over seeds at the steps every seed reached (:func:`fv_sb3.analysis.reports.learning_curves`)."""
    out: dict[str, dict[str, Any]] = {}
    for m in methods:
        lc = learning_curves(src, scenario, m, columns=("completion_rate", "battery_usage"))
        if lc is not None:
            steps, data = lc
            out[m] = {"steps": [int(x) for x in steps], "seeds": int(data.shape[0]),
                      "completion_rate": [float(v) for v in data[:, :, 0].mean(axis=0)],
                      "battery_usage": [float(v) for v in data[:, :, 1].mean(axis=0)]}
    return out


def _curve_lines(curves: Mapping[str, Mapping[str, Any]]) -> list[str]:
    long = {m: c for m, c in curves.items() if c["steps"][-1] > CURVE_STEPS[0]}
    if not long:
        return []
    lines = ["", "## Budgets past the paper's", "",
             f"Held-out completion / battery usage % during training ({AblationSettings.eval_episodes_during_training} "
             f"episodes on env seeds {EVAL_SEED_BASE} + i at each evaluation, mean over seeds), at the env steps each "
             "row reached:", "",
             "| Method | " + " | ".join(f"{s:,}" for s in CURVE_STEPS) + " |", "|---|" + "---:|" * len(CURVE_STEPS)]
    for m, c in long.items():
        cells = []
        for s in CURVE_STEPS:
            i = c["steps"].index(s) if s in c["steps"] else None
            cells.append(f"{c['completion_rate'][i]:.1f} / {c['battery_usage'][i]:.1f}" if i is not None else "")
        lines.append(f"| {display_name(m)} `{m}` | " + " | ".join(cells) + " |")
    return lines


def tradeoff_table(rows: Sequence[Mapping[str, Any]], scenario: str,
                   curves: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """The markdown report: the KPIs of every row, the dominance of each heuristic, the learned front."""
    lines = [f"# Completion against battery on `{scenario}`", "",
             "Means with 95% bootstrap intervals (learned rows: seeds x held-out episodes, stratified; heuristics: "
             "their episodes). A learned row dominates a heuristic when its completion and on-time rates are at "
             "least the heuristic's and its battery usage at most; *separated* when every interval clears the "
             "heuristic's.", "",
             "| Method | Completion % | On-time % | Battery usage % | n | learned front |",
             "|---|---:|---:|---:|---:|---|"]
    for r in rows:
        n = f"{r['seeds']}x{r['episodes'] // max(r['seeds'], 1)}" if r["kind"] == "learned" else str(r["episodes"])
        if r["kind"] == "front":
            continue  # the fronts' points have their own section
        lines.append(f"| {display_name(r['method'])} `{r['method']}` | " + " | ".join(_ci(r, k) for k in KPIS)
                     + f" | {n} | {'yes' if r['pareto'] else ''} |")
    lines += ["", "## Each heuristic against the learned rows", "",
              "| Heuristic | dominated, intervals separated | dominated by the means only | nearest learned row, shortfall (points) |",
              "|---|---|---|---|"]
    for d in dominance(rows):
        sep = ", ".join(f"`{m}`" for m in d["separated"]) or "none"
        means = ", ".join(f"`{m}`" for m in d["by_means"]) or "none"
        near = "" if d["separated"] or d["by_means"] else f"`{d['nearest']}`, {d['shortfall']:.1f}"
        lines.append(f"| {display_name(d['heuristic'])} `{d['heuristic']}` | {sep} | {means} | {near} |")
    lines += ["", "The learned Pareto front (completion against battery, by the means), from least battery: "
              + ", ".join(f"`{m}`" for m in learned_front(rows)) + "."]
    lines += _curve_lines(curves or {})
    lines += _gap_lines(rows)
    return "\n".join(lines) + "\n"


def curves_figure(curves: Mapping[str, Mapping[str, Any]], scenario: str, path: str | Path) -> None:
    """``path`` (PNG): held-out completion and battery usage against env steps (log axis), a line per learned row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    for i, (m, c) in enumerate(curves.items()):
        for ax, kpi in zip(axes, ("completion_rate", "battery_usage")):
            ax.plot(c["steps"], c[kpi], color=f"C{i % 10}", lw=1.6, label=f"{display_name(m)} (n={c['seeds']})")
    for ax, title in zip(axes, ("held-out completion %", "held-out battery usage %")):
        ax.set_xscale("log")
        ax.set_xlabel("env steps")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, frameon=False)
    fig.suptitle(f"Learned rows on {scenario} during training (mean over seeds)")
    fig.tight_layout()
    atomic_write_png(path, fig)
    plt.close(fig)


def tradeoff_figure(rows: Sequence[Mapping[str, Any]], scenario: str, path: str | Path) -> None:
    """``path`` (PNG): completion against battery usage, every row with both intervals, the learned front and the
    planning fronts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 7))
    markers = "osD^v<>pPX*h"
    for m, style in (("planner", "-"), ("oracle", "--")):
        pts = front_rows(rows, m)
        if pts:
            ax.plot([r["battery_usage"] for r in pts], [r["completion_rate"] for r in pts], color="0.35", lw=1.4,
                    ls=style, marker="*", ms=7, label=f"{m} front (weight sweep)")
    for i, r in enumerate(r for r in rows if r["kind"] != "front"):
        learned = r["kind"] in ("learned", "planning")
        x, y = r["battery_usage"], r["completion_rate"]
        xerr = [[x - r["battery_usage_low"]], [r["battery_usage_high"] - x]]
        yerr = [[y - r["completion_rate_low"]], [r["completion_rate_high"] - y]]
        ax.errorbar(x, y, xerr=xerr, yerr=yerr, fmt=markers[i % len(markers)], ms=8 if learned else 6, capsize=3,
                    color=f"C{i % 10}", mfc=f"C{i % 10}" if learned else "white", lw=1.2,
                    label={"heuristic": "heuristic: ", "planning": "planning: "}.get(r["kind"], "") + display_name(r["method"]))
    front = {r["method"]: r for r in rows}
    pts = [front[m] for m in learned_front(rows)]
    ax.plot([r["battery_usage"] for r in pts], [r["completion_rate"] for r in pts], color="black", lw=1, ls=":",
            label="learned Pareto front")
    ax.set_xlabel("battery usage % (lower is better)")
    ax.set_ylabel("completion % (higher is better)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", ncol=2, frameon=False)
    ax.set_title(f"Completion against battery on {scenario}: mean and 95% bootstrap CI per row")
    fig.tight_layout()
    atomic_write_png(path, fig)
    plt.close(fig)


def build_tradeoff_report(src: str | Path, out: str | Path, scenario: str, reps: int = 2000,
                          figure: bool = True) -> dict[str, Path]:
    """Write ``tradeoff.csv``, ``tradeoff.md`` and (``figure``) ``tradeoff.png`` into ``out``; return name -> path.

    :raises TradeoffError: the study lacks heuristic or learned results
    """
    rows = tradeoff_rows(src, scenario, reps)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    curves = training_curves(src, scenario, [r["method"] for r in rows if r["kind"] == "learned"])
    written = {"csv": out / "tradeoff.csv", "md": out / "tradeoff.md"}
    write_csv(written["csv"], rows)
    atomic_write_text(written["md"], tradeoff_table(rows, scenario, curves))
    if figure:
        written["png"] = out / "tradeoff.png"
        tradeoff_figure(rows, scenario, written["png"])
        if curves:
            written["curves_png"] = out / "tradeoff_curves.png"
            curves_figure(curves, scenario, written["curves_png"])
    return written
