"""The ablation grid of Table III: jobs, their run folders, a resumable process-pool runner, the results store.

A **job** is one independent unit of work with its own folder and result file, so a cluster
scheduler could run the jobs as they are (``python -c "from fv_sb3.ablation import ...; run_job(job)"``):

- ``train``: train ``method`` on ``scenario`` with ``seed`` (``fv_sb3.train``), then evaluate the final
  model on the held-out seeds ``eval_seed_base + i`` (sampled actions, the reference protocol);
- ``heuristic``: evaluate a heuristic of :data:`fv_sb3.baselines.HEURISTICS` (episode ``i`` on env seed
  ``heuristic_seed + i``);
- ``transfer``: evaluate a finished ``train`` job's final model on another scenario (the generalization
  table); it depends on that train job and is submitted when the train job's result exists.

Folders, under ``<out>/<scenario>/`` (``scenario`` = the training scenario, i.e. the report)::

    runs/<method>_s<seed>/train/         the train run (config.yml, command.txt, versions.json, progress.csv,
                                         TensorBoard events, eval.csv, checkpoints/, final_model.zip)
    runs/<method>_s<seed>/result.json    held-out KPIs + per-episode values (written last, atomically)
    runs/<heuristic>/result.json
    generalization/<method>_s<seed>__<eval scenario>/result.json

A job is **finished** when its ``result.json`` exists: a rerun skips it. A train job whose folder has
checkpoints but no result was interrupted: it goes through :func:`fv_sb3.train.resume`. The final
model is used (not ``best_model.zip``, which was selected on the same held-out seeds).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "AblationSettings",
    "Job",
    "JOB_KINDS",
    "LEARNED",
    "VARIANTS",
    "atomic_write_json",
    "build_grid",
    "is_finished",
    "load_results",
    "run_grid",
    "run_job",
]

LEARNED = ("mappo", "ippo", "cppo")
"""The learned methods of Table III (MARL / FieldVision, Single-Agent PPO, Centralized PPO)."""
VARIANTS = ("mappo_masked", "mappo_lstm")
"""This project's sb3-contrib additions (MaskablePPO, RecurrentPPO with the CTDE policies)."""
JOB_KINDS = ("train", "heuristic", "transfer")
TRANSFER_HEURISTICS = ("mmde",)
"""Heuristics also evaluated on the generalization presets (a reference row of the generalization table)."""
RESULT = "result.json"


@dataclass
class AblationSettings:
    """What every job of one ablation shares (the budget and the evaluation protocol)."""

    env_steps: int | None = None
    """training budget in simulator steps (None: the method's YAML, the paper's 200k)"""
    episodes: int = 10
    """held-out evaluation episodes per trained seed (env seeds eval_seed_base + i: 10000 + i), also per generalization cell"""
    heuristic_episodes: int = 30
    """episodes per heuristic (env seeds heuristic_seed + i: 42 + i; reference protocol: 30)"""
    eval_seed_base: int = 10_000
    """held-out episode i of a learned method runs on env seed eval_seed_base + i"""
    heuristic_seed: int = 42
    """heuristic episode i runs on env seed heuristic_seed + i (reference protocol)"""
    hyperparams_file: str | None = None
    """a YAML replacing fv_sb3/hyperparams/<method>.yml for every learned method (e.g. the tuning issue's best.yaml)"""
    eval_freq: int = 20_000
    """simulator steps between held-out evaluations during training (the learning curves of Fig. 4)"""
    eval_episodes_during_training: int = 10
    """episodes per held-out evaluation during training"""
    checkpoint_freq: int = 50_000
    """simulator steps between checkpoints (what an interrupted job resumes from)"""
    n_envs: int | None = None
    """env copies per training run (None: the YAML's)"""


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

    @property
    def key(self) -> str:
        return self.folder

    @property
    def label(self) -> str:
        s = f"{self.method}" + (f" s{self.seed}" if self.seed is not None else "")
        return s + (f" -> {self.eval_scenario}" if self.eval_scenario else f" @ {self.scenario}")


def train_folder(out: Path, scenario: str, method: str, seed: int) -> Path:
    return Path(out) / scenario / "runs" / f"{method}_s{seed}"


