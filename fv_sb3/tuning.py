"""Optuna tuning of the reward weights (Table II, eq. 3) and of PPO: samplers, objective, storage, outputs.

Used by ``hpo/tune_reward.py`` (rl-baselines3-zoo's ``--optimize``, as a script of its own)::

    python hpo/tune_reward.py --trials 50 --n-jobs 2

- :func:`sample_reward_params` and :func:`sample_ppo_params` are pure functions of an Optuna trial
  returning env-option overrides and :class:`~fv_sb3.train.Hyperparams` overrides; transformed values
  (``w_energy = 1 - w_latency``, layer lists, the batch size after its constraint) are recorded with
  ``trial.set_user_attr``.
- :class:`Objective` trains each trial on ``seeds_per_trial`` seeds with the sampled reward and
  hyperparameters and scores the policy under the scenario's **default** reward (the objective must
  not move with the weights being tuned) on held-out env seeds ``20_000 + i``: disjoint from training
  seeds (>= 1e9) and from the final evaluation seeds ``10_000 + i`` of the ablation and of the
  tuned-vs-default comparison.
- Intermediate values (``n_evaluations`` per seed) go to ``trial.report`` at step
  ``seed_index * n_evaluations + j``; the value is the running mean over seeds (seeds already finished
  count with their final value, the current seed with its value at evaluation ``j``). NaN/inf or a
  NaN error from torch prunes the trial (user attr ``diverged``); any other exception fails it (user
  attr ``error``); neither stops the study.
- Storage: a SQLite file by default (``RDBStorage`` with a 60 s lock timeout and a heartbeat, so a
  trial whose process died is marked failed and redone), any SQLAlchemy URL (PostgreSQL for several
  machines). ``--trials`` is the study's target: a rerun with the same storage and name continues up to
  it and keeps every finished trial.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "DEFAULT_PARAMS", "HELDOUT_SEED_BASE", "OBJECTIVES", "Objective", "TuneSettings", "count_finished",
    "create_study", "make_pruner", "make_sampler", "make_storage", "run_study", "sample_ppo_params",
    "sample_reward_params", "write_outputs",
]

HELDOUT_SEED_BASE = 20_000
"""First env seed of the tuning objective's evaluation episodes (disjoint from 10_000 + i and from >= 1e9)."""
TRIAL_SEED_BASE = 1_000
"""Run seed of a trial's k-th training run: 1000 + k (the final comparison retrains with seeds 0..4)."""

OBJECTIVES: dict[str, tuple[str, str]] = {
    "reward": ("episode_reward_mean", "maximize"),
    "completion": ("completion_rate", "maximize"),
    "on_time": ("on_time_rate", "maximize"),
    "battery": ("battery_usage", "minimize"),
}
"""``--objective`` name -> (KPI key of :func:`fv_sb3.evaluation.evaluate`, direction)."""
MULTI_OBJECTIVE: tuple[tuple[str, str], ...] = (("completion_rate", "maximize"), ("battery_usage", "minimize"))
"""``--multi-objective``: completion (max) against battery usage (min)."""

SAMPLERS = ("tpe", "random", "cmaes")
PRUNERS = ("median", "halving", "none")

# ---- search space --------------------------------------------------------------------------------

REWARD_SPACE: dict[str, tuple[float, float, bool]] = {
    # env option: (low, high, log scale); defaults (Table II) are inside every range
    "reward_local": (4.0, 20.0, False),
    "penalty_slow_drone": (0.0, 5.0, False),
    "delay_coef": (0.1, 1.5, False),
    "delay_cap": (1.0, 10.0, False),
    "reward_offload": (2.0, 16.0, False),
    "priority_coef": (0.5, 5.0, False),
    "wait_coef": (0.0, 0.3, False),
    "cloud_cost": (1.0, 10.0, False),
    "penalty_transfer_failed": (5.0, 30.0, False),
    "penalty_invalid": (0.1, 5.0, True),
    "queue_coef": (0.02, 0.5, True),
    "battery_coef": (0.1, 2.0, True),
    "penalty_battery_empty": (2.0, 20.0, False),
    "reward_task_complete": (10.0, 80.0, False),
    "penalty_deadline_miss": (10.0, 60.0, False),
    "w_latency": (0.2, 0.8, False),
}
"""The Table II coefficients and the eq. 3 weight w_L (w_E = 1 - w_L) that the reward sampler draws."""

