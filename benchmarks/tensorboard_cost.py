"""What TensorBoard writing costs a training run, as JSON lines (runs with and without it, alternating).

    python benchmarks/tensorboard_cost.py                          # 2 pairs of MAPPO runs at 40000 env steps
    python benchmarks/tensorboard_cost.py --env-steps 200000 --pairs 1   # the paper budget

Each run is a whole :func:`fv_sb3.training.session.train` at the paper's defaults (8 envs x 128 steps, held-out
evaluation every 20000 env steps on 10 episodes, checkpoints every 50000, a final evaluation, its
run folder in a temporary directory), once with TensorBoard (scalars, the Custom Scalars layout, the
HParams session) and once with ``tensorboard=False``; the pairs alternate the order (on, off, then
off, on, ...) so that the machine's drift hits both alike. Lines: ``tb_run`` per run (wall seconds),
then ``tensorboard_on_vs_off_ratio``, the median wall with TensorBoard over the median without.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time


def emit(name: str, value: float, unit: str, **extra) -> None:
    print(json.dumps({"name": name, "scenario": "network_aware", "value": round(float(value), 4), "unit": unit, **extra}),
          flush=True)


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            info = {k.strip(): v for k, v in (line.split(":", 1) for line in f if ":" in line)}
        return " ".join(f"{info.get(k, '').strip()}" for k in ("model name", "cpu family")).strip()
    except OSError:
        return platform.processor()


def one_run(env_steps: int, tensorboard: bool, root: str, i: int) -> float:
    from fv_sb3.training.session import TrainConfig, train

    cfg = TrainConfig(method="mappo", env_steps=env_steps, seed=0, run_dir=f"{root}/run{i}_{'on' if tensorboard else 'off'}",
                      tensorboard=tensorboard, progress_bar=False)
    t0 = time.perf_counter()
    train(cfg, command=["benchmarks/tensorboard_cost.py"])
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-steps", type=int, default=40_000, help="simulator steps per run (paper: 200000)")
    p.add_argument("--pairs", type=int, default=2, help="pairs of runs (one with, one without TensorBoard)")
    a = p.parse_args()
    if a.env_steps < 1 or a.pairs < 1:
        p.error(f"--env-steps={a.env_steps} --pairs={a.pairs}: both must be >= 1")
    from fv_sb3.runtime import configure_process

    configure_process(torch_threads=1)
    walls: dict[bool, list[float]] = {True: [], False: []}
    with tempfile.TemporaryDirectory(prefix="fv-tb-cost-") as root:
        for i in range(a.pairs):
            for tb in ((True, False) if i % 2 == 0 else (False, True)):
                wall = one_run(a.env_steps, tb, root, i)
                walls[tb].append(wall)
                emit("tb_run", wall, "s", tensorboard=tb, pair=i, env_steps=a.env_steps)
    emit("tensorboard_on_vs_off_ratio", statistics.median(walls[True]) / statistics.median(walls[False]), "ratio",
         env_steps=a.env_steps, pairs=a.pairs, cpu=cpu_name(), torch_threads=1)


if __name__ == "__main__":
    main()