def build_grid(
    out: str | Path,
    scenarios: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    transfer_scenarios: dict[str, Sequence[str]] | None = None,
) -> list[Job]:
    """Every job of the ablation, heuristics first (cheap), then train jobs seed-major, then transfers.

    :param methods: learned methods (``fv_sb3.train.METHODS``) and heuristics (``HEURISTICS``), mixed
    :param transfer_scenarios: training scenario -> scenarios its trained models are also evaluated on
    """
    from fv_sb3.baselines import HEURISTICS
    from fv_sb3.train import METHODS

    out = Path(out)
    jobs: list[Job] = []
    for sc in scenarios:
        for m in methods:
            if m in HEURISTICS:
                jobs.append(Job("heuristic", m, sc, str(out / sc / "runs" / m)))
        for s in seeds:
            for m in methods:
                if m in METHODS:
                    jobs.append(Job("train", m, sc, str(train_folder(out, sc, m, s)), seed=s))
        for ev in (transfer_scenarios or {}).get(sc, ()):
            for m in methods:
                if m in TRANSFER_HEURISTICS:
                    jobs.append(Job("heuristic", m, sc, str(out / sc / "generalization" / f"{m}__{ev}"), eval_scenario=ev))
        for s in seeds:
            for m in methods:
                if m not in METHODS:
                    continue
                for ev in (transfer_scenarios or {}).get(sc, ()):
                    folder = out / sc / "generalization" / f"{m}_s{s}__{ev}"
                    jobs.append(Job("transfer", m, sc, str(folder), seed=s, eval_scenario=ev,
                                    depends_on=str(train_folder(out, sc, m, s))))
    return jobs


def is_finished(job: Job | str | Path) -> bool:
    """A job is finished when its result file exists."""
    folder = job.folder if isinstance(job, Job) else job
    return (Path(folder) / RESULT).is_file()


