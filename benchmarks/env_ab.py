"""A/B of the simulator against another version of its module, as JSON lines (like env_throughput.py).

    git show 81bd6e6:fv_sb3/env/fieldvision.py > /tmp/fieldvision_old.py
    python benchmarks/env_ab.py /tmp/fieldvision_old.py                      # network_aware, local layout
    python benchmarks/env_ab.py /tmp/fieldvision_old.py --layout ctde --scenario paper_network_aware

The two versions step the same pre-drawn random actions through the ParallelEnv API, resets
included, in alternating windows of one process (the order flips every round), so the machine's
drift hits both alike. The old file must fit this checkout's ``fv_sb3.env`` package (config,
network, tasks), as any version of ``fieldvision.py`` since the package's layout does.
Figures: ``ab_new_vs_old_ratio`` (median over rounds of new / old env steps/s; > 1 means the
current code is faster), its quartiles, and the median env steps/s of each version.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path

import numpy as np

from fv_sb3.env import fieldvision as current
from fv_sb3.env import list_presets, make_config


def _load(path: Path):
    spec = importlib.util.spec_from_file_location("fieldvision_old", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("old", type=Path, help="another version of fv_sb3/env/fieldvision.py")
    p.add_argument("--scenario", default="network_aware", choices=list_presets(), help="preset to step")
    p.add_argument("--layout", default="local", choices=("local", "ctde"), help="observation layout")
    p.add_argument("--rounds", type=int, default=30, help="alternating rounds (each version once per round)")
    p.add_argument("--steps", type=int, default=8000, help="env steps per version and round")
    a = p.parse_args()
    if not a.old.is_file():
        p.error(f"old={str(a.old)!r} is not a file: give a copy of fv_sb3/env/fieldvision.py, e.g. from git show")
    if a.rounds < 1 or a.steps < 1:
        p.error(f"--rounds={a.rounds} and --steps={a.steps} must be >= 1")
    cfg = make_config(a.scenario)
    envs = {"old": _load(a.old).FieldVisionEnv(cfg, obs_layout=a.layout), "new": current.FieldVisionEnv(cfg, obs_layout=a.layout)}
    agents = envs["new"].possible_agents
    acts = np.random.default_rng(0).integers(0, 3, size=(a.steps, len(agents))).tolist()
    rates: dict[str, list[float]] = {"old": [], "new": []}
    for r in range(a.rounds):
        for name in ("old", "new") if r % 2 == 0 else ("new", "old"):
            env = envs[name]
            env.reset(seed=r)
            t0 = time.perf_counter()
            for act in acts:
                if not env.agents:
                    env.reset()
                env.step(dict(zip(agents, act)))
            rates[name].append(a.steps / (time.perf_counter() - t0))
    ratio = np.array(rates["new"]) / np.array(rates["old"])
    tag = {"scenario": a.scenario, "layout": a.layout, "old": str(a.old), "rounds": a.rounds}
    for name, value, unit in (
        ("ab_new_vs_old_ratio", float(np.median(ratio)), "ratio"),
        ("ab_new_vs_old_ratio_q25", float(np.percentile(ratio, 25)), "ratio"),
        ("ab_new_vs_old_ratio_q75", float(np.percentile(ratio, 75)), "ratio"),
        ("ab_old_env_steps_per_s", float(np.median(rates["old"])), "env_steps/s"),
        ("ab_new_env_steps_per_s", float(np.median(rates["new"])), "env_steps/s"),
    ):
        print(json.dumps({"name": name, "value": round(value, 3), "unit": unit, **tag}), flush=True)


if __name__ == "__main__":
    main()
