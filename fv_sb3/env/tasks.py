"""Chunks, tasks and the arrival schedule of an episode (``docs/simulator.md#tasks``; repair 4 of
``docs/simulator.md#repairs`` for ``task_model="paper"``)."""

from __future__ import annotations

import math

import numpy as np

from fv_sb3.env.config import EnvConfig


class Task:
    """A mission (``mosaic``) or a task (``paper``): a group of chunks sharing a deadline."""

    __slots__ = ("drone", "n_chunks", "done", "lost", "deadline_t", "finished", "missed")

    def __init__(self, drone: int, n_chunks: int, deadline_t: int) -> None:
        self.drone = drone
        self.n_chunks = n_chunks
        self.done = 0  # chunks processed
        self.lost = False  # a chunk was lost: the task can never complete
        self.deadline_t = deadline_t  # step at which an unfinished task pays the deadline miss
        self.finished = False
        self.missed = False


class Chunk:
    """One chunk of a task.

    ``tick_start`` is the first step whose sub-step 5 counts this chunk's queue deadline down
    (its arrival step; 1 for chunks queued at reset), so the queue deadline is evaluated lazily.
    """

    __slots__ = ("drone", "task", "size", "priority", "init_deadline", "deadline_t", "arrival_t", "tick_start", "rem_at_dispatch")

    def __init__(
        self, drone: int, task: Task, size: float, priority: float, init_deadline: float, arrival_t: int
    ) -> None:
        self.drone = drone
        self.task = task
        self.size = size
        self.priority = priority
        self.init_deadline = init_deadline  # steps
        self.deadline_t = arrival_t + init_deadline  # wall-clock deadline (repair 1)
        self.arrival_t = arrival_t
        self.tick_start = max(1, arrival_t)
        self.rem_at_dispatch = 0.0  # deadline remaining when the chunk left its queue


def schedule(cfg: EnvConfig, rng: np.random.Generator) -> tuple[list[list[Chunk]], list[Task]]:
    """Every chunk of the episode per drone, in arrival order, and the list of tasks."""
    if cfg.task_model == "paper":
        return _paper_schedule(cfg, rng)
    return _mosaic_schedule(cfg)


def _mosaic_schedule(cfg: EnvConfig) -> tuple[list[list[Chunk]], list[Task]]:
    n = cfg.chunks_per_drone
    if cfg.streaming:
        arrivals = [0] + [1 + (k - 1) * cfg.stream_interval for k in range(1, n)]
    else:
        arrivals = [0] * n
    deadline = cfg.base_deadline + cfg.mission_deadline_slack
    if cfg.mission_deadline_mode == "feasible":
        deadline += arrivals[-1]
    per_drone, tasks = [], []
    for d in range(cfg.n_drones):
        task = Task(d, n, deadline)
        tasks.append(task)
        per_drone.append(
            [Chunk(d, task, cfg.chunk_size_mb, cfg.chunk_priority, cfg.base_deadline, a) for a in arrivals]
        )
    return per_drone, tasks


def _paper_schedule(cfg: EnvConfig, rng: np.random.Generator) -> tuple[list[list[Chunk]], list[Task]]:
    n_drones = cfg.n_drones
    per_drone: list[list[Chunk]] = []
    tasks: list[Task] = []
    up_mb_per_step = max(cfg.baseline_mbps, 1e-6) / 8.0
    for d in range(n_drones):
        frac = d / (n_drones - 1) if n_drones > 1 else 0.5
        rate = 1.0 - cfg.arrival_rate_spread / 2.0 + cfg.arrival_rate_spread * frac
        mean_gap = cfg.task_interval_steps / rate
        gaps = rng.exponential(mean_gap, size=cfg.tasks_per_drone)
        gaps[0] = 0.0
        starts = np.floor(np.cumsum(gaps)).astype(int)
        n_chunks = rng.integers(cfg.chunks_per_task_min, cfg.chunks_per_task_max + 1, size=cfg.tasks_per_drone)
        levels = rng.integers(0, 3, size=cfg.tasks_per_drone)
        sizes = rng.uniform(cfg.chunk_size_min_mb, cfg.chunk_size_max_mb, size=int(n_chunks.sum())).tolist()
        chunks: list[Chunk] = []
        k = 0
        for j in range(cfg.tasks_per_drone):
            m = int(n_chunks[j])
            arr = [int(starts[j]) + i * cfg.stream_interval for i in range(m)]
            task_sizes = sizes[k : k + m]
            k += m
            nominal = max(task_sizes) / up_mb_per_step + max(task_sizes) / cfg.edge_speed_mb
            window = math.ceil(cfg.deadline_scales[levels[j]] * nominal)
            anchor = arr[-1] if cfg.mission_deadline_mode == "feasible" else arr[0]
            task = Task(d, m, anchor + window)
            tasks.append(task)
            prio = float(cfg.priority_values[levels[j]])
            for a, s in zip(arr, task_sizes):
                chunks.append(Chunk(d, task, float(s), prio, float(max(1, task.deadline_t - a)), a))
        chunks.sort(key=lambda c: c.arrival_t)
        per_drone.append(chunks)
    return per_drone, tasks
