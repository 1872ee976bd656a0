"""Running a study: worker processes, resume, Ctrl-C, kill -9, the schema race, PostgreSQL, a real quick run.

``hpo/tune_reward.py`` runs with the fake objective of ``tests/tuning_fakes.py`` (no training): its
``main`` in this process, or the script in a process of its own where that process is interrupted or
killed. The last test trains for real.
"""

from __future__ import annotations

import collections
import functools
import json
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import optuna
import preloaded
import pytest
import sqlalchemy.exc
import yaml
from optuna.trial import TrialState
from tuning_fakes import FakeObjective, load_script

from fv_sb3 import tuning
from fv_sb3.env import make_config
from fv_sb3.marl.hyperparams import load_hyperparams
from fv_sb3.study.jobs import config_row
from fv_sb3.tuning import storage as storage_mod

ROOT = Path(__file__).resolve().parents[1]
FAKE = ROOT / "tests" / "tuning_fakes.py"
SCRIPT = ROOT / "hpo" / "tune_reward.py"
optuna.logging.set_verbosity(optuna.logging.WARNING)
tune_reward = load_script("hpo/tune_reward.py")


@pytest.fixture
def main(monkeypatch):
    """``hpo/tune_reward.py``'s main in this process with the fake objective (the process's settings kept)."""
    monkeypatch.setattr(tuning, "setup_process", lambda **kw: None)

    def run(*args: str, sleep: float = 0.05) -> int:
        return tune_reward.main(list(args), objective_factory=functools.partial(FakeObjective, sleep=sleep))

    return run


def _cmd(*args: str, sleep: float) -> list[str]:
    """``hpo/tune_reward.py args`` with the fake objective, as a process of its own."""
    return [sys.executable, str(FAKE), "--sleep", str(sleep), "--", *args]


def _load(storage: str, name: str):
    return optuna.load_study(study_name=name, storage=tuning.make_storage(storage))


def _wait_for(predicate, what: str, timeout: float = 90.0) -> None:
    end = time.time() + timeout
    while time.time() < end:
        try:
            if predicate():
                return
        except (KeyError, sqlalchemy.exc.SQLAlchemyError):  # study not created yet
            pass
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _in_objective(storage: str, after: int) -> bool:
    """True once ``after`` trials are complete and the fake objective of the next one sleeps (its last attr is set)."""
    trials = _load(storage, "s").trials
    return (sum(t.state == TrialState.COMPLETE for t in trials) >= after
            and any(t.state == TrialState.RUNNING and "hyperparams" in t.user_attrs for t in trials))


def _check_all_trials_once(study, n: int) -> None:
    trials = study.get_trials()
    seen = [(t.number, t.state.name, t.user_attrs.get("error")) for t in trials]
    assert [t.number for t in trials] == list(range(n)), seen  # none lost, none duplicated
    assert all(t.state == TrialState.COMPLETE for t in trials)
    assert len({t.user_attrs["worker"]["pid"] for t in trials}) == 2  # both workers worked


# ---- workers, resume, Ctrl-C -----------------------------------------------------------------------


def test_two_worker_processes_share_one_sqlite_study(tmp_path, main):
    assert main("--trials", "6", "--n-jobs", "2", "--out", str(tmp_path), "--study-name", "s", sleep=0.2) == 0
    _check_all_trials_once(_load(tuning.default_storage(tmp_path), "s"), 6)
    assert (tmp_path / "best.yaml").exists() and (tmp_path / "summary.md").exists()


