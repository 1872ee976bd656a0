"""Training API of FieldVision-SB3: MAPPO, Single-Agent PPO (IPPO), Centralized PPO and two sb3-contrib variants.

>>> from fv_sb3.training.session import TrainConfig, train
>>> result = train(TrainConfig(method="mappo", scenario="network_aware", env_steps=200_000, seed=0,
...                            run_dir="runs/mappo_s0"))

Methods (:data:`METHODS`): ``mappo``, ``ippo``, ``cppo`` (:class:`~fv_sb3.marl.algorithms.CTDEPPO`),
``mappo_masked`` (``MaskablePPO``), ``mappo_lstm`` (``RecurrentPPO``); hyperparameters come from
``fv_sb3/marl/hyperparams/<method>.yml`` (a ``default:`` block and optional per-scenario blocks), which a
``hyperparams_file`` replaces and ``hyperparams`` overrides key by key; the schema is
:mod:`fv_sb3.marl.hyperparams` (its names are importable from here too).

Counting. ``env_steps`` counts simulator steps (all drones of one env copy act once), summed over the
``n_envs`` copies. SB3 counts one timestep per drone slot, so ``total_timesteps = env_steps * N``
(N drones), rounded up by SB3 to whole rollouts of ``n_envs * N * n_steps`` (the progress bar's
total and ``result['env_steps']`` are the steps done, :func:`planned_env_steps`). The paper's budget,
200k env steps with 4 drones, is 800k SB3 timesteps, 196 rollouts of 8 x 4 x 128.

Seeds. Training episodes of a run with seed ``s`` use env seeds ``1e9 * (s + 1) + 1e6 * copy + k``
(:func:`fv_sb3.env.layout.train_episode_seed`); torch and the SB3 sampler are seeded with ``s``.
Held-out evaluation uses env seeds ``eval_seed_base + i`` (default :data:`~fv_sb3.env.layout.EVAL_SEED_BASE` + i), the heuristics'
protocol :data:`~fv_sb3.env.layout.HEURISTIC_SEED_BASE` + i: both below
:data:`~fv_sb3.env.layout.TRAIN_SEED_START`, so never a training episode. ``eval_seed_base`` must be below
``TRAIN_SEED_START - eval_episodes`` (checked).

Run folder (``run_dir``, :mod:`fv_sb3.training.run_folder`): ``config.yml`` (this config and the resolved
hyperparameters), ``command.txt`` (one line per session), ``versions.json``, ``progress.csv`` and
TensorBoard events, ``eval.csv``, ``checkpoints/model_<env_steps>_env_steps.zip`` (every
``checkpoint_freq`` simulator steps and at a Ctrl-C, named by the simulator steps trained on),
``best_model.zip`` (best held-out reward), ``final_model.zip`` and ``result.json``; each written so
that a kill at any moment leaves a usable folder.

Resume. :func:`resume` continues a run killed or stopped at any point from its newest checkpoint,
exactly: the resumed run learns the parameters, ``eval.csv`` and ``progress.csv`` (but its wall-clock
columns) of the uninterrupted run (:mod:`fv_sb3.training.checkpoints` says what a checkpoint holds). Ctrl-C
stops at the next rollout start with a checkpoint (a second Ctrl-C at once). A finished run stays
finished; ``resume(..., env_steps=N, extend=True)`` trains it further from its final model, which
carries the run's state too.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import shlex
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import CallbackList

from fv_sb3.dashboards import end_run_session, log_run_start, tensorboard_writer
from fv_sb3.deploy.model_policy import policy_from_model
from fv_sb3.env import list_presets, make_config
from fv_sb3.env.layout import EVAL_SEED_BASE, TRAIN_SEED_START
from fv_sb3.evaluation.protocol import evaluate
from fv_sb3.inputs import check_declared, not_allowed, option, read_yaml
from fv_sb3.io import atomic_write_bytes, atomic_write_text
from fv_sb3.lifecycle import fault_point
from fv_sb3.marl.hyperparams import (
    REWARD_MODES,
    Hyperparams,
    load_env_overrides,
    load_hyperparams,
    validate_hyperparams,
)
from fv_sb3.marl.method_spec import MethodSpecError, is_method_spec, method_hyperparams
from fv_sb3.marl.saved_models import (
    METHODS,
    evaluation_overrides,
    load_model,
)
from fv_sb3.marl.vec_env import BACKENDS, get_vec_env_state, make_vec_env, set_vec_env_state
from fv_sb3.runtime import torch_threads
from fv_sb3.training.callbacks import (
    BEST_MODEL,
    BEST_MODEL_JSON,
    EnvStepsProgressBar,
    HeldOutEvalCallback,
    KPICallback,
)
from fv_sb3.training.checkpoints import (
    CHECKPOINTS,
    DeferredInterrupt,
    RolloutCheckpoints,
    StopAtCheckpoint,
    has_state,
    list_checkpoints,
    model_state,
    newest_checkpoint,
    rng_state,
    save_checkpoint,
    set_model_state,
    set_rng_state,
)
from fv_sb3.training.imitation import (
    BC_DEFAULTS,
    BC_MODEL,
    IMITATION_JSON,
    clone_teacher,
    imitation_block,
    imitation_record,
    teacher_problem,
)
from fv_sb3.training.locks import folder_lock
from fv_sb3.training.model_builder import build_model
from fv_sb3.training.ownership import check_new_run, clear_run_dir
from fv_sb3.training.run_folder import (
    CONFIG,
    EVAL_CSV,
    FINAL_MODEL,
    RESULT,
    RunLogger,
    append_command,
    check_math_mode_of,
    check_versions,
    keep_csv_rows,
    make_logger,
    prepare_run_dir,
    write_config,
    write_result,
    write_versions,
)

RESUME_CHANGES = ("env_steps", "progress_bar", "verbose")
"""TrainConfig fields :func:`resume` may change (the others would make the continuation another run)."""


# ---- the training config -----------------------------------------------------------------------


RUN, EVALUATION, RESUMING, EXECUTION, IMITATION = ("the run", "held-out evaluation", "checkpoints and resume", "execution",
                                                "behaviour cloning before PPO")
"""The groups of TrainConfig's options in ``experiments/train.py --help``."""


