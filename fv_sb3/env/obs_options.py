"""Observation options (``docs/simulator.md#observation-options``): features a policy may see beyond the 16 local ones.

Each option of :data:`OBS_OPTIONS` is an :class:`~fv_sb3.env.EnvConfig` switch, off by default, that appends its
features to every drone's local features, in the order of :data:`OBS_OPTIONS`: on the ``local`` layout after the 16,
on the ``ctde`` layout after the 16 of the drone's local part and of each drone in the global state
(:func:`fv_sb3.env.layout.obs_slices` with ``n_extra`` = :func:`extra_dim`), so the built-in learners' actors and
critics read them. They read the env's own state, so they change what a policy sees, never the
dynamics: an episode's steps, rewards and KPIs are the same with or without them.

- ``obs_head_chunk``: the head chunk's size / 20 MB, its expected onboard compute time (size / the drone's
  speed) and its expected upload time to the edge at the current link (size / the link's MB per step),
  both in steps / 10, capped at 10 (an empty queue gives 0, 0, 0; a link down gives the cap);
- ``obs_steps_left``: the steps left in the episode / ``max_steps``;
- ``obs_battery_chunks``: the chunks of the scenario's mean size the drone's battery can still compute
  above ``battery_min``, / 10, capped at 10;
- ``obs_context``: the scenario the episode plays, one-hot over the ten reference presets in the order of
  :data:`~fv_sb3.env.presets.REFERENCE_PRESETS` (:func:`context_index`); all zeros for any other scenario. Under a
  mixture each member env carries its own preset's, so every episode names the member drawn for it.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache
from typing import Any

import numpy as np

from fv_sb3.env.config import EnvConfig, build_config
from fv_sb3.env.presets import PRESETS, REFERENCE_PRESETS, make_config

__all__ = ["CONTEXT_KEYS", "OBS_OPTIONS", "context_index", "extra_dim", "extra_features", "extra_names", "mean_chunk_mb"]

OBS_OPTIONS: dict[str, tuple[str, ...]] = {
    "obs_head_chunk": ("head_size", "head_compute_steps", "head_upload_steps"),
    "obs_steps_left": ("steps_left",),
    "obs_battery_chunks": ("battery_chunks",),
    "obs_context": tuple(f"preset_{name}" for name in REFERENCE_PRESETS),
}
"""Option -> the names of the features it appends, in order."""
_CAP = 10.0
_SIZE_SCALE_MB = 20.0
_STEPS_SCALE = 10.0


def mean_chunk_mb(cfg: EnvConfig) -> float:
    """The scenario's mean chunk size: ``chunk_size_mb``, or the middle of the drawn sizes (``task_model="paper"``)."""
    if cfg.task_model == "paper":
        return 0.5 * (cfg.chunk_size_min_mb + cfg.chunk_size_max_mb)
    return cfg.chunk_size_mb


CONTEXT_KEYS: tuple[str, ...] = tuple(sorted({k for values in PRESETS.values() for k in values}))
"""The options a preset sets (any preset of :data:`~fv_sb3.env.presets.PRESETS`): a config plays reference preset P
when it has P's value of each of them (:func:`context_index`)."""


@lru_cache(maxsize=1)
def _reference_values() -> tuple[tuple[Any, ...], ...]:
    return tuple(tuple(getattr(make_config(name), k) for k in CONTEXT_KEYS) for name in REFERENCE_PRESETS)


@lru_cache(maxsize=256)
def context_index(cfg: EnvConfig) -> int | None:
    """The position in :data:`~fv_sb3.env.presets.REFERENCE_PRESETS` of the reference preset ``cfg`` plays: the one
    whose value of every option of :data:`CONTEXT_KEYS` it has (other options, such as the fleet, the reward or the
    observation options, may differ); None for any other scenario (a ``paper_*`` or network-model preset, or a
    preset with one of those options overridden)."""
    values = tuple(getattr(cfg, k) for k in CONTEXT_KEYS)
    refs = _reference_values()
    return refs.index(values) if values in refs else None


def extra_dim(cfg: EnvConfig) -> int:
    """How many features the options switched on in ``cfg`` append."""
    return sum(len(names) for opt, names in OBS_OPTIONS.items() if getattr(cfg, opt))


def extra_names(options: EnvConfig | Mapping[str, Any]) -> tuple[str, ...]:
    """The names of the features appended by the options switched on in ``options``: a config, or env overrides
    (values as the command line gives them, e.g. ``"true"``)."""
    if isinstance(options, Mapping):
        options = build_config(EnvConfig(), {k: options[k] for k in OBS_OPTIONS if k in options})
    return tuple(name for opt, names in OBS_OPTIONS.items() if getattr(options, opt) for name in names)


def extra_features(env: Any) -> np.ndarray:
    """The appended features of every drone after the step just played, shape (drones, :func:`extra_dim`)."""
    cfg = env.config
    rows: list[list[float]] = [[] for _ in range(env.n_drones)]
    if cfg.obs_head_chunk:
        for row, q, node, li, up in zip(rows, env._queues, env._drones, env._links, env._conn):
            if not q:
                row += (0.0, 0.0, 0.0)
                continue
            size = q[0].size
            rate = li[4]
            upload = size / rate / _STEPS_SCALE if up and rate > 0 else _CAP
            row += (size / _SIZE_SCALE_MB, min(_CAP, size / node.speed / _STEPS_SCALE), min(_CAP, upload))
    if cfg.obs_steps_left:
        left = max(0, cfg.max_steps - env.t) / cfg.max_steps
        for row in rows:
            row.append(left)
    if cfg.obs_battery_chunks:
        mean = mean_chunk_mb(cfg)
        for row, node, b in zip(rows, env._drones, env._battery):
            per_chunk = node.drain * mean
            spare = max(0.0, b - cfg.battery_min)
            row.append(min(_CAP, spare / per_chunk / _STEPS_SCALE) if per_chunk > 0 else _CAP)
    if cfg.obs_context:
        onehot = [0.0] * len(REFERENCE_PRESETS)
        k = context_index(cfg)
        if k is not None:
            onehot[k] = 1.0
        for row in rows:
            row += onehot
    return np.array(rows, dtype=np.float32)
