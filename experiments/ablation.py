"""The ablation of Table III: every method over seeds, held-out evaluation, honest statistics, into reports/.

    python experiments/ablation.py                                # the default study (`make run`)
    python experiments/ablation.py --jobs 2 --methods default,variants
    python experiments/ablation.py --scenario paper_network_aware
    python experiments/ablation.py --quick --out /tmp/abl         # smoke test, well under a minute
    python experiments/ablation.py --report-only                  # rebuild tables and figures, no training

Grid: every (method, scenario, seed) is an independent job with its own folder under
``<out>/<scenario>/runs/<method>_s<seed>/`` (``train/`` holds the train run, ``result.json`` the
held-out KPIs and per-episode values); heuristics are jobs ``runs/<heuristic>/`` and the
generalization evaluations jobs ``generalization/<method>_s<seed>__<preset>/``. Results are written
as each job finishes; a rerun skips finished jobs and resumes interrupted ones from their checkpoints;
Ctrl-C keeps everything finished (and the running trainings' checkpoints) and exits with status 130.

Protocol: learned methods train for the paper's budget (200k env steps, the YAMLs), then their final
model is evaluated on 10 held-out episodes (env seeds 10000 + i, sampled actions); heuristics on 30
episodes (env seeds 42 + i). Reports (:mod:`fv_sb3.reports`): ``table3.md/.csv``, ``stats.md/.csv``
(IQM, stratified bootstrap CIs, probability of improvement), ``generalization.md/.csv``,
``fig4_learning_curves.png``, ``fig3_network.png``, and ``ablation_log.jsonl`` (one line per run of
this script: command, grid, wall-clock).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fv_sb3.ablation import AblationSettings
from fv_sb3.cli import add_dataclass_args, dataclass_from_namespace, settings_from

DEFAULT_METHODS = "default"


@dataclass
class Args(AblationSettings):
    """The command line: :class:`fv_sb3.ablation.AblationSettings`'s options (defined there), then this script's own."""

    scenario: list[str] = field(default_factory=lambda: ["network_aware"])
    """training scenario(s), each its own study in <out>/<scenario>/ (fv_sb3.env.list_presets())"""
    methods: str = DEFAULT_METHODS
    """comma-separated methods and groups: mappo, ippo, cppo, mappo_masked, mappo_lstm, any heuristic, or the groups learned (mappo,ippo,cppo), variants (mappo_masked,mappo_lstm), heuristics (all nine), default (learned + heuristics), all"""
    seeds: str = "0-4"
    """training seeds: a range 0-4 and/or a comma list 0,1,7"""
    jobs: int = min(2, os.cpu_count() or 1)
    """worker processes, one torch thread each (0: run every job in this process)"""
    quick: bool = False
    """smoke test: 2 seeds x 2048 env steps of mappo and ippo, 3 episodes, 3 heuristics on 5 episodes, one generalization preset (explicit flags still win)"""
    out: str = "reports"
    """output root: <out>/<scenario>/ gets the run folders, tables and figures"""
    generalization: list[str] = field(default_factory=lambda: ["auto"])
    """presets the network_aware-trained models are also evaluated on: auto (every other preset, for network_aware only), none, or names"""
    bootstrap_reps: int = 2000
    """bootstrap replications of the confidence intervals"""
    report_only: bool = False
    """rebuild the reports from the saved results, train and evaluate nothing"""
    no_progress: bool = False
    """hide the progress bar"""


NOT_FLAGS = ("eval_seed_base", "heuristic_seed", "eval_episodes_during_training", "n_envs")
"""AblationSettings fields kept at the protocol's values on the command line."""
QUICK = dict(methods="mappo,ippo,onboard,random,mmde", seeds="0,1", env_steps=2048, episodes=3, heuristic_episodes=5,
             generalization=["easy"], eval_freq=1024, checkpoint_freq=1024, bootstrap_reps=200)
"""--quick's values, applied to every option left at its default."""


