"""``--launcher ray``: the grid as Ray tasks on a two-node cluster of this machine with token authentication.

The run folders travel as bytes (no shared filesystem); the tables equal the local launcher's byte for
byte; a worker node killed mid-grid, a driver killed with kill -9, and a job failing by its own error
lose nothing; the local launcher never imports Ray; bad options stop before any work.
"""

from __future__ import annotations

import importlib.util
import io
import json
import os
import signal
import subprocess
import sys
import tarfile
import time
import types
from pathlib import Path

import pytest

from fv_sb3.launch.cluster import LocalCluster
from fv_sb3.launch.files import pack_folder, rewrite_event_file, rewrite_paths, unpack_folder
from fv_sb3.tuning.storage import cluster_storage_problem

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
SCRIPT = ROOT / "experiments" / "ablation.py"
GRID = ["--quick", "--seeds", "0,1", "--methods", "mappo,onboard,mmde", "--env-steps", "1024", "--no-figures",
        "--no-progress"]
"""7 jobs of every kind: two heuristics, two trainings (one PPO update each), their two generalization cells and
the heuristic's; the figures are compared by the plain tests of the reports."""
TABLES = ("table3.csv", "table3.md", "stats.csv", "stats.md", "generalization.csv", "generalization.md")
FAILING_POLICY = '''
class Raises:
    """A policy that builds, then fails as its episode starts."""

    obs_layout = "local"
    name = "raises"

    def reset(self, env, seed=None):
        raise RuntimeError("this policy cannot reset")

    def act(self, observations):
        return {}
'''

pytestmark = pytest.mark.xdist_group("ray")  # one cluster for the module: its tests share an xdist worker


# ---- pure helpers: packing, unpacking, paths ---------------------------------------------------------


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_packed_folder_unpacks_to_the_same_files_and_replaces_the_old_one(tmp_path):
    src = tmp_path / "src"
    (src / "train" / "checkpoints").mkdir(parents=True)
    (src / "result.json").write_text('{"status": "finished"}')
    (src / "train" / "checkpoints" / "model_1_steps.zip").write_bytes(os.urandom(3000))
    (src / "train" / ".config.yml.123.tmp").write_text("half written")  # an atomic writer's leftover: not sent
    dest = tmp_path / "out" / "job"
    dest.mkdir(parents=True)
    (dest / "stale.txt").write_text("from before")
    unpack_folder(pack_folder(src), dest)
    assert _tree(dest) == {k: v for k, v in _tree(src).items() if not k.endswith(".tmp")}
    assert sorted(p.name for p in dest.parent.iterdir()) == ["job"]  # no staging folder left


def test_an_archive_leaving_its_folder_is_refused_and_the_old_folder_stays(tmp_path):
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("../escaped.txt")
        info.size = 1
        tar.addfile(info, io.BytesIO(b"x"))
    dest = tmp_path / "job"
    dest.mkdir()
    (dest / "result.json").write_text("{}")
    with pytest.raises(tarfile.TarError):
        unpack_folder(buf.getvalue(), dest)
    assert not (tmp_path / "escaped.txt").exists() and (dest / "result.json").read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["job"]


