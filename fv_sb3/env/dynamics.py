"""How one step of the simulation plays out after the drones chose: the step's phases and the dynamics of
queues, uploads and compute, as the methods :class:`fv_sb3.env.fieldvision.FieldVisionEnv` inherits
(:class:`StepPhases`). ``FieldVisionEnv._play`` calls the phases in their order; the env's spaces,
reset, observations and rendering stay in :mod:`fv_sb3.env.fieldvision`.
"""

from __future__ import annotations

import heapq
from collections import deque
from typing import Any

from fv_sb3.env.config import EnvConfig
from fv_sb3.env.layout import CLOUD, EDGE, LOCAL
from fv_sb3.env.tasks import Chunk

__all__ = ["EPS_MB", "NEVER", "Node", "StepPhases"]

EPS_MB = 1e-9  # MB: tolerance of "progress reaches size" and "load reaches 0"
NEVER = 1 << 60  # a step that never comes


class Node:
    """A compute node: a drone, the edge server or the cloud."""

    __slots__ = ("speed", "slots", "max_load", "drain", "load", "busy", "waiting", "running")

    def __init__(self, speed: float, slots: int, max_load: float, drain: float = 0.0) -> None:
        self.speed = speed  # MB per step per slot
        self.slots = slots
        self.max_load = max_load  # MB, scales the load feature only
        self.drain = drain  # battery per MB computed
        self.load = 0.0  # MB of accepted, uncomputed work
        self.busy = 0  # busy slots
        self.waiting: deque = deque()  # completion_mode=compute: FIFO of [remaining MB, chunk]
        self.running: list = []  # completion_mode=compute: jobs holding a slot


