"""The jobs of the ablation grid of Table III: what one job is, where its folder is, how the grid is built.

A **job** is one independent unit of work with its own folder and result file, so a cluster
scheduler could run the jobs as they are (``python -c "from fv_sb3.study.grid import run_job; run_job(job)"``):

- ``train``: train ``method`` on ``scenario`` with ``seed`` (``fv_sb3.training.session``), then evaluate the final
  model on the held-out seeds ``eval_seed_base + i`` (sampled actions, the reference protocol);
- ``heuristic``: evaluate a heuristic of :data:`fv_sb3.evaluation.heuristics.HEURISTICS`, or a policy of the
  user's own (``package.module:Name``, :mod:`fv_sb3.evaluation.policy_spec`), episode ``i`` on env seed
  ``heuristic_seed + i``;
- ``planning``: evaluate a planning reference of :data:`fv_sb3.evaluation.planner.PLANNERS` (``planner``,
  ``oracle``) at its default settings, as a heuristic is (episode ``i`` on env seed ``heuristic_seed + i``);
  its rows are a group of their own, neither heuristic nor learned;
- ``transfer``: evaluate a finished ``train`` job's final model on another scenario (the generalization
  table); it depends on that train job and is submitted when the train job's result exists.

Folders, under ``<out>/<scenario>/`` (``scenario`` = the training scenario, i.e. the report)::

    runs/<method>_s<seed>/train/         the train run (config.yml, command.txt, versions.json, progress.csv,
                                         TensorBoard events, eval.csv, checkpoints/, final_model.zip)
    runs/<method>_s<seed>/result.json    held-out KPIs + per-episode values, the job's settings and the
                                         code version it ran with (written last, atomically)
    runs/<heuristic>/result.json
    runs/<planning reference>/result.json
    generalization/<method>_s<seed>__<eval scenario>/result.json

A **configuration row** ``<method>+<name>`` trains ``method`` with the hyperparameters and env overrides
of the YAML ``<name>.yml`` (:func:`config_row`, ``AblationSettings.configs``), beside the method's own
row: a tuned configuration is its own row of the table, never a replacement of the paper's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fv_sb3.env.layout import EVAL_SEED_BASE, HEURISTIC_SEED_BASE
from fv_sb3.env.presets import study_name
from fv_sb3.evaluation.heuristics import HEURISTICS
from fv_sb3.evaluation.planner import PLANNERS
from fv_sb3.inputs import option, read_yaml
from fv_sb3.marl.saved_models import METHODS

__all__ = [
    "AblationSettings", "CONFIG_MARK", "Job", "JOB_KINDS", "LEARNED", "VARIANTS", "base_method",
    "build_grid", "config_row", "hyperparams_file_of", "train_method",
]


LEARNED = ("mappo", "ippo", "cppo")
"""The learned methods of Table III (MARL / FieldVision, Single-Agent PPO, Centralized PPO)."""
VARIANTS = ("mappo_masked", "mappo_lstm")
"""This project's sb3-contrib additions (MaskablePPO, RecurrentPPO with the CTDE policies)."""
JOB_KINDS = ("train", "heuristic", "transfer", "planning")
TRANSFER_HEURISTICS = ("mmde",)
"""Heuristics also evaluated on the generalization presets (a reference row of the generalization table)."""
RESULT = "result.json"
TRAINING_KEYS = ("env_overrides", "env_steps", "n_envs", "hyperparams", "fast")
"""Settings of the training a train job runs and a transfer job's model comes from."""
CURVE_KEYS = ("eval_freq", "eval_episodes_during_training")
"""Settings of a train job's held-out learning curve (``train/eval.csv``)."""
RECORDED_ONLY = ("hyperparams_file", "hyperparams_sha256")
"""Settings recorded for the reader but not compared (the resolved hyperparameters are)."""


