"""The ablation grid of Table III: the settings that define a job, planning (skip, redo, refuse), running one
job, and running the grid through :mod:`fv_sb3.scheduler`. The jobs themselves are in :mod:`fv_sb3.study.jobs`,
their result files in :mod:`fv_sb3.study.results`.

**Settings.** :func:`job_settings` lists what defines a job's numbers: kind, method, scenario, seed,
env overrides, the training budget ``env_steps`` and ``n_envs``, episodes and evaluation seed base,
the resolved hyperparameters (with the hyperparameter file and its content hash, recorded but not
compared: the values are), ``fast``, and for train jobs the learning-curve schedule. A result
written before results recorded their settings gets them from what it does record (its
``train/config.yml`` and its KPIs, :func:`recorded_settings`), so an older record stays usable.

**Skip, redo, refuse.** :func:`plan_grid` reads every job folder: a job is skipped when its result
exists and its settings match (another code version is not a mismatch, only counted); run when it
has no result (a train job with checkpoints resumes through :func:`fv_sb3.training.session.resume`); redone when
its result file is corrupt (not JSON, truncated, keys missing). Settings that differ stop the grid
before any work (:class:`SettingsMismatch`) unless the plan was made with ``overwrite``, which
clears and redoes those jobs. The final model is used, not ``best_model.zip`` (selected on the same
held-out seeds).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fv_sb3.deploy.model_policy import policy_from_model
from fv_sb3.env.obs_options import OBS_OPTIONS
from fv_sb3.evaluation.planner import PlannerSettings, make_planner
from fv_sb3.evaluation.policy_spec import load_policy_spec
from fv_sb3.evaluation.protocol import evaluate
from fv_sb3.inputs import InputError, read_json, read_yaml
from fv_sb3.io import atomic_write_json
from fv_sb3.lifecycle import fault_point, light_spawn_main, pool_worker_start
from fv_sb3.machine import MathModeError, machine_info, math_mode
from fv_sb3.marl.hyperparams import HYPERPARAMS_DIR
from fv_sb3.marl.method_spec import is_method_spec, load_method_spec
from fv_sb3.marl.saved_models import load_model
from fv_sb3.scheduler import Executor, PoolExecutor, SerialExecutor, run_tasks
from fv_sb3.study.jobs import (
    CURVE_KEYS,
    JOB_KINDS,
    RECORDED_ONLY,
    RESULT,
    TRAINING_KEYS,
    AblationSettings,
    Job,
    base_method,
    hyperparams_file_of,
    train_method,
)
from fv_sb3.study.progress import WorkBar
from fv_sb3.study.results import CorruptResult, is_finished, read_result
from fv_sb3.training.checkpoints import has_state
from fv_sb3.training.imitation import BC_DEFAULTS
from fv_sb3.training.run_folder import EVAL_CSV, FINAL_MODEL, RunFileError, read_eval_csv
from fv_sb3.training.session import TrainConfig, resolve, resume, train

__all__ = [
    "EVAL_EPISODE_COST", "GridPlan", "GridReport", "SettingsMismatch", "check_math_mode", "code_version", "job_cost",
    "job_settings", "mismatch_message",
    "plan_grid", "recorded_settings", "result_record", "run_grid", "run_job", "settings_diff",
    "training_settings",
]

# ---- the settings that define a job ------------------------------------------------------------


def _plain(value: Any) -> Any:
    """``value`` as JSON gives it back (tuples become lists), so recorded and asked settings compare equal."""
    return json.loads(json.dumps(value, default=str))


def _sha256(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


_TRAINING_CACHE: dict[tuple[Any, ...], dict[str, Any]] = {}


def training_settings(method: str, scenario: str, st: AblationSettings) -> dict[str, Any]:
    """The resolved training settings of ``method`` on ``scenario`` (YAML defaults filled in).

    :raises ValueError: a bad hyperparameter file or value (the message names the file)
    :raises InputError: (a ValueError) the hyperparameter file is missing or unreadable
    """
    file = hyperparams_file_of(method, st)
    trains = train_method(method, st)
    key = (method, trains, scenario, st.env_steps, st.n_envs, file, st.fast, st.eval_seed_base,
           st.eval_episodes_during_training, json.dumps(st.env_overrides, sort_keys=True, default=str))
    if key not in _TRAINING_CACHE:
        cfg, hp = resolve(TrainConfig(
            method=trains, scenario=scenario, env_steps=st.env_steps, n_envs=st.n_envs,
            hyperparams_file=file, fast=st.fast, eval_seed_base=st.eval_seed_base,
            eval_episodes=st.eval_episodes_during_training, run_dir="-", env_overrides=dict(st.env_overrides),
        ))
        custom = trains != base_method(method)  # a method of the user's own: its YAML's keys are its hyperparameters
        source = Path(file) if file else load_method_spec(trains).hyperparams_file if custom else HYPERPARAMS_DIR / f"{method}.yml"
        _TRAINING_CACHE[key] = _plain({
            "env_overrides": dict(cfg.env_overrides), "env_steps": cfg.env_steps, "n_envs": cfg.n_envs,
            "hyperparams": dict(cfg.hyperparams) if custom else dataclasses.asdict(hp), "fast": bool(cfg.fast),
            "hyperparams_file": file, "hyperparams_sha256": _sha256(source),
            **({"method_spec": trains} if custom else {}), **_imitation_setting(dataclasses.asdict(cfg)),
        })
    return dict(_TRAINING_CACHE[key])


def _imitation_setting(train: Mapping[str, Any]) -> dict[str, Any]:
    """``{"imitation": {bc_teacher, bc_episodes, ...}}`` of a run that clones a teacher before PPO, ``{}`` for one that does
    not (left out, so that the settings of results made before cloning existed compare alike)."""
    if train.get("bc_teacher") is None:
        return {}
    return {"imitation": {k: train.get(k) for k in ("bc_teacher", *BC_DEFAULTS)}}


def job_settings(job: Job, st: AblationSettings) -> dict[str, Any]:
    """The settings that define ``job``'s result under ``st`` (see the module docstring)."""
    base = {"kind": job.kind, "method": job.method, "scenario": job.scenario}
    if job.kind == "heuristic":
        return _plain({**base, "eval_scenario": job.eval_scenario, "policy": job.policy,
                       "env_overrides": dict(st.env_overrides),
                       "episodes": st.heuristic_episodes, "heuristic_seed": st.heuristic_seed})
    if job.kind == "planning":
        return _plain({**base, "env_overrides": dict(st.env_overrides), "episodes": st.heuristic_episodes,
                       "heuristic_seed": st.heuristic_seed, "planner": dataclasses.asdict(PlannerSettings())})
    training = training_settings(job.method, job.scenario, st)
    if st.portable_math:  # absent in the fast mode, so that results of either age compare alike
        training["math_mode"] = "portable"
    out = {**base, "seed": job.seed, "episodes": st.episodes, "eval_seed_base": st.eval_seed_base, **training}
    if job.kind == "transfer":
        return _plain({**out, "eval_scenario": job.eval_scenario})
    return _plain({**out, "eval_freq": st.eval_freq, "eval_episodes_during_training": st.eval_episodes_during_training})


