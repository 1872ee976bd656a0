"""A TensorBoard server of the installed package for tests: on 127.0.0.1 and a free port, read through its
HTTP API, stopped by its pid."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

TENSORBOARD = str(Path(sys.executable).with_name("tensorboard"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class TensorBoard:
    """``tensorboard --logdir LOGDIR --host 127.0.0.1 --port P`` as a user starts it (``--load_fast false``:
    the Python reader, which needs no extra download); :meth:`get` / :meth:`post` read its JSON API."""

    def __init__(self, logdir: str | Path, args: tuple[str, ...] = ()) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = subprocess.Popen(
            [TENSORBOARD, "--logdir", str(logdir), "--host", "127.0.0.1", "--port", str(self.port), "--load_fast", "false",
             "--reload_interval", "1", *args],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"})
        end = time.time() + 60
        while True:
            try:
                self.get("data/logdir")
                break
            except OSError:
                if self.proc.poll() is not None or time.time() > end:
                    err = self.proc.stderr.read().decode() if self.proc.stderr else ""
                    self.stop()
                    raise RuntimeError(f"tensorboard did not start: {err[-2000:]}") from None
                time.sleep(0.3)

    def get(self, path: str) -> Any:
        with urllib.request.urlopen(f"{self.url}/{path}", timeout=30) as r:
            return json.loads(r.read())

    def post(self, path: str, body: dict[str, Any]) -> Any:
        req = urllib.request.Request(f"{self.url}/{path}", data=json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json", "X-TensorBoard-Feature-Flags": "{}"})
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read())

    def wait_for(self, check, timeout: float = 60.0) -> Any:
        """Poll ``check(self)`` until it returns something truthy (the server loads the logdir in the background)."""
        end = time.time() + timeout
        while True:
            value = check(self)
            if value or time.time() > end:
                return value
            time.sleep(0.5)

    def plugins(self) -> dict[str, Any]:
        return self.get("data/plugins_listing")

    def layout(self) -> dict[str, Any]:
        return self.get("data/plugin/custom_scalars/layout")

    def session_groups(self, size: int = 1000) -> list[dict[str, Any]]:
        body = {"experimentName": "", "allowedStatuses": ["STATUS_UNKNOWN", "STATUS_SUCCESS", "STATUS_FAILURE",
                                                          "STATUS_RUNNING"],
                "colParams": [], "startIndex": 0, "sliceSize": size}
        return self.post("data/plugin/hparams/session_groups", body).get("sessionGroups", [])

    def experiment(self) -> dict[str, Any]:
        return self.post("data/plugin/hparams/experiment", {"experimentName": ""})

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        if self.proc.stderr:
            self.proc.stderr.close()

    def __enter__(self) -> TensorBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
