"""The files of a training run folder, each written so that a kill at any moment leaves a usable folder.

- ``config.yml``, ``versions.json``, ``result.json``: written whole, atomically (:mod:`fv_sb3.io`).
- ``command.txt``: one line per session (the first command, then each ``--resume``), shell-quoted.
- ``.lock``: held (``fcntl.flock``) by the process training in the folder, with its pid and command
  (:mod:`fv_sb3.training.locks`): a second process is refused.
- ``progress.csv``: SB3's scalars, one row per ``logger.dump``, through :class:`ProgressCSV`, which
  appends each row in one write (SB3's ``CSVOutputFormat`` rewrites the file from its start on every
  open), rewrites the file atomically when a new column appears, and on resume keeps the rows of
  the checkpoint and drops the later ones (they belong to the part of the run that was lost).
- ``eval.csv``: the held-out evaluations, one row each (:func:`append_csv_row`, atomic).
- TensorBoard events (in the folder itself): a resumed session's writer purges the steps after the
  checkpoint (``SummaryWriter(purge_step=...)``), so TensorBoard shows each step once; its steps are env steps.

:func:`prepare_run_dir` checks the folder can be made and written before any work starts.
"""

from __future__ import annotations

import contextlib
import csv
import importlib.metadata as md
import io
import json
import platform
import shlex
import subprocess
import tempfile
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.logger import (
    Figure,
    FormatUnsupportedError,
    HParam,
    Image,
    KVWriter,
    Logger,
    TensorBoardOutputFormat,
    Video,
    filter_excluded_keys,
    make_output_format,
)
from torch.utils.tensorboard import SummaryWriter

from fv_sb3 import machine
from fv_sb3.inputs import InputError, at, read_csv
from fv_sb3.io import atomic_write_bytes, atomic_write_json, atomic_write_text
from fv_sb3.machine import machine_info
from fv_sb3.training.checkpoints import CheckpointWarning

CONFIG = "config.yml"
FINAL_MODEL = "final_model.zip"
COMMAND = "command.txt"
VERSIONS = "versions.json"
PROGRESS = "progress.csv"
EVAL_CSV = "eval.csv"
RESULT = "result.json"
VERSION_PACKAGES = ("fv_sb3", "torch", "stable-baselines3", "sb3-contrib", "gymnasium", "pettingzoo", "supersuit", "numpy")


class RunDirError(ValueError):
    """The run folder cannot be made or written."""


class RunFileError(InputError):
    """A file of a run folder that cannot be read back (empty, truncated, not UTF-8, not CSV); the message
    names it, in one line."""


def prepare_run_dir(run_dir: str | Path, option: str = "run_dir") -> Path:
    """Make ``run_dir`` (and its parents) and check a file can be written in it.

    :raises RunDirError: naming ``option``, the folder and why (a file in the way, no permission, ...)
    """
    path = Path(run_dir)
    for parent in (path, *path.parents):
        if parent.exists() and not parent.is_dir():
            raise RunDirError(f"{option}={str(path)!r}: {parent} is a file, not a folder; choose another {option}")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-check-"):
            pass
    except OSError as exc:
        raise RunDirError(f"{option}={str(path)!r}: the folder cannot be made or written there ({exc.strerror or exc}); "
                          "choose a writable folder") from None
    return path


# ---- config, command, versions ---------------------------------------------------------------------


def write_config(run_dir: Path, train: Mapping[str, Any], hyperparams: Mapping[str, Any]) -> None:
    """``config.yml``: the run's options (``train:``) and its resolved hyperparameters (``hyperparams:``)."""
    atomic_write_text(run_dir / CONFIG, yaml.safe_dump({"train": dict(train), "hyperparams": dict(hyperparams)}, sort_keys=False))


def append_command(run_dir: Path, command: Sequence[str]) -> None:
    """Add a session's command line to ``command.txt`` (one line, one write), each argument quoted as a shell
    needs it (``shlex.join``), so that the line pastes back into a terminal."""
    with (run_dir / COMMAND).open("a", encoding="utf-8") as f:
        f.write(shlex.join(str(c) for c in command) + "\n")


