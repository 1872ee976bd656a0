"""The planning references: env clones that replay exactly, planning that leaves the real episode alone, decisions
reproducible from a seed, the planner at least as good as its base policy and the oracle at least as good as the
planner (within stated tolerances), their place in the grid and the reports, and the documented commands."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import preloaded
import pytest
from tuning_fakes import load_script

from fv_sb3.analysis.names import display_name
from fv_sb3.analysis.tradeoff import KPIS, dominance, planning_gaps, reach_at, shortfall, tradeoff_table
from fv_sb3.commands.ablation import parse_methods
from fv_sb3.env import parallel_env
from fv_sb3.env.snapshot import clone, resample_future, restore
from fv_sb3.evaluation.heuristics import make_policy
from fv_sb3.evaluation.planner import PLANNERS, PlannerPolicy, PlannerSettings, make_planner
from fv_sb3.evaluation.protocol import evaluate
from fv_sb3.study.front import load_front, run_front
from fv_sb3.study.jobs import build_grid

ROOT = Path(__file__).resolve().parents[1]
FAST = PlannerSettings(horizon=12)


def _advance(env, policy, steps: int):
    obs = None
    for _ in range(steps):
        obs, *_ = env.step(policy.act(obs if obs is not None else env._observe()))
    return obs


def _play(env, actions_rng: np.random.Generator):
    """Step to the end with random actions; every observation, reward and info along the way."""
    trail = []
    while env.agents:
        acts = {a: int(actions_rng.integers(3)) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        trail.append((json.dumps({a: o.tolist() for a, o in obs.items()}), rew, term, trunc,
                      json.dumps(info, default=lambda x: x.tolist())))
    return trail


@pytest.mark.parametrize("scenario", ["network_aware", "paper_network_aware", "network_markov"])
def test_a_clone_and_a_restored_env_replay_the_original_exactly(scenario):
    env = parallel_env(scenario)
    env.reset(seed=5)
    policy = make_policy("mmde")
    policy.reset(env, seed=5)
    _advance(env, policy, 20)
    snap = clone(env)
    twin = clone(env)
    original = _play(env, np.random.default_rng(1))
    assert _play(twin, np.random.default_rng(1)) == original
    other = parallel_env(scenario)
    other.reset(seed=99)
    restore(other, snap)  # a different episode, put back into the snapshot's state
    assert _play(other, np.random.default_rng(1)) == original


def test_resampled_futures_keep_the_present_and_redraw_what_comes():
    env = parallel_env("paper_network_aware")
    env.reset(seed=3)
    base = clone(env)
    a, b = clone(env, generator=False), clone(env, generator=False)
    resample_future(a, np.random.default_rng(0), 10)
    resample_future(b, np.random.default_rng(0), 10)
    assert a._step_links[: env.t + 1] == env._step_links[: env.t + 1]  # the present, seen in the observation
    assert a._step_links == b._step_links and a._edge_busy == b._edge_busy  # same seed, same future
    assert a._step_links[env.t + 1 : env.t + 11] != base._step_links[env.t + 1 : env.t + 11]


class _Abstaining(PlannerPolicy):
    """Plans every decision (rollouts on copies) but scores every action alike, so it keeps the base action."""

    def _rollout(self, root, first, seed):
        super()._rollout(root, first, seed)
        return 0.0


@pytest.mark.parametrize("oracle", [False, True])
def test_planning_leaves_the_real_episode_alone(oracle):
    planned = _Abstaining("abstain", oracle=oracle, settings=FAST)
    result = evaluate(planned, scenario="paper_network_aware", episodes=1, seed=43)
    assert planned.stats["rollouts"] > 0
    assert result["per_episode"] == evaluate("mmde", scenario="paper_network_aware", episodes=1, seed=43)["per_episode"]


def test_a_planner_decision_is_reproducible_from_a_seed():
    def actions(seed: int) -> list[dict]:
        env = parallel_env("paper_network_aware")
        obs, _ = env.reset(seed=seed)
        planner = make_planner("planner", FAST)
        planner.reset(env, seed=seed)
        out = []
        for _ in range(40):
            acts = planner.act(obs)
            out.append(acts)
            obs, *_ = env.step(acts)
        return out

    assert actions(7) == actions(7)


def _score(result: dict, weight: float) -> float:
    """The planners' kpi objective over whole episodes: mean completion % minus weight x mean battery usage %."""
    return result["completion_rate"] - weight * result["battery_usage"]


