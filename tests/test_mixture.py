"""A mixture of presets (``mix:NAME,NAME,...``, ``mix:reference``): its seeding, its API, and a mixture grid."""

from __future__ import annotations

import csv
import pickle
import sys
from pathlib import Path

import numpy as np
import preloaded
import pytest
from pettingzoo.test import parallel_api_test

from fv_sb3.env import (
    REFERENCE_PRESETS,
    ConfigError,
    MixtureEnv,
    make_config,
    mixture_members,
    parallel_env,
    study_name,
)
from fv_sb3.marl.vec_env import make_vec_env

ROOT = Path(__file__).resolve().parents[1]


def _members_over_resets(env, seed, n=12):
    drawn = [env.reset(seed=seed) and env.scenario]
    for _ in range(n - 1):
        env.reset()
        drawn.append(env.scenario)
    return drawn


def test_mixture_specs_name_their_members_and_their_study():
    assert mixture_members("mix:reference") == tuple(REFERENCE_PRESETS)
    assert mixture_members("mix:easy,hard") == ("easy", "hard")
    assert mixture_members("network_aware") is None
    assert study_name("mix:reference") == "mix_reference"
    assert study_name("mix:easy,hard") == "mix_easy+hard"
    assert study_name("hard") == "hard"


@pytest.mark.parametrize("spec, named", [
    ("mix:", "at least two presets"), ("mix:easy", "at least two presets"), ("mix:easy,,hard", "at least two"),
    ("mix:easy,harde", "'harde'"), ("mix:easy,easy", "appears twice"),
])
def test_a_bad_mixture_spec_names_what_is_wrong(spec, named):
    with pytest.raises(ConfigError, match=named):
        mixture_members(spec)


def test_members_must_share_the_fleet(monkeypatch):
    import fv_sb3.env.presets as presets

    monkeypatch.setitem(presets.PRESETS, "big_fleet", {**presets.PRESETS["easy"], "n_drones": 8})
    with pytest.raises(ConfigError, match="share n_drones"):
        make_config("mix:easy,big_fleet")


def test_same_seed_same_presets_and_episodes_other_seed_other_draws():
    a, b = parallel_env("mix:reference"), parallel_env("mix:reference")
    draws = _members_over_resets(a, 7)
    assert draws == _members_over_resets(b, 7)
    assert len(set(draws)) > 3  # a uniform draw over ten presets
    assert draws != _members_over_resets(b, 8)
    obs_a, _ = a.reset(seed=3)
    obs_b, _ = b.reset(seed=3)
    assert a.scenario == b.scenario and all(np.array_equal(obs_a[k], obs_b[k]) for k in obs_a)
    assert a.config.max_steps == make_config(a.scenario).max_steps  # the active member's config


def test_vec_env_copies_draw_their_own_presets():
    venv = make_vec_env("mix:reference", n_envs=4, seed=0, monitor=False)
    venv.reset()
    firsts = [env.scenario for env in venv.envs]
    assert len(set(firsts)) > 1, firsts
    again = make_vec_env("mix:reference", n_envs=4, seed=0, monitor=False)
    again.reset()
    assert [env.scenario for env in again.envs] == firsts


def test_a_vec_env_state_restores_the_mixture_and_its_members_exactly():
    venv = make_vec_env("mix:easy,hard,stress", n_envs=2, seed=1, monitor=False)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(150):  # across episode ends
        venv.step(rng.integers(3, size=venv.num_envs))
    state = pickle.loads(pickle.dumps(venv.get_state()))
    copy = make_vec_env("mix:easy,hard,stress", n_envs=2, seed=1, monitor=False)
    copy.set_state(state)
    for _ in range(300):
        acts = rng.integers(3, size=venv.num_envs)
        o1, r1, d1, _ = venv.step(acts)
        o2, r2, d2, _ = copy.step(acts)
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and np.array_equal(d1, d2)
    assert [e.scenario for e in venv.envs] == [e.scenario for e in copy.envs]


def test_a_mixture_passes_pettingzoo_parallel_api_test():
    env = parallel_env("mix:easy,hard")
    assert isinstance(env, MixtureEnv)
    parallel_api_test(env, num_cycles=200)


def test_a_mixture_grid_evaluates_on_every_member(tmp_path):
    spec = "mix:easy,hard"
    cmd = [sys.executable, "experiments/ablation.py", "--scenario", spec, "--methods", "mappo,mmde", "--seeds", "0",
           "--env-steps", "1024", "--episodes", "2", "--heuristic-episodes", "2", "--eval-freq", "1024",
           "--bootstrap-reps", "50", "--jobs", "0", "--no-progress", "--no-figures", "--compare-to", "none",
           "--out", str(tmp_path)]
    p = preloaded.run(cmd, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    root = tmp_path / "mix_easy+hard"
    with (root / "generalization.csv").open() as f:
        rows = list(csv.DictReader(f))
    cells = {(r["method"], r["eval_scenario"]) for r in rows}
    assert {("mappo", "easy"), ("mappo", "hard"), ("mmde", "easy"), ("mmde", "hard")} <= cells
    assert {r["train_scenario"] for r in rows if r["method"] == "mappo"} == {spec}  # heuristics train on nothing
    assert (root / "table3.csv").is_file()


@pytest.mark.parametrize("spec, named", [("mix:easy", "at least two presets"), ("mix:easy,nowhere", "'nowhere'")])
def test_the_ablation_refuses_a_bad_mixture_in_one_line(tmp_path, spec, named):
    p = preloaded.run([sys.executable, "experiments/ablation.py", "--scenario", spec, "--out", str(tmp_path / "o")],
                       cwd=ROOT, timeout=120)
    assert p.returncode == 2 and named in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "o").exists()
