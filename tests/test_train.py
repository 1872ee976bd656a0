"""Training API: reproducibility, save / load / resume, decentralized execution, a real learning test."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import preloaded
import pytest
import torch as th

from fv_sb3 import load_model
from fv_sb3.deploy.actor import DroneActor
from fv_sb3.deploy.model_policy import policy_from_model
from fv_sb3.training.checkpoints import list_checkpoints
from fv_sb3.training.session import TrainConfig, resume, train, validate_config

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(n_steps=16, batch_size=128)


def tiny(tmp_path, name="run", **kw) -> TrainConfig:
    base = dict(method="mappo", scenario="easy", env_steps=2 * 4 * 16 * 3, seed=0, run_dir=str(tmp_path / name),
                n_envs=4, hyperparams=TINY, eval_freq=0, eval_episodes=2, checkpoint_freq=0,
                progress_bar=False, tensorboard=False)
    base.update(kw)
    return TrainConfig(**base)


def tiny_model(tmp_path, name: str, env_overrides: dict | None = None, **kw):
    """The model (not trained) and its resolved config that ``train(tiny(tmp_path, name, **kw))`` would train,
    on 4 ``easy`` copies seeded 0."""
    from fv_sb3.marl.vec_env import make_vec_env
    from fv_sb3.training.model_builder import build_model
    from fv_sb3.training.session import resolve

    cfg, hp = resolve(tiny(tmp_path, name, **kw))
    return build_model(cfg, hp, make_vec_env("easy", n_envs=4, seed=0, env_overrides=env_overrides)), cfg


def _curve(run_dir) -> pd.DataFrame:
    return pd.read_csv(Path(run_dir) / "progress.csv")


def test_same_seed_gives_the_same_learning_curve(tmp_path):
    a = train(tiny(tmp_path, "a"))
    b = train(tiny(tmp_path, "b"))
    c = train(tiny(tmp_path, "c", seed=1))
    cols = ["train/value_loss", "train/policy_gradient_loss", "train/approx_kl"]
    ca, cb, cc = _curve(a["run_dir"]), _curve(b["run_dir"]), _curve(c["run_dir"])
    assert np.allclose(ca[cols].to_numpy(), cb[cols].to_numpy(), equal_nan=True)
    assert not np.allclose(ca[cols].to_numpy(), cc[cols].to_numpy(), equal_nan=True)
    for pa, pb in zip(a["model"].policy.parameters(), b["model"].policy.parameters(), strict=False):
        assert th.equal(pa, pb)


@pytest.mark.parametrize("method", ["mappo", "ippo", "cppo", "mappo_masked", "mappo_lstm"])
def test_every_method_trains_saves_and_loads(tmp_path, method):
    res = train(tiny(tmp_path, method=method, hyperparams={**TINY, "batch_size": 256}, final_eval=True))
    run = Path(res["run_dir"])
    for f in ("config.yml", "command.txt", "versions.json", "progress.csv", "final_model.zip", "result.json"):
        assert (run / f).exists(), f
    model = load_model(run / "final_model.zip")
    assert model.fv_method == method
    assert json.loads((run / "result.json").read_text())["final_eval"]["episodes"] == 2
    pol = policy_from_model(run / "final_model.zip")
    assert pol.obs_layout == ("local" if method in ("mappo", "ippo") else "ctde")


def test_resume_continues_to_the_budget(tmp_path):
    cfg = tiny(tmp_path, env_steps=4 * 4 * 16 * 4)
    import fv_sb3.training.session as T

    # a run "interrupted" half way: train half, keep only its checkpoint
    half = train(tiny(tmp_path, env_steps=4 * 4 * 16 * 2, checkpoint_freq=4 * 16))
    assert list_checkpoints(half["run_dir"])
    (Path(half["run_dir"]) / T.FINAL_MODEL).unlink()
    res = resume(half["run_dir"], env_steps=cfg.env_steps)
    assert res["status"] == "finished" and res["env_steps"] >= cfg.env_steps
    assert load_model(res["model_path"]).num_timesteps == res["timesteps"]
    assert res["model"].policy.optimizer.param_groups[1]["lr"] == pytest.approx(5e-4)


def _ctrl_c_at(at: int):
    """A callback pressing Ctrl-C (SIGINT to this process) at its ``at``-th step."""
    import os
    import signal

    from stable_baselines3.common.callbacks import BaseCallback

    class CtrlC(BaseCallback):
        def _on_step(self):
            if self.n_calls == at:
                os.kill(os.getpid(), signal.SIGINT)
            return True

    return CtrlC()


@pytest.mark.parametrize("checkpoint_freq", [0, 4 * 16])
def test_ctrl_c_checkpoints_at_the_next_iteration_and_resumes_to_the_uninterrupted_run(tmp_path, checkpoint_freq):
    rollout = 4 * 4 * 16  # timesteps per PPO iteration: 4 copies x 4 drones x 16 steps
    cfg = dict(env_steps=4 * 16 * 5, checkpoint_freq=checkpoint_freq)
    whole = train(tiny(tmp_path, "whole", **cfg))
    # Ctrl-C in the middle of the third rollout: training stops at the start of the fourth, with a checkpoint
    res = train(tiny(tmp_path, "cut", **cfg), callbacks=[_ctrl_c_at(2 * 16 + 5)])
    assert res["status"] == "interrupted" and res["env_steps"] == 3 * 64
    ckpts = [p for _, p in list_checkpoints(res["run_dir"])]
    for p in ckpts:  # named by the simulator steps, as the CLI counts them: SB3 timesteps / 4 drones
        assert p.name == f"model_{load_model(p).num_timesteps // 4}_env_steps.zip"
        assert load_model(p).num_timesteps % rollout == 0  # between two iterations
    assert load_model(ckpts[-1]).num_timesteps == 3 * rollout
    assert len(ckpts) == (3 if checkpoint_freq else 1)
    done = resume(res["run_dir"])
    assert done["status"] == "finished" and done["timesteps"] == whole["timesteps"]
    for a, b in zip(done["model"].policy.parameters(), whole["model"].policy.parameters(), strict=True):
        assert th.equal(a, b)


@pytest.mark.parametrize("env_steps", [100, 128])
def test_progress_bar_ends_at_the_steps_done(tmp_path, monkeypatch, env_steps):
    """SB3 trains whole rollouts (4 copies x 16 steps = 64 env steps): the bar's total is the steps done."""
    import fv_sb3.training.callbacks as C

    bars = []

    class Bar:
        def __init__(self, total, initial, unit):
            self.total, self.n, self.unit = total, initial, unit
            bars.append(self)

        def update(self, k):
            self.n += k

        def refresh(self):
            pass

        def close(self):
            pass

    monkeypatch.setattr(C, "tqdm", Bar)
    res = train(tiny(tmp_path, env_steps=env_steps, progress_bar=True))
    assert res["env_steps"] == 128
    assert [(b.n, b.total, b.unit) for b in bars] == [(128, 128, "env steps")]


