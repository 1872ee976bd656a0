"""Running a study: samplers, pruners, the worker processes and :func:`run_study`.

``--trials`` is the study's target: a rerun with the same storage and name continues up to it and
keeps every finished trial (:func:`count_finished`). Processes sharing the study (the same command on
several machines) never finish more than ``--trials`` trials together: a trial starts only while fewer
trials numbered below it are finished, running or waiting (:class:`SurplusTrial`); a trial lost meanwhile
can leave the study short of its target, which a rerun completes. Each trial's sampler draws are seeded
from ``--seed`` and the trial number (:func:`trial_seed`), so no two processes propose alike; the defaults
trial, which each process starting a new study enqueues, runs once (:class:`DuplicateTrial`). Worker
processes (``spawn``, guarded by :func:`fv_sb3.lifecycle.run_guarded`) share the study through its
storage; each one records its host and pid on the trials it runs, so that a trial left RUNNING by a worker
that was killed (kill -9) is marked FAIL at the next start (:func:`fail_lost_trials`) and redone.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import multiprocessing.connection
import os
import pickle
import signal
import socket
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.samplers._lazy_random_state import LazyRandomState
from optuna.trial import TrialState

from fv_sb3.cli import bad_option
from fv_sb3.lifecycle import light_spawn_main, run_guarded
from fv_sb3.runtime import configure_process
from fv_sb3.scheduler import Executor, SerialExecutor, TaskFailed, run_tasks
from fv_sb3.tuning.objective import Objective, ObjectiveFactory
from fv_sb3.tuning.settings import TuneSettings
from fv_sb3.tuning.space import default_trial_params
from fv_sb3.tuning.storage import create_study

__all__ = [
    "PRUNERS", "SAMPLERS", "DuplicateTrial", "StopAtTotal", "StudySpec", "count_finished", "defaults_trials",
    "duplicate_of", "fail_lost_trials", "make_pruner",
    "make_sampler", "run_study", "setup_process", "trial_seed", "WAITING_GRACE_S", "WorkerLoop", "WorkerProcesses",
    "worker_main",
]

SAMPLERS = ("tpe", "random", "cmaes")
PRUNERS = ("median", "halving", "none")


def setup_process(torch_threads: int | None = None) -> None:
    """What the tuning and comparison scripts and their workers set once at start (see :mod:`fv_sb3.runtime`)."""
    configure_process(torch_threads=torch_threads)


def trial_seed(seed: int, number: int) -> int:
    """The sampler seed of trial ``number`` of a study seeded ``seed``: distinct for each trial number, which the
    storage hands out once per study, so workers in other processes or on other machines never draw alike."""
    return int(np.random.SeedSequence([int(seed), int(number)]).generate_state(1)[0])


def _reseed(sampler: Any, seed: int) -> None:
    """Give every random state of ``sampler`` (and of the samplers it holds) a new one seeded ``seed``."""
    for name, value in list(vars(sampler).items()):
        if isinstance(value, LazyRandomState):
            setattr(sampler, name, LazyRandomState(seed))
        elif isinstance(value, optuna.samplers.BaseSampler):
            _reseed(value, seed + 1)


class _TrialSeeded:
    """A sampler seeded again at each trial from the study's seed and the trial number (:func:`trial_seed`,
    recorded as the trial's system attr ``sampler_seed``): reproducible in one process, distinct across
    processes and machines that share the study."""

    study_seed: int

    def before_trial(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        seed = trial_seed(self.study_seed, trial.number)
        _reseed(self, seed)
        study._storage.set_trial_system_attr(trial._trial_id, "sampler_seed", seed)
        super().before_trial(study, trial)  # type: ignore[misc]


class _TPE(_TrialSeeded, optuna.samplers.TPESampler):
    pass


class _Random(_TrialSeeded, optuna.samplers.RandomSampler):
    pass


class _CmaEs(_TrialSeeded, optuna.samplers.CmaEsSampler):
    pass


def make_sampler(name: str, seed: int | None, n_startup_trials: int, multi_objective: bool = False):
    """The Optuna sampler ``name`` (tpe is multivariate; the first ``n_startup_trials`` are random).

    With a ``seed``, each trial's draws are seeded from it and the trial number (:func:`trial_seed`), so that
    workers started with the same command (other processes, other machines) propose distinct trials; None:
    Optuna's own seeding from the OS."""
    sampler = _make_sampler(name, seed, n_startup_trials, multi_objective)
    if seed is not None:
        sampler.study_seed = int(seed)
    return sampler


