"""A study's outputs: ``best.yaml``, ``trials.csv``, plots, ``summary.md``, ``invocations.json`` and, unless
``--no-tensorboard``, the TensorBoard board ``tensorboard/`` (one HParams session per trial,
:mod:`fv_sb3.dashboards.study`).

Every file is written atomically (:mod:`fv_sb3.io`): a reader, or a rerun after kill -9, sees the
previous version or the new one. ``best.yaml`` (and ``pareto/trial_<n>.yaml``) is the
``--hyperparams`` format of ``experiments/train.py``: PPO in a zoo ``default:`` block, the tuned
reward weights in ``env_overrides:``.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import optuna
import yaml
from optuna.trial import FrozenTrial, TrialState

from fv_sb3.dashboards.study import write_study_board
from fv_sb3.env.layout import TUNING_SEED_BASE
from fv_sb3.io import atomic_path, atomic_write_json, atomic_write_text
from fv_sb3.marl.hyperparams import load_hyperparams
from fv_sb3.tuning.settings import TRIAL_SEED_BASE, TuneSettings
from fv_sb3.tuning.study import defaults_trials

__all__ = ["record_invocation", "trial_yaml", "write_outputs"]


def trial_yaml(trial: FrozenTrial, method: str, scenario: str, header: str) -> str:
    """The ``--hyperparams`` YAML of one trial: the ``method:`` it trains (so that it is also a configuration row
    of ``experiments/ablation.py --methods FILE``), a full ``default:`` block and an ``env_overrides:`` mapping."""
    hp = load_hyperparams(method, scenario, overrides=trial.user_attrs.get("hyperparams", {}))
    env = dict(trial.user_attrs.get("env_overrides", {}))
    body = {"method": method, "default": dataclasses.asdict(hp), "env_overrides": env}
    return header + yaml.safe_dump(body, sort_keys=False)


def _complete(study: optuna.Study) -> list[FrozenTrial]:
    return [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]


def _plot(fn, path: Path, **kw) -> str | None:
    """Save an optuna matplotlib plot; return an error text instead of raising."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ax = fn(**kw)
        fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
        fig.set_size_inches(9, 6)
        fig.tight_layout()
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=90, format="png")
        plt.close("all")
        return None
    except Exception as exc:  # noqa: BLE001
        plt.close("all")
        return f"{type(exc).__name__}: {exc}"


def write_outputs(study: optuna.Study, out: str | Path, settings: TuneSettings, info: Mapping[str, Any]) -> dict[str, Any]:
    """``best.yaml``, ``trials.csv``, ``history.png``, ``importances.png``, ``pareto.png``, ``summary.md`` and the
    TensorBoard board ``tensorboard/`` (with ``settings.tensorboard``)."""
    from optuna.visualization import matplotlib as ovm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trials = study.get_trials(deepcopy=False)
    complete = _complete(study)
    states = {s.name: sum(t.state == s for t in trials) for s in TrialState}
    notes: list[str] = []
    best = None
    pareto: list[Any] = []
    names = settings.metric_keys
    if complete:
        if settings.multi_objective:
            pareto = sorted(study.best_trials, key=lambda t: -t.values[0])
            best = pareto[0]  # the front's highest completion
            for t in pareto:
                atomic_write_text(out / "pareto" / f"trial_{t.number:04d}.yaml",
                                  trial_yaml(t, settings.method, settings.scenario, _header(study, t, names)))
        else:
            best = study.best_trial
        atomic_write_text(out / "best.yaml", trial_yaml(best, settings.method, settings.scenario, _header(study, best, names)))
    try:
        frame = study.trials_dataframe()
        with atomic_path(out / "trials.csv") as tmp:
            frame.to_csv(tmp, index=False)
    except Exception as exc:  # noqa: BLE001
        notes.append(f"trials.csv: {exc}")
    if complete:
        if settings.multi_objective:
            for i, name in enumerate(names):
                err = _plot(ovm.plot_optimization_history, out / f"history_{name}.png", study=study,
                            target=lambda t, i=i: t.values[i], target_name=name)
                if err:
                    notes.append(f"history_{name}.png not drawn: {err}")
            err = _plot(ovm.plot_pareto_front, out / "pareto.png", study=study, target_names=names)
            if err:
                notes.append(f"pareto.png not drawn: {err}")
        else:
            err = _plot(ovm.plot_optimization_history, out / "history.png", study=study, target_name=names[0])
            if err:
                notes.append(f"history.png not drawn: {err}")
    if len(complete) >= 2:
        target = (lambda t: t.values[0]) if settings.multi_objective else None
        err = _plot(ovm.plot_param_importances, out / "importances.png", study=study, target=target,
                    target_name=names[0])
        if err:
            notes.append(f"importances.png not drawn: {err}")
    else:
        notes.append("importances.png not drawn: parameter importances need at least 2 complete trials")
    importances: dict[str, float] = {}
    if len(complete) >= 2:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                importances = optuna.importance.get_param_importances(
                    study, target=(lambda t: t.values[0]) if settings.multi_objective else None)
        except Exception as exc:  # noqa: BLE001
            notes.append(f"importances: {exc}")
    summary = _summary(study, settings, info, states, best, pareto, importances, notes, out)
    atomic_write_text(out / "summary.md", summary)
    if settings.tensorboard:  # one HParams session per trial: tensorboard --logdir <out>
        write_study_board(study, out, list(names), summary)
    return {"best": best.number if best is not None else None, "states": states, "notes": notes}


