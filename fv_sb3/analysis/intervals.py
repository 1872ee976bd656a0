"""Means with 95% stratified-bootstrap intervals of a study's learned rows beside the record's rows, from the saved
results only.

:func:`interval_rows` reads two ablation folders (each ``<folder>/<scenario>/runs/*/result.json``, nothing is
trained or evaluated): the **study** (``src``) whose learned rows are compared, and the **record** (``record``)
holding the rows they are compared with. In table order:

- each base row of the record (by default the training method of each study row, ``mappo`` for ``mappo+NAME``)
  on all its seeds, then on the study's seeds only (the same training seeds);
- with ``cloned``, each study row's actor after behaviour cloning and before PPO (``held_out.per_episode`` of
  each seed's ``train/imitation.json``); rows whose clones played the same episodes alike share one line;
- the study's learned rows;
- the record's heuristic and planning rows named in ``methods`` (default :data:`DEFAULT_METHODS`, those recorded).

Intervals as in :mod:`fv_sb3.analysis.tradeoff`: the mean of each KPI of :data:`~fv_sb3.analysis.tradeoff.KPIS`
over the pooled per-episode values, its interval :func:`~fv_sb3.analysis.stats.stratified_bootstrap_ci` of the
mean (one stratum per training seed; a heuristic's or planning row's episodes one stratum), seeded, so that
the same results give the same table.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fv_sb3.analysis.reports import method_scores
from fv_sb3.analysis.stats import stratified_bootstrap_ci
from fv_sb3.analysis.tradeoff import KPIS
from fv_sb3.inputs import InputError, read_json
from fv_sb3.study.jobs import base_method, study_dir
from fv_sb3.study.results import load_results

__all__ = ["DEFAULT_METHODS", "IMITATION", "IntervalError", "cloned_scores", "interval_rows", "intervals_table", "seed_words"]

DEFAULT_METHODS = ("mmde", "mmde_bw", "mmde_urgent", "planner", "oracle")
"""The record's rows shown by default (the MMDE family and the planning references), those it holds."""
IMITATION = "train/imitation.json"
"""A run's behaviour-cloning summary (relative to its job folder): ``held_out`` is the cloned actor's evaluation."""

Scores = dict[str, list[np.ndarray]]  # KPI -> one array of episodes per stratum


class IntervalError(InputError):
    """A folder or row name the table cannot be built from; the message names it and what is allowed."""


def seed_words(seeds: Sequence[int]) -> str:
    """``0-2`` for consecutive seeds, else a comma list."""
    s = sorted(seeds)
    return f"{s[0]}-{s[-1]}" if len(s) > 2 and s == list(range(s[0], s[-1] + 1)) else ",".join(map(str, s))


def _results(folder: str | Path, scenario: str, option: str) -> dict[str, Any]:
    root = study_dir(folder, scenario)
    if not root.is_dir():
        raise IntervalError(f"{option} {str(folder)!r} holds no study of {scenario} ({root} is not a folder); "
                            "allowed: the --out of experiments/ablation.py")
    return load_results(folder, scenario)


def _choose(asked: Sequence[str] | None, present: Sequence[str], option: str, what: str) -> list[str]:
    if asked is None:
        return list(present)
    unknown = [m for m in asked if m not in present]
    if unknown:
        raise IntervalError(f"{option}: {', '.join(unknown)} not among {what}; allowed: {', '.join(present) or 'none'}")
    return list(asked)


def cloned_scores(src: str | Path, scenario: str, method: str, seeds: Sequence[int]) -> Scores | None:
    """KPI -> the cloned actor's held-out episodes of ``method``, one array per seed; None when a seed's run has no
    ``train/imitation.json`` (not trained with behaviour cloning)."""
    out: Scores = {k: [] for k in KPIS}
    for s in seeds:
        path = study_dir(src, scenario) / "runs" / f"{method}_s{s}" / IMITATION
        if not path.is_file():
            return None
        data = read_json(path, str(path), "a behaviour-cloning summary (rerun the job)", IntervalError)
        episodes = (data.get("held_out") or {}).get("per_episode") if isinstance(data, dict) else None
        if not isinstance(episodes, list) or not episodes:
            raise IntervalError(f"{path}: no held_out.per_episode; rerun the job to evaluate its cloned actor")
        for k in KPIS:
            out[k].append(np.array([float(e[k]) for e in episodes]))
    return out


def _row(label: str, kind: str, scores: Scores, reps: int) -> dict[str, Any]:
    strata = scores[next(iter(KPIS))]
    row: dict[str, Any] = {"row": label, "kind": kind, "seeds": len(strata) if kind != "reference" else 0,
                           "episodes": sum(s.size for s in strata)}
    for k in KPIS:
        lo, hi = stratified_bootstrap_ci(scores[k], statistic=np.mean, reps=reps, seed=0)
        row.update({k: float(np.concatenate(scores[k]).mean()), f"{k}_low": lo, f"{k}_high": hi})
    return row


