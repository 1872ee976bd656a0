"""A preloaded interpreter for the tests: ``python SCRIPT ARGS`` in a forked child of one process that has imported
the suite's libraries already, instead of a fresh interpreter that spends 2-4 CPU seconds importing them.

:func:`run` is ``subprocess.run([sys.executable, SCRIPT, ...], capture_output=True, text=True)`` for the tests;
``tests/test_docs_commands.py`` runs the documented commands with :class:`Server`. The server is this file run
as a script (``python tests/preloaded.py``): it imports :data:`PRELOAD` and every module of the package, then
reads requests on stdin, one JSON object a line:

- request ``{"argv": [SCRIPT, ...], "cwd": ..., "env": {...}, "out": FILE, "err": FILE}``: a forked child runs
  SCRIPT as ``python SCRIPT ...`` would: ``sys.argv`` is ``argv``, ``sys.path`` is the script's folder, then the
  request's ``PYTHONPATH``, then the interpreter's own, its code runs as ``__main__``, in ``cwd`` with exactly the
  environment ``env``, stdin on /dev/null, stdout in ``out`` and stderr in ``err``; at its end the exit
  functions run and it exits with the script's status (1 and the traceback on an uncaught exception);
- replies: ``{"pid": N}`` when the child starts (in a session of its own: kill the group to stop all it
  started), then ``{"status": S}`` when it ends (negative: killed by signal -S).

What differs from a fresh interpreter is what was imported before the fork, with the server's environment.
So a command whose environment must be in place before a library loads (the portable math mode:
``--portable-math``, ``FV_PORTABLE_MATH``) or a test of what a script imports runs as a real subprocess:
:func:`preloadable` says which.
"""

from __future__ import annotations

import atexit
import importlib
import json
import os
import pkgutil
import runpy
import subprocess
import sys
import tempfile
import threading
import traceback
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

PRELOAD = ("numpy", "torch", "gymnasium", "pettingzoo", "stable_baselines3", "sb3_contrib", "yaml", "optuna",
           "matplotlib", "matplotlib.pyplot", "tensorboard", "torch.utils.tensorboard", "onnx", "onnxruntime")
"""Libraries imported before the first fork, when installed (the package's modules are imported too)."""
PACKAGE = "fv_sb3"
ROOT = Path(__file__).resolve().parents[1]


# ---- the server ------------------------------------------------------------------------------------------


def preload() -> list[str]:
    """Import :data:`PRELOAD` and every module of the package; the names that could not be imported."""
    missing = []
    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except Exception:  # an optional library that is not installed
            missing.append(name)
    package = importlib.import_module(PACKAGE)
    for info in pkgutil.walk_packages(package.__path__, PACKAGE + "."):
        try:
            importlib.import_module(info.name)
        except Exception:  # a module of an optional extra
            missing.append(info.name)
    return missing


