"""The FieldVision VecEnv: slots, seeds, truncation, KPIs and masks, on the real env and a mock."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from mock_env import MockFieldVision

from fv_sb3.env.layout import EVAL_SEED_BASE, train_episode_seed
from fv_sb3.marl.vec_env import FieldVisionVecEnv, make_vec_env


def _roll(venv, steps, seed=0):
    rng = np.random.default_rng(seed)
    venv.reset()
    out = []
    for _ in range(steps):
        obs, rew, done, infos = venv.step(rng.integers(0, 3, venv.num_envs))
        out.append((obs, rew, done, infos))
    return out


@pytest.mark.parametrize("backend", ["native", "supersuit"])
def test_slot_layout_and_team_reward(backend):
    venv = make_vec_env("network_aware", n_envs=2, seed=0, backend=backend)
    try:
        obs = venv.reset()
        assert obs.shape == (8, 16 + 4 + 16 * 4 + 7)
        onehots = obs[:, 16:20]
        assert np.array_equal(onehots, np.tile(np.eye(4, dtype=np.float32), (2, 1)))
        # every drone of a copy sees the same global state, and its local features are in it
        for k in range(4):
            assert np.allclose(obs[k, 20:], obs[0, 20:])
            assert np.allclose(obs[k, :16], obs[0, 20 + 16 * k : 20 + 16 * (k + 1)])
        for _, rew, _, infos in _roll(venv, 5):
            own = np.array([i["reward"] for i in infos])
            assert np.allclose(rew, np.repeat(own.reshape(2, 4).sum(axis=1), 4), atol=1e-4)
            assert all(i["team_reward"] == pytest.approx(r, abs=1e-4) for i, r in zip(infos, rew, strict=False))
    finally:
        venv.close()


def test_own_reward_mode_gives_each_drone_its_reward():
    venv = make_vec_env("network_aware", n_envs=2, seed=0, reward_mode="own")
    for _, rew, _, infos in _roll(venv, 5):
        assert np.allclose(rew, [i["reward"] for i in infos])
    venv.close()


@pytest.mark.parametrize("backend", ["native", "supersuit"])
def test_episode_end_moves_kpis_and_flags_truncation(backend):
    venv = make_vec_env(n_envs=2, seed=1, backend=backend, env_fn=lambda: MockFieldVision(max_steps=5, chunks=50))
    ends = [(d, i) for _, _, d, i in _roll(venv, 12) if d.any()]
    assert ends, "the mock truncates at 5 steps"
    done, infos = ends[0]
    for i in np.flatnonzero(done):
        assert infos[i]["TimeLimit.truncated"] is True  # queue never empties: time limit, bootstrap
        assert "kpi" in infos[i] and "completion_rate" in infos[i]["kpi"]
        assert set(infos[i]["episode"]) == {"r", "l", "t"}  # VecMonitor's own
        assert infos[i]["terminal_observation"].shape == (16 + 4 + 71,)
    venv.close()


def test_termination_is_not_truncation():
    venv = make_vec_env(n_envs=1, seed=0, env_fn=lambda: MockFieldVision(max_steps=100, chunks=1))
    venv.reset()
    _, _, done, infos = venv.step(np.zeros(4, dtype=int))  # local always succeeds: every queue empties
    assert done.all() and not any(i["TimeLimit.truncated"] for i in infos)
    venv.close()


def test_copies_and_episodes_get_distinct_seeds_and_same_seed_repeats():
    a = _roll(make_vec_env("network_aware", n_envs=3, seed=5), 60)
    b = _roll(make_vec_env("network_aware", n_envs=3, seed=5), 60)
    c = _roll(make_vec_env("network_aware", n_envs=3, seed=6), 60)
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(a, b, strict=False))
    assert not all(np.array_equal(x[0], y[0]) for x, y in zip(a, c, strict=False))
    first = a[0][0]
    assert not np.allclose(first[0, 20:], first[4, 20:])  # copies differ
    seeds = {train_episode_seed(s, j, k) for s in range(3) for j in range(8) for k in range(50)}
    assert len(seeds) == 3 * 8 * 50 and min(seeds) >= 1_000_000_000 > EVAL_SEED_BASE + 10**6


def test_both_backends_step_through_the_same_episodes():
    """Observations, rewards and dones agree bit for bit across several episode ends of every copy:
    SuperSuit's automatic resets take the same training seeds as the native backend's."""
    make = dict(n_envs=2, seed=3, env_overrides={"max_steps": 15})
    a = _roll(make_vec_env("network_aware", backend="native", **make), 50)
    b = _roll(make_vec_env("network_aware", backend="supersuit", **make), 50)
    ends = 0
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) and np.array_equal(x[2], y[2])
        for i in np.flatnonzero(x[2]):
            assert x[3][i]["TimeLimit.truncated"] == y[3][i]["TimeLimit.truncated"]
            assert np.array_equal(x[3][i]["terminal_observation"], y[3][i]["terminal_observation"])
        ends += int(x[2].any())
    assert ends >= 3


@pytest.mark.usefixtures("one_torch_thread")
def test_mappo_learns_the_same_parameters_on_both_backends(tmp_path):
    """Four rollouts of 2 copies x 32 steps, episodes of at most 10 steps: every parameter is equal."""
    from fv_sb3.training.model_builder import build_model
    from fv_sb3.training.session import TrainConfig, resolve

    params = []
    for backend in ("native", "supersuit"):
        cfg, hp = resolve(TrainConfig(method="mappo", scenario="easy", env_steps=2 * 32 * 4, n_envs=2, seed=1,
                                      run_dir=str(tmp_path), hyperparams=dict(n_steps=32, batch_size=64),
                                      env_overrides={"max_steps": 10}, backend=backend))
        env = make_vec_env(cfg.scenario, n_envs=cfg.n_envs, seed=cfg.seed, env_overrides=cfg.env_overrides, backend=backend)
        model = build_model(cfg, hp, env)
        model.learn(cfg.env_steps * 4)
        assert len(model.ep_info_buffer) >= 8 * 2 * 4  # several episode ends per copy
        params.append(list(model.policy.parameters()))
        env.close()
    assert all(th.equal(p, q) for p, q in zip(*params, strict=True))


def test_fieldvision_list_path_equals_the_parallel_env_path():
    """The native VecEnv's path through FieldVision's step_lists gives what the generic ParallelEnv path
    gives: observations, rewards, dones and every slot's info, episode ends and resets included."""
    fast = make_vec_env("network_aware", n_envs=3, seed=5, backend="native")
    generic = make_vec_env("network_aware", n_envs=3, seed=5, backend="native")
    generic.venv.use_step_lists = False  # the ParallelEnv API's dicts
    a, b = _roll(fast, 150), _roll(generic, 150)
    ends = 0
    for (oa, ra, da, ia), (ob, rb, db, ib) in zip(a, b, strict=True):
        assert np.array_equal(oa, ob) and np.array_equal(ra, rb) and np.array_equal(da, db)
        assert len(ia) == len(ib)
        for x, y in zip(ia, ib, strict=True):
            assert list(x) == list(y)  # the same keys, in the same order
            for k in x:
                if k == "episode":  # VecMonitor's: return, length and the wall time since start ("t")
                    assert (x[k]["r"], x[k]["l"]) == (y[k]["r"], y[k]["l"])
                else:
                    assert np.array_equal(x[k], y[k]) if isinstance(x[k], np.ndarray) else x[k] == y[k], k
        ends += int(da.any())
    assert ends > 0


