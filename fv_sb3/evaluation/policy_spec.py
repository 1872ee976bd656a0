"""A policy of the user's own, named on a command line as ``package.module:Name``.

``Name`` is a class or a factory, importable from ``PYTHONPATH``, called with no arguments; what it
builds follows the evaluation protocol of :mod:`fv_sb3.evaluation.heuristics`: an ``obs_layout`` (``"local"`` or
``"ctde"``), ``reset(env, seed=None)`` and ``act(observations) -> {agent: action}``. Its name in
tables is its ``name`` attribute when it has one, else the class's (or factory's) qualified name.

>>> spec = load_policy_spec("my_policies:EdgeWhenConnected")
>>> evaluate(spec.build(), scenario="network_aware", episodes=30, seed=42)

Errors (:class:`PolicySpecError`, a ``ValueError``) name the option and the spec, and say what is
wrong: a malformed spec, a module not found, an attribute missing, a call that fails, an object that
does not follow the protocol.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["OBS_LAYOUTS", "PolicySpec", "PolicySpecError", "is_policy_spec", "load_policy_spec"]

OBS_LAYOUTS = ("local", "ctde")
"""The observation layouts a policy may ask the env for."""
_SPEC = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")
_NAME = re.compile(r"^[A-Za-z0-9_][\w.+-]*$")


class PolicySpecError(ValueError):
    """A ``package.module:Name`` that does not give a policy; the message names the option and the spec."""


@dataclass(frozen=True)
class PolicySpec:
    """A loaded ``package.module:Name``: the factory it names and the policy's name in tables."""

    spec: str
    factory: Callable[[], Any]
    name: str

    def build(self) -> Any:
        """A fresh policy (one per evaluation: a stateful policy starts clean)."""
        return self.factory()


def is_policy_spec(text: str) -> bool:
    """True when ``text`` has the form ``package.module:Name``."""
    return bool(_SPEC.match(text))


def _import(module: str, spec: str, option: str) -> Any:
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        if module == missing or module.startswith(missing + "."):
            raise PolicySpecError(
                f"{option} {spec!r}: module {module!r} not found; put the folder holding it on PYTHONPATH "
                "(e.g. PYTHONPATH=. for a module in the current folder)") from None
        raise PolicySpecError(f"{option} {spec!r}: importing module {module!r} failed: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - any error of the user's module, reported in one line
        raise PolicySpecError(f"{option} {spec!r}: importing module {module!r} raised "
                              f"{type(exc).__name__}: {exc}") from None


def _protocol_problem(policy: Any) -> str | None:
    layout = getattr(policy, "obs_layout", None)
    if layout not in OBS_LAYOUTS:
        return f"its obs_layout is {layout!r}, not one of {', '.join(OBS_LAYOUTS)}"
    for method in ("reset", "act"):
        if not callable(getattr(policy, method, None)):
            return f"it has no {method}() method"
    return None


def load_policy_spec(spec: str, option: str = "--policy") -> PolicySpec:
    """Import and check the class or factory ``spec`` names, and build one policy to learn its name.

    :param spec: ``package.module:Name`` (``Name`` may be dotted: ``module:Outer.make``)
    :param option: the command-line option the spec came from, for the messages
    :raises PolicySpecError: the spec does not give a policy following the protocol
    """
    if not is_policy_spec(spec):
        raise PolicySpecError(f"{option} {spec!r} is not a policy spec; allowed: package.module:Name, a class or "
                              "factory importable from PYTHONPATH, called with no arguments")
    module_name, attr = spec.split(":", 1)
    obj: Any = _import(module_name, spec, option)
    for part in attr.split("."):
        if not hasattr(obj, part):
            public = sorted(n for n in dir(obj) if not n.startswith("_"))
            hint = f"; it defines: {', '.join(public[:12])}" if public else ""
            raise PolicySpecError(f"{option} {spec!r}: {getattr(obj, '__name__', module_name)!r} has no attribute "
                                  f"{part!r}{hint}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise PolicySpecError(f"{option} {spec!r}: {attr} is a {type(obj).__name__}, not a class or factory "
                              "to call with no arguments")
    try:
        policy = obj()
    except Exception as exc:  # noqa: BLE001 - the user's constructor, reported in one line
        raise PolicySpecError(f"{option} {spec!r}: calling {attr}() with no arguments raised "
                              f"{type(exc).__name__}: {exc}") from None
    problem = _protocol_problem(policy)
    if problem:
        raise PolicySpecError(f"{option} {spec!r}: {attr}() does not build a policy: {problem}; a policy has "
                              "obs_layout ('local' or 'ctde'), reset(env, seed=None) and act(observations) "
                              "(see fv_sb3.evaluation.heuristics)")
    name = getattr(policy, "name", None)
    if not isinstance(name, str) or not name:
        name = str(getattr(obj, "__qualname__", attr))
    if not _NAME.match(name):
        raise PolicySpecError(f"{option} {spec!r}: its name {name!r} is not usable as a table row and folder name; "
                              "allowed: letters, digits, _ . + - (set a name attribute)")
    return PolicySpec(spec, obj, name)
