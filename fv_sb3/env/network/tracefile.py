"""Recorded link states: the CSV format that ``network_model: trace`` replays, and its reader.

A trace file is UTF-8 CSV. Lines starting with ``#`` (a provenance note, say) and blank lines are
skipped; the first other line is the header, which names at least the columns
``step,drone,bandwidth_mbps,latency_ms,loss`` in any order (other columns are ignored). Then one
row per step and drone:

- ``step``: integers 0, 1, 2, ... in order, without gaps or repeats;
- ``drone``: within each step the drones ``0, 1, ..., D-1`` in order, the same D for every step;
- ``bandwidth_mbps`` >= 0 (Mbit/s), ``latency_ms`` >= 0 (ms), ``loss`` in [0, 1]: finite numbers.

The reader refuses anything else with a :class:`TraceFileError` naming the file, the line and what is
wrong. It caches what it read by path, modification time and size.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fv_sb3.inputs import InputError, at, read_csv
from fv_sb3.io import atomic_write_text

COLUMNS = ("step", "drone", "bandwidth_mbps", "latency_ms", "loss")
"""The columns a trace file must have."""

DRONE_RULE = "a trace holds drones 0..D-1 with D <= n_drones, and env drone i replays trace drone i mod D"
"""How the env maps its drones onto a trace's."""


class TraceFileError(InputError):
    """A trace file that cannot be read or does not follow the format."""


@dataclass(frozen=True)
class TraceData:
    """A trace read from a file: arrays of shape (steps, drones), read-only."""

    path: str
    bandwidth: np.ndarray
    """Mbit/s"""
    latency: np.ndarray
    """ms"""
    loss: np.ndarray
    """loss rate in [0, 1]"""
    drone_lines: tuple[int, ...]
    """line of the file where each drone index first appears"""

    @property
    def n_steps(self) -> int:
        return int(self.bandwidth.shape[0])

    @property
    def n_drones(self) -> int:
        return int(self.bandwidth.shape[1])


_CACHE: dict[tuple[str, int, int], TraceData] = {}


