"""The benchmark scripts run and print what they promise (their figures are not asserted: speed is not tested)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("switch, mode", [("manual_loss", []), ("defer_values", []), ("scripted_update", []),
                                          ("fused_adam", ["--per-iteration"]), ("batched_values", [])])
def test_train_ab_prints_ratios_and_learns_the_same_parameters(switch, mode):
    out = subprocess.run(
        [sys.executable, "benchmarks/train_ab.py", switch, "--pairs", "1", "--env-steps", "5120" if mode else "1024", *mode],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=True,
    ).stdout
    rows = {r["name"]: r for r in map(json.loads, out.splitlines()) if r.get("name", "").startswith("ab_")}
    assert rows["ab_update_on_vs_off_ratio"]["value"] > 0
    if mode:  # one run of 5 PPO iterations, the switch toggled per iteration after the first: 2 each way
        assert rows["ab_update_on_vs_off_ratio"]["iterations"] == 2 and "ab_rollout_on_vs_off_ratio" not in rows
    else:
        assert rows["ab_rollout_on_vs_off_ratio"]["value"] > 0
    assert rows["ab_same_parameters"]["value"] == 1.0  # the switch changes the speed, not what is learned


def test_train_ab_rejects_an_unknown_switch():
    res = subprocess.run([sys.executable, "benchmarks/train_ab.py", "warp_drive"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 2 and "warp_drive" in res.stderr and "manual_mlp" in res.stderr


def test_update_profile_splits_the_update_by_op_and_function():
    out = subprocess.run(
        [sys.executable, "benchmarks/update_profile.py", "--warmup", "1", "--updates", "1", "--top", "3"],
        cwd=ROOT, capture_output=True, text=True, timeout=300, check=True,
    ).stdout
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    by = {r["name"]: r for r in rows}
    assert 0 < by["profile_matmul_ms"]["value"] < by["profile_update_ms"]["value"]
    assert by["profile_update_ms"]["minibatches"] == 16 * 4  # 4096 rollout samples / 256, 4 epochs
    functions = {r["function"] for r in rows if r["name"] == "profile_fn_ms"}
    assert "mlp_backward" in functions and functions & {"adam_foreach", "fv_sb3::clip_adam_"}
    ops = [r for r in rows if r["name"] == "profile_op_ms"]
    assert len(ops) == 3 and ops[0]["op"] in ("aten::mm", "aten::addmm")
