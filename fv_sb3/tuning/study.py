"""Running a study: samplers, pruners, the worker processes and :func:`run_study`.

``--trials`` is the study's target: a rerun with the same storage and name continues up to it and
keeps every finished trial (:func:`count_finished`). Worker processes (``spawn``) share the study
through its storage; each one records its host and pid on the trials it runs, so that a trial left
RUNNING by a worker that was killed (kill -9) is marked FAIL at the next start
(:func:`fail_lost_trials`) and redone.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import socket
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import TrialState

from fv_sb3.runtime import configure_process
from fv_sb3.tuning.objective import Objective, ObjectiveFactory
from fv_sb3.tuning.settings import TuneSettings
from fv_sb3.tuning.space import default_trial_params
from fv_sb3.tuning.storage import create_study

__all__ = [
    "PRUNERS", "SAMPLERS", "StopAtTotal", "StudySpec", "count_finished", "defaults_trials", "fail_lost_trials", "make_pruner",
    "make_sampler", "run_study", "setup_process", "StudyLauncher", "worker_main",
]

SAMPLERS = ("tpe", "random", "cmaes")
PRUNERS = ("median", "halving", "none")


def setup_process(torch_threads: int | None = None) -> None:
    """What the tuning and comparison scripts and their workers set once at start (see :mod:`fv_sb3.runtime`)."""
    configure_process(torch_threads=torch_threads)


def make_sampler(name: str, seed: int | None, n_startup_trials: int, multi_objective: bool = False):
    """The Optuna sampler ``name`` (tpe is multivariate; the first ``n_startup_trials`` are random)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if name == "tpe":
            return optuna.samplers.TPESampler(n_startup_trials=n_startup_trials, seed=seed, multivariate=True)
        if name == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        if name == "cmaes":
            return optuna.samplers.CmaEsSampler(n_startup_trials=n_startup_trials, seed=seed, warn_independent_sampling=False)
    raise ValueError(f"--sampler={name!r} is not allowed; allowed: {', '.join(SAMPLERS)}")


def make_pruner(name: str, n_startup_trials: int):
    """The Optuna pruner ``name`` (the median pruner waits for ``n_startup_trials`` trials)."""
    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=n_startup_trials, n_warmup_steps=1)
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    if name == "none":
        return optuna.pruners.NopPruner()
    raise ValueError(f"--pruner={name!r} is not allowed; allowed: {', '.join(PRUNERS)}")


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


class _Owned:
    """The objective, recording first on each trial which process runs it (user attr ``worker``)."""

    def __init__(self, objective, invocation: str = "") -> None:
        self.objective = objective
        self.worker = _this_worker()
        self.invocation = invocation

    def __call__(self, trial: optuna.Trial):
        trial.set_user_attr("worker", self.worker)
        trial.set_user_attr("invocation", self.invocation)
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
    seed = None if spec.seed is None else spec.seed + 1000 * worker  # distinct proposals per worker
    sampler = make_sampler(spec.sampler, seed, spec.n_startup_trials, spec.settings.multi_objective)
    pruner = make_pruner(spec.pruner, spec.n_startup_trials)
    return create_study(spec.storage, spec.study_name, spec.settings.directions, sampler, pruner)


class _Progress:
    def __init__(self, worker: int, total: int) -> None:
        self.worker, self.total = worker, total

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        vals = trial.values if trial.values is not None else "-"
        print(f"[worker {self.worker}] trial {trial.number} {trial.state.name} {vals} "
              f"({count_finished(study)}/{self.total} finished)", flush=True)


def worker_main(spec: StudySpec, worker: int, n_trials: int, objective_factory: ObjectiveFactory = Objective) -> None:
    """Run ``n_trials`` trials of the study in this process.

    :param objective_factory: builds the objective from ``spec.settings`` (default :class:`Objective`;
        a worker process needs a picklable one)
    """
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    study = _load_for_worker(spec, worker)
    if n_trials <= 0:
        return
    study.optimize(_Owned(objective_factory(spec.settings), spec.invocation), n_trials=n_trials, timeout=spec.timeout,
                   catch=(Exception,), callbacks=[StopAtTotal(spec.n_trials_total), _Progress(worker, spec.n_trials_total)],
                   gc_after_trial=True)


