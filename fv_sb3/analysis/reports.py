"""Tables and figures of the ablation, built from saved run outputs only (``result.json``, ``eval.csv``).

Nothing here trains or reads training internals, so ``experiments/ablation.py --report-only`` rebuilds
every report from the run folders. Files written into ``<out>/<scenario>/``:

- ``table3.md`` / ``table3.csv``: Table III, one row per method in the paper's order (then this
  project's sb3-contrib variants), the paper's value beside each number in the markdown;
- ``stats.md`` / ``stats.csv``: IQM with 95% stratified bootstrap CIs of episode reward and completion,
  and P(MAPPO improves on X) with CIs (:mod:`fv_sb3.analysis.stats`), with a plain verdict;
- ``generalization.md`` / ``generalization.csv``: the scenario's trained models on the other presets;
- ``fig4_learning_curves.png``: held-out reward and completion vs env steps, mean and 95% band over seeds;
- ``fig3_network.png``: the scenario's per-drone bandwidth, aggregate bandwidth, latency, connectivity;
- ``tensorboard/``: the grid's TensorBoard board, each held-out KPI's mean and 95% interval over seeds
  vs env steps per method, the heuristics as flat lines, Table III as text (:mod:`fv_sb3.dashboards.grid`).

Aggregation of a learned method: its seeds' per-episode KPIs are pooled (5 seeds x 10 episodes = 50
episodes) and summarised by :func:`fv_sb3.evaluation.protocol.summarize`, exactly as one 50-episode evaluation;
the pooled chunk latencies are not saved per episode, so its ``true_median_latency`` and
``pooled_mean_latency`` are the median and mean over seeds of each seed's pooled value.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fv_sb3.analysis.figures import fig3_network, fig4_learning_curves, learning_curves
from fv_sb3.analysis.names import display_name
from fv_sb3.analysis.stats import bootstrap_diff_ci, compare
from fv_sb3.dashboards.grid import write_grid_board
from fv_sb3.env import list_presets
from fv_sb3.env.layout import (
    ACTIONS,
    EVAL_SEED_BASE,
    HEURISTIC_SEED_BASE,
)
from fv_sb3.evaluation.planner import PLANNERS
from fv_sb3.evaluation.protocol import summarize
from fv_sb3.io import atomic_write_text
from fv_sb3.study.jobs import CONFIG_MARK, LEARNED, VARIANTS, Job, study_dir
from fv_sb3.study.results import load_results

__all__ = [
    "PAPER_FLEET",
    "PAPER_SCENARIO",
    "PAPER_TABLE3",
    "TABLE3_ORDER",
    "aggregate_learned",
    "build_reports",
    "generalization_table",
    "method_scores",
    "paper_applies",
    "recorded_bootstrap_reps",
    "row_order",
    "stats_table",
    "table3",
]

TABLE3_ORDER = ("onboard", "edge", "cloud", "random", "round_robin", "latency_greedy", "mmde", "mmde_bw",
                "mmde_urgent", "ippo", "cppo", "mappo")
"""Table III's rows, by the names of ``experiments/evaluate.py`` / ``fv_sb3.training.session.METHODS``."""

logger = logging.getLogger(__name__)

# completion, reward mean, reward std, "median" latency, deadline violation, battery, local, edge, cloud
PAPER_TABLE3: dict[str, tuple[float, ...]] = {
    "onboard": (83.3, -6693.2, 0.0, 1.2, 16.7, 92.0, 100, 0, 0),
    "edge": (21.7, -235.4, 71.6, 19.9, 78.3, 0.0, 0, 100, 0),
    "cloud": (21.7, -381.4, 60.5, 19.9, 78.3, 0.0, 0, 0, 100),
    "random": (50.3, -184.5, 71.2, 5.7, 49.7, 45.3, 34, 33, 33),
    "round_robin": (55.3, -413.3, 53.7, 4.1, 44.7, 51.1, 34, 33, 33),
    "latency_greedy": (21.8, -381.4, 60.5, 21.7, 78.3, 0.0, 0, 0, 100),
    "mmde": (59.3, -5.7, 61.4, 3.4, 40.7, 47.5, 51, 49, 0),
    "mmde_bw": (48.4, -84.7, 58.9, 4.9, 51.6, 36.8, 37, 63, 0),
    "mmde_urgent": (59.9, 1.0, 58.0, 3.3, 40.1, 48.1, 52, 46, 2),
    "ippo": (66.5, 105, 45, 3.0, 33.3, 52.6, 54, 46, 0),
    "cppo": (69.7, 125, 40, 2.7, 30.3, 59.2, 59, 41, 0),
    "mappo": (68.0, 135, 42, 2.9, 31.8, 55.7, 56, 44, 0),
}
RELEASE_MAPPO = {"completion_rate": 68.5, "episode_reward_mean": 133.5, "episode_reward_std": 58.0, "seeds": 5, "episodes": 10}
"""The release's own MAPPO reference run on network_aware (its seeds x episodes each): the one home of these figures."""

