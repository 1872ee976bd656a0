"""The drone-link models (docs/simulator.md#network-models): sinusoid, markov, trace and pathloss."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from fv_sb3.env import (
    EXAMPLE_TRACE,
    NETWORK_PRESETS,
    REFERENCE_PRESETS,
    ConfigError,
    list_presets,
    make_config,
    parallel_env,
)
from fv_sb3.env import layout as L
from fv_sb3.env.network import MarkovNetwork, PathLossNetwork, survey_positions
from fv_sb3.env.network.markov import stationary_bad_share
from fv_sb3.env.network.pathloss import range_m, shannon_rate_mbps, station_distance_m
from fv_sb3.env.network.tracefile import read_trace
from fv_sb3.evaluation.protocol import evaluate

ROOT = Path(__file__).resolve().parents[1]
MODELS = {"sinusoid": "network_aware", "markov": "network_markov", "trace": "network_trace", "pathloss": "network_pathloss"}
LINK = [L.F_BANDWIDTH, L.F_LATENCY, L.F_CONNECTED, L.F_LOSS]


def link_features(env, seed: int, steps: int | None = None) -> np.ndarray:
    """The link features (bandwidth, latency, connected, loss) of every drone at every step of an
    onboard-only episode (the links do not depend on the actions), shape (steps + 1, drones, 4)."""
    obs, _ = env.reset(seed=seed)
    rows = [np.stack([obs[a][LINK] for a in env.possible_agents])]
    while env.agents and (steps is None or len(rows) <= steps):
        obs, *_ = env.step(dict.fromkeys(env.agents, 0))
        rows.append(np.stack([obs[a][LINK] for a in env.possible_agents]))
    return np.stack(rows)


def write(tmp_path: Path, text: str, name: str = "trace.csv") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


def constant_trace(bandwidth: float, steps: int = 20, drones: int = 4, latency: float = 20.0, loss: float = 0.0) -> str:
    rows = [f"{t},{i},{bandwidth},{latency},{loss}" for t in range(steps) for i in range(drones)]
    return "step,drone,bandwidth_mbps,latency_ms,loss\n" + "\n".join(rows) + "\n"


# ---- every model ----------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
def test_each_model_is_a_function_of_the_seed(model):
    env = parallel_env(MODELS[model])
    assert env.config.network_model == model
    a, b, c = link_features(env, 3), link_features(env, 3), link_features(env, 4)
    assert np.array_equal(a, b)
    assert a.shape == c.shape and not np.array_equal(a, c)
    assert np.isfinite(a).all() and (a >= 0).all() and (a[..., 3] <= 1).all()
    assert set(np.unique(a[..., 2])) <= {0.0, 1.0}


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("layout", ["local", "ctde"])
def test_pettingzoo_api_and_seed_tests_pass_with_32_drones(model, layout):
    parallel_api_test(parallel_env(MODELS[model], n_drones=32, obs_layout=layout), num_cycles=40)
    parallel_seed_test(lambda: parallel_env(MODELS[model], n_drones=32, obs_layout=layout))


def test_network_presets_are_listed_last_and_kept_out_of_the_paper_s_presets():
    assert list_presets()[-3:] == list(NETWORK_PRESETS) == ["network_markov", "network_trace", "network_pathloss"]
    table = list_presets(network_models=False)
    assert table == [*REFERENCE_PRESETS, "paper_network_aware"] and len(REFERENCE_PRESETS) == 10
    for p in NETWORK_PRESETS:  # network_aware but for its links
        cfg, ref = make_config(p).to_dict(), make_config("network_aware").to_dict()
        assert {k for k in cfg if cfg[k] != ref[k]} <= {"network_model", "network_trace"}


def test_reference_presets_keep_the_sinusoid_draw_for_draw():
    """The first observation's bandwidth is the sinusoid of eq. 1 plus the generator's first normals."""
    for scenario in REFERENCE_PRESETS:
        env = parallel_env(scenario)
        cfg = env.config
        assert cfg.network_model == "sinusoid"
        obs, _ = env.reset(seed=11)
        z = np.random.default_rng(11).standard_normal((2, 64, cfg.n_drones))[0, 0]
        phase = 2 * np.pi * np.arange(cfg.n_drones) / cfg.n_drones
        bw = np.maximum(0.0, cfg.baseline_mbps + cfg.amplitude_mbps * np.sin(phase) + cfg.noise_std_mbps * z)
        got = np.array([obs[a][L.F_BANDWIDTH] for a in env.possible_agents])
        assert np.array_equal(got, (bw / L.BANDWIDTH_SCALE_MBPS).astype(np.float32))


# ---- markov -----------------------------------------------------------------------------------------


def test_markov_regimes_follow_the_chain():
    cfg = make_config("network_markov", markov_p_good_to_bad=0.1, markov_p_bad_to_good=0.3)
    model = MarkovNetwork(cfg)
    rng = np.random.default_rng(0)
    first = model.regimes(rng, 20_000, 0, 1)[0]
    pi_bad = stationary_bad_share(0.1, 0.3)
    assert pi_bad == pytest.approx(0.25)
    assert first.mean() == pytest.approx(pi_bad, abs=0.015)  # the first regime from the stationary law
    bad = model.regimes(rng, 500, 0, 400)
    prev, nxt = bad[:-1], bad[1:]
    assert (nxt & ~prev).sum() / (~prev).sum() == pytest.approx(0.1, abs=0.01)  # good -> bad
    assert (~nxt & prev).sum() / prev.sum() == pytest.approx(0.3, abs=0.015)  # bad -> good
    assert bad.mean() == pytest.approx(pi_bad, abs=0.02)
    cont = model.regimes(rng, 500, 400, 10)  # the next block goes on from the last regime
    assert (cont[0] != bad[-1]).mean() < 0.3


def test_markov_outages_and_loss_bursts_come_from_the_bad_regime():
    cfg = make_config("network_markov")
    model = MarkovNetwork(cfg)
    rng = np.random.default_rng(1)
    tr = model.sample(rng, 200, 0, 300)
    state = np.random.default_rng(1)
    bad = MarkovNetwork(cfg).regimes(state, 200, 0, 300)  # the same draws, in the same order
    assert bad.mean() == pytest.approx(stationary_bad_share(cfg.markov_p_good_to_bad, cfg.markov_p_bad_to_good), abs=0.02)
    assert tr.bandwidth[~bad].mean() == pytest.approx(cfg.markov_good_bw_mean_mbps, abs=0.05)
    assert tr.bandwidth[~bad].std() == pytest.approx(cfg.markov_good_bw_std_mbps, abs=0.05)
    assert tr.connected[~bad].all() and (~tr.connected[bad]).mean() > 0.1
    up_bad = tr.connected & bad
    assert tr.loss[up_bad].mean() > 10 * tr.loss[tr.connected & ~bad].mean()
    assert tr.latency[up_bad].mean() > 4 * tr.latency[~bad].mean()
    assert (tr.latency[~tr.connected] == cfg.disconnected_latency_ms).all()


# ---- trace --------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_drones", [4, 6])
def test_trace_is_replayed_exactly_from_each_drone_s_offset(n_drones):
    """Drone i shows trace drone i mod D at row (offset_i + t) mod T, step by step, past the trace's end."""
    data = read_trace(EXAMPLE_TRACE)
    env = parallel_env("network_trace", n_drones=n_drones, max_steps=data.n_steps + 50)
    offsets = []
    for seed in (0, 1):
        feats = link_features(env, seed)
        assert len(feats) == data.n_steps + 51  # the episode runs past the trace's end
        off = env.network.offsets.copy()
        offsets.append(off)
        rows = (off[None, :] + np.arange(len(feats))[:, None]) % data.n_steps
        cols = np.arange(n_drones) % data.n_drones
        bw, lat, loss = data.bandwidth[rows, cols], data.latency[rows, cols], data.loss[rows, cols]
        assert np.array_equal(feats[..., 0], (bw / L.BANDWIDTH_SCALE_MBPS).astype(np.float32))
        assert np.array_equal(feats[..., 1], (lat / L.LATENCY_SCALE_MS).astype(np.float32))
        assert np.array_equal(feats[..., 3], loss.astype(np.float32))
        assert np.array_equal(feats[..., 2], (bw > env.config.connect_threshold_mbps).astype(np.float32))
    assert not np.array_equal(*offsets)  # each seed its own offsets


