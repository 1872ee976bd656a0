"""Heuristic baselines (docs/simulator.md#calibration): calibration against the released simulator, and their semantics."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from fv_sb3.env import parallel_env
from fv_sb3.env.presets import REFERENCE_PRESETS
from fv_sb3.evaluation.heuristics import HEURISTICS, MMDEPolicy, make_policy
from fv_sb3.evaluation.protocol import evaluate

EPISODES, SEED = 30, 42  # the reference protocol


@functools.cache
def reference(name: str) -> dict:
    """The reference-protocol KPIs of a heuristic on network_aware (computed once per test run)."""
    return evaluate(name, scenario="network_aware", episodes=EPISODES, seed=SEED)


def test_heuristic_names_in_table_order():
    assert HEURISTICS == (
        "random", "onboard", "edge", "cloud", "round_robin", "latency_greedy", "mmde", "mmde_bw", "mmde_urgent",
    )


def test_unknown_heuristic_names_the_allowed_ones():
    with pytest.raises(ValueError, match="onboard"):
        make_policy("greedy")


def test_onboard_only_matches_release_exactly():
    r = reference("onboard")
    assert round(r["episode_reward_mean"], 2) == -6693.21
    assert r["episode_reward_std"] == pytest.approx(0.0, abs=1e-9)
    assert round(r["completion_rate"], 2) == 83.33
    assert r["completion_rate_std"] == pytest.approx(0.0, abs=1e-9)
    assert r["battery_usage"] == pytest.approx(92.0, abs=0.005)
    assert r["episode_length_mean"] == 300
    assert r["mean_latency"] == pytest.approx(1.20, abs=0.005)
    assert r["actions"] == {"local": 100.0, "edge": 0.0, "cloud": 0.0}


# Released values on network_aware with the standard errors of a 30-episode mean given in
# docs/simulator.md#calibration; bound = 3 SE. Where none is given, the bound is 3 SE estimated from
# our own episodes (None below).
STOCHASTIC_ROWS = [
    ("edge", "completion_rate", 21.7, 2.4),
    ("edge", "episode_reward_mean", -235.4, 18.0),
    ("edge", "episode_length_mean", 49.4, None),
    ("edge", "mean_latency", 19.9, None),
    ("cloud", "completion_rate", 21.7, 2.4),
    ("cloud", "episode_reward_mean", -381.4, 18.0),
    ("cloud", "episode_length_mean", 49.4, None),
    ("random", "completion_rate", 50.3, 1.9),
    ("random", "episode_reward_mean", -184.5, 16.0),
    ("random", "battery_usage", 45.3, 1.4),
    ("random", "episode_length_mean", 47.3, None),
    ("random", "mean_latency", 5.7, None),
    ("mmde", "completion_rate", 59.0, 1.4),
]


@pytest.mark.parametrize("policy,key,released,se", STOCHASTIC_ROWS, ids=[f"{p}-{k}" for p, k, *_ in STOCHASTIC_ROWS])
def test_stochastic_rows_match_release_within_sampling_error(policy, key, released, se):
    r = reference(policy)
    if se is None:
        std_key = "episode_length_std" if key == "episode_length_mean" else f"{key}_std"
        se = r[std_key] / math.sqrt(EPISODES)
    assert abs(r[key] - released) <= 3 * se + 1e-9, f"{policy} {key}: {r[key]:.2f} vs released {released} (3 SE = {3 * se:.2f})"


@pytest.mark.parametrize("policy", ["edge", "cloud"])
def test_offload_only_uses_no_battery(policy):
    assert reference(policy)["battery_usage"] == pytest.approx(0.0, abs=1e-9)


def test_edge_and_cloud_only_process_the_same_chunks():
    """The ground-to-cloud link (>= 100 Mbit/s) never binds, so on the same seed edge-only and
    cloud-only move the same chunks in the same steps; only the cloud's cost differs."""
    edge, cloud = reference("edge")["per_episode"], reference("cloud")["per_episode"]
    for e, c in zip(edge, cloud, strict=False):
        assert (e["completion_rate"], e["episode_length"]) == (c["completion_rate"], c["episode_length"])


