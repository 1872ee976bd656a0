"""Heuristic baselines (``docs/simulator.md#calibration``), behind one small policy interface.

Every policy evaluated by :func:`fv_sb3.evaluation.protocol.evaluate` (heuristics here, saved models through
``fv_sb3.deploy.model_policy.policy_from_model``) follows the same protocol:

- ``obs_layout``: the observation layout it needs from the env, ``"local"`` (16 features per drone)
  or ``"ctde"`` (``local(16) | one-hot(N) | global(16N+7)``).
- ``reset(env, seed=None) -> None``: called after every ``env.reset(seed=...)`` with the env (for
  ``env.config`` and ``env.possible_agents``) and that episode's seed; stateful heuristics clear
  their state here (MMDE its bandwidth history, round-robin its step counter) and ``random`` reseeds
  its generator, so evaluation is reproducible.
- ``act(observations) -> dict[str, int]``: one action per drone in ``observations``,
  0 local, 1 edge, 2 cloud.

Each heuristic acts per drone from that drone's own observation only, and reads only its first 16
entries (the local features, ``docs/simulator.md#observations``), so it works with either layout.
The feature indices and scales come from :mod:`fv_sb3.env.layout`.

Names (``HEURISTICS``, in table order): ``random``, ``onboard``, ``edge``, ``cloud``,
``round_robin``, ``latency_greedy``, ``mmde`` (balanced weights), ``mmde_bw``, ``mmde_urgent``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from fv_sb3.env.layout import (
    ACTIONS,
    BANDWIDTH_SCALE_MBPS,
    CLOUD,
    EDGE,
    F_BANDWIDTH,
    F_CLOUD_BUSY,
    F_CONNECTED,
    F_DEADLINE,
    F_EDGE_BUSY,
    F_LATENCY,
    F_LOSS,
    F_QUEUE,
    F_SPEED,
    LATENCY_SCALE_MS,
    LOCAL,
    LOCAL_OBS_DIM,
    SPEED_SCALE_MB,
)

__all__ = [
    "HEURISTICS", "ACTION_NAMES", "Policy", "HeuristicPolicy", "RandomPolicy", "ConstantPolicy",
    "RoundRobinPolicy", "LatencyGreedyPolicy", "MMDEPolicy", "MMDE_WEIGHTS", "make_policy",
    "BANDWIDTH_SCALE", "N_LOCAL_FEATURES", "SPEED_SCALE",
]

ACTION_NAMES = ACTIONS
"""Action names by index (:data:`fv_sb3.env.layout.ACTIONS`)."""
N_LOCAL_FEATURES = LOCAL_OBS_DIM
"""The local features a heuristic reads: the first entries of either layout."""
SPEED_SCALE = SPEED_SCALE_MB
"""MB per step: the speed feature times this is the drone's compute speed."""
BANDWIDTH_SCALE = BANDWIDTH_SCALE_MBPS
"""Mbit/s: the bandwidth feature times this is the link's bandwidth."""

# Fallback node parameters (the paper's Table I) when an env config does not carry them.
DEFAULT_CHUNK_SIZE_MB = 14.0
DEFAULT_EDGE_SPEED_MB = 40.0  # MB per step
DEFAULT_CLOUD_SPEED_MB = 100.0  # MB per step
DEFAULT_CLOUD_LATENCY_MS = 90.0  # mean ground-to-cloud latency


@runtime_checkable
class Policy(Protocol):
    """What :func:`fv_sb3.evaluation.protocol.evaluate` needs from a policy."""

    obs_layout: str

    def reset(self, env: Any, seed: int | None = None) -> None:
        """Prepare for a new episode of ``env`` (already reset with ``seed``)."""

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        """Return one action (0 local, 1 edge, 2 cloud) per agent of ``observations``."""


