"""Training API of FieldVision-SB3: MAPPO, Single-Agent PPO (IPPO), Centralized PPO and two sb3-contrib variants.

>>> from fv_sb3.train import TrainConfig, train
>>> result = train(TrainConfig(method="mappo", scenario="network_aware", env_steps=200_000, seed=0,
...                            run_dir="runs/mappo_s0"))

Methods (:data:`METHODS`): ``mappo``, ``ippo``, ``cppo`` (:class:`~fv_sb3.algorithms.CTDEPPO`),
``mappo_masked`` (``MaskablePPO``), ``mappo_lstm`` (``RecurrentPPO``); hyperparameters come from
``fv_sb3/hyperparams/<method>.yml`` (a ``default:`` block and optional per-scenario blocks), which a
``hyperparams_file`` replaces and ``hyperparams`` overrides key by key.

Counting. ``env_steps`` counts simulator steps (all drones of one env copy act once), summed over the
``n_envs`` copies. SB3 counts one timestep per drone slot, so ``total_timesteps = env_steps * N``
(N drones), rounded up by SB3 to whole rollouts of ``n_envs * N * n_steps``. The paper's budget,
200k env steps with 4 drones, is 800k SB3 timesteps, 196 rollouts of 8 x 4 x 128.

Seeds. Training episodes of a run with seed ``s`` use env seeds ``1e9 * (s + 1) + 1e6 * copy + k``
(:func:`fv_sb3.vec_env.train_episode_seed`); torch and the SB3 sampler are seeded with ``s``.
Held-out evaluation uses env seeds ``eval_seed_base + i`` (default 10_000 + i), the heuristics'
protocol ``42 + i``: both below 1e9, so never a training episode. ``eval_seed_base`` must be below
1e9 - ``eval_episodes`` (checked).

Run folder (``run_dir``): ``config.yml`` (this config and the resolved hyperparameters),
``command.txt``, ``versions.json``, ``progress.csv`` and TensorBoard events under ``tb/``,
``eval.csv``, ``checkpoints/`` (periodic and on Ctrl-C), ``best_model.zip`` (best held-out reward),
``final_model.zip`` and ``result.json``. :func:`resume` continues from the newest checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import re
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fv_sb3.runtime import torch_threads

METHODS = ("mappo", "ippo", "cppo", "mappo_masked", "mappo_lstm")
REWARD_MODES = ("team", "own")
HYPERPARAMS_DIR = Path(__file__).parent / "hyperparams"
FINAL_MODEL = "final_model.zip"


# ---- hyperparameters: one definition per key ---------------------------------------------------


@dataclass
class Hyperparams:
    """Hyperparameters of one method (the keys of ``fv_sb3/hyperparams/<method>.yml``)."""

    n_envs: int = 8
    """env copies; each gives N drone slots to SB3"""
    n_steps: int = 128
    """simulator steps per env copy per rollout"""
    batch_size: int = 256
    """minibatch size in agent-steps (slots)"""
    n_epochs: int = 4
    """passes over each rollout"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip_range: float = 0.2
    """PPO clip range"""
    ent_coef: float = 0.02
    """entropy coefficient"""
    vf_coef: float = 0.5
    """value-loss coefficient"""
    max_grad_norm: float = 0.5
    """gradient clipping norm"""
    actor_lr: float = 3e-4
    """actor learning rate (SB3's learning_rate)"""
    critic_lr: float = 5e-4
    """critic learning rate (applied as a scale critic_lr / actor_lr on the critic's parameter group)"""
    lr_schedule: str = "constant"
    """constant or linear (to 0 at the end); both rates follow it"""
    normalize_advantage: bool = True
    """normalise advantages per minibatch (SB3 default)"""
    normalize_value: bool = False
    """the critic learns normalised returns (the MAPPO paper's value normalisation)"""
    actor_net: list[int] = field(default_factory=lambda: [128, 128])
    """hidden sizes of the actor MLP (ReLU)"""
    critic_net: list[int] = field(default_factory=lambda: [256, 256])
    """hidden sizes of the critic MLP (ReLU)"""
    ortho_init: bool = True
    """SB3's orthogonal initialisation"""
    target_kl: float | None = None
    """early-stop an update when the approximate KL exceeds 1.5 x this (None: never)"""
    lstm_hidden_size: int = 64
    """mappo_lstm only: hidden size of the actor's and the critic's LSTM"""
    env_steps: int = 200_000
    """default training budget in simulator steps (TrainConfig.env_steps overrides)"""
    reward_mode: str = "team"
    """team (shared reward, eq. 3) or own (each drone's reward); TrainConfig.reward_mode overrides"""


