"""A learned method of your own, named on a command line as ``package.module:factory``.

The factory makes a Stable-Baselines3 (or sb3-contrib) algorithm on the VecEnv the suite builds::

    def a2c(env, hyperparams, seed, device="cpu", verbose=0) -> BaseAlgorithm

- ``env``: the suite's parameter-sharing VecEnv (:mod:`fv_sb3.marl.vec_env`): ``n_envs`` env copies x N drone
  slots, each slot observing the CTDE layout (its 16 local features, the global state, its one-hot id) and
  taking one of the three actions (``Discrete(3)``);
- ``hyperparams``: the method's YAML merged as for the built-in methods (its ``default:`` block, then the
  scenario's block, then ``--hp`` overrides), every key, as a dict;
- ``seed``: the run seed (give it to the algorithm: torch, the sampler); ``device``, ``verbose``: the run's.

It returns an on-policy algorithm (``OnPolicyAlgorithm``: PPO, A2C, sb3-contrib's, or a class of your own
deriving from them) whose policy has ``get_distribution(obs)`` (every SB3 actor-critic policy). The suite
trains it with ``learn``, checkpoints and resumes it exactly (``save`` and the class's ``load``: the class is
recorded in the model, so loading needs no factory), and evaluates it on the CTDE observation of its fleet.

**Name and hyperparameters.** The row and folder name is the factory's ``name`` attribute, else its
``__name__``; its hyperparameter YAML is ``<the module's folder>/<name>.yml`` (``--hyperparams FILE``
replaces it), in the format of ``fv_sb3/marl/hyperparams/<method>.yml``: a ``default:`` block and optional
per-scenario blocks. The suite reads four keys itself (:data:`SUITE_KEYS`; :class:`Hyperparams`'
defaults when absent): ``n_envs`` (env copies), ``n_steps`` (the rollout length the factory must give the
algorithm: checkpoints and the budget count rollouts of it), ``env_steps`` (the budget) and ``reward_mode``;
the other keys are the factory's alone.

**Installed methods.** A package may register its methods in the entry-point group ``fv_sb3.methods``
(:data:`ENTRY_POINTS`; ``a2c = "mypkg.methods:a2c"`` under ``[project.entry-points."fv_sb3.methods"]``); on the
command lines the entry's name then stands for its spec (:func:`method_target`), which is what runs record.

Errors (:class:`MethodSpecError`, a ``ValueError``) name the option and the spec and say what is wrong.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import inspect
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fv_sb3.inputs import read_yaml
from fv_sb3.marl.hyperparams import Hyperparams, validate_hyperparams

__all__ = ["ENTRY_POINTS", "SUITE_KEYS", "MethodSpec", "MethodSpecError", "algorithm_name", "is_method_factory",
           "is_method_spec", "load_algorithm_class", "load_method_spec", "method_hyperparams", "method_target",
           "registered_methods"]

ENTRY_POINTS = "fv_sb3.methods"
"""The entry-point group of installed methods: ``name = "package.module:factory"``."""

SUITE_KEYS = ("n_envs", "n_steps", "env_steps", "reward_mode")
"""The keys of a custom method's YAML the suite reads itself (every key also goes to the factory)."""
_SPEC = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")
_NAME = re.compile(r"^[A-Za-z0-9_][\w.-]*$")
_ARGS = ("env", "hyperparams", "seed")


class MethodSpecError(ValueError):
    """A ``package.module:factory`` that does not give a learned method; the message names the option and the spec."""


@dataclass(frozen=True)
class MethodSpec:
    """A loaded ``package.module:factory``: the factory, the method's name and its hyperparameter YAML."""

    spec: str
    factory: Callable[..., Any]
    name: str
    hyperparams_file: Path


def is_method_spec(text: Any) -> bool:
    """True when ``text`` has the form ``package.module:factory``."""
    return isinstance(text, str) and bool(_SPEC.match(text))


def registered_methods() -> dict[str, str]:
    """The installed methods (entry-point group :data:`ENTRY_POINTS`): name -> ``package.module:factory``."""
    return {ep.name: ep.value for ep in importlib.metadata.entry_points(group=ENTRY_POINTS)}


def method_target(method: str) -> str:
    """The ``package.module:factory`` an installed method's name stands for; any other method as it is (a built-in's
    name is never looked up: call this for names that are not built-in)."""
    return method if is_method_spec(method) else registered_methods().get(method, method)


def is_method_factory(obj: Any) -> bool:
    """True when ``obj`` is called as ``obj(env, hyperparams, seed)`` (a learned method's factory) and not with no
    arguments (a policy's class or factory, :mod:`fv_sb3.evaluation.policy_spec`)."""
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return False
    try:
        sig.bind()
        return False
    except TypeError:
        pass
    try:
        sig.bind(*_ARGS)
        return True
    except TypeError:
        return False


