"""Training API: reproducibility, save / load / resume, decentralized execution, a real learning test."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch as th

from fv_sb3 import load_model
from fv_sb3.deploy import DroneActor, policy_from_model
from fv_sb3.train import TrainConfig, resume, train, validate_config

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
    from fv_sb3.train import build_model, resolve
    from fv_sb3.vec_env import make_vec_env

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
    import fv_sb3.train as T

    # a run "interrupted" half way: train half, keep only its checkpoint
    half = train(tiny(tmp_path, env_steps=4 * 4 * 16 * 2, checkpoint_freq=4 * 16))
    ckpts = sorted((Path(half["run_dir"]) / "checkpoints").glob("model_*_env_steps.zip"))
    assert ckpts
    (Path(half["run_dir"]) / T.FINAL_MODEL).unlink()
    res = resume(half["run_dir"], env_steps=cfg.env_steps)
    assert res["status"] == "finished" and res["env_steps"] >= cfg.env_steps
    assert load_model(res["model_path"]).num_timesteps == res["timesteps"]
    assert res["model"].policy.optimizer.param_groups[1]["lr"] == pytest.approx(5e-4)


def _interrupt_at(at: int):
    """A callback raising KeyboardInterrupt (Ctrl-C) at its ``at``-th step."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self):
            if self.n_calls == at:
                raise KeyboardInterrupt
            return True

    return Interrupt()


@pytest.mark.parametrize("checkpoint_freq", [0, 4 * 16])
def test_ctrl_c_checkpoint_resumes_to_the_uninterrupted_run(tmp_path, checkpoint_freq):
    rollout = 4 * 4 * 16  # timesteps per PPO iteration: 4 copies x 4 drones x 16 steps
    cfg = dict(env_steps=4 * 16 * 5, checkpoint_freq=checkpoint_freq)
    whole = train(tiny(tmp_path, "whole", **cfg))
    # Ctrl-C in the middle of the third rollout
    res = train(tiny(tmp_path, "cut", **cfg), callbacks=[_interrupt_at(2 * 16 + 5)])
    assert res["status"] == "interrupted"
    ckpts = sorted((Path(res["run_dir"]) / "checkpoints").glob("model_*_env_steps.zip"), key=lambda p: int(p.name.split("_")[1]))
    assert ckpts
    for p in ckpts:  # named by the simulator steps, as the CLI counts them: SB3 timesteps / 4 drones
        assert p.name == f"model_{load_model(p).num_timesteps // 4}_env_steps.zip"
    # the checkpoint counts the two rollouts trained on, not the one cut short
    assert load_model(ckpts[-1]).num_timesteps == 2 * rollout
    if checkpoint_freq:  # periodic checkpoints fall between iterations too
        assert all(load_model(p).num_timesteps % rollout == 0 for p in ckpts)
    done = resume(res["run_dir"])
    assert done["status"] == "finished"
    assert done["timesteps"] == whole["timesteps"]  # the same iterations as the uninterrupted run


@pytest.mark.parametrize("env_steps", [100, 128])
def test_progress_bar_ends_at_the_steps_done(tmp_path, monkeypatch, env_steps):
    """SB3 trains whole rollouts (4 copies x 16 steps = 64 env steps): the bar's total is the steps done."""
    import fv_sb3.callbacks as C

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
    from fv_sb3.evaluation import evaluate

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
    (dict(env_overrides={"n_drone": 3}), "n_drone"),
])
def test_invalid_config_is_refused_before_any_work(tmp_path, cfg, match):
    with pytest.raises(ValueError, match=match):
        validate_config(TrainConfig(run_dir=str(tmp_path / "x"), **cfg))
    assert not (tmp_path / "x").exists()