def atomic_write_json(path: str | Path, data: Any) -> None:
    """Write JSON to a temporary file beside ``path``, then rename it over ``path`` (never a half-written result)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=_json_default))
    os.replace(tmp, path)


def _json_default(o: Any) -> Any:
    try:
        return float(o)
    except Exception:  # noqa: BLE001
        return str(o)


# ---- running one job ---------------------------------------------------------------------------


def has_checkpoint(run_dir: str | Path) -> bool:
    """True when ``run_dir`` is a train run with a checkpoint to resume from (``checkpoints/model_<n>_steps.zip``)."""
    run_dir = Path(run_dir)
    return (run_dir / "config.yml").is_file() and any((run_dir / "checkpoints").glob("model_*_steps.zip"))


def _record(job: Job, kpis: dict[str, Any], extra: dict[str, Any] | None = None) -> dict[str, Any]:
    per_episode = kpis.pop("per_episode", [])
    return {
        "job": dataclasses.asdict(job),
        "kpis": kpis,
        "per_episode": per_episode,
        **(extra or {}),
    }


def _train_job(job: Job, st: AblationSettings) -> dict[str, Any]:
    from fv_sb3.deploy import policy_from_model
    from fv_sb3.evaluation import evaluate
    from fv_sb3.train import FINAL_MODEL, TrainConfig, load_model, resume, train

    run_dir = Path(job.folder) / "train"
    t0 = time.perf_counter()
    final = run_dir / FINAL_MODEL
    train_result: dict[str, Any] = {}
    prior = run_dir / "result.json"
    done_before = final.is_file() and prior.is_file() and json.loads(prior.read_text()).get("status") == "finished"
    how = "reused"
    if not done_before:
        if has_checkpoint(run_dir):
            how = "resumed"
            train_result = resume(run_dir, progress_bar=False)
        else:
            how = "trained"
            cfg = TrainConfig(
                method=job.method, scenario=job.scenario, env_steps=st.env_steps, seed=int(job.seed or 0),
                run_dir=str(run_dir), n_envs=st.n_envs, hyperparams_file=st.hyperparams_file,
                eval_freq=st.eval_freq, eval_episodes=st.eval_episodes_during_training,
                eval_seed_base=st.eval_seed_base, final_eval=False, checkpoint_freq=st.checkpoint_freq,
                progress_bar=False, torch_threads=1,
            )
            train_result = train(cfg, command=[sys.executable, *sys.argv])
        if train_result.get("status") != "finished":
            return {"status": "interrupted", "job": dataclasses.asdict(job)}
    saved = json.loads(prior.read_text())
    model = load_model(final)
    kpis = evaluate(policy_from_model(model), scenario=job.scenario, episodes=st.episodes, seed=st.eval_seed_base)
    return _record(job, kpis, {
        "status": "finished",
        "train": {k: saved.get(k) for k in ("env_steps", "timesteps", "wall_s", "status")} | {"how": how},
        "model": str(final),
        "wall_s": time.perf_counter() - t0,
    })


def _heuristic_job(job: Job, st: AblationSettings) -> dict[str, Any]:
    from fv_sb3.evaluation import evaluate

    t0 = time.perf_counter()
    kpis = evaluate(job.method, scenario=job.eval_scenario or job.scenario, episodes=st.heuristic_episodes,
                    seed=st.heuristic_seed)
    return _record(job, kpis, {"status": "finished", "wall_s": time.perf_counter() - t0})


def _transfer_job(job: Job, st: AblationSettings) -> dict[str, Any]:
    from fv_sb3.deploy import policy_from_model
    from fv_sb3.evaluation import evaluate
    from fv_sb3.train import FINAL_MODEL, load_model

    t0 = time.perf_counter()
    model = load_model(Path(str(job.depends_on)) / "train" / FINAL_MODEL)
    kpis = evaluate(policy_from_model(model), scenario=str(job.eval_scenario), episodes=st.episodes,
                    seed=st.eval_seed_base)
    return _record(job, kpis, {"status": "finished", "wall_s": time.perf_counter() - t0})


_RUNNERS: dict[str, Callable[[Job, AblationSettings], dict[str, Any]]] = {
    "train": _train_job, "heuristic": _heuristic_job, "transfer": _transfer_job,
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


def _worker_init() -> None:
    """One torch thread per worker process: small networks gain nothing from more, and two workers on
    two cores stay steady."""
    from fv_sb3.runtime import configure_process

    configure_process(torch_threads=1)


def _pool_job(job: Job, settings: AblationSettings) -> tuple[str, dict[str, Any]]:
    res = run_job(job, settings)
    return job.key, {"status": res.get("status"), "wall_s": res.get("wall_s")}


# ---- running the grid --------------------------------------------------------------------------


@dataclass
class GridReport:
    """What :func:`run_grid` did."""

    finished: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    interrupted: bool = False
    wall_s: float = 0.0


def run_grid(
    jobs: Sequence[Job],
    settings: AblationSettings,
    n_jobs: int = 1,
    progress: bool = True,
    on_result: Callable[[Job], None] | None = None,
    runner: Callable[[Job, AblationSettings], Any] | None = None,
) -> GridReport:
    """Run every unfinished job, ``n_jobs`` worker processes at a time (spawn context, one torch thread each).

    Finished jobs (their ``result.json`` exists) are skipped; a transfer job waits for its train job.
    Each result is written by the job as it finishes. Ctrl-C cancels the pending jobs, lets running
    workers save their checkpoints, and re-raises ``KeyboardInterrupt``; finished results stay.

    :param n_jobs: worker processes; 0 runs every job in this process (tests, debugging)
    :param on_result: called in this process after each job finishes (e.g. to refresh the tables)
    :param runner: replaces :func:`run_job` when ``n_jobs == 0`` (tests count its calls)
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    rep = GridReport()
    todo: list[Job] = []
    for j in jobs:
        if is_finished(j):
            rep.skipped.append(j.key)
        else:
            todo.append(j)
    bar = tqdm(total=len(jobs), initial=len(rep.skipped), desc="ablation grid", unit="job", disable=not progress,
               dynamic_ncols=True)

    def ready(j: Job) -> bool:
        return j.depends_on is None or is_finished(j.depends_on)

    def blocked(j: Job) -> bool:
        return j.depends_on is not None and j.depends_on in rep.failed

    try:
        if n_jobs == 0:
            run = runner or run_job
            for j in sorted(todo, key=lambda j: j.depends_on is not None):
                if blocked(j) or not ready(j):
                    rep.failed[j.key] = f"dependency {j.depends_on} did not finish"
                    continue
                bar.set_postfix_str(j.label)
                res = run(j, settings)
                _account(rep, j, res, bar, on_result)
        else:
            _run_pool(todo, settings, n_jobs, rep, bar, on_result, ready, blocked)
    finally:
        bar.close()
        rep.wall_s = time.perf_counter() - t0
    return rep


