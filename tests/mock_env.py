"""A tiny PettingZoo ParallelEnv with the FieldVision contract, for tests that must not need the real env.

Each drone has a queue of chunks; action 0 processes locally (always succeeds), 1/2 offload and
succeed only when the drone's link (a seeded coin per step) is up. Observations follow the CTDE
layout ``local(16) | one-hot(N) | global(16N + 7)``.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class MockFieldVision(ParallelEnv):
    metadata = {"name": "mock_fieldvision_v0", "render_modes": []}

    def __init__(self, n_drones: int = 4, max_steps: int = 20, chunks: int = 6, obs_layout: str = "ctde") -> None:
        self.possible_agents = [f"D_{i}" for i in range(n_drones)]
        self.agents: list[str] = []
        self.render_mode = None
        self.n = n_drones
        self.max_steps = max_steps
        self.chunks = chunks
        self.obs_layout = obs_layout
        dim = 16 + n_drones + 16 * n_drones + 7 if obs_layout == "ctde" else 16
        self._obs_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self._act_space = spaces.Discrete(3)

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def state(self) -> np.ndarray:
        return np.concatenate([self._local(i) for i in range(self.n)] + [np.full(7, self.t / self.max_steps, np.float32)])

    def _local(self, i: int) -> np.ndarray:
        x = np.zeros(16, np.float32)
        x[0] = self.queue[i] / 10
        x[12] = self.connected[i]
        x[10] = self.bw[i]
        return x

    def _obs(self) -> dict[str, np.ndarray]:
        if self.obs_layout == "local":
            return {a: self._local(i) for i, a in enumerate(self.possible_agents)}
        s = self.state()
        out = {}
        for i, a in enumerate(self.possible_agents):
            oh = np.zeros(self.n, np.float32)
            oh[i] = 1
            out[a] = np.concatenate([self._local(i), oh, s]).astype(np.float32)
        return out

    def _mask(self, i: int) -> np.ndarray:
        if self.queue[i] == 0:
            return np.array([1, 0, 0], np.int8)
        return np.array([1, self.connected[i], self.connected[i]], np.int8)

    def _draw_links(self) -> None:
        self.bw = self.rng.uniform(0, 1, self.n).astype(np.float32)
        self.connected = (self.bw > 0.4).astype(np.int8)

    def reset(self, seed=None, options=None):
        if seed is not None or not hasattr(self, "rng"):
            self.rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.t = 0
        self.queue = np.full(self.n, self.chunks)
        self.done_chunks = 0
        self.ep_reward = 0.0
        self._draw_links()
        return self._obs(), {a: {"action_mask": self._mask(i)} for i, a in enumerate(self.possible_agents)}

    def step(self, actions):
        self.t += 1
        rewards, infos = {}, {}
        masks = [self._mask(i) for i in range(self.n)]
        for i, a in enumerate(self.possible_agents):
            act = int(actions[a])
            r = -0.1 * self.queue[i]
            completed = 0
            if self.queue[i] > 0:
                if masks[i][act]:
                    # offloading while connected pays more than local: something to learn from bw
                    r += 1.0 if act == 0 else 3.0
                    self.queue[i] -= 1
                    completed = 1
                    self.done_chunks += 1
                else:
                    r -= 1.0
            rewards[a] = float(r)
            infos[a] = {"reward": float(r), "completed": completed, "latencies": [1.0] * completed, "failed_transfers": 0}
        self.ep_reward += sum(rewards.values())
        self._draw_links()
        term = bool(self.queue.sum() == 0)
        trunc = (not term) and self.t >= self.max_steps
        obs = self._obs()
        for i, a in enumerate(self.possible_agents):
            infos[a]["action_mask"] = self._mask(i)
        if term or trunc:
            kpi = {
                "completion_rate": 100.0 * self.done_chunks / (self.n * self.chunks),
                "on_time_rate": 100.0,
                "deadline_violation": 0.0,
                "episode_reward": float(self.ep_reward),
                "mean_latency": 1.0,
                "median_latency": 1.0,
                "battery_usage": 0.0,
                "episode_length": self.t,
                "actions": {"local": 100.0, "edge": 0.0, "cloud": 0.0},
                "decision_actions": {"local": 100.0, "edge": 0.0, "cloud": 0.0},
            }
            for a in self.possible_agents:
                infos[a]["episode"] = kpi
            self.agents = []
        return (
            obs,
            rewards,
            {a: term for a in self.possible_agents},
            {a: trunc for a in self.possible_agents},
            infos,
        )