def _worker_entry(spec: StudySpec, worker: int, n_trials: int, objective_factory: ObjectiveFactory) -> None:
    setup_process(torch_threads=1)
    try:
        worker_main(spec, worker, n_trials, objective_factory)
    except KeyboardInterrupt:
        pass


def _wait_no_waiting_trials(study: optuna.Study, first, timeout: float = 300.0) -> None:
    """Start the other workers only once the enqueued trials are taken: on SQLite, two processes popping one
    WAITING trial at the same moment would both run it (SQLite ignores SELECT ... FOR UPDATE)."""
    end = time.time() + timeout
    while time.time() < end and first.is_alive():
        if not study.get_trials(deepcopy=False, states=(TrialState.WAITING,)):
            return
        time.sleep(0.05)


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


StudyLauncher = Callable[[StudySpec, Sequence[int], ObjectiveFactory, Callable[[], int]], list[str]]
"""Runs the worker loops elsewhere (:class:`fv_sb3.launch.ray_tasks.StudyWorkers`): called with the spec, each
loop's trial share, the objective factory and a count of the study's WAITING trials; returns the failures."""


def run_study(spec: StudySpec, n_jobs: int = 1, objective_factory: ObjectiveFactory = Objective,
              launcher: StudyLauncher | None = None) -> dict[str, Any]:
    """Run the study up to ``spec.n_trials_total`` finished trials with ``n_jobs`` worker processes.

    The study (and a new database's schema) is created here, once, before any worker starts; trials
    left RUNNING by a worker that is gone are marked FAIL first (:func:`fail_lost_trials`), and a new
    study gets the paper's defaults as trial 0 (enqueued again if that trial was lost or interrupted). With ``n_jobs ==
    1`` the trials run in this process.

    :param objective_factory: builds each worker's objective from ``spec.settings`` (default
        :class:`Objective`); it must be picklable when ``n_jobs > 1``
    :param launcher: runs the ``n_jobs`` worker loops instead of this machine's processes (e.g. as Ray tasks)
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
    t0 = time.perf_counter()
    interrupted = False
    failed: list[str] = []
    if remaining:
        if launcher is not None:
            try:
                failed = launcher(spec, [s for s in shares if s > 0], objective_factory,
                                  lambda: len(study.get_trials(deepcopy=False, states=(TrialState.WAITING,))))
            except KeyboardInterrupt:
                interrupted = True
        elif n_jobs == 1:
            try:
                worker_main(spec, 0, shares[0], objective_factory)
            except KeyboardInterrupt:
                interrupted = True
        else:
            ctx = mp.get_context("spawn")
            procs = [ctx.Process(target=_worker_entry, args=(spec, i, shares[i], objective_factory), name=f"hpo-worker-{i}")
                     for i in range(n_jobs) if shares[i] > 0]
            try:
                for i, p in enumerate(procs):
                    p.start()
                    if i == 0:
                        _wait_no_waiting_trials(study, procs[0])
                for p in procs:
                    p.join()
                failed = [f"{p.name} exit code {p.exitcode}" for p in procs if p.exitcode]
            except KeyboardInterrupt:
                interrupted = True
                _stop_workers(procs)
    after = count_finished(study)
    ran = sum(_counts(t) for t in study.get_trials(deepcopy=False)
              if t.user_attrs.get("invocation") == spec.invocation) if spec.invocation else after - before
    return {"ran": ran, "finished": after, "wall_s": time.perf_counter() - t0, "interrupted": interrupted,
            "shares": shares, "worker_errors": failed, "lost": lost}
