"""What TensorBoard writing costs a training run, as JSON lines (runs with and without it, alternating).

    python benchmarks/tensorboard_cost.py                          # 2 pairs of MAPPO runs at 40000 env steps
    python benchmarks/tensorboard_cost.py --env-steps 200000 --pairs 1   # the paper budget

Each run is a whole :func:`fv_sb3.training.session.train` at the paper's defaults (8 envs x 128 steps, held-out
evaluation every 20000 env steps on 10 episodes, checkpoints every 50000, a final evaluation, its
run folder in a temporary directory), once with TensorBoard (scalars, the Custom Scalars layout, the
HParams session) and once with ``tensorboard=False``; the pairs alternate the order (on, off, then
off, on, ...) so that the machine's drift hits both alike, after a short warm-up run that is not counted
(the process's first run pays for imports and first calls). Lines: ``tb_run`` per run (wall and CPU
seconds), then ``tensorboard_on_vs_off_ratio`` (and ``_cpu_ratio``), the median wall (process CPU) time with
TensorBoard over the median without.

A wall-clock ratio of two runs cannot resolve 2% on a machine that drifts by 10%, so the runs with
TensorBoard also count the CPU time spent in TensorBoard's code: the calls of SB3's TensorBoard output and
of the ``SummaryWriter`` in the training thread, plus the whole CPU time of the writer's background thread.
``tensorboard_cpu_share`` is that time over the run's process CPU time (all threads): the cost itself,
measured inside one run, which the machine's drift scales alike on both sides.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import tempfile
import time

from fv_sb3.machine import cpu_label


def emit(name: str, value: float, unit: str, **extra) -> None:
    print(json.dumps({"name": name, "scenario": "network_aware", "value": round(float(value), 4), "unit": unit, **extra}),
          flush=True)


class TensorBoardClock:
    """CPU seconds spent in TensorBoard's code: the training thread's calls (outermost only) and the writer thread."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.calls = 0
        self._depth = 0

    def wrap(self, cls: type, name: str) -> None:
        inner = getattr(cls, name)

        @functools.wraps(inner)
        def timed(*args, **kwargs):
            if self._depth:
                return inner(*args, **kwargs)
            self._depth, self.calls, t0 = 1, self.calls + 1, time.thread_time()
            try:
                return inner(*args, **kwargs)
            finally:
                self.seconds += time.thread_time() - t0
                self._depth = 0

        setattr(cls, name, timed)

    def install(self) -> None:
        from stable_baselines3.common.logger import TensorBoardOutputFormat
        from tensorboard.summary.writer import event_file_writer
        from torch.utils.tensorboard import writer

        self.wrap(TensorBoardOutputFormat, "write")
        self.wrap(TensorBoardOutputFormat, "close")
        for name in ("__init__", "add_scalar", "add_text", "add_custom_scalars", "flush", "close"):
            self.wrap(writer.SummaryWriter, name)
        for name in ("add_summary", "add_event"):
            self.wrap(writer.FileWriter, name)
        run = event_file_writer._AsyncWriterThread.run

        def counted_run(thread):  # the writer thread's own CPU time, added when it ends (at the writer's close)
            t0 = time.thread_time()
            try:
                run(thread)
            finally:
                self.seconds += time.thread_time() - t0

        event_file_writer._AsyncWriterThread.run = counted_run


def one_run(env_steps: int, tensorboard: bool, root: str, i: int, clock: TensorBoardClock) -> tuple[float, float, float]:
    """Wall seconds, process CPU seconds and TensorBoard's CPU seconds of one run."""
    from fv_sb3.training.session import TrainConfig, train

    cfg = TrainConfig(method="mappo", env_steps=env_steps, seed=0, run_dir=f"{root}/run{i}_{'on' if tensorboard else 'off'}",
                      tensorboard=tensorboard, progress_bar=False)
    before = clock.seconds
    t0, c0 = time.perf_counter(), time.process_time()
    train(cfg, command=["benchmarks/tensorboard_cost.py"])
    return time.perf_counter() - t0, time.process_time() - c0, clock.seconds - before


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-steps", type=int, default=40_000, help="simulator steps per run (paper: 200000)")
    p.add_argument("--pairs", type=int, default=2, help="pairs of runs (one with, one without TensorBoard)")
    a = p.parse_args()
    if a.env_steps < 1 or a.pairs < 1:
        p.error(f"--env-steps={a.env_steps} --pairs={a.pairs}: both must be >= 1")
    from fv_sb3.runtime import configure_process

    configure_process(torch_threads=1)
    clock = TensorBoardClock()
    clock.install()
    walls: dict[bool, list[float]] = {True: [], False: []}
    cpus: dict[bool, list[float]] = {True: [], False: []}
    shares: list[float] = []
    with tempfile.TemporaryDirectory(prefix="fv-tb-cost-") as root:
        one_run(min(a.env_steps, 4096), True, root, -1, clock)  # warm-up, not counted: the first run pays the imports
        for i in range(a.pairs):
            for tb in ((True, False) if i % 2 == 0 else (False, True)):
                wall, cpu, tb_cpu = one_run(a.env_steps, tb, root, i, clock)
                walls[tb].append(wall)
                cpus[tb].append(cpu)
                if tb:
                    shares.append(tb_cpu / cpu)
                emit("tb_run", wall, "s", tensorboard=tb, pair=i, env_steps=a.env_steps, cpu_s=round(cpu, 3),
                     tensorboard_cpu_s=round(tb_cpu, 4))
    emit("tensorboard_on_vs_off_ratio", statistics.median(walls[True]) / statistics.median(walls[False]), "ratio",
         env_steps=a.env_steps, pairs=a.pairs, cpu=cpu_label(), torch_threads=1)
    emit("tensorboard_on_vs_off_cpu_ratio", statistics.median(cpus[True]) / statistics.median(cpus[False]), "ratio",
         env_steps=a.env_steps, pairs=a.pairs, cpu=cpu_label(), torch_threads=1)
    emit("tensorboard_cpu_share", statistics.median(shares), "fraction", env_steps=a.env_steps, runs=len(shares),
         cpu=cpu_label(), torch_threads=1)

if __name__ == "__main__":
    main()
