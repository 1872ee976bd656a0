"""The SB3 model of a training config: the algorithm of its method (fast path or plain SB3), its CTDE policy and
the hyperparameters, marked with the env settings it is trained on."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from stable_baselines3.common.utils import LinearSchedule

from fv_sb3.env.obs_options import extra_dim
from fv_sb3.marl.hyperparams import Hyperparams
from fv_sb3.marl.method_spec import algorithm_name, load_method_spec
from fv_sb3.marl.saved_models import METHOD_CLASSES, METHODS, algorithm_class, obs_layout_of

if TYPE_CHECKING:
    from fv_sb3.training.session import TrainConfig

__all__ = ["build_model"]


def build_model(cfg: TrainConfig, hp: Hyperparams, env):
    """The SB3 algorithm for ``cfg.method`` on ``env`` with ``hp`` (the fast path's class unless
    ``cfg.fast`` is False); it carries the env settings it is trained on (``fv_*`` attributes, see
    :mod:`fv_sb3.marl.saved_models`), saved with it. A method of the user's own (``package.module:factory``,
    :mod:`fv_sb3.marl.method_spec`) is made by its factory from ``cfg.hyperparams``, its resolved YAML."""
    if cfg.method not in METHODS:
        return _mark(cfg, env, _custom_model(cfg, hp, env), "ctde")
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
    return _mark(cfg, env, model, obs_layout_of(cfg.method))


def _mark(cfg: TrainConfig, env, model, obs_layout: str):
    """``model`` marked with the env settings it is trained on."""
    model.fv_method = cfg.method
    model.fv_scenario = cfg.scenario
    model.fv_env_overrides = dict(cfg.env_overrides)
    model.fv_n_drones = int(env.num_envs // cfg.n_envs)
    model.fv_obs_layout = obs_layout
    return model


def _custom_model(cfg: TrainConfig, hp: Hyperparams, env):
    """The model a custom method's factory makes, checked: an SB3 algorithm on ``env`` with the YAML's rollout."""
    spec = load_method_spec(cfg.method)
    model = spec.factory(env, dict(cfg.hyperparams), cfg.seed, device=cfg.device, verbose=cfg.verbose)
    missing = [a for a in ("learn", "save", "load", "policy", "n_steps", "num_timesteps") if not hasattr(model, a)]
    if missing:
        raise ValueError(f"--method {cfg.method!r}: the factory returned a {type(model).__name__}, not an SB3 on-policy "
                         f"algorithm (no {', '.join(missing)}); return e.g. stable_baselines3.A2C(...)")
    if int(model.n_steps) != int(hp.n_steps) or getattr(model, "env", None) is None or model.env.num_envs != env.num_envs:
        raise ValueError(f"--method {cfg.method!r}: the factory's model must train on the env it is given, with "
                         f"n_steps={hp.n_steps} from the YAML (it has n_steps={model.n_steps})")
    model.fv_algorithm = algorithm_name(model)
    return model
