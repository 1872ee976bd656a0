"""The SB3 model of a training config: the algorithm of its method (fast path or plain SB3), its CTDE policy and
the hyperparameters, marked with the env settings it is trained on."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from stable_baselines3.common.utils import LinearSchedule

from fv_sb3.env.obs_options import extra_dim
from fv_sb3.marl.hyperparams import Hyperparams
from fv_sb3.marl.saved_models import METHOD_CLASSES, algorithm_class, obs_layout_of

if TYPE_CHECKING:
    from fv_sb3.training.session import TrainConfig

__all__ = ["build_model"]


def build_model(cfg: TrainConfig, hp: Hyperparams, env):
    """The SB3 algorithm for ``cfg.method`` on ``env`` with ``hp`` (the fast path's class unless
    ``cfg.fast`` is False); it carries the env settings it is trained on (``fv_*`` attributes, see
    :mod:`fv_sb3.marl.saved_models`), saved with it."""
    algo_cls = algorithm_class(cfg.method, cfg.fast)
    _, policy_cls, mode = METHOD_CLASSES[cfg.method]
    lr: Any = hp.actor_lr
    if hp.lr_schedule == "linear":
        lr = LinearSchedule(hp.actor_lr, 0.0, 1.0)
    policy_kwargs: dict[str, Any] = dict(
        ctde_mode=mode,
        critic_lr_scale=hp.critic_lr / hp.actor_lr,
        normalize_value=hp.normalize_value,
        actor_net=list(hp.actor_net),
        critic_net=list(hp.critic_net),
        ortho_init=hp.ortho_init,
    )
    if cfg.method == "mappo_lstm":
        policy_kwargs["lstm_hidden_size"] = hp.lstm_hidden_size
    n_drones = int(env.num_envs // cfg.n_envs)
    obs_extra = extra_dim(env.get_attr("config", [0])[0]) if env.has_attr("config") else 0
    if obs_extra:  # the observation options' features in each drone's local part (fv_sb3.env.obs_options)
        policy_kwargs["obs_extra"] = obs_extra
    model = algo_cls(
        policy_cls,
        env,
        learning_rate=lr,
        n_steps=hp.n_steps,
        batch_size=hp.batch_size,
        n_epochs=hp.n_epochs,
        gamma=hp.gamma,
        gae_lambda=hp.gae_lambda,
        clip_range=hp.clip_range,
        ent_coef=hp.ent_coef,
        vf_coef=hp.vf_coef,
        max_grad_norm=hp.max_grad_norm,
        normalize_advantage=hp.normalize_advantage,
        target_kl=hp.target_kl,
        policy_kwargs=policy_kwargs,
        tensorboard_log=None,
        seed=cfg.seed,
        device=cfg.device,
        verbose=cfg.verbose,
    )
    model.fv_method = cfg.method
    model.fv_scenario = cfg.scenario
    model.fv_env_overrides = dict(cfg.env_overrides)
    model.fv_n_drones = n_drones
    model.fv_obs_layout = obs_layout_of(cfg.method)
    return model
