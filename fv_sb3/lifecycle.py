"""How the suite's processes start and end, in a module that imports nothing heavy (no torch, no SB3).

A worker process (the grid's pool, the tuning's workers) runs this module's code before any other, so
that it is guarded from its first milliseconds, not after seconds of imports:

- :func:`exit_with_parent`: a worker ends when the process that started it ends (kill -9, a closed
  terminal), instead of going on with its job while a rerun redoes that job in the same folder.
- :func:`pool_worker_start`: the initializer of the grid's process pool: the guard, then the process
  settings of :func:`fv_sb3.runtime.configure_process` (which imports torch).
- :func:`run_guarded`: the target of a worker process: the guard, then the real target, unpickled only then.
- :func:`light_spawn_main`: while the block starts processes with the ``spawn`` method, they run this module
  as their main module instead of re-importing the parent's script (``experiments/ablation.py``,
  ``hpo/tune_reward.py``), whose imports take seconds.
- :func:`ignore_interrupts`: a command-line script that is ending ignores a further Ctrl-C, so that
  a second Ctrl-C while the interpreter shuts down (joining child processes, flushing logs) ends nothing
  half-way and prints no ``Exception ignored in atexit callback`` trace.
- :func:`fault_point`: a named point where the fault tests kill the process (``$FV_SB3_KILL_AT``).
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import os
import pickle
import signal
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def exit_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """End this process once the process ``parent_pid`` that started it has gone.

    ``parent_pid`` is taken by the parent before the worker starts (``os.getpid()`` there, passed in), so a
    parent that dies while the worker is still starting is seen too: the worker ends at once if its parent
    is already another process. On Linux the kernel sends the worker SIGKILL when its parent ends
    (``prctl(PR_SET_PDEATHSIG)``); elsewhere, and as a second guard, a daemon thread checks every ``poll_s``
    seconds. What the worker was writing is left as a kill -9 leaves it (atomic files, checkpoints), which
    the rerun resumes from."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the line above
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def pool_worker_start(parent_pid: int, torch_threads: int | None = 1) -> None:
    """Initializer of a worker of the grid's process pool: :func:`exit_with_parent` first, then
    :func:`fv_sb3.runtime.configure_process` (one torch thread: small networks gain nothing from more, and two
    workers on two cores stay steady)."""
    exit_with_parent(parent_pid)
    from fv_sb3.runtime import configure_process  # torch: imported once the worker is guarded

    configure_process(torch_threads=torch_threads)


def run_guarded(parent_pid: int, call: bytes) -> Any:
    """Target of a worker process: :func:`exit_with_parent`, then ``fn(*args)`` from ``call`` =
    ``pickle.dumps((fn, args))``. The call is unpickled only once the worker is guarded (unpickling imports
    the modules ``fn`` and ``args`` come from)."""
    exit_with_parent(parent_pid)
    fn, args = pickle.loads(call)
    return fn(*args)


@contextlib.contextmanager
def light_spawn_main() -> Iterator[None]:
    """Processes started with the ``spawn`` method inside the block take this module as their main module.

    A spawned child first imports its parent's main module (as ``__mp_main__``) before it runs anything
    else; for the suite's scripts that import costs seconds (torch, SB3), during which the child is not yet
    guarded by :func:`exit_with_parent`. The workers need nothing from the script: what they run lives in
    the ``fv_sb3`` package. ``__main__.__spec__`` is restored when the block ends.
    """
    main = sys.modules.get("__main__")
    if main is None:
        yield
        return
    had, previous = hasattr(main, "__spec__"), getattr(main, "__spec__", None)
    main.__spec__ = importlib.util.find_spec(__name__)
    try:
        yield
    finally:
        if had:
            main.__spec__ = previous
        else:
            del main.__spec__


def ignore_interrupts(code: int | None = 0) -> int | None:
    """Ignore SIGINT from now on (the process is ending); return ``code``, for ``sys.exit(ignore_interrupts(main()))``.

    The interpreter's shutdown runs atexit callbacks (multiprocessing joins its child processes, torch and
    logging flush); a Ctrl-C arriving then would stop one of them half-way with a ``KeyboardInterrupt``
    trace. What the script had to save is saved by the time ``main`` returns."""
    with contextlib.suppress(ValueError):  # not the main thread
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return code


FAULT_ENV = "FV_SB3_KILL_AT"
"""Environment variable naming the :func:`fault_point` at which the process kills itself (the fault tests)."""


def fault_point(name: str) -> None:
    """Kill this process with SIGKILL here when ``$FV_SB3_KILL_AT`` is ``name`` (a comma-separated list may name
    several points): the fault tests stop a run at the exact moment they check, as a kill -9 or a power cut
    would. Unset, it costs one dictionary lookup."""
    wanted = os.environ.get(FAULT_ENV)
    if wanted and name in wanted.split(","):
        os.kill(os.getpid(), signal.SIGKILL)


__all__ = ["FAULT_ENV", "exit_with_parent", "fault_point", "ignore_interrupts", "light_spawn_main", "pool_worker_start",
           "run_guarded"]