@dataclass
class AblationSettings:
    """What every job of one ablation shares (the budget and the evaluation protocol). Each field is declared
    once (:func:`fv_sb3.inputs.option`: default, check, help); ``experiments/ablation.py`` makes its flags
    and checks from the declarations."""

    env_steps: int | None = option(None, "training budget in simulator steps (None: the method's YAML, the paper's 200k)",
                                   check="int>=1", none="the method's YAML")
    episodes: int = option(10, "held-out evaluation episodes per trained seed (env seeds eval_seed_base + i), also per "
                           "generalization cell", check="int>=1")
    heuristic_episodes: int = option(30, "episodes per heuristic (env seeds heuristic_seed + i; the default is the reference "
                                     "protocol's)", check="int>=1")
    eval_seed_base: int = option(EVAL_SEED_BASE, "held-out episode i of a learned method runs on env seed eval_seed_base + i",
                                 check="int>=0")
    heuristic_seed: int = option(HEURISTIC_SEED_BASE, "heuristic episode i runs on env seed heuristic_seed + i (reference "
                                 "protocol)", check="int>=0")
    hyperparams_file: str | None = option(None, "a YAML replacing fv_sb3/marl/hyperparams/<method>.yml for every built-in "
                                          "learned method (e.g. hpo/tune_reward.py's best.yaml; a method of your own reads "
                                          "its own)", check="str", none="")
    eval_freq: int = option(20_000, "simulator steps between held-out evaluations during training (the learning curves of "
                            "Fig. 4)", check="int>=0", allowed="an integer >= 0 (0 disables)")
    eval_episodes_during_training: int = option(10, "episodes per held-out evaluation during training", check="int>=1")
    checkpoint_freq: int = option(50_000, "simulator steps between checkpoints (what an interrupted job resumes from)",
                                  check="int>=0", allowed="an integer >= 0 (0 disables)")
    n_envs: int | None = option(None, "env copies per training run (None: the YAML's)", check="int>=1", none="the YAML's")
    fast: bool = option(True, "train through fv_sb3.marl.algorithms' fast rollout and update loops (same math and draws as "
                        "SB3); False: SB3's own", check="bool")
    env_overrides: dict[str, Any] = option({}, "env options every job trains and evaluates with on top of its scenario's "
                                           "preset (a fleet-size study's n_drones and server_scaling); recorded in each "
                                           "job's settings", check="mapping")
    configs: dict[str, str] = option({}, "row name of a configuration (<method>+<name>) -> its YAML, which replaces the "
                                     "method's own for that row", check="mapping")
    custom_methods: dict[str, str] = option({}, "row name of a learned method of the user's own -> its "
                                            "package.module:factory (fv_sb3.marl.method_spec)", check="mapping")
    portable_math: bool = option(False, "the portable math mode (fv_sb3.machine): the same bytes on every x86-64 CPU with "
                                 "AVX2, at a cost in speed (docs/results.md#reproducing-on-another-machine); "
                                 "FV_PORTABLE_MATH=1 does the same; recorded in the settings of the learned methods' jobs, "
                                 "so a folder of the other mode is never reused", check="bool")


@dataclass(frozen=True)
class Job:
    """One (kind, method, scenario, seed[, eval scenario]) unit of the grid, with its folder."""

    kind: str
    method: str
    scenario: str
    folder: str
    seed: int | None = None
    eval_scenario: str | None = None
    depends_on: str | None = None
    """folder of the train job this transfer job evaluates"""
    policy: str | None = None
    """``package.module:Name`` of a user's policy (a heuristic-kind job named ``method``)"""

    @property
    def key(self) -> str:
        return self.folder

    @property
    def label(self) -> str:
        s = f"{self.method}" + (f" s{self.seed}" if self.seed is not None else "")
        return s + (f" -> {self.eval_scenario}" if self.eval_scenario else f" @ {self.scenario}")


CONFIG_MARK = "+"
"""Joins a training method and a configuration's name in a row name: ``mappo+lean_battery``."""


def base_method(method: str) -> str:
    """The training method of a row: ``mappo`` for ``mappo`` and for the configuration row ``mappo+NAME``."""
    return method.split(CONFIG_MARK, 1)[0]