# Tolerances, in points of completion % - weight x battery usage %, means over the same 4 episodes (env seeds 42..45).
# The rollout is better than its base policy in expectation only (one draw of the future per decision, a finite
# horizon): the planner may trail MMDE on a few episodes by up to TOL_BASE, and the oracle the planner by TOL_ORACLE.
TOL_BASE = 2.0
TOL_ORACLE = 2.0


@pytest.mark.parametrize("scenario", ["network_aware", pytest.param("paper_network_aware", marks=pytest.mark.slow)])
def test_the_planner_beats_its_base_and_the_oracle_beats_the_planner(scenario):
    st = PlannerSettings(horizon=20)
    kw = {"scenario": scenario, "episodes": 4, "seed": 42}
    base = _score(evaluate("mmde", **kw), st.weight)
    planner = _score(evaluate(make_planner("planner", st), **kw), st.weight)
    oracle = _score(evaluate(make_planner("oracle", st), **kw), st.weight)
    assert planner >= base - TOL_BASE, (planner, base)
    assert oracle >= planner - TOL_ORACLE, (oracle, planner)


def test_bad_settings_and_envs_are_refused_with_what_is_allowed():
    with pytest.raises(ValueError, match="horizon 0 is not allowed; allowed: an integer >= 1"):
        make_planner("planner", PlannerSettings(horizon=0))
    with pytest.raises(ValueError, match="objective 'x' is not allowed"):
        make_planner("oracle", PlannerSettings(objective="x"))
    with pytest.raises(ValueError, match="unknown planning reference 'plan'"):
        make_planner("plan")
    with pytest.raises(TypeError, match="mixture is not supported"):
        make_planner("planner").reset(parallel_env("mix:easy,medium"), seed=0)


def test_planning_rows_are_a_group_of_their_own(tmp_path):
    jobs = build_grid(tmp_path, ["network_aware"], ["mmde", "planner", "oracle"], [0])
    assert [(j.kind, j.method) for j in jobs] == [("heuristic", "mmde"), ("planning", "planner"), ("planning", "oracle")]
    assert display_name("oracle") != "oracle" and set(PLANNERS) == {"planner", "oracle"}
    assert parse_methods("planning")[0] == ["planner", "oracle"]
    assert not set(PLANNERS) & (set(parse_methods("default")[0]) | set(parse_methods("all")[0]))