METRICS = {"episode_reward": "episode reward", "completion_rate": "completion %"}
_REPS_TEXT = "two-stage stratified bootstrap ({reps} replications"
"""How ``stats.md`` states its bootstrap replications (read back by :func:`recorded_bootstrap_reps`)."""


# ---- aggregation --------------------------------------------------------------------------------


def aggregate_learned(seeds: Mapping[int, Mapping[str, Any]]) -> dict[str, Any]:
    """One KPI dict for a learned method from its seeds' results (see the module docstring)."""
    episodes = [dict(e) for s in sorted(seeds) for e in seeds[s]["per_episode"]]
    out = summarize(episodes)
    out.pop("per_episode", None)
    for k in ("true_median_latency", "pooled_mean_latency"):
        vals = [float(seeds[s]["kpis"][k]) for s in seeds]
        out[k] = float(np.median(vals)) if k.startswith("true") else float(np.mean(vals))
    out["seeds"] = len(seeds)
    out["episodes"] = len(episodes)
    out["policy"] = next(iter(seeds.values()))["job"]["method"]
    out["scenario"] = next(iter(seeds.values()))["job"]["scenario"]
    return out


def row_order(res: Mapping[str, Any]) -> list[str]:
    """Table III's row order: its heuristics, the user's policies (heuristic rows), its learned methods, the variants,
    then the other learned rows (configuration rows, methods of the user's own)."""
    built_in = (*TABLE3_ORDER, *VARIANTS)
    heuristics = [m for m in res["heuristic"] if m not in built_in]
    learned = [m for m in res["train"] if m not in built_in and m not in heuristics]
    first_learned = TABLE3_ORDER.index("ippo")
    return [*TABLE3_ORDER[:first_learned], *heuristics, *TABLE3_ORDER[first_learned:], *VARIANTS, *learned]



def _planning(res: Mapping[str, Any]) -> list[tuple[str, Mapping[str, Any]]]:
    """The planning references' results, in table order (:data:`fv_sb3.evaluation.planner.PLANNERS`)."""
    planning = res.get("planning", {})
    return [(m, planning[m]) for m in sorted(planning, key=lambda m: (PLANNERS.index(m) if m in PLANNERS else len(PLANNERS), m))]