N_STEPS_CHOICES = (64, 128, 256, 512)
BATCH_CHOICES = (64, 128, 256, 512, 1024)
ACTOR_WIDTHS = (64, 128, 256)
CRITIC_WIDTHS = (64, 128, 256, 512)
GAE_CHOICES = (0.9, 0.92, 0.95, 0.98, 0.99, 1.0)
CLIP_CHOICES = (0.1, 0.2, 0.3, 0.4)

DEFAULT_PARAMS: dict[str, Any] = {
    "reward_local": 10.0, "penalty_slow_drone": 2.0, "delay_coef": 0.5, "delay_cap": 5.0, "reward_offload": 8.0,
    "priority_coef": 2.0, "wait_coef": 0.1, "cloud_cost": 5.0, "penalty_transfer_failed": 15.0,
    "penalty_invalid": 1.0, "queue_coef": 0.1, "battery_coef": 0.5, "penalty_battery_empty": 10.0,
    "reward_task_complete": 40.0, "penalty_deadline_miss": 30.0, "w_latency": 0.5,
    "actor_lr": 3e-4, "critic_lr": 5e-4, "n_epochs": 4, "batch_size": 256, "n_steps": 128, "ent_coef": 0.02,
    "gae_lambda": 0.95, "clip_range": 0.2, "actor_width": 128, "critic_width": 256,
}
"""The paper's defaults (Table II, Section V-D) as raw trial parameters: enqueued as trial 0 of a new study."""


def sample_reward_params(trial) -> dict[str, float]:
    """Env-option overrides of the reward: Table II coefficients and the eq. 3 weights.

    ``w_latency`` is sampled, ``w_energy = 1 - w_latency`` is derived (and recorded as a user attr).
    """
    out: dict[str, float] = {}
    for name, (low, high, log) in REWARD_SPACE.items():
        out[name] = float(trial.suggest_float(name, low, high, log=log))
    out["w_energy"] = 1.0 - out["w_latency"]
    trial.set_user_attr("w_energy", out["w_energy"])
    return out


def sample_ppo_params(trial, n_envs: int = 8, n_agents: int = 4) -> dict[str, Any]:
    """:class:`~fv_sb3.train.Hyperparams` overrides of PPO (zoo-style ``sample_ppo_params``).

    Log-scale learning rates and entropy coefficient; rollout length, batch size, GAE lambda, clip
    range and layer widths from categoricals (two hidden layers each). The minibatch is at most one
    rollout: ``batch_size <= n_envs * n_steps * n_agents`` (agent-steps); the value used is recorded
    as the user attr ``batch_size``, the layer lists as ``actor_net`` / ``critic_net``.
    """
    n_steps = trial.suggest_categorical("n_steps", N_STEPS_CHOICES)
    batch = trial.suggest_categorical("batch_size", BATCH_CHOICES)
    batch_used = min(int(batch), int(n_envs * n_steps * n_agents))
    actor_w = trial.suggest_categorical("actor_width", ACTOR_WIDTHS)
    critic_w = trial.suggest_categorical("critic_width", CRITIC_WIDTHS)
    out: dict[str, Any] = {
        "actor_lr": float(trial.suggest_float("actor_lr", 1e-5, 3e-3, log=True)),
        "critic_lr": float(trial.suggest_float("critic_lr", 1e-5, 3e-3, log=True)),
        "n_epochs": int(trial.suggest_int("n_epochs", 2, 10)),
        "batch_size": batch_used,
        "n_steps": int(n_steps),
        "ent_coef": float(trial.suggest_float("ent_coef", 1e-4, 0.1, log=True)),
        "gae_lambda": float(trial.suggest_categorical("gae_lambda", GAE_CHOICES)),
        "clip_range": float(trial.suggest_categorical("clip_range", CLIP_CHOICES)),
        "actor_net": [int(actor_w)] * 2,
        "critic_net": [int(critic_w)] * 2,
    }
    trial.set_user_attr("batch_size", batch_used)
    trial.set_user_attr("actor_net", out["actor_net"])
    trial.set_user_attr("critic_net", out["critic_net"])
    return out


# ---- the objective -------------------------------------------------------------------------------


