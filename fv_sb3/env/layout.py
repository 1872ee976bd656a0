"""The observation layout, the action names and the episode seed bases: written once, read everywhere.

A drone's **local observation** has :data:`LOCAL_OBS_DIM` features, in the order of
:data:`LOCAL_FEATURES`; the link features are normalised by :data:`BANDWIDTH_SCALE_MBPS` and
:data:`LATENCY_SCALE_MS`, the compute speed by :data:`SPEED_SCALE_MB`. The **global state** is the N
local observations followed by :data:`GLOBAL_FEATURES`. The **CTDE layout** that learners see per
drone is ``local (16) | agent one-hot (N) | global state (16 N + 7)`` (:func:`obs_slices`). The observation
options (:mod:`fv_sb3.env.obs_options`) append ``K`` features to each drone's local part, in both layouts and
in the global state: ``local (16 + K) | agent one-hot (N) | global state ((16 + K) N + 7)``.

Episode seeds keep training and evaluation apart: training episodes use seeds at or above
:data:`TRAIN_SEED_START` (:func:`train_episode_seed`); held-out evaluation of learned methods uses
``EVAL_SEED_BASE + i``, the heuristics' reference protocol ``HEURISTIC_SEED_BASE + i``, the tuning
objective ``TUNING_SEED_BASE + i``. The features are described in ``docs/simulator.md#observations``.
"""

from __future__ import annotations

# ---- actions -------------------------------------------------------------------------------------

LOCAL, EDGE, CLOUD = 0, 1, 2
ACTIONS = ("local", "edge", "cloud")
"""Action names, by index."""
N_ACTIONS = len(ACTIONS)

# ---- observation layouts ---------------------------------------------------------------------------

OBS_LAYOUTS = ("local", "ctde")
"""``local``: a drone's 16 local features; ``ctde``: ``local | agent one-hot | global state``."""

# ---- the local observation -------------------------------------------------------------------------

LOCAL_FEATURES = (
    "queue_length",  # chunks queued / 10
    "head_deadline_ratio",  # head chunk's remaining deadline / its initial deadline (0 if none)
    "head_priority",  # head chunk's priority (0 if none)
    "pending_stream",  # chunks still to be streamed / 10
    "battery",  # 0..1
    "load",  # onboard load / max load
    "busy_slots",  # busy compute slots / slots
    "available",  # 1.0
    "speed",  # MB per step / 20
    "drain",  # battery drain per MB x 100
    "bandwidth",  # drone-to-ground Mbit/s / 15
    "latency",  # link latency ms / 200
    "connected",  # 1.0 when the link is up
    "loss",  # loss rate
    "edge_busy",  # edge busy slots / slots
    "cloud_busy",  # cloud busy slots / slots
)
"""Names of the local features, by index."""
LOCAL_OBS_DIM = len(LOCAL_FEATURES)

(F_QUEUE, F_DEADLINE, F_PRIORITY, F_PENDING, F_BATTERY, F_LOAD, F_BUSY, F_AVAILABLE, F_SPEED, F_DRAIN,
 F_BANDWIDTH, F_LATENCY, F_CONNECTED, F_LOSS, F_EDGE_BUSY, F_CLOUD_BUSY) = range(LOCAL_OBS_DIM)

QUEUE_SCALE = 10.0
"""chunks: queue length and pending stream are divided by this"""
SPEED_SCALE_MB = 20.0
"""MB per step: the speed feature is speed / this"""
DRAIN_SCALE = 100.0
"""the drain feature is drain per MB x this"""
BANDWIDTH_SCALE_MBPS = 15.0
"""Mbit/s: the bandwidth feature is bandwidth / this"""
LATENCY_SCALE_MS = 200.0
"""ms: the latency feature is latency / this"""
UPLOADS_SCALE = 10.0
"""in-flight uploads in the global state are divided by this"""

# ---- the global state --------------------------------------------------------------------------------

GLOBAL_FEATURES = (
    "time",  # t / max_steps
    "edge_load",  # edge load / max
    "edge_busy",  # edge busy slots / slots
    "cloud_load",  # cloud load / max
    "cloud_busy",  # cloud busy slots / slots
    "uploads_edge",  # in-flight uploads to the edge / 10
    "uploads_cloud",  # in-flight uploads to the cloud / 10
)
"""Names of the features the global state appends to the N local observations."""
GLOBAL_EXTRA_DIM = len(GLOBAL_FEATURES)


def state_dim(n_agents: int, n_extra: int = 0) -> int:
    """Size of the global state of ``n_agents`` drones: ``(16 + K) N + 7``, ``K = n_extra`` the features the
    observation options append to each drone's local part (:mod:`fv_sb3.env.obs_options`; 0 by default)."""
    return (LOCAL_OBS_DIM + n_extra) * n_agents + GLOBAL_EXTRA_DIM


