"""The simulator: PettingZoo conformance, determinism, invariants, repairs and bad input."""

from __future__ import annotations

import argparse
import copy
import math
import pickle

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from fv_sb3.deploy.model_policy import mask_from_local
from fv_sb3.env import (
    GLOBAL_EXTRA_DIM,
    LOCAL_OBS_DIM,
    NETWORK_PRESETS,
    ConfigError,
    EnvConfig,
    add_env_args,
    env_overrides_from_args,
    list_presets,
    load_yaml,
    make_config,
    parallel_env,
)

PRESETS = list_presets()


def rollout(env, policy, seed):
    """Play one episode; return the list of (obs, rewards, terms, truncs, infos) and the final infos."""
    obs, infos = env.reset(seed=seed)
    steps = [(obs, None, None, None, infos)]
    while env.agents:
        actions = {a: policy(a, obs[a]) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(actions)
        steps.append((obs, rew, term, trunc, infos))
    return steps


def random_policy(seed):
    rng = np.random.default_rng(seed)
    return lambda agent, obs: int(rng.integers(3))


def episode_of(steps):
    infos = steps[-1][4]
    return next(iter(infos.values()))["episode"]


@pytest.mark.parametrize("layout", ["local", "ctde"])
@pytest.mark.parametrize("scenario", PRESETS)
def test_pettingzoo_parallel_api_and_seed(scenario, layout):
    parallel_api_test(parallel_env(scenario, obs_layout=layout), num_cycles=200)
    parallel_seed_test(lambda: parallel_env(scenario, obs_layout=layout))


def test_metadata_and_spaces_are_fixed():
    env = parallel_env("network_aware")
    assert env.metadata["name"] == "fieldvision_v0"
    assert env.possible_agents == ["MPD_0", "MPD_1", "LPD_0", "LPD_1"]
    a = env.possible_agents[0]
    assert env.observation_space(a) is env.observation_space(a)
    assert env.action_space(a) is env.action_space(a)
    assert env.observation_space(a).shape == (LOCAL_OBS_DIM,)
    env.reset(seed=0)
    assert env.state().shape == (LOCAL_OBS_DIM * 4 + GLOBAL_EXTRA_DIM,) == (71,)


@pytest.mark.parametrize("scenario", ["network_aware", "paper_network_aware"])
def test_same_seed_same_episode_bit_for_bit(scenario):
    a = rollout(parallel_env(scenario), random_policy(1), seed=7)
    b = rollout(parallel_env(scenario), random_policy(1), seed=7)
    assert len(a) == len(b)
    for (oa, ra, *_), (ob, rb, *_) in zip(a, b):
        for agent in oa:
            assert np.array_equal(oa[agent], ob[agent])
        assert ra == rb
    c = rollout(parallel_env(scenario), random_policy(1), seed=8)
    assert episode_of(a) != episode_of(c)


def test_pickled_copies_do_not_share_a_stream():
    """SuperSuit copies envs with cloudpickle: unseeded copies must not replay the same episode."""
    env = parallel_env("network_aware")
    env.reset(seed=3)
    c1, c2 = pickle.loads(pickle.dumps(env)), pickle.loads(pickle.dumps(env))
    o1, _ = c1.reset()
    o2, _ = c2.reset()
    s1 = rollout(c1, lambda a, o: 1, seed=None)
    s2 = rollout(c2, lambda a, o: 1, seed=None)
    assert [st[0]["MPD_0"].tolist() for st in s1[:20]] != [st[0]["MPD_0"].tolist() for st in s2[:20]]


@pytest.mark.parametrize("scenario", PRESETS)
def test_invariants_over_random_episodes(scenario):
    env = parallel_env(scenario, obs_layout="ctde")
    n, cfg = env.n_drones, env.config
    space = env.observation_space(env.possible_agents[0])
    for ep in range(8):
        steps = rollout(env, random_policy(ep), seed=100 + ep)
        for obs, rew, _term, _trunc, infos in steps:
            for i, agent in enumerate(env.possible_agents):
                o = obs[agent]
                assert space.contains(o), (agent, o)
                assert np.isfinite(o).all()
                local, onehot, glob = o[:LOCAL_OBS_DIM], o[LOCAL_OBS_DIM : LOCAL_OBS_DIM + n], o[LOCAL_OBS_DIM + n :]
                assert onehot.tolist() == [1.0 if j == i else 0.0 for j in range(n)]
                assert np.array_equal(glob[i * LOCAL_OBS_DIM : (i + 1) * LOCAL_OBS_DIM], local)
                assert 0.0 <= local[4] <= 1.0  # battery
                assert local[5] >= 0.0  # load
                mask = infos[agent]["action_mask"]
                assert mask.dtype == np.int8 and mask.shape == (3,) and mask.sum() >= 1
            if rew is not None:
                assert all(math.isfinite(r) for r in rew.values())
                assert sum(rew.values()) == pytest.approx(sum(infos[a]["reward"] for a in infos))
        ep_kpi = episode_of(steps)
        assert ep_kpi["chunks_total"] == ep_kpi["chunks_processed"] + ep_kpi["chunks_lost"] + ep_kpi["chunks_unfinished"]
        assert min(ep_kpi["chunks_processed"], ep_kpi["chunks_lost"], ep_kpi["chunks_unfinished"]) >= 0
        assert ep_kpi["episode_length"] == len(steps) - 1 <= cfg.max_steps
        assert 0.0 <= ep_kpi["battery_usage"] <= 100.0
        assert ep_kpi["episode_reward"] == pytest.approx(sum(sum(s[1].values()) for s in steps[1:]))
        assert sum(ep_kpi["action_counts"].values()) == n * ep_kpi["episode_length"]
        assert ep_kpi["on_time_rate"] <= ep_kpi["completion_rate"] + 1e-9
        done = sum(s[4][a]["completed"] for s in steps[1:] for a in s[4])
        assert done == ep_kpi["chunks_processed"]
        assert sum(s[4][a]["failed_transfers"] for s in steps[1:] for a in s[4]) == ep_kpi["chunks_lost"]
        assert not env.agents


def test_node_state_never_negative():
    env = parallel_env("paper_network_aware")
    for ep in range(5):
        env.reset(seed=ep)
        pol = random_policy(ep)
        while env.agents:
            env.step({a: pol(a, None) for a in env.agents})
            for node in [*env._drones, env._edge, env._cloud]:
                assert node.load >= 0.0 and 0 <= node.busy <= node.slots


def test_team_reward_splits_mission_terms_over_drones():
    """Onboard-only: the -30 mission misses and +40 bonuses are split over the 4 drones."""
    steps = rollout(parallel_env("network_aware"), lambda a, o: 0, seed=0)
    # at step 30 every mission misses its deadline (the last chunk arrives at step 31)
    rew_30 = steps[30][1]
    rew_29 = steps[29][1]
    delta = {a: rew_30[a] - rew_29[a] for a in rew_30}
    assert all(d == pytest.approx(-30.0, abs=1.5) for d in delta.values())


@pytest.mark.parametrize("n_drones", [1, 3, 8])
def test_fleet_size_follows_n(n_drones):
    env = parallel_env("network_aware", n_drones=n_drones, obs_layout="ctde")
    obs, _ = env.reset(seed=0)
    assert len(env.possible_agents) == n_drones
    assert env.state().shape == (16 * n_drones + 7,)
    assert obs[env.possible_agents[0]].shape == (16 + n_drones + 16 * n_drones + 7,)
    ep = episode_of(rollout(env, random_policy(0), seed=0))
    assert ep["chunks_total"] == 12 * n_drones


def test_drone_classes_option():
    env = parallel_env("network_aware", drone_classes=["LPD", "MPD", "LPD"])
    assert env.possible_agents == ["LPD_0", "MPD_0", "LPD_1"]
    obs, _ = env.reset(seed=0)
    assert obs["MPD_0"][8] == pytest.approx(1.0) and obs["LPD_0"][8] == pytest.approx(0.25)


def kpis(scenario="network_aware", policy=lambda a, o: 1, seeds=range(12), **options):
    eps = [episode_of(rollout(parallel_env(scenario, **options), policy, seed=s)) for s in seeds]
    return {k: float(np.mean([e[k] for e in eps])) for k in eps[0] if isinstance(eps[0][k], (int, float))}


def onboard(a, o):
    return 0


def edge(a, o):
    return 1


def mpd_local_lpd_edge(a, o):
    return 0 if a.startswith("MPD") else 1


@pytest.mark.parametrize(
    "option, policy, metric, direction",
    [
        ({"deadline_mode": "wallclock"}, edge, "on_time_rate", -1),  # uploads take ~22 s > 20 s deadline
        ({"completion_mode": "compute"}, onboard, "mean_latency", +1),  # latency now includes compute
        ({"edge_busy_prob": 0.3}, edge, "episode_reward", -1),  # refused offloads cost -1 each
        ({"link_overheads": True}, edge, "mean_latency", +1),  # RTT and loss slow uploads
        ({"transmit_energy_per_mb": 0.002}, edge, "battery_usage", +1),  # offloading drains batteries
        ({"mission_deadline_mode": "feasible"}, mpd_local_lpd_edge, "episode_reward", +1),  # no -120 for nothing
    ],
)
def test_each_repair_moves_its_metric(option, policy, metric, direction):
    ref = kpis(policy=policy)
    rep = kpis(policy=policy, **option)
    assert (rep[metric] - ref[metric]) * direction > 0, (option, metric, ref[metric], rep[metric])


def test_paper_task_model_varies_sizes_priorities_and_rates():
    env = parallel_env("network_aware", task_model="paper")
    sizes, prios = set(), set()
    totals = set()
    for s in range(6):
        env.reset(seed=s)
        for d in range(env.n_drones):
            for ch in list(env._queues[d]) + list(env._pending[d]):
                sizes.add(round(ch.size, 3))
                prios.add(ch.priority)
        totals.add(env._n_total)
    assert min(sizes) >= 15.0 and max(sizes) <= 25.0 and len(sizes) > 20
    assert prios == {1.0, 0.7, 0.4}
    assert len(totals) > 1


def test_paper_preset_switches_every_repair_on():
    cfg = make_config("paper_network_aware")
    ref = make_config("network_aware")
    assert cfg.deadline_mode == "wallclock" and cfg.completion_mode == "compute"
    assert cfg.edge_busy_prob == 0.3 and cfg.task_model == "paper" and cfg.link_overheads
    assert cfg.transmit_energy_per_mb > 0 and cfg.mission_deadline_mode == "feasible"
    assert cfg.baseline_mbps == ref.baseline_mbps and cfg.wavelength_steps == ref.wavelength_steps


def test_wallclock_deadlines_make_late_chunks_under_compute_completion():
    """In the repaired model, a slow upload finishes after its deadline and counts as a violation."""
    out = kpis("paper_network_aware", policy=edge, seeds=range(6))
    assert out["on_time_rate"] < out["completion_rate"]


def test_keyword_overrides_and_presets():
    env = parallel_env("network_aware", n_drones=8, edge_busy_prob=0.3)
    assert env.config.n_drones == 8 and env.config.edge_busy_prob == 0.3
    assert len(PRESETS) == 14 and PRESETS[10] == "paper_network_aware"
    assert PRESETS[11:] == ["network_markov", "network_trace", "network_pathloss"] == list(NETWORK_PRESETS)
    easy = make_config("easy")
    assert not easy.streaming and easy.max_steps == 150


def test_yaml_and_cli_options(tmp_path):
    f = tmp_path / "env.yml"
    f.write_text("network:\n  baseline_mbps: 6.5\nrepairs:\n  edge_busy_prob: 0.2\nn_drones: 6\n")
    assert load_yaml(f) == {"baseline_mbps": 6.5, "edge_busy_prob": 0.2, "n_drones": 6}
    p = argparse.ArgumentParser()
    add_env_args(p)
    args = p.parse_args(["--env-config", str(f), "--set", "n_drones=3", "--env.link_overheads", "true"])
    over = env_overrides_from_args(args)
    cfg = make_config("network_aware", **over)
    assert (cfg.baseline_mbps, cfg.edge_busy_prob, cfg.n_drones, cfg.link_overheads) == (6.5, 0.2, 3, True)
    round_trip = EnvConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in cfg.to_dict().items()})
    assert round_trip == cfg


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"scenario": "network_awre"}, ["unknown scenario", "network_awre", "network_aware"]),
        ({"edge_busy_probability": 0.3}, ["unknown option", "edge_busy_probability", "edge_busy_prob"]),
        ({"mpd_speed_mb": 0}, ["mpd_speed_mb=0", "> 0"]),
        ({"lpd_speed_mb": -5.0}, ["lpd_speed_mb=-5.0", "> 0"]),
        ({"wavelength_steps": 0}, ["wavelength_steps=0", "> 0"]),
        ({"n_drones": 0}, ["n_drones=0", "> 0"]),
        ({"edge_busy_prob": 1.5}, ["edge_busy_prob=1.5", "[0, 1]"]),
        ({"loss_max": -0.1}, ["loss_max=-0.1", "[0, 1]"]),
        ({"deadline_mode": "soon"}, ["deadline_mode='soon'", "queue", "wallclock"]),
        ({"w_latency": 0.7}, ["w_latency + w_energy", "exactly 1"]),
        ({"drone_classes": ["MPD", "XPD"]}, ["drone_classes", "MPD", "LPD"]),
        ({"n_drones": "many"}, ["n_drones='many'", "int"]),
        ({"noise_std_mbps": float("nan")}, ["noise_std_mbps=nan", "finite"]),
        ({"reward_local": [1, 2]}, ["reward_local=[1, 2]", "a finite number"]),
        ({"streaming": "maybe"}, ["streaming='maybe'", "true or false"]),
        ({"priority_values": [1.0, 0.0, 0.4]}, ["priority_values=[1.0, 0.0, 0.4]", "three positive numbers"]),
    ],
)
def test_bad_options_are_rejected_with_their_name(kwargs, words):
    kwargs = dict(kwargs)
    scenario = kwargs.pop("scenario", "network_aware")
    with pytest.raises(ConfigError) as e:
        parallel_env(scenario, **kwargs)
    for w in words:
        assert w in str(e.value), str(e.value)