def _settings_from_run_dir(run_dir: Path) -> dict[str, Any] | None:
    """Training and curve settings of a train run, from its ``config.yml``; None when it has none readable."""
    try:
        saved = read_yaml(run_dir / "config.yml", "run config")
        t, hp = saved["train"], saved["hyperparams"]
        if is_method_spec(t["method"]):  # a method of the user's own records its YAML's keys in train.hyperparams
            hp = t["hyperparams"]
        return _plain({
            "method": t["method"], "scenario": t["scenario"], "seed": t["seed"],
            "env_overrides": t.get("env_overrides") or {}, "env_steps": t["env_steps"], "n_envs": t["n_envs"],
            "hyperparams": hp, "fast": t.get("fast"), "eval_freq": t["eval_freq"],
            "eval_episodes_during_training": t["eval_episodes"], "eval_seed_base": t["eval_seed_base"],
            "hyperparams_file": t.get("hyperparams_file"), "hyperparams_sha256": None, **_imitation_setting(t),
        })
    except (InputError, KeyError, TypeError):
        return None


def recorded_settings(job: Job, data: Mapping[str, Any]) -> dict[str, Any]:
    """The settings ``job``'s result ``data`` was made with: recorded, or derived from what it records.

    A result without recorded settings gets them from its KPIs (episodes, first seed, env overrides)
    and, for a train or transfer job, the train run's ``config.yml`` (training settings and schedule).

    :raises CorruptResult: the settings cannot be derived (the train run's config.yml is unreadable)
    """
    if isinstance(data.get("settings"), dict):
        return dict(data["settings"])
    rec, k = data["job"], data["kpis"]
    base = {"kind": rec["kind"], "method": rec["method"], "scenario": rec["scenario"]}
    if rec["kind"] == "heuristic":
        return _plain({**base, "eval_scenario": rec.get("eval_scenario"), "policy": rec.get("policy"),
                       "env_overrides": k.get("env_overrides") or {}, "episodes": k["episodes"],
                       "heuristic_seed": k["seed"]})
    run_dir = Path(job.folder if rec["kind"] == "train" else str(job.depends_on)) / "train"
    trained = _settings_from_run_dir(run_dir)
    if trained is None:
        raise CorruptResult(f"{Path(job.folder) / RESULT}: records no settings and {run_dir / 'config.yml'} "
                            "is unreadable, so they cannot be derived")
    out = {**base, "seed": rec["seed"], "episodes": k["episodes"], "eval_seed_base": k["seed"],
           **{key: trained[key] for key in (*TRAINING_KEYS, *RECORDED_ONLY, "imitation") if key in trained}}
    if rec["kind"] == "transfer":
        return _plain({**out, "eval_scenario": rec.get("eval_scenario")})
    return _plain({**out, **{key: trained[key] for key in CURVE_KEYS}})


