"""The decentralized actor exported to ONNX: the graph and its metadata, equality with the torch actor on
held-out observations, the evaluation from the file, the export command line and the latency benchmark."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import preloaded
import pytest
import torch as th
from tuning_fakes import load_script

pytest.importorskip("onnx", reason="the ONNX export needs onnx: pip install 'fv_sb3[onnx]'")
pytest.importorskip("onnxruntime", reason="running an exported actor needs onnxruntime: pip install 'fv_sb3[onnx]'")

import onnx  # noqa: E402
from stable_baselines3.common.policies import BasePolicy  # noqa: E402

from fv_sb3.deploy.model_policy import mask_from_local, policy_from_model  # noqa: E402
from fv_sb3.deploy.onnx_export import INPUTS, OUTPUTS, actor_kind, export_actor, read_metadata  # noqa: E402
from fv_sb3.deploy.onnx_policy import OnnxPolicy  # noqa: E402
from fv_sb3.env import parallel_env  # noqa: E402
from fv_sb3.env.layout import ACTIONS, EVAL_SEED_BASE, LOCAL_FEATURES, LOCAL_OBS_DIM  # noqa: E402
from fv_sb3.evaluation.protocol import evaluate  # noqa: E402
from fv_sb3.marl.saved_models import load_model  # noqa: E402
from fv_sb3.training.session import TrainConfig, train  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("mappo", "ippo", "mappo_masked", "mappo_lstm")
SCENARIO = "network_aware"
OVERRIDES = {"ippo": {"edge_busy_prob": 0.2}}
"""one run trained with an env override, which its file must carry"""
KPIS = ("completion_rate", "on_time_rate", "deadline_violation", "battery_usage", "episode_reward_mean",
        "episode_reward_std", "mean_latency", "true_median_latency", "episode_length_mean", "action_counts",
        "decision_action_counts", "chunks_processed", "chunks_lost")


def _run_dir(root: Path, method: str) -> Path:
    """The ablation's layout: ``<out>/<scenario>/runs/<method>_s<seed>/train``."""
    return root / SCENARIO / "runs" / f"{method}_s0" / "train"


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """Tiny trained runs (512 env steps) of every method, CPPO included, in an ablation-like folder."""
    root = tmp_path_factory.mktemp("ablation")
    for method in (*METHODS, "cppo"):
        run_dir = _run_dir(root, method)
        train(TrainConfig(method=method, scenario=SCENARIO, env_steps=512, seed=0, run_dir=str(run_dir), n_envs=2,
                          hyperparams=dict(n_steps=64, batch_size=256), env_overrides=OVERRIDES.get(method, {}),
                          eval_freq=0, final_eval=False, checkpoint_freq=0, progress_bar=False, tensorboard=False),
              command=["experiments/train.py", "--method", method, "--env-steps", "512"])
    return root


@pytest.fixture(scope="module")
def actors(runs) -> dict[str, Path]:
    """Each decentralized run's actor file, exported through the library."""
    return {m: export_actor(_run_dir(runs, m) / "final_model.zip", runs / "actors" / f"{m}.onnx") for m in METHODS}


def _dims(value_info) -> list:
    return [d.dim_param or d.dim_value for d in value_info.type.tensor_type.shape.dim]


@pytest.mark.parametrize("method", METHODS)
def test_export_writes_a_checked_graph_with_the_run_metadata(method, runs, actors):
    proto = onnx.load(str(actors[method]))
    onnx.checker.check_model(proto, full_check=True)
    kind = actor_kind(load_model(_run_dir(runs, method) / "final_model.zip").policy)
    assert tuple(i.name for i in proto.graph.input) == INPUTS[kind]
    assert tuple(o.name for o in proto.graph.output) == OUTPUTS[kind]
    shapes = {v.name: _dims(v) for v in (*proto.graph.input, *proto.graph.output)}
    assert shapes["obs"] == ["batch", LOCAL_OBS_DIM] and shapes["logits"] == ["batch", len(ACTIONS)]
    if kind == "masked":
        assert shapes["action_mask"] == ["batch", len(ACTIONS)]
    if kind == "recurrent":
        assert shapes["h"] == shapes["c"] == shapes["h_out"] == [1, "batch", 64] and shapes["episode_start"] == ["batch"]

    meta = read_metadata(actors[method])
    assert meta["method"] == method and meta["scenario"] == SCENARIO
    assert meta["env_overrides"] == OVERRIDES.get(method, {})
    assert meta["observation_features"] == list(LOCAL_FEATURES) and meta["actions"] == list(ACTIONS)
    assert meta["fv_sb3_version"] == importlib.metadata.version("fv_sb3")
    assert meta["training_command"] == f"experiments/train.py --method {method} --env-steps 512"
    policy = OnnxPolicy(actors[method])
    assert (policy.name, policy.scenario, policy.env_overrides, policy.obs_layout) == (
        method, SCENARIO, OVERRIDES.get(method, {}), "local")