@pytest.mark.parametrize("scenario", ["network_aware", "paper_network_aware"])
@pytest.mark.parametrize("layout", ["local", "ctde"])
def test_step_lists_is_step_without_the_dicts(scenario, layout):
    """The list API that fv_sb3.marl.vec_env uses plays the same episodes: observations, rewards, flags, infos."""
    a, b = (parallel_env(scenario, obs_layout=layout) for _ in range(2))
    for seed in (0, 1):
        obs, _ = a.reset(seed=seed)
        b.reset(seed=seed)
        rng = np.random.default_rng(seed)
        while a.agents:
            acts = [int(x) for x in rng.integers(3, size=len(a.agents))]
            agents = list(a.agents)
            obs, rew, term, trunc, infos = a.step(dict(zip(agents, acts)))
            rows, rew_l, terminated, truncated, infos_l = b.step_lists(acts)
            assert np.array_equal(np.stack([obs[x] for x in agents]), rows)
            assert [rew[x] for x in agents] == rew_l and [infos[x] for x in agents] == infos_l
            assert set(term.values()) == {terminated} and set(trunc.values()) == {truncated}
        assert not b.agents and "episode" in infos_l[0]


@pytest.mark.parametrize("bad", [3, -1, 1.5, "edge", None])
def test_bad_action_is_rejected(bad):
    env = parallel_env("network_aware")
    env.reset(seed=0)
    actions = {a: 0 for a in env.agents}
    actions["LPD_1"] = bad
    with pytest.raises(ValueError, match=r"invalid action .* for agent 'LPD_1': allowed 0 \(local\), 1 \(edge\), 2 \(cloud\)"):
        env.step(actions)


