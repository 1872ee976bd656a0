"""Jobs as Ray tasks on a cluster whose nodes share no filesystem (``--launcher ray``).

Only ``--launcher ray`` loads this module (it imports Ray); the local launcher never does.

**One job, one task.** Each job (a training, a heuristic evaluation, a generalization cell) is a Ray
task of one CPU that runs :func:`fv_sb3.study.grid.run_job` with one torch thread in a temporary folder
of its node, then returns that folder as bytes (:func:`fv_sb3.launch.files.pack_folder`): the result,
the per-episode values, the learning curve, the config, the command, the models, the TensorBoard
events. The paths the run records are rewritten to the driver's folder first, so the driver's copy
(written with :func:`fv_sb3.launch.files.unpack_folder`, atomically) is what the local launcher
writes. What a task needs from the driver travels with it: a generalization cell gets the trained
model's bytes, a train job with checkpoints in its folder gets that folder to resume from.

**Faults.** A task lost with its worker or node is retried elsewhere by Ray (``max_retries`` for
system failures); a task failing by its own error is not retried (``retry_exceptions=False``): its
traceback is printed and the grid goes on. The driver writes each job's folder as its task returns, so
a driver killed (Ctrl-C, kill -9) loses only the running tasks; a rerun skips every job whose folder
was written.

**Cost.** :class:`RayStats` keeps where each job ran and its times; :meth:`RayStats.lines` prints the
nodes used and two overheads against running the same jobs locally:

- *task overhead*: a task's wall-clock on its worker minus the job's own compute (temporary folder,
  packing, path rewriting), plus the driver's time to write the folder, median over jobs;
- *idle CPU share*: ``1 - sum(job compute) / (grid wall-clock x cluster CPUs)``, the fraction of the
  cluster's CPU time not spent in jobs (scheduling, transfers, and the grid's own tail where fewer
  jobs than CPUs are left; the local launcher has the same tail).
"""

from __future__ import annotations

import contextlib
import dataclasses
import socket
import statistics
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import ray

from fv_sb3.io import atomic_write_bytes
from fv_sb3.launch.files import pack_folder, rewrite_paths, unpack_folder
from fv_sb3.machine import worker_env
from fv_sb3.runtime import configure_process, torch_threads
from fv_sb3.scheduler import Book, TaskFailed, map_tasks
from fv_sb3.study.grid import has_checkpoint, run_job
from fv_sb3.study.jobs import AblationSettings, Job, hyperparams_file_of
from fv_sb3.training.run_folder import FINAL_MODEL
from fv_sb3.tuning.objective import ObjectiveFactory
from fv_sb3.tuning.study import StudySpec, WorkerLoop, worker_main

__all__ = [
    "AUTO", "MAX_RETRIES", "RayExecutor", "RayStats", "RayUnavailable", "StudyWorkers", "alive_node_ips", "connect",
    "map_calls", "run_call", "run_study_worker", "run_task", "shutdown",
]

AUTO = "auto"
"""``--ray-address auto``: Ray's own lookup (``RAY_ADDRESS``, a cluster started on this machine with
``ray start``), or a new single-machine cluster when there is none."""
MAX_RETRIES = 3
"""Tries of a task lost with its worker process or node (Ray's system failures), on another node."""


class RayUnavailable(RuntimeError):
    """The cluster cannot be reached; the message names ``--ray-address`` and the value."""


