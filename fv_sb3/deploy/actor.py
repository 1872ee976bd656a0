"""What one drone carries for a MAPPO or IPPO policy, with numpy alone (no SB3, no torch, no other drone's data).

:class:`DroneActor` holds the actor MLP's weights as numpy arrays and acts from the drone's 16 local
features; :meth:`DroneActor.from_model` takes them from a trained policy (the caller has torch then; this
module never imports it). :func:`sample_actions` draws one action per row of probabilities from a numpy
generator, as :class:`fv_sb3.deploy.model_policy.ModelPolicy` and :class:`fv_sb3.deploy.onnx_policy.OnnxPolicy`
sample.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["DroneActor", "sample_actions"]


class DroneActor:
    """A MAPPO / IPPO actor for one drone: ``act(local_obs)`` from the drone's 16 local features.

    :param weights: ``[(W, b), ...]`` of the actor's linear layers, ReLU between them; the last pair
        is the action head (logits)
    :param deterministic: take the most likely action instead of sampling
    :param seed: seed of the sampling generator
    """

    def __init__(self, weights: list[tuple[np.ndarray, np.ndarray]], deterministic: bool = False, seed: int | None = None):
        self.weights = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in weights]
        self.deterministic = deterministic
        self.rng = np.random.default_rng(seed)

    @classmethod
    def from_model(cls, model: Any, deterministic: bool = False, seed: int | None = None) -> DroneActor:
        policy = model.policy if hasattr(model, "policy") else model
        if getattr(policy, "ctde_mode", None) not in ("mappo", "ippo"):
            raise ValueError(
                f"a DroneActor needs a decentralized policy (ctde_mode mappo or ippo), got "
                f"{getattr(policy, 'ctde_mode', type(policy).__name__)!r}: CPPO's actor reads the global state"
            )
        # the actor's linear layers are the modules with weights (the activations have none): no torch import here
        linears = [m for m in policy.mlp_extractor.policy_net if hasattr(m, "weight")] + [policy.action_net]
        weights = [(m.weight.detach().cpu().numpy().T, m.bias.detach().cpu().numpy()) for m in linears]
        return cls(weights, deterministic, seed)

    def logits(self, local_obs: np.ndarray) -> np.ndarray:
        x = np.asarray(local_obs, np.float64)[..., : self.weights[0][0].shape[0]]  # the 16 local features
        for i, (w, b) in enumerate(self.weights):
            x = x @ w + b
            if i < len(self.weights) - 1:
                x = np.maximum(x, 0.0)
        return x

    def act(self, local_obs: np.ndarray) -> int:
        z = self.logits(local_obs)
        if self.deterministic:
            return int(np.argmax(z))
        p = np.exp(z - z.max())
        return int(self.rng.choice(len(p), p=p / p.sum()))


def _sample(probs: np.ndarray, rng: np.random.Generator, deterministic: bool) -> np.ndarray:
    if deterministic:
        return probs.argmax(axis=-1)
    u = rng.random((probs.shape[0], 1))
    return (probs.cumsum(axis=-1) < u).sum(axis=-1).clip(max=probs.shape[-1] - 1)


def sample_actions(probs: np.ndarray, rng: np.random.Generator, deterministic: bool) -> np.ndarray:
    """One action per row of ``probs``: the most likely one, or drawn by inverse CDF from one uniform each."""
    if deterministic:
        return probs.argmax(axis=-1)
    u = rng.random((probs.shape[0], 1))
    return (probs.cumsum(axis=-1) < u).sum(axis=-1).clip(max=probs.shape[-1] - 1)