def test_two_runs_sharing_a_study_each_count_their_own_trials(tmp_path):
    """Two invocations of the script on one study at once: each records the trials it ran, not the study's growth."""
    storage = tuning.default_storage(tmp_path)
    args = ["--trials", "10", "--out", str(tmp_path), "--study-name", "s", "--no-tensorboard"]
    first = subprocess.Popen(_cmd(*args, "--seed", "0", sleep=0.3), cwd=ROOT, stdout=subprocess.DEVNULL)
    _wait_for(lambda: len(_load(storage, "s").trials) >= 2, "the first run's trials")
    second = subprocess.run(_cmd(*args, "--seed", "1", sleep=0.3), cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert first.wait(timeout=120) == 0 and second.returncode == 0, second.stderr[-2000:]
    runs = json.loads((tmp_path / "invocations.json").read_text())
    trials = [t for t in _load(storage, "s").trials if t.state == TrialState.COMPLETE]
    own = collections.Counter(t.user_attrs["invocation"] for t in trials)
    assert len(runs) == 2 and sorted(r["ran"] for r in runs) == sorted(own.values())
    assert sum(r["ran"] for r in runs) == len(trials) and min(own.values()) >= 1


def test_rerun_continues_the_study_and_keeps_finished_trials(tmp_path, main):
    storage = tuning.default_storage(tmp_path)
    assert main("--trials", "2", "--out", str(tmp_path), "--study-name", "s") == 0
    first = {t.number: (t.params, t.value) for t in _load(storage, "s").trials}
    assert main("--trials", "4", "--out", str(tmp_path), "--study-name", "s") == 0
    trials = _load(storage, "s").trials
    assert len(trials) == 4 and all(t.state == TrialState.COMPLETE for t in trials)
    assert {t.number: (t.params, t.value) for t in trials[:2]} == first
    assert trials[0].params == tuning.DEFAULT_PARAMS  # trial 0: the paper's defaults
    best = yaml.safe_load((tmp_path / "best.yaml").read_text())
    load_hyperparams("mappo", file=tmp_path / "best.yaml")  # the --hyperparams format
    assert config_row(tmp_path / "best.yaml") == "mappo+best"  # and a configuration row of the ablation
    make_config("network_aware", **best["env_overrides"])
    assert "Trial 0 is the paper's defaults" in (tmp_path / "summary.md").read_text()


def test_ctrl_c_leaves_the_study_consistent_and_a_rerun_finishes_it(tmp_path, main):
    storage = tuning.default_storage(tmp_path)
    p = subprocess.Popen(_cmd("--trials", "4", "--out", str(tmp_path), "--study-name", "s", sleep=1.0), cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: _in_objective(storage, after=1), "the objective of a trial after a complete one")
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130, err
    trials = _load(storage, "s").trials
    assert not any(t.state == TrialState.RUNNING for t in trials)
    assert trials[-1].state == TrialState.FAIL and "error" not in trials[-1].user_attrs
    done = [(t.number, t.params, t.value) for t in trials if t.state == TrialState.COMPLETE]
    assert main("--trials", "4", "--out", str(tmp_path), "--study-name", "s") == 0
    study = _load(storage, "s")
    assert tuning.count_finished(study) == 4
    assert [(t.number, t.params, t.value) for t in study.trials if t.number in {d[0] for d in done}] == done


def test_multi_objective_reports_the_pareto_front(tmp_path, main):
    assert main("--multi-objective", "--trials", "4", "--out", str(tmp_path)) == 0
    assert (tmp_path / "pareto.png").exists() and list((tmp_path / "pareto").glob("trial_*.yaml"))
    assert "## Pareto front" in (tmp_path / "summary.md").read_text()


# ---- trials of a killed worker -------------------------------------------------------------------


def test_a_trial_left_running_by_a_killed_worker_is_marked_failed_at_the_next_start(tmp_path, main, capsys):
    storage = tuning.default_storage(tmp_path)
    p = subprocess.Popen(_cmd("--trials", "2", "--out", str(tmp_path), "--study-name", "s", sleep=120), cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: _in_objective(storage, after=0), "the objective of a trial")
    finally:
        p.kill()  # SIGKILL: no Optuna bookkeeping, the trial stays RUNNING
        p.wait()
    assert [t.state for t in _load(storage, "s").trials] == [TrialState.RUNNING]
    capsys.readouterr()
    assert main("--trials", "2", "--out", str(tmp_path), "--study-name", "s") == 0
    assert "marked 1 trial(s) left RUNNING by a worker that is gone as FAIL (trial 0)" in capsys.readouterr().out
    study = _load(storage, "s")
    trials = study.trials
    assert trials[0].state == TrialState.FAIL and "lost" in trials[0].user_attrs and "error" not in trials[0].user_attrs
    assert [t.state for t in trials[1:]] == [TrialState.COMPLETE] * 2  # the target: 2 finished trials
    assert tuning.count_finished(study) == 2
    assert trials[1].params == tuning.DEFAULT_PARAMS  # the lost defaults trial is run again
    summary = (tmp_path / "summary.md").read_text()
    assert "| FAIL | 1 |" in summary and "| COMPLETE | 2 |" in summary and "| RUNNING |" not in summary
    assert "trial 0 (FAIL): its worker process ended while it ran" in summary
    assert "The paper's defaults (trial 1) at the same budget" in summary


@pytest.mark.filterwarnings("ignore:Heartbeat of storage")  # trials asked by hand, as a worker's would be
def test_only_trials_of_workers_that_are_gone_are_marked_failed(tmp_path):
    study = tuning.create_study(tuning.default_storage(tmp_path), "s", ["maximize"])
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    host = socket.gethostname()
    owners = [{"host": host, "pid": os.getpid(), "started": None},  # this process: alive
              {"host": host, "pid": gone.pid, "started": None},  # ended
              {"host": "another-machine", "pid": gone.pid, "started": None},  # left to the heartbeat
              None]  # no owner recorded: left to the heartbeat
    for owner in owners:
        trial = study.ask()
        if owner is not None:
            trial.set_user_attr("worker", owner)
    assert tuning.fail_lost_trials(study) == [1]
    assert [t.state for t in study.trials] == [TrialState.RUNNING, TrialState.FAIL, TrialState.RUNNING, TrialState.RUNNING]
    assert tuning.count_finished(study) == 0  # a lost trial does not count towards the target


# ---- several processes creating one new database -------------------------------------------------


RACE = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from fv_sb3.tuning import create_study
    folder, me, n = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    for i in range(n):  # a barrier per database: both processes create it at the same moment
        (folder / f"ready_{i}_{me}").touch()
        end = time.time() + 60
        while len(list(folder.glob(f"ready_{i}_*"))) < 2:
            if time.time() > end:
                sys.exit(f"the other process did not reach database {i}")
            time.sleep(0.0005)
        create_study(f"sqlite:///{folder / f'db_{i}.db'}", "s", ["maximize"])
    print("ok")
""")


def test_two_processes_creating_new_sqlite_studies_at_once_both_succeed(tmp_path):
    n = 8
    procs = [subprocess.Popen([sys.executable, "-c", RACE, str(tmp_path), me, str(n)], cwd=ROOT, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for me in ("a", "b")]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0 and out.strip() == "ok", err[-2000:]
    for i in range(n):
        assert optuna.get_all_study_names(f"sqlite:///{tmp_path / f'db_{i}.db'}") == ["s"]


@pytest.mark.parametrize("error", [
    sqlalchemy.exc.IntegrityError("INSERT INTO alembic_version", {}, Exception("UNIQUE constraint failed")),
    sqlalchemy.exc.OperationalError("CREATE TABLE studies", {}, Exception("table studies already exists")),
])
def test_create_study_tries_again_when_another_process_creates_the_schema(tmp_path, monkeypatch, error):
    real, calls = storage_mod.make_storage, []

    def flaky(url):
        calls.append(url)
        if len(calls) < 3:
            raise error
        return real(url)

    monkeypatch.setattr(storage_mod, "make_storage", flaky)
    study = tuning.create_study(tuning.default_storage(tmp_path), "s", ["maximize"])
    assert study.study_name == "s" and len(calls) == 3


def test_create_study_does_not_retry_an_unreachable_database(tmp_path, monkeypatch):
    calls = []

    def down(url):
        calls.append(url)
        raise sqlalchemy.exc.OperationalError("connect", {}, Exception("could not connect to server: Connection refused"))

    monkeypatch.setattr(storage_mod, "make_storage", down)
    with pytest.raises(tuning.StorageError, match=r"^--storage .*cannot be opened .*Connection refused"):
        tuning.create_study("postgresql://fv@127.0.0.1:1/db", "s", ["maximize"])
    assert len(calls) == 1


# ---- the real objective ----------------------------------------------------------------------------


def test_quick_run_of_the_real_script(tmp_path):
    r = preloaded.run([sys.executable, str(SCRIPT), "--quick", "--trials", "2", "--out", str(tmp_path)],
                       timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    for name in ("best.yaml", "summary.md", "history.png", "importances.png", "trials.csv", "invocations.json"):
        assert (tmp_path / name).exists(), name
    hp = load_hyperparams("mappo", file=tmp_path / "best.yaml")
    assert hp.env_steps == 200_000
    assert list((tmp_path / "trials" / "trial_0000" / "seed_1").glob("events.out.tfevents.*"))
    assert not list(tmp_path.rglob(".*.tmp"))  # every atomic write finished


# ---- PostgreSQL: the scale-out storage ----------------------------------------------------------


def _pg_bin() -> Path | None:
    for cand in [shutil.which("pg_ctl"), *sorted(Path("/usr/lib/postgresql").glob("*/bin/pg_ctl"), reverse=True)]:
        if cand and Path(cand).exists():
            return Path(cand).resolve().parent
    return None


@pytest.fixture
def postgres_url():
    try:
        import psycopg2  # noqa: F401
    except ImportError:
        pytest.skip("psycopg2 is not installed (pip install psycopg2-binary, or fv_sb3[postgres])")
    bindir = _pg_bin()
    if bindir is None or not (bindir / "initdb").exists():
        pytest.skip("PostgreSQL server binaries (initdb, pg_ctl) not found on PATH or in /usr/lib/postgresql/*/bin")
    tmp = Path(tempfile.mkdtemp(prefix="fv_pg_"))
    run_as: list[str] = []
    if os.geteuid() == 0:  # postgres refuses to run as root
        for user in ("postgres", "nobody"):
            try:
                pw = pwd.getpwnam(user)
                break
            except KeyError:
                pw = None
        if pw is None or shutil.which("runuser") is None:
            pytest.skip("running as root and no 'postgres' user or runuser to start the server with")
        os.chown(tmp, pw.pw_uid, pw.pw_gid)
        run_as = ["runuser", "-u", pw.pw_name, "--"]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    data = tmp / "data"
    try:
        r = subprocess.run([*run_as, str(bindir / "initdb"), "-D", str(data), "-A", "trust", "-U", "fv"],
                           capture_output=True, text=True, timeout=120)
        if r.returncode:
            pytest.skip(f"initdb failed: {r.stderr.strip()[:300]}")
        r = subprocess.run([*run_as, str(bindir / "pg_ctl"), "-D", str(data), "-l", str(tmp / "log"), "-w", "-t", "60",
                            "-o", f"-p {port} -k {tmp} -c listen_addresses=127.0.0.1", "start"],
                           capture_output=True, text=True, timeout=120)
        if r.returncode:
            pytest.skip(f"PostgreSQL did not start: {r.stderr.strip()[:300]}")
        yield f"postgresql://fv@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*run_as, str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop"],
                       capture_output=True, timeout=60)
        shutil.rmtree(tmp, ignore_errors=True)


def test_two_worker_processes_share_one_postgresql_study(tmp_path, postgres_url, main):
    assert main("--trials", "6", "--n-jobs", "2", "--out", str(tmp_path), "--study-name", "pg",
                "--storage", postgres_url, sleep=0.2) == 0
    _check_all_trials_once(_load(postgres_url, "pg"), 6)
    assert not (tmp_path / "study.db").exists()
