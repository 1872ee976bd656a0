"""Training API of FieldVision-SB3: MAPPO, Single-Agent PPO (IPPO), Centralized PPO and two sb3-contrib variants.

>>> from fv_sb3.train import TrainConfig, train
>>> result = train(TrainConfig(method="mappo", scenario="network_aware", env_steps=200_000, seed=0,
...                            run_dir="runs/mappo_s0"))

Methods (:data:`METHODS`): ``mappo``, ``ippo``, ``cppo`` (:class:`~fv_sb3.algorithms.CTDEPPO`),
``mappo_masked`` (``MaskablePPO``), ``mappo_lstm`` (``RecurrentPPO``); hyperparameters come from
``fv_sb3/hyperparams/<method>.yml`` (a ``default:`` block and optional per-scenario blocks), which a
``hyperparams_file`` replaces and ``hyperparams`` overrides key by key; the schema is
:mod:`fv_sb3.hyperparams` (its names are importable from here too).

Counting. ``env_steps`` counts simulator steps (all drones of one env copy act once), summed over the
``n_envs`` copies. SB3 counts one timestep per drone slot, so ``total_timesteps = env_steps * N``
(N drones), rounded up by SB3 to whole rollouts of ``n_envs * N * n_steps`` (the progress bar's
total and ``result['env_steps']`` are the steps done, :func:`planned_env_steps`). The paper's budget,
200k env steps with 4 drones, is 800k SB3 timesteps, 196 rollouts of 8 x 4 x 128.

Seeds. Training episodes of a run with seed ``s`` use env seeds ``1e9 * (s + 1) + 1e6 * copy + k``
(:func:`fv_sb3.env.layout.train_episode_seed`); torch and the SB3 sampler are seeded with ``s``.
Held-out evaluation uses env seeds ``eval_seed_base + i`` (default 10_000 + i), the heuristics'
protocol ``42 + i``: both below 1e9, so never a training episode. ``eval_seed_base`` must be below
1e9 - ``eval_episodes`` (checked).

Run folder (``run_dir``): ``config.yml`` (this config and the resolved hyperparameters),
``command.txt``, ``versions.json``, ``progress.csv`` and TensorBoard events, ``eval.csv``,
``checkpoints/model_<env_steps>_env_steps.zip`` (periodic and on Ctrl-C, named by the simulator
steps trained on), ``best_model.zip`` (best held-out reward), ``final_model.zip`` and ``result.json``. :func:`resume` continues from the newest checkpoint.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import TensorBoardOutputFormat, configure
from stable_baselines3.common.utils import LinearSchedule

from fv_sb3.callbacks import EnvStepsProgressBar, HeldOutEvalCallback, KPICallback
from fv_sb3.deploy import policy_from_model
from fv_sb3.env import make_config
from fv_sb3.evaluation import evaluate
from fv_sb3.hyperparams import (
    HYPERPARAM_KEYS,
    HYPERPARAMS_DIR,
    LR_SCHEDULES,
    REWARD_MODES,
    Hyperparams,
    _bad,
    _validate_hyperparams,
    load_env_overrides,
    load_hyperparams,
)
from fv_sb3.io import atomic_path
from fv_sb3.models import (
    METHOD_CLASSES,
    METHODS,
    algorithm_class,
    evaluation_overrides,
    load_model,
    obs_layout_of,
)
from fv_sb3.run_folder import append_command, write_config, write_result, write_versions
from fv_sb3.runtime import torch_threads
from fv_sb3.vec_env import BACKENDS, make_vec_env

FINAL_MODEL = "final_model.zip"
CHECKPOINT_RE = re.compile(r"^model_(\d+)_env_steps\.zip$")


def checkpoint_name(env_steps: int) -> str:
    """File name of the checkpoint taken after ``env_steps`` simulator steps: ``model_<env_steps>_env_steps.zip``."""
    return f"model_{int(env_steps)}_env_steps.zip"


# ---- the training config -----------------------------------------------------------------------


@dataclass
class TrainConfig:
    """One training run. ``None`` fields take the method's YAML value."""

    method: str = "mappo"
    """mappo | ippo (the paper's Single-Agent PPO) | cppo (Centralized PPO, upper bound) | mappo_masked | mappo_lstm"""
    scenario: str = "network_aware"
    """env preset (fv_sb3.env.list_presets())"""
    env_steps: int | None = None
    """simulator steps (all drones act once) summed over env copies (None: the YAML's, 200000); SB3 timesteps = env_steps x N drones"""
    seed: int = 0
    """run seed: torch, SB3's sampler and the training env seeds 1e9*(seed+1) + 1e6*copy + episode"""
    run_dir: str | None = None
    """run folder (config, command, versions, TensorBoard, checkpoints, final model); None: runs/<method>_<scenario>_s<seed>_<time>"""
    n_envs: int | None = None
    """env copies, each giving N drone slots (None: the YAML's, 8)"""
    env_overrides: dict[str, Any] = field(default_factory=dict)
    """env options overriding the preset, e.g. {"n_drones": 8}"""
    reward_mode: str | None = None
    """team | own (None: the method's default, own for ippo, team for the others)"""
    hyperparams: dict[str, Any] = field(default_factory=dict)
    """overrides of the method's YAML, key by key (Hyperparams fields)"""
    hyperparams_file: str | None = None
    """a YAML replacing fv_sb3/hyperparams/<method>.yml (same format: a default: block, optional per-scenario blocks)"""
    eval_freq: int = 20_000
    """simulator steps between held-out evaluations (0: none during training)"""
    eval_episodes: int = 10
    """episodes per held-out evaluation (env seeds eval_seed_base + i)"""
    eval_seed_base: int = 10_000
    """held-out evaluation episode i uses env seed eval_seed_base + i (must stay below 1e9, where training seeds start)"""
    final_eval: bool = True
    """evaluate the final model on the held-out seeds (result['final_eval'])"""
    checkpoint_freq: int = 50_000
    """simulator steps between checkpoints (0: only on Ctrl-C and at the end)"""
    backend: str = "native"
    """VecEnv backend: native (thin loop, faster) | supersuit"""
    device: str = "cpu"
    """torch device"""
    torch_threads: int = 1
    """torch threads of this process (1: steady timings on small nets, SB3-STACK.md trap 12)"""
    fast: bool = True
    """train with the fast path (fv_sb3.fast: the same math, random draws and floats as SB3, in about half the
    time); False: SB3's own rollout and update loops, and no process setting changed"""
    progress_bar: bool = True
    """show SB3's progress bar"""
    tensorboard: bool = True
    """write TensorBoard events in run_dir"""
    verbose: int = 0
    """SB3 verbosity (1: print the logger's tables)"""