@functools.cache
def code_version() -> dict[str, str | None]:
    """The code a result is made with: the installed ``fv_sb3`` version and the git commit, if known."""
    try:
        version: str | None = importlib.metadata.version("fv_sb3")
    except importlib.metadata.PackageNotFoundError:
        version = None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                                text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {"fv_sb3": version, "git_commit": commit}


def _recorded_code(job: Job, data: Mapping[str, Any]) -> dict[str, Any]:
    if isinstance(data.get("code"), dict):
        return dict(data["code"])
    try:
        v = json.loads((Path(job.folder) / "train" / "versions.json").read_text())
        return {"fv_sb3": v.get("fv_sb3"), "git_commit": v.get("git_commit")}
    except (OSError, ValueError, AttributeError):
        return {"fv_sb3": None, "git_commit": None}


_UNRECORDED = "<unrecorded>"
_ABSENT = {"math_mode": "fast", "imitation": None}
"""what a setting that a job's settings leave out stands for (the fast math mode and no cloning are not written)"""


def settings_diff(recorded: Mapping[str, Any], asked: Mapping[str, Any], partial: bool = False) -> list[tuple[str, Any, Any]]:
    """``(setting, recorded value, asked value)`` for every compared setting that differs; a mapping
    (hyperparameters, env overrides) is compared key by key, as ``hyperparams.ent_coef``.

    :param partial: ``recorded`` lists only some settings (an unfinished train run): the others are not compared
    """
    diffs: list[tuple[str, Any, Any]] = []
    for k in dict.fromkeys([*asked, *recorded]):
        if k in RECORDED_ONLY or (partial and k != "imitation" and (k not in recorded or k not in asked)):
            continue
        absent = _ABSENT.get(k, _UNRECORDED)
        r, a = recorded.get(k, absent), asked.get(k, absent)
        if r == a:
            continue
        if isinstance(r, Mapping) and isinstance(a, Mapping):
            for sub in dict.fromkeys([*a, *r]):
                rv, av = r.get(sub, _UNRECORDED), a.get(sub, _UNRECORDED)
                if rv != av:
                    diffs.append((f"{k}.{sub}", rv, av))
        else:
            diffs.append((k, r, a))
    return diffs


# ---- planning the grid -------------------------------------------------------------------------


@dataclass
class GridPlan:
    """What :func:`plan_grid` found in the job folders, and so what a run of the grid will do."""

    todo: list[Job] = field(default_factory=list)
    """jobs to run, in grid order"""
    skip: list[Job] = field(default_factory=list)
    """jobs finished with the asked settings"""
    fresh: set[str] = field(default_factory=set)
    """keys of the jobs in ``todo`` whose folder is cleared first (settings overwritten, unreadable train run)"""
    mismatched: dict[str, list[tuple[str, Any, Any]]] = field(default_factory=dict)
    """folder -> differing settings ``(name, recorded, asked)``"""
    corrupt: dict[str, str] = field(default_factory=dict)
    """folder -> why its result could not be read (the job is redone)"""
    other_code: list[str] = field(default_factory=list)
    """folders of skipped jobs made with another (or an unrecorded) code version"""