def connect(address: str = AUTO, option: str = "--ray-address") -> dict[str, Any]:
    """Join the Ray cluster at ``address`` as its driver (the jobs' output stays on this machine).

    :return: ``{"nodes": alive nodes, "cpus": the cluster's CPUs}``
    :raises RayUnavailable: ``ray.init`` failed (one line naming the option and the address)
    """
    if ray.is_initialized():
        return {"nodes": len(alive_node_ips()), "cpus": int(ray.cluster_resources().get("CPU", 0))}
    kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
    if worker_env():  # the portable math mode reaches the workers before their torch loads
        kwargs["runtime_env"] = {"env_vars": worker_env()}
    try:
        if address != AUTO:
            _check_listening(address)
        ray.init(address=None if address == AUTO else address, **kwargs)
    except Exception as exc:  # noqa: BLE001 - Ray raises ConnectionError, RuntimeError, ValueError, ...
        detail = " ".join(str(exc).split())[:300]
        raise RayUnavailable(f"{option} {address!r} cannot be reached ({type(exc).__name__}: {detail}); allowed: "
                             "auto (RAY_ADDRESS, a cluster started here with `ray start`, or a new local one) or the "
                             "head's HOST:PORT, e.g. 10.0.0.1:6379, of a running cluster") from None
    return {"nodes": len(alive_node_ips()), "cpus": int(ray.cluster_resources().get("CPU", 0))}


CONNECT_TIMEOUT_S = 10.0
"""Seconds to wait for the head's port to accept a TCP connection before Ray is asked to join it."""


def _check_listening(address: str) -> None:
    """Raise ``ConnectionError`` at once when nothing accepts connections at ``address`` (``HOST:PORT``; a
    ``ray://`` client address is left to Ray): ``ray.init`` would retry for minutes before it fails."""
    if "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"{address!r} is not HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise ConnectionError(f"nothing accepts connections at {address} ({exc.strerror or exc})") from None


def alive_node_ips() -> list[str]:
    """The IP address of each alive node of the connected cluster."""
    return [str(n["NodeManagerAddress"]) for n in ray.nodes() if n.get("Alive")]


# ---- the task (runs on a worker node) --------------------------------------------------------------


@contextlib.contextmanager
def _command_line(command: Sequence[str]) -> Iterator[None]:
    """``sys.executable`` and ``sys.argv`` as the driver's for the block: the run folder records the driver's command."""
    saved = sys.executable, list(sys.argv)
    if command:
        sys.executable, sys.argv = command[0], list(command[1:])
    try:
        yield
    finally:
        sys.executable, sys.argv = saved[0], saved[1]


_CONFIGURED = False


