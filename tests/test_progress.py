"""The grid's progress bar: jobs weighed by their cost, the work of running jobs credited at the speed shown so far."""

from __future__ import annotations

import pytest

from fv_sb3.study import progress
from fv_sb3.study.grid import job_cost
from fv_sb3.study.jobs import AblationSettings, Job
from fv_sb3.study.progress import WorkBar


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch) -> Clock:
    c = Clock()
    monkeypatch.setattr(progress.time, "monotonic", c)
    return c


def test_a_running_job_is_credited_with_the_share_its_time_stands_for(clock):
    bar = WorkBar({"a": 100.0, "b": 100.0, "c": 300.0}, disable=True)
    bar.started("a")
    bar.started("b")
    clock.now = 10.0
    assert bar.credited() == 0.0  # no job has ended: no speed known yet
    bar.finished("a")  # 10 s for 100 units
    assert bar.credited() == pytest.approx(100 + 100 * 0.95)  # b is due: credited up to the cap, not past it
    clock.now = 12.0
    bar.finished("b")  # 22 s for 200 units: 0.11 s a unit
    bar.started("c")
    clock.now = 12.0 + 16.5  # half of the 33 s that 300 units take
    assert bar.credited() == pytest.approx(200 + 150)
    bar.close()


def test_jobs_done_before_count_as_done_and_a_failed_job_does_not_set_the_speed(clock):
    bar = WorkBar({"a": 10.0, "b": 10.0, "c": 10.0}, done=["a"], disable=True)
    assert bar.credited() == 10.0 and bar.jobs_done == 1
    bar.started("b")
    clock.now = 100.0
    bar.finished("b", measured=False)
    bar.started("c")
    clock.now = 101.0
    assert bar.credited() == 20.0  # no measured job: c gets no credit
    bar.close()


def test_the_bar_shows_the_job_count_beside_the_cost():
    bar = WorkBar({"a": 1.0, "b": 3.0}, done=["a"])
    bar.started("b", "mappo s0")
    assert "1/2 jobs, mappo s0" in str(bar.bar)
    bar.close()


def test_a_training_job_outweighs_its_evaluations():
    st = AblationSettings(env_steps=200_000)
    train = Job("train", "mappo", "network_aware", "runs/mappo_s0", seed=0)
    heuristic = Job("heuristic", "mmde", "network_aware", "runs/mmde")
    transfer = Job("transfer", "mappo", "network_aware", "g/x", seed=0, eval_scenario="easy", depends_on="t")
    assert job_cost(train, st) > 200_000 > 100 * job_cost(transfer, st) > 0
    assert job_cost(heuristic, st) > 0


def test_the_remaining_time_follows_the_recent_rate(clock):
    bar = WorkBar({f"j{i}": 10.0 for i in range(100)}, disable=True)
    assert bar.remaining() is None  # nothing done yet
    for i in range(20):  # 10 s a job for 200 s
        bar.started(f"j{i}")
        clock.now += 10.0
        bar.finished(f"j{i}")
        bar.remaining()
    assert bar.remaining() == pytest.approx(80 * 10.0)
    for i in range(20, 60):  # then twice as fast: after a window the estimate is of the new speed
        bar.started(f"j{i}")
        clock.now += 5.0
        bar.finished(f"j{i}")
        bar.remaining()
    assert bar.remaining() == pytest.approx(40 * 5.0)
    bar.close()


def test_a_tuning_workers_line_gives_the_time_left_at_the_studys_rate(monkeypatch, capsys):
    from types import SimpleNamespace

    from fv_sb3.tuning import study

    times = iter([0.0, 100.0])
    monkeypatch.setattr(study.time, "monotonic", lambda: next(times))
    monkeypatch.setattr(study, "count_finished", lambda s: 4)
    line = study._Progress(0, 10, finished_at_start=2)  # 2 trials finished by then, 4 after 100 s: 50 s a trial
    line(None, SimpleNamespace(values=[1.0], number=3, state=SimpleNamespace(name="COMPLETE")))
    assert "(4/10 finished; about 5:00 left)" in capsys.readouterr().out
