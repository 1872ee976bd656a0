"""A learned method of your own for FieldVision-SB3 (docs/extend.md): A2C with the suite's CTDE policy.

    PYTHONPATH=. python experiments/train.py --method examples.methods:a2c --env-steps 256 --run-dir runs/a2c_s0
    PYTHONPATH=. python experiments/ablation.py --quick --methods mappo,examples.methods:a2c --out runs/extend

The factory takes the suite's VecEnv, the method's hyperparameters (``examples/a2c.yml``: the YAML beside
this module named after the method) and the run seed, and returns an SB3 algorithm. Its actor reads each
drone's local features and its critic the global state (``ctde_mode="mappo"``), as MAPPO's; the update is
A2C's (one gradient step per rollout, no clipping).
"""

from __future__ import annotations

from typing import Any

from stable_baselines3 import A2C

from fv_sb3.marl.policies import CTDEActorCriticPolicy


def a2c(env: Any, hyperparams: dict[str, Any], seed: int, device: str = "cpu", verbose: int = 0) -> A2C:
    """A2C on ``env`` with the CTDE actor-critic; ``hyperparams`` holds every key of ``examples/a2c.yml``."""
    hp = hyperparams
    return A2C(
        CTDEActorCriticPolicy,
        env,
        learning_rate=hp["learning_rate"],
        n_steps=hp["n_steps"],  # the rollout the suite counts with: the YAML's n_steps
        gamma=hp["gamma"],
        gae_lambda=hp["gae_lambda"],
        ent_coef=hp["ent_coef"],
        vf_coef=hp["vf_coef"],
        max_grad_norm=hp["max_grad_norm"],
        policy_kwargs=dict(ctde_mode="mappo", critic_lr_scale=1.0, actor_net=hp["actor_net"], critic_net=hp["critic_net"]),
        seed=seed,
        device=device,
        verbose=verbose,
    )