@dataclass
class TuneSettings:
    """What one trial does (the objective's part of ``hpo/tune_reward.py``'s arguments)."""

    method: str = "mappo"
    """training method: mappo | ippo | cppo | mappo_masked | mappo_lstm"""
    scenario: str = "network_aware"
    """env preset (fv_sb3.env.list_presets()); its default reward scores the trials"""
    env_steps: int = 30_000
    """simulator steps per training run (the full budget is 200000)"""
    seeds_per_trial: int = 2
    """training runs per trial (run seeds 1000 + k); the trial's value is their mean (at least 2 recommended)"""
    n_evaluations: int = 4
    """evaluations per training run (the last is its final value); the earlier ones are reported to the pruner"""
    eval_episodes: int = 10
    """episodes per evaluation (env seeds 20000 + i, sampled actions, default reward)"""
    objective: str = "reward"
    """reward (team episode reward) | completion | on_time | battery (usage, minimised); see OBJECTIVES"""
    multi_objective: bool = False
    """optimise completion (max) against battery usage (min) and report the Pareto front (no pruning)"""
    out: str = "reports/hpo/study"
    """output folder; trial runs go to out/trials/trial_<n>/seed_<k>"""
    n_envs: int | None = None
    """env copies per run (None: the method's YAML, 8)"""
    tune_reward: bool = True
    """sample the reward weights (else: the default reward is also the training reward)"""
    tune_ppo: bool = True
    """sample PPO's hyperparameters (else: the method's YAML)"""
    tensorboard: bool = True
    """write each trial run's TensorBoard events"""
    dry_run: bool = False
    """no training: a cheap synthetic objective of the parameters (to test storage, workers and resume)"""

    @property
    def directions(self) -> list[str]:
        if self.multi_objective:
            return [d for _, d in MULTI_OBJECTIVE]
        return [OBJECTIVES[self.objective][1]]

    @property
    def metric_keys(self) -> list[str]:
        if self.multi_objective:
            return [k for k, _ in MULTI_OBJECTIVE]
        return [OBJECTIVES[self.objective][0]]


def _is_nan_error(exc: BaseException) -> bool:
    text = str(exc).lower()
    import re

    return re.search(r"\bnan\b", text) is not None or ("invalid values" in text and "constraint" in text)


class _DefaultRewardEval:
    """SB3 callback factory: evaluates with the default reward at given env steps and reports to Optuna."""

    @staticmethod
    def make(thresholds: Sequence[int], n_agents: int, on_eval: Callable[[int, Any], bool]):
        from stable_baselines3.common.callbacks import BaseCallback

        class DefaultRewardEvalCallback(BaseCallback):
            """Calls ``on_eval(j, model)`` when the run passes ``thresholds[j]`` env steps; stops when it returns False."""

            def __init__(self) -> None:
                super().__init__()
                self.next = 0

            def _on_step(self) -> bool:
                if self.next >= len(thresholds) or self.num_timesteps // n_agents < thresholds[self.next]:
                    return True
                j = self.next
                self.next += 1
                return bool(on_eval(j, self.model, self.logger))

        return DefaultRewardEvalCallback()


