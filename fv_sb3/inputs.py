"""Reading the files a user gives the suite, and saying what is wrong with them, in one shape.

Every input file (hyperparameter YAML, env config YAML, network trace CSV, run config, configuration
rows) is read through :func:`read_text` (and YAML through :func:`read_yaml`), and every problem is an
:class:`InputError` (a ``ValueError``; the env's ``ConfigError`` and the trace's ``TraceFileError``
are kinds of it) whose message reads ``<what> <file>, line L, column C: <what is wrong>; <what is
expected>``, the line and column where the file has them. :func:`not_allowed` is the one message of an
option with a value it may not take: ``option=value is not allowed; allowed: ...``.

This module imports no other module of the package.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

__all__ = ["InputError", "at", "not_allowed", "read_text", "read_yaml", "yaml_problem"]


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