def test_example_trace_is_rebuilt_byte_for_byte_by_its_script(tmp_path):
    out = tmp_path / "trace.csv"
    subprocess.run([sys.executable, "fv_sb3/data/make_example_trace.py", str(out)], cwd=ROOT, check=True,
                   capture_output=True, timeout=120)
    assert out.read_bytes() == Path(EXAMPLE_TRACE).read_bytes()
    text = Path(EXAMPLE_TRACE).read_text()
    assert text.startswith("# Synthetic link trace, not a recording")
    data = read_trace(EXAMPLE_TRACE)
    assert (data.n_steps, data.n_drones) == (400, 4)


def test_zero_bandwidth_trace_gives_edge_only_nothing_and_a_fast_one_everything(tmp_path):
    sinusoid = evaluate("edge", scenario="network_aware", episodes=3)["completion_rate"]
    dead = write(tmp_path, constant_trace(0.0), "dead.csv")
    fast = write(tmp_path, constant_trace(1000.0), "fast.csv")
    zero = evaluate("edge", scenario="network_trace", episodes=3, env_overrides={"network_trace": str(dead)})
    full = evaluate("edge", scenario="network_trace", episodes=3, env_overrides={"network_trace": str(fast)})
    assert zero["completion_rate"] == 0.0 and zero["chunks_processed"] == 0
    assert sinusoid < 40.0 and full["completion_rate"] > sinusoid + 50.0


