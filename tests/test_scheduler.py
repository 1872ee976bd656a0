"""The one scheduling loop: dependencies, failures, slots, interrupts, the same outcome on each executor."""

from __future__ import annotations

import pytest

from fv_sb3.scheduler import MapBook, PoolExecutor, SerialExecutor, TaskFailed, map_tasks, run_tasks


class DepBook(MapBook):
    """Tasks are (name, dependency or None); a dependency is ready once it finished."""

    def __init__(self, tasks):
        super().__init__(tasks, label=lambda t: t[0])
        self.names = {t[0] for t in tasks}
        self.done: set[str] = set()
        self.order: list[str] = []

    def blocked(self, t):
        return f"dependency {t[1]} did not finish" if t[1] in self.failed else None

    def unreachable(self, t):
        return f"dependency {t[1]} is missing"

    def ready(self, t):
        return t[1] is None or t[1] in self.done

    def start(self, t):
        self.order.append(t[0])

    def account(self, t, result):
        super().account(t, result)
        self.done.add(t[0])


def _run(t):
    if t[0].startswith("bad"):
        raise ValueError(f"{t[0]} broke")
    return t[0].upper()


def _square(x: int) -> int:
    return x * x


def test_a_task_waits_for_its_dependency_and_a_failure_blocks_its_dependents(capsys):
    tasks = [("b", "a"), ("a", None), ("bad", None), ("c", "bad"), ("d", "nowhere")]
    book = DepBook(tasks)
    run_tasks(tasks, SerialExecutor(_run), book)
    assert book.order == ["a", "b", "bad"]
    assert book.results == ["B", "A", None, None, None]
    assert book.failed == {"bad": "ValueError: bad broke", "c": "dependency bad did not finish",
                           "d": "dependency nowhere is missing"}
    assert "job bad failed: ValueError: bad broke" in capsys.readouterr().err


class Unreadable(SerialExecutor):
    def submit(self, task):
        if task[0] == "x":
            raise OSError("input gone")
        return super().submit(task)


def test_an_input_that_cannot_be_read_fails_that_task_alone():
    tasks = [("x", None), ("y", None)]
    book = DepBook(tasks)
    run_tasks(tasks, Unreadable(_run), book)
    assert book.failed == {"x": "OSError: input gone"} and book.results == [None, "Y"]


class Counting(SerialExecutor):
    """Holds its handles until waited on, to see how many are in flight."""

    slots = 2

    def __init__(self, fn):
        super().__init__(fn)
        self.in_flight: list[int] = []

    def wait(self, handles):
        self.in_flight.append(len(handles))
        return [handles[0]]


def test_the_loop_keeps_at_most_the_executors_slots_in_flight():
    tasks = [(f"t{i}", None) for i in range(5)]
    ex = Counting(_run)
    run_tasks(tasks, ex, DepBook(tasks))
    assert max(ex.in_flight) == 2


class Failing(SerialExecutor):
    def result(self, handle, task):
        raise TaskFailed("lost", "lost on node 1")


def test_an_executors_failure_is_recorded_with_its_reason_and_printed_with_its_detail(capsys):
    book = DepBook([("a", None)])
    run_tasks([("a", None)], Failing(_run), book)
    assert book.failed == {"a": "lost"} and "job a failed: lost on node 1" in capsys.readouterr().err


def test_an_interrupt_cancels_and_reraises():
    class Stop(DepBook):
        def account(self, t, result):
            raise KeyboardInterrupt

    seen = []

    class Cancelling(SerialExecutor):
        def cancel(self, running, book):
            seen.append("cancel")

    book = Stop([("a", None), ("b", None)])
    with pytest.raises(KeyboardInterrupt):
        run_tasks([("a", None), ("b", None)], Cancelling(_run), book)
    assert seen == ["cancel"] and book.order == ["a"]


def test_map_tasks_gives_the_same_results_in_order_serially_and_in_a_pool():
    xs = list(range(6))
    assert map_tasks(_square, xs) == map_tasks(_square, xs, PoolExecutor(_square, 2)) == [x * x for x in xs]


def test_map_tasks_names_each_failure():
    with pytest.raises(RuntimeError, match="bad1: ValueError: bad1 broke; bad2: ValueError: bad2 broke"):
        map_tasks(_run, [("ok", None), ("bad1", None), ("bad2", None)], label=lambda t: t[0])
