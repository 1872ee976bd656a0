"""The simulator's API edges: bad seeds, actions, agent names and lifecycle calls, env config files
that cannot be used, and the one observation layout every module reads."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import fv_sb3.env as env_pkg
import fv_sb3.env.fieldvision as fieldvision
import fv_sb3.evaluation.heuristics as baselines
from fv_sb3.env import ConfigError, UnknownAgentError, load_yaml, parallel_env
from fv_sb3.env import layout as L

ROOT = Path(__file__).resolve().parents[1]
AGENTS = ["MPD_0", "MPD_1", "LPD_0", "LPD_1"]


@pytest.fixture
def env():
    e = parallel_env("network_aware")
    e.reset(seed=0)
    return e


def episode(env, seed, steps=40):
    """Observations and rewards of the first ``steps`` steps of the edge-only policy on ``seed``."""
    obs, _ = env.reset(seed=seed)
    out = [np.stack([obs[a] for a in env.possible_agents])]
    for _ in range(steps):
        if not env.agents:
            break
        obs, rew, *_ = env.step(dict.fromkeys(env.agents, 1))
        out.append((np.stack([obs[a] for a in obs]), list(rew.values())))
    return out


def same(a, b) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x, y) if isinstance(x, np.ndarray) else (np.array_equal(x[0], y[0]) and x[1] == y[1])
        for x, y in zip(a, b)
    )


# ---- seeds --------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True, [3], np.float64(2.0), np.int64(-2)])
def test_reset_rejects_a_bad_seed_naming_it(seed):
    env = parallel_env("network_aware")
    with pytest.raises(ValueError) as e:
        env.reset(seed=seed)
    msg = str(e.value)
    assert f"seed={seed!r}" in msg and "integer >= 0" in msg and "None" in msg, msg


@pytest.mark.parametrize("seed", [np.int64(7), np.uint32(7), np.int8(7)])
def test_reset_takes_numpy_integer_seeds_as_the_same_int(seed):
    assert same(episode(parallel_env("network_aware"), seed), episode(parallel_env("network_aware"), 7))


def test_reset_takes_large_training_seeds():
    env = parallel_env("network_aware")
    env.reset(seed=L.train_episode_seed(3, 7, 999))
    assert env.agents == AGENTS


# ---- actions ------------------------------------------------------------------------------------


@pytest.mark.parametrize("actions", [[0, 1, 2, 0], (0, 0, 0, 0), np.zeros(4, dtype=np.int64), "0000", 1])
def test_step_rejects_actions_that_are_not_a_dict(env, actions):
    with pytest.raises(TypeError) as e:
        env.step(actions)
    msg = str(e.value)
    assert "actions must be a dict {agent: action}" in msg and all(a in msg for a in AGENTS), msg
    assert type(actions).__name__ in msg


@pytest.mark.parametrize(
    "extra, missing",
    [({"MPD_9": 0}, []), ({"drone_0": 1, "drone_1": 2}, []), ({"mpd_0": 0}, ["MPD_0"])],
)
def test_step_rejects_unknown_agents_naming_them_and_the_live_agents(env, extra, missing):
    actions = {a: 0 for a in env.agents if a not in missing}
    actions.update(extra)
    with pytest.raises(ValueError) as e:
        env.step(actions)
    msg = str(e.value)
    assert "unknown agents" in msg and all(repr(k) in msg for k in extra) and all(a in msg for a in AGENTS), msg
    if missing:
        assert f"none for {missing}" in msg, msg


def test_a_rejected_step_changes_nothing(env):
    """A call rejected for its arguments plays no step: the episode goes on as if it never came."""
    ref = parallel_env("network_aware")
    ref.reset(seed=0)
    for bad in ([0, 0, 0, 0], {**dict.fromkeys(AGENTS, 0), "x": 0}, {"MPD_0": 0}):
        with pytest.raises((TypeError, ValueError)):
            env.step(bad)
    assert env.t == 0
    for _ in range(5):
        o1, r1, *_ = env.step(dict.fromkeys(AGENTS, 1))
        o2, r2, *_ = ref.step(dict.fromkeys(AGENTS, 1))
        assert r1 == r2 and all(np.array_equal(o1[a], o2[a]) for a in AGENTS)


# ---- spaces -------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["observation_space", "action_space"])
@pytest.mark.parametrize("agent", ["nope", "mpd_0", 0, None])
@pytest.mark.parametrize("caught", [KeyError, ValueError])
def test_space_of_an_unknown_agent_names_it_and_the_possible_agents(method, agent, caught):
    env = parallel_env("network_aware")
    with pytest.raises(caught) as e:
        getattr(env, method)(agent)
    assert isinstance(e.value, UnknownAgentError)
    msg = str(e.value)
    assert msg.startswith(f"{method}(agent={agent!r}): no such agent") and all(a in msg for a in AGENTS), msg


# ---- lifecycle ----------------------------------------------------------------------------------


def _closed():
    e = parallel_env("network_aware")
    e.reset(seed=0)
    e.step(dict.fromkeys(AGENTS, 0))
    e.close()
    return e


def _closed_before_reset():
    e = parallel_env("network_aware")
    e.close()
    return e


def _ended():
    e = parallel_env("easy")
    e.reset(seed=0)
    while e.agents:
        e.step(dict.fromkeys(e.agents, 0))
    return e


LIFECYCLE = {
    "before_reset": (lambda: parallel_env("network_aware"), "before reset(): call reset(seed=...) first"),
    "after_close": (_closed, "on a closed env: call reset(seed=...) to reopen it"),
    "closed_before_reset": (_closed_before_reset, "on a closed env"),
    "after_the_end": (_ended, "after the episode ended (every agent terminated or truncated at t="),
}
CALLS = {
    "step": lambda e: e.step(dict.fromkeys(AGENTS, 0)),
    "step_lists": lambda e: e.step_lists([0, 0, 0, 0]),
}


@pytest.mark.parametrize("call", CALLS)
@pytest.mark.parametrize("when", LIFECYCLE)
def test_step_outside_an_episode_says_why(when, call):
    make, words = LIFECYCLE[when]
    with pytest.raises(RuntimeError) as e:
        CALLS[call](make())
    assert str(e.value).startswith(f"{call}() called ") and words in str(e.value), str(e.value)


@pytest.mark.parametrize("when", ["before_reset", "after_close"])
def test_state_outside_an_episode_says_why(when):
    make, words = LIFECYCLE[when]
    with pytest.raises(RuntimeError, match=r"state\(\) called ") as e:
        make().state()
    assert words in str(e.value)


def test_render_after_close_says_the_env_is_closed():
    env = parallel_env("network_aware", render_mode="ansi")
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match=r"render\(\) called on a closed env"):
        env.render()


def test_close_ends_the_episode_and_reset_reopens_the_env():
    env = _closed()
    assert env.agents == []
    env.close()  # idempotent
    assert same(episode(env, 3), episode(parallel_env("network_aware"), 3))
    assert env.agents and env.state().shape == (L.state_dim(4),)


# ---- env config files ---------------------------------------------------------------------------

BAD_YAML = [
    ("malformed", b"n_drones: 4\nnetwork:\n  baseline_mbps: [6.5\n", ["line 4", "malformed YAML", "flow sequence at line 3"]),
    ("tab", b"n_drones: 4\n\tedge_busy_prob: 0.2\n", ["line 2, column 1", "malformed YAML", "'\\t'"]),
    ("two_documents", b"n_drones: 4\n---\nn_drones: 5\n", ["line 2", "a single document"]),
    ("latin1", "n_drones: 4\n# caf\xe9\n".encode("latin-1"), ["line 2", "not UTF-8", "0xe9", "save it as UTF-8"]),
    ("list", b"- n_drones: 4\n", ["holds a list", "mapping of option: value"]),
    ("scalar", b"0\n", ["holds the number 0", "mapping of option: value"]),
    ("unknown", b"n_drones: 4\nedge_busy_probability: 0.3\n", ["line 2", "unknown option 'edge_busy_probability'", "edge_busy_prob"]),
    ("unknown_in_section", b"network:\n  baseline: 5\n", ["line 2", "unknown option 'baseline'", "baseline_mbps"]),
    ("wrong_type_int", b"n_drones: four\n", ["line 1", "n_drones='four'", "an integer"]),
    ("wrong_type_bool", b"tasks:\n  streaming: maybe\n", ["line 2", "streaming='maybe'", "true or false"]),
    ("wrong_type_list", b"\n\nreward_local: [1, 2]\n", ["line 3", "reward_local=[1, 2]", "a finite number"]),
    ("out_of_range", b"repairs:\n  edge_busy_prob: 1.5\n", ["line 2", "edge_busy_prob=1.5", "[0, 1]"]),
    ("bad_choice", b"deadline_mode: soon\n", ["line 1", "deadline_mode='soon'", "queue, wallclock"]),
    ("bad_entries", b"drone_classes: [MPD, XPD]\n", ["line 1", "drone_classes", "'MPD', 'LPD'"]),
    ("section_not_a_mapping", b"n_drones: 3\nnetwork: 5\n", ["line 2", "section 'network' holds the number 5"]),
    ("repeated_option", b"n_drones: 4\nnetwork:\n  baseline_mbps: 5\nn_drones: 5\n", ["line 4", "'n_drones' given twice (lines 1 and 4)"]),
    ("repeated_section", b"network:\n  baseline_mbps: 5\nnetwork:\n  amplitude_mbps: 3\n", ["line 3", "section 'network' given twice"]),
    ("scenario_not_a_name", b"scenario: [easy]\n", ["line 1", "scenario=['easy']", "preset name"]),
    ("empty", b"", ["holds no options", "empty"]),
    ("comments_only", b"# only a comment\n", ["holds no options"]),
]


@pytest.mark.parametrize("content, words", [c[1:] for c in BAD_YAML], ids=[c[0] for c in BAD_YAML])
def test_bad_env_config_file_names_the_file_the_line_and_the_problem(tmp_path, content, words):
    f = tmp_path / "bad.yml"
    f.write_bytes(content)
    with pytest.raises(ConfigError) as e:
        load_yaml(f)
    msg = str(e.value)
    assert msg.startswith(f"env config file {str(f)!r}") and "\n" not in msg, msg
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("kind, words", [("missing", "does not exist"), ("directory", "is not a file")])
def test_env_config_path_that_is_not_a_file(tmp_path, kind, words):
    path = tmp_path / "nope.yml" if kind == "missing" else tmp_path
    with pytest.raises(ConfigError, match=f"env config file '{path}' {words}"):
        load_yaml(path)


@pytest.mark.parametrize(
    "content, expected",
    [
        (b"\xef\xbb\xbfn_drones: 6\n", {"n_drones": 6}),  # a UTF-8 byte-order mark
        (b"scenario: easy\nnetwork:\ntasks:\n  streaming: false\n", {"scenario": "easy", "streaming": False}),
        (b"n_drones: '6'\ndrone_classes: MPD,LPD,LPD,MPD,LPD,LPD\n", {"n_drones": "6", "drone_classes": "MPD,LPD,LPD,MPD,LPD,LPD"}),
    ],
)
def test_good_env_config_files_load(tmp_path, content, expected):
    f = tmp_path / "env.yml"
    f.write_bytes(content)
    assert load_yaml(f) == expected


@pytest.mark.parametrize("content", [b"n_drones: 4\nnetwork:\n  baseline: 5\n", b"key: [1\n"])
def test_evaluate_cli_reports_a_bad_env_config_in_one_line_with_exit_2(tmp_path, content):
    f = tmp_path / "bad.yml"
    f.write_bytes(content)
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "evaluate.py"), "--policy", "onboard", "--episodes", "1",
         "--env-config", str(f)],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and str(f) in proc.stderr and proc.stdout == ""
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and str(f) in errors[0], proc.stderr  # one error line, naming the file


# ---- one observation layout ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "module, name, layout_name",
    [
        (env_pkg, "ACTIONS", "ACTIONS"),
        (env_pkg, "LOCAL_OBS_DIM", "LOCAL_OBS_DIM"),
        (env_pkg, "GLOBAL_EXTRA_DIM", "GLOBAL_EXTRA_DIM"),
        (baselines, "ACTION_NAMES", "ACTIONS"),
        (baselines, "N_LOCAL_FEATURES", "LOCAL_OBS_DIM"),
        (baselines, "SPEED_SCALE", "SPEED_SCALE_MB"),
        (baselines, "BANDWIDTH_SCALE", "BANDWIDTH_SCALE_MBPS"),
    ],
)
def test_the_heuristics_names_of_layout_facts_are_the_layout_module_s(module, name, layout_name):
    assert getattr(module, name) is getattr(L, layout_name)


@pytest.mark.parametrize("scenario", ["network_aware", "paper_network_aware"])
def test_observations_follow_the_layout_names_and_scales(scenario):
    """Each local feature, undone with the layout's scale, is the simulator's own quantity."""
    env = parallel_env(scenario, obs_layout="ctde", n_drones=3)
    n = env.n_drones
    obs, _ = env.reset(seed=1)
    assert env.observation_space(env.possible_agents[0]).shape == (L.ctde_obs_dim(n),)
    assert len(L.ctde_feature_names(n, tuple(env.possible_agents))) == L.ctde_obs_dim(n)
    rng = np.random.default_rng(0)
    for _ in range(30):
        trace, j = divmod(env.t, fieldvision._TRACE_BLOCK)
        trace = env._traces[trace]
        for i, a in enumerate(env.possible_agents):
            f = obs[a][L.obs_slices(n)["local"]]
            drone = env._drones[i]
            assert f[L.F_SPEED] * L.SPEED_SCALE_MB == pytest.approx(drone.speed, rel=1e-6)
            assert f[L.F_DRAIN] / L.DRAIN_SCALE == pytest.approx(drone.drain, rel=1e-6)
            assert f[L.F_QUEUE] * L.QUEUE_SCALE == pytest.approx(len(env._queues[i]), rel=1e-6)
            assert f[L.F_PENDING] * L.QUEUE_SCALE == pytest.approx(len(env._pending[i]), rel=1e-6)
            assert f[L.F_BANDWIDTH] * L.BANDWIDTH_SCALE_MBPS == pytest.approx(trace.bandwidth[j, i], rel=1e-6)
            assert f[L.F_LATENCY] * L.LATENCY_SCALE_MS == pytest.approx(trace.latency[j, i], rel=1e-6)
            assert f[L.F_CONNECTED] == float(trace.connected[j, i]) and f[L.F_BATTERY] == np.float32(env._battery[i])
        state = env.state()
        glob = dict(zip(L.GLOBAL_FEATURES, state[L.LOCAL_OBS_DIM * n :].tolist(), strict=True))
        assert glob["time"] == pytest.approx(env.t / env.config.max_steps, rel=1e-6)
        assert glob["uploads_edge"] * L.UPLOADS_SCALE == pytest.approx(env._n_uploads[0], rel=1e-6)
        assert glob["uploads_cloud"] * L.UPLOADS_SCALE == pytest.approx(env._n_uploads[1], rel=1e-6)
        if not env.agents:
            break
        obs, *_ = env.step({a: int(rng.integers(L.N_ACTIONS)) for a in env.agents})
