"""The tuning objective: train seeds with the sampled reward, score under the default reward on held-out seeds.

:class:`Objective` trains each trial on ``seeds_per_trial`` runs (run seeds ``1000 + k``) with the
sampled reward and hyperparameters and scores each policy under the scenario's **default** reward
(the objective must not move with the weights being tuned) on env seeds
:data:`~fv_sb3.env.layout.TUNING_SEED_BASE` + i: disjoint from training seeds (>= 1e9) and from the
final evaluation seeds :data:`~fv_sb3.env.layout.EVAL_SEED_BASE` + i of the ablation
and of the tuned-vs-default comparison.

Intermediate values (``n_evaluations`` per seed) go to ``trial.report`` at step
``seed_index * n_evaluations + j``; the value is the running mean over seeds (seeds already finished
count with their final value, the current seed with its value at evaluation ``j``). NaN/inf or a NaN
error from torch prunes the trial (user attr ``diverged``); any other exception fails it (user attr
``error``); neither stops the study.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import optuna
from stable_baselines3.common.callbacks import BaseCallback

from fv_sb3.env import make_config
from fv_sb3.env.layout import TUNING_SEED_BASE
from fv_sb3.marl.hyperparams import load_hyperparams
from fv_sb3.marl.saved_models import evaluation_overrides
from fv_sb3.training.locks import folder_lock
from fv_sb3.training.session import TrainConfig, evaluate_model, train
from fv_sb3.tuning.settings import TRIAL_SEED_BASE, TuneSettings
from fv_sb3.tuning.space import sample_ppo_params, sample_reward_params

__all__ = ["DefaultRewardEvalCallback", "Objective", "ObjectiveFactory"]

ObjectiveFactory = Callable[[TuneSettings], Callable[[optuna.Trial], "float | tuple[float, ...]"]]
"""What builds a worker's objective from the settings: :class:`Objective` (picklable, for worker processes)."""


def _is_nan_error(exc: BaseException) -> bool:
    text = str(exc).lower()
    return re.search(r"\bnan\b", text) is not None or ("invalid values" in text and "constraint" in text)


class DefaultRewardEvalCallback(BaseCallback):
    """Calls ``on_eval(j, model, logger)`` when the run passes ``thresholds[j]`` env steps; stops the run
    when it returns False (the trial is pruned or diverged)."""

    def __init__(self, thresholds: Sequence[int], n_agents: int, on_eval: Callable[[int, Any, Any], bool]) -> None:
        super().__init__()
        self.thresholds = list(thresholds)
        self.n_agents = n_agents
        self.on_eval = on_eval
        self.next = 0

    def _on_step(self) -> bool:
        if self.next >= len(self.thresholds) or self.num_timesteps // self.n_agents < self.thresholds[self.next]:
            return True
        j = self.next
        self.next += 1
        return bool(self.on_eval(j, self.model, self.logger))


class Objective:
    """The Optuna objective: sample, train ``seeds_per_trial`` runs, score under the default reward.

    :param settings: what a trial does
    :param train_fn: :func:`fv_sb3.training.session.train` (replaceable in tests)
    :param evaluate_fn: :func:`fv_sb3.training.session.evaluate_model` (replaceable in tests); always called with
        ``seed=TUNING_SEED_BASE`` and the scenario's own env options, never a reward coefficient (``env_overrides={}`` on a
        preset)
    """

    def __init__(self, settings: TuneSettings, train_fn: Callable | None = None, evaluate_fn: Callable | None = None):
        self.s = settings
        self.n_agents = make_config(settings.scenario, **settings.env_overrides).n_drones
        self.n_envs = settings.n_envs or load_hyperparams(settings.method, settings.scenario).n_envs
        self.train_fn = train_fn or train
        self.evaluate_fn = evaluate_fn or evaluate_model

    def _values(self, res: Mapping[str, Any]) -> list[float]:
        """The metric(s) of one evaluation result."""
        return [float(res[k]) for k in self.s.metric_keys]

    def _evaluate(self, model) -> dict[str, Any]:
        return self.evaluate_fn(model, self.s.scenario, self.s.eval_episodes, seed=TUNING_SEED_BASE,
                                env_overrides=evaluation_overrides(self.s.env_overrides))

    def __call__(self, trial: optuna.Trial) -> float | tuple[float, ...]:
        folder = Path(self.s.out) / "trials" / f"trial_{trial.number:04d}"
        folder.mkdir(parents=True, exist_ok=True)
        with folder_lock(folder, "trial folder"):  # one owner: a second process on the same --out is refused
            return self._run(trial)

    def _run(self, trial: optuna.Trial) -> float | tuple[float, ...]:
        reward = sample_reward_params(trial) if self.s.tune_reward else {}
        ppo = sample_ppo_params(trial, self.n_envs, self.n_agents) if self.s.tune_ppo else {}
        trial.set_user_attr("env_overrides", reward)
        trial.set_user_attr("hyperparams", ppo)
        t0 = time.perf_counter()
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

            cfg = TrainConfig(
                method=self.s.method, scenario=self.s.scenario, env_steps=self.s.env_steps, seed=TRIAL_SEED_BASE + k,
                run_dir=str(run_dir), n_envs=self.s.n_envs, env_overrides={**self.s.env_overrides, **reward},
                hyperparams=dict(ppo),
                eval_freq=0, final_eval=False, checkpoint_freq=0, progress_bar=False, tensorboard=self.s.tensorboard,
                torch_threads=1,
            )
            cb = DefaultRewardEvalCallback(thresholds, self.n_agents, on_eval)
            try:
                result = self.train_fn(cfg, callbacks=[cb], command=["hpo/tune_reward.py", f"trial={trial.number}"],
                                       hparams=False)  # the trial is the HParams session (the study's board)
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