@dataclass
class TrainConfig:
    """One training run. ``None`` fields take the method's YAML value. Each field is declared once
    (:func:`fv_sb3.inputs.option`: default, check, help): :func:`validate_config` checks it, and
    ``experiments/train.py`` makes its flag from it."""

    method: str = option("mappo", "mappo | ippo (the paper's Single-Agent PPO) | cppo (Centralized PPO, upper bound) | "
                         "mappo_masked | mappo_lstm, or a method of your own package.module:factory (docs/extend.md)",
                         check="str", allowed=", ".join(METHODS) + ", or a method of your own package.module:factory "
                         "(docs/extend.md)", group=RUN)
    scenario: str = option("network_aware", f"env preset: {', '.join(list_presets())}; the scripts also take a scenario "
                           "file NAME.yml (a preset plus overrides, docs/extend.md), run as its preset with the file's "
                           "options in env_overrides", check="str", group=RUN)
    env_steps: int | None = option(None, "simulator steps (all drones act once) summed over env copies (None: the YAML's, "
                                   "200000); SB3 timesteps = env_steps x N drones", check="int>=1", none="YAML default",
                                   group=RUN)
    seed: int = option(0, "run seed: torch, SB3's sampler and the training env seeds 1e9*(seed+1) + 1e6*copy + episode",
                       check="int>=0", group=RUN)
    run_dir: str | None = option(None, "run folder (config, command, versions, TensorBoard, checkpoints, final model); "
                                 "None: runs/<method>_<scenario>_s<seed>_<time>", check="str",
                                 allowed="a folder path (str) or None", none="", group=RUN)
    n_envs: int | None = option(None, "env copies, each giving N drone slots (None: the YAML's, 8)", check="int>=1",
                                none="YAML default", group=RUN)
    env_overrides: dict[str, Any] = option({}, 'env options overriding the preset, e.g. {"n_drones": 8}', check="mapping",
                                           allowed="a mapping of env option -> value")
    reward_mode: str | None = option(None, "team | own (None: the method's default, own for ippo, team for the others)",
                                     choices=REWARD_MODES, none="method default", group=RUN)
    hyperparams: dict[str, Any] = option({}, "overrides of the method's YAML, key by key (Hyperparams fields)",
                                         check="mapping", allowed="a mapping of hyperparameter -> value")
    hyperparams_file: str | None = option(None, "a YAML replacing fv_sb3/marl/hyperparams/<method>.yml (same format: a "
                                          "default: block, optional per-scenario blocks)", group=RUN)
    eval_freq: int = option(20_000, "simulator steps between held-out evaluations (0: none during training)",
                            check="int>=0", allowed="an integer >= 0 (0 disables)", group=EVALUATION)
    eval_episodes: int = option(10, "episodes per held-out evaluation (env seeds eval_seed_base + i)", check="int>=1",
                                group=EVALUATION)
    eval_seed_base: int = option(EVAL_SEED_BASE, "held-out evaluation episode i uses env seed eval_seed_base + i (must "
                                 f"stay below {TRAIN_SEED_START:,}, where training seeds start)", check="int>=0",
                                 allowed=f"0 .. {TRAIN_SEED_START:,} - eval_episodes (training seeds start there)",
                                 group=EVALUATION)
    final_eval: bool = option(True, "evaluate the final model on the held-out seeds (result['final_eval'])", check="bool")
    checkpoint_freq: int = option(50_000, "simulator steps between checkpoints (0: only at a Ctrl-C; final_model.zip "
                                  "carries the run's state too)", check="int>=0", allowed="an integer >= 0 (0 disables)",
                                  group=RESUMING)
    backend: str = option("native", "VecEnv backend: native (thin loop, faster) | supersuit", choices=BACKENDS,
                          group=EXECUTION)
    device: str = option("cpu", "torch device")
    torch_threads: int = option(1, "torch threads of this process (1: small networks gain nothing from more, and their "
                                "timings stay steady)", check="int>=1", group=EXECUTION)
    fast: bool = option(True, "train with the fast path (fv_sb3.marl.fast: the same math, random draws and floats as SB3, "
                        "with less overhead; docs/performance.md); --no-fast: SB3's own rollout and update loops, and no "
                        "process setting changed", check="bool", group=EXECUTION)
    progress_bar: bool = option(True, "show a progress bar in simulator steps (it ends at the steps done: whole rollouts)",
                                check="bool")
    tensorboard: bool = option(True, "write TensorBoard events in run_dir", check="bool")
    verbose: int = option(0, "SB3 verbosity (1: print the logger's tables)", check="int>=0", group=EXECUTION)
    bc_teacher: str | None = option(None, "clone this policy into the actor before PPO (fv_sb3.training.imitation): a "
                                    "heuristic (mmde, ...), planner, oracle or package.module:Name; None: the hyperparameter "
                                    "file's imitation: block, else no cloning", check="str", group=IMITATION, allowed="a heuristic, "
                                    "planner, oracle, package.module:Name, or None (no cloning)", none="no cloning")
    bc_episodes: int | None = option(None, "teacher episodes to clone, on training seeds of the run (None: the file's, else "
                                     f"{BC_DEFAULTS['bc_episodes']})", check="int>=1", none="default", group=IMITATION)
    bc_epochs: int | None = option(None, "passes of the actor (and critic) over the teacher's steps (None: the file's, else "
                                   f"{BC_DEFAULTS['bc_epochs']})", check="int>=1", none="default", group=IMITATION)
    bc_lr: float | None = option(None, f"Adam learning rate of the cloning (None: the file's, else {BC_DEFAULTS['bc_lr']})",
                                 check="number>0", none="default", group=IMITATION)
    bc_value: bool | None = option(None, "also fit the critic to the teacher episodes' discounted returns (None: the "
                                   "file's, else true)", check="bool", none="default", group=IMITATION)


