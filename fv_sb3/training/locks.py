"""One owner per folder: an OS lock held for the life of a training run, a grid, a tuning trial.

:func:`folder_lock` takes ``fcntl.flock`` on ``<folder>/.lock`` without waiting and writes the holder's pid
and command line into that file. A second process asking for the same folder is refused with
:class:`FolderInUse`, one line naming the holder's pid and command. The kernel releases a flock when its
process ends, however it ends (kill -9 included), so the lock of a dead process is taken over by the next
one without any clean-up. The lock is per process: a process may hold it again (nested ``with``) while it
holds it already. Where ``fcntl`` does not exist (Windows) nothing is locked.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import sys
from collections.abc import Iterator
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

LOCK = ".lock"
"""The lock file's name in a locked folder."""

_held: dict[str, int] = {}
"""Folders this process holds (resolved path -> nesting depth)."""


class FolderInUse(RuntimeError):
    """Another running process holds the folder's lock; the message names its pid and command."""


def _holder(path: Path) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return "an unknown process"
    pid, _, command = text.partition(" ")
    return f"pid {pid} ({command})" if pid.isdigit() else "an unknown process"


@contextlib.contextmanager
def folder_lock(folder: str | Path, what: str = "folder", command: str | None = None) -> Iterator[Path]:
    """Hold ``folder``'s lock for the block (the folder must exist).

    :param what: what the folder is, for the message (``run folder``, ``grid folder``, ...)
    :param command: the holder's command line to record (default: this process's)
    :raises FolderInUse: another live process holds it
    """
    folder = Path(folder)
    key = str(folder.resolve())
    if fcntl is None or key in _held:
        _held[key] = _held.get(key, 0) + 1
        try:
            yield folder
        finally:
            _held[key] -= 1
            if not _held[key]:
                del _held[key]
        return
    path = folder / LOCK
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FolderInUse(f"{what} {folder} is in use by {_holder(path)}; wait for it to end, or choose "
                              f"another {what}") from None
        line = f"{os.getpid()} {command if command is not None else shlex.join([sys.executable, *sys.argv])}\n"
        os.ftruncate(fd, 0)
        os.pwrite(fd, line.encode("utf-8", "replace"), 0)
        _held[key] = 1
        try:
            yield folder
        finally:
            del _held[key]
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)  # released: the file names no holder
    finally:
        os.close(fd)  # closing the descriptor releases the flock


def holds(folder: str | Path) -> bool:
    """Whether this process holds ``folder``'s lock."""
    return str(Path(folder).resolve()) in _held


__all__ = ["LOCK", "FolderInUse", "folder_lock", "holds"]
