"""Network models: the drone-to-ground links and the ground-to-cloud link.

A model draws link states in blocks of steps, from the env's own generator, as a
:class:`NetworkTrace` for steps ``start..stop-1`` (the state at ``t = 0`` is the one the first
observation shows). The env asks for the blocks in order, so the episode is a pure function of the
seed; the env turns each block into Python lists once, so ``step`` only indexes lists. New models
(Markov regimes, recorded traces) implement the same :class:`NetworkModel` interface and register in
:data:`NETWORK_MODELS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fv_sb3.env.config import EnvConfig


@dataclass
class NetworkTrace:
    """Link states of a block of steps: arrays of shape (steps, drones), or (steps,) for the cloud link."""

    bandwidth: np.ndarray
    """drone-link bandwidth, Mbit/s"""
    latency: np.ndarray
    """drone-link latency, ms"""
    loss: np.ndarray
    """drone-link loss rate"""
    connected: np.ndarray
    """whether a drone's link is up (bool)"""
    cloud_bandwidth: np.ndarray
    """ground-to-cloud bandwidth, Mbit/s"""
    cloud_latency: np.ndarray
    """ground-to-cloud latency, ms"""


class NetworkModel(Protocol):
    """Interface of a network model."""

    def sample(self, rng: np.random.Generator, n_drones: int, start: int, stop: int) -> NetworkTrace:
        """Draw the link states of steps ``start..stop-1`` (called with consecutive blocks from 0)."""
        ...


class SinusoidNetwork:
    """The paper's noisy sinusoid (eq. 1, 5), as in the released simulator (``docs/simulator.md#network``).

    ``b_i(t) = max(0, baseline + amplitude sin(2 pi t / wavelength + phase_i) + N(0, noise_std))``,
    phases spread evenly over the drones; connected when ``b > threshold``; latency and loss fall
    linearly with bandwidth; a disconnected link reports a fixed latency and loss.
    """

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg
        self._sinusoids: dict[tuple[int, int, int], np.ndarray] = {}  # the noise-free part, per block

    def _sinusoid(self, n_drones: int, start: int, stop: int) -> np.ndarray:
        key = (n_drones, start, stop)
        if key not in self._sinusoids:
            c = self.cfg
            t = np.arange(start, stop, dtype=np.float64)[:, None]
            phase = 2.0 * np.pi * np.arange(n_drones) / n_drones
            self._sinusoids[key] = c.baseline_mbps + c.amplitude_mbps * np.sin(2.0 * np.pi * t / c.wavelength_steps + phase)
        return self._sinusoids[key]

    def sample(self, rng: np.random.Generator, n_drones: int, start: int, stop: int) -> NetworkTrace:
        c = self.cfg
        horizon = stop - start - 1
        noise = rng.standard_normal((2, horizon + 1, n_drones))
        bw = np.maximum(0.0, self._sinusoid(n_drones, start, stop) + c.noise_std_mbps * noise[0])
        peak = c.baseline_mbps + c.amplitude_mbps
        deficit = 1.0 - bw / peak if peak > 0 else np.ones_like(bw)
        connected = bw > c.connect_threshold_mbps
        lat = np.maximum(c.latency_min_ms, c.latency_base_ms + c.latency_span_ms * deficit + c.latency_noise_ms * noise[1])
        loss = c.loss_max * np.maximum(0.0, deficit)  # a burst above the peak gives no negative loss
        lat = np.where(connected, lat, c.disconnected_latency_ms)
        loss = np.where(connected, loss, c.disconnected_loss)
        cloud = rng.standard_normal((2, horizon + 1))
        cloud_bw = np.clip(c.cloud_bw_mean_mbps + c.cloud_bw_std_mbps * cloud[0], c.cloud_bw_min_mbps, c.cloud_bw_max_mbps)
        cloud_lat = np.clip(
            c.cloud_latency_mean_ms + c.cloud_latency_std_ms * cloud[1], c.cloud_latency_min_ms, c.cloud_latency_max_ms
        )
        return NetworkTrace(bw, lat, loss, connected, cloud_bw, cloud_lat)


NETWORK_MODELS: dict[str, type] = {"sinusoid": SinusoidNetwork}


def make_network(cfg: EnvConfig) -> NetworkModel:
    """The network model named by ``cfg.network_model``."""
    return NETWORK_MODELS[cfg.network_model](cfg)
