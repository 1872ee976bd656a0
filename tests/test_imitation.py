"""Behaviour cloning before PPO (``bc_teacher``): off by default, the learner's own observations, an actor that
agrees with its teacher after cloning, the same weights from a seed on either training path, options checked
before any work, and a resumed run that does not clone again."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch as th
import yaml
from test_train import TINY, tiny, tiny_model
from tuning_fakes import load_script

from fv_sb3 import load_model
from fv_sb3.env import parallel_env
from fv_sb3.env.layout import EVAL_SEED_BASE, TRAIN_SEED_START, train_episode_seed
from fv_sb3.study.grid import training_settings
from fv_sb3.study.jobs import AblationSettings, config_row
from fv_sb3.training.imitation import BC_MODEL, IMITATION_JSON, TEACHER_COPY, clone, collect
from fv_sb3.training.session import read_run_config, resolve, resume, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")

BC = dict(bc_teacher="mmde", bc_episodes=2, bc_epochs=5)


def _weights(path: Path) -> dict[str, th.Tensor]:
    return load_model(path).policy.state_dict()


def test_off_by_default_nothing_is_cloned_or_recorded(tmp_path):
    cfg, _ = resolve(tiny(tmp_path))
    assert all(getattr(cfg, k) is None for k in ("bc_teacher", "bc_episodes", "bc_epochs", "bc_lr", "bc_value"))
    res = train(tiny(tmp_path))
    run = Path(res["run_dir"])
    assert "imitation" not in json.loads((run / "result.json").read_text())
    assert not (run / IMITATION_JSON).exists() and not (run / BC_MODEL).exists()
    assert "imitation" not in training_settings("mappo", "easy", AblationSettings())
    # a run folder written before the options existed reads as a run without cloning
    config = yaml.safe_load((run / "config.yml").read_text())
    config["train"] = {k: v for k, v in config["train"].items() if not k.startswith("bc_")}
    (run / "config.yml").write_text(yaml.safe_dump(config))
    assert read_run_config(run)[0].bc_teacher is None


def test_the_teacher_episodes_are_the_learners_observations_on_training_seeds():
    demos = collect("mmde", "easy", {}, seed=3, episodes=2)
    first = train_episode_seed(3, TEACHER_COPY, 0)
    assert first >= TRAIN_SEED_START and first != EVAL_SEED_BASE
    env = parallel_env("easy", obs_layout="ctde")
    obs, _ = env.reset(seed=first)
    assert np.array_equal(demos.obs[: len(obs)], np.stack(list(obs.values())))  # the CTDE slots, drone by drone
    n = len(obs)
    assert demos.obs.shape[0] == demos.env_steps * n == len(demos.actions) == len(demos.returns)
    assert 0 < demos.decides.sum() < len(demos.decides)  # only the steps where an action dispatches a chunk
    # the return of a step is its team reward plus the discounted return of the next
    team = [sum(r) for r in _team_rewards("easy", first)]
    assert demos.returns[0] == pytest.approx(team[0] + 0.99 * demos.returns[n], rel=1e-5)
    assert len(demos.episodes) == 2 and 0 <= demos.episodes[0]["completion_rate"] <= 100


def _team_rewards(scenario: str, seed: int) -> list[list[float]]:
    from fv_sb3.evaluation.heuristics import make_policy

    env, policy = parallel_env(scenario), make_policy("mmde", seed=seed)
    obs, _ = env.reset(seed=seed)
    policy.reset(env, seed=seed)
    out = []
    while env.agents and len(out) < 2:
        obs, rew, _, _, _ = env.step(policy.act(obs))
        out.append(list(rew.values()))
    return out


@pytest.mark.parametrize("method", ["mappo", "ippo"])
def test_after_cloning_the_actor_agrees_with_its_teacher(tmp_path, method):
    model, cfg = tiny_model(tmp_path, "m", method=method)
    demos = collect("mmde", "easy", {}, seed=0, episodes=3)
    stats = clone(model.policy, demos, epochs=30, lr=1e-3, batch_size=128, value=True, seed=0)
    assert stats["before"]["accuracy"] < 70 < 90 < stats["after"]["accuracy"]
    assert stats["after"]["loss"] < 0.5 * stats["before"]["loss"]
    assert stats["after"]["value_loss"] < 0.5 * stats["before"]["value_loss"]
    x = th.as_tensor(demos.obs[demos.decides])
    with th.no_grad():
        agree = (model.policy.get_distribution(x).distribution.probs.argmax(-1).numpy() == demos.actions[demos.decides]).mean()
    assert 100 * agree == pytest.approx(stats["after"]["accuracy"])
    assert all(p.grad is None for p in model.policy.parameters())  # PPO's optimizer starts clean


def test_a_seed_gives_the_same_cloned_weights_on_either_training_path(tmp_path):
    runs = [train(tiny(tmp_path, name, fast=fast, **BC)) for name, fast in (("a", True), ("b", True), ("c", False))]
    cloned = [_weights(Path(r["run_dir"]) / BC_MODEL) for r in runs]
    for other in cloned[1:]:
        assert all(th.equal(cloned[0][k], other[k]) for k in cloned[0])
    record = runs[0]["imitation"]
    assert record["teacher"] == "mmde" and record["episodes"] == 2 and record["teacher_env_steps"] > 0
    assert record["after"]["accuracy"] > record["before"]["accuracy"] and record["held_out"]["episodes"] == 2
    assert min(record["episode_seeds"]) >= TRAIN_SEED_START
    assert json.loads((Path(runs[0]["run_dir"]) / "result.json").read_text())["imitation"] == record
    other_seed = train(tiny(tmp_path, "d", seed=1, **BC))
    assert not all(th.equal(cloned[0][k], v) for k, v in _weights(Path(other_seed["run_dir"]) / BC_MODEL).items())


def test_a_resumed_run_does_not_clone_again(tmp_path, monkeypatch):
    first = train(tiny(tmp_path, **BC))
    run = Path(first["run_dir"])
    before = (run / IMITATION_JSON).read_bytes()

    def fail(*args, **kwargs):
        raise AssertionError("cloned again")

    monkeypatch.setattr("fv_sb3.training.session.clone_teacher", fail)
    more = resume(run, extend=True, env_steps=2 * first["env_steps"], progress_bar=False)
    assert more["status"] == "finished" and more["resumed_from"] == first["env_steps"]
    assert (run / IMITATION_JSON).read_bytes() == before and more["imitation"] == first["imitation"]


@pytest.mark.parametrize("flags, words", [
    (["--bc-teacher", "nobody"], "bc_teacher='nobody' is not allowed; allowed: a heuristic (random"),
    (["--bc-teacher", "mmde", "--bc-episodes", "0"], "bc_episodes=0 is not allowed; allowed: an integer >= 1"),
    (["--bc-teacher", "mmde", "--bc-lr", "-1"], "bc_lr=-1.0 is not allowed; allowed: a number > 0"),
    (["--bc-epochs", "3"], "bc_epochs given without bc_teacher"),
    (["--bc-teacher", "mmde", "--method", "mappo_lstm"], "cloning works for the methods mappo, ippo"),
])
def test_bad_cloning_options_exit_2_before_any_work(tmp_path, capsys, flags, words):
    with pytest.raises(SystemExit) as exc:
        load_script("experiments/train.py").main(["--scenario", "easy", "--run-dir", str(tmp_path / "r"), *flags])
    assert exc.value.code == 2 and words in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_a_configuration_carries_its_imitation_block_into_the_grid(tmp_path):
    cfg = tmp_path / "bc.yml"
    cfg.write_text("method: mappo\ndefault:\n  n_envs: 2\n  n_steps: 16\n  batch_size: 64\n  env_steps: 64\n"
                   "imitation:\n  bc_teacher: mmde\n  bc_episodes: 1\n")
    st = AblationSettings(configs={config_row(cfg): str(cfg)})
    assert training_settings(config_row(cfg), "easy", st)["imitation"] == {
        "bc_teacher": "mmde", "bc_episodes": 1, "bc_epochs": 50, "bc_lr": 1e-3, "bc_value": True}
    bad = tmp_path / "bad.yml"
    bad.write_text("method: mappo\ndefault: {}\nimitation:\n  teacher: mmde\n")
    with pytest.raises(ValueError, match="'imitation:' must be a mapping of bc_teacher"):
        resolve(tiny(tmp_path, hyperparams_file=str(bad), hyperparams=TINY))
