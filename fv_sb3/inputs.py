"""Reading the files a user gives the suite, and saying what is wrong with them, in one shape.

Every input file (hyperparameter YAML, env config YAML, network trace CSV, run config, configuration
rows) is read through :func:`read_text` (and YAML through :func:`read_yaml`), and every problem is an
:class:`InputError` (a ``ValueError``; the env's ``ConfigError`` and the trace's ``TraceFileError``
are kinds of it) whose message reads ``<what> <file>, line L, column C: <what is wrong>; <what is
expected>``, the line and column where the file has them. :func:`not_allowed` is the one message of an
option with a value it may not take: ``option=value is not allowed; allowed: ...``; :func:`option`
declares a settings field (default, check, help, ``--help`` group) and :func:`check_declared` checks them.

This module imports no other module of the package.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import field, fields
from pathlib import Path
from typing import Any

import yaml

__all__ = ["CHECKS", "InputError", "allowed_words", "at", "check_declared", "is_allowed", "not_allowed", "option",
           "option_problem", "read_text", "read_yaml", "yaml_problem"]


class InputError(ValueError):
    """An input file that is missing, unreadable or does not follow its format (the message names it)."""


def not_allowed(option: str, value: Any, allowed: str, where: str = "") -> str:
    """``option=value is not allowed; allowed: <allowed><where>``: the message of a bad option value."""
    return f"{option}={value!r} is not allowed; allowed: {allowed}{where}"


def at(where: str, line: int | None = None, column: int | None = None) -> str:
    """``where, line L, column C`` (1-based; the parts the file has)."""
    return where + (f", line {line}" if line else "") + (f", column {column}" if line and column else "")


def read_text(path: str | Path, where: str, expected: str, error: type[InputError] = InputError) -> str:
    """The UTF-8 text of ``path`` (a byte-order mark allowed).

    :param where: the file as messages name it, e.g. ``"env config file 'a.yml'"``
    :param expected: what the file should be, for a missing one, e.g. ``"a YAML file of env options"``
    :raises InputError: (or ``error``) the file is missing, not a file, unreadable or not UTF-8 (its line)
    """
    p = Path(path)
    if not p.is_file():
        raise error(f"{where} {'is not a file' if p.exists() else 'does not exist'}: give {expected}")
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise error(f"{where} cannot be read: {e.strerror or e}") from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise error(f"{at(where, line)}: not UTF-8 text (byte 0x{raw[e.start]:02x} on line {line}); "
                    "save it as UTF-8") from None


def yaml_problem(e: yaml.YAMLError) -> str:
    """``, line L, column C: malformed YAML: what`` from a PyYAML error (its marks are 0-based)."""
    mark, context, context_mark = (getattr(e, k, None) for k in ("problem_mark", "context", "context_mark"))
    place = at("", mark.line + 1, mark.column + 1) if mark is not None else ""
    what = getattr(e, "problem", None) or str(e).splitlines()[0]
    if context:
        started = f" at line {context_mark.line + 1}, column {context_mark.column + 1}" if context_mark is not None else ""
        what = f"{context}{started}, {what}" if what.startswith("but ") else f"{context}{started}: {what}"
    return f"{place}: malformed YAML: {what}"


def read_yaml(path: str | Path, what: str, error: type[InputError] = InputError) -> Any:
    """The parsed YAML of ``path`` (``what`` names the file in messages, e.g. ``"hyperparameter file"``).

    :raises InputError: the file is missing, unreadable, not UTF-8 or not YAML (with its line and column)
    """
    where = f"{what} {path}"
    text = read_text(path, where, f"a YAML {what}", error)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise error(f"{where}{yaml_problem(e)}") from None


# ---- declared options -------------------------------------------------------------------------------


def _whole(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


CHECKS: dict[str, tuple[Any, str]] = {
    "int": (_whole, "an integer"),
    "int>=0": (lambda v: _whole(v) and v >= 0, "an integer >= 0"),
    "int>=1": (lambda v: _whole(v) and v >= 1, "an integer >= 1"),
    "number>0": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0, "a number > 0"),
    "bool": (lambda v: isinstance(v, bool), "True or False"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "mapping": (lambda v: isinstance(v, Mapping), "a mapping"),
}
"""The checks an :func:`option` may name: ``name -> (test, what is allowed)``."""


def option(default: Any, help: str, check: str | None = None, choices: Sequence[Any] | None = None,
           allowed: str | None = None, none: str | None = None, group: str | None = None) -> Any:
    """Declare one option of a settings dataclass (``TrainConfig``, ``AblationSettings``): the one place of
    its default, its check, its ``--help`` text and its group in ``--help``; :func:`option_problem` checks a
    value against it, :func:`fv_sb3.cli.add_dataclass_args` makes its flag.

    :param check: a key of :data:`CHECKS` (``"int>=1"`` ...)
    :param choices: the values allowed (checked before ``check``)
    :param allowed: the words of a message for what is allowed (default: the check's or the choices')
    :param none: None is allowed too, meaning this (e.g. ``"YAML default"``; ``""``: said without meaning)
    :param group: the ``--help`` section of its flag
    """
    meta = {"help": help, "check": check, "choices": tuple(choices) if choices is not None else None,
            "allowed": allowed, "none": none, "group": group}
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return field(default=default, metadata=meta)


def allowed_words(meta: Mapping[str, Any]) -> str:
    """What a declared option (an :func:`option`'s metadata) allows, in the words of its messages."""
    choices, check = meta.get("choices"), meta.get("check")
    words = meta.get("allowed") or (", ".join(map(str, choices)) if choices is not None else CHECKS[check][1] if check else "")
    if meta.get("none") is not None:
        words += f" or None ({meta['none']})" if meta["none"] else " or None"
    return words


def is_allowed(value: Any, meta: Mapping[str, Any]) -> bool:
    """Whether ``value`` passes a declared option's choices and check (an :func:`option`'s metadata)."""
    if value is None and meta.get("none") is not None:
        return True
    choices, check = meta.get("choices"), meta.get("check")
    return (choices is None or value in choices) and (check is None or bool(CHECKS[check][0](value)))


def option_problem(name: str, value: Any, meta: Mapping[str, Any]) -> str | None:
    """The :func:`not_allowed` message of ``name=value`` against its declaration (an :func:`option`'s metadata),
    or None when the value is allowed."""
    return None if is_allowed(value, meta) else not_allowed(name, value, allowed_words(meta))


def check_declared(obj: Any) -> None:
    """Check every declared option of the dataclass instance ``obj`` (fields made by :func:`option`).

    :raises ValueError: the first option whose value is not allowed (:func:`not_allowed`'s message)
    """
    for f in fields(obj):
        if "check" in f.metadata and (problem := option_problem(f.name, getattr(obj, f.name), f.metadata)):
            raise ValueError(problem)