def _same(a: Scores, b: Scores) -> bool:
    return all(len(a[k]) == len(b[k]) and all(np.array_equal(x, y) for x, y in zip(a[k], b[k])) for k in KPIS)


def interval_rows(src: str | Path, record: str | Path, scenario: str, rows: Sequence[str] | None = None,
                  base: Sequence[str] | None = None, seeds: Sequence[int] | None = None,
                  methods: Sequence[str] | None = None, cloned: bool = False, reps: int = 2000) -> list[dict[str, Any]]:
    """The table's rows (see the module's docstring), each with ``row`` (its label), ``kind`` (``learned``,
    ``cloned``, ``reference``), ``seeds``, ``episodes`` and per KPI its mean, ``<kpi>_low``, ``<kpi>_high``.

    Every name is checked before any resampling.

    :param rows: the study's learned rows (None: all)
    :param base: the record's learned rows (None: the training method of each study row, those recorded)
    :param seeds: the training seeds of the record's restricted rows (None: the study rows' seeds)
    :param methods: the record's heuristic and planning rows (None: :data:`DEFAULT_METHODS` recorded)
    :raises IntervalError: a folder without the study, a row or seed it does not hold, no cloning summary
    """
    study, rec = _results(src, scenario, "--from"), _results(record, scenario, "--record")
    rows = _choose(rows, [m for m in method_scores(study, "completion_rate") if m in study["train"]], "--rows",
                   f"the learned rows of {study_dir(src, scenario)}")
    if not rows:
        raise IntervalError(f"--from {str(src)!r}: {study_dir(src, scenario)} holds no learned result; "
                            f"run experiments/ablation.py --scenario {scenario} --out {src} first")
    learned = [m for m in method_scores(rec, "completion_rate") if m in rec["train"]]
    base = _choose(base if base is not None else [b for b in dict.fromkeys(map(base_method, rows)) if b in learned],
                   learned, "--base", f"the learned rows of {study_dir(record, scenario)}")
    seeds = sorted(seeds if seeds is not None else {s for m in rows for s in study["train"][m]})
    for b in base:
        if set(seeds) - set(rec["train"][b]):
            raise IntervalError(f"--seeds {seed_words(seeds)}: the record's {b} has seeds {seed_words(list(rec['train'][b]))}; "
                                "allowed: some of those")
    refs = [*rec["heuristic"], *rec["planning"]]
    methods = _choose(methods if methods is not None else [m for m in DEFAULT_METHODS if m in refs], refs, "--methods",
                      f"the heuristic and planning rows of {study_dir(record, scenario)}")
    clones: list[tuple[list[str], Scores]] = []
    for m in rows if cloned else ():
        c = cloned_scores(src, scenario, m, sorted(study["train"][m]))
        match = next((g for g in clones if c is not None and _same(g[1], c)), None)
        if match:
            match[0].append(m)
        elif c is not None:
            clones.append(([m], c))
    if cloned and not clones:
        raise IntervalError(f"--cloned: no run of {', '.join(rows)} holds {IMITATION}; allowed: rows trained with "
                            "behaviour cloning (--bc-teacher)")
    rec_scores = {k: method_scores(rec, k, planning=True) for k in KPIS}
    study_scores = {k: method_scores(study, k) for k in KPIS}
    out = []
    for b in base:
        order = sorted(rec["train"][b])
        out.append(_row(f"`{b}` (record, seeds {seed_words(order)})", "learned", {k: rec_scores[k][b] for k in KPIS}, reps))
        if seeds != order:
            pick = [order.index(s) for s in seeds]
            out.append(_row(f"`{b}`, seeds {seed_words(seeds)}", "learned",
                            {k: [rec_scores[k][b][i] for i in pick] for k in KPIS}, reps))
    for names, c in clones:
        out.append(_row("cloned actor, before PPO (" + ", ".join(f"`{m}`" for m in names) + ")", "cloned", c, reps))
    out += [_row(f"`{m}`", "learned", {k: study_scores[k][m] for k in KPIS}, reps) for m in rows]
    out += [_row(f"`{m}`", "reference", {k: rec_scores[k][m] for k in KPIS}, reps) for m in methods]
    return out


def intervals_table(rows: Sequence[dict[str, Any]]) -> str:
    """The Markdown table of :func:`interval_rows`: a row per line, ``mean [low, high]`` per KPI, seeds x episodes
    (a heuristic's or planning row's episodes)."""
    lines = ["| Row | " + " | ".join(KPIS.values()) + " | seeds x episodes |", "|---|" + "---:|" * (len(KPIS) + 1)]
    for r in rows:
        n = f"{r['seeds']} x {r['episodes'] // r['seeds']}" if r["seeds"] and r["episodes"] % r["seeds"] == 0 \
            else f"{r['seeds']} seeds, {r['episodes']}" if r["seeds"] else str(r["episodes"])
        cells = [f"{r[k]:.1f} [{r[f'{k}_low']:.1f}, {r[f'{k}_high']:.1f}]" for k in KPIS]
        lines.append(f"| {r['row']} | " + " | ".join(cells) + f" | {n} |")
    return "\n".join(lines) + "\n"