def test_a_model_without_a_run_folder_records_an_unknown_command(runs, tmp_path):
    lone = tmp_path / "model.zip"
    shutil.copy(_run_dir(runs, "mappo") / "final_model.zip", lone)
    assert read_metadata(export_actor(lone, tmp_path / "a.onnx"))["training_command"] == "unknown"


@th.no_grad()
def _torch_actor(policy, kind: str, x: th.Tensor, masks: np.ndarray, state, starts: th.Tensor):
    """The SB3 policy's own actor on the full CTDE observation: its raw (masked) logits, the
    probabilities of its distribution, and the LSTM state after the step."""
    if kind == "recurrent":  # get_distribution's steps, keeping the latent
        features = BasePolicy.extract_features(policy, x, policy.pi_features_extractor)
        latent, new_state = policy._process_sequence(features, state, starts, policy.lstm_actor)
        dist = policy._get_action_dist_from_latent(policy.mlp_extractor.forward_actor(latent))
    else:
        latent, new_state = policy.extract_features(x), None
        dist = policy.get_distribution(x, action_masks=masks) if kind == "masked" else policy.get_distribution(x)
    logits = policy.action_net(policy.mlp_extractor.forward_actor(latent))
    if kind == "masked":
        logits = th.where(th.as_tensor(masks), logits, th.tensor(-1e8))
    return logits.numpy(), dist.distribution.probs.numpy(), new_state


@pytest.mark.parametrize("method", METHODS)
def test_onnx_runtime_matches_the_torch_actor_on_10000_held_out_observations(method, runs, actors):
    model = load_model(_run_dir(runs, method) / "final_model.zip")
    kind = actor_kind(model.policy)
    rng = np.random.default_rng(0)  # the torch actor plays the held-out episodes, sampling its actions
    onnx_policy = OnnxPolicy(actors[method])
    env = parallel_env(scenario=SCENARIO, obs_layout="ctde")
    z_torch, z_onnx, p_torch, h_gap = [], [], [], 0.0
    episode = 0
    while sum(len(z) for z in z_onnx) < 10_000:
        seed = EVAL_SEED_BASE + episode
        obs, _ = env.reset(seed=seed)
        onnx_policy.reset(env, seed=seed)
        n = len(env.possible_agents)
        shape = (1, n, 64)
        state, starts = (th.zeros(shape), th.zeros(shape)), th.ones(n)
        while env.agents:
            agents = list(obs)
            x = np.stack([obs[a] for a in agents])
            masks = np.stack([mask_from_local(row) for row in x])
            logits, probs, state = _torch_actor(model.policy, kind, th.as_tensor(x), masks, state, starts)
            starts = th.zeros(n)
            z_torch.append(logits)
            p_torch.append(probs)
            z_onnx.append(onnx_policy.logits(x[:, :LOCAL_OBS_DIM], agents))
            if kind == "recurrent":
                h_gap = max(h_gap, float(np.abs(onnx_policy._h - state[0].numpy()).max()),
                            float(np.abs(onnx_policy._c - state[1].numpy()).max()))
            u = rng.random((len(agents), 1))
            obs, *_ = env.step({a: int(k) for a, k in zip(agents, (probs.cumsum(axis=1) < u).sum(axis=1).clip(max=2))})
        episode += 1
    z_torch, z_onnx, p_torch = np.concatenate(z_torch), np.concatenate(z_onnx), np.concatenate(p_torch)
    assert len(z_onnx) >= 10_000
    assert np.abs(z_onnx - z_torch).max() <= 1e-5
    assert (z_onnx.argmax(axis=1) == z_torch.argmax(axis=1)).all()
    e = np.exp(z_onnx.astype(np.float64) - z_onnx.max(axis=1, keepdims=True))
    assert np.abs(e / e.sum(axis=1, keepdims=True) - p_torch).max() <= 1e-5  # SB3's own distribution
    assert h_gap <= 1e-5