class Objective:
    """The Optuna objective: sample, train ``seeds_per_trial`` runs, score under the default reward.

    :param settings: what a trial does
    :param train_fn: :func:`fv_sb3.train.train` (replaceable in tests)
    :param evaluate_fn: :func:`fv_sb3.train.evaluate_model` (replaceable in tests); always called with
        ``env_overrides={}`` and ``seed=HELDOUT_SEED_BASE``
    """

    def __init__(self, settings: TuneSettings, train_fn: Callable | None = None, evaluate_fn: Callable | None = None):
        from fv_sb3.env import make_config
        from fv_sb3.train import load_hyperparams

        self.s = settings
        self.n_agents = make_config(settings.scenario).n_drones
        self.n_envs = settings.n_envs or load_hyperparams(settings.method, settings.scenario).n_envs
        if train_fn is None or evaluate_fn is None:
            from fv_sb3.train import evaluate_model, train

            train_fn = train_fn or train
            evaluate_fn = evaluate_fn or evaluate_model
        self.train_fn = train_fn
        self.evaluate_fn = evaluate_fn

    # the metric(s) of one evaluation result
    def _values(self, res: Mapping[str, Any]) -> list[float]:
        return [float(res[k]) for k in self.s.metric_keys]

    def _evaluate(self, model) -> dict[str, Any]:
        return self.evaluate_fn(model, self.s.scenario, self.s.eval_episodes, seed=HELDOUT_SEED_BASE, env_overrides={})

    def __call__(self, trial) -> float | tuple[float, ...]:
        import optuna

        reward = sample_reward_params(trial) if self.s.tune_reward else {}
        ppo = sample_ppo_params(trial, self.n_envs, self.n_agents) if self.s.tune_ppo else {}
        trial.set_user_attr("env_overrides", reward)
        trial.set_user_attr("hyperparams", ppo)
        t0 = time.perf_counter()
        if self.s.dry_run:
            return self._dry_run(trial, reward, ppo)
        E, K = self.s.n_evaluations, self.s.seeds_per_trial
        thresholds = [self.s.env_steps * (j + 1) // E for j in range(E - 1)]
        finals: list[list[float]] = []
        pruned: dict[str, Any] = {}
        per_seed: list[dict[str, Any]] = []

        def report(step: int, values: list[float], last: bool) -> bool:
            """Report the running mean; False when the trial should stop."""
            if not all(math.isfinite(v) for v in values):
                pruned["reason"] = "diverged"
                return False
            if self.s.multi_objective:  # Optuna does not prune multi-objective studies
                return True
            mean = (sum(f[0] for f in finals) + values[0]) / (len(finals) + 1)
            trial.report(mean, step)
            if not last and trial.should_prune():
                pruned["reason"] = f"pruned at step {step}"
                return False
            return True

        for k in range(K):
            run_dir = Path(self.s.out) / "trials" / f"trial_{trial.number:04d}" / f"seed_{k}"

            def on_eval(j: int, model, logger, k=k) -> bool:
                res = self._evaluate(model)
                values = self._values(res)
                for key, v in zip(self.s.metric_keys, values, strict=False):
                    logger.record(f"hpo/{key}", v)
                return report(k * E + j, values, last=False)

            from fv_sb3.train import TrainConfig

            cfg = TrainConfig(
                method=self.s.method, scenario=self.s.scenario, env_steps=self.s.env_steps, seed=TRIAL_SEED_BASE + k,
                run_dir=str(run_dir), n_envs=self.s.n_envs, env_overrides=dict(reward), hyperparams=dict(ppo),
                eval_freq=0, final_eval=False, checkpoint_freq=0, progress_bar=False, tensorboard=self.s.tensorboard,
                torch_threads=1,
            )
            cb = _DefaultRewardEval.make(thresholds, self.n_agents, on_eval)
            try:
                result = self.train_fn(cfg, callbacks=[cb], command=["hpo/tune_reward.py", f"trial={trial.number}"])
            except (ValueError, RuntimeError, FloatingPointError) as exc:
                if _is_nan_error(exc):
                    trial.set_user_attr("diverged", f"{type(exc).__name__}: {exc}"[:500])
                    raise optuna.TrialPruned(f"diverged: {exc}") from None
                trial.set_user_attr("error", f"{type(exc).__name__}: {exc}"[:500])
                raise
            except Exception as exc:
                trial.set_user_attr("error", f"{type(exc).__name__}: {exc}"[:500])
                raise
            if result.get("status") == "interrupted":
                trial.set_user_attr("interrupted", True)
                raise KeyboardInterrupt
            if pruned:
                if pruned["reason"] == "diverged":
                    trial.set_user_attr("diverged", "non-finite objective")
                raise optuna.TrialPruned(pruned["reason"])
            res = self._evaluate(result["model"])
            del result["model"]
            values = self._values(res)
            per_seed.append({"seed": TRIAL_SEED_BASE + k, **{m: v for m, v in zip(self.s.metric_keys, values, strict=False)},
                             "completion_rate": res.get("completion_rate"), "battery_usage": res.get("battery_usage"),
                             "on_time_rate": res.get("on_time_rate"), "episode_reward_mean": res.get("episode_reward_mean")})
            if not report(k * E + E - 1, values, last=k == K - 1):
                if pruned.get("reason") == "diverged":
                    trial.set_user_attr("diverged", "non-finite objective")
                raise optuna.TrialPruned(pruned["reason"])
            finals.append(values)
        trial.set_user_attr("per_seed", per_seed)
        trial.set_user_attr("wall_s", time.perf_counter() - t0)
        means = [sum(f[i] for f in finals) / len(finals) for i in range(len(self.s.metric_keys))]
        return tuple(means) if self.s.multi_objective else means[0]

    def _dry_run(self, trial, reward: Mapping[str, float], ppo: Mapping[str, Any]) -> float | tuple[float, ...]:
        """A synthetic objective of the parameters (no training), for storage / worker / resume tests."""
        import optuna

        time.sleep(float(os.environ.get("FV_HPO_DRY_SLEEP", "0.05")))
        x = sum((v if isinstance(v, (int, float)) else 0.0) for v in reward.values()) + math.log(ppo.get("actor_lr", 3e-4))
        if os.environ.get("FV_HPO_DRY_FAIL") and trial.number % 3 == 1:
            trial.set_user_attr("error", "RuntimeError: synthetic failure")
            raise RuntimeError("synthetic failure")
        if os.environ.get("FV_HPO_DRY_NAN") and trial.number % 3 == 2:
            trial.set_user_attr("diverged", "non-finite objective")
            raise optuna.TrialPruned("diverged")
        trial.set_user_attr("pid", os.getpid())
        if self.s.multi_objective:
            return (x, -x)
        for j in range(self.s.n_evaluations):
            trial.report(x * (j + 1) / self.s.n_evaluations, j)
        return x


# ---- sampler, pruner, storage, study -------------------------------------------------------------


def make_sampler(name: str, seed: int | None, n_startup_trials: int, multi_objective: bool = False):
    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if name == "tpe":
            return optuna.samplers.TPESampler(n_startup_trials=n_startup_trials, seed=seed, multivariate=True)
        if name == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        if name == "cmaes":
            return optuna.samplers.CmaEsSampler(n_startup_trials=n_startup_trials, seed=seed, warn_independent_sampling=False)
    raise ValueError(f"--sampler={name!r} is not allowed; allowed: {', '.join(SAMPLERS)}")


def make_pruner(name: str, n_startup_trials: int):
    import optuna

    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=n_startup_trials, n_warmup_steps=1)
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    if name == "none":
        return optuna.pruners.NopPruner()
    raise ValueError(f"--pruner={name!r} is not allowed; allowed: {', '.join(PRUNERS)}")


