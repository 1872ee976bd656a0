"""fv_sb3.tuning's search space: the reward and PPO samplers, and the paper's defaults as a point of it."""

from __future__ import annotations

import optuna
import pytest

from fv_sb3 import tuning
from fv_sb3.env import make_config
from fv_sb3.marl.hyperparams import load_hyperparams

optuna.logging.set_verbosity(optuna.logging.WARNING)


def test_reward_sampler_stays_in_range_and_weights_sum_to_one():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(40):
        trial = study.ask()
        reward = tuning.sample_reward_params(trial)
        for name, (low, high, _) in tuning.REWARD_SPACE.items():
            assert low <= reward[name] <= high, name
        assert reward["w_latency"] + reward["w_energy"] == pytest.approx(1.0)
        assert trial.user_attrs["w_energy"] == pytest.approx(reward["w_energy"])
        make_config("network_aware", **reward)  # every sample is a valid env config
        study.tell(trial, 0.0)


@pytest.mark.parametrize("n_envs,n_agents", [(8, 4), (1, 1)])
def test_ppo_sampler_keeps_the_batch_within_one_rollout(n_envs, n_agents):
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    for _ in range(40):
        trial = study.ask()
        hp = tuning.sample_ppo_params(trial, n_envs=n_envs, n_agents=n_agents)
        assert hp["batch_size"] <= n_envs * hp["n_steps"] * n_agents
        assert trial.user_attrs["batch_size"] == hp["batch_size"]
        assert hp["actor_net"] == [trial.params["actor_width"]] * 2 == trial.user_attrs["actor_net"]
        assert 1e-5 <= hp["actor_lr"] <= 3e-3 and 1e-5 <= hp["critic_lr"] <= 3e-3
        load_hyperparams("mappo", overrides=hp)  # valid Hyperparams
        study.tell(trial, 0.0)


def test_the_paper_defaults_are_a_point_of_the_search_space():
    trial = optuna.trial.FixedTrial(tuning.DEFAULT_PARAMS)
    reward = tuning.sample_reward_params(trial)
    hp = tuning.sample_ppo_params(trial)
    assert make_config("network_aware", **reward) == make_config("network_aware")
    assert load_hyperparams("mappo", overrides=hp) == load_hyperparams("mappo")


@pytest.mark.parametrize("tune_reward,tune_ppo", [(True, True), (True, False), (False, True)])
def test_the_defaults_trial_holds_exactly_the_sampled_part(tune_reward, tune_ppo):
    params = tuning.default_trial_params(tune_reward, tune_ppo)
    assert set(params) == {k for k in tuning.DEFAULT_PARAMS if (k in tuning.REWARD_SPACE and tune_reward)
                           or (k not in tuning.REWARD_SPACE and tune_ppo)}
    assert all(params[k] == tuning.DEFAULT_PARAMS[k] for k in params)
