"""What every network model shares: the block of link states it returns, its interface, the cloud link."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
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
    """Interface of a network model.

    The env calls :meth:`sample` with consecutive blocks of steps, from ``start = 0`` at every reset,
    and always with its own generator; a model that carries state from block to block (a Markov
    regime, an offset into a trace) sets it up when ``start == 0``, from that generator, so that an
    episode is a pure function of the env's seed.
    """

    def sample(self, rng: np.random.Generator, n_drones: int, start: int, stop: int) -> NetworkTrace:
        """Draw the link states of steps ``start..stop-1`` (called with consecutive blocks from 0)."""
        ...


def cloud_link(cfg: EnvConfig, rng: np.random.Generator, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The shared ground-to-cloud link of ``steps`` steps: bandwidth ``N(mean, std)`` and latency
    ``N(mean, std)``, each clipped to its bounds (the same for every drone-link model)."""
    c = cfg
    cloud = rng.standard_normal((2, steps))
    bw = np.clip(c.cloud_bw_mean_mbps + c.cloud_bw_std_mbps * cloud[0], c.cloud_bw_min_mbps, c.cloud_bw_max_mbps)
    lat = np.clip(c.cloud_latency_mean_ms + c.cloud_latency_std_ms * cloud[1], c.cloud_latency_min_ms, c.cloud_latency_max_ms)
    return bw, lat


def disconnect(
    cfg: EnvConfig, bandwidth: np.ndarray, latency: np.ndarray, loss: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Connectivity (``bandwidth > connect_threshold_mbps``), and the latency and loss a link reports:
    its own while up, ``disconnected_latency_ms`` and ``disconnected_loss`` while down."""
    connected = bandwidth > cfg.connect_threshold_mbps
    latency = np.where(connected, latency, cfg.disconnected_latency_ms)
    loss = np.where(connected, loss, cfg.disconnected_loss)
    return connected, latency, loss
