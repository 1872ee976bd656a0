"""The fleet-size study: the server_scaling env option, ablation.py --fleet-sizes (one study per N),
the learners at N = 32, and the report across N (experiments/fleet_size.py, fv_sb3.analysis.fleet_size)."""

from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path

import preloaded
import pytest
from pettingzoo.test import parallel_api_test
from tuning_fakes import load_script

from fv_sb3.analysis.fleet_size import KPIS, build_fleet_report, fleet_rows
from fv_sb3.commands.ablation import parse_fleet_sizes
from fv_sb3.env import ConfigError, list_presets, make_config, parallel_env
from fv_sb3.env.config import REFERENCE_FLEET
from fv_sb3.env.layout import ctde_obs_dim
from fv_sb3.evaluation.protocol import evaluate
from fv_sb3.marl.saved_models import load_model
from fv_sb3.training.session import TrainConfig, train

ROOT = Path(__file__).resolve().parents[1]


def _servers(env) -> dict[str, tuple[int, float]]:
    return {"edge": (env._edge.slots, env._edge.max_load), "cloud": (env._cloud.slots, env._cloud.max_load)}


# ---- server_scaling ---------------------------------------------------------------------------


@pytest.mark.parametrize("preset", list_presets())
def test_every_preset_keeps_fixed_servers_of_its_own_options(preset):
    cfg = make_config(preset)
    assert cfg.server_scaling == "fixed"
    assert cfg.server_capacity == {"edge": (cfg.edge_slots, cfg.edge_max_load_mb),
                                   "cloud": (cfg.cloud_slots, cfg.cloud_max_load_mb)}


@pytest.mark.parametrize("n", [4, 8, 32])
def test_fixed_servers_keep_their_capacity_as_the_fleet_grows(n):
    env = parallel_env("network_aware", n_drones=n)
    env.reset(seed=1)
    assert _servers(env) == {"edge": (4, 40.0), "cloud": (8, 1000.0)}


@pytest.mark.parametrize("n, edge, cloud", [(1, 1, 2), (2, 2, 4), (4, 4, 8), (6, 6, 12), (8, 8, 16), (32, 32, 64)])
def test_per_drone_servers_scale_slots_and_max_loads_with_n(n, edge, cloud):
    env = parallel_env("network_aware", n_drones=n, server_scaling="per_drone")
    env.reset(seed=1)
    f = n / REFERENCE_FLEET
    assert _servers(env) == {"edge": (edge, 40.0 * f), "cloud": (cloud, 1000.0 * f)}
    assert env._edge.speed == 40.0 and env._cloud.speed == 100.0  # per-slot speeds unchanged


def test_per_drone_slots_round_up_so_no_drone_gets_less_than_its_reference_share():
    cfg = make_config("network_aware", n_drones=6, edge_slots=1, cloud_slots=3, server_scaling="per_drone")
    assert cfg.server_capacity["edge"][0] == 2 and cfg.server_capacity["cloud"][0] == 5  # 1.5 -> 2, 4.5 -> 5


def _episode(policy: str, **overrides) -> dict:
    k = evaluate(policy, "network_aware", episodes=2, seed=42, env_overrides=overrides)
    return {key: k[key] for key in ("completion_rate", "episode_reward_mean", "battery_usage", "actions")}


@pytest.mark.parametrize("policy", ["edge", "mmde"])
def test_per_drone_at_the_reference_fleet_is_the_reference_simulator(policy):
    assert _episode(policy, server_scaling="per_drone") == _episode(policy) == _episode(policy, server_scaling="fixed")


def test_per_drone_servers_relieve_a_binding_edge_in_a_large_fleet():
    slow = {"n_drones": 32, "edge_slots": 1, "edge_speed_mb": 2.0}  # one slow slot: the edge binds
    fixed, scaled = _episode("edge", **slow), _episode("edge", **slow, server_scaling="per_drone")
    assert scaled["episode_reward_mean"] / 32 > fixed["episode_reward_mean"] / 32 + 50.0, (fixed, scaled)


@pytest.mark.parametrize("scenario", ["network_aware", "paper_network_aware"])
def test_the_reference_servers_do_not_bind_at_32_drones(scenario):
    """The drones' links bind first (32 links of ~5 Mbit/s carry far less than the edge's 4 x 40 MB per step),
    so both capacity rules give the same episodes: the fleet study's fixed servers add no contention there."""
    kw = {"n_drones": 32}
    a = evaluate("mmde", scenario, episodes=2, seed=42, env_overrides=kw)
    b = evaluate("mmde", scenario, episodes=2, seed=42, env_overrides={**kw, "server_scaling": "per_drone"})
    assert a["per_episode"] == b["per_episode"]