HEADER = "step,drone,bandwidth_mbps,latency_ms,loss\n"
GOOD = "0,0,5,20,0\n0,1,5,20,0\n1,0,5,20,0\n1,1,5,20,0\n"
BAD_TRACES = [
    ("missing_column", "# note\nstep,drone,bandwidth_mbps,latency_ms\n0,0,5,20\n", ["line 2", "lacks column(s) loss"]),
    ("repeated_column", "step,drone,bandwidth_mbps,latency_ms,loss,loss\n0,0,5,20,0,0\n", ["line 1", "loss more than once"]),
    ("drone_out_of_range", HEADER + "".join(f"0,{i},5,20,0\n" for i in range(6)),
     ["line 6", "drone 4 is out of range for n_drones=4", "D <= n_drones", "i mod D", "D=6"]),
    ("negative_bandwidth", HEADER + "0,0,5,20,0\n0,1,-1.5,20,0\n", ["line 3", "bandwidth_mbps=-1.5 is negative"]),
    ("negative_latency", HEADER + "0,0,5,-3,0\n", ["line 2", "latency_ms=-3 is negative"]),
    ("loss_above_one", HEADER + GOOD + "2,0,5,20,1.5\n2,1,5,20,0\n", ["line 6", "loss=1.5 is outside [0, 1]"]),
    ("loss_below_zero", HEADER + "0,0,5,20,-0.1\n", ["line 2", "loss=-0.1 is outside [0, 1]"]),
    ("step_gap", HEADER + GOOD + "3,0,5,20,0\n3,1,5,20,0\n", ["line 6", "step=3 after step 1 skips", "without gaps or repeats"]),
    ("step_repeat", HEADER + GOOD + "1,0,5,20,0\n", ["line 6", "drone 0 of step 1 is given twice"]),
    ("step_back", HEADER + GOOD + "0,0,5,20,0\n", ["line 6", "step=0 after step 1 repeats or goes back"]),
    ("first_step_not_0", HEADER + "1,0,5,20,0\n", ["line 2", "steps must start at 0"]),
    ("drone_missing", HEADER + GOOD + "2,0,5,20,0\n3,0,5,20,0\n", ["line 7", "step 2 lists drones 0..0, step 0 lists 0..1"]),
    ("drone_skipped", HEADER + "0,1,5,20,0\n", ["line 2", "drone 1 of step 0 comes where drone 0 was due"]),
    ("extra_drone_later", HEADER + GOOD + "2,0,5,20,0\n2,1,5,20,0\n2,2,5,20,0\n", ["line 8", "step 0 lists drones 0..1 only"]),
    ("last_step_short", HEADER + GOOD + "2,0,5,20,0\n", ["the last step, 2, lists drones 0..0"]),
    ("not_a_number", HEADER + "0,0,fast,20,0\n", ["line 2", "bandwidth_mbps='fast' is not a number"]),
    ("not_finite", HEADER + "0,0,5,nan,0\n", ["line 2", "latency_ms='nan' is not a finite number"]),
    ("step_not_an_integer", HEADER + "0.5,0,5,20,0\n", ["line 2", "step='0.5' is not an integer"]),
    ("negative_drone", HEADER + "0,-1,5,20,0\n", ["line 2", "drone=-1 is negative"]),
    ("field_count", HEADER + "0,0,5,20\n", ["line 2", "4 fields, the header has 5"]),
    ("no_rows", "# only a note\n" + HEADER, ["holds no rows"]),
    ("no_header", "# only a note\n\n", ["holds no header"]),
]


