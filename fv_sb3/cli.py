"""Command lines built from an experiment script's ``Args`` dataclass (CleanRL style).

Each field is one flag (``--env-steps`` for ``env_steps``); the docstring written under the field is
its ``--help`` text. A script's ``Args`` subclasses the library's settings dataclass (``TrainConfig``,
``AblationSettings``, ``TuneSettings``), so that an option shared with the library is defined once,
there, and adds the script's own fields; :func:`settings_from` turns the parsed ``Args`` back into
the settings. Script-specific behaviour stays in the script: ``aliases`` adds flag spellings
(rl-baselines3-zoo's ``--n-trials``), ``rename`` gives a field another flag, ``exclude`` keeps
fields off the command line, ``append`` marks list fields given once per value.

:class:`ShortUsageParser` answers a mistyped option with one error line and a short usage
(:func:`usage_error`, the one exit-2 message of every script; :func:`bad_option` the one message of an
option value not allowed), and
:func:`explicit_dests` tells which options the command line gave, so that an explicit option always
beats a preset such as ``--quick``. :func:`output_dir_problem` and :func:`output_file_problem` check an
output path before any work starts.

:func:`apply_tiny` shrinks every budget of a parsed command line when the environment variable
``FV_SB3_TINY=1`` is set (:data:`TINY_ENV`): the docs' commands run in seconds in a test (docs/README.md).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib.util
import inspect
import os
import sys
import textwrap
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn, TypeVar

from fv_sb3.inputs import allowed_words

T = TypeVar("T")


def field_docs(cls: type) -> dict[str, str]:
    """The help of each dataclass field: its declaration's (:func:`fv_sb3.inputs.option`), else the docstring
    written under it (a subclass's own docs win over its bases')."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        own = vars(klass).get("__annotations__", {})
        docs.update({f.name: f.metadata["help"] for f in dataclasses.fields(klass) if f.name in own and "help" in f.metadata})
        node = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0]
        assert isinstance(node, ast.ClassDef)
        body = node.body
        docs.update({
            node.target.id: " ".join(nxt.value.value.split())
            for node, nxt in zip(body[:-1], body[1:], strict=False)
            if isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        })
    return docs


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def add_dataclass_args(
    parser: argparse.ArgumentParser,
    cls: type,
    aliases: Mapping[str, Iterable[str]] | None = None,
    append: Iterable[str] = (),
    exclude: Iterable[str] = (),
    rename: Mapping[str, str] | None = None,
) -> None:
    """Add one flag per field of ``cls``: bools are switches (``--x/--no-x`` when on by default or unset by default), ``list``
    fields take several values (or one per flag, for the fields named in ``append``), ``int``/``float``
    fields are converted. A field declared with a ``group`` (:func:`fv_sb3.inputs.option`) goes to that
    section of ``--help``, the sections in the order the fields first name them.

    :param aliases: extra flags of a field, e.g. ``{"trials": ["--n-trials"]}``
    :param append: list fields given once per value (``--hp a=1 --hp b=2``)
    :param exclude: fields without a flag (they keep their default)
    :param rename: the flag of a field when it is not the field's name, e.g. ``{"hyperparams_file": "--hyperparams"}``
    """
    docs = field_docs(cls)
    aliases = aliases or {}
    rename = rename or {}
    append = set(append)
    excluded = set(exclude)
    groups: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in excluded:
            continue
        group = f.metadata.get("group")
        where = parser if group is None else groups.setdefault(group, parser.add_argument_group(group))
        flags = [rename.get(f.name, f"--{f.name.replace('_', '-')}"), *aliases.get(f.name, ())]
        default = _default(f)
        named: dict[str, Any] = {"metavar": flags[0].lstrip("-").replace("-", "_").upper()} if f.name in rename else {}
        doc = docs.get(f.name, "")
        shown = doc if default is None else f"{doc} (default: {default})"
        kind = str(f.type)
        if kind in ("bool", "bool | None") or f.type is bool:  # a bool that may stay unset (None): --x / --no-x
            action = argparse.BooleanOptionalAction if default is True or kind == "bool | None" else "store_true"
            where.add_argument(*flags, dest=f.name, action=action, default=default, help=doc)
        elif f.name in append:
            where.add_argument(*flags, dest=f.name, action="append", default=default, metavar="KEY=VALUE", help=doc)
        elif kind.startswith("list"):
            where.add_argument(*flags, dest=f.name, nargs="+", default=default, help=shown)
        else:
            conv = int if kind.startswith("int") else float if kind.startswith("float") else str
            where.add_argument(*flags, dest=f.name, type=conv, default=default, help=shown, **named)