def _account(rep: GridReport, j: Job, res: Any, bar: Any, on_result: Callable[[Job], None] | None) -> None:
    status = res.get("status") if isinstance(res, dict) else "finished"
    if status == "finished":
        rep.finished.append(j.key)
        bar.update(1)
        if on_result is not None:
            on_result(j)
    elif status == "interrupted":
        rep.interrupted = True
        raise KeyboardInterrupt
    else:
        rep.failed[j.key] = str(status)


def _run_pool(todo: list[Job], st: AblationSettings, n_jobs: int, rep: GridReport, bar: Any,
              on_result: Callable[[Job], None] | None, ready: Callable[[Job], bool],
              blocked: Callable[[Job], bool]) -> None:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    waiting = list(todo)
    running: dict[Any, Job] = {}
    ex = ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init)
    try:
        while waiting or running:
            # keep at most n_jobs in flight so that a Ctrl-C has little to cancel and the order is kept
            for j in list(waiting):
                if len(running) >= n_jobs:
                    break
                if blocked(j):
                    waiting.remove(j)
                    rep.failed[j.key] = f"dependency {j.depends_on} did not finish"
                elif ready(j):
                    waiting.remove(j)
                    running[ex.submit(_pool_job, j, st)] = j
            if not running:
                for j in waiting:
                    rep.failed[j.key] = f"dependency {j.depends_on} is not in the grid and not finished"
                break
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for fut in done:
                j = running.pop(fut)
                bar.set_postfix_str(j.label)
                try:
                    _, res = fut.result()
                except KeyboardInterrupt:
                    raise
                except BaseException as exc:  # noqa: BLE001 - a failing job must not stop the grid
                    rep.failed[j.key] = f"{type(exc).__name__}: {exc}"
                    print(f"job {j.label} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
                    continue
                _account(rep, j, res, bar, on_result)
    except KeyboardInterrupt:
        rep.interrupted = True
        # the workers got the same SIGINT: train() saves a checkpoint and returns; wait for them
        ex.shutdown(wait=True, cancel_futures=True)
        raise
    ex.shutdown(wait=True)


# ---- the results store -------------------------------------------------------------------------


def load_results(out: str | Path, scenario: str) -> dict[str, Any]:
    """Every saved result of one scenario's ablation, from the files only (reports rebuild without retraining).

    :return: ``{"heuristic": {method: result}, "train": {method: {seed: result}},
        "transfer": {method: {eval_scenario: {seed: result}}}, "transfer_heuristic": {method: {eval_scenario: result}}}``
    """
    root = Path(out) / scenario
    res: dict[str, Any] = {"heuristic": {}, "train": {}, "transfer": {}, "transfer_heuristic": {}}
    for path in sorted(root.glob(f"runs/*/{RESULT}")) + sorted(root.glob(f"generalization/*/{RESULT}")):
        data = json.loads(path.read_text())
        job = data.get("job", {})
        kind, m = job.get("kind"), job.get("method")
        if kind == "heuristic" and job.get("eval_scenario"):
            res["transfer_heuristic"].setdefault(m, {})[job["eval_scenario"]] = data
        elif kind == "heuristic":
            res["heuristic"][m] = data
        elif kind == "train":
            res["train"].setdefault(m, {})[int(job["seed"])] = data
        elif kind == "transfer":
            res["transfer"].setdefault(m, {}).setdefault(job["eval_scenario"], {})[int(job["seed"])] = data
    return res


def unfinished(jobs: Iterable[Job]) -> list[Job]:
    return [j for j in jobs if not is_finished(j)]