def test_balanced_mmde_splits_local_and_edge_like_release():
    shares = reference("mmde")["actions"]
    assert shares["local"] == pytest.approx(51, abs=4)
    assert shares["edge"] == pytest.approx(49, abs=4)
    assert shares["cloud"] < 1.0


def test_round_robin_cycles_with_staggered_starts():
    """Drone k takes action (k % 3 + n) % 3 at its n-th step, so the pooled counts follow from lengths."""
    r = evaluate("round_robin", scenario="network_aware", episodes=3, seed=SEED)
    for episode in r["per_episode"]:
        length = episode["episode_length"]
        expected = [0, 0, 0]
        for start in (0, 1, 2, 0):
            for n in range(length):
                expected[(start + n) % 3] += 1
        counts = episode["action_counts"]
        assert [counts["local"], counts["edge"], counts["cloud"]] == expected


@pytest.mark.parametrize("scenario", REFERENCE_PRESETS)
def test_latency_greedy_stays_local_in_reference_presets(scenario):
    r = evaluate("latency_greedy", scenario=scenario, episodes=1, seed=SEED)
    assert r["decision_actions"]["local"] >= 99.0


def test_latency_greedy_estimates_follow_the_documented_formula():
    policy = make_policy("latency_greedy")
    policy.reset(parallel_env(scenario="network_aware"))
    f = np.zeros(16, dtype=np.float32)
    f[8], f[10], f[11], f[12] = 0.25, 8.0 / 15, 50.0 / 200, 1.0  # LPD, 8 Mbit/s, 50 ms, connected
    local, edge, cloud = policy.estimates(tuple(f.astype(np.float64)))
    assert local == pytest.approx(14 / 5)
    assert edge == pytest.approx(14 / 1.0 + 0.05 + 14 / 40, rel=1e-6)
    assert cloud == pytest.approx(14 / 1.0 + 0.05 + 0.09 + 14 / 100, rel=1e-6)
    f[12] = 0.0
    assert policy.estimates(tuple(f.astype(np.float64)))[1:] == (math.inf, math.inf)


def test_mmde_stability_uses_population_std_of_last_ten():
    policy = MMDEPolicy()
    readings = [0.1, 0.5, 0.3, 0.2, 0.9, 0.4, 0.6, 0.7, 0.1, 0.2, 0.8, 0.3]
    got = [policy.stability("MPD_0", x) for x in readings]
    assert got[:2] == [0.5, 0.5]
    for i in range(2, len(readings)):
        window = readings[max(0, i - 9): i + 1]
        assert got[i] == pytest.approx(1 - min(1.0, 5 * float(np.std(window))))


def test_mmde_goes_local_when_disconnected():
    policy = MMDEPolicy()
    f = np.zeros(16)
    f[0], f[8], f[10], f[12] = 0.1, 0.25, 0.9, 0.0  # a slow drone with a queue, disconnected
    assert policy.act({"LPD_0": f}) == {"LPD_0": 0}
    f[12] = 1.0
    assert policy.act({"LPD_0": f}) == {"LPD_0": 1}


@pytest.mark.parametrize("name", HEURISTICS)
def test_heuristics_use_only_their_own_observation(name):
    """Replacing the other drones' observations with noise does not change a drone's actions."""
    env = parallel_env(scenario="network_aware")
    agents = env.possible_agents
    rng = np.random.default_rng(0)
    for target in agents:
        plain, perturbed = make_policy(name, seed=1), make_policy(name, seed=1)
        obs, _ = env.reset(seed=7)
        plain.reset(env, seed=7)
        perturbed.reset(env, seed=7)
        for _ in range(40):
            noisy = {a: (o if a == target else rng.random(o.shape).astype(o.dtype)) for a, o in obs.items()}
            actions = plain.act(obs)
            assert perturbed.act(noisy)[target] == actions[target]
            obs, *_ = env.step(actions)
            if not env.agents:
                break


@pytest.mark.parametrize("name", HEURISTICS)
def test_heuristics_act_the_same_on_the_ctde_layout(name):
    """Heuristics read only the first 16 (local) entries, so the CTDE layout changes nothing."""
    ctde = make_policy(name)
    ctde.obs_layout = "ctde"
    local_run = evaluate(name, episodes=2, seed=SEED)["per_episode"]
    assert evaluate(ctde, episodes=2, seed=SEED)["per_episode"] == local_run