def _make_sampler(name: str, seed: int | None, n_startup_trials: int, multi_objective: bool = False):
    tpe, rnd, cma = (_TPE, _Random, _CmaEs) if seed is not None else (
        optuna.samplers.TPESampler, optuna.samplers.RandomSampler, optuna.samplers.CmaEsSampler)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if name == "tpe":
            return tpe(n_startup_trials=n_startup_trials, seed=seed, multivariate=True)
        if name == "random":
            return rnd(seed=seed)
        if name == "cmaes":
            return cma(n_startup_trials=n_startup_trials, seed=seed, warn_independent_sampling=False)
    raise ValueError(bad_option("sampler", name, ", ".join(SAMPLERS)))


def make_pruner(name: str, n_startup_trials: int):
    """The Optuna pruner ``name`` (the median pruner waits for ``n_startup_trials`` trials)."""
    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=n_startup_trials, n_warmup_steps=1)
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    if name == "none":
        return optuna.pruners.NopPruner()
    raise ValueError(bad_option("pruner", name, ", ".join(PRUNERS)))


def count_finished(study: optuna.Study) -> int:
    """Trials that count towards ``--trials``: complete, pruned, or failed by an error of their own.

    A trial interrupted by Ctrl-C or lost with its process (failed without an ``error`` attr) does not
    count, so a rerun redoes it.
    """
    return sum(_counts(t) for t in study.get_trials(deepcopy=False))


def _counts(t: optuna.trial.FrozenTrial) -> bool:
    return t.state in (TrialState.COMPLETE, TrialState.PRUNED) or (t.state == TrialState.FAIL and "error" in t.user_attrs)


def defaults_trials(study: optuna.Study, settings: TuneSettings) -> list[optuna.trial.FrozenTrial]:
    """The trials enqueued with the paper's defaults that count or are still to run (waiting or running)."""
    defaults = default_trial_params(settings.tune_reward, settings.tune_ppo)
    return [t for t in study.get_trials(deepcopy=False)
            if t.system_attrs.get("fixed_params") == defaults
            and (_counts(t) or t.state in (TrialState.WAITING, TrialState.RUNNING))]


class StopAtTotal:
    """Optuna callback: stop this worker once the study has ``n_trials`` finished trials (:func:`count_finished`)."""

    def __init__(self, n_trials: int) -> None:
        self.n_trials = n_trials

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        if count_finished(study) >= self.n_trials:
            study.stop()