@th.no_grad()
def test_recurrent_graph_resets_the_state_where_an_episode_starts(runs, actors):
    """Any batch size, any state: the graph's step is sb3-contrib's one-step ``_process_sequence``,
    which zeroes the state of the rows flagged ``episode_start``."""
    policy = load_model(_run_dir(runs, "mappo_lstm") / "final_model.zip").policy
    rng = np.random.default_rng(1)
    obs = rng.random((5, LOCAL_OBS_DIM), dtype=np.float32)
    h, c = (rng.normal(size=(1, 5, 64)).astype(np.float32) for _ in range(2))
    starts = np.array([1, 0, 1, 0, 0], np.float32)
    z, h_out, c_out = OnnxPolicy(actors["mappo_lstm"]).session.run(None, {"obs": obs, "h": h, "c": c, "episode_start": starts})
    latent, (h_ref, c_ref) = policy._process_sequence(th.as_tensor(obs), (th.as_tensor(h), th.as_tensor(c)),
                                                      th.as_tensor(starts), policy.lstm_actor)
    z_ref = policy.action_net(policy.mlp_extractor.forward_actor(latent)).numpy()
    for got, ref in ((z, z_ref), (h_out, h_ref.numpy()), (c_out, c_ref.numpy())):
        assert np.abs(got - ref).max() <= 1e-5
    z_kept = OnnxPolicy(actors["mappo_lstm"]).session.run(None, {"obs": obs, "h": h, "c": c,
                                                                 "episode_start": np.zeros(5, np.float32)})[0]
    assert not np.allclose(z_kept[starts == 1], z[starts == 1], atol=1e-6)  # the flag is what zeroed the state
    assert np.array_equal(z_kept[starts == 0], z[starts == 0])


def _evaluate_cli(*args: str) -> subprocess.CompletedProcess:
    return preloaded.run([sys.executable, "experiments/evaluate.py", *args], cwd=ROOT, timeout=300)


def test_evaluate_from_the_onnx_file_gives_the_kpis_of_the_zip(runs, actors, tmp_path):
    pairs = {m: (str(actors[m]), str(_run_dir(runs, m) / "final_model.zip")) for m in METHODS}
    out = tmp_path / "kpis.json"
    res = _evaluate_cli("--policy", ",".join(p for pair in pairs.values() for p in pair), "--deterministic",
                        "--episodes", "2", "--scenario", SCENARIO, "--set", "max_steps=120", "--json", str(out))
    assert res.returncode == 0, res.stderr
    kpis = json.loads(out.read_text())
    for onnx_file, zip_file in pairs.values():
        assert {k: kpis[onnx_file][k] for k in KPIS} == {k: kpis[zip_file][k] for k in KPIS}
        assert kpis[onnx_file]["episodes"] == 2


@pytest.mark.parametrize("method", ["mappo_masked", "mappo_lstm"])
def test_sampled_actions_follow_the_zip_policy_seed_for_seed(method, runs, actors):
    """The masked and recurrent ``ModelPolicy`` sample all drones from one generator per episode, as
    the file's policy does: sampled evaluations agree too."""
    a = evaluate(OnnxPolicy(actors[method]), scenario=SCENARIO, episodes=2, seed=EVAL_SEED_BASE)
    b = evaluate(policy_from_model(_run_dir(runs, method) / "final_model.zip"), scenario=SCENARIO, episodes=2,
                 seed=EVAL_SEED_BASE)
    assert {k: a[k] for k in KPIS} == {k: b[k] for k in KPIS}


def _export_cli(*args: str) -> subprocess.CompletedProcess:
    return preloaded.run([sys.executable, "experiments/export.py", *args], cwd=ROOT, timeout=300)


