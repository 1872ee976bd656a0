"""A progress bar over jobs of unequal cost whose remaining time counts the work of the jobs still running.

A grid mixes a few long training jobs with many short evaluations, so a bar that counts jobs shows a
remaining time off by the ratio of their costs; and with several workers, the work of the jobs in
flight is invisible until they end. :class:`WorkBar` weighs each job by its cost (any unit, e.g. env
steps) and credits a running job with the share of its cost that its time so far stands for, at the
speed the jobs finished in this run have shown (seconds per unit of cost), up to 95% until it ends.
The remaining time is the cost left at the rate the credited cost grew over the last
:data:`WINDOW_S` seconds since the first job of the run ended, so that it follows a machine whose
speed drifts and leaves out the workers' start; before that first job ends it shows none. tqdm draws it: the bar and
percentage are of the cost, the remaining
time and the count of the jobs are written beside them.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping

from tqdm import tqdm

__all__ = ["WorkBar"]

_CREDIT_CAP = 0.95
"""the largest share of its cost a running job is credited with before it ends"""
_TICK_S = 1.0
WINDOW_S = 120.0
"""the span of recent progress whose rate gives the remaining time"""


class _Bar(tqdm):
    """tqdm with the remaining time given, not derived from its own rate (``{left}`` in the format)."""

    left = "?"

    @property
    def format_dict(self):  # noqa: ANN201 - tqdm's own signature
        return {**super().format_dict, "left": self.left}


class WorkBar:
    """A tqdm bar of ``costs`` (job key -> cost), of which the jobs ``done`` are done before it starts.

    :param disable: draw nothing (the counts are still kept)
    """

    def __init__(self, costs: Mapping[str, float], done: Iterable[str] = (), desc: str = "", disable: bool = False) -> None:
        self.costs = {k: max(float(c), 0.0) for k, c in costs.items()}
        self._done = {k for k in done if k in self.costs}
        self._done_cost = sum(self.costs[k] for k in self._done)
        self._running: dict[str, float] = {}
        self._spent_s = 0.0  # wall seconds of the jobs finished in this run
        self._spent_cost = 0.0  # and their cost
        self._label = ""
        self._history: deque[tuple[float, float]] = deque()
        self._lock = threading.Lock()
        total = sum(self.costs.values()) or 1.0
        self.bar = _Bar(total=total, initial=self._done_cost, desc=desc, disable=disable, dynamic_ncols=True,
                        bar_format="{l_bar}{bar}| [{elapsed}<{left}{postfix}]")
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None
        if not disable:
            self._ticker = threading.Thread(target=self._tick, name="work-bar", daemon=True)
            self._ticker.start()
        self._draw()

    @property
    def jobs_done(self) -> int:
        return len(self._done)

    def started(self, key: str, label: str = "") -> None:
        """``key`` starts now (its label shown beside the bar)."""
        with self._lock:
            self._running[key] = time.monotonic()
            self._label = label or key
        self._draw()

    def finished(self, key: str, measured: bool = True) -> None:
        """``key`` ends (finished or failed); ``measured``: its time counts for the speed of the others."""
        with self._lock:
            t0 = self._running.pop(key, None)
            if key in self._done:
                return
            self._done.add(key)
            cost = self.costs.get(key, 0.0)
            self._done_cost += cost
            if measured and t0 is not None and cost > 0:
                self._spent_s += time.monotonic() - t0
                self._spent_cost += cost
        self._draw()

    def credited(self, now: float | None = None) -> float:
        """The cost done: the finished jobs' plus the running jobs' credit."""
        now = time.monotonic() if now is None else now
        with self._lock:
            credit = 0.0
            if self._spent_cost > 0:
                s_per_unit = self._spent_s / self._spent_cost
                for key, t0 in self._running.items():
                    cost = self.costs.get(key, 0.0)
                    if cost > 0 and s_per_unit > 0:
                        credit += cost * min(_CREDIT_CAP, (now - t0) / (cost * s_per_unit))
            return self._done_cost + credit

    def remaining(self, now: float | None = None, credited: float | None = None) -> float | None:
        """Seconds left: the cost not yet credited at the rate of the last :data:`WINDOW_S` seconds (None: unknown).

        :param credited: :meth:`credited` at ``now``, if the caller has it"""
        now = time.monotonic() if now is None else now
        credited = self.credited(now) if credited is None else credited
        with self._lock:
            if self._spent_cost == 0:  # no speed known: the time before the first job ends (workers starting) is not a rate
                return None
            self._history.append((now, credited))
            while len(self._history) > 2 and now - self._history[1][0] >= WINDOW_S:
                self._history.popleft()
            t0, c0 = self._history[0]
        if credited <= c0 or now <= t0:
            return None
        return max(self.bar.total - credited, 0.0) * (now - t0) / (credited - c0)

    def _draw(self) -> None:
        with self._lock:
            label = self._label
            done = len(self._done)
        now = time.monotonic()
        credited = self.credited(now)
        left = self.remaining(now, credited)
        self.bar.n = max(self.bar.n, min(credited, self.bar.total))
        self.bar.left = "?" if left is None else tqdm.format_interval(left)
        self.bar.set_postfix_str(f"{done}/{len(self.costs)} jobs{', ' + label if label else ''}", refresh=False)
        self.bar.refresh()

    def _tick(self) -> None:
        while not self._stop.wait(_TICK_S):
            self._draw()

    def close(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=2 * _TICK_S)
        self._draw()
        self.bar.close()