def test_a_bad_server_scaling_is_refused_naming_the_choices():
    with pytest.raises(ConfigError, match=r"server_scaling='double'.*fixed, per_drone"):
        make_config("network_aware", server_scaling="double")


def test_parallel_api_at_32_drones_with_per_drone_servers():
    parallel_api_test(parallel_env("network_aware", n_drones=32, server_scaling="per_drone", obs_layout="ctde"),
                      num_cycles=40)


# ---- the learners at N = 32 -------------------------------------------------------------------


@pytest.mark.parametrize("method, obs_dim", [("mappo", ctde_obs_dim(32)), ("ippo", None)])
def test_mappo_and_ippo_train_and_evaluate_at_32_drones(method, obs_dim, tmp_path, one_torch_thread):
    cfg = TrainConfig(method=method, env_steps=128, n_envs=1, env_overrides={"n_drones": 32}, run_dir=str(tmp_path),
                      eval_freq=0, checkpoint_freq=0, final_eval=False, progress_bar=False, tensorboard=False)
    assert train(cfg)["status"] == "finished"
    model = load_model(tmp_path / "final_model.zip")
    if obs_dim is not None:  # MAPPO's drones see the CTDE layout: 17 N + 23 features
        assert model.observation_space.shape == (obs_dim,)
    from fv_sb3.deploy.model_policy import policy_from_model

    k = evaluate(policy_from_model(model), "network_aware", episodes=1, seed=10_000, env_overrides={"n_drones": 32})
    assert k["per_episode"][0]["chunks_total"] > 0 and 0.0 <= k["completion_rate"] <= 100.0


# ---- ablation.py --fleet-sizes ----------------------------------------------------------------


@pytest.mark.parametrize("spec, sizes", [("4,8,16,32", [4, 8, 16, 32]), ("8, 4,8", [8, 4]), ("", []), ("32", [32])])
def test_fleet_sizes_parse(spec, sizes):
    assert parse_fleet_sizes(spec) == sizes


@pytest.mark.parametrize("argv, words", [
    (["--fleet-sizes", "0,x"], ["--fleet-sizes '0,x'", "drone counts", "4,8,16,32"]),
    (["--fleet-sizes", "4,0"], ["--fleet-sizes '4,0'", "integers 1..256"]),
    (["--fleet-sizes", "4,,8"], ["--fleet-sizes '4,,8'"]),
    (["--fleet-sizes", "-4"], ["--fleet-sizes '-4'"]),
    (["--fleet-sizes", "1000"], ["--fleet-sizes '1000'", "1..256"]),
    (["--fleet-sizes", "4,8", "--generalization", "easy"], ["--generalization 'easy'", "none with --fleet-sizes"]),
    (["--fleet-sizes", "4", "--server-scaling", "double"], ["--server-scaling 'double'", "fixed, per_drone"]),
])
def test_bad_fleet_options_are_refused_in_one_line_before_any_work(argv, words, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        load_script("experiments/ablation.py").main([*argv, "--out", str(out), "--methods", "mmde", "--compare-to", "none"])
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "error:" in x)
    assert e.value.code == 2 and "Traceback" not in err
    for w in words:
        assert w in line, (w, line)
    assert not out.exists()  # nothing done


TINY = ["--methods", "mappo,ippo,mmde,onboard", "--seeds", "0", "--env-steps", "1024", "--episodes", "2",
        "--heuristic-episodes", "3", "--eval-freq", "1024", "--checkpoint-freq", "0", "--bootstrap-reps", "50",
        "--jobs", "0", "--no-progress", "--no-figures"]


@pytest.fixture(scope="module")
def fleet_out(tmp_path_factory) -> Path:
    """A tiny fleet study, N = 4 and 8, run in this process."""
    out = tmp_path_factory.mktemp("fleet") / "runs"
    assert load_script("experiments/ablation.py").main(["--fleet-sizes", "4,8", *TINY, "--out", str(out)]) == 0
    return out


def test_each_fleet_size_is_its_own_study_recording_n(fleet_out):
    for n in (4, 8):
        runs = fleet_out / f"n{n}" / "network_aware" / "runs"
        assert sorted(p.name for p in runs.iterdir()) == ["ippo_s0", "mappo_s0", "mmde", "onboard"]
        assert (fleet_out / f"n{n}" / "network_aware" / "table3.csv").is_file()
        for job in runs.iterdir():
            data = json.loads((job / "result.json").read_text())
            assert data["settings"]["env_overrides"] == {"n_drones": n}
            assert data["kpis"]["env_overrides"] == {"n_drones": n}
        agents = {e.get("chunks_total") for e in json.loads((runs / "onboard" / "result.json").read_text())["per_episode"]}
        assert agents and all(t > 0 for t in agents)
    assert not (fleet_out / "network_aware").exists() and not list(fleet_out.glob("n*/network_aware/generalization"))