def dataclass_from_namespace(cls: type[T], ns: argparse.Namespace) -> T:
    """The ``cls`` instance holding the parsed values of its fields (defaults for the fields without a flag)."""
    return cls(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(cls) if hasattr(ns, f.name)})  # type: ignore[arg-type]


def settings_from(cls: type[T], args: Any, **changes: Any) -> T:
    """The ``cls`` (a base of ``args``'s class) holding ``args``'s values of its fields, then ``changes``."""
    return cls(**{**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)}, **changes})  # type: ignore[arg-type]


def bad_option(option: str, value: Any, allowed: str) -> str:
    """``--option 'value' is not allowed; allowed: <allowed>``: the one message of a command-line option with a
    value it may not take (``option`` as the field or the flag: ``n_jobs`` and ``--n-jobs`` read the same)."""
    return f"--{option.lstrip('-').replace('_', '-')} {value!r} is not allowed; allowed: {allowed}"


BOOTSTRAP_REPS = 2000
"""The report scripts' default bootstrap replications (``--bootstrap-reps``)."""


def add_bootstrap_reps(parser: argparse.ArgumentParser) -> None:
    """A report script's ``--bootstrap-reps`` option (checked by :func:`bootstrap_reps_problem`)."""
    parser.add_argument("--bootstrap-reps", type=int, default=BOOTSTRAP_REPS,
                        help=f"bootstrap replications of the CIs (default: {BOOTSTRAP_REPS})")


def bootstrap_reps_problem(reps: int) -> str | None:
    """The message for a ``--bootstrap-reps`` below 1, or None."""
    return bad_option("bootstrap-reps", reps, "an integer >= 1") if reps < 1 else None


def usage_error(prog: str, message: str) -> int:
    """Print the exit-2 message of the script ``prog`` on stderr: ``usage: PROG [options]``, the message and a
    pointer to ``--help`` (three lines, no traceback), as :class:`ShortUsageParser` does; return 2."""
    sys.stderr.write(f"usage: {prog} [options]\n{prog}: error: {message}\nrun {prog} --help for every option\n")
    return 2


class ShortUsageParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors print ``usage: PROG [options]``, the message and a pointer to
    ``--help`` (three lines, not the whole usage, :func:`usage_error`), then exit with status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(usage_error(self.prog, message))


def explicit_dests(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> set[str]:
    """The ``dest`` of every option given on the command line ``argv`` (default ``sys.argv[1:]``), whatever
    its value: a preset (``--quick``) may change only the others."""
    probe = argparse.ArgumentParser(add_help=False, allow_abbrev=parser.allow_abbrev)
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or not action.option_strings:
            continue
        kwargs: dict[str, Any] = {"dest": action.dest, "default": argparse.SUPPRESS}
        if action.nargs == 0:
            kwargs["action"] = "store_const"
            kwargs["const"] = True
        else:
            kwargs["nargs"] = action.nargs
            if isinstance(action, argparse._AppendAction):
                kwargs["action"] = "append"
        probe.add_argument(*action.option_strings, **kwargs)
    ns, _ = probe.parse_known_args(list(sys.argv[1:] if argv is None else argv))
    return set(vars(ns))


def output_dir_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be (or become) a writable folder, in a few words; None when it can.

    Checked without creating anything: ``path`` itself, else its nearest existing ancestor, must be a
    folder this process may write in.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        return "is a file, not a folder"
    probe = p
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        return f"lies under {probe}, which is a file, not a folder"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{'is' if probe == p else f'lies under {probe}, which is'} not writable"
    return None


def output_file_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be written as a file, in a few words; None when it can."""
    p = Path(path)
    if p.is_dir():
        return "is a folder, not a file"
    if p.exists() and not os.access(p, os.W_OK):
        return "is not writable"
    parent = p.parent
    if parent.exists() and not parent.is_dir():
        return f"lies under {parent}, which is a file, not a folder"
    problem = output_dir_problem(parent)
    return None if problem is None else (f"lies under {parent}, which {problem}" if problem.startswith("is ") else problem)


def apply_presets(args: Any, parser: argparse.ArgumentParser, argv: Sequence[str] | None,
                  presets: Mapping[str, Any]) -> None:
    """Set each of ``presets`` (option dest -> value) on ``args`` unless the command line ``argv`` gave that
    option explicitly (:func:`explicit_dests`): a preset such as ``--quick`` never overrides the user."""
    given = explicit_dests(parser, argv)
    for name, value in presets.items():
        if name not in given:
            setattr(args, name, value)


def module_installed(module: str) -> bool:
    """Whether ``module`` can be imported here, without importing it (an optional dependency such as Ray)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a broken or blocked installation
        return False


def options_table(cls: type, flags: Mapping[str, str] | None = None) -> str:
    """The Markdown table of ``cls``'s declared options (:func:`fv_sb3.inputs.option`): field and flag,
    default, what is allowed, meaning; the docs' table of the settings is this text.

    :param flags: the flag of a field when it is not ``--<field>`` (``""``: none)
    """
    flags = flags or {}
    rows = ["| field | flag | default | allowed | meaning |", "|---|---|---|---|---|"]
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        meta = f.metadata
        if "help" not in meta:
            continue
        flag = flags.get(f.name, f"--{f.name.replace('_', '-')}")
        if (f.type in (bool, "bool") and _default(f) is True or f.type == "bool | None") and f.name not in flags:
            flag += f", --no-{flag[2:]}"
        cells = [f"`{f.name}`", f"`{flag}`" if flag else "", f"`{_default(f)!r}`", allowed_words(meta), meta["help"]]
        rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows) + "\n"