def validate_config(cfg: TrainConfig) -> None:
    """Check every option before any work starts; messages name the option, the value and what is allowed."""
    if cfg.method not in METHODS:
        raise _bad("method", cfg.method, ", ".join(METHODS))
    if cfg.reward_mode is not None and cfg.reward_mode not in REWARD_MODES:
        raise _bad("reward_mode", cfg.reward_mode, ", ".join(REWARD_MODES) + " or None (method default)")
    if cfg.backend not in BACKENDS:
        raise _bad("backend", cfg.backend, ", ".join(BACKENDS))
    for k in ("env_steps", "n_envs"):
        v = getattr(cfg, k)
        if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
            raise _bad(k, v, "an integer >= 1 or None (YAML default)")
    if not isinstance(cfg.seed, int) or isinstance(cfg.seed, bool) or cfg.seed < 0:
        raise _bad("seed", cfg.seed, "an integer >= 0")
    for k in ("eval_freq", "checkpoint_freq"):
        v = getattr(cfg, k)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise _bad(k, v, "an integer >= 0 (0 disables)")
    if not isinstance(cfg.eval_episodes, int) or isinstance(cfg.eval_episodes, bool) or cfg.eval_episodes < 1:
        raise _bad("eval_episodes", cfg.eval_episodes, "an integer >= 1")
    if not isinstance(cfg.eval_seed_base, int) or not 0 <= cfg.eval_seed_base <= 1_000_000_000 - cfg.eval_episodes:
        raise _bad("eval_seed_base", cfg.eval_seed_base, "0 .. 1e9 - eval_episodes (training seeds start at 1e9)")
    for k in ("fast", "final_eval", "progress_bar", "tensorboard"):
        if not isinstance(getattr(cfg, k), bool):
            raise _bad(k, getattr(cfg, k), "True or False")
    if not isinstance(cfg.torch_threads, int) or isinstance(cfg.torch_threads, bool) or cfg.torch_threads < 1:
        raise _bad("torch_threads", cfg.torch_threads, "an integer >= 1")
    if not isinstance(cfg.verbose, int) or isinstance(cfg.verbose, bool) or cfg.verbose < 0:
        raise _bad("verbose", cfg.verbose, "an integer >= 0")
    if not isinstance(cfg.env_overrides, Mapping):
        raise _bad("env_overrides", cfg.env_overrides, "a mapping of env option -> value")
    if not isinstance(cfg.hyperparams, Mapping):
        raise _bad("hyperparams", cfg.hyperparams, "a mapping of hyperparameter -> value")
    load_hyperparams(cfg.method, cfg.scenario, cfg.hyperparams_file, cfg.hyperparams)
    # raises ConfigError naming scenario / option
    make_config(cfg.scenario, **{**load_env_overrides(cfg.hyperparams_file), **dict(cfg.env_overrides)})