def test_cli_smoke_and_help(tmp_path):
    out = subprocess.run([sys.executable, "experiments/train.py", "--help"], cwd=ROOT, capture_output=True, text=True)
    assert "SB3's total_timesteps = env_steps x N" in out.stdout
    run = tmp_path / "cli"
    out = subprocess.run(
        [sys.executable, "experiments/train.py", "--method", "ippo", "--scenario", "easy", "--env-steps", "512",
         "--run-dir", str(run), "--n-envs", "2", "--hp", "n_steps=16", "--hp", "batch_size=64", "--eval-freq", "0",
         "--eval-episodes", "1", "--no-progress-bar"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert (run / "final_model.zip").exists() and "--method ippo" in (run / "command.txt").read_text()


def test_short_training_on_easy_beats_random(tmp_path):
    """A real learning test: 30k env steps of MAPPO on `easy` against the random heuristic, same seeds."""
    from fv_sb3.evaluation import evaluate

    res = train(TrainConfig(method="mappo", scenario="easy", env_steps=30_000, seed=0, run_dir=str(tmp_path / "easy"),
                            eval_freq=0, eval_episodes=20, checkpoint_freq=0, progress_bar=False, tensorboard=False))
    rand = evaluate("random", scenario="easy", episodes=20, seed=10_000)
    learned = res["final_eval"]
    assert learned["episode_reward_mean"] > rand["episode_reward_mean"] + 2 * rand["episode_reward_std"] / np.sqrt(20)


def _train_tiny(tmp_path, method, fast, seen_cls, seen, logs):
    # 4 copies x 16 steps x 8 rollouts = 128 steps per copy; a time limit of 10 steps truncates episodes,
    # so the terminal-observation bootstrapping is compared too
    m, cfg = tiny_model(tmp_path, f"s{fast}", env_overrides={"max_steps": 10}, method=method, env_steps=4 * 16 * 8,
                        fast=fast)
    if not fast:
        m.validate_distribution_args = True
        for g in m.policy.optimizer.param_groups:
            g["foreach"] = None
    assert m._fast_applicable() is fast
    cb = seen_cls()
    m.learn(cfg.env_steps * 4, callback=cb)
    seen.append((cb.steps, cb.dones, cb.truncated, cb.rollouts))
    logs.append(dict(m.logger.name_to_value))
    return m


@pytest.mark.parametrize("method", ["mappo", "mappo_masked", "cppo"])
@pytest.mark.usefixtures("one_torch_thread")  # SB3-STACK.md trap 12: 2 threads make these small updates 10x slower here
def test_speed_switches_do_not_change_what_is_learned(tmp_path, method):
    """The fast path (FastOnPolicyMixin rollouts and updates, Adam foreach, no distribution checks) learns
    exactly what stock SB3 learns: same actions, rollout buffer, logged losses and parameters."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Seen(BaseCallback):
        def __init__(self):
            super().__init__()
            self.steps, self.dones, self.truncated, self.rollouts = 0, 0, 0, 0

        def _on_step(self):
            self.steps += 1
            self.dones += int(np.sum(self.locals["dones"]))
            self.truncated += sum(bool(i.get("TimeLimit.truncated")) for i in self.locals["infos"])
            assert len(self.locals["infos"]) == len(self.locals["new_obs"]) == len(self.locals["actions"])
            return True

        def _on_rollout_end(self):
            self.rollouts += 1

    models, seen, logs = [], [], []
    for fast in (True, False):
        models.append(_train_tiny(tmp_path, method, fast, Seen, seen, logs))
    assert seen[0] == seen[1] and seen[0][2] > 0  # timeout bootstrapping was exercised
    fast_m, stock_m = models
    assert len(fast_m.ep_info_buffer) == len(stock_m.ep_info_buffer) > 0
    for name in ("observations", "actions", "rewards", "returns", "advantages", "log_probs"):
        assert np.allclose(getattr(fast_m.rollout_buffer, name), getattr(stock_m.rollout_buffer, name), atol=1e-6), name
    for k in ("train/value_loss", "train/policy_gradient_loss", "train/entropy_loss", "train/approx_kl",
              "train/clip_fraction", "train/loss", "train/explained_variance", "train/n_updates"):
        assert logs[0][k] == pytest.approx(logs[1][k], rel=1e-5, abs=1e-7), k
    for a, b in zip(fast_m.policy.parameters(), stock_m.policy.parameters(), strict=True):
        assert th.equal(a, b)  # bit for bit


def test_hyperparams_yaml_env_overrides_train_but_never_score(tmp_path):
    """best.yaml's tuned reward weights apply to training; evaluation keeps the default reward."""
    import yaml

    from fv_sb3.train import TrainConfig, evaluation_overrides, resolve

    f = tmp_path / "best.yaml"
    f.write_text(yaml.safe_dump({"default": {"n_epochs": 3}, "env_overrides": {"reward_offload": 12.0, "n_drones": 3}}))
    cfg, hp = resolve(TrainConfig(method="mappo", hyperparams_file=str(f), env_overrides={"n_drones": 2}, run_dir=str(tmp_path)))
    assert hp.n_epochs == 3
    assert cfg.env_overrides == {"reward_offload": 12.0, "n_drones": 2}  # explicit options win over the file's
    assert evaluation_overrides(cfg.env_overrides) == {"n_drones": 2}
    f.write_text(yaml.safe_dump({"default": {}, "env_overrides": {"reward_ofload": 1.0}}))
    with pytest.raises(ValueError, match="reward_ofload"):
        resolve(TrainConfig(method="mappo", hyperparams_file=str(f), run_dir=str(tmp_path)))


@pytest.mark.parametrize("hidden", [(128, 128), (64,), ()])
def test_relu_mlp_gives_autograds_outputs_and_gradients_bit_for_bit(hidden):
    """ReluMLP's forward and hand-written backward equal nn.Sequential + autograd exactly, and the
    flat-buffer gradient clipping equals torch.nn.utils.clip_grad_norm_."""
    from fv_sb3.mlp_grad import ReluMLP, clip_grad_norm_

    th.manual_seed(0)
    layers, d = [], 75
    for h in hidden:
        layers += [th.nn.Linear(d, h), th.nn.ReLU()]
        d = h
    body, head = th.nn.Sequential(*layers), th.nn.Linear(d, 3)
    params = [*body.parameters(), *head.parameters()]
    x, w = th.randn(256, 90)[:, 5:80], th.randn(256, 3)  # a strided slice, as the CTDE observation's
    assert ReluMLP.supported(body, head) and not ReluMLP.supported(th.nn.Sequential(th.nn.Linear(75, 8), th.nn.Tanh()), head)

    out_ref = head(body(x))
    (out_ref.log_softmax(-1) * w).sum().backward()
    ref_grads = [p.grad.clone() for p in params]
    for p in params:
        p.grad = None
    mlp = ReluMLP(body, head)
    with th.no_grad():
        out, inputs = mlp.forward(x)
    assert th.equal(out, out_ref)
    out.requires_grad_()
    (g,) = th.autograd.grad((out.log_softmax(-1) * w).sum(), out)
    mlp.backward(g, inputs)
    for p, ref in zip(params, ref_grads, strict=True):
        assert th.equal(p.grad, ref)

    flat = th.cat([p.grad.flatten() for p in params])
    views, off = [], 0
    for p in params:
        views.append(flat[off : off + p.numel()].view_as(p))
        off += p.numel()
    clipped_ref = [r.clone() for r in ref_grads]
    for r, p in zip(clipped_ref, params, strict=True):
        p.grad = r
    norm_ref = th.nn.utils.clip_grad_norm_(params, 0.01)
    norm = clip_grad_norm_(views, 0.01, [flat])
    assert th.equal(norm, norm_ref) and norm > 0.01
    for v, r in zip(views, clipped_ref, strict=True):
        assert th.equal(v, r)


@pytest.mark.parametrize("n", [256, 77])
def test_ppo_loss_gradient_by_hand_is_autograds_bit_for_bit(n):
    """PPOLossGrad's loss and d loss / d (logits, values) equal autograd's on SB3's loss exactly, over
    minibatches with clipped, unclipped and exactly-1 ratios and saturated logits."""
    from torch.nn import functional as F

    from fv_sb3.algorithms import _categorical, _entropy
    from fv_sb3.ppo_grad import PPOLossGrad

    clip, ent_coef, vf_coef = 0.2, 0.02, 0.5
    head = PPOLossGrad(clip, ent_coef, vf_coef)
    for seed in range(40):
        g = th.Generator().manual_seed(seed)
        raw = th.randn(n, 3, generator=g) * (1 + seed % 5)
        raw[: seed % 4] = th.tensor([50.0, -40.0, 0.0])
        values, returns = th.randn(n, 1, generator=g), th.randn(n, generator=g) * 5
        actions = th.randint(0, 3, (n,), generator=g)
        adv = th.randn(n, generator=g)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        with th.no_grad():
            old = _categorical(raw).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        old[n // 3 :] += th.randn(n - n // 3, generator=g) * 0.2  # a third of the ratios exactly 1

        r, v = raw.clone().requires_grad_(), values.clone().requires_grad_()
        logits = _categorical(r, None)
        ratio = th.exp(logits.gather(-1, actions.unsqueeze(-1)).squeeze(-1) - old)
        policy_loss = -th.min(adv * ratio, adv * th.clamp(ratio, 1 - clip, 1 + clip)).mean()
        entropy_loss = -th.mean(_entropy(logits, th.softmax(logits, -1), None))
        loss = policy_loss + ent_coef * entropy_loss + vf_coef * F.mse_loss(returns, v.flatten())
        grad_logits, grad_values = th.autograd.grad(loss, (r, v))

        out = head(raw, values, actions, adv, old, returns)
        assert th.equal(out["loss"], loss.detach()) and th.equal(out["ratio"], ratio.detach())
        assert th.equal(out["grad_logits"], grad_logits), seed
        assert th.equal(out["grad_values"], grad_values), seed


@pytest.mark.filterwarnings("ignore:You have specified a mini-batch size")
@pytest.mark.parametrize("batch_size, target_kl", [(96, None), (64, 1e-7)])
@pytest.mark.usefixtures("one_torch_thread")  # as training runs: the one-pass Adam kernel needs it
def test_scripted_update_is_the_python_loop_bit_for_bit(tmp_path, monkeypatch, batch_size, target_kl):
    """The TorchScript epoch (fv_sb3.scripted, with fv_sb3.fused_adam's kernel where it is available)
    learns and logs exactly what the Python loop does, with a last minibatch shorter than the others
    (256 = 2 x 96 + 64) and with early stopping on the KL."""
    from test_fused_adam import HAVE_TOOLS

    from fv_sb3 import fused_adam, scripted

    kernel_calls = []
    run = fused_adam._run
    monkeypatch.setattr(fused_adam, "_run", lambda fn, params, *a: kernel_calls.append(params[0].numel()) or run(fn, params, *a))

    def trained(on: bool):
        hp = dict(TINY, batch_size=batch_size, target_kl=target_kl)
        m, cfg = tiny_model(tmp_path, f"s{on}", env_steps=4 * 16 * 3, hyperparams=hp)
        m.scripted_update = on
        m.learn(cfg.env_steps * 4)
        assert m.scripted_update is on  # TorchScript did not fail
        return m, dict(m.logger.name_to_value)

    (a, log_a), (b, log_b) = trained(True), trained(False)
    assert "ppo_epoch" in scripted._compiled
    actor_size = sum(p.numel() for p in a.policy.optimizer.param_groups[0]["params"])
    assert actor_size in kernel_calls or not HAVE_TOOLS  # the kernel ran on the model's buffers, not only in its check
    for x, y in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert th.equal(x, y)
    keys = [k for k in log_b if k.startswith("train/")]
    assert "train/approx_kl" in keys and all(log_a[k] == log_b[k] for k in keys), keys
    if target_kl is not None:
        assert log_a["train/n_updates"] < 3 * a.n_epochs  # the KL limit stopped epochs early


def test_scripted_update_falls_back_to_python_when_torchscript_fails(tmp_path, monkeypatch):
    from fv_sb3 import scripted

    def broken(name):
        raise RuntimeError("no TorchScript here")

    monkeypatch.setattr(scripted, "compiled", broken)
    with pytest.warns(RuntimeWarning, match="scripted_update off"):
        res = train(tiny(tmp_path))
    assert res["status"] == "finished" and res["model"].scripted_update is False


@pytest.mark.parametrize("method", ["mappo", "ippo"])
def test_flat_adam_is_torch_adam_bit_for_bit(tmp_path, method):
    """FlatAdam (one flat buffer per parameter group) leaves exactly torch.optim.Adam's parameters and
    optimizer state, and keeps doing so after a save and a load."""
    from fv_sb3.vec_env import make_vec_env

    def trained(flat: bool, name: str):
        m, cfg = tiny_model(tmp_path, name, method=method, env_steps=4 * 16 * 4, hyperparams=dict(TINY, n_epochs=2))
        m.flat_adam = flat
        m.learn(cfg.env_steps * 4)
        assert (m.__dict__.get("_flat_adam_driver") is not None) is flat
        return m

    flat, ref = trained(True, "flat"), trained(False, "ref")
    for a, b in zip(flat.policy.parameters(), ref.policy.parameters(), strict=True):
        assert th.equal(a, b)
    sa, sb = flat.policy.optimizer.state_dict()["state"], ref.policy.optimizer.state_dict()["state"]
    assert sa.keys() == sb.keys()
    for k in sa:
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert th.equal(sa[k][name], sb[k][name]), (k, name)
    # the saved optimizer state reloads into both paths, which go on identically
    flat.save(tmp_path / "flat.zip")
    models = []
    for use_flat in (True, False):
        m = load_model(tmp_path / "flat.zip", env=make_vec_env("easy", n_envs=4, seed=1))
        m.flat_adam = use_flat
        m.learn(4 * 16 * 4 * 2, reset_num_timesteps=False)
        models.append(m)
    for a, b in zip(models[0].policy.parameters(), models[1].policy.parameters(), strict=True):
        assert th.equal(a, b)


def test_learn_flushes_denormals_only_while_it_runs(tmp_path):
    """With flush_denormal (the default) a denormal float computes as 0 inside learn(), and as itself
    again afterwards; flush_denormal=False keeps denormals inside learn() too."""
    from stable_baselines3.common.callbacks import BaseCallback


    if not th.set_flush_denormal(True):
        pytest.skip("this CPU cannot flush denormals")
    th.set_flush_denormal(False)
    denormal = th.tensor(1e-39)

    class Probe(BaseCallback):
        def __init__(self):
            super().__init__()
            self.seen: list[float] = []

        def _on_step(self):
            self.seen.append((denormal * 1.0).item())
            return True

    for flush in (True, False):
        m, cfg = tiny_model(tmp_path, f"f{flush}", env_steps=4 * 16)
        m.flush_denormal = flush
        probe = Probe()
        m.learn(cfg.env_steps * 4, callback=probe)
        assert probe.seen and all((x == 0.0) is flush for x in probe.seen)
        assert (denormal * 1.0).item() > 0.0


def test_batched_values_are_used_only_where_they_give_the_per_step_floats(tmp_path, monkeypatch):
    """One critic pass over the rollout replaces the per-step passes only if the first rollout of that
    shape gave the same floats both ways (a BLAS may round a product by its number of rows)."""
    from fv_sb3.algorithms import FastOnPolicyMixin

    def rollout_values(batched: bool, row_dependent: bool):
        monkeypatch.setattr(FastOnPolicyMixin, "_batched_exact", {})
        m, cfg = tiny_model(tmp_path, f"b{batched}{row_dependent}")
        m.batched_values = batched
        if row_dependent:  # a critic whose rounding changes with the rows of the product
            exact = m._rollout_values
            m._rollout_values = lambda obs: exact(obs) + (1e-3 if obs.shape[0] > m.env.num_envs else 0.0)
        m.learn(m.n_steps * m.env.num_envs)
        return m.rollout_buffer.values.copy(), dict(FastOnPolicyMixin._batched_exact)

    per_step, _ = rollout_values(False, False)
    batched, probes = rollout_values(True, False)
    assert np.array_equal(batched, per_step) and len(probes) == 1  # batched or not, as this machine's BLAS allows
    guarded, probes = rollout_values(True, True)
    assert list(probes.values()) == [False] and np.array_equal(guarded, per_step)
