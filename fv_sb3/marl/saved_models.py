"""Saved models of FieldVision training: which classes each method uses, loading, and what a model knows.

:data:`METHOD_CLASSES` maps each method to its algorithm class, its policy class and the policy's CTDE
mode (:data:`FAST_CLASSES`: the fast path's algorithm classes); :func:`load_model` loads any model saved by
:func:`fv_sb3.training.session.train` (checking the file
first: a bad file raises :class:`ModelFileError` naming the file and what is wrong).

A model saved by training carries its env settings as attributes (saved in the zip's ``data``):
``fv_method`` (a built-in's name, or a method of the user's own ``package.module:factory``, whose model also
records its algorithm class ``fv_algorithm``: :mod:`fv_sb3.marl.method_spec`), ``fv_scenario``,
``fv_env_overrides`` (the env options it was trained with), ``fv_n_drones`` and ``fv_obs_layout`` (``local``
when its actor reads a drone's 16 local features alone, ``ctde`` when its policy needs the CTDE observation of
exactly ``fv_n_drones`` drones).
:func:`model_env` reads them (deriving the last two from the observation space for older models).
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fv_sb3.env.config import FIELDS
from fv_sb3.env.layout import n_agents_from_obs_dim
from fv_sb3.marl import algorithms, fast, policies
from fv_sb3.marl.method_spec import MethodSpecError, is_method_spec, load_algorithm_class

METHODS = ("mappo", "ippo", "cppo", "mappo_masked", "mappo_lstm")
DECENTRALIZED = ("mappo", "ippo")
"""Methods whose actor reads only the drone's local features (any fleet size)."""

METHOD_CLASSES: dict[str, tuple[Any, Any, str]] = {
    "mappo": (algorithms.CTDEPPO, policies.CTDEActorCriticPolicy, "mappo"),
    "ippo": (algorithms.CTDEPPO, policies.CTDEActorCriticPolicy, "ippo"),
    "cppo": (algorithms.CTDEPPO, policies.CTDEActorCriticPolicy, "cppo"),
    "mappo_masked": (algorithms.CTDEMaskablePPO, policies.CTDEMaskablePolicy, "mappo"),
    "mappo_lstm": (algorithms.CTDERecurrentPPO, policies.CTDERecurrentPolicy, "mappo"),
}
"""method -> (algorithm class, policy class, the policy's ``ctde_mode``); the plain SB3 algorithms"""
FAST_CLASSES: dict[str, Any] = {
    "mappo": fast.FastCTDEPPO,
    "ippo": fast.FastCTDEPPO,
    "cppo": fast.FastCTDEPPO,
    "mappo_masked": fast.FastCTDEMaskablePPO,
    "mappo_lstm": fast.FastCTDERecurrentPPO,
}
"""method -> the fast path's algorithm class (:mod:`fv_sb3.marl.fast`: the same floats as the plain one)"""


def algorithm_class(method: str, fast: bool = False) -> Any:
    """The algorithm class of ``method``: the fast path's, or SB3's plain one."""
    return FAST_CLASSES[method] if fast else METHOD_CLASSES[method][0]


class ModelFileError(ValueError):
    """A model file that cannot be loaded: missing, empty, truncated, not a zip, or not an SB3 model."""


def obs_layout_of(method: str) -> str:
    """The observation a ``method``'s policy acts from at evaluation: ``local`` or ``ctde``."""
    return "local" if method in DECENTRALIZED else "ctde"


def evaluation_overrides(env_overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The env options an evaluation keeps: all but the reward coefficients, so that KPIs (episode
    reward included) are always measured under the scenario's default (Table II) reward."""
    return {k: v for k, v in env_overrides.items() if k not in FIELDS or FIELDS[k].metadata["section"] != "reward"}


def read_model_data(path: str | Path) -> dict[str, Any]:
    """The JSON ``data`` of an SB3 model zip, after checking the file is one.

    :raises ModelFileError: missing, empty, not a zip, truncated or corrupt, or a zip without SB3's members
    """
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"model file {path} does not exist")
    if not path.is_file():
        raise ModelFileError(f"model file {path} is not a file")
    size = path.stat().st_size
    if size == 0:
        raise ModelFileError(f"model file {path} is empty (0 bytes): its save was cut short")
    if not zipfile.is_zipfile(path):
        raise ModelFileError(f"model file {path} is not a zip archive ({size} bytes): truncated, or not a model "
                             "saved by Stable-Baselines3 (model.save writes a .zip)")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            missing = [m for m in ("data", "policy.pth") if m not in names]
            if missing:
                raise ModelFileError(f"model file {path} is a zip but not a Stable-Baselines3 model (no "
                                     f"{' or '.join(repr(m) for m in missing)} member)")
            bad = zf.testzip()
            if bad is not None:
                raise ModelFileError(f"model file {path} is corrupt (member {bad!r} fails its CRC check)")
            data = json.loads(zf.read("data").decode("utf-8"))
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise ModelFileError(f"model file {path} is truncated or corrupt ({exc})") from None
    if not isinstance(data, dict):
        raise ModelFileError(f"model file {path}: its 'data' member is not Stable-Baselines3's JSON mapping")
    return data


