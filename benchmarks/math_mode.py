"""What the portable math mode costs: MAPPO's training wall time in the portable and the fast mode, as JSON lines.

    python benchmarks/math_mode.py                    # the paper budget (200k env steps), both modes at once
    python benchmarks/math_mode.py --env-steps 40000  # shorter; the paper-budget wall time extrapolated

The two modes are two processes (the mode is fixed when torch loads), started at the same time, one
per core, so that the machine's drift hits both alike: compare them by the ratio of one run.
Each runs ``benchmarks/train_throughput.py --only fast --skip-vecenv`` (the fast path, one torch
thread, no evaluation), the portable one with :data:`fv_sb3.machine.PORTABLE_ENV` in its
environment. Metrics: ``math_mode_<mode>_paper_budget_wall_s`` and ``math_mode_portable_vs_fast_ratio``
(portable wall / fast wall), each tagged with the CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from fv_sb3.machine import PORTABLE_ENV, SWITCH, cpu_label

HERE = Path(__file__).resolve().parent


def emit(name: str, value: float, unit: str, **extra) -> None:
    print(json.dumps({"name": name, "scenario": "network_aware", "value": round(float(value), 3), "unit": unit, **extra}),
          flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-steps", type=int, default=200_000, help="simulator steps of each MAPPO run (paper: 200000)")
    a = p.parse_args()
    base = {k: v for k, v in os.environ.items() if k not in (SWITCH, *PORTABLE_ENV)}
    envs = {"fast": base, "portable": {**base, **PORTABLE_ENV, SWITCH: "1"}}
    cmd = [sys.executable, str(HERE / "train_throughput.py"), "--only", "fast", "--skip-vecenv", "--env-steps", str(a.env_steps)]
    procs = {mode: subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True) for mode, env in envs.items()}
    walls: dict[str, float] = {}
    for mode, proc in procs.items():
        out, _ = proc.communicate()
        if proc.returncode != 0:
            sys.exit(f"the {mode} run failed (exit {proc.returncode})")
        for line in out.splitlines():
            rec = json.loads(line)
            if rec["name"].startswith("mappo_paper_budget_wall_s"):
                walls[mode] = float(rec["value"])
    tag = {"env_steps": a.env_steps, "cpu": cpu_label()}
    for mode, wall in walls.items():
        emit(f"math_mode_{mode}_paper_budget_wall_s", wall, "s", **tag)
    emit("math_mode_portable_vs_fast_ratio", walls["portable"] / walls["fast"], "ratio", side_by_side=True, **tag)


if __name__ == "__main__":
    main()
