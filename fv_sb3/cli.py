"""Command lines built from an experiment script's ``Args`` dataclass (CleanRL style).

Each field is one flag (``--env-steps`` for ``env_steps``); the docstring written under the field is
its ``--help`` text. Script-specific behaviour stays in the script: ``aliases`` adds flag spellings
(rl-baselines3-zoo's ``--n-trials``), ``append`` marks list fields given once per value.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

T = TypeVar("T")


def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each dataclass field."""
    body = ast.parse(inspect.getsource(cls)).body[0].body
    return {
        node.target.id: nxt.value.value.strip()
        for node, nxt in zip(body[:-1], body[1:], strict=False)
        if isinstance(node, ast.AnnAssign)
        and isinstance(node.target, ast.Name)
        and isinstance(nxt, ast.Expr)
        and isinstance(nxt.value, ast.Constant)
        and isinstance(nxt.value.value, str)
    }


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def add_dataclass_args(
    parser: argparse.ArgumentParser,
    cls: type,
    aliases: Mapping[str, Iterable[str]] | None = None,
    append: Iterable[str] = (),
) -> None:
    """Add one flag per field of ``cls``: bools are switches, ``list`` fields take several values
    (or one per flag, for the fields named in ``append``), ``int``/``float`` fields are converted."""
    docs = field_docs(cls)
    aliases = aliases or {}
    append = set(append)
    for f in dataclasses.fields(cls):
        flags = [f"--{f.name.replace('_', '-')}", *aliases.get(f.name, ())]
        default = _default(f)
        doc = docs.get(f.name, "")
        shown = doc if default is None else f"{doc} (default: {default})"
        kind = str(f.type)
        if kind == "bool" or f.type is bool:
            parser.add_argument(*flags, dest=f.name, action="store_true", default=default, help=doc)
        elif f.name in append:
            parser.add_argument(*flags, dest=f.name, action="append", default=default, metavar="KEY=VALUE", help=doc)
        elif kind.startswith("list"):
            parser.add_argument(*flags, dest=f.name, nargs="+", default=default, help=shown)
        else:
            conv = int if kind.startswith("int") else float if kind.startswith("float") else str
            parser.add_argument(*flags, dest=f.name, type=conv, default=default, help=shown)


def dataclass_from_namespace(cls: type[T], ns: argparse.Namespace) -> T:
    """The ``cls`` instance holding the parsed values of its fields."""
    return cls(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(cls)})