@pytest.mark.parametrize("bad, match", [([0, 0, 3, 0], r"invalid action 3 for agent 'LPD_0'"),
                                        ([0, 0, 0], r"one action per drone \(4\), got 3")])
def test_step_lists_rejects_bad_actions_as_step_does(bad, match):
    env = parallel_env("network_aware")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step_lists(bad)


def test_numpy_actions_are_accepted_and_missing_action_is_named():
    env = parallel_env("network_aware")
    env.reset(seed=0)
    env.step({a: np.int64(1) for a in env.agents})
    env.step({a: np.array(2) for a in env.agents})
    with pytest.raises(ValueError, match="missing action for agent 'MPD_1'"):
        env.step({"MPD_0": 0})


@pytest.mark.parametrize("layout", ["local", "ctde"])
def test_writing_into_an_observation_changes_nothing_else(layout):
    """Observations belong to the caller: writing into one changes no other drone's, nor state(), nor the episode."""
    ref, env = parallel_env("network_aware", obs_layout=layout), parallel_env("network_aware", obs_layout=layout)
    obs_ref, _ = ref.reset(seed=3)
    obs, _ = env.reset(seed=3)
    while env.agents:
        state = env.state()
        obs["MPD_0"][:] = -1.0
        assert np.array_equal(env.state(), state) and np.array_equal(env.state(), ref.state())
        for a in env.agents[1:]:
            assert np.array_equal(obs[a], obs_ref[a])
        actions = {a: 1 for a in env.agents}
        obs_ref, r_ref, *_ = ref.step(actions)
        obs, r, *_ = env.step(actions)
        assert r == r_ref and all(np.array_equal(obs[a], obs_ref[a]) for a in obs)