def config_row(path: str | Path) -> str:
    """The row name of a configuration file, ``<method>+<file stem>``.

    A configuration is a hyperparameter YAML (a ``default:`` block, optional per-scenario blocks and
    ``env_overrides:``) with a top-level ``method:`` naming the training method.

    :raises ValueError: the file is not YAML or names no training method
    :raises InputError: (a ValueError) the file is missing or unreadable
    """
    data = read_yaml(path, "configuration file")
    method = data.get("method") if isinstance(data, Mapping) else None
    if method not in METHODS:
        raise ValueError(f"configuration file {path}: method: {method!r} is not allowed; allowed: {', '.join(METHODS)} "
                         "(a top-level key naming the method the file's hyperparameters train)")
    return f"{method}{CONFIG_MARK}{Path(path).stem}"


def train_method(method: str, st: AblationSettings) -> str:
    """What a learned row trains (``TrainConfig.method``): the method of a built-in or configuration row, the
    ``package.module:factory`` of a method of the user's own."""
    return st.custom_methods.get(method) or base_method(method)


def hyperparams_file_of(method: str, st: AblationSettings) -> str | None:
    """The YAML that replaces ``method``'s own: its configuration file for a configuration row, None for a method of
    the user's own, else ``st.hyperparams_file`` (None: ``fv_sb3/marl/hyperparams/<method>.yml``).

    :raises ValueError: a configuration row whose file is not in ``st.configs``
    """
    if method in st.custom_methods:  # a method of the user's own reads its own YAML (fv_sb3.marl.method_spec)
        return None
    if CONFIG_MARK not in method:
        return st.hyperparams_file
    if method not in st.configs:
        raise ValueError(f"row {method!r} is a configuration: give its YAML file in --methods")
    return st.configs[method]


def study_dir(out: str | Path, scenario: str) -> Path:
    """The folder of one scenario's study under ``out``: the preset's name, ``mix_reference`` for a mixture
    (:func:`fv_sb3.env.presets.study_name`)."""
    return Path(out) / study_name(scenario)


def train_folder(out: str | Path, scenario: str, method: str, seed: int) -> Path:
    return study_dir(out, scenario) / "runs" / f"{method}_s{seed}"


def build_grid(
    out: str | Path,
    scenarios: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    transfer_scenarios: Mapping[str, Sequence[str]] | None = None,
    policies: Mapping[str, str] | None = None,
    custom: Sequence[str] = (),
) -> list[Job]:
    """Every job of the ablation, heuristics first (cheap), then train jobs seed-major, then transfers.

    :param methods: learned methods (``fv_sb3.training.session.METHODS``), configuration rows (``mappo+NAME``),
        heuristics (``HEURISTICS``) and planning references (``PLANNERS``), mixed
    :param transfer_scenarios: training scenario -> scenarios its trained models are also evaluated on
    :param policies: the user's policies, table name -> ``package.module:Name`` (heuristic-kind jobs)
    :param custom: the rows of ``methods`` that are learned methods of the user's own (train jobs)
    """
    out = Path(out)

    def learned(m: str) -> bool:
        return base_method(m) in METHODS or m in custom

    jobs: list[Job] = []
    for sc in scenarios:
        for m in methods:
            if m in HEURISTICS:
                jobs.append(Job("heuristic", m, sc, str(study_dir(out, sc) / "runs" / m)))
        for name, spec in (policies or {}).items():
            jobs.append(Job("heuristic", name, sc, str(study_dir(out, sc) / "runs" / name), policy=spec))
        for m in methods:
            if m in PLANNERS:
                jobs.append(Job("planning", m, sc, str(study_dir(out, sc) / "runs" / m)))
        for s in seeds:
            for m in methods:
                if learned(m):
                    jobs.append(Job("train", m, sc, str(train_folder(out, sc, m, s)), seed=s))
        for ev in (transfer_scenarios or {}).get(sc, ()):
            for m in methods:
                if m in TRANSFER_HEURISTICS:
                    folder = study_dir(out, sc) / "generalization" / f"{m}__{ev}"
                    jobs.append(Job("heuristic", m, sc, str(folder), eval_scenario=ev))
        for s in seeds:
            for m in methods:
                if not learned(m):
                    continue
                for ev in (transfer_scenarios or {}).get(sc, ()):
                    folder = study_dir(out, sc) / "generalization" / f"{m}_s{s}__{ev}"
                    jobs.append(Job("transfer", m, sc, str(folder), seed=s, eval_scenario=ev,
                                    depends_on=str(train_folder(out, sc, m, s))))
    return jobs


