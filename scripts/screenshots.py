"""The dashboard screenshots of docs/: TensorBoard (this environment's) and headless Chromium, rerunnable.

    python scripts/screenshots.py                 # writes docs/img/tensorboard_{run,study,grid}.png

Chromium comes from the Debian archive (``sudo apt-get install -y chromium``); the script names it and stops
if it is missing. What each picture shows:

- ``tensorboard_run.png``: the Custom Scalars dashboard of a short MAPPO run trained here
  (``experiments/train.py``, 8192 env steps, evaluations every 2048);
- ``tensorboard_study.png``: the HParams table of the committed study
  ``reports/hpo/mappo_network_aware_reward_v2`` (its board rebuilt from its ``study.db`` in a temporary folder);
- ``tensorboard_grid.png``: the Custom Scalars dashboard of the committed grid ``reports/network_aware``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars")


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def screenshot(chromium: str, logdir: Path, fragment: str, png: Path, size: str, wait_ms: int) -> None:
    """Start ``tensorboard --logdir logdir`` on 127.0.0.1, let Chromium draw ``#fragment`` into ``png``, stop both."""
    port = _port()
    tb = subprocess.Popen([str(Path(sys.executable).with_name("tensorboard")), "--logdir", str(logdir), "--host", "127.0.0.1",
                           "--port", str(port), "--load_fast", "false"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.time() + 60
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/data/logdir", timeout=5).read()
                break
            except OSError:
                if time.time() > end or tb.poll() is not None:
                    raise SystemExit(f"tensorboard --logdir {logdir} did not start") from None
                time.sleep(0.5)
        time.sleep(3)  # the server's first load of the logdir
        with tempfile.TemporaryDirectory(prefix="fv-chromium-") as profile:
            subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--screenshot={png}",
                            f"--window-size={size}", f"--virtual-time-budget={wait_ms}",
                            f"http://127.0.0.1:{port}/?darkMode=false#{fragment}"],
                           check=True, timeout=180, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    finally:
        os.kill(tb.pid, signal.SIGTERM)
        tb.wait(timeout=30)
    print(f"wrote {png}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "docs" / "img"), help="folder of the PNGs")
    p.add_argument("--chromium", default=shutil.which("chromium") or "chromium", help="the Chromium binary")
    p.add_argument("--env-steps", type=int, default=8192, help="simulator steps of the run pictured")
    p.add_argument("--wait-ms", type=int, default=20_000, help="virtual time Chromium gives each page to draw")
    a = p.parse_args()
    if shutil.which(a.chromium) is None:
        print(f"--chromium={a.chromium!r} is not installed; install it with: sudo apt-get install -y chromium", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="fv-screens-") as tmp:
        run = Path(tmp) / "runs" / "mappo_s0"
        subprocess.run([sys.executable, "experiments/train.py", "--method", "mappo", "--env-steps", str(a.env_steps),
                        "--eval-freq", str(max(1, a.env_steps // 4)), "--eval-episodes", "5", "--run-dir", str(run),
                        "--no-progress-bar"], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        screenshot(a.chromium, run.parent, "custom_scalars", out / "tensorboard_run.png", "1400,1000", a.wait_ms)

        import optuna

        from fv_sb3.dashboards.study import write_study_board

        record = ROOT / "reports" / "hpo" / "mappo_network_aware_reward_v2"
        storage = f"sqlite:///{record / 'study.db'}"
        study = optuna.load_study(study_name=optuna.get_all_study_names(storage)[0], storage=storage)
        write_study_board(study, Path(tmp) / "study", ["episode_reward_mean"], (record / "summary.md").read_text())
        screenshot(a.chromium, Path(tmp) / "study", "hparams", out / "tensorboard_study.png", "1600,1000", a.wait_ms)
    screenshot(a.chromium, ROOT / "reports" / "network_aware", "custom_scalars", out / "tensorboard_grid.png", "1400,1000",
               a.wait_ms)
    return 0


if __name__ == "__main__":
    sys.exit(main())
