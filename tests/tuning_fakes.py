"""A fast stand-in for the tuning objective, and ``hpo/tune_reward.py`` run with it (no training).

``FakeObjective`` samples like :class:`fv_sb3.tuning.Objective` and returns a synthetic value of the
parameters, so that storage, worker processes, resume, Ctrl-C and kill -9 can be tested in seconds.
As a script::

    python tests/tuning_fakes.py [--sleep S] -- <hpo/tune_reward.py options>

runs ``hpo/tune_reward.py``'s ``main`` with the fake objective, each trial sleeping S seconds.
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import math
import sys
import time
from pathlib import Path

import optuna

from fv_sb3.tuning import TuneSettings, sample_ppo_params, sample_reward_params

ROOT = Path(__file__).resolve().parents[1]


class FakeObjective:
    """The sampled parameters' sum (plus log actor_lr) after ``sleep`` seconds; reported at each evaluation."""

    def __init__(self, settings: TuneSettings, sleep: float = 0.05) -> None:
        self.s = settings
        self.sleep = sleep

    def __call__(self, trial: optuna.Trial) -> float | tuple[float, float]:
        reward = sample_reward_params(trial) if self.s.tune_reward else {}
        ppo = sample_ppo_params(trial) if self.s.tune_ppo else {}
        trial.set_user_attr("env_overrides", reward)
        trial.set_user_attr("hyperparams", ppo)
        time.sleep(self.sleep)
        x = sum(reward.values()) + math.log(ppo.get("actor_lr", 3e-4))
        if self.s.multi_objective:
            return x, -x
        for j in range(self.s.n_evaluations):
            trial.report(x * (j + 1) / self.s.n_evaluations, j)
        return x


def load_script(rel: str):
    """A script of the suite (``hpo/tune_reward.py``) imported as a module."""
    name = Path(rel).stem
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / rel)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses resolve the Args annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


def main(argv: list[str]) -> int:
    own, rest = (argv[: argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else ([], argv)
    p = argparse.ArgumentParser()
    p.add_argument("--sleep", type=float, default=0.05)
    a = p.parse_args(own)
    import tuning_fakes  # this file under its module name: worker processes unpickle the factory from it

    factory = functools.partial(tuning_fakes.FakeObjective, sleep=a.sleep)
    return load_script("hpo/tune_reward.py").main(rest, objective_factory=factory)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
