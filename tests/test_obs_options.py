"""The observation options: off by default (the 16 local features), each appending its features to every drone's
local features on both layouts (the CTDE layout's local part and its global state), never changing the dynamics,
and read by the learners on both VecEnv backends, the fast path and the stock one alike."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th
from test_train import tiny_model
from tuning_fakes import load_script

from fv_sb3 import load_model
from fv_sb3.deploy.actor import DroneActor
from fv_sb3.deploy.onnx_policy import OnnxPolicy
from fv_sb3.env import parallel_env
from fv_sb3.env.layout import GLOBAL_EXTRA_DIM, LOCAL_FEATURES, LOCAL_OBS_DIM, ctde_feature_names, ctde_obs_dim, obs_slices
from fv_sb3.env.obs_options import OBS_OPTIONS, extra_dim, extra_names, mean_chunk_mb
from fv_sb3.evaluation.protocol import evaluate
from fv_sb3.marl.vec_env import make_vec_env

ALL = dict.fromkeys(OBS_OPTIONS, True)
K_ALL = sum(len(names) for names in OBS_OPTIONS.values())


def test_off_by_default_and_each_option_appends_its_features():
    assert parallel_env("network_aware").observation_space("MPD_0").shape == (LOCAL_OBS_DIM,)
    assert parallel_env("network_aware", obs_layout="ctde").observation_space("MPD_0").shape == (ctde_obs_dim(4),) == (91,)
    for opt, names in OBS_OPTIONS.items():
        k = len(names)
        env = parallel_env("network_aware", **{opt: True})
        obs, _ = env.reset(seed=0)
        assert env.observation_space("MPD_0").shape == obs["MPD_0"].shape == (LOCAL_OBS_DIM + k,)
        assert env.state().shape == ((LOCAL_OBS_DIM + k) * 4 + GLOBAL_EXTRA_DIM,)
        ctde = parallel_env("network_aware", obs_layout="ctde", **{opt: True})
        assert ctde.reset(seed=0)[0]["MPD_0"].shape == (ctde_obs_dim(4, k),) == (91 + 5 * k,)
        assert extra_names({opt: "true"}) == names and extra_names({opt: "false"}) == ()


@pytest.mark.parametrize("scenario", ["network_aware", "paper_network_aware"])
def test_the_features_read_the_state_and_leave_the_episode_alone(scenario):
    env = parallel_env(scenario, **ALL)
    obs, _ = env.reset(seed=1)
    lpd = obs["LPD_0"][LOCAL_OBS_DIM:]
    size = env._queues[2][0].size if env._queues[2] else 0.0
    assert lpd[0] == pytest.approx(size / 20.0) and lpd[1] == pytest.approx(min(10.0, size / 5.0 / 10.0), rel=1e-6)
    spare = 1.0 - env.config.battery_min
    assert lpd[3] == pytest.approx(1.0) and lpd[4] == pytest.approx(min(10.0, spare / (0.010 * mean_chunk_mb(env.config)) / 10),
                                                                    rel=1e-5)
    assert np.array_equal(obs["LPD_0"][:LOCAL_OBS_DIM], parallel_env(scenario).reset(seed=1)[0]["LPD_0"])
    with_options = evaluate("mmde", scenario=scenario, episodes=2, seed=42, env_overrides=ALL)["per_episode"]
    assert with_options == evaluate("mmde", scenario=scenario, episodes=2, seed=42)["per_episode"]


def test_the_ctde_layout_carries_them_in_the_local_part_and_the_global_state():
    """Step for step, the CTDE observation's local part is the local layout's observation, the global state is the
    drones' local observations then the 7 global features, and the default CTDE observation is what remains once
    the option features are taken out."""
    local, ctde, plain = (parallel_env("network_aware", obs_layout=lay, **kw) for lay, kw in
                          (("local", ALL), ("ctde", ALL), ("ctde", {})))
    d, n = LOCAL_OBS_DIM + K_ALL, 4
    sl = obs_slices(n, K_ALL)
    rng = np.random.default_rng(0)
    outs = [e.reset(seed=5)[0] for e in (local, ctde, plain)]
    for _ in range(40):
        lo, co, po = (np.stack(list(o.values())) for o in outs)
        assert np.array_equal(co[:, sl["local"]], lo)
        assert np.array_equal(co[:, sl["onehot"]], np.eye(n, dtype=np.float32))
        state = co[0, sl["global"]]
        assert np.array_equal(state, ctde.state()) and np.array_equal(state[: d * n].reshape(n, d), lo)
        per_drone = [d + n + d * i + np.arange(LOCAL_OBS_DIM) for i in range(n)]
        keep = np.concatenate([np.arange(LOCAL_OBS_DIM), np.arange(d, d + n), *per_drone,
                               np.arange(d + n + d * n, d + n + d * n + GLOBAL_EXTRA_DIM)])
        assert np.array_equal(co[:, keep], po)
        acts = {a: int(rng.integers(3)) for a in local.agents}
        outs = [e.step(acts)[0] for e in (local, ctde, plain)]
        if not local.agents:
            break
    assert len(ctde_feature_names(n, extra=extra_names(ALL))) == ctde_obs_dim(n, K_ALL)


def test_both_backends_carry_them():
    make = dict(n_envs=2, seed=3, env_overrides={**ALL, "max_steps": 12})
    a, b = (make_vec_env("network_aware", backend=bk, **make) for bk in ("native", "supersuit"))
    assert a.observation_space.shape == b.observation_space.shape == (ctde_obs_dim(4, K_ALL),)
    oa, ob = a.reset(), b.reset()
    rng = np.random.default_rng(1)
    for _ in range(30):
        assert np.array_equal(oa, ob)
        acts = rng.integers(3, size=a.num_envs)
        oa, ra, da, _ = a.step(acts)
        ob, rb, db, _ = b.step(acts)
        assert np.array_equal(ra, rb) and np.array_equal(da, db)


@pytest.mark.parametrize("method", ["mappo", "mappo_masked"])
@pytest.mark.usefixtures("one_torch_thread")
def test_fast_path_learns_what_the_stock_loops_learn_with_the_options_on(tmp_path, method):
    """With every option on, the policy slices 16 + K local features for the actor and the K-wider global state for
    the critic, and the fast classes learn the stock classes' parameters bit for bit."""
    models = []
    for fast in (True, False):
        m, cfg = tiny_model(tmp_path, f"s{fast}", env_overrides={**ALL, "max_steps": 10}, method=method, env_steps=4 * 16 * 3,
                            fast=fast)
        mlp = m.policy.mlp_extractor
        assert m.policy.obs_extra == K_ALL and mlp.actor_slice.dim == LOCAL_OBS_DIM + K_ALL
        assert mlp.critic_slice.dim == (LOCAL_OBS_DIM + K_ALL) * 4 + GLOBAL_EXTRA_DIM + 4
        assert not fast or m._fast_applicable()
        m.learn(cfg.env_steps * 4)
        models.append(m)
    assert np.array_equal(models[0].rollout_buffer.observations, models[1].rollout_buffer.observations)
    for a, b in zip(models[0].policy.parameters(), models[1].policy.parameters(), strict=True):
        assert th.equal(a, b)
    first = models[0].policy.mlp_extractor.policy_net[0].weight.detach()
    assert first.shape[1] == LOCAL_OBS_DIM + K_ALL