def plan_grid(jobs: Sequence[Job], settings: AblationSettings, overwrite: bool = False) -> GridPlan:
    """Read every job's folder and decide: skip (finished, same settings), run, redo (corrupt), or mismatch.

    :param overwrite: jobs recorded with other settings are cleared and redone instead of refused
    """
    plan = GridPlan()
    current = code_version()
    for job in jobs:
        asked = job_settings(job, settings)
        diffs: list[tuple[str, Any, Any]] = []
        try:
            data = read_result(job.folder)
            if data is not None:
                diffs = settings_diff(recorded_settings(job, data), asked)
                curve = _curve_problem(job, asked) if not diffs else None
                if curve is not None:  # the learning curve of Fig. 4 is lost: only training again gives it back
                    plan.corrupt[job.key] = curve
                    plan.fresh.add(job.key)
                    plan.todo.append(job)
                    continue
                if not diffs:
                    plan.skip.append(job)
                    if _recorded_code(job, data) != current:
                        plan.other_code.append(job.key)
                    continue
        except CorruptResult as exc:
            plan.corrupt[job.key] = str(exc)
            data = None
        if data is None and job.kind == "train" and (Path(job.folder) / "train").is_dir():
            partial = _settings_from_run_dir(Path(job.folder) / "train")
            if partial is None:  # a run folder without a readable config: nothing to resume from
                plan.fresh.add(job.key)
            else:
                if partial["method"] == train_method(job.method, settings):  # the run records the method a row trains
                    partial["method"] = job.method
                diffs = settings_diff(partial, asked, partial=True)
        if diffs:
            plan.mismatched[job.key] = diffs
            if overwrite:
                plan.fresh.add(job.key)
        plan.todo.append(job)
    return plan


def _curve_problem(job: Job, asked: Mapping[str, Any]) -> str | None:
    """Why a finished train job's ``train/eval.csv`` cannot be read (empty, truncated, garbled), else None."""
    path = Path(job.folder) / "train" / EVAL_CSV
    if job.kind != "train" or not asked.get("eval_freq") or not path.is_file():
        return None
    try:
        read_eval_csv(path)
    except RunFileError as exc:
        return str(exc)
    return None


def _show(value: Any) -> str:
    return value if value == _UNRECORDED else json.dumps(value)


def mismatch_message(mismatched: Mapping[str, Sequence[tuple[str, Any, Any]]], limit: int = 3) -> str:
    """One line: the folders whose recorded settings differ from the asked ones, grouped by difference."""
    groups: dict[str, list[str]] = {}
    for folder, diffs in mismatched.items():
        text = ", ".join(f"{k} {_show(r)} (recorded) vs {_show(a)} (asked)" for k, r, a in diffs)
        groups.setdefault(text, []).append(folder)
    parts = []
    for text, folders in groups.items():
        shown = ", ".join(folders[:limit]) + (f" and {len(folders) - limit} more" if len(folders) > limit else "")
        parts.append(f"{text} in {shown}")
    n = len(mismatched)
    return (f"{n} job folder{'s' if n != 1 else ''} hold{'s' if n == 1 else ''} results of other settings: "
            + "; ".join(parts))


class SettingsMismatch(ValueError):
    """Job folders hold results of other settings than the grid asks for."""


# ---- running one job ---------------------------------------------------------------------------


def has_checkpoint(run_dir: str | Path) -> bool:
    """True when ``run_dir`` is a train run with something to resume from: a checkpoint
    (``checkpoints/model_<n>_steps.zip``), or a final model carrying the run's state (the run was stopped
    before its ``result.json``)."""
    run_dir = Path(run_dir)
    return (run_dir / "config.yml").is_file() and (any((run_dir / "checkpoints").glob("model_*_steps.zip"))
                                                   or has_state(run_dir / FINAL_MODEL))


