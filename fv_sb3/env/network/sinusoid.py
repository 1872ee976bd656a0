"""The paper's noisy sinusoid (``network_model: sinusoid``), the model of every reference preset."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fv_sb3.env.network.base import NetworkTrace, cloud_link, disconnect

if TYPE_CHECKING:
    from fv_sb3.env.config import EnvConfig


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
        steps = stop - start
        noise = rng.standard_normal((2, steps, n_drones))
        bw = np.maximum(0.0, self._sinusoid(n_drones, start, stop) + c.noise_std_mbps * noise[0])
        peak = c.baseline_mbps + c.amplitude_mbps
        deficit = 1.0 - bw / peak if peak > 0 else np.ones_like(bw)
        lat = np.maximum(c.latency_min_ms, c.latency_base_ms + c.latency_span_ms * deficit + c.latency_noise_ms * noise[1])
        loss = c.loss_max * np.maximum(0.0, deficit)  # a burst above the peak gives no negative loss
        connected, lat, loss = disconnect(c, bw, lat, loss)
        cloud_bw, cloud_lat = cloud_link(c, rng, steps)
        return NetworkTrace(bw, lat, loss, connected, cloud_bw, cloud_lat)