def default_storage(out: str | Path) -> str:
    """SQLite file ``<out>/study.db`` (embedded: nothing to start)."""
    return f"sqlite:///{Path(out).resolve() / 'study.db'}"


def normalize_url(url: str) -> str:
    """``postgresql://`` with the driver that is installed: SQLAlchemy 2.1 defaults to psycopg 3, many have psycopg2."""
    if url.startswith("postgresql://") or url.startswith("postgres://"):
        import importlib.util

        if importlib.util.find_spec("psycopg") is None and importlib.util.find_spec("psycopg2") is not None:
            return "postgresql+psycopg2://" + url.split("://", 1)[1]
    return url


def make_storage(url: str):
    """An :class:`optuna.storages.RDBStorage` safe for several processes (lock timeout, heartbeat)."""
    import optuna

    kwargs: dict[str, Any] = {}
    url = normalize_url(url)
    if url.startswith("sqlite"):
        path = url.split(":///", 1)[-1]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        kwargs["engine_kwargs"] = {"connect_args": {"timeout": 60}}
    else:
        kwargs["engine_kwargs"] = {"pool_pre_ping": True}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.storages.RDBStorage(url, heartbeat_interval=30, grace_period=120, **kwargs)


def create_study(storage_url: str, study_name: str, directions: Sequence[str], sampler=None, pruner=None):
    """Create or load (``load_if_exists``) the study; a new one gets the paper's defaults as trial 0."""
    import optuna

    storage = make_storage(storage_url)
    study = optuna.create_study(storage=storage, study_name=study_name, directions=list(directions),
                                sampler=sampler, pruner=pruner, load_if_exists=True)
    if [d.name.lower() for d in study.directions] != [d.lower() for d in directions]:
        raise ValueError(
            f"study {study_name!r} in {storage_url} has directions {[d.name for d in study.directions]}, "
            f"not {list(directions)}: use another --study-name or the same --objective / --multi-objective"
        )
    return study


def count_finished(study) -> int:
    """Trials that count towards ``--trials``: complete, pruned, or failed by an error of their own.

    A trial interrupted by Ctrl-C or lost with its process (failed without an ``error`` attr) does not
    count, so a rerun redoes it.
    """
    from optuna.trial import TrialState

    n = 0
    for t in study.get_trials(deepcopy=False):
        if t.state in (TrialState.COMPLETE, TrialState.PRUNED):
            n += 1
        elif t.state == TrialState.FAIL and "error" in t.user_attrs:
            n += 1
    return n


class StopAtTotal:
    """Optuna callback: stop this worker once the study has ``n_trials`` finished trials (:func:`count_finished`)."""

    def __init__(self, n_trials: int) -> None:
        self.n_trials = n_trials

    def __call__(self, study, trial) -> None:
        if count_finished(study) >= self.n_trials:
            study.stop()


@dataclass
class StudySpec:
    """Everything a worker process needs to join the study (picklable)."""

    storage: str
    study_name: str
    settings: TuneSettings
    sampler: str = "tpe"
    pruner: str = "median"
    n_startup_trials: int = 10
    seed: int | None = 0
    n_trials_total: int = 50
    timeout: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def _load_for_worker(spec: StudySpec, worker: int):
    seed = None if spec.seed is None else spec.seed + 1000 * worker  # distinct proposals per worker
    sampler = make_sampler(spec.sampler, seed, spec.n_startup_trials, spec.settings.multi_objective)
    pruner = make_pruner(spec.pruner, spec.n_startup_trials)
    return create_study(spec.storage, spec.study_name, spec.settings.directions, sampler, pruner)