TINY_ENV = "FV_SB3_TINY"
"""The environment variable that, set to 1, makes every script run with tiny budgets (:func:`apply_tiny`)."""
TINY_CAPS: dict[str, int | float] = {
    "env_steps": 256, "n_envs": 2, "episodes": 2, "eval_episodes": 2, "heuristic_episodes": 2,
    "eval_episodes_during_training": 2, "eval_freq": 256, "checkpoint_freq": 128, "n_evaluations": 1,
    "bc_episodes": 1, "bc_epochs": 2,
    "seeds": 2, "seeds_per_trial": 1, "trials": 2, "bootstrap_reps": 100,
    "seconds": 0.05, "repeats": 1, "pairs": 1, "rounds": 1, "steps": 200, "n": 200, "warmup": 1, "updates": 1,
    "jobs": 0, "n_jobs": 1, "planner_horizon": 2, "horizon": 2, "planner_samples": 1,
}
"""Each budget option (by its ``dest``) -> its largest value under ``FV_SB3_TINY=1``. An unset budget (None: the
YAML's, or the evaluation protocol's) takes the cap; a disabled one (0) stays disabled; a seed list keeps its first seed. Worker processes
too: the grid runs its jobs in its own process (``--jobs 0``), tuning in one worker (``--n-jobs 1``)."""
TINY_EPISODE_STEPS = 20
"""The length of a rendered episode under ``FV_SB3_TINY=1`` (the env option ``max_steps``, :func:`tiny_env_options`)."""
TINY_GENERALIZATION = ["easy"]
"""The generalization presets of a grid under ``FV_SB3_TINY=1`` when it asks for ``auto`` (every other preset)."""


def tiny() -> bool:
    """Whether ``FV_SB3_TINY=1`` asks for tiny budgets (the one place the variable is read)."""
    return os.environ.get(TINY_ENV, "").strip() == "1"


def tiny_env_options(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``overrides`` (env options), under ``FV_SB3_TINY=1`` with ``max_steps`` at most :data:`TINY_EPISODE_STEPS`:
    for a script that plays one whole episode (``experiments/render.py``)."""
    if not tiny():
        return dict(overrides)
    return {**overrides, "max_steps": min(int(overrides.get("max_steps", TINY_EPISODE_STEPS)), TINY_EPISODE_STEPS)}


def apply_tiny(args: Any) -> Any:
    """Under ``FV_SB3_TINY=1``, cap every budget option of ``args`` (a parsed namespace or ``Args`` dataclass) at
    :data:`TINY_CAPS`; otherwise leave it. Applied after the presets (``--quick``), so it wins over them.

    :return: ``args``, changed in place
    """
    if not tiny():
        return args
    if getattr(args, "generalization", None) == ["auto"]:
        args.generalization = list(TINY_GENERALIZATION)
    for name, cap in TINY_CAPS.items():
        if not hasattr(args, name):
            continue
        value = getattr(args, name)
        if isinstance(value, str):  # a seed list such as 0-4 or 0,1,7: its first seed
            first = value.replace("-", ",").split(",")[0].strip()
            setattr(args, name, first or value)
        elif value is None and name in ("env_steps", "n_envs", "episodes"):  # None: the YAML's, the protocol's
            setattr(args, name, cap)
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and value > cap:
            setattr(args, name, type(value)(cap))
    return args
