"""A Ray cluster of several nodes on this machine, for trying ``--launcher ray``, the tests and the benchmarks.

Each node is a ``ray start --block`` in a process group of its own, with ``--num-cpus`` CPUs, under
one short temporary folder (Ray's socket paths must stay under 108 characters). The nodes stay in this
process's session: where the kernel shares the CPU fairly between sessions (autogroup scheduling),
they then compete for it as a local process pool does. Token authentication is on:
``RAY_AUTH_MODE=token`` and a fresh ``RAY_AUTH_TOKEN`` for every node; :attr:`LocalCluster.driver_env`
is the environment a driver needs to join (``RAY_ADDRESS`` included). :meth:`LocalCluster.stop` kills
the processes it started and their descendants, and nothing else on the machine (never a plain
``ray stop``). Ray itself is not imported here: the nodes are the ``ray`` command's processes.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = ["LocalCluster", "free_port"]

FAST_FAILURE_DETECTION = {"RAY_health_check_period_ms": "500", "RAY_health_check_timeout_ms": "1000",
                          "RAY_health_check_failure_threshold": "3", "RAY_health_check_initial_delay_ms": "0"}
"""Ray settings under which a dead node is noticed within a few seconds (Ray's defaults take longer)."""


def free_port() -> int:
    """A TCP port of this machine that nothing listens on at the moment."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LocalCluster:
    """A head node and ``workers`` worker nodes on this machine; ``with LocalCluster(...) as c:`` stops it at exit.

    :param pythonpath: folders the nodes' worker processes import from (this checkout, a user's policies)
    :param env: the environment of the nodes (default: this process's, without its ``RAY_*`` variables)
    """

    def __init__(self, pythonpath: Sequence[str] = (), cpus: int = 1, workers: int = 1,
                 env: Mapping[str, str] | None = None, ray_bin: str | None = None) -> None:
        self.temp_dir = tempfile.mkdtemp(dir="/tmp", prefix="fvray")
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.cpus, self.workers = cpus, workers
        self.ray_bin = ray_bin or str(Path(sys.executable).with_name("ray"))
        base = {k: v for k, v in (env if env is not None else os.environ).items() if not k.startswith("RAY_")}
        self.env = {**base, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(16),
                    "RAY_USAGE_STATS_ENABLED": "0", **FAST_FAILURE_DETECTION,
                    "PYTHONPATH": os.pathsep.join([*pythonpath, *([base["PYTHONPATH"]] if base.get("PYTHONPATH") else [])])}
        self.driver_env = {**self.env, "RAY_ADDRESS": self.address}
        self.procs: dict[str, subprocess.Popen] = {}

    def __enter__(self) -> LocalCluster:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _start(self, name: str, args: list[str], timeout: float) -> None:
        log = Path(self.temp_dir) / f"{name}.log"
        with log.open("w") as f:
            self.procs[name] = subprocess.Popen(
                [self.ray_bin, "start", *args, "--num-cpus", str(self.cpus), "--temp-dir", self.temp_dir, "--block",
                 "--disable-usage-stats"], env=self.env, preexec_fn=os.setpgrp, stdout=f, stderr=subprocess.STDOUT)
        end = time.monotonic() + timeout
        while "Ray runtime started" not in log.read_text():
            if self.procs[name].poll() is not None or time.monotonic() > end:
                raise RuntimeError(f"ray start ({name}) did not start: {log.read_text()[-3000:]}")
            time.sleep(0.2)

    def start(self, timeout: float = 180.0) -> LocalCluster:
        """Start the head, then the worker nodes, each once its ``ray start`` says the node runs."""
        try:
            self._start("head", ["--head", "--port", str(self.port), "--include-dashboard", "false"], timeout)
            for i in range(self.workers):
                self._start(f"worker{i}" if self.workers > 1 else "worker", ["--address", self.address], timeout)
        except BaseException:
            self.stop()
            raise
        return self

    def _processes(self, name: str) -> list[int]:
        """The pids of node ``name``: its ``ray start`` and every process below it (raylet, GCS, workers; each
        worker process leads a process group of its own, so a process group is not enough)."""
        children: dict[int, list[int]] = {}
        for proc in Path("/proc").iterdir():
            if proc.name.isdigit():
                try:
                    ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
                except (OSError, IndexError, ValueError):
                    continue
                children.setdefault(ppid, []).append(int(proc.name))
        out, todo = [], [self.procs[name].pid]
        while todo:
            pid = todo.pop()
            out.append(pid)
            todo += children.get(pid, [])
        return out

    def busy_on(self, name: str, task: str = "run_task") -> bool:
        """Whether a worker process of node ``name`` runs ``task`` now (Ray titles it ``ray::<task>``)."""
        for pid in self._processes(name):
            try:
                if Path(f"/proc/{pid}/cmdline").read_bytes().startswith(f"ray::{task}".encode()):
                    return True
            except OSError:
                continue
        return False

    def kill(self, name: str) -> None:
        """Kill node ``name`` at once (SIGKILL): its ``ray start`` and every process below it."""
        pids = self._processes(name)
        p = self.procs.pop(name)
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        p.wait(timeout=60)

    def stop(self) -> None:
        """Kill every node this object started (the head last) and remove the temporary folder."""
        for name in sorted(self.procs, key=lambda n: n == "head"):
            self.kill(name)
        shutil.rmtree(self.temp_dir, ignore_errors=True)
