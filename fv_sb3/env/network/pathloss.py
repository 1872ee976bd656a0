"""Links that follow the drones' distance to the ground station (``network_model: pathloss``), and the
survey paths the drones fly (also used to draw any episode)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from fv_sb3.env.network.base import NetworkTrace, cloud_link, disconnect

if TYPE_CHECKING:
    from fv_sb3.env.config import EnvConfig

SPEED_OF_LIGHT_MPS = 299_792_458.0
"""m/s: radio propagation speed"""
REF_DISTANCE_M = 1.0
"""m: the reference distance of ``pathloss_ref_db``, and the closest a drone is counted"""


def survey_lanes(cfg: EnvConfig, n_drones: int) -> np.ndarray:
    """The waypoints of each drone's lawnmower path, shape (drones, points, 2), metres.

    The field (``field_width_m`` x ``field_length_m``, x across, y along) is cut into ``n_drones``
    strips of equal width; drone ``i`` covers strip ``i`` in ``K = ceil(width / survey_swath_m)``
    lanes along y, evenly spaced, flying up the first lane from y = 0, across, down the next, and so on.
    """
    w = cfg.field_width_m / n_drones
    k = max(1, math.ceil(w / cfg.survey_swath_m - 1e-9))
    length = cfg.field_length_m
    lane_x = (np.arange(k) + 0.5) * (w / k)
    pts = []
    for j, x in enumerate(lane_x):
        ys = (0.0, length) if j % 2 == 0 else (length, 0.0)
        pts += [(x, ys[0]), (x, ys[1])]
    base = np.array(pts)
    out = np.repeat(base[None], n_drones, axis=0)
    out[:, :, 0] += (np.arange(n_drones) * w)[:, None]
    return out


def survey_positions(cfg: EnvConfig, n_drones: int, steps: np.ndarray) -> np.ndarray:
    """Each drone's position (x, y) in metres at each step of ``steps``, shape (len(steps), drones, 2).

    A drone flies its lawnmower path (:func:`survey_lanes`) at ``drone_speed_mps`` (one step is one
    second), starting at the path's first point at step 0; at the end it flies the path back, and
    so on. The paths do not depend on the actions or on any random draw.
    """
    lanes = survey_lanes(cfg, n_drones)
    seg = np.linalg.norm(np.diff(lanes[0], axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    s = cfg.drone_speed_mps * np.asarray(steps, dtype=np.float64)
    if total > 0:
        s = np.mod(s, 2.0 * total)
        s = np.where(s > total, 2.0 * total - s, s)  # flying the path back
    else:
        s = np.zeros_like(s)
    x = np.interp(s, cum, lanes[0, :, 0])
    y = np.interp(s, cum, lanes[0, :, 1])
    out = np.empty((len(s), n_drones, 2))
    out[:, :, 0] = x[:, None] + (lanes[:, 0, 0] - lanes[0, 0, 0])[None, :]
    out[:, :, 1] = y[:, None]
    return out


def station_distance_m(cfg: EnvConfig, positions: np.ndarray) -> np.ndarray:
    """3-D distance from positions (..., 2) at ``drone_altitude_m`` to the ground station, at least 1 m."""
    gx, gy = cfg.ground_station_xy_m
    d = np.sqrt((positions[..., 0] - gx) ** 2 + (positions[..., 1] - gy) ** 2 + cfg.drone_altitude_m**2)
    return np.maximum(d, REF_DISTANCE_M)


def shannon_rate_mbps(cfg: EnvConfig, snr_db: np.ndarray) -> np.ndarray:
    """Shannon capacity over the channel: ``channel_bandwidth_mhz * log2(1 + SNR)``, Mbit/s."""
    return cfg.channel_bandwidth_mhz * np.log2(1.0 + 10.0 ** (snr_db / 10.0))


def loss_rate(cfg: EnvConfig, snr_db: np.ndarray) -> np.ndarray:
    """Logistic loss rate ``1 / (1 + exp((SNR_dB - mid) / width))``: 0.5 at ``pathloss_loss_mid_snr_db``."""
    return 0.5 * (1.0 - np.tanh((snr_db - cfg.pathloss_loss_mid_snr_db) / (2.0 * cfg.pathloss_loss_width_db)))


def range_m(cfg: EnvConfig) -> float:
    """Distance (no shadowing) beyond which the Shannon rate falls to ``connect_threshold_mbps``: the radio range, m."""
    snr_min = 2.0 ** (cfg.connect_threshold_mbps / cfg.channel_bandwidth_mhz) - 1.0
    pl_max = cfg.tx_power_dbm - cfg.noise_dbm - 10.0 * math.log10(snr_min) if snr_min > 0 else math.inf
    return REF_DISTANCE_M * 10.0 ** ((pl_max - cfg.pathloss_ref_db) / (10.0 * cfg.pathloss_exponent))


class PathLossNetwork:
    """Each drone's link follows its distance ``d`` to the ground station along its survey path.

    - path loss, dB: ``PL = pathloss_ref_db + 10 pathloss_exponent log10(d / 1 m) + X``, with ``X`` the
      log-normal shadowing: Gaussian in dB, std ``shadowing_std_db``, correlated along the flight as
      ``X_t = rho X_{t-1} + sqrt(1 - rho^2) N(0, std)``, ``rho = exp(-drone_speed_mps / shadowing_decorrelation_m)``
      (independent every step when the decorrelation distance is 0), drawn from its stationary law at step 0;
    - SNR, dB: ``tx_power_dbm - PL - noise_dbm``;
    - bandwidth: the Shannon capacity ``channel_bandwidth_mhz * log2(1 + 10^(SNR/10))`` Mbit/s; the link is
      connected while it exceeds ``connect_threshold_mbps``, so beyond :func:`range_m` (before shadowing)
      it is down;
    - latency: ``pathloss_latency_base_ms + 1000 d / c`` ms (propagation at the speed of light);
    - loss: ``1 / (1 + exp((SNR - pathloss_loss_mid_snr_db) / pathloss_loss_width_db))``;
    - while down: ``disconnected_latency_ms`` and ``disconnected_loss``, as every model.

    The cloud link is the preset's (:func:`~fv_sb3.env.network.base.cloud_link`).
    """

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg
        c = cfg
        self._rho = math.exp(-c.drone_speed_mps / c.shadowing_decorrelation_m) if c.shadowing_decorrelation_m > 0 else 0.0
        self._shadow: np.ndarray | None = None  # each drone's shadowing at the last step drawn, dB

    def sample(self, rng: np.random.Generator, n_drones: int, start: int, stop: int) -> NetworkTrace:
        c = self.cfg
        steps = stop - start
        d = station_distance_m(c, survey_positions(c, n_drones, np.arange(start, stop)))
        z = c.shadowing_std_db * rng.standard_normal((steps, n_drones))
        shadow = np.empty_like(z)
        rho, keep = self._rho, math.sqrt(1.0 - self._rho**2)
        prev = z[0] if start == 0 or self._shadow is None else rho * self._shadow + keep * z[0]
        shadow[0] = prev
        for k in range(1, steps):
            prev = shadow[k] = rho * prev + keep * z[k]
        self._shadow = prev
        pl = c.pathloss_ref_db + 10.0 * c.pathloss_exponent * np.log10(d / REF_DISTANCE_M) + shadow
        snr_db = c.tx_power_dbm - pl - c.noise_dbm
        bw = shannon_rate_mbps(c, snr_db)
        lat = c.pathloss_latency_base_ms + 1000.0 * d / SPEED_OF_LIGHT_MPS
        connected, lat, loss = disconnect(c, bw, lat, loss_rate(c, snr_db))
        cloud_bw, cloud_lat = cloud_link(c, rng, steps)
        return NetworkTrace(bw, lat, loss, connected, cloud_bw, cloud_lat)
