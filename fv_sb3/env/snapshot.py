"""Cheap copies of a running :class:`~fv_sb3.env.fieldvision.FieldVisionEnv` episode, for planners.

:func:`clone` returns a detached env in the same state: stepping the clone with the same actions gives
the same observations, rewards, infos and final KPIs as stepping the original, bit for bit (its generator
is a copy of the original's, so the links and edge refusals not drawn yet are the same too), and
nothing done to the clone changes the original. :func:`restore` puts a clone's state back into an env.

Only the episode's mutable state is copied: the chunks still in play (queued, pending, uploading,
computing), the tasks, the nodes, the counters and the lists the env appends to. Its configuration,
spaces, reward weights and the link states drawn so far (never modified) are shared. :func:`resample_future`
replaces what has not happened yet (the link states and edge refusals of the steps after the current one,
and the generator) by fresh draws, which is how a planner plans without knowing the episode's future.
"""

from __future__ import annotations

import copy
from collections import deque

import numpy as np

from fv_sb3.env.dynamics import Node
from fv_sb3.env.fieldvision import FieldVisionEnv, link_block
from fv_sb3.env.network import SinusoidNetwork
from fv_sb3.env.tasks import Chunk, Task

__all__ = ["clone", "resample_future", "restore"]

def _copy_generator(rng: np.random.Generator | None) -> np.random.Generator | None:
    if rng is None:
        return None
    bit = type(rng.bit_generator)()
    bit.state = rng.bit_generator.state
    return np.random.Generator(bit)


class _Copier:
    """Copies chunks and tasks once each, so that every reference to one chunk points at its one copy."""

    def __init__(self, tasks: list[Task]) -> None:
        self.tasks: dict[int, Task] = {}
        self.chunks: dict[int, Chunk] = {}
        for task in tasks:
            new = Task(task.drone, task.n_chunks, task.deadline_t)
            new.done, new.lost, new.finished, new.missed = task.done, task.lost, task.finished, task.missed
            self.tasks[id(task)] = new

    def chunk(self, ch: Chunk) -> Chunk:
        new = self.chunks.get(id(ch))
        if new is None:
            new = self.chunks[id(ch)] = Chunk(ch.drone, self.tasks[id(ch.task)], ch.size, ch.priority, ch.init_deadline,
                                              ch.arrival_t)
            new.deadline_t, new.tick_start, new.rem_at_dispatch = ch.deadline_t, ch.tick_start, ch.rem_at_dispatch
        return new

    def node(self, node: Node) -> Node:
        new = Node.__new__(Node)
        for s in ("speed", "slots", "max_load", "drain", "load", "busy"):
            setattr(new, s, getattr(node, s))
        new.waiting = deque([job[0], self.chunk(job[1])] for job in node.waiting)
        new.running = [[job[0], self.chunk(job[1])] for job in node.running]
        return new


def clone(env: FieldVisionEnv, horizon: int | None = None, generator: bool = True) -> FieldVisionEnv:
    """A detached copy of ``env``'s running episode (see the module docstring).

    :param horizon: the copy will play at most this many steps: the pending chunks arriving later are shared
        with the original instead of copied (they cannot change before they arrive); None: copy them all
    :param generator: copy the generator; False leaves the copy without one, for :func:`resample_future`
    """
    if not isinstance(env, FieldVisionEnv):
        raise TypeError(f"clone() needs a FieldVisionEnv, got a {type(env).__name__} (a mixture: clone its active member)")
    if not hasattr(env, "_queues"):
        raise RuntimeError("clone() called before reset(): call reset(seed=...) first")
    d = env.__dict__.copy()
    cp = _Copier(env._tasks)
    d["_tasks"] = list(cp.tasks.values())
    d["_queues"] = [deque(cp.chunk(c) for c in q) for q in env._queues]
    if horizon is None:
        d["_pending"] = [deque(cp.chunk(c) for c in p) for p in env._pending]
    else:  # pending chunks arrive in order: copy those due within the horizon, share the rest
        last = env.t + horizon
        d["_pending"] = [deque(cp.chunk(c) if c.arrival_t <= last else c for c in p) for p in env._pending]
    d["_drones"] = [cp.node(nd) for nd in env._drones]
    d["_edge"], d["_cloud"] = cp.node(env._edge), cp.node(env._cloud)
    d["_uploads"] = [[[(e[0], e[1], cp.chunk(e[2]), e[3], e[4]) for e in heap] for heap in groups]
                     for groups in env._uploads]
    for key in ("agents", "_traces", "_step_links", "_step_conn", "_battery", "_n_uploads", "_latencies",
                "_drone_done", "_drone_lost", "_step_rewards", "_act_counts", "_dec_counts"):
        d[key] = list(d[key])
    d["_moved"] = [list(m) for m in env._moved]
    d["_rng"] = _copy_generator(env._rng) if generator else None
    d["_renderer"] = None
    if not isinstance(env._network, SinusoidNetwork):  # models that carry state from block to block
        d["_network"] = copy.deepcopy(env._network)
    new = FieldVisionEnv.__new__(FieldVisionEnv)
    new.__dict__ = d
    return new


def restore(env: FieldVisionEnv, snapshot: FieldVisionEnv) -> None:
    """Put the state of ``snapshot`` (a :func:`clone`) back into ``env``; ``snapshot`` stays usable."""
    env.__dict__.update(clone(snapshot).__dict__)


def resample_future(env: FieldVisionEnv, rng: np.random.Generator, steps: int) -> None:
    """Redraw, from ``rng``, what ``env`` (a :func:`clone`) has not played yet: the link states of steps
    ``t + 1 .. t + steps`` (from its network model) and the edge refusals of every later step; ``rng``
    becomes the env's generator for any later draw. The current step's link state, seen in the last
    observation, is kept. The chunk schedule drawn at reset is kept."""
    t, n, cfg = env.t, env.n_drones, env.config
    size = len(env._step_conn) // len(env._traces)  # the env draws its link states in blocks of this many steps
    blocks = -(-(t + 1 + max(1, int(steps))) // size)  # up to a block's end: later blocks follow on
    trace = env._network.sample(rng, n, t + 1, blocks * size)
    env._step_links = env._step_links[: t + 1] + link_block(trace, cfg.link_overheads).tolist()
    env._step_conn = env._step_conn[: t + 1] + trace.connected.tolist()
    env._traces = (env._traces + [trace] * blocks)[:blocks]  # the env counts its blocks drawn by this list
    if cfg.edge_busy_prob > 0 and len(env._edge_busy) > t + 1:
        fresh = (rng.random(len(env._edge_busy) - t - 1) < cfg.edge_busy_prob).tolist()
        env._edge_busy = env._edge_busy[: t + 1] + fresh
    env._rng = rng
