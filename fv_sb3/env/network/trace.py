"""Replay of recorded link states (``network_model: trace``) from a CSV file (:mod:`.tracefile`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fv_sb3.env.network.base import NetworkTrace, cloud_link
from fv_sb3.env.network.tracefile import TraceData, read_trace

if TYPE_CHECKING:
    from fv_sb3.env.config import EnvConfig


class TraceNetwork:
    """Each drone replays a drone of the trace file ``network_trace``, looping past its end.

    Env drone ``i`` replays trace drone ``i mod D`` (the file holds drones ``0..D-1``, ``D <=
    n_drones``). At every reset each drone draws its own offset into the trace, uniform over its
    ``T`` steps, from the env's generator (:attr:`offsets`): at step ``t`` drone ``i`` shows the
    file's row of step ``(offsets[i] + t) mod T``. Bandwidth, latency and loss are the recorded
    ones, as they are (a recorded outage keeps its recorded latency and loss); the link is connected
    when bandwidth > ``connect_threshold_mbps``. The cloud link is the preset's
    (:func:`~fv_sb3.env.network.base.cloud_link`).
    """

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg
        self.data: TraceData = read_trace(cfg.network_trace)
        self.offsets: np.ndarray = np.zeros(0, dtype=np.int64)
        """each drone's offset into the trace in the current episode, steps"""

    def sample(self, rng: np.random.Generator, n_drones: int, start: int, stop: int) -> NetworkTrace:
        d = self.data
        if start == 0 or len(self.offsets) != n_drones:
            self.offsets = rng.integers(0, d.n_steps, size=n_drones)
        rows = (self.offsets[None, :] + np.arange(start, stop)[:, None]) % d.n_steps
        cols = np.arange(n_drones) % d.n_drones
        bw, lat, loss = d.bandwidth[rows, cols], d.latency[rows, cols], d.loss[rows, cols]
        cloud_bw, cloud_lat = cloud_link(self.cfg, rng, stop - start)
        return NetworkTrace(bw, lat, loss, bw > self.cfg.connect_threshold_mbps, cloud_bw, cloud_lat)