class HeuristicPolicy:
    """Base class: a per-drone rule applied to each drone's own local features.

    Subclasses implement :meth:`act_one` (one drone, its 16 local features as a tuple of floats,
    its index in ``env.possible_agents``) and, when stateful, :meth:`reset`.

    :param name: the heuristic's name in tables.
    """

    obs_layout = "local"

    def __init__(self, name: str) -> None:
        self.name = name
        self._agent_index: dict[str, int] = {}

    def reset(self, env: Any, seed: int | None = None) -> None:
        agents = getattr(env, "possible_agents", None) or []
        self._agent_index = {agent: i for i, agent in enumerate(agents)}

    def _index(self, agent: str) -> int:
        index = self._agent_index.get(agent)
        if index is None:  # act() before reset(): number agents in order of appearance
            index = self._agent_index[agent] = len(self._agent_index)
        return index

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        return {
            agent: self.act_one(agent, self._index(agent), _local(obs))
            for agent, obs in observations.items()
        }

    def act_one(self, agent: str, index: int, f: tuple[float, ...]) -> int:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def _local(obs: np.ndarray) -> tuple[float, ...]:
    """The first 16 entries of an observation as Python floats (cheap scalar arithmetic)."""
    return tuple(np.asarray(obs, dtype=np.float64)[:N_LOCAL_FEATURES].tolist())


class ConstantPolicy(HeuristicPolicy):
    """Onboard-only, edge-only, cloud-only: always the same action.

    :param action: 0 local, 1 edge, 2 cloud.
    """

    def __init__(self, name: str, action: int) -> None:
        super().__init__(name)
        self.action = int(action)

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        return dict.fromkeys(observations, self.action)

    def act_one(self, agent: str, index: int, f: tuple[float, ...]) -> int:
        return self.action


class RandomPolicy(HeuristicPolicy):
    """Uniform over {local, edge, cloud}, per drone per step, empty queue or not.

    Its generator is reseeded at every ``reset(env, seed)`` with the episode seed, so an episode's
    actions depend only on its seed; without a seed it keeps drawing from the generator made from
    the constructor's ``seed``.

    :param seed: seed of the generator used until ``reset`` passes an episode seed.
    """

    def __init__(self, name: str = "random", seed: int | None = None) -> None:
        super().__init__(name)
        self.rng = np.random.default_rng(seed)

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        # One draw per drone in the order given: drone k's action is the k-th draw.
        draws = self.rng.integers(0, 3, size=len(observations)).tolist()
        return dict(zip(observations, draws, strict=True))

    def act_one(self, agent: str, index: int, f: tuple[float, ...]) -> int:
        return int(self.rng.integers(0, 3))


class RoundRobinPolicy(HeuristicPolicy):
    """Each drone cycles local, edge, cloud, advancing every env step (empty queue or not).

    Drone ``k`` (its index in ``env.possible_agents``) starts at ``k % 3``: 0, 1, 2, 0 for four drones.
    """

    def __init__(self, name: str = "round_robin") -> None:
        super().__init__(name)
        self.step = 0

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.step = 0

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        step = self.step
        self.step += 1
        return {agent: (self._index(agent) + step) % 3 for agent in observations}

    def act_one(self, agent: str, index: int, f: tuple[float, ...]) -> int:
        return (index + self.step) % 3