def validate_config(cfg: TrainConfig) -> None:
    """Check every option before any work starts; messages name the option, the value and what is allowed."""
    _validate_options(cfg)
    _hyperparams(cfg)
    # raises ConfigError naming scenario / option
    make_config(cfg.scenario, **{**load_env_overrides(cfg.hyperparams_file), **dict(cfg.env_overrides)})


def _validate_options(cfg: TrainConfig) -> None:
    """The options' types and ranges as declared (not the files they name), and the held-out seeds below training's."""
    check_declared(cfg)
    if cfg.method not in METHODS and not is_method_spec(cfg.method):
        raise ValueError(not_allowed("method", cfg.method, FIELDS["method"].metadata["allowed"]))
    if cfg.eval_seed_base > TRAIN_SEED_START - cfg.eval_episodes:
        raise ValueError(not_allowed("eval_seed_base", cfg.eval_seed_base, FIELDS["eval_seed_base"].metadata["allowed"]))
    if problem := teacher_problem(cfg.bc_teacher, cfg.method):
        raise ValueError(problem)


FIELDS = {f.name: f for f in dataclasses.fields(TrainConfig)}
"""TrainConfig's fields by name (each one's declaration in its ``metadata``)."""
BC_FIELDS = tuple(f for f in FIELDS if f.startswith("bc_"))
"""The cloning options (None in a run's config: no cloning)."""