@pytest.mark.parametrize("content, words", [c[1:] for c in BAD_TRACES], ids=[c[0] for c in BAD_TRACES])
def test_malformed_trace_is_refused_at_construction_naming_file_line_and_problem(tmp_path, content, words):
    f = write(tmp_path, content)
    for build in (lambda: make_config("network_trace", network_trace=str(f)),
                  lambda: parallel_env("network_trace", network_trace=f)):
        with pytest.raises(ConfigError) as e:
            build()
        msg = str(e.value)
        assert msg.startswith(f"network_trace file {str(f)!r}") and "\n" not in msg, msg
        for w in words:
            assert w in msg, (w, msg)


@pytest.mark.parametrize("path, words", [("", ["network_trace=''", "network_model=trace replays it"]),
                                         ("nope.csv", ["'nope.csv' does not exist"]), (".", ["'.' is not a file"])])
def test_trace_model_needs_a_trace_file(path, words):
    with pytest.raises(ConfigError) as e:
        make_config("network_aware", network_model="trace", network_trace=path)
    for w in words:
        assert w in str(e.value)


def test_trace_with_fewer_drones_than_the_fleet_is_shared_and_the_file_is_only_read_by_the_trace_model(tmp_path):
    f = write(tmp_path, HEADER + GOOD)
    env = parallel_env("network_trace", network_trace=str(f), n_drones=5)
    env.reset(seed=0)
    assert env.network.data.n_drones == 2
    bad = write(tmp_path, "garbage\n", "bad.csv")
    assert make_config("network_aware", network_trace=str(bad)).network_model == "sinusoid"  # not read


