"""Atomic file writes: a reader (or a rerun after kill -9) sees the old file or the new one, never half.

Each helper writes beside the target (a hidden ``.<name>.<pid>.tmp`` in the same folder), flushes it
to disk, then renames it over the target (``os.replace``, atomic on POSIX file systems).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


def _tmp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write ``path``'s new content to; renamed over ``path`` when the block exits
    without an error, removed otherwise.

    >>> with atomic_path("model.zip") as tmp:
    ...     model.save(tmp)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_path(path)
    try:
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_png(path: str | Path, fig: Any, dpi: int = 100) -> None:
    """Write the matplotlib figure ``fig`` to ``path`` as a PNG, atomically and without the software tag, so
    that the same figure gives the same bytes."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", metadata={"Software": None})


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _json_default(o: Any) -> Any:
    try:
        return float(o)
    except (TypeError, ValueError):
        return str(o)


def atomic_write_json(path: str | Path, data: Any, default: Callable[[Any], Any] = _json_default) -> None:
    """Write ``data`` as indented JSON to ``path`` atomically (numpy scalars become floats)."""
    atomic_write_text(path, json.dumps(data, indent=2, default=default))


__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_json", "atomic_write_png", "atomic_write_text"]