def versions() -> dict[str, Any]:
    """Python, the platform, the suite's packages, the git commit of the code, and the machine: its CPU and
    the math libraries' state in this process (:func:`fv_sb3.machine.machine_info`)."""
    out: dict[str, Any] = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in VERSION_PACKAGES:
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    try:
        out["git_commit"] = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=5
        ).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        out["git_commit"] = "unknown"
    out["machine"] = machine_info()
    return out


def write_versions(run_dir: Path) -> None:
    atomic_write_json(run_dir / VERSIONS, versions())


def write_result(run_dir: Path, result: Mapping[str, Any]) -> None:
    atomic_write_json(run_dir / RESULT, dict(result))


# ---- CSV files -------------------------------------------------------------------------------------


def _lines(path: Path) -> list[str]:
    """The lines of ``path`` with their own line ends (``eval.csv`` has the csv module's ``\\r\\n``)."""
    if not path.exists():
        return []
    with path.open(encoding="utf-8", newline="") as f:
        return f.read().splitlines(keepends=True)


def append_csv_row(path: Path, row: Mapping[str, Any]) -> None:
    """Add ``row`` to the CSV ``path`` (a header first if the file is new), rewriting it atomically:
    a kill leaves the file with or without the row, never half of it. For small files (``eval.csv``)."""
    buf = io.StringIO()
    old = path.read_bytes() if path.exists() else b""
    w = csv.DictWriter(buf, fieldnames=list(row))
    if not old:
        w.writeheader()
    w.writerow(dict(row))
    atomic_write_bytes(path, old + buf.getvalue().encode("utf-8"))


