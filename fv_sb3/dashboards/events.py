"""Event files written whole from saved results: a fixed file name, wall times given by the caller.

TensorBoard reads any file whose name contains ``tfevents``; :class:`EventLog` collects events and
:meth:`EventLog.save` writes them in one file, atomically. :func:`replace_board` swaps a rebuilt board
folder in place of the old one, so that a reader (or a kill) sees the old board or the new one.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from tensorboard.compat.proto.event_pb2 import Event
from tensorboard.compat.proto.summary_pb2 import Summary
from tensorboard.summary.writer.record_writer import RecordWriter

from fv_sb3.io import atomic_write_bytes

EVENT_FILE = "events.out.tfevents.fv_sb3"
"""Name of the event file of each run of a rebuilt board."""


class _Buffer:
    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.parts.append(data)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class EventLog:
    """The events of one TensorBoard run, kept in memory until :meth:`save`.

    :param wall_time: wall time of the file's first event (seconds since the epoch)
    """

    def __init__(self, wall_time: float = 0.0) -> None:
        self.wall_time = float(wall_time)
        self.events: list[Event] = [Event(wall_time=self.wall_time, file_version="brain.Event:2")]

    def add(self, summary: Summary, step: int = 0, wall_time: float | None = None) -> None:
        """Add ``summary`` at ``step`` (wall time: the file's first one unless given)."""
        wt = self.wall_time if wall_time is None else float(wall_time)
        self.events.append(Event(wall_time=wt, step=int(step), summary=summary))

    def save(self, folder: Path) -> Path:
        """Write the events to ``folder/events.out.tfevents.fv_sb3`` (atomically); return the path."""
        buf = _Buffer()
        writer = RecordWriter(buf)
        for e in self.events:
            writer.write(e.SerializeToString(deterministic=True))
        path = Path(folder) / EVENT_FILE
        atomic_write_bytes(path, b"".join(buf.parts))
        return path


def replace_board(board: Path, runs: dict[str, EventLog]) -> Path:
    """Write ``runs`` (sub-folder name -> events) as the board folder ``board``, replacing the one there."""
    board = Path(board)
    board.parent.mkdir(parents=True, exist_ok=True)
    tmp = board.with_name(f".{board.name}.{time.time_ns()}.tmp")
    for name, log in runs.items():
        (tmp / name).mkdir(parents=True, exist_ok=True)
        log.save(tmp / name)
    old = board.with_name(f".{board.name}.{time.time_ns()}.old")
    if board.exists():
        board.rename(old)
    tmp.rename(board)
    shutil.rmtree(old, ignore_errors=True)
    return board


__all__ = ["EVENT_FILE", "EventLog", "replace_board"]