class StepPhases:
    """The step's phases and the dynamics behind them; mixed into :class:`~fv_sb3.env.fieldvision.FieldVisionEnv`,
    whose ``__init__`` and ``reset`` set the state below."""

    config: EnvConfig
    n_drones: int
    agents: list[str]
    _w: dict[str, float]
    _compute_mode: bool
    _wallclock: bool
    _battery: list[float]
    _queues: list[deque]
    _pending: list[deque]
    _next_arrival: int
    _next_deadline: int
    _edge: Node
    _cloud: Node
    _drones: list[Node]
    _uploads: list[list[list]]
    _n_uploads: list[int]
    _upload_seq: int
    _moved: list[list[float]]
    _links: Any
    _tasks: list[Any]
    _edge_busy: Any
    _act_counts: list[int]
    _dec_counts: list[int]
    _step_rewards: list[list[float]]
    _drone_done: list[int]
    _drone_lost: list[int]
    _n_done: int
    _n_lost: int
    _n_on_time: int
    _latencies: list[float]

    def _episode_kpis(self) -> dict[str, Any]:  # the env's
        raise NotImplementedError

    def _release_streamed(self, t: int) -> None:
        """Phase 1: the streamed chunks due by step ``t`` join their drone's queue."""
        if t < self._next_arrival:
            return
        nxt = NEVER
        for i in range(self.n_drones):
            pend = self._pending[i]
            while pend and pend[0].arrival_t <= t:
                self._queues[i].append(pend.popleft())
            if pend and pend[0].arrival_t < nxt:
                nxt = pend[0].arrival_t
        self._next_arrival = nxt

    def _apply_actions(self, acts: list[int], t: int, conn: Any, rew: list[float], done_now: list[list[float]]) -> None:
        """Phase 2: each drone's action applies to the head of its queue, in agent order."""
        cfg, compute_mode, wallclock = self.config, self._compute_mode, self._wallclock
        edge, cloud, drones, battery = self._edge, self._cloud, self._drones, self._battery
        edge_refuses = self._edge_busy[t]
        act_counts, dec_counts = self._act_counts, self._dec_counts
        for i, (a, q) in enumerate(zip(acts, self._queues)):
            act_counts[a] += 1
            if not q:
                continue
            dec_counts[a] += 1
            ch = q[0]
            if a == LOCAL:
                node = drones[i]
                if node.busy < node.slots and battery[i] > cfg.battery_min:
                    q.popleft()
                    rew[i] += self._accept(ch, t, wallclock) + self._local_reward(ch.size, node.speed)
                    if compute_mode:
                        node.waiting.append([ch.size, ch])
                        node.load += ch.size
                        node.busy = min(node.slots, node.busy + 1)
                    else:
                        node.load += ch.size
                        node.busy += 1
                        self._complete(ch, t, wallclock, done_now)
                else:
                    rew[i] -= cfg.penalty_invalid
            else:
                target = edge if a == EDGE else cloud
                free = compute_mode or target.busy < target.slots
                if free and conn[i] and not (a == EDGE and edge_refuses):
                    q.popleft()
                    rew[i] += self._accept(ch, t, wallclock) + cfg.reward_offload
                    if a == CLOUD:
                        rew[i] -= cfg.cloud_cost / 2.0
                    self._start_upload(ch, i, a - 1, t)
                else:
                    rew[i] -= cfg.penalty_invalid

    def _advance_compute(self, t: int, done_now: list[list[float]]) -> None:
        """Phase 4: every node with work computes; a drone's battery drains with what it computed."""
        compute_mode, wallclock, battery = self._compute_mode, self._wallclock, self._battery
        for i, node in enumerate(self._drones):
            if node.load > 0.0:
                mb = self._compute(node, t, done_now, wallclock) if compute_mode else self._compute_bulk(node)
                battery[i] = max(0.0, battery[i] - node.drain * mb)
        for node in (self._edge, self._cloud):
            if node.load > 0.0:
                if compute_mode:
                    self._compute(node, t, done_now, wallclock)
                else:
                    self._compute_bulk(node)

    def _penalize(self, rew: list[float]) -> None:
        """Phase 6a: each drone's queue and battery penalties, and the empty-battery penalty."""
        w = self._w
        bmin, w_queue, w_battery = self.config.battery_min, w["queue"], w["battery"]
        for i, (q, b) in enumerate(zip(self._queues, self._battery)):
            rew[i] -= w_queue * len(q) + w_battery * (1.0 - b)
            if b <= bmin:
                rew[i] -= w["empty"]

    def _score_tasks(self, t: int, rew: list[float]) -> None:
        """Phase 6b: the team's bonus for each task finished and penalty for each task missed at step ``t``."""
        w = self._w
        team = 0.0
        nxt = NEVER
        for task in self._tasks:
            if not task.finished and not task.lost and task.done >= task.n_chunks:
                task.finished = True
                team += w["bonus"]
            if not task.missed and not task.finished:
                if t >= task.deadline_t:
                    task.missed = True
                    team -= w["miss"]
                elif task.deadline_t < nxt:
                    nxt = task.deadline_t
        self._next_deadline = nxt
        if team:
            for i in range(self.n_drones):
                rew[i] += team

    def _mission_over(self) -> bool:
        """Nothing left to upload, queue, stream or (with compute modelled) compute."""
        terminated = not (self._n_uploads[0] or self._n_uploads[1]) and not any(self._queues) and not any(self._pending)
        if terminated and self._compute_mode:
            terminated = all(nd.load <= 0.0 for nd in self._drones) and self._edge.load <= 0.0 and self._cloud.load <= 0.0
        return terminated

    def _end_episode(self, infos: list[dict[str, Any]]) -> None:
        """The last step: every info gets the episode's KPIs and its drone's totals; no agent is left."""
        episode = self._episode_kpis()
        n = self.n_drones
        drone_reward = [0.0] * n
        for r in self._step_rewards:
            for i in range(n):
                drone_reward[i] += r[i]
        for i, info in enumerate(infos):
            info["episode"] = episode
            info["drone"] = {
                "reward": drone_reward[i],
                "completed": self._drone_done[i],
                "lost": self._drone_lost[i],
                "battery": self._battery[i],
            }
        self.agents = []


    def _accept(self, ch: Chunk, t: int, wallclock: bool) -> float:
        """A chunk leaves its queue: freeze its queue deadline; return the acceptance bonus
        ``priority_coef * priority + wait_coef * (initial deadline - deadline remaining)``."""
        rem = ch.rem_at_dispatch = self._remaining(ch, t, wallclock)
        return self.config.priority_coef * ch.priority + self.config.wait_coef * (ch.init_deadline - rem)

    @staticmethod
    def _remaining(ch: Chunk, t: int, wallclock: bool) -> float:
        """Deadline remaining at step ``t`` before sub-step 5 (queue mode) or at time ``t`` (wallclock)."""
        if wallclock:
            return max(0.0, ch.deadline_t - t)
        return max(0.0, ch.init_deadline - (t - ch.tick_start))

    def _local_reward(self, size: float, speed: float) -> float:
        cfg = self.config
        secs = size / speed
        x = min(1.0, secs / cfg.reward_local_time_ref_s)
        r = cfg.reward_local * (cfg.reward_local_floor + (1.0 - cfg.reward_local_floor) * (1.0 - x * x))
        if speed < cfg.slow_drone_speed_mb:
            r -= cfg.penalty_slow_drone
        return r - min(self._w["delay_cap"], self._w["delay"] * secs)

    def _complete(self, ch: Chunk, t: int, wallclock: bool, done_now: list[list[float]]) -> None:
        """Count a chunk as processed at step ``t``."""
        lat = float(t - ch.arrival_t)
        self._n_done += 1
        self._drone_done[ch.drone] += 1
        self._latencies.append(lat)
        done_now[ch.drone].append(lat)
        if wallclock:
            on_time = ch.deadline_t - t > 0
        else:
            on_time = ch.rem_at_dispatch > 0  # the queue deadline stopped when the chunk left the queue
        if on_time:
            self._n_on_time += 1
        ch.task.done += 1

    def _start_upload(self, ch: Chunk, i: int, g: int, t: int) -> None:
        li = self._links[i]
        rate, first = li[4 + g], li[6 + g]
        # progress(t) = moved(t) - offset, with moved(t) the group's cumulative MB after step t; the
        # upload moves `first` MB this step, so offset = moved(t-1) + rate - first
        threshold = self._moved[i][g] + rate - first + ch.size
        self._upload_seq += 1
        heapq.heappush(self._uploads[i][g], (threshold, self._upload_seq, ch, first, t))
        self._n_uploads[g] += 1

    def _advance_uploads(self, t, conn, rew, done_now, failed) -> None:
        """Sub-step 3: a drone whose link is down loses all its uploads; others move, some arrive."""
        e_tx = self.config.transmit_energy_per_mb
        n_uploads = self._n_uploads
        for i, (groups, moved, li) in enumerate(zip(self._uploads, self._moved, self._links)):
            if not (groups[0] or groups[1]):
                continue
            if not conn[i]:
                for g in (0, 1):
                    for entry in groups[g]:
                        entry[2].task.lost = True
                    k = len(groups[g])
                    self._n_lost += k
                    self._drone_lost[i] += k
                    n_uploads[g] -= k
                    failed[i] += k
                    groups[g] = []
                rew[i] -= self.config.penalty_transfer_failed * failed[i]
                continue
            moved_mb = 0.0
            for g in (0, 1):
                heap = groups[g]
                if not heap:
                    continue
                rate = li[4 + g]
                before = moved[g]
                now = moved[g] = before + rate
                if e_tx > 0.0:  # MB moved this step: `first` (capped) for new uploads, else up to `rate`
                    for thr, _, ch, first, start in heap:
                        moved_mb += min(first, ch.size) if start == t else min(rate, thr - before)
                while heap and heap[0][0] <= now + EPS_MB:
                    ch = heapq.heappop(heap)[2]
                    n_uploads[g] -= 1
                    self._arrive(ch, g, t, rew, done_now)
            if e_tx > 0.0 and moved_mb > 0.0:
                self._battery[i] = max(0.0, self._battery[i] - e_tx * moved_mb)

    def _arrive(self, ch: Chunk, g: int, t: int, rew: list[float], done_now) -> None:
        """An upload arrives: the release counts the chunk processed now; repair 2 queues it for compute."""
        node = self._edge if g == 0 else self._cloud
        if g == 1:
            rew[ch.drone] -= self.config.cloud_cost / 2.0
        node.load += ch.size
        if self._compute_mode:
            node.waiting.append([ch.size, ch])
        else:
            node.busy = min(node.slots, node.busy + 1)
            self._complete(ch, t, self._wallclock, done_now)

    @staticmethod
    def _compute_bulk(node: Node) -> float:
        """Release model: the node computes ``speed * slots`` MB of its aggregate load; 0 load frees slots."""
        mb = min(node.load, node.speed * node.slots)
        node.load -= mb
        if node.load <= EPS_MB:
            node.load = 0.0
            node.busy = 0
        return mb

    def _compute(self, node: Node, t: int, done_now, wallclock: bool) -> float:
        """Repair 2: FIFO jobs, each slot computes ``speed`` MB of one job; a chunk completes when its job does."""
        running, waiting = node.running, node.waiting
        while waiting and len(running) < node.slots:
            running.append(waiting.popleft())
        total = 0.0
        still = []
        for job in running:
            mb = min(job[0], node.speed)
            job[0] -= mb
            total += mb
            if job[0] <= EPS_MB:
                self._complete(job[1], t, wallclock, done_now)
            else:
                still.append(job)
        node.running = still
        node.load = max(0.0, node.load - total)
        if not still and not waiting:
            node.load = 0.0
        node.busy = len(still) + min(len(waiting), node.slots - len(still))
        return total
