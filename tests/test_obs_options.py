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
from fv_sb3.env.obs_options import OBS_OPTIONS, context_index, extra_dim, extra_names, mean_chunk_mb
from fv_sb3.env.presets import REFERENCE_PRESETS, make_config
from fv_sb3.evaluation.protocol import evaluate
from fv_sb3.marl.vec_env import make_vec_env

ALL = dict.fromkeys(OBS_OPTIONS, True)
K_ALL = sum(len(names) for names in OBS_OPTIONS.values())
THREE = dict.fromkeys(("obs_head_chunk", "obs_steps_left", "obs_battery_chunks"), True)  # docs/training.md's command
K_THREE = 5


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


def _context(obs: dict) -> np.ndarray:
    """Every drone's context features (the last ten of its local features, obs_context on alone)."""
    return np.stack([o[LOCAL_OBS_DIM : LOCAL_OBS_DIM + len(REFERENCE_PRESETS)] for o in obs.values()])


def test_the_context_names_the_ten_reference_presets_in_order():
    assert OBS_OPTIONS["obs_context"] == tuple(f"preset_{p}" for p in REFERENCE_PRESETS)
    assert extra_names({"obs_context": "true"}) == OBS_OPTIONS["obs_context"] and len(REFERENCE_PRESETS) == 10
    assert extra_dim(make_config("hard", obs_context=True)) == 10


@pytest.mark.parametrize("preset", REFERENCE_PRESETS)
@pytest.mark.parametrize("layout", ["local", "ctde"])
def test_the_context_of_a_preset_is_its_one_hot_all_episode(preset, layout):
    env = parallel_env(preset, obs_layout=layout, obs_context=True, n_drones=6)  # the fleet is not the scenario
    want = np.zeros((6, 10), dtype=np.float32)
    want[:, REFERENCE_PRESETS.index(preset)] = 1.0
    obs, _ = env.reset(seed=2)
    for _ in range(3):
        assert np.array_equal(_context(obs), want)
        obs = env.step({a: 1 for a in env.agents})[0]
    assert np.array_equal(env.state()[: 26 * 6].reshape(6, 26)[:, LOCAL_OBS_DIM:], want)


@pytest.mark.parametrize("scenario, overrides", [("paper_network_aware", {}), ("network_markov", {}),
                                                 ("hard", {"edge_busy_prob": 0.3}), ("easy", {"max_steps": 151})])
def test_the_context_of_another_scenario_is_all_zeros(scenario, overrides):
    cfg = make_config(scenario, obs_context=True, **overrides)
    assert context_index(cfg) is None
    obs, _ = parallel_env(scenario, obs_context=True, **overrides).reset(seed=0)
    assert not _context(obs).any()


def test_under_the_mixture_each_episode_names_its_member_and_plays_as_without_it():
    """Over resets of ``mix:reference`` every member comes up, each episode's context is the member drawn for it, and
    the steps, rewards and KPIs are those of the mixture without the context, whose observations are the first 16."""
    on, off = parallel_env("mix:reference", obs_context=True), parallel_env("mix:reference")
    rng = np.random.default_rng(0)
    seen = set()
    for seed in range(40):  # seeds 0-39 draw every member
        o_on, o_off = on.reset(seed=seed)[0], off.reset(seed=seed)[0]
        assert on.scenario == off.scenario
        seen.add(on.scenario)
        want = np.eye(10, dtype=np.float32)[REFERENCE_PRESETS.index(on.scenario)]
        for _ in range(8 if seed > 2 else 500):  # three whole episodes, KPIs included
            assert np.array_equal(_context(o_on), np.tile(want, (4, 1)))
            assert all(np.array_equal(o_on[a][:LOCAL_OBS_DIM], o_off[a]) for a in o_off)
            acts = {a: int(rng.integers(3)) for a in on.agents}
            (o_on, r_on, t_on, u_on, i_on), (o_off, r_off, t_off, u_off, i_off) = on.step(acts), off.step(acts)
            assert (r_on, t_on, u_on) == (r_off, t_off, u_off)
            if not on.agents:
                assert i_on["MPD_0"]["episode"] == i_off["MPD_0"]["episode"]
                break
    assert seen == set(REFERENCE_PRESETS)


@pytest.mark.parametrize("backend", ["native", "supersuit"])
def test_both_backends_carry_each_copys_member_under_the_mixture(backend):
    venv = make_vec_env("mix:reference", n_envs=3, seed=4, backend=backend, env_overrides={"obs_context": True}, monitor=False)
    obs = venv.reset()
    rng = np.random.default_rng(2)
    drawn = set()
    for _ in range(400):  # across episode ends: the context follows the member each copy draws
        members = [e.scenario for e in venv.envs]
        drawn.update(members)
        want = np.repeat(np.eye(10, dtype=np.float32)[[REFERENCE_PRESETS.index(m) for m in members]], 4, axis=0)
        assert np.array_equal(obs[:, LOCAL_OBS_DIM : LOCAL_OBS_DIM + 10], want)
        obs = venv.step(rng.integers(3, size=venv.num_envs))[0]
    assert len(drawn) > 3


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
    assert model.num_timesteps == 2048 * 4 and model.policy.obs_extra == K_THREE
    assert extra_dim(parallel_env(model.fv_scenario, **model.fv_env_overrides).config) == K_THREE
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
    assert onnx.metadata["observation_features"] == [*LOCAL_FEATURES, *extra_names(THREE)]
    obs = np.stack(list(parallel_env("paper_network_aware", **THREE).reset(seed=3)[0].values()))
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