def resolve(cfg: TrainConfig) -> tuple[TrainConfig, Hyperparams]:
    """Validated copy of ``cfg`` with every ``None`` filled from the method's hyperparameters."""
    validate_config(cfg)
    hp, hyperparams = _hyperparams(cfg)
    # the YAML's env_overrides (tuned reward weights) apply to training; explicit ones win
    env_overrides = {**load_env_overrides(cfg.hyperparams_file), **dict(cfg.env_overrides)}
    block = {**imitation_block(cfg.hyperparams_file), **{k: v for k in BC_FIELDS if (v := getattr(cfg, k)) is not None}}
    if block.get("bc_teacher") is None and (given := [k for k in block if k != "bc_teacher"]):
        raise ValueError(f"{', '.join(given)} given without bc_teacher: name the policy to clone (--bc-teacher) or leave them out")
    imitation = {**BC_DEFAULTS, **block} if block.get("bc_teacher") is not None else {}
    cfg = dataclasses.replace(cfg, env_overrides=env_overrides, hyperparams=hyperparams, **imitation)
    _validate_options(cfg)  # the file's imitation: block, checked as the options are
    if cfg.env_steps is None:
        cfg.env_steps = hp.env_steps
    if cfg.n_envs is None:
        cfg.n_envs = hp.n_envs
    if cfg.reward_mode is None:
        cfg.reward_mode = hp.reward_mode
    if cfg.run_dir is None:
        name = cfg.method.rsplit(":", 1)[-1]  # a method of your own by its factory's name
        cfg.run_dir = f"runs/{name}_{cfg.scenario}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
    return cfg, hp


def _hyperparams(cfg: TrainConfig) -> tuple[Hyperparams, dict[str, Any]]:
    """The method's hyperparameters, and what ``cfg.hyperparams`` holds once resolved: the overrides for a built-in
    method; for a method of the user's own, every key of its YAML (what its factory is given,
    :mod:`fv_sb3.marl.method_spec`)."""
    if cfg.method in METHODS:
        return load_hyperparams(cfg.method, cfg.scenario, cfg.hyperparams_file, cfg.hyperparams), dict(cfg.hyperparams)
    try:
        return method_hyperparams(cfg.method, cfg.scenario, cfg.hyperparams_file, cfg.hyperparams)
    except MethodSpecError as exc:
        raise ValueError(str(exc)) from None


# ---- building the model ------------------------------------------------------------------------


# ---- evaluation on held-out seeds --------------------------------------------------------------


def evaluate_model(
    model,
    scenario: str | None = None,
    episodes: int = 10,
    seed: int = EVAL_SEED_BASE,
    env_overrides: Mapping[str, Any] | None = None,
    deterministic: bool = False,
) -> dict[str, Any]:
    """KPIs of ``model`` under the evaluation protocol (episode i on env seed ``seed + i``), sampled actions by default.

    Reward coefficients in ``env_overrides`` are dropped (:func:`evaluation_overrides`): the KPIs are
    measured under the scenario's default reward, whatever reward the model was trained on.
    """
    scenario = str(scenario or getattr(model, "fv_scenario", "network_aware"))
    if env_overrides is None:
        env_overrides = getattr(model, "fv_env_overrides", {})
    env_overrides = evaluation_overrides(env_overrides)
    res = evaluate(policy_from_model(model, deterministic=deterministic), scenario=scenario, episodes=episodes,
                   seed=seed, env_overrides=env_overrides)
    res.pop("per_episode", None)
    return res


# ---- the run folder ----------------------------------------------------------------------------


def planned_env_steps(done_timesteps: int, total_timesteps: int, rollout_timesteps: int, n_agents: int) -> int:
    """Simulator steps a run will have done at its end: SB3 stops at the first whole rollout at or past
    ``total_timesteps``."""
    if done_timesteps >= total_timesteps:
        return done_timesteps // n_agents
    rollouts = math.ceil((total_timesteps - done_timesteps) / rollout_timesteps)
    return (done_timesteps + rollouts * rollout_timesteps) // n_agents


def read_run_config(run_dir: str | Path) -> tuple[TrainConfig, Hyperparams]:
    """The run's options and resolved hyperparameters from ``run_dir/config.yml``, fully checked.

    :raises ValueError: naming the file and what is wrong (missing, not UTF-8, not YAML, a section or a
        field missing or unknown, a value not allowed); never a silent default
    """
    path = Path(run_dir) / CONFIG
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a run folder: {path} does not exist")
    data = read_yaml(path, "run config")
    if not isinstance(data, dict):
        raise ValueError(f"run config {path}: expected a mapping with 'train:' and 'hyperparams:' sections")
    sections = {}
    for section, cls in (("train", TrainConfig), ("hyperparams", Hyperparams)):
        block = data.get(section)
        if not isinstance(block, dict):
            raise ValueError(f"run config {path}: no '{section}:' section" if block is None
                             else f"run config {path}: '{section}:' must be a mapping of field: value")
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [k for k in names if k not in block and not (section == "train" and k in BC_FIELDS)]  # no cloning
        unknown = [k for k in block if k not in names]
        if missing or unknown:
            what = "; ".join(x for x in (f"missing {', '.join(missing)}" if missing else "",
                                         f"unknown {', '.join(map(str, unknown))}" if unknown else "") if x)
            raise ValueError(f"run config {path}: '{section}:' fields do not match this version's ({what})")
        sections[section] = block
    try:
        cfg = TrainConfig(**sections["train"])
        hp = Hyperparams(**sections["hyperparams"])
        for k in ("env_steps", "n_envs", "reward_mode", "run_dir"):
            if getattr(cfg, k) is None:
                raise ValueError(f"train.{k} is null (a run's config holds resolved values)")
        _validate_options(cfg)
        validate_hyperparams(hp, str(path))
        make_config(cfg.scenario, **dict(cfg.env_overrides))
    except (ValueError, TypeError) as exc:
        raise ValueError(f"run config {path}: {exc}") from None
    return cfg, hp