def test_export_refuses_cppo_with_one_line_and_exit_2(runs, tmp_path):
    res = _export_cli(str(_run_dir(runs, "cppo") / "final_model.zip"), "--out", str(tmp_path / "a.onnx"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 3  # usage, the message, the pointer to --help (every script's shape)
    assert "cppo model: its actor reads the global state" in res.stderr and "cannot run on one drone" in res.stderr
    assert not (tmp_path / "a.onnx").exists()


@pytest.mark.parametrize("case, needle", [
    ("missing", "no such model file"),
    ("not_a_model", "is not a model saved by fv_sb3 training"),
    ("no_out", "--out is required"),
    ("bad_out", "must end in .onnx"),
    ("runs_without_models", "no */train/final_model.zip under it"),
])
def test_export_refuses_bad_input_with_one_line_and_exit_2(case, needle, runs, tmp_path, capsys):
    model = str(_run_dir(runs, "mappo") / "final_model.zip")
    argv = {"missing": [str(tmp_path / "nope.zip"), "--out", str(tmp_path / "a.onnx")],
            "not_a_model": [str(_run_dir(runs, "mappo") / "command.txt"), "--out", str(tmp_path / "a.onnx")],
            "no_out": [model],
            "bad_out": [model, "--out", str(tmp_path / "a.zip")],
            "runs_without_models": ["--runs", str(tmp_path), "--out", str(tmp_path / "actors")]}[case]
    assert load_script("experiments/export.py").main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 3 and needle in err  # usage, the message, the pointer to --help
    assert not list(tmp_path.glob("**/*.onnx"))


def test_export_runs_writes_one_file_per_decentralized_run_and_skips_cppo(runs, actors, tmp_path, capsys):
    assert load_script("experiments/export.py").main(["--runs", str(runs / SCENARIO), "--out", str(tmp_path / "actors")]) == 0
    out = capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "actors").iterdir()) == sorted(f"{m}_s0.onnx" for m in METHODS)
    assert "skipped" in out and "cppo_s0" in out
    for m in METHODS:  # the command line and the library write the same graph and metadata
        assert onnx.load(str(tmp_path / "actors" / f"{m}_s0.onnx")) == onnx.load(str(actors[m]))


def _identity_graph() -> bytes:
    x = onnx.helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1])
    y = onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1])
    graph = onnx.helper.make_graph([onnx.helper.make_node("Identity", ["x"], ["y"])], "identity", [x], [y])
    return onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 17)]).SerializeToString()


@pytest.mark.parametrize("content, needle", [
    (None, "no such actor file"),
    (b"not a graph", "not a readable ONNX file"),
    ("identity", "not a FieldVision actor"),
])
def test_evaluate_refuses_an_onnx_file_that_is_not_an_actor(content, needle, tmp_path, capsys):
    bogus = tmp_path / "bogus.onnx"
    if content is not None:
        bogus.write_bytes(_identity_graph() if content == "identity" else content)
    with pytest.raises(SystemExit) as exit_info:
        load_script("experiments/evaluate.py").main(["--policy", str(bogus), "--episodes", "1"])
    assert exit_info.value.code == 2 and needle in capsys.readouterr().err


def test_decision_latency_benchmark_prints_its_json_lines():
    res = preloaded.run([sys.executable, "benchmarks/decision_latency.py", "--n", "200", "--warmup", "20"],
                         cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    rows = [json.loads(line) for line in res.stdout.splitlines()]
    latency = {r["runtime"]: r for r in rows if r["name"] == "decision_latency_us"}
    assert set(latency) == {"numpy", "torch", "onnxruntime"}
    for r in latency.values():
        assert r["n"] == 200 and 0 < r["p50"] <= r["p99"]
    (size,) = [r for r in rows if r["name"] == "actor_size"]
    # 16-128-128-3: weights and biases; 2 * in * out + out per linear layer
    assert size["parameters"] == 16 * 128 + 128 + 128 * 128 + 128 + 128 * 3 + 3
    assert size["flops_per_decision"] == 2 * (16 * 128 + 128 * 128 + 128 * 3) + 128 + 128 + 3
    assert size["bytes"] > 4 * size["parameters"]
