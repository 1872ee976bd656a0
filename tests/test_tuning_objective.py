"""fv_sb3.tuning.Objective: trains with the sampled reward, scores under the default one, survives failures."""

from __future__ import annotations

from types import SimpleNamespace

import optuna
import pytest
from optuna.trial import TrialState

from fv_sb3 import tuning
from fv_sb3.env.layout import TUNING_SEED_BASE

optuna.logging.set_verbosity(optuna.logging.WARNING)


class _Logger:
    def record(self, *a, **k):
        pass


def _fake_training(calls: dict, metric=lambda cfg: 1.0, fail=None):
    """A train_fn that drives the pruning callback like SB3 would, and an evaluate_fn recording its env_overrides."""

    def train_fn(cfg, callbacks=(), command=None, hparams=True):
        calls.setdefault("train_overrides", []).append(dict(cfg.env_overrides))
        if fail is not None:
            fail(cfg)
        model = SimpleNamespace(cfg=cfg, logger=_Logger())
        for cb in callbacks:
            cb.model = model
            for t in range(0, cfg.env_steps * 4 + 1, 4 * 8):
                cb.num_timesteps = t
                if not cb._on_step():
                    break
        return {"status": "finished", "model": model}

    def evaluate_fn(model, scenario, episodes, seed, env_overrides):
        calls.setdefault("eval", []).append((dict(env_overrides), seed))
        v = metric(model.cfg)
        return {"episode_reward_mean": v, "completion_rate": v, "on_time_rate": v, "battery_usage": v}

    return train_fn, evaluate_fn


def test_objective_trains_with_the_sampled_reward_and_scores_with_the_default_one(tmp_path):
    calls: dict = {}
    settings = tuning.TuneSettings(env_steps=1000, seeds_per_trial=2, n_evaluations=4, out=str(tmp_path))
    objective = tuning.Objective(settings, *_fake_training(calls, metric=lambda cfg: float(cfg.seed)))
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.RandomSampler(seed=0))
    study.optimize(objective, n_trials=2)
    assert all(o and o != {} for o in calls["train_overrides"])  # trained with a sampled reward
    assert calls["eval"] and all(ov == {} and seed == TUNING_SEED_BASE for ov, seed in calls["eval"])
    t = study.trials[0]
    assert t.state == TrialState.COMPLETE
    assert t.value == pytest.approx((tuning.TRIAL_SEED_BASE + tuning.TRIAL_SEED_BASE + 1) / 2)  # mean over the run seeds
    assert sorted(t.intermediate_values) == list(range(8))  # seed_index * n_evaluations + j
    assert t.intermediate_values[7] == pytest.approx(t.value)


def test_failing_and_diverging_trials_do_not_stop_the_study(tmp_path):
    calls: dict = {}
    count = {"n": 0}

    def fail(cfg):
        count["n"] += 1
        if count["n"] == 1:
            raise RuntimeError("simulator exploded")
        if count["n"] == 2:
            raise ValueError("Expected parameter logits to satisfy the constraint, but found invalid values: tensor([[nan, nan]])")

    settings = tuning.TuneSettings(env_steps=400, seeds_per_trial=2, n_evaluations=2, out=str(tmp_path))
    metric = lambda cfg: float("nan") if count["n"] == 3 else 1.0  # noqa: E731
    objective = tuning.Objective(settings, *_fake_training(calls, metric=metric, fail=fail))
    study = optuna.create_study(direction="maximize")
    study.optimize(objective, n_trials=5, catch=(Exception,))
    states = [t.state for t in study.trials]
    assert states[:3] == [TrialState.FAIL, TrialState.PRUNED, TrialState.PRUNED]
    assert "simulator exploded" in study.trials[0].user_attrs["error"]
    assert "diverged" in study.trials[1].user_attrs and "diverged" in study.trials[2].user_attrs
    assert states[3:] == [TrialState.COMPLETE, TrialState.COMPLETE]
    assert tuning.count_finished(study) == 5