def worker_main(spec: StudySpec, worker: int, n_trials: int) -> None:
    """Run ``n_trials`` trials of the study in this process (one torch thread)."""
    import optuna

    from fv_sb3.runtime import configure_process

    configure_process(torch_threads=None if spec.settings.dry_run else 1)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    study = _load_for_worker(spec, worker)
    if n_trials <= 0:
        return
    study.optimize(Objective(spec.settings), n_trials=n_trials, timeout=spec.timeout, catch=(Exception,),
                   callbacks=[StopAtTotal(spec.n_trials_total), _Progress(worker, spec.n_trials_total)],
                   gc_after_trial=True)


class _Progress:
    def __init__(self, worker: int, total: int) -> None:
        self.worker, self.total = worker, total

    def __call__(self, study, trial) -> None:
        vals = trial.values if trial.values is not None else "-"
        print(f"[worker {self.worker}] trial {trial.number} {trial.state.name} {vals} "
              f"({count_finished(study)}/{self.total} finished)", flush=True)


def _worker_entry(spec: StudySpec, worker: int, n_trials: int) -> None:
    try:
        worker_main(spec, worker, n_trials)
    except KeyboardInterrupt:
        pass


def run_study(spec: StudySpec, n_jobs: int = 1) -> dict[str, Any]:
    """Run the study up to ``spec.n_trials_total`` finished trials with ``n_jobs`` worker processes.

    :return: ``{"ran": trials run now, "finished": finished trials, "wall_s", "interrupted"}``
    """
    import multiprocessing as mp

    study = _load_for_worker(spec, 0)
    if not study.trials:
        study.enqueue_trial(DEFAULT_PARAMS if spec.settings.tune_reward and spec.settings.tune_ppo else
                            {k: v for k, v in DEFAULT_PARAMS.items()
                             if (k in REWARD_SPACE) == spec.settings.tune_reward}, skip_if_exists=True)
    before = count_finished(study)
    remaining = max(0, spec.n_trials_total - before)
    shares = [remaining // n_jobs + (1 if i < remaining % n_jobs else 0) for i in range(n_jobs)]
    t0 = time.perf_counter()
    interrupted = False
    failed: list[str] = []
    if remaining:
        if n_jobs == 1:
            try:
                worker_main(spec, 0, shares[0])
            except KeyboardInterrupt:
                interrupted = True
        else:
            ctx = mp.get_context("spawn")
            procs = [ctx.Process(target=_worker_entry, args=(spec, i, shares[i]), name=f"hpo-worker-{i}")
                     for i in range(n_jobs) if shares[i] > 0]
            try:
                for i, p in enumerate(procs):
                    p.start()
                    if i == 0:
                        _wait_no_waiting_trials(study, procs[0])
                for p in procs:
                    p.join()
                failed = [f"{p.name} exit code {p.exitcode}" for p in procs if p.exitcode]
            except KeyboardInterrupt:
                interrupted = True
                import signal

                end = time.time() + 15  # a terminal's Ctrl-C reached the workers too: let them finish up first
                for p in procs:
                    if p.pid is not None:
                        p.join(timeout=max(0.0, end - time.time()))
                for p in procs:  # a kill -INT of the parent alone did not reach them
                    if p.is_alive() and p.pid is not None:
                        os.kill(p.pid, signal.SIGINT)
                for p in procs:
                    if p.pid is None:  # never started
                        continue
                    p.join(timeout=60)
                    if p.is_alive():
                        p.terminate()
                        p.join()
    after = count_finished(study)
    return {"ran": after - before, "finished": after, "wall_s": time.perf_counter() - t0, "interrupted": interrupted,
            "shares": shares, "worker_errors": failed}


def _wait_no_waiting_trials(study, first, timeout: float = 300.0) -> None:
    """Start the other workers only once the enqueued trials are taken: on SQLite, two processes popping one
    WAITING trial at the same moment would both run it (SQLite ignores SELECT ... FOR UPDATE)."""
    from optuna.trial import TrialState

    end = time.time() + timeout
    while time.time() < end and first.is_alive():
        if not study.get_trials(deepcopy=False, states=(TrialState.WAITING,)):
            return
        time.sleep(0.05)


# ---- outputs -------------------------------------------------------------------------------------


def trial_yaml(trial, method: str, scenario: str, header: str) -> str:
    """The ``--hyperparams`` YAML of one trial: a full ``default:`` block and an ``env_overrides:`` mapping."""
    import dataclasses as dc

    from fv_sb3.train import load_hyperparams

    hp = load_hyperparams(method, scenario, overrides=trial.user_attrs.get("hyperparams", {}))
    env = dict(trial.user_attrs.get("env_overrides", {}))
    body = {"default": dc.asdict(hp), "env_overrides": env}
    return header + yaml.safe_dump(body, sort_keys=False)


def _complete(study):
    from optuna.trial import TrialState

    return [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]


def _plot(fn, path: Path, **kw) -> str | None:
    """Save an optuna matplotlib plot; return an error text instead of raising."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ax = fn(**kw)
        fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
        fig.set_size_inches(9, 6)
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        plt.close("all")
        return None
    except Exception as exc:  # noqa: BLE001
        plt.close("all")
        return f"{type(exc).__name__}: {exc}"


def write_outputs(study, out: str | Path, settings: TuneSettings, info: Mapping[str, Any]) -> dict[str, Any]:
    """``best.yaml``, ``trials.csv``, ``history.png``, ``importances.png``, ``pareto.png`` and ``summary.md``."""
    import optuna
    from optuna.trial import TrialState
    from optuna.visualization import matplotlib as ovm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trials = study.get_trials(deepcopy=False)
    complete = _complete(study)
    states = {s.name: sum(t.state == s for t in trials) for s in TrialState}
    notes: list[str] = []
    best = None
    pareto: list[Any] = []
    names = settings.metric_keys
    if complete:
        if settings.multi_objective:
            pareto = sorted(study.best_trials, key=lambda t: -t.values[0])
            best = pareto[0]  # the front's highest completion
            (out / "pareto").mkdir(exist_ok=True)
            for t in pareto:
                (out / "pareto" / f"trial_{t.number:04d}.yaml").write_text(
                    trial_yaml(t, settings.method, settings.scenario, _header(study, t, names)))
        else:
            best = study.best_trial
        (out / "best.yaml").write_text(trial_yaml(best, settings.method, settings.scenario, _header(study, best, names)))
    try:
        study.trials_dataframe().to_csv(out / "trials.csv", index=False)
    except Exception as exc:  # noqa: BLE001
        notes.append(f"trials.csv: {exc}")
    if complete:
        if settings.multi_objective:
            for i, name in enumerate(names):
                err = _plot(ovm.plot_optimization_history, out / f"history_{name}.png", study=study,
                            target=lambda t, i=i: t.values[i], target_name=name)
                if err:
                    notes.append(f"history_{name}.png not drawn: {err}")
            err = _plot(ovm.plot_pareto_front, out / "pareto.png", study=study, target_names=names)
            if err:
                notes.append(f"pareto.png not drawn: {err}")
        else:
            err = _plot(ovm.plot_optimization_history, out / "history.png", study=study, target_name=names[0])
            if err:
                notes.append(f"history.png not drawn: {err}")
    if len(complete) >= 2:
        target = (lambda t: t.values[0]) if settings.multi_objective else None
        err = _plot(ovm.plot_param_importances, out / "importances.png", study=study, target=target,
                    target_name=names[0])
        if err:
            notes.append(f"importances.png not drawn: {err}")
    else:
        notes.append("importances.png not drawn: parameter importances need at least 2 complete trials")
    importances: dict[str, float] = {}
    if len(complete) >= 2:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                importances = optuna.importance.get_param_importances(
                    study, target=(lambda t: t.values[0]) if settings.multi_objective else None)
        except Exception as exc:  # noqa: BLE001
            notes.append(f"importances: {exc}")
    summary = _summary(study, settings, info, states, best, pareto, importances, notes, out)
    (out / "summary.md").write_text(summary)
    return {"best": best.number if best is not None else None, "states": states, "notes": notes}


def _header(study, t, names: Sequence[str]) -> str:
    vals = ", ".join(f"{n}={v:.4g}" for n, v in zip(names, t.values, strict=False))
    return (f"# Tuned by hpo/tune_reward.py: study {study.study_name!r}, trial {t.number} ({vals}).\n"
            "# Use: python experiments/train.py --hyperparams best.yaml   (default: PPO hyperparameters, zoo format)\n"
            "# env_overrides: the tuned reward weights (env options); the full-budget evaluation uses the default reward.\n")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _summary(study, s: TuneSettings, info, states, best, pareto, importances, notes, out: Path) -> str:
    names = s.metric_keys
    lines = [f"# Optuna study `{study.study_name}`", ""]
    lines += ["Made by `hpo/tune_reward.py` (rebuild with the same command: finished trials are kept).", ""]
    lines += ["## Settings", "", "| setting | value |", "|-|-|"]
    for k, v in {**dataclasses.asdict(s), **{k: v for k, v in info.items() if k not in ("invocations",)}}.items():
        lines.append(f"| {k} | `{v}` |")
    lines += ["", f"Objective: {' vs '.join(names)} of the policy (sampled actions) under the scenario's **default** "
              f"reward, {s.eval_episodes} episodes on held-out env seeds {HELDOUT_SEED_BASE}+i, mean over "
              f"{s.seeds_per_trial} training seeds (run seeds {TRIAL_SEED_BASE}+k). Trial 0 is the paper's defaults.", ""]
    inv = info.get("invocations") or []
    if inv:
        lines += ["## Runs of this study", "", "| started | command | trials run | wall-clock (s) | interrupted |", "|-|-|-|-|-|"]
        for r in inv:
            lines.append(f"| {r.get('started')} | `{r.get('command')}` | {r.get('ran')} | {r.get('wall_s', 0):.0f} | {r.get('interrupted')} |")
        lines.append("")
    lines += ["## Trials", "", "| state | count |", "|-|-|"] + [f"| {k} | {v} |" for k, v in states.items() if v] + [""]
    complete = _complete(study)
    if best is not None:
        lines += ["## Best trial" + (" (highest completion on the Pareto front)" if s.multi_objective else ""), ""]
        lines.append(f"Trial {best.number}: " + ", ".join(f"{n} = {v:.4g}" for n, v in zip(names, best.values, strict=False)))
        t0 = next((t for t in complete if t.number == 0), None)
        if t0 is not None and not s.multi_objective:
            lines += ["", f"The paper's defaults (trial 0) at the same budget: {names[0]} = {t0.values[0]:.4g}."]
        lines += ["", "`best.yaml` (PPO in the `default:` block, reward weights in `env_overrides:`):", "",
                  "| parameter | value |", "|-|-|"]
        for k, v in best.params.items():
            lines.append(f"| {k} | {_fmt(v)} |")
        for k in ("w_energy", "batch_size", "actor_net", "critic_net"):
            if k in best.user_attrs:
                lines.append(f"| {k} (used) | {_fmt(best.user_attrs[k])} |")
        lines.append("")
    if pareto:
        lines += ["## Pareto front", "", "| trial | " + " | ".join(names) + " |", "|-|" + "-|" * len(names)]
        for t in pareto:
            lines.append(f"| {t.number} | " + " | ".join(f"{v:.4g}" for v in t.values) + " |")
        lines += ["", "![pareto](pareto.png)", ""]
    if complete and not s.multi_objective:
        top = sorted(complete, key=lambda t: t.values[0], reverse=s.directions[0] == "maximize")[:10]
        lines += ["## Top 10", "", f"| trial | {names[0]} | actor_lr | critic_lr | n_epochs | n_steps | batch | ent_coef | w_latency |",
                  "|-|-|-|-|-|-|-|-|-|"]
        for t in top:
            p = t.params
            lines.append(f"| {t.number} | {t.values[0]:.4g} | " + " | ".join(_fmt(p.get(k, "")) for k in (
                "actor_lr", "critic_lr", "n_epochs", "n_steps", "batch_size", "ent_coef", "w_latency")) + " |")
        lines += ["", "![history](history.png)", ""]
    if importances:
        lines += ["## Parameter importances (fANOVA)", "", "| parameter | importance |", "|-|-|"]
        lines += [f"| {k} | {v:.3f} |" for k, v in list(importances.items())[:15]]
        lines += ["", "![importances](importances.png)", ""]
    failed = [t for t in study.get_trials(deepcopy=False) if "error" in t.user_attrs or "diverged" in t.user_attrs]
    if failed:
        lines += ["## Failed or diverged trials", ""]
        lines += [f"- trial {t.number} ({t.state.name}): {t.user_attrs.get('error') or t.user_attrs.get('diverged')}" for t in failed]
        lines.append("")
    comp = out / "comparison.md"
    if comp.exists():
        lines += [comp.read_text().strip(), ""]
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(lines)


def record_invocation(out: str | Path, entry: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Append one run of the script to ``<out>/invocations.json``; return them all."""
    path = Path(out) / "invocations.json"
    data = json.loads(path.read_text()) if path.exists() else []
    data.append(dict(entry))
    path.write_text(json.dumps(data, indent=2))
    return data
