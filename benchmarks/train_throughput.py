"""Training throughput of MAPPO on Stable-Baselines3, as JSON lines (like benchmarks/env_throughput.py).

    python benchmarks/train_throughput.py                 # one full MAPPO run at the paper budget
    python benchmarks/train_throughput.py --env-steps 40000   # shorter; wall time extrapolated too
    python benchmarks/train_throughput.py --stock         # SB3 as shipped: distribution checks on, Adam for-loop

One agent-step is one VecEnv slot-step (one drone acting once), as SB3 counts. Metrics:

- ``vecenv_<backend>_agent_steps_per_s``: the VecEnv alone (native and SuperSuit) under random actions
- ``mappo_paper_budget_wall_s``: wall seconds of one MAPPO run at the paper budget (200k env steps =
  800k agent-steps, 8 envs x 128 steps, batch 256, 4 epochs), defaults, 1 torch thread, no evaluation
  or checkpoints (measured, or extrapolated from ``--env-steps`` when shorter: ``..._extrapolated``)
- ``mappo_rollout_agent_steps_per_s``: agent-steps collected per second of rollout phase
- ``mappo_update_agent_steps_per_s``: rollout agent-steps consumed per second of update phase (4 epochs)
"""

from __future__ import annotations

import argparse
import json
import time


def emit(name: str, value: float, unit: str, **extra) -> None:
    print(json.dumps({"name": name, "scenario": "network_aware", "value": round(float(value), 3), "unit": unit, **extra}), flush=True)


def bench_vecenv(backend: str, seconds: float = 3.0) -> None:
    import numpy as np

    from fv_sb3.vec_env import make_vec_env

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


def bench_mappo(env_steps: int, stock: bool, backend: str) -> None:
    import torch as th

    from fv_sb3.train import TrainConfig, build_model, resolve
    from fv_sb3.vec_env import make_vec_env

    th.set_num_threads(1)
    cfg, hp = resolve(TrainConfig(method="mappo", env_steps=env_steps, run_dir="/tmp/unused", backend=backend))
    env = make_vec_env(cfg.scenario, n_envs=cfg.n_envs, seed=0, reward_mode=cfg.reward_mode, backend=backend)
    model = build_model(cfg, hp, env)
    if stock:
        model.validate_distribution_args = True
        for g in model.policy.optimizer.param_groups:
            g["foreach"] = None
    update = {"s": 0.0}
    original = model.train

    def timed_train() -> None:
        t = time.perf_counter()
        original()
        update["s"] += time.perf_counter() - t

    model.train = timed_train
    n_agents = env.num_envs // cfg.n_envs
    t0 = time.perf_counter()
    model.learn(env_steps * n_agents)
    wall = time.perf_counter() - t0
    env.close()
    steps = model.num_timesteps
    rollout_s = wall - update["s"]
    tag = dict(stock=stock, backend=backend, env_steps=steps // n_agents, agent_steps=steps, torch_threads=1)
    paper_agent_steps = 200_000 * n_agents
    if steps >= paper_agent_steps:
        emit("mappo_paper_budget_wall_s", wall, "s", **tag)
    else:
        emit("mappo_paper_budget_wall_s_extrapolated", wall * paper_agent_steps / steps, "s", measured_wall_s=round(wall, 2), **tag)
    emit("mappo_rollout_agent_steps_per_s", steps / rollout_s, "agent-steps/s", rollout_s=round(rollout_s, 2), **tag)
    emit("mappo_update_agent_steps_per_s", steps / update["s"], "agent-steps/s", update_s=round(update["s"], 2), **tag)
    emit("mappo_agent_steps_per_s", steps / wall, "agent-steps/s", **tag)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-steps", type=int, default=200_000, help="simulator steps of the MAPPO run (paper: 200000)")
    p.add_argument("--stock", action="store_true", help="SB3 as shipped (for the before/after comparison)")
    p.add_argument("--backend", default="native", choices=("native", "supersuit"), help="VecEnv backend of the MAPPO run")
    p.add_argument("--skip-vecenv", action="store_true", help="skip the VecEnv-only measurements")
    a = p.parse_args()
    if not a.skip_vecenv:
        for backend in ("native", "supersuit"):
            bench_vecenv(backend)
    bench_mappo(a.env_steps, a.stock, a.backend)


if __name__ == "__main__":
    main()