def test_documented_commands_run(tmp_path, capsys):
    """docs/results.md#planning-references' commands at tiny budgets (1 episode, horizon 2)."""
    evaluate_cli = load_script("experiments/evaluate.py")
    out = tmp_path / "e.json"
    assert evaluate_cli.main(["--policy", "planner,oracle,mmde", "--episodes", "1", "--planner-horizon", "2",
                              "--planner-weight", "0.5", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["planner"]["planning"]["horizon"] == 2 and data["oracle"]["planning"]["decisions"] > 0
    assert "ms and" in capsys.readouterr().out
    front = load_script("experiments/planning_front.py")
    argv = ["--scenario", "network_aware", "--out", str(tmp_path), "--weights", "0,1", "--episodes", "1", "--horizon", "2"]
    assert front.main(argv) == 0
    assert front.main(argv) == 0 and "recorded, skipped" in capsys.readouterr().out  # resumes
    points = load_front(tmp_path, "network_aware")
    assert [p["weight"] for p in points["planner"]] == [0.0, 1.0] and len(points["oracle"]) == 2


@pytest.mark.parametrize("argv, message", [
    (["--weights", "a"], "--weights 'a' is not allowed"),
    (["--methods", "mmde"], "--methods 'mmde' is not allowed"),
    (["--horizon", "0"], "--horizon 0 is not allowed"),
])
def test_the_front_script_refuses_bad_options(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        load_script("experiments/planning_front.py").main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_run_front_refuses_an_unknown_method(tmp_path):
    with pytest.raises(ValueError, match="unknown planning reference"):
        run_front(tmp_path, "network_aware", ["mmde"], [0.0], episodes=1, log=None)


def test_the_benchmark_prints_json_lines_naming_the_cpu():
    proc = preloaded.run([sys.executable, "benchmarks/planner.py", "--scenarios", "network_aware", "--episodes", "1",
                           "--horizon", "2", "--copies", "2"], cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(x) for x in proc.stdout.splitlines()]
    assert {(x["name"], x["method"]) for x in lines} >= {("env_copy_us", "clone"), ("env_copy_us", "deepcopy"),
                                                          ("planning_cost", "planner"), ("planning_cost", "oracle")}
    assert all(x["cpu"] and x["cpu"] != "unknown" for x in lines)


def _row(method: str, kind: str, completion: float, battery: float) -> dict:
    row = {"method": method, "kind": kind, "seeds": 0, "episodes": 30}
    for k, v in zip(KPIS, (completion, completion, battery)):
        row.update({k: v, f"{k}_low": v - 1, f"{k}_high": v + 1})
    return row


def test_planning_gaps_give_what_each_front_reaches_on_a_heuristics_battery():
    rows = [_row("mmde", "heuristic", 50, 70), _row("mappo", "learned", 45, 65), _row("planner", "planning", 58, 84),
            _row("planner_w1", "front", 55, 60), _row("planner_w2", "front", 20, 30)]
    (gap,) = planning_gaps(rows)
    assert gap["learned"]["method"] == "mappo" and gap["planner"]["method"] == "planner_w1"
    assert gap["planner_nearest"]["method"] == "planner_w1" and shortfall(gap["planner_nearest"], rows[0]) < 0
    assert reach_at(rows[3:], 10) is None
    text = tradeoff_table([{**r, "pareto": False} for r in rows], "network_aware")
    assert "## What planning reaches" in text and "| `planner_w2` |" in text and "55.0 (`planner_w1`)" in text
    assert [d["heuristic"] for d in dominance(rows)] == ["mmde"]  # planning rows are never heuristics nor learned


def test_the_grid_adds_planning_rows_to_table3(tmp_path, capsys):
    """docs/results.md#planning-references' grid command at a tiny budget (one episode)."""
    ablation = load_script("experiments/ablation.py")
    argv = ["--scenario", "network_aware", "--out", str(tmp_path), "--methods", "mmde,planner,oracle", "--heuristic-episodes",
            "1", "--jobs", "0", "--no-figures", "--compare-to", "none", "--no-progress", "--generalization", "none"]
    assert ablation.main(argv) == 0
    assert ablation.main(["--scenario", "network_aware", "--out", str(tmp_path), "--report-only", "--no-figures",
                          "--heuristic-episodes", "1", "--compare-to", "none"]) == 0
    table = (tmp_path / "network_aware" / "table3.md").read_text()
    names = [line.split("`")[1] for line in table.splitlines() if line.startswith("| ") and "`" in line]
    assert names == ["mmde", "planner", "oracle"] and "Planning rows (`planner`, `oracle`" in table
    record = json.loads((tmp_path / "network_aware" / "runs" / "planner" / "result.json").read_text())
    assert record["job"]["kind"] == "planning" and record["settings"]["planner"]["horizon"] == PlannerSettings.horizon
    assert record["planning"]["decisions"] > 0 and "stats.md" not in capsys.readouterr().err