def test_action_masks_follow_the_env_infos():
    venv = make_vec_env("network_aware", n_envs=2, seed=0)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        _, _, done, infos = venv.step(rng.integers(0, 3, venv.num_envs))
        masks = np.stack(venv.env_method("action_masks"))
        for i, info in enumerate(infos):
            if not done[i]:
                assert np.array_equal(masks[i], info["action_mask"].astype(bool))
    assert venv.has_attr("action_masks")
    venv.close()


def test_env_infos_are_not_mutated():
    env = MockFieldVision()
    seen = []
    orig = env.step

    def step(actions):
        out = orig(actions)
        seen.append({a: dict(i) for a, i in out[4].items()})
        out[4]["__ref__"] = out[4]
        return out

    env.step = step
    venv = FieldVisionVecEnv(lambda: env, 1)
    venv.reset()
    for _ in range(10):
        venv.step(np.zeros(4, dtype=int))
    assert all("kpi" not in i and "team_reward" not in i for d in seen for i in d.values())


@pytest.mark.parametrize("kw,match", [
    ({"reward_mode": "shared"}, "reward_mode='shared' is not allowed; allowed values: team, own"),
    ({"backend": "ray"}, "backend='ray' is not allowed"),
    ({"n_envs": 0}, "n_envs=0"),
    ({"seed": -1}, "seed=-1"),
])
def test_invalid_options_name_option_value_and_allowed(kw, match):
    with pytest.raises(ValueError, match=match):
        make_vec_env(**kw)


def test_env_error_closes_the_copies_made():
    made = []

    def fn():
        if len(made) == 2:
            raise RuntimeError("boom")
        e = MockFieldVision()
        e.closed = False
        e.close = lambda e=e: setattr(e, "closed", True)
        made.append(e)
        return e

    with pytest.raises(RuntimeError, match="boom"):
        make_vec_env(n_envs=3, env_fn=fn)
    assert all(e.closed for e in made)