def test_bad_layout_and_render_mode():
    with pytest.raises(ValueError, match="obs_layout='global'"):
        parallel_env(obs_layout="global")
    with pytest.raises(ValueError, match="render_mode='human'"):
        parallel_env(render_mode="human")
    env = parallel_env(render_mode="ansi")
    env.reset(seed=0)
    assert "MPD_0" in env.render()


def _keeps_queued(env, actions, i):
    """Whether drone ``i``'s head chunk is still at the head of its queue after ``actions`` (on a copy of
    ``env``), and whether the link it met is the one its observation showed (the mask's information)."""
    trial = copy.deepcopy(env)
    head, seen_up = trial._queues[i][0], bool(trial._conn[i])
    trial.step(actions)
    return bool(trial._queues[i]) and trial._queues[i][0] is head, bool(trial._conn[i]) == seen_up


@pytest.mark.parametrize("scenario", ["network_aware", "paper_network_aware", "stress"])
def test_action_mask_dispatches_or_waits(scenario):
    """The mask never removes an action that dispatches the head chunk, and never the only way to keep it queued."""
    env = parallel_env(scenario)
    rng = np.random.default_rng(0)
    seen: set[tuple[int, ...]] = set()
    obs, infos = env.reset(seed=3)
    while env.agents:
        actions = {a: int(rng.integers(3)) for a in env.agents}
        if rng.random() < 0.3:  # sample the states where the choice matters
            for i, agent in enumerate(env.agents):
                if not env._queues[i]:
                    continue
                mask = infos[agent]["action_mask"]
                seen.add(tuple(mask))
                trials = [_keeps_queued(env, {**actions, agent: a}, i) for a in range(3)]
                if not all(same_link for _, same_link in trials):
                    continue  # the link was drawn anew: the mask could not know
                waits = [w for w, _ in trials]
                assert all(mask[a] for a in range(3) if not waits[a]), (mask, waits)
                if any(waits):
                    assert any(waits[a] for a in range(3) if mask[a]), (mask, waits)
        obs, _rew, _term, _trunc, infos = env.step(actions)
    assert (1, 1, 1) in seen and len(seen) >= 2, seen


@pytest.mark.parametrize("scenario", ["network_aware", "paper_network_aware", "stress"])
def test_drone_side_mask_equals_the_env_mask(scenario):
    """What a deployed drone rebuilds from its 16 features is the env's own mask, at every step."""
    env = parallel_env(scenario)
    for ep in range(1):
        for obs, _rew, _term, _trunc, infos in rollout(env, random_policy(ep), seed=ep):
            for agent, o in obs.items():
                rebuilt = mask_from_local(o, battery_min=env.config.battery_min)
                assert rebuilt.tolist() == infos[agent]["action_mask"].astype(bool).tolist(), (agent, o)