def _resolve(spec: str, option: str) -> Any:
    module_name, attr = spec.split(":", 1)
    try:
        obj: Any = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        if module_name == missing or module_name.startswith(missing + "."):
            raise MethodSpecError(f"{option} {spec!r}: module {module_name!r} not found; put the folder holding it on "
                                  "PYTHONPATH (e.g. PYTHONPATH=. for a module under the current folder)") from None
        raise MethodSpecError(f"{option} {spec!r}: importing module {module_name!r} failed: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - any error of the user's module, in one line
        raise MethodSpecError(f"{option} {spec!r}: importing module {module_name!r} raised {type(exc).__name__}: {exc}") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise MethodSpecError(f"{option} {spec!r}: {getattr(obj, '__name__', module_name)!r} has no attribute {part!r}")
        obj = getattr(obj, part)
    return obj


def load_method_spec(spec: str, option: str = "--method") -> MethodSpec:
    """Import and check the factory ``spec`` names; find its name and hyperparameter YAML (nothing is built).

    :raises MethodSpecError: not ``package.module:factory``, not importable, not a factory of
        ``(env, hyperparams, seed)``, or a name not usable as a row and folder name
    """
    if not is_method_spec(spec):
        raise MethodSpecError(f"{option} {spec!r} is not allowed; allowed: a built-in method or package.module:factory, "
                              "a function make(env, hyperparams, seed, **kw) returning an SB3 algorithm")
    factory = _resolve(spec, option)
    if not is_method_factory(factory):
        raise MethodSpecError(f"{option} {spec!r}: {spec.split(':', 1)[1]} is not a learned method's factory; allowed: a "
                              "callable taking (env, hyperparams, seed) and returning an SB3 algorithm (a class or "
                              "factory called with no arguments is a policy: --policy / a heuristic row)")
    name = getattr(factory, "name", None)
    name = name if isinstance(name, str) and name else str(getattr(factory, "__name__", spec.split(":", 1)[1]))
    if not _NAME.match(name):
        raise MethodSpecError(f"{option} {spec!r}: its name {name!r} is not allowed; allowed: letters, digits, _ . - "
                              "(a row and folder name; set a name attribute)")
    module_file = getattr(inspect.getmodule(factory), "__file__", None)
    folder = Path(module_file).parent if module_file else Path(".")
    return MethodSpec(spec, factory, name, folder / f"{name}.yml")


def method_hyperparams(spec: str, scenario: str, file: str | Path | None = None,
                       overrides: Mapping[str, Any] | None = None) -> tuple[Hyperparams, dict[str, Any]]:
    """The hyperparameters of a custom method: the suite's view (:data:`SUITE_KEYS` in a :class:`Hyperparams`,
    checked) and every key, merged as for the built-in methods (``default:``, the ``scenario`` block, ``overrides``).

    :param file: a YAML replacing the method's own (``<module folder>/<name>.yml``)
    :raises ValueError: naming the file, the key, the value and what is allowed
    """
    path = Path(file) if file is not None else load_method_spec(spec).hyperparams_file
    data = read_yaml(path, "hyperparameter file") or {}
    if not isinstance(data, Mapping) or not isinstance(data.get("default"), Mapping):
        raise ValueError(f"hyperparameter file {path}: expected a mapping with a 'default:' block of key: value "
                         "(and optional per-scenario blocks)")
    merged: dict[str, Any] = {}
    for name, block in (("default", data.get("default")), (scenario, data.get(scenario)), ("--hp", overrides)):
        if block is not None and not isinstance(block, Mapping):
            raise ValueError(f"hyperparameter file {path}: the '{name}:' block must be a mapping of key: value")
        merged.update(block or {})
    known = {f.name for f in dataclasses.fields(Hyperparams)}
    hp = Hyperparams(**{k: v for k, v in merged.items() if k in SUITE_KEYS and k in known})
    validate_hyperparams(hp, str(path))
    return hp, merged


def algorithm_name(model: Any) -> str:
    """``module:Class`` of a model's algorithm, recorded in it (``fv_algorithm``) to load it back."""
    cls = type(model)
    return f"{cls.__module__}:{cls.__qualname__}"


def load_algorithm_class(name: str) -> Any:
    """The algorithm class a model's ``fv_algorithm`` names (:func:`algorithm_name`).

    :raises MethodSpecError: the class cannot be imported or has no ``load``
    """
    cls = _resolve(name, "the model's algorithm") if is_method_spec(name) else None
    if cls is None or not callable(getattr(cls, "load", None)):
        raise MethodSpecError(f"the model's algorithm {name!r} is not an importable class with a load() classmethod")
    return cls
