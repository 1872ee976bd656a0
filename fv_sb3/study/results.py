"""The results store of the ablation grid: each job's ``result.json``, read and checked, and one
scenario's results gathered for the reports (:func:`load_results`), from the files only, so that the
reports rebuild without retraining. A result file that is not JSON, truncated or lacks what a result
holds is a :class:`CorruptResult`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from fv_sb3.inputs import InputError, read_json
from fv_sb3.study.jobs import CONFIG_MARK, JOB_KINDS, RESULT, Job, study_dir

__all__ = [
    "CorruptResult", "is_finished", "load_results", "read_result", "recorded_configs", "recorded_methods",
]

logger = logging.getLogger(__name__)


class CorruptResult(InputError):
    """A result file that cannot be read back (not JSON, truncated, keys missing); the message names it."""


_REQUIRED = {"status": str, "job": dict, "kpis": dict, "per_episode": list}
_REQUIRED_KPIS = ("episodes", "seed", "completion_rate", "episode_reward_mean")


def read_result(folder: str | Path) -> dict[str, Any] | None:
    """The result of the job in ``folder``, checked; None when it has none.

    :raises CorruptResult: the file is not JSON, is truncated, or lacks what a result holds
    """
    path = Path(folder) / RESULT
    if not path.is_file():
        return None
    data = read_json(path, str(path), "a job's result (a JSON object; rerun the job)", CorruptResult)
    if not isinstance(data, dict):
        raise CorruptResult(f"{path}: not a JSON object")
    bad = [k for k, t in _REQUIRED.items() if not isinstance(data.get(k), t)]
    bad += [f"kpis.{k}" for k in _REQUIRED_KPIS if isinstance(data.get("kpis"), dict) and k not in data["kpis"]]
    if bad:
        raise CorruptResult(f"{path}: missing or malformed {', '.join(bad)}")
    if data["status"] != "finished" or data["job"].get("kind") not in JOB_KINDS:
        raise CorruptResult(f"{path}: status {data['status']!r}, kind {data['job'].get('kind')!r} is not a finished job")
    if len(data["per_episode"]) != data["kpis"]["episodes"]:
        raise CorruptResult(f"{path}: {len(data['per_episode'])} per-episode values for {data['kpis']['episodes']} episodes")
    return data


def is_finished(job: Job | str | Path) -> bool:
    """A job is finished when its result file exists and reads back."""
    try:
        return read_result(job.folder if isinstance(job, Job) else job) is not None
    except CorruptResult:
        return False




# ---- the results store -------------------------------------------------------------------------


def _result_folders(out: Path, scenario: str, jobs: Sequence[Job] | None) -> list[Path]:
    root = study_dir(out, scenario)
    if jobs is None:
        return [p.parent for p in sorted(root.glob(f"runs/*/{RESULT}")) + sorted(root.glob(f"generalization/*/{RESULT}"))]
    folders = [Path(j.folder) for j in jobs if j.scenario == scenario]
    return sorted(folders, key=lambda p: (p.parent.name != "runs", str(p)))


def load_results(out: str | Path, scenario: str, jobs: Sequence[Job] | None = None) -> dict[str, Any]:
    """The saved results of one scenario's ablation, from the files only (reports rebuild without retraining).

    A result file that cannot be read is named in a warning and left out.

    :param jobs: read only these jobs' folders (the grid asked for); None: every result under ``out/scenario``
    :return: ``{"heuristic": {method: result}, "planning": {method: result}, "train": {method: {seed: result}},
        "transfer": {method: {eval_scenario: {seed: result}}}, "transfer_heuristic": {method: {eval_scenario: result}}}``
    """
    res: dict[str, Any] = {"heuristic": {}, "planning": {}, "train": {}, "transfer": {}, "transfer_heuristic": {}}
    for folder in _result_folders(Path(out), scenario, jobs):
        try:
            data = read_result(folder)
        except CorruptResult as exc:
            logger.warning("warning: %s; left out of the report", exc)
            continue
        if data is None:
            continue
        job = data["job"]
        kind, m = job.get("kind"), job.get("method")
        if kind == "heuristic" and job.get("eval_scenario"):
            res["transfer_heuristic"].setdefault(m, {})[job["eval_scenario"]] = data
        elif kind == "heuristic":
            res["heuristic"][m] = data
        elif kind == "planning":
            res["planning"][m] = data
        elif kind == "train":
            res["train"].setdefault(m, {})[int(job["seed"])] = data
        elif kind == "transfer":
            res["transfer"].setdefault(m, {}).setdefault(job["eval_scenario"], {})[int(job["seed"])] = data
    return res


def _readable_results(out: str | Path, scenario: str) -> Iterator[dict[str, Any]]:
    """Every readable ``result.json`` under ``out/scenario`` (a missing or corrupt one is skipped)."""
    for folder in _result_folders(Path(out), scenario, None):
        try:
            data = read_result(folder)
        except CorruptResult:
            continue
        if data is not None:
            yield data


def recorded_configs(out: str | Path, scenario: str) -> dict[str, str]:
    """Configuration row -> the YAML its recorded train results were made with (what ``--report-only`` reuses)."""
    found: dict[str, str] = {}
    for data in _readable_results(out, scenario):
        file = (data.get("settings") or {}).get("hyperparams_file")
        if CONFIG_MARK in str(data["job"].get("method")) and file:
            found.setdefault(str(data["job"]["method"]), str(file))
    return found


def recorded_methods(out: str | Path, scenario: str) -> dict[str, str]:
    """Row of a learned method of the user's own -> the ``package.module:factory`` its recorded results were
    trained with (what ``--report-only`` reuses)."""
    found: dict[str, str] = {}
    for data in _readable_results(out, scenario):
        spec = (data.get("settings") or {}).get("method_spec")
        if spec:
            found.setdefault(str(data["job"]["method"]), str(spec))
    return found


def recorded_jobs(out: str | Path, scenario: str) -> list[dict[str, Any]]:
    """The ``job`` entries of every readable result under ``out/scenario`` (what a record holds)."""
    return [dict(data["job"]) for data in _readable_results(out, scenario)]
