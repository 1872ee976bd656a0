"""Settings of the suite's own processes: the CLI scripts and the ablation and tuning workers.

Library calls such as :func:`fv_sb3.train.train` leave the caller's process as they found it; only the
entry points this suite owns call :func:`configure_process`.
"""

from __future__ import annotations

_MMAP_THRESHOLD_BYTES = 32 << 20  # glibc's documented maximum on 64-bit
_TRIM_THRESHOLD_BYTES = 1 << 30


def keep_freed_memory() -> bool:
    """Ask glibc's allocator to reuse freed memory instead of handing it back to the OS.

    A PPO update frees and re-allocates the same few 100-300 KB tensors thousands of times a second.
    By default glibc serves blocks above 128 KB with fresh ``mmap`` pages, so each of those
    allocations starts with page faults. Served from the heap instead, an update takes ~4% less time
    here (an A/B in one process, toggling the setting between updates); no result changes. The cost
    is that up to 1 GiB of freed memory may stay resident.

    :return: False where the C library is not glibc (nothing is changed)
    """
    import ctypes

    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # <malloc.h>
    return bool(mallopt(m_mmap_threshold, _MMAP_THRESHOLD_BYTES)) and bool(mallopt(m_trim_threshold, _TRIM_THRESHOLD_BYTES))


def configure_process(torch_threads: int | None = None) -> None:
    """What the suite's entry points and workers set once at start: the allocator, and torch's threads if given."""
    keep_freed_memory()
    if torch_threads is not None:
        import os

        os.environ.setdefault("OMP_NUM_THREADS", str(torch_threads))
        import torch as th

        th.set_num_threads(torch_threads)


__all__ = ["configure_process", "keep_freed_memory"]
