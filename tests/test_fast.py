"""The fast path (fv_sb3.marl.fast) against SB3's own loops and each piece against what it replaces, bit for bit;
and the process settings it changes, restored after ``learn`` and ``train``."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from test_train import TINY, tiny, tiny_model
from torch.nn import functional as F

from fv_sb3 import load_model
from fv_sb3.marl.algorithms import CTDEPPO, CTDEMaskablePPO
from fv_sb3.marl.fast import FastCTDEMaskablePPO, FastCTDEPPO, scripted
from fv_sb3.marl.fast.algorithms import _categorical, _entropy
from fv_sb3.marl.fast.mlp_grad import ReluMLP, clip_grad_norm_
from fv_sb3.marl.fast.ppo_grad import PPOLossGrad
from fv_sb3.marl.vec_env import make_vec_env
from fv_sb3.runtime import denormals_flushed, flush_denormal
from fv_sb3.training.model_builder import build_model
from fv_sb3.training.session import resolve, train


class Seen(BaseCallback):
    """What SB3's callbacks see during a run: steps, episode ends, truncations, rollouts."""

    def __init__(self) -> None:
        super().__init__()
        self.steps, self.dones, self.truncated, self.rollouts = 0, 0, 0, 0

    def _on_step(self) -> bool:
        self.steps += 1
        self.dones += int(np.sum(self.locals["dones"]))
        self.truncated += sum(bool(i.get("TimeLimit.truncated")) for i in self.locals["infos"])
        assert len(self.locals["infos"]) == len(self.locals["new_obs"]) == len(self.locals["actions"])
        return True

    def _on_rollout_end(self) -> None:
        self.rollouts += 1


STOCK = {"mappo": CTDEPPO, "cppo": CTDEPPO, "mappo_masked": CTDEMaskablePPO}
FAST = {"mappo": FastCTDEPPO, "cppo": FastCTDEPPO, "mappo_masked": FastCTDEMaskablePPO}


@pytest.mark.parametrize("method", ["mappo", "mappo_masked", "cppo"])
@pytest.mark.usefixtures("one_torch_thread")
def test_fast_path_learns_what_sb3s_own_loops_learn(tmp_path, method):
    """The fast classes against SB3's own ``collect_rollouts`` and ``train`` (the plain CTDE classes: SB3's
    PPO / MaskablePPO plus the two learning rates): the same actions, rollout buffer, logged losses and
    parameters, bit for bit. Settings both arms share: one torch thread, the same seeds and env copies,
    denormal flushing on (the fast ``learn`` sets it; the stock arm runs inside ``flush_denormal``), SB3's
    defaults for everything else (distribution validation on in the stock arm, torch's default Adam)."""
    models, seen, logs = [], [], []
    for fast in (True, False):
        # 4 copies x 16 steps x 8 rollouts; a time limit of 10 steps truncates episodes, so the
        # terminal-observation bootstrapping is compared too
        m, cfg = tiny_model(tmp_path, f"s{fast}", env_overrides={"max_steps": 10}, method=method, env_steps=4 * 16 * 8,
                            fast=fast)
        assert type(m) is (FAST if fast else STOCK)[method]
        assert not fast or m._fast_applicable()
        cb = Seen()
        with flush_denormal(True):
            m.learn(cfg.env_steps * 4, callback=cb)
        models.append(m)
        seen.append((cb.steps, cb.dones, cb.truncated, cb.rollouts))
        logs.append(dict(m.logger.name_to_value))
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


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("flushed_before", [True, False])
def test_train_restores_every_process_setting(tmp_path, fast, flushed_before):
    """After ``train()`` (which runs ``learn``), torch's threads, the denormal mode and distribution
    validation are what they were before, whatever they were; ``fast=False`` changes none of them
    even while it runs."""
    if not th.set_flush_denormal(True):
        pytest.skip("this CPU cannot flush denormals")
    seen: list[tuple[bool, int]] = []

    class Probe(BaseCallback):
        def _on_step(self) -> bool:
            seen.append((denormals_flushed(), th.get_num_threads()))
            return True

    threads, validate = th.get_num_threads(), th.distributions.Distribution._validate_args
    th.set_flush_denormal(flushed_before)
    try:
        th.set_num_threads(2)
        train(tiny(tmp_path, fast=fast, torch_threads=1), callbacks=[Probe()])
        assert denormals_flushed() is flushed_before
        assert th.get_num_threads() == 2
        assert th.distributions.Distribution._validate_args is validate
        assert seen and all(t == 1 for _, t in seen)  # TrainConfig.torch_threads inside the run
        assert all(f is (True if fast else flushed_before) for f, _ in seen)
    finally:
        th.set_flush_denormal(False)
        th.set_num_threads(threads)