def test_paths_are_rewritten_in_text_files_and_tensorboard_events(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from torch.utils.tensorboard import SummaryWriter

    work = tmp_path / "fv-job-abc" / "job"
    (work / "train").mkdir(parents=True)
    (work / "train" / "config.yml").write_text(f"train:\n  run_dir: {work}/train\n")
    (work / "result.json").write_text(f'{{"folder": "{work}", "model": "{work}/train/final_model.zip"}}')
    (work / "train" / "model.zip").write_bytes(str(work).encode())  # binary: left as it is
    writer = SummaryWriter(str(work / "train"))
    writer.add_scalar("rollout/ep_rew_mean", 1.5, 1)
    writer.add_text("hyperparameters", f"|train.run_dir|{work}/train|", 0)
    writer.close()
    changed = rewrite_paths(work, {str(work): "/data/out/network_aware/runs/mappo_s0"})
    assert {p.name for p in changed} >= {"config.yml", "result.json"} and len(changed) == 3
    assert (work / "train" / "config.yml").read_text() == "train:\n  run_dir: /data/out/network_aware/runs/mappo_s0/train\n"
    assert str(work) not in (work / "result.json").read_text()
    ea = EventAccumulator(str(work / "train"))
    ea.Reload()
    text = ea.Tensors("hyperparameters/text_summary")[0].tensor_proto.string_val[0].decode()
    assert text == "|train.run_dir|/data/out/network_aware/runs/mappo_s0/train|"
    assert [e.value for e in ea.Scalars("rollout/ep_rew_mean")] == [1.5]
    events = next((work / "train").glob("events.out.tfevents.*"))
    assert not rewrite_event_file(events, {str(work): "/elsewhere"})  # nothing left to replace: untouched


# ---- command lines -------------------------------------------------------------------------------------


def _run(args: list[str], env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, env=env or _env(), capture_output=True,
                          text=True, timeout=timeout)


def _env(extra: dict[str, str] | None = None, pythonpath: tuple[str, ...] = ()) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *pythonpath, os.environ.get("PYTHONPATH", "")])
    return {**env, **(extra or {})}


