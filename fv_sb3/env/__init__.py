"""The FieldVision simulator: a PettingZoo ``ParallelEnv`` with typed, validated options.

>>> from fv_sb3.env import parallel_env
>>> env = parallel_env(scenario="network_aware", n_drones=8, edge_busy_prob=0.3)
"""

from fv_sb3.env.config import (
    ConfigError,
    EnvConfig,
    add_env_args,
    env_overrides_from_args,
    load_yaml,
)
from fv_sb3.env.fieldvision import (
    ACTIONS,
    GLOBAL_EXTRA_DIM,
    LOCAL_OBS_DIM,
    FieldVisionEnv,
    parallel_env,
)
from fv_sb3.env.network import NETWORK_MODELS, NetworkModel, NetworkTrace, SinusoidNetwork
from fv_sb3.env.presets import PAPER_REPAIRS, PRESETS, REFERENCE_PRESETS, list_presets, make_config

__all__ = [
    "ACTIONS", "GLOBAL_EXTRA_DIM", "LOCAL_OBS_DIM", "NETWORK_MODELS", "PAPER_REPAIRS", "PRESETS",
    "REFERENCE_PRESETS", "ConfigError", "EnvConfig", "FieldVisionEnv", "NetworkModel", "NetworkTrace",
    "SinusoidNetwork", "add_env_args", "env_overrides_from_args", "list_presets", "load_yaml",
    "make_config", "parallel_env",
]