def _header(study: optuna.Study, t: FrozenTrial, names: Sequence[str]) -> str:
    vals = ", ".join(f"{n}={v:.4g}" for n, v in zip(names, t.values, strict=False))
    return (f"# Tuned by hpo/tune_reward.py: study {study.study_name!r}, trial {t.number} ({vals}).\n"
            "# Use: python experiments/train.py --hyperparams best.yaml   (default: PPO hyperparameters, zoo format),\n"
            "# or as its own row: python experiments/ablation.py --methods default,best.yaml\n"
            "# env_overrides: the tuned reward weights (env options); the full-budget evaluation uses the default reward.\n")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _summary(study: optuna.Study, s: TuneSettings, info: Mapping[str, Any], states: Mapping[str, int],
             best: FrozenTrial | None, pareto: Sequence[FrozenTrial], importances: Mapping[str, float],
             notes: Sequence[str], out: Path) -> str:
    names = s.metric_keys
    defaults = defaults_trials(study, s)
    n0 = defaults[0].number if defaults else 0  # the paper's defaults: trial 0 unless that one was lost
    lines = [f"# Optuna study `{study.study_name}`", ""]
    lines += ["Made by `hpo/tune_reward.py` (rebuild with the same command: finished trials are kept).", ""]
    lines += ["## Settings", "", "| setting | value |", "|-|-|"]
    for k, v in {**dataclasses.asdict(s), **{k: v for k, v in info.items() if k not in ("invocations",)}}.items():
        lines.append(f"| {k} | `{v}` |")
    lines += ["", f"Objective: {' vs '.join(names)} of the policy (sampled actions) under the scenario's **default** "
              f"reward, {s.eval_episodes} episodes on held-out env seeds {TUNING_SEED_BASE}+i, mean over "
              f"{s.seeds_per_trial} training seeds (run seeds {TRIAL_SEED_BASE}+k). Trial {n0} is the paper's defaults.", ""]
    inv = info.get("invocations") or []
    if inv:
        lines += ["## Runs of this study", "", "| started | command | trials run | wall-clock (s) | interrupted |", "|-|-|-|-|-|"]
        for r in inv:
            lines.append(f"| {r.get('started')} | `{r.get('command')}` | {r.get('ran')} | {r.get('wall_s', 0):.0f} "
                         f"| {r.get('interrupted')} |")
        lines.append("")
    lines += ["## Trials", "", "| state | count |", "|-|-|"] + [f"| {k} | {v} |" for k, v in states.items() if v] + [""]
    complete = _complete(study)
    if best is not None:
        lines += ["## Best trial" + (" (highest completion on the Pareto front)" if s.multi_objective else ""), ""]
        lines.append(f"Trial {best.number}: " + ", ".join(f"{n} = {v:.4g}" for n, v in zip(names, best.values, strict=False)))
        t0 = next((t for t in complete if t.number == n0), None)
        if t0 is not None and not s.multi_objective:
            lines += ["", f"The paper's defaults (trial {n0}) at the same budget: {names[0]} = {t0.values[0]:.4g}."]
        lines += ["", "`best.yaml` (PPO in the `default:` block, reward weights in `env_overrides:`):", "",
                  "| parameter | value |", "|-|-|"]
        for k, v in best.params.items():
            lines.append(f"| {k} | {_fmt(v)} |")
        for k in ("w_energy", "batch_size", "actor_net", "critic_net"):
            if k in best.user_attrs:
                lines.append(f"| {k} (used) | {_fmt(best.user_attrs[k])} |")
        lines.append("")
    if pareto:
        lines += ["## Pareto front", "", "| trial | " + " | ".join(names) + " |", "|-|" + "-|" * len(names)]
        for t in pareto:
            lines.append(f"| {t.number} | " + " | ".join(f"{v:.4g}" for v in t.values) + " |")
        lines += ["", "![pareto](pareto.png)", ""]
    if complete and not s.multi_objective:
        top = sorted(complete, key=lambda t: t.values[0], reverse=s.directions[0] == "maximize")[:10]
        lines += ["## Top 10", "", f"| trial | {names[0]} | actor_lr | critic_lr | n_epochs | n_steps | batch | ent_coef | w_latency |",
                  "|-|-|-|-|-|-|-|-|-|"]
        for t in top:
            p = t.params
            lines.append(f"| {t.number} | {t.values[0]:.4g} | " + " | ".join(_fmt(p.get(k, "")) for k in (
                "actor_lr", "critic_lr", "n_epochs", "n_steps", "batch_size", "ent_coef", "w_latency")) + " |")
        lines += ["", "![history](history.png)", ""]
    if importances:
        lines += ["## Parameter importances (fANOVA)", "", "| parameter | importance |", "|-|-|"]
        lines += [f"| {k} | {v:.3f} |" for k, v in list(importances.items())[:15]]
        lines += ["", "![importances](importances.png)", ""]
    reasons = ("error", "diverged", "lost")
    failed = [t for t in study.get_trials(deepcopy=False) if any(r in t.user_attrs for r in reasons)]
    if failed:
        lines += ["## Failed or diverged trials", ""]
        lines += [f"- trial {t.number} ({t.state.name}): " + next(str(t.user_attrs[r]) for r in reasons if r in t.user_attrs)
                  for t in failed]
        lines.append("")
    comp = out / "comparison.md"
    if comp.exists():
        lines += [comp.read_text().strip(), ""]
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(lines)


def record_invocation(out: str | Path, entry: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Append one run of the script to ``<out>/invocations.json``; return them all."""
    path = Path(out) / "invocations.json"
    data = json.loads(path.read_text()) if path.exists() else []
    data.append(dict(entry))
    atomic_write_json(path, data)
    return data
