"""A scenario of your own: a preset with some options changed, named, from a YAML file or the command line.

A **scenario file** is a YAML mapping with a ``name`` (the study folder's name), a base ``preset`` (any
name of :func:`fv_sb3.env.presets.list_presets`) and any :class:`~fv_sb3.env.config.EnvConfig` option,
flat or nested by section, as in an ``--env-config`` file::

    name: busy_edge
    preset: network_aware
    repairs:
      edge_busy_prob: 0.3
    n_drones: 6

Every script that takes ``--scenario`` takes such a file in its place, and ``--env-config FILE`` /
``--set KEY=VALUE`` on top of it (:func:`resolve_scenario`, the one place these options become a preset
and its overrides). Values are coerced to the options' types, so ``--set edge_busy_prob=0.3`` and the
YAML's ``0.3`` record the same override. A scenario with overrides is named by the file's ``name``, else
``<preset>-<hash>`` (:func:`overrides_hash`: eight hex digits of the overrides), so that a study of other
overrides never writes into the folder of another.

Every mistake raises :class:`~fv_sb3.env.config.ConfigError` naming the file, the key, the value and what
is allowed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fv_sb3.env.config import ConfigError, env_overrides_from_args, load_yaml
from fv_sb3.env.presets import PRESETS, list_presets, make_config, mixture_members, study_name

__all__ = ["SCENARIO_SUFFIXES", "Scenario", "is_scenario_file", "load_scenario_file", "overrides_hash",
           "resolve_scenario", "scenario_from_args"]

SCENARIO_SUFFIXES = (".yml", ".yaml")
"""What a ``--scenario`` value ends with when it is a scenario file rather than a preset."""
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]*$")


@dataclass(frozen=True)
class Scenario:
    """A preset and the options overriding it, with the name its study folder takes."""

    preset: str
    """the base preset (or mixture) the env is built from"""
    overrides: dict[str, Any] = field(default_factory=dict)
    """env options changed from the preset, coerced to their types"""
    name: str = ""
    """the study folder's name: the file's ``name``, ``<preset>-<hash>`` for overrides alone, else the preset's own"""
    file: str | None = None
    """the scenario file it was read from, if any"""

    @property
    def custom(self) -> bool:
        """True for a scenario of your own: read from a file, or with overrides (its study has a folder of its own)."""
        return bool(self.overrides) or self.file is not None


def is_scenario_file(text: str) -> bool:
    """True when a ``--scenario`` value names a YAML file (``*.yml`` / ``*.yaml``) rather than a preset."""
    return isinstance(text, str) and text.endswith(SCENARIO_SUFFIXES)


def overrides_hash(overrides: Mapping[str, Any]) -> str:
    """Eight hex digits identifying a set of (coerced) overrides, whatever their order."""
    text = json.dumps({k: overrides[k] for k in sorted(overrides)}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:8]


def _coerced(preset: str, overrides: Mapping[str, Any], where: str) -> dict[str, Any]:
    """``overrides`` as the env reads them (checked against ``preset``, across options too)."""
    try:
        cfg = make_config(preset, **overrides)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    plain = cfg.to_dict()
    return {k: plain[k] for k in overrides if k in plain}


def load_scenario_file(path: str | Path) -> Scenario:
    """Read and check a scenario file (see the module docstring).

    :raises ConfigError: the file is missing or not YAML, ``name`` or ``preset`` is missing or not allowed, an
        option is unknown or has a bad value (the message names the file, the key, the value and what is allowed)
    """
    where = f"scenario file {str(path)!r}"
    data = load_yaml(path, what="scenario file", keys=("name", "preset"))
    preset = data.pop("preset", None)
    name = data.pop("name", None)
    presets = list_presets()
    if preset is None:
        raise ConfigError(f"{where}: no preset: key; allowed: preset: one of {', '.join(presets)} (the scenario it changes)")
    try:
        if mixture_members(preset) is None and preset not in PRESETS:
            raise ConfigError(f"preset={preset!r} is not allowed; allowed: {', '.join(presets)}, or a mixture mix:NAME,NAME,...")
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    if name is None:
        raise ConfigError(f"{where}: no name: key; allowed: name: a folder name of letters, digits, _ . + - "
                          "(the study folder's name)")
    if not _NAME.match(name) or name in PRESETS or name.startswith("mix_"):
        raise ConfigError(f"{where}: name={name!r} is not allowed; allowed: letters, digits, _ . + - (a folder name), "
                          "not a preset's name nor mix_*")
    return Scenario(str(preset), _coerced(preset, data, where), name, str(path))


def resolve_scenario(scenario: str, env_config: str | None = None, sets: Sequence[str] = (),
                     extra: Mapping[str, Any] | None = None) -> Scenario:
    """The preset and overrides a command line asks for: ``--scenario`` (a preset, a mixture or a scenario
    file), then ``--env-config FILE``, then each ``--set KEY=VALUE``, then ``extra`` (later wins).

    :raises ConfigError: naming the option or file, the key, the value and what is allowed
    """
    base = load_scenario_file(scenario) if is_scenario_file(scenario) else Scenario(scenario, {}, study_name(scenario))
    if not is_scenario_file(scenario):
        try:
            make_config(scenario)
        except ConfigError as exc:
            raise ConfigError(f"--scenario: {exc} (or a scenario file NAME.yml)") from None
    where = f"--env-config {env_config!r} / --set" if env_config else "--set"
    try:
        given = env_overrides_from_args(argparse.Namespace(env_config=env_config, set=list(sets)))
    except ConfigError as exc:
        raise ConfigError(str(exc) if str(exc).startswith(("env config file", "invalid --set")) else f"{where}: {exc}") from None
    given.update(extra or {})
    if not given:
        return base
    added = _coerced(base.preset, {**base.overrides, **given}, where)
    name = base.name if added == base.overrides else f"{base.name}-{overrides_hash(added)}"
    return Scenario(base.preset, added, name, base.file)


def scenario_from_args(ns: Any) -> Scenario:
    """:func:`resolve_scenario` of a parsed command line with ``--scenario``, ``--env-config``, ``--set`` and,
    where the script has them, the ``--env.OPTION`` flags."""
    flags = {k[5:]: v for k, v in vars(ns).items() if k.startswith("env__") and v is not None}
    return resolve_scenario(ns.scenario, getattr(ns, "env_config", None), getattr(ns, "set", None) or [], flags)