class LatencyGreedyPolicy(HeuristicPolicy):
    """Pick the option with the smallest estimated finish time, in seconds (``docs/simulator.md#calibration``).

    From the drone's own observation and the scenario's chunk size ``S``:

    - local: ``S / speed``;
    - edge: ``S / (bandwidth / 8) + latency_ms / 1000 + S / edge_speed``;
    - cloud: ``S / (bandwidth / 8) + latency_ms / 1000 + cloud_latency_mean_ms / 1000 + S / cloud_speed``;

    offloading is infinite when disconnected (or at zero bandwidth). Ties go to the first option.
    ``reset`` reads ``chunk_size_mb``, ``edge_speed_mb``, ``cloud_speed_mb`` and
    ``cloud_latency_mean_ms`` from ``env.config`` (Table I values when absent); with drawn chunk
    sizes (``task_model="paper"``) ``S`` is the mean size.
    """

    def __init__(self, name: str = "latency_greedy") -> None:
        super().__init__(name)
        self.chunk_size_mb = DEFAULT_CHUNK_SIZE_MB
        self.edge_speed_mb = DEFAULT_EDGE_SPEED_MB
        self.cloud_speed_mb = DEFAULT_CLOUD_SPEED_MB
        self.cloud_latency_s = DEFAULT_CLOUD_LATENCY_MS / 1000.0

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        config = getattr(env, "config", None)
        self.chunk_size_mb = scenario_chunk_size_mb(config)
        self.edge_speed_mb = float(getattr(config, "edge_speed_mb", DEFAULT_EDGE_SPEED_MB))
        self.cloud_speed_mb = float(getattr(config, "cloud_speed_mb", DEFAULT_CLOUD_SPEED_MB))
        self.cloud_latency_s = (
            float(getattr(config, "cloud_latency_mean_ms", DEFAULT_CLOUD_LATENCY_MS)) / 1000.0
        )

    def estimates(self, f: tuple[float, ...]) -> tuple[float, float, float]:
        """Estimated finish times (s) of local, edge and cloud for one drone's features."""
        size = self.chunk_size_mb
        speed = f[F_SPEED] * SPEED_SCALE
        local = size / speed if speed > 0 else math.inf
        bandwidth_mb_s = f[F_BANDWIDTH] * BANDWIDTH_SCALE / 8.0
        if f[F_CONNECTED] < 0.5 or bandwidth_mb_s <= 0:
            return local, math.inf, math.inf
        upload = size / bandwidth_mb_s + f[F_LATENCY] * LATENCY_SCALE_MS / 1000.0
        edge = upload + size / self.edge_speed_mb
        cloud = upload + self.cloud_latency_s + size / self.cloud_speed_mb
        return local, edge, cloud

    def act_one(self, agent: str, index: int, f: tuple[float, ...]) -> int:
        return _argmax_first([-t for t in self.estimates(f)])


# MMDE weights (wu, wb, ws, wd, wc): urgency, bandwidth, stability, device, congestion.
MMDE_WEIGHTS: dict[str, tuple[float, float, float, float, float]] = {
    "balanced": (0.30, 0.25, 0.20, 0.15, 0.10),
    "bandwidth": (0.20, 0.35, 0.25, 0.10, 0.10),
    "urgent": (0.40, 0.15, 0.15, 0.20, 0.10),
}
MMDE_HISTORY = 10  # bandwidth readings kept per drone
MMDE_MIN_HISTORY = 3  # fewer readings than this: stability 0.5


class MMDEPolicy(HeuristicPolicy):
    """Multi-metric decision engine (``docs/simulator.md#calibration``), per drone, from its own observation.

    With ``s`` = speed feature, ``u`` = 1 - deadline ratio (1 with an empty queue),
    ``q`` = bandwidth feature * connected * (1 - loss), ``st`` = 1 - min(1, 5 * std) of the drone's
    last 10 bandwidth features (population std; 0.5 until it has 3 readings; the current reading is
    appended every step, empty queue or not; the history starts empty each episode), ``g``/``c`` the
    edge/cloud busy ratios::

        local = wd*s + wu*u*s + wb*(1 - q)*0.5 + wc*(g + c)*0.3
        edge  = wb*q + ws*st + wu*u*0.5 + wd*(1 - s) + wc*(1 - g)
        cloud = wb*max(0, q - 0.5)*2 + ws*st*0.8 + wc*(1 - c) + wu*(1 - u)*0.3

    The highest score wins (first on ties); local whenever disconnected.

    :param weights: ``(wu, wb, ws, wd, wc)`` or the name of a set in ``MMDE_WEIGHTS``.
    """

    def __init__(self, name: str = "mmde", weights: str | tuple[float, ...] = "balanced") -> None:
        super().__init__(name)
        if isinstance(weights, str):
            if weights not in MMDE_WEIGHTS:
                raise ValueError(
                    f"MMDE weights {weights!r} unknown; choose one of {sorted(MMDE_WEIGHTS)} "
                    "or pass (wu, wb, ws, wd, wc)"
                )
            weights = MMDE_WEIGHTS[weights]
        if len(weights) != 5:
            raise ValueError(f"MMDE needs 5 weights (wu, wb, ws, wd, wc), got {weights!r}")
        self.weights = tuple(float(w) for w in weights)
        self.history: dict[str, deque[float]] = {}

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.history = {}

    def stability(self, agent: str, bandwidth_feature: float) -> float:
        """Append the reading to the drone's history and return its stability."""
        history = self.history.get(agent)
        if history is None:
            history = self.history[agent] = deque(maxlen=MMDE_HISTORY)
        history.append(bandwidth_feature)
        n = len(history)
        if n < MMDE_MIN_HISTORY:
            return 0.5
        mean = sum(history) / n
        std = math.sqrt(sum((x - mean) ** 2 for x in history) / n)  # ddof 0
        return 1.0 - min(1.0, 5.0 * std)

    def scores(self, agent: str, f: tuple[float, ...]) -> tuple[float, float, float]:
        """Scores of local, edge and cloud (updates the bandwidth history: call once per step)."""
        wu, wb, ws, wd, wc = self.weights
        st = self.stability(agent, f[F_BANDWIDTH])
        s = f[F_SPEED]
        u = 1.0 - f[F_DEADLINE] if f[F_QUEUE] > 0 else 1.0
        q = f[F_BANDWIDTH] * f[F_CONNECTED] * (1.0 - f[F_LOSS])
        g = f[F_EDGE_BUSY]
        c = f[F_CLOUD_BUSY]
        local = wd * s + wu * u * s + wb * (1.0 - q) * 0.5 + wc * (g + c) * 0.3
        edge = wb * q + ws * st + wu * u * 0.5 + wd * (1.0 - s) + wc * (1.0 - g)
        cloud = wb * max(0.0, q - 0.5) * 2.0 + ws * st * 0.8 + wc * (1.0 - c) + wu * (1.0 - u) * 0.3
        return local, edge, cloud

    def act_one(self, agent: str, index: int, f: tuple[float, ...]) -> int:
        scores = self.scores(agent, f)
        if f[F_CONNECTED] < 0.5:
            return LOCAL
        return _argmax_first(scores)


