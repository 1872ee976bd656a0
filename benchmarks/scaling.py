"""Cost per drone as the fleet grows, printed as JSON lines ``{"name", "n_drones", "value", "unit", ...}``.

    python benchmarks/scaling.py                                # N = 4, 8, 16, 32: env, then MAPPO training
    python benchmarks/scaling.py --n-drones 4 32 --skip-train   # the simulator alone
    python benchmarks/scaling.py --env-steps 8192 --n-envs 8    # a longer training measurement

One agent-step is one drone acting once (one VecEnv slot-step, as SB3 counts), so a cost that stays
flat per drone gives the same agent-steps per second at every N.

- ``env_agent_steps_per_s``: one env (``--scenario``, ``n_drones=N``) stepped through the PettingZoo
  ParallelEnv API under pre-drawn random actions, resets included; the best of ``--repeats`` windows
  of ``--seconds`` (``benchmarks/env_throughput.py``'s loop); ``--obs-layout ctde`` builds the
  learners' observations (each drone's holds the global state, so that layout grows with N per drone).
- ``train_agent_steps_per_s``: MAPPO with the paper's settings (``fv_sb3/marl/hyperparams/mappo.yml``:
  8 envs x 128 steps, batch 256, 4 epochs, actor 128x128, critic 256x256), the fast path, one torch
  thread, no evaluation or checkpoints, for ``--env-steps`` simulator steps; agent-steps per second of
  every PPO iteration after the first (which pays the warm-up), with the rollout and update shares.
- ``env_agent_steps_per_s_ratio_32_vs_4`` and ``train_agent_steps_per_s_ratio_32_vs_4``: the value at
  the largest N over the value at the smallest (named after them), measured in the same run: the
  machine is shared and noisy, so compare ratios rather than absolute rates.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_throughput import parallel_steps_per_s  # noqa: E402  (one env loop for every benchmark)

from fv_sb3.env import ConfigError, list_presets, make_config, parallel_env  # noqa: E402

PROG = "scaling.py"


def emit(name: str, value: float, unit: str, **extra: Any) -> None:
    print(json.dumps({"name": name, **({"n_drones": extra.pop("n_drones")} if "n_drones" in extra else {}),
                      "value": round(float(value), 3), "unit": unit, **extra}), flush=True)


def env_rate(scenario: str, n: int, seconds: float, repeats: int, obs_layout: str = "local") -> float:
    """Agent-steps per second of one env of ``n`` drones through the ParallelEnv API."""
    return n * parallel_steps_per_s(lambda: parallel_env(scenario, obs_layout=obs_layout, n_drones=n), seconds, repeats)


def train_rate(scenario: str, n: int, env_steps: int, n_envs: int | None) -> dict[str, float]:
    """Agent-steps per second of MAPPO (paper settings, fast path) on ``n`` drones, after the first iteration."""
    from stable_baselines3.common.callbacks import BaseCallback

    from fv_sb3.marl.vec_env import make_vec_env
    from fv_sb3.runtime import configure_process
    from fv_sb3.training.model_builder import build_model
    from fv_sb3.training.session import TrainConfig, resolve

    configure_process(torch_threads=1)
    with tempfile.TemporaryDirectory() as tmp:
        cfg, hp = resolve(TrainConfig(method="mappo", scenario=scenario, env_steps=env_steps, n_envs=n_envs, run_dir=tmp,
                                      env_overrides={"n_drones": n}, eval_freq=0, final_eval=False, checkpoint_freq=0,
                                      progress_bar=False, tensorboard=False))
        env = make_vec_env(cfg.scenario, n_envs=cfg.n_envs, seed=0, reward_mode=cfg.reward_mode,
                           env_overrides=cfg.env_overrides, backend=cfg.backend)
        model = build_model(cfg, hp, env)
        marks: list[tuple[float, int]] = []  # (time, timesteps) at each rollout start
        update = {"s": 0.0, "first": 0.0}

        class Marks(BaseCallback):
            def _on_rollout_start(self) -> None:
                marks.append((time.perf_counter(), self.model.num_timesteps))

            def _on_step(self) -> bool:
                return True

        original = model.train

        def timed_train() -> None:
            t = time.perf_counter()
            original()
            dt = time.perf_counter() - t
            if len(marks) == 1:
                update["first"] = dt
            update["s"] += dt

        model.train = timed_train
        try:
            model.learn(env_steps * n, callback=Marks())
            end = time.perf_counter()
        finally:
            env.close()
    t1, steps1 = marks[1]
    steps = model.num_timesteps - steps1
    wall = end - t1
    update_s = update["s"] - update["first"]
    return {"value": steps / wall, "agent_steps": steps, "wall_s": wall, "update_share": update_s / wall,
            "iterations": len(marks) - 1, "n_envs": cfg.n_envs}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n-drones", type=int, nargs="+", default=[4, 8, 16, 32], help="fleet sizes to measure")
    p.add_argument("--scenario", default="network_aware", help="env preset (fv_sb3.env.list_presets())")
    p.add_argument("--obs-layout", default="local", choices=("local", "ctde"),
                   help="env: observation layout (ctde: what the learners read, 17 N + 23 features per drone)")
    p.add_argument("--seconds", type=float, default=2.0, help="env: length of one timed window")
    p.add_argument("--repeats", type=int, default=3, help="env: timed windows per figure (the best is kept)")
    p.add_argument("--env-steps", type=int, default=6144,
                   help="training: simulator steps of each MAPPO run (paper: 200000; default 6 iterations of 8 x 128)")
    p.add_argument("--n-envs", type=int, default=None, help="training: env copies (default: the YAML's, 8)")
    p.add_argument("--skip-env", action="store_true", help="skip the env measurements")
    p.add_argument("--skip-train", action="store_true", help="skip the training measurements")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    if a.scenario not in list_presets():
        parser.error(f"--scenario {a.scenario!r} is not a known preset; allowed: {', '.join(list_presets())}")
    if any(n < 1 for n in a.n_drones):
        parser.error(f"--n-drones {a.n_drones}: allowed integers >= 1")
    if not a.seconds > 0 or a.repeats < 1:
        parser.error(f"--seconds {a.seconds} / --repeats {a.repeats}: allowed a time > 0 and an integer >= 1")
    if a.env_steps < 1 or (a.n_envs is not None and a.n_envs < 1):
        parser.error(f"--env-steps {a.env_steps} / --n-envs {a.n_envs}: allowed integers >= 1")
    try:
        for n in a.n_drones:
            make_config(a.scenario, n_drones=n)
    except ConfigError as exc:
        parser.error(str(exc))
    if not a.skip_train:
        from fv_sb3.marl.hyperparams import load_hyperparams

        hp = load_hyperparams("mappo", a.scenario)
        per_iteration = (a.n_envs or hp.n_envs) * hp.n_steps
        if a.env_steps < 2 * per_iteration:
            parser.error(f"--env-steps {a.env_steps}: allowed at least two PPO iterations, >= {2 * per_iteration} "
                         f"(2 x {a.n_envs or hp.n_envs} envs x {hp.n_steps} steps): the first is not timed")
    sizes = list(dict.fromkeys(a.n_drones))
    lo, hi = min(sizes), max(sizes)
    if not a.skip_env:
        env = {}
        for n in sizes:
            env[n] = env_rate(a.scenario, n, a.seconds, a.repeats, a.obs_layout)
            emit("env_agent_steps_per_s", env[n], "agent_steps/s", n_drones=n, scenario=a.scenario,
                 obs_layout=a.obs_layout, env_steps_per_s=round(env[n] / n, 1))
        if hi > lo:
            emit(f"env_agent_steps_per_s_ratio_{hi}_vs_{lo}", env[hi] / env[lo], "ratio", scenario=a.scenario,
                 obs_layout=a.obs_layout)
    if not a.skip_train:
        train = {}
        for n in sizes:
            r = train_rate(a.scenario, n, a.env_steps, a.n_envs)
            train[n] = r["value"]
            emit("train_agent_steps_per_s", r["value"], "agent_steps/s", n_drones=n, scenario=a.scenario, method="mappo",
                 fast=True, torch_threads=1, env_steps=a.env_steps, n_envs=r["n_envs"], iterations_timed=r["iterations"],
                 agent_steps_timed=r["agent_steps"], wall_s=round(r["wall_s"], 2), update_share=round(r["update_share"], 3))
        if hi > lo:
            emit(f"train_agent_steps_per_s_ratio_{hi}_vs_{lo}", train[hi] / train[lo], "ratio", scenario=a.scenario)
    return 0


if __name__ == "__main__":
    sys.exit(main())
