"""What the planning references cost, as JSON lines: a copy of the env, a decision, an episode.

    python benchmarks/planner.py                                   # both scenarios, 3 episodes each
    python benchmarks/planner.py --scenarios network_aware --episodes 1 --horizon 2 --copies 10

Output, one line each (the CPU named in every line, from ``/proc/cpuinfo``):

- ``{"name": "env_copy_us", "scenario", "method": "clone" | "clone_lite" | "deepcopy", "mean", "n"}``: one copy of
  an episode 30 steps in, by :func:`fv_sb3.env.snapshot.clone` (exact: every chunk and the generator),
  by the planner's own copies (``clone_lite``: the chunks due within the horizon, no generator) and by
  ``copy.deepcopy`` of the env, in microseconds, the three taking turns;
- ``{"name": "planning_cost", "scenario", "method": "planner" | "oracle" | "mmde", "horizon", "episodes",
  "s_per_episode", "ms_per_decision", "rollouts_per_decision", "decisions_per_episode", "completion_rate",
  "battery_usage"}``: the Table III protocol's first ``--episodes`` episodes (env seeds 42 + i), and MMDE's
  for comparison; ``s_per_episode`` is the wall time of a whole episode, planning included.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time

from fv_sb3.cli import ShortUsageParser
from fv_sb3.env import list_presets, parallel_env
from fv_sb3.env.layout import HEURISTIC_SEED_BASE
from fv_sb3.env.snapshot import clone
from fv_sb3.evaluation.heuristics import make_policy
from fv_sb3.evaluation.planner import PLANNERS, PlannerSettings, make_planner
from fv_sb3.evaluation.protocol import evaluate
from fv_sb3.machine import cpu_info

PROG = "planner.py"


def build_parser() -> argparse.ArgumentParser:
    p = ShortUsageParser(prog=PROG, description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                         epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--scenarios", default="network_aware,paper_network_aware", help="presets, comma-separated")
    p.add_argument("--episodes", type=int, default=3, help="episodes per method (default: 3)")
    p.add_argument("--horizon", type=int, default=PlannerSettings.horizon, help="planning horizon (default: the planner's)")
    p.add_argument("--copies", type=int, default=200, help="timed copies per method (default: 200)")
    return p


def copy_cost(scenario: str, n: int, horizon: int, cpu: str) -> list[dict]:
    env = parallel_env(scenario)
    obs, _ = env.reset(seed=HEURISTIC_SEED_BASE)
    policy = make_policy("mmde")
    policy.reset(env, seed=HEURISTIC_SEED_BASE)
    for _ in range(30):
        if not env.agents:
            break
        obs, *_ = env.step(policy.act(obs))
    ways = {"clone": lambda: clone(env), "clone_lite": lambda: clone(env, horizon=horizon, generator=False),
            "deepcopy": lambda: copy.deepcopy(env)}
    total = dict.fromkeys(ways, 0.0)
    for _ in range(n):  # the ways take turns, so a busy moment of the machine hits all of them
        for name, way in ways.items():
            t0 = time.perf_counter()
            way()
            total[name] += time.perf_counter() - t0
    return [{"name": "env_copy_us", "scenario": scenario, "method": k, "mean": round(1e6 * v / n, 2), "n": n, "cpu": cpu}
            for k, v in total.items()]


def planning_cost(scenario: str, episodes: int, horizon: int, cpu: str) -> list[dict]:
    lines = []
    for method in ("mmde", *PLANNERS):
        policy = make_policy(method) if method == "mmde" else make_planner(method, PlannerSettings(horizon=horizon))
        t0 = time.perf_counter()
        r = evaluate(policy, scenario=scenario, episodes=episodes, seed=HEURISTIC_SEED_BASE)
        wall = time.perf_counter() - t0
        line = {"name": "planning_cost", "scenario": scenario, "method": method, "horizon": horizon, "episodes": episodes,
                "s_per_episode": round(wall / episodes, 4), "completion_rate": round(r["completion_rate"], 2),
                "battery_usage": round(r["battery_usage"], 2), "cpu": cpu}
        if method != "mmde":
            rec = policy.record()
            line.update(ms_per_decision=round(rec["ms_per_decision"], 3),
                        rollouts_per_decision=round(rec["rollouts_per_decision"], 3),
                        decisions_per_episode=round(rec["decisions"] / episodes, 1))
        lines.append(line)
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    scenarios = [s.strip() for s in a.scenarios.split(",") if s.strip()]
    bad = [s for s in scenarios if s not in list_presets()]
    if bad or not scenarios:
        parser.error(f"--scenarios {a.scenarios!r} is not allowed; allowed: comma-separated presets of {', '.join(list_presets())}")
    for k in ("episodes", "horizon", "copies"):
        if getattr(a, k) < 1:
            parser.error(f"--{k} {getattr(a, k)!r} is not allowed; allowed: an integer >= 1")
    cpu = str(cpu_info()["model_name"])
    for sc in scenarios:
        for line in copy_cost(sc, a.copies, a.horizon, cpu) + planning_cost(sc, a.episodes, a.horizon, cpu):
            print(json.dumps(line), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
