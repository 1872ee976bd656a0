"""One loop that schedules jobs, whatever executes them: in this process, a process pool, or Ray.

:func:`run_tasks` keeps the jobs that wait for another (a generalization cell waits for its training)
until that one is done, fails the jobs whose dependency failed or is missing, submits the ready jobs
while the executor has a free slot, and hands each outcome to the caller's :class:`Book`. An executor
only knows how to start one job and how to wait for some:

- :class:`SerialExecutor`: runs each job in this process as it is submitted (tests, debugging);
- :class:`PoolExecutor`: a spawn-context process pool, ``n_jobs`` jobs in flight;
- ``fv_sb3.launch.ray_tasks.RayExecutor``: one Ray task per job (``--launcher ray``).

The grid (``fv_sb3.study.grid.run_grid``), the comparison (:func:`map_tasks`) and tuning's worker loops
(``fv_sb3.tuning.study.run_study``, whose executors are its worker processes or Ray tasks) all run here.
An executor's ``wait`` may also return no handle after a while, so that the loop asks the book again
which jobs are ready (tuning's later worker loops start once the first took the enqueued trials).

A job whose inputs cannot be read (``OSError`` while submitting) or whose execution raises is recorded
as failed and the others go on; Ctrl-C cancels what is pending, lets the running jobs stop cleanly
(a training saves its checkpoint) and re-raises ``KeyboardInterrupt``. :func:`map_tasks` runs
independent calls through the same loop and returns their results in order.

This module imports no other module of the package.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Generic, Protocol, TypeVar

__all__ = ["Book", "Executor", "MapBook", "PoolExecutor", "SerialExecutor", "TaskFailed", "map_tasks", "run_tasks"]

T = TypeVar("T")


class TaskFailed(Exception):
    """An executor's word that a job failed where it ran: ``why`` is recorded, ``detail`` printed."""

    def __init__(self, why: str, detail: str | None = None) -> None:
        super().__init__(why)
        self.why = why
        self.detail = detail if detail is not None else why


class Executor(Protocol):
    """Starts jobs and waits for them. ``slots``: jobs in flight at most (None: as many as are ready)."""

    slots: int | None

    def submit(self, task: Any) -> Any:
        """Start ``task``; return a handle. May raise ``OSError`` (its inputs could not be read)."""

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        """Block until at least one of ``handles`` is done, or a polling interval passed; return the done ones."""

    def result(self, handle: Any, task: Any) -> Any:
        """The done job's result; raises what the job raised, or :class:`TaskFailed`."""

    def cancel(self, running: Mapping[Any, Any], book: Book) -> None:
        """After Ctrl-C: stop the running jobs (``handle -> task``), keeping what they saved."""

    def close(self) -> None:
        """Release the workers (the loop is over)."""


class Book(Protocol):
    """The caller's bookkeeping: which job may start, and what to do with each outcome."""

    def label(self, task: Any) -> str: ...

    def blocked(self, task: Any) -> str | None:
        """Why ``task`` can never run (its dependency failed), else None."""

    def unreachable(self, task: Any) -> str:
        """Why ``task`` waits for nothing that runs (its dependency is not among the jobs, nor finished)."""

    def ready(self, task: Any) -> bool: ...

    def start(self, task: Any) -> None: ...

    def fail(self, task: Any, why: str) -> None: ...

    def account(self, task: Any, result: Any) -> None:
        """A job's result; raising ``KeyboardInterrupt`` here stops the loop as Ctrl-C does."""

    def interrupted(self) -> None: ...


def _submit_ready(waiting: list[Any], running: dict[Any, Any], executor: Executor, book: Book) -> None:
    for task in list(waiting):
        if executor.slots is not None and len(running) >= executor.slots:
            return  # a Ctrl-C then has little to cancel, and the order is kept
        why = book.blocked(task)
        if why is not None:
            waiting.remove(task)
            book.fail(task, why)
        elif book.ready(task):
            waiting.remove(task)
            book.start(task)
            try:
                running[executor.submit(task)] = task
            except OSError as exc:
                book.fail(task, f"{type(exc).__name__}: {exc}")