def test_documented_commands_train_resume_evaluate_and_export_with_the_options(tmp_path, monkeypatch, capsys):
    """docs/training.md#observation-options (tiny budgets): train MAPPO with the three options, continue it, evaluate
    it and its ONNX actor; and a policy of your own on the local layout (docs/simulator.md#observation-options)."""
    monkeypatch.chdir(tmp_path)
    opts = ["--env.obs_head_chunk", "true", "--env.obs_steps_left", "true", "--env.obs_battery_chunks", "true"]
    train = load_script("experiments/train.py").main
    assert train(["--method", "mappo", "--scenario", "paper_network_aware", *opts, "--env-steps", "1024", "--run-dir",
                  "runs/mappo_obs", "--no-progress-bar"]) in (0, None)
    assert train(["--resume", "--run-dir", "runs/mappo_obs", "--env-steps", "2048", "--extend", "--no-progress-bar"]) in (0, None)
    model = load_model("runs/mappo_obs/final_model.zip")
    assert model.num_timesteps == 2048 * 4 and model.policy.obs_extra == K_ALL
    assert extra_dim(parallel_env(model.fv_scenario, **model.fv_env_overrides).config) == K_ALL
    result = json.loads((tmp_path / "runs/mappo_obs/result.json").read_text())
    assert result["status"] == "finished" and result["resumed_from"] == 1024 and 0 < result["final_eval"]["completion_rate"] <= 100
    evaluate_main = load_script("experiments/evaluate.py").main
    assert evaluate_main(["--policy", "runs/mappo_obs/final_model.zip", "--episodes", "2"]) == 0
    with pytest.raises(SystemExit) as exc:
        evaluate_main(["--policy", "runs/mappo_obs/final_model.zip", "--episodes", "1", "--set", "obs_steps_left=false"])
    assert exc.value.code == 2 and "trained with the observation option features" in capsys.readouterr().err
    assert load_script("experiments/export.py").main(["runs/mappo_obs/final_model.zip", "--out", "actor.onnx"]) in (0, None)
    assert evaluate_main(["--policy", "actor.onnx", "--episodes", "2", "--deterministic"]) == 0
    onnx, actor = OnnxPolicy("actor.onnx"), DroneActor.from_model(model)
    assert onnx.metadata["observation_features"] == [*LOCAL_FEATURES, *extra_names(ALL)]
    obs = np.stack(list(parallel_env("paper_network_aware", **ALL).reset(seed=3)[0].values()))
    assert np.allclose(onnx.logits(obs), actor.logits(obs), atol=1e-5)
    assert evaluate_main(["--policy", "user_policies:EdgeWhenConnected", "--episodes", "1", "--set", "obs_head_chunk=true"]) == 0


def test_the_grid_trains_and_evaluates_a_configuration_with_the_options(tmp_path):
    """A configuration's ``env_overrides:`` switching an option on: the grid trains with it and evaluates the model
    with it (its reward coefficients would stay out)."""
    cfg = tmp_path / "obs_steps.yml"
    cfg.write_text("method: mappo\ndefault:\n  n_envs: 2\n  n_steps: 16\n  batch_size: 64\n  env_steps: 64\n"
                   "env_overrides:\n  obs_steps_left: true\n")
    assert load_script("experiments/ablation.py").main(["--scenario", "easy", "--methods", str(cfg), "--seeds", "0", "--jobs", "0",
                                                        "--out", str(tmp_path / "out"), "--compare-to", "none", "--no-figures",
                                                        "--no-progress"]) in (0, None)
    result = json.loads((tmp_path / "out/easy/runs/mappo+obs_steps_s0/result.json").read_text())
    assert result["status"] == "finished" and len(result["per_episode"]) > 0
    assert load_model(tmp_path / "out/easy/runs/mappo+obs_steps_s0/train/final_model.zip").policy.obs_extra == 1