def build_parser() -> argparse.ArgumentParser:
    """Argparse parser derived from :class:`Args` (one definition per option)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    add_dataclass_args(parser, Args, exclude=NOT_FLAGS, rename={"hyperparams_file": "--hyperparams"})
    return parser


def parse_args(argv: list[str] | None = None) -> Args:
    parser = build_parser()
    ns = parser.parse_args(argv)
    args = dataclass_from_namespace(Args, ns)
    if args.quick:
        defaults = Args()
        for k, v in QUICK.items():
            if getattr(args, k) == getattr(defaults, k):
                setattr(args, k, v)
    return args


# ---- validation: every option, before any work --------------------------------------------------


class OptionError(ValueError):
    """A bad command-line option; the message names the option, the value and what is allowed."""


def _bad(option: str, value: Any, allowed: str) -> OptionError:
    return OptionError(f"--{option.replace('_', '-')} {value!r} is not allowed; allowed: {allowed}")


def expand_methods(spec: str) -> list[str]:
    """Method names from ``--methods`` (groups expanded, order kept, duplicates dropped)."""
    from fv_sb3.ablation import LEARNED, VARIANTS
    from fv_sb3.baselines import HEURISTICS
    from fv_sb3.train import METHODS

    groups = {"learned": list(LEARNED), "variants": list(VARIANTS), "heuristics": list(HEURISTICS),
              "default": [*LEARNED, *HEURISTICS], "all": [*LEARNED, *VARIANTS, *HEURISTICS]}
    out: list[str] = []
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        if item in groups:
            out.extend(groups[item])
        elif item in METHODS or item in HEURISTICS:
            out.append(item)
        else:
            raise _bad("methods", item, ", ".join([*METHODS, *HEURISTICS, *groups]) + " (comma-separated)")
    if not out:
        raise _bad("methods", spec, "at least one method")
    return list(dict.fromkeys(out))


def parse_seeds(spec: str) -> list[int]:
    """Seeds from ``--seeds``: ``0-4``, ``0,1,7`` or a mix ``0-2,9``."""
    seeds: list[int] = []
    for part in (p.strip() for p in str(spec).split(",") if p.strip()):
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                seeds.extend(range(a, b + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise _bad("seeds", spec, "integers >= 0 as a range A-B (A <= B) and/or a comma list, e.g. 0-4 or 0,1,7") from None
    if not seeds or any(s < 0 for s in seeds):
        raise _bad("seeds", spec, "integers >= 0 as a range A-B and/or a comma list, e.g. 0-4 or 0,1,7")
    return list(dict.fromkeys(seeds))


def transfer_plan(args: Args, scenarios: list[str]) -> dict[str, list[str]]:
    """Training scenario -> presets its models are evaluated on (the generalization table)."""
    from fv_sb3.env import list_presets

    presets = list_presets()
    gen = list(args.generalization)
    if gen == ["none"]:
        return {}
    if gen == ["auto"]:
        return {"network_aware": [p for p in presets if p != "network_aware"]} if "network_aware" in scenarios else {}
    for g in gen:
        if g not in presets:
            raise _bad("generalization", g, "auto, none, or preset names: " + ", ".join(presets))
    return {sc: [g for g in gen if g != sc] for sc in scenarios if sc == "network_aware" or len(scenarios) == 1}


def validate(args: Args) -> tuple[list[str], list[int], dict[str, list[str]]]:
    """Check every option; return (methods, seeds, transfer plan). Raises :class:`OptionError`."""
    from fv_sb3.env import list_presets
    from fv_sb3.train import METHODS, load_hyperparams

    presets = list_presets()
    for sc in args.scenario:
        if sc not in presets:
            raise _bad("scenario", sc, ", ".join(presets))
    methods = expand_methods(args.methods)
    seeds = parse_seeds(args.seeds)
    cpus = os.cpu_count() or 1
    if not isinstance(args.jobs, int) or not 0 <= args.jobs <= max(cpus, 1) * 4:
        raise _bad("jobs", args.jobs, f"an integer 0..{max(cpus, 1) * 4} (this machine has {cpus} cores; 0 = in-process)")
    for k in ("episodes", "heuristic_episodes", "bootstrap_reps"):
        if getattr(args, k) < 1:
            raise _bad(k, getattr(args, k), "an integer >= 1")
    if args.env_steps is not None and args.env_steps < 1:
        raise _bad("env_steps", args.env_steps, "an integer >= 1 (default: the YAML's 200000)")
    for k in ("eval_freq", "checkpoint_freq"):
        if getattr(args, k) < 0:
            raise _bad(k, getattr(args, k), "an integer >= 0 (0 disables)")
    if args.hyperparams_file is not None and not Path(args.hyperparams_file).is_file():
        raise _bad("hyperparams", args.hyperparams_file, "an existing YAML file (a default: block, optional per-scenario blocks)")
    for m in methods:
        if m in METHODS:
            for sc in args.scenario:
                try:
                    load_hyperparams(m, sc, args.hyperparams_file)
                except (ValueError, FileNotFoundError) as exc:
                    raise OptionError(f"--hyperparams {args.hyperparams_file!r} for method {m}: {exc}") from None
    return methods, seeds, transfer_plan(args, args.scenario)


# ---- main ---------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    try:
        methods, seeds, transfers = validate(args)
    except OptionError as exc:
        build_parser().error(str(exc))

    from fv_sb3.ablation import build_grid, run_grid
    from fv_sb3.reports import build_reports

    resolved = str(Path(args.hyperparams_file).resolve()) if args.hyperparams_file else None
    settings = settings_from(AblationSettings, args, hyperparams_file=resolved)
    out = Path(args.out)
    report_settings = dataclasses.asdict(settings)

    def report(final: bool) -> None:
        for sc in args.scenario:
            written = build_reports(out, sc, report_settings, reps=args.bootstrap_reps, figures=final)
            if final and written:
                print(f"{sc}: wrote " + ", ".join(str(p) for p in written.values()))

    if args.report_only:
        report(final=True)
        return 0

    jobs = build_grid(out, args.scenario, methods, seeds, transfers)
    print(f"ablation: {len(jobs)} jobs ({', '.join(methods)}; seeds {seeds}; scenarios {args.scenario}) "
          f"with {args.jobs} worker(s) into {out}/", flush=True)
    t0 = time.perf_counter()
    status, rep = 0, None
    try:
        # tables refresh as train jobs finish (cheap); statistics and figures at the end
        rep = run_grid(jobs, settings, n_jobs=args.jobs, progress=not args.no_progress,
                       on_result=lambda j: j.kind == "train" and _refresh_table(out, j.scenario, report_settings))
    except KeyboardInterrupt:
        print("\ninterrupted: finished results are kept; running trainings saved checkpoints; "
              "rerun the same command to resume", file=sys.stderr)
        status = 130
    wall = time.perf_counter() - t0
    for sc in args.scenario:
        _log_run(out / sc, argv, args, methods, seeds, len(jobs), rep, wall, status)
    if rep is not None:
        print(f"grid: {len(rep.finished)} ran, {len(rep.skipped)} skipped (finished before), {len(rep.failed)} failed, "
              f"wall-clock {wall:.0f} s")
        for k, v in rep.failed.items():
            print(f"  failed: {k}: {v}", file=sys.stderr)
        if rep.failed:
            status = 1
    report(final=True)
    return status


def _refresh_table(out: Path, scenario: str, settings: dict[str, Any]) -> None:
    from fv_sb3.ablation import load_results
    from fv_sb3.reports import _atomic_text, table3, write_csv

    md, rows = table3(load_results(out, scenario), scenario, settings)
    _atomic_text(out / scenario / "table3.md", md)
    write_csv(out / scenario / "table3.csv", rows)


def _log_run(root: Path, argv: list[str] | None, args: Args, methods: list[str], seeds: list[int], n_jobs: int,
             rep: Any, wall: float, status: int) -> None:
    root.mkdir(parents=True, exist_ok=True)
    line = {
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        "command": " ".join([Path(sys.executable).name, "experiments/ablation.py", *(sys.argv[1:] if argv is None else argv)]),
        "args": dataclasses.asdict(args), "methods": methods, "seeds": seeds, "grid_jobs": n_jobs,
        "ran": len(rep.finished) if rep else None, "skipped": len(rep.skipped) if rep else None,
        "failed": len(rep.failed) if rep else None, "wall_clock_s": round(wall, 1), "exit_status": status,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
    }
    with (root / "ablation_log.jsonl").open("a") as f:
        f.write(json.dumps(line) + "\n")


if __name__ == "__main__":
    sys.exit(main())