def _is_finished(run_dir: Path) -> dict[str, Any] | None:
    """The saved result of a finished run (``result.json`` says so and ``final_model.zip`` exists), else None."""
    try:
        result = json.loads((run_dir / RESULT).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if isinstance(result, dict) and result.get("status") == "finished" and (run_dir / FINAL_MODEL).is_file():
        return result
    return None


def _session_command(command: Sequence[str] | None) -> list[str]:
    return list(command) if command is not None else [sys.executable, *sys.argv]


# ---- train / resume ----------------------------------------------------------------------------


def train(cfg: TrainConfig, callbacks: Sequence[Any] | None = None, command: Sequence[str] | None = None,
          hparams: bool = True, overwrite: bool = False) -> dict[str, Any]:
    """Train ``cfg.method`` and save everything in ``cfg.run_dir``; return the result dict.

    :param cfg: the run (see :class:`TrainConfig`)
    :param callbacks: extra SB3 callbacks, called after the KPI and evaluation callbacks (so that
        ``self.model.last_eval`` holds the newest held-out evaluation, with its ``env_steps``)
    :param command: the command line to record (default ``sys.argv``)
    :param hparams: with TensorBoard, make the run an HParams session (:mod:`fv_sb3.dashboards.hparams`);
        False for runs that are part of a larger session, e.g. a tuning trial's
    :param overwrite: clear the run files ``run_dir`` holds (:data:`RUN_FILES`) first, instead of refusing them
    :return: ``{"run_dir", "model_path", "env_steps", "timesteps", "wall_s", "status", "final_eval", "model"}``;
        the result (but the model) also goes to ``run_dir/result.json``. ``status`` is ``finished`` or
        ``interrupted`` (Ctrl-C: training stops at the next rollout start with a checkpoint, or at once
        on a second Ctrl-C, the newest checkpoint staying the run's state).
    :raises ValueError: a bad option, or ``run_dir`` already holds a run (continue it with :func:`resume`, or
        pass ``overwrite``), before any work
    :raises FolderInUse: another process is training in ``run_dir``
    """
    cfg, hp = resolve(cfg)
    path = prepare_run_dir(str(cfg.run_dir))
    cmd = _session_command(command)
    with folder_lock(path, "run folder", shlex.join(cmd)):  # one owner for the life of the run
        if overwrite:
            clear_run_dir(path)
        check_new_run(path)
        with torch_threads(cfg.torch_threads):  # restored on return
            return _session(cfg, hp, None, callbacks, cmd, hparams)


@dataclass
class ResumePlan:
    """What :func:`resume` will do, decided (and every input checked) before any work."""

    cfg: TrainConfig
    hp: Hyperparams
    start: tuple[Path, dict[str, Any]] | None
    """the checkpoint to continue from and its state; None: the run is finished, nothing to do"""
    finished: dict[str, Any] | None = None
    """the finished run's ``result.json`` when there is nothing to do"""
    write_result: bool = False
    """the run ended with its final model but was stopped before ``result.json``: write it from the final model"""
    extend: bool = False
    changes: dict[str, Any] = field(default_factory=dict)
    """what :func:`plan_resume` was asked (:func:`run_resume` checks the folder again under its lock)"""


def plan_resume(run_dir: str | Path, extend: bool = False, **changes: Any) -> ResumePlan:
    """Check the run folder and choose what :func:`resume` continues from, before any work.

    :raises ValueError: the folder's config or every checkpoint is unusable, a change not allowed, or a larger
        budget for a finished run without ``extend``
    """
    run_dir = Path(run_dir)
    bad = [k for k in changes if k not in RESUME_CHANGES]
    if bad:
        raise ValueError(f"resume can change only {', '.join(RESUME_CHANGES)}; not {', '.join(bad)} "
                         f"(the run's options are in {run_dir / CONFIG})")
    cfg, hp = read_run_config(run_dir)
    cfg = dataclasses.replace(cfg, **changes, run_dir=str(run_dir))
    _validate_options(cfg)
    check_math_mode_of(run_dir)
    budget = int(cfg.env_steps or 0)
    final = run_dir / FINAL_MODEL
    finished = _is_finished(run_dir)
    if finished is not None:
        done = int(finished.get("env_steps", 0))
        if budget <= done:
            return ResumePlan(cfg, hp, None, finished)
        if not extend:
            raise ValueError(f"{run_dir} is finished ({done} env steps); env_steps={budget} trains it further: "
                             "add --extend (extend=True) to continue it")
        if not has_state(final):
            raise ValueError(f"{final} carries no training state, so the run cannot be continued exactly; "
                             "train a new run with the larger budget")
    start = newest_checkpoint(run_dir, extra=[final] if has_state(final) else [])
    done_steps = int(start[1]["env_steps"])
    if done_steps and not _within_budget(cfg, hp, start[1]):
        raise ValueError(f"env_steps={budget} is below the {done_steps} env steps the checkpoint {start[0]} "
                         "trained: a run cannot be shortened")
    prepare_run_dir(run_dir)
    saved = start[1].get("result")
    if finished is None and start[0] == final and isinstance(saved, dict) and budget <= int(saved["env_steps"]):
        # stopped between the final model and result.json: the final model holds the result
        return ResumePlan(cfg, hp, None, saved, write_result=True, extend=extend, changes=dict(changes))
    return ResumePlan(cfg, hp, start, extend=extend, changes=dict(changes))


def _within_budget(cfg: TrainConfig, hp: Hyperparams, state: Mapping[str, Any]) -> bool:
    """Whether a run with ``cfg.env_steps`` reaches the checkpoint ``state``: SB3 trains whole rollouts, so a
    budget of 20000 env steps with rollouts of 1024 trains 20480, and a checkpoint at 20480 is within it."""
    done_ts, done = int(state["timesteps"]), int(state["env_steps"])
    n_agents = done_ts // done
    rollout = int(hp.n_steps) * int(cfg.n_envs or hp.n_envs) * n_agents
    return done_ts - rollout < int(cfg.env_steps or 0) * n_agents


def resume(run_dir: str | Path, callbacks: Sequence[Any] | None = None, extend: bool = False,
           command: Sequence[str] | None = None, **changes: Any) -> dict[str, Any]:
    """Continue the run in ``run_dir`` exactly from its newest checkpoint, up to its ``env_steps``.

    The resumed run learns what the uninterrupted run would have: the same parameters, ``eval.csv`` and
    ``progress.csv`` (but its wall-clock columns). A finished run is returned as it is, nothing written,
    unless ``env_steps`` is above what it trained and ``extend`` is True: then it continues from its
    final model (which carries the run's state).

    :param extend: train a finished run further, to ``changes["env_steps"]``
    :param command: the command line to add to ``command.txt`` (default ``sys.argv``)
    :param changes: TrainConfig fields to change, among :data:`RESUME_CHANGES` (``env_steps``, ``progress_bar``,
        ``verbose``)
    :return: :func:`train`'s result; for a finished run left as it is, its ``result.json`` with
        ``"resumed": False`` (and ``"result_written": True`` when the run had been stopped between its final
        model and ``result.json``, which is then written from the final model)
    :raises ValueError: see :func:`plan_resume` (before any work)
    """
    return run_resume(plan_resume(run_dir, extend, **changes), callbacks, command)


def run_resume(plan: ResumePlan, callbacks: Sequence[Any] | None = None, command: Sequence[str] | None = None) -> dict[str, Any]:
    """Carry out a :func:`plan_resume`, holding the run folder's lock (the folder is planned again under it,
    in case another process changed it since).

    :raises FolderInUse: another process is training in the run folder
    """
    run_dir = Path(str(plan.cfg.run_dir))
    cmd = _session_command(command)
    with folder_lock(run_dir, "run folder", shlex.join(cmd)):
        plan = plan_resume(run_dir, plan.extend, **plan.changes)
        if plan.start is None:
            if plan.write_result and plan.finished is not None:
                write_result(run_dir, plan.finished)
                return {**plan.finished, "resumed": False, "result_written": True}
            return {**(plan.finished or {}), "resumed": False}
        with torch_threads(plan.cfg.torch_threads):
            return _session(plan.cfg, plan.hp, plan.start, callbacks, cmd)


def _session(cfg: TrainConfig, hp: Hyperparams, start: tuple[Path, dict[str, Any]] | None,
             callbacks: Sequence[Any] | None, command: list[str], hparams: bool = True) -> dict[str, Any]:
    """One training session: from scratch (``start`` None) or from a checkpoint ``(path, state)``; ``hparams``:
    the run is an HParams session (started by a new run, ended when the run finishes)."""
    run_dir = Path(str(cfg.run_dir))
    n_envs = int(cfg.n_envs or hp.n_envs)
    state = start[1] if start is not None else None
    _prepare_run_dir(run_dir, cfg, hp, state, command)
    env = make_vec_env(cfg.scenario, n_envs=n_envs, seed=cfg.seed, reward_mode=str(cfg.reward_mode),
                       env_overrides=cfg.env_overrides, backend=cfg.backend)
    t0 = time.perf_counter()
    logger: RunLogger | None = None
    try:
        n_agents = env.num_envs // n_envs
        total = int(cfg.env_steps or hp.env_steps) * n_agents
        model = build_model(cfg, hp, env) if start is None else load_model(start[0], env=env, device=cfg.device, fast=cfg.fast)
        if start is None and cfg.bc_teacher is not None:  # before the first checkpoint, so a resume never clones again
            clone_teacher(model, cfg, hp.batch_size, hp.gamma, lambda m: evaluate(
                policy_from_model(m), cfg.scenario, cfg.eval_episodes, cfg.eval_seed_base, evaluation_overrides(cfg.env_overrides)))
        logger = run_logger = make_logger(run_dir, cfg.tensorboard, bool(cfg.verbose),
                                          resume=state["logger"] if state else None,
                                          timesteps=state["timesteps"] if state else 0, agents_per_step=n_agents)
        model.set_logger(run_logger)
        if cfg.tensorboard and state is None:
            log_run_start(model, cfg, hp, hparams)
        kpi = KPICallback()
        held_out = None
        if cfg.eval_freq > 0:
            held_out = HeldOutEvalCallback(
                lambda m: evaluate_model(m, cfg.scenario, cfg.eval_episodes, cfg.eval_seed_base, cfg.env_overrides),
                cfg.eval_freq, n_envs, n_agents, run_dir)
        wall_before = float(state.get("wall_s", 0.0)) if state else 0.0
        interrupt = DeferredInterrupt()

        def run_state() -> dict[str, Any]:
            best = run_dir / BEST_MODEL
            return {
                "env_steps": model.num_timesteps // n_agents,
                "timesteps": model.num_timesteps,
                "model": model_state(model),
                "rng": rng_state(model),
                "vec_env": get_vec_env_state(env),
                "logger": run_logger.get_state(),
                "callbacks": {"kpi": kpi.get_state(), "eval": held_out.get_state() if held_out else None,
                              "checkpoints": checkpoints.get_state()},
                "eval_rows": len(held_out.history) if held_out else 0,
                "best_model": best.read_bytes() if held_out and best.is_file() else None,
                "best_model_json": (run_dir / BEST_MODEL_JSON).read_text(encoding="utf-8")
                if held_out and (run_dir / BEST_MODEL_JSON).is_file() else None,
                "wall_s": wall_before + time.perf_counter() - t0,
            }

        checkpoints = RolloutCheckpoints(run_dir, cfg.checkpoint_freq * n_agents, n_agents, run_state, interrupt)
        if state is not None:
            _restore_callbacks(model, env, state, kpi, held_out, checkpoints, run_logger)
        cbs: list[Any] = [kpi, *([held_out] if held_out else []), checkpoints]
        done = int(model.num_timesteps) if state is not None else 0
        if cfg.progress_bar:
            end = planned_env_steps(done, total, model.n_steps * env.num_envs, n_agents)
            cbs.append(EnvStepsProgressBar(done // n_agents, end, n_envs))
        cbs.extend(callbacks or [])
        if state is not None:
            set_rng_state(state["rng"], model)  # last: loading the model reseeded every generator
        status = _learn(model, max(0, total - done), cbs, interrupt, state is None, run_dir, n_agents)
        wall = time.perf_counter() - t0
        board = tensorboard_writer(run_logger) if cfg.tensorboard and hparams else None
        return _session_result(cfg, run_dir, model, status, n_agents, start, wall, run_state, board)
    finally:
        if logger is not None:
            logger.close()
        env.close()


def _prepare_run_dir(run_dir: Path, cfg: TrainConfig, hp: Hyperparams, state: Mapping[str, Any] | None,
                     command: list[str]) -> None:
    """The run folder's files before learning: written fresh for a new run, restored to the checkpoint for a
    resumed one."""
    if state is None:
        write_config(run_dir, dataclasses.asdict(cfg), dataclasses.asdict(hp))
        append_command(run_dir, command)
        write_versions(run_dir)
        for name in (EVAL_CSV, BEST_MODEL, BEST_MODEL_JSON, IMITATION_JSON, BC_MODEL):  # a previous attempt's, if any
            with contextlib.suppress(FileNotFoundError):
                (run_dir / name).unlink()
    else:
        check_versions(run_dir)
        write_config(run_dir, dataclasses.asdict(cfg), dataclasses.asdict(hp))
        append_command(run_dir, command)
        _restore_run_files(run_dir, state, cfg.eval_freq > 0)


def _restore_callbacks(model: Any, env: Any, state: Mapping[str, Any], kpi: Any, held_out: Any, checkpoints: Any,
                       run_logger: RunLogger) -> None:
    """A resumed session's model, VecEnv and callbacks as they were at the checkpoint (random states apart)."""
    set_model_state(model, state["model"])
    set_vec_env_state(env, state["vec_env"])
    kpi.set_state(state["callbacks"]["kpi"])
    if held_out is not None and state["callbacks"]["eval"] is not None:
        held_out.set_state(state["callbacks"]["eval"])
    checkpoints.set_state(state["callbacks"]["checkpoints"])
    run_logger.iteration_offset = checkpoints.iterations


def _learn(model: Any, timesteps: int, cbs: list[Any], interrupt: DeferredInterrupt, fresh: bool, run_dir: Path,
           n_agents: int) -> str:
    """``model.learn`` for ``timesteps`` more; ``finished``, or ``interrupted`` (Ctrl-C; the message says where)."""
    try:
        try:
            with interrupt.installed():
                if timesteps > 0:  # else: resumed from the final model, stopped before its result
                    model.learn(timesteps, callback=CallbackList(cbs), reset_num_timesteps=fresh)
        finally:
            for cb in cbs:  # after an interruption learn() has not ended its callbacks
                if isinstance(cb, EnvStepsProgressBar):
                    cb.close()
    except StopAtCheckpoint as stop:
        print(f"interrupted: checkpoint {stop.path} ({model.num_timesteps // n_agents} env steps); "
              f"continue with: python experiments/train.py --resume --run-dir {run_dir}", file=sys.stderr)
        return "interrupted"
    except KeyboardInterrupt:
        newest = list_checkpoints(run_dir)
        where = f"its newest checkpoint is {newest[-1][1]}" if newest else "it has no checkpoint yet"
        print(f"\ninterrupted at once: {where}", file=sys.stderr)
        return "interrupted"
    return "finished"


def _session_result(cfg: TrainConfig, run_dir: Path, model: Any, status: str, n_agents: int,
                    start: tuple[Path, dict[str, Any]] | None, wall: float, run_state: Any,
                    board: Any = None) -> dict[str, Any]:
    """The session's ``result.json`` (written) and its result; a finished run saves its final model first and
    ends its HParams session on ``board`` (the run's TensorBoard writer, None: no session)."""
    state = start[1] if start is not None else None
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
    if start is not None:
        result["resumed_from"] = int(state["env_steps"]) if state else 0
    if cfg.bc_teacher is not None:
        result["imitation"] = imitation_record(run_dir)
    if status == "finished":
        fault_point("train_end")
        final_state = run_state()  # the run's state at its end: extendable
        result["model_path"] = str(run_dir / FINAL_MODEL)
        if cfg.final_eval:
            fe = evaluate_model(model, cfg.scenario, cfg.eval_episodes, cfg.eval_seed_base, cfg.env_overrides)
            result["final_eval"] = {k: v for k, v in fe.items()
                                    if not isinstance(v, (list, dict)) or k in ("actions", "decision_actions")}
        fault_point("final_eval_done")
        # one step: the final model carries the result, so a kill before result.json loses nothing
        save_checkpoint(run_dir / FINAL_MODEL, model, {**final_state, "result": result})
        fault_point("final_model_saved")
        if board is not None:
            end_run_session(board, result.get("final_eval"), int(model.num_timesteps) // n_agents)
    else:
        result["env_steps"] = int(model.num_timesteps // n_agents)
    write_result(run_dir, result)
    result["model"] = model
    return result


def _restore_run_files(run_dir: Path, state: Mapping[str, Any], evaluating: bool) -> None:
    """The run folder as it was at the checkpoint: ``eval.csv``'s rows, ``best_model.zip`` / ``.json``; the
    temporary files of writes a kill cut short are removed."""
    for tmp in [*run_dir.glob(".*.tmp"), *(run_dir / CHECKPOINTS).glob(".*.tmp")]:
        tmp.unlink(missing_ok=True)
    keep_csv_rows(run_dir / EVAL_CSV, int(state["eval_rows"]))
    if not evaluating:
        return
    for name, key in ((BEST_MODEL, "best_model"), (BEST_MODEL_JSON, "best_model_json")):
        value = state.get(key)
        if value is None:
            with contextlib.suppress(FileNotFoundError):
                (run_dir / name).unlink()
        elif isinstance(value, bytes):
            atomic_write_bytes(run_dir / name, value)
        else:
            atomic_write_text(run_dir / name, value)


__all__ = [
    "RESUME_CHANGES", "ResumePlan", "TrainConfig", "evaluate_model", "plan_resume",
    "planned_env_steps", "read_run_config", "resolve", "resume", "run_resume", "train", "validate_config",
]