def scenario_chunk_size_mb(config: Any) -> float:
    """The scenario's chunk size: ``chunk_size_mb`` (reference ``mosaic`` tasks), or the mean of
    ``chunk_size_min_mb`` and ``chunk_size_max_mb`` when chunk sizes are drawn (``task_model="paper"``)."""
    if getattr(config, "task_model", None) == "paper":
        low = getattr(config, "chunk_size_min_mb", None)
        high = getattr(config, "chunk_size_max_mb", None)
        if low is not None and high is not None:
            return 0.5 * (float(low) + float(high))
    return float(getattr(config, "chunk_size_mb", DEFAULT_CHUNK_SIZE_MB))


def _argmax_first(values: tuple[float, ...] | list[float]) -> int:
    """Index of the largest value, the first one on ties."""
    best = 0
    for i in range(1, len(values)):
        if values[i] > values[best]:
            best = i
    return best


def _factories() -> dict[str, Any]:
    return {
        "random": lambda seed: RandomPolicy("random", seed=seed),
        "onboard": lambda seed: ConstantPolicy("onboard", LOCAL),
        "edge": lambda seed: ConstantPolicy("edge", EDGE),
        "cloud": lambda seed: ConstantPolicy("cloud", CLOUD),
        "round_robin": lambda seed: RoundRobinPolicy("round_robin"),
        "latency_greedy": lambda seed: LatencyGreedyPolicy("latency_greedy"),
        "mmde": lambda seed: MMDEPolicy("mmde", "balanced"),
        "mmde_bw": lambda seed: MMDEPolicy("mmde_bw", "bandwidth"),
        "mmde_urgent": lambda seed: MMDEPolicy("mmde_urgent", "urgent"),
    }


HEURISTICS: tuple[str, ...] = tuple(_factories())
"""Names of the heuristics, in table order."""


def make_policy(name: str, seed: int | None = None) -> HeuristicPolicy:
    """Build the heuristic called ``name`` (one of ``HEURISTICS``).

    :param name: heuristic name.
    :param seed: seed of the random policy's generator before the first ``reset`` (others ignore it).
    """
    factories = _factories()
    if name not in factories:
        raise ValueError(f"unknown heuristic {name!r}; choose one of: {', '.join(HEURISTICS)}")
    return factories[name](seed)
