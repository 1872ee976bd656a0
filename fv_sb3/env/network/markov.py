"""A Gilbert-Elliott channel per drone (``network_model: markov``): good and bad regimes, bursts of loss."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fv_sb3.env.network.base import NetworkTrace, cloud_link, disconnect

if TYPE_CHECKING:
    from fv_sb3.env.config import EnvConfig


def stationary_bad_share(p_good_to_bad: float, p_bad_to_good: float) -> float:
    """Long-run share of steps in the bad regime: ``p_gb / (p_gb + p_bg)``."""
    return p_good_to_bad / (p_good_to_bad + p_bad_to_good)


class MarkovNetwork:
    """Each drone's link is a two-state Markov chain, good or bad, stepped once per step.

    A drone starts in the bad regime with the chain's stationary probability
    ``p_gb / (p_gb + p_bg)``; every later step a good link turns bad with probability
    ``markov_p_good_to_bad`` and a bad one recovers with ``markov_p_bad_to_good`` (mean bad burst
    ``1 / p_bg`` steps). In a regime the link draws, independently each step,

    - bandwidth ``max(0, N(mean, std))`` Mbit/s (``markov_{good,bad}_bw_{mean,std}_mbps``),
    - latency ``max(latency_min_ms, N(mean, std))`` ms (``markov_{good,bad}_latency_{mean,std}_ms``),
    - loss ``clip(N(mean, std), 0, 1)`` (``markov_{good,bad}_loss_{mean,std}``);

    it is connected when bandwidth > ``connect_threshold_mbps`` (the bad regime's low bandwidth
    makes the outages) and, while down, reports ``disconnected_latency_ms`` and ``disconnected_loss``
    as every model does. The cloud link is the preset's (:func:`~fv_sb3.env.network.base.cloud_link`).
    """

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg
        self._bad: np.ndarray | None = None  # each drone's regime at the last step drawn (True: bad)
        c = cfg
        self._mean = np.array([
            [c.markov_good_bw_mean_mbps, c.markov_bad_bw_mean_mbps],
            [c.markov_good_latency_mean_ms, c.markov_bad_latency_mean_ms],
            [c.markov_good_loss_mean, c.markov_bad_loss_mean],
        ])
        self._std = np.array([
            [c.markov_good_bw_std_mbps, c.markov_bad_bw_std_mbps],
            [c.markov_good_latency_std_ms, c.markov_bad_latency_std_ms],
            [c.markov_good_loss_std, c.markov_bad_loss_std],
        ])

    def regimes(self, rng: np.random.Generator, n_drones: int, start: int, steps: int) -> np.ndarray:
        """The regime of each drone at each of ``steps`` steps from ``start`` (True: bad), shape (steps, drones)."""
        c = self.cfg
        u = rng.random((steps, n_drones))
        bad = np.empty((steps, n_drones), dtype=bool)
        if start == 0 or self._bad is None:
            prev = u[0] < stationary_bad_share(c.markov_p_good_to_bad, c.markov_p_bad_to_good)
            bad[0] = prev
            first = 1
        else:
            prev, first = self._bad, 0
        p_gb, p_bg = c.markov_p_good_to_bad, c.markov_p_bad_to_good
        for k in range(first, steps):
            # a bad link stays bad unless it recovers; a good one turns bad with p_gb
            prev = bad[k] = np.where(prev, u[k] >= p_bg, u[k] < p_gb)
        self._bad = prev
        return bad

    def sample(self, rng: np.random.Generator, n_drones: int, start: int, stop: int) -> NetworkTrace:
        c = self.cfg
        steps = stop - start
        bad = self.regimes(rng, n_drones, start, steps).astype(np.intp)
        z = rng.standard_normal((3, steps, n_drones))
        mean = self._mean[:, bad]  # (3, steps, drones)
        std = self._std[:, bad]
        draw = mean + std * z
        bw = np.maximum(0.0, draw[0])
        lat = np.maximum(c.latency_min_ms, draw[1])
        loss = np.clip(draw[2], 0.0, 1.0)
        connected, lat, loss = disconnect(c, bw, lat, loss)
        cloud_bw, cloud_lat = cloud_link(c, rng, steps)
        return NetworkTrace(bw, lat, loss, connected, cloud_bw, cloud_lat)
