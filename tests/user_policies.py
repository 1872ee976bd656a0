"""Policies of a user's own, for the ``--policy package.module:Name`` tests (importable with tests/ on PYTHONPATH)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from fv_sb3.env.layout import CLOUD, EDGE, F_CONNECTED, F_QUEUE, LOCAL


class EdgeWhenConnected:
    """Offload to the edge while the link is up and the queue is not empty; otherwise compute onboard."""

    obs_layout = "local"
    name = "edge_when_connected"

    def reset(self, env: Any, seed: int | None = None) -> None:
        pass

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        return {a: EDGE if o[F_CONNECTED] > 0.5 and o[F_QUEUE] > 0 else LOCAL for a, o in observations.items()}


class AlwaysCloud:
    """No ``name`` attribute: tables call it by its qualified name."""

    obs_layout = "local"

    def reset(self, env: Any, seed: int | None = None) -> None:
        pass

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        return dict.fromkeys(observations, CLOUD)


def make_edge_first() -> EdgeWhenConnected:
    """A factory: called with no arguments, it builds the policy."""
    return EdgeWhenConnected()


class NoAct:
    """Not a policy: it has no act()."""

    obs_layout = "local"

    def reset(self, env: Any, seed: int | None = None) -> None:
        pass


class PixelLayout(AlwaysCloud):
    """Not a policy: an observation layout the env does not have."""

    obs_layout = "pixels"


class NeedsArguments(AlwaysCloud):
    """Not buildable with no arguments."""

    def __init__(self, weight: float) -> None:
        self.weight = weight


class Mmde(AlwaysCloud):
    """A name taken by a built-in heuristic."""

    name = "mmde"


NOT_CALLABLE = 3
