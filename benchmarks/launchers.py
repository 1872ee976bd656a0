"""The ablation grid on the local launcher and on a Ray cluster of this machine, printed as JSON lines.

    python benchmarks/launchers.py                               # --quick --env-steps 8192: local --jobs 2, then Ray
    python benchmarks/launchers.py --repeats 2                   # local, ray, local, ray: the medians
    python benchmarks/launchers.py --grid --quick --seeds 0      # another grid (experiments/ablation.py options)

The Ray cluster has two nodes of one CPU each (``fv_sb3.launch.cluster.LocalCluster``, token
authentication on), so both launchers get two CPUs. Each run is ``experiments/ablation.py`` in its own
process into a fresh ``--out``; the times are the grid's own (``wall_clock_s`` of ``ablation_log.jsonl``:
from the first job submitted to the last result written, without the imports and the connection).

- ``grid_wall_s`` (``launcher`` local or ray): the grid's wall-clock, median over ``--repeats``;
- ``ray_vs_local_wall_ratio``: ray's over local's (1.10 = Ray 10% slower);
- ``command_wall_s`` (per launcher): the whole command, imports, connection to the cluster and reports
  included (Ray starts its worker processes as the driver connects, before the grid's own clock starts);
- ``ray_job_overhead_s``: per job, the Ray task's wall-clock on its worker minus the job's own compute,
  plus the driver's time to write the folder (temporary folder, packing, path rewriting), median over jobs;
- ``idle_cpu_share`` (per launcher): ``1 - sum(job compute) / (grid wall-clock x 2 CPUs)``, the jobs' compute
  being the ``wall_s`` their ``result.json`` records (the grid's tail, where fewer jobs than CPUs are left,
  counts as idle for both);
- ``tables_identical``: 1 when every table of the two runs is the same byte for byte.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fv_sb3.cli import apply_tiny  # noqa: E402
from fv_sb3.launch.cluster import LocalCluster  # noqa: E402

DEFAULT_GRID = ["--quick", "--env-steps", "8192"]
TABLES = ("table3.csv", "stats.csv", "generalization.csv")
OVERHEAD = re.compile(r"idle CPU share (\d+%|n/a)\); task overhead ([0-9.]+) s per job")


def emit(name: str, value: float, unit: str, **extra: Any) -> None:
    print(json.dumps({"name": name, "value": round(float(value), 3), "unit": unit, **extra}), flush=True)


def run_grid(grid: list[str], out: Path, launcher: str, env: dict[str, str]) -> dict[str, Any]:
    """Run the grid into ``out`` with ``launcher``; its wall-clock and, for Ray, the overhead figures."""
    cmd = [sys.executable, "experiments/ablation.py", *grid, "--no-progress", "--no-figures", "--out", str(out),
           "--launcher", launcher, *(["--jobs", "2"] if launcher == "local" else [])]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=3600)
    process_s = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): {p.stderr[-2000:]}")
    logs = list(out.glob("*/ablation_log.jsonl"))
    log = json.loads(logs[0].read_text().splitlines()[-1])
    res: dict[str, Any] = {"wall_s": float(log["wall_clock_s"]), "process_s": process_s, "jobs": int(log["grid_jobs"]),
                           "out": out}
    compute = sum(float(json.loads(f.read_text()).get("wall_s") or 0) for f in out.glob("*/*/*/result.json"))
    res["idle_cpu_share"] = 1 - compute / (res["wall_s"] * 2)
    if launcher == "ray" and (m := OVERHEAD.search(p.stdout)):
        res["job_overhead_s"] = float(m.group(2))
    return res


def same_tables(a: Path, b: Path) -> bool:
    return all((x / name).read_bytes() == (y / name).read_bytes()
               for x, y in zip(sorted(a.glob("*/")), sorted(b.glob("*/")), strict=True) for name in TABLES
               if (x / name).is_file() or (y / name).is_file())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=1, help="alternating runs of each launcher (default: 1)")
    p.add_argument("--grid", nargs=argparse.REMAINDER, default=None,
                   help="experiments/ablation.py options of the grid, last on the line (default: --quick --env-steps 8192)")
    a = apply_tiny(p.parse_args(argv))
    if a.repeats < 1:
        p.error(f"--repeats {a.repeats} is not allowed; allowed: an integer >= 1")
    grid = a.grid or DEFAULT_GRID
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])])
    runs: dict[str, list[dict[str, Any]]] = {"local": [], "ray": []}
    with tempfile.TemporaryDirectory(prefix="fv-launchers-") as tmp, LocalCluster([str(ROOT)], env=env) as cluster:
        for r in range(a.repeats):
            runs["local"].append(run_grid(grid, Path(tmp) / f"local{r}", "local", env))
            runs["ray"].append(run_grid(grid, Path(tmp) / f"ray{r}", "ray", cluster.driver_env))
        identical = all(same_tables(lo["out"], ra["out"]) for lo, ra in zip(runs["local"], runs["ray"], strict=True))
    walls = {k: statistics.median(r["wall_s"] for r in v) for k, v in runs.items()}
    jobs = runs["local"][0]["jobs"]
    for launcher, wall in walls.items():
        emit("grid_wall_s", wall, "s", launcher=launcher, cpus=2, jobs=jobs, repeats=a.repeats, grid=" ".join(grid),
             runs=[round(r["wall_s"], 1) for r in runs[launcher]])
    emit("ray_vs_local_wall_ratio", walls["ray"] / walls["local"], "ratio", repeats=a.repeats)
    whole = {k: statistics.median(r["process_s"] for r in v) for k, v in runs.items()}
    for launcher, wall in whole.items():
        emit("command_wall_s", wall, "s", launcher=launcher, runs=[round(r["process_s"], 1) for r in runs[launcher]])
    ray_runs = [r for r in runs["ray"] if "job_overhead_s" in r]
    if ray_runs:
        emit("ray_job_overhead_s", statistics.median(r["job_overhead_s"] for r in ray_runs), "s", jobs=jobs)
    for launcher, v in runs.items():
        emit("idle_cpu_share", statistics.median(r["idle_cpu_share"] for r in v), "share", launcher=launcher, cpus=2)
    emit("tables_identical", float(identical), "bool")
    return 0


if __name__ == "__main__":
    sys.exit(main())