HYPERPARAM_KEYS = tuple(f.name for f in dataclasses.fields(Hyperparams))
LR_SCHEDULES = ("constant", "linear")


def _bad(option: str, value: Any, allowed: str, where: str = "") -> ValueError:
    return ValueError(f"{option}={value!r} is not allowed; allowed: {allowed}{where}")


def load_hyperparams(
    method: str, scenario: str = "network_aware", file: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> Hyperparams:
    """Hyperparameters of ``method``: the YAML's ``default`` block, then its ``scenario`` block, then ``overrides``.

    :param file: a YAML replacing ``fv_sb3/hyperparams/<method>.yml`` (same format)
    """
    path = Path(file) if file is not None else HYPERPARAMS_DIR / f"{method}.yml"
    if not path.exists():
        raise FileNotFoundError(f"hyperparameter file {path} does not exist")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict) or "default" not in data:
        raise ValueError(f"{path}: expected a mapping with a 'default:' block (and optional per-scenario blocks)")
    merged: dict[str, Any] = {}
    for block in (data.get("default") or {}, data.get(scenario) or {}, overrides or {}):
        for k, v in block.items():
            if k not in HYPERPARAM_KEYS:
                import difflib

                close = difflib.get_close_matches(k, HYPERPARAM_KEYS, n=1)
                hint = f" Did you mean {close[0]!r}?" if close else ""
                raise ValueError(f"unknown hyperparameter {k!r} (in {path} or overrides); allowed: {', '.join(HYPERPARAM_KEYS)}.{hint}")
            merged[k] = v
    hp = Hyperparams(**merged)
    _validate_hyperparams(hp, str(path))
    return hp


def load_env_overrides(file: str | Path | None) -> dict[str, Any]:
    """The ``env_overrides:`` block of a hyperparameter YAML (e.g. the tuned reward weights of
    ``hpo/tune_reward.py``'s ``best.yaml``): env options applied to training, ``{}`` if absent."""
    if file is None:
        return {}
    data = yaml.safe_load(Path(file).read_text()) or {}
    block = data.get("env_overrides") or {}
    if not isinstance(block, Mapping):
        raise ValueError(f"{file}: 'env_overrides:' must be a mapping of env option -> value")
    return dict(block)