def read_trace(path: str | os.PathLike[str]) -> TraceData:
    """Read and check a trace file (format in this module's docstring); raise :class:`TraceFileError`."""
    p = Path(path)
    where = f"network_trace file {str(path)!r}"
    try:
        st = p.stat()
    except OSError:
        raise TraceFileError(f"{where} does not exist: give a CSV file with columns {','.join(COLUMNS)}") from None
    if not p.is_file():
        raise TraceFileError(f"{where} is not a file: give a CSV file with columns {','.join(COLUMNS)}")
    key = (str(p.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _CACHE:
        _CACHE[key] = _parse(p, where)
    return _CACHE[key]


def _parse(p: Path, where: str) -> TraceData:
    table = read_csv(p, where, COLUMNS, "one row per step and drone", TraceFileError, comments=True)
    header = {c: table.column(c) for c in COLUMNS}

    def fail(line: int, what: str) -> TraceFileError:
        return TraceFileError(f"{at(where, line)}: {what}")

    rows: list[tuple[float, float, float]] = []
    drone_lines: list[int] = []
    n_drones: int | None = None  # drones per step, known once step 0 is complete
    step, expected = 0, 0  # the step being read and the drone its next row must name
    for number, fields in table.rows:
        st, dr, bw, lat, loss = _row(fields, header, number, fail)
        if st != step and not (st == step + 1 and rows):
            if not rows:
                raise fail(number, f"the first row has step={st}: steps must start at 0 and run 0, 1, 2, ...")
            kind = "repeats or goes back" if st <= step else "skips"
            raise fail(number, f"step={st} after step {step} {kind}: steps must run 0, 1, 2, ... without gaps or repeats")
        if st == step + 1:  # a new step: the previous one must be complete
            if n_drones is None:
                n_drones = expected
            if expected != n_drones:
                raise fail(number, f"step {step} lists drones 0..{expected - 1}, step 0 lists 0..{n_drones - 1}: "
                                   "every step must list the same drones")
            step, expected = st, 0
        _check_drone(dr, st, expected, n_drones, number, fail)
        if st == 0:
            drone_lines.append(number)
        rows.append((bw, lat, loss))
        expected += 1
    if n_drones is not None and expected != n_drones:
        raise TraceFileError(f"{where}: the last step, {step}, lists drones 0..{expected - 1}, step 0 lists "
                             f"0..{n_drones - 1}: every step must list the same drones")
    d = n_drones if n_drones is not None else expected
    arr = np.array(rows, dtype=np.float64).reshape(step + 1, d, 3)
    cols = []
    for k in range(3):
        a = np.ascontiguousarray(arr[:, :, k])
        a.flags.writeable = False
        cols.append(a)
    return TraceData(str(p), cols[0], cols[1], cols[2], tuple(drone_lines))


def _check_drone(dr: int, st: int, expected: int, n_drones: int | None, number: int, fail: Any) -> None:
    """The row's drone is the one due at this place of its step."""
    if n_drones is not None and dr >= n_drones:
        raise fail(number, f"drone {dr} at step {st}, but step 0 lists drones 0..{n_drones - 1} only: "
                           "every step must list the same drones")
    if dr < expected:
        raise fail(number, f"drone {dr} of step {st} is given twice: list each drone once per step, in order 0, 1, ...")
    if dr != expected:
        raise fail(number, f"drone {dr} of step {st} comes where drone {expected} was due: "
                           "list drones 0, 1, ..., D-1 in order in every step")


def _row(fields: list[str], header: dict[str, int], number: int, fail: Any) -> tuple[int, int, float, float, float]:
    """``(step, drone, bandwidth, latency, loss)`` of one row, each value checked against its range."""
    st, dr = (_integer(fields[header[c]], c, fail, number) for c in ("step", "drone"))
    bw, lat, loss = (_number(fields[header[c]], c, fail, number) for c in COLUMNS[2:])
    if bw < 0:
        raise fail(number, f"bandwidth_mbps={fields[header['bandwidth_mbps']]} is negative: allowed a bandwidth >= 0")
    if lat < 0:
        raise fail(number, f"latency_ms={fields[header['latency_ms']]} is negative: allowed a latency >= 0")
    if not 0.0 <= loss <= 1.0:
        raise fail(number, f"loss={fields[header['loss']]} is outside [0, 1]: allowed a loss rate in [0, 1]")
    if dr < 0:
        raise fail(number, f"drone={dr} is negative: drones are indices 0, 1, ... ({DRONE_RULE})")
    return st, dr, bw, lat, loss


def _integer(text: str, column: str, fail, line: int) -> int:
    try:
        return int(text)
    except ValueError:
        raise fail(line, f"{column}={text!r} is not an integer") from None


def _number(text: str, column: str, fail, line: int) -> float:
    try:
        v = float(text)
    except ValueError:
        raise fail(line, f"{column}={text!r} is not a number") from None
    if not math.isfinite(v):
        raise fail(line, f"{column}={text!r} is not a finite number")
    return v


def write_trace(path: str | os.PathLike[str], bandwidth: np.ndarray, latency: np.ndarray, loss: np.ndarray,
                comment: str = "", decimals: int = 4) -> str:
    """The CSV text of a trace (arrays of shape (steps, drones)), with ``comment`` as ``#`` lines on top;
    written atomically to ``path``. Values are rounded to ``decimals``, so reading the file back gives
    the written values exactly. Returns the text."""
    lines = [f"# {c}".rstrip() for c in comment.splitlines()]
    lines.append(",".join(COLUMNS))
    steps, drones = np.shape(bandwidth)
    for t in range(steps):
        for i in range(drones):
            lines.append(f"{t},{i},{bandwidth[t, i]:.{decimals}f},{latency[t, i]:.{decimals}f},{loss[t, i]:.{decimals}f}")
    text = "\n".join(lines) + "\n"
    atomic_write_text(Path(path), text)
    return text