def ctde_obs_dim(n_agents: int, n_extra: int = 0) -> int:
    """Size of one drone's CTDE observation: ``(16 + K) + N + (16 + K) N + 7`` (``17 N + 23`` without options)."""
    return LOCAL_OBS_DIM + n_extra + n_agents + state_dim(n_agents, n_extra)


def n_agents_from_obs_dim(obs_dim: int, n_extra: int = 0) -> int:
    """Number of drones N of a CTDE observation of size ``obs_dim`` (``(17 + K) N + 23 + K``, ``K = n_extra``)."""
    local = LOCAL_OBS_DIM + n_extra
    n, rest = divmod(obs_dim - local - GLOBAL_EXTRA_DIM, local + 1)
    if n < 1 or rest != 0:
        raise ValueError(
            f"observation size {obs_dim} is not a CTDE layout {local} + N + ({local}N + 7) for any N >= 1 "
            f"({n_extra} option features per drone); build the env with obs_layout='ctde' "
            "(fv_sb3.marl.vec_env.make_vec_env does) and give the policy obs_extra = the option features per drone"
        )
    return n


def obs_slices(n_agents: int, n_extra: int = 0) -> dict[str, slice]:
    """Slices of the CTDE observation: ``local`` (the 16 features and the ``n_extra`` option features), ``onehot``,
    ``global``."""
    a = LOCAL_OBS_DIM + n_extra
    b = a + n_agents
    return {"local": slice(0, a), "onehot": slice(a, b), "global": slice(b, b + state_dim(n_agents, n_extra))}


def ctde_feature_names(n_agents: int, agents: tuple[str, ...] | None = None, extra: tuple[str, ...] = ()) -> list[str]:
    """Names of every entry of the CTDE observation of ``n_agents`` drones (for exports and plots); ``extra``: the
    names of the option features of each drone's local part (:func:`fv_sb3.env.obs_options.extra_names`)."""
    agents = agents or tuple(f"drone_{i}" for i in range(n_agents))
    onehot = [f"is_{a}" for a in agents]
    local = (*LOCAL_FEATURES, *extra)
    state = [f"{a}.{f}" for a in agents for f in local] + [f"global.{f}" for f in GLOBAL_FEATURES]
    return [*local, *onehot, *state]


# ---- episode seeds --------------------------------------------------------------------------------

TRAIN_SEED_START = 1_000_000_000
"""Training episodes use env seeds at or above this; every evaluation seed lies below it."""
_COPY_STRIDE = 1_000_000
EVAL_SEED_BASE = 10_000
"""Held-out evaluation episode i of a learned method runs on env seed 10_000 + i."""
HEURISTIC_SEED_BASE = 42
"""Episode i of the heuristics' reference protocol runs on env seed 42 + i."""
TUNING_SEED_BASE = 20_000
"""The tuning objective's episode i runs on env seed 20_000 + i (disjoint from the held-out seeds)."""


def train_episode_seed(run_seed: int, copy: int, episode: int) -> int:
    """Env seed of training episode ``episode`` of env copy ``copy`` in a run seeded ``run_seed``:
    ``1e9 (run_seed + 1) + 1e6 copy + episode``, so runs, copies and episodes never share a seed and
    never meet an evaluation seed."""
    if run_seed < 0:
        raise ValueError(f"seed={run_seed} must be >= 0")
    if not 0 <= copy < TRAIN_SEED_START // _COPY_STRIDE:
        raise ValueError(f"env copy {copy} out of range: n_envs must be <= {TRAIN_SEED_START // _COPY_STRIDE}")
    if not 0 <= episode < _COPY_STRIDE:
        raise ValueError(f"episode {episode} of env copy {copy}: more than {_COPY_STRIDE} episodes per copy")
    return TRAIN_SEED_START * (run_seed + 1) + _COPY_STRIDE * copy + episode


__all__ = [
    "ACTIONS", "CLOUD", "EDGE", "EVAL_SEED_BASE", "N_ACTIONS", "OBS_LAYOUTS", "GLOBAL_EXTRA_DIM", "GLOBAL_FEATURES", "HEURISTIC_SEED_BASE",
    "LOCAL", "LOCAL_FEATURES", "LOCAL_OBS_DIM", "TRAIN_SEED_START", "TUNING_SEED_BASE", "ctde_feature_names",
    "ctde_obs_dim", "n_agents_from_obs_dim", "obs_slices", "state_dim", "train_episode_seed",
    "BANDWIDTH_SCALE_MBPS", "LATENCY_SCALE_MS", "SPEED_SCALE_MB", "QUEUE_SCALE", "DRAIN_SCALE", "UPLOADS_SCALE",
    "F_QUEUE", "F_DEADLINE", "F_PRIORITY", "F_PENDING", "F_BATTERY", "F_LOAD", "F_BUSY", "F_AVAILABLE", "F_SPEED",
    "F_DRAIN", "F_BANDWIDTH", "F_LATENCY", "F_CONNECTED", "F_LOSS", "F_EDGE_BUSY", "F_CLOUD_BUSY",
]