def _one_error_line(p: subprocess.CompletedProcess) -> str:
    assert p.returncode == 2, p.stdout[-1000:] + p.stderr[-2000:]
    assert "Traceback" not in p.stderr
    errors = [ln for ln in p.stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1, p.stderr
    return errors[0]


def test_a_local_grid_never_imports_ray(tmp_path):
    code = ("import runpy, sys; sys.argv = sys.argv[1:]\n"
            "try:\n    runpy.run_path(sys.argv[0], run_name='__main__')\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "print('RAY', sorted(m for m in sys.modules if m == 'ray' or m.startswith(('ray.', 'fv_sb3.launch.ray_tasks'))))")
    p = subprocess.run([sys.executable, "-c", code, str(SCRIPT), "--methods", "onboard", "--seeds", "0",
                        "--heuristic-episodes", "1", "--generalization", "none", "--jobs", "0", "--no-figures",
                        "--no-progress", "--compare-to", "none", "--out", str(tmp_path / "out")],
                       cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "RAY []" in p.stdout, p.stdout[-500:]


def _script():
    spec = importlib.util.spec_from_file_location("ray_cli_ablation", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["ray_cli_ablation"] = mod  # dataclasses resolve the Args annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


def _main_error(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        _script().main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    errors = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(errors) == 1, err
    return errors[0]


@pytest.mark.parametrize("args, named", [
    (["--launcher", "slurm"], "--launcher 'slurm' is not allowed; allowed: local, ray"),
    (["--launcher", "ray", "--ray-address", " "], "--ray-address ' ' is not allowed"),
])
def test_a_bad_launcher_option_is_one_line_before_any_work(args, named, tmp_path, capsys):
    assert named in _main_error([*GRID, "--out", str(tmp_path / "out"), *args], capsys)
    assert not (tmp_path / "out").exists()


def test_the_ray_launcher_without_ray_installed_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails, as where it is not installed
    line = _main_error([*GRID, "--out", str(tmp_path / "out"), "--launcher", "ray"], capsys)
    assert "--launcher 'ray' needs Ray" in line and "pip install -e '.[ray]'" in line
    assert not (tmp_path / "out").exists()


def test_an_unreachable_cluster_is_one_line_before_any_work(tmp_path):
    pytest.importorskip("ray")
    with socket_port() as port:  # nothing listens there
        p = _run([*GRID, "--out", str(tmp_path / "out"), "--launcher", "ray", "--ray-address", f"127.0.0.1:{port}"],
                 timeout=180)
    line = _one_error_line(p)
    assert f"--ray-address '127.0.0.1:{port}' cannot be reached" in line and "HOST:PORT" in line
    assert not list((tmp_path / "out").rglob("result.json"))


class socket_port:
    """A free local TCP port, bound while the block runs so that nothing else takes it (and nothing answers)."""

    def __enter__(self) -> int:
        import socket

        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        return int(self.sock.getsockname()[1])

    def __exit__(self, *exc: object) -> None:
        self.sock.close()


# ---- tuning: the storage the nodes share ----------------------------------------------------------------


@pytest.mark.parametrize("url, ips, refused", [
    ("sqlite:////data/study.db", ["10.0.0.1", "10.0.0.2"], True),
    ("sqlite:////data/study.db", ["127.0.0.1", "127.0.0.1"], False),  # a cluster of one machine
    ("postgresql://fv:pw@db:5432/fv", ["10.0.0.1", "10.0.0.2"], False),
])
def test_a_sqlite_study_is_refused_on_nodes_of_several_addresses(url, ips, refused):
    problem = cluster_storage_problem(url, ips)
    assert (problem is not None) == refused
    if refused:
        assert problem.startswith(f"--storage {url!r}") and "10.0.0.1, 10.0.0.2" in problem
        assert "postgresql://" in problem and "one machine only" in problem


def test_tune_reward_on_a_cluster_of_two_machines_refuses_its_default_sqlite_in_one_line(tmp_path, capsys, monkeypatch):
    pytest.importorskip("ray")
    from tuning_fakes import FakeObjective, load_script

    from fv_sb3 import runtime
    from fv_sb3.launch import ray_tasks

    monkeypatch.setattr(ray_tasks, "connect", lambda address: {"nodes": 2, "cpus": 2})
    monkeypatch.setattr(ray_tasks, "alive_node_ips", lambda: ["10.0.0.1", "10.0.0.2"])
    monkeypatch.setattr(runtime, "keep_freed_memory", lambda: False)  # this test process keeps its allocator
    with pytest.raises(SystemExit) as exc:
        load_script("hpo/tune_reward.py").main(["--launcher", "ray", "--trials", "2", "--out", str(tmp_path / "study")],
                                               objective_factory=FakeObjective)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    [line] = [ln for ln in err.splitlines() if "error:" in ln]
    assert f"--storage 'sqlite:///{tmp_path / 'study' / 'study.db'}' is a SQLite file" in line
    assert "Traceback" not in err and not (tmp_path / "study" / "study.db").exists()


# ---- a two-node cluster on this machine --------------------------------------------------------------


@pytest.fixture(scope="module")
def policies_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("policies")
    (d / "fv_failing_policy.py").write_text(FAILING_POLICY)
    return d


@pytest.fixture(scope="module")
def cluster(policies_dir):
    pytest.importorskip("ray")
    c = LocalCluster([str(ROOT), str(TESTS), str(policies_dir)], env=_env())
    try:
        yield c.start()
    finally:
        c.stop()


@pytest.fixture(scope="module")
def local_out(tmp_path_factory) -> Path:
    """The grid on the local launcher, the reference."""
    out = tmp_path_factory.mktemp("local") / "out"
    p = _run([*GRID, "--jobs", "2", "--out", str(out)])
    assert p.returncode == 0, p.stderr[-3000:]
    return out


def _ray_grid(cluster: LocalCluster, out: Path, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return _run([*GRID, "--launcher", "ray", "--out", str(out), *extra], env=cluster.driver_env, timeout=timeout)


def _same_tables(a: Path, b: Path) -> None:
    for name in TABLES:
        assert (a / "network_aware" / name).read_bytes() == (b / "network_aware" / name).read_bytes(), name


def test_the_grid_on_ray_gives_the_local_launchers_tables_byte_for_byte(cluster, local_out, tmp_path):
    out = tmp_path / "out"
    p = _ray_grid(cluster, out)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    assert "grid: 7 ran, 0 skipped" in p.stdout
    assert "ray: 7 jobs on " in p.stdout and "task overhead" in p.stdout, p.stdout
    _same_tables(local_out, out)
    root = out / "network_aware"
    for path in root.rglob("*"):  # nothing records a worker's temporary folder
        if path.is_file() and path.suffix != ".zip":
            assert b"fv-job-" not in path.read_bytes(), path
    for rel in ("runs/mappo_s0/train/config.yml", "runs/mappo_s1/train/eval.csv", "runs/mappo_s1/train/best_model.json"):
        ours, local = (root / rel).read_text(), (local_out / "network_aware" / rel).read_text()
        assert ours.replace(str(out), "OUT") == local.replace(str(local_out), "OUT"), rel
    assert (root / "runs/mappo_s0/train/final_model.zip").is_file()
    assert list((root / "runs/mappo_s0/train").glob("events.out.tfevents.*"))


def test_a_failing_job_is_reported_with_its_traceback_and_the_others_finish(cluster, tmp_path):
    out = tmp_path / "out"
    p = _ray_grid(cluster, out, "--methods", "onboard,mmde", "--policy", "fv_failing_policy:Raises",
                  "--generalization", "none")
    assert p.returncode == 1, p.stdout[-2000:] + p.stderr[-3000:]
    assert "Traceback" in p.stderr and "RuntimeError: this policy cannot reset" in p.stderr
    assert "grid: 2 ran, 0 skipped (finished before), 1 failed" in p.stdout
    assert (out / "network_aware" / "runs" / "onboard" / "result.json").is_file()
    assert not (out / "network_aware" / "runs" / "raises" / "result.json").exists()


def test_a_configuration_file_travels_with_its_training_job(tmp_path, monkeypatch):
    """The task trains from the file's bytes, not from its path (which does not exist where it runs here), and
    its results record the driver's path."""
    ray_tasks = pytest.importorskip("fv_sb3.launch.ray_tasks")
    from fv_sb3.study.jobs import AblationSettings, Job

    fake_ray = types.SimpleNamespace(get_runtime_context=lambda: types.SimpleNamespace(get_node_id=lambda: "n0"),
                                     util=types.SimpleNamespace(get_node_ip_address=lambda: "127.0.0.1"))
    monkeypatch.setattr(ray_tasks, "ray", fake_ray)
    driver_path = str(tmp_path / "driver-only" / "lean.yml")  # never created
    text = b"method: mappo\ndefault:\n  n_steps: 64\nenv_overrides:\n  battery_coef: 1.5\n"
    job = Job("train", "mappo+lean", "network_aware", str(tmp_path / "out" / "runs" / "mappo+lean_s0"), seed=0)
    settings = AblationSettings(env_steps=512, episodes=1, eval_freq=0, checkpoint_freq=0, configs={"mappo+lean": driver_path})
    res = ray_tasks.run_task(job, settings, [sys.executable, "ablation.py"], hyperparams=(driver_path, text))
    assert res["status"] == "finished", res["traceback"]
    unpack_folder(res["folder"], Path(job.folder))
    recorded = json.loads((Path(job.folder) / "result.json").read_text())["settings"]
    assert recorded["hyperparams_file"] == driver_path and recorded["env_overrides"] == {"battery_coef": 1.5}
    assert recorded["hyperparams"]["n_steps"] == 64
    assert f"hyperparams_file: {driver_path}" in (Path(job.folder) / "train" / "config.yml").read_text()
    plain = ray_tasks.run_task(job, settings, [sys.executable, "ablation.py"])  # without the bytes: the path is read
    assert plain["status"] == "error" and "does not exist" in plain["error"]


def _wait_for(cond, proc: subprocess.Popen, timeout: float = 240) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert proc.poll() is None, "the grid ended before the moment the test waits for"
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


@pytest.mark.slow  # two grids on the cluster, ~50 s
def test_a_driver_killed_mid_grid_and_rerun_skips_the_finished_jobs(cluster, local_out, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, str(SCRIPT), *GRID, "--launcher", "ray", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=cluster.driver_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "network_aware" / "runs" / "onboard" / "result.json"
    _wait_for(first.is_file, proc)
    os.kill(proc.pid, signal.SIGKILL)  # by its own pid, while the trainings run on the cluster
    proc.wait()
    finished = {p.parent.name: p.stat().st_mtime_ns for p in (out / "network_aware").rglob("result.json")
                if p.parent.name != "train"}
    assert "onboard" in finished and len(finished) < 7
    rerun = _ray_grid(cluster, out)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert f"{7 - len(finished)} ran, {len(finished)} skipped (finished before" in rerun.stdout, rerun.stdout
    for name, mtime in finished.items():
        path = next(p for p in (out / "network_aware").rglob("result.json") if p.parent.name == name)
        assert path.stat().st_mtime_ns == mtime, name
    _same_tables(local_out, out)


@pytest.mark.slow  # ~30 s
def test_a_study_runs_its_worker_loops_as_ray_tasks_on_one_study(cluster, tmp_path):
    out = tmp_path / "study"
    p = subprocess.run([sys.executable, str(TESTS / "tuning_fakes.py"), "--sleep", "0.2", "--",
                        "--launcher", "ray", "--n-jobs", "2", "--trials", "6", "--quick", "--out", str(out)],
                       cwd=ROOT, env=cluster.driver_env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    assert "2 worker(s) as Ray tasks" in p.stdout and "6 finished in the study" in p.stdout, p.stdout
    [per_node] = [ln for ln in p.stdout.splitlines() if ln.startswith("ray: worker loops per node: ")]
    assert sum(int(part.rsplit(": ", 1)[1]) for part in per_node.split("node: ", 1)[1].split(", ")) == 2
    assert (out / "best.yaml").is_file() and (out / "trials.csv").read_text().count("\n") == 7


@pytest.mark.slow  # ~40 s
def test_the_comparison_trains_on_the_cluster_and_reuses_a_shipped_run_folder(cluster, local_out, tmp_path):
    out = tmp_path / "cmp"
    record = ROOT / "reports" / "hpo" / "mappo_network_aware_reward_v2"
    p = subprocess.run([sys.executable, "hpo/compare_tuned.py", "--study-dir", str(record), "--out", str(out),
                        "--seeds", "2", "--env-steps", "1024", "--episodes", "2", "--launcher", "ray",
                        "--defaults-from", str(local_out / "network_aware" / "runs")],
                       cwd=ROOT, env=cluster.driver_env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    assert "4 runs as Ray tasks" in p.stdout and "default seed 1: reward" in p.stdout and "(reused)" in p.stdout
    for s in (0, 1):
        assert (out / "final" / "tuned" / f"seed_{s}" / "final_model.zip").is_file()
        ev = json.loads((out / "final" / "default" / f"seed_{s}" / "default_reward_eval.json").read_text())
        assert ev["run_dir"] == str(local_out / "network_aware" / "runs" / f"mappo_s{s}" / "train")
    assert "fv-call-" not in (out / "final" / "tuned" / "seed_0" / "config.yml").read_text()
    assert json.loads((out / "comparison.json").read_text())["stats"]["episode_reward_mean"]["diff_ci"]


@pytest.mark.slow  # ~30 s
def test_a_worker_node_killed_mid_grid_leaves_the_grid_complete(cluster, local_out, tmp_path):
    """Last of the module: the cluster keeps only its head node afterwards."""
    out = tmp_path / "out"
    cmd = [sys.executable, str(SCRIPT), *GRID, "--launcher", "ray", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=cluster.driver_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    _wait_for(lambda: cluster.busy_on("worker") and cluster.busy_on("head"), proc)
    cluster.kill("worker")  # its raylet and the worker process running a task
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stdout[-2000:] + stderr[-3000:]
    assert "grid: 7 ran, 0 skipped" in stdout, stdout
    _same_tables(local_out, out)
