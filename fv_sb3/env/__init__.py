"""The FieldVision simulator: a PettingZoo ``ParallelEnv`` with typed, validated options.

>>> from fv_sb3.env import parallel_env
>>> env = parallel_env(scenario="network_aware", n_drones=8, edge_busy_prob=0.3)

The model is described in ``docs/simulator.md``; the observation layout, action names and seed
bases in :mod:`fv_sb3.env.layout`. The bottom room of the house: it may import the root modules
(:mod:`fv_sb3.inputs`, :mod:`fv_sb3.io`) and no other room, so the env runs with numpy, Gymnasium and
PettingZoo alone.
"""

from fv_sb3.env.config import (
    ConfigError,
    EnvConfig,
    add_env_args,
    env_overrides_from_args,
    load_yaml,
)
from fv_sb3.env.fieldvision import FieldVisionEnv, UnknownAgentError, parallel_env
from fv_sb3.env.layout import ACTIONS, GLOBAL_EXTRA_DIM, LOCAL_OBS_DIM, OBS_LAYOUTS
from fv_sb3.env.mixture import MixtureEnv
from fv_sb3.env.network import (
    NETWORK_MODELS,
    MarkovNetwork,
    NetworkModel,
    NetworkTrace,
    PathLossNetwork,
    SinusoidNetwork,
    TraceNetwork,
)
from fv_sb3.env.presets import (
    EXAMPLE_TRACE,
    NETWORK_PRESETS,
    PAPER_REPAIRS,
    PRESETS,
    REFERENCE_PRESETS,
    list_presets,
    make_config,
    mixture_members,
    study_name,
)

__all__ = [
    "ACTIONS", "EXAMPLE_TRACE", "GLOBAL_EXTRA_DIM", "LOCAL_OBS_DIM", "NETWORK_MODELS", "NETWORK_PRESETS", "OBS_LAYOUTS",
    "PAPER_REPAIRS", "PRESETS", "REFERENCE_PRESETS", "ConfigError", "EnvConfig", "FieldVisionEnv", "MarkovNetwork",
    "MixtureEnv",
    "NetworkModel", "NetworkTrace", "PathLossNetwork", "SinusoidNetwork", "TraceNetwork", "UnknownAgentError",
    "add_env_args", "env_overrides_from_args", "list_presets", "load_yaml", "make_config", "mixture_members",
    "parallel_env", "study_name",
]
