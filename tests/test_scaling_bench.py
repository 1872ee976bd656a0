"""benchmarks/scaling.py runs and prints the JSON lines it promises (its figures are not asserted: speed is not tested)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import preloaded
import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str) -> subprocess.CompletedProcess:
    return preloaded.run([sys.executable, "benchmarks/scaling.py", *args], cwd=ROOT, timeout=300)


def test_scaling_prints_per_drone_rates_and_the_32_vs_4_ratios():
    res = run("--n-drones", "4", "32", "--seconds", "0.1", "--repeats", "1", "--env-steps", "256", "--n-envs", "1")
    assert res.returncode == 0, res.stderr
    rows = [json.loads(line) for line in res.stdout.splitlines()]
    by = {(r["name"], r.get("n_drones")): r for r in rows}
    assert [r["name"] for r in rows] == [
        "env_agent_steps_per_s", "env_agent_steps_per_s", "env_agent_steps_per_s_ratio_32_vs_4",
        "train_agent_steps_per_s", "train_agent_steps_per_s", "train_agent_steps_per_s_ratio_32_vs_4",
    ]
    for kind in ("env", "train"):
        lo, hi = by[(f"{kind}_agent_steps_per_s", 4)], by[(f"{kind}_agent_steps_per_s", 32)]
        assert lo["value"] > 0 and hi["value"] > 0 and lo["unit"] == hi["unit"] == "agent_steps/s"
        ratio = by[(f"{kind}_agent_steps_per_s_ratio_32_vs_4", None)]["value"]
        assert ratio == pytest.approx(hi["value"] / lo["value"], rel=1e-3)
    env4 = by[("env_agent_steps_per_s", 4)]
    assert env4["value"] == pytest.approx(4 * env4["env_steps_per_s"], rel=1e-3)
    train32 = by[("train_agent_steps_per_s", 32)]
    # 256 env steps of one env copy = two PPO iterations of 128 steps; the second is timed
    assert train32["iterations_timed"] == 1 and train32["agent_steps_timed"] == 128 * 32
    assert 0 < train32["update_share"] < 1 and train32["method"] == "mappo" and train32["fast"] is True


def scaling_main():
    spec = importlib.util.spec_from_file_location("scaling_script", ROOT / "benchmarks" / "scaling.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


@pytest.mark.parametrize(
    "args, words",
    [
        (["--n-drones", "0"], ["--n-drones [0]"]),
        (["--scenario", "moon"], ["--scenario 'moon'"]),
        (["--env-steps", "100"], ["--env-steps 100", "two PPO iterations", ">= 2048"]),
        (["--seconds", "0"], ["--seconds 0.0"]),
    ],
)
def test_scaling_refuses_bad_input_with_exit_2(capsys, args, words):
    with pytest.raises(SystemExit) as e:
        scaling_main()(args)
    err = capsys.readouterr()
    assert e.value.code == 2 and err.out == ""
    line = err.err.splitlines()[-1]
    for w in words:
        assert w in line, (w, line)