def _exit_status(code: object) -> int:
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def _search_path(script: str, env: Mapping[str, str], base: list[str]) -> list[str]:
    extra = [os.path.abspath(p) for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    return [os.path.dirname(os.path.abspath(script)), *extra, *(p for p in base if p not in extra)]


def run_child(request: dict[str, Any], base_path: list[str]) -> None:
    """In the forked child: run the request's script and exit with its status (never returns)."""
    status = 1
    try:
        os.setsid()
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        tempfile.tempdir = None  # found again from this environment's TMPDIR
        null = os.open(os.devnull, os.O_RDONLY)
        out = os.open(request["out"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        err = os.open(request["err"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644) if request.get("err") else out
        os.dup2(null, 0)
        os.dup2(out, 1)
        os.dup2(err, 2)
        sys.stdin = open(0, closefd=False)  # noqa: SIM115 (the process's stdin, open until it exits)
        script = request["argv"][0]
        sys.argv = list(request["argv"])
        sys.path[:] = _search_path(script, request["env"], base_path)
        try:
            runpy.run_path(script, run_name="__main__")
            status = 0
        except SystemExit as e:
            status = _exit_status(e.code)
        except BaseException:
            traceback.print_exc()
            status = 1
        try:
            atexit._run_exitfuncs()
        except BaseException:
            traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
        os._exit(status)


def serve() -> None:
    """Answer requests on stdin until it closes, one child at a time."""
    own = [os.path.abspath(p) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    base_path = [p for p in sys.path[1:] if p not in own]  # without this file's folder and the server's PYTHONPATH
    replies = sys.stdout
    for line in sys.stdin:
        if not line.strip():
            continue
        request = json.loads(line)
        replies.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            run_child(request, base_path)
        replies.write(json.dumps({"pid": pid}) + "\n")
        replies.flush()
        _, wait_status = os.waitpid(pid, 0)
        replies.write(json.dumps({"status": os.waitstatus_to_exitcode(wait_status)}) + "\n")
        replies.flush()


# ---- the client ------------------------------------------------------------------------------------------


class Server:
    """A running ``python tests/preloaded.py``; :meth:`run` runs one script in a child of it at a time.

    :param env: the server's environment (its ``PYTHONPATH`` decides where the package is imported from)
    """

    def __init__(self, env: Mapping[str, str] | None = None, cwd: str | Path | None = None):
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve())], cwd=cwd,
                                     env=dict(os.environ if env is None else env), stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        ready = self._reply()
        if not ready.get("ready"):
            raise RuntimeError(f"tests/preloaded.py did not start: {ready}")

    def _reply(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"tests/preloaded.py ended with status {self.proc.wait()}")
        return json.loads(line)

    def run(self, argv: Sequence[str], cwd: str | Path, env: Mapping[str, str], out: Path, err: Path | None = None,
            timeout: float | None = None) -> int | None:
        """Run ``python *argv`` in ``cwd`` with ``env``, stdout in ``out`` and stderr in ``err`` (default: ``out``).

        :return: its exit status; None when ``timeout`` seconds passed first (the child's group is killed)
        """
        assert self.proc.stdin is not None
        request = {"argv": list(argv), "cwd": str(cwd), "env": dict(env), "out": str(out), "err": str(err or out)}
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        pid = self._reply()["pid"]
        expired = threading.Event()

        def kill() -> None:
            expired.set()
            try:
                os.killpg(pid, 9)
            except ProcessLookupError:
                pass

        timer = threading.Timer(timeout, kill) if timeout else None
        if timer:
            timer.start()
        try:
            status = int(self._reply()["status"])
        finally:
            if timer:
                timer.cancel()
        return None if expired.is_set() else status

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=30)


def preloadable(args: Sequence[str], env: Mapping[str, str]) -> bool:
    """Whether ``python *args`` runs in a child of the server as it would in a fresh interpreter: a script
    whose command line and environment ask nothing of the libraries' loading (the portable math mode does)."""
    return (bool(args) and str(args[0]).endswith(".py") and "--portable-math" not in args
            and env.get("FV_PORTABLE_MATH", "") != "1")


_shared: Server | None = None
_shared_lock = threading.Lock()


def _shared_server() -> Server:
    global _shared
    if _shared is None or _shared.proc.poll() is not None:
        env = {**os.environ, "MPLBACKEND": "Agg",
               "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")])}
        _shared = Server(env)
        atexit.register(_shared.close)
    return _shared


def run(cmd: Sequence[str], *, cwd: str | Path | None = None, env: Mapping[str, str] | None = None,
        timeout: float | None = None, check: bool = False) -> subprocess.CompletedProcess:
    """``subprocess.run(cmd, capture_output=True, text=True, stdin=DEVNULL, ...)`` for ``cmd`` = ``[sys.executable,
    SCRIPT, ...]``: in a child of this process's shared server when :func:`preloadable` (and the server is free),
    else as a real subprocess. Raises :class:`subprocess.TimeoutExpired` as ``subprocess.run`` does."""
    cmd = [str(c) for c in cmd]
    env = dict(os.environ if env is None else env)
    if cmd[0] != sys.executable or not preloadable(cmd[1:], env) or not _shared_lock.acquire(blocking=False):
        return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL, check=check)
    try:
        with tempfile.TemporaryDirectory(prefix="fv-preloaded-") as tmp:
            out, err = Path(tmp) / "stdout", Path(tmp) / "stderr"
            status = _shared_server().run(cmd[1:], cwd or os.getcwd(), env, out, err, timeout)
            stdout, stderr = (p.read_text(errors="replace") if p.exists() else "" for p in (out, err))
    finally:
        _shared_lock.release()
    if status is None:
        raise subprocess.TimeoutExpired(cmd, timeout or 0, stdout, stderr)
    result = subprocess.CompletedProcess(cmd, status, stdout, stderr)
    if check:
        result.check_returncode()
    return result


if __name__ == "__main__":
    missing = preload()
    print(json.dumps({"ready": True, "not_imported": missing}), flush=True)
    serve()
