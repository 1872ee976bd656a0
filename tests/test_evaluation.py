"""The evaluation protocol (docs/simulator.md#metrics) and its CLI, experiments/evaluate.py."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import preloaded
import pytest
from test_models import save_models

from fv_sb3.evaluation.protocol import KPI_KEYS, evaluate, summarize

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "evaluate.py"


def _episode(latencies, reward, length=10, actions=(5, 3, 2), decisions=(2, 1, 1)):
    mean = float(np.mean(latencies)) if latencies else 0.0
    return {
        "completion_rate": 50.0, "on_time_rate": 40.0, "deadline_violation": 60.0, "episode_reward": reward,
        "mean_latency": mean, "median_latency": float(np.median(latencies)) if latencies else 0.0,
        "latencies": list(latencies), "battery_usage": 10.0, "episode_length": length,
        "action_counts": dict(zip(("local", "edge", "cloud"), actions, strict=False)),
        "decision_action_counts": dict(zip(("local", "edge", "cloud"), decisions, strict=False)),
        "chunks_total": 4, "chunks_processed": 2, "chunks_lost": 1, "chunks_unfinished": 1,
    }


def test_summarize_follows_the_release_definitions():
    episodes = [_episode([1, 1, 10], 1.0), _episode([], 3.0), _episode([2, 7], 5.0, actions=(0, 0, 10))]
    s = summarize(episodes)
    assert s["mean_latency"] == pytest.approx((4.0 + 0.0 + 4.5) / 3)  # an episode with no chunk counts 0
    assert s["median_latency"] == s["mean_latency"]  # the release's "median" column
    assert s["true_median_latency"] == 2.0  # pooled over [1, 1, 10, 2, 7]
    assert s["episode_reward_mean"] == 3.0 and s["episode_reward_std"] == pytest.approx(2.0)  # ddof 1
    assert s["action_counts"] == {"local": 10, "edge": 6, "cloud": 14}
    assert s["actions"]["cloud"] == pytest.approx(100 * 14 / 30)
    assert s["decision_actions"]["local"] == pytest.approx(100 * 6 / 12)
    assert s["chunks_lost"] == 3 and len(s["per_episode"]) == 3
    assert "latencies" not in s["per_episode"][0]


def test_evaluate_returns_every_kpi_on_a_percent_scale():
    r = evaluate("random", episodes=2, seed=42)
    assert set(KPI_KEYS) <= set(r)
    for key in ("completion_rate", "on_time_rate", "deadline_violation", "battery_usage"):
        assert 0.0 <= r[key] <= 100.0
    assert r["on_time_rate"] + r["deadline_violation"] == pytest.approx(100.0)
    for key in ("actions", "decision_actions"):
        assert set(r[key]) == {"local", "edge", "cloud"}
        assert sum(r[key].values()) == pytest.approx(100.0)
    assert [e["seed"] for e in r["per_episode"]] == [42, 43]
    json.dumps(r)  # serialisable as is


def test_evaluate_is_reproducible():
    assert evaluate("random", episodes=3, seed=42) == evaluate("random", episodes=3, seed=42)
    assert evaluate("random", episodes=3, seed=42) != evaluate("random", episodes=3, seed=45)


def test_episode_i_runs_on_seed_plus_i():
    """Episode results depend only on their own seed, so protocols that overlap agree there."""
    long, short = evaluate("mmde", episodes=3, seed=42), evaluate("mmde", episodes=2, seed=43)
    assert long["per_episode"][1:] == short["per_episode"]


def _run(*args: str) -> subprocess.CompletedProcess:
    return preloaded.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, timeout=120)


def test_cli_writes_the_kpis(tmp_path):
    out = tmp_path / "onboard.json"
    proc = _run("--policy", "onboard", "--episodes", "2", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert set(KPI_KEYS) <= set(data)
    assert data["policy"] == "onboard" and data["episodes"] == 2
    assert "onboard" in proc.stdout  # the table


def test_cli_evaluates_several_policies_into_one_mapping(tmp_path):
    out = tmp_path / "two.json"
    proc = _run("--policy", "edge,cloud", "--episodes", "1", "--json", str(out), "--set", "max_steps=50")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert list(data) == ["edge", "cloud"]
    assert data["edge"]["env_overrides"] == {"max_steps": 50}  # typed as the option is


@pytest.mark.parametrize(
    "args,named",
    [
        (["--policy", "greedy"], ["--policy", "'greedy'", "onboard", "mmde_urgent"]),
        (["--policy", "missing_model.zip"], ["--policy", "missing_model.zip"]),
        (["--scenario", "moon"], ["--scenario", "'moon'", "network_aware"]),
        (["--set", "warp_speed=3"], ["warp_speed"]),
    ],
    ids=["policy", "model-path", "scenario", "env-option"],
)
def test_cli_rejects_bad_arguments_clearly(args, named):
    proc = _run(*args, "--episodes", "1")
    assert proc.returncode != 0
    for text in named:
        assert text in proc.stderr
    assert "Traceback" not in proc.stderr


def test_evaluate_applies_env_overrides():
    r = evaluate("round_robin", episodes=2, seed=42, env_overrides={"n_drones": 8})
    assert r["env_overrides"] == {"n_drones": 8}
    for episode in r["per_episode"]:
        assert sum(episode["action_counts"].values()) == 8 * episode["episode_length"]


def test_cli_evaluates_a_saved_model(tmp_path):
    pytest.importorskip("torch")
    from fv_sb3.training.session import TrainConfig, train

    run = train(TrainConfig(
        method="mappo", env_steps=256, n_envs=2, run_dir=str(tmp_path / "run"), eval_freq=0, final_eval=False,
        checkpoint_freq=0, progress_bar=False, tensorboard=False,
    ))
    out = tmp_path / "model.json"
    proc = _run("--policy", run["model_path"], "--episodes", "2", "--deterministic", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert set(KPI_KEYS) <= set(data) and data["policy"] == run["model_path"]


@pytest.fixture(scope="module")
def saved_models(tmp_path_factory) -> dict[str, Path]:
    return save_models(tmp_path_factory.mktemp("models"))


def _evaluate_cli(capsys, *argv: str) -> tuple[int, str, str]:
    """experiments/evaluate.py's exit code, stdout and stderr, in this process."""
    from test_resume import _script

    try:
        code = _script("evaluate").main(list(argv))
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_evaluation_follows_the_model_env(saved_models, tmp_path, capsys):
    """A model trained on `easy` with 3 drones and 20-step episodes is evaluated there without flags (its reward
    coefficient dropped: KPIs are scored under the default reward)."""
    out = tmp_path / "kpis.json"
    code, stdout, err = _evaluate_cli(capsys, "--policy", str(saved_models["cppo"]), "--episodes", "2", "--json", str(out))
    assert code == 0, err
    data = json.loads(out.read_text())
    assert data["scenario"] == "easy" and data["env_overrides"] == {"n_drones": 3, "max_steps": 20}
    for episode in data["per_episode"]:
        assert sum(episode["action_counts"].values()) == 3 * episode["episode_length"] <= 3 * 20
    assert "easy: 2 episodes" in stdout