def read_eval_csv(path: str | Path, columns: Sequence[str] = ()) -> list[dict[str, float]]:
    """The rows of an ``eval.csv`` (or any numeric CSV of a run), every value checked
    (:func:`fv_sb3.inputs.read_csv`).

    :param columns: columns the file must have (besides ``env_steps``)
    :raises RunFileError: naming the file and what is wrong: empty, not UTF-8, a column missing, a row cut short
        or too long (a truncated write), a value that is not a number
    :raises FileNotFoundError: the file does not exist
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    table = read_csv(path, str(path), ("env_steps", *columns), "one row per evaluation (the file is garbled)", RunFileError)
    rows = []
    for line, row in table.rows:
        try:
            rows.append({k: float(v) for k, v in zip(table.header, row, strict=True)})
        except ValueError:
            bad = next(v for v in row if not _is_number(v))
            raise RunFileError(f"{at(str(path), line)}: {bad[:40]!r} is not a number") from None
    return rows


def _is_number(value: str) -> bool:
    try:
        float(value)
    except ValueError:
        return False
    return True


def keep_csv_rows(path: Path, rows: int, what: str = "") -> None:
    """Keep the header and the first ``rows`` data rows of the CSV ``path`` (atomically); warn if it has fewer."""
    if not rows:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        return
    lines = _lines(path)
    if len(lines) - 1 < rows:
        warnings.warn(f"{path} has {max(len(lines) - 1, 0)} rows, the checkpoint counted {rows}{what}: "
                      "the rows missing are not rewritten", stacklevel=2)
    atomic_write_text(path, "".join(lines[: rows + 1]))


class ProgressCSV(KVWriter):
    """``progress.csv`` written as SB3's ``CSVOutputFormat`` writes it (same columns, same values),
    but appended one row per write and resumable.

    :param path: the CSV file
    :param keys: the columns (a resumed session: the checkpoint's)
    :param rows: data rows to keep from the existing file (a resumed session: the checkpoint's); 0 starts anew
    """

    separator = ","
    quotechar = '"'

    def __init__(self, path: str | Path, keys: Sequence[str] = (), rows: int = 0) -> None:
        self.path = Path(path)
        self.keys: list[str] = list(keys)
        self.rows = 0
        kept = self._read_rows(rows) if rows else []
        self._rewrite(kept)
        self.rows = len(kept)
        self.file = self.path.open("a", encoding="utf-8", newline="")

    def _read_rows(self, rows: int) -> list[list[str]]:
        try:
            with self.path.open(encoding="utf-8", newline="") as f:
                table = list(csv.reader(f))
        except (UnicodeDecodeError, csv.Error) as exc:
            raise RunFileError(f"{self.path}: not a readable CSV ({type(exc).__name__}: {str(exc)[:80]}); resume needs "
                               "the run's progress.csv") from None
        if not table:
            raise ValueError(f"{self.path} is empty, the checkpoint counted {rows} rows: resume needs the run's progress.csv")
        header, data = table[0], table[1 : rows + 1]
        if len(data) < rows:
            warnings.warn(f"{self.path} has {len(data)} rows, the checkpoint counted {rows}: "
                          "the rows missing are not rewritten", stacklevel=3)
        index = {k: i for i, k in enumerate(header)}
        return [[r[index[k]] if k in index and index[k] < len(r) else "" for k in self.keys] for r in data]

    def _format(self, value: Any) -> str:
        """A value as SB3's ``CSVOutputFormat`` writes it."""
        for kind, name in ((Video, "video"), (Figure, "figure"), (Image, "image"), (HParam, "hparam")):
            if isinstance(value, kind):
                raise FormatUnsupportedError(["csv"], name)
        if isinstance(value, str):
            return self.quotechar + value.replace(self.quotechar, self.quotechar * 2) + self.quotechar
        return "" if value is None else str(value)

    def _rewrite(self, rows: list[list[str]]) -> None:
        def field(v: str) -> str:  # values as read back by csv.reader: quote those that need it
            return self._format(v) if any(c in v for c in (self.separator, self.quotechar, "\n")) else v

        lines = [self.separator.join(self.keys) + "\n"] if self.keys else []
        lines += [self.separator.join(field(v) for v in r) + "\n" for r in rows]
        atomic_write_text(self.path, "".join(lines))

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        key_values = filter_excluded_keys(key_values, key_excluded, "csv")
        extra = [k for k in key_values if k not in self.keys]
        if extra:  # a new column: the whole file again, atomically, the old rows padded
            self.file.close()
            with self.path.open(encoding="utf-8", newline="") as f:
                table = list(csv.reader(f))
            self.keys += extra
            self._rewrite([r + [""] * (len(self.keys) - len(r)) for r in table[1:]])
            self.file = self.path.open("a", encoding="utf-8", newline="")
        line = self.separator.join(self._format(key_values.get(k)) for k in self.keys) + "\n"
        self.file.write(line)  # one write: a kill leaves whole rows (a resume drops the ones after its checkpoint)
        self.file.flush()
        self.rows += 1

    def close(self) -> None:
        self.file.close()


class PurgingTensorBoardFormat(TensorBoardOutputFormat):
    """SB3's TensorBoard output indexed by env steps, as ``eval.csv`` and the grid's board are: SB3 logs at its
    timesteps, ``agents_per_step`` of them per env step (the drones of a parameter-shared policy; 1 for a
    centralized one). Its writer hides the events at or after ``purge_step`` (env steps) written by an earlier
    session (``SummaryWriter(purge_step=...)``): a resumed run's curves have each step once."""

    def __init__(self, folder: str, purge_step: int | None = None, agents_per_step: int = 1) -> None:
        self.writer = SummaryWriter(log_dir=folder, purge_step=purge_step)
        self.agents_per_step = max(1, int(agents_per_step))
        self._is_closed = False

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        super().write(key_values, key_excluded, step // self.agents_per_step)


class RunLogger(Logger):
    """SB3's ``Logger`` whose ``time/iterations`` counts the run's PPO iterations, not this invocation's
    (SB3's ``learn`` counts from 1 in each call)."""

    iteration_offset: int = 0

    def record(self, key: str, value: Any, exclude: str | tuple[str, ...] | None = None) -> None:
        if key == "time/iterations" and self.iteration_offset:
            value = value + self.iteration_offset
        super().record(key, value, exclude)

    @property
    def progress(self) -> ProgressCSV | None:
        return next((f for f in self.output_formats if isinstance(f, ProgressCSV)), None)

    def get_state(self) -> dict[str, Any]:
        """The values recorded but not yet dumped, and ``progress.csv``'s columns and rows."""
        csv_out = self.progress
        return {
            "name_to_value": dict(self.name_to_value),
            "name_to_count": dict(self.name_to_count),
            "name_to_excluded": dict(self.name_to_excluded),
            "csv_keys": list(csv_out.keys) if csv_out else [],
            "csv_rows": csv_out.rows if csv_out else 0,
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        self.name_to_value.clear()
        self.name_to_value.update(state["name_to_value"])
        self.name_to_count.clear()
        self.name_to_count.update(state["name_to_count"])
        self.name_to_excluded.clear()
        self.name_to_excluded.update(state["name_to_excluded"])


def make_logger(run_dir: Path, tensorboard: bool, stdout: bool, resume: Mapping[str, Any] | None = None,
                timesteps: int = 0, agents_per_step: int = 1) -> RunLogger:
    """The run's logger: ``progress.csv`` (:class:`ProgressCSV`), TensorBoard events, stdout tables.

    :param resume: the checkpoint's logger state (:meth:`RunLogger.get_state`): the CSV keeps its rows,
        the pending values are restored, TensorBoard purges the steps after ``timesteps``
    :param agents_per_step: SB3 timesteps per env step; TensorBoard's events are indexed by env steps
    """
    formats: list[KVWriter] = [ProgressCSV(run_dir / PROGRESS, resume["csv_keys"], resume["csv_rows"])
                               if resume else ProgressCSV(run_dir / PROGRESS)]
    if tensorboard:
        formats.append(PurgingTensorBoardFormat(str(run_dir), purge_step=timesteps // agents_per_step + 1 if resume else None,
                                                agents_per_step=agents_per_step))
    if stdout:
        formats.append(make_output_format("stdout", str(run_dir)))
    logger = RunLogger(folder=str(run_dir), output_formats=formats)
    if resume:
        logger.set_state(resume)
    return logger


__all__ = [
    "COMMAND", "CONFIG", "EVAL_CSV", "FINAL_MODEL", "PROGRESS", "RESULT", "VERSIONS", "ProgressCSV", "PurgingTensorBoardFormat",
    "RunDirError", "RunFileError", "RunLogger", "append_command", "append_csv_row", "keep_csv_rows", "make_logger",
    "prepare_run_dir", "read_eval_csv",
    "check_math_mode_of", "check_versions", "versions", "write_config", "write_result", "write_versions",
]


def check_math_mode_of(run_dir: Path) -> None:
    """Refuse to resume a run in another math mode than the one it started in (its ``versions.json``)."""
    try:
        first = json.loads((run_dir / VERSIONS).read_text(encoding="utf-8"))
        started = str((first.get("machine") or {}).get("math_mode", "fast"))
    except (OSError, ValueError, AttributeError):
        return
    now = machine.math_mode()
    if started != now:
        how = (f"add {machine.FLAG} (or set {machine.SWITCH}=1)" if started == "portable"
               else f"drop {machine.FLAG} and unset {machine.SWITCH}")
        raise ValueError(f"{run_dir} was trained in the {started} math mode and this process runs in the {now} one: "
                         f"to resume it exactly, {how}")


def check_versions(run_dir: Path) -> None:
    """Warn when the packages that decide what is learned differ from the run's first session's."""
    try:
        first = json.loads((run_dir / VERSIONS).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    now = versions()
    changed = [f"{k} {first.get(k)} -> {now[k]}" for k in ("torch", "stable-baselines3", "sb3-contrib", "numpy", "git_commit")
               if k in first and first.get(k) != now.get(k)]
    if changed:
        warnings.warn(f"{run_dir} was started with other versions ({'; '.join(changed)}): the resumed run may not "
                      "learn exactly what the uninterrupted one would have", CheckpointWarning, stacklevel=3)