def evaluation_overrides(env_overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The env options an evaluation keeps: all but the reward coefficients, so that KPIs (episode
    reward included) are always measured under the scenario's default (Table II) reward."""
    from fv_sb3.env.config import FIELDS

    return {k: v for k, v in env_overrides.items() if FIELDS[k].metadata["section"] != "reward"}


def _validate_hyperparams(hp: Hyperparams, where: str) -> None:
    w = f" (in {where} or the hyperparams overrides)"
    for k in ("n_envs", "n_steps", "batch_size", "n_epochs", "env_steps", "lstm_hidden_size"):
        v = getattr(hp, k)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise _bad(k, v, "an integer >= 1", w)
    for k in ("actor_lr", "critic_lr", "clip_range", "max_grad_norm"):
        v = getattr(hp, k)
        if not isinstance(v, (int, float)) or not v > 0:
            raise _bad(k, v, "a number > 0", w)
    for k in ("gamma", "gae_lambda"):
        v = getattr(hp, k)
        if not isinstance(v, (int, float)) or not 0 <= v <= 1:
            raise _bad(k, v, "a number in [0, 1]", w)
    for k in ("ent_coef", "vf_coef"):
        v = getattr(hp, k)
        if not isinstance(v, (int, float)) or v < 0:
            raise _bad(k, v, "a number >= 0", w)
    if hp.lr_schedule not in LR_SCHEDULES:
        raise _bad("lr_schedule", hp.lr_schedule, ", ".join(LR_SCHEDULES), w)
    if hp.reward_mode not in REWARD_MODES:
        raise _bad("reward_mode", hp.reward_mode, ", ".join(REWARD_MODES), w)
    for k in ("actor_net", "critic_net"):
        v = getattr(hp, k)
        if not isinstance(v, (list, tuple)) or not all(isinstance(x, int) and x > 0 for x in v):
            raise _bad(k, v, "a list of positive integers", w)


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
    """write TensorBoard events under run_dir/tb"""
    verbose: int = 0
    """SB3 verbosity (1: print the logger's tables)"""


def validate_config(cfg: TrainConfig) -> None:
    """Check every option before any work starts; messages name the option, the value and what is allowed."""
    if cfg.method not in METHODS:
        raise _bad("method", cfg.method, ", ".join(METHODS))
    if cfg.reward_mode is not None and cfg.reward_mode not in REWARD_MODES:
        raise _bad("reward_mode", cfg.reward_mode, ", ".join(REWARD_MODES) + " or None (method default)")
    from fv_sb3.vec_env import BACKENDS

    if cfg.backend not in BACKENDS:
        raise _bad("backend", cfg.backend, ", ".join(BACKENDS))
    for k in ("env_steps", "n_envs"):
        v = getattr(cfg, k)
        if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
            raise _bad(k, v, "an integer >= 1 or None (YAML default)")
    if not isinstance(cfg.seed, int) or cfg.seed < 0:
        raise _bad("seed", cfg.seed, "an integer >= 0")
    for k in ("eval_freq", "checkpoint_freq"):
        v = getattr(cfg, k)
        if not isinstance(v, int) or v < 0:
            raise _bad(k, v, "an integer >= 0 (0 disables)")
    if not isinstance(cfg.eval_episodes, int) or cfg.eval_episodes < 1:
        raise _bad("eval_episodes", cfg.eval_episodes, "an integer >= 1")
    if not 0 <= cfg.eval_seed_base <= 1_000_000_000 - cfg.eval_episodes:
        raise _bad("eval_seed_base", cfg.eval_seed_base, "0 .. 1e9 - eval_episodes (training seeds start at 1e9)")
    if not isinstance(cfg.fast, bool):
        raise _bad("fast", cfg.fast, "True or False")
    if not isinstance(cfg.torch_threads, int) or cfg.torch_threads < 1:
        raise _bad("torch_threads", cfg.torch_threads, "an integer >= 1")
    if not isinstance(cfg.env_overrides, Mapping):
        raise _bad("env_overrides", cfg.env_overrides, "a mapping of env option -> value")
    from fv_sb3.env import make_config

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


def _classes(method: str, fast: bool = True):
    from fv_sb3 import algorithms, policies
    from fv_sb3 import fast as fast_path

    if method == "mappo_masked":
        algo = fast_path.FastCTDEMaskablePPO if fast else algorithms.CTDEMaskablePPO
        return algo, policies.CTDEMaskablePolicy, "mappo"
    if method == "mappo_lstm":
        algo = fast_path.FastCTDERecurrentPPO if fast else algorithms.CTDERecurrentPPO
        return algo, policies.CTDERecurrentPolicy, "mappo"
    return (fast_path.FastCTDEPPO if fast else algorithms.CTDEPPO), policies.CTDEActorCriticPolicy, method


def build_model(cfg: TrainConfig, hp: Hyperparams, env, tensorboard_log: str | None = None):
    """The SB3 algorithm for ``cfg.method`` on ``env`` with ``hp``."""
    algo_cls, policy_cls, mode = _classes(cfg.method, cfg.fast)
    lr: Any = hp.actor_lr
    if hp.lr_schedule == "linear":
        from stable_baselines3.common.utils import LinearSchedule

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
    return model


def load_model(path: str | Path, env=None, device: str = "cpu", fast: bool = False):
    """Load any model saved by :func:`train` (``.zip``), whatever its method.

    :param fast: load it into the fast path's class (to train on), else SB3's plain one
    """
    import zipfile

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no saved model at {path}")
    with zipfile.ZipFile(path) as zf:
        data = json.loads(zf.read("data"))
    method = data.get("fv_method")
    if method not in METHODS:
        doc = str(data.get("policy_class", {}).get("__doc__", ""))
        method = "mappo_masked" if "MaskablePPO" in doc else "mappo_lstm" if "RecurrentPPO" in doc else "mappo"
    algo_cls, _, _ = _classes(method, fast)
    return algo_cls.load(path, env=env, device=device)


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
    from fv_sb3.deploy import policy_from_model
    from fv_sb3.evaluation import evaluate

    scenario = scenario or getattr(model, "fv_scenario", "network_aware")
    if env_overrides is None:
        env_overrides = getattr(model, "fv_env_overrides", {})
    env_overrides = evaluation_overrides(env_overrides)
    res = evaluate(policy_from_model(model, deterministic=deterministic), scenario=scenario, episodes=episodes,
                   seed=seed, env_overrides=env_overrides)
    res.pop("per_episode", None)
    return res


# ---- the run folder ----------------------------------------------------------------------------


def _versions() -> dict[str, str]:
    import importlib.metadata as md
    import subprocess

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("fv_sb3", "torch", "stable-baselines3", "sb3-contrib", "gymnasium", "pettingzoo", "supersuit", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    try:
        out["git_commit"] = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=5
        ).stdout.strip()
    except Exception:  # noqa: BLE001
        out["git_commit"] = "unknown"
    return out


def _write_run_files(run_dir: Path, cfg: TrainConfig, hp: Hyperparams, command: Sequence[str] | None) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yml").write_text(
        yaml.safe_dump({"train": dataclasses.asdict(cfg), "hyperparams": dataclasses.asdict(hp)}, sort_keys=False)
    )
    cmd = list(command) if command is not None else [sys.executable, *sys.argv]
    with (run_dir / "command.txt").open("a") as f:
        f.write(" ".join(cmd) + "\n")
    (run_dir / "versions.json").write_text(json.dumps(_versions(), indent=2))


