"""The planning front of a study: the planner and the oracle over a sweep of the completion-vs-battery weight.

    python experiments/planning_front.py --scenario paper_network_aware --out reports --weights 0,0.5,1,2
    python experiments/tradeoff.py --from reports --scenario paper_network_aware

Each point is a planning reference (``docs/results.md#planning-references``) with the ``kpi`` objective
(completion points minus ``weight`` x battery points over each rollout) evaluated on the heuristics' protocol
(``--episodes`` episodes from env seed ``--seed``), written to ``<out>/<scenario>/planning_front/<method>_w<W>/
result.json``; a rerun skips the points already recorded with the same settings.
``experiments/tradeoff.py`` then draws the fronts beside the study's learned and heuristic rows.
"""

from __future__ import annotations

import argparse
import sys

from fv_sb3.cli import ShortUsageParser, apply_tiny, output_dir_problem
from fv_sb3.env import list_presets
from fv_sb3.env.layout import HEURISTIC_SEED_BASE
from fv_sb3.evaluation.planner import PLANNERS, PlannerSettings
from fv_sb3.lifecycle import ignore_interrupts
from fv_sb3.study.front import DEFAULT_WEIGHTS, run_front


def build_parser() -> argparse.ArgumentParser:
    p = ShortUsageParser(prog="planning_front.py", description=__doc__.split("\n\n")[0],
                         formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--scenario", default="paper_network_aware", help="env preset (default: paper_network_aware)")
    p.add_argument("--out", default="reports", help="the ablation's --out folder the study lives in (default: reports)")
    p.add_argument("--methods", default=",".join(PLANNERS), help="planning references, comma-separated (default: planner,oracle)")
    p.add_argument("--weights", default=",".join(f"{w:g}" for w in DEFAULT_WEIGHTS),
                   help="battery points one completion point is worth, comma-separated numbers >= 0")
    p.add_argument("--episodes", type=int, default=30, help="episodes per point (default: 30, the heuristics' protocol)")
    p.add_argument("--seed", type=int, default=HEURISTIC_SEED_BASE, help=f"env seed of episode 0 (default: {HEURISTIC_SEED_BASE})")
    p.add_argument("--horizon", type=int, default=PlannerSettings.horizon,
                   help=f"steps each rollout plays (default: {PlannerSettings.horizon})")
    return p


def _weights(spec: str) -> list[float] | None:
    try:
        weights = [float(w) for w in spec.split(",") if w.strip()]
    except ValueError:
        return None
    return weights if weights and all(w >= 0 and w == w and w != float("inf") for w in weights) else None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = apply_tiny(parser.parse_args(argv))
    presets = list_presets()
    if a.scenario not in presets:
        parser.error(f"--scenario {a.scenario!r} is not allowed; allowed: {', '.join(presets)}")
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in PLANNERS]
    if bad or not methods:
        parser.error(f"--methods {a.methods!r} is not allowed; allowed: {', '.join(PLANNERS)} (comma-separated)")
    weights = _weights(a.weights)
    if weights is None:
        parser.error(f"--weights {a.weights!r} is not allowed; allowed: comma-separated numbers >= 0, e.g. 0,0.5,1,2")
    if a.episodes < 1:
        parser.error(f"--episodes {a.episodes!r} is not allowed; allowed: an integer >= 1")
    if a.seed < 0:
        parser.error(f"--seed {a.seed!r} is not allowed; allowed: an integer >= 0")
    problem = PlannerSettings(horizon=a.horizon).problem()
    if problem:
        parser.error(f"--{problem}")
    problem = output_dir_problem(a.out)
    if problem:
        parser.error(f"--out {a.out!r} {problem}; allowed: a folder this user can write in (it is created)")
    folders = run_front(a.out, a.scenario, methods, weights, episodes=a.episodes, seed=a.seed, horizon=a.horizon)
    print(f"planning front: {len(folders)} points under {folders[0].parent}")
    return 0


if __name__ == "__main__":
    sys.exit(ignore_interrupts(main()))  # a second Ctrl-C while the process ends is ignored