def test_drone_actor_reads_only_its_local_features(tmp_path):
    model = train(tiny(tmp_path))["model"]
    actor = DroneActor.from_model(model, deterministic=True)
    obs = np.random.default_rng(0).normal(size=(6, 16 + 4 + 71)).astype(np.float32)
    with th.no_grad():
        ref = model.policy.get_distribution(th.as_tensor(obs)).distribution.logits.numpy()
    z = np.stack([actor.logits(o[:16]) for o in obs])
    assert np.allclose(z - z.max(1, keepdims=True), ref - ref.max(1, keepdims=True), atol=1e-5)
    with pytest.raises(ValueError, match="decentralized"):
        cppo = train(tiny(tmp_path, "cppo", method="cppo"))["model"]
        DroneActor.from_model(cppo)


def test_evaluation_protocol_runs_saved_models(tmp_path):
    from fv_sb3.evaluation.protocol import evaluate

    res = train(tiny(tmp_path))
    a = evaluate(policy_from_model(res["model_path"]), scenario="easy", episodes=2, seed=10_000)
    b = evaluate(policy_from_model(res["model_path"]), scenario="easy", episodes=2, seed=10_000)
    assert a["episode_reward_mean"] == b["episode_reward_mean"]  # sampling seeded by the episode seed


@pytest.mark.parametrize("cfg,match", [
    (dict(method="qmix"), "method='qmix' is not allowed; allowed: mappo, ippo, cppo, mappo_masked, mappo_lstm"),
    (dict(reward_mode="shared"), "reward_mode='shared'"),
    (dict(scenario="eazy"), "unknown scenario 'eazy'"),
    (dict(hyperparams={"n_epoch": 3}), "Did you mean 'n_epochs'"),
    (dict(hyperparams={"lr_schedule": "cosine"}), "lr_schedule='cosine' is not allowed; allowed: constant, linear"),
    (dict(eval_seed_base=2_000_000_000), "eval_seed_base"),
    (dict(env_steps=0), r"env_steps=0 is not allowed; allowed: an integer >= 1 or None \(YAML default\)"),
    (dict(seed=True), "seed=True is not allowed; allowed: an integer >= 0"),
    (dict(fast="yes"), "fast='yes' is not allowed; allowed: True or False"),
    (dict(backend="gym"), "backend='gym' is not allowed; allowed: native, supersuit"),
    (dict(env_overrides={"n_drone": 3}), "n_drone"),
])
def test_invalid_config_is_refused_before_any_work(tmp_path, cfg, match):
    with pytest.raises(ValueError, match=match):
        validate_config(TrainConfig(run_dir=str(tmp_path / "x"), **cfg))
    assert not (tmp_path / "x").exists()