def test_a_rerun_of_the_fleet_study_skips_every_job(fleet_out, capsys):
    assert load_script("experiments/ablation.py").main(["--fleet-sizes", "4,8", *TINY, "--out", str(fleet_out)]) == 0
    out = capsys.readouterr().out
    assert out.count("grid: 0 ran, 4 skipped") == 2


def test_a_study_of_one_fleet_size_is_not_reused_for_another(fleet_out, capsys):
    # the N = 8 folder asked for as a study of the scenario's own fleet (N = 4): refused, naming n_drones
    with pytest.raises(SystemExit) as e:
        load_script("experiments/ablation.py").main([*TINY, "--out", str(fleet_out / "n8"), "--compare-to", "none"])
    line = next(x for x in capsys.readouterr().err.splitlines() if "error:" in x)
    assert e.value.code == 2 and "env_overrides.n_drones 8 (recorded)" in line


def test_report_only_rebuilds_each_fleet_study(fleet_out, capsys):
    table = fleet_out / "n8" / "network_aware" / "table3.csv"
    before = table.read_bytes()
    table.unlink()
    assert load_script("experiments/ablation.py").main(["--fleet-sizes", "4,8", *TINY, "--report-only", "--out", str(fleet_out)]) == 0
    assert table.read_bytes() == before


def test_the_fleet_report_has_a_row_per_method_and_n_and_rebuilds_byte_for_byte(fleet_out, tmp_path):
    rep = tmp_path / "report"
    script = load_script("experiments/fleet_size.py")
    assert script.main(["--from", str(fleet_out), "--out", str(rep), "--bootstrap-reps", "50"]) == 0
    with (rep / "fleet_size.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sorted((r["method"], int(r["n_drones"])) for r in rows) == sorted(
        (m, n) for m in ("mappo", "ippo", "mmde", "onboard") for n in (4, 8))
    for r in rows:
        for k in KPIS:
            assert float(r[f"{k}_low"]) <= float(r[k]) <= float(r[f"{k}_high"]), (r["method"], k)
        assert (r["train_wall_s"] != "") == (r["kind"] == "learned")
    # reward per drone is the team reward / N: onboard keeps every chunk local, so its drones do not interact
    onboard = {int(r["n_drones"]): float(r["reward_per_drone"]) for r in rows if r["method"] == "onboard"}
    assert onboard[4] == pytest.approx(onboard[8])
    md = (rep / "fleet_size.md").read_text()
    assert "| N = 4 | N = 8 |" in md and "## Reward per drone" in md
    assert "## Held-out learning curves" in md and "| MARL (FieldVision, MAPPO) `mappo` | 8 | " in md
    png = (rep / "fleet_size.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    files = {p.name: p.read_bytes() for p in rep.iterdir()}
    assert script.main(["--from", str(fleet_out), "--out", str(rep), "--bootstrap-reps", "50"]) == 0
    assert {p.name: p.read_bytes() for p in rep.iterdir()} == files


def test_fleet_rows_take_the_bootstrap_replications_asked_for(fleet_out):
    few, many = fleet_rows(fleet_out, reps=20), fleet_rows(fleet_out, reps=200)
    assert [r["completion_rate"] for r in few] == [r["completion_rate"] for r in many]  # means do not resample
    assert build_fleet_report(fleet_out, fleet_out.parent / "r", reps=20, figure=False).keys() == {"csv", "md"}


@pytest.mark.parametrize("argv, words", [
    (["--from", "{missing}"], ["--from", "holds no fleet-size study", "--fleet-sizes"]),
    (["--scenario", "moon"], ["--scenario 'moon'", "network_aware"]),
    (["--bootstrap-reps", "0"], ["--bootstrap-reps 0", ">= 1"]),
])
def test_the_fleet_report_refuses_bad_input_in_one_line(argv, words, tmp_path, capsys):
    argv = [a.replace("{missing}", str(tmp_path / "nothing")) for a in argv]
    with pytest.raises(SystemExit) as e:
        load_script("experiments/fleet_size.py").main([*argv, "--out", str(tmp_path / "r")])
    err = capsys.readouterr()
    assert e.value.code == 2 and err.out == ""
    line = next(x for x in err.err.splitlines() if "error:" in x)
    for w in words:
        assert w in line, (w, line)
    assert not (tmp_path / "r").exists()


def test_the_fleet_report_refuses_in_a_subprocess_without_a_traceback(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    res = preloaded.run([sys.executable, str(ROOT / "experiments" / "fleet_size.py"), "--from", str(tmp_path / "none"),
                          "--out", str(tmp_path / "r")], cwd=ROOT, env=env, timeout=120)
    assert res.returncode == 2 and res.stdout == "" and "Traceback" not in res.stderr
    assert "fleet_size.py: error: --from" in res.stderr
