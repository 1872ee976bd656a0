"""Training throughput of MAPPO on Stable-Baselines3, as JSON lines (like benchmarks/env_throughput.py).

    python benchmarks/train_throughput.py                 # MAPPO at the paper budget, fast path then stock SB3
    python benchmarks/train_throughput.py --env-steps 40000   # shorter; wall time extrapolated too
    python benchmarks/train_throughput.py --only fast     # one variant (fast or stock)
    python benchmarks/train_throughput.py --side-by-side  # both variants at once, one per core

Variants, both run in the same process one after the other, or with ``--side-by-side`` at once in two
processes (the machine is shared and drifts by tens of percent within minutes: compare them by the
ratio of one run, and prefer the side-by-side one, where the drift hits both variants alike):

- ``fast`` (the default of fv_sb3.training.session): :class:`fv_sb3.marl.fast.FastCTDEPPO`;
- ``stock``: ``TrainConfig(fast=False)``, i.e. :class:`fv_sb3.marl.algorithms.CTDEPPO`: SB3's own
  ``collect_rollouts`` / ``train`` and process settings (the same parameters come out).

One agent-step is one VecEnv slot-step (one drone acting once), as SB3 counts. Metrics:

- ``vecenv_<backend>_agent_steps_per_s``: the VecEnv alone (native and SuperSuit) under random actions
- ``mappo_paper_budget_wall_s``: wall seconds of one MAPPO run at the paper budget (200k env steps =
  800k agent-steps, 8 envs x 128 steps, batch 256, 4 epochs), defaults, 1 torch thread, no evaluation
  or checkpoints (measured, or extrapolated from ``--env-steps`` when shorter: ``..._extrapolated``),
  fast path; ``mappo_paper_budget_stock_wall_s`` the same for stock SB3, ``mappo_fast_vs_stock_ratio``
  fast wall / stock wall
- ``mappo_rollout_agent_steps_per_s``: agent-steps collected per second of rollout phase
- ``mappo_update_agent_steps_per_s``: rollout agent-steps consumed per second of update phase (4 epochs)
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor

from fv_sb3.cli import apply_tiny


def emit(name: str, value: float, unit: str, **extra) -> None:
    print(json.dumps({"name": name, "scenario": "network_aware", "value": round(float(value), 3), "unit": unit, **extra}), flush=True)


def bench_vecenv(backend: str, seconds: float = 3.0) -> None:
    import numpy as np

    from fv_sb3.marl.vec_env import make_vec_env

    venv = make_vec_env("network_aware", n_envs=8, seed=0, backend=backend)
    try:
        venv.reset()
        rng = np.random.default_rng(0)
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            venv.step(rng.integers(0, 3, venv.num_envs))
            n += 1
        dt = time.perf_counter() - t0
        emit(f"vecenv_{backend}_agent_steps_per_s", n * venv.num_envs / dt, "agent-steps/s", n_envs=8)
    finally:
        venv.close()


def build(method: str, env_steps: int, backend: str = "native", fast: bool = True):
    """The model a run of ``method`` at the paper defaults trains (seed 0), its VecEnv and its number of drones."""
    from fv_sb3.marl.vec_env import make_vec_env
    from fv_sb3.training.model_builder import build_model
    from fv_sb3.training.session import TrainConfig, resolve

    cfg, hp = resolve(TrainConfig(method=method, env_steps=env_steps, run_dir="/tmp/unused", backend=backend, fast=fast))
    env = make_vec_env(cfg.scenario, n_envs=cfg.n_envs, seed=0, reward_mode=cfg.reward_mode, backend=backend)
    return build_model(cfg, hp, env), env, env.num_envs // cfg.n_envs


def timed_learn(model, env, agent_steps: int) -> tuple[float, float]:
    """``model.learn(agent_steps)`` then close ``env``: wall seconds, and the seconds spent in ``train()`` (the update)."""
    update = {"s": 0.0}
    original = model.train

    def timed_train() -> None:
        t = time.perf_counter()
        original()
        update["s"] += time.perf_counter() - t

    model.train = timed_train
    t0 = time.perf_counter()
    model.learn(agent_steps)
    wall = time.perf_counter() - t0
    env.close()
    return wall, update["s"]


def bench_mappo(env_steps: int, variant: str, backend: str) -> float:
    from fv_sb3.runtime import configure_process

    configure_process(torch_threads=1)  # the suite's process settings, as its workers have them
    model, env, n_agents = build("mappo", env_steps, backend, fast=variant == "fast")
    wall, update_s = timed_learn(model, env, env_steps * n_agents)
    steps = model.num_timesteps
    rollout_s = wall - update_s
    tag = dict(variant=variant, backend=backend, env_steps=steps // n_agents, agent_steps=steps, torch_threads=1)
    paper_agent_steps = 200_000 * n_agents
    v = "" if variant == "fast" else f"_{variant}"
    paper_wall = wall * paper_agent_steps / steps
    if steps >= paper_agent_steps:
        emit(f"mappo_paper_budget{v}_wall_s", wall, "s", **tag)
    else:
        emit(f"mappo_paper_budget{v}_wall_s_extrapolated", paper_wall, "s", measured_wall_s=round(wall, 2), **tag)
    emit(f"mappo{v}_rollout_agent_steps_per_s", steps / rollout_s, "agent-steps/s", rollout_s=round(rollout_s, 2), **tag)
    emit(f"mappo{v}_update_agent_steps_per_s", steps / update_s, "agent-steps/s", update_s=round(update_s, 2), **tag)
    emit(f"mappo{v}_agent_steps_per_s", steps / wall, "agent-steps/s", **tag)
    return paper_wall


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-steps", type=int, default=200_000, help="simulator steps of the MAPPO run (paper: 200000)")
    p.add_argument("--only", choices=("fast", "stock"), help="run one variant (default: fast, then stock SB3)")
    p.add_argument("--backend", default="native", choices=("native", "supersuit"), help="VecEnv backend of the MAPPO run")
    p.add_argument("--skip-vecenv", action="store_true", help="skip the VecEnv-only measurements")
    p.add_argument("--side-by-side", action="store_true",
                   help="run the fast and the stock variant at once, one process per core, so that the machine's "
                        "drift hits both alike (needs 2 cores; the ratio is then tagged side_by_side)")
    a = apply_tiny(p.parse_args())
    if a.side_by_side and a.only:
        p.error(f"--side-by-side runs both variants; it cannot be combined with --only {a.only}")
    if not a.skip_vecenv:
        for backend in ("native", "supersuit"):
            bench_vecenv(backend)
    variants = [a.only] if a.only else ["fast", "stock"]
    if a.side_by_side:
        with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {v: pool.submit(bench_mappo, a.env_steps, v, a.backend) for v in variants}
            walls = {v: f.result() for v, f in futures.items()}
    else:
        walls = {v: bench_mappo(a.env_steps, v, a.backend) for v in variants}
    if "fast" in walls and "stock" in walls:
        emit("mappo_fast_vs_stock_ratio", walls["fast"] / walls["stock"], "ratio", env_steps=a.env_steps, backend=a.backend,
             side_by_side=a.side_by_side)


if __name__ == "__main__":
    main()