# ---- who runs a trial ------------------------------------------------------------------------------


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """(state letter, start time in clock ticks) of process ``pid`` from ``/proc`` (None where unavailable)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()  # after "pid (comm)": state is field 3, starttime field 22
    return fields[0], int(fields[19])


def _this_worker() -> dict[str, Any]:
    stat = _proc_stat(os.getpid())
    return {"host": socket.gethostname(), "pid": os.getpid(), "started": stat[1] if stat else None}


def _worker_gone(owner: Any) -> bool:
    """True when ``owner`` (a trial's ``worker`` attr) is a process of this host that no longer runs.

    A worker of another host is never judged gone here (the storage's heartbeat handles it)."""
    if not isinstance(owner, dict) or owner.get("host") != socket.gethostname() or not isinstance(owner.get("pid"), int):
        return False
    pid = owner["pid"]
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        pass  # it exists, as another user
    stat = _proc_stat(pid)
    if stat is None:
        return False
    state, started = stat
    return state in ("Z", "X") or (owner.get("started") is not None and started != owner["started"])


class SurplusTrial(Exception):
    """A trial started when the study already had its ``--trials`` trials finished or under way elsewhere."""


def trials_ahead(study: optuna.Study, number: int) -> int:
    """Trials numbered below ``number`` that count towards ``--trials`` or may still: finished
    (:func:`count_finished`), running or waiting."""
    return sum(1 for t in study.get_trials(deepcopy=False)
               if t.number < number and (_counts(t) or t.state in (TrialState.RUNNING, TrialState.WAITING)))


class DuplicateTrial(Exception):
    """An enqueued trial whose fixed parameters an earlier trial of the study already has: two processes
    starting a new study at once each enqueued the defaults trial."""


def duplicate_of(study: optuna.Study, trial: optuna.Trial) -> int | None:
    """The number of an earlier trial enqueued with ``trial``'s fixed parameters that counts or is still to run
    (waiting or running), else None."""
    trials = study.get_trials(deepcopy=False)
    fixed = next((t.system_attrs.get("fixed_params") for t in trials if t.number == trial.number), None)
    if fixed is None:
        return None
    for t in trials:
        if t.number < trial.number and t.system_attrs.get("fixed_params") == fixed \
                and (_counts(t) or t.state in (TrialState.WAITING, TrialState.RUNNING)):
            return t.number
    return None


class _Owned:
    """The objective, recording first on each trial which process runs it (user attr ``worker``).

    An enqueued trial that repeats an earlier one (:func:`duplicate_of`: two processes that start a new study
    at the same moment both enqueue the defaults trial) is not run: it ends FAIL with the user attr
    ``duplicate`` (so it does not count) and the worker goes on with a sampled trial.

    With a ``target`` (``--trials``), a trial whose lower-numbered trials already reach it (:func:`trials_ahead`:
    finished, running or waiting, in any process) is not run: it ends FAIL with the user attr ``surplus`` (so
    it does not count) and this worker stops. Trial numbers are handed out once by the storage, so however
    many processes share the study, no more than ``target`` trials finish."""

    def __init__(self, objective, invocation: str = "", target: int | None = None) -> None:
        self.objective = objective
        self.worker = _this_worker()
        self.invocation = invocation
        self.target = target

    def __call__(self, trial: optuna.Trial):
        trial.set_user_attr("worker", self.worker)
        trial.set_user_attr("invocation", self.invocation)
        earlier = duplicate_of(trial.study, trial)
        if earlier is not None:
            trial.set_user_attr("duplicate", f"the parameters of trial {earlier}, enqueued by another process")
            _REFUSED.add(trial.number)
            raise DuplicateTrial(f"trial {trial.number} not run: it repeats trial {earlier}")
        if self.target is not None and trials_ahead(trial.study, trial.number) >= self.target:
            trial.set_user_attr("surplus", f"the study had its {self.target} trials finished or under way")
            with contextlib.suppress(RuntimeError):  # outside study.optimize (ask and tell): nothing to stop
                trial.study.stop()
            _REFUSED.add(trial.number)
            raise SurplusTrial(f"trial {trial.number} not run: the study has its {self.target} trials")
        return self.objective(trial)


def fail_lost_trials(study: optuna.Study) -> list[int]:
    """Mark FAIL the trials left RUNNING by a worker that is gone: a process of this host that no longer
    runs, or a trial whose heartbeat stopped longer ago than the storage's grace period.

    They carry no ``error`` attr, so they do not count towards ``--trials`` (a rerun redoes them).

    :return: the numbers of the trials marked
    """
    storage = study._storage
    lost = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if _worker_gone(t.user_attrs.get("worker")):
            try:
                storage.set_trial_user_attr(t._trial_id, "lost", "its worker process ended while it ran")
                if storage.set_trial_state_values(t._trial_id, TrialState.FAIL):
                    lost.append(t.number)
            except optuna.exceptions.UpdateFinishedTrialError:
                pass  # finished meanwhile
    running = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)
    still = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
    return sorted(lost + list(running - still))


# ---- workers ---------------------------------------------------------------------------------------


@dataclass
class StudySpec:
    """Everything a worker process needs to join the study (picklable)."""

    storage: str
    study_name: str
    settings: TuneSettings
    sampler: str = "tpe"
    pruner: str = "median"
    n_startup_trials: int = 10
    seed: int | None = 0
    n_trials_total: int = 50
    timeout: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    invocation: str = ""
    """id of the run of the study that owns these workers (user attr ``invocation`` of each trial they run),
    so that a run counts its own trials when other runs share the study"""


def _load_for_worker(spec: StudySpec, worker: int) -> optuna.Study:
    # seeded per trial from the study's seed and the trial number (make_sampler): distinct in every worker
    sampler = make_sampler(spec.sampler, spec.seed, spec.n_startup_trials, spec.settings.multi_objective)
    pruner = make_pruner(spec.pruner, spec.n_startup_trials)
    return create_study(spec.storage, spec.study_name, spec.settings.directions, sampler, pruner)


class _QuietRefusals(logging.Filter):
    """Drops Optuna's warnings (with a traceback) about the trials :class:`_Owned` refused to run (a surplus or
    a repeated trial): they are expected, and the worker's progress line says FAIL for them."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if isinstance(exc, (SurplusTrial, DuplicateTrial)):
            return False
        message = record.getMessage()
        return not (message.endswith("failed with value None.")
                    and any(message.startswith(f"Trial {n} failed") for n in _REFUSED))


_REFUSED: set[int] = set()
"""Trials this process refused to run (their second Optuna warning names only the number)."""


class _Progress:
    """A worker's line per trial: its state and values, the study's finished count, and the time left at the rate
    the whole study (every worker, every machine) has finished trials since this worker started."""

    def __init__(self, worker: int, total: int, finished_at_start: int = 0) -> None:
        self.worker, self.total = worker, total
        self.t0, self.f0 = time.monotonic(), finished_at_start

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        vals = trial.values if trial.values is not None else "-"
        finished = count_finished(study)
        rate = (finished - self.f0) / max(time.monotonic() - self.t0, 1e-9)
        left = f"; about {_clock(max(self.total - finished, 0) / rate)} left" if rate > 0 and finished < self.total else ""
        print(f"[worker {self.worker}] trial {trial.number} {trial.state.name} {vals} "
              f"({finished}/{self.total} finished{left})", flush=True)


def _clock(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}" if m >= 60 else f"{m}:{s:02d}"


def worker_main(spec: StudySpec, worker: int, n_trials: int, objective_factory: ObjectiveFactory = Objective) -> None:
    """Run ``n_trials`` trials of the study in this process.

    :param objective_factory: builds the objective from ``spec.settings`` (default :class:`Objective`;
        a worker process needs a picklable one)
    """
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    trial_log = logging.getLogger("optuna.study._optimize")  # where Optuna reports a failed trial
    if not any(isinstance(f, _QuietRefusals) for f in trial_log.filters):
        trial_log.addFilter(_QuietRefusals())
    study = _load_for_worker(spec, worker)
    if n_trials <= 0:
        return
    study.optimize(_Owned(objective_factory(spec.settings), spec.invocation, spec.n_trials_total), n_trials=n_trials,
                   timeout=spec.timeout,
                   catch=(Exception,), callbacks=[StopAtTotal(spec.n_trials_total),
                                                        _Progress(worker, spec.n_trials_total, count_finished(study))],
                   gc_after_trial=True)


def _worker_entry(spec: StudySpec, worker: int, n_trials: int, objective_factory: ObjectiveFactory) -> None:
    """A worker process's loop, run through :func:`fv_sb3.lifecycle.run_guarded`: the worker ends with the
    study's process from its start."""
    setup_process(torch_threads=1)
    try:
        worker_main(spec, worker, n_trials, objective_factory)
    except KeyboardInterrupt:
        pass


def _stop_workers(procs: list) -> None:
    """After Ctrl-C: let the workers finish their trial's bookkeeping, then interrupt and end what is left."""
    end = time.time() + 15  # a terminal's Ctrl-C reached the workers too: let them finish up first
    for p in procs:
        if p.pid is not None:
            p.join(timeout=max(0.0, end - time.time()))
    for p in procs:  # a kill -INT of the parent alone did not reach them
        if p.is_alive() and p.pid is not None:
            os.kill(p.pid, signal.SIGINT)
    for p in procs:
        if p.pid is None:  # never started
            continue
        p.join(timeout=60)
        if p.is_alive():
            p.terminate()
            p.join()


WAITING_GRACE_S = 300.0
"""How long the other worker loops wait for the first to take the enqueued trials before they start anyway."""


@dataclass(eq=False)
class WorkerLoop:
    """One worker loop of a study, a task of :func:`fv_sb3.scheduler.run_tasks`: worker ``worker`` runs
    ``n_trials`` trials of ``spec``'s study (:func:`worker_main`)."""

    spec: StudySpec
    worker: int
    n_trials: int
    objective_factory: ObjectiveFactory = Objective

    def run(self) -> None:
        """The loop in this process."""
        worker_main(self.spec, self.worker, self.n_trials, self.objective_factory)


def _run_in_this_process(loop: WorkerLoop) -> None:
    loop.run()


class _LoopsBook:
    """The worker loops' bookkeeping: the first loop starts at once, the others once the enqueued trials are
    taken (on SQLite, two processes popping one WAITING trial at the same moment would both run it: SQLite
    ignores SELECT ... FOR UPDATE), once the first loop ended, or after :data:`WAITING_GRACE_S`."""

    def __init__(self, study: optuna.Study) -> None:
        self.study = study
        self.failed: list[str] = []
        self.first: WorkerLoop | None = None
        self.first_started = 0.0
        self.first_over = False

    def label(self, loop: WorkerLoop) -> str:
        return f"worker {loop.worker}"

    def blocked(self, loop: WorkerLoop) -> str | None:
        return None

    def unreachable(self, loop: WorkerLoop) -> str:
        return f"worker {loop.worker} never started"

    def ready(self, loop: WorkerLoop) -> bool:
        if self.first is None or self.first_over or time.monotonic() - self.first_started > WAITING_GRACE_S:
            return True
        return not self.study.get_trials(deepcopy=False, states=(TrialState.WAITING,))

    def start(self, loop: WorkerLoop) -> None:
        if self.first is None:
            self.first, self.first_started = loop, time.monotonic()

    def fail(self, loop: WorkerLoop, why: str) -> None:
        self.failed.append(why)
        self.first_over = self.first_over or loop is self.first

    def account(self, loop: WorkerLoop, result: Any) -> None:
        self.first_over = self.first_over or loop is self.first

    def interrupted(self) -> None:
        pass


class WorkerProcesses:
    """Each worker loop in a ``spawn`` process of its own, guarded by :func:`fv_sb3.lifecycle.run_guarded`
    (it ends with this process): an :class:`fv_sb3.scheduler.Executor` of :class:`WorkerLoop` tasks.

    :param poll_s: how often :meth:`wait` returns to the loop, which then starts the loops that became ready
    """

    slots: int | None = None

    def __init__(self, poll_s: float = 0.05) -> None:
        self.poll_s = poll_s

    def submit(self, loop: WorkerLoop) -> Any:
        # started from fv_sb3.lifecycle, guarded before the study's modules are imported (run_guarded)
        call = pickle.dumps((_worker_entry, (loop.spec, loop.worker, loop.n_trials, loop.objective_factory)))
        p = mp.get_context("spawn").Process(target=run_guarded, name=f"hpo-worker-{loop.worker}", args=(os.getpid(), call))
        with light_spawn_main():
            p.start()
        return p

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        mp.connection.wait([p.sentinel for p in handles], timeout=self.poll_s)
        return [p for p in handles if not p.is_alive()]

    def result(self, p: Any, loop: WorkerLoop) -> None:
        p.join()
        if p.exitcode:
            raise TaskFailed(f"{p.name} exit code {p.exitcode}")

    def cancel(self, running: Mapping[Any, Any], book: Any) -> None:
        _stop_workers(list(running))

    def close(self) -> None:
        pass


def run_study(spec: StudySpec, n_jobs: int = 1, objective_factory: ObjectiveFactory = Objective,
              launcher: Executor | None = None) -> dict[str, Any]:
    """Run the study up to ``spec.n_trials_total`` finished trials with ``n_jobs`` worker loops.

    The study (and a new database's schema) is created here, once, before any worker starts; trials
    left RUNNING by a worker that is gone are marked FAIL first (:func:`fail_lost_trials`), and a new
    study gets the paper's defaults as trial 0 (enqueued again if that trial was lost or interrupted). The loops
    (:class:`WorkerLoop`, each its share of the trials left) run through :func:`fv_sb3.scheduler.run_tasks`:
    in this process when ``n_jobs == 1``, else each in a process of its own (:class:`WorkerProcesses`).

    :param objective_factory: builds each worker's objective from ``spec.settings`` (default
        :class:`Objective`); it must be picklable when ``n_jobs > 1``
    :param launcher: the executor of the worker loops instead of this machine's processes (e.g.
        :class:`fv_sb3.launch.ray_tasks.StudyWorkers`, Ray tasks)
    :return: ``{"ran": trials this run finished (other runs may share the study), "finished": finished trials,
        "wall_s", "interrupted", "shares", "worker_errors", "lost": numbers of the trials marked FAIL at start}``
    """
    study = _load_for_worker(spec, 0)
    lost = fail_lost_trials(study)
    if lost:
        print(f"marked {len(lost)} trial(s) left RUNNING by a worker that is gone as FAIL (trial "
              f"{', '.join(map(str, lost))}); they do not count towards the target and are redone", flush=True)
    if not defaults_trials(study, spec.settings):  # a new study, or its defaults trial was lost or interrupted
        study.enqueue_trial(default_trial_params(spec.settings.tune_reward, spec.settings.tune_ppo))
    before = count_finished(study)
    remaining = max(0, spec.n_trials_total - before)
    shares = [remaining // n_jobs + (1 if i < remaining % n_jobs else 0) for i in range(n_jobs)]
    loops = [WorkerLoop(spec, i, n, objective_factory) for i, n in enumerate(shares) if n > 0]
    if launcher is None:
        launcher = SerialExecutor(_run_in_this_process) if n_jobs == 1 else WorkerProcesses()
    book = _LoopsBook(study)
    t0 = time.perf_counter()
    interrupted = False
    try:
        run_tasks(loops, launcher, book)
    except KeyboardInterrupt:
        interrupted = True
    after = count_finished(study)
    ran = sum(_counts(t) for t in study.get_trials(deepcopy=False)
              if t.user_attrs.get("invocation") == spec.invocation) if spec.invocation else after - before
    return {"ran": ran, "finished": after, "wall_s": time.perf_counter() - t0, "interrupted": interrupted,
            "shares": shares, "worker_errors": book.failed, "lost": lost}
