"""Reading the files a user gives the suite, and saying what is wrong with them, in one shape.

Every input file (hyperparameter YAML, env config YAML, network trace CSV, run config, configuration
rows, a run's eval.csv and result.json) is read through :func:`read_text` (YAML through :func:`read_yaml`,
CSV through :func:`read_csv`, JSON through :func:`read_json`), and every problem is an
:class:`InputError` (a ``ValueError``; the env's ``ConfigError`` and the trace's ``TraceFileError``
are kinds of it) whose message reads ``<what> <file>, line L, column C: <what is wrong>; <what is
expected>``, the line and column where the file has them. :func:`not_allowed` is the one message of an
option with a value it may not take: ``option=value is not allowed; allowed: ...``; :func:`option`
declares a settings field (default, check, help, ``--help`` group) and :func:`check_declared` checks them.

This module imports no other module of the package.
"""

from __future__ import annotations

import copy
import csv
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

__all__ = ["CHECKS", "CsvRows", "InputError", "allowed_words", "at", "check_declared", "is_allowed", "not_allowed",
           "option", "option_problem", "read_csv", "read_json", "read_text", "read_yaml", "yaml_problem"]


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


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


CHECKS: dict[str, tuple[Any, str]] = {
    "int": (_whole, "an integer"),
    "int>=0": (lambda v: _whole(v) and v >= 0, "an integer >= 0"),
    "int>=1": (lambda v: _whole(v) and v >= 1, "an integer >= 1"),
    "number>0": (lambda v: _number(v) and v > 0, "a number > 0"),
    "number>=0": (lambda v: _number(v) and v >= 0, "a number >= 0"),
    "prob": (lambda v: _number(v) and 0 <= v <= 1, "a number in [0, 1]"),
    "ints>0": (lambda v: isinstance(v, (list, tuple)) and all(_whole(x) and x > 0 for x in v), "a list of positive integers"),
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
    :param allowed: the words of a message for what is allowed, whole (default: the check's or the choices',
        then ``or None (<none>)`` when None is allowed)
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
    if meta.get("allowed"):
        return str(meta["allowed"])
    choices, check = meta.get("choices"), meta.get("check")
    words = ", ".join(map(str, choices)) if choices is not None else CHECKS[check][1] if check else ""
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


# ---- CSV and JSON -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class CsvRows:
    """A CSV file read by :func:`read_csv`: its header, and each row with its line in the file."""

    header: list[str]
    header_line: int
    rows: list[tuple[int, list[str]]]
    """``(line, fields)`` of each row after the header, fields stripped"""

    def column(self, name: str) -> int:
        """The index of column ``name`` in :attr:`header`."""
        return self.header.index(name)


def read_csv(path: str | Path, where: str, columns: Sequence[str] = (), rows: str = "rows",
             error: type[InputError] = InputError, comments: bool = False) -> CsvRows:
    """The header and rows of the CSV file ``path``; blank lines (and, with ``comments``, lines starting with
    ``#``) skipped. Each problem is an ``error`` whose message reads ``<where>, line L: <what is wrong>``.

    :param where: the file as messages name it, e.g. ``"network_trace file 'a.csv'"``
    :param columns: the columns the header must name, once each (other columns are allowed)
    :param rows: what the rows should be, for a file without any, e.g. ``"one row per step and drone"``
    :raises InputError: (or ``error``) the file is missing, unreadable, not UTF-8 or not CSV; it has no header
        or no rows; the header lacks a column or names one twice; a row has more or fewer fields than the header
    """
    must = f"{','.join(columns)}" if columns else "the column names"
    text = read_text(path, where, f"a CSV file with columns {must}", error)
    header: list[str] | None = None
    header_line, body = 0, []
    for number, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or (comments and s.startswith("#")):
            continue
        try:
            fields = [f.strip() for f in next(csv.reader([s]))]
        except csv.Error as exc:
            raise error(f"{at(where, number)}: not a readable CSV line ({exc})") from None
        if header is None:
            header, header_line = fields, number
            _check_header(fields, s, columns, error, at(where, number))
        elif len(fields) != len(header):
            short = "cut short" if len(fields) < len(header) else "too long"
            raise error(f"{at(where, number)}: {len(fields)} fields, the header has {len(header)} (a row {short})")
        else:
            body.append((number, fields))
    if header is None:
        after = " (after # comments)" if comments else ""
        raise error(f"{where} is empty: it holds no header; its first line{after} must name {must}")
    if not body:
        raise error(f"{where} holds no rows after its header: give {rows}")
    return CsvRows(header, header_line, body)


def _check_header(fields: list[str], line: str, columns: Sequence[str], error: type[InputError], where: str) -> None:
    missing = [c for c in columns if c not in fields]
    if missing:
        raise error(f"{where}: header {line!r} lacks column(s) {', '.join(missing)}: the header must name {','.join(columns)}")
    twice = sorted({f for f in fields if fields.count(f) > 1})
    if twice:
        raise error(f"{where}: header names column(s) {', '.join(twice)} more than once")


def read_json(path: str | Path, where: str, expected: str, error: type[InputError] = InputError) -> Any:
    """The parsed JSON of ``path``.

    :param where: the file as messages name it, e.g. ``"result file 'runs/a/result.json'"``
    :param expected: what the file should hold, e.g. ``"a job's result (a JSON object)"``
    :raises InputError: (or ``error``) the file is missing, unreadable, not UTF-8, or not JSON (its line and column)
    """
    text = read_text(path, where, expected, error)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{at(where, e.lineno, e.colno)}: malformed JSON: {e.msg}; expected {expected}") from None