def method_of_data(data: Mapping[str, Any]) -> str:
    """The method of a saved model's ``data`` (``fv_method``, else guessed from the policy class)."""
    method = data.get("fv_method")
    if method in METHODS or is_method_spec(method):  # a built-in, or a method of the user's own (package.module:factory)
        return str(method)
    doc = str((data.get("policy_class") or {}).get("__doc__", "")) if isinstance(data.get("policy_class"), dict) else ""
    return "mappo_masked" if "MaskablePPO" in doc else "mappo_lstm" if "RecurrentPPO" in doc else "mappo"


def load_model(path: str | Path, env: Any = None, device: str = "cpu", fast: bool = False) -> Any:
    """Load any model saved by :func:`fv_sb3.training.session.train` (``.zip``), whatever its method.

    :param env: the VecEnv to continue training on (None: for acting only)
    :param fast: load it into the fast path's class (to train on), else SB3's plain one
    :raises ModelFileError: the file is not a loadable model (the message names it and says why)
    """
    data = read_model_data(path)
    method = method_of_data(data)
    if method in METHODS:
        algo_cls = algorithm_class(method, fast)
    else:  # a method of the user's own: the algorithm class it recorded (fv_sb3.marl.method_spec)
        try:
            algo_cls = load_algorithm_class(str(data.get("fv_algorithm")))
        except MethodSpecError as exc:
            raise ModelFileError(f"model file {path} (method {method}): {exc}") from None
    try:
        return algo_cls.load(path, env=env, device=device)
    except (KeyError, RuntimeError, EOFError, zipfile.BadZipFile, AttributeError, TypeError) as exc:
        raise ModelFileError(f"model file {path} could not be loaded as a {algo_cls.__name__} model "
                             f"({type(exc).__name__}: {exc})") from None


@dataclass
class ModelEnv:
    """The env a saved model was trained on, and the observation its policy needs."""

    method: str
    scenario: str
    env_overrides: dict[str, Any] = field(default_factory=dict)
    """the training env options (reward coefficients included)"""
    n_drones: int = 4
    obs_layout: str = "local"
    """``local``: the actor reads a drone's 16 local features (any fleet size); ``ctde``: the policy reads
    the CTDE observation of exactly ``n_drones`` drones"""


def model_env(model: Any) -> ModelEnv:
    """The env settings a loaded model carries (see the module docstring)."""
    found = getattr(model, "fv_method", None)
    method = str(found) if found in METHODS or is_method_spec(found) else policies_method(model.policy)
    n_drones = getattr(model, "fv_n_drones", None)
    if not isinstance(n_drones, int):
        n_drones = n_agents_from_obs_dim(int(model.observation_space.shape[0]))
    return ModelEnv(
        method=method,
        scenario=str(getattr(model, "fv_scenario", None) or "network_aware"),
        env_overrides=dict(getattr(model, "fv_env_overrides", None) or {}),
        n_drones=n_drones,
        obs_layout=str(getattr(model, "fv_obs_layout", None) or obs_layout_of(method)),
    )


def policies_method(policy: Any) -> str:
    """The method of a policy object (for models saved without ``fv_method``)."""
    if isinstance(policy, policies.CTDEMaskablePolicy):
        return "mappo_masked"
    if isinstance(policy, policies.CTDERecurrentPolicy):
        return "mappo_lstm"
    return str(getattr(policy, "ctde_mode", "mappo"))


__all__ = [
    "DECENTRALIZED", "FAST_CLASSES", "METHODS", "METHOD_CLASSES", "algorithm_class", "ModelEnv", "ModelFileError",
    "evaluation_overrides", "load_model", "method_of_data", "model_env", "obs_layout_of", "policies_method",
    "read_model_data",
]
