"""hpo/tune_reward.py and fv_sb3.tuning: samplers, the default-reward objective, failures, workers, resume, storage."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import optuna
import pytest
import yaml
from optuna.trial import TrialState

from fv_sb3 import tuning
from fv_sb3.env import make_config
from fv_sb3.train import load_hyperparams

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "hpo" / "tune_reward.py"
optuna.logging.set_verbosity(optuna.logging.WARNING)


def _run(*args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})}, cwd=ROOT)


def _load(storage: str, name: str):
    return optuna.load_study(study_name=name, storage=tuning.make_storage(storage))


# ---- samplers ------------------------------------------------------------------------------------


def test_reward_sampler_stays_in_range_and_weights_sum_to_one():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(40):
        trial = study.ask()
        reward = tuning.sample_reward_params(trial)
        for name, (low, high, _) in tuning.REWARD_SPACE.items():
            assert low <= reward[name] <= high, name
        assert reward["w_latency"] + reward["w_energy"] == pytest.approx(1.0)
        assert trial.user_attrs["w_energy"] == pytest.approx(reward["w_energy"])
        make_config("network_aware", **reward)  # every sample is a valid env config
        study.tell(trial, 0.0)


@pytest.mark.parametrize("n_envs,n_agents", [(8, 4), (1, 1)])
def test_ppo_sampler_keeps_the_batch_within_one_rollout(n_envs, n_agents):
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    for _ in range(40):
        trial = study.ask()
        hp = tuning.sample_ppo_params(trial, n_envs=n_envs, n_agents=n_agents)
        assert hp["batch_size"] <= n_envs * hp["n_steps"] * n_agents
        assert trial.user_attrs["batch_size"] == hp["batch_size"]
        assert hp["actor_net"] == [trial.params["actor_width"]] * 2 == trial.user_attrs["actor_net"]
        assert 1e-5 <= hp["actor_lr"] <= 3e-3 and 1e-5 <= hp["critic_lr"] <= 3e-3
        load_hyperparams("mappo", overrides=hp)  # valid Hyperparams
        study.tell(trial, 0.0)


def test_the_paper_defaults_are_a_point_of_the_search_space():
    trial = optuna.trial.FixedTrial(tuning.DEFAULT_PARAMS)
    reward = tuning.sample_reward_params(trial)
    hp = tuning.sample_ppo_params(trial)
    assert make_config("network_aware", **reward) == make_config("network_aware")
    assert load_hyperparams("mappo", overrides=hp) == load_hyperparams("mappo")


# ---- the objective -------------------------------------------------------------------------------


class _Logger:
    def record(self, *a, **k):
        pass


def _fake_training(calls: dict, metric=lambda cfg: 1.0, fail=None):
    """A train_fn that drives the pruning callback like SB3 would, and an evaluate_fn recording its env_overrides."""

    def train_fn(cfg, callbacks=(), command=None):
        calls.setdefault("train_overrides", []).append(dict(cfg.env_overrides))
        if fail is not None:
            fail(cfg)
        model = SimpleNamespace(cfg=cfg, logger=_Logger())
        for cb in callbacks:
            cb.model = model
            for t in range(0, cfg.env_steps * 4 + 1, 4 * 8):
                cb.num_timesteps = t
                if not cb._on_step():
                    break
        return {"status": "finished", "model": model}

    def evaluate_fn(model, scenario, episodes, seed, env_overrides):
        calls.setdefault("eval", []).append((dict(env_overrides), seed))
        v = metric(model.cfg)
        return {"episode_reward_mean": v, "completion_rate": v, "on_time_rate": v, "battery_usage": v}

    return train_fn, evaluate_fn


def test_objective_trains_with_the_sampled_reward_and_scores_with_the_default_one(tmp_path):
    calls: dict = {}
    settings = tuning.TuneSettings(env_steps=1000, seeds_per_trial=2, n_evaluations=4, out=str(tmp_path))
    objective = tuning.Objective(settings, *_fake_training(calls, metric=lambda cfg: float(cfg.seed)))
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.RandomSampler(seed=0))
    study.optimize(objective, n_trials=2)
    assert all(o and o != {} for o in calls["train_overrides"])  # trained with a sampled reward
    assert calls["eval"] and all(ov == {} and seed == tuning.HELDOUT_SEED_BASE for ov, seed in calls["eval"])
    t = study.trials[0]
    assert t.state == TrialState.COMPLETE
    assert t.value == pytest.approx((1000 + 1001) / 2)  # mean over the two run seeds
    assert sorted(t.intermediate_values) == list(range(8))  # seed_index * n_evaluations + j
    assert t.intermediate_values[7] == pytest.approx(t.value)


def test_failing_and_diverging_trials_do_not_stop_the_study(tmp_path):
    calls: dict = {}
    count = {"n": 0}

    def fail(cfg):
        count["n"] += 1
        if count["n"] == 1:
            raise RuntimeError("simulator exploded")
        if count["n"] == 2:
            raise ValueError("Expected parameter logits to satisfy the constraint, but found invalid values: tensor([[nan, nan]])")

    settings = tuning.TuneSettings(env_steps=400, seeds_per_trial=2, n_evaluations=2, out=str(tmp_path))
    metric = lambda cfg: float("nan") if count["n"] == 3 else 1.0  # noqa: E731
    objective = tuning.Objective(settings, *_fake_training(calls, metric=metric, fail=fail))
    study = optuna.create_study(direction="maximize")
    study.optimize(objective, n_trials=5, catch=(Exception,))
    states = [t.state for t in study.trials]
    assert states[:3] == [TrialState.FAIL, TrialState.PRUNED, TrialState.PRUNED]
    assert "simulator exploded" in study.trials[0].user_attrs["error"]
    assert "diverged" in study.trials[1].user_attrs and "diverged" in study.trials[2].user_attrs
    assert states[3:] == [TrialState.COMPLETE, TrialState.COMPLETE]
    assert tuning.count_finished(study) == 5


# ---- the script: options, workers, resume, Ctrl-C ------------------------------------------------


@pytest.mark.parametrize("flags,needle", [
    (["--sampler", "grid"], "--sampler='grid' is not allowed; allowed: tpe, random, cmaes"),
    (["--objective", "speed"], "--objective='speed'"),
    (["--multi-objective", "--pruner", "median"], "none with --multi-objective"),
    (["--trials", "0"], "--trials=0"),
])
def test_bad_options_are_rejected_before_any_work(tmp_path, flags, needle):
    r = _run(*flags, "--out", str(tmp_path / "o"), "--dry-run")
    assert r.returncode == 2 and needle in r.stderr
    assert not (tmp_path / "o" / "study.db").exists()


def _check_all_trials_once(study, n: int) -> None:
    trials = study.get_trials()
    seen = [(t.number, t.state.name, t.user_attrs.get("error")) for t in trials]
    assert [t.number for t in trials] == list(range(n)), seen  # none lost, none duplicated
    assert all(t.state == TrialState.COMPLETE for t in trials)
    assert len({t.user_attrs["pid"] for t in trials}) == 2  # both workers worked


def test_two_worker_processes_share_one_sqlite_study(tmp_path):
    r = _run("--dry-run", "--trials", "12", "--n-jobs", "2", "--out", str(tmp_path), "--study-name", "s",
             env={"FV_HPO_DRY_SLEEP": "0.2"})
    assert r.returncode == 0, r.stderr
    _check_all_trials_once(_load(tuning.default_storage(tmp_path), "s"), 12)
    assert (tmp_path / "best.yaml").exists() and (tmp_path / "summary.md").exists()


def test_rerun_continues_the_study_and_keeps_finished_trials(tmp_path):
    storage = tuning.default_storage(tmp_path)
    assert _run("--dry-run", "--trials", "4", "--out", str(tmp_path), "--study-name", "s").returncode == 0
    first = {t.number: (t.params, t.value) for t in _load(storage, "s").trials}
    r = _run("--dry-run", "--trials", "7", "--out", str(tmp_path), "--study-name", "s")
    assert r.returncode == 0, r.stderr
    trials = _load(storage, "s").trials
    assert len(trials) == 7 and all(t.state == TrialState.COMPLETE for t in trials)
    assert {t.number: (t.params, t.value) for t in trials[:4]} == first
    assert trials[0].params == tuning.DEFAULT_PARAMS  # trial 0: the paper's defaults
    best = yaml.safe_load((tmp_path / "best.yaml").read_text())
    load_hyperparams("mappo", file=tmp_path / "best.yaml")  # the --hyperparams format
    make_config("network_aware", **best["env_overrides"])


def test_ctrl_c_leaves_the_study_consistent_and_a_rerun_finishes_it(tmp_path):
    storage = tuning.default_storage(tmp_path)
    cmd = [sys.executable, str(SCRIPT), "--dry-run", "--trials", "4", "--out", str(tmp_path), "--study-name", "s"]
    p = subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "FV_HPO_DRY_SLEEP": "1.0"},
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline:
        try:
            if sum(t.state == TrialState.COMPLETE for t in _load(storage, "s").trials) >= 1:
                break
        except Exception:  # noqa: BLE001  (study not created yet)
            pass
        time.sleep(0.1)
    time.sleep(0.3)  # inside the next trial
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    trials = _load(storage, "s").trials
    assert not any(t.state == TrialState.RUNNING for t in trials)
    assert trials[-1].state == TrialState.FAIL and "error" not in trials[-1].user_attrs
    done = [(t.number, t.params, t.value) for t in trials if t.state == TrialState.COMPLETE]
    r = _run("--dry-run", "--trials", "4", "--out", str(tmp_path), "--study-name", "s")
    assert r.returncode == 0, r.stderr
    study = _load(storage, "s")
    assert tuning.count_finished(study) == 4
    assert [(t.number, t.params, t.value) for t in study.trials if t.number in {d[0] for d in done}] == done


def test_multi_objective_reports_the_pareto_front(tmp_path):
    r = _run("--dry-run", "--multi-objective", "--trials", "6", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "pareto.png").exists() and list((tmp_path / "pareto").glob("trial_*.yaml"))
    assert "## Pareto front" in (tmp_path / "summary.md").read_text()


def test_quick_run_of_the_real_script(tmp_path):
    r = _run("--quick", "--trials", "2", "--out", str(tmp_path), timeout=180)
    assert r.returncode == 0, r.stderr
    for name in ("best.yaml", "summary.md", "history.png", "importances.png", "trials.csv"):
        assert (tmp_path / name).exists(), name
    hp = load_hyperparams("mappo", file=tmp_path / "best.yaml")
    assert hp.env_steps == 200_000
    assert list((tmp_path / "trials" / "trial_0000" / "seed_1").glob("events.out.tfevents.*"))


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
        import pwd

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


def test_two_worker_processes_share_one_postgresql_study(tmp_path, postgres_url):
    r = _run("--dry-run", "--trials", "12", "--n-jobs", "2", "--out", str(tmp_path), "--study-name", "pg",
             "--storage", postgres_url, env={"FV_HPO_DRY_SLEEP": "0.2"})
    assert r.returncode == 0, r.stderr
    _check_all_trials_once(_load(postgres_url, "pg"), 12)
    assert not (tmp_path / "study.db").exists()