def test_fast_false_uses_sb3s_plain_classes(tmp_path):
    cfg, hp = resolve(tiny(tmp_path, fast=False))
    m = build_model(cfg, hp, make_vec_env("easy", n_envs=2, seed=0))
    assert type(m) is CTDEPPO and not hasattr(m, "_fast_applicable")
    assert m.policy.optimizer.defaults.get("foreach") is None  # torch's default Adam


@pytest.mark.parametrize("hidden", [(128, 128), (64,), ()])
def test_relu_mlp_gives_autograds_outputs_and_gradients_bit_for_bit(hidden):
    """ReluMLP's forward and hand-written backward equal nn.Sequential + autograd exactly, and the
    flat-buffer gradient clipping equals torch.nn.utils.clip_grad_norm_."""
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
@pytest.mark.usefixtures("one_torch_thread")
def test_scripted_update_is_the_python_loop_bit_for_bit(tmp_path, batch_size, target_kl):
    """The TorchScript epoch (fv_sb3.marl.fast.scripted) learns and logs exactly what the Python loop does, with a
    last minibatch shorter than the others (256 = 2 x 96 + 64) and with early stopping on the KL."""

    def trained(on: bool):
        hp = dict(TINY, batch_size=batch_size, target_kl=target_kl)
        m, cfg = tiny_model(tmp_path, f"s{on}", env_steps=4 * 16 * 3, hyperparams=hp)
        m.scripted_update = on
        m.learn(cfg.env_steps * 4)
        assert m.scripted_update is on  # TorchScript did not fail
        return m, dict(m.logger.name_to_value)

    (a, log_a), (b, log_b) = trained(True), trained(False)
    assert "ppo_epoch" in scripted._compiled
    for x, y in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert th.equal(x, y)
    keys = [k for k in log_b if k.startswith("train/")]
    assert "train/approx_kl" in keys and all(log_a[k] == log_b[k] for k in keys), keys
    if target_kl is not None:
        assert log_a["train/n_updates"] < 3 * a.n_epochs  # the KL limit stopped epochs early


def test_scripted_update_falls_back_to_python_when_torchscript_fails(tmp_path, monkeypatch):
    from fv_sb3.marl.fast import algorithms

    def broken(name):
        raise RuntimeError("no TorchScript here")

    monkeypatch.setattr(algorithms, "compiled", broken)
    with pytest.warns(RuntimeWarning, match="scripted_update off"):
        res = train(tiny(tmp_path))
    assert res["status"] == "finished" and res["model"].scripted_update is False


@pytest.mark.parametrize("method", ["mappo", "ippo"])
def test_flat_adam_is_torch_adam_bit_for_bit(tmp_path, method):
    """FlatAdam (one flat buffer per parameter group) leaves exactly torch.optim.Adam's parameters and
    optimizer state, and keeps doing so after a save and a load."""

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
        m = load_model(tmp_path / "flat.zip", env=make_vec_env("easy", n_envs=4, seed=1), fast=True)
        m.flat_adam = use_flat
        m.learn(4 * 16 * 4 * 2, reset_num_timesteps=False)
        models.append(m)
    for a, b in zip(models[0].policy.parameters(), models[1].policy.parameters(), strict=True):
        assert th.equal(a, b)


def test_learn_flushes_denormals_only_while_it_runs(tmp_path):
    """With flush_denormal (the default) a denormal float computes as 0 inside learn(), and as itself
    again afterwards; flush_denormal=False keeps denormals inside learn() too."""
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