def result_record(job: Job, settings: AblationSettings, kpis: Mapping[str, Any],
                  extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The content of ``job``'s ``result.json``: the job, its settings, the code version, the KPIs
    (``per_episode`` moved to the top level) and ``extra``."""
    kpis = dict(kpis)
    per_episode = kpis.pop("per_episode", [])
    return {
        "job": dataclasses.asdict(job),
        "settings": job_settings(job, settings),
        "code": code_version(),
        "machine": machine_info(),
        "kpis": kpis,
        "per_episode": per_episode,
        "status": "finished",
        **(extra or {}),
    }


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = read_json(path, str(path), "a JSON object")
    except InputError:
        return {}
    return data if isinstance(data, dict) else {}



def _eval_overrides(model: Any, st: Any) -> dict[str, Any]:
    """The grid's env options for evaluating ``model``, with the observation options it was trained with (its
    configuration's ``env_overrides:``; its reward coefficients stay out, as the protocol says)."""
    trained = getattr(model, "fv_env_overrides", None) or {}
    return {**{k: v for k, v in trained.items() if k in OBS_OPTIONS}, **dict(st.env_overrides)}

def _train_job(job: Job, st: AblationSettings) -> dict[str, Any]:
    run_dir = Path(job.folder) / "train"
    t0 = time.perf_counter()
    final = run_dir / FINAL_MODEL
    train_result: dict[str, Any] = {}
    prior = run_dir / "result.json"
    done_before = final.is_file() and _read_json(prior).get("status") == "finished"
    how = "reused"
    if not done_before:
        if has_checkpoint(run_dir):
            how = "resumed"
            train_result = resume(run_dir, progress_bar=False)
        else:
            how = "trained"
            cfg = TrainConfig(
                method=train_method(job.method, st), scenario=job.scenario, env_steps=st.env_steps, seed=int(job.seed or 0),
                run_dir=str(run_dir), n_envs=st.n_envs, hyperparams_file=hyperparams_file_of(job.method, st),
                eval_freq=st.eval_freq, eval_episodes=st.eval_episodes_during_training,
                eval_seed_base=st.eval_seed_base, final_eval=False, checkpoint_freq=st.checkpoint_freq,
                fast=st.fast, progress_bar=False, torch_threads=1, env_overrides=dict(st.env_overrides),
            )
            # the job owns its folder: what an earlier attempt left there without a checkpoint is cleared
            train_result = train(cfg, command=[sys.executable, *sys.argv], overwrite=True)
        if train_result.get("status") != "finished":
            return {"status": "interrupted", "job": dataclasses.asdict(job)}
    saved = _read_json(prior)
    model = load_model(final)
    kpis = evaluate(policy_from_model(model), scenario=job.scenario, episodes=st.episodes, seed=st.eval_seed_base,
                    env_overrides=_eval_overrides(model, st))
    return result_record(job, st, kpis, {
        "train": {k: saved.get(k) for k in ("env_steps", "timesteps", "wall_s", "status")} | {"how": how},
        "model": str(final),
        "wall_s": time.perf_counter() - t0,
    })


def _heuristic_job(job: Job, st: AblationSettings) -> dict[str, Any]:
    t0 = time.perf_counter()
    policy: Any = load_policy_spec(job.policy).build() if job.policy else job.method
    kpis = evaluate(policy, scenario=job.eval_scenario or job.scenario, episodes=st.heuristic_episodes,
                    seed=st.heuristic_seed, env_overrides=st.env_overrides)
    return result_record(job, st, kpis, {"wall_s": time.perf_counter() - t0})


def _planning_job(job: Job, st: AblationSettings) -> dict[str, Any]:
    t0 = time.perf_counter()
    policy = make_planner(job.method)
    kpis = evaluate(policy, scenario=job.scenario, episodes=st.heuristic_episodes, seed=st.heuristic_seed,
                    env_overrides=st.env_overrides)
    return result_record(job, st, kpis, {"wall_s": time.perf_counter() - t0, "planning": policy.record()})


def _transfer_job(job: Job, st: AblationSettings) -> dict[str, Any]:
    t0 = time.perf_counter()
    model = load_model(Path(str(job.depends_on)) / "train" / FINAL_MODEL)
    kpis = evaluate(policy_from_model(model), scenario=str(job.eval_scenario), episodes=st.episodes,
                    seed=st.eval_seed_base, env_overrides=_eval_overrides(model, st))
    return result_record(job, st, kpis, {"wall_s": time.perf_counter() - t0})


_RUNNERS: dict[str, Callable[[Job, AblationSettings], dict[str, Any]]] = {
    "train": _train_job, "heuristic": _heuristic_job, "transfer": _transfer_job, "planning": _planning_job,
}


def run_job(job: Job, settings: AblationSettings | None = None) -> dict[str, Any]:
    """Run one job in this process and write its ``result.json`` (atomically) if it finished.

    :return: the result dict; ``status`` is ``finished``, or ``interrupted`` (Ctrl-C during training:
        the train run saved a checkpoint, no result is written, a rerun resumes it)
    """
    st = settings or AblationSettings()
    if job.kind not in _RUNNERS:
        raise ValueError(f"job kind {job.kind!r} is not allowed; allowed: {', '.join(JOB_KINDS)}")
    result = _RUNNERS[job.kind](job, st)
    if result.get("status") == "finished":
        atomic_write_json(Path(job.folder) / RESULT, result)
    return result


def _pool_job(job: Job, settings: AblationSettings) -> dict[str, Any]:
    res = run_job(job, settings)
    return {"status": res.get("status"), "wall_s": res.get("wall_s")}


# ---- running the grid --------------------------------------------------------------------------


@dataclass
class GridReport:
    """What :func:`run_grid` did."""

    finished: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    redone: list[str] = field(default_factory=list)
    """keys of jobs run again: their result was corrupt or recorded other settings (overwritten)"""
    other_code: int = 0
    """skipped jobs made with another (or an unrecorded) code version"""
    interrupted: bool = False
    wall_s: float = 0.0


class _GridRun:
    """The state of one :func:`run_grid` call (a :class:`fv_sb3.scheduler.Book`): the report, the progress
    bar, what is done."""

    def __init__(self, jobs: Sequence[Job], plan: GridPlan, progress: bool,
                 on_result: Callable[[Job], None] | None, settings: AblationSettings | None = None,
                 n_jobs: int = 1) -> None:
        self.plan = plan
        self.rep = GridReport(skipped=[j.key for j in plan.skip], other_code=len(plan.other_code),
                              redone=[j.key for j in plan.todo if j.key in plan.fresh or j.key in plan.corrupt])
        self.keys = {j.key for j in jobs}
        self.done = set(self.rep.skipped)
        self.on_result = on_result
        st = settings if settings is not None else AblationSettings()
        self.bar = WorkBar({j.key: job_cost(j, st) for j in jobs}, done=self.done, desc="ablation grid",
                           disable=not progress)

    def label(self, j: Job) -> str:
        return j.label

    def ready(self, j: Job) -> bool:
        dep = j.depends_on
        return dep is None or dep in self.done or (dep not in self.keys and is_finished(dep))

    def blocked(self, j: Job) -> str | None:
        if j.depends_on is not None and j.depends_on in self.rep.failed:
            return f"dependency {j.depends_on} did not finish"
        return None

    def unreachable(self, j: Job) -> str:
        return f"dependency {j.depends_on} is not in the grid and not finished"

    def start(self, j: Job) -> None:
        """Called as ``j`` starts: clear its folder when the plan says so."""
        self.bar.started(j.key, j.label)
        if j.key in self.plan.fresh:
            shutil.rmtree(j.folder, ignore_errors=True)

    def fail(self, j: Job, why: str) -> None:
        self.rep.failed[j.key] = why
        self.bar.finished(j.key, measured=False)

    def interrupted(self) -> None:
        self.rep.interrupted = True

    def account(self, j: Job, res: Any) -> None:
        status = res.get("status") if isinstance(res, dict) else "finished"
        if status == "finished":
            self.rep.finished.append(j.key)
            self.done.add(j.key)
            self.bar.finished(j.key)
            if self.on_result is not None:
                self.on_result(j)
        elif status == "interrupted":
            self.rep.interrupted = True
            raise KeyboardInterrupt
        else:
            self.fail(j, str(status))


def run_grid(
    jobs: Sequence[Job],
    settings: AblationSettings,
    n_jobs: int = 1,
    progress: bool = True,
    on_result: Callable[[Job], None] | None = None,
    runner: Callable[[Job, AblationSettings], Any] | None = None,
    plan: GridPlan | None = None,
    executor: Executor | None = None,
) -> GridReport:
    """Run every job the plan says to run through :func:`fv_sb3.scheduler.run_tasks`, ``n_jobs`` worker
    processes at a time (spawn context, one torch thread each).

    Finished jobs with the asked settings are skipped; a transfer job waits for its train job. Each
    result is written by the job as it finishes; a job that fails is recorded and the others go on. The
    progress bar counts every job (skipped, finished or failed) and ends at 100%. Ctrl-C cancels the
    pending jobs, lets running workers save their checkpoints, and re-raises ``KeyboardInterrupt``;
    finished results stay.

    :param n_jobs: worker processes; 0 runs every job in this process (tests, debugging)
    :param on_result: called in this process after each job finishes (e.g. to refresh the tables)
    :param runner: replaces :func:`run_job` when ``n_jobs == 0`` (tests count its calls)
    :param plan: the grid's :func:`plan_grid` (default: planned here, without overwrite)
    :param executor: runs the jobs instead of the local executors, e.g.
        :class:`fv_sb3.launch.ray_tasks.RayExecutor` (one Ray task per job)
    :raises SettingsMismatch: a job folder holds a result of other settings and the plan does not overwrite it
    """
    t0 = time.perf_counter()
    plan = plan if plan is not None else plan_grid(jobs, settings)
    refused = {k: d for k, d in plan.mismatched.items() if k not in plan.fresh}
    if refused:
        raise SettingsMismatch(mismatch_message(refused))
    check_math_mode(settings)
    run = _GridRun(jobs, plan, progress, on_result, settings, n_jobs)
    todo = list(plan.todo)
    if executor is None and n_jobs == 0:
        call = runner or run_job
        executor = SerialExecutor(functools.partial(_call_job, call, settings))
        todo.sort(key=lambda j: j.depends_on is not None)
    elif executor is None:
        # workers start from fv_sb3.lifecycle (not this process's script) and are guarded before anything heavy
        # loads: each ends with the grid's process, this one, whenever that dies, during their start-up included
        executor = _GridPool(functools.partial(_pool_job, settings=settings), n_jobs, initializer=pool_worker_start,
                             initargs=(os.getpid(), 1))
    try:
        with light_spawn_main():
            run_tasks(todo, executor, run)
    finally:
        run.bar.close()
        run.rep.wall_s = time.perf_counter() - t0
    return run.rep


class _GridPool(PoolExecutor):
    def submit(self, task: Any) -> Any:
        handle = super().submit(task)
        fault_point("grid_submitted")  # the fault tests: the grid dies as its workers start
        return handle


def _call_job(call: Callable[[Job, AblationSettings], Any], settings: AblationSettings, job: Job) -> Any:
    return call(job, settings)


EVAL_EPISODE_COST = {"heuristic": 25.0, "transfer": 180.0, "train": 180.0, "planning": 10_000.0}
"""What one evaluation episode of a job kind costs, in training env steps (a heuristic's numpy policy, a
trained model's torch policy, a planning reference's rollouts); measured from the default grid's job times, a weight for the progress bar"""


def job_cost(job: Job, st: AblationSettings) -> float:
    """The work of ``job`` in training env steps: its training budget and evaluation episodes (the progress bar's
    weight; a job whose settings cannot be resolved counts as an evaluation)."""
    if job.kind in ("heuristic", "planning"):
        return st.heuristic_episodes * EVAL_EPISODE_COST[job.kind]
    episodes = st.episodes * EVAL_EPISODE_COST[job.kind]
    if job.kind != "train":
        return episodes
    try:
        steps = int(training_settings(job.method, job.scenario, st)["env_steps"])
    except (ValueError, FileNotFoundError, KeyError, TypeError):
        return episodes
    curve = steps // st.eval_freq * st.eval_episodes_during_training if st.eval_freq > 0 else 0
    return steps + episodes + curve * EVAL_EPISODE_COST["train"]


def check_math_mode(settings: AblationSettings) -> None:
    """Refuse settings whose math mode is not this process's (its workers inherit the process's mode).

    :raises MathModeError: ``settings.portable_math`` and :func:`fv_sb3.machine.math_mode` disagree
    """
    asked = "portable" if settings.portable_math else "fast"
    if asked != math_mode():
        raise MathModeError(f"the settings ask for the {asked} math mode and this process runs in the {math_mode()} "
                            "one; set FV_PORTABLE_MATH=1 (or unset it) before torch loads, or call "
                            "fv_sb3.machine.apply_math_mode() first")