def resolve(cfg: TrainConfig) -> tuple[TrainConfig, Hyperparams]:
    """Validated copy of ``cfg`` with every ``None`` filled from the method's hyperparameters."""
    validate_config(cfg)
    hp = load_hyperparams(cfg.method, cfg.scenario, cfg.hyperparams_file, cfg.hyperparams)
    # the YAML's env_overrides (tuned reward weights) apply to training; explicit ones win
    env_overrides = {**load_env_overrides(cfg.hyperparams_file), **dict(cfg.env_overrides)}
    cfg = dataclasses.replace(cfg, env_overrides=env_overrides, hyperparams=dict(cfg.hyperparams))
    if cfg.env_steps is None:
        cfg.env_steps = hp.env_steps
    if cfg.n_envs is None:
        cfg.n_envs = hp.n_envs
    if cfg.reward_mode is None:
        cfg.reward_mode = hp.reward_mode
    if cfg.run_dir is None:
        cfg.run_dir = f"runs/{cfg.method}_{cfg.scenario}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
    return cfg, hp


# ---- building the model ------------------------------------------------------------------------


def build_model(cfg: TrainConfig, hp: Hyperparams, env):
    """The SB3 algorithm for ``cfg.method`` on ``env`` with ``hp`` (the fast path's class unless
    ``cfg.fast`` is False); it carries the env settings it is trained on (``fv_*`` attributes, see
    :mod:`fv_sb3.models`), saved with it."""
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
    model.fv_n_drones = int(env.num_envs // cfg.n_envs)
    model.fv_obs_layout = obs_layout_of(cfg.method)
    return model


# ---- evaluation on held-out seeds --------------------------------------------------------------


def evaluate_model(
    model,
    scenario: str | None = None,
    episodes: int = 10,
    seed: int = 10_000,
    env_overrides: Mapping[str, Any] | None = None,
    deterministic: bool = False,
) -> dict[str, Any]:
    """KPIs of ``model`` under the evaluation protocol (episode i on env seed ``seed + i``), sampled actions by default.

    Reward coefficients in ``env_overrides`` are dropped (:func:`evaluation_overrides`): the KPIs are
    measured under the scenario's default reward, whatever reward the model was trained on.
    """
    scenario = scenario or getattr(model, "fv_scenario", "network_aware")
    if env_overrides is None:
        env_overrides = getattr(model, "fv_env_overrides", {})
    env_overrides = evaluation_overrides(env_overrides)
    res = evaluate(policy_from_model(model, deterministic=deterministic), scenario=scenario, episodes=episodes,
                   seed=seed, env_overrides=env_overrides)
    res.pop("per_episode", None)
    return res


# ---- the run folder ----------------------------------------------------------------------------


def _write_run_files(run_dir: Path, cfg: TrainConfig, hp: Hyperparams, command: Sequence[str] | None) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    write_config(run_dir, dataclasses.asdict(cfg), dataclasses.asdict(hp))
    append_command(run_dir, list(command) if command is not None else [sys.executable, *sys.argv])
    write_versions(run_dir)


def _latest_checkpoint(run_dir: Path) -> Path | None:
    found = [(int(m.group(1)), p) for p in (run_dir / "checkpoints").glob("model_*_env_steps.zip")
             if (m := CHECKPOINT_RE.match(p.name))]
    return max(found)[1] if found else None


class RolloutCheckpoints(BaseCallback):
    """Checkpoints ``checkpoints/model_<env_steps>_env_steps.zip`` taken between two PPO iterations.

    A checkpoint is saved at the start of the first rollout at or past each multiple of
    ``every_timesteps``: its ``num_timesteps`` counts exactly the steps its parameters were trained
    on, so a resume runs the same iterations as an uninterrupted run. SB3's own
    ``CheckpointCallback`` saves mid-rollout, counting steps whose rollout is then thrown away.

    :param run_dir: the run folder
    :param every_timesteps: SB3 timesteps between checkpoints (0: none)
    :param n_agents: drones per copy (env steps = timesteps / N)
    """

    def __init__(self, run_dir: Path, every_timesteps: int, n_agents: int) -> None:
        super().__init__()
        self.run_dir, self.every, self.n_agents = Path(run_dir), int(every_timesteps), int(n_agents)
        self.rollout_start = 0
        self.collecting = False
        self._next = 0  # the step count of the next periodic checkpoint (set at the start of learn())

    def _schedule(self) -> None:
        if self.every:
            self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _init_callback(self) -> None:
        self._schedule()

    def _on_rollout_start(self) -> None:
        self.collecting = True
        self.rollout_start = self.model.num_timesteps
        if self.every and self.model.num_timesteps >= self._next:
            self.save()
            self._schedule()

    def _on_rollout_end(self) -> None:
        self.collecting = False

    def _on_step(self) -> bool:
        return True

    def save(self, model=None) -> Path:
        """Save ``model`` (default: the one trained); during a rollout (Ctrl-C), as of the rollout's start."""
        model = self.model if model is None else model
        if self.collecting:  # the rollout's steps are lost: not trained on
            model.num_timesteps = self.rollout_start
        path = self.run_dir / "checkpoints" / checkpoint_name(model.num_timesteps // self.n_agents)
        with atomic_path(path) as tmp:
            model.save(tmp)
        return path


def planned_env_steps(done_timesteps: int, total_timesteps: int, rollout_timesteps: int, n_agents: int) -> int:
    """Simulator steps a run will have done at its end: SB3 stops at the first whole rollout at or past
    ``total_timesteps``."""
    if done_timesteps >= total_timesteps:
        return done_timesteps // n_agents
    rollouts = math.ceil((total_timesteps - done_timesteps) / rollout_timesteps)
    return (done_timesteps + rollouts * rollout_timesteps) // n_agents


# ---- train / resume ----------------------------------------------------------------------------


def train(cfg: TrainConfig, callbacks: Sequence[Any] | None = None, command: Sequence[str] | None = None,
          _resume_from: Path | None = None) -> dict[str, Any]:
    """Train ``cfg.method`` and save everything in ``cfg.run_dir``; return the result dict.

    :param cfg: the run (see :class:`TrainConfig`)
    :param callbacks: extra SB3 callbacks, called after the KPI and evaluation callbacks (so that
        ``self.model.last_eval`` holds the newest held-out evaluation, with its ``env_steps``)
    :param command: the command line to record (default ``sys.argv``)
    :return: ``{"run_dir", "model_path", "env_steps", "timesteps", "wall_s", "status", "final_eval"}``;
        the result also goes to ``run_dir/result.json``. ``status`` is ``finished`` or ``interrupted``
        (Ctrl-C: a checkpoint is saved first).
    """
    cfg, hp = resolve(cfg)
    with torch_threads(cfg.torch_threads):  # restored on return
        return _train(cfg, hp, callbacks, command, _resume_from)


def _train(cfg: TrainConfig, hp: Hyperparams, callbacks: Sequence[Any] | None, command: Sequence[str] | None,
           _resume_from: Path | None) -> dict[str, Any]:
    run_dir = Path(cfg.run_dir)
    _write_run_files(run_dir, cfg, hp, command)

    env = make_vec_env(cfg.scenario, n_envs=cfg.n_envs, seed=cfg.seed, reward_mode=cfg.reward_mode,
                       env_overrides=cfg.env_overrides, backend=cfg.backend)
    t0 = time.perf_counter()
    status = "finished"
    try:
        n_agents = env.num_envs // cfg.n_envs
        total = cfg.env_steps * n_agents
        if _resume_from is not None:
            model = load_model(_resume_from, env=env, device=cfg.device, fast=cfg.fast)
            reset = False
        else:
            model = build_model(cfg, hp, env)
            reset = True
        fmt = ["csv"] + (["tensorboard"] if cfg.tensorboard else []) + (["stdout"] if cfg.verbose else [])
        model.set_logger(configure(str(run_dir), fmt))
        if cfg.tensorboard:
            _log_hparams(model, cfg, hp)
        cbs: list[Any] = [KPICallback()]
        if cfg.eval_freq > 0:
            cbs.append(HeldOutEvalCallback(
                lambda m: evaluate_model(m, cfg.scenario, cfg.eval_episodes, cfg.eval_seed_base, cfg.env_overrides),
                cfg.eval_freq, cfg.n_envs, n_agents, run_dir))
        checkpoints = RolloutCheckpoints(run_dir, cfg.checkpoint_freq * n_agents, n_agents)
        cbs.append(checkpoints)
        done = 0 if reset else model.num_timesteps
        if cfg.progress_bar:
            end = planned_env_steps(done, total, model.n_steps * env.num_envs, n_agents)
            cbs.append(EnvStepsProgressBar(done // n_agents, end, env.num_envs // n_agents))
        cbs.extend(callbacks or [])
        remaining = max(0, total - done)
        try:
            model.learn(remaining, callback=CallbackList(cbs), reset_num_timesteps=reset, tb_log_name="tb")
        except KeyboardInterrupt:
            status = "interrupted"
            path = checkpoints.save(model)  # a rollout cut short is not counted (a Ctrl-C in the update is)
            print(f"\ninterrupted: checkpoint saved to {path}; continue with --resume", file=sys.stderr)
        wall = time.perf_counter() - t0
        result: dict[str, Any] = {
            "run_dir": str(run_dir),
            "method": cfg.method,
            "scenario": cfg.scenario,
            "seed": cfg.seed,
            "status": status,
            "timesteps": int(model.num_timesteps),
            "env_steps": int(model.num_timesteps // n_agents),
            "wall_s": wall,
        }
        if status == "finished":
            with atomic_path(run_dir / FINAL_MODEL) as tmp:
                model.save(tmp)
            result["model_path"] = str(run_dir / FINAL_MODEL)
            if cfg.final_eval:
                fe = evaluate_model(model, cfg.scenario, cfg.eval_episodes, cfg.eval_seed_base, cfg.env_overrides)
                result["final_eval"] = {k: v for k, v in fe.items() if not isinstance(v, (list, dict)) or k in ("actions", "decision_actions")}
        write_result(run_dir, result)
        result["model"] = model
        return result
    finally:
        env.close()


def _log_hparams(model, cfg: TrainConfig, hp: Hyperparams) -> None:
    """Hyperparameters as a TensorBoard text table (CleanRL style)."""
    rows = {**{f"train.{k}": v for k, v in dataclasses.asdict(cfg).items()}, **{f"hp.{k}": v for k, v in dataclasses.asdict(hp).items()}}
    table = "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in rows.items())
    for fmt in model.logger.output_formats:
        if isinstance(fmt, TensorBoardOutputFormat):
            fmt.writer.add_text("hyperparameters", table, 0)
            fmt.writer.flush()


def resume(run_dir: str | Path, callbacks: Sequence[Any] | None = None, **changes: Any) -> dict[str, Any]:
    """Continue the run in ``run_dir`` from its newest checkpoint up to its ``env_steps``.

    :param changes: TrainConfig fields to change (e.g. ``env_steps`` to extend, ``progress_bar``)
    """
    run_dir = Path(run_dir)
    cfg_path = run_dir / "config.yml"
    if not cfg_path.exists():
        raise FileNotFoundError(f"{run_dir} is not a run folder (no config.yml)")
    saved = yaml.safe_load(cfg_path.read_text())["train"]
    cfg = TrainConfig(**{**saved, **changes, "run_dir": str(run_dir)})
    ckpt = _latest_checkpoint(run_dir)
    if ckpt is None:
        raise FileNotFoundError(f"{run_dir}/checkpoints has no model_<env_steps>_env_steps.zip to resume from")
    return train(cfg, callbacks=callbacks, _resume_from=ckpt)


__all__ = [
    "FINAL_MODEL", "HYPERPARAMS_DIR", "HYPERPARAM_KEYS", "LR_SCHEDULES", "METHODS", "REWARD_MODES", "Hyperparams",
    "TrainConfig", "build_model", "checkpoint_name", "evaluate_model", "evaluation_overrides", "load_env_overrides",
    "load_hyperparams", "load_model", "planned_env_steps", "resolve", "resume", "train", "validate_config",
    "_validate_hyperparams",
]