def run_task(job: Job, settings: AblationSettings, command: Sequence[str], folder: bytes | None = None,
             model: bytes | None = None, hyperparams: tuple[str, bytes] | None = None) -> dict[str, Any]:
    """Run ``job`` in a temporary folder of this node and return its folder packed, paths rewritten.

    :param command: the driver's command line (``sys.executable`` first), recorded in ``command.txt``
    :param folder: the job's folder as it is on the driver (a train job's checkpoints, to resume from)
    :param model: a transfer job's trained model (``final_model.zip`` bytes)
    :param hyperparams: a train job's hyperparameter or configuration file, ``(its path on the driver,
        its bytes)``: the job reads a copy on this node and records the driver's path
    :return: ``{"status", "folder": bytes or None, "job_s", "task_s", "node", "host", "error", "traceback"}``
    """
    global _CONFIGURED
    t0 = time.perf_counter()
    if not _CONFIGURED:  # this worker process runs the suite's jobs from now on (fv_sb3.runtime)
        configure_process(torch_threads=1)
        _CONFIGURED = True
    out: dict[str, Any] = {"node": ray.get_runtime_context().get_node_id(), "host": socket.gethostname(),
                           "ip": ray.util.get_node_ip_address(), "folder": None, "error": None, "traceback": None}
    with tempfile.TemporaryDirectory(prefix="fv-job-") as tmp, torch_threads(1):
        local = Path(tmp) / "job"
        dep = Path(tmp) / "dependency"
        if folder is not None:
            unpack_folder(folder, local)
        if model is not None:
            atomic_write_bytes(dep / "train" / FINAL_MODEL, model)
        here = dataclasses.replace(job, folder=str(local), depends_on=str(dep) if job.depends_on else None)
        mapping = {str(local): job.folder, **({str(dep): str(job.depends_on)} if job.depends_on else {})}
        if hyperparams is not None:
            driver_path, data = hyperparams
            copy = Path(tmp) / "inputs" / Path(driver_path).name
            atomic_write_bytes(copy, data)
            settings = dataclasses.replace(
                settings, hyperparams_file=str(copy) if settings.hyperparams_file == driver_path else settings.hyperparams_file,
                configs={row: str(copy) if f == driver_path else f for row, f in settings.configs.items()})
            if local.is_dir():  # a resumed run's config.yml names the driver's path
                rewrite_paths(local, {driver_path: str(copy)})
            mapping[str(copy)] = driver_path
        t1 = time.perf_counter()
        try:
            with _command_line(command):
                res = run_job(here, settings)
        except Exception as exc:  # noqa: BLE001 - the job's own error goes back to the driver, not retried
            out.update(status="error", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
            res = None
        out["job_s"] = time.perf_counter() - t1
        if res is not None:
            out["status"] = res.get("status")
            if local.is_dir() and out["status"] in ("finished", "interrupted"):
                rewrite_paths(local, mapping)
                out["folder"] = pack_folder(local)
    out["task_s"] = time.perf_counter() - t0
    return out


# ---- the driver ------------------------------------------------------------------------------------


@dataclass
class RayStats:
    """Where the jobs of one grid ran and what the cluster cost (see the module docstring)."""

    cpus: int = 0
    started: float = field(default_factory=time.perf_counter)
    ended: float | None = None
    jobs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """job key -> ``{"node", "ip", "host", "job_s", "task_s", "unpack_s"}``"""

    def add(self, key: str, res: dict[str, Any], unpack_s: float) -> None:
        self.jobs[key] = {k: res.get(k) for k in ("node", "ip", "host", "job_s", "task_s")} | {"unpack_s": unpack_s}

    def per_node(self) -> dict[str, int]:
        """``ip (node id prefix)`` -> jobs run there."""
        out: dict[str, int] = {}
        for j in self.jobs.values():
            name = f"{j['ip']} ({str(j['node'])[:8]})"
            out[name] = out.get(name, 0) + 1
        return out

    def task_overheads(self) -> list[float]:
        return [float(j["task_s"]) - float(j["job_s"]) + float(j["unpack_s"]) for j in self.jobs.values()]

    def summary(self) -> dict[str, Any]:
        wall = (self.ended or time.perf_counter()) - self.started
        compute = sum(float(j["job_s"]) for j in self.jobs.values())
        over = self.task_overheads()
        return {"jobs": len(self.jobs), "nodes": len(self.per_node()), "per_node": self.per_node(), "cpus": self.cpus,
                "wall_s": wall, "job_compute_s": compute,
                "idle_cpu_share": (1 - compute / (wall * self.cpus)) if wall > 0 and self.cpus else None,
                "task_overhead_median_s": statistics.median(over) if over else None}

    def lines(self) -> list[str]:
        s = self.summary()
        if not s["jobs"]:
            return ["ray: no job ran on the cluster"]
        nodes = ", ".join(f"{name}: {n} job{'s' if n != 1 else ''}" for name, n in s["per_node"].items())
        idle = f"{100 * s['idle_cpu_share']:.0f}%" if s["idle_cpu_share"] is not None else "n/a"
        return [f"ray: {s['jobs']} jobs on {s['nodes']} node{'s' if s['nodes'] != 1 else ''} ({nodes})",
                f"ray: jobs' own compute {s['job_compute_s']:.1f} s in {s['wall_s']:.1f} s wall-clock x {s['cpus']} CPUs "
                f"(idle CPU share {idle}); task overhead {s['task_overhead_median_s']:.2f} s per job (median: temporary "
                "folder, packing, path rewriting, writing the folder here)"]


class RayExecutor:
    """Runs a grid's jobs as Ray tasks: an :class:`fv_sb3.scheduler.Executor` for
    :func:`fv_sb3.study.grid.run_grid`, as many jobs in flight as the cluster has CPUs.

    :param settings: the grid's settings, sent with each job
    :param command: the command line the run folders record (default: this process's)
    :param max_retries: tries of a task lost with its worker or node
    """

    def __init__(self, settings: AblationSettings, command: Sequence[str] | None = None,
                 max_retries: int = MAX_RETRIES) -> None:
        self.settings = settings
        self.command = list(command) if command is not None else [sys.executable, *sys.argv]
        self.max_retries = max_retries
        self.stats = RayStats(cpus=int(ray.cluster_resources().get("CPU", 0)))
        self.slots: int | None = self.stats.cpus or None
        self._task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(run_task)

    def _inputs(self, j: Job) -> dict[str, Any]:
        if j.kind == "transfer" and j.depends_on:
            return {"model": (Path(j.depends_on) / "train" / FINAL_MODEL).read_bytes()}
        inputs: dict[str, Any] = {}
        if j.kind == "train":
            file = hyperparams_file_of(j.method, self.settings)
            if file:
                inputs["hyperparams"] = (file, Path(file).read_bytes())
            if has_checkpoint(Path(j.folder) / "train"):
                inputs["folder"] = pack_folder(j.folder)
        return inputs

    def submit(self, j: Job) -> Any:
        return self._task.remote(j, self.settings, self.command, **self._inputs(j))

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = ray.wait(list(handles), num_returns=1)
        return list(done)

    def result(self, ref: Any, j: Job) -> dict[str, Any]:
        try:
            res = ray.get(ref)
        except (ray.exceptions.RayError, OSError) as exc:  # lost after its retries, or cancelled
            why = " ".join(str(exc).split())[:500]
            raise TaskFailed(f"{type(exc).__name__}: {why}", f"on the cluster: {type(exc).__name__}: {why}") from None
        if res["status"] == "error":
            raise TaskFailed(str(res["error"]), f"on {res['ip']}: {res['error']}\n{res['traceback']}")
        t0 = time.perf_counter()
        if res["folder"] is not None:
            unpack_folder(res["folder"], j.folder)
        if res["status"] == "interrupted":  # SIGINT on its node, not here: the checkpoint is kept, the grid goes on
            raise TaskFailed(f"interrupted on {res['ip']}; a rerun resumes it from its checkpoint")
        self.stats.add(j.key, res, time.perf_counter() - t0)
        return {"status": res["status"]}

    def cancel(self, running: Mapping[Any, Job], book: Book, grace_s: float = 20.0) -> None:
        """After Ctrl-C: interrupt the running tasks; a training that saved a checkpoint in time sends it
        back (its folder is written without a result: a rerun resumes it); the others rerun from the start."""
        for ref in running:
            ray.cancel(ref, force=False)
        end = time.monotonic() + grace_s
        pending = list(running)
        while pending and time.monotonic() < end:
            done, pending = ray.wait(pending, num_returns=1, timeout=max(0.0, end - time.monotonic()))
            for ref in done:
                j = running[ref]
                try:
                    res = ray.get(ref)
                except (ray.exceptions.RayError, OSError):
                    continue
                if res.get("folder") is not None and res["status"] in ("finished", "interrupted"):
                    unpack_folder(res["folder"], j.folder)
                    if res["status"] == "finished":
                        book.account(j, {"status": "finished"})
        for ref in pending:
            ray.cancel(ref, force=True)

    def close(self) -> None:
        self.stats.ended = time.perf_counter()


# ---- tuning: the study's worker loops as Ray tasks ---------------------------------------------------


def run_study_worker(spec: StudySpec, worker: int, n_trials: int, objective_factory: ObjectiveFactory) -> dict[str, Any]:
    """Run worker loop ``worker`` of the study (:func:`fv_sb3.tuning.study.worker_main`) on this node.

    The trials' run folders are written in a temporary folder and returned packed, one per trial, their
    paths rewritten to the driver's ``--out``; the study itself lives in its shared storage.

    :return: ``{"trials": {trial folder name: bytes}, "error", "traceback", "ip", "node"}``
    """
    global _CONFIGURED
    if not _CONFIGURED:
        configure_process(torch_threads=1)
        _CONFIGURED = True
    out: dict[str, Any] = {"node": ray.get_runtime_context().get_node_id(), "ip": ray.util.get_node_ip_address(),
                           "trials": {}, "error": None, "traceback": None}
    with tempfile.TemporaryDirectory(prefix="fv-study-") as tmp, torch_threads(1):
        here = dataclasses.replace(spec, settings=dataclasses.replace(spec.settings, out=tmp))
        try:
            worker_main(here, worker, n_trials, objective_factory)
        except KeyboardInterrupt:  # cancelled: the running trial is marked failed, the finished ones are kept
            pass
        except Exception as exc:  # noqa: BLE001 - reported by the driver
            out.update(error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
        trials = Path(tmp) / "trials"
        if trials.is_dir():
            rewrite_paths(trials, {tmp: spec.settings.out})
            out["trials"] = {d.name: pack_folder(d) for d in sorted(trials.iterdir()) if d.is_dir()}
    return out


class StudyWorkers:
    """A study's worker loops as Ray tasks of one CPU: the :class:`fv_sb3.scheduler.Executor` of
    :class:`fv_sb3.tuning.study.WorkerLoop` tasks that :func:`fv_sb3.tuning.run_study` takes as ``launcher``.

    Worker 0 starts first and the others once the enqueued trials are taken (the study's bookkeeping, as
    for the local processes); each returns its trials' run folders, written under the driver's
    ``--out/trials/``. ``per_node``: worker loops run on each node's IP address.

    :param poll_s: how often :meth:`wait` returns to the loop, which then starts the loops that became ready
    """

    slots: int | None = None

    def __init__(self, max_retries: int = MAX_RETRIES, poll_s: float = 0.05) -> None:
        self._task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(run_study_worker)
        self.poll_s = poll_s
        self.per_node: dict[str, int] = {}

    def submit(self, loop: WorkerLoop) -> Any:
        return self._task.remote(loop.spec, loop.worker, loop.n_trials, loop.objective_factory)

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = ray.wait(list(handles), num_returns=1, timeout=self.poll_s)
        return list(done)

    def result(self, ref: Any, loop: WorkerLoop) -> None:
        try:
            res = ray.get(ref)
        except (ray.exceptions.RayError, OSError) as exc:
            why = " ".join(str(exc).split())[:300]
            raise TaskFailed(f"ray worker {loop.worker}: {type(exc).__name__}",
                             f"lost on the cluster: {type(exc).__name__}: {why}") from None
        self.per_node[res["ip"]] = self.per_node.get(res["ip"], 0) + 1
        for name, data in res["trials"].items():
            unpack_folder(data, Path(loop.spec.settings.out) / "trials" / name)
        if res["error"]:
            raise TaskFailed(f"ray worker {loop.worker}: {res['error']}", f"on {res['ip']}: {res['error']}\n{res['traceback']}")

    def cancel(self, running: Mapping[Any, Any], book: Book) -> None:
        """After Ctrl-C: interrupt the loops; the trials of those that end within 20 s are written here."""
        for ref in running:
            ray.cancel(ref, force=False)
        done, _ = ray.wait(list(running), num_returns=len(running), timeout=20)
        for ref in done:
            with contextlib.suppress(TaskFailed):
                self.result(ref, running[ref])

    def close(self) -> None:
        pass


# ---- any function with folders: the comparison's runs ----------------------------------------------


def _swap(value: Any, mapping: dict[str, str]) -> Any:
    """``value`` with every string equal to, or starting with, a key of ``mapping`` moved to its value."""
    if isinstance(value, str):
        for a, b in mapping.items():
            if value == a or value.startswith(a + "/"):
                return b + value[len(a):]
        return value
    if isinstance(value, (list, tuple)):
        return type(value)(_swap(v, mapping) for v in value)
    if isinstance(value, dict):
        return {k: _swap(v, mapping) for k, v in value.items()}
    return value


def run_call(fn: Any, args: tuple, folders: dict[str, bytes | None], files: dict[str, bytes],
             collect: Sequence[str]) -> dict[str, Any]:
    """Call ``fn(*args)`` on this node with the driver's paths in ``args`` moved to a temporary folder.

    :param folders: driver folder -> its packed content (None: an empty folder), each path in ``args`` moved
    :param files: driver file -> its bytes, each path in ``args`` moved
    :param collect: the driver folders (keys of ``folders``) to send back, packed, paths rewritten
    :return: ``{"result": fn's result with the driver's paths, "folders": {driver folder: bytes}, "ip", "job_s"}``
    """
    global _CONFIGURED
    if not _CONFIGURED:
        configure_process(torch_threads=1)
        _CONFIGURED = True
    with tempfile.TemporaryDirectory(prefix="fv-call-") as tmp, torch_threads(1):
        here = {path: str(Path(tmp) / f"f{i}" / Path(path).name) for i, path in enumerate([*folders, *files])}
        for path, data in folders.items():
            if data is None:
                Path(here[path]).mkdir(parents=True)
            else:
                unpack_folder(data, here[path])
        for path, data in files.items():
            atomic_write_bytes(here[path], data)
        t0 = time.perf_counter()
        result = fn(*_swap(args, here))
        job_s = time.perf_counter() - t0
        back = {b: a for a, b in here.items()}
        packed = {}
        for path in collect:
            if Path(here[path]).is_dir():
                rewrite_paths(here[path], back)
                packed[path] = pack_folder(here[path])
    return {"result": _swap(result, back), "folders": packed, "ip": ray.util.get_node_ip_address(), "job_s": job_s}


class RayCalls:
    """Calls of one function as Ray tasks of one CPU (see :func:`run_call`): an :class:`fv_sb3.scheduler.Executor`
    whose tasks are ``(args, folders, files, collect)``; each collected folder is written on this machine as
    its task returns."""

    slots: int | None = None

    def __init__(self, fn: Any, max_retries: int = MAX_RETRIES) -> None:
        self.fn = fn
        self._task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(run_call)

    def submit(self, call: tuple[tuple, dict[str, bytes | None], dict[str, bytes], Sequence[str]]) -> Any:
        args, folders, files, collect = call
        return self._task.remote(self.fn, args, folders, files, list(collect))

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = ray.wait(list(handles), num_returns=1)
        return list(done)

    def result(self, ref: Any, call: Any) -> Any:
        res = ray.get(ref)
        for path, data in res["folders"].items():
            unpack_folder(data, path)
        return res["result"]

    def cancel(self, running: Mapping[Any, Any], book: Book) -> None:
        for ref in running:
            ray.cancel(ref, force=False)

    def close(self) -> None:
        pass


def map_calls(fn: Any, calls: Sequence[tuple[tuple, dict[str, bytes | None], dict[str, bytes], Sequence[str]]],
              max_retries: int = MAX_RETRIES) -> list[Any]:
    """``[fn(*args) for each call]`` as Ray tasks (:class:`RayCalls`) through :func:`fv_sb3.scheduler.map_tasks`,
    results in order.

    :raises RuntimeError: a call failed (its error is in the message)
    """
    return map_tasks(fn, list(calls), RayCalls(fn, max_retries), label=lambda c: f"call {c[0]!r:.60}")


def shutdown() -> None:
    """Leave the cluster (the cluster itself keeps running)."""
    if ray.is_initialized():
        ray.shutdown()

