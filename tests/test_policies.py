"""CTDE policies: which slice each network reads, per-group learning rates, value normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from mock_env import MockFieldVision

from fv_sb3.env.layout import obs_slices
from fv_sb3.marl.algorithms import CTDEPPO, CTDEMaskablePPO, CTDERecurrentPPO, current_learning_rates
from fv_sb3.marl.policies import CTDEActorCriticPolicy, CTDEMaskablePolicy, CTDERecurrentPolicy
from fv_sb3.marl.vec_env import make_vec_env

N = 4
ALGOS = {
    "ppo": (CTDEPPO, CTDEActorCriticPolicy),
    "masked": (CTDEMaskablePPO, CTDEMaskablePolicy),
    "lstm": (CTDERecurrentPPO, CTDERecurrentPolicy),
}


def make_model(mode="mappo", kind="ppo", normalize_value=False, seed=0, **kw):
    env = make_vec_env(n_envs=2, seed=seed, env_fn=lambda: MockFieldVision(n_drones=N))
    algo, pol = ALGOS[kind]
    return algo(pol, env, n_steps=16, batch_size=64, n_epochs=2, learning_rate=3e-4, seed=seed,
                policy_kwargs=dict(ctde_mode=mode, normalize_value=normalize_value, critic_lr_scale=5 / 3), **kw)


def _perturbed(part: str, n: int = 8) -> tuple[th.Tensor, th.Tensor]:
    rng = np.random.default_rng(0)
    x = th.as_tensor(rng.normal(size=(n, 17 * N + 23)), dtype=th.float32)
    y = x.clone()
    y[:, obs_slices(N)[part]] += th.as_tensor(rng.normal(size=(n, y[:, obs_slices(N)[part]].shape[1])), dtype=th.float32)
    return x, y


def _logits(policy, x):
    with th.no_grad():
        return policy.get_distribution(x).distribution.logits


def _values(policy, x):
    with th.no_grad():
        return policy.predict_values(x)


@pytest.mark.parametrize("mode,changes", [("mappo", False), ("ippo", False), ("cppo", True)])
def test_actor_reads_global_state_only_for_cppo(mode, changes):
    p = make_model(mode).policy
    x, y = _perturbed("global")
    assert (not th.allclose(_logits(p, x), _logits(p, y))) == changes
    x2, y2 = _perturbed("local")  # every actor reads the drone's own features (cppo: inside the global state)
    assert not th.allclose(_logits(p, x2), _logits(p, y2)) or mode == "cppo"


@pytest.mark.parametrize("mode,reads_global", [("mappo", True), ("ippo", False), ("cppo", True)])
def test_critic_reads_global_state_for_mappo_and_cppo(mode, reads_global):
    p = make_model(mode).policy
    x, y = _perturbed("global")
    assert (not th.allclose(_values(p, x), _values(p, y))) == reads_global


@pytest.mark.parametrize("mode", ["mappo", "ippo"])
def test_recurrent_actor_ignores_global_state(mode):
    p = make_model(mode, kind="lstm").policy
    x, y = _perturbed("global")
    shape = (1, x.shape[0], p.lstm_hidden_state_shape[2])
    states = (th.zeros(shape), th.zeros(shape))
    starts = th.ones(x.shape[0])
    with th.no_grad():
        a = p.get_distribution(x, states, starts)[0].distribution.logits
        b = p.get_distribution(y, states, starts)[0].distribution.logits
    assert th.allclose(a, b)


@pytest.mark.parametrize("kind", list(ALGOS))
def test_both_learning_rates_in_effect_after_train_and_reload(kind, tmp_path):
    model = make_model(kind=kind)
    model.learn(2 * 16 * 2 * N)
    assert current_learning_rates(model) == pytest.approx({"actor": 3e-4, "critic": 5e-4})
    model.save(tmp_path / "m.zip")
    algo, _ = ALGOS[kind]
    env = make_vec_env(n_envs=2, seed=0, env_fn=lambda: MockFieldVision(n_drones=N))
    loaded = algo.load(tmp_path / "m.zip", env=env)
    assert current_learning_rates(loaded) == pytest.approx({"actor": 3e-4, "critic": 5e-4})
    loaded.learn(16 * 2 * N, reset_num_timesteps=False)
    assert current_learning_rates(loaded) == pytest.approx({"actor": 3e-4, "critic": 5e-4})


def test_learning_rate_schedule_keeps_the_ratio():
    from stable_baselines3.common.utils import LinearSchedule

    env = make_vec_env(n_envs=2, seed=0, env_fn=lambda: MockFieldVision(n_drones=N))
    model = CTDEPPO(CTDEActorCriticPolicy, env, n_steps=16, batch_size=64, n_epochs=1,
                    learning_rate=LinearSchedule(3e-4, 1e-4, 1.0), policy_kwargs=dict(critic_lr_scale=5 / 3))
    model.learn(3 * 16 * 2 * N)
    lr = current_learning_rates(model)
    assert 0.99e-4 < lr["actor"] < 3e-4
    assert lr["critic"] / lr["actor"] == pytest.approx(5 / 3)


def test_critic_parameters_are_only_in_the_critic_group():
    p = make_model("mappo").policy
    groups = {g["name"]: {id(q) for q in g["params"]} for g in p.optimizer.param_groups}
    critic = {id(q) for q in [*p.mlp_extractor.value_net.parameters(), *p.value_net.parameters()]}
    assert groups["critic"] == critic
    assert groups["actor"].isdisjoint(critic)
    assert len(groups["actor"]) + len(groups["critic"]) == len(list(p.parameters()))


def test_value_normalisation_denormalises_rollout_values_and_is_saved(tmp_path):
    model = make_model(normalize_value=True)
    model.learn(3 * 16 * 2 * N)
    p = model.policy
    assert float(p.value_norm_count) > 0 and float(p.value_norm_var) != 1.0
    x = th.zeros(3, 17 * N + 23)
    with th.no_grad():
        raw = p.value_net(p.mlp_extractor.forward_critic(x))
        assert th.allclose(p.predict_values(x), raw * p.value_norm_var.sqrt() + p.value_norm_mean)
    model.save(tmp_path / "m.zip")
    loaded = CTDEPPO.load(tmp_path / "m.zip")
    assert float(loaded.policy.value_norm_mean) == pytest.approx(float(p.value_norm_mean))


def test_unknown_ctde_mode_names_the_allowed_values():
    with pytest.raises(ValueError, match="allowed values: mappo, ippo, cppo"):
        make_model("qmix")