def test_cli_smoke_and_help(tmp_path):
    out = preloaded.run([sys.executable, "experiments/train.py", "--help"], cwd=ROOT)
    assert "SB3's total_timesteps = env_steps x N" in out.stdout
    run = tmp_path / "cli"
    out = preloaded.run(
        [sys.executable, "experiments/train.py", "--method", "ippo", "--scenario", "easy", "--env-steps", "512",
         "--run-dir", str(run), "--n-envs", "2", "--hp", "n_steps=16", "--hp", "batch_size=64", "--eval-freq", "0",
         "--eval-episodes", "1", "--no-progress-bar"],
        cwd=ROOT, timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert (run / "final_model.zip").exists() and "--method ippo" in (run / "command.txt").read_text()


def test_short_training_on_easy_beats_random(tmp_path):
    """A real learning test: 30k env steps of MAPPO on `easy` against the random heuristic, same seeds."""
    from fv_sb3.evaluation.protocol import evaluate

    res = train(TrainConfig(method="mappo", scenario="easy", env_steps=30_000, seed=0, run_dir=str(tmp_path / "easy"),
                            eval_freq=0, eval_episodes=20, checkpoint_freq=0, progress_bar=False, tensorboard=False))
    rand = evaluate("random", scenario="easy", episodes=20, seed=10_000)
    learned = res["final_eval"]
    assert learned["episode_reward_mean"] > rand["episode_reward_mean"] + 2 * rand["episode_reward_std"] / np.sqrt(20)


def test_hyperparams_yaml_env_overrides_train_but_never_score(tmp_path):
    """best.yaml's tuned reward weights apply to training; evaluation keeps the default reward."""
    import yaml

    from fv_sb3.marl.saved_models import evaluation_overrides
    from fv_sb3.training.session import TrainConfig, resolve

    f = tmp_path / "best.yaml"
    f.write_text(yaml.safe_dump({"default": {"n_epochs": 3}, "env_overrides": {"reward_offload": 12.0, "n_drones": 3}}))
    cfg, hp = resolve(TrainConfig(method="mappo", hyperparams_file=str(f), env_overrides={"n_drones": 2}, run_dir=str(tmp_path)))
    assert hp.n_epochs == 3
    assert cfg.env_overrides == {"reward_offload": 12.0, "n_drones": 2}  # explicit options win over the file's
    assert evaluation_overrides(cfg.env_overrides) == {"n_drones": 2}
    f.write_text(yaml.safe_dump({"default": {}, "env_overrides": {"reward_ofload": 1.0}}))
    with pytest.raises(ValueError, match="reward_ofload"):
        resolve(TrainConfig(method="mappo", hyperparams_file=str(f), run_dir=str(tmp_path)))
