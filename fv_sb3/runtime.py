"""Process settings the suite changes, each set and restored in one place, to its previous value.

- :func:`torch_threads`: torch's intra-op thread count for a block (training runs use one thread: small
  networks gain nothing from more, and the timings stay steady).
- :func:`flush_denormal`: the CPU flushes denormal floats to zero for a block (the fast path's
  ``learn``; see :class:`fv_sb3.marl.fast.FastOnPolicyMixin`).
- :func:`configure_process`: what the suite's own processes (its command-line entry points, the ablation's
  and the tuning's worker pools, the benchmarks) set once, for their whole life: torch's threads and
  :func:`keep_freed_memory`. glibc's allocator settings cannot be read back, so they are never changed
  in a process the suite does not own.

How processes start and end (a worker that ends with its parent, the fault tests' kill points) lives in
:mod:`fv_sb3.lifecycle`, which imports no torch: a worker runs it first.

Library calls such as :func:`fv_sb3.training.session.train` leave the caller's process as they found it.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
from collections.abc import Iterator

import torch as th


def denormals_flushed() -> bool:
    """Whether this thread's CPU flushes denormal results to zero (torch has no getter: a probe)."""
    return bool((th.tensor([1e-30]) * th.tensor([1e-10])).item() == 0.0)


@contextlib.contextmanager
def flush_denormal(enabled: bool = True) -> Iterator[bool]:
    """Flush denormal floats (magnitude < 1.2e-38) to zero inside the block, then restore the previous mode.

    :return: (as the ``with`` target) whether flushing is on inside the block (False where the CPU cannot)
    """
    previous = denormals_flushed()
    active = bool(th.set_flush_denormal(True)) if enabled else (th.set_flush_denormal(False) and False)
    try:
        yield active
    finally:
        th.set_flush_denormal(previous)


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads (None: leave it), then restore the previous count."""
    previous = th.get_num_threads()
    if n is not None:
        th.set_num_threads(n)
    try:
        yield
    finally:
        if n is not None:
            th.set_num_threads(previous)


_MMAP_THRESHOLD_BYTES = 32 << 20  # glibc's documented maximum on 64-bit
_TRIM_THRESHOLD_BYTES = 1 << 30
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # <malloc.h>


def keep_freed_memory() -> bool:
    """Ask glibc's allocator to keep freed memory in its heap instead of handing it back to the OS.

    A PPO update frees and allocates the same few 100-300 KB tensors thousands of times a second; by
    default glibc serves blocks above 128 KB with fresh ``mmap`` pages, so each allocation starts with
    page faults. Process-wide and not restorable: only :func:`configure_process` calls it. Up to 1 GiB of
    freed memory may stay resident.

    :return: False where the C library is not glibc (nothing is changed)
    """
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES))


def configure_process(torch_threads: int | None = None) -> None:
    """What the suite's own processes set once at start: :func:`keep_freed_memory`, and torch's threads if given."""
    keep_freed_memory()
    if torch_threads is not None:
        os.environ.setdefault("OMP_NUM_THREADS", str(torch_threads))
        th.set_num_threads(torch_threads)


__all__ = ["configure_process", "denormals_flushed", "flush_denormal", "keep_freed_memory", "torch_threads"]
