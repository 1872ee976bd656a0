"""experiments/evaluate.py's command line: short usage on a typo, a policy of the user's own, outputs checked first."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import preloaded
import pytest
from user_policies import EdgeWhenConnected

from fv_sb3.evaluation.policy_spec import PolicySpecError, load_policy_spec
from fv_sb3.evaluation.protocol import KPI_KEYS, evaluate

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "evaluate.py"
TESTS = Path(__file__).resolve().parent


def _run(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(TESTS), os.environ.get("PYTHONPATH", "")])}
    return preloaded.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, env=env,
                          timeout=120)


def test_a_mistyped_option_gives_a_short_usage():
    proc = _run("--episods", "3")
    assert proc.returncode == 2
    assert "--episods" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) <= 4, proc.stderr


def test_a_users_policy_class_is_evaluated_by_its_spec(tmp_path):
    out = tmp_path / "mine.json"
    proc = _run("--policy", "user_policies:EdgeWhenConnected", "--episodes", "2", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert set(KPI_KEYS) <= set(data) and data["policy"] == "user_policies:EdgeWhenConnected"
    assert data["decision_actions"]["edge"] > 0 and data["decision_actions"]["cloud"] == 0
    # the same numbers as the library's evaluation of the same class
    ref = evaluate(EdgeWhenConnected(), episodes=2, seed=42)
    assert data["episode_reward_mean"] == pytest.approx(ref["episode_reward_mean"])


def test_a_factory_and_a_heuristic_evaluate_side_by_side(tmp_path):
    out = tmp_path / "two.json"
    proc = _run("--policy", "user_policies:make_edge_first,onboard", "--episodes", "1", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    assert list(json.loads(out.read_text())) == ["user_policies:make_edge_first", "onboard"]


@pytest.mark.parametrize(
    ("spec", "named"),
    [
        ("no_such_module:Policy", "module 'no_such_module' not found"),
        ("user_policies:Missing", "has no attribute 'Missing'"),
        ("user_policies:NoAct", "no act() method"),
        ("user_policies:PixelLayout", "obs_layout is 'pixels'"),
        ("user_policies:NeedsArguments", "with no arguments raised TypeError"),
        ("user_policies:NOT_CALLABLE", "not a class or factory"),
    ],
    ids=["module", "attribute", "protocol", "layout", "arguments", "not-callable"],
)
def test_a_bad_policy_spec_is_refused_naming_it(spec, named, tmp_path):
    out = tmp_path / "never.json"
    proc = _run("--policy", spec, "--episodes", "1", "--json", str(out))
    assert proc.returncode == 2
    assert f"--policy {spec!r}" in proc.stderr and named in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and not out.exists()


@pytest.mark.parametrize("where", ["folder", "under-file"])
def test_a_bad_json_path_is_refused_before_any_episode(where, tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    path = tmp_path if where == "folder" else blocker / "out.json"
    proc = _run("--policy", "all", "--episodes", "30", "--json", str(path))
    assert proc.returncode == 2
    assert f"--json {str(path)!r}" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert "completion" not in proc.stdout  # no table: nothing was evaluated


def test_policy_specs_load_in_process():
    spec = load_policy_spec("user_policies:AlwaysCloud")
    assert spec.name == "AlwaysCloud" and spec.build() is not spec.build()
    assert load_policy_spec("user_policies:make_edge_first").name == "edge_when_connected"
    with pytest.raises(PolicySpecError, match="--policy 'user_policies'"):
        load_policy_spec("user_policies")


def test_the_protocol_follows_the_policy_and_is_named(tmp_path):
    proc = _run("--policy", "mmde", "--episodes", "1")
    assert proc.returncode == 0, proc.stderr
    assert "mmde: heuristic protocol (changed): 1 episodes, env seeds 42 + i" in proc.stdout
    proc = _run("--policy", "onboard", "--protocol", "learned", "--episodes", "1", "--json", str(tmp_path / "k.json"))
    assert proc.returncode == 0 and "learned protocol (changed): 1 episodes, env seeds 10000 + i" in proc.stdout
    kpis = json.loads((tmp_path / "k.json").read_text())
    assert (kpis["protocol"], kpis["seed"]) == ("learned", 10000)
    bad = _run("--policy", "mmde", "--protocol", "paper")
    assert bad.returncode == 2 and "--protocol 'paper' is not allowed; allowed: auto, learned, heuristic" in bad.stderr


def test_a_committed_actor_is_evaluated_on_the_learned_rows_protocol():
    actor = "reports/network_aware/actors/mappo_s0.onnx"
    proc = _run("--policy", actor, "--seed", "10000", "--episodes", "1")
    assert proc.returncode == 0, proc.stderr
    assert f"{actor}: learned protocol (changed): 1 episodes, env seeds 10000 + i, sampled actions" in proc.stdout
