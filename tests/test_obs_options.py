"""The observation options: off by default (the 16 local features), each appending its features on the local layout,
refused on the CTDE layout, and never changing the dynamics."""

from __future__ import annotations

import numpy as np
import pytest
from tuning_fakes import load_script

from fv_sb3.env import parallel_env
from fv_sb3.env.layout import LOCAL_OBS_DIM
from fv_sb3.env.obs_options import OBS_OPTIONS, mean_chunk_mb
from fv_sb3.evaluation.protocol import evaluate

ALL = dict.fromkeys(OBS_OPTIONS, True)


def test_off_by_default_and_each_option_appends_its_features():
    assert parallel_env("network_aware").observation_space("MPD_0").shape == (LOCAL_OBS_DIM,)
    for opt, names in OBS_OPTIONS.items():
        env = parallel_env("network_aware", **{opt: True})
        obs, _ = env.reset(seed=0)
        assert env.observation_space("MPD_0").shape == obs["MPD_0"].shape == (LOCAL_OBS_DIM + len(names),)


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


def test_the_ctde_layout_refuses_them():
    with pytest.raises(ValueError, match="obs_steps_left: the observation options need obs_layout='local'"):
        parallel_env("network_aware", obs_layout="ctde", obs_steps_left=True)


def test_documented_commands_run_and_the_learners_refuse_the_options(capsys):
    """docs/simulator.md#observation-options: a policy of your own evaluated with an option on; train.py refuses them."""
    assert load_script("experiments/evaluate.py").main(["--policy", "user_policies:EdgeWhenConnected", "--episodes", "1",
                                                        "--set", "obs_head_chunk=true"]) == 0
    with pytest.raises(SystemExit) as exc:
        load_script("experiments/train.py").main(["--method", "ippo", "--env-steps", "512", "--set", "obs_steps_left=true",
                                                  "--run-dir", "unused"])
    assert exc.value.code == 2 and "obs_steps_left: the observation options need" in capsys.readouterr().err
