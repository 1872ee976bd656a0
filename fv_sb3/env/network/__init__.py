"""Network models: the drone-to-ground links and the ground-to-cloud link (``docs/simulator.md#network-models``).

A model draws link states in blocks of steps, from the env's own generator, as a
:class:`NetworkTrace` for steps ``start..stop-1`` (the state at ``t = 0`` is the one the first
observation shows). The env asks for the blocks in order, from 0 at every reset, so the episode is a
pure function of the seed; the env turns each block into Python lists once, so ``step`` only indexes
lists. The option ``network_model`` picks one of :data:`NETWORK_MODELS`:

- ``sinusoid`` (:class:`SinusoidNetwork`): the paper's noisy sinusoid, every reference preset's;
- ``markov`` (:class:`MarkovNetwork`): a Gilbert-Elliott channel per drone, good and bad regimes;
- ``trace`` (:class:`TraceNetwork`): replay of recorded link states from a CSV file;
- ``pathloss`` (:class:`PathLossNetwork`): log-distance path loss with shadowing along the survey path.

Every model shares the cloud link (:func:`~fv_sb3.env.network.base.cloud_link`). A new model
implements :class:`NetworkModel`, registers here and adds its name to the option's choices.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from fv_sb3.env.network.base import NetworkModel, NetworkTrace, cloud_link
from fv_sb3.env.network.markov import MarkovNetwork
from fv_sb3.env.network.pathloss import PathLossNetwork, survey_lanes, survey_positions
from fv_sb3.env.network.sinusoid import SinusoidNetwork
from fv_sb3.env.network.trace import TraceNetwork

if TYPE_CHECKING:
    from fv_sb3.env.config import EnvConfig

NETWORK_MODELS: dict[str, type] = {
    "sinusoid": SinusoidNetwork,
    "markov": MarkovNetwork,
    "trace": TraceNetwork,
    "pathloss": PathLossNetwork,
}
"""Network models by the name ``network_model`` selects."""


def make_network(cfg: EnvConfig) -> NetworkModel:
    """The network model named by ``cfg.network_model``."""
    return NETWORK_MODELS[cfg.network_model](cfg)


__all__ = [
    "NETWORK_MODELS", "MarkovNetwork", "NetworkModel", "NetworkTrace", "PathLossNetwork", "SinusoidNetwork",
    "TraceNetwork", "cloud_link", "make_network", "survey_lanes", "survey_positions",
]