@pytest.mark.parametrize("method", ["mappo", "ippo"])
def test_a_decentralized_actor_runs_on_another_fleet_size_and_says_so(saved_models, capsys, method):
    code, stdout, err = _evaluate_cli(capsys, "--policy", str(saved_models[method]), "--episodes", "1",
                                      "--set", "n_drones=5")
    assert code == 0, err
    assert f"the {method} actor trained on 3 drones generalizes to 5 drones" in stdout


@pytest.mark.parametrize("method", ["cppo", "mappo_masked", "mappo_lstm"])
def test_a_model_reading_the_ctde_observation_is_refused_another_fleet_size(saved_models, capsys, method):
    code, stdout, err = _evaluate_cli(capsys, "--policy", str(saved_models[method]), "--episodes", "1",
                                      "--env.n_drones", "5")
    assert code == 2 and "Traceback" not in err
    assert f"a {method} model reads the CTDE observation of 3 drones (74 features); this env has 5 drones" in err
    assert "episodes" not in stdout  # refused before any episode


@pytest.mark.parametrize("content,why", [
    (b"", "is empty (0 bytes)"),
    (b"PK\x03\x04 cut short", "is not a zip archive"),
    (b"hello", "is not a zip archive"),
])
def test_cli_names_a_bad_model_file(tmp_path, capsys, content, why):
    bad = tmp_path / "bad.zip"
    bad.write_bytes(content)
    code, _, err = _evaluate_cli(capsys, "--policy", str(bad), "--episodes", "1")
    assert code == 2 and f"model file {bad} {why}" in err and "Traceback" not in err
