"""The benchmark scripts run and print what they promise (their figures are not asserted: speed is not tested)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import preloaded
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ab_lines(*args: str) -> list[dict]:
    out = preloaded.run([sys.executable, "benchmarks/train_ab.py", *args], cwd=ROOT, timeout=300, check=True).stdout
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def _ab_rows(*args: str) -> dict[str, dict]:
    return {r["name"]: r for r in _ab_lines(*args)}


@pytest.mark.parametrize("switch", ["manual_loss", "defer_values"])
def test_train_ab_runs_alternate_and_learn_the_same_parameters(switch):
    lines = _ab_lines(switch, "--pairs", "1", "--env-steps", "1024")
    runs = [r for r in lines if r["name"] == "ab_run"]
    assert [r["on"] for r in runs] == [True, False]
    rows = {r["name"]: r for r in lines}
    on, off = runs  # one pair: the medians are the runs themselves
    assert rows["ab_update_on_vs_off_ratio"]["value"] == pytest.approx(on["value"] / off["value"], rel=1e-2, abs=2e-3)
    assert rows["ab_rollout_on_vs_off_ratio"]["value"] == pytest.approx(on["rollout_s"] / off["rollout_s"], rel=1e-2, abs=2e-3)
    assert rows["ab_same_parameters"]["value"] == 1.0  # the piece changes the speed, not what is learned


@pytest.mark.parametrize("switch", ["scripted_update", "flush_denormal", "allocator"])
def test_train_ab_per_iteration_toggles_each_iteration_and_learns_the_same_parameters(switch):
    # 5120 env steps = 5 PPO iterations of 8 x 128: the first untimed, then off, on, off, on
    rows = _ab_rows(switch, "--per-iteration", "--env-steps", "5120")
    assert rows["ab_off_cost_share"]["iterations"] == 2
    # with two iterations per arm, the median and the mean of each arm coincide
    assert rows["ab_off_cost_share"]["value"] == pytest.approx(rows["ab_iteration_off_vs_on_ratio"]["value"] - 1, abs=2e-3)
    assert {"ab_rollout_off_vs_on_ratio", "ab_update_off_vs_on_ratio"} <= rows.keys()
    assert rows["ab_same_parameters"]["value"] == 1.0


def test_train_ab_rejects_an_unknown_switch():
    res = preloaded.run([sys.executable, "benchmarks/train_ab.py", "warp_drive"], cwd=ROOT, timeout=60)
    assert res.returncode == 2 and "warp_drive" in res.stderr and "manual_mlp" in res.stderr


def test_update_profile_splits_the_update_by_op_and_function():
    out = preloaded.run(
        [sys.executable, "benchmarks/update_profile.py", "--warmup", "1", "--updates", "1", "--top", "3"],
        cwd=ROOT, timeout=300, check=True,
    ).stdout
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    by = {r["name"]: r for r in rows}
    assert 0 < by["profile_matmul_ms"]["value"] < by["profile_update_ms"]["value"]
    assert by["profile_update_ms"]["minibatches"] == 16 * 4  # 4096 rollout samples / 256, 4 epochs
    functions = {r["function"] for r in rows if r["name"] == "profile_fn_ms"}
    assert {"mlp_backward", "adam_foreach"} <= functions
    ops = [r for r in rows if r["name"] == "profile_op_ms"]
    assert len(ops) == 3 and ops[0]["op"] in ("aten::mm", "aten::addmm")


@pytest.mark.parametrize("mode", [[], ["--side-by-side"]])
def test_train_throughput_reports_both_variants_and_their_ratio(mode):
    out = preloaded.run([sys.executable, "benchmarks/train_throughput.py", "--skip-vecenv", "--env-steps", "2048", *mode],
                         cwd=ROOT, timeout=300, check=True).stdout
    rows = {r["name"]: r for r in map(json.loads, (line for line in out.splitlines() if line.startswith("{")))}
    fast, stock = rows["mappo_paper_budget_wall_s_extrapolated"], rows["mappo_paper_budget_stock_wall_s_extrapolated"]
    assert fast["variant"] == "fast" and stock["variant"] == "stock" and fast["agent_steps"] == stock["agent_steps"]
    ratio = rows["mappo_fast_vs_stock_ratio"]
    assert ratio["value"] == pytest.approx(fast["value"] / stock["value"], rel=1e-2)
    assert ratio["side_by_side"] is bool(mode)


def test_train_throughput_refuses_side_by_side_with_one_variant():
    proc = preloaded.run([sys.executable, "benchmarks/train_throughput.py", "--side-by-side", "--only", "fast"],
                          cwd=ROOT, timeout=60)
    assert proc.returncode == 2 and "--side-by-side" in proc.stderr and "--only fast" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_math_mode_reports_both_modes_and_their_ratio_with_the_cpu():
    out = preloaded.run([sys.executable, "benchmarks/math_mode.py", "--env-steps", "2048"], cwd=ROOT, timeout=300, check=True).stdout
    rows = {r["name"]: r for r in map(json.loads, (line for line in out.splitlines() if line.startswith("{")))}
    fast, portable = rows["math_mode_fast_paper_budget_wall_s"], rows["math_mode_portable_paper_budget_wall_s"]
    ratio = rows["math_mode_portable_vs_fast_ratio"]
    assert ratio["value"] == pytest.approx(portable["value"] / fast["value"], rel=1e-2) and ratio["cpu"]


def test_tensorboard_cost_times_runs_with_and_without_tensorboard_and_its_own_cpu_share():
    out = preloaded.run([sys.executable, "benchmarks/tensorboard_cost.py", "--env-steps", "1024", "--pairs", "1"],
                         cwd=ROOT, timeout=300, check=True).stdout
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    runs = [r for r in rows if r["name"] == "tb_run"]
    assert [r["tensorboard"] for r in runs] == [True, False]
    [ratio] = [r for r in rows if r["name"] == "tensorboard_on_vs_off_ratio"]
    assert ratio["value"] == pytest.approx(runs[0]["value"] / runs[1]["value"], rel=1e-2, abs=2e-3)
    # TensorBoard's own CPU time is counted in the run that writes it, and only there
    assert runs[0]["tensorboard_cpu_s"] > 0 and runs[1]["tensorboard_cpu_s"] == 0
    [share] = [r for r in rows if r["name"] == "tensorboard_cpu_share"]
    assert share["value"] == pytest.approx(runs[0]["tensorboard_cpu_s"] / runs[0]["cpu_s"], rel=2e-2, abs=2e-3)
    assert 0 < share["value"] < 1