def _latest_checkpoint(run_dir: Path) -> Path | None:
    ckpts = list((run_dir / "checkpoints").glob("model_*_steps.zip"))
    if not ckpts:
        return None

    def steps(p: Path) -> int:
        m = re.search(r"_(\d+)_steps\.zip$", p.name)
        return int(m.group(1)) if m else -1

    return max(ckpts, key=steps)


def _rollout_checkpoints(run_dir: Path, every_timesteps: int):
    """A callback saving ``model_<timesteps>_steps.zip`` at rollout boundaries (see :class:`_RolloutCheckpoints`)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _RolloutCheckpoints(BaseCallback):
        """Checkpoints taken between two PPO iterations, and the step count to save at Ctrl-C.

        A checkpoint is saved at the start of the first rollout at or past each multiple of
        ``every_timesteps``: its ``num_timesteps`` counts exactly the steps its parameters were trained
        on, so a resume runs the same iterations as an uninterrupted run. SB3's own
        ``CheckpointCallback`` saves mid-rollout, counting steps whose rollout is then thrown away.
        """

        def __init__(self) -> None:
            super().__init__()
            self.rollout_start = 0
            self.collecting = False
            self._next = 0  # the step count of the next periodic checkpoint (set at the start of learn())

        def _schedule(self) -> None:
            if every_timesteps:
                self._next = (self.model.num_timesteps // every_timesteps + 1) * every_timesteps

        def _init_callback(self) -> None:
            self._schedule()

        def _on_rollout_start(self) -> None:
            self.collecting = True
            self.rollout_start = self.model.num_timesteps
            if every_timesteps and self.model.num_timesteps >= self._next:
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
            path = run_dir / "checkpoints" / f"model_{model.num_timesteps}_steps.zip"
            path.parent.mkdir(parents=True, exist_ok=True)
            model.save(path)
            return path

    return _RolloutCheckpoints()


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
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure

    from fv_sb3.callbacks import HeldOutEvalCallback, KPICallback
    from fv_sb3.vec_env import make_vec_env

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
            # fresh training episodes after a resume: skip every env seed the first part could have used
            env.venv.episode_offset = model.num_timesteps // env.num_envs + 1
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
        checkpoints = _rollout_checkpoints(run_dir, cfg.checkpoint_freq * n_agents)
        cbs.append(checkpoints)
        cbs.extend(callbacks or [])
        remaining = max(0, total - (0 if reset else model.num_timesteps))
        try:
            model.learn(remaining, callback=CallbackList(cbs), progress_bar=cfg.progress_bar,
                        reset_num_timesteps=reset, tb_log_name="tb")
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
            model.save(run_dir / FINAL_MODEL)
            result["model_path"] = str(run_dir / FINAL_MODEL)
            if cfg.final_eval:
                fe = evaluate_model(model, cfg.scenario, cfg.eval_episodes, cfg.eval_seed_base, cfg.env_overrides)
                result["final_eval"] = {k: v for k, v in fe.items() if not isinstance(v, (list, dict)) or k in ("actions", "decision_actions")}
        (run_dir / "result.json").write_text(json.dumps(result, indent=2, default=_json_default))
        result["model"] = model
        return result
    finally:
        env.close()


def _json_default(o: Any) -> Any:
    try:
        return float(o)
    except Exception:  # noqa: BLE001
        return str(o)


def _log_hparams(model, cfg: TrainConfig, hp: Hyperparams) -> None:
    """Hyperparameters as a TensorBoard text table (CleanRL style)."""
    from stable_baselines3.common.logger import TensorBoardOutputFormat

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
        if (run_dir / FINAL_MODEL).exists():
            ckpt = run_dir / FINAL_MODEL
        else:
            raise FileNotFoundError(f"{run_dir}/checkpoints has no model_<steps>_steps.zip to resume from")
    return train(cfg, callbacks=callbacks, _resume_from=ckpt)


__all__ = [
    "HYPERPARAM_KEYS", "METHODS", "Hyperparams", "TrainConfig", "build_model", "evaluate_model", "evaluation_overrides",
    "load_env_overrides", "load_hyperparams",
    "load_model", "resolve", "resume", "train", "validate_config",
]
