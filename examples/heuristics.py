"""A heuristic of your own for FieldVision-SB3 (docs/extend.md): a policy object the evaluation protocol runs.

    PYTHONPATH=. python experiments/evaluate.py --policy examples.heuristics:BatteryAware --episodes 5
    PYTHONPATH=. python experiments/ablation.py --quick --methods mmde,examples.heuristics:BatteryAware --out runs/extend

A policy has ``obs_layout`` (``"local"``: each drone's 16 features, ``fv_sb3.env.layout.LOCAL_FEATURES``),
``reset(env, seed=None)`` (called before every episode with its seed) and ``act(observations) -> {agent:
action}``; its row in Table III is its ``name``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from fv_sb3.env.layout import EDGE, F_BATTERY, F_CONNECTED, F_EDGE_BUSY, F_QUEUE, LOCAL


class BatteryAware:
    """Compute onboard while the battery is above a threshold; below it, offload to the edge when the link is
    up and the edge has a free slot, else stay onboard."""

    obs_layout = "local"
    name = "battery_aware"

    def __init__(self, threshold: float = 0.5) -> None:
        self.threshold = threshold

    def reset(self, env: Any, seed: int | None = None) -> None:
        pass  # stateless

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        actions = {}
        for agent, o in observations.items():
            offload = o[F_QUEUE] > 0 and o[F_BATTERY] < self.threshold and o[F_CONNECTED] > 0.5 and o[F_EDGE_BUSY] < 1.0
            actions[agent] = EDGE if offload else LOCAL
        return actions