def test_evaluate_cli_reports_a_malformed_trace_in_one_line_with_exit_2(tmp_path):
    f = write(tmp_path, HEADER + "0,0,5,20,2\n")
    proc = subprocess.run(
        [sys.executable, "experiments/evaluate.py", "--policy", "onboard", "--episodes", "1", "--scenario",
         "network_trace", "--set", f"network_trace={f}"],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert proc.returncode == 2 and proc.stdout == "" and "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1, proc.stderr
    assert str(f) in errors[0] and "line 2" in errors[0] and "loss=2 is outside [0, 1]" in errors[0]


# ---- pathloss ---------------------------------------------------------------------------------------


def test_survey_paths_stay_on_each_drone_s_strip_at_the_drone_speed():
    cfg = make_config("network_pathloss", n_drones=4)
    pos = survey_positions(cfg, 4, np.arange(0, 700))
    w = cfg.field_width_m / 4
    for i in range(4):
        assert (pos[:, i, 0] >= i * w).all() and (pos[:, i, 0] <= (i + 1) * w).all()
    assert (pos[..., 1] >= 0).all() and (pos[..., 1] <= cfg.field_length_m).all()
    step = np.linalg.norm(np.diff(pos, axis=0), axis=-1)
    assert step.max() == pytest.approx(cfg.drone_speed_mps) and np.median(step) == pytest.approx(cfg.drone_speed_mps)
    assert np.allclose(pos[0, :, 1], 0.0) and pos[100, 0, 1] == pytest.approx(100 * cfg.drone_speed_mps)
    lanes = np.unique(np.round(pos[:, 0, 0], 6))
    assert len(lanes) > 2  # lawnmower lanes plus the crossings between them


def test_pathloss_bandwidth_is_the_shannon_rate_of_the_distance_and_drops_beyond_the_range():
    far = make_config("network_pathloss", shadowing_std_db=0.0, ground_station_xy_m=(500.0, -1200.0))
    rmax = range_m(far)
    tr = PathLossNetwork(far).sample(np.random.default_rng(0), 4, 0, 300)
    d = station_distance_m(far, survey_positions(far, 4, np.arange(300)))
    snr = far.tx_power_dbm - far.pathloss_ref_db - 10 * far.pathloss_exponent * np.log10(d) - far.noise_dbm
    assert np.allclose(tr.bandwidth, far.channel_bandwidth_mhz * np.log2(1 + 10 ** (snr / 10)))
    assert np.allclose(tr.bandwidth, shannon_rate_mbps(far, snr))
    assert (d > rmax).any() and (d < rmax).any()
    assert np.array_equal(tr.connected, d < rmax)
    up = tr.connected
    assert np.allclose(tr.latency[up], far.pathloss_latency_base_ms + 1000 * d[up] / 299_792_458.0)
    assert (tr.latency[~up] == far.disconnected_latency_ms).all()
    near, farther = d[up] < np.median(d[up]), d[up] >= np.median(d[up])
    assert tr.loss[up][near].mean() < tr.loss[up][farther].mean()
    assert math.isclose(rmax, 10 ** ((far.tx_power_dbm - far.noise_dbm - 10 * math.log10(2 ** (0.1 / 2.0) - 1)
                                      - far.pathloss_ref_db) / (10 * far.pathloss_exponent)))


def test_pathloss_shadowing_is_seeded_and_correlated_along_the_flight():
    cfg = make_config("network_pathloss")
    a = PathLossNetwork(cfg).sample(np.random.default_rng(5), 4, 0, 300)
    b = PathLossNetwork(cfg).sample(np.random.default_rng(5), 4, 0, 300)
    c = PathLossNetwork(cfg.replace(shadowing_decorrelation_m=0.0)).sample(np.random.default_rng(5), 4, 0, 300)
    assert np.array_equal(a.bandwidth, b.bandwidth)
    lag1 = [np.corrcoef(np.diff(np.log(x.bandwidth[:, 0] + 1e-3))[:-1], np.diff(np.log(x.bandwidth[:, 0] + 1e-3))[1:])[0, 1]
            for x in (a, c)]
    # differences of an AR(1) with rho near 1 are close to white; of i.i.d. draws, correlated at -0.5
    assert lag1[0] > -0.2 and lag1[1] < -0.35


# ---- options --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"network_model": "wifi"}, ["network_model='wifi'", "sinusoid, markov, trace, pathloss"]),
        ({"markov_p_good_to_bad": 1.5}, ["markov_p_good_to_bad=1.5", "[0, 1]"]),
        ({"markov_p_good_to_bad": 0.0, "markov_p_bad_to_good": 0.0}, ["markov_p_good_to_bad + markov_p_bad_to_good", "> 0"]),
        ({"markov_bad_bw_std_mbps": -1.0}, ["markov_bad_bw_std_mbps=-1.0", ">= 0"]),
        ({"channel_bandwidth_mhz": 0.0}, ["channel_bandwidth_mhz=0.0", "> 0"]),
        ({"pathloss_exponent": -2.0}, ["pathloss_exponent=-2.0", "> 0"]),
        ({"tx_power_dbm": float("nan")}, ["tx_power_dbm=nan", "a finite number"]),
        ({"ground_station_xy_m": (1.0,)}, ["ground_station_xy_m=[1.0]", "two finite numbers"]),
        ({"ground_station_xy_m": "a,b"}, ["ground_station_xy_m='a,b'", "a list"]),
        ({"field_width_m": 0.0}, ["field_width_m=0.0", "> 0"]),
        ({"drone_speed_mps": -1.0}, ["drone_speed_mps=-1.0", ">= 0"]),
        ({"network_trace": 5}, ["network_trace=5", "a path to a CSV file"]),
    ],
)
def test_bad_network_options_are_refused_naming_the_option(kwargs, words):
    with pytest.raises(ConfigError) as e:
        make_config("network_aware", **kwargs)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


@pytest.mark.parametrize("scenario", NETWORK_PRESETS)
def test_fig3_draws_the_network_of_each_network_preset(scenario, tmp_path):
    from fv_sb3.analysis.figures import fig3_network, network_trace

    tr = network_trace(scenario, seed=3, steps=60)
    assert tr["bandwidth"].shape == (60, 4) and np.isfinite(tr["bandwidth"]).all()
    path, again = tmp_path / "fig3.png", tmp_path / "again" / "fig3.png"
    fig3_network(scenario, path, seed=3)
    fig3_network(scenario, again, seed=3)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert again.read_bytes() == path.read_bytes()  # no software tag or timestamp: the same figure, the same bytes
    assert list(tmp_path.rglob("*.tmp*")) == []