def method_rows(res: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Method -> KPI dict, in table order (:func:`row_order`, then the planning references)."""
    rows: dict[str, dict[str, Any]] = {}
    for m in row_order(res):
        if m in res["heuristic"]:
            k = dict(res["heuristic"][m]["kpis"])
            k["seeds"] = 0
            rows[m] = k
        elif m in res["train"] and res["train"][m]:
            rows[m] = aggregate_learned(res["train"][m])
    for m, data in _planning(res):
        rows[m] = {**data["kpis"], "seeds": 0}
    return rows


def method_scores(res: Mapping[str, Any], metric: str, planning: bool = False) -> dict[str, list[np.ndarray]]:
    """Method -> strata of per-episode ``metric`` (one array per training seed; one for a heuristic), in
    table order (:func:`row_order`; with ``planning``, then the planning references, one stratum each)."""
    out: dict[str, list[np.ndarray]] = {}
    for m in row_order(res):
        if m in res["heuristic"]:
            out[m] = [np.array([float(e[metric]) for e in res["heuristic"][m]["per_episode"]])]
        elif m in res["train"] and res["train"][m]:
            seeds = res["train"][m]
            out[m] = [np.array([float(e[metric]) for e in seeds[s]["per_episode"]]) for s in sorted(seeds)]
    for m, data in _planning(res) if planning else ():
        out[m] = [np.array([float(e[metric]) for e in data["per_episode"]])]
    return out


# ---- formatting ---------------------------------------------------------------------------------


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            flat.update(_flatten(v, f"{prefix}{k}."))
        elif isinstance(v, (list, tuple)):
            continue
        else:
            flat[f"{prefix}{k}"] = v
    return flat


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    keys: list[str] = []
    for r in rows:
        keys.extend(k for k in r if k not in keys)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write_text(path, buf.getvalue())


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" if i == 0 else "---:" for i in range(len(header))) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _acts(shares: Mapping[str, float]) -> str:
    return "/".join(f"{shares[a]:.0f}" for a in ACTIONS)


PAPER_SCENARIO, PAPER_FLEET = "network_aware", 4
"""The scenario and fleet size of the paper's Table III: its values are shown beside ours only there."""


def paper_applies(scenario: str, settings: Mapping[str, Any] | None = None) -> bool:
    """Whether the paper's Table III values describe this study: ``network_aware`` with its 4 drones and no other
    env option (a fleet-size study's ``n_drones``, a mixture or the repaired model are other problems)."""
    overrides = dict((settings or {}).get("env_overrides") or {})
    fleet = overrides.pop("n_drones", PAPER_FLEET)
    overrides.pop("server_scaling", None)  # at the paper's fleet, both scalings give the preset's capacity
    return scenario == PAPER_SCENARIO and fleet == PAPER_FLEET and not overrides


def _paper(p: tuple[float, ...] | None, i: int, fmt: str = "{:.1f}") -> str:
    return f" ({fmt.format(p[i])})" if p else ""


# ---- Table III ----------------------------------------------------------------------------------


def table3(res: Mapping[str, Any], scenario: str, settings: Mapping[str, Any] | None = None,
           failed: Sequence[Job] = ()) -> tuple[str, list[dict[str, Any]]]:
    """Markdown and CSV rows of Table III for one scenario's results.

    :param failed: jobs of this run of the grid that failed: their method's row says so (``FAILED``, with the
        seeds), in the Markdown and in a ``failed`` column of the CSV
    """
    rows = method_rows(res)
    csv_rows = [{"method": m, **_flatten(k)} for m, k in rows.items()]
    header = ["Method", "Completion %", "Reward (mean ± std)", "Median latency*", "Deadline violation %",
              "Battery usage %", "Actions L/E/C %", "True median latency†", "Decisions L/E/C %†", "n"]
    md_rows = []
    paper = paper_applies(scenario, settings)
    for m, k in rows.items():
        p = PAPER_TABLE3.get(m) if paper else None
        name = display_name(m) + f" `{m}`"
        reward = f"{k['episode_reward_mean']:.1f} ± {k['episode_reward_std']:.1f}"
        if p:
            reward += f" ({p[1]:g} ± {p[2]:g})"
        n = f"{k['seeds']}×{k['episodes'] // max(1, k['seeds'])}" if k.get("seeds") else f"{k['episodes']}"
        md_rows.append([
            name,
            f"{k['completion_rate']:.1f}" + _paper(p, 0),
            reward,
            f"{k['median_latency']:.1f}" + _paper(p, 3),
            f"{k['deadline_violation']:.1f}" + _paper(p, 4),
            f"{k['battery_usage']:.1f}" + _paper(p, 5),
            _acts(k["actions"]) + (f" ({p[6]:g}/{p[7]:g}/{p[8]:g})" if p else ""),
            f"{k['true_median_latency']:.1f}",
            _acts(k["decision_actions"]),
            n,
        ])
    _mark_failed(list(rows), md_rows, csv_rows, failed, scenario, len(header))
    st = dict(settings or {})
    lines = [
        f"# Table III on `{scenario}`",
        "",
        ("Ours, with the paper's value in parentheses. " if paper else
         f"Ours (the paper's values, of `{PAPER_SCENARIO}` with {PAPER_FLEET} drones, do not apply here). ")
        + "Learned methods: "
        f"{_seeds_text(res)} held-out episodes each (env seeds {st.get('eval_seed_base', EVAL_SEED_BASE)} + i, sampled "
        "actions, final model); heuristics: episode i on env seed "
        f"{st.get('heuristic_seed', HEURISTIC_SEED_BASE)} + i. Reward std over all episodes (ddof 1).",
        "",
        _md_table(header, md_rows),
        "",
        "\\* The paper's \"median latency\" column, computed as the release does: the mean over episodes of each "
        "episode's mean chunk latency (steps). † Corrected columns (this project): the true median latency, "
        "pooled over every processed chunk (learned methods: median over seeds of each seed's pooled median), and "
        "the action shares over decisions only (drone-steps with a non-empty queue); the uncorrected action "
        "column counts every drone's action at every step, empty queues included, as the paper does.",
        "",
        "Notes: the paper's Latency-Greedy row is the release's bug (it read the wrong feature and always "
        "offloaded to the cloud, hence its Cloud-Only numbers); ours is the working heuristic (docs/simulator.md#heuristics), which "
        "on these slow links stays local almost always. "
        + ("Rows marked (ours) are this project's sb3-contrib additions (MaskablePPO with the env's action mask, "
           "RecurrentPPO), not in the paper. " if any(m in rows for m in VARIANTS) else "")
        + ("Rows `<method>+NAME` are configuration rows: the method trained with the hyperparameters and env "
           "overrides of the file NAME.yml its results record (docs/ablation.md#configuration-rows); a tuned reward "
           "changes the training only, and every row is evaluated under the scenario's default reward. "
           if any(CONFIG_MARK in m for m in rows) else "")
        + (f"The release's own MAPPO reference run gave {RELEASE_MAPPO['completion_rate']:.1f}% completion and "
           f"{RELEASE_MAPPO['episode_reward_mean']:.1f} ± {RELEASE_MAPPO['episode_reward_std']:.1f} reward "
           f"({RELEASE_MAPPO['seeds']} seeds × {RELEASE_MAPPO['episodes']} episodes)." if paper else ""),
    ]
    if "mappo" in rows and paper:
        k = rows["mappo"]
        heur = {m: rows[m]["episode_reward_mean"] for m in rows if m in res["heuristic"]}
        best_h = max(heur, key=lambda m: heur[m]) if heur else None
        ok_r = k["episode_reward_mean"] >= RELEASE_MAPPO["episode_reward_mean"]
        ok_c = k["completion_rate"] >= RELEASE_MAPPO["completion_rate"]
        lines += ["", f"Against the release's MAPPO ({RELEASE_MAPPO['episode_reward_mean']:.1f} reward, "
                  f"{RELEASE_MAPPO['completion_rate']:.1f}% completion): ours "
                  f"{k['episode_reward_mean']:.1f} reward ({'at least' if ok_r else 'below'} the release) and "
                  f"{k['completion_rate']:.1f}% completion ({'at least' if ok_c else 'below'} the release)"
                  + (f"; best heuristic by reward: {display_name(best_h)} at {heur[best_h]:.1f}"
                     f" ({'below' if heur[best_h] < k['episode_reward_mean'] else 'NOT below'} MAPPO)." if best_h else ".")]
    if res.get("planning"):
        lines += ["", _PLANNING_NOTE + _planning_cost(res["planning"])]
    return "\n".join(lines) + "\n", csv_rows


_PLANNING_NOTE = (
    "Planning rows (`planner`, `oracle`; docs/results.md#planning-references) are references, neither learned nor "
    "heuristic: they plan on copies of the simulator at every step (multi-agent rollout of MMDE; the oracle's copies "
    "know the episode's future links and edge refusals), on the heuristics' episodes. ")


def _planning_cost(planning: Mapping[str, Any]) -> str:
    """Each planning row's settings and cost per decision, as its result records them."""
    parts = []
    for m, data in _planning({"planning": planning}):
        p = data.get("planning") or {}
        if p:
            parts.append(f"`{m}`: horizon {p['horizon']}, objective {p['objective']}"
                         + (f" (weight {p['weight']:g})" if p["objective"] == "kpi" else "")
                         + f", {p['ms_per_decision']:.1f} ms and {p['rollouts_per_decision']:.2f} rollouts per decision "
                         f"({p['decisions']} decisions; {data.get('wall_s', 0.0):.0f} s in all)")
    return ("Settings and cost: " + "; ".join(parts) + ".") if parts else ""


def _mark_failed(methods: list[str], md_rows: list[list[str]], csv_rows: list[dict[str, Any]], failed: Sequence[Job],
                 scenario: str, width: int) -> None:
    """Table III's rows of the jobs that failed: ``FAILED`` (with the seeds) beside a row that stands on its other
    seeds, or a row of its own; the CSV's ``failed`` column."""
    failed_seeds: dict[str, list[str]] = {}
    for j in failed:
        if j.scenario == scenario and j.kind in ("train", "heuristic", "planning") and not j.eval_scenario:
            failed_seeds.setdefault(j.method, []).append("" if j.seed is None else f"s{j.seed}")
    for m, seeds in failed_seeds.items():
        what = "FAILED" + (f" ({', '.join(s for s in seeds if s)})" if any(seeds) else "")
        if m in methods:  # its other seeds finished: the row stands on them, and says which failed
            i = methods.index(m)
            md_rows[i][-1] += f", {what}"
            csv_rows[i]["failed"] = " ".join(s for s in seeds if s) or "failed"
        else:
            md_rows.append([display_name(m) + f" `{m}`", what, *["—"] * (width - 2)])
            csv_rows.append({"method": m, "failed": " ".join(s for s in seeds if s) or "failed"})


def _seeds_text(res: Mapping[str, Any]) -> str:
    counts = {(len(v), len(next(iter(v.values()))["per_episode"])) for v in res["train"].values() if v}
    if len(counts) == 1:
        s, e = counts.pop()
        return f"{s} seeds × {e}"
    return "their seeds' ×"


# ---- statistics ---------------------------------------------------------------------------------


def stats_table(res: Mapping[str, Any], reps: int = 2000) -> tuple[str, list[dict[str, Any]], dict[str, Any]]:
    """Markdown and CSV rows of the IQM / CI / probability-of-improvement study, and the raw numbers."""
    raw: dict[str, Any] = {}
    csv_rows: list[dict[str, Any]] = []
    sections = []
    for metric, label in METRICS.items():
        scores = method_scores(res, metric)
        if not scores:
            continue
        c = compare(scores, "mappo", reps=reps)
        raw[metric] = c
        rows = []
        for m, v in c["iqm"].items():
            p = c["poi"].get(m)
            rows.append([display_name(m) + f" `{m}`", f"{v['iqm']:.1f}", f"[{v['low']:.1f}, {v['high']:.1f}]",
                         f"{v['mean']:.1f}", f"{v['strata']}×{v['n'] // v['strata']}",
                         f"{p['poi']:.2f} [{p['low']:.2f}, {p['high']:.2f}]" if p else "—"])
            csv_rows.append({"metric": metric, "method": m, "iqm": v["iqm"], "iqm_low": v["low"], "iqm_high": v["high"],
                             "mean": v["mean"], "n": v["n"], "seeds": v["strata"],
                             "p_mappo_better": p["poi"] if p else "", "p_low": p["low"] if p else "",
                             "p_high": p["high"] if p else ""})
        sections += [f"## {label}", "", _md_table(
            ["Method", "IQM", "95% CI", "mean", "seeds×episodes", "P(MAPPO > method) [95% CI]"], rows), ""]
    verdict = learned_verdict(raw)
    text = "\n".join([
        "# Statistics the paper lacks",
        "",
        "IQM = interquartile mean (25% trimmed mean) of all episode scores pooled over seeds; 95% CI by a "
        f"{_REPS_TEXT.format(reps=reps)}: training seeds resampled with replacement, then "
        "each drawn seed's episodes resampled with replacement within it; a heuristic is one stratum). "
        "P(MAPPO > method) = probability that an episode of MAPPO scores higher than an episode of the other "
        "method (ties count one half; rliable's probability of improvement), CI by the same bootstrap on both. "
        "A CI of P containing 0.5 means the two methods do not separate at this sample size.",
        "",
        "## Verdict: do the learned methods separate?",
        "",
        *verdict,
        "",
        *sections,
    ])
    return text + "\n", csv_rows, raw


def learned_verdict(raw: Mapping[str, Any]) -> list[str]:
    """Plain sentences on MAPPO against IPPO and CPPO (and the variants), per metric."""
    lines = []
    for metric, c in raw.items():
        for m in ("ippo", "cppo", *VARIANTS):
            if m in c["poi"]:
                lines.append(f"- {METRICS[metric]}: {c['poi'][m]['verdict']}.")
    if not lines:
        return ["- (MAPPO and at least one other learned method are needed for a verdict.)"]
    c0 = next(iter(raw.values()))["iqm"].get("mappo", {})
    size = f"{c0.get('strata', '?')} seeds × {c0.get('n', 0) // max(1, c0.get('strata', 1))} episodes"
    summary, marginal, n_tests = [], False, 0
    for m in ("ippo", "cppo", *VARIANTS):
        parts = []
        for metric, c in raw.items():
            if m not in c["poi"]:
                continue
            p = c["poi"][m]
            n_tests += 1
            if p["low"] > 0.5:
                parts.append(f"MAPPO better on {METRICS[metric]}")
                marginal |= p["low"] < 0.56
            elif p["high"] < 0.5:
                parts.append(f"{m.upper()} better on {METRICS[metric]}")
                marginal |= p["high"] > 0.44
            else:
                parts.append(f"within noise on {METRICS[metric]}")
            overlap = c["iqm"][m]["low"] <= c0_high(c) and c["iqm"][m]["high"] >= c0_low(c)
            parts[-1] += " (IQM CIs overlap)" if overlap else " (IQM CIs disjoint)"
        if parts:
            summary.append(f"MAPPO vs {m.upper()}: " + "; ".join(parts))
    lines.append("")
    if not any("better" in s_ for s_ in summary):
        lines.append(f"**In short: the learned methods do not separate: every P(MAPPO > X) CI contains 0.5 at {size}, "
                     "as in the release.**")
    else:
        lines.append(f"**In short ({size}): " + ". ".join(summary) + ".**")
        if marginal:
            lines.append("")
            lines.append(f"The separations found are marginal (a CI bound within 0.06 of 0.5) and {n_tests} comparisons "
                         "are made at 95% each, so read them as weak evidence: the learned methods are close, and none "
                         "dominates the others on both metrics.")
    return lines


# ---- generalization -----------------------------------------------------------------------------


def c0_low(c: Mapping[str, Any]) -> float:
    return float(c["iqm"].get("mappo", {}).get("low", math.nan))


def c0_high(c: Mapping[str, Any]) -> float:
    return float(c["iqm"].get("mappo", {}).get("high", math.nan))


def generalization_table(res: Mapping[str, Any], scenario: str, reps: int = 2000) -> tuple[str, list[dict[str, Any]]]:
    """Each learned method trained on ``scenario``, evaluated on the other presets (reward and completion), then
    its reward against each reference heuristic's (:func:`reference_gaps`; ``reps`` bootstrap resamples)."""
    tr = res["transfer"]
    if not tr:
        return "", []
    evals: list[str] = []
    for m in tr:
        evals.extend(e for e in tr[m] if e not in evals)
    order = [p for p in list_presets() if p in evals]
    cols = [scenario, *order]
    csv_rows, md_rows = [], []
    extras = [m for m in dict.fromkeys([*res["train"], *tr]) if m not in (*LEARNED, *VARIANTS)]  # configuration rows
    learned_rows = [m for m in (*LEARNED, *VARIANTS, *extras) if m in tr or m in res["train"]]
    for m in learned_rows:
        cells = [display_name(m) + f" `{m}`"]
        for ev in cols:
            seeds = _learned_cell(res, m, ev, scenario)
            if not seeds:
                cells.append("—")
                continue
            k = aggregate_learned(seeds)
            cells.append(f"{k['episode_reward_mean']:.0f} ± {k['episode_reward_std']:.0f} / {k['completion_rate']:.1f}%")
            csv_rows.append({"method": m, "train_scenario": scenario, "eval_scenario": ev, "seeds": k["seeds"],
                             **{kk: v for kk, v in _flatten(k).items() if kk not in ("policy", "scenario", "seeds")}})
        md_rows.append(cells)
    for m in res.get("transfer_heuristic", {}):
        cells = [display_name(m) + f" `{m}` (heuristic, reference)"]
        for ev in cols:
            kpis = (_heuristic_cell(res, m, ev, scenario) or {}).get("kpis")
            if not kpis:
                cells.append("—")
                continue
            cells.append(f"{kpis['episode_reward_mean']:.0f} ± {kpis['episode_reward_std']:.0f} / {kpis['completion_rate']:.1f}%")
            csv_rows.append({"method": m, "train_scenario": "", "eval_scenario": ev, "seeds": 0,
                             **{kk: v for kk, v in _flatten(kpis).items() if kk not in ("policy", "scenario", "seeds")}})
        md_rows.append(cells)
    gaps = reference_gaps(res, scenario, cols, learned_rows, reps)
    text = "\n".join([
        f"# Generalization: policies trained on `{scenario}`",
        "",
        "Each cell: episode reward mean ± std / completion %, over the trained seeds × held-out episodes "
        f"(env seeds {EVAL_SEED_BASE} + i) of that preset; first column: the training scenario itself. No retraining. The "
        f"heuristic reference row (no training) uses its 30-episode protocol (env seeds {HEURISTIC_SEED_BASE} + i) on each preset.",
        "",
        _md_table(["Method (trained on " + scenario + ")", *[f"`{c}`" for c in cols]], md_rows),
        *gaps,
    ])
    return text + "\n", csv_rows


def _learned_cell(res: Mapping[str, Any], method: str, ev: str, scenario: str) -> Mapping[int, Any]:
    """Seed -> result of a learned row on ``ev``: its own evaluation on the training ``scenario``, else its transfer."""
    return res["train"].get(method, {}) if ev == scenario else res["transfer"].get(method, {}).get(ev, {})


def _heuristic_cell(res: Mapping[str, Any], method: str, ev: str, scenario: str) -> Mapping[str, Any] | None:
    """The result of a reference heuristic on ``ev`` (its own protocol on the training ``scenario``), or None."""
    return res["heuristic"].get(method) if ev == scenario else res["transfer_heuristic"].get(method, {}).get(ev)


def reference_gaps(res: Mapping[str, Any], scenario: str, cols: Sequence[str], learned: Sequence[str],
                   reps: int = 2000) -> list[str]:
    """The generalization table's second part: each learned row's episode reward minus each reference heuristic's, per preset.

    Each cell is the difference of the means with its 95% percentile-bootstrap interval, the training
    seeds' mean rewards (one value per seed) resampled against the heuristic's episodes
    (:func:`fv_sb3.analysis.stats.bootstrap_diff_ci`, seed 0). The last two columns count the cells (the training
    scenario's included) where the learned mean is at least the heuristic's, and where the whole interval
    lies above zero.

    :return: the Markdown lines (none without a reference heuristic)
    """
    lines: list[str] = []
    for h in res.get("transfer_heuristic", {}):
        rows = []
        for m in learned:
            cells, at_least, above, n = [f"`{m}`"], 0, 0, 0
            for ev in cols:
                seeds, ref = _learned_cell(res, m, ev, scenario), _heuristic_cell(res, h, ev, scenario)
                if not seeds or not ref:
                    cells.append("—")
                    continue
                mine = [float(np.mean([e["episode_reward"] for e in seeds[s]["per_episode"]])) for s in sorted(seeds)]
                theirs = [float(e["episode_reward"]) for e in ref["per_episode"]]
                diff = float(np.mean(mine) - np.mean(theirs))
                low, high = bootstrap_diff_ci(mine, theirs, reps=reps, seed=0)
                mark = "▲" if low > 0 else "▼" if high < 0 else "·"
                cells.append(f"{diff:+.0f} [{low:+.0f}, {high:+.0f}] {mark}")
                n += 1
                at_least += diff >= 0
                above += low > 0
            rows.append([*cells, f"{at_least} of {n}", f"{above} of {n}"])
        lines += [
            "",
            f"## Against {display_name(h)} (`{h}`)",
            "",
            f"Episode reward, learned minus `{h}`: difference of the means [95% bootstrap interval: the training "
            "seeds' mean rewards resampled against the heuristic's episodes]. ▲ the interval lies above zero, "
            "▼ below, · it contains zero.",
            "",
            _md_table(["Method", *[f"`{c}`" for c in cols], "mean ≥", "▲"], rows),
        ]
    return lines


# ---- everything ---------------------------------------------------------------------------------


def recorded_bootstrap_reps(root: str | Path) -> int | None:
    """The bootstrap replications ``root/stats.md`` states it was built with; None without one (or unstated)."""
    try:
        text = (Path(root) / "stats.md").read_text()
    except OSError:
        return None
    pattern = re.escape(_REPS_TEXT).replace(re.escape("{reps}"), r"(\d+)")
    match = re.search(pattern, text)
    return int(match.group(1)) if match else None


def build_reports(out: str | Path, scenario: str, settings: Mapping[str, Any] | None = None, reps: int = 2000,
                  figures: bool = True, jobs: Sequence[Job] | None = None, stats: bool = True,
                  failed: Sequence[Job] = ()) -> dict[str, Path]:
    """Write every report file of one scenario from its saved results; return name -> path of what was written.

    :param jobs: report only these jobs' results (the grid asked for); None: every result under ``out/scenario``
    :param stats: also write ``stats.md`` / ``stats.csv`` (False keeps the ones there)
    :param failed: jobs that failed in this run of the grid, marked in Table III (:func:`table3`)
    """
    out = Path(out)
    root = study_dir(out, scenario)
    res = load_results(out, scenario, jobs)
    written: dict[str, Path] = {}
    failed = [j for j in failed if j.scenario == scenario]
    if not res["heuristic"] and not res["train"] and not failed:
        return written
    md, rows = table3(res, scenario, settings, failed)
    atomic_write_text(root / "table3.md", md)
    write_csv(root / "table3.csv", rows)
    written.update(table3_md=root / "table3.md", table3_csv=root / "table3.csv")
    if not res["heuristic"] and not res["train"]:  # every job failed: nothing else stands on these results
        for name in ("stats.md", "stats.csv", "generalization.md", "generalization.csv", "fig4_learning_curves.png"):
            (root / name).unlink(missing_ok=True)
        return written
    board = write_grid_board(out, scenario, res, learning_curves, md)
    if board is not None:
        written["tensorboard"] = board
    if stats:
        md, rows, _ = stats_table(res, reps=reps)
        atomic_write_text(root / "stats.md", md)
        write_csv(root / "stats.csv", rows)
        written.update(stats_md=root / "stats.md", stats_csv=root / "stats.csv")
    md, rows = generalization_table(res, scenario, reps)
    if rows:
        atomic_write_text(root / "generalization.md", md)
        write_csv(root / "generalization.csv", rows)
        written.update(generalization_md=root / "generalization.md", generalization_csv=root / "generalization.csv")
    if figures:
        learned = [m for m in (*LEARNED, *VARIANTS) if m in res["train"]]
        if learned and fig4_learning_curves(
                out, scenario, learned, root / "fig4_learning_curves.png",
                int((settings or {}).get("eval_episodes_during_training", 10)),
                {m: sorted(res["train"][m]) for m in learned}):
            written["fig4"] = root / "fig4_learning_curves.png"
        elif (root / "fig4_learning_curves.png").exists():  # no curve to draw: never an old figure beside new tables
            (root / "fig4_learning_curves.png").unlink()
            logger.warning("warning: %s removed: no readable learning curve (eval.csv) to draw",
                           root / "fig4_learning_curves.png")
        fig3_network(scenario, root / "fig3_network.png")
        written["fig3"] = root / "fig3_network.png"
    return written
