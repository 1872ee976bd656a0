"""Simulator throughput, printed as JSON lines ``{"name", "scenario", "value", "unit"}``.

- ``parallel_env_steps_per_s``: one env through the PettingZoo ParallelEnv API, random actions
  (pre-drawn), every drone acting each step, resets included.
- ``trivial_parallel_env_steps_per_s``: a do-nothing 4-agent ParallelEnv through the same loop, as
  a yardstick of this machine's speed at the moment; ``parallel_env_vs_trivial_ratio`` is the ratio of
  the two, measured in the same run (these machines are noisy: compare ratios, not absolute times).
- ``vec_env_agent_steps_per_s``: SuperSuit VecEnv of 8 copies (SB3 adapter, VecMonitor), random
  actions; one agent-step is one slot-step, as SB3 counts; ``native_vec_env_agent_steps_per_s``: the
  project's thin VecEnv over the same 8 copies; ``native_dict_api_vec_env_agent_steps_per_s``: the same
  VecEnv stepping its copies through the ParallelEnv API's dicts instead of ``step_lists``
  (``use_step_lists=False``), and ``native_step_lists_vs_dict_api_ratio`` the ratio of the two.

Usage: ``python benchmarks/env_throughput.py [--seconds 2] [--repeats 3] [--scenario network_aware ...]``
Each figure is the best of ``--repeats`` timed windows of ``--seconds``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from fv_sb3.cli import apply_tiny
from fv_sb3.env import parallel_env


class TrivialParallelEnv(ParallelEnv):
    """Four agents, constant observations, episodes of 50 steps: the cheapest possible ParallelEnv."""

    metadata = {"name": "trivial_v0", "render_modes": []}

    def __init__(self) -> None:
        self.possible_agents = [f"a{i}" for i in range(4)]
        self._obs_space = spaces.Box(0.0, 1.0, (16,), np.float32)
        self._act_space = spaces.Discrete(3)
        self.render_mode = None

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        self.t = 0
        return {a: np.zeros(16, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        done = self.t >= 50
        obs = {a: np.zeros(16, np.float32) for a in self.agents}
        out = obs, {a: 0.0 for a in self.agents}, {a: done for a in self.agents}, {a: False for a in self.agents}
        infos = {a: {} for a in self.agents}
        if done:
            self.agents = []
        return (*out, infos)


def parallel_steps_per_s(make, seconds: float, repeats: int) -> float:
    env = make()
    agents = list(env.possible_agents)
    acts = np.random.default_rng(0).integers(0, 3, size=(200_000, len(agents))).tolist()
    best = 0.0
    for _ in range(repeats):
        env.reset(seed=0)
        k = 0
        t0 = time.perf_counter()
        deadline = t0 + seconds
        while True:
            for _ in range(500):
                if not env.agents:
                    env.reset()
                env.step(dict(zip(agents, acts[k % 200_000])))
                k += 1
            if time.perf_counter() >= deadline:
                break
        best = max(best, k / (time.perf_counter() - t0))
    return best


def vec_agent_steps_per_s(scenario: str, backend: str, seconds: float, repeats: int, n_envs: int = 8,
                          step_lists: bool = True) -> float:
    from fv_sb3.marl.vec_env import make_vec_env

    venv = make_vec_env(scenario, n_envs=n_envs, seed=0, backend=backend)
    if backend == "native":
        venv.venv.use_step_lists = step_lists  # under VecMonitor
    try:
        venv.reset()
        acts = np.random.default_rng(0).integers(0, 3, size=(1000, venv.num_envs))
        best = 0.0
        for _ in range(repeats):
            k = 0
            t0 = time.perf_counter()
            deadline = t0 + seconds
            while True:
                for _ in range(100):
                    venv.step(acts[k % 1000])
                    k += 1
                if time.perf_counter() >= deadline:
                    break
            best = max(best, k * venv.num_envs / (time.perf_counter() - t0))
        return best
    finally:
        venv.close()


def emit(name: str, scenario: str, value: float, unit: str) -> None:
    print(json.dumps({"name": name, "scenario": scenario, "value": round(value, 3), "unit": unit}), flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=2.0, help="length of one timed window")
    p.add_argument("--repeats", type=int, default=3, help="timed windows per figure (the best is kept)")
    p.add_argument("--scenario", nargs="+", default=["network_aware", "paper_network_aware"])
    args = apply_tiny(p.parse_args())
    trivial = parallel_steps_per_s(TrivialParallelEnv, args.seconds, args.repeats)
    emit("trivial_parallel_env_steps_per_s", "trivial", trivial, "env_steps/s")
    for scenario in args.scenario:
        v = parallel_steps_per_s(lambda s=scenario: parallel_env(s), args.seconds, args.repeats)
        emit("parallel_env_steps_per_s", scenario, v, "env_steps/s")
        emit("parallel_env_vs_trivial_ratio", scenario, v / trivial, "ratio")
        ss = vec_agent_steps_per_s(scenario, "supersuit", args.seconds, args.repeats)
        emit("vec_env_agent_steps_per_s", scenario, ss, "agent_steps/s")
        nat = vec_agent_steps_per_s(scenario, "native", args.seconds, args.repeats)
        emit("native_vec_env_agent_steps_per_s", scenario, nat, "agent_steps/s")
        emit("native_vs_supersuit_vec_env_ratio", scenario, nat / ss, "ratio")
        dicts = vec_agent_steps_per_s(scenario, "native", args.seconds, args.repeats, step_lists=False)
        emit("native_dict_api_vec_env_agent_steps_per_s", scenario, dicts, "agent_steps/s")
        emit("native_step_lists_vs_dict_api_ratio", scenario, nat / dicts, "ratio")


if __name__ == "__main__":
    main()