def _collect(handle: Any, task: Any, executor: Executor, book: Book) -> None:
    try:
        res = executor.result(handle, task)
    except KeyboardInterrupt:
        raise
    except TaskFailed as exc:
        book.fail(task, exc.why)
        print(f"job {book.label(task)} failed: {exc.detail}", file=sys.stderr)
        return
    except BaseException as exc:  # noqa: BLE001 - a failing job must not stop the others
        book.fail(task, f"{type(exc).__name__}: {exc}")
        print(f"job {book.label(task)} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return
    book.account(task, res)


def run_tasks(tasks: Sequence[Any], executor: Executor, book: Book) -> None:
    """Run ``tasks`` through ``executor`` in their order as their dependencies allow (see the module docstring).

    :raises KeyboardInterrupt: Ctrl-C, or a job's result said it was interrupted; the executor cancelled the rest
    """
    waiting = list(tasks)
    running: dict[Any, Any] = {}
    try:
        while waiting or running:
            _submit_ready(waiting, running, executor, book)
            if not running:
                for task in waiting:
                    book.fail(task, book.blocked(task) or book.unreachable(task))
                break
            for handle in executor.wait(list(running)):
                _collect(handle, running.pop(handle), executor, book)
    except KeyboardInterrupt:
        book.interrupted()
        executor.cancel(running, book)
        raise
    finally:
        executor.close()


class SerialExecutor:
    """Runs ``fn(task)`` in this process as the task is submitted; one job at a time."""

    slots: int | None = 1

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn

    def submit(self, task: Any) -> Any:
        handle: Future = Future()
        try:
            handle.set_result(self.fn(task))
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # noqa: BLE001 - handed to the loop, which records it
            handle.set_exception(exc)
        return handle

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        return list(handles)

    def result(self, handle: Any, task: Any) -> Any:
        return handle.result()

    def cancel(self, running: Mapping[Any, Any], book: Book) -> None:
        pass

    def close(self) -> None:
        pass


class PoolExecutor:
    """``fn(task)`` in ``n_jobs`` spawned worker processes (each set up by ``initializer``; a fresh one after
    ``max_tasks_per_child`` tasks), ``n_jobs`` in flight."""

    def __init__(self, fn: Callable[..., Any], n_jobs: int, initializer: Callable[..., None] | None = None,
                 max_tasks_per_child: int | None = None, initargs: tuple[Any, ...] = ()) -> None:
        self.fn = fn
        self.slots: int | None = n_jobs
        fresh: dict[str, Any] = {}
        if max_tasks_per_child is not None and sys.version_info >= (3, 11):  # Python 3.10 reuses its workers
            fresh["max_tasks_per_child"] = max_tasks_per_child
        self.pool = ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp.get_context("spawn"), initializer=initializer,
                                        initargs=initargs, **fresh)

    def submit(self, task: Any) -> Any:
        return self.pool.submit(self.fn, task)

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = wait(list(handles), return_when=FIRST_COMPLETED)
        return [h for h in handles if h in done]

    def result(self, handle: Any, task: Any) -> Any:
        return handle.result()

    def cancel(self, running: Mapping[Any, Any], book: Book) -> None:
        # the workers got the same SIGINT: a training saves a checkpoint and returns; wait for them
        self.pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        self.pool.shutdown(wait=True)


class MapBook(Generic[T]):
    """Bookkeeping of independent calls: each result kept under its task's position; failures collected."""

    def __init__(self, tasks: Sequence[T], label: Callable[[T], str] = str) -> None:
        self._index = {id(t): i for i, t in enumerate(tasks)}
        self._label = label
        self.results: list[Any] = [None] * len(tasks)
        self.failed: dict[str, str] = {}

    def label(self, task: T) -> str:
        return self._label(task)

    def blocked(self, task: T) -> str | None:
        return None

    def unreachable(self, task: T) -> str:
        return "unreachable"

    def ready(self, task: T) -> bool:
        return True

    def start(self, task: T) -> None:
        pass

    def fail(self, task: T, why: str) -> None:
        self.failed[self._label(task)] = why

    def account(self, task: T, result: Any) -> None:
        self.results[self._index[id(task)]] = result

    def interrupted(self) -> None:
        pass


def map_tasks(fn: Callable[[T], Any], tasks: Sequence[T], executor: Executor | None = None,
              label: Callable[[T], str] = str) -> list[Any]:
    """``[fn(t) for t in tasks]`` through :func:`run_tasks` (default: :class:`SerialExecutor`), results in order.

    :raises RuntimeError: a call failed (each failure named, one per line)
    """
    book: MapBook[T] = MapBook(tasks, label)
    run_tasks(tasks, executor or SerialExecutor(fn), book)
    if book.failed:
        raise RuntimeError("; ".join(f"{k}: {v}" for k, v in book.failed.items()))
    return book.results
